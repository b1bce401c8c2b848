"""The WebGL viewer in headless Chromium against the Python run time.

A small scene is baked with the Python API and exported (``scene.glb``): a per-vertex floor lit
by two light groups (outdoor and indoor, PRT materials 0 and 1), a CPCA-compressed ball that
shadows it, a per-texel wall, and a "statue" blended between two material keys. The page
(``sushi_prt/viewer/static``) is served by :func:`sushi_prt.viewer.server.serve` and driven by
Playwright (:class:`sushi_prt.viewer.snapshot.ViewerSession`); its linear image is compared with
:func:`sushi_prt.runtime.relight.relight` rendered by
:func:`~sushi_prt.runtime.relight.render_preview` through the same camera, over the pixels both
cover, eroded by one pixel (silhouette edges excluded), and its SH rotation with
:func:`sushi_prt.sh.basis.rotation_matrix`.

Chromium is Debian's ``chromium`` and the driver Playwright's Python package, both installed by
``scripts/setup.sh``; without them, or without a WebGL2 context, these tests fail with a message
saying what to install — they never skip.
"""

from __future__ import annotations

import copy
import dataclasses
import os
import shutil
import socket
from pathlib import Path

import numpy as np
import pytest
from conftest import grid_plane, icosphere
from tolerances import VIEWER as TOL

import sushi_prt
from sushi_prt.base.errors import InputError, SetupError, SushiPrtError
from sushi_prt.base.mesh import MeshData
from sushi_prt.cli import main
from sushi_prt.config.scene import Camera
from sushi_prt.runtime.export import export
from sushi_prt.runtime.lighting import with_sun_elevation
from sushi_prt.runtime.relight import relight, render_preview
from sushi_prt.sh.basis import rotation_matrix
from sushi_prt.viewer import server as viewer_server
from sushi_prt.viewer.snapshot import INSTALL, ViewerSession, camera_state, chromium_path

ROOT = Path(__file__).resolve().parents[1]
# where a developer points the tests at another copy of the page (unset: the package's own)
STATIC = os.environ.get("SUSHI_PRT_VIEWER_STATIC")
CAMERA = Camera(origin=(0.4, 2.6, 5.2), target=(0.0, 0.35, 0.0), fov=50.0, resolution=(192, 120))

SUN = {"type": "directional", "direction": [0.5, 1.0, 0.3], "colour": [1.0, 0.85, 0.7]}
SKY = {"type": "hemisphere", "direction": [0, 1, 0], "top": [0.25, 0.35, 0.55], "bottom": 0.05}
LAMP = {"type": "sphere", "position": [-1.2, 1.2, 1.0], "radius": 0.5, "colour": [4.0, 2.0, 0.8]}


def require_browser() -> None:
    """Fail (never skip) with what to install when Playwright or Chromium is missing."""
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        pytest.fail(f"Playwright's Python package is missing: {INSTALL}")
    if not chromium_path().is_file():
        pytest.fail(f"no Chromium at {chromium_path()}: {INSTALL}")


def uv_plane(size, n, y=0.0):
    v, f = grid_plane(size, n, y)
    uvs = np.stack([(v[:, 0] / size) + 0.5, 0.5 - v[:, 2] / size], axis=1)
    return MeshData.from_arrays(v, f, uvs=uvs)


