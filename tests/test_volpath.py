"""The volumetric path-traced reference for subsurface scattering
(:mod:`sushi_prt.validate.volpath`).

The medium set-up is checked independently of the dipole by the furnace test: a closed,
non-absorbing object under a constant sky of radiance 1 sends out radiance 1 at every point in
every direction, whatever its boundary and scattering (energy conservation). Then a thick skin1
slab is compared with the dipole's flat-slab prediction (a model comparison: loose bound), the
length scale is checked (the same slab in metres), the diffuse members and distant lights
against :mod:`sushi_prt.validate.reference`, and the input errors.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from conftest import grid_plane
from tolerances import VOLPATH as TOL

import sushi_prt
from sushi_prt import sh
from sushi_prt.base import materials
from sushi_prt.config.scene import Camera
from sushi_prt.sh.transfer import diffuse_transmittance
from sushi_prt.validate.pixels import primary_hits
from sushi_prt.validate.reference import SHSky, path_traced_image, path_traced_radiance
from sushi_prt.validate.volpath import dipole_slab_radiance, volpath_image, volpath_radiance

WHITE = materials.DipoleMaterial(np.array([2.0, 3.0, 5.0]), np.zeros(3), 1.5)  # σt > 1 per mm
SKIN = materials.material("skin1")
HEADER = "PrtReceiver0 SHOrder(3) Rays(64) Bounces(2) Spectral(1)"


def box_mesh(size, centre=(0.0, 0.0, 0.0)):
    """A closed box (outward faces) with its top at y = centre[1] + size[1] / 2."""
    box = trimesh.creation.box(size)
    return np.asarray(box.vertices) + centre, np.asarray(box.faces)


def slab_scene(unit: float = 1.0, mm_per_unit: float = 1.0) -> sushi_prt.Scene:
    """A 200 × 60 × 200 mm slab with its top face at y = 0, the vertices (mm) times ``unit``:
    thick and wide against skin1's diffusion lengths (0.7–3.7 mm)."""
    scene = sushi_prt.Scene(mm_per_unit=mm_per_unit)
    v, f = box_mesh((200.0, 60.0, 200.0), (0.0, -30.0, 0.0))
    scene.add_object("slab", mesh=(v * unit, f), shader=HEADER)
    return scene


def furnace_scene() -> sushi_prt.Scene:
    """A translucent 20 × 6 × 20 mm box next to a white diffuse box, both receivers."""
    scene = sushi_prt.Scene()
    scene.add_object("slab", mesh=box_mesh((20.0, 6.0, 20.0), (0.0, -3.0, 0.0)), shader=HEADER)
    white = box_mesh((8.0, 8.0, 8.0), (16.0, -2.0, 1.0))
    scene.add_object("white", mesh=white, shader=f"{HEADER} DiffuseCoef(1.0)")
    return scene


# a top-face point off the box's diagonal edge, a side-face point, the white box's top
FURNACE_POINTS = np.array([[1.3, 0.0, 2.1], [-10.0, -2.4, 3.3], [15.2, 2.0, 0.4]])
FURNACE_NORMALS = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def test_a_closed_non_absorbing_medium_passes_the_furnace_test():
    scene = furnace_scene()
    ref = volpath_radiance(
        scene,
        0,
        FURNACE_POINTS,
        FURNACE_NORMALS,
        subsurface={"slab": WHITE},
        mm_per_unit=1.0,
        spp=2048,
    )
    # paths that meet the diffuse box are noisy (its sampling), medium-only paths are exact
    err = np.abs(ref.mean - 1.0)
    bound = TOL["sigma"] * ref.stderr + TOL["furnace"]
    worst = np.unravel_index(np.argmax(err - bound), err.shape)
    assert np.all(err <= bound), (
        f"furnace: point {worst[0]} channel {worst[1]}: {ref.mean[worst]:.5f} "
        f"± {ref.stderr[worst]:.5f}, expected 1"
    )


def test_the_furnace_image_is_one_everywhere():
    camera = Camera(origin=(30.0, 25.0, 40.0), target=(0.0, -3.0, 0.0), resolution=(16, 12))
    image, stderr = volpath_image(
        furnace_scene(), 0, camera, subsurface={"slab": WHITE}, mm_per_unit=1.0, spp=32
    )
    assert image.shape == (12, 16, 3) and stderr.shape == (12, 16, 3)
    err = np.abs(image - 1.0)
    bound = TOL["sigma"] * stderr + TOL["furnace"]
    worst = np.argmax(err - bound)
    assert np.all(err <= bound), (
        f"furnace image: {image.flat[worst]:.5f} ± {stderr.flat[worst]:.5f}, expected 1"
    )


