r"""Optional compiled (numba) force evaluation that reproduces the numpy reference bit for bit.

The numpy functions of :mod:`refdem.engine.forces` are the reference and the readable default.
This module provides drop-in replacements with the same signatures and the same return
values, byte for byte:

==========================  ==============================================
``evaluate_contacts``       :func:`refdem.engine.forces.evaluate_contacts`, both schemes
                            (``resolved=False``: plain; ``resolved=True``: the
                            sub-step scheme, with ``table.events``)
``particle_sums``           :func:`refdem.engine.forces.particle_sums`
``dashpot_work``            :func:`refdem.engine.forces.dashpot_work`
``particle_dissipation``    :func:`refdem.engine.forces.particle_dissipation`
``event_work``              :func:`refdem.engine.forces.event_work`
==========================  ==============================================

``refdem.Simulation(scene, engine="compiled")`` (or ``refdem run --engine compiled``)
uses them; ``FUNCTIONS`` maps the names to the functions. ``available()``
tells whether numba can be imported; without numba the module still imports, and calling
a compiled function raises an ImportError that says what to install.

**Why the bits are the same** (docs/compiled.md has the long version):

* there is one copy of every equation: the functions of :mod:`refdem.engine.kernels`, of
  :mod:`refdem.engine.boundary` (``minimum_image``, ``sheared_velocity_x``) and the law's kernels
  (:mod:`refdem.engine.laws`) are called here with scalars and by :mod:`refdem.engine.forces` with arrays;
  this module holds only the loops over pairs and contacts and the jit wrapping;
* every kernel is ``numba.njit(cache=True, fastmath=False, error_model="numpy")``, serial
  (no ``parallel=True``): IEEE double arithmetic, no reassociation, no FMA contraction
  (numba emits plain ``fmul``/``fadd`` without the ``contract`` flag, so LLVM never fuses
  them), divisions by zero give inf/nan as in numpy instead of raising; numpy's elementwise
  operations are correctly rounded and so are LLVM's, so equal expressions give equal bits;
* ``np.bincount`` adds its weights one by one in index order, starting from 0.0 in every
  bin: the sums here do the same, one accumulator per ``bincount`` of the reference, and
  combine the accumulators afterwards exactly as the reference combines its bincounts
  (``sum_j - sum_i``; ``-(sum_i + sum_j)``; ``loss`` starts from ``np.zeros`` and has the
  slip work *added* to it, so a ``-0.0`` becomes ``+0.0`` as in the reference);
* the contacts come out in candidate-list order (the order of ``np.nonzero``), the events
  in the reference's order (started contacts in table order, then ended ones in the order
  of ``cache.contacts``), and the candidate-pair cache (springs; the contact history of
  ``PairCache.remember``: touching, overlap, force_n, force_t, contacts) is left exactly
  as the reference leaves it.

The kernels: one pass over the candidate pairs (:func:`_touching_pairs`: minimum image,
distance test, springs of contacts that ended), one pass over the touching pairs
(``contact_law`` of :func:`_make_evaluator`: the contact law, the own-contact dashpot and
the onset of new contacts, the history), the events (``contact_events``), all run by one
call of a kernel made by :func:`_make_evaluator` (one variant per frictional / Lees-Edwards /
contact-law combination); and one pass each for the per-particle sums, the dashpot work
(one variant per law) and the dissipation. Each pass is a plain loop: a per-pair input is
one more array argument read at the candidate row ``k``, a per-contact output one more
array written at the contact row ``c``.

Not compiled here: the neighbour-list build (its pair search: :mod:`refdem.engine.cells`), the kicks and drift, the wrap, the rebuild test
(those four: :mod:`refdem.engine.compiled_step`), the sums of the event table
(``refdem.engine.simulate`` sums it with the reference ``particle_sums``; the compiled one gives
the same bytes on it), and everything else outside the force pass.
"""

from __future__ import annotations

import math

import numpy as np

from . import kernels, observe
from .boundary import minimum_image, sheared_velocity_x
from .forces import ContactEvents, ContactTable, EventLoss
from .kernels import jitable
from .laws import law_class

def _import_numba_skipping_blas_probe():
    """``import numba``, and its numpy-array implementations (``numba.np.arraymath``) imported
    without their BLAS probe.

    ``numba.np.arraymath``, which numba imports when it sets up its first kernel, imports
    ``scipy.linalg.cython_blas`` to decide whether ``np.correlate`` and ``np.convolve`` may call a
    BLAS dot product (its flag ``_HAVE_BLAS``; those two fall back to a plain loop without). The
    import of ``scipy.linalg`` costs 0.15-0.2 s, about a quarter of the compiled engine's start-up, and
    no refdem kernel calls either function (nor any other BLAS or LAPACK routine). While
    ``numba.np.arraymath`` is imported here, ``sys.modules`` maps ``scipy.linalg`` to None (an
    import of it then fails at once); the entry is removed afterwards, so that any later import
    of ``scipy.linalg`` (numba's own ``np.linalg`` support included) loads it as usual. Nothing is
    changed when ``scipy.linalg`` or ``numba.np.arraymath`` is already imported."""
    import sys

    import numba as module

    blocked = "scipy.linalg" not in sys.modules and "numba.np.arraymath" not in sys.modules
    if blocked:
        sys.modules["scipy.linalg"] = None
    try:
        import numba.np.arraymath  # noqa: F401
    finally:
        if blocked and sys.modules.get("scipy.linalg", 0) is None:
            del sys.modules["scipy.linalg"]
    return module


try:  # numba is optional: the module must import (and ``available()`` answer) without it
    numba = _import_numba_skipping_blas_probe()
except ImportError as _exc:  # pragma: no cover - exercised only without numba
    numba = None
    _NUMBA_ERROR = _exc
else:
    _NUMBA_ERROR = None
    kernels.register_with_numba()  # every equation marked jitable so far (the laws' included)

__all__ = ["available", "evaluate_contacts", "particle_sums", "dashpot_work", "particle_dissipation", "event_work",
           "FUNCTIONS"]


def available() -> bool:
    """True if numba can be imported (the compiled functions can run)."""
    return numba is not None


def _require():
    if numba is None:
        raise ImportError("refdem.engine.compiled needs numba, which is not installed (pip install numba, or "
                          "pip install -e '.[compiled]' if the extra is defined); the numpy functions of "
                          "refdem.engine.forces compute the same results bit for bit") from _NUMBA_ERROR


def _inline(function):
    """A small helper of the loops, inlined into them by numba (so that the flags it gets from a
    variant's closure constants prune its branches); the function as is without numba."""
    if numba is None:
        return function
    return numba.njit(inline="always", fastmath=False, error_model="numpy", boundscheck=False)(function)


def _kernel(function):
    """``numba.njit(cache=True)`` with the settings that keep IEEE semantics, its on-disk cache keyed
    by :class:`_SourceKeyedCache` (and the function as is without numba)."""
    if numba is None:
        return function
    dispatcher = numba.njit(cache=True, fastmath=False, error_model="numpy", boundscheck=False)(function)
    dispatcher._cache = _SourceKeyedCache(function)
    return dispatcher


#: a function made by a factory (one per variant) is cached like any kernel: its qualified name
#: encodes the variant's flags and law (see :func:`_make_evaluator`)
_variant_kernel = _kernel


