"""Thick-slab radiance of the dipole and of photon beam diffusion (PBD) against ``volpath``.

Run::

    .venv/bin/python benchmarks/sss_profiles.py

For the 12 measured materials (:data:`sushi_prt.base.materials.MATERIALS`) the radiance leaving a
flat semi-infinite slab along its normal under a uniform sky L = 1 (subsurface part only) by the
classical dipole (:func:`sushi_prt.validate.volpath.dipole_slab_radiance`) and by PBD
(:func:`sushi_prt.sss.profiles.pbd_slab_radiance`), compared per channel with Mitsuba's
``volpath`` reference. The reference is recovered from the README's measured table (below:
:data:`DIPOLE_REL`), volpath = dipole / (1 + rel): that table was measured by
``benchmarks/sss_reference.py`` (16 384 spp, stderr <= 0.003, rel rounded to 0.1 %), so it is an
independent reference, not an output of the new model. Its error: the stderr plus the rounding
(±0.0005 of volpath relative). Confirmed 2026-12-18: ``benchmarks/sss_reference.py --spp 16384``
(seed 0, all 12 materials, 2 min on the 2-core machine) reproduces every recovered value within
0.05 % relative (the rounding), and skin1 at 4096 spp lies within 1σ of it.

The figures: ``volpath`` the recovered reference radiance, ``dipole`` and ``pbd`` the models'
model / volpath − 1, ``pass`` whether |pbd rel| <= 2 % (issue 13's goal), judged where volpath
>= 0.1 (elsewhere ``-``). Also the PBD total ρ split in multiple and single scattering.
Prints a table and writes ``benchmarks/results/sss_profiles.json`` (atomically).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from sushi_prt.base import materials
from sushi_prt.base.atomic import atomic_write
from sushi_prt.sss import profiles
from sushi_prt.validate.volpath import dipole_slab_radiance

RESULTS = Path(__file__).parent / "results" / "sss_profiles.json"
GOAL = 0.02  # issue 13 §1: within 2 % of volpath ...
JUDGED = 0.1  # ... where the reference radiance is >= 0.1

#: dipole / volpath − 1 per material (R, G, B) on a thick slab, normal view, constant sky:
#: README.md, section "Measured" → "Subsurface scattering", bullet "Dipole vs `volpath` on a
#: thick slab" (README line 1443–1447 at commit 1fad370; added in commit 59c417d,
#: 2026-12-14), measured by benchmarks/sss_reference.py at 16 384 spp, stderr <= 0.003, values
#: rounded to 0.1 %. Spectralon is one figure for all three channels.
DIPOLE_REL: dict[str, tuple[float, float, float]] = {
    "apple": (-0.069, -0.070, -0.078),
    "chicken1": (-0.047, +0.040, +0.063),
    "chicken2": (-0.049, +0.036, +0.075),
    "cream": (-0.061, -0.064, -0.073),
    "ketchup": (+0.032, +0.034, -0.151),
    "marble": (-0.098, -0.099, -0.099),
    "potato": (-0.075, -0.080, +0.004),
    "skimmilk": (-0.072, -0.071, -0.076),
    "skin1": (-0.073, -0.005, +0.060),
    "skin2": (-0.080, -0.072, -0.053),
    "spectralon": (-0.061, -0.061, -0.061),
    "wholemilk": (-0.066, -0.067, -0.072),
}


def main() -> None:
    rows = []
    print("slab radiance along the normal, L = 1, subsurface part; rel = model / volpath - 1")
    print(
        f"{'material':<11} {'ch':>2} {'volpath':>8} {'dipole rel':>10} {'pbd rel':>8} "
        f"{'pass':>4} {'rho_ms':>7} {'rho_ss':>7}"
    )
    start = time.perf_counter()
    passed = judged = 0
    for name in sorted(materials.MATERIALS):
        m = materials.material(name)
        dipole = dipole_slab_radiance(m)
        volpath = dipole / (1.0 + np.array(DIPOLE_REL[name]))
        pbd = profiles.pbd_slab_radiance(m)
        ms, ss = profiles.total_reflectance(m, parts=True)
        for c, channel in enumerate("RGB"):
            rel = float(pbd[c] / volpath[c] - 1.0)
            ok = None
            if volpath[c] >= JUDGED:
                ok = abs(rel) <= GOAL
                judged += 1
                passed += ok
            mark = "-" if ok is None else ("yes" if ok else "no")
            print(
                f"{name:<11} {channel:>2} {volpath[c]:>8.4f} {DIPOLE_REL[name][c]:>+10.3f} "
                f"{rel:>+8.3f} {mark:>4} {ms[c]:>7.4f} {ss[c]:>7.4f}"
            )
            rows.append(
                {
                    "material": name,
                    "channel": channel,
                    "volpath": float(volpath[c]),
                    "dipole": float(dipole[c]),
                    "pbd": float(pbd[c]),
                    "dipole_rel": DIPOLE_REL[name][c],
                    "pbd_rel": rel,
                    "pbd_rho_ms": float(ms[c]),
                    "pbd_rho_ss": float(ss[c]),
                    "judged": ok is not None,
                    "within_goal": ok,
                }
            )
    seconds = time.perf_counter() - start
    print(f"PBD within {GOAL:.0%}: {passed} of {judged} judged channels; {seconds:.1f} s")
    text = (
        json.dumps(
            {
                "benchmark": "sss_profiles",
                "reference": "volpath recovered from README's dipole/volpath table, 16384 spp",
                "goal_relative": GOAL,
                "judged_where_volpath_at_least": JUDGED,
                "passed": passed,
                "judged": judged,
                "time_s": seconds,
                "rows": rows,
            },
            indent=2,
        )
        + "\n"
    )
    atomic_write(RESULTS, lambda tmp: Path(tmp).write_text(text))
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
