"""Scene-file lights: the ``[[light_group.light]]`` tables, checked and projected into SH.

Each table has a ``type`` (``directional``, ``sphere``, ``cone``, ``hemisphere``, ``environment``)
and the keys of :data:`LIGHT_SCHEMAS`; :func:`light_from_dict` validates it (errors name the key,
with a suggestion for misspellings) and projects it with the SH maths of :mod:`sushi_prt.sh.lights`.

Public names: :data:`LIGHT_SCHEMAS`, :class:`Light`, :func:`light_from_dict`.
"""

from __future__ import annotations

import difflib
import math
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..base.errors import InputError, SceneError
from ..sh.basis import check_order
from ..sh.lights import (
    cone_light,
    directional_light,
    environment_light,
    hemisphere_light,
    sphere_light,
)

__all__ = ["LIGHT_SCHEMAS", "Light", "light_from_dict"]


@dataclass(frozen=True)
class _Schema:
    required: tuple[str, ...]
    optional: Mapping[str, Any]


LIGHT_SCHEMAS: Mapping[str, _Schema] = {
    "directional": _Schema(("direction", "colour"), {"intensity": 1.0, "name": None}),
    "sphere": _Schema(("position", "radius", "colour"), {"intensity": 1.0, "name": None}),
    "cone": _Schema(("direction", "half_angle_deg", "colour"), {"intensity": 1.0, "name": None}),
    "hemisphere": _Schema(
        ("direction", "top", "bottom"), {"intensity": 1.0, "d3dx_compatible": False, "name": None}
    ),
    "environment": _Schema(("file",), {"intensity": 1.0, "name": None}),
}
"""Keys of each light table (besides ``type``): required ones, and optional ones with defaults."""


@dataclass(frozen=True)
class Light:
    """One light of a scene, projected: ``coeffs (3, order**2)`` radiance SH.

    ``kind`` is the table's ``type``; ``params`` the validated keys with defaults filled in
    (``environment``'s ``file`` resolved against the scene folder); ``name`` the optional
    ``name`` key.
    """

    kind: str
    order: int
    coeffs: NDArray[np.float64] = field(repr=False)
    params: Mapping[str, Any] = field(default_factory=dict)
    name: str | None = None


