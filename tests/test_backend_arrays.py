"""Dr.Jit array types come from one place: the namespace of the chosen Mitsuba variant.

The mapping is checked for llvm and cuda names without initialising CUDA (the pure
:func:`array_namespace_name`), against Mitsuba's own types for the variant in use, and no module
outside :mod:`sushi_prt.base.backend` names a Dr.Jit back end's arrays itself.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from sushi_prt.base import backend
from sushi_prt.base.errors import SetupError

ROOT = Path(__file__).resolve().parents[1]

NAMESPACES = {
    "llvm_ad_rgb": "drjit.llvm.ad",
    "llvm_ad_mono": "drjit.llvm.ad",
    "llvm_ad_spectral_polarized": "drjit.llvm.ad",
    "cuda_ad_rgb": "drjit.cuda.ad",
    "cuda_ad_spectral": "drjit.cuda.ad",
    "llvm_rgb": "drjit.llvm",
    "cuda_mono": "drjit.cuda",
}


@pytest.mark.parametrize("variant", sorted(NAMESPACES))
def test_variant_maps_to_its_namespace(variant):
    got = backend.array_namespace_name(variant)
    assert got == NAMESPACES[variant], f"{variant}: {got} vs {NAMESPACES[variant]}"


@pytest.mark.parametrize(
    "variant", ["scalar_rgb", "llvm_ad_rbg", "metal_ad_rgb", "", "LLVM_AD_RGB"]
)
def test_unknown_variant_raises_setup_error_naming_it(variant):
    with pytest.raises(SetupError) as caught:
        backend.array_namespace_name(variant)
    assert repr(variant) in str(caught.value), caught.value


def test_default_is_the_chosen_variant(mi):
    """Against Mitsuba's own types: the namespace holds ``mi.Float`` of the variant in use."""
    name = backend.array_namespace_name()
    assert name == backend.array_namespace_name(backend.variant())
    arrays = backend.array_namespace()
    assert arrays.__name__ == name
    assert mi.Float.__module__ == name, f"{mi.Float.__module__} vs {name}"
    assert arrays.Float is mi.Float and arrays.UInt32 is mi.UInt32


def test_fitting_uses_the_variants_types():
    from sushi_prt.fitting import model

    arrays = backend.array_namespace()
    assert model.Float64 is arrays.Float64 and model.UInt32 is arrays.UInt32
    assert model.Bool is arrays.Bool


def _backend_array_uses(path: Path) -> list[str]:
    """``drjit.llvm``/``drjit.cuda`` (and ``dr.``) named in code: imports and attributes."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module]
        elif (
            isinstance(node, ast.Attribute)
            and node.attr in ("llvm", "cuda")
            and isinstance(node.value, ast.Name)
            and node.value.id in ("dr", "drjit")
        ):
            names = [f"{node.value.id}.{node.attr}"]
        found += [
            f"line {node.lineno}: {n}"
            for n in names
            if n.split(".")[0] in ("dr", "drjit") and n.split(".")[1:2] in (["llvm"], ["cuda"])
        ]
    return found


SOURCES = [
    p
    for folder in ("sushi_prt", "mitsuba_plugins", "benchmarks")
    for p in sorted((ROOT / folder).rglob("*.py"))
    if p != ROOT / "sushi_prt" / "base" / "backend.py"
]


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_module_names_a_backends_arrays(path):
    uses = _backend_array_uses(path)
    assert not uses, (
        f"{path.relative_to(ROOT)} names Dr.Jit back-end arrays; take them from "
        f"sushi_prt.base.backend.array_namespace(): {uses}"
    )
