r"""Whole steps in one compiled call: the compiled engine's run between two outputs (numba).

:meth:`refdem.engine.simulate.Simulation.step` is the step as the reference engine runs it, line by
line from Python, each line a call of a compiled loop with the compiled engine. Between two
outputs the Python between those calls is all that happens. :func:`advance` runs the same lines
for many steps inside one compiled function, ``steps`` of :func:`_make_stepper`:

.. code-block:: text

    Python:   kick, drift, apply_boundaries, update_neighbours          (the first step's opening)
    compiled: repeat: predicted velocities (and the wall's), evaluate, particle sums (and the
              events'), closing kick (and the wall's), place, dissipation, [kick, drift, place,
              wrap, rebuild test of the next step]
    Python:   a neighbour-list rebuild when the test asks for one (then the compiled loop goes on)

The compiled function calls the very kernels the step calls (:mod:`refdem.engine.compiled`,
:mod:`refdem.engine.compiled_step`) with the same arguments, in the same order, and does the
wall's kick and drift, the image offset and the skin test through the same functions as the step
(:func:`~refdem.engine.walls.wall_kick_increment`, :func:`~refdem.engine.walls.wall_drift`,
:func:`~refdem.engine.boundary.image_offset_of`, :func:`~refdem.engine.neighbours.skin_excess`). So it gives the same bits as
``Simulation.step``, and as the reference engine (``tests/test_compiled_run.py`` compares
every array after runs with rebuilds, walls, Lees-Edwards, both schemes, with and without
friction and the dissipation bookkeeping). There is no second copy of an equation: the
equations are those of :mod:`refdem.engine.kernels`, :mod:`refdem.engine.integrate`,
:mod:`refdem.engine.boundary` and :mod:`refdem.engine.walls`, as in the step.

Where it applies (:func:`applies`): the compiled engine in a serial run, while the disks do not
grow (the preparation's drag is in the loop; its end-of-stage checks end a call), with a :class:`~refdem.engine.walls.Walls` (or none) and a :class:`~refdem.engine.boundary.Box` or
:class:`~refdem.engine.boundary.LeesEdwardsBox` of exactly those classes. Everything else (the
growth of the disks in the preparation, MPI runs, boundaries of tests) runs ``Simulation.step``.
The neighbour-list build stays in Python: it is rare, and it makes the pair cache.
"""

from __future__ import annotations

import math

import numpy as np

from . import compiled, compiled_step
from .boundary import Box, LeesEdwardsBox, image_offset_of, skin_slide_of
from .decomposition import SerialDecomposition
from .neighbours import skin_excess
from .walls import Walls, wall_drift, wall_gap, wall_kick_increment

numba = compiled.numba

__all__ = ["advance", "applies"]

_EMPTY = np.zeros(0)
_NO_ROWS = np.zeros(0, np.int64)
#: the wall's state in the float array the stepper updates: x_top, y_top, v_top, strain, last_kick
_WALL_STATE = ("x_top", "y_top", "v_top", "strain", "last_kick")


