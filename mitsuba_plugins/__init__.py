"""Mitsuba plugins written in Python for sushi-prt.

Each plugin module sets sushi-prt's variant (:func:`sushi_prt.base.backend.mitsuba`) when it is
imported and registers its plugin in one line at its bottom, as Mitsuba's own Python plugins do;
a stage that loads a plugin imports its module first.

Plugins:

- ``prt_transfer`` (integrator, :mod:`mitsuba_plugins.prt_transfer`): the transfer simulation
  (the occluded part of each point's SH transfer, and bounce gathers).
- ``sh_emitter`` (emitter, :mod:`mitsuba_plugins.sh_emitter`): distant lighting whose radiance is
  the SH reconstruction of given RGB coefficients (evaluated in the kernel, importance-sampled
  from a table); :func:`mitsuba_plugins.sh_emitter.sh_emitter_dict` builds its scene entry.

They depend on :mod:`sushi_prt.base` and :mod:`sushi_prt.sh` only.
"""