def viewer_scene() -> sushi_prt.Scene:
    """Module docstring's scene, SHOrder(3) throughout."""
    options = "SHOrder(3) Rays(64)"
    scene = sushi_prt.Scene()
    scene.add_object(
        "floor",
        mesh=grid_plane(4.0, 24),
        shader=f"PrtReceiver0 {options} DiffuseCoef(0.8, 0.7, 0.6)\n"
        f"PrtReceiver1 {options} DiffuseCoef(0.8, 0.7, 0.6)",
    )
    ball = icosphere(3, 0.45, (0.6, 0.45, 0.2))
    scene.add_object(
        "ball",
        mesh=ball,
        shader=f"PrtReceiver2 {options} Spectral(1) DiffuseCoef(0.5, 0.6, 0.8) "
        "PCAWeightVectors(2) PCAClusters(4)\nPrtBlocker0\nPrtBlocker1",
    )
    wall = np.array([[1, 0, 0, 0], [0, 0, -1, 1], [0, 1, 0, -2], [0, 0, 0, 1]], dtype=float)
    names = ", ".join(f'"w{k}"' for k in range(7))
    scene.add_object(
        "wall",
        mesh=uv_plane(4.0, 4),
        shader=f"PrtReceiver0 {options} Spectral(1) DiffuseCoef(0.7) TexTargets({names}) "
        "Dilation(2)",
        transform=wall,
        texel_resolution=32,
    )
    statue = icosphere(2, 0.3, (0.0, 0.0, 0.0))
    scene.add_object(
        "statue",
        mesh=statue,
        shader=f"PrtReceiver3 {options} DiffuseCoef(0.9, 0.3, 0.2)\n"
        f"PrtReceiver4 {options} DiffuseCoef(0.2, 0.4, 0.9)",
        transform={"translate": [-1.0, 0.3, 0.4]},
        blend=[[3], [4]],
    )
    scene.add_light_group("outdoor", [0, 2, 3, 4], [SUN, SKY])
    scene.add_light_group("indoor", [1], [LAMP])
    scene.camera = CAMERA
    return scene


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("viewer")
    scene = viewer_scene()
    result = sushi_prt.bake(scene, out=tmp / "bake", seed=0)
    export(scene, result, tmp / "bake" / "export")
    return scene, result, tmp / "bake"


@pytest.fixture(scope="module")
def session(baked):
    require_browser()
    width, height = CAMERA.resolution
    with ViewerSession(baked[2], width, height, static=STATIC) as s:
        yield s


def page_image(session, groups=None, blend=None, camera=CAMERA, **state):
    """The page's linear image and coverage in ``state``, every control set (the page keeps
    what an earlier ``setState`` set): groups at 1 and blends off unless given."""
    width, height = camera.resolution
    full = {
        "camera": camera_state(camera),
        "width": width,
        "height": height,
        "rotateDeg": 0.0,
        "rotateGroups": None,
        "sunElevationDeg": None,
        "groups": dict({name: 1.0 for name in session.info["lightGroups"]}, **(groups or {})),
        "blend": dict({name: None for name in session.info["blends"]}, **(blend or {})),
        "exposure": 1.0,
        "time": 0.0,  # relight's tracks at time None: 0 s (the page would play them)
    }
    session.set_state(dict(full, **state))
    return session.render_linear()


def python_image(scene, result, path, camera=CAMERA, **controls):
    """relight + render_preview's linear image (empty pixels are 0) at PREVIEW_SPP and the
    object seen at each pixel's centre (:func:`object_ids`)."""
    relit = relight(scene, result, **controls)
    image = render_preview(scene, relit, path, camera=camera, spp=TOL["preview_spp"])
    return image, object_ids(scene, relit, camera)


def object_ids(scene, relit, camera) -> np.ndarray:
    """``(H, W)`` the index of the relit object hit by each pixel centre's ray, −1 for none:
    the silhouettes to leave out, outer and inner (the preview averages 4 random samples per
    pixel, the page samples the centre; across a silhouette they differ by the full contrast)."""
    from sushi_prt.base.backend import mitsuba
    from sushi_prt.base.mesh import transform_points
    from sushi_prt.base.mitsuba_scene import camera_rays, mitsuba_mesh

    mi = mitsuba()
    desc = {"type": "scene"}
    for k, (name, lit) in enumerate(relit.items()):
        obj = scene.lookup(name)
        world = transform_points(obj.world_from_object, (lit.mesh or obj.mesh).vertices)
        desc[f"object{k}"] = mitsuba_mesh(mi, name, world, obj.mesh.faces)
    shapes = mi.load_dict(desc)
    origins, directions = (a.astype(np.float32) for a in camera_rays(mi, camera))
    hits = shapes.ray_intersect(mi.Ray3f(mi.Point3f(*origins.T), mi.Vector3f(*directions.T)))
    ids = np.full(len(origins), -1)
    for k, shape in enumerate(shapes.shapes()):
        ids[np.asarray(hits.shape == mi.ShapePtr(shape))] = k
    width, height = camera.resolution
    return ids.reshape(height, width)


