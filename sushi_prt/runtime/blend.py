"""Blend sets at run time: the talk's LERP between bind frames or material scales.

An object with blend keys (the scene file's ``blend = [[2, 6], [7, 8]]``,
:attr:`sushi_prt.config.scene.SceneObject.blend`) draws

    L_o = Σ_{i in no key} L_g(i)·T_i  +  Σ_k c_k Σ_{i in key k} L_g(i)·T_i,

a linear blend of its keys, each key a sum of its sets (e.g. outdoor + indoor of one scale),
with key coefficients ``c`` (K,), ``c ≥ 0``, ``Σ c = 1``. A blend position ``w`` in
[0, K − 1] gives ``c_⌊w⌋ = 1 − (w − ⌊w⌋)`` and ``c_⌊w⌋+1 = w − ⌊w⌋`` (:func:`key_coefficients`);
an explicit pair ``A:B@W`` gives ``c_A = 1 − W, c_B = W`` (:func:`parse_blend`, the CLI's
``--blend statue:0:1@0.3``). Where a key's receivers all carry one ``BindFrame(n)``, the drawn
positions are blended too: ``p = Σ_k c_k pose_k(p)`` (:func:`blended_mesh`), so a posed
object moves between its frames as its lighting does.

Which coefficients an object gets (:func:`blend_coefficients`): an explicit blend for it, else
its scene-file track at the given time (0 when none is given), else key 0.

Public names: :data:`Blend`, :func:`parse_blend`, :func:`key_coefficients`,
:func:`blend_coefficients`, :func:`coefficients_of`, :func:`check_blend_names`,
:func:`material_weight`, :func:`blended_mesh`.
"""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np

from ..base.errors import InputError
from ..base.mesh import MeshData, vertex_normals
from ..config.scene import Scene, SceneObject, Track

__all__ = [
    "Blend",
    "blend_coefficients",
    "blended_mesh",
    "check_blend_names",
    "coefficients_of",
    "key_coefficients",
    "material_weight",
    "parse_blend",
]

Blend = dict[str, tuple[int, int, float]]
"""Explicit blends by object name: ``(key A, key B, weight W)``, c_A = 1 − W, c_B = W."""

_BLEND = re.compile(r"^(?P<name>[^:@]+):(?P<a>\d+):(?P<b>\d+)@(?P<w>[^@]+)$")


def parse_blend(text: str) -> tuple[str, tuple[int, int, float]]:
    """``"statue:0:1@0.3"`` -> ``("statue", (0, 1, 0.3))``; an :class:`InputError` naming the
    field otherwise (keys and objects are checked against a scene by
    :func:`blend_coefficients`)."""
    match = _BLEND.match(text.strip())
    if match is None:
        raise InputError(
            f"cannot read blend {text!r}",
            field="--blend",
            expected="OBJECT:KEY_A:KEY_B@WEIGHT, e.g. statue:0:1@0.3",
        )
    try:
        weight = float(match["w"])
    except ValueError:
        weight = math.nan
    if not 0.0 <= weight <= 1.0:
        raise InputError(
            f"blend {text!r}: weight {match['w']!r} is not a number in [0, 1]",
            field="--blend",
            expected="a weight in [0, 1]",
        )
    return match["name"], (int(match["a"]), int(match["b"]), weight)


def key_coefficients(keys: int, position: float) -> np.ndarray:
    """Coefficients ``(keys,)`` of blend position ``position`` in [0, keys − 1]: the two
    neighbouring keys, linearly (position 1.0 is exactly key 1)."""
    if not 0.0 <= position <= keys - 1:
        raise InputError(f"blend position {position} outside [0, {keys - 1}]", field="blend")
    low = min(int(math.floor(position)), keys - 2) if keys > 1 else 0
    frac = position - low
    c = np.zeros(keys)
    c[low] = 1.0 - frac
    if keys > 1:
        c[low + 1] = frac
    return c


def blend_coefficients(
    scene: Scene, obj: SceneObject, blend: Blend | None = None, time: float | None = None
) -> np.ndarray | None:
    """Key coefficients ``(K,)`` of ``obj`` (None: it has no blend keys): ``blend[obj.name]``,
    else its track at ``time`` (0 when None), else key 0. A blend naming a key the object
    lacks is an :class:`InputError`."""
    if not obj.blend:
        return None
    explicit = (blend or {}).get(obj.name)
    return coefficients_of(obj.name, len(obj.blend), explicit, scene.tracks.get(obj.name), time)


def coefficients_of(
    name: str,
    keys: int,
    explicit: tuple[int, int, float] | None,
    track: Track | None,
    time: float | None,
) -> np.ndarray:
    """Key coefficients ``(keys,)`` of the object ``name``: ``explicit = (a, b, w)`` gives
    c_a = 1 − w, c_b = w; else ``track`` at ``time`` (0 when None); else key 0. The one rule,
    used by relight and the glTF loader."""
    if explicit is not None:
        a, b, weight = explicit
        for key in (a, b):
            if not 0 <= key < keys:
                raise InputError(
                    f"blend {name}:{a}:{b}@{weight:g}: {name!r} has keys 0..{keys - 1}",
                    field="--blend",
                )
        c = np.zeros(keys)
        c[a] += 1.0 - weight
        c[b] += weight
        return c
    if track is not None:
        return key_coefficients(keys, track.position(0.0 if time is None else time))
    return key_coefficients(keys, 0.0)


def check_blend_names(scene: Scene, blend: Blend | None) -> None:
    """Every object an explicit blend names exists and has blend keys."""
    for name in blend or {}:
        try:
            obj = scene.lookup(name)
        except KeyError:
            raise InputError(
                f"--blend names {name!r}, which is not an object", field="--blend", file=scene.file
            ) from None
        if not obj.blend:
            raise InputError(
                f"--blend names {name!r}, which has no blend keys", field="--blend", file=scene.file
            )


def material_weight(obj: SceneObject, index: int, coefficients: np.ndarray | None) -> float:
    """The weight of ``obj``'s set of PRT ``index``: its key's coefficient, 1 in no key."""
    if coefficients is None:
        return 1.0
    for k, key in enumerate(obj.blend):
        if index in key:
            return float(coefficients[k])
    return 1.0


def blended_mesh(obj: SceneObject, coefficients: np.ndarray | None) -> MeshData:
    """The mesh ``obj`` is drawn with: its rest mesh, or, where every key's receivers share one
    bind frame, the keys' posed positions blended by ``coefficients`` (normals recomputed)."""
    if coefficients is None or obj.animation is None:
        return obj.mesh
    frames = []
    for key in obj.blend:
        bound = {m.bind_frame for m in obj.shader.receivers if m.index in key}
        if len(bound) != 1 or None in bound:
            return obj.mesh
        frames.append(bound.pop())
    positions = sum(
        c * obj.animation.frame_mesh(f).vertices for c, f in zip(coefficients, frames, strict=True)
    )
    return dataclasses.replace(
        obj.mesh, vertices=positions, normals=vertex_normals(positions, obj.mesh.faces)
    )
