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

Public names: :data:`Executor`, :func:`run_here`, :func:`simulate`, :func:`direct_transfer`.
"""

from __future__ import annotations

import logging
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

__all__ = ["Executor", "direct_transfer", "run_here", "simulate"]

log = logging.getLogger(__name__)


Executor = Callable[[Sequence[SimulationUnit]], Iterable[tuple[int, UnitResult]]]
"""Runs a batch of independent units: yields ``(position in the batch, result)`` for each, in
any order (a farm yields them as they finish). :func:`run_here` runs them on this machine;
:class:`sushi_prt.baking.farm.RayExecutor` on a Ray cluster."""
Progress = Callable[[int], None]  # called with the number of points a unit just finished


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
    """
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

    def finish(member: MemberPlan | None, sample_plan: SamplePlan, arriving, channels: int):
        """A pass's output from the light ``arriving`` at its samples (N, C or 1, n²): ρ times
        it, or for an SSS receiver the dipole's exit transfer tinted by ρ (the SS pass)."""
        samples = sample_plan.samples
        if member is None or member.subsurface is None:
            return albedo_channels(samples.albedo, channels)[:, :, None] * arriving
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

    def key_of(member: MemberPlan | None, kind: str) -> tuple[str, str]:
        return ("", kind) if member is None else (member.obj.name, kind)

    passes: dict[tuple[str, str], list[np.ndarray]] = {}  # ρ inside: what bounces gather
    outputs: dict[tuple[str, str], list[np.ndarray]] = {}  # what the output keeps
    units, owners, places = batch(1, None)
    occluded = [
        np.zeros((len(sp.samples), (plan.sh_order if m is None else plan.order_of(m)) ** 2))
        for m, _, sp in work
    ]
    for values, (w, rows) in zip(run_pass(units, owners), places, strict=True):
        occluded[w][rows] = values
    for (member, kind, sample_plan), occ in zip(work, occluded, strict=True):
        order = plan.sh_order if member is None else plan.order_of(member)
        channels = plan.channels if member is None else plan.channels_of(member)
        arriving = _shadowed(member, sample_plan, order, occ)[:, None, :]
        key = key_of(member, kind)
        passes[key] = [finish(member, sample_plan, arriving, channels)]
        outputs[key] = [kept(member, arriving, passes[key][-1])]

    for bounce in range(2, plan.bounces + 1):
        previous = np.concatenate(
            [
                _leaving(m, passes[(m.obj.name, "vertex")][-1]).reshape(
                    len(m.sets["vertex"].samples), -1
                )
                for m in plan.members
            ]
        ).astype(np.float32)
        units, owners, places = batch(bounce, previous)
        gathered = [np.zeros(passes[key_of(m, kind)][-1].shape) for m, kind, _ in work]
        for values, (w, rows) in zip(run_pass(units, owners), places, strict=True):
            gathered[w][rows] = values.reshape(len(rows), plan.channels, -1)
        for (member, kind, sample_plan), arriving in zip(work, gathered, strict=True):
            key = key_of(member, kind)
            passes[key].append(finish(member, sample_plan, arriving, plan.channels))
            outputs[key].append(kept(member, arriving, passes[key][-1]))

    result = {m.obj.name: outputs[(m.obj.name, m.target)] for m in plan.receivers}
    result.update({name: outputs[("", name)] for name in plan.extra})
    return result, {m.obj.name: rays[m.obj.name] for m in plan.receivers}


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


def _shadowed(member: MemberPlan | None, sample_plan: SamplePlan, order: int, occluded):
    """The analytic unoccluded transfer minus the traced ``occluded`` part ``(N, order**2)``."""
    eta = None if member is None or member.subsurface is None else member.subsurface.eta
    return shadowed_transfer(sample_plan.samples.normals, occluded, order, eta)


def _leaving(member: MemberPlan, transfer: np.ndarray) -> np.ndarray:
    """The transfer of the light ``member`` sends to others in a bounce: its pass output, for
    an SSS receiver times the hemispherical mean of the outgoing Fresnel factor (the gather
    does not track the exit direction)."""
    if member.subsurface is None:
        return transfer
    return diffuse_transmittance(member.subsurface.eta) * transfer