def relative_rmse(ours, reference, covered_ours, ids, only=None) -> tuple[float, int]:
    """Relative RMSE over the pixels both images cover (``reference`` > 0, ``covered_ours``),
    each object's pixels (``ids``) eroded by one pixel (3 × 3), so that no silhouette counts;
    ``only``: object ``only``'s pixels alone."""
    from scipy.ndimage import binary_erosion

    inside = np.zeros(ids.shape, dtype=bool)
    for k in np.unique(ids[ids >= 0]):
        if only is None or k == only:
            inside |= binary_erosion(ids == k, structure=np.ones((3, 3), bool))
    mask = inside & covered_ours & np.any(reference > 0.0, axis=-1)
    diff = (ours - reference)[mask]
    rmse = np.sqrt(np.mean(diff**2)) / np.sqrt(np.mean(reference[mask] ** 2))
    return float(rmse), int(mask.sum())


def test_webgl2_context_exists(session):
    assert session.webgl is not None and session.webgl["version"].startswith("WebGL 2.0")
    info = session.info
    assert info["nodes"] == 4 and info["shOrders"] == [3], info
    print(info, session.webgl)


@pytest.mark.parametrize("order", range(1, 11))
def test_sh_rotation_equals_python(session, order):
    from scipy.spatial.transform import Rotation

    bound = TOL["sh_rotation_per_band"] * order * order * TOL["u32"]
    for seed in range(3):
        r = Rotation.random(random_state=100 * order + seed).as_matrix()
        ours = session.sh_rotation(order, r)
        theirs = rotation_matrix(r, order)
        error = float(np.max(np.abs(ours - theirs)))
        assert error <= bound, f"order {order}, seed {seed}: max |Δ| {error:.3g} > {bound:.3g}"


@pytest.mark.parametrize("rotate", [0.0, 90.0])
def test_image_equals_relight(session, baked, tmp_path, rotate):
    scene, result, _ = baked
    ours, covered = page_image(session, rotateDeg=rotate)
    theirs, ids = python_image(scene, result, tmp_path / "p.png", rotate_deg=rotate)
    rmse, pixels = relative_rmse(ours, theirs, covered, ids)
    print(f"rotate {rotate}: relative RMSE {rmse:.4f} over {pixels} pixels")
    assert pixels > 0.3 * covered.size
    assert rmse <= TOL["image_relative_rmse"], f"rotate {rotate}: {rmse:.4f} ({pixels} px)"


def test_rotating_one_group_equals_relight(session, baked, tmp_path):
    scene, result, _ = baked
    outdoor = scene.light_groups[0].name
    ours, covered = page_image(session, rotateDeg=90.0, rotateGroups=[outdoor])
    theirs, ids = python_image(
        scene, result, tmp_path / "p.png", rotate_deg=90.0, rotate_groups=[outdoor]
    )
    rmse, pixels = relative_rmse(ours, theirs, covered, ids)
    assert rmse <= TOL["image_relative_rmse"], f"{rmse:.4f} ({pixels} px)"
    # the page rotated one group, not all: far closer to that relight than to rotating all
    both, _ = python_image(scene, result, tmp_path / "q.png", rotate_deg=90.0)
    against_all, _ = relative_rmse(ours, both, covered, ids)
    assert against_all > 5 * rmse, f"one group {rmse:.4f}, against all groups {against_all:.4f}"


@pytest.mark.parametrize("weight", [0.25, 0.75])
def test_blend_weight_equals_relight(session, baked, tmp_path, weight):
    scene, result, _ = baked
    ours, covered = page_image(session, blend={"statue": [0, 1, weight]})
    theirs, ids = python_image(scene, result, tmp_path / "p.png", blend={"statue": (0, 1, weight)})
    rmse, pixels = relative_rmse(ours, theirs, covered, ids)
    statue = list(scene.objects).index("statue")  # relit's order: the scene's receivers
    rmse_statue, statue_pixels = relative_rmse(ours, theirs, covered, ids, only=statue)
    key0, _ = python_image(scene, result, tmp_path / "k.png", blend={"statue": (0, 1, 0.0)})
    moved, _ = relative_rmse(key0, theirs, covered, ids, only=statue)
    print(
        f"blend {weight}: relative RMSE {rmse:.4f} over {pixels} pixels, the statue's "
        f"{rmse_statue:.4f} over {statue_pixels} (key 0 against this blend: {moved:.3f})"
    )
    assert moved > 5 * TOL["image_relative_rmse"]  # the blend is visible
    assert rmse <= TOL["image_relative_rmse"], f"blend {weight}: {rmse:.4f} ({pixels} px)"
    assert rmse_statue <= TOL["image_relative_rmse"], f"the statue: {rmse_statue:.4f}"


