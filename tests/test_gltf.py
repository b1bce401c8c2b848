"""The runtime scene in glTF 2.0 (``scene.glb``, extension ``SUSHI_prt``): the Khronos
glTF-Validator finds no error, and relighting from the loaded file equals relighting the bake.

The validator is the npm package ``gltf-validator`` installed by ``scripts/setup.sh`` into
``tools/gltf/node_modules`` (``npm ci`` there); without node or the package these tests fail
with a message saying what to install — they never skip.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import grid_plane, icosphere
from tolerances import GLTF as TOL

import sushi_prt
from sushi_prt.base.imageio import write_exr
from sushi_prt.base.mesh import MeshData
from sushi_prt.runtime import cpca
from sushi_prt.runtime.export import export, texel_samples_of
from sushi_prt.runtime.gltf import EXTENSION, load_scene
from sushi_prt.runtime.lighting import index_lighting
from sushi_prt.runtime.relight import relight

ROOT = Path(__file__).resolve().parents[1]
TOOLS = ROOT / "tools" / "gltf"
SCHEMA_DIR = ROOT / "docs" / "extensions" / "SUSHI_prt" / "schema"


def validate(glb: Path) -> dict:
    """The glTF-Validator's report on ``glb`` (fails, never skips, when it cannot run)."""
    node = shutil.which("node")
    if node is None:
        pytest.fail("node is missing: run scripts/setup.sh (apt-get install nodejs npm)")
    if not (TOOLS / "node_modules" / "gltf-validator").is_dir():
        pytest.fail(
            "the npm package gltf-validator is missing: run scripts/setup.sh "
            "(or `npm ci` in tools/gltf)"
        )
    run = subprocess.run(
        [node, str(TOOLS / "validate.mjs"), str(glb)], capture_output=True, text=True, timeout=300
    )
    assert run.returncode == 0, run.stderr
    return json.loads(run.stdout)


def assert_valid(report: dict) -> None:
    issues = report["issues"]
    errors = [m for m in issues["messages"] if m["severity"] == 0]
    assert issues["numErrors"] == 0, json.dumps(errors[:10], indent=1)


def uv_plane(n=4, size=2.0, y=0.0, colors=None):
    v, f = grid_plane(size, n, y)
    uvs = np.stack([(v[:, 0] / size) + 0.5, 0.5 - v[:, 2] / size], axis=1)
    return MeshData.from_arrays(v, f, uvs=uvs, colors=colors)


