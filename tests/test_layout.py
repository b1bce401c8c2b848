"""The package layout shows the pipeline: each stage imports only the stages before it.

Every import is counted, at module level or inside a function (a lazy import is still a
dependency), so a cycle between stages — or between two modules of one stage — fails here with
the offending import named.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# Stages in pipeline order; a module may import its own stage and the stages before it.
STAGES = (
    "base",
    "sh",
    "mitsuba_plugins",
    "config",
    "surface",
    "sss",
    "baking",
    "runtime",
    "viewer",  # the WebGL page of the runtime scene, served and driven headless
    "validate",
    "fitting",
    "api",  # sushi_prt/__init__.py and the command line
)


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _stage(module: str) -> str | None:
    parts = module.split(".")
    if parts[0] == "mitsuba_plugins":
        return "mitsuba_plugins"
    if parts[0] != "sushi_prt":
        return None
    if len(parts) == 1 or parts[1] == "cli":
        return "api"
    return parts[1]


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, absolute module) of every sushi_prt / mitsuba_plugins import in ``path``."""
    module = _module_name(path)
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module
            # `from pkg import submodule` depends on the submodule
            for alias in node.names:
                candidate = f"{target}.{alias.name}"
                as_file = ROOT / (candidate.replace(".", "/") + ".py")
                as_pkg = ROOT / candidate.replace(".", "/") / "__init__.py"
                known = as_file.exists() or as_pkg.exists()
                found.append((node.lineno, candidate if known else target))
    return [(line, m) for line, m in found if _stage(m) is not None]


SOURCES = sorted((ROOT / "sushi_prt").rglob("*.py")) + sorted(
    (ROOT / "mitsuba_plugins").rglob("*.py")
)


def test_every_module_belongs_to_a_stage():
    unknown = {
        str(p.relative_to(ROOT)) for p in SOURCES if _stage(_module_name(p)) not in STAGES
    }
    assert not unknown, f"modules outside the pipeline stages {STAGES}: {sorted(unknown)}"


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(ROOT)))
def test_imports_only_earlier_stages(path):
    here = _stage(_module_name(path))
    later = [
        f"line {line}: imports {m} (stage {_stage(m)!r} comes after {here!r})"
        for line, m in _imports(path)
        if STAGES.index(_stage(m)) > STAGES.index(here)
    ]
    assert not later, f"{path.relative_to(ROOT)}:\n  " + "\n  ".join(later)


def test_no_import_cycle_between_modules():
    graph = {_module_name(p): {m for _, m in _imports(p)} for p in SOURCES}
    # a package's __init__ re-exporting its own modules is not a cycle of the code
    graph = {
        m: {d for d in deps if d in graph and not m.startswith(d + ".") and d != m}
        for m, deps in graph.items()
    }
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for d in sorted(graph[m]):
            if state.get(d) == 1:
                return stack[stack.index(d) :] + [d]
            if d not in state and (cycle := visit(d)):
                return cycle
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state and (cycle := visit(m)):
            pytest.fail("import cycle: " + " -> ".join(cycle))


def test_stage_packages_say_what_they_take_and_give():
    for stage in STAGES:
        if stage in ("api", "mitsuba_plugins"):
            continue
        init = ROOT / "sushi_prt" / stage / "__init__.py"
        doc = ast.get_docstring(ast.parse(init.read_text())) or ""
        assert len(doc.split()) >= 20 and "TODO" not in doc, f"{init}: docstring {doc!r}"
