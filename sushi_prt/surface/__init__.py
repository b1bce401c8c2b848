"""Surface samples: where transfer is computed and stored.

Takes a scene object and one of its PRT materials (:mod:`sushi_prt.config`), gives
:class:`~.samples.SurfaceSamples` — world-space positions, normals, albedo and ray lifts of its
vertices, or of the texel centres of its UV layout (:mod:`~.texel`: rasterisation, dilation,
EXR target packing, xatlas unwrapping), with albedo and normal maps from :mod:`~.textures` —
and moves per-vertex data between meshes (:mod:`~.resample`).
"""
