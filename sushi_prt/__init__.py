"""sushi-prt: a precomputed-radiance-transfer (PRT) baker on Mitsuba 3 and Dr.Jit.

The pipeline, one subpackage per stage (each imports only the stages before it)::

    base      errors, atomic files, the Dr.Jit/Mitsuba back end, meshes, images, measured media,
              Mitsuba scene helpers
    sh        SH maths: basis, rotation, projection, lights in SH, the transfer normalisation
    config    the shader header language, scene files, scene-file lights
    surface   surface samples (vertices, texels), UV rasters, textures, resampling
    sss       dipole subsurface scattering and the bake's SS pass
    baking    first pass: planning, units, passes, the local runner, the results store, bake()
    runtime   second pass and run time: export, relighting
    validate  Mitsuba's path tracer as the reference, per-pixel PRT, volpath, reports
    fitting   scattering coefficients fitted to images through a differentiable dipole

(`mitsuba_plugins` holds the Mitsuba plugins: the transfer integrator and the SH sky.) The stage
packages are named for what they do (``baking``, ``fitting``), so that the functions
:func:`bake` and :func:`fit` below keep their names.

Python API (each stage a function of its inputs; the command line is a front end over these)::

    scene = sushi_prt.Scene.load("scenes/default/hall.toml")
    scene = sushi_prt.Scene.from_dict({"object": [...], ...}, base_dir="scenes/default")
    result = sushi_prt.bake(scene, out="build/hall", seed=0)
    t = result.transfer("floor", index=0)          # (V, C, order**2) float32
    sushi_prt.export(scene, result, "build/hall/export")
    packed = sushi_prt.cpca(t, clusters=16, weights=16, high_quality=True)  # .reconstruct()
    relit = sushi_prt.relight(scene, result)        # {object: Relit}
    sushi_prt.report(scene, "build/report", result=result)
    summary = sushi_prt.fit(scene, "statue", "build/fit", index=2)  # σs', σa of the SSS statue

:func:`bake` (:mod:`sushi_prt.baking.preprocess`), :func:`export`
(:mod:`sushi_prt.runtime.export`), :func:`cpca` (:mod:`sushi_prt.runtime.cpca`),
:func:`relight` (:mod:`sushi_prt.runtime.relight`),
:func:`report` (:func:`sushi_prt.validate.report.make_report`), :func:`fit`
(:mod:`sushi_prt.fitting.scene`), :class:`Scene` and :class:`Camera`
(:mod:`sushi_prt.config.scene`).

Importing the package points Dr.Jit at a usable libLLVM (see :mod:`sushi_prt.base.backend`)
before anything imports drjit, and fails with one clear :class:`SetupError` where there is none.
"""

from .base.backend import configure_llvm as _configure_llvm
from .base.errors import (
    HeaderError,
    InputError,
    NotSupportedYetError,
    SceneError,
    SetupError,
    SushiPrtError,
)

_configure_llvm()

from .baking.preprocess import BakeResult, bake  # noqa: E402
from .config.scene import Camera, Scene  # noqa: E402
from .fitting.scene import fit  # noqa: E402
from .runtime.cpca import cpca  # noqa: E402
from .runtime.export import export  # noqa: E402
from .runtime.relight import relight  # noqa: E402
from .validate.report import make_report as report  # noqa: E402

__version__ = "0.1.0"

__all__ = [
    "BakeResult",
    "Camera",
    "HeaderError",
    "InputError",
    "NotSupportedYetError",
    "Scene",
    "SceneError",
    "SetupError",
    "SushiPrtError",
    "bake",
    "cpca",
    "export",
    "fit",
    "relight",
    "report",
]
