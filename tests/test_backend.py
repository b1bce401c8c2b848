"""Back-end selection: a usable libLLVM is found, and a missing one fails with one clear message."""

from __future__ import annotations

import os
import subprocess
import sys

from sushi_prt.base import backend


def test_finds_a_supported_libllvm():
    path = backend.find_libllvm()
    assert path is not None and os.path.isfile(path)
    assert backend._llvm_major(path) >= backend.MIN_LLVM_MAJOR, path


def test_variant_is_chosen_in_one_place(mi):
    assert backend.variant() == os.environ.get("SUSHI_PRT_VARIANT", "llvm_ad_rgb")
    assert mi.variant() == backend.variant()


def test_missing_libllvm_fails_with_instructions():
    env = dict(os.environ, DRJIT_LIBLLVM_PATH="/nonexistent/libLLVM.so.19")
    done = subprocess.run(
        [sys.executable, "-c", "import sushi_prt"], env=env, capture_output=True, text=True
    )
    assert done.returncode != 0
    assert "SetupError" in done.stderr and "apt-get install libllvm19" in done.stderr, done.stderr