def small_scene(tmp_path) -> sushi_prt.Scene:
    """A per-vertex mono floor with a coloured albedo applied at run time, a per-texel spectral
    wall, a vertex-coloured mono patch, an SSS ball and a rotated instance of it, a CPCA-compressed
    rock, a blocker (culled) and two light groups."""
    scene = sushi_prt.Scene(mm_per_unit=10.0)
    colors = np.linspace(0.1, 0.9, 25 * 3).reshape(-1, 3)
    scene.add_object(
        "floor",
        mesh=uv_plane(4),
        shader="PrtReceiver0 SHOrder(3) Rays(64) DiffuseCoef(0.8, 0.5, 0.3)",
    )
    wall = np.array([[1, 0, 0, 0], [0, 0, -1, 1], [0, 1, 0, -1], [0, 0, 0, 1]], dtype=float)
    names = ", ".join(f'"w{k}"' for k in range(7))
    scene.add_object(
        "wall",
        mesh=uv_plane(2),
        shader=f"PrtReceiver0 SHOrder(3) Rays(64) Spectral(1) TexTargets({names}) Dilation(1)",
        transform=wall,
        texel_resolution=8,
    )
    scene.add_object(
        "patch",
        mesh=uv_plane(4, 0.5, colors=colors),
        shader="PrtReceiver1 SHOrder(2) DiffuseCoef(VertexColor)",
        transform={"translate": [3.0, 0.0, 0.0]},
    )
    bv, bf = icosphere(2, 0.3, (0.0, 0.5, 0.0))
    scene.add_object("ball", mesh=(bv, bf), shader="PrtBlocker0")
    sv, sf = icosphere(1, 0.2, (0.0, 0.0, 0.0))
    scene.add_object(
        "marble",
        mesh=(sv, sf),
        shader="PrtReceiver2 SHOrder(2) SSS(1) SSSMaterial(marble)",
        transform={"translate": [-3.0, 0.5, 0.0]},
    )
    rv, rf = icosphere(2, 0.3, (0.0, 0.0, 0.0))
    scene.add_object(
        "rock",
        mesh=(rv, rf),
        shader="PrtReceiver3 SHOrder(3) Rays(64) Spectral(1) PCAWeightVectors(1) PCAClusters(3)",
        transform={"translate": [0.0, 0.3, -3.0]},
    )
    rotated = {"translate": [-3.0, 0.5, 2.0], "rotate_deg": [0, 0, 90]}
    scene.add_object("marble_copy", instance_of="marble", transform=rotated)
    sun = {"type": "directional", "direction": [0.3, 1, 0.2], "colour": [1.0, 0.8, 0.6]}
    sky = {"type": "hemisphere", "direction": [0, 1, 0], "top": [0.3, 0.4, 0.6], "bottom": 0.1}
    scene.add_light_group("outdoor", [0, 2], [sun, sky], window="hann")
    scene.add_light_group("lamp", [1, 3], [sky])
    scene.camera = sushi_prt.Camera(origin=(0.0, 3.0, 7.0), fov=50.0, resolution=(64, 40))
    return scene


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("gltf")
    scene = small_scene(tmp)
    result = sushi_prt.bake(scene, seed=0)
    manifest = export(scene, result, tmp / "export")
    return scene, result, manifest, tmp / "export" / "scene.glb"


def shadowed_texel_plane(header: str, resolution: int, bc3: str) -> sushi_prt.Scene:
    """A per-texel plane (``header``) under a blocker ball, lit by one sun."""
    scene = sushi_prt.Scene()
    scene.add_object(
        "plane", mesh=uv_plane(4), shader=header, texel_resolution=resolution, bc3=bc3
    )
    ball_v, ball_f = icosphere(1, radius=0.4, centre=(0.0, 0.6, 0.0))
    scene.add_object("ball", mesh=(ball_v, ball_f), shader="PrtBlocker0")
    sun = {"type": "directional", "direction": [0.3, 1, 0.2], "colour": [1.0, 0.8, 0.6]}
    scene.add_light_group("sun", [0], [sun])
    return scene


def bound(transfer, lighting, scale=1.0):
    """The float32 rounding bound of L·T from the stored lighting: ``TOL * Σ|L_i t_i|``."""
    n2 = transfer.shape[-1]
    terms = np.abs(transfer.astype(np.float64))[:, :, None, :] * np.abs(lighting[:, :n2])
    if transfer.shape[1] == 3:  # per channel
        total = np.einsum("pccn->pc", terms)
    else:
        total = terms[:, 0].sum(axis=-1)
    return TOL["signal_rounding"] * total * scale + TOL["atol"]


def test_export_writes_a_valid_glb(small):
    scene, result, manifest, glb = small
    assert manifest["scene"] == "scene.glb" and glb.is_file()
    report = validate(glb)
    assert_valid(report)
    assert EXTENSION in report["info"]["extensionsUsed"]


