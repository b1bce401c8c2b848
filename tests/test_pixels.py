"""Per-pixel PRT against a path-traced image of the same camera and the same distant lighting."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import grid_plane, hard_edged_box
from tolerances import PIXELS as TOL

import sushi_prt
from sushi_prt.config.scene import Camera
from sushi_prt.validate.pixels import render_pixels, trace_members
from sushi_prt.validate.reference import path_traced_image

CAMERA = Camera(origin=(2.5, 2.0, 3.0), target=(0.0, 0.3, 0.0), fov=50.0, resolution=(48, 36))


def scene_with(bounces: int) -> sushi_prt.Scene:
    scene = sushi_prt.Scene()
    header = f"SHOrder(3) Rays(1024) Bounces({bounces}) Spectral(1)"
    scene.add_object(
        "floor", mesh=grid_plane(4.0, 24), shader=f"PrtReceiver0 {header} DiffuseCoef(0.8)"
    )
    scene.add_object(
        "box", mesh=hard_edged_box(), shader=f"PrtReceiver0 {header} DiffuseCoef(0.8, 0.15, 0.1)"
    )
    return scene


@pytest.mark.parametrize("bounces", [1, 2, 3])
def test_per_pixel_prt_matches_the_path_traced_image(bounces):
    scene = scene_with(bounces)
    lighting = np.zeros((3, 9))
    lighting[:, 0] = np.sqrt(4 * np.pi)  # constant sky of radiance 1
    prt = render_pixels(scene, 0, lighting, CAMERA)
    ref, err = path_traced_image(scene, 0, CAMERA, max_depth=bounces + 1, spp=1024)
    v = prt.valid
    assert v.sum() > 0.5 * v.size
    scale = np.sqrt(np.mean(ref[v] ** 2))
    rmse = np.sqrt(np.mean((prt.radiance[v] - ref[v]) ** 2)) / scale
    noise = np.sqrt(np.mean(err[v] ** 2)) / scale
    assert rmse <= np.hypot(noise, TOL["bias"]), (
        f"Bounces({bounces}): relative RMSE {rmse:.4f} > hypot(reference noise {noise:.4f}, "
        f"{TOL['bias']:.4f})"
    )
    assert np.all(np.isfinite(prt.radiance))


def test_trace_members_weights_follow_the_mesh_faces_under_a_mirroring_transform():
    # a receiver drawn mirrored (det < 0: world_shape reverses the winding for the tracer); the
    # barycentric weights must still refer to mesh.faces' vertex order, so rebuilding the hit
    # point from them gives the numpy ray-plane hit (straight down onto y = 0)
    from sushi_prt.config.scene import world_shape

    vertices, faces = grid_plane(2.0, 3)
    scene = sushi_prt.Scene("mirrored")
    scene.add_object(
        "plane",
        mesh=(vertices + [0.3, 0.0, 0.1], faces),  # off-centre: the mirror image differs
        shader="PrtReceiver0 SHOrder(3) Rays(16)",
        transform=np.diag([-1.0, 1.0, 1.0, 1.0]),
    )
    xz = np.random.default_rng(1).uniform(-0.6, 0.6, (64, 2))
    origins = np.stack([xz[:, 0], np.ones(64), xz[:, 1]], axis=1)
    hits = trace_members(scene, 0, origins, np.tile([0.0, -1.0, 0.0], (64, 1)))
    assert np.all(hits.member == 0)
    obj = scene.objects["plane"]
    corners = world_shape(obj).vertices[obj.mesh.faces[hits.prim]]  # (N, 3, 3)
    rebuilt = np.einsum("nk,nkc->nc", hits.barycentric, corners)
    error = np.abs(rebuilt[:, [0, 2]] - xz).max()
    assert error <= TOL["hit_point"], error
