"""Validation: the bake against Mitsuba's own renderers, as images and reports.

Takes a scene, its lighting and a camera (and a bake), gives reference and PRT images with
their errors: :mod:`~.reference` renders with Mitsuba's path tracer under the same distant
lighting (the SH sky itself through :mod:`mitsuba_plugins.sh_emitter`), :mod:`~.pixels` computes
transfer at every pixel's primary hit, :mod:`~.volpath` is the volumetric reference for
subsurface scattering, and :mod:`~.report` writes the HTML/EXR/JSON report.
"""
