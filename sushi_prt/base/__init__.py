"""The base layer: what every stage stands on, knowing nothing of PRT.

Takes files and arrays, gives checked data: :mod:`~.errors` (located input errors),
:mod:`~.atomic` (write-then-rename), :mod:`~.backend` (the one place that picks the Dr.Jit/Mitsuba
variant), :mod:`~.mesh` (PLY/OBJ in file order, normals, convexity), :mod:`~.imageio` (EXR and
PNG), :mod:`~.materials` (Jensen et al.'s measured media and the boundary's Fresnel
transmittance) and :mod:`~.mitsuba_scene` (numpy meshes, rays and cameras as Mitsuba objects).
"""