def _make_stepper(frictional, lees_edwards, law_name, with_walls, resolved, predicted, dissipation, with_drag):
    """The compiled run of one variant (flags fixed at compile time; see the module text)."""
    evaluate = compiled._evaluator(frictional, lees_edwards, law_name)
    dashpot_work = compiled._dashpot_work(law_name)
    particle_sums_into = compiled._particle_sums_into
    particle_dissipation = compiled._particle_dissipation
    event_work = compiled._event_work
    exact_sum = compiled._exact_sum
    kick = compiled_step._kick
    kick_rotation = compiled_step._kick_rotation
    drift = compiled_step._drift
    wrap = compiled_step._wrap
    place_walls = compiled_step._place_walls
    predicted_velocity = compiled_step._predicted_velocity
    predicted_omega = compiled_step._predicted_omega
    largest_squared_displacement = compiled_step._largest_squared_displacement
    drag = compiled_step._drag
    force_t_row = compiled.OUTPUT_ROW_FORCE_T

    @compiled._inline
    def wall_kick(force, top, wall, half_dt, pressure_load, mass, load_values, partials):
        """Walls.kick: V += half_dt (F_y - P L_x) / M, F_y the exact sum over the top-wall disks."""
        for k in range(top.shape[0]):
            load_values[k] = force[top[k], 1]
        wall[4] = wall_kick_increment(half_dt, exact_sum(load_values[:top.shape[0]], partials), pressure_load, mass)
        wall[2] += wall[4]

    @compiled._inline
    def place(position, velocity, top, bottom, base_top, wall, speed, length_x):
        """Walls.place (compiled_step.CompiledLoops.place)."""
        place_walls(position, velocity, top, base_top, np.mod(wall[0], length_x), length_x, wall[1], speed, wall[2],
                    bottom)

    def steps(count, step, dt, position, velocity, omega, force, torque, dissipated, half_dt_over_mass,
              half_dt_over_inertia, radius, predicted_v, predicted_w, pair_i, pair_j, reach, eta_n,
              tangential_damping, spring, inv_mass, touching, old_overlap, old_force_n, old_force_t, inv_mass_t,
              contacts, work_rows, event_rows, event_real, now, sums_work, dissipation_work, size_x, size_y,
              periodic_x, periodic_y, periodic, shear_rate, shear_start, parameters, friction, clip_tension,
              reference_x, reference_y, reference_time,
              half_skin, top, bottom, base_top, wall, speed, y_base_top, y_bottom, mass, pressure_load, length_x,
              load_values, partials, drag_factor, particle_mass, inertia, glued, omega_all, kick_force_buffer,
              kick_torque_buffer, out_touching_a, out_touching_b, out_pairs, out_real, out_flags, dissipation_out):
        """``count`` closings of steps and the openings between them (see :func:`advance`); returns
        (closings done, the step counter, True if the step opened last needs a neighbour-list
        rebuild before its closing, the last evaluation's outputs). The contact tables are written
        to the buffers ``out_*`` (the touching rows to ``out_touching_a`` and ``_b`` in turn: a
        step reads the rows of the step before), the dashpot work added to the table's loss in
        place, the losses per particle to ``dissipation_out``; a step with more contacts than the
        buffers hold gets longer ones, which the steps after it use. Nothing else is allocated per
        step but the event blocks of the resolved scheme and the released springs (a few per step),
        and longer event arrays when a step has more events than they hold."""
        n = position.shape[0]
        half_dt = 0.5 * dt
        jump_rate = shear_rate * size_y
        done = 0
        rebuild = False
        touching_buffer, other_buffer = out_touching_a, out_touching_b
        while True:
            # ---- the closing half of the step: Simulation._compute_forces, kick, place, _account_dissipation
            time = step * dt
            offset = image_offset_of(shear_rate, size_y, time - shear_start, size_x) if lees_edwards else 0.0
            if predicted:
                predicted_velocity(predicted_v, velocity, force, half_dt_over_mass)
                if with_walls:
                    for k in range(top.shape[0]):
                        predicted_v[top[k], 1] = wall[2] + wall[4]
                if frictional:
                    predicted_omega(predicted_w, omega, torque, half_dt_over_inertia)
                seen_v, seen_w = predicted_v, predicted_w
            else:
                seen_v, seen_w = velocity, omega
            out = evaluate(pair_i, pair_j, position, reach, eta_n, tangential_damping, spring, radius, velocity,
                           omega, seen_v, seen_w, size_x, size_y, periodic_x, periodic_y, offset, jump_rate, parameters,
                           friction, clip_tension, dt, resolved, True, inv_mass, touching, old_overlap, old_force_n,
                           old_force_t, contacts, True, work_rows, event_rows, event_real, now, inv_mass_t,
                           touching_buffer, out_pairs, out_real, out_flags)
            (touched, ci, cj, overlap, normal_x, normal_y, _, _, force_n, force_t, spring_t, _, loss, image, arm_i,
             arm_j, released_i, _, energy, events, blocks) = out
            contacts = touched
            # the buffers the table is in (new and longer if the contacts outgrew the old ones)
            touching_buffer, out_pairs, out_real, out_flags, work_rows, event_rows, event_real = blocks
            touching_buffer, other_buffer = other_buffer, touching_buffer
            if not frictional:  # the table's force_t and spring_t: one array of zeros (evaluate_contacts)
                force_t = out_real[force_t_row, :len(touched)]
                for c in range(len(touched)):
                    force_t[c] = 0.0
                spring_t = force_t
            particle_sums_into(force, torque, ci, cj, force_n, force_t, normal_x, normal_y, arm_i, arm_j, frictional,
                               sums_work)
            kick_force, kick_torque = force, torque
            ev_index, ev_real = events
            if resolved:  # the closing kick carries F_{n+1} plus the sub-step corrections
                particle_sums_into(kick_force_buffer, kick_torque_buffer, ev_index[0], ev_index[1], ev_real[2],
                                   ev_real[3], ev_real[0], ev_real[1], ev_real[4] if frictional else _EMPTY,
                                   ev_real[5] if frictional else _EMPTY, frictional, sums_work)
                for p in range(n):  # the event sums, then + F_{n+1} (Simulation._compute_forces)
                    kick_force_buffer[p, 0] = kick_force_buffer[p, 0] + force[p, 0]
                    kick_force_buffer[p, 1] = kick_force_buffer[p, 1] + force[p, 1]
                    if frictional:
                        kick_torque_buffer[p] = kick_torque_buffer[p] + torque[p]
                kick_force, kick_torque = kick_force_buffer, kick_torque_buffer if frictional else torque
            kick(velocity, kick_force, half_dt_over_mass)
            if frictional:
                kick_rotation(omega, kick_torque, half_dt_over_inertia)
            if with_walls:
                wall_kick(kick_force, top, wall, half_dt, pressure_load, mass, load_values, partials)
                place(position, velocity, top, bottom, base_top, wall, speed, length_x)
            if dissipation:
                # loss += the dashpot work, in place
                dashpot_work(ci, cj, normal_x, normal_y, overlap, force_n, force_t, spring_t, arm_i, arm_j, image,
                             velocity, omega, frictional, lees_edwards, jump_rate, parameters, dt, loss, True)
                with_released = frictional and len(released_i) > 0
                booked = particle_dissipation(ci, loss, released_i if with_released else ci[:0],
                                              energy if with_released else _EMPTY, n, with_released, dissipation_work,
                                              dissipation_out)
                for p in range(n):
                    dissipated[p] = dissipated[p] + booked[p]
                if resolved and ev_index.shape[1] > 0:
                    event_loss = event_work(ev_index[0], ev_index[1], ev_real[0], ev_real[1], ev_real[9], ev_real[4],
                                            ev_real[5], ev_real[10], ev_real[11], ev_real[6], ev_real[7], velocity,
                                            omega, frictional, lees_edwards, jump_rate, dt)
                    booked = particle_dissipation(ev_index[0], event_loss, ev_index[0][:0], _EMPTY, n, False,
                                                  dissipation_work, dissipation_out)
                    for p in range(n):
                        dissipated[p] = dissipated[p] + booked[p]
            if with_drag:  # StageDriver.apply_drag: the preparation's drag, the wall's, then place
                drag(velocity, omega_all, dissipated, particle_mass, inertia, glued, drag_factor)
                if with_walls:
                    wall[2] *= drag_factor
                    place(position, velocity, top, bottom, base_top, wall, speed, length_x)
            done += 1
            if done == count:
                break
            # ---- the opening half of the next step: kick, drift, apply_boundaries, the rebuild test
            kick(velocity, force, half_dt_over_mass)
            if frictional:
                kick_rotation(omega, torque, half_dt_over_inertia)
            if with_walls:
                wall_kick(force, top, wall, half_dt, pressure_load, mass, load_values, partials)
            drift(position, velocity, dt)
            if with_walls:
                wall[0], wall[1], wall[3] = wall_drift(wall[0], wall[1], wall[2], wall[3], speed, dt,
                                                       wall_gap(y_base_top, wall[1], y_bottom))
            step += 1
            time = step * dt
            offset = image_offset_of(shear_rate, size_y, time - shear_start, size_x) if lees_edwards else 0.0
            if with_walls:
                place(position, velocity, top, bottom, base_top, wall, speed, length_x)
            if periodic:
                wrap(position, velocity, True, size_x, size_y, periodic_x, periodic_y, lees_edwards, offset,
                     shear_rate)
            d_sq = largest_squared_displacement(position, reference_x, reference_y, size_x, size_y, periodic_x,
                                                periodic_y, lees_edwards, offset)
            slide = skin_slide_of(shear_rate, size_y, time - reference_time) if lees_edwards else 0.0
            if skin_excess(d_sq, half_skin, 0.0, slide) > 0.0:  # VerletList.needs_rebuild
                rebuild = True
                break
        return done, step, rebuild, out

    steps.__name__ = steps.__qualname__ = "_steps_" + "_".join((
        "frictional" if frictional else "frictionless", "lees_edwards" if lees_edwards else "box", law_name,
        "walls" if with_walls else "nowalls", "resolved" if resolved else "plain",
        "predicted" if predicted else "halfstep", "dissipation" if dissipation else "nodissipation",
        "drag" if with_drag else "nodrag"))
    return compiled._variant_kernel(steps)


