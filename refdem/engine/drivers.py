r"""The drivers around the step: the stages of a scene and the run with its output.

:class:`StageDriver` runs the protocol of a scene: ``prepare`` (compression: disks grow to
the target area fraction, optional drag, until the packing is still), then ``shear`` (the
boundaries impose the shear rate), or a plain ``run``; ``done`` after a preparation
without a shear stage. :class:`RunDriver` advances a number of steps, writes frames and
observable rows, and stops an unstable run after writing the last good state.

Both hold the :class:`~refdem.engine.simulate.Simulation` they drive and use only its step, its
boundaries and its decomposition (sums over all processes), so they run unchanged in a
distributed run.
"""

from __future__ import annotations

import copy
import math
import warnings

import numpy as np

from refdem.errors import InputError, SimulationError
from .forces import ContactTable

#: stages of a scene: "prepare" (compression), "shear", "run" (a scene without stages), "done"
STAGES = ("prepare", "shear", "run", "done")

#: contact-table columns stored in a restart (``image`` too, under Lees-Edwards)
RESTART_TABLE_FIELDS = ("i", "j", "overlap", "normal_x", "normal_y", "sep_x", "sep_y", "force_n", "force_t", "spring_t",
                        "sliding", "loss")
#: optional columns (Lees-Edwards image; lever arms of frictional scenes)
RESTART_TABLE_OPTIONAL = ("image", "arm_i", "arm_j")


def contact_table(data: dict) -> ContactTable:
    """The contact table stored in restart or packing data (``contact_<column>`` entries)."""
    table = ContactTable(**{name: np.array(data[f"contact_{name}"]) for name in RESTART_TABLE_FIELDS})
    for name in RESTART_TABLE_OPTIONAL:
        if f"contact_{name}" in data:
            setattr(table, name, np.array(data[f"contact_{name}"]))
    return table