def _physics_sources_digest() -> str:
    """SHA-256 of the text of every module of the engine (``refdem/engine/**/*.py``)."""
    import hashlib
    from pathlib import Path

    package = Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for path in sorted(package.rglob("*.py")):
        digest.update(path.relative_to(package).as_posix().encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()


if numba is not None:
    from numba.core.caching import FunctionCache as _FunctionCache

    class _SourceKeyedCache(_FunctionCache):
        """numba's function cache, keyed by what the compiled code is made of.

        numba keys its on-disk cache by the file of the function alone (its modification
        time and size), but a kernel inlines the equations of other files (kernels.py, the
        laws, boundary.py, integrate.py, walls.py): with numba's key, a changed equation there
        left the old machine code in the cache, and the compiled engine silently computed the
        old physics. Factories add a second problem: the closures of their functions pickle
        with an identifier new in every process, so their key never matched and every
        process compiled them again (about 10 s a variant). The key here is the function's
        qualified name, its bytecode and the digest of every engine module
        (:func:`_physics_sources_digest`): the same key in every process, and a new one
        whenever any engine file changes (the kernels are then compiled once again)."""

        _digest = None

        def _index_key(self, sig, codegen):
            import hashlib

            if _SourceKeyedCache._digest is None:
                _SourceKeyedCache._digest = _physics_sources_digest()
            code = hashlib.sha256(self._py_func.__code__.co_code).hexdigest()
            return sig, codegen.magic_tuple(), (self._py_func.__qualname__, code, _SourceKeyedCache._digest)


# =============================================================================== passes
# The equations are the functions of refdem/engine/kernels.py, refdem/engine/boundary.py and the law's
# kernels (refdem/engine/laws/): the loops below only read, call and write; numba inlines the calls.
# Indices into arrays are cast to unsigned integers (``_row``): numba then skips the
# negative-index wraparound it otherwise emits for every access with a signed index (a
# shift, an and and an add per access). The kernels index only with valid rows: candidate
# rows of the pair cache and particle rows of its pair lists (as the reference does).

@jitable
def _row(index):
    """An array index as uint64 (no wraparound code for negative indices)."""
    return np.uint64(index)


@_inline
def _velocity_difference(v, p, q, lees_edwards, image_y, jump_rate):
    r""":math:`\mathbf{v}_q - \mathbf{v}_p`, under Lees-Edwards with the image's velocity jump
    (:func:`refdem.engine.boundary.sheared_velocity_x`)."""
    dv_x = v[q, 0] - v[p, 0]
    if lees_edwards:
        dv_x = sheared_velocity_x(dv_x, image_y, jump_rate)
    dv_y = v[q, 1] - v[p, 1]
    return dv_x, dv_y


@_inline
def _relative_velocities(v, w, p, q, n_x, n_y, arm_i, arm_j, frictional, lees_edwards, image_y, jump_rate):
    r"""(dv_x, dv_y, v_n, v_t) of the pair (p, q) in the velocity field (v, w); v_t = 0.0 without friction."""
    dv_x, dv_y = _velocity_difference(v, p, q, lees_edwards, image_y, jump_rate)
    v_n = kernels.normal_velocity(n_x, n_y, dv_x, dv_y)
    v_t = 0.0
    if frictional:
        v_t = kernels.slip_velocity(n_x, n_y, dv_x, dv_y, w[p], w[q], arm_i, arm_j)
    return dv_x, dv_y, v_n, v_t


@_inline
def _separation(position, p, q, size_x, size_y, periodic_x, periodic_y, lees_edwards, offset):
    """Minimum-image :math:`\\mathbf x_q - \\mathbf x_p` and the y image index (``boundary.minimum_image``)."""
    return minimum_image(position[q, 0] - position[p, 0], position[q, 1] - position[p, 1], size_x, size_y,
                         periodic_x, periodic_y, lees_edwards, offset)


@_inline
def _lever_arms(radius, p, q, overlap, frictional):
    """(a_i, a_j) of the pair (p, q) at ``overlap`` (0.0, 0.0 without friction)."""
    if frictional:
        return kernels.lever_arm(radius[p], overlap), kernels.lever_arm(radius[q], overlap)
    return 0.0, 0.0


@_kernel
def _touching_pairs(pair_i, pair_j, position, reach, spring, frictional,
                    size_x, size_y, periodic_x, periodic_y, lees_edwards, offset,
                    rows, sep_x, sep_y, image, capacity, gone, now):
    r"""Pass 1, over the candidate pairs k: which pairs touch, and the springs of those that ended.

    :math:`\mathbf{d} = \mathbf{x}_j - \mathbf{x}_i` (minimum image), touching where
    :math:`d_x^2 + d_y^2 < (R_i + R_j)^2` (``reach[k]`` squared, as ``PairCache.reach_sq``
    is; also written to ``now[k]``). For the touching pairs, in candidate order, it writes the
    row k to the work array ``rows``, and :math:`\mathbf{d}` and the image index to
    ``sep_x``, ``sep_y``, ``image``: the rows of the contact table's block, where pass 2 reads
    them and where they stay as the table's columns. In a frictional evaluation a pair that
    does not touch but still holds a spring has ended: its row goes to ``gone`` (its energy is
    taken and the spring zeroed by the evaluation kernel at the end, after the events have
    read it). Only the first ``capacity`` entries of each are written (all of them have at
    least that length): when more pairs touch or ended, the caller gives longer arrays and
    runs the pass again.

    Returns (number of touching pairs, number of ended springs).
    """
    m = len(pair_i)
    c = 0
    g = 0
    for k in range(m):
        p = _row(pair_i[k])
        q = _row(pair_j[k])
        d_x, d_y, image_y = _separation(position, p, q, size_x, size_y, periodic_x, periodic_y, lees_edwards, offset)
        inside = kernels.squared_length(d_x, d_y) < reach[k] * reach[k]
        now[k] = inside
        # every candidate is written at the next free row, which advances only if the pair
        # touches (no data-dependent branch: a mispredicted one costs more than this; the
        # test of the capacity is true until the block is full)
        row = _row(c)
        if c < capacity:
            rows[row] = k
            sep_x[row] = d_x
            sep_y[row] = d_y
            if lees_edwards:
                image[row] = image_y
        c += inside
        if frictional:
            # ended: not touching but still holding a spring (np.nonzero(springs) after
            # zeroing the touching ones; a NaN counts as nonzero). The same branchless scheme
            # (a branch on this rare case measured 15 % slower for the whole evaluation)
            if g < capacity:
                gone[_row(g)] = k
            g += (spring[k] != 0.0) > inside
    return c, g


@_inline
def _buffers(size, pair_i, output_rows, row_dtype):
    """New table buffers (``out_touching``, ``out_pairs``, ``out_real`` of ``output_rows`` rows,
    ``out_flags``) and work rows (``work_rows``, two rows of ``row_dtype``) of an evaluation, for
    ``size`` contacts."""
    return (np.empty(size, np.int64), np.empty((2, size), pair_i.dtype), np.empty((output_rows, size)),
            np.empty(size, np.bool_), np.empty((2, size), row_dtype))


#: the rows of the real event array of an evaluation (one entry per event row of ``contact_law``):
#: vertex_delta, start_theta, start_v_n, start_v_t, onset_v_n, onset_v_t
WORK_REAL_ROWS = 6
#: the length the event arrays start with, and the longest kept between calls (a step has a few
#: events; a longer array, made for a burst of them, is let go after its call)
EVENT_ROWS_START = 64
EVENT_ROWS_KEPT = 4096


@_inline
def _event_views(event_real):
    """The rows of the event array: (vertex_delta, start_theta, start_v_n, start_v_t, onset_v_n, onset_v_t)."""
    return event_real[0], event_real[1], event_real[2], event_real[3], event_real[4], event_real[5]


@_inline
def _grown_events(event_rows, event_real, front, back):
    """Event arrays twice as long (and 64 more): the first ``front`` entries (the started contacts)
    stay at the front, the last ``back`` (the vertex events, written from the back) at the back."""
    old = event_rows.shape[0]
    size = 2 * old + 64
    rows = np.empty(size, event_rows.dtype)
    real = np.empty((event_real.shape[0], size))
    for e in range(front):
        rows[e] = event_rows[e]
        for r in range(event_real.shape[0]):
            real[r, e] = event_real[r, e]
    for e in range(1, back + 1):
        rows[size - e] = event_rows[old - e]
        for r in range(event_real.shape[0]):
            real[r, size - e] = event_real[r, old - e]
    return rows, real


#: the real rows of a contact table's block (``contact_law``): sep_x, sep_y, overlap, normal_x,
#: normal_y, force_n, loss, force_t, spring_t, arm_i, arm_j and, under Lees-Edwards only
#: (:func:`output_rows`), the image index
OUTPUT_ROWS = 12
#: the row of that block a whole-step run uses beyond the table: force_t (the zeros of a frictionless
#: table, :mod:`refdem.engine.compiled_run`); the image row, the last
OUTPUT_ROW_FORCE_T = 7
OUTPUT_ROW_IMAGE = 11


@jitable
def output_rows(lees_edwards):
    """The real rows of a contact table's block: :data:`OUTPUT_ROWS`, less the image row off Lees-Edwards."""
    return OUTPUT_ROWS if lees_edwards else OUTPUT_ROWS - 1


#: the work rows (touching rows, ended springs, event rows) are int32 while every candidate row fits
ROW_INDEX_LIMIT = 2**31 - 1


def work_row_dtype(candidates):
    """The dtype of an evaluation's integer work rows: int32 below :data:`ROW_INDEX_LIMIT` candidate
    pairs (4 bytes less per entry), else int64."""
    return np.int32 if candidates < ROW_INDEX_LIMIT else np.int64


def _make_evaluator(frictional, lees_edwards, law_name):
    """The kernel of one force evaluation for one variant (frictional or not, Lees-Edwards or
    not, one contact law): the flags are closure constants, which numba types as literals, and
    the law's kernels closure functions; the passes are compiled for those values, without the
    branches of the other variants (about 10 % faster than one kernel with run-time flags; the
    scheme flag ``resolved`` gains nothing measurable and stays a run-time argument)."""
    law = law_class(law_name).kernels
    elastic_force_n, dashpot_n, stiffness_t, dashpot_t = (law.elastic_force_n, law.dashpot_n, law.stiffness_t,
                                                          law.dashpot_t)

    @jitable
    def normal_force_of(elastic, eta, v_n, clip_tension):
        force_n = kernels.normal_force(elastic, eta, v_n)
        if clip_tension:
            force_n = kernels.without_tension(force_n)
        return force_n

    @jitable
    def at_zero_overlap(v_n, v_t, eta_n, eta_t, parameters, friction, clip_tension):
        """Normal and capped tangential force of a contact at zero overlap (``forces.contact_events``)."""
        dashpot = normal_force_of(elastic_force_n(0.0, parameters), dashpot_n(0.0, eta_n), v_n, clip_tension)
        if not frictional:
            return dashpot, 0.0
        capped = kernels.capped_dashpot(kernels.dashpot_force_t(dashpot_t(0.0, eta_t), v_t),
                                        kernels.coulomb_limit(friction, dashpot))
        return dashpot, capped

    @jitable
    def contact_law(count, rows, pair_i, pair_j, radius, reach_of, eta_n_of,
                    tangential_damping, spring, velocity, omega, dashpot_velocity, dashpot_omega, jump_rate, parameters,
                    friction, clip_tension, dt, resolved, remember, inv_mass, was_touching, old_overlap, old_force_n,
                    old_force_t, event_rows, event_real, inv_mass_t, out_touching, out_pairs, out_real, out_flags):
        r"""Pass 2, over the touching pairs c (candidate row k = rows[c]): the contact law, in the
        order of :func:`refdem.engine.forces.evaluate_contacts`: geometry, lever arms, the relative
        velocities of the half-step and of the dashpot velocities, the own-contact dashpot
        velocity and the onset of a contact that started (resolved), :math:`F_n`, and with
        friction the spring increment, the Coulomb test and reset, the slip work; the new
        spring is written to ``spring[k]`` in place and (``remember``) the history of
        ``PairCache.remember`` at k after it was read. The event rows go to the event arrays
        ``event_rows`` (the table row c) and ``event_real`` (:func:`_event_views`): those of the
        contacts that started (theta, v_n, v_t and their velocities at the onset,
        ``forces.onset_velocities``) from the front, those of the vertex and cone events from the
        back; when they are full, longer ones (:func:`_grown_events`), returned after the table.

        The columns are the first ``count`` entries of the rows of ``out_touching`` (>= C,) int64,
        ``out_pairs`` (2, >= C) (the dtype of the pair lists), ``out_real`` (:func:`output_rows`,
        >= C) float64 and ``out_flags`` (>= C,) bool: buffers of the caller (``evaluate`` makes
        them long enough), reused from step to step by a whole-step run (nothing is allocated
        then), returned last. Rows 0 and 1 of ``out_real`` (d) and its image row hold pass 1's
        values.

        Extending it: a per-pair input is another (M,) argument read as ``x[k]``; a per-contact
        output another row of ``out_real`` (:data:`OUTPUT_ROWS` one more, before the image row),
        written at ``c`` and added to the returned tuple; a per-ended-contact quantity belongs to pass 1 or to
        ``contact_events``.
        """
        touching = out_touching[:count]
        ci = out_pairs[0, :count]
        cj = out_pairs[1, :count]
        sep_x = out_real[0, :count]
        sep_y = out_real[1, :count]
        # (off Lees-Edwards the block has no image row: an empty view of row 0 stands for it)
        image = out_real[OUTPUT_ROW_IMAGE if lees_edwards else 0, :count if lees_edwards else 0]
        overlap = out_real[2, :count]
        normal_x = out_real[3, :count]
        normal_y = out_real[4, :count]
        force_n = out_real[5, :count]
        # with friction every entry is written below; without, the loss stays 0 (the other
        # tangential columns are empty: the wrapper gives the reference's zeros)
        loss = out_real[6, :count]
        if not frictional:
            for c in range(count):
                loss[c] = 0.0
        n_friction = count if frictional else 0
        force_t = out_real[OUTPUT_ROW_FORCE_T, :n_friction]
        spring_t = out_real[8, :n_friction]
        sliding = out_flags[:n_friction]
        arm_i = out_real[9, :n_friction]
        arm_j = out_real[10, :n_friction]
        s = 0
        n_vertex = 0
        start_c = event_rows
        vertex_delta, start_theta, start_v_n, start_v_t, onset_v_n, onset_v_t = _event_views(event_real)
        last = len(start_c) - 1
        half_dt = 0.5 * dt
        first = 0
        while True:
            # the contacts from ``first`` on while the event arrays have room: a contact has at most
            # one event row (started, or the vertex / cone of an old one), so one free entry is
            # checked before a contact is touched, and a full array is grown between two contacts
            # (out of the loop, whose arrays stay the same inside it)
            stop = count
            for c in range(first, count):
                if s + n_vertex >= len(start_c):
                    stop = c
                    break
                k = _row(rows[c])
                touching[c] = k
                p_row = pair_i[k]
                q_row = pair_j[k]
                ci[c] = p_row
                cj[c] = q_row
                p = _row(p_row)
                q = _row(q_row)
                reach = reach_of[k]
                pair_eta_t = kernels.tangential_dashpot_constant(eta_n_of[k], tangential_damping)  # PairCache.eta_t
                d_x = sep_x[c]  # written by pass 1
                d_y = sep_y[c]
                # r^2 of pass 1, recomputed (the same bits)
                delta, n_x, n_y = kernels.contact_geometry(d_x, d_y, np.sqrt(kernels.squared_length(d_x, d_y)), reach)
                overlap[c] = delta
                normal_x[c] = n_x
                normal_y[c] = n_y
                a_i, a_j = _lever_arms(radius, p, q, delta, frictional)
                if frictional:
                    arm_i[c] = a_i
                    arm_j[c] = a_j
                image_y = image[c] if lees_edwards else 0.0
                # relative velocities: half-step (spring increment, onset) and the dashpots' velocities
                dv_x, dv_y, v_n, v_t = _relative_velocities(velocity, omega, p, q, n_x, n_y, a_i, a_j, frictional,
                                                            lees_edwards, image_y, jump_rate)
                _, _, vd_n, vd_t = _relative_velocities(dashpot_velocity, dashpot_omega, p, q, n_x, n_y, a_i, a_j,
                                                        frictional, lees_edwards, image_y, jump_rate)
                elastic = elastic_force_n(delta, parameters)
                eta_n = dashpot_n(delta, eta_n_of[k])
                started = False
                theta = 0.0
                previous_n = 0.0
                half_dt_over_mass_t = 0.0
                inverse_t = 1.0
                predicted_n = vd_n
                on_v_n = v_n
                on_v_t = v_t
                if resolved:
                    was = was_touching[k]
                    previous_n = old_force_n[k] if was else 0.0
                    if frictional:
                        # both own-contact implicit dashpots, their factors with one division (forces.evaluate_contacts)
                        half_dt_over_mass_t = half_dt * inv_mass_t[k]
                        inverse_n, inverse_t = kernels.own_contact_inverses(half_dt * inv_mass[k], eta_n,
                                                                            half_dt_over_mass_t,
                                                                            dashpot_t(delta, pair_eta_t))
                        vd_n = kernels.own_velocity(vd_n, elastic, previous_n, half_dt * inv_mass[k], inverse_n)
                    else:
                        vd_n = kernels.own_contact_velocity(vd_n, elastic, previous_n, eta_n, half_dt * inv_mass[k])
                    if not was:
                        started = True
                        theta = kernels.event_fraction(kernels.onset_gap(d_x, d_y, dv_x, dv_y, dt, reach), delta)
                        # the velocities at the onset: along the normal there, lever arms at zero overlap
                        on_n_x, on_n_y = kernels.onset_normal(d_x, d_y, dv_x, dv_y, dt, theta)
                        on_a_i, on_a_j = _lever_arms(radius, p, q, 0.0, frictional)
                        _, _, on_v_n, on_v_t = _relative_velocities(velocity, omega, p, q, on_n_x, on_n_y, on_a_i,
                                                                    on_a_j, frictional, lees_edwards, image_y,
                                                                    jump_rate)
                        slot = _row(s)
                        start_c[slot] = c
                        start_theta[slot] = theta
                        start_v_n[slot] = v_n
                        start_v_t[slot] = v_t
                        onset_v_n[slot] = on_v_n
                        onset_v_t[slot] = on_v_t
                        s += 1
                f_n = normal_force_of(elastic, eta_n, vd_n, clip_tension)
                force_n[c] = f_n
                f_t = 0.0
                vertex = 1.0
                if frictional:
                    # spring increment with the half-step slip (of a new contact: the part of the step
                    # after it started), Coulomb test with the dashpot slip
                    spring_old = spring[k]
                    slip = v_t
                    if resolved:
                        # the midpoint rule's slip (forces.evaluate_contacts)
                        slip = kernels.midpoint_slip_velocity(d_x, d_y, dv_x, dv_y, dt, reach, omega[p], omega[q],
                                                              radius[p], radius[q])
                    increment = kernels.spring_increment(slip, dt)
                    if started:
                        increment = kernels.after_onset(increment, theta)
                    kt = stiffness_t(delta, parameters)
                    eta_t = dashpot_t(delta, pair_eta_t)
                    onset_work = 0.0
                    if started:
                        # the spring of a new contact that starts sliding: on the cone (forces.evaluate_contacts)
                        limit = kernels.coulomb_limit(friction, normal_force_of(
                            elastic_force_n(0.0, parameters), dashpot_n(0.0, eta_n_of[k]), on_v_n, clip_tension))
                        spring_old = kernels.onset_spring(dashpot_t(0.0, pair_eta_t), on_v_t, limit, kt)
                        onset_work = kernels.slip_work(kt, 0.0, spring_old, 0.0)
                    if resolved:
                        # stick-slip event at the cone's vertex (F_n changed sign inside the step); the rest
                        # of spring_through_vertex's select (the plain increment) inline: the rare event branched
                        vertex = kernels.vertex_fraction(previous_n, f_n)
                    if resolved and vertex < 1.0:
                        spring_base, spring_trial, vertex_work = kernels.spring_through_vertex(
                            vertex, spring_old, increment, kernels.slip_after(vertex, slip, vd_t, dt), eta_t,
                            kernels.vertex_velocity(vertex, slip, vd_t, old_force_t[k],
                                                    kernels.coulomb_limit(friction, previous_n), half_dt_over_mass_t),
                            kt)
                    else:
                        spring_base, spring_trial, vertex_work = spring_old, spring_old + increment, 0.0
                        if started:
                            vertex_work = onset_work
                    limit = kernels.coulomb_limit(friction, f_n)
                    xi = spring_trial
                    stick_trial = 0.0
                    if started:
                        # a new contact: tested against the cone of its onset-consistent normal force
                        onset_limit = kernels.coulomb_limit(friction, normal_force_of(
                            elastic, eta_n, kernels.onset_contact_velocity(
                                predicted_n, normal_force_of(elastic_force_n(0.0, parameters),
                                                             dashpot_n(0.0, eta_n_of[k]), on_v_n, clip_tension),
                                elastic, eta_n, half_dt * inv_mass[k], theta), clip_tension))
                        _, at_onset = at_zero_overlap(on_v_n, on_v_t, eta_n_of[k], pair_eta_t, parameters, friction,
                                                      clip_tension)
                        f_t, xi, slides, spring_trial = kernels.onset_tangential_force(
                            spring_trial, vd_t, at_onset, limit, onset_limit, eta_t, kt, half_dt * inv_mass_t[k], theta,
                            slip, half_dt, spring_old)
                    elif resolved:
                        # the own-contact implicit tangential dashpot (forces.evaluate_contacts)
                        v_free = kernels.own_free_slip(vd_t, old_force_t[k], half_dt_over_mass_t)
                        f_t = kernels.own_trial_force(kt, spring_trial, eta_t, v_free, inverse_t)
                        stick_trial = f_t
                        slides = kernels.is_sliding(f_t, limit)
                        if slides:
                            f_t = kernels.coulomb_capped_force(limit, f_t)
                            xi = kernels.own_spring_after_slip(f_t, eta_t, v_free, half_dt_over_mass_t, kt)
                    else:
                        f_t = kernels.trial_force_t(kt, spring_trial, eta_t, vd_t)
                        slides = kernels.is_sliding(f_t, limit)
                        if slides:
                            f_t = kernels.coulomb_capped_force(limit, f_t)
                            xi = kernels.spring_after_slip(f_t, eta_t, vd_t, kt)
                    force_t[c] = f_t
                    spring_t[c] = xi
                    sliding[c] = slides
                    meets = False
                    if resolved and slides and not started and vertex >= 1.0:
                        # a contact that stuck at t_n and slides now met the cone inside the step
                        meets = np.abs(old_force_t[k]) < kernels.coulomb_limit(friction, previous_n)
                    if resolved and (vertex < 1.0 or meets):
                        # the impulse of a step that held the vertex or met the cone: an event row (stored from
                        # the back of the event arrays, in table order when read backwards)
                        previous_t = old_force_t[k]
                        previous_limit = kernels.coulomb_limit(friction, previous_n)
                        slot = _row(last - n_vertex)
                        start_c[slot] = c
                        start_v_n[slot] = v_n
                        start_v_t[slot] = v_t
                        if vertex < 1.0:
                            weight_a, weight_b = kernels.vertex_weights(vertex, previous_t, previous_limit)
                            start_theta[slot] = vertex
                            vertex_delta[slot] = kernels.vertex_correction(weight_a, weight_b, previous_t, f_t)
                        else:
                            cone = kernels.cone_fraction(previous_t, stick_trial, previous_limit, limit)
                            start_theta[slot] = cone
                            vertex_delta[slot] = kernels.cone_correction(cone, previous_t, previous_limit, limit,
                                                                         stick_trial, f_t)
                        n_vertex += 1
                    # the reference's loss = zeros; loss += slip work (a -0.0 becomes +0.0); resolved: += vertex work
                    work = 0.0 + kernels.slip_work(kt, spring_base, xi, spring_trial)
                    if resolved:
                        work = work + vertex_work
                    loss[c] = work
                    spring[k] = xi
                if remember:
                    was_touching[k] = True
                    old_overlap[k] = delta
                    old_force_n[k] = f_n
                    old_force_t[k] = f_t
            if stop == count:
                break
            event_rows, event_real = _grown_events(event_rows, event_real, s, n_vertex)
            start_c = event_rows
            vertex_delta, start_theta, start_v_n, start_v_t, onset_v_n, onset_v_t = _event_views(event_real)
            last = len(start_c) - 1
            first = stop
        return (touching, ci, cj, overlap, normal_x, normal_y, sep_x, sep_y, force_n, force_t, spring_t, sliding,
                loss, image, arm_i, arm_j, s, n_vertex, (out_touching, out_pairs, out_real, out_flags),
                event_rows, event_real)

    @jitable
    def contact_events(n_start, start_c, start_theta, start_v_n, start_v_t, touching, ci, cj, normal_x, normal_y,
                       overlap, force_n, force_t, spring_t, arm_i, arm_j, image, n_end, ended, pair_i, pair_j,
                       position, radius, reach_of, eta_n_of, tangential_damping, spring, old_overlap, old_force_n,
                       old_force_t,
                       velocity, omega, size_x, size_y, periodic_x, periodic_y, offset, jump_rate, parameters,
                       friction, clip_tension, dt, n_vertex, vertex_delta, onset_v_n, onset_v_t):
        r"""The rows of ``refdem.engine.forces.contact_events``: the contacts that started (in table
        order: the rows ``start_c[:n_start]`` of pass 2), then those that ended (candidate rows
        ``ended[:n_end]``, in the order of the pair cache's ``contacts``; their separation
        recomputed with the same minimum image as pass 1, the history and the springs as the
        evaluation found them).

        Returns (index, real): the rows i, j (2, K) and the other columns of ContactEvents
        (12, K) in the order of :data:`_EVENT_COLUMNS` (arm_i, arm_j, v_t unused without
        friction, image without Lees-Edwards; force_t and damping_t 0 without friction).
        """
        rows = n_start + n_vertex + n_end
        last = len(start_c) - 1
        # one block per dtype (rows i, j; 12 real columns): two arrays to return instead of 14
        ev_index = np.empty((2, rows), pair_i.dtype)
        ev_real = np.zeros((12, rows))
        ev_i, ev_j = ev_index[0], ev_index[1]
        ev_n_x, ev_n_y, ev_force_n, ev_force_t = ev_real[0], ev_real[1], ev_real[2], ev_real[3]
        ev_arm_i, ev_arm_j, ev_v_n, ev_v_t = ev_real[4], ev_real[5], ev_real[6], ev_real[7]
        ev_theta, ev_image, ev_damping_n, ev_damping_t = ev_real[8], ev_real[9], ev_real[10], ev_real[11]
        for s in range(n_start):
            c = _row(start_c[s])
            k = _row(touching[c])
            theta = start_theta[s]
            v_n = start_v_n[s]
            v_t = start_v_t[s]
            ev_i[s] = ci[c]
            ev_j[s] = cj[c]
            ev_n_x[s] = normal_x[c]
            ev_n_y[s] = normal_y[c]
            dashpot, dashpot_tangential = at_zero_overlap(onset_v_n[s], onset_v_t[s], eta_n_of[k],
                                                          kernels.tangential_dashpot_constant(eta_n_of[k],
                                                                                              tangential_damping),
                                                          parameters, friction, clip_tension)
            f_n = force_n[c]
            delta = overlap[c]
            ev_force_n[s] = kernels.started_correction(theta, dashpot, f_n)
            ev_damping_n[s] = kernels.started_correction(
                theta, dashpot, kernels.damping_part_n(f_n, elastic_force_n(delta, parameters)))
            ev_v_n[s] = v_n
            ev_theta[s] = theta
            if lees_edwards:
                ev_image[s] = image[c]
            if frictional:
                f_t = force_t[c]
                ev_force_t[s] = kernels.started_correction(theta, dashpot_tangential, f_t)
                ev_damping_t[s] = kernels.started_correction(
                    theta, dashpot_tangential, kernels.damping_part_t(f_t, stiffness_t(delta, parameters), spring_t[c]))
                ev_arm_i[s] = arm_i[c]
                ev_arm_j[s] = arm_j[c]
                ev_v_t[s] = v_t
        for v in range(n_vertex):
            # the contacts whose F_n changed sign inside the step (the back of the event arrays)
            r = n_start + v
            slot = _row(last - v)
            c = _row(start_c[slot])
            ev_i[r] = ci[c]
            ev_j[r] = cj[c]
            ev_n_x[r] = normal_x[c]
            ev_n_y[r] = normal_y[c]
            ev_force_t[r] = vertex_delta[slot]
            ev_damping_t[r] = vertex_delta[slot]
            ev_arm_i[r] = arm_i[c]
            ev_arm_j[r] = arm_j[c]
            ev_v_n[r] = start_v_n[slot]
            ev_v_t[r] = start_v_t[slot]
            ev_theta[r] = start_theta[slot]
            if lees_edwards:
                ev_image[r] = image[c]
        for e in range(n_end):
            r = n_start + n_vertex + e
            k = _row(ended[e])
            p_row = pair_i[k]
            q_row = pair_j[k]
            ev_i[r] = p_row
            ev_j[r] = q_row
            d_x, d_y, image_y = _separation(position, _row(p_row), _row(q_row), size_x, size_y, periodic_x,
                                            periodic_y, lees_edwards, offset)
            p = _row(p_row)
            q = _row(q_row)
            reach = reach_of[k]
            pair_eta_t = kernels.tangential_dashpot_constant(eta_n_of[k], tangential_damping)
            distance = np.sqrt(kernels.squared_length(d_x, d_y))
            overlap_now, n_x, n_y = kernels.contact_geometry(d_x, d_y, distance, reach)
            ev_n_x[r] = n_x
            ev_n_y[r] = n_y
            # lever arms at the (negative) overlap now: a_i + a_j = r
            a_i, a_j = _lever_arms(radius, p, q, overlap_now, frictional)
            if frictional:
                ev_arm_i[r] = a_i
                ev_arm_j[r] = a_j
            if lees_edwards:
                ev_image[r] = image_y
            _, _, v_n, v_t = _relative_velocities(velocity, omega, p, q, n_x, n_y, a_i, a_j, frictional, lees_edwards,
                                                  image_y, jump_rate)
            if frictional:
                ev_v_t[r] = v_t
            ev_v_n[r] = v_n
            before = old_overlap[k]
            theta = kernels.event_fraction(before, distance - reach)
            ev_theta[r] = theta
            dashpot, dashpot_tangential = at_zero_overlap(v_n, v_t, eta_n_of[k], pair_eta_t, parameters, friction,
                                                          clip_tension)
            previous_n = old_force_n[k]
            ev_force_n[r] = kernels.ended_correction(theta, dashpot, previous_n)
            ev_damping_n[r] = kernels.ended_correction(
                theta, dashpot, kernels.damping_part_n(previous_n, elastic_force_n(before, parameters)))
            if frictional:
                # the spring at the end (through the cone's vertex if F_n changed sign) and the
                # capped spring + dashpot force there, as forces.contact_events
                kt = stiffness_t(before, parameters)
                kt_end = stiffness_t(0.0, parameters)
                eta_t_end = dashpot_t(0.0, pair_eta_t)
                spring_old = spring[k]
                increment = kernels.before_end(kernels.spring_increment(v_t, dt), theta)
                vertex = kernels.vertex_fraction(previous_n, dashpot)
                _, spring_end, _ = kernels.spring_through_vertex(
                    vertex, spring_old, increment, kernels.after_onset(increment, vertex),
                    dashpot_t(before, pair_eta_t), v_t, kt)
                at_end = kernels.capped_dashpot(kernels.trial_force_t(kt_end, spring_end, eta_t_end, v_t),
                                                kernels.coulomb_limit(friction, dashpot))
                previous_t = old_force_t[k]
                weight_a, weight_b = kernels.vertex_weights(vertex, previous_t,
                                                            kernels.coulomb_limit(friction, previous_n))
                ev_force_t[r] = kernels.ended_vertex_correction(theta, weight_a, weight_b, previous_t, at_end)
                ev_damping_t[r] = kernels.ended_vertex_correction(
                    theta, weight_a, weight_b, kernels.damping_part_t(previous_t, kt, spring_old),
                    kernels.damping_part_t(at_end, kt_end, spring_end))
        return ev_index, ev_real

    def evaluate(pair_i, pair_j, position, reach, eta_n_of, tangential_damping, spring, radius, velocity, omega,
                 dashpot_velocity, dashpot_omega, size_x, size_y, periodic_x, periodic_y, offset, jump_rate,
                 parameters, friction, clip_tension, dt, resolved, remember, inv_mass, was_touching, old_overlap,
                 old_force_n, old_force_t, contacts, has_contacts, work_rows, event_rows, event_real, now, inv_mass_t,
                 out_touching,
                 out_pairs, out_real, out_flags):
        """One force evaluation in one call (one dispatch from Python): pass 1 (candidates), pass 2
        (touching pairs), the contact history (``PairCache.remember``: ``was_touching`` set
        False at the old ``contacts`` that no longer touch, True at the new ones), the events of
        the resolved scheme, and the springs of the contacts that ended: their energy at the
        last overlap of the history taken, then set to 0.

        ``work_rows`` (2, L) (touching rows and ended springs, one entry per contact), the event
        arrays ``event_rows`` (E,) and ``event_real`` (:data:`WORK_REAL_ROWS`, E) (one entry per
        event row, any E >= 1: they grow when a step has more) and ``now`` (>= M,) bool are work
        arrays (their content does not matter); ``out_touching``, ``out_pairs``, ``out_real``,
        ``out_flags`` the buffers of the contact table's columns (:func:`table_buffers`, the
        same length L). When the contacts, the ended springs or the old contacts are more than
        the shortest of them holds, the evaluation continues in new ones, a few percent longer.

        Returns the columns of the contact table, the (rows i, rows j, energy) of the released
        springs, the event blocks of ``contact_events`` (empty unless ``resolved``), and the
        buffers and work arrays it used (those given, or the new ones), for the next evaluation."""
        # the table's buffers and the work arrays: every count of the evaluation (touching pairs,
        # ended springs, the old contacts, events) is at most their capacity, else longer ones
        capacity = min(out_touching.shape[0], out_pairs.shape[1], out_real.shape[1], out_flags.shape[0],
                       work_rows.shape[1])
        needed = len(contacts) if has_contacts else 0  # first: the ended rows of the old contacts
        while True:
            if needed > capacity:  # more than the buffers hold: longer ones (and pass 1 in them)
                capacity = needed + needed // 20 + 64
                out_touching, out_pairs, out_real, out_flags, work_rows = _buffers(
                    capacity, pair_i, output_rows(lees_edwards), work_rows.dtype)
            count, n_gone = _touching_pairs(pair_i, pair_j, position, reach, spring, frictional, size_x, size_y,
                                            periodic_x, periodic_y, lees_edwards, offset, work_rows[0], out_real[0],
                                            out_real[1], out_real[OUTPUT_ROW_IMAGE if lees_edwards else 0],
                                            capacity, work_rows[1], now)
            needed = max(count, n_gone)
            if needed <= capacity:
                break
        rows, gone = work_rows[0], work_rows[1]
        (touching, ci, cj, overlap, normal_x, normal_y, sep_x, sep_y, force_n, force_t, spring_t, sliding, loss, image,
         arm_i, arm_j, n_start, n_vertex, _, event_rows, event_real) = contact_law(
            count, rows, pair_i, pair_j, radius, reach, eta_n_of, tangential_damping, spring,
            velocity, omega, dashpot_velocity, dashpot_omega, jump_rate, parameters, friction, clip_tension, dt,
            resolved, remember, inv_mass, was_touching, old_overlap, old_force_n, old_force_t, event_rows,
            event_real, inv_mass_t, out_touching, out_pairs, out_real, out_flags)
        # the old contacts that are not touching now: ended (resolved: an event); PairCache.remember
        # sets touching[old] = False, then touching[new] = True (pass 2 did the second part already)
        ended = rows  # pass 1's rows are not needed any more
        n_end = 0
        if has_contacts:
            m = len(pair_i)
            for a in range(len(contacts)):
                if contacts[a] < 0 or contacts[a] >= m:
                    raise ValueError("the pair cache's contacts name a row outside its candidate pairs")
                k = _row(contacts[a])
                inside = now[k]
                if remember:
                    was_touching[k] = inside
                if resolved and not inside:
                    ended[_row(n_end)] = k
                    n_end += 1
        if not resolved:
            n_start = 0
            n_vertex = 0
            n_end = 0
        vertex_delta, start_theta, start_v_n, start_v_t, onset_v_n, onset_v_t = _event_views(event_real)
        events = contact_events(
            n_start, event_rows, start_theta, start_v_n, start_v_t, touching, ci, cj, normal_x, normal_y, overlap,
            force_n, force_t, spring_t, arm_i, arm_j, image, n_end, ended, pair_i, pair_j, position, radius,
            reach, eta_n_of, tangential_damping, spring, old_overlap, old_force_n, old_force_t, velocity, omega, size_x,
            size_y,
            periodic_x, periodic_y, offset, jump_rate, parameters, friction, clip_tension, dt, n_vertex, vertex_delta,
            onset_v_n, onset_v_t)
        # a contact that ended takes its spring energy with it (zeroed only now: the events read it)
        released_i = np.empty(n_gone, pair_i.dtype)
        released_j = np.empty(n_gone, pair_j.dtype)
        released_energy = np.empty(n_gone)
        for g in range(n_gone):
            k = _row(gone[g])
            released_i[g] = pair_i[k]
            released_j[g] = pair_j[k]
            released_energy[g] = kernels.spring_energy(stiffness_t(old_overlap[k], parameters), spring[k])
            spring[k] = 0.0
        return (touching, ci, cj, overlap, normal_x, normal_y, sep_x, sep_y, force_n, force_t, spring_t, sliding, loss,
                image, arm_i, arm_j, released_i, released_j, released_energy, events,
                (out_touching, out_pairs, out_real, out_flags, work_rows, event_rows, event_real))

    # a name of its own per variant: numba names a compiled function (and its environment of
    # constants) and its cache file by the qualified name, and two variants under one name
    # loaded from the cache would share one environment
    evaluate.__name__ = evaluate.__qualname__ = "_".join((
        "_evaluate", "frictional" if frictional else "frictionless", "lees_edwards" if lees_edwards else "box",
        law_name))
    return _variant_kernel(evaluate)


class _Variants:
    """The kernels of a factory, one per combination of flags (made on first use)."""

    def __init__(self, make):
        self.make = make
        self.kernels = {}

    def __call__(self, *flags):
        kernel = self.kernels.get(flags)
        if kernel is None:
            kernel = self.kernels[flags] = self.make(*flags)
        return kernel


#: the force evaluation of a variant: ``_evaluator(frictional, lees_edwards, law_name)``
_evaluator = _Variants(_make_evaluator)


@_kernel
def _particle_sums(i, j, force_n, force_t, normal_x, normal_y, arm_i, arm_j, n, frictional, work):
    """Per-particle force (n, 2) and torque (n,) (or (0,) without friction) in new arrays
    (:func:`_particle_sums_into`)."""
    force = np.empty((n, 2))
    torque = np.empty(n if frictional else 0)
    _particle_sums_into(force, torque, i, j, force_n, force_t, normal_x, normal_y, arm_i, arm_j, frictional, work)
    return force, torque


@_kernel
def _particle_sums_into(force, torque, i, j, force_n, force_t, normal_x, normal_y, arm_i, arm_j, frictional, work):
    r"""Per-particle force and torque into ``force`` (n, 2) and ``torque`` (n,), one accumulator per
    ``np.bincount`` of the reference.

    :func:`refdem.engine.kernels.contact_force` per contact; the force on a particle is (sum over
    the contacts where it is j) - (sum where it is i), each sum in table order from 0.0; the
    torque :math:`-(\sum_i F_t a_i + \sum_j F_t a_j)`. The sums over j (and the torque sum
    over i) are kept in ``force`` and ``torque``, the others in the rows of the work array
    ``work`` (3, >= n); all are zeroed here.
    """
    n = force.shape[0]
    sum_i_x, sum_i_y, torque_j = work[0], work[1], work[2]
    for p in range(n):
        force[p, 0] = 0.0
        force[p, 1] = 0.0
        sum_i_x[p] = 0.0
        sum_i_y[p] = 0.0
        torque_j[p] = 0.0
        if frictional:
            torque[p] = 0.0
    for c in range(len(i)):
        p_row = i[c]
        q_row = j[c]
        if p_row < 0 or q_row < 0 or p_row >= n or q_row >= n:
            raise ValueError("a contact names a particle outside 0 .. n-1")
        p = _row(p_row)
        q = _row(q_row)
        f_x, f_y = kernels.contact_force(force_n[c], force_t[c], normal_x[c], normal_y[c])
        force[q, 0] += f_x
        sum_i_x[p] += f_x
        force[q, 1] += f_y
        sum_i_y[p] += f_y
        if frictional:
            torque[p] += kernels.moment(force_t[c], arm_i[c])
            torque_j[q] += kernels.moment(force_t[c], arm_j[c])
    for p in range(n):
        force[p, 0] = force[p, 0] - sum_i_x[p]
        force[p, 1] = force[p, 1] - sum_i_y[p]
    if frictional:
        for p in range(n):
            torque[p] = -(torque[p] + torque_j[p])


def _make_dashpot_work(law_name):
    """The dashpot work kernel of one law (``forces.dashpot_work``, full-step velocities)."""
    law = law_class(law_name).kernels
    elastic_force_n, stiffness_t = law.elastic_force_n, law.stiffness_t

    def dashpot_work_loop(i, j, normal_x, normal_y, overlap, force_n, force_t, spring_t, arm_i, arm_j, image,
                          velocity, omega, frictional, lees_edwards, jump_rate, parameters, dt, out, add):
        """The loss of each contact, written to ``out[:M]`` (new if ``out`` is shorter) and returned; with
        ``add``, added to what ``out`` holds (``out[c] + loss``: a whole step adds it to the table's loss
        in place, the bits of ``table.loss += dashpot_work(...)``)."""
        count = len(i)
        if out.shape[0] < count:
            out = np.empty(count)
        work = out[:count]
        for c in range(count):
            p = _row(i[c])
            q = _row(j[c])
            # the velocity differences written out here: through the helpers of pass 2 (with the
            # run-time flags of this kernel) the loop measured 3 times slower
            dv_x = velocity[q, 0] - velocity[p, 0]
            if lees_edwards:
                dv_x = sheared_velocity_x(dv_x, image[c], jump_rate)
            dv_y = velocity[q, 1] - velocity[p, 1]
            v_n = kernels.normal_velocity(normal_x[c], normal_y[c], dv_x, dv_y)
            damping_n = kernels.damping_part_n(force_n[c], elastic_force_n(overlap[c], parameters))
            if frictional:
                v_t = kernels.slip_velocity(normal_x[c], normal_y[c], dv_x, dv_y, omega[p], omega[q], arm_i[c],
                                            arm_j[c])
                damping_t = kernels.damping_part_t(force_t[c], stiffness_t(overlap[c], parameters), spring_t[c])
                loss = kernels.dashpot_loss(damping_n, v_n, damping_t, v_t, dt)
            else:
                loss = kernels.dashpot_loss_n(damping_n, v_n, dt)
            work[c] = work[c] + loss if add else loss
        return work

    dashpot_work_loop.__name__ = dashpot_work_loop.__qualname__ = f"_dashpot_work_{law_name}"
    return _variant_kernel(dashpot_work_loop)


#: the dashpot work of a law: ``_dashpot_work(law_name)``
_dashpot_work = _Variants(_make_dashpot_work)


@_kernel
def _particle_dissipation(i, loss, end_i, energy, n, with_released, work, out):
    """Losses booked on particle i (``sum_by(i, loss)``), plus, as a separate sum added
    afterwards, the released spring energies (``sum_by(end_i, energy)``, in the work array
    ``work`` (>= n,), zeroed here); written to ``out[:n]`` (new if ``out`` is shorter), zeroed
    first, and returned."""
    if out.shape[0] < n:
        out = np.empty(n)
    dissipated = out[:n]
    for p in range(n):
        dissipated[p] = 0.0
    for c in range(len(i)):
        p = i[c]
        if p < 0 or p >= n:
            raise ValueError("a contact names a particle outside 0 .. n-1")
        dissipated[_row(p)] += loss[c]
    if with_released:
        for p in range(n):
            work[p] = 0.0
        for g in range(len(end_i)):
            p = end_i[g]
            if p < 0 or p >= n:
                raise ValueError("a contact names a particle outside 0 .. n-1")
            work[_row(p)] += energy[g]
        for p in range(n):
            dissipated[p] = dissipated[p] + work[p]
    return dissipated


@_kernel
def _event_work(i, j, normal_x, normal_y, image, arm_i, arm_j, damping_n, damping_t, v_n, v_t, velocity, omega,
                frictional, lees_edwards, jump_rate, dt):
    """The loss of each sub-step correction in the closing half kick (``forces.event_work``)."""
    count = len(i)
    loss = np.empty(count)
    for c in range(count):
        p = _row(i[c])
        q = _row(j[c])
        dv_x, dv_y = _velocity_difference(velocity, p, q, lees_edwards, image[c] if lees_edwards else 0.0, jump_rate)
        work = kernels.correction_work(damping_n[c], v_n[c], kernels.normal_velocity(normal_x[c], normal_y[c], dv_x,
                                                                                     dv_y))
        if frictional:
            slip = kernels.slip_velocity(normal_x[c], normal_y[c], dv_x, dv_y, omega[p], omega[q], arm_i[c], arm_j[c])
            work = work + kernels.correction_work(damping_t[c], v_t[c], slip)
        loss[c] = kernels.correction_loss(work, dt)
    return loss


# =============================================================================== drop-in functions
_EMPTY = np.zeros(0)
_EMPTY_ROWS = np.zeros(0, np.int64)
_EMPTY_FLAGS = np.zeros(0, np.bool_)
#: the contact-table buffers of an evaluation hold this many times the contacts of the evaluation
#: before (and :data:`TABLE_SLACK` more), at most one per candidate pair
TABLE_MARGIN = 1.05
TABLE_SLACK = 64


def table_buffers(pair_i, contacts, lees_edwards):
    """New buffers for the contact table of an evaluation (``out_touching``, ``out_pairs``,
    ``out_real``, ``out_flags`` of the evaluation kernel), for a few more than ``contacts``
    contacts (the contacts before; at most one per candidate pair); ``out_real`` has the image
    row only under Lees-Edwards."""
    size = min(len(pair_i), int(TABLE_MARGIN * contacts) + TABLE_SLACK) + 1
    return (np.empty(size, np.int64), np.empty((2, size), pair_i.dtype),
            np.empty((output_rows(bool(lees_edwards)), size)), np.empty(size, np.bool_))


def _box_arguments(box, time):
    """(size_x, size_y, periodic_x, periodic_y, lees_edwards, offset, jump_rate) of a Box, as
    ``Box.minimum_image`` and the relative velocities use them."""
    size_x, size_y = (float(v) for v in box.size)
    lees_edwards = bool(box.lees_edwards)
    offset = float(box.image_offset(time)) if lees_edwards else 0.0
    jump_rate = float(box.shear_rate * box.size[1])
    return size_x, size_y, bool(box.periodic[0]), bool(box.periodic[1]), lees_edwards, offset, jump_rate


class _Workspace:
    """Work arrays of the kernels, kept between calls (60 bytes per entry of the contact table's
    buffers, 1 per candidate pair and 32 per particle), grown by a sixteenth when a call needs more
    and given back when it needs far less (their content never matters: the kernels write before
    they read). Not results: every array a function returns is new. One per process; the kernels
    hold the GIL (no nogil), so two calls never use it at the same time."""

    def __init__(self):
        self.arrays = {}

    def get(self, name, rows, length, dtype):
        """A (rows, >= length) array of ``dtype`` (rows 0: a (>= length,) array)."""
        array = self.arrays.get(name)
        if (array is None or array.shape[-1] < length or array.shape[-1] > 4 * length + 4096
                or array.dtype != dtype):
            grown = length + length // 16 + 16
            array = self.arrays[name] = np.empty((rows, grown) if rows else grown, dtype)
        return array


_WORK = _Workspace()


def work_arrays(pair_i, size):
    """The work arrays of an evaluation kernel over the candidate pairs ``pair_i`` whose table
    buffers are ``size`` long, from the process's workspace: ``work_rows`` (``size`` entries), the
    event arrays ``event_rows`` and ``event_real`` (those the last call returned, at most
    :data:`EVENT_ROWS_KEPT` long) and ``now`` (one per candidate pair)."""
    dtype = work_row_dtype(len(pair_i))
    events = _WORK.arrays.get("events")
    if events is None or events[0].dtype != dtype:
        events = (np.empty(EVENT_ROWS_START, dtype), np.empty((WORK_REAL_ROWS, EVENT_ROWS_START)))
    return (_WORK.get("rows", 2, size, dtype), *events, _WORK.get("now", 0, len(pair_i) + 1, np.bool_))


def keep_event_arrays(blocks):
    """Keep the event arrays of an evaluation's returned ``blocks`` for the next call (unless longer
    than :data:`EVENT_ROWS_KEPT`: a burst of events does not hold its memory)."""
    event_rows, event_real = blocks[-2], blocks[-1]
    if len(event_rows) <= EVENT_ROWS_KEPT:
        _WORK.arrays["events"] = (event_rows, event_real)


def evaluate_contacts(box, position, velocity, omega, radius, cache, law, dt, time, dashpot_velocity=None,
                      dashpot_omega=None, resolved=False):
    """Compiled :func:`refdem.engine.forces.evaluate_contacts`, both schemes: the same ContactTable
    (with ``resolved``: the same ``events``), byte for byte, and the same in-place update of
    ``cache`` (springs, and the contact history of ``PairCache.remember``, written by the
    kernel; ``cache.contacts`` is set to the touching rows as ``remember`` does)."""
    _require()
    frictional = omega is not None
    has_dashpot = dashpot_velocity is not None
    if frictional and has_dashpot and dashpot_omega is None:
        raise TypeError("dashpot_omega is needed with dashpot_velocity in a frictional evaluation")
    history = getattr(cache, "touching", None) is not None
    if resolved and not (history and cache.inv_mass is not None):
        raise ValueError("the resolved scheme needs the contact history of the pair cache "
                         "(touching, overlap, force_n, force_t, inv_mass: refdem.engine.forces.pair_cache)")
    size_x, size_y, periodic_x, periodic_y, lees_edwards, offset, jump_rate = _box_arguments(box, time)
    contacts = cache.contacts if history else None
    pair_i = cache.pair_i
    buffers = table_buffers(pair_i, 0 if contacts is None else len(contacts), lees_edwards)  # a block of its own
    size = len(buffers[0])
    if not has_dashpot:  # the dashpots see the half-step velocities: the same bits as the reference's v_n, v_t
        dashpot_velocity, dashpot_omega = velocity, omega
    out = _evaluator(frictional, lees_edwards, law.name)(
        pair_i, cache.pair_j, position, cache.reach, cache.eta_n, cache.tangential_damping, cache.spring,
        radius, velocity, omega if frictional else _EMPTY, dashpot_velocity, dashpot_omega if frictional else _EMPTY,
        size_x, size_y, periodic_x, periodic_y, offset, jump_rate, law.parameters, float(law.friction),
        bool(law.clip_tension), float(dt), bool(resolved), history, cache.inv_mass if resolved else _EMPTY,
        cache.touching if history else _EMPTY_FLAGS, cache.overlap if history else np.zeros(len(pair_i)),
        cache.force_n if history else _EMPTY, cache.force_t if history else _EMPTY,
        _EMPTY_ROWS if contacts is None else contacts, contacts is not None,
        *work_arrays(pair_i, size),
        cache.inv_mass_t if (resolved and frictional and cache.inv_mass_t is not None) else _EMPTY, *buffers)
    keep_event_arrays(out[-1])
    table = contact_table_of(out, frictional, lees_edwards, resolved)
    touching = out[0]
    if history:
        cache.contacts = touching  # the rest of PairCache.remember was done by the kernel
    else:
        remember = getattr(cache, "remember", None)
        if remember is not None:
            remember(touching, table.overlap, table.force_n, table.force_t)
    return table


def contact_table_of(out, frictional, lees_edwards, resolved):
    """The ContactTable (with ``resolved``: its events) of what an evaluation kernel returned,
    with the reference's fields: without friction one array of zeros for ``force_t`` and ``spring_t``
    and None for the lever arms and the released springs; without Lees-Edwards no images."""
    (touching, ci, cj, overlap, normal_x, normal_y, sep_x, sep_y, force_n, force_t, spring_t, sliding, loss, image,
     arm_i, arm_j, released_i, released_j, energy, events, _) = out
    if frictional:
        released = (released_i, released_j, energy)
    else:
        arm_i = arm_j = released = None
        force_t = spring_t = np.zeros(len(touching))
        sliding = np.zeros(len(touching), dtype=bool)
    table = ContactTable(ci, cj, overlap, normal_x, normal_y, sep_x, sep_y, force_n, force_t, spring_t, sliding, loss,
                         released, image if lees_edwards else None, arm_i, arm_j)
    if resolved:
        table.events = _event_table(events, frictional, lees_edwards)
    return table


#: the real columns of ContactEvents in the rows of the block :func:`_contact_events` returns
_EVENT_COLUMNS = ("normal_x", "normal_y", "force_n", "force_t", "arm_i", "arm_j", "v_n", "v_t", "theta", "image",
                  "damping_n", "damping_t")
#: columns that are None without friction / without Lees-Edwards
_EVENT_FRICTION = ("arm_i", "arm_j", "v_t")


def _event_table(events, frictional, lees_edwards):
    """The ContactEvents of the kernel's blocks (each column a row of a block: contiguous,
    the reference's dtype and bytes), with the reference's None fields and, when there are
    no events, its empty table (int64 rows, one shared empty array)."""
    index, real = events
    if index.shape[1] == 0:
        empty, maybe = np.zeros(0), (np.zeros(0) if frictional else None)
        return ContactEvents(np.zeros(0, np.int64), np.zeros(0, np.int64), empty, empty, empty, empty, maybe, maybe,
                             empty, maybe, empty, np.zeros(0) if lees_edwards else None, empty, empty)
    columns = dict(zip(_EVENT_COLUMNS, real))
    if not frictional:
        for name in _EVENT_FRICTION:
            columns[name] = None
    if not lees_edwards:
        columns["image"] = None
    return ContactEvents(index[0], index[1], **columns)


def particle_sums(table, radius, n, frictional=True):
    """Compiled :func:`refdem.engine.forces.particle_sums`: force (n, 2) and torque (n,) or None, byte for byte."""
    _require()
    n = int(n)
    force, torque = _particle_sums(table.i, table.j, table.force_n, table.force_t, table.normal_x, table.normal_y,
                                   table.arm_i if frictional else _EMPTY, table.arm_j if frictional else _EMPTY,
                                   n, bool(frictional), _WORK.get("sums", 3, n, np.float64))
    return force, (torque if frictional else None)


def dashpot_work(table, box, velocity, omega, law, dt):
    """Compiled :func:`refdem.engine.forces.dashpot_work`: the dashpot loss per contact (M,), byte for byte."""
    _require()
    frictional = omega is not None
    lees_edwards = table.image is not None
    return _dashpot_work(law.name)(table.i, table.j, table.normal_x, table.normal_y, table.overlap, table.force_n,
                                   table.force_t, table.spring_t, table.arm_i if frictional else _EMPTY,
                                   table.arm_j if frictional else _EMPTY, table.image if lees_edwards else _EMPTY,
                                   velocity, omega if frictional else _EMPTY, frictional, lees_edwards,
                                   float(box.shear_rate * box.size[1]), law.parameters, float(dt), _EMPTY, False)


def particle_dissipation(table, n):
    """Compiled :func:`refdem.engine.forces.particle_dissipation`: energy dissipated per particle (n,), byte for byte."""
    _require()
    released = table.released
    with_released = released is not None and len(released[0]) > 0
    end_i, energy = (released[0], released[2]) if with_released else (table.i[:0], _EMPTY)
    n = int(n)
    return _particle_dissipation(table.i, table.loss, end_i, energy, n, with_released,
                                 _WORK.get("dissipation", 0, n, np.float64), _EMPTY)


def event_work(events, box, velocity, omega, dt):
    """Compiled :func:`refdem.engine.forces.event_work`: the loss of each sub-step correction (an
    ``EventLoss``), byte for byte."""
    _require()
    frictional = omega is not None
    lees_edwards = events.image is not None
    loss = _event_work(events.i, events.j, events.normal_x, events.normal_y,
                       events.image if lees_edwards else _EMPTY, events.arm_i if frictional else _EMPTY,
                       events.arm_j if frictional else _EMPTY, events.damping_n,
                       events.damping_t if frictional else _EMPTY, events.v_n, events.v_t if frictional else _EMPTY,
                       velocity, omega if frictional else _EMPTY, frictional, lees_edwards,
                       float(box.shear_rate * box.size[1]), float(dt))
    return EventLoss(events.i, loss)


# =============================================================================== exact sums
#: unit roundoff of float64, :math:`u = 2^{-53}`
_UNIT_ROUNDOFF = 2.0**-53
#: :math:`\sum|x|` below which no partial sum of ``math.fsum`` overflows (its partials and their
#: sums are bounded by it); above it fsum's own steps decide (it raises on an intermediate overflow)
_NO_OVERFLOW = 2.0**1020
#: the part of half a gap between neighbouring floats that :func:`_certified_sum` may use (the rest
#: covers the rounding of its own test)
_HALF_GAP_USED = 0.5 * (1.0 - 2.0**-40)


@_inline
def _two_sum(a, b):
    r"""Knuth's error-free sum: :math:`s = \mathrm{fl}(a + b)` and :math:`e` with :math:`s + e = a + b`
    exactly (finite a, b, no overflow)."""
    s = a + b
    b_virtual = s - a
    return s, (a - (s - b_virtual)) + (b - b_virtual)


@_inline
def _certified_sum(values):
    r"""``math.fsum``'s float of ``values`` (the exact sum rounded to nearest) where a cheap bound
    proves it, else NaN.

    Four running sums :math:`h` (four lanes: k mod 4) with :func:`_two_sum`, so that
    :math:`\sum x = h + \sum e` exactly; the lanes' :math:`h` joined by :func:`_two_sum` too. The errors
    :math:`e` are summed in floating point, :math:`l \approx \sum e`, with
    :math:`|\sum e - l| \le B = 1.1\,(n + 8)\,u \sum|e|` (:math:`u = 2^{-53}`; the bound of any
    summation order of :math:`n + 3` terms, with a margin for the rounding of :math:`\sum|e|` and of
    B). Then :math:`r = \mathrm{fl}(h + l)` with its exact error :math:`\rho`: the exact sum is
    :math:`r + \rho + \epsilon`, :math:`|\epsilon| \le B`. If that interval lies strictly inside the
    half gaps to r's neighbours (less a margin of :math:`2^{-40}` for the test's own roundings), r is
    the exact sum rounded to nearest, ties included (a tie sits on a half gap). NaN where the test
    fails (an exact sum within B of a half-way point, a cancellation to far below the terms, terms
    far below the normal range, a non-finite term, or :math:`\sum|x| \ge 2^{1020}`, where fsum's
    order of additions decides whether it overflows on the way):
    :func:`_exact_sum` then runs Shewchuk's algorithm (:func:`_fsum_steps`). About 1 ns a term,
    8 to 20 times less than :func:`_fsum_steps` (``python bench/bench_core.py micro``)."""
    n = values.shape[0]
    h0 = h1 = h2 = h3 = 0.0
    l0 = l1 = l2 = l3 = 0.0
    a0 = a1 = a2 = a3 = 0.0
    size = 0.0
    k = 0
    while k + 4 <= n:
        h0, e0 = _two_sum(h0, values[k])
        h1, e1 = _two_sum(h1, values[k + 1])
        h2, e2 = _two_sum(h2, values[k + 2])
        h3, e3 = _two_sum(h3, values[k + 3])
        l0 += e0
        l1 += e1
        l2 += e2
        l3 += e3
        a0 += abs(e0)
        a1 += abs(e1)
        a2 += abs(e2)
        a3 += abs(e3)
        size += (abs(values[k]) + abs(values[k + 1])) + (abs(values[k + 2]) + abs(values[k + 3]))
        k += 4
    while k < n:
        h0, e0 = _two_sum(h0, values[k])
        l0 += e0
        a0 += abs(e0)
        size += abs(values[k])
        k += 1
    h01, e01 = _two_sum(h0, h1)
    h23, e23 = _two_sum(h2, h3)
    high, e_high = _two_sum(h01, h23)
    low = ((l0 + l1) + (l2 + l3)) + ((e01 + e23) + e_high)
    absolute = ((a0 + a1) + (a2 + a3)) + ((abs(e01) + abs(e23)) + abs(e_high))
    bound = 1.1 * (n + 8.0) * _UNIT_ROUNDOFF * absolute
    if not size < _NO_OVERFLOW or 0.0 < absolute < 1e-290:
        return np.nan  # (fsum might overflow on the way; tiny errors: B could underflow)
    total, error = _two_sum(high, low)
    gap_up = np.nextafter(total, np.inf) - total
    gap_down = total - np.nextafter(total, -np.inf)
    if not (np.isfinite(gap_up) and np.isfinite(gap_down)):
        return np.nan
    if error + bound < _HALF_GAP_USED * gap_up and error - bound > -_HALF_GAP_USED * gap_down:
        return total
    return np.nan


@_inline
def _fsum_steps(values, partials):
    """The exactly rounded sum of ``values`` by Shewchuk's algorithm, in the steps of CPython's
    ``math.fsum``: each term is added exactly into non-overlapping partials (a zero is not kept);
    then the partials are summed from the largest until the sum becomes inexact, with fsum's
    correction of a last rounding that falls half-way. So the same float as ``math.fsum``.
    NaN where it does not conclude: a non-finite term or partial, or more partials than
    ``partials`` holds (finite doubles need at most about 40)."""
    count = 0
    for k in range(values.shape[0]):
        x = values[k]
        if not np.isfinite(x):
            return np.nan
        i = 0
        for j in range(count):
            y = partials[j]
            if abs(x) < abs(y):
                x, y = y, x
            hi = x + y
            lo = y - (hi - x)
            if lo != 0.0:
                partials[i] = lo
                i += 1
            x = hi
        count = i
        if x != 0.0:
            if not np.isfinite(x) or i >= partials.shape[0]:
                return np.nan
            partials[i] = x
            count = i + 1
    hi = 0.0
    n = count
    if n > 0:
        n -= 1
        hi = partials[n]
        lo = 0.0
        while n > 0:
            x = hi
            n -= 1
            y = partials[n]
            hi = x + y
            lo = y - (hi - x)
            if lo != 0.0:
                break
        if n > 0 and ((lo < 0.0 and partials[n - 1] < 0.0) or (lo > 0.0 and partials[n - 1] > 0.0)):
            y = lo * 2.0
            x = hi + y
            if y == x - hi:
                hi = x
    return hi


@_kernel
def _exact_sum(values, partials):
    """``math.fsum``'s float of ``values``: :func:`_certified_sum` where its bound proves it (the sums
    of a run's observables, nearly always), else :func:`_fsum_steps`; NaN where neither concludes."""
    certain = _certified_sum(values)
    if certain == certain:
        return certain
    return _fsum_steps(values, partials)


_PARTIALS = np.empty(256)


def exact_sum(values) -> float:
    """``math.fsum`` of an array, compiled (the same float; about 1 ns a term where the certified
    path decides, 8-20 ns where Shewchuk's algorithm runs, against about 60 for ``math.fsum`` with the
    list it needs). Non-finite terms, an intermediate overflow and a zero sum (the sign of a zero) are
    left to ``math.fsum`` itself, so its exceptions and signed zeros are kept too."""
    values = np.ascontiguousarray(values, dtype=np.float64).ravel()
    if numba is None:
        return math.fsum(values.tolist())
    total = float(_exact_sum(values, _PARTIALS))
    if total != total or total == 0.0:
        return math.fsum(values.tolist())
    return total


observe.use_exact_sum(exact_sum)


#: the compiled functions by the names refdem.engine.simulate imports them under
FUNCTIONS = {"evaluate_contacts": evaluate_contacts, "particle_sums": particle_sums, "dashpot_work": dashpot_work,
             "particle_dissipation": particle_dissipation, "event_work": event_work}
