"""Mitsuba plugins written in Python for sushi-prt.

:func:`register` registers every plugin with Mitsuba once the variant is set; it is called from
one place, :func:`sushi_prt.backend.mitsuba`.

Plugins:

- ``prt_transfer`` (integrator, :mod:`mitsuba_plugins.prt_transfer`): SH transfer of surface
  points against a scene, and display of baked per-vertex radiance through a camera.
- ``sh_emitter`` (emitter, :mod:`mitsuba_plugins.sh_emitter`): distant lighting whose radiance is
  the SH reconstruction of given RGB coefficients (evaluated in the kernel, importance-sampled
  from a table); :func:`mitsuba_plugins.sh_emitter.sh_emitter_dict` builds its scene entry.
"""

from __future__ import annotations

_REGISTERED = False


def register() -> None:
    """Register sushi-prt's plugins with Mitsuba (idempotent; the variant must be set)."""
    global _REGISTERED
    if _REGISTERED:
        return
    from . import prt_transfer, sh_emitter

    prt_transfer.register()
    sh_emitter.register()
    _REGISTERED = True
