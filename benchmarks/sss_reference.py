"""Dipole vs volumetric path tracing: a thick flat slab of each measured material.

Run::

    .venv/bin/python benchmarks/sss_reference.py [--spp 16384] [--seed 0] [--material skin1 ...]
                                                 [--variants]

For each material of :data:`sushi_prt.base.materials.MATERIALS` (Jensen et al. 2001, Figure 5)
a slab of thickness T = clip(10 / min σtr, 60, 200) mm and width 4 T (the semi-infinite limit: the
light that reaches the bottom or the sides is at most e⁻¹⁰ of the light that enters) under a
constant sky of radiance 1 is traced with :func:`sushi_prt.validate.volpath.volpath_radiance`
(smooth dielectric boundary around a homogeneous isotropic medium of σs = σs', σa; split channels,
no Russian roulette, unbounded depth), looking straight down at a point near the centre of the
top face. From the estimate the mirror reflection of the smooth boundary, F_r(η, 1) = 1 −
F_t(η, 1), is subtracted exactly: what is left is the subsurface radiance, which is compared
per channel R, G, B with the dipole's F_t(η, 1) (1 − F_dr,ext) R_d,total
(:func:`sushi_prt.validate.volpath.dipole_slab_radiance`).

The figures: ``volpath`` the subsurface radiance ± its standard error over ``--spp`` samples,
``dipole`` the model, ``rel`` = dipole / volpath − 1 (the model's error, not the reference's:
expect a few % for thick high-albedo media, more for strongly absorbing channels, where the
dipole's point source at depth 1/σt' and its missing single scattering matter), ``time`` the
wall time of the trace (three channel passes, scene set-up included). Spectralon absorbs
nothing: its slab sends back all light (volpath = F_t(η, 1) exactly), the dipole loses the
share F_dr,ext on the way in.

``--variants`` also traces each slab with Mitsuba's defaults that :mod:`sushi_prt.validate.volpath`
turns off: Russian roulette from depth 5, and all three channels in one pass (spectral MIS),
to show their bias; their standard errors are not to be trusted (heavy-tailed weights).

Prints a table and writes ``benchmarks/results/sss_reference.json``. Machines are shared:
compare times measured in the same run.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np
import trimesh

import sushi_prt
from sushi_prt.base import materials
from sushi_prt.sh.transfer import diffuse_transmittance
from sushi_prt.validate.volpath import dipole_slab_radiance, volpath_radiance

RESULTS = Path(__file__).parent / "results" / "sss_reference.json"
THICKNESS_MM = (60.0, 200.0)  # clip range of the slab thickness
DIFFUSION_LENGTHS = 10.0  # slab thickness in diffusion lengths 1/σtr (slowest channel)
QUERY = np.array([[1.3, 0.0, 2.1]])  # mm from the top face's centre, off its diagonal edge
HEADER = "PrtReceiver0 SHOrder(3)"


def slab_thickness(material: materials.DipoleMaterial) -> float:
    """T = clip(10 / min σtr, 60, 200) mm (no absorption: 60 mm, the answer is exact anyway)."""
    sigma_tr = float(material.sigma_tr.min())
    if sigma_tr == 0:
        return THICKNESS_MM[0]
    return float(np.clip(DIFFUSION_LENGTHS / sigma_tr, *THICKNESS_MM))


def slab_scene(thickness: float) -> sushi_prt.Scene:
    """A closed box 4T × T × 4T (mm, outward faces) with its top face at y = 0."""
    box = trimesh.creation.box((4 * thickness, thickness, 4 * thickness))
    vertices = np.asarray(box.vertices) - [0.0, thickness / 2, 0.0]
    scene = sushi_prt.Scene(mm_per_unit=1.0)
    scene.add_object("slab", mesh=(vertices, np.asarray(box.faces)), shader=HEADER)
    return scene


def trace(scene, material, spp, seed, **options):
    start = time.perf_counter()
    ref = volpath_radiance(
        scene,
        0,
        QUERY,
        [[0.0, 1.0, 0.0]],
        subsurface={"slab": material},
        spp=spp,
        seed=seed,
        **options,
    )
    return ref.mean[0], ref.stderr[0], time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spp", type=int, default=16384)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--material", nargs="*", default=sorted(materials.MATERIALS))
    parser.add_argument("--variants", action="store_true", help="also Mitsuba's RR and MIS")
    args = parser.parse_args()

    rows = []
    print(
        f"slab radiance along the normal under L = 1, {args.spp} spp; subsurface part "
        "(mirror reflection removed); rel = dipole / volpath - 1; R G B"
    )
    print(
        f"{'material':<11} {'eta':>4} {'T mm':>5} {'T*str':>6}  {'volpath':^20}  "
        f"{'± stderr':^20}  {'dipole':^20}  {'rel':^23} {'time s':>7}"
    )
    for name in args.material:
        m = materials.material(name)
        thickness = slab_thickness(m)
        mirror = 1.0 - float(materials.fresnel_transmittance(1.0, m.eta))
        scene = slab_scene(thickness)
        total, stderr, seconds = trace(scene, m, args.spp, args.seed)
        volpath = total - mirror
        model = dipole_slab_radiance(m)
        relative = model / volpath - 1.0
        row = {
            "material": name,
            "eta": m.eta,
            "sigma_s_prime_per_mm": m.sigma_s_prime.tolist(),
            "sigma_a_per_mm": m.sigma_a.tolist(),
            "thickness_mm": thickness,
            "width_mm": 4 * thickness,
            "thickness_in_diffusion_lengths": (thickness * m.sigma_tr).tolist(),
            "mirror_reflection": mirror,
            "diffuse_transmittance": diffuse_transmittance(m.eta),
            "volpath_total": total.tolist(),
            "volpath_subsurface": volpath.tolist(),
            "volpath_stderr": stderr.tolist(),
            "dipole": model.tolist(),
            "dipole_over_volpath_minus_1": relative.tolist(),
            "time_s": seconds,
        }
        depth = float((thickness * m.sigma_tr).min())
        print(
            f"{name:<11} {m.eta:>4.2f} {thickness:>5.0f} {depth:>6.1f}  {_triple(volpath)}  "
            f"{_triple(stderr)}  {_triple(model)}  {_triple(relative, '+7.3f')} {seconds:>7.2f}"
        )
        if args.variants:
            for label, options in [
                ("rr_depth=5", {"rr_depth": 5}),
                ("one RGB pass", {"split_channels": False}),
            ]:
                value, error, took = trace(scene, m, args.spp, args.seed, **options)
                row[label] = {
                    "volpath_subsurface": (value - mirror).tolist(),
                    "volpath_stderr": error.tolist(),
                    "time_s": took,
                }
                print(
                    f"{'  ' + label:<30}  {_triple(value - mirror)}  {_triple(error)}  "
                    f"{'':20}  {_triple(model / (value - mirror) - 1.0, '+7.3f')} {took:>7.2f}"
                )
        rows.append(row)

    import drjit
    import mitsuba

    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(
        json.dumps(
            {
                "benchmark": "sss_reference",
                "spp": args.spp,
                "seed": args.seed,
                "query_point_mm": QUERY[0].tolist(),
                "environment": "constant radiance 1",
                "integrator": "volpath, max_depth -1, no Russian roulette, split channels",
                "versions": {
                    "python": platform.python_version(),
                    "numpy": np.__version__,
                    "mitsuba": mitsuba.__version__,
                    "drjit": drjit.__version__,
                    "sushi_prt": sushi_prt.__version__
                    if hasattr(sushi_prt, "__version__")
                    else None,
                },
                "machine": platform.platform(),
                "rows": rows,
            },
            indent=2,
        )
        + "\n"
    )
    print(f"wrote {RESULTS}")


def _triple(values, spec: str = "6.4f") -> str:
    return " ".join(f"{v:{spec}}" for v in values)


if __name__ == "__main__":
    main()
