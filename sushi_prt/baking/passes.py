"""Transfer passes: run a simulation plan's direct pass and bounces, unit by unit.

The direct pass estimates the occluded part of each traced sample's transfer and subtracts it
from the analytic unoccluded transfer (:mod:`sushi_prt.sh.transfer`); each bounce gathers the
previous pass at the hits of cosine-weighted rays. SSS(1) receivers weight their rays by the
boundary's Fresnel transmittance and follow every pass with the dipole's SS pass
(:mod:`sushi_prt.sss.subsurface`). Each pass multiplies the receiving point's ρ in — the light
it sends on to the next bounce — and the output of a receiver whose ρ is applied at run time
(:func:`sushi_prt.sh.transfer.albedo_at_runtime`) keeps the light arriving instead. Units run
through a *runner* (default: this machine, :func:`sushi_prt.baking.runner.run_unit`), so a farm
changes only the scheduling.

Public names: :func:`simulate`, :func:`direct_transfer`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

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

__all__ = ["direct_transfer", "simulate"]

log = logging.getLogger(__name__)


Runner = Callable[[SimulationUnit], UnitResult]
Progress = Callable[[int], None]  # called with the number of points a unit just finished


def simulate(
    plan: SimulationPlan,
    run: Runner | None = None,
    progress: Progress | None = None,
    journal: UnitJournal | None = None,
) -> tuple[dict[str, list[np.ndarray]], dict[str, int]]:
    """Run every pass of ``plan``.

    Returns, per receiver name (and per name of ``plan.extra``), the transfer of each pass at
    its target samples ``[(N, C, n²) float64, ...]``, and per receiver the number of rays its
    samples traced. ``run`` runs one unit (default: :func:`run_unit`). With a ``journal``
    (:class:`~sushi_prt.baking.journal.UnitJournal`) a unit saved there is loaded instead of
    run, and each unit that runs is saved there as soon as it finishes; the passes are the same
    bytes either way (a unit's rays depend on its points, seed and stream only).

    A receiver's passes have ρ multiplied in (C and n² as :meth:`SimulationPlan.channels_of` /
    :meth:`~SimulationPlan.order_of` say), except where ρ is applied at run time
    (:func:`~sushi_prt.sh.transfer.albedo_at_runtime`: mono opaque receivers), whose passes are
    the mono (C = 1) transfer of the light *arriving* — its own ρ left out, the luminance of the
    ρ of the points a bounce gathers from kept in. The passes of ``plan.extra`` samples are the
    light arriving too, C = 1 or ``plan.channels``: whoever asked for them multiplies their
    samples' RGB ρ in. (What the bounces gather from always has ρ inside: the light a point
    sends on.)
    """
    run = run or run_unit
    rays: dict[str, int] = {m.obj.name: 0 for m in plan.members}

    def execute(member: MemberPlan | None, unit: SimulationUnit) -> np.ndarray:
        result = None if journal is None else journal.load(unit)
        if result is None:
            result = run(unit)
            if journal is not None:
                journal.save(unit, result)
        name = unit.receiver if member is None else member.obj.name
        rays[name] = rays.get(name, 0) + result.rays_traced
        if progress is not None:
            progress(len(unit.point_ids))
        return result.values

    extra = [(None, name, sp) for name, sp in plan.extra.items()]
    work = [(m, kind, sp) for m in plan.members for kind, sp in m.sets.items()] + extra

    def finish(member: MemberPlan | None, sample_plan: SamplePlan, arriving, channels: int):
        """A pass's output from the light ``arriving`` at its samples (N, C or 1, n²): ρ times
        it, or for an SSS receiver the dipole's exit transfer tinted by ρ (the SS pass)."""
        samples = sample_plan.samples
        if member is None or member.subsurface is None:
            return albedo_channels(samples.albedo, channels)[:, :, None] * arriving
        exit_transfer = sss.scatter(
            member.obj,
            samples,
            arriving,
            member.subsurface,
            plan.mm_per_unit,
            progress=None if progress is None else _increments(progress),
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

    passes: dict[tuple[str, str], list[np.ndarray]] = {}  # ρ inside: what bounces gather
    outputs: dict[tuple[str, str], list[np.ndarray]] = {}  # what the output keeps
    for member, kind, sample_plan in work:
        order = plan.sh_order if member is None else plan.order_of(member)
        channels = plan.channels if member is None else plan.channels_of(member)
        key = ("", kind) if member is None else (member.obj.name, kind)
        visibility = direct_transfer(
            member, sample_plan, order, lambda unit, m=member: execute(m, unit)
        )
        arriving = visibility[:, None, :]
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
        for member, kind, sample_plan in work:
            key = ("", kind) if member is None else (member.obj.name, kind)
            gathered = np.zeros(passes[key][-1].shape)
            for unit, rows in sample_plan.chunks():
                values = execute(member, unit.with_pass(bounce, previous))
                gathered[rows] = values.reshape(len(unit.point_ids), plan.channels, -1)
            passes[key].append(finish(member, sample_plan, gathered, plan.channels))
            outputs[key].append(kept(member, gathered, passes[key][-1]))

    result = {m.obj.name: outputs[(m.obj.name, m.target)] for m in plan.receivers}
    result.update({name: outputs[("", name)] for name in plan.extra})
    return result, {m.obj.name: rays[m.obj.name] for m in plan.receivers}


def direct_transfer(
    member: MemberPlan | None,
    sample_plan: SamplePlan,
    order: int,
    run: Callable[[SimulationUnit], np.ndarray] | None = None,
) -> np.ndarray:
    """The direct pass at ``sample_plan``'s samples before ρ, ``(N, order**2)``: the visibility
    transfer, or for an SSS receiver the Fresnel-weighted irradiance transfer t_E. ``run``
    gives a unit's occluded estimate (default: :func:`run_unit` on this machine)."""
    run = run or (lambda unit: run_unit(unit).values)
    samples = sample_plan.samples
    occluded = np.zeros((len(samples), order * order))
    for unit, rows in sample_plan.chunks():
        occluded[rows] = run(unit)
    eta = None if member is None or member.subsurface is None else member.subsurface.eta
    return shadowed_transfer(samples.normals, occluded, order, eta)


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
