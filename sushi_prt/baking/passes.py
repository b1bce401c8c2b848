"""Transfer passes: run a simulation plan's direct pass and bounces, unit by unit.

The direct pass estimates the occluded part of each traced sample's transfer and subtracts it
from the analytic unoccluded transfer (:mod:`sushi_prt.sh.transfer`); each bounce gathers the
previous pass at the hits of cosine-weighted rays. SSS(1) receivers weight their rays by the
boundary's Fresnel transmittance and follow every pass with the dipole's SS pass
(:mod:`sushi_prt.sss.subsurface`); ``SSSModel(walk)`` receivers' units are random walks
(:mod:`sushi_prt.sss.walk`) that give the exit transfer of each pass directly, per colour
channel, finished block by block like opaque sets (no whole-set sum), their statistics
logged. Each pass multiplies the receiving point's ρ in — the light it sends on to the next
bounce — and the output of a receiver whose ρ is applied at run time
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

import functools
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
from ..sss.walk import EMPTY_STATISTICS, WalkStatistics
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

    A sample set's rows are finished as soon as the units covering them are in (units come
    back in plan order from :func:`run_here`; a farm's out of order wait until the earlier
    ones are in), so memory holds a few units' values, the float64 intermediates of one block
    (shadowed, ρ times it, what the output keeps), and with bounces the previous pass that the
    next one gathers ``(ΣV, C·n²) float32`` (bounce 2 without SSS: factored, t ``(ΣV, n²)``
    and ρ ``(ΣV, C)`` float32); an SSS receiver's set holds its pass whole. The
    numbers are those of whole-array arithmetic: every step is elementwise per sample row."""
    executor = executor or run_here
    rays: dict[str, int] = {m.obj.name: 0 for m in plan.members}
    extra = [(None, name, sp) for name, sp in plan.extra.items()]
    work = [(m, kind, sp) for m in plan.members for kind, sp in m.sets.items()] + extra
    outputs = {(m.obj.name, m.target): m.obj.name for m in plan.receivers}
    outputs.update({("", name): name for name in plan.extra})
    gathered_from = {}  # members' vertex sets: their first row in the previous pass
    start = 0
    for m in plan.members if plan.bounces > 1 else ():
        gathered_from[m.obj.name] = start
        start += len(m.sets["vertex"].samples)

    def order(member: MemberPlan | None) -> int:
        return plan.sh_order if member is None else plan.order_of(member)

    def run_pass(bounce: int, previous: tuple | None, feeds: list[_SetFeed]) -> None:
        """Every unit of pass ``bounce`` (over ``previous``: the pass and its factored albedo
        or ``None``), from the journal where saved, else from the executor (then saved at
        once), its values fed to its set's feed."""
        units, places = [], []  # places[k] = (work item, unit of its sample plan)
        for w, (_, _, sample_plan) in enumerate(work):
            for j, unit in enumerate(sample_plan.units):
                units.append(unit if bounce == 1 else unit.with_pass(bounce, *previous))
                places.append((w, j))

        walked: dict[str, WalkStatistics] = {}  # random-walk statistics per member (the log)

        def record(k: int, result: UnitResult) -> None:
            w, j = places[k]
            member = work[w][0]
            owner = units[k].receiver if member is None else member.obj.name
            rays[owner] = rays.get(owner, 0) + result.rays_traced
            if result.walk_statistics is not None:
                stats = WalkStatistics.from_array(result.walk_statistics)
                walked[owner] = walked.get(owner, EMPTY_STATISTICS) + stats
            feeds[w].put(j, result.values)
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
        for owner, stats in walked.items():
            log.info(
                "%s / PRT %d pass %d: %d random walks, %.1f events per walk, %.1f %% left "
                "through the boundary, truncated weight %.2g (max_events), %d rays re-traced",
                owner,
                plan.prt_index,
                bounce,
                stats.walks,
                stats.events_per_walk,
                100.0 * stats.exits / max(stats.walks, 1),
                stats.truncated_weight,
                stats.lost,
            )

    def finish(member: MemberPlan | None, sample_plan: SamplePlan, arriving, rho, rows):
        """A pass's output at sample ``rows`` from the light ``arriving`` there (rows, C or 1,
        n²): ρ (``rho``, the set's :func:`albedo_channels`) times it, or for an SSS receiver
        (rows: the whole set) the dipole's exit transfer tinted by ρ (the SS pass)."""
        if member is None or member.subsurface is None:
            return rho[rows][:, :, None] * arriving
        samples = sample_plan.samples
        if member.walks:  # the walks gave the exit transfer (rows, 3, n²): tint it by ρ
            tint = albedo_channels(samples.albedo, 3)[rows][:, :, None]
            return to_channels(tint * arriving, rho.shape[1])
        exit_transfer = sss.scatter(
            member.obj,
            samples,
            arriving,
            member.subsurface,
            plan.mm_per_unit,
            model=member.resolved.sss_model,  # auto: what it chose
            progress=None if progress is None else _increments(progress),
        )
        channels = rho.shape[1]
        return to_channels(albedo_channels(samples.albedo, 3)[:, :, None] * exit_transfer, channels)

    def kept(member: MemberPlan | None, arriving, sent):
        """What the output keeps of a pass: ``sent`` (ρ inside), or the light ``arriving``
        where ρ is applied at run time (mono for a receiver)."""
        if member is None:
            return arriving
        if albedo_at_runtime(member.material.spectral, member.subsurface is not None):
            return to_channels(arriving, 1)
        return sent

    def finished(w: int, bounce: int, rho, following, rows: slice, values: np.ndarray) -> None:
        """Rows ``rows`` of work item ``w``'s pass ``bounce`` from their unit values (zero
        where not traced), ``rho`` the set's :func:`albedo_channels`: into ``following`` (the
        previous pass of the next bounce and its factored albedo, if any) and the sink."""
        member, kind, sample_plan = work[w]
        if member is not None and member.walks:  # exit transfer per colour channel
            arriving = values.reshape(len(values), 3, -1).astype(np.float64)
        elif bounce == 1:
            arriving = _shadowed(member, sample_plan, order(member), values, rows)[:, None, :]
        else:
            arriving = values.reshape(len(values), plan.channels, -1).astype(np.float64)
        sent = finish(member, sample_plan, arriving, rho, rows)
        if following is not None and member is not None and kind == "vertex":
            first = gathered_from[member.obj.name]
            at = slice(first + rows.start, first + rows.stop)
            passed, albedo = following
            if albedo is None:
                passed[at] = _leaving(member, sent).reshape(len(sent), -1)
            else:  # factored: sent = ρ · arriving (no SSS member, one arriving channel)
                passed[at], albedo[at] = arriving[:, 0, :], rho[rows]
        name = outputs.get(("" if member is None else member.obj.name, kind))
        if name is not None:
            sink(name, bounce, rows, len(sample_plan.samples), kept(member, arriving, sent))

    # the direct pass sent on is rank-1 per vertex, ρ_vc · t_vj (t the mono visibility
    # transfer), unless an SSS member's exit transfer is not: bounce 2 then gathers n² + C
    # floats per vertex instead of C·n² (BounceSurface, factored)
    factored = (
        plan.bounces > 1 and plan.channels == 3 and all(m.subsurface is None for m in plan.members)
    )
    previous = None
    for bounce in range(1, plan.bounces + 1):
        # what the next pass gathers: every member's vertex pass, ρ inside, in member order
        following = None
        if bounce == 1 and factored:  # bounce 2 gathers ρ (ΣV, C) and t (ΣV, n²) per vertex
            following = (
                np.empty((start, plan.sh_order**2), np.float32),
                np.empty((start, plan.channels), np.float32),
            )
        elif bounce < plan.bounces:
            following = (np.empty((start, plan.channels * plan.sh_order**2), np.float32), None)
        feeds = []
        for w, (member, _, sample_plan) in enumerate(work):
            channels = plan.channels
            if bounce == 1 and member is not None:
                channels = plan.channels_of(member)
            rho = albedo_channels(sample_plan.samples.albedo, channels)
            width = order(member) ** 2 * (1 if bounce == 1 else plan.channels)
            walks = member is not None and member.walks
            if walks:  # the walks' exit transfer, per colour channel
                width = order(member) ** 2 * 3
            whole = member is not None and member.subsurface is not None and not walks
            done = functools.partial(finished, w, bounce, rho, following)
            feeds.append(_SetFeed(sample_plan, width, whole, done))
        run_pass(bounce, previous, feeds)
        for feed in feeds:
            feed.close()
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


