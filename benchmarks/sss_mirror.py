"""The report's SSS mirror term, unshadowed against traced, on the 12 mm skin1 ball on a ground.

Run::

    .venv/bin/python benchmarks/sss_mirror.py [--subdivisions 5] [--walks 64] [--spp 128]
        [--resolution 64 48] [--lights sky sun] [--ground receiver blocker]

The scene is ``benchmarks/sss_walk.py --ground``'s: the ball (``SSSModel(walk)``, ``--walks``
per vertex and channel, ``Bounces(2)``) on a 6 × 6 ground of albedo 0.3 seen by the fit scene's
camera, the ground either a mono receiver (``Rays(256)``: its baked radiance is known) or a
blocker (as in ``sss_walk.py``: what the ball mirrors there is unknown, 0). For each lighting and
ground, the ball's pixels of the baked image are made twice from the same bake: with the
boundary's mirror reflection of the unshadowed SH sky (``boundary_view_terms``: the report
before issue 13's mirror fix) and with the mirror rays traced
(:func:`sushi_prt.validate.baked.boundary_mirror`: what the report does now); each against
``volpath`` (2 × ``--spp``, the ball's pixels only), as relative RMSE with the reference's noise
removed in quadrature (the report's measure). Also: what the mirror rays see (sky / receivers /
blockers). Prints a table, writes ``benchmarks/results/sss_mirror.json`` (with the load
average).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

import sushi_prt
from sushi_prt.base.atomic import atomic_write
from sushi_prt.config.scene import Camera

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "benchmarks"))

from sss_walk import LIGHTS, _eta, ball_error  # noqa: E402


def scene_of(light: str, ground: str, walks: int, subdivisions: int, resolution):
    from conftest import grid_plane, icosphere

    scene = sushi_prt.Scene("ball", mm_per_unit=10.0)
    header = (
        f"PrtReceiver0 SHOrder(3) Rays({walks}) Spectral(1) Bounces(2) SSS(1) "
        "SSSMaterial(skin1) SSSModel(walk)"
    )
    scene.add_object("ball", mesh=icosphere(subdivisions, 0.6, (0.0, 0.6, 0.0)), shader=header)
    shader = (
        "PrtReceiver0 SHOrder(3) Rays(256) Bounces(2) DiffuseCoef(0.3)"
        if ground == "receiver"
        else "PrtBlocker0 DiffuseCoef(0.3)"
    )
    scene.add_object("ground", mesh=grid_plane(6.0, 16), shader=shader)
    scene.add_light_group(light, [0], [LIGHTS[light]])
    scene.camera = Camera(
        origin=(0.0, 1.5, 4.0), target=(0.0, 0.4, 0.0), fov=35.0, resolution=tuple(resolution)
    )
    return scene


def ball_images(scene, result, sky, hits):
    """The ball's pixels of the baked image with the unshadowed and the traced mirror term."""
    from sushi_prt.base.backend import mitsuba
    from sushi_prt.base.mesh import mean_edge_length
    from sushi_prt.base.mitsuba_scene import camera_rays
    from sushi_prt.config.scene import world_shape
    from sushi_prt.sh.transfer import boundary_view_terms
    from sushi_prt.surface.samples import ORIGIN_EDGE_FRACTION, world_normals
    from sushi_prt.validate.baked import baked_at_hits, boundary_mirror, interpolate_at_hits

    obj = scene.objects["ball"]
    ts = result.sets[("ball", 0)]
    values, mine = baked_at_hits(scene, ts, 0, sky, hits)
    faces = obj.mesh.faces
    normals = interpolate_at_hits(hits, 0, faces, world_normals(obj))[0][mine]
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    vertices = world_shape(obj).vertices
    points = interpolate_at_hits(hits, 0, faces, vertices)[0][mine]
    lift = ORIGIN_EDGE_FRACTION * mean_edge_length(vertices, faces)
    offsets = interpolate_at_hits(hits, 0, faces, lift[:, None])[0][mine, 0]
    view = camera_rays(mitsuba(), scene.camera)[1][mine]
    eta = ts.meta["settings"]["subsurface"]["eta"]
    fresnel, unshadowed = boundary_view_terms(sky, normals, view, eta)
    traced = boundary_mirror(scene, 0, result.sets, sky, points, normals, view, eta, offsets)
    shape = (*scene.camera.resolution[::-1], 3)
    images = {}
    for tag, mirror in (("unshadowed", unshadowed), ("traced", traced.radiance)):
        image = np.zeros((len(mine), 3))
        image[mine] = fresnel[:, None] * values[mine] + mirror
        images[tag] = image.reshape(shape)
    return images, traced.counts