def test_blockers_are_culled_and_nodes_carry_the_world_transform(small):
    scene, result, _, glb = small
    runtime = load_scene(glb)
    assert sorted(runtime.nodes) == ["floor", "marble", "marble_copy", "patch", "rock", "wall"]
    assert runtime.nodes["marble_copy"].instance_of == "marble"
    for name, node in runtime.nodes.items():
        obj = scene.lookup(name)
        np.testing.assert_array_equal(node.world_from_object, obj.world_from_object)
        np.testing.assert_allclose(node.vertices, obj.mesh.vertices, rtol=TOL["float32"])
        np.testing.assert_array_equal(node.faces, obj.mesh.faces)
        for ts in node.sets:
            stored = result.sets[(obj.instance_of or name, ts.prt_index)].transfer
            if ts.compressed is None:
                np.testing.assert_array_equal(ts.transfer, stored)  # float32 in, float32 out
            else:  # CPCA: 3 clusters, 4 weights of 27 values; reconstruction within its error
                relative = np.linalg.norm(ts.transfer - stored) / np.linalg.norm(stored)
                assert relative == pytest.approx(ts.compressed.rms_error(stored), rel=1e-3)


def test_extension_records_albedo_subsurface_and_light_groups(small):
    scene, result, _, glb = small
    runtime = load_scene(glb)
    floor, wall = runtime.set("floor", 0), runtime.set("wall", 0)
    assert floor.albedo == {"applied": "runtime", "kind": "constant", "rgb": [0.8, 0.5, 0.3]}
    assert wall.albedo == {"applied": "transfer"} and wall.channels == 3
    assert wall.target == "texel" and wall.texels["targets"] == [
        f"textures/w{k}.exr" for k in range(7)
    ]
    samples = texel_samples_of(result.sets[("wall", 0)])
    np.testing.assert_array_equal(wall.texels["xy"], samples.xy)
    patch = runtime.set("patch", 1)
    assert patch.albedo["kind"] == "vertex_color" and patch.light_group.name == "lamp"
    marble = runtime.set("marble", 2)
    assert marble.albedo == {"applied": "transfer"}
    assert marble.subsurface["eta"] == pytest.approx(1.5)
    assert 0.0 < marble.subsurface["diffuseTransmittance"] < 1.0
    outdoor = runtime.light_groups[0]
    assert outdoor.window == "hann" and outdoor.prt_indices == (0, 2)
    assert [light["type"] for light in outdoor.lights] == ["directional", "hemisphere"]
    assert sorted(outdoor.signals) == [2, 3]
    for order, signal in outdoor.signals.items():
        np.testing.assert_allclose(
            signal, index_lighting(scene, 0, order), rtol=TOL["float32"], atol=TOL["atol"]
        )
    assert runtime.extension["convention"]["index"] == "l*l + l + m"
    rock = runtime.set("rock", 3)
    assert rock.compressed.clusters == 3 and rock.compressed.n_weights == 4


def test_relighting_the_loaded_scene_equals_relighting_the_bake(small):
    scene, result, _, glb = small
    runtime = load_scene(glb)
    relit = relight(scene, result)
    for name in ("floor", "patch", "marble", "marble_copy", "rock"):  # vertex targets
        node = runtime.nodes[name]
        (ts,) = node.sets
        lighting = node.lighting(ts)  # an instance's: rotated into its source's frame
        ours = node.exit_radiance()["vertex"]
        np.testing.assert_array_equal(ours, ts.exit_radiance(lighting))
        err = np.abs(ours - relit[name].vertex)  # albedo ≤ 1 and exit factor ≤ 1: bound holds
        if ts.compressed is not None:  # lit in float32 from the cluster constants, both sides
            allowed = TOL["cpca_float32"] * np.abs(relit[name].vertex).max()
            assert err.max() <= allowed, (name, err.max(), allowed)
            continue
        assert np.all(err <= bound(ts.transfer, lighting)), (name, err.max())
    (ts,) = runtime.nodes["wall"].sets  # texel target: per texel of the radiance image
    xy = ts.texels["xy"]
    theirs = relit["wall"].image[xy[:, 1], xy[:, 0]]
    err = np.abs(ts.exit_radiance() - theirs)
    assert np.all(err <= bound(ts.transfer, ts.light_group.signals[3])), err.max()


