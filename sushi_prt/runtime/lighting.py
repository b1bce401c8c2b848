"""Light groups in SH: the signal each PRT material is lit with at run time.

Each light group's lights (:mod:`sushi_prt.config.lights`) are projected into SH and summed into
one signal ``(3, order**2)`` per SH order, linear RGB radiance, index l² + l + m, windowed as the
group asks. Used by relight, the report, fitting and the glTF export (which stores the signals
next to the lights' parameters), so every consumer lights a set with the same numbers.

Public names: :func:`light_group_signals`, :func:`index_lighting`.
"""

from __future__ import annotations

import logging

import numpy as np

from ..base.errors import InputError
from ..config.lights import light_from_dict
from ..config.scene import LightGroup, Scene
from ..sh import lights as sh_lights
from ..sh import projection as sh_projection

__all__ = ["index_lighting", "light_group_signals"]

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


def index_lighting(scene: Scene, index: int, order: int) -> np.ndarray:
    """The SH signal ``(3, order**2)`` of the light group that lights PRT material ``index``
    (a located :class:`~sushi_prt.base.errors.InputError` when none does)."""
    for group in scene.light_groups:
        if index in group.prt_indices:
            return light_group_signals(group, order)
    raise InputError(f"no light group lights PRT material {index}", file=scene.file)
