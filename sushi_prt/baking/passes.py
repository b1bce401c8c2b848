"""Transfer passes: run a simulation plan's direct pass and bounces, unit by unit.

The direct pass estimates the occluded part of each traced sample's transfer and subtracts it
from the analytic unoccluded transfer (:mod:`sushi_prt.sh.transfer`); each bounce gathers the
previous pass at the hits of cosine-weighted rays. SSS(1) receivers weight their rays by the
boundary's Fresnel transmittance and follow every pass with the dipole's SS pass
(:mod:`sushi_prt.sss.subsurface`). Each pass multiplies the receiving point's ρ in — the light
it sends on to the next bounce — and the output of a receiver whose ρ is applied at run time
(:func:`sushi_prt.sh.transfer.albedo_at_runtime`) keeps the light arriving instead. Units run
through an *executor* (default: this machine, :func:`run_here`; a Ray cluster:
:mod:`sushi_prt.baking.farm`), a pass's units as one batch, so a farm changes only the
scheduling.

The per-sample steps after the units (shadowed = unoccluded − occluded, ρ, the sum of the
passes) run block by block of :data:`BLOCK_ROWS` sample rows (:func:`stream_passes`), so their
float64 intermediates never span a million samples; :func:`simulate` gathers the blocks into
whole arrays for callers that want them.

Public names: :data:`Executor`, :data:`Sink`, :data:`BLOCK_ROWS`, :func:`run_here`,
:func:`simulate`, :func:`stream_passes`, :func:`direct_transfer`.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Iterable, Iterator, Sequence

import numpy as np

from ..sh.transfer import (
    albedo_at_runtime,
    albedo_channels,
    diffuse_transmittance,
    shadowed_transfer,
    to_channels,
)
from ..sss import subsurface as sss
from .journal import UnitJournal
from .plan import MemberPlan, SamplePlan, SimulationPlan
from .runner import run_unit
from .units import SimulationUnit, UnitResult

__all__ = [
    "BLOCK_ROWS",
    "Executor",
    "Sink",
    "direct_transfer",
    "run_here",
    "simulate",
    "stream_passes",
]

log = logging.getLogger(__name__)


Executor = Callable[[Sequence[SimulationUnit]], Iterable[tuple[int, UnitResult]]]
"""Runs a batch of independent units: yields ``(position in the batch, result)`` for each, in
any order (a farm yields them as they finish). :func:`run_here` runs them on this machine;
:class:`sushi_prt.baking.farm.RayExecutor` on a Ray cluster."""
Progress = Callable[[int], None]  # called with the number of points a unit just finished
Sink = Callable[[str, int, slice, int, np.ndarray], None]
"""Takes an output's pass block by block: ``(name, bounce, rows, total, block)``
(:func:`stream_passes`)."""

BLOCK_ROWS = int(os.environ.get("SUSHI_PRT_BLOCK_ROWS", 16384))
"""Sample rows finished at once (shadowed, ρ, what the output keeps: float64, (rows, C, n²)
each): 16384 rows of SHOrder(6) Spectral(1) are 14 MB per array. A tuning and testing knob
(environment variable ``SUSHI_PRT_BLOCK_ROWS``); the numbers do not depend on it."""


def run_here(units: Sequence[SimulationUnit]) -> Iterator[tuple[int, UnitResult]]:
    """The default :data:`Executor`: each unit on this machine, in order."""
    for k, unit in enumerate(units):
        yield k, run_unit(unit)


def simulate(
    plan: SimulationPlan,
    executor: Executor | None = None,
    progress: Progress | None = None,
    journal: UnitJournal | None = None,
) -> tuple[dict[str, list[np.ndarray]], dict[str, int]]:
    """Run every pass of ``plan``.

    Returns, per receiver name (and per name of ``plan.extra``), the transfer of each pass at
    its target samples ``[(N, C, n²) float64, ...]``, and per receiver the number of rays its
    samples traced. Each pass's units — every member's and every sample set's, independent of
    each other — go to ``executor`` as one batch (default: :func:`run_here`, this machine).
    With a ``journal`` (:class:`~sushi_prt.baking.journal.UnitJournal`) a unit saved there is
    loaded instead of run, and each unit that runs is saved there as soon as it comes back (by
    this process alone: a farm's workers never write); the passes are the same bytes either
    way, whatever ran them (a unit's rays depend on its points, seed and stream only).

    A receiver's passes have ρ multiplied in (C and n² as :meth:`SimulationPlan.channels_of` /
    :meth:`~SimulationPlan.order_of` say), except where ρ is applied at run time
    (:func:`~sushi_prt.sh.transfer.albedo_at_runtime`: mono opaque receivers), whose passes are
    the mono (C = 1) transfer of the light *arriving* — its own ρ left out, the luminance of the
    ρ of the points a bounce gathers from kept in. The passes of ``plan.extra`` samples are the
    light arriving too, C = 1 or ``plan.channels``: whoever asked for them multiplies their
    samples' RGB ρ in. (What the bounces gather from always has ρ inside: the light a point
    sends on.)

    Every pass of every output is kept in memory; :func:`stream_passes` hands them over block
    by block instead (what :func:`sushi_prt.bake` does, to bound its memory).
    """
    outputs: dict[str, list[np.ndarray]] = {}

    def keep(name: str, bounce: int, rows: slice, total: int, block: np.ndarray) -> None:
        passes = outputs.setdefault(name, [])
        if len(passes) < bounce:
            passes.append(np.empty((total, *block.shape[1:])))
        passes[bounce - 1][rows] = block

    rays = stream_passes(plan, keep, executor, progress, journal)
    names = [m.obj.name for m in plan.receivers] + list(plan.extra)
    return {name: outputs[name] for name in names}, rays


def stream_passes(
    plan: SimulationPlan,
    sink: Sink,
    executor: Executor | None = None,
    progress: Progress | None = None,
    journal: UnitJournal | None = None,
) -> dict[str, int]:
    """Run every pass of ``plan`` (as :func:`simulate`), handing each output's passes to
    ``sink(name, bounce, rows, total, block)`` block by block: ``block`` is rows ``rows`` (a
    slice) of pass ``bounce`` of output ``name`` (a receiver, or a name of ``plan.extra``)
    whose target has ``total`` samples, ``(rows, C, n²) float64`` as :func:`simulate`
    returns. Blocks come in pass order and, within a pass of one output, in row order, at most
    :data:`BLOCK_ROWS` rows each (an SSS receiver's whole set at once: the dipole sums over
    it). Returns the rays each receiver's samples traced.

    Memory: the units' values of one pass ``(N, K) float32`` per sample set, and with bounces
    the previous pass that the next one gathers ``(ΣV, C·n²) float32``; every float64
    intermediate (shadowed, ρ times it, what the output keeps) lives for one block only. The
    numbers are those of whole-array arithmetic: every step is elementwise per sample row."""
    executor = executor or run_here
    rays: dict[str, int] = {m.obj.name: 0 for m in plan.members}

    def run_pass(units: list[SimulationUnit], owners: list[str]) -> list[np.ndarray]:
        """The values of each of ``units`` (owner: whose ray count it adds to), from the
        journal where saved, else from the executor (then saved at once)."""
        values: list[np.ndarray | None] = [None] * len(units)

        def record(k: int, result: UnitResult) -> None:
            values[k] = result.values
            rays[owners[k]] = rays.get(owners[k], 0) + result.rays_traced
            if progress is not None:
                progress(len(units[k].point_ids))

        todo = []
        for k, unit in enumerate(units):
            result = None if journal is None else journal.load(unit)
            if result is None:
                todo.append(k)
            else:
                record(k, result)
        for j, result in executor([units[k] for k in todo]):
            k = todo[j]
            if journal is not None:
                journal.save(units[k], result)
            record(k, result)
        return values

    extra = [(None, name, sp) for name, sp in plan.extra.items()]
    work = [(m, kind, sp) for m in plan.members for kind, sp in m.sets.items()] + extra

    def batch(bounce: int, previous: np.ndarray | None):
        """Every unit of pass ``bounce``, with where its values go: ``(units, owners,
        places)``, ``places[k] = (work item, sample rows)``."""
        units, owners, places = [], [], []
        for w, (member, _, sample_plan) in enumerate(work):
            for unit, rows in sample_plan.chunks():
                units.append(unit if bounce == 1 else unit.with_pass(bounce, previous))
                owners.append(unit.receiver if member is None else member.obj.name)
                places.append((w, rows))
        return units, owners, places

    def values_of(bounce: int, previous: np.ndarray | None, width) -> list[np.ndarray]:
        """Pass ``bounce``'s unit values per work item, ``(N, width) float32`` (the units'
        own dtype: zero where no ray was traced)."""
        units, owners, places = batch(bounce, previous)
        values = [np.zeros((len(sp.samples), width(m)), np.float32) for m, _, sp in work]
        for unit_values, (w, rows) in zip(run_pass(units, owners), places, strict=True):
            values[w][rows] = unit_values
        return values

    def finish(member: MemberPlan | None, sample_plan: SamplePlan, arriving, rho, rows):
        """A pass's output at sample ``rows`` from the light ``arriving`` there (rows, C or 1,
        n²): ρ (``rho``, the set's :func:`albedo_channels`) times it, or for an SSS receiver
        (rows: the whole set) the dipole's exit transfer tinted by ρ (the SS pass)."""
        if member is None or member.subsurface is None:
            return rho[rows][:, :, None] * arriving
        samples = sample_plan.samples
        channels = rho.shape[1]
        exit_transfer = sss.scatter(
            member.obj, samples, arriving, member.subsurface, plan.mm_per_unit
        )
        return to_channels(albedo_channels(samples.albedo, 3)[:, :, None] * exit_transfer, channels)

    def kept(member: MemberPlan | None, arriving, sent):
        """What the output keeps of a pass: ``sent`` (ρ inside), or the light ``arriving``
        where ρ is applied at run time (mono for a receiver)."""
        if member is None:
            return arriving
        if albedo_at_runtime(member.material.spectral, member.subsurface is not None):
            return to_channels(arriving, 1)
        return sent

    outputs = {(m.obj.name, m.target): m.obj.name for m in plan.receivers}
    outputs.update({("", name): name for name in plan.extra})
    gathered_from = {}  # members' vertex sets: their first row in the previous pass
    start = 0
    for m in plan.members if plan.bounces > 1 else ():
        gathered_from[m.obj.name] = start
        start += len(m.sets["vertex"].samples)

    def order(member: MemberPlan | None) -> int:
        return plan.sh_order if member is None else plan.order_of(member)

    def channels(member: MemberPlan | None) -> int:
        return plan.channels if member is None else plan.channels_of(member)

    previous = None
    for bounce in range(1, plan.bounces + 1):
        if bounce == 1:
            values = values_of(1, None, lambda m: order(m) ** 2)
        else:
            values = values_of(bounce, previous, lambda m: plan.channels * order(m) ** 2)
        # what the next pass gathers: every member's vertex pass, ρ inside, in member order
        following = None
        if bounce < plan.bounces:
            width = plan.channels * plan.sh_order**2
            following = np.empty((start, width), np.float32)
        for w, (member, kind, sample_plan) in enumerate(work):
            total = len(sample_plan.samples)
            rho = albedo_channels(
                sample_plan.samples.albedo, channels(member) if bounce == 1 else plan.channels
            )
            name = outputs.get(("" if member is None else member.obj.name, kind))
            for rows in _blocks(member, total):
                if bounce == 1:
                    occluded = values[w][rows]
                    arriving = _shadowed(member, sample_plan, order(member), occluded, rows)
                    arriving = arriving[:, None, :]
                else:
                    block = values[w][rows]
                    arriving = block.reshape(len(block), plan.channels, -1).astype(np.float64)
                sent = finish(member, sample_plan, arriving, rho, rows)
                if following is not None and member is not None and kind == "vertex":
                    first = gathered_from[member.obj.name]
                    leaving = _leaving(member, sent).reshape(len(sent), -1)
                    following[first + rows.start : first + rows.stop] = leaving
                if name is not None:
                    sink(name, bounce, rows, total, kept(member, arriving, sent))
            values[w] = None  # this pass's values of the set are used up
        previous = following
    return {m.obj.name: rays[m.obj.name] for m in plan.receivers}


def direct_transfer(
    member: MemberPlan | None,
    sample_plan: SamplePlan,
    order: int,
    executor: Executor | None = None,
) -> np.ndarray:
    """The direct pass at ``sample_plan``'s samples before ρ, ``(N, order**2)``: the visibility
    transfer, or for an SSS receiver the Fresnel-weighted irradiance transfer t_E. ``executor``
    runs the units (default: :func:`run_here`, this machine)."""
    occluded = np.zeros((len(sample_plan.samples), order * order))
    for k, result in (executor or run_here)(sample_plan.units):
        occluded[sample_plan.rows[k]] = result.values
    return _shadowed(member, sample_plan, order, occluded)


def _blocks(member: MemberPlan | None, total: int) -> list[slice]:
    """The row blocks a sample set of ``total`` rows is finished in: :data:`BLOCK_ROWS` rows
    each, or the whole set for an SSS receiver (the dipole sums over all of it)."""
    if member is not None and member.subsurface is not None:
        return [slice(0, total)]
    step = max(1, BLOCK_ROWS)
    return [slice(a, min(a + step, total)) for a in range(0, total, step)]


def _shadowed(
    member: MemberPlan | None,
    sample_plan: SamplePlan,
    order: int,
    occluded,
    rows: slice = slice(None),
):
    """The analytic unoccluded transfer minus the traced ``occluded`` part at sample ``rows``
    (``occluded`` holds those rows), ``(rows, order**2)``."""
    eta = None if member is None or member.subsurface is None else member.subsurface.eta
    return shadowed_transfer(sample_plan.samples.normals[rows], occluded, order, eta)


def _leaving(member: MemberPlan, transfer: np.ndarray) -> np.ndarray:
    """The transfer of the light ``member`` sends to others in a bounce: its pass output, for
    an SSS receiver times the hemispherical mean of the outgoing Fresnel factor (the gather
    does not track the exit direction)."""
    if member.subsurface is None:
        return transfer
    return diffuse_transmittance(member.subsurface.eta) * transfer
