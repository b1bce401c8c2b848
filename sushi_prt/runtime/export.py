"""Second pass of the preprocessor: read saved PRT results and turn them into runtime data.

As in the talk, the first pass (:func:`sushi_prt.bake`) only simulates and saves; this pass
reads those results and

- writes texel targets: the transfer of a receiver with ``TexTargets(...)`` packed four
  coefficients per EXR file (channel-major, see :mod:`sushi_prt.surface.texel`), gutters grown by
  ``Dilation(n)`` texels, into ``<out>/textures/<name>.exr``;
- resamples per-vertex transfer simulated on a high-resolution mesh onto the object's
  ``runtime_mesh`` (closest point + barycentric, :mod:`sushi_prt.surface.resample`) and reports the
  error of that transfer;
- writes the per-vertex transfer of every vertex-target set as ``<out>/vertex/<object>.prt<i>.npy``
  ``(V, C, n²) float32`` (the runtime mesh's vertices when it has one).

``<out>/export.json`` lists every file written, with the resampling reports.

Public names: :func:`export`, :func:`texel_samples_of`.
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path

import numpy as np

from ..baking.preprocess import BakeResult
from ..baking.store import TransferSet
from ..base.atomic import atomic_write
from ..base.mesh import transform_normals, transform_points, vertex_normals
from ..config.scene import Scene
from ..surface import texel
from ..surface.resample import resample_vertex_data

__all__ = ["export", "texel_samples_of"]

log = logging.getLogger(__name__)


def texel_samples_of(ts: TransferSet) -> texel.TexelSamples:
    """The texel samples a texel-target set's rows refer to, rebuilt from the store."""
    layout = ts.layout
    xy = np.asarray(layout["texel_xy"], dtype=np.int64)
    width, height = (int(v) for v in layout["texel_resolution"])
    coverage = np.zeros((height, width), dtype=bool)
    coverage[xy[:, 1], xy[:, 0]] = True
    return texel.TexelSamples(
        resolution=(width, height),
        xy=xy,
        face=np.asarray(layout["texel_face"], dtype=np.int64),
        barycentric=np.asarray(layout["texel_barycentric"], dtype=np.float64),
        inside=np.asarray(layout["texel_inside"], dtype=bool),
        coverage=coverage,
    )


def export(scene: Scene, result: BakeResult, out: str | os.PathLike) -> dict:
    """Write the runtime data of ``result`` into folder ``out``; returns the export manifest."""
    out = Path(out)
    manifest: dict = {"texel_targets": [], "vertex": [], "resampled": []}
    for (name, index), ts in sorted(result.sets.items()):
        obj = scene.objects[name]
        settings = ts.meta["settings"]
        if ts.layout is not None:
            samples = texel_samples_of(ts)
            images = texel.pack_channels(ts.transfer, samples)
            paths = texel.write_targets(
                out / "textures",
                settings["tex_targets"],
                images,
                settings["dilation"],
                coverage=samples.coverage,
            )
            manifest["texel_targets"].append(
                {
                    "object": name,
                    "prt_index": index,
                    "files": [str(p.relative_to(out)) for p in paths],
                    "resolution": list(samples.resolution),
                    "dilation": settings["dilation"],
                    "uv_source": ts.meta.get("uv_source", "mesh"),
                }
            )
            continue
        transfer = ts.transfer
        if obj.runtime_mesh is not None:
            transfer, report = _to_runtime_mesh(obj, transfer)
            log.info("%s / PRT %d onto the runtime mesh: %s", name, index, report.summary())
            manifest["resampled"].append(
                {"object": name, "prt_index": index, "report": report.to_dict()}
            )
        path = out / "vertex" / f"{name}.prt{index}.npy"
        data = np.ascontiguousarray(transfer, dtype=np.float32)
        atomic_write(path, lambda tmp, data=data: np.save(open(tmp, "wb"), data))
        manifest["vertex"].append(
            {
                "object": name,
                "prt_index": index,
                "file": str(path.relative_to(out)),
                "shape": list(data.shape),
            }
        )
    text = json.dumps(manifest, indent=2, sort_keys=True)
    atomic_write(out / "export.json", lambda tmp: Path(tmp).write_text(text))
    return manifest


def _to_runtime_mesh(obj, transfer: np.ndarray):
    """Resample per-vertex transfer from the simulation mesh onto the runtime mesh."""
    sim = obj.mesh
    runtime = obj.runtime_mesh
    world = obj.world_from_object
    sim_vertices = transform_points(world, sim.vertices)
    runtime_vertices = transform_points(world, runtime.vertices)
    normals = (
        runtime.normals
        if runtime.normals is not None
        else vertex_normals(runtime.vertices, runtime.faces)
    )
    return resample_vertex_data(
        sim_vertices,
        sim.faces,
        transfer,
        runtime_vertices,
        runtime_normals=transform_normals(world, normals),
        runtime_faces=runtime.faces,
    )
