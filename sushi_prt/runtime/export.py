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

- writes ``<out>/scene.glb``, the runtime scene in glTF 2.0 with the PRT data in the
  ``SUSHI_prt`` extension (:mod:`sushi_prt.runtime.gltf`; specification in
  ``docs/extensions/SUSHI_prt/``).

An object's ``bc3`` policy (scene file; :mod:`sushi_prt.runtime.bc3`) also writes the targets it
chooses as BC3 (DXT5) ``<out>/textures/<name>.dds`` with a ``<name>.dds.json`` sidecar (the EXR
is written as well); each texel-target entry's ``bc3`` gives the ``policy`` and, per compressed
target, its file, ``format`` ``"BC3"``, per-channel ``scale`` and ``bias`` (value = code / 255 ·
scale + bias) and ``error`` (RMS and max abs of the decoded texture against the float transfer
over the covered texels). For a CPCA texel set the targets are its weight targets (below): the
chosen ones are written as DDS of the undilated weights, dilated as the EXR, and the ``error``
is that of the weights (the decoded ``q / 127``).

CPCA (a receiver with ``PCAWeightVectors``, :mod:`sushi_prt.runtime.cpca`) replaces the raw
transfer, at the runtime's stored precision (:func:`sushi_prt.runtime.cpca.compress_set`: D3DX's
normalisation, weights as snorm8 codes, cluster tables float16): a vertex set is written as
``<out>/cpca/<object>.prt<i>.npz`` (the entry has no ``file``; its ``cpca.file`` names the
``.npz``: ``weights (V, 4v)`` int8 codes ``q`` (weight ``max(q / 127, −1)``), ``cluster (V,)``
uint8/uint16, ``mean (k, D)``, ``basis (k, 4v, D)`` float16, after resampling onto the runtime
mesh); a texel set as its ``v`` ``TexTargets`` (target ``j`` holds weights ``4j .. 4j + 3`` in
R, G, B, A, float EXR holding exactly the decoded ``q / 127``, so an RGBA8 snorm upload of
``round(127 w)`` is lossless), the cluster map ``<out>/textures/<object>.prt<i>.cluster.exr``
(one float channel of exact integer ids), both dilated together by copying, and the same
``.npz`` (its ``weights`` and ``cluster`` in the set's texel order). The entry's ``cpca`` gives
clusters, weights, the mode and seed, the stored precision (``weight_bits``, ``table_bits``),
bytes stored against raw float32, the relative RMS error of the stored transfer (quantisation
included) and, for texels, how the runtime must filter across cluster borders.

``<out>/export.json`` lists every file written, with the resampling reports. Each entry's
``albedo`` says what shading does with the set (:mod:`sushi_prt.runtime.albedo`):
``{"applied": "transfer"}`` — ρ is inside the transfer, exit radiance L·T — or
``{"applied": "runtime", "kind": ...}`` — exit radiance ρ_rgb (L·T), with ρ (linear RGB) given as
``"constant"`` (``rgb``), ``"vertex_color"`` (``file``: ``<out>/albedo/<object>.prt<i>.npy``,
``(V, 3) float32`` at the mesh's vertices; for a vertex set with a ``runtime_mesh``, resampled
onto it like the transfer) or
``"texture"`` (``file``: ``<out>/albedo/<object>.prt<i>.exr``, the albedo map at its own
resolution as linear float RGB, to be sampled bilinearly with clamped edges through the ``uv``
named: ``"mesh"``, the mesh's UVs, or ``"layout"``, the texel targets' layout).

``instances`` lists the scene's instances (``instance_of``), which have no files of their own:
each uses the files of its source (``instance_of``) with the lighting ``M(Q)^T L``, ``Q`` its
``rotation`` relative to the source (:func:`sushi_prt.runtime.instancing.instance_entries`).

``blends`` lists every object and instance with blend keys (:mod:`sushi_prt.runtime.blend`):
its ``keys`` (PRT indices per key; sets in no key are always summed), ``bind_frames`` (the
``BindFrame`` of each key where the keys pose the mesh, else null: material keys, one geometry)
and ``track`` (``times`` in seconds, blend positions ``weights``, ``loop``; null without one);
each set entry of a key has its ``blend_key``. In ``scene.glb`` bind-frame keys are morph
targets of the node's mesh and tracks glTF animations (:mod:`sushi_prt.runtime.gltf`).

Public names: :func:`export`, :func:`texel_samples_of`.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..baking.preprocess import BakeResult
from ..baking.store import TransferSet
from ..base.atomic import atomic_write
from ..base.imageio import write_exr
from ..base.mesh import transform_normals, transform_points, vertex_normals
from ..config.scene import Scene
from ..sh.transfer import ALBEDO_AT_RUNTIME, ALBEDO_IN_TRANSFER
from ..surface import texel
from ..surface.resample import resample_vertex_data
from . import bc3, cpca
from .albedo import runtime_albedo
from .blend import blended_mesh
from .gltf import write_scene_glb
from .instancing import instance_entries

__all__ = ["ALBEDO_CONVENTION", "export", "texel_samples_of"]

log = logging.getLogger(__name__)

ALBEDO_CONVENTION = (
    "albedo.applied == 'transfer': exit radiance = L.T (rho inside the transfer); "
    "albedo.applied == 'runtime': exit radiance = rho_rgb * (L.T), rho linear RGB from albedo.kind"
)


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


def export(
    scene: Scene,
    result: BakeResult,
    out: str | os.PathLike,
    progress: Callable[[str, int, int], None] | None = None,
) -> dict:
    """Write the runtime data of ``result`` into folder ``out``; returns the export manifest.

    ``progress(stage, done, total)`` (as :data:`sushi_prt.validate.report.StageProgress`) is
    called before each transfer set (``stage`` names it) and before and after the scene GLB
    and manifest, with ``done`` the steps finished of ``total`` (the sets + 1); it changes
    nothing written."""
    out = Path(out)
    manifest: dict = {
        "texel_targets": [],
        "vertex": [],
        "resampled": [],
        "albedo_convention": ALBEDO_CONVENTION,
    }
    items = sorted(result.sets.items())
    steps = len(items) + 1  # the sets, then the scene GLB and the manifest
    for done, ((name, index), ts) in enumerate(items):
        if progress is not None:
            progress(f"export {name} PRT {index}", done, steps)
        obj = scene.objects[name]
        settings = ts.meta["settings"]
        albedo = _export_albedo(scene, ts, out)
        material = obj.shader.material(index)
        if ts.layout is not None and cpca.material_options(material) is not None:
            manifest["texel_targets"].append(
                {**_export_texel_cpca(ts, material, obj.bc3, out), "albedo": albedo}
            )
            continue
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
            chosen = bc3.bc3_targets(obj.bc3, settings["tex_targets"])
            compressed = bc3.export_bc3_targets(
                out / "textures",
                settings["tex_targets"],
                images,
                chosen,
                settings["dilation"],
                samples.coverage,
                root=out,
            )
            manifest["texel_targets"].append(
                {
                    **_texel_entry(ts, samples, paths, out),
                    "albedo": albedo,
                    "bc3": {"policy": _policy_json(obj.bc3), "targets": compressed},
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
        compressed = cpca.compress_set(transfer, material, seed=ts.meta.get("seed", 0))
        if compressed is not None:
            path = compressed.save(out / "cpca" / f"{name}.prt{index}.npz")
            manifest["vertex"].append(
                {
                    "object": name,
                    "prt_index": index,
                    "shape": list(transfer.shape),
                    "cpca": {
                        **_cpca_entry(compressed, transfer),
                        "file": str(path.relative_to(out)),
                    },
                    "albedo": albedo,
                }
            )
            continue
        path = out / "vertex" / f"{name}.prt{index}.npy"
        data = np.ascontiguousarray(transfer, dtype=np.float32)
        atomic_write(path, lambda tmp, data=data: np.save(open(tmp, "wb"), data))
        manifest["vertex"].append(
            {
                "object": name,
                "prt_index": index,
                "file": str(path.relative_to(out)),
                "shape": list(data.shape),
                "albedo": albedo,
            }
        )
    manifest["instances"] = instance_entries(scene)  # no transfer files: the source's
    manifest["blends"] = _blend_entries(scene)
    for entry in manifest["vertex"] + manifest["texel_targets"]:  # each set's blend key
        keys = scene.objects[entry["object"]].blend
        key = next((k for k, members in enumerate(keys) if entry["prt_index"] in members), None)
        if key is not None:
            entry["blend_key"] = key
    if progress is not None:
        progress("export scene.glb", steps - 1, steps)
    manifest["scene"] = str(write_scene_glb(scene, result, out, manifest).relative_to(out))
    text = json.dumps(manifest, indent=2, sort_keys=True)
    atomic_write(out / "export.json", lambda tmp: Path(tmp).write_text(text))
    if progress is not None:
        progress("export scene.glb", steps, steps)
    return manifest


def _blend_entries(scene: Scene) -> list[dict]:
    """The manifest's ``blends`` (module docstring): every object and instance with blend
    keys, its keys, their bind frames where they pose the mesh, and its track."""
    entries = []
    for obj in [*scene.objects.values(), *scene.instances.values()]:
        if not obj.blend:
            continue
        posed = blended_mesh(obj, np.eye(len(obj.blend))[0]) is not obj.mesh
        frames = [
            next(m.bind_frame for m in obj.shader.receivers if m.index in key) for key in obj.blend
        ]
        track = scene.tracks.get(obj.name)
        if track is not None:
            track = {"times": list(track.times), "weights": list(track.weights), "loop": track.loop}
        entries.append(
            {
                "object": obj.name,
                "instance_of": obj.instance_of,
                "keys": [list(key) for key in obj.blend],
                "bind_frames": frames if posed else None,
                "track": track,
            }
        )
    return entries


def _policy_json(policy) -> str | list[str]:
    return policy if isinstance(policy, str) else list(policy)


def _cpca_entry(compressed: cpca.Compressed, transfer: np.ndarray) -> dict:
    """The manifest's ``cpca`` entry of a compressed set (module docstring)."""
    return {
        "clusters": compressed.clusters,
        "weights": compressed.n_weights,
        "high_quality": compressed.high_quality,
        "seed": compressed.seed,
        "cluster_dtype": str(compressed.cluster.dtype),
        "weight_bits": compressed.weight_bits,
        "table_bits": compressed.table_bits,
        "bytes": compressed.nbytes,
        "raw_bytes": compressed.raw_nbytes,
        "rms_error": compressed.rms_error(transfer),
    }


def _texel_entry(ts: TransferSet, samples, paths, out: Path) -> dict:
    """The fields every texel-target manifest entry has: the set, its target files (relative
    to ``out``), the texel grid and where its UV layout comes from."""
    return {
        "object": ts.object,
        "prt_index": ts.prt_index,
        "files": [str(p.relative_to(out)) for p in paths],
        "resolution": list(samples.resolution),
        "dilation": ts.meta["settings"]["dilation"],
        "uv_source": ts.meta.get("uv_source", "mesh"),
    }


def _export_texel_cpca(
    ts: TransferSet, material, policy: str | tuple[str, ...], out: Path
) -> dict:
    """Write a compressed texel set: one RGBA target per weight vector, the cluster map (both
    dilated together), the ``.npz`` with the cluster tables, and the weight targets the
    object's BC3 ``policy`` chooses as DDS; returns its manifest entry."""
    name, index, settings = ts.object, ts.prt_index, ts.meta["settings"]
    samples = texel_samples_of(ts)
    compressed = cpca.compress_set(ts.transfer, material, seed=ts.meta.get("seed", 0))
    images, ids, coverage = cpca.weight_images(compressed, samples.xy, samples.resolution)
    targets = bc3.export_bc3_targets(  # the undilated weights, dilated as the EXR
        out / "textures",
        settings["tex_targets"],
        images,
        bc3.bc3_targets(policy, settings["tex_targets"]),
        settings["dilation"],
        coverage,
        root=out,
    )
    # dilated as one image, so every gutter texel copies weights and cluster of the same texel
    stacked, _ = texel.dilate(
        np.concatenate([*images, ids], axis=2), coverage, settings["dilation"]
    )
    images = [stacked[..., 4 * j : 4 * j + 4] for j in range(len(images))]
    paths = texel.write_targets(out / "textures", settings["tex_targets"], images)
    cluster_map = out / "textures" / f"{name}.prt{index}.cluster.exr"
    write_exr(cluster_map, np.ascontiguousarray(stacked[..., -1:]))
    tables = compressed.save(out / "cpca" / f"{name}.prt{index}.npz")
    return {
        **_texel_entry(ts, samples, paths, out),
        "cpca": {
            **_cpca_entry(compressed, ts.transfer),
            "file": str(tables.relative_to(out)),
            "cluster_map": str(cluster_map.relative_to(out)),
            "filtering": cpca.FILTERING,
        },
        "bc3": {"policy": _policy_json(policy), "targets": targets},
    }


def _export_albedo(scene: Scene, ts: TransferSet, out: Path) -> dict:
    """The ``albedo`` entry of set ``ts`` (module docstring), writing its file if it has one."""
    albedo = runtime_albedo(scene, ts)
    if albedo is None:
        return {"applied": ALBEDO_IN_TRANSFER}
    entry: dict = {"applied": ALBEDO_AT_RUNTIME, "kind": albedo.kind}
    stem = f"{ts.object}.prt{ts.prt_index}"
    if albedo.kind == "constant":
        entry["rgb"] = [float(v) for v in albedo.albedo.rgb]
    elif albedo.kind == "texture":
        path = out / "albedo" / f"{stem}.exr"
        path.parent.mkdir(parents=True, exist_ok=True)
        write_exr(path, np.asarray(albedo.texture.image[..., :3], dtype=np.float32))
        entry.update(
            file=str(path.relative_to(out)),
            resolution=list(albedo.texture.resolution),
            uv=albedo.uv,
        )
    else:
        obj = scene.objects[ts.object]
        rho = albedo.at_vertices(obj.mesh)
        if ts.layout is None and obj.runtime_mesh is not None:
            rho, _ = _to_runtime_mesh(obj, rho)
        path = out / "albedo" / f"{stem}.npy"
        data = np.ascontiguousarray(rho, dtype=np.float32)
        atomic_write(path, lambda tmp, data=data: np.save(open(tmp, "wb"), data))
        entry.update(file=str(path.relative_to(out)), shape=list(data.shape))
    return entry


def _to_runtime_mesh(obj, transfer: np.ndarray):
    """Resample per-vertex transfer (or any per-vertex data) from the simulation mesh onto the
    runtime mesh."""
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