def slab_radiance(scene, spp=8192, seed=0, **kwargs):
    """Radiance along the normal near the centre of the slab's top face (off the diagonal)."""
    unit = kwargs.pop("unit", 1.0)
    point = np.array([[3.0, 0.0, 7.0]]) * unit
    return volpath_radiance(
        scene, 0, point, [[0.0, 1.0, 0.0]], subsurface={"slab": SKIN}, spp=spp, seed=seed, **kwargs
    )


def test_a_thick_slab_agrees_with_the_dipole_within_the_model_error():
    ref = slab_radiance(slab_scene())
    mirror = 1.0 - float(materials.fresnel_transmittance(1.0, SKIN.eta))  # F_r(η, 1) · L
    volpath = ref.mean[0] - mirror  # the subsurface part
    model = dipole_slab_radiance(SKIN)
    relative = (model - volpath) / volpath
    print(
        f"skin1 slab along the normal: volpath {volpath.round(4)} ± {ref.stderr[0].round(4)} "
        f"(+ mirror {mirror:.4f}), dipole {model.round(4)}, dipole/volpath - 1 = "
        f"{relative.round(4)}"
    )
    assert np.all(volpath > 0), f"volpath subsurface radiance {volpath}"
    assert np.all(np.abs(relative) < TOL["dipole"]), (
        f"dipole {model} vs volpath {volpath} ± {ref.stderr[0]}: relative {relative}"
    )


ABSORBER = materials.DipoleMaterial(np.full(3, 1e-9), np.array([0.2, 0.5, 1.5]), 1.5)


def beer_lambert(material: materials.DipoleMaterial, thickness_mm: float) -> np.ndarray:
    """Radiance seen along the normal of a non-scattering slab of ``thickness_mm`` with smooth
    faces under L ≡ 1: every path stays on the axis, so with R = F_r(η, 1) and τ = σa d the
    reflected and transmitted series sum to R + (1 − R)² (R e^{−2τ} + e^{−τ}) / (1 − R² e^{−2τ})."""
    r = 1.0 - float(materials.fresnel_transmittance(1.0, material.eta))
    t = np.exp(-material.sigma_t_prime * thickness_mm)
    return r + (1.0 - r) ** 2 * (r * t * t + t) / (1.0 - r * r * t * t)


@pytest.mark.parametrize(
    ("unit", "mm_per_unit", "given"),
    [
        (1.0, 1.0, "argument"),
        (1e-3, 1000.0, "argument"),
        (1e-3, 1000.0, "scene"),
        (0.1, 10.0, "scene"),
    ],
)
def test_extinction_follows_beer_lambert_in_any_length_unit(unit, mm_per_unit, given):
    # σa up to 1.5 per mm: above 1 per unit in millimetres (Mitsuba's RGB limit; see below)
    scene = sushi_prt.Scene(mm_per_unit=mm_per_unit if given == "scene" else 1.0)
    v, f = box_mesh((20.0, 2.0, 20.0), (0.0, -1.0, 0.0))
    scene.add_object("slab", mesh=(v * unit, f), shader=HEADER)
    scale = {"mm_per_unit": mm_per_unit} if given == "argument" else {}
    ref = volpath_radiance(
        scene,
        0,
        FURNACE_POINTS[:1] * unit,
        FURNACE_NORMALS[:1],
        subsurface={"slab": ABSORBER},
        spp=16384,
        **scale,
    )
    expected = beer_lambert(ABSORBER, 2.0)
    err = np.abs(ref.mean[0] - expected)
    assert np.all(err <= TOL["sigma"] * ref.stderr[0] + TOL["floor"]), (
        f"unit {unit} mm, mm_per_unit {mm_per_unit} ({given}): {ref.mean[0]} ± {ref.stderr[0]}, "
        f"Beer-Lambert with Fresnel {expected}"
    )


def test_mitsuba_rejects_rgb_extinction_above_one_hence_the_scale(mi):
    """Mitsuba's RGB ``sigma_t`` must lie in [0, 1]; volpath therefore passes the extinction
    as a ``scale`` times an RGB at most 1. Its effect is checked through the public API by
    :func:`test_extinction_follows_beer_lambert_in_any_length_unit` (σa 1.5 per unit in
    millimetres, 1500 per unit in metres) and the metres test below (skin1: σt' up to 1490 per
    metre)."""
    dense = {"type": "rgb", "value": [2.0, 1.0, 0.5]}
    with pytest.raises(RuntimeError, match="range"):
        mi.load_dict({"type": "homogeneous", "sigma_t": dense, "albedo": 0.5})
    unit = {"type": "rgb", "value": [1.0, 0.5, 0.25]}
    medium = mi.load_dict({"type": "homogeneous", "sigma_t": unit, "albedo": 0.5, "scale": 1490.0})
    assert mi.traverse(medium)["scale"] == pytest.approx(1490.0)


