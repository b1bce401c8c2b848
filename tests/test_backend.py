"""Back-end selection: a usable libLLVM is found, ``$SUSHI_PRT_VARIANT`` reaches Mitsuba, and a
missing libLLVM fails with one clear message."""

from __future__ import annotations

import ctypes
import os
import subprocess
import sys

from sushi_prt.base import backend


def test_finds_a_supported_libllvm():
    """The library found reports its own version (``LLVMGetVersion``, LLVM >= 16's C API): not
    the file name the search went by."""
    path = backend.find_libllvm()
    assert path is not None and os.path.isfile(path)
    library = ctypes.CDLL(path)
    assert hasattr(library, "LLVMGetVersion"), f"{path}: no LLVMGetVersion (LLVM < 16)"
    major, minor, patch = ctypes.c_uint(), ctypes.c_uint(), ctypes.c_uint()
    library.LLVMGetVersion(ctypes.byref(major), ctypes.byref(minor), ctypes.byref(patch))
    assert major.value >= backend.MIN_LLVM_MAJOR, (path, major.value, minor.value, patch.value)


def test_the_variant_environment_variable_reaches_mitsuba():
    """``mitsuba()`` runs Mitsuba in the variant ``$SUSHI_PRT_VARIANT`` names (a fresh process:
    the variant is chosen once per process)."""
    code = "from sushi_prt.base.backend import mitsuba; print(mitsuba().variant())"
    env = dict(os.environ, SUSHI_PRT_VARIANT="llvm_ad_mono")
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == "llvm_ad_mono", done.stdout


def test_missing_libllvm_fails_with_instructions():
    env = dict(os.environ, DRJIT_LIBLLVM_PATH="/nonexistent/libLLVM.so.19")
    done = subprocess.run(
        [sys.executable, "-c", "import sushi_prt"], env=env, capture_output=True, text=True
    )
    assert done.returncode != 0
    assert "SetupError" in done.stderr and "apt-get install libllvm19" in done.stderr, done.stderr
