"""Relighting sums an object's transfer sets once each: a texel-target set and a vertex-target
set of the same object (issue 9, bug 1: the vertex part was added into the image and then once
more per vertex)."""

from __future__ import annotations

import numpy as np
from conftest import grid_plane

import sushi_prt
from sushi_prt.base.mesh import MeshData
from sushi_prt.runtime.relight import relight

# Closed form (D3DX normalisation, REFERENCE.md): a white unoccluded point facing a unit
# directional light has exit radiance exactly 1. What is left is float32 storage of the transfer
# and SH rounding: 1e-5 is ~100x float32's epsilon at 1.
CLOSED_FORM_TOL = 1e-5


def _plane(header: str):
    v, f = grid_plane(2.0, 4)
    uvs = np.stack([v[:, 0] / 2 + 0.5, 0.5 - v[:, 2] / 2], axis=1)
    scene = sushi_prt.Scene()
    scene.add_object(
        "plane", mesh=MeshData.from_arrays(v, f, uvs=uvs), shader=header, texel_resolution=8
    )
    sun = {"type": "directional", "direction": [0, 1, 0], "colour": [1.0, 1.0, 1.0]}
    black = dict(sun, colour=[0.0, 0.0, 0.0])
    return scene, sun, black, len(v)


def test_texel_set_and_vertex_set_of_one_object_are_each_counted_once():
    header = 'PrtReceiver0 SHOrder(2) TexTargets("tPlane0") PrtReceiver1 SHOrder(2)'
    scene, sun, black, count = _plane(header)
    scene.add_light_group("texels", [0], [black])  # the texel-target set sees no light
    scene.add_light_group("vertices", [1], [sun])  # the vertex-target set a unit sun overhead
    lit = relight(scene, sushi_prt.bake(scene))["plane"]
    for where, values in (("vertices", lit.vertex), ("image", lit.image.reshape(-1, 3))):
        error = float(np.abs(values - 1.0).max())
        assert error < CLOSED_FORM_TOL, (
            f"{where}: relit {values.min():.6f}..{values.max():.6f}, closed form 1.0"
        )
    assert lit.vertex.shape == (count, 3)


def test_the_texel_part_is_counted_once_at_the_vertices():
    header = 'PrtReceiver0 SHOrder(2) TexTargets("tPlane0") PrtReceiver1 SHOrder(2)'
    scene, sun, black, _ = _plane(header)
    scene.add_light_group("texels", [0], [sun])
    scene.add_light_group("vertices", [1], [black])
    lit = relight(scene, sushi_prt.bake(scene))["plane"]
    for where, values in (("vertices", lit.vertex), ("image", lit.image.reshape(-1, 3))):
        error = float(np.abs(values - 1.0).max())
        assert error < CLOSED_FORM_TOL, (
            f"{where}: relit {values.min():.6f}..{values.max():.6f}, closed form 1.0"
        )