def test_a_runtime_mesh_carries_the_resampled_transfer(tmp_path):
    scene = sushi_prt.Scene()
    scene.add_object(
        "plane",
        mesh=uv_plane(8),
        runtime_mesh=uv_plane(3),
        shader="PrtReceiver0 SHOrder(2) DiffuseCoef(0.5, 0.5, 0.5)",
    )
    scene.add_light_group(
        "sky", [0], [{"type": "hemisphere", "direction": [0, 1, 0], "top": 1.0, "bottom": 0.0}]
    )
    result = sushi_prt.bake(scene)
    manifest = export(scene, result, tmp_path / "export")
    glb = tmp_path / "export" / "scene.glb"
    assert_valid(validate(glb))
    node = load_scene(glb).nodes["plane"]
    (entry,) = manifest["vertex"]
    np.testing.assert_allclose(
        node.vertices, scene.objects["plane"].runtime_mesh.vertices, rtol=TOL["float32"]
    )
    (ts,) = node.sets
    np.testing.assert_array_equal(ts.transfer, np.load(tmp_path / "export" / entry["file"]))


def test_compressed_texel_targets_cpca_and_bc3(tmp_path):
    scene = sushi_prt.Scene()
    header = "PrtReceiver0 SHOrder(3) Rays(64) Spectral(1) Dilation(1)"
    scene.add_object(
        "cpca_plane",
        mesh=uv_plane(4),
        shader=f'{header} TexTargets("a") PCAWeightVectors(1) PCAClusters(2)',
        texel_resolution=8,
    )
    names = ", ".join(f'"t{k}"' for k in range(7))
    scene.add_object(
        "bc3_plane",
        mesh=uv_plane(4),
        shader=f"{header} TexTargets({names})",
        texel_resolution=8,
        bc3="alternate",
        transform={"translate": [3.0, 0.0, 0.0]},
    )
    sun = {"type": "directional", "direction": [0.3, 1, 0.2], "colour": [1.0, 0.8, 0.6]}
    scene.add_light_group("sun", [0], [sun])
    result = sushi_prt.bake(scene)
    export(scene, result, tmp_path / "export")
    glb = tmp_path / "export" / "scene.glb"
    assert_valid(validate(glb))
    runtime = load_scene(glb)
    validators = schema_validators()
    validators["glTF.SUSHI_prt.schema.json"].validate(runtime.extension)
    packed = runtime.set("cpca_plane", 0)
    assert (
        packed.compressed.n_weights == 4 and "transfer" not in runtime.extension["transferSets"][0]
    )
    assert packed.texels["targets"] == ["textures/a.exr"]
    xy = packed.texels["xy"]
    theirs = relight(scene, result)["cpca_plane"].image[xy[:, 1], xy[:, 0]]
    err = np.abs(packed.exit_radiance() - theirs).max()
    assert err <= TOL["cpca_float32"] * np.abs(theirs).max(), err
    bc3 = runtime.extension["transferSets"][1]["texels"]["bc3"]
    assert [(b["target"], b["uri"]) for b in bc3] == [
        (k, f"textures/t{k}.dds") for k in (0, 2, 4, 6)
    ]


def test_texture_albedo_is_referenced_next_to_the_glb(tmp_path):
    checker = np.indices((8, 8)).sum(axis=0) % 2
    image = np.where(checker[..., None], [0.9, 0.2, 0.1], [0.1, 0.3, 0.8]).astype(np.float32)
    write_exr(tmp_path / "tBase.exr", image)
    scene = sushi_prt.Scene()
    scene.add_object(
        "plane",
        mesh=uv_plane(4),
        shader='PrtReceiver0 SHOrder(2) DiffuseCoef("tBase")',
        base_dir=tmp_path,
    )
    sun = {"type": "directional", "direction": [0.3, 1, 0.2], "colour": [1.0, 0.8, 0.6]}
    scene.add_light_group("sun", [0], [sun])
    result = sushi_prt.bake(scene)
    export(scene, result, tmp_path / "export")
    glb = tmp_path / "export" / "scene.glb"
    assert_valid(validate(glb))
    (ts,) = load_scene(glb).nodes["plane"].sets
    assert ts.albedo["kind"] == "texture" and ts.albedo["uri"] == "albedo/plane.prt0.exr"
    theirs = relight(scene, result)["plane"].vertex
    np.testing.assert_allclose(ts.exit_radiance(), theirs, rtol=TOL["texture"], atol=TOL["atol"])


