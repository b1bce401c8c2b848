"""Simulation units: the independent, serialisable pieces of work of a bake.

A :class:`SimulationUnit` is one pass of one simulation (PRT index) over one chunk of one
member's points, with everything it needs to run anywhere: the shapes that can occlude, the
points, SH order, rays, seed and, for a bounce, the previous pass. ``to_arrays``/``from_arrays``
serialise it (a farm ships these); :class:`UnitResult` is what running one gives back.

Public names: :class:`SimulationUnit`, :class:`UnitResult`.
"""

from __future__ import annotations

import dataclasses
import zlib
from dataclasses import dataclass

import numpy as np

from ..base.mitsuba_scene import Shape

__all__ = ["SimulationUnit", "UnitResult"]


@dataclass(frozen=True, eq=False)
class SimulationUnit:
    """One pass of one simulation (PRT index) over one chunk of one member's points.

    ``bounce`` 1 is the direct pass (the occluded part of the transfer, ``(P, n²)``); bounce
    k >= 2 gathers ``previous``, the pass k − 1 transfer of every vertex of every shape in
    shape order, ``(ΣV, channels·n²)``, giving ``(P, channels·n²)``. With ``previous_albedo
    (ΣV, channels)`` float32 the pass is given in factored (rank-1) form: ``previous`` is
    ``(ΣV, n²)`` float32 and the pass is ``previous_albedo[v, c] · previous[v, j]`` at column
    ``c·n² + j`` (bounce 2 of a simulation without SSS: ρ times the mono direct transfer),
    gathered as n² + 4 floats per vertex; the output is ``(P, channels·n²)`` as well.

    A *random-walk* unit (``walk_medium`` >= 0: an ``SSSModel(walk)`` receiver,
    :func:`sushi_prt.sss.walk.walk_transfer`) runs ``rays`` walks per point and colour channel
    inside ``shapes[walk_medium]`` with ``walk_sigma_s``, ``walk_sigma_a`` (per scene unit, (3,))
    and ``eta``, giving the exit transfer ``(P, 3·n²)`` in every pass (a bounce's exit rays
    gather ``previous``).
    """

    prt_index: int
    receiver: str  # the member whose points these are (receivers and, with bounces, blockers)
    shapes: tuple[Shape, ...]  # everything that can occlude in this simulation
    positions: np.ndarray  # (P, 3) world space
    normals: np.ndarray  # (P, 3) unit
    offsets: np.ndarray  # (P,) ray-origin lift along the normal
    point_ids: np.ndarray  # (P,) vertex indices in the member's mesh (seed the sequences)
    sh_order: int
    rays: int
    seed: int
    bounce: int = 1
    previous: np.ndarray | None = None
    previous_albedo: np.ndarray | None = None  # (ΣV, C): ``previous`` is factored (above)
    eta: float = 0.0  # > 0: rays are weighted by the Fresnel transmittance (SSS receivers)
    adaptive: bool = False  # direct pass: rays per point from its variance, ``rays`` the cap
    walk_medium: int = -1  # >= 0: a random-walk unit in this shape's medium (class docstring)
    walk_sigma_s: np.ndarray | None = None  # (3,) σs' per scene unit (walk units)
    walk_sigma_a: np.ndarray | None = None  # (3,) σa per scene unit (walk units)

    @property
    def stream(self) -> int:
        """Decorrelates the sequences of different (member, index, bounce) triples."""
        suffix = "" if self.bounce == 1 else f"/bounce{self.bounce}"
        return zlib.crc32(f"{self.receiver}/{self.prt_index}{suffix}".encode())

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Flat dict of numpy arrays (for ``np.savez``) describing the unit completely."""
        meta = [self.prt_index, self.sh_order, self.rays, self.seed, len(self.shapes), self.bounce]
        arrays = {
            "meta": np.array(meta, dtype=np.int64),
            "receiver": np.array(self.receiver),
            "positions": self.positions,
            "normals": self.normals,
            "offsets": self.offsets,
            "point_ids": self.point_ids,
            "eta": np.array(self.eta, dtype=np.float64),
            "adaptive": np.array(self.adaptive),
        }
        if self.previous is not None:
            arrays["previous"] = self.previous
        if self.previous_albedo is not None:
            arrays["previous_albedo"] = self.previous_albedo
        if self.walk_medium >= 0:
            arrays["walk_medium"] = np.array(self.walk_medium, dtype=np.int64)
            arrays["walk_sigma_s"] = np.asarray(self.walk_sigma_s, dtype=np.float64)
            arrays["walk_sigma_a"] = np.asarray(self.walk_sigma_a, dtype=np.float64)
        for k, shape in enumerate(self.shapes):
            arrays[f"shape{k}_name"] = np.array(shape.name)
            arrays[f"shape{k}_vertices"] = shape.vertices
            arrays[f"shape{k}_faces"] = shape.faces
        return arrays

    @classmethod
    def from_arrays(cls, arrays) -> SimulationUnit:
        prt_index, sh_order, rays, seed, n_shapes, bounce = (int(v) for v in arrays["meta"])
        shapes = tuple(
            Shape(
                str(arrays[f"shape{k}_name"]),
                arrays[f"shape{k}_vertices"],
                arrays[f"shape{k}_faces"],
            )
            for k in range(n_shapes)
        )
        return cls(
            prt_index,
            str(arrays["receiver"]),
            shapes,
            arrays["positions"],
            arrays["normals"],
            arrays["offsets"],
            arrays["point_ids"],
            sh_order,
            rays,
            seed,
            bounce,
            arrays["previous"] if "previous" in arrays else None,
            arrays["previous_albedo"] if "previous_albedo" in arrays else None,
            float(arrays["eta"]),
            bool(arrays["adaptive"]) if "adaptive" in arrays else False,
            int(arrays["walk_medium"]) if "walk_medium" in arrays else -1,
            arrays["walk_sigma_s"] if "walk_sigma_s" in arrays else None,
            arrays["walk_sigma_a"] if "walk_sigma_a" in arrays else None,
        )

    def with_pass(
        self, bounce: int, previous: np.ndarray, previous_albedo: np.ndarray | None = None
    ) -> SimulationUnit:
        """The same points and rays for a bounce pass over ``previous`` (factored with
        ``previous_albedo``: class docstring)."""
        return dataclasses.replace(
            self, bounce=bounce, previous=previous, previous_albedo=previous_albedo
        )


@dataclass(frozen=True, eq=False)
class UnitResult:
    """Output of a unit, ``values (P, K) float32`` (see :class:`SimulationUnit`), and statistics;
    a random-walk unit's ``walk_statistics`` are (walks, events, exits, truncated weight, lost)
    as :class:`sushi_prt.sss.walk.WalkStatistics` (for the log; a journal does not keep them)."""

    values: np.ndarray
    rays_traced: int
    walk_statistics: np.ndarray | None = None

    def to_arrays(self) -> dict[str, np.ndarray]:
        arrays = {"values": self.values, "rays_traced": np.array(self.rays_traced, np.int64)}
        if self.walk_statistics is not None:
            arrays["walk_statistics"] = np.asarray(self.walk_statistics, dtype=np.float64)
        return arrays

    @classmethod
    def from_arrays(cls, arrays) -> UnitResult:
        stats = arrays["walk_statistics"] if "walk_statistics" in arrays else None
        return cls(np.asarray(arrays["values"]), int(arrays["rays_traced"]), stats)