class StageDriver:
    """The stage of a scene and its transitions (``sim``: the :class:`~refdem.engine.simulate.Simulation`).

    ``stage`` (one of :data:`STAGES`), ``stage_start_step`` (step at which it started),
    ``shear_start_step`` (None before the shear), ``start_radius`` (initial radii by id).
    """

    def __init__(self, sim):
        scene = sim.scene
        self.sim = sim
        self.stage = "prepare" if scene.prepare is not None else ("shear" if scene.shear is not None else "run")
        self.stage_start_step = sim.state.step
        self.shear_start_step = None
        self.start_radius = scene.initial.radius

    def begin(self):
        """A fresh start: disks at their first growth size, or the shear switched on."""
        prep = self.sim.scene.prepare
        if self.stage == "prepare" and prep.area_fraction is not None:
            self.grow(0)
        if self.stage == "shear":
            self.start_shear()

    def from_packing(self, data):
        """Take positions, velocities, springs and wall state from a prepared packing (its last frame)."""
        sim = self.sim
        s = sim.state
        for name in ("position", "velocity", "omega", "force", "torque"):
            setattr(s, name, np.array(data[name], dtype=float))
        s.dissipated = np.zeros(s.n)
        table = contact_table(data)
        table.loss[:] = 0.0
        for boundary in sim.boundaries:
            boundary.restore(data, moving=False)
        s.step, s.time = 0, 0.0
        return table

    # ------------------------------------------------------------------ preparation
    def grow(self, steps_done):
        r"""Disks grow linearly to the final diameters (masses stay final):
        :math:`R = R_0 \bigl(1 + (g - 1) \min(1, n / n_g)\bigr)` after n of the ``growth_steps`` :math:`n_g`."""
        prep, s = self.sim.scene.prepare, self.sim.state
        fraction = min(1.0, steps_done / prep.growth_steps)
        s.radius = self.start_radius[s.id] * (1.0 + (prep.growth_factor - 1.0) * fraction)

    def grow_step(self) -> bool:
        """Grow the disks for the current step if they are growing (preparation to an area
        fraction, up to ``growth_steps``); returns whether they are."""
        prep, done = self.sim.scene.prepare, self.sim.state.step - self.stage_start_step
        growing = self.stage == "prepare" and prep.area_fraction is not None and done <= prep.growth_steps
        if growing:
            self.grow(done)
        return growing

    def apply_drag(self):
        """Preparation damping: v *= exp(-drag dt) on free particles (and the wall bodies); the lost
        kinetic energy is counted as dissipated."""
        sim = self.sim
        factor = math.exp(-sim.scene.prepare.drag * sim.dt)
        sim.loops.drag(sim.state, sim.glued, factor)  # refdem.engine.integrate.drag, or its compiled loop
        for boundary in sim.boundaries:
            boundary.damp(factor)
        sim.place()

    def check_prepared(self):
        """End the preparation when the packing is still (kinetic energy small against the elastic
        energy, or per particle) and every boundary is in balance, or after ``max_steps``."""
        sim = self.sim
        prep, s = sim.scene.prepare, sim.state
        done_steps = s.step - self.stage_start_step
        if prep.area_fraction is not None and done_steps < prep.growth_steps:
            return
        free = ~sim.glued & sim.owned
        kinetic = sim.total(0.5 * s.mass[free] * (s.velocity[free, 0] ** 2 + s.velocity[free, 1] ** 2))
        elastic = sim.total(sim.law.elastic_energy_n(sim.contacts.overlap[sim.booked()]))
        still = kinetic < prep.kinetic_ratio * elastic or kinetic < prep.kinetic_floor * sim.n_free
        still = still and all(boundary.settled(s.force, prep.pressure_tolerance, sim.total)
                              for boundary in sim.boundaries)
        if still:
            self.end_prepare()
        elif done_steps >= prep.max_steps:
            self.end_prepare(f"[prepare]: kinetic energy {kinetic:.3g} still above the threshold after "
                             f"[prepare].max_steps = {prep.max_steps} steps; starting the next stage anyway")

    def end_prepare(self, reason=""):
        if reason:
            warnings.warn(reason, stacklevel=4)
        if self.sim.scene.shear is not None:
            self.start_shear()
            self.sim.refresh_forces()  # the walls' speed (or the mean profile) is new: F(x_n, v_n) again
        else:
            self.stage = "done"
            self.stage_start_step = self.sim.state.step

    def after_step(self):
        """The stage bookkeeping of a step: drag and the end-of-preparation check."""
        if self.stage != "prepare":
            return
        prep = self.sim.scene.prepare
        if prep.drag > 0:
            self.apply_drag()
        self.check_if_due()

    def check_if_due(self):
        """The end-of-preparation check, at every ``[prepare].check_every`` steps of the stage (the
        second half of :meth:`after_step`; :mod:`refdem.engine.compiled_run` runs the first)."""
        if (self.sim.state.step - self.stage_start_step) % self.sim.scene.prepare.check_every == 0:
            self.check_prepared()

    def growing_next(self) -> bool:
        """Whether the disks grow in the next step (:meth:`grow_step` of that step will grow them)."""
        prep = self.sim.scene.prepare
        return (self.stage == "prepare" and prep.area_fraction is not None
                and self.sim.state.step + 1 - self.stage_start_step <= prep.growth_steps)

    # ------------------------------------------------------------------ shear
    def start_shear(self):
        """Switch to the shear stage at the current step: every boundary takes the shear rate."""
        sim = self.sim
        s = sim.state
        self.stage = "shear"
        self.stage_start_step = self.shear_start_step = s.step
        sim.shear_boundaries(sim.scene.shear.shear_rate, s.time, s)

    def shear_steps(self) -> int:
        """Steps of the shear (or plain) stage: from [shear].strain or [time].steps."""
        return self.sim.scene.time.steps

    # ------------------------------------------------------------------ restart
    def restart_data(self) -> dict:
        return {"stage": self.stage, "stage_start_step": int(self.stage_start_step),
                "shear_start_step": -1 if self.shear_start_step is None else int(self.shear_start_step)}

    def restore(self, data):
        """The stage of restart data, and the boundaries' state (a shear resumes at its start time)."""
        sim = self.sim
        stage = data.get("stage", self.stage)
        stage = stage.decode() if isinstance(stage, bytes) else str(stage)
        if stage not in STAGES:
            raise InputError(f"restart data has an unknown stage {stage!r}")
        self.stage = stage
        self.stage_start_step = int(data.get("stage_start_step", 0))
        start = int(data.get("shear_start_step", -1))
        self.shear_start_step = None if start < 0 else start
        for boundary in sim.boundaries:
            boundary.restore(data)
        if self.shear_start_step is not None:
            sim.shear_boundaries(sim.scene.shear.shear_rate, self.shear_start_step * sim.dt)


