"""The SSS boundary's mirror term with its rays traced (sushi_prt.validate.baked): against
numpy ray-plane intersections and the plane's own baked values."""

from __future__ import annotations

import numpy as np
from conftest import grid_plane, hard_edged_box, icosphere
from tolerances import MIRROR as TOL

import sushi_prt
from sushi_prt.config.scene import Camera
from sushi_prt.sh.transfer import diffuse_transmittance, exit_radiance, set_albedo_at_runtime
from sushi_prt.validate.baked import MIRROR_SOURCES, boundary_mirror

ETA = 1.3
PLANE_SIZE, PLANE_CELLS, PLANE_ALBEDO = 8.0, 8, 0.5
CENTRE = np.array([0.0, 0.8, 0.0])  # the ball's centre: radius 0.6, 0.2 above the plane
EYE = np.array([0.0, 1.5, 4.0])
ORIGIN_LIFT = 2.0**-15  # mitsuba_plugins.prt_transfer.ORIGIN_OFFSET: the rays' documented lift
SKY = np.zeros((3, 9))
SKY[:, 0] = np.sqrt(4.0 * np.pi)  # L ≡ 1 (Y_00 = 1/√(4π))


def ball_on_plane(plane: str) -> sushi_prt.Scene:
    """A 12 mm skin1 ball 2 mm above a plane (``plane``: its shader line)."""
    scene = sushi_prt.Scene("mirror", mm_per_unit=10.0)
    header = "PrtReceiver0 SHOrder(3) Rays(64) Spectral(1) SSS(1) SSSMaterial(skin1)"
    scene.add_object("ball", mesh=icosphere(3, 0.6, tuple(CENTRE)), shader=header)
    scene.add_object("plane", mesh=grid_plane(PLANE_SIZE, PLANE_CELLS), shader=plane)
    scene.add_light_group("sky", [0], [_constant_sky()])
    scene.camera = Camera(origin=tuple(EYE), target=(0, 0.4, 0), fov=35.0, resolution=(16, 12))
    return scene


def _constant_sky() -> dict:
    return {"type": "hemisphere", "direction": [0, 1, 0], "top": [1, 1, 1], "bottom": [1, 1, 1]}


def _fresnel_reflectance(cos_i: np.ndarray, eta: float) -> np.ndarray:
    """Unpolarised dielectric Fresnel reflectance from outside (Snell and the two amplitudes)."""
    cos_t = np.sqrt(1.0 - (1.0 - cos_i**2) / eta**2)
    r_s = (cos_i - eta * cos_t) / (cos_i + eta * cos_t)
    r_p = (eta * cos_i - cos_t) / (eta * cos_i + cos_t)
    return 0.5 * (r_s**2 + r_p**2)


def _ball_points(centre=CENTRE, eye=EYE):
    """The ball's vertices seen from ``eye`` (n·ω_o >= 0.05): points, normals, views, and the
    mirror rays' origins (lifted as documented) and directions."""
    vertices, _ = icosphere(3, 0.6, tuple(centre))
    normals = (vertices - centre) / np.linalg.norm(vertices - centre, axis=1, keepdims=True)
    view = vertices - eye
    view /= np.linalg.norm(view, axis=1, keepdims=True)
    cos_out = -np.sum(normals * view, axis=1)
    keep = cos_out >= 0.05
    points, normals, view, cos_out = vertices[keep], normals[keep], view[keep], cos_out[keep]
    mirrored = view + 2.0 * cos_out[:, None] * normals
    origins = points + normals * (ORIGIN_LIFT * np.abs(points).max(axis=1))[:, None]
    return points, normals, view, cos_out, origins, mirrored