_steppers = compiled._Variants(_make_stepper)


def applies(sim) -> bool:
    """Whether :func:`advance` can run ``sim`` (see the module text)."""
    if sim.engine != "compiled" or numba is None or type(sim.decomposition) is not SerialDecomposition:
        return False
    if sim.cache is None or sim.cache.touching is None:
        return False
    if sim.stages.growing_next():  # the disks grow: the pair cache's reach changes every step
        return False
    if not isinstance(sim.loops, compiled_step.CompiledLoops):
        return False
    *walls, box = sim.boundaries
    if type(box) not in (Box, LeesEdwardsBox) or any(name in vars(box) for name in ("wrap", "place", "kick")):
        return False
    if len(walls) > 1 or (walls and (type(walls[0]) is not Walls or
                                     any(name in vars(walls[0]) for name in ("place", "kick", "predict", "drift")))):
        return False
    if sim.nlist.search is not compiled_step.CompiledLoops.pair_search:
        return False
    return sim.law.name in ("linear", "hertz") and sim.scene.time.dashpot_velocity in ("predicted", "half-step")


def advance(sim, count: int):
    """``count`` steps of ``sim`` (:func:`applies` must hold), as ``count`` calls of ``sim.step()``
    would make them, byte for byte. Returns nothing; ``sim.contacts`` is the last step's table."""
    s, dt = sim.state, sim.dt
    sim.kick(s.force, s.torque)
    sim.drift()
    sim.apply_boundaries()
    sim.update_neighbours()
    left = int(count)
    while True:
        done, rebuild, out = _run(sim, left)
        left -= done
        _take(sim, out)
        if not rebuild:
            break
        sim._rebuild()
    sim.kick_force = sim.kick_torque = None
    if sim.stage == "prepare":
        sim.stages.check_if_due()  # the rest of StageDriver.after_step of the last step


