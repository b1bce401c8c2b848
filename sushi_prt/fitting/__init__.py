"""Fitting scattering coefficients to images by differentiating through the dipole.

Takes a scene, one SSS receiver and a target image (a file, or rendered by sushi-prt or by
``volpath``), gives fitted σs' and σa per channel with their errors and images:
:mod:`~.model` is the differentiable model (a Dr.Jit AD dipole kernel, Adam and
Levenberg–Marquardt), :mod:`~.scene` builds the problem from a scene (direct-pass irradiance,
scatter pairs, the camera's pixel map) and writes the results; :func:`~.scene.fit` does the
whole of it (``sushi_prt.fit``, ``sushi-prt fit``).
"""