def main() -> None:
    from sushi_prt.runtime.relight import light_group_signals
    from sushi_prt.sss.subsurface import media
    from sushi_prt.validate.pixels import primary_hits
    from sushi_prt.validate.reference import traceable_sky
    from sushi_prt.validate.volpath import volpath_image

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--subdivisions", type=int, default=5)
    parser.add_argument("--walks", type=int, default=64)
    parser.add_argument("--spp", type=int, default=128)
    parser.add_argument("--resolution", type=int, nargs=2, default=[64, 48])
    parser.add_argument("--lights", nargs="+", default=["sky", "sun"], choices=sorted(LIGHTS))
    parser.add_argument("--ground", nargs="+", default=["receiver", "blocker"])
    parser.add_argument("--out", default=str(RESULTS / "sss_mirror.json"))
    args = parser.parse_args()
    rows = []
    for light in args.lights:
        for ground in args.ground:
            print(f"{light}, ground {ground}:", flush=True)
            scene = scene_of(light, ground, args.walks, args.subdivisions, args.resolution)
            started = time.perf_counter()
            result = sushi_prt.bake(scene, progress=_eta("bake"))
            bake_s = time.perf_counter() - started
            sky, _, _ = traceable_sky(light_group_signals(scene.light_groups[0], 3))
            hits = primary_hits(scene, 0, scene.camera)
            mask = (hits.member == 0).reshape(args.resolution[::-1])
            common = {"environment": sky, "spp": args.spp, "subsurface": media(scene, 0)}
            common.update(mm_per_unit=scene.mm_per_unit, pixels=mask)
            refs = [
                volpath_image(
                    scene, 0, scene.camera, seed=s, progress=_eta(f"volpath {k + 1}/2"), **common
                )[0]
                for k, s in enumerate((0, 7919))
            ]
            images, counts = ball_images(scene, result, sky.coeffs, hits)
            row = {"light": light, "ground": ground, "bake_s": bake_s, "mirror_rays": counts}
            for tag, image in images.items():
                row[tag] = ball_error(image, *refs, mask)
            rows.append(row)
            print(
                f"  unshadowed {100 * row['unshadowed']['error']:.1f} %, traced "
                f"{100 * row['traced']['error']:.1f} % (noise "
                f"{100 * row['traced']['reference_noise']:.2f} %), mirror rays {counts}",
                flush=True,
            )
    summary = {"args": vars(args), "rows": rows, "load_average": os.getloadavg()}
    RESULTS.mkdir(parents=True, exist_ok=True)
    text = json.dumps(summary, indent=2)
    atomic_write(Path(args.out), lambda tmp: Path(tmp).write_text(text))
    print("\n| light | ground | unshadowed mirror | traced mirror | mirror rays sky/recv/block |")
    print("|---|---|---|---|---|")
    for r in rows:
        c = r["mirror_rays"]
        print(
            f"| {r['light']} | {r['ground']} | {100 * r['unshadowed']['error']:.1f} % | "
            f"{100 * r['traced']['error']:.1f} % | {c['sky']}/{c['receivers']}/{c['blockers']} |"
        )
    print(f"load average {summary['load_average']}")


if __name__ == "__main__":
    main()
