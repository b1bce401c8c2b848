"""Interreflection bounces against Mitsuba's path tracer under the same distant lighting.

A white floor next to a red box, lit by a constant sky and by a low-order SH sky given to both
sides as the same lat-long image. PRT exit radiance Σ L_i t_i with Bounces(n) must match the
path tracer with max_depth = n + 1 within its Monte Carlo noise plus the bake's own error.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from conftest import grid_plane
from tolerances import BOUNCES as TOL

import sushi_prt
from sushi_prt import sh
from sushi_prt.baking.plan import plan_simulation
from sushi_prt.validate.reference import path_traced_radiance

FLOOR_RHO = (0.8, 0.8, 0.8)
BOX_RHO = (0.8, 0.15, 0.1)


def box_scene(bounces: int, box_is_receiver: bool = False, rays: int = 1024) -> sushi_prt.Scene:
    scene = sushi_prt.Scene()
    v, f = grid_plane(4.0, 24)
    header = f"SHOrder(3) Rays({rays}) Bounces({bounces}) Spectral(1)"
    scene.add_object("floor", mesh=(v, f), shader=f"PrtReceiver0 {header} DiffuseCoef{FLOOR_RHO}")
    box = trimesh.creation.box((1.0, 1.0, 1.0))
    bv, bf = trimesh.remesh.subdivide_to_size(box.vertices, box.faces, 0.1)
    kind = f"PrtReceiver0 {header}" if box_is_receiver else "PrtBlocker0"
    scene.add_object("box", mesh=(bv + [0, 0.5, 0], bf), shader=f"{kind} DiffuseCoef{BOX_RHO}")
    return scene


def floor_points(scene, count, seed=0):
    """Interior floor vertices outside the box footprint (the path tracer's query points)."""
    floor = plan_simulation(scene, 0).members[0].sets["vertex"].samples
    x = floor.positions
    ok = (np.abs(x[:, [0, 2]]).max(axis=1) > 0.55) & (np.abs(x[:, [0, 2]]).max(axis=1) < 1.9)
    pick = np.random.default_rng(seed).choice(np.flatnonzero(ok), size=count, replace=False)
    return pick, x[pick], floor.normals[pick]


def compare(prt, ref, what):
    """PRT within k × the combined noise (the reference's standard error, the bake's measured
    seed spread) plus the bake's measured bias of the path tracer (tests/tolerances.py)."""
    bound = TOL["sigma"] * np.hypot(ref.stderr, TOL["bake_spread"]) + TOL["bake_bias"]
    err = np.abs(prt - ref.mean)
    worst = np.unravel_index(np.argmax(err - bound), err.shape)
    assert np.all(err <= bound), (
        f"{what}: point {worst[0]} channel {worst[1]}: PRT {prt[worst]:.4f} vs path tracer "
        f"{ref.mean[worst]:.4f} ± {ref.stderr[worst]:.4f} (bound {bound[worst]:.4f})"
    )


@pytest.mark.parametrize("bounces", [1, 2, 3])
def test_bounces_match_the_path_tracer_under_a_constant_sky(bounces):
    scene = box_scene(bounces)
    pick, points, normals = floor_points(scene, 8)
    transfer = sushi_prt.bake(scene).transfer("floor", 0)[pick]
    prt = transfer[:, :, 0] * np.sqrt(4 * np.pi)  # L ≡ 1: L_00 = √(4π)
    ref = path_traced_radiance(scene, 0, points, normals, max_depth=bounces + 1, spp=8192)
    compare(prt, ref, f"Bounces({bounces})")
    if bounces > 1:  # colour bleeding: red light off the box
        assert np.all(prt[:, 0] > prt[:, 1]), prt


def sh_sky(height=96, width=192):
    """A non-negative sky made of SH bands 0–1 (exactly order 2), as a lat-long image."""
    d = sh.latlong_directions(height, width)
    base = 1.0 + 0.6 * d[..., 1] + 0.3 * d[..., 0]
    return np.stack([base, 0.9 * base, 0.7 + 0.2 * d[..., 2]], axis=-1).astype(np.float32)


def test_bounce_matches_the_path_tracer_under_an_sh_sky():
    scene = box_scene(2, box_is_receiver=True)
    image = sh_sky()
    lighting = sh.project_latlong(image, 3)
    pick, points, normals = floor_points(scene, 8, seed=1)
    result = sushi_prt.bake(scene)
    from sushi_prt.sh.transfer import exit_radiance

    prt = exit_radiance(result.transfer("floor", 0)[pick], lighting)
    ref = path_traced_radiance(scene, 0, points, normals, environment=image, max_depth=3, spp=8192)
    compare(prt, ref, "Bounces(2) under an SH sky")
    assert ("box", 0) in result.sets and result.transfer("box", 0).shape[1] == 3


def test_more_bounces_add_light_and_blockers_stay_out_of_the_output():
    totals = []
    for bounces in (1, 2, 3):
        result = sushi_prt.bake(box_scene(bounces, rays=256))
        totals.append(float(result.transfer("floor", 0)[:, :, 0].sum()))
        assert set(result.sets) == {("floor", 0)}
        assert result.stats("floor", 0)["bounces"] == bounces
    assert totals[0] < totals[1] < totals[2], totals


def test_mono_receiver_in_a_spectral_simulation_gets_the_luminance():
    """A mono patch beside the red box: the simulation runs in RGB (the floor is spectral), and
    the patch stores the luminance (D3DX weights) of the RGB transfer that the same patch gets
    as a Spectral(1) receiver, on the very same rays (its own white albedo is applied at run
    time, so the two differ only by the channel reduction: float32 rounding)."""
    v, f = grid_plane(1.0, 4, y=0.001)

    def bake_with_patch(spectral: int) -> sushi_prt.BakeResult:
        scene = box_scene(2, rays=256)
        shader = f"PrtReceiver0 SHOrder(2) Rays(256) Bounces(2) Spectral({spectral})"
        scene.add_object("patch", mesh=(v + [1.2, 0, 1.2], f), shader=shader)
        return sushi_prt.bake(scene)

    mono, rgb = bake_with_patch(0), bake_with_patch(1)
    assert mono.transfer("patch", 0).shape == (len(v), 1, 4)
    assert rgb.transfer("patch", 0).shape == (len(v), 3, 4)
    assert mono.transfer("floor", 0).shape[1:] == (3, 9)
    colour = rgb.transfer("patch", 0)
    # the red box tints the bounced light: the channels differ, so the reduction is visible
    assert np.abs(colour[:, 0] - colour[:, 2]).max() > 1e-3
    expected = np.einsum("c,pck->pk", sh.transfer.LUMINANCE_WEIGHTS, colour)
    got = mono.transfer("patch", 0)[:, 0]
    err = float(np.abs(got - expected).max())
    assert err <= TOL["mono_luminance"] * np.abs(expected).max(), (
        f"mono patch vs luminance of the spectral patch: max abs {err:.3g}, "
        f"largest coefficient {np.abs(expected).max():.3g}"
    )


@pytest.mark.slow
@pytest.mark.parametrize("bounces", [2, 3])
def test_bounces_match_the_path_tracer_extended(bounces):
    scene = box_scene(bounces, box_is_receiver=True, rays=4096)
    pick, points, normals = floor_points(scene, 48, seed=2)
    result = sushi_prt.bake(scene)
    prt = result.transfer("floor", 0)[pick][:, :, 0] * np.sqrt(4 * np.pi)
    ref = path_traced_radiance(scene, 0, points, normals, max_depth=bounces + 1, spp=65536)
    compare(prt, ref, f"Bounces({bounces}), extended")