def test_the_same_slab_in_metres_gives_the_same_radiance():
    mm = slab_radiance(slab_scene(), spp=2048)
    metres = slab_radiance(slab_scene(1e-3), spp=2048, seed=1, unit=1e-3, mm_per_unit=1000.0)
    diff = np.abs(metres.mean - mm.mean)
    bound = TOL["sigma"] * np.hypot(metres.stderr, mm.stderr) + TOL["floor"]
    assert np.all(diff <= bound), (
        f"slab in metres {metres.mean} ± {metres.stderr} vs millimetres {mm.mean} ± {mm.stderr}"
    )


def diffuse_scene() -> sushi_prt.Scene:
    scene = sushi_prt.Scene()
    scene.add_object("floor", mesh=grid_plane(4.0, 8), shader=f"{HEADER} DiffuseCoef(0.8)")
    box = box_mesh((1.0, 1.0, 1.0), (0.0, 0.5, 0.0))
    scene.add_object("box", mesh=box, shader=f"{HEADER} DiffuseCoef(0.8, 0.15, 0.1)")
    return scene


def latlong_sky() -> np.ndarray:
    """A 16 × 32 lat-long image brighter towards its top rows, (16, 32, 3)."""
    rows = np.linspace(1.5, 0.5, 16)[:, None, None]
    return np.broadcast_to(rows * [1.0, 0.9, 0.7], (16, 32, 3)).astype(np.float32)


