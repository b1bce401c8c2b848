"""The second pass and the run time: baked transfer in, runtime data and lit surfaces out.

Takes a scene and a :class:`~sushi_prt.baking.preprocess.BakeResult`. :mod:`~.export` writes
the runtime data (texel targets as EXR, per-vertex transfer resampled onto runtime meshes);
:mod:`~.relight` projects the light groups into SH and shades L·T per vertex and per texel
(relit PLYs, radiance maps and a Mitsuba-rendered preview).
"""