def _plane_hits(origins, directions, height=0.0, size=PLANE_SIZE):
    """numpy ray-plane (y = ``height``) intersection within the square of side ``size``: hit
    point, distance, and the masks of rays that surely hit, surely miss (away from the square's
    edge by ``edge``)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(directions[:, 1] < 0, (height - origins[:, 1]) / directions[:, 1], np.inf)
    point = origins + np.where(np.isfinite(t), t, 0.0)[:, None] * directions
    reach = np.where(np.isfinite(t), np.abs(point[:, [0, 2]]).max(axis=1), np.inf)
    edge = TOL["edge"] * size
    return point, t, reach < size / 2 - edge, reach > size / 2 + edge


def _grid_interpolate(values, points, size=PLANE_SIZE, n=PLANE_CELLS) -> np.ndarray:
    """Per-vertex ``values (V, K)`` of ``grid_plane(size, n)`` (its first (n+1)² vertices)
    interpolated at ``points (N, 3)`` on it, linearly over the triangles (a, d, c) and (a, c, b)
    of each cell."""
    s = (points[:, [0, 2]] + size / 2) / size * n  # cell coordinates
    i, j = (np.clip(np.floor(s[:, k]).astype(int), 0, n - 1) for k in range(2))
    u, v = s[:, 0] - i, s[:, 1] - j

    def vertex(ii, jj):
        return values[ii * (n + 1) + jj]

    a, b, c, d = vertex(i, j), vertex(i + 1, j), vertex(i + 1, j + 1), vertex(i, j + 1)
    upper = (v >= u)[:, None]  # triangle (a, d, c)
    first = (1 - v)[:, None] * a + (v - u)[:, None] * d + u[:, None] * c
    second = (1 - u)[:, None] * a + v[:, None] * c + (u - v)[:, None] * b
    return np.where(upper, first, second)


def test_mirror_rays_see_the_sky_or_the_plane_baked_radiance():
    scene = ball_on_plane(f"PrtReceiver0 SHOrder(3) Rays(64) DiffuseCoef({PLANE_ALBEDO})")
    result = sushi_prt.bake(scene)
    points, normals, view, cos_out, origins, mirrored = _ball_points()
    term = boundary_mirror(scene, 0, result.sets, SKY, points, normals, view, ETA)

    reflect = _fresnel_reflectance(cos_out, ETA)
    np.testing.assert_allclose(term.fresnel, 1.0 - reflect, atol=TOL["fresnel"])
    hit_point, distance, on_plane, off_plane = _plane_hits(origins, mirrored)
    assert on_plane.sum() > 20 and off_plane.sum() > 20, (on_plane.sum(), off_plane.sum())

    # sky rows: (1 − F_t) L with L ≡ 1
    sky = term.source == MIRROR_SOURCES.index("sky")
    assert np.array_equal(sky[on_plane | off_plane], off_plane[on_plane | off_plane])
    np.testing.assert_allclose(
        term.radiance[off_plane], np.repeat(reflect[off_plane, None], 3, 1), atol=TOL["sky"]
    )

    # plane rows: (1 − F_t) × the plane's own baked ρ (L·T), interpolated here at the numpy hit
    plane_set = result.sets[("plane", 0)]
    assert set_albedo_at_runtime(plane_set.meta["settings"])  # mono opaque: ρ at run time
    baked = PLANE_ALBEDO * exit_radiance(plane_set.transfer, SKY)  # (V, 3)
    near = on_plane & (distance <= TOL["max_distance"])
    expected = reflect[near, None] * _grid_interpolate(baked, hit_point[near])
    assert np.all(term.source[on_plane] == MIRROR_SOURCES.index("receivers"))
    worst = np.abs(term.radiance[near] - expected).max()
    assert worst <= TOL["plane"], (worst, term.radiance[near][:3], expected[:3])
    # the plane under the ball is shadowed: its value differs from the sky's by far more
    assert np.abs(expected - reflect[near, None]).max() > 10 * TOL["plane"]
    counts = term.counts
    assert sum(counts.values()) == len(points) and counts["blockers"] == counts["unbaked"] == 0


def test_mirror_rays_on_an_sss_receiver_see_its_exit_times_the_mean_fresnel():
    # the ball above an SSS cube (hard-edged, 40 mm skin1): its top face is grid_plane(4, 4)
    # at y = 4, its first 25 vertices; mirror rays that hit it see L·T × mean F_t there
    size, cells = 4.0, 4
    centre, eye = np.array([0.0, size + 0.8, 0.0]), np.array([0.0, size + 1.5, 4.0])
    scene = sushi_prt.Scene("mirror", mm_per_unit=10.0)
    header = "PrtReceiver0 SHOrder(3) Rays(64) Spectral(1) SSS(1) SSSMaterial(skin1)"
    scene.add_object("ball", mesh=icosphere(3, 0.6, tuple(centre)), shader=header)
    scene.add_object("cube", mesh=hard_edged_box(size, cells), shader=header)
    scene.add_light_group("sky", [0], [_constant_sky()])
    result = sushi_prt.bake(scene)
    points, normals, view, cos_out, origins, mirrored = _ball_points(centre, eye)
    term = boundary_mirror(scene, 0, result.sets, SKY, points, normals, view, ETA)
    hit_point, distance, on_top, _ = _plane_hits(origins, mirrored, size, size)
    near = on_top & (distance <= TOL["max_distance"])
    assert near.sum() > 20, near.sum()
    assert np.all(term.source[on_top] == MIRROR_SOURCES.index("receivers"))
    cube_set = result.sets[("cube", 0)]
    assert not set_albedo_at_runtime(cube_set.meta["settings"])  # SSS: ρ inside the transfer
    baked = exit_radiance(cube_set.transfer, SKY)[: (cells + 1) ** 2]  # the top face's vertices
    reflect = _fresnel_reflectance(cos_out[near], ETA)[:, None]
    mean_ft = diffuse_transmittance(ETA)
    expected = reflect * mean_ft * _grid_interpolate(baked, hit_point[near], size, cells)
    worst = np.abs(term.radiance[near] - expected).max()
    assert worst <= TOL["plane"], (worst, term.radiance[near][:3], expected[:3])
    # without the mean F_t factor (≈ 0.9 at η = 1.3) it would be off by far more
    assert np.abs((1.0 - mean_ft) * expected).max() > 10 * TOL["plane"]


def test_mirror_rays_on_a_blocker_give_zero_and_are_counted():
    scene = ball_on_plane("PrtBlocker0 DiffuseCoef(0.5)")
    result = sushi_prt.bake(scene)
    points, normals, view, cos_out, origins, mirrored = _ball_points()
    term = boundary_mirror(scene, 0, result.sets, SKY, points, normals, view, ETA)
    _, _, on_plane, off_plane = _plane_hits(origins, mirrored)
    blocked = term.source == MIRROR_SOURCES.index("blockers")
    assert np.all(blocked[on_plane]) and not np.any(blocked[off_plane])
    assert np.all(term.radiance[blocked] == 0.0)
    counts = term.counts
    assert on_plane.sum() <= counts["blockers"] <= len(points) - off_plane.sum(), counts
    assert counts["sky"] + counts["blockers"] == len(points) and counts["receivers"] == 0


def test_report_baked_image_counts_every_sss_pixel():
    from sushi_prt.validate.pixels import primary_hits
    from sushi_prt.validate.report import _baked_image

    scene = ball_on_plane("PrtBlocker0 DiffuseCoef(0.5)")
    result = sushi_prt.bake(scene)
    hits = primary_hits(scene, 0, scene.camera)
    image, counts = _baked_image(scene, result, 0, SKY, scene.camera, hits)
    assert sum(counts.values()) == int((hits.member == 0).sum()) > 0
    assert counts["blockers"] > 0 and counts["sky"] > 0, counts
    assert np.isfinite(image).all()


def test_boundary_mirror_with_no_points():
    scene = ball_on_plane("PrtBlocker0")
    empty = np.zeros((0, 3))
    term = boundary_mirror(scene, 0, {}, SKY, empty, empty, empty, ETA)
    assert term.radiance.shape == (0, 3)
    assert term.counts == dict.fromkeys(MIRROR_SOURCES, 0)
