"""Mitsuba scene helpers: numpy meshes, scenes, rays and cameras as Mitsuba objects.

Every stage that traces rays (the bake's integrator, the per-pixel PRT images, the path-traced
references, the relight preview) builds its Mitsuba objects here, so meshes are copied into
Dr.Jit buffers one way and cameras mean one thing.

Shapes: a :class:`Shape` is a world-space triangle mesh (``vertices (V, 3)`` float64, ``faces
(F, 3)`` int64) with a content digest; :func:`mitsuba_scene` builds (and caches, one at a time) a
scene of shapes whose ids are ``shape0, shape1, ...`` in order. Cameras are duck-typed: any object
with ``origin``, ``target``, ``up``, ``fov`` (horizontal, degrees) and ``resolution (W, H)``, such
as :class:`sushi_prt.config.scene.Camera`.

Public names: :class:`Shape`, :func:`mitsuba_mesh`, :func:`mitsuba_scene`,
:func:`mitsuba_rays`, :func:`sensor_dict`, :func:`camera_rays`.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import cached_property
from typing import Protocol

import numpy as np

__all__ = [
    "CameraLike",
    "Shape",     "camera_rays",
    "mitsuba_mesh",
    "mitsuba_rays",
    "mitsuba_scene",
    "sensor_dict",
]


class CameraLike(Protocol):
    """What the camera helpers read (:class:`sushi_prt.config.scene.Camera` is one)."""

    origin: tuple[float, float, float]
    target: tuple[float, float, float]
    up: tuple[float, float, float]
    fov: float  # horizontal, degrees
    resolution: tuple[int, int]  # (width, height)


@dataclass(frozen=True, eq=False)
class Shape:
    """A world-space triangle mesh taking part in a simulation."""

    name: str
    vertices: np.ndarray  # (V, 3) float64, world space
    faces: np.ndarray  # (F, 3) int64

    @cached_property
    def digest(self) -> str:
        """SHA-256 of the name and world-space geometry (computed once)."""
        h = hashlib.sha256(self.name.encode())
        h.update(np.ascontiguousarray(self.vertices).tobytes())
        h.update(np.ascontiguousarray(self.faces).tobytes())
        return h.hexdigest()

    def bbox(self) -> np.ndarray:
        """``(2, 3)`` min and max corners."""
        return np.stack([self.vertices.min(axis=0), self.vertices.max(axis=0)])


_SCENE_CACHE: dict[str, object] = {}


def mitsuba_scene(shapes: tuple[Shape, ...]):
    """A Mitsuba scene of ``shapes`` (cached by content, so chunks of one simulation share it)."""
    from .backend import mitsuba

    mi = mitsuba()
    key = hashlib.sha256("".join(s.digest for s in shapes).encode()).hexdigest()
    if key not in _SCENE_CACHE:
        _SCENE_CACHE.clear()  # keep one scene alive: bounded memory
        desc = {"type": "scene"}
        for k, shape in enumerate(shapes):
            desc[f"shape{k}"] = mitsuba_mesh(mi, shape.name, shape.vertices, shape.faces)
        _SCENE_CACHE[key] = mi.load_dict(desc)
    return _SCENE_CACHE[key]


def mitsuba_mesh(
    mi, name: str, vertices, faces, normals=None, texcoords=None, bsdf=None, emitter=None
):
    """A ``mi.Mesh`` from numpy arrays (copied into fresh Dr.Jit buffers), with an optional
    ``bsdf`` and ``emitter``; ``texcoords (V, 2)`` in Mitsuba's convention (v down)."""
    props = mi.Properties()
    if bsdf is not None:
        props["bsdf"] = bsdf
    if emitter is not None:
        props["emitter"] = emitter
    mesh = mi.Mesh(
        name,
        len(vertices),
        len(faces),
        props=props,
        has_vertex_normals=normals is not None,
        has_vertex_texcoords=texcoords is not None,
    )
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(np.ascontiguousarray(vertices, np.float32).ravel())
    params["faces"] = mi.UInt32(np.ascontiguousarray(faces, np.uint32).ravel())
    if normals is not None:
        params["vertex_normals"] = mi.Float(np.ascontiguousarray(normals, np.float32).ravel())
    if texcoords is not None:
        params["vertex_texcoords"] = mi.Float(np.ascontiguousarray(texcoords, np.float32).ravel())
    params.update()
    return mesh


def sensor_dict(mi, camera: CameraLike, spp: int = 1) -> dict:
    """Mitsuba ``perspective`` sensor of ``camera`` (horizontal field of view)."""
    width, height = camera.resolution
    return {
        "type": "perspective",
        "fov": camera.fov,
        "fov_axis": "x",
        "to_world": mi.ScalarTransform4f().look_at(
            origin=list(camera.origin), target=list(camera.target), up=list(camera.up)
        ),
        "film": {"type": "hdrfilm", "width": width, "height": height, "rfilter": {"type": "box"}},
        "sampler": {"type": "independent", "sample_count": spp},
    }


def camera_rays(mi, camera: CameraLike) -> tuple[np.ndarray, np.ndarray]:
    """World-space rays through every pixel centre, row-major from the top left:
    ``origins, directions (H·W, 3)``, from Mitsuba's own perspective sensor."""
    sensor = mi.load_dict(sensor_dict(mi, camera))
    width, height = camera.resolution
    y, x = np.mgrid[0:height, 0:width]
    film = mi.Point2f(
        ((x.ravel() + 0.5) / width).astype(np.float32),
        ((y.ravel() + 0.5) / height).astype(np.float32),
    )
    ray, _ = sensor.sample_ray(0.0, 0.5, film, mi.Point2f(0.5, 0.5))
    origins = np.stack([np.asarray(ray.o[k], dtype=np.float64) for k in range(3)], axis=1)
    directions = np.stack([np.asarray(ray.d[k], dtype=np.float64) for k in range(3)], axis=1)
    return origins, directions


def mitsuba_rays(mi, origins: np.ndarray, directions: np.ndarray):
    """``mi.Ray3f`` from numpy ``origins, directions (N, 3)``."""
    return mi.Ray3f(
        mi.Point3f(np.ascontiguousarray(np.asarray(origins).T, np.float32)),
        mi.Vector3f(np.ascontiguousarray(np.asarray(directions).T, np.float32)),
    )

