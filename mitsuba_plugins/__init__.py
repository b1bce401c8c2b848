"""Mitsuba plugins written in Python for sushi-prt.

:func:`register` registers every plugin with Mitsuba once the variant is set; it is called from
one place, :func:`sushi_prt.backend.mitsuba`.

Plugins:

- ``prt_transfer`` (integrator, :mod:`mitsuba_plugins.prt_transfer`): SH transfer of surface
  points against a scene, and display of baked per-vertex radiance through a camera.
"""

from __future__ import annotations

_REGISTERED = False


def register() -> None:
    """Register sushi-prt's plugins with Mitsuba (idempotent; the variant must be set)."""
    global _REGISTERED
    if _REGISTERED:
        return
    from . import prt_transfer

    prt_transfer.register()
    _REGISTERED = True