def schema_validators():
    """A validator per schema file, ``$ref`` resolved among the files of the folder."""
    import jsonschema  # a test dependency (pyproject)
    from referencing import Registry, Resource

    schemas = {p.name: json.loads(p.read_text()) for p in SCHEMA_DIR.glob("*.schema.json")}
    registry = Registry().with_resources(
        (name, Resource.from_contents(schema)) for name, schema in schemas.items()
    )
    return {
        name: jsonschema.Draft202012Validator(schema, registry=registry)
        for name, schema in schemas.items()
    }


def test_cpca_weights_and_cluster_ids_are_vertex_attributes(small):
    """A per-vertex CPCA set's weights are application-specific VEC4 attributes of normalized
    BYTE (snorm8) and its ids an UNSIGNED_BYTE attribute padded to a 4-byte stride; its tables
    float16 bit patterns. Decoded, they are exactly what export's .npz stores (and relight
    lights from)."""
    import pygltflib

    *_, glb = small
    gltf = pygltflib.GLTF2.load_binary(str(glb))
    ext = gltf.extensions[EXTENSION]
    (rock,) = [n for n in gltf.nodes if n.name == "rock"]
    (index,) = rock.extensions[EXTENSION]["transferSets"]
    info = ext["transferSets"][index]["cpca"]
    assert (info["weightPrecision"], info["tablePrecision"]) == ("snorm8", "float16")
    assert "weights" not in info and "cluster" not in info
    assert info["attributes"] == {"weights": ["_PRT_WEIGHTS0"], "cluster": "_PRT_CLUSTER"}
    attributes = gltf.meshes[rock.mesh].primitives[0].attributes
    weights = gltf.accessors[attributes._PRT_WEIGHTS0]
    assert (weights.type, weights.componentType, weights.normalized) == ("VEC4", 5120, True)
    ids = gltf.accessors[attributes._PRT_CLUSTER]
    assert (ids.type, ids.componentType) == ("SCALAR", 5121)
    assert gltf.bufferViews[ids.bufferView].byteStride == 4
    for name in ("mean", "basis"):
        assert gltf.accessors[info[name]].componentType == 5123  # binary16 bit patterns
    stored = cpca.load(glb.parent / "cpca" / "rock.prt3.npz")
    packed = load_scene(glb).set("rock", 3).compressed
    for name in ("weights", "cluster", "mean", "basis"):
        np.testing.assert_array_equal(getattr(packed, name), getattr(stored, name))
    assert (packed.weight_bits, packed.table_bits) == (8, 16)


def test_two_compressed_sets_of_one_primitive_get_their_own_attributes(tmp_path):
    scene = sushi_prt.Scene()
    scene.add_object(
        "plane",
        mesh=uv_plane(4),
        shader="PrtReceiver0 SHOrder(3) Rays(64) PCAWeightVectors(1) PCAClusters(2)\n"
        "PrtReceiver1 SHOrder(3) Rays(64) Spectral(1) PCAWeightVectors(2) PCAClusters(3)",
    )
    sun = {"type": "directional", "direction": [0.3, 1, 0.2], "colour": [1.0, 0.8, 0.6]}
    scene.add_light_group("sun", [0, 1], [sun])
    result = sushi_prt.bake(scene)
    export(scene, result, tmp_path / "export")
    glb = tmp_path / "export" / "scene.glb"
    assert_valid(validate(glb))
    runtime = load_scene(glb)
    sets = runtime.extension["transferSets"]
    assert [s["cpca"]["attributes"] for s in sets] == [
        {"weights": ["_PRT_WEIGHTS0"], "cluster": "_PRT_CLUSTER"},
        {"weights": ["_PRT1_WEIGHTS0", "_PRT1_WEIGHTS1"], "cluster": "_PRT1_CLUSTER"},
    ]
    theirs = relight(scene, result)["plane"].vertex
    ours = runtime.nodes["plane"].exit_radiance()["vertex"]
    err = np.abs(ours - theirs).max()
    assert err <= TOL["cpca_float32"] * np.abs(theirs).max(), err