def test_sun_elevation_equals_relight_of_the_moved_sun(session, baked, tmp_path):
    scene, result, _ = baked
    ours, covered = page_image(session, sunElevationDeg=25.0)
    moved = copy.copy(scene)  # the same objects, its own list of light groups
    moved.light_groups = [with_sun_elevation(g, 25.0) for g in scene.light_groups]
    theirs, ids = python_image(moved, result, tmp_path / "p.png")
    rmse, pixels = relative_rmse(ours, theirs, covered, ids)
    print(f"sun elevation 25: relative RMSE {rmse:.4f} over {pixels} pixels")
    assert rmse <= TOL["image_relative_rmse"], f"{rmse:.4f} ({pixels} px)"


def test_toggling_a_group_removes_exactly_its_contribution(session, baked, tmp_path):
    scene, result, _ = baked
    both, covered = page_image(session)
    outdoor, _ = page_image(session, groups={"indoor": 0.0})
    indoor, _ = page_image(session, groups={"outdoor": 0.0})
    assert np.max(indoor) > 0.01 * np.max(outdoor)  # the indoor group is visible
    bound = TOL["group_sum_ulps"] * TOL["u32"] * (np.abs(outdoor) + np.abs(indoor))
    excess = np.abs(both - (outdoor + indoor)) - bound
    worst = np.unravel_index(np.argmax(excess), excess.shape)
    scale = np.maximum(np.abs(outdoor) + np.abs(indoor), 1e-30)
    ulps = np.abs(both - (outdoor + indoor)) / (TOL["u32"] * scale)
    print(
        f"groups: max |both − (outdoor + indoor)| = {np.nanmax(ulps[covered]):.2f} u32 of the sum"
    )
    assert np.all(excess <= TOL["group_sum_atol"]), (
        f"at {worst}: both {both[worst]:.6g} vs outdoor + indoor "
        f"{outdoor[worst] + indoor[worst]:.6g}"
    )
    theirs, ids = python_image(scene, result, tmp_path / "p.png", group_scales={"outdoor": 0.0})
    rmse, pixels = relative_rmse(indoor, theirs, covered, ids)
    print(f"outdoor off: relative RMSE {rmse:.4f} over {pixels} pixels")
    assert rmse <= TOL["image_relative_rmse"]


def test_stats_and_no_console_problems(session):
    stats = session.stats()
    assert stats["triangles"] > 0 and stats["samples"] > 0 and stats["frameMs"] >= 0, stats
    assert session.problems == [], "\n".join(session.problems)


def test_snapshot_from_the_command_line(baked, tmp_path, capsys, monkeypatch):
    require_browser()
    from sushi_prt.base.imageio import read_exr, read_png_linear

    out = tmp_path / "shot.png"
    args = ["view", str(baked[2]), "--snapshot", str(out), "--width", "96", "--height", "60"]
    args += ["--rotate", "90", "--group", "indoor=0.5", "--blend", "statue:0:1@0.5"]
    if STATIC:  # the command line serves the package's page: point it at the other copy
        monkeypatch.setattr(viewer_server, "STATIC", Path(STATIC))
    assert main(args) == 0, capsys.readouterr().err
    linear = read_exr(out.with_suffix(".exr"))
    assert linear.shape == (60, 96, 4) and np.all(np.isfinite(linear))
    png = read_png_linear(out)
    assert png.shape[:2] == (60, 96)
    covered = linear[..., 3] > 0.5
    assert covered.any()
    assert "snapshot 96 × 60" in capsys.readouterr().out


# ---- bad input: clear messages, never a blank canvas ---------------------------------------


def test_a_folder_without_a_bake_or_export(tmp_path, capsys):
    with pytest.raises(InputError, match="neither a bake folder"):
        viewer_server.serve(tmp_path)
    assert main(["view", str(tmp_path)]) == 2
    assert "neither a bake folder" in capsys.readouterr().err


def test_frame_options_need_a_snapshot(baked, capsys):
    assert main(["view", str(baked[2]), "--rotate", "90", "--width", "64"]) == 2
    assert "add --snapshot OUT.png" in capsys.readouterr().err


