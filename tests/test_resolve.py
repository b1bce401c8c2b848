"""The resolution step: one function turns a scene's PRT index into checked, loaded inputs, and
the reuse key is a hash of those resolved inputs — so every input that can change a number
changes the key, and edits that cannot (whitespace, comments, a moved shader) do not."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import grid_plane, icosphere

import sushi_prt
import sushi_prt.baking.passes
import sushi_prt.baking.resolve
import sushi_prt.baking.store
from sushi_prt.baking.plan import plan_resolved
from sushi_prt.baking.resolve import resolve_simulation, simulation_key
from sushi_prt.base import materials
from sushi_prt.base.errors import InputError
from sushi_prt.base.imageio import write_exr
from sushi_prt.base.mesh import MeshData

PLATE = 'PrtReceiver0 SHOrder(2) Rays(8) Spectral(1) DiffuseCoef(cBase) WSNormals("tBump")'
FLOOR = 'PrtReceiver0 SHOrder(2) Rays(8) DiffuseCoef("tBase") TexTargets("t0") Dilation(1)'
BALL = "PrtReceiver0 SHOrder(2) Rays(8) SSS(1) SSSMaterial(marble)"

BASE = {
    "c_base": "0.8, 0.8, 0.8",
    "plate_header": PLATE,
    "floor_header": FLOOR,
    "ball_header": BALL,
    "box_header": "PrtBlocker0",
    "albedo": 0.7,  # the albedo map's pixels
    "bump": (0.0, 1.0, 0.0),  # the normal map's pixels
    "plate_y": 0.0,  # moves the plate's vertices (its mesh bytes)
    "box_translate": (0.0, 0.5, 0.0),  # a blocker's transform
    "box_radius": 0.2,  # a blocker's mesh
    "override": None,  # the scene's value of cBase
    "sss_material": None,  # the scene's subsurface material of the ball
    "texel_resolution": 4,  # the floor's
    "plate_texels": None,  # the plate's texel resolution (default 256 x 256)
    "mm_per_unit": 1.0,
    "noisy": False,  # whitespace and comments in the shader
    "shader_dir": "shaders",
}


def make_scene(tmp_path, **change) -> sushi_prt.Scene:
    """A PRT index 0 of four members whose inputs ``change`` edits (see :data:`BASE`)."""
    p = {**BASE, **change}
    shaders = tmp_path / p["shader_dir"]
    shaders.mkdir(exist_ok=True)
    if p["noisy"]:
        header = "  // plate, with comments\n" + p["plate_header"].replace(" ", "   \n  ")
        code = f"float3   cBase =  {{ {p['c_base']} }} ;   // the artist's colour\n"
        text = f"// a shader\n\n/*PRT\n{header}\n  // end\n*/\n\n{code}"
    else:
        text = f"/*PRT\n{p['plate_header']}\n*/\nfloat3 cBase = {{{p['c_base']}}};\n"
    (shaders / "plate.fx").write_text(text)
    write_exr(tmp_path / "tBase.exr", np.full((4, 4, 3), p["albedo"], np.float32))
    write_exr(tmp_path / "tBump.exr", np.broadcast_to(p["bump"], (4, 4, 3)).astype(np.float32))

    v, f = grid_plane(1.0, 2, y=p["plate_y"])
    uvs = np.stack([v[:, 0] + 0.5, 0.5 - v[:, 2]], axis=1)
    scene = sushi_prt.Scene(mm_per_unit=p["mm_per_unit"])
    scene.add_object(
        "plate",
        mesh=MeshData.from_arrays(v, f, uvs=uvs),
        shader=shaders / "plate.fx",
        variables=None if p["override"] is None else {"cBase": p["override"]},
        base_dir=tmp_path,
        texel_resolution=p["plate_texels"],
    )
    fv, ff = grid_plane(3.0, 2, y=-0.1)
    scene.add_object(
        "floor",
        mesh=MeshData.from_arrays(
            fv, ff, uvs=np.stack([fv[:, 0] / 3 + 0.5, 0.5 - fv[:, 2] / 3], 1)
        ),
        shader=p["floor_header"],
        base_dir=tmp_path,
        texel_resolution=p["texel_resolution"],
    )
    scene.add_object(
        "ball",
        mesh=icosphere(1, 0.3, (1.0, 0.3, 0.0)),
        shader=p["ball_header"],
        sss_material=p["sss_material"],
    )
    scene.add_object(
        "box",
        mesh=icosphere(0, p["box_radius"]),
        shader=p["box_header"],
        transform={"translate": list(p["box_translate"])},
    )
    return scene


def key(tmp_path, seed: int = 0, **change) -> str:
    return simulation_key(make_scene(tmp_path, **change), 0, seed)


CHANGES = {
    "artist variable in the shader": {"c_base": "0.2, 0.2, 0.2"},
    "artist variable in the scene": {"override": [0.5, 0.6, 0.7]},
    "albedo map pixels": {"albedo": 0.2},
    "normal map pixels": {"bump": (0.0, 0.8, 0.6)},
    "receiver mesh": {"plate_y": 0.01},
    "blocker mesh": {"box_radius": 0.25},
    "blocker transform": {"box_translate": (0.0, 0.6, 0.0)},
    "SHOrder": {"plate_header": PLATE.replace("SHOrder(2)", "SHOrder(3)")},
    "Rays": {"plate_header": PLATE.replace("Rays(8)", "Rays(9)")},
    "Spectral": {"plate_header": PLATE.replace("Spectral(1)", "Spectral(0)")},
    "Bounces": {"plate_header": PLATE + " Bounces(2)"},
    "Dilation": {"floor_header": FLOOR.replace("Dilation(1)", "Dilation(2)")},
    "TexTargets": {"floor_header": FLOOR.replace('"t0"', '"t1"')},
    "texel resolution": {"texel_resolution": 8},
    "SSSMaterial": {"ball_header": BALL.replace("marble", "skin1")},
    "explicit coefficient over SSSMaterial": {"ball_header": BALL + " ScatteringCoef(1, 2, 3)"},
    "Refraction": {"ball_header": BALL + " Refraction(1.4)"},
    "scene's sss_material": {"sss_material": "skin1"},
    "length scale with SSS": {"mm_per_unit": 10.0},
}


@pytest.mark.parametrize("change", CHANGES.values(), ids=CHANGES.keys())
def test_every_input_that_can_change_a_number_changes_the_key(tmp_path, change):
    before = key(tmp_path)
    assert key(tmp_path, **change) != before, change
    assert key(tmp_path) == before  # and only that change: undone, the key is back


def test_seed_versions_and_code_constants_change_the_key(tmp_path, monkeypatch):
    before = key(tmp_path)
    assert key(tmp_path, seed=1) != before
    real = sushi_prt.baking.store.versions
    for package in ("mitsuba", "drjit"):
        monkeypatch.setattr(
            sushi_prt.baking.store, "versions", lambda p=package: {**real(), p: "0.0.0"}
        )
        assert key(tmp_path) != before, package
        monkeypatch.setattr(sushi_prt.baking.store, "versions", real)
    version = sushi_prt.baking.resolve.ESTIMATOR_VERSION
    monkeypatch.setattr(sushi_prt.baking.resolve, "ESTIMATOR_VERSION", version + 1)
    assert key(tmp_path) != before
    monkeypatch.setattr(sushi_prt.baking.resolve, "ESTIMATOR_VERSION", version)
    schema = sushi_prt.baking.store.SCHEMA_VERSION
    monkeypatch.setattr(sushi_prt.baking.store, "SCHEMA_VERSION", schema + 1)
    assert key(tmp_path) != before
    monkeypatch.setattr(sushi_prt.baking.store, "SCHEMA_VERSION", schema)
    # the measured table an SSSMaterial name resolves to (same header, other coefficients)
    marble = materials.MATERIALS["marble"]
    darker = materials.DipoleMaterial(marble.sigma_s_prime, 2 * marble.sigma_a, marble.eta)
    monkeypatch.setitem(materials.MATERIALS, "marble", darker)
    assert key(tmp_path) != before
    monkeypatch.setitem(materials.MATERIALS, "marble", marble)
    assert key(tmp_path) == before


def test_edits_that_change_no_number_keep_the_key(tmp_path):
    before = key(tmp_path)
    assert key(tmp_path, noisy=True) == before  # whitespace and comments, header and code
    assert key(tmp_path, shader_dir="moved") == before  # the same shader elsewhere
    assert key(tmp_path, override=[0.8, 0.8, 0.8]) == before  # the value it already has
    # the length scale only matters to subsurface scattering
    opaque = {"ball_header": "PrtReceiver0 SHOrder(2) Rays(8)"}
    assert key(tmp_path, **opaque) == key(tmp_path, mm_per_unit=10.0, **opaque)


def test_a_blockers_albedo_counts_where_a_bounce_reads_it(tmp_path):
    grey = {"box_header": "PrtBlocker0 DiffuseCoef(0.5)"}
    assert key(tmp_path, **grey) == key(tmp_path)  # without bounces a blocker is only a shape
    bounces = {"plate_header": PLATE + " Bounces(2)"}
    assert key(tmp_path, **bounces, **grey) != key(tmp_path, **bounces)


def test_the_plan_uses_what_was_resolved(tmp_path):
    """The albedo map is read once, at resolution: the key and the samples describe the same
    pixels even if the file changes in between."""
    resolved = resolve_simulation(make_scene(tmp_path), 0)
    write_exr(tmp_path / "tBase.exr", np.full((4, 4, 3), 0.1, np.float32))
    plan = plan_resolved(resolved)
    floor = next(m for m in plan.members if m.obj.name == "floor")
    np.testing.assert_array_equal(floor.sets["texel"].samples.albedo, np.float32(0.7))
    assert plan.resolved.key == resolved.key != key(tmp_path, albedo=0.1)


@pytest.fixture
def no_rays(monkeypatch):
    monkeypatch.setattr(
        sushi_prt.baking.passes, "run_unit", lambda unit: pytest.fail("traced before checks")
    )


@pytest.mark.parametrize(
    "change, field, message",
    [
        ({"floor_header": FLOOR.replace("tBase", "tMissing")}, "DiffuseCoef", "tMissing"),
        ({"plate_header": PLATE.replace("tBump", "tNone")}, "WSNormals", "tNone"),
        ({"plate_header": PLATE + ' TexTargets("a", "b", "c")'}, "WSNormals", "cannot be mapped"),
        ({"floor_header": FLOOR.replace('"t0"', '"t0", "t1"')}, "TexTargets", "needs 1"),
        ({"ball_header": "PrtReceiver0 SSS(1) ScatteringCoef(1)"}, "AbsorptionCoef", "no"),
    ],
)
def test_input_errors_come_from_the_resolution_step_located(
    tmp_path, no_rays, change, field, message
):
    scene = make_scene(tmp_path, **change)
    with pytest.raises(InputError, match=message) as info:
        resolve_simulation(scene, 0)
    assert info.value.field == field, info.value
    assert info.value.line is not None and info.value.file is not None, info.value
    with pytest.raises(InputError):  # and a bake stops there, before any ray
        sushi_prt.bake(scene)


def test_normal_map_size_is_checked_against_the_texel_resolution(tmp_path, no_rays):
    texels = {"plate_header": PLATE + ' TexTargets("a", "b", "c")'}  # a 4 x 4 normal map
    for resolution in (4, 2):  # 1:1, and an integer multiple of the PRT map
        resolve_simulation(make_scene(tmp_path, plate_texels=resolution, **texels), 0)
    scene = make_scene(tmp_path, plate_texels=8, **texels)
    with pytest.raises(InputError, match="4x4 texels cannot be mapped onto a 8x8") as info:
        resolve_simulation(scene, 0)
    assert info.value.file == scene.objects["plate"].shader.file and info.value.line == 2
    assert info.value.field == "WSNormals"


def test_a_mesh_without_uvs_is_a_located_error_where_a_map_is_read(tmp_path, no_rays):
    scene = sushi_prt.Scene()
    write_exr(tmp_path / "tBump.exr", np.full((2, 2, 3), 0.5, np.float32))
    scene.add_object(
        "plate", mesh=grid_plane(), shader='PrtReceiver0 WSNormals("tBump")', base_dir=tmp_path
    )
    with pytest.raises(InputError, match="no UVs") as info:
        sushi_prt.bake(scene)
    assert info.value.field == "WSNormals" and info.value.line == 1
    scene = sushi_prt.Scene()
    scene.add_object(
        "plate", mesh=grid_plane(), shader='PrtReceiver0 SHOrder(2) TexTargets("t")', unwrap=False
    )
    with pytest.raises(InputError, match="unwrapping is off") as info:
        sushi_prt.bake(scene)
    assert info.value.field == "TexTargets" and info.value.line == 1


def test_an_index_with_blockers_only_has_nothing_to_simulate_or_reuse(tmp_path):
    scene = sushi_prt.Scene()
    scene.add_object("plane", mesh=grid_plane(), shader="PrtReceiver0 SHOrder(2) Rays(8)")
    scene.add_object("ball", mesh=icosphere(1, 0.2, (0, 0.5, 0)), shader="PrtBlocker1")
    result = sushi_prt.bake(scene, out=tmp_path / "bake")
    assert result.reused == [] and set(result.sets) == {("plane", 0)}
    again = sushi_prt.bake(scene, out=tmp_path / "bake")
    assert again.reused == [0]