def test_the_written_extension_follows_its_json_schemas(small):
    *_, glb = small
    import pygltflib

    validators = schema_validators()
    for validator in validators.values():
        validator.check_schema(validator.schema)
    gltf = pygltflib.GLTF2.load_binary(str(glb))
    validators["glTF.SUSHI_prt.schema.json"].validate(gltf.extensions[EXTENSION])
    for node in gltf.nodes:
        validators["node.SUSHI_prt.schema.json"].validate(node.extensions[EXTENSION])
    broken = dict(gltf.extensions[EXTENSION]["transferSets"][0], target="texel")
    assert not validators["transferSet.schema.json"].is_valid(broken)  # texel needs `texels`


def test_the_extension_readme_example_follows_the_schemas():
    text = (SCHEMA_DIR.parent / "README.md").read_text()
    example = json.loads(text.split("```json\n", 1)[1].split("```", 1)[0])
    validators = schema_validators()
    validators["glTF.SUSHI_prt.schema.json"].validate(example["extensions"][EXTENSION])
    for node in example["nodes"]:
        validators["node.SUSHI_prt.schema.json"].validate(node["extensions"][EXTENSION])


@pytest.mark.slow
def test_default_scene_glb_is_valid_and_relights_like_the_bake(tmp_path):
    scene = sushi_prt.Scene.load(ROOT / "scenes" / "default" / "hall.toml")
    result = sushi_prt.bake(scene, out=tmp_path / "bake", seed=0)
    export(scene, result, tmp_path / "export")
    glb = tmp_path / "export" / "scene.glb"
    assert_valid(validate(glb))
    runtime = load_scene(glb)
    relit = relight(scene, result)
    assert sorted(runtime.nodes) == sorted(relit)  # every receiver and instance, no blocker
    for name, node in runtime.nodes.items():
        if any(ts.target == "texel" for ts in node.sets):
            # the floor's image adds its vertex sets interpolated: compare per texel where it
            # has texel sets only
            assert all(ts.target == "texel" for ts in node.sets), name
            xy = node.sets[0].texels["xy"]
            ours = node.exit_radiance()["texel"]
            theirs = relit[name].image[xy[:, 1], xy[:, 0]]
            bounds = sum(bound(ts.transfer, node.lighting(ts)) for ts in node.sets)
            assert np.all(np.abs(ours - theirs) <= bounds), name
            continue
        ours = node.exit_radiance()["vertex"]
        bounds = sum(bound(ts.transfer, node.lighting(ts)) for ts in node.sets)
        err = np.abs(ours - relit[name].vertex)
        assert np.all(err <= bounds), (name, err.max())


