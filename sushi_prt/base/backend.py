"""Choosing the Dr.Jit/Mitsuba back end: the one place that imports and configures them.

Dr.Jit 1.5's llvm backend aborts with LLVM 14/15 (``LLVM ERROR: Cannot select ... fminimum``).
Before drjit is imported, :func:`configure_llvm` points Dr.Jit at a libLLVM >= 16 through
``DRJIT_LIBLLVM_PATH`` (only if the file exists). :func:`mitsuba` sets the variant — ``llvm_ad_rgb``
by default, or ``$SUSHI_PRT_VARIANT`` (e.g. ``cuda_ad_rgb``) — and returns the module, so the
same code runs on a GPU where one exists.

Public names: :func:`configure_llvm`, :func:`mitsuba`, :func:`variant`, :data:`DEFAULT_VARIANT`.
"""

from __future__ import annotations

import glob
import os
import re
import sys
from pathlib import Path

from .errors import SetupError

__all__ = ["DEFAULT_VARIANT", "configure_llvm", "mitsuba", "variant"]

DEFAULT_VARIANT = "llvm_ad_rgb"
MIN_LLVM_MAJOR = 16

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
    if name.startswith("llvm") and not dr.has_backend(dr.JitBackend.LLVM):
        raise SetupError(f"Dr.Jit could not initialise its llvm backend. {_FIX_HINT}")
    if name not in mi.variants():
        raise SetupError(f"Mitsuba variant {name!r} is not available; have {mi.variants()}")
    mi.set_variant(name)
    _MITSUBA = mi
    return mi
