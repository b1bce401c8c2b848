"""Thick-slab radiance of the dipole, photon beam diffusion (PBD) and the tabulated profile
against ``volpath``.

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

The tabulated profile (:mod:`sushi_prt.sss.tabulated`, ``SSSModel(tabulated)``): its slab
radiance F_t(η, 1) p_exit L from the Monte Carlo walks with the "normal" start (the bake's
default; exact for this view up to the walks' noise ``tab σ`` and the truncation ``trunc``), and
``cos rel`` the same with the "cosine" start (the view-averaged table; what a bake with it would
give along the normal). ``time`` is the table's build per channel (walks, seconds).

The figures: ``volpath`` the recovered reference radiance, ``dipole``, ``pbd`` and ``tab`` the
models' model / volpath − 1, ``pass`` whether |tab rel| <= 2 % (issue 13's goal) where volpath
>= 0.1, else whether |tab − volpath| <= 3σ + 0.005 (σ the reference's stderr, <= 0.003, plus
the tabulated value's own). Also the PBD total ρ split in multiple and single scattering.
Prints a table and writes ``benchmarks/results/sss_profiles.json`` (atomically).

Options: ``--walks N`` (default :data:`sushi_prt.sss.tabulated.DEFAULT_WALKS`), ``--no-cosine``
(skip the cosine-start tables, half the time).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from sushi_prt.base import materials
from sushi_prt.base.atomic import atomic_write
from sushi_prt.sss import profiles, tabulated
from sushi_prt.validate.volpath import dipole_slab_radiance

RESULTS = Path(__file__).parent / "results" / "sss_profiles.json"
GOAL = 0.02  # issue 13 §1: within 2 % of volpath ...
JUDGED = 0.1  # ... where the reference radiance is >= 0.1
REFERENCE_STDERR = 0.003  # the recovered table's stderr bound (16 384 spp, docstring)
FLOOR = 0.005  # below JUDGED: within 3σ + this (absolute)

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
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--walks", type=int, default=tabulated.DEFAULT_WALKS)
    parser.add_argument("--no-cosine", action="store_true")
    args = parser.parse_args()
    rows = []
    print("slab radiance along the normal, L = 1, subsurface part; rel = model / volpath - 1")
    print(
        f"{'material':<11} {'ch':>2} {'volpath':>8} {'dipole':>7} {'pbd':>7} {'tab':>7} "
        f"{'tab σ':>7} {'trunc':>7} {'cos rel':>7} {'pass':>4} {'time':>6}"
    )
    start = time.perf_counter()
    passed = judged = 0
    names = sorted(materials.MATERIALS)
    for done, name in enumerate(names):
        m = materials.material(name)
        dipole = dipole_slab_radiance(m)
        volpath = dipole / (1.0 + np.array(DIPOLE_REL[name]))
        pbd = profiles.pbd_slab_radiance(m)
        ms, ss = profiles.total_reflectance(m, parts=True)
        t0 = time.perf_counter()
        tab = tabulated.tabulated_profile(m, walks=args.walks)
        build = (time.perf_counter() - t0) / 3.0
        normal = tabulated.tabulated_slab_radiance(tab)
        exit_ = normal / np.array([t.p_exit for t in tab.tables])
        cosine = None
        if not args.no_cosine:
            cos_tab = tabulated.tabulated_profile(m, walks=args.walks, start="cosine")
            cosine = tabulated.tabulated_slab_radiance(cos_tab)
        for c, channel in enumerate("RGB"):
            table = tab.tables[c]
            sigma = float(exit_[c] * table.stderr)
            rel = float(normal[c] / volpath[c] - 1.0)
            if volpath[c] >= JUDGED:
                ok = abs(rel) <= GOAL
                judged += 1
                passed += ok
            else:
                bound = 3.0 * np.hypot(REFERENCE_STDERR, sigma) + FLOOR
                ok = abs(normal[c] - volpath[c]) <= bound
                judged += 1
                passed += ok
            cos_rel = None if cosine is None else float(cosine[c] / volpath[c] - 1.0)
            cos_text = "-" if cos_rel is None else f"{cos_rel:+.3f}"
            print(
                f"{name:<11} {channel:>2} {volpath[c]:>8.4f} {DIPOLE_REL[name][c]:>+7.3f} "
                f"{pbd[c] / volpath[c] - 1.0:>+7.3f} {rel:>+7.3f} {sigma:>7.1e} "
                f"{table.truncated:>7.1e} {cos_text:>7} {'yes' if ok else 'no':>4} "
                f"{build:>6.1f}"
            )
            rows.append(
                {
                    "material": name,
                    "channel": channel,
                    "volpath": float(volpath[c]),
                    "dipole": float(dipole[c]),
                    "pbd": float(pbd[c]),
                    "tabulated": float(normal[c]),
                    "tabulated_stderr": sigma,
                    "tabulated_truncated": table.truncated,
                    "tabulated_cosine": None if cosine is None else float(cosine[c]),
                    "dipole_rel": DIPOLE_REL[name][c],
                    "pbd_rel": float(pbd[c] / volpath[c] - 1.0),
                    "tabulated_rel": rel,
                    "tabulated_cosine_rel": cos_rel,
                    "pbd_rho_ms": float(ms[c]),
                    "pbd_rho_ss": float(ss[c]),
                    "alpha_prime": float(m.alpha_prime[c]),
                    "table_build_s_per_channel": build,
                    "mean_steps": table.mean_steps,
                    "relative_test": bool(volpath[c] >= JUDGED),
                    "within_goal": bool(ok),
                }
            )
        elapsed = time.perf_counter() - start
        eta = elapsed / (done + 1) * (len(names) - done - 1)
        print(f"  [{done + 1}/{len(names)}] {elapsed:.0f} s, eta {eta:.0f} s", flush=True)
    seconds = time.perf_counter() - start
    print(f"tabulated within the goal: {passed} of {judged} channels; {seconds:.1f} s")
    text = (
        json.dumps(
            {
                "benchmark": "sss_profiles",
                "reference": "volpath recovered from README's dipole/volpath table, 16384 spp",
                "goal_relative": GOAL,
                "judged_where_volpath_at_least": JUDGED,
                "walks": args.walks,
                "passed": int(passed),
                "judged": int(judged),
                "time_s": seconds,
                "loadavg": Path("/proc/loadavg").read_text().split()[:3]
                if Path("/proc/loadavg").exists()
                else None,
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