def test_bc3_blocks_are_in_the_glb_and_the_loader_lights_from_them(tmp_path):
    from sushi_prt.runtime import bc3

    names = ", ".join(f'"t{k}"' for k in range(3))
    header = f"PrtReceiver0 SHOrder(2) Rays(64) Spectral(1) Dilation(1) TexTargets({names})"
    scene = shadowed_texel_plane(header, resolution=10, bc3="all")
    result = sushi_prt.bake(scene)
    export(scene, result, tmp_path / "export")
    glb = tmp_path / "export" / "scene.glb"
    assert_valid(validate(glb))
    import pygltflib

    gltf = pygltflib.GLTF2.load_binary(str(glb))
    runtime = load_scene(glb)
    (ts,) = runtime.nodes["plane"].sets
    entries = runtime.extension["transferSets"][0]["texels"]["bc3"]
    assert [e["target"] for e in entries] == [0, 1, 2]
    for entry in entries:  # the glb's blocks are the DDS file's
        view = gltf.bufferViews[entry["blocks"]]
        start = view.byteOffset or 0
        inside = gltf.binary_blob()[start : start + view.byteLength]
        assert inside == bc3.read_dds(tmp_path / "export" / entry["uri"])[0], entry["uri"]
    xy = ts.texels["xy"]
    theirs = relight(scene, result)["plane"].image[xy[:, 1], xy[:, 0]]
    ours = ts.exit_radiance()
    lighting = index_lighting(scene, 0, 2)
    err = np.abs(ours - theirs)
    assert np.all(err <= bound(ts.transfer, lighting)), err.max()
    raw = result.sets[("plane", 0)].transfer
    assert not np.array_equal(ts.transfer, raw), "the BC3 targets are lossy"


def test_bc3_weight_targets_of_a_cpca_set_are_in_the_glb_and_light_the_loader(tmp_path):
    from sushi_prt.runtime import bc3

    header = (
        'PrtReceiver0 SHOrder(2) Rays(64) Spectral(1) Dilation(1) TexTargets("w0", "w1", "w2") '
        "PCAWeightVectors(3) PCAClusters(2)"
    )
    scene = shadowed_texel_plane(header, resolution=12, bc3="alternate")
    result = sushi_prt.bake(scene)
    export(scene, result, tmp_path / "export")
    glb = tmp_path / "export" / "scene.glb"
    report = validate(glb)
    assert_valid(report)
    assert report["issues"]["numWarnings"] == 0, report["issues"]["messages"][:10]
    import pygltflib

    gltf = pygltflib.GLTF2.load_binary(str(glb))
    runtime = load_scene(glb)
    schema_validators()["glTF.SUSHI_prt.schema.json"].validate(runtime.extension)
    (ts,) = runtime.nodes["plane"].sets
    entries = runtime.extension["transferSets"][0]["texels"]["bc3"]
    chosen = [(e["target"], e["uri"]) for e in entries]
    assert chosen == [(0, "textures/w0.dds"), (2, "textures/w2.dds")]
    for entry in entries:  # the glb's blocks are the DDS file's
        view = gltf.bufferViews[entry["blocks"]]
        start = view.byteOffset or 0
        inside = gltf.binary_blob()[start : start + view.byteLength]
        assert inside == bc3.read_dds(tmp_path / "export" / entry["uri"])[0], entry["uri"]
    # lit from the compressed data with the BC3-read weights, as relight lights it
    assert ts.compressed.weight_bits == 32
    np.testing.assert_array_equal(ts.transfer, ts.compressed.reconstruct())
    xy = ts.texels["xy"]
    theirs = relight(scene, result)["plane"].image[xy[:, 1], xy[:, 0]]
    err = np.abs(ts.exit_radiance() - theirs).max()
    assert err <= TOL["cpca_float32"] * np.abs(theirs).max(), err
    raw = cpca.load(tmp_path / "export" / "cpca" / "plane.prt0.npz")
    assert not np.array_equal(ts.compressed.weights, raw.weights), "the BC3 targets are lossy"
    np.testing.assert_array_equal(ts.compressed.weights[:, 4:8], raw.weights[:, 4:8])


def test_the_scene_camera_is_in_the_extension(small):
    scene, result, manifest, glb = small
    runtime = load_scene(glb)
    assert scene.camera is not None
    assert runtime.camera == scene.camera, (runtime.camera, scene.camera)
    validators = schema_validators()
    validators["glTF.SUSHI_prt.schema.json"].validate(runtime.extension)