class RunDriver:
    """Steps, frames and observable rows, and the instability stop (``sim``: the Simulation)."""

    def __init__(self, sim):
        self.sim = sim
        #: copies of the attributes of the last state checked good (see :meth:`snapshot`)
        self.last_good = None
        self.last_frame_step = -1

    def run_scene(self, writer=None, progress=None):
        """Run the scene's whole protocol: preparation until it is done, then the shear (or plain) stage."""
        sim = self.sim
        if sim.stage == "prepare":
            limit = sim.scene.prepare.max_steps + sim.scene.prepare.growth_steps + 1
            prep_progress = None if progress is None else progress("prepare", limit)
            while sim.stage == "prepare":  # the stage driver ends it (by max_steps at the latest)
                self.run(limit, writer=writer, progress=prep_progress, final_frame=False,
                         until=lambda: sim.stage != "prepare")
            if writer is not None and sim.state.step % sim.scene.output.every != 0:
                writer.write_frame(sim, sim.observables())
        if sim.stage in ("shear", "run"):
            steps = sim.shear_steps()
            sim.run(steps, writer=writer, progress=None if progress is None else progress(sim.stage, steps))

    def run(self, steps: int, writer=None, progress=None, check_every: int = 100, final_frame=True, until=None):
        """Advance ``steps`` steps; see :meth:`refdem.engine.simulate.Simulation.run`. ``until``: a
        callable asked after every step; when it answers True, that step is the last (the
        preparation runs until its stage driver ends it)."""
        sim = self.sim
        every, observe_every = sim.scene.output.every, sim.scene.output.observe_every
        steps = int(steps)
        whole = _whole_steps(sim) if sim.whole_steps else None
        k = 0
        while k < steps:
            # with the compiled engine, the steps up to the next one that is checked or written run
            # in one compiled call (refdem.engine.compiled_run, the same bytes as sim.step())
            count = 1
            if whole is not None and whole.applies(sim):
                count = self.steps_to_next_output(k, steps, check_every, writer)
            try:
                if count > 1:
                    whole.advance(sim, count)
                else:
                    sim.step()
            except SimulationError as exc:  # e.g. found non-finite at a neighbour-list rebuild
                self.stop(exc, writer)
            k += count - 1
            step = sim.state.step
            last = k == steps - 1 or (until is not None and until())
            frame = writer is not None and (step % every == 0 or (final_frame and last))
            row = writer is not None and not frame and step % observe_every == 0
            regular = k % check_every == 0 or last
            if regular or frame or row:
                self.check_or_stop(writer, keep=regular)
            if frame:
                writer.write_frame(sim, sim.observables())
                self.last_frame_step = step
            elif row:
                writer.write_observables(sim, sim.observables())
            if progress is not None:
                progress(k + 1, steps)
            if last:
                break
            k += 1

    def steps_to_next_output(self, k, steps, check_every, writer):
        """How many steps from loop index ``k`` on (that one included) up to the next one after which
        :meth:`run` checks the state or writes: a multiple of ``check_every`` of the index, the last
        one, a step number that is a multiple of ``[output].every`` or ``observe_every`` (with a writer)."""
        sim = self.sim
        step = sim.state.step
        every, observe_every = sim.scene.output.every, sim.scene.output.observe_every
        end = min(steps - 1, (k // check_every + 1) * check_every if k % check_every else k)
        after = step + 1  # the step number after loop index k
        if writer is not None:
            for period in (every, observe_every):
                end = min(end, k + (-after) % period)
        if sim.stage == "prepare":  # the stage driver's checks (they may end the stage: ``until``)
            end = min(end, k + (-(after - sim.stage_start_step)) % sim.scene.prepare.check_every)
        return end - k + 1

    def check_or_stop(self, writer, keep=True):
        """``check_finite``; keep a copy of the good state (``keep``: at the regular checks), and
        on failure write that copy as the last frame before raising."""
        try:
            self.sim.check_finite()
        except SimulationError as exc:
            self.stop(exc, writer)
        if writer is not None and keep:
            self.last_good = self.snapshot()

    def stop(self, exc, writer):
        """End an unstable run: write the last good state seen (if newer than the last frame), then raise."""
        sim, good = self.sim, self.last_good
        message = str(exc)
        if writer is not None and good is not None and good["state"].step > self.last_frame_step:
            vars(sim).update(good)
            writer.write_frame(sim, sim.observables())
            message += f"; the last good state (step {good['state'].step}) was written as the last frame"
        raise SimulationError(message) from None

    def snapshot(self) -> dict:
        """The attributes a frame is written from, copied (the contact table is replaced, never changed, each step)."""
        sim = self.sim
        return {"state": sim.state.copy(), "contacts": sim.contacts, "owned": sim.owned.copy(),
                "boundaries": tuple(copy.copy(boundary) for boundary in sim.boundaries)}


def _whole_steps(sim):
    """:mod:`refdem.engine.compiled_run` with the compiled engine (imported only then: the reference
    engine does not import numba), else None. Whether it can run the next steps is asked before each
    call (:func:`~refdem.engine.compiled_run.applies`): a preparation grows its disks first, one step
    at a time, and goes on in whole steps."""
    if sim.engine != "compiled":
        return None
    from . import compiled_run

    return compiled_run
