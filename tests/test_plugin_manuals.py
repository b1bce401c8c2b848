"""The plugins' manuals (their class docstrings) say what the plugins do: every parameter the
table lists has the default the plugin really uses, and the usage examples run and give what a
closed form says."""

from __future__ import annotations

import inspect
import math
import re
import textwrap

import drjit as dr
import numpy as np
import pytest

TOL = {"cap": 2e-3}  # occluded DC of a point under a sphere vs the closed form (absolute)

_ROW = re.compile(r"\* - ``(\w+)``\s*\n\s*- (.+?)\s*\n\s*- (.+?)\s*\n")


def _table(cls) -> dict[str, tuple[str, str]]:
    """{parameter: (type, default)} of the plugin-parameter table of ``cls``'s docstring."""
    doc = inspect.getdoc(cls)
    assert ".. list-table:: Plugin parameters" in doc, f"{cls.__name__}: no parameter table"
    return {name: (kind, default) for name, kind, default in _ROW.findall(doc)}


def _example(cls) -> str:
    doc = inspect.getdoc(cls)
    return textwrap.dedent(doc.split("Example")[1].split("::", 1)[1])


def _same(documented: str, actual) -> bool:
    text = documented.strip("`\"' ")
    if isinstance(actual, str):
        return text == actual
    return math.isclose(float(text), float(actual))


@pytest.fixture(scope="module")
def plugins(mi):
    from mitsuba_plugins import prt_transfer, sh_emitter

    return prt_transfer, sh_emitter


def test_prt_transfer_table_matches_its_defaults(mi, plugins):
    prt_transfer, _ = plugins
    table = _table(prt_transfer.PrtTransferIntegrator)
    integrator = mi.load_dict({"type": "prt_transfer"})
    expected = ["sh_order", "rays", "seed", "launch_budget_mb", "eta", "sampling"]
    assert sorted(table) == sorted(expected), table
    for name in expected:
        kind, default = table[name]
        actual = getattr(integrator, name)
        assert _same(default, actual), f"{name}: documented {default}, uses {actual!r}"
        assert kind == type(actual).__name__.replace("str", "string"), f"{name}: {kind}"


def test_sh_emitter_table_matches_its_defaults(mi, plugins):
    _, sh_emitter = plugins
    table = _table(sh_emitter.ShEmitter)
    assert sorted(table) == ["coefficients", "negative", "radius", "scale", "to_world"], table
    emitter = mi.load_dict({"type": "sh_emitter", "coefficients": "1 0 0 0"})
    for name, actual in (
        ("negative", emitter.negative),
        ("scale", emitter.scale),
        ("radius", emitter.bsphere.radius),
    ):
        assert _same(table[name][1], actual), f"{name}: documented {table[name][1]}, {actual!r}"


def test_prt_transfer_example_runs(mi, plugins):
    """The example's point at the origin sees a sphere of angular radius 30° about its normal:
    the occluded DC is Y_00 sin²(30°) (cosine-weighted cap, /π normalisation)."""
    prt_transfer, _ = plugins
    code = _example(prt_transfer.PrtTransferIntegrator)
    assert '"sh_order": 6, "rays": 1024' in code and "occluded_projection" in code
    namespace: dict = {}
    exec(compile(code, "PrtTransferIntegrator example", "exec"), namespace)
    occluded, transfer = namespace["occluded"], namespace["transfer"]
    assert occluded.shape == transfer.shape == (2, 36) and np.all(np.isfinite(transfer))
    closed = 0.5 / math.sqrt(math.pi) * math.sin(math.radians(30.0)) ** 2
    assert abs(occluded[0, 0] - closed) < TOL["cap"], f"{occluded[0, 0]} vs {closed}"


def test_sh_emitter_example_runs(mi, plugins):
    """The example's sky is brighter towards +y: radiance Y_00 + 0.5·0.489 there."""
    _, sh_emitter = plugins
    namespace: dict = {}
    exec(compile(_example(sh_emitter.ShEmitter), "ShEmitter example", "exec"), namespace)
    sky = namespace["scene"].emitters()[0]
    # what a missed ray sees: Emitter.eval with the ray arriving from the direction
    si = dr.zeros(mi.SurfaceInteraction3f, 2)
    si.wi = mi.Vector3f([0.0, 0.0], [-1.0, 1.0], [0.0, 0.0])  # from +y, from -y
    radiance = np.asarray(sky.eval(si))
    up, down = radiance[:, :1], radiance[:, 1:]
    expected_up = 0.5 / math.sqrt(math.pi) + 0.5 * math.sqrt(3.0 / (4.0 * math.pi))
    expected_down = 0.5 / math.sqrt(math.pi) - 0.5 * math.sqrt(3.0 / (4.0 * math.pi))
    assert abs(up[0][0] - expected_up) < 1e-5, f"{up} vs {expected_up}"
    assert abs(down[0][0] - expected_down) < 1e-5, f"{down} vs {expected_down}"