@pytest.mark.parametrize("kind", ["constant", "latlong", "sh"])
def test_diffuse_members_and_lights_match_the_path_tracer(kind):
    environment = {
        "constant": 1.0,
        "latlong": latlong_sky(),
        "sh": SHSky(sh.dering(sh.directional_light([0.3, 0.8, 0.5], [1.0, 0.8, 0.6], 3))[0]),
    }[kind]
    scene = diffuse_scene()
    points = np.array([[1.1, 0.0, 0.3], [-0.7, 0.0, -1.2], [0.1, 1.0, 0.2], [0.5, 0.3, 0.1]])
    normals = np.array([[0.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    args = dict(environment=environment, max_depth=3, spp=4096)
    ours = volpath_radiance(scene, 0, points, normals, subsurface={}, **args)
    theirs = path_traced_radiance(scene, 0, points, normals, seed=1, **args)
    diff = np.abs(ours.mean - theirs.mean)
    bound = TOL["sigma"] * np.hypot(ours.stderr, theirs.stderr) + TOL["floor"]
    worst = np.unravel_index(np.argmax(diff - bound), diff.shape)
    assert np.all(diff <= bound), (
        f"{kind}: point {worst[0]} channel {worst[1]}: volpath {ours.mean[worst]:.4f} "
        f"± {ours.stderr[worst]:.4f} vs path {theirs.mean[worst]:.4f} "
        f"± {theirs.stderr[worst]:.4f}"
    )


def test_the_image_lines_up_with_the_diffuse_path_traced_image():
    scene = diffuse_scene()
    camera = Camera(origin=(2.5, 2.0, 3.0), target=(0.0, 0.3, 0.0), fov=50.0, resolution=(24, 18))
    ours, ours_err = volpath_image(scene, 0, camera, subsurface={}, max_depth=3, spp=256)
    theirs, theirs_err = path_traced_image(scene, 0, camera, max_depth=3, spp=256, seed=1)
    diff = np.abs(ours - theirs)
    bound = TOL["sigma"] * np.hypot(ours_err, theirs_err) + TOL["floor"]
    assert np.mean(diff <= bound) > 0.99, (
        f"{np.mean(diff > bound):.3f} of pixel channels differ beyond {TOL['sigma']} σ; "
        f"worst {diff.max():.4f}"
    )


def test_black_blockers_only_occlude_as_in_a_bake_of_one_bounce():
    """With ``black_blockers`` a blocker reflects nothing: a pixel on it is exactly 0, and the
    receiver's image at an unbounded depth equals the path tracer's at one bounce
    (max_depth 2: sky and shadow, nothing reflected by the blocker), which is what a
    ``Bounces(1)`` bake computes and what the report compares an SSS index with."""
    scene = sushi_prt.Scene()
    scene.add_object("floor", mesh=grid_plane(4.0, 8), shader=f"{HEADER} DiffuseCoef(0.8)")
    box = box_mesh((1.0, 1.0, 1.0), (0.0, 0.5, 0.0))
    scene.add_object("box", mesh=box, shader="PrtBlocker0 DiffuseCoef(0.9)")
    camera = Camera(origin=(2.5, 2.0, 3.0), target=(0.0, 0.3, 0.0), fov=50.0, resolution=(24, 18))
    ours, ours_err = volpath_image(
        scene, 0, camera, subsurface={}, max_depth=-1, spp=256, black_blockers=True
    )
    theirs, theirs_err = path_traced_image(scene, 0, camera, max_depth=2, spp=256, seed=1)
    member = primary_hits(scene, 0, camera).member.reshape(18, 24)  # 0: floor, 1: the box
    on_box, on_floor = member == 1, member == 0
    assert on_box.sum() > 20 and on_floor.sum() > 100, (on_box.sum(), on_floor.sum())
    assert np.all(ours[on_box] == 0) and np.all(theirs[on_box] > 0), ours[on_box].max()
    diff = np.abs(ours - theirs)[on_floor]
    ours_err, theirs_err = ours_err[on_floor], theirs_err[on_floor]
    bound = TOL["sigma"] * np.hypot(ours_err, theirs_err) + TOL["floor"]
    assert np.mean(diff <= bound) > 0.99, (
        f"{np.mean(diff > bound):.3f} of pixel channels differ beyond {TOL['sigma']} σ; "
        f"worst {diff.max():.4f}"
    )


def test_the_diffuse_transmittance_quadrature():
    for eta in (1.3, 1.5):
        outside = diffuse_transmittance(eta)
        inside = diffuse_transmittance(1.0 / eta)  # from inside: total internal reflection
        assert abs(inside - outside / eta**2) <= TOL["quadrature"], (
            f"η = {eta}: from inside {inside:.10f}, from outside / η² {outside / eta**2:.10f}"
        )
        fit = materials.DipoleMaterial(np.ones(3), np.zeros(3), eta).f_dr
        assert abs((1.0 - inside) - fit) <= TOL["f_dr_fit"], (
            f"η = {eta}: internal F_dr {1.0 - inside:.4f} vs the fit {fit:.4f}"
        )
    assert diffuse_transmittance(1.0) == pytest.approx(1.0, abs=TOL["quadrature"])
    with pytest.raises(ValueError, match="eta"):
        diffuse_transmittance(0.0)


def test_the_dipole_slab_prediction_has_the_closed_form_limits():
    # no absorption: R_d,total = 1, so L_o = F_t(η, 1) (1 − F_dr,ext)
    white = dipole_slab_radiance(WHITE)
    expected = float(materials.fresnel_transmittance(1.0, 1.5)) * diffuse_transmittance(1.5)
    np.testing.assert_allclose(white, expected, rtol=1e-12)
    assert dipole_slab_radiance(SKIN, radiance=2.0) == pytest.approx(2 * dipole_slab_radiance(SKIN))


def bad_call(scene=None, points=FURNACE_POINTS[:1], normals=FURNACE_NORMALS[:1], **overrides):
    args = dict(subsurface={"slab": WHITE}, mm_per_unit=1.0, spp=4) | overrides
    return volpath_radiance(scene or furnace_scene(), 0, points, normals, **args)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"subsurface": {"marble": WHITE}}, "'marble' is not an object"),
        ({"subsurface": {"slab": "marble"}}, "must be a DipoleMaterial"),
        ({"subsurface": [("slab", WHITE)]}, "must map object names"),
        ({"mm_per_unit": 0.0}, "mm_per_unit must be finite and > 0"),
        ({"mm_per_unit": -1.0}, "mm_per_unit must be finite and > 0"),
        ({"mm_per_unit": float("nan")}, "mm_per_unit must be finite and > 0"),
        ({"spp": 0}, "spp must be an integer >= 1"),
        ({"max_depth": 0}, "max_depth must be -1"),
        ({"rr_depth": 0}, "rr_depth must be None"),
        ({"environment": -1.0}, "environment must be finite and >= 0"),
        ({"points": np.zeros((1, 2))}, "must both be \\(P, 3\\)"),
        ({"normals": np.zeros((1, 3))}, "normals must be non-zero"),
        ({"points": np.array([[1.3, -3.0, 2.1]])}, "not on a front surface"),
    ],
)
def test_bad_input_raises_a_clear_error(overrides, message):
    with pytest.raises(ValueError, match=message):
        bad_call(**overrides)


def test_a_translucent_object_must_be_a_member_and_face_outward():
    scene = furnace_scene()
    v, f = box_mesh((2.0, 2.0, 2.0), (40.0, 0.0, 0.0))
    scene.add_object("other", mesh=(v, f), shader="PrtReceiver1 SHOrder(3)")
    with pytest.raises(ValueError, match="'other' is not a member of PRT index 0"):
        bad_call(scene=scene, subsurface={"other": WHITE})
    inward = sushi_prt.Scene()
    v, f = box_mesh((20.0, 6.0, 20.0), (0.0, -3.0, 0.0))
    inward.add_object("slab", mesh=(v, f[:, ::-1]), shader=HEADER)
    with pytest.raises(ValueError, match="outward-facing"):
        bad_call(scene=inward)
