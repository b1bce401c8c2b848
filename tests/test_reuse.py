"""Two passes and reuse: an unchanged simulation is taken from the earlier bake; any change to
what it depends on re-simulates exactly the simulations the changed object takes part in."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import grid_plane, icosphere

import sushi_prt
import sushi_prt.baking.passes
from sushi_prt.base.imageio import write_exr
from sushi_prt.base.mesh import MeshData


def make_scene(
    tmp_path,
    *,
    ball_y=0.6,
    header0="PrtReceiver0 SHOrder(2) Rays(64) Spectral(1)",  # RGB: ρ is inside the transfer
    ball_header="PrtBlocker0 PrtReceiver1 SHOrder(2) Rays(64)",
    colour=(0.5, 0.5, 0.5),
    transform=None,
):
    v, f = grid_plane(2.0, 4)
    uvs = np.stack([v[:, 0] / 2 + 0.5, 0.5 - v[:, 2] / 2], axis=1)
    scene = sushi_prt.Scene()
    scene.add_object(
        "floor",
        mesh=MeshData.from_arrays(v, f, uvs=uvs),
        shader=f'{header0} DiffuseCoef("tBase")',
        base_dir=tmp_path,
    )
    bv, bf = icosphere(1, 0.3, (0.0, ball_y, 0.0))
    scene.add_object("ball", mesh=(bv, bf), shader=ball_header, transform=transform)
    scene.add_object(
        "other",
        mesh=icosphere(1, 0.2, (3.0, 0.5, 0.0)),
        shader="/*PRT\nPrtReceiver2 SHOrder(2) DiffuseCoef(c)\n*/\nfloat3 c = {1, 1, 1};",
        variables={"c": colour},
    )
    if not (tmp_path / "tBase.exr").exists():
        write_exr(tmp_path / "tBase.exr", np.full((2, 2, 3), 0.7, np.float32))
    return scene


@pytest.fixture
def counted(monkeypatch):
    """Counts the PRT indices whose units run."""
    ran = []
    real = sushi_prt.baking.passes.run_unit

    def run(unit):
        ran.append(unit.prt_index)
        return real(unit)

    monkeypatch.setattr(sushi_prt.baking.passes, "run_unit", run)
    return ran


def test_unchanged_scene_is_reused_bit_for_bit(tmp_path, counted):
    out = tmp_path / "bake"
    first = sushi_prt.bake(make_scene(tmp_path), out=out)
    assert first.reused == [] and set(counted) == {0}  # indices 1, 2: convex alone, analytic
    counted.clear()
    second = sushi_prt.bake(make_scene(tmp_path), out=out)
    assert second.reused == [0, 1, 2] and counted == []
    for key in first.sets:
        np.testing.assert_array_equal(first.transfer(*key), second.transfer(*key))
    third = sushi_prt.bake(make_scene(tmp_path), out=out, reuse=False)
    assert third.reused == [] and set(counted) == {0}


@pytest.mark.parametrize(
    "change, simulated",
    [
        ({"ball_y": 0.7}, {0, 1}),  # the ball's mesh: both simulations it takes part in
        ({"transform": {"translate": [0.1, 0, 0]}}, {0, 1}),  # its transform
        ({"header0": "PrtReceiver0 SHOrder(2) Rays(65)"}, {0}),  # the floor's header
        # a blocker's albedo where no bounce reads it changes no number
        ({"ball_header": "PrtBlocker0 DiffuseCoef(0.5) PrtReceiver1 SHOrder(2) Rays(64)"}, set()),
        (
            {
                "header0": "PrtReceiver0 SHOrder(2) Rays(64) Spectral(1) Bounces(2)",
                "ball_header": "PrtBlocker0 DiffuseCoef(0.5) PrtReceiver1 SHOrder(2) Rays(64)",
            },
            {0},
        ),
        ({"colour": (0.9, 0.9, 0.9)}, {2}),  # an artist variable of index 2 only
    ],
)
def test_a_change_resimulates_exactly_its_simulations(tmp_path, change, simulated):
    out = tmp_path / "bake"
    sushi_prt.bake(make_scene(tmp_path), out=out)
    result = sushi_prt.bake(make_scene(tmp_path, **change), out=out)
    assert set(result.reused) == {0, 1, 2} - simulated, result.reused


def test_a_changed_texture_file_or_schema_is_never_served_stale(tmp_path, monkeypatch):
    out = tmp_path / "bake"
    first = sushi_prt.bake(make_scene(tmp_path), out=out)
    write_exr(tmp_path / "tBase.exr", np.full((2, 2, 3), 0.2, np.float32))
    second = sushi_prt.bake(make_scene(tmp_path), out=out)
    assert 0 not in second.reused
    ratio = second.transfer("floor", 0)[:, :, 0] / first.transfer("floor", 0)[:, :, 0]
    np.testing.assert_allclose(ratio, 0.2 / 0.7, rtol=1e-5)
    monkeypatch.setattr(
        sushi_prt.baking.store, "SCHEMA_VERSION", sushi_prt.baking.store.SCHEMA_VERSION + 1
    )
    assert sushi_prt.bake(make_scene(tmp_path), out=out).reused == []


def test_an_edited_artist_variable_is_never_served_stale(tmp_path):
    """Issue 9: the header names ``cBase``, not its value. Editing the value in the shader file
    and baking into the same folder must give what a fresh bake gives."""
    import trimesh

    v, f = grid_plane(1.0, 2)
    trimesh.Trimesh(v, f, process=False).export(tmp_path / "plane.ply")
    (tmp_path / "scene.toml").write_text(
        '[[object]]\nname = "plane"\nmesh = "plane.ply"\nshader = "plane.fx"\n'
    )

    def bake_with(grey, out=None):
        (tmp_path / "plane.fx").write_text(
            "/*PRT\nPrtReceiver0 SHOrder(2) Rays(16) Spectral(1) DiffuseCoef(cBase)\n*/\n"
            f"float3 cBase = {{{grey}, {grey}, {grey}}};\n"
        )
        return sushi_prt.bake(sushi_prt.Scene.load(tmp_path / "scene.toml"), out=out)

    first = bake_with(0.8, tmp_path / "bake")
    edited = bake_with(0.2, tmp_path / "bake")
    fresh = bake_with(0.2)  # no folder: nothing to reuse
    assert not np.array_equal(first.transfer("plane"), fresh.transfer("plane"))  # it matters
    np.testing.assert_array_equal(edited.transfer("plane"), fresh.transfer("plane"))
    assert edited.reused == []