class _SetFeed:
    """Finishes one sample set's pass in row order as its units' values come in (any order):
    ``put(j, values)`` takes unit ``j``'s values ``(P, width) float32``; every row up to the
    end of the units in so far without a gap goes to ``finished(rows, values)`` in blocks of
    at most :data:`BLOCK_ROWS` rows (untraced rows with zero values); :meth:`close` finishes
    the rest. With ``whole`` the set is finished in one block at :meth:`close` (an SSS
    receiver: the dipole sums over all of it)."""

    def __init__(self, sample_plan: SamplePlan, width: int, whole: bool, finished):
        self.rows = [np.asarray(r) for r in sample_plan.rows]  # each unit's rows, ascending
        self.total, self.width, self.finished = len(sample_plan.samples), width, finished
        self.whole = np.zeros((self.total, width), np.float32) if whole else None
        self.pending: dict[int, np.ndarray] = {}
        self.next_unit = 0  # the first unit not finished yet
        self.frontier = 0  # the first row not finished yet

    def put(self, j: int, values: np.ndarray) -> None:
        if self.whole is not None:
            self.whole[self.rows[j]] = values
            return
        self.pending[j] = values
        while self.next_unit in self.pending:
            rows = self.rows[self.next_unit]
            self._finish_to(int(rows[-1]) + 1, rows, self.pending.pop(self.next_unit))
            self.next_unit += 1

    def close(self) -> None:
        if self.whole is not None:
            self.finished(slice(0, self.total), self.whole)
            self.whole = None
            return
        if self.pending or self.next_unit != len(self.rows):
            raise RuntimeError(f"{len(self.rows) - self.next_unit} units of a pass not done")
        self._finish_to(self.total, np.zeros(0, np.int64), np.zeros((0, self.width), np.float32))

    def _finish_to(self, stop: int, rows: np.ndarray, values: np.ndarray) -> None:
        """Finish rows ``frontier .. stop``, of which ``rows`` (ascending) have ``values``."""
        step = max(1, BLOCK_ROWS)
        for a in range(self.frontier, stop, step):
            b = min(a + step, stop)
            block = np.zeros((b - a, self.width), np.float32)
            lo, hi = np.searchsorted(rows, [a, b])
            block[rows[lo:hi] - a] = values[lo:hi]
            self.finished(slice(a, b), block)
        self.frontier = max(self.frontier, stop)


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


def _increments(progress: Progress) -> Callable[[int, int], None]:
    """A ``(done, total)`` callback (the SS pass's) that reports increments to ``progress``."""
    last = 0

    def report(done: int, total: int) -> None:
        nonlocal last
        progress(done - last)
        last = done

    return report