def _run(sim, count):
    """One call of the variant's stepper with the arrays and numbers of ``sim``."""
    s, cache, nlist, box, law, dt = sim.state, sim.cache, sim.nlist, sim.box, sim.law, sim.dt
    frictional, resolved = sim.frictional, sim.resolved
    walls = sim.walls
    predicted = sim.scene.time.dashpot_velocity == "predicted"
    prepare = sim.scene.prepare
    with_drag = sim.stage == "prepare" and prepare.drag > 0  # StageDriver.apply_drag
    drag_factor = math.exp(-prepare.drag * dt) if with_drag else 1.0
    stepper = _steppers(bool(frictional), bool(box.lees_edwards), law.name, walls is not None, bool(resolved),
                        predicted, bool(sim.track_dissipation), with_drag)
    n = s.n
    loops = sim.loops
    if predicted:
        predicted_v = loops._velocity
        if predicted_v is None or predicted_v.shape != s.velocity.shape:
            predicted_v = loops._velocity = np.empty_like(s.velocity)
        predicted_w = _EMPTY
        if frictional:
            predicted_w = loops._omega
            if predicted_w is None or predicted_w.shape != s.omega.shape:
                predicted_w = loops._omega = np.empty_like(s.omega)
    else:
        predicted_v, predicted_w = s.velocity, _EMPTY
    tables = _table_buffers(cache.pair_i, 0 if cache.contacts is None else len(cache.contacts),
                            bool(box.lees_edwards))
    size = len(tables[0])  # the work arrays hold one entry per contact, as the table buffers do
    work = compiled._WORK
    if walls is not None:
        held = loops._walls
        if held is None or held[0] is not walls or held[1] is not walls.top or held[2] is not walls.bottom:
            held = loops._walls = (walls, walls.top, walls.bottom, compiled_step._rows(walls.top, n),
                                   compiled_step._rows(walls.bottom, n))
        top, bottom, base_top = held[3], held[4], walls.base_top
        wall = np.array([float(getattr(walls, name)) for name in _WALL_STATE])
        wall_numbers = (float(walls.speed), float(walls.y_base_top), float(walls.y_bottom), float(walls.mass),
                        float(walls.spec.pressure * walls.length_x), float(walls.length_x))
    else:
        top = bottom = np.zeros(0, np.int64)
        base_top, wall = np.zeros((0, 2)), np.zeros(len(_WALL_STATE))
        wall_numbers = (0.0, 0.0, 0.0, 1.0, 0.0, 1.0)
    speed, y_base_top, y_bottom, mass, pressure_load, length_x = wall_numbers
    size_x, size_y = (float(v) for v in box.size)
    done, step, rebuild, out = stepper(
        int(count), int(s.step), float(dt), s.position, s.velocity, s.omega if frictional else _EMPTY, s.force,
        s.torque if frictional else _EMPTY, s.dissipated, sim.half_dt_over_mass, sim.half_dt_over_inertia, s.radius,
        predicted_v, predicted_w, cache.pair_i, cache.pair_j, cache.reach, cache.eta_n, cache.tangential_damping,
        cache.spring, cache.inv_mass if resolved else _EMPTY, cache.touching, cache.overlap, cache.force_n,
        cache.force_t,
        cache.inv_mass_t if (resolved and frictional and cache.inv_mass_t is not None) else _EMPTY,
        _NO_ROWS if cache.contacts is None else cache.contacts,  # None: no contacts in the history
        *compiled.work_arrays(cache.pair_i, size),
        work.get("sums", 3, n, np.float64), work.get("dissipation", 0, n, np.float64), size_x, size_y,
        bool(box.periodic[0]), bool(box.periodic[1]), bool(any(box.periodic)), float(box.shear_rate),
        float(getattr(box, "shear_start", 0.0)), law.parameters, float(law.friction), bool(law.clip_tension),
        nlist.reference_x, nlist.reference_y, float(nlist.reference_time), 0.5 * nlist.skin, top, bottom, base_top,
        wall, speed, y_base_top, y_bottom, mass, pressure_load, length_x, work.get("load", 0, len(top) + 1, np.float64),
        compiled._PARTIALS, float(drag_factor), s.mass, s.inertia, sim.glued, s.omega,
        _kick_buffer(work, "kick_force", (n if resolved else 0, 2)),  # the resolved scheme's kick force and torque
        _kick_buffer(work, "kick_torque", (n if frictional and resolved else 0,)),
        *tables,
        np.empty(n if sim.track_dissipation else 0))
    compiled.keep_event_arrays(out[-1])
    s.step = int(step)
    s.time = s.step * dt
    if walls is not None:
        for name, value in zip(_WALL_STATE, wall.tolist()):
            setattr(walls, name, value)
    return done, rebuild, out


