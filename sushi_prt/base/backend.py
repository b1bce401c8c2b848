"""Choosing the Dr.Jit/Mitsuba back end: the one place that imports and configures them.

Dr.Jit 1.5's llvm backend aborts with LLVM 14/15 (``LLVM ERROR: Cannot select ... fminimum``).
Before drjit is imported, :func:`configure_llvm` points Dr.Jit at a libLLVM >= 16 through
``DRJIT_LIBLLVM_PATH`` (only if the file exists). :func:`mitsuba` sets the variant — ``llvm_ad_rgb``
by default, or ``$SUSHI_PRT_VARIANT`` (e.g. ``cuda_ad_rgb``) — and returns the module, so the
same code runs on a GPU where one exists. Code that names Dr.Jit array types (``Float64``,
``UInt32``, ...) takes them from :func:`array_namespace`, the namespace of that same variant
(``drjit.llvm.ad`` for ``llvm_ad_rgb``, ``drjit.cuda.ad`` for ``cuda_ad_rgb``), never from a
hard-coded ``drjit.llvm``.

Public names: :func:`configure_llvm`, :func:`mitsuba`, :func:`variant`,
:func:`array_namespace`, :func:`array_namespace_name`, :data:`DEFAULT_VARIANT`.
"""

from __future__ import annotations

import glob
import importlib
import os
import re
import sys
from pathlib import Path
from types import ModuleType

from .errors import SetupError

__all__ = [
    "DEFAULT_VARIANT",
    "array_namespace",
    "array_namespace_name",
    "configure_llvm",
    "mitsuba",
    "variant",
]

DEFAULT_VARIANT = "llvm_ad_rgb"
MIN_LLVM_MAJOR = 16

# A Mitsuba variant name: JIT back end, optional AD, colour representation, options. sushi-prt's
# kernels (symbolic loops, block sums) need a JIT back end, so scalar variants are refused.
_VARIANT_NAME = re.compile(
    r"(?P<backend>llvm|cuda)(?P<ad>_ad)?_(?:mono|rgb|spectral)(?:_polarized)?(?:_double)?"
)

_LIBRARY_DIRS = (
    "/usr/lib/x86_64-linux-gnu",
    "/usr/lib/aarch64-linux-gnu",
    "/usr/lib64",
    "/usr/lib",
    "/usr/local/lib",
)
_FIX_HINT = (
    "On Debian/Ubuntu run `apt-get install libllvm19` (the README's set-up commands do this), "
    "or point DRJIT_LIBLLVM_PATH at a libLLVM.so of version >= "
    f"{MIN_LLVM_MAJOR}."
)


def variant() -> str:
    """The Mitsuba variant sushi-prt runs on: ``$SUSHI_PRT_VARIANT`` or ``llvm_ad_rgb``."""
    return os.environ.get("SUSHI_PRT_VARIANT", DEFAULT_VARIANT)


def array_namespace_name(name: str | None = None) -> str:
    """Dotted name of the Dr.Jit array namespace of Mitsuba variant ``name`` (default
    :func:`variant`): ``"drjit.llvm.ad"`` for ``llvm_ad_rgb``, ``"drjit.cuda.ad"`` for
    ``cuda_ad_spectral``, ``"drjit.llvm"`` for ``llvm_rgb``. Pure: imports and initialises nothing.

    Raises :class:`SetupError` naming ``name`` when it is not a Mitsuba variant sushi-prt can run
    on (a JIT variant, ``llvm_*`` or ``cuda_*``).
    """
    source = " ($SUSHI_PRT_VARIANT)" if name is None else ""
    name = variant() if name is None else name
    match = _VARIANT_NAME.fullmatch(name) if isinstance(name, str) else None
    if match is None:
        raise SetupError(
            f"Mitsuba variant {name!r}{source} is not one sushi-prt can run on: expected a JIT "
            "variant such as 'llvm_ad_rgb' or 'cuda_ad_rgb'"
        )
    return f"drjit.{match['backend']}" + (".ad" if match["ad"] else "")


def array_namespace(name: str | None = None) -> ModuleType:
    """The Dr.Jit array namespace (module) of Mitsuba variant ``name`` (default
    :func:`variant`), e.g. ``drjit.llvm.ad``: where ``Float64``, ``UInt32``, ``Bool``, ... come
    from. Points Dr.Jit at a usable libLLVM first (:func:`configure_llvm`); importing the
    namespace does not initialise its back end (the first array does)."""
    module = array_namespace_name(name)
    configure_llvm()
    return importlib.import_module(module)


def _llvm_major(path: str) -> int | None:
    match = re.search(r"libLLVM[-.]?(?:so\.)?(\d+)", os.path.basename(path))
    return int(match.group(1)) if match else None


def find_libllvm() -> str | None:
    """Newest libLLVM shared library of a supported version on this machine, or None."""
    candidates = []
    patterns = ["libLLVM-*.so*", "libLLVM.so.*"]
    dirs = list(_LIBRARY_DIRS) + sorted(glob.glob("/usr/lib/llvm-*/lib"))
    for folder in dirs:
        for pattern in patterns:
            for path in glob.glob(os.path.join(folder, pattern)):
                major = _llvm_major(path)
                if major is not None and major >= MIN_LLVM_MAJOR and os.path.isfile(path):
                    candidates.append((major, os.path.realpath(path)))
    if not candidates:
        return None
    return max(candidates)[1]


def configure_llvm() -> None:
    """Point Dr.Jit at a usable libLLVM before it is imported (idempotent).

    Raises :class:`SetupError` with instructions when the llvm variant is selected and no
    libLLVM >= 16 can be found, or when ``DRJIT_LIBLLVM_PATH`` names a missing file.
    """
    if not variant().startswith("llvm"):
        return
    configured = os.environ.get("DRJIT_LIBLLVM_PATH")
    if configured:
        if not Path(configured).is_file():
            raise SetupError(f"DRJIT_LIBLLVM_PATH={configured!r} does not exist. {_FIX_HINT}")
        return
    if "drjit" in sys.modules:
        return  # too late to choose; mitsuba() checks that the backend works
    found = find_libllvm()
    if found is None:
        raise SetupError(
            f"No libLLVM >= {MIN_LLVM_MAJOR} found for Dr.Jit's llvm backend "
            f"(LLVM 14/15 abort with 'Cannot select ... fminimum'). {_FIX_HINT}"
        )
    os.environ["DRJIT_LIBLLVM_PATH"] = found


_MITSUBA = None


def mitsuba():
    """Import Mitsuba with sushi-prt's variant set; return ``mi``.

    sushi-prt's own plugins register when their modules are imported
    (:mod:`mitsuba_plugins`)."""
    global _MITSUBA
    if _MITSUBA is not None:
        return _MITSUBA
    configure_llvm()
    import drjit as dr
    import mitsuba as mi

    name = variant()
    jit = array_namespace_name(name).split(".")[1]  # "llvm" or "cuda"
    if not dr.has_backend(getattr(dr.JitBackend, jit.upper())):
        hint = _FIX_HINT if jit == "llvm" else f"Variant {name!r} needs a CUDA GPU and driver."
        raise SetupError(f"Dr.Jit could not initialise its {jit} backend. {hint}")
    if name not in mi.variants():
        raise SetupError(f"Mitsuba variant {name!r} is not available; have {mi.variants()}")
    mi.set_variant(name)
    _MITSUBA = mi
    return mi
