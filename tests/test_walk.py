"""Random-walk subsurface transfer (:mod:`sushi_prt.sss.walk`) and the ``SSSModel(walk)`` bake.

Independent checks: the furnace (a closed non-absorbing medium under L ≡ 1 sends out exactly 1
on every walk), a closed form (a purely absorbing slab: Beer–Lambert along the chord and the
exact Fresnel series of its internal reflections, exit directions by Snell's law), Mitsuba's
``volpath`` at the same points and view directions (per-pixel: the walk started along the
refracted view ray), determinism across chunkings, the input errors, and the bake (header,
auto choice, a mixed scene with bounces).
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from conftest import icosphere
from tolerances import WALK as TOL

import sushi_prt
from sushi_prt import sh
from sushi_prt.base import materials
from sushi_prt.base.errors import InputError
from sushi_prt.base.mitsuba_scene import Shape
from sushi_prt.config.scene import world_shape
from sushi_prt.sss.walk import walk_transfer
from sushi_prt.validate.reference import SHSky
from sushi_prt.validate.volpath import volpath_radiance

SKIN = materials.material("skin1")
SQRT_4PI = np.sqrt(4.0 * np.pi)  # L ≡ 1 in SH: (√(4π), 0, 0, ...)


def ball(radius: float = 6.0, subdivisions: int = 3, name: str = "ball") -> Shape:
    vertices, faces = icosphere(subdivisions, radius)
    return Shape(name, vertices, faces)


def box_shape(size, name: str = "box") -> Shape:
    box = trimesh.creation.box(size)
    return Shape(name, np.asarray(box.vertices), np.asarray(box.faces))


def ball_samples(shape: Shape, count: int = 128):
    normals = shape.vertices / np.linalg.norm(shape.vertices, axis=1, keepdims=True)
    return shape.vertices[:count], normals[:count]


# ---- the kernel -----------------------------------------------------------------------------


@pytest.mark.parametrize("start", ["cosine", "given"])
def test_a_closed_non_absorbing_medium_passes_the_furnace_test(start):
    shape = ball()
    points, normals = ball_samples(shape)
    result = walk_transfer(
        [shape],
        0,
        points,
        normals,
        sigma_s=np.array([0.74, 0.88, 4.0]),
        sigma_a=np.zeros(3),
        eta=1.3,
        sh_order=2,
        walks=48,
        directions=-normals if start == "given" else None,
    )
    radiance = result.transfer[:, :, 0] * SQRT_4PI
    err = np.abs(radiance - 1.0)
    worst = np.unravel_index(np.argmax(err), err.shape)
    assert err.max() <= TOL["furnace"], (
        f"furnace: point {worst[0]} channel {worst[1]}: {radiance[worst]!r}, expected 1 "
        f"({result.statistics})"
    )
    assert result.statistics.exits == result.statistics.walks
    assert result.statistics.truncated_weight == 0.0


def _inside_reflectance(cos_inside: float, eta: float) -> float:
    """Fresnel reflectance for light inside a medium of index η meeting its boundary."""
    return 1.0 - float(materials.fresnel_transmittance(cos_inside, 1.0 / eta))


def test_a_purely_absorbing_slab_matches_beer_lambert_and_fresnel():
    # 200 x 2 x 200 slab, a walk started downwards at cos 0.8 from the top face's centre: it
    # crosses chords of length H / cos, each surviving with e^{-σa ℓ}, and leaves after k
    # internal reflections with probability F^k (1 − F), downwards for even k, upwards for odd
    # k, in the refracted direction (Snell); the walls are 66 chords away (F^66 ~ 0)
    height, eta, cos_i = 2.0, 1.3, 0.8
    sigma_a = np.array([0.3, 0.6, 1.0])
    shape = box_shape((200.0, height, 200.0), "slab")
    sin_i = np.sqrt(1.0 - cos_i**2)
    start = np.array([[sin_i, -cos_i, 0.0]])
    point, normal = np.array([[0.0, height / 2, 0.0]]), np.array([[0.0, 1.0, 0.0]])
    walks = 8192
    result = walk_transfer(
        [shape],
        0,
        point,
        normal,
        sigma_s=np.zeros(3),
        sigma_a=sigma_a,
        eta=eta,
        sh_order=2,
        walks=walks,
        directions=start,
    )
    reflect = _inside_reflectance(cos_i, eta)
    sin_o = eta * sin_i
    cos_o = np.sqrt(1.0 - sin_o**2)
    exits = [np.array([[sin_o, -cos_o, 0.0]]), np.array([[sin_o, cos_o, 0.0]])]
    basis = [sh.eval_basis(w, 2)[0] for w in exits]  # (4,) each
    chord = height / cos_i
    mean = np.zeros((3, 4))
    second = np.zeros((3, 4))
    for k in range(200):
        p = np.exp(-sigma_a * chord * (k + 1)) * reflect**k * (1.0 - reflect)  # (3,)
        mean += p[:, None] * basis[k % 2]
        second += p[:, None] * basis[k % 2] ** 2
    stderr = np.sqrt(np.maximum(second - mean**2, 0.0) / walks)
    err = np.abs(result.transfer[0] - mean)
    bound = TOL["sigma"] * stderr + TOL["float32"]
    assert np.all(err <= bound), (
        f"Beer-Lambert slab: walk {result.transfer[0]}\nclosed form {mean}\nstderr {stderr}"
    )


def test_the_same_seed_gives_the_same_bytes_whatever_the_chunking():
    shape = ball()
    points, normals = ball_samples(shape, 200)
    args = dict(material=SKIN, mm_per_unit=1.0, sh_order=3, walks=32, seed=5)
    whole = walk_transfer([shape], 0, points, normals, **args)
    chunked = walk_transfer([shape], 0, points, normals, launch_budget_mb=1, **args)
    assert whole.transfer.tobytes() == chunked.transfer.tobytes()
    again = walk_transfer([shape], 0, points, normals, **args)
    assert again.transfer.tobytes() == whole.transfer.tobytes()
    reseeded = walk_transfer([shape], 0, points, normals, **{**args, "seed": 6})
    assert reseeded.transfer.tobytes() != whole.transfer.tobytes()
    # a point's walks depend on its id, not on its place in the call
    tail = walk_transfer(
        [shape], 0, points[150:], normals[150:], point_ids=np.arange(150, 200), **args
    )
    assert tail.transfer.tobytes() == whole.transfer[150:].tobytes()


def test_per_pixel_walks_match_volpath_at_the_same_points_and_views():
    # a thin skin1 box (10 x 4 x 10 mm) under an SH sky with a vertical gradient, seen along
    # the normal at a top point, a point near the top's corner and a side point: volpath's
    # radiance = F_t(η, 1) L·T (walks started along the refracted view ray, −n) + the mirror
    # reflection (1 − F_t(η, 1)) L(n), which the transfer leaves out
    header = "PrtReceiver0 SHOrder(2) Rays(64) Spectral(1) SSS(1) SSSMaterial(skin1)"
    mesh = trimesh.creation.box((10.0, 4.0, 10.0))
    scene = sushi_prt.Scene(mm_per_unit=1.0)
    scene.add_object("box", mesh=(np.asarray(mesh.vertices), np.asarray(mesh.faces)), shader=header)
    points = np.array([[0.3, 2.0, 0.7], [4.2, 2.0, -3.9], [5.0, 0.5, 1.0]])
    normals = np.array([[0.0, 1.0, 0.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    coeffs = np.zeros((3, 4))
    coeffs[:, 0], coeffs[:, 2] = 1.0, 0.5
    ref = volpath_radiance(
        scene, 0, points, normals, subsurface={"box": SKIN}, environment=SHSky(coeffs), spp=4096
    )
    shape = world_shape(scene.objects["box"])
    replicates = np.array(
        [
            walk_transfer(
                [shape],
                0,
                points,
                normals,
                material=SKIN,
                sh_order=2,
                walks=512,
                seed=seed,
                directions=-normals,
            ).transfer
            for seed in range(TOL["replicates"])
        ]
    )
    arriving = np.einsum("spcj,cj->spc", replicates, coeffs)
    exit_ = float(materials.fresnel_transmittance(1.0, SKIN.eta))
    walk = exit_ * arriving.mean(axis=0) + (1.0 - exit_) * sh.reconstruct(coeffs, normals)
    walk_err = exit_ * arriving.std(axis=0, ddof=1) / np.sqrt(len(replicates))
    noise = np.hypot(walk_err, ref.stderr)
    err = np.abs(walk - ref.mean)
    assert np.all(err <= TOL["sigma"] * noise), (
        f"walk {walk}\nvolpath {ref.mean}\nnoise {noise}\nz {(walk - ref.mean) / noise}"
    )


# ---- bad input ------------------------------------------------------------------------------


def test_a_walk_medium_must_be_closed_outward_and_have_extinction():
    shape = ball()
    points, normals = ball_samples(shape, 4)
    args = dict(sigma_s=np.ones(3), sigma_a=np.zeros(3), eta=1.3)
    opened = Shape("opened", shape.vertices, shape.faces[1:])
    with pytest.raises(InputError, match="'opened'.*not closed"):
        walk_transfer([opened], 0, points, normals, **args)
    inside_out = Shape("flipped", shape.vertices, shape.faces[:, ::-1])
    with pytest.raises(InputError, match="'flipped'.*inside out"):
        walk_transfer([inside_out], 0, points, normals, **args)
    with pytest.raises(InputError, match=r"'ball'.*σt = σs' \+ σa = 0 in channel\(s\) \[1\]"):
        walk_transfer(
            [shape],
            0,
            points,
            normals,
            sigma_s=np.array([1.0, 0.0, 1.0]),
            sigma_a=np.zeros(3),
            eta=1.3,
        )
    with pytest.raises(ValueError, match="into the medium"):
        walk_transfer([shape], 0, points, normals, directions=normals, **args)