def test_a_bake_without_export_says_to_export(baked, tmp_path):
    bake = tmp_path / "bake"
    bake.mkdir()
    shutil.copy(baked[2] / "manifest.json", bake / "manifest.json")
    with pytest.raises(InputError, match="sushi-prt export SCENE"):
        viewer_server.serve(bake)


@pytest.mark.parametrize("damage", ["truncated", "magic", "json", "no_extension"])
def test_a_corrupt_scene_glb(baked, tmp_path, damage):
    data = bytearray((baked[2] / "export" / "scene.glb").read_bytes())
    if damage == "truncated":
        data = data[: len(data) // 2]
    elif damage == "magic":
        data[:4] = b"GLTF"
    elif damage == "json":
        data[20:24] = b"\xff\xfe{["
    else:
        import pygltflib

        gltf = pygltflib.GLTF2(asset=pygltflib.Asset(version="2.0"))
        data = b"".join(gltf.save_to_bytes())
    (tmp_path / "scene.glb").write_bytes(bytes(data))
    expected = {
        "truncated": "truncated or corrupt",
        "magic": "not a binary glTF",
        "json": "does not parse",
        "no_extension": "no SUSHI_prt extension",
    }[damage]
    with pytest.raises(InputError, match=expected):
        viewer_server.serve(tmp_path)


def test_a_port_in_use(baked):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(InputError, match=f"port {port} is in use"):
            viewer_server.serve(baked[2], port=port, static=STATIC)


def test_a_missing_chromium_says_what_to_install(baked, monkeypatch):
    monkeypatch.setenv("SUSHI_PRT_CHROMIUM", "/nonexistent/chromium")
    with pytest.raises(SetupError, match="apt-get install chromium"):
        ViewerSession(baked[2], static=STATIC)


def test_a_page_that_fails_gives_its_message(baked, tmp_path):
    require_browser()
    (tmp_path / "index.html").write_text(
        "<!doctype html><meta charset=utf-8><script type=module>"
        "window.sushi = {ready: Promise.reject(new Error('scene.glb: unknown version 7'))};"
        "window.sushi.ready.catch(() => {});</script>"
    )
    with pytest.raises(SushiPrtError, match="unknown version 7"):
        ViewerSession(baked[2], static=tmp_path)


def test_the_server_serves_the_layout(baked):
    import urllib.error
    import urllib.request

    server, url = viewer_server.serve(baked[2], static=STATIC)
    try:
        page = urllib.request.urlopen(url).read()
        assert b"<" in page
        with urllib.request.urlopen(url + "scene/scene.glb") as r:
            assert r.headers["Content-Type"] == "model/gltf-binary"
            assert r.read(4) == b"glTF"
        with urllib.request.urlopen(url + "scene/textures/w0.exr") as r:
            assert r.status == 200
        for bad in ("scene/../manifest.json", "scene/%2e%2e/manifest.json", "nothing"):
            with pytest.raises(urllib.error.HTTPError):
                urllib.request.urlopen(url + bad)
    finally:
        server.shutdown()
        server.server_close()


# ---- BC3 weight targets of a CPCA texel set ---------------------------------------------------


def cpca_bc3_scene(policy: str) -> sushi_prt.Scene:
    """A CPCA texel wall (3 weight targets, ``bc3 = policy``) shadowed by a ball, one group."""
    scene = sushi_prt.Scene()
    wall = np.array([[1, 0, 0, 0], [0, 0, -1, 1], [0, 1, 0, -2], [0, 0, 0, 1]], dtype=float)
    scene.add_object(
        "wall",
        mesh=uv_plane(4.0, 4),
        shader='PrtReceiver0 SHOrder(3) Rays(64) Spectral(1) DiffuseCoef(0.7) TexTargets("w0", '
        '"w1", "w2") Dilation(2) PCAWeightVectors(3) PCAClusters(4)',
        transform=wall,
        texel_resolution=32,
        bc3=policy,
    )
    scene.add_object("ball", mesh=icosphere(3, 0.6, (0.3, 0.8, -1.2)), shader="PrtBlocker0")
    scene.add_light_group("outdoor", [0], [SUN, SKY])
    scene.camera = CAMERA
    return scene


def test_bc3_weight_targets_of_a_cpca_set_are_read_from_their_blocks(tmp_path):
    require_browser()
    scene = cpca_bc3_scene("alternate")
    result = sushi_prt.bake(scene, out=tmp_path / "bake", seed=0)
    manifest = export(scene, result, tmp_path / "bake" / "export")
    (entry,) = manifest["texel_targets"]
    assert [t["name"] for t in entry["bc3"]["targets"]] == ["w0", "w2"]
    width, height = CAMERA.resolution
    with ViewerSession(tmp_path / "bake", width, height, static=STATIC) as session:
        ours, covered = page_image(session)
        problems = session.problems
    theirs, ids = python_image(scene, result, tmp_path / "p.png")
    rmse, pixels = relative_rmse(ours, theirs, covered, ids)
    lossless, _ = python_image(cpca_bc3_scene("none"), result, tmp_path / "q.png")
    loss, _ = relative_rmse(lossless, theirs, covered, ids)
    print(f"CPCA + BC3 wall: relative RMSE {rmse:.4f} ({pixels} px); BC3 moves relight {loss:.4f}")
    assert pixels > 0.1 * covered.size
    assert rmse <= TOL["image_relative_rmse"], f"{rmse:.4f} ({pixels} px)"
    # the page reads the BC3 blocks, not the float weight layers (the fallback without S3TC)
    assert loss > 2 * TOL["image_relative_rmse"], "the BC3 loss must be visible for this test"
    assert problems == [], "\n".join(problems)


# ---- the default scene ----------------------------------------------------------------------


CPCA_OBJECTS = ("wall_left", "column_left_front", "pedestal")


def _cpca_copy(folder: Path) -> Path:
    """The default scene with CPCA (8 clusters, 8 weights) on the per-vertex receivers of the
    columns, the wall and the pedestal."""
    shutil.copytree(ROOT / "scenes" / "default", folder)
    for shader, order in (("column.fx", 4), ("wall.fx", 4), ("pedestal.fx", 6)):
        path = folder / "shaders" / shader
        option = f"SHOrder({order})"
        text = path.read_text().replace(option, f"{option} PCAWeightVectors(2) PCAClusters(8)")
        path.write_text(text)
    return folder / "hall.toml"


@pytest.mark.slow
@pytest.mark.parametrize("cpca", [False, True])
def test_default_scene_equals_relight(tmp_path, cpca):
    require_browser()
    path = _cpca_copy(tmp_path / "scene") if cpca else ROOT / "scenes" / "default" / "hall.toml"
    scene = sushi_prt.Scene.load(path)
    result = sushi_prt.bake(scene, out=tmp_path / "bake", seed=0)
    export(scene, result, tmp_path / "bake" / "export")
    camera = dataclasses.replace(scene.camera or Camera(), resolution=(320, 200))
    blends = [n for n, o in scene.objects.items() if o.blend]
    cases = [{"rotate_deg": 0.0}, {"rotate_deg": 90.0}]
    cases += [{"blend": {name: (0, 1, w) for name in blends}} for w in (0.25, 0.75)]
    with ViewerSession(tmp_path / "bake", *camera.resolution, static=STATIC) as session:
        for case in cases:
            ours, covered = page_image(
                session,
                camera=camera,
                rotateDeg=case.get("rotate_deg", 0.0),
                blend={k: list(v) for k, v in case.get("blend", {}).items()},
            )
            theirs, ids = python_image(scene, result, tmp_path / "p.png", camera, **case)
            rmse, pixels = relative_rmse(ours, theirs, covered, ids)
            print(f"default scene, cpca {cpca}, {case}: relative RMSE {rmse:.4f} ({pixels} px)")
            assert rmse <= TOL["image_relative_rmse"], f"{case}: {rmse:.4f}"
            names = list(relight(scene, result, **case))  # the order of object_ids
            for name in CPCA_OBJECTS if cpca else ():  # the compressed sets on their own
                alone, n = relative_rmse(ours, theirs, covered, ids, only=names.index(name))
                print(f"  {name}: relative RMSE {alone:.4f} ({n} px)")
                assert alone <= TOL["cpca_object_relative_rmse"], f"{case}, {name}: {alone:.4f}"
        assert session.problems == [], "\n".join(session.problems)