def light_from_dict(
    table: Mapping[str, Any], order: int, base_dir: str | os.PathLike | None = None
) -> Light:
    """Build a :class:`Light` from a scene-file table, e.g.
    ``{type = "directional", direction = [0, 1, 0], colour = [1, 1, 1], intensity = 2.0}``.

    Types and keys are those of :data:`LIGHT_SCHEMAS`; ``half_angle_deg`` is in degrees,
    colours are 3 non-negative numbers (or one, for grey) and are multiplied by ``intensity``;
    ``file`` is relative to ``base_dir`` (default: the working folder). Raises
    :class:`SceneError` with ``field`` set to the offending key (and the nearest valid key or
    type as ``suggestion``) for an unknown type, a missing, unknown or ill-typed key, or a
    value the light cannot take; the scene loader adds file and line.
    """
    order = check_order(order)
    if not isinstance(table, Mapping):
        raise SceneError(f"a light must be a table, got {type(table).__name__}")
    if "type" not in table:
        raise SceneError(
            "light has no 'type'", field="type", expected=f"one of {sorted(LIGHT_SCHEMAS)}"
        )
    kind = table["type"]
    if not isinstance(kind, str) or kind not in LIGHT_SCHEMAS:
        raise SceneError(
            f"unknown light type {kind!r}",
            field="type",
            expected=f"one of {sorted(LIGHT_SCHEMAS)}",
            suggestion=_nearest(str(kind), LIGHT_SCHEMAS),
        )
    schema = LIGHT_SCHEMAS[kind]
    allowed = ("type", *schema.required, *schema.optional)
    for key in table:
        if key not in allowed:
            raise SceneError(
                f"unknown key {key!r} for a {kind} light",
                field=str(key),
                expected=f"one of {sorted(allowed)}",
                suggestion=_nearest(str(key), allowed),
            )
    for key in schema.required:
        if key not in table:
            raise SceneError(f"a {kind} light needs {key!r}", field=key)
    params = {**schema.optional, **{k: v for k, v in table.items() if k != "type"}}

    intensity = _number(params, "intensity", minimum=0.0)
    name = params["name"]
    if name is not None and not isinstance(name, str):
        raise SceneError(f"name must be a string, got {name!r}", field="name")

    try:
        if kind == "directional":
            coeffs = directional_light(
                _vector(params, "direction"), _colour(params, "colour") * intensity, order
            )
        elif kind == "sphere":
            coeffs = sphere_light(
                _vector(params, "position", nonzero=False),
                _number(params, "radius", minimum=0.0, strict=True),
                _colour(params, "colour") * intensity,
                order,
            )
        elif kind == "cone":
            degrees_ = _number(params, "half_angle_deg", minimum=0.0, strict=True)
            if degrees_ > 180.0:
                raise SceneError(
                    f"half_angle_deg must be in (0, 180], got {degrees_!r}", field="half_angle_deg"
                )
            coeffs = cone_light(
                _vector(params, "direction"),
                math.radians(degrees_),
                _colour(params, "colour") * intensity,
                order,
            )
        elif kind == "hemisphere":
            flag = params["d3dx_compatible"]
            if not isinstance(flag, bool):
                raise SceneError(
                    f"d3dx_compatible must be true or false, got {flag!r}", field="d3dx_compatible"
                )
            coeffs = hemisphere_light(
                _vector(params, "direction"),
                _colour(params, "top") * intensity,
                _colour(params, "bottom") * intensity,
                order,
                d3dx_compatible=flag,
            )
        else:  # environment
            file = params["file"]
            if not isinstance(file, str | os.PathLike):
                raise SceneError(f"file must be a path string, got {file!r}", field="file")
            path = Path(file)
            if not path.is_absolute() and base_dir is not None:
                path = Path(base_dir) / path
            params["file"] = str(path)
            try:
                coeffs = environment_light(path, order, intensity)
            except InputError as exc:
                raise SceneError(exc.message, field="file", expected=exc.expected) from exc
    except SceneError:
        raise
    except ValueError as exc:
        raise SceneError(str(exc), field=_field_of(kind)) from exc
    return Light(kind=kind, order=order, coeffs=coeffs, params=params, name=name)


def _nearest(word: str, options: Iterable[str]) -> str | None:
    match = difflib.get_close_matches(word, list(options), n=1, cutoff=0.5)
    return match[0] if match else None


def _is_number(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def _number(params: Mapping[str, Any], key: str, minimum: float, strict: bool = False) -> float:
    x = params[key]
    if not _is_number(x) or x < minimum or (strict and x == minimum):
        bound = f"> {minimum:g}" if strict else f">= {minimum:g}"
        raise SceneError(f"{key} must be a finite number {bound}, got {x!r}", field=key)
    return float(x)


def _vector(params: Mapping[str, Any], key: str, nonzero: bool = True) -> NDArray[np.float64]:
    x = params[key]
    if not (isinstance(x, list | tuple) and len(x) == 3 and all(_is_number(c) for c in x)):
        raise SceneError(f"{key} must be 3 finite numbers, got {x!r}", field=key)
    v = np.asarray(x, dtype=np.float64)
    if nonzero and not np.any(v):
        raise SceneError(f"{key} must not be the zero vector", field=key)
    return v


def _colour(params: Mapping[str, Any], key: str) -> NDArray[np.float64]:
    x = params[key]
    if _is_number(x):
        x = [x, x, x]
    if not (isinstance(x, list | tuple) and len(x) == 3 and all(_is_number(c) for c in x)):
        raise SceneError(f"{key} must be 3 finite numbers (or one, for grey), got {x!r}", field=key)
    if any(c < 0 for c in x):
        raise SceneError(f"{key} must not be negative, got {x!r}", field=key)
    return np.asarray(x, dtype=np.float64)


def _field_of(kind: str) -> str:
    """The key a light function's ValueError is about (the geometry one)."""
    return {"sphere": "position", "cone": "half_angle_deg"}.get(kind, "direction")

