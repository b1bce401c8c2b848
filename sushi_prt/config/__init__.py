"""Configuration: what the artist wrote, parsed and checked.

Takes shader files and scene files (TOML) or a dict, gives a :class:`~.scene.Scene`: objects
with meshes, transforms and variables, each with its :class:`~.header.ShaderHeader` of PRT
materials (the header grammar: options, artist variables, located errors), light groups of
:mod:`~.lights` (scene-file lights projected into SH) and a camera.
"""