def _table_buffers(pair_i, contacts, lees_edwards):
    """The buffers of one stepper call's contact tables (``out_touching_a``, ``_b``, ``out_pairs``,
    ``out_real``, ``out_flags``), for a few more than ``contacts`` contacts
    (:func:`refdem.engine.compiled.table_buffers`). New in every call: the last table of a call is
    the views of them that ``sim.contacts`` keeps (a step never writes into an array an earlier
    table holds)."""
    touching, pairs, real, flags = compiled.table_buffers(pair_i, contacts, lees_edwards)
    return touching, np.empty_like(touching), pairs, real, flags


def _kick_buffer(work, name, shape):
    """A C-contiguous float array of ``shape`` kept between calls (its content does not matter)."""
    array = work.arrays.get(name)
    if array is None or array.shape != shape:
        array = work.arrays[name] = np.empty(shape)
    return array


def _take(sim, out):
    """``sim.contacts`` and ``cache.contacts`` from the last evaluation of a stepper call (as
    :func:`refdem.engine.compiled.evaluate_contacts` makes them: its columns are views of the
    call's buffers, which no later step writes)."""
    sim.contacts = compiled.contact_table_of(out, sim.frictional, bool(sim.box.lees_edwards), sim.resolved)
    sim.cache.contacts = out[0]
