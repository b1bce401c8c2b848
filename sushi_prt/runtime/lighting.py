"""Light groups in SH: the signal each PRT material is lit with at run time.

Each light group's lights (:mod:`sushi_prt.config.lights`) are projected into SH and summed into
one signal ``(3, order**2)`` per SH order, linear RGB radiance, index l² + l + m, windowed as the
group asks. Used by relight, the report, fitting and the glTF export (which stores the signals
next to the lights' parameters), so every consumer lights a set with the same numbers.

Run-time controls (relight's ``--rotate`` and ``--group``, the viewer's sliders): the lighting
rotated about the world's vertical axis, L'(ω) = L(R⁻¹ω) with R the rotation by ``degrees``
about +Y (counter-clockwise seen from above), i.e. L' = M(R) L per channel
(:func:`rotate_about_vertical`), each group scaled by a factor (0 turns it off)
(:func:`controlled_signal`), and the viewer's sun elevation: the group's directional lights
moved to an elevation above the horizontal plane, keeping their azimuth, and projected again
(:func:`with_sun_elevation`).

Public names: :func:`light_group_signals`, :func:`index_lighting`, :func:`rotate_about_vertical`,
:func:`controlled_signal`, :func:`with_sun_elevation`, :func:`check_group_names`,
:func:`check_group_scales`.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np

from ..base.errors import InputError
from ..config.lights import light_from_dict
from ..config.scene import LightGroup, Scene
from ..sh import lights as sh_lights
from ..sh import projection as sh_projection
from ..sh.orthogonal import orthogonal_matrix

__all__ = [
    "check_group_names",
    "check_group_scales",
    "controlled_signal",
    "index_lighting",
    "light_group_signals",
    "rotate_about_vertical",
    "with_sun_elevation",
]

log = logging.getLogger(__name__)


def light_group_signals(group: LightGroup, order: int) -> np.ndarray:
    """One SH signal ``(3, order**2)``: the sum of the group's lights, windowed as asked."""
    lights = [light_from_dict(x, order, base_dir=group.base_dir) for x in group.lights]
    signal = sh_lights.sum_lights(lights, order=order)
    if group.window == "hann":
        signal = sh_projection.apply_window(signal, sh_projection.hann_window(order))
    elif group.window == "dering":
        signal, cutoff = sh_projection.dering(signal)
        log.info("light group %r, order %d: deringing cutoff %.3g", group.name, order, cutoff)
    return signal


def rotate_about_vertical(signal: np.ndarray, degrees: float) -> np.ndarray:
    """``signal (C, n²)`` rotated by ``degrees`` about +Y: M(R) L per channel (module
    docstring); a direction d of the lighting moves to R d."""
    signal = np.asarray(signal, dtype=np.float64)
    if degrees == 0.0:
        return signal
    order = int(round(np.sqrt(signal.shape[-1])))
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    rotation = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    return signal @ orthogonal_matrix(rotation, order).T  # rows: (M(R) L)^T


def with_sun_elevation(group: LightGroup, degrees: float | None) -> LightGroup:
    """``group`` with each directional light's ``direction`` (towards the light) at
    ``degrees`` above the horizontal plane (y = 0), its azimuth kept: (cos e · h_x, sin e,
    cos e · h_z) with h the unit horizontal part (+z for a light straight overhead or below).
    Other lights are unchanged; None gives ``group`` itself."""
    if degrees is None:
        return group
    if not np.isfinite(degrees) or not -90.0 <= degrees <= 90.0:
        raise InputError(f"sun elevation {degrees!r} is not in [-90, 90] degrees")
    e = np.radians(float(degrees))
    lights = []
    for light in group.lights:
        if light.get("type") == "directional":
            d = np.asarray(light["direction"], dtype=np.float64)
            h = np.array([d[0], 0.0, d[2]])
            length = np.linalg.norm(h)
            h = h / length if length > 1e-12 else np.array([0.0, 0.0, 1.0])
            direction = [float(np.cos(e) * h[0]), float(np.sin(e)), float(np.cos(e) * h[2])]
            light = dict(light, direction=direction)
        lights.append(light)
    return dataclasses.replace(group, lights=tuple(lights))


def controlled_signal(
    group: LightGroup,
    order: int,
    rotate_deg: float = 0.0,
    scale: float = 1.0,
    sun_elevation_deg: float | None = None,
) -> np.ndarray:
    """The group's signal ``(3, order**2)`` with its directional lights at
    ``sun_elevation_deg`` (None: as given; :func:`with_sun_elevation`), scaled by ``scale``
    and rotated by ``rotate_deg`` about the vertical."""
    group = with_sun_elevation(group, sun_elevation_deg)
    return rotate_about_vertical(light_group_signals(group, order) * float(scale), rotate_deg)


def check_group_names(scene: Scene, names, field: str) -> None:
    """Every name in ``names`` is a light group of ``scene`` (a located InputError otherwise)."""
    known = [g.name for g in scene.light_groups]
    for name in names or ():
        if name not in known:
            raise InputError(
                f"no light group {name!r}",
                field=field,
                expected=", ".join(known) or "no light groups in the scene",
                file=scene.file,
            )


def check_group_scales(scene: Scene, scales: dict[str, float] | None) -> None:
    """Every group a scale names exists, and every scale is a finite number ≥ 0."""
    check_group_names(scene, scales or {}, "--group")
    for name, value in (scales or {}).items():
        if not (np.isfinite(value) and value >= 0):
            raise InputError(
                f"light group {name!r}: scale {value!r} is not a finite number >= 0",
                field="--group",
            )


def index_lighting(scene: Scene, index: int, order: int) -> np.ndarray:
    """The SH signal ``(3, order**2)`` of the light group that lights PRT material ``index``
    (a located :class:`~sushi_prt.base.errors.InputError` when none does)."""
    for group in scene.light_groups:
        if index in group.prt_indices:
            return light_group_signals(group, order)
    raise InputError(f"no light group lights PRT material {index}", file=scene.file)
