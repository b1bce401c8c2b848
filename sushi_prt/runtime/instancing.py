"""Instances at run time: a baked object drawn again with its own transform (``instance_of``).

An instance shares its source's mesh, shader and stored transfer T (the source was baked once;
the instance traced no ray and stores nothing). T is expressed in the source's world frame, so
the instance's lighting is carried into that frame. With ``world_from_object`` M_i of the
instance and M_s of the source, let ``A = s Q`` be the linear part of ``M_i M_s^-1`` (``s`` the
uniform scale, ``Q`` orthogonal: a rotation, or a reflection when det < 0; the translation is
ignored, distant lighting does not depend on it). The instance's transfer is T o Q^-1, so its
exit radiance is ::

    ∫ L(d) T(Q^-1 d) dd = ∫ L(Q d') T(d') dd' = L' · T,   L' = M(Q^-1) L = M(Q)^T L

with ``M`` the SH matrix of :func:`sushi_prt.sh.orthogonal.orthogonal_matrix` (the contract of
:func:`sushi_prt.sh.basis.rotation_matrix`: ``M(R) c`` are the coefficients of ``f o R^-1``).
For a reflection ``M(Q) = diag((-1)^l) M(-Q)``.

This is exact for an object that only shadows (and inter-reflects with) itself: the talk's
"autonomous objects", and for members that the transform maps onto each other: the talk's
symmetric pieces, half of a symmetric object baked with the other half as its blocker and
drawn mirrored. Otherwise shadows or bounced light from other members of the source's PRT
materials are carried along with the transform as if they moved with it (a warning says so).

Public names: :func:`instance_transform`, :func:`instance_lighting`, :func:`instance_entries`,
:func:`check_autonomous`.
"""

from __future__ import annotations

import logging

import numpy as np

from ..base.mesh import transform_points
from ..config.scene import Scene, SceneObject, instance_similarity
from ..sh.orthogonal import orthogonal_matrix

__all__ = ["check_autonomous", "instance_entries", "instance_lighting", "instance_transform"]

log = logging.getLogger(__name__)


def instance_transform(scene: Scene, instance: SceneObject) -> tuple[np.ndarray, float]:
    """``(Q (3, 3), s)``: the instance's orthogonal map and uniform scale relative to its
    source, ``M_i M_s^-1 = s Q`` in its linear part (module docstring)."""
    source = scene.objects[instance.instance_of]
    return instance_similarity(instance.world_from_object, source.world_from_object, instance.name)


def instance_lighting(scene: Scene, instance: SceneObject, signal: np.ndarray) -> np.ndarray:
    """The SH lighting ``signal (C, n²)`` of the world carried into the source's frame:
    ``L' = M(Q^-1) L`` per channel, ``(C, n²)``, so that ``L' · T_source`` is the instance's
    exit radiance."""
    signal = np.asarray(signal, dtype=np.float64)
    order = int(round(np.sqrt(signal.shape[-1])))
    q, _ = instance_transform(scene, instance)
    matrix = orthogonal_matrix(q, order)  # M(Q); M(Q^-1) = M(Q)^T
    return signal @ matrix  # rows: (M(Q)^T L)^T = L^T M(Q)


def check_autonomous(scene: Scene, instance: SceneObject) -> None:
    """Warn when the source shares a PRT material with other objects whose placement the
    instance's transform does not reproduce: their shadows and bounces are inside the source's
    transfer and move with the instance.

    No warning when the relative transform ``T = M_i M_s^-1`` maps the material's members onto
    themselves (each member's mesh, moved by ``T``, is a member's mesh in place): the talk's
    symmetric pieces, a half baked with the other half as its blocker and drawn mirrored."""
    source = scene.objects[instance.instance_of]
    relative = instance.world_from_object @ np.linalg.inv(source.world_from_object)
    for material in source.shader.receivers:
        receivers, blockers = scene.members(material.index)
        members = receivers + blockers
        others = [o.name for o in members if o.name != source.name]
        if not others or _maps_onto_itself(relative, members):
            continue
        log.warning(
            "instance %r of %r: PRT material %d of %r also holds %s; their shadows and "
            "bounced light are carried along with the instance's transform",
            instance.name,
            source.name,
            material.index,
            source.name,
            ", ".join(others),
        )


def _maps_onto_itself(relative: np.ndarray, members: list[SceneObject]) -> bool:
    """Whether ``relative`` moves every member onto a member: the same mesh placed by the
    moved transform, or a world-space surface that the moved one covers exactly (the same
    points and triangles, in any order: a mirror-symmetric floor at the identity maps onto
    itself under the mirror)."""

    def same_mesh(a: SceneObject, b: SceneObject) -> bool:
        return a.mesh is b.mesh or (
            np.array_equal(a.mesh.vertices, b.mesh.vertices)
            and np.array_equal(a.mesh.faces, b.mesh.faces)
        )

    for member in members:
        moved = relative @ member.world_from_object
        if not any(
            (same_mesh(member, other) and np.allclose(moved, other.world_from_object, atol=1e-9))
            or _same_surface(moved, member, other)
            for other in members
        ):
            return False
    return True


def _same_surface(world_from_a: np.ndarray, a: SceneObject, b: SceneObject) -> bool:
    """Whether mesh ``a`` placed by ``world_from_a`` and ``b`` in its place are one surface:
    the same world-space points (to 1e-9 of the size) and the same triangles as vertex sets."""
    if a.mesh.vertices.shape != b.mesh.vertices.shape or len(a.mesh.faces) != len(b.mesh.faces):
        return False
    pa = transform_points(world_from_a, a.mesh.vertices)
    pb = transform_points(b.world_from_object, b.mesh.vertices)
    size = max(float(np.ptp(pb, axis=0).max()), 1e-300)
    keys_a, keys_b = (np.round(p / (1e-6 * size)).astype(np.int64) for p in (pa, pb))
    order_a, order_b = np.lexsort(keys_a.T), np.lexsort(keys_b.T)
    if not np.allclose(pa[order_a], pb[order_b], rtol=0.0, atol=1e-9 * size):
        return False
    b_of_a = np.empty(len(pa), dtype=np.int64)
    b_of_a[order_a] = order_b
    tri_a = np.sort(b_of_a[a.mesh.faces], axis=1)
    tri_b = np.sort(b.mesh.faces, axis=1)
    return np.array_equal(tri_a[np.lexsort(tri_a.T)], tri_b[np.lexsort(tri_b.T)])


def instance_entries(scene: Scene) -> list[dict]:
    """The ``instances`` list of ``export.json``: per instance its ``name``, ``instance_of``
    (whose transfer files it uses), ``world_from_object`` (4x4, rows), and ``rotation`` (``Q``,
    3x3 rows, orthogonal, det -1 for a reflection) and ``scale`` relative to the source, with
    ``reflection`` true when det Q < 0. Shade it with ``M(Q)^T L`` as lighting."""
    entries = []
    for instance in scene.instances.values():
        q, scale = instance_transform(scene, instance)
        entries.append(
            {
                "name": instance.name,
                "instance_of": instance.instance_of,
                "world_from_object": np.asarray(instance.world_from_object).tolist(),
                "rotation": q.tolist(),
                "scale": scale,
                "reflection": bool(np.linalg.det(q) < 0),
            }
        )
    return entries
