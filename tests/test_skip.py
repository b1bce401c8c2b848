"""Work a scene doesn't need is skipped: no bounce machinery at Bounces(1), no texel raster
without TexTargets, mono transfer with Spectral(0)."""

from __future__ import annotations

import pytest
from conftest import grid_plane, icosphere

import sushi_prt
import sushi_prt.baking.passes
from sushi_prt.baking.plan import plan_simulation


def scene(header: str) -> sushi_prt.Scene:
    s = sushi_prt.Scene()
    s.add_object(
        "floor", mesh=grid_plane(2.0, 4), shader=f"PrtReceiver0 SHOrder(2) Rays(32) {header}"
    )
    s.add_object("ball", mesh=icosphere(1, 0.3, (0, 0.5, 0)), shader="PrtBlocker0")
    return s


def test_no_bounce_machinery_at_one_bounce(monkeypatch):
    plan = plan_simulation(scene("Bounces(1)"), 0)
    floor, ball = plan.members
    assert ball.sets == {}, "a blocker needs no transfer of its own without bounces"
    ran = []
    real = sushi_prt.baking.passes.run_unit
    passes = sushi_prt.baking.passes
    monkeypatch.setattr(passes, "run_unit", lambda u: ran.append(u.bounce) or real(u))
    sushi_prt.bake(scene("Bounces(1)"))
    assert ran and set(ran) == {1}
    ran.clear()
    sushi_prt.bake(scene("Bounces(2)"))
    assert set(ran) == {1, 2}


def test_no_texel_raster_without_tex_targets(monkeypatch):
    def refuse(*args, **kwargs):
        pytest.fail("rasterised a UV layout for a vertex-target receiver")

    monkeypatch.setattr(sushi_prt.surface.texel, "rasterize_uv", refuse)
    result = sushi_prt.bake(scene(""))
    assert result.sets[("floor", 0)].layout is None


def test_spectral_zero_gives_mono_transfer():
    assert sushi_prt.bake(scene("Spectral(0)")).transfer("floor", 0).shape[1] == 1
    assert sushi_prt.bake(scene("Spectral(1)")).transfer("floor", 0).shape[1] == 3
