"""sushi-prt: a precomputed-radiance-transfer (PRT) baker on Mitsuba 3 and Dr.Jit.

Pipeline (one module or package per stage)::

    config (header, scene) -> simulate (surface samples, Mitsuba integrator) -> transfer
    -> store (results) -> relight (runtime)

Python API::

    scene = sushi_prt.Scene.load("scenes/default/hall.toml")
    result = sushi_prt.bake(scene, out="build/hall", seed=0)
    t = result.transfer("floor", index=0)          # (V, C, order**2) float32

Importing the package points Dr.Jit at a usable libLLVM (see :mod:`sushi_prt.backend`) before
anything imports drjit, and fails with one clear :class:`SetupError` where there is none.
"""

from .backend import configure_llvm as _configure_llvm
from .errors import (
    HeaderError,
    InputError,
    NotSupportedYetError,
    SceneError,
    SetupError,
    SushiPrtError,
)

_configure_llvm()

from .config.scene import Scene  # noqa: E402
from .preprocess import BakeResult, bake  # noqa: E402

__version__ = "0.1.0"

__all__ = [
    "BakeResult",
    "HeaderError",
    "InputError",
    "NotSupportedYetError",
    "Scene",
    "SceneError",
    "SetupError",
    "SushiPrtError",
    "bake",
]
