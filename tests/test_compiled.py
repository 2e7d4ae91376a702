"""The compiled (numba) force path against the numpy reference, byte for byte.

Every array the compiled functions return (and every array of the pair cache they update
in place: springs and contact history) must have the same dtype, shape and bytes as the
reference's, in both integration schemes (``resolved``: also the sub-step events, every
field): random small systems evaluated several times in a row (hypothesis), rounding ties
of the minimum image, Lees-Edwards, a rough-wall shear cell, whole trajectories of
``Simulation(scene, engine="compiled")`` (one with a restart), and (``-m mpi``) a parallel run
from a compiled Simulation.

    python -m pytest tests/test_compiled.py
    mpirun -n 2 python -m pytest --with-mpi -m mpi tests/test_compiled.py
"""

import copy
import dataclasses
import inspect
import os
import re
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

numba = pytest.importorskip("numba")

from hypothesis import HealthCheck, given, settings, strategies as st  # noqa: E402

import refdem  # noqa: E402
import refdem.engine.boundary  # noqa: E402
import refdem.engine.kernels  # noqa: E402
from refdem.engine import compiled, forces  # noqa: E402
from refdem.engine.laws import LAWS  # noqa: E402
from refdem.engine.boundary import Box, LeesEdwardsBox  # noqa: E402
from refdem.engine.contact import ContactLaw  # noqa: E402

from conftest import packing_scene, pair_scene  # noqa: E402

FUNCTIONS = ("evaluate_contacts", "particle_sums", "dashpot_work", "particle_dissipation", "event_work")
SCHEMES = ("resolved", "plain")


# ---------------------------------------------------------------- comparison helpers
def assert_same(reference, candidate, what):
    """Same type; arrays: same dtype, shape and bytes; tuples element by element; dataclasses
    (the sub-step events) field by field."""
    if reference is None or candidate is None:
        assert reference is None and candidate is None, what
    elif isinstance(reference, np.ndarray):
        assert isinstance(candidate, np.ndarray), what
        assert reference.dtype == candidate.dtype, f"{what}: dtype {reference.dtype} != {candidate.dtype}"
        assert reference.shape == candidate.shape, f"{what}: shape {reference.shape} != {candidate.shape}"
        assert reference.tobytes() == candidate.tobytes(), f"{what}: bytes differ"
    elif isinstance(reference, (tuple, list)):
        assert len(reference) == len(candidate), what
        for k, (a, b) in enumerate(zip(reference, candidate)):
            assert_same(a, b, f"{what}[{k}]")
    elif dataclasses.is_dataclass(reference):
        assert type(reference) is type(candidate), what
        for name, value in vars(reference).items():
            assert_same(value, getattr(candidate, name), f"{what}.{name}")
    else:
        assert type(reference) is type(candidate) and reference == candidate, f"{what}: {reference!r} != {candidate!r}"


def assert_same_table(reference, candidate):
    assert_same(reference, candidate, "table")


def assert_same_cache(reference, candidate):
    """Every array of the pair cache (springs, and the contact history: touching, overlap,
    force_n, force_t, contacts); not the private values computed on demand (``PairCache.reach_sq``,
    which the reference's pass asks for and the compiled engine does not)."""
    for name, value in vars(reference).items():
        if (isinstance(value, np.ndarray) or value is None) and not name.startswith("_"):
            assert_same(value, getattr(candidate, name), f"cache.{name}")


def compare_evaluation(box, position, velocity, omega, radius, cache_ref, cache_cmp, law, dt, time, dashpot_v,
                       dashpot_w, full_v, full_w, resolved=False):
    """One force evaluation and everything downstream of it, reference vs compiled; returns the tables."""
    args = (box, position, velocity, omega, radius)
    tail = (law, dt, time, dashpot_v, dashpot_w)
    table_ref = forces.evaluate_contacts(*args, cache_ref, *tail, resolved=resolved)
    table_cmp = compiled.evaluate_contacts(*args, cache_cmp, *tail, resolved=resolved)
    assert_same_table(table_ref, table_cmp)
    assert_same_cache(cache_ref, cache_cmp)
    n, frictional = len(radius), omega is not None
    assert_same(forces.particle_sums(table_ref, radius, n, frictional),
                compiled.particle_sums(table_cmp, radius, n, frictional), "particle_sums")
    work_ref = forces.dashpot_work(table_ref, box, full_v, full_w, law, dt)
    work_cmp = compiled.dashpot_work(table_cmp, box, full_v, full_w, law, dt)
    assert_same(work_ref, work_cmp, "dashpot_work")
    table_ref.loss += work_ref
    table_cmp.loss += work_cmp
    assert_same(forces.particle_dissipation(table_ref, n), compiled.particle_dissipation(table_cmp, n),
                "particle_dissipation")
    if resolved:
        # the simulation sums the events with the reference functions; the compiled ones give
        # the same bytes on an event table too
        events = table_ref.events
        assert_same(forces.particle_sums(events, radius, n, frictional),
                    compiled.particle_sums(events, radius, n, frictional), "particle_sums(events)")
        loss = forces.event_work(events, box, full_v, full_w, dt)
        assert_same(loss.i, compiled.event_work(events, box, full_v, full_w, dt).i, "event_work.i")
        assert_same(loss.loss, compiled.event_work(events, box, full_v, full_w, dt).loss, "event_work")
        assert_same(forces.particle_dissipation(loss, n), compiled.particle_dissipation(loss, n),
                    "particle_dissipation(event_work)")
    else:
        assert table_ref.events is None
    return table_ref, table_cmp


def with_scheme(raw, scheme):
    """The scene dict with ``[time] scheme``."""
    raw.setdefault("time", {})["scheme"] = scheme
    return raw


def text_with_scheme(text, scheme):
    return re.sub(r"^\[time\]\s*$", f'[time]\nscheme = "{scheme}"', text, count=1, flags=re.M)


# ---------------------------------------------------------------- API
def test_available_and_signatures_match_the_reference():
    assert compiled.available()
    for name in FUNCTIONS:
        reference = inspect.signature(getattr(forces, name)).parameters
        ours = inspect.signature(getattr(compiled, name)).parameters
        # every argument of the reference is accepted, in the same position, with the same default
        assert list(reference) == list(ours)[:len(reference)], f"{name}: refdem.engine.compiled is out of date"
        for key, parameter in reference.items():
            assert ours[key].default == parameter.default, f"{name}({key}=...)"
        assert compiled.FUNCTIONS[name] is getattr(compiled, name)


def test_simulation_selects_the_compiled_functions(monkeypatch):
    scene = packing_scene(n=20, area_fraction=0.5)
    assert refdem.Simulation(scene, engine="compiled").forces is compiled
    assert refdem.Simulation(scene, engine="reference").forces is forces
    assert refdem.Simulation(scene, engine="auto").engine == "compiled"
    assert refdem.Simulation(scene).engine == "reference"
    monkeypatch.setenv("REFDEM_COMPILED", "1")  # no longer read: the engine is an argument
    assert refdem.Simulation(scene).forces is forces
    with pytest.raises(refdem.InputError, match="engine must be one of reference, compiled, auto, got 'numba'"):
        refdem.Simulation(scene, engine="numba")


def test_command_lines_run_the_fast_engine_by_default():
    """refdem run (and so every scene it runs) and python -m parallel run default to --engine auto;
    the Python API and the benchmarks keep the reference unless asked (docs/api.md)."""
    from parallel.__main__ import build_parser as parallel_parser
    from refdem.cli.main import build_parser

    assert build_parser().parse_args(["run"]).engine == "auto"
    assert build_parser().parse_args(["run", "--engine", "reference"]).engine == "reference"
    assert parallel_parser().parse_args(["run"]).engine == "auto"
    assert build_parser().parse_args(["bench", "throughput"]).engine == "reference"
    assert inspect.signature(refdem.Simulation).parameters["engine"].default == "reference"


def test_compiled_engine_without_numba_is_one_error(monkeypatch):
    scene = packing_scene(n=20, area_fraction=0.5)
    monkeypatch.setattr(compiled, "available", lambda: False)
    with pytest.raises(refdem.InputError, match="the compiled engine needs numba"):
        refdem.Simulation(scene, engine="compiled")
    assert refdem.Simulation(scene, engine="auto").forces is forces



_BLAS_PROBE_CHECK = """
import sys
import numpy as np
{first}
import refdem
from refdem.engine import compiled
sim = refdem.Simulation(refdem.scene_from_dict({{"domain": {{"size": [8.0, 8.0], "periodic": [True, True]}},
                                               "particles": {{"count": 30, "seed": 1}},
                                               "contact": {{"kn": 1e4, "friction": 0.5, "restitution": 0.7}},
                                               "time": {{"dt_over_tc": 0.02, "steps": 10}}}}), engine="compiled")
sim.run(3)
print("linalg-after-run", "scipy.linalg" in sys.modules)
import numba
import numba.np.arraymath
print("blas-flag", numba.np.arraymath._HAVE_BLAS)
import scipy.linalg
print("solve", float(scipy.linalg.solve(np.eye(2), np.ones(2))[0]))
@numba.njit
def dot(a, b):
    return np.dot(a, b)
print("dot", float(dot(np.ones(3), np.ones(3))))
"""


@pytest.mark.parametrize("first, linalg_after_run, blas_flag", [("", "False", "False"),
                                                                  ("import scipy.linalg", "True", "True")])
def test_the_compiled_engine_starts_without_scipy_linalg(first, linalg_after_run, blas_flag):
    """A compiled run does not import scipy.linalg (numba's BLAS probe, about 0.15 s of the
    start-up, is skipped: compiled._import_numba_skipping_blas_probe); an import of it afterwards
    works, and so does numba's np.dot in a new kernel; a process that imported scipy.linalg
    first keeps numba's probe as it is."""
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    done = subprocess.run([sys.executable, "-c", _BLAS_PROBE_CHECK.format(first=first)], capture_output=True,
                          text=True, env=env, cwd=Path(__file__).resolve().parents[1], timeout=600)
    assert done.returncode == 0, done.stderr
    lines = dict(line.split(" ", 1) for line in done.stdout.splitlines())
    assert lines["linalg-after-run"] == linalg_after_run
    assert lines["blas-flag"] == blas_flag
    assert lines["solve"] == "1.0" and lines["dot"] == "3.0"

@pytest.mark.slow
def test_no_fused_multiply_add_in_the_kernels():
    """numba without fastmath emits no 'contract' or 'fast' flags, so LLVM fuses nothing into
    an FMA (which rounds once instead of twice). Recompiled here (the cached code cannot be
    inspected) with the same options: the equation functions (LLVM IR and machine code) and
    one whole force evaluation (machine code: no vfmadd anywhere in it)."""
    options = dict(fastmath=False, error_model="numpy", boundscheck=False)
    float64, boolean = numba.float64, numba.boolean
    pair = numba.types.UniTuple(float64, 2)
    kernels = [(refdem.engine.kernels.normal_force, (float64,) * 3),
               (refdem.engine.kernels.without_tension, (float64,)),
               (refdem.engine.kernels.slip_velocity, (float64,) * 8),
               (refdem.engine.kernels.trial_force_t, (float64,) * 4),
               (refdem.engine.kernels.spring_after_slip, (float64,) * 4),
               (refdem.engine.kernels.slip_work, (float64,) * 4),
               (refdem.engine.boundary.minimum_image, (float64,) * 4 + (boolean,) * 3 + (float64,)),
               (refdem.engine.kernels.own_contact_velocity, (float64,) * 5),
               (refdem.engine.kernels.onset_gap, (float64,) * 6),
               (refdem.engine.kernels.event_fraction, (float64,) * 2),
               (refdem.engine.kernels.capped_dashpot, (float64,) * 2),
               (refdem.engine.boundary._image_count_scalar, (float64,) * 2)]
    kernels += [(getattr(law.kernels, name), (float64, pair)) for law in LAWS.values()
                for name in ("elastic_force_n", "stiffness_t", "elastic_energy_n")]
    kernels += [(law.kernels.dashpot_n, (float64,) * 2) for law in LAWS.values() if law.name != "linear"]
    for kernel, signature in kernels:
        fresh = numba.njit(signature, **options)(kernel)
        for ir in fresh.inspect_llvm().values():
            body = "\n".join(line for line in ir.splitlines() if re.search(r"\bf(mul|add|sub|div)\b", line))
            assert not re.search(r"\b(contract|fast|reassoc)\b", body), kernel.__name__
            assert "fmuladd" not in ir and ".fma." not in ir
        for asm in fresh.inspect_asm().values():
            assert not re.search(r"vf(n?)m(add|sub)", asm), kernel.__name__
    # a whole evaluation (frictional, Lees-Edwards, resolved: every branch of the passes)
    box, position, velocity, omega, radius, cache, law, _ = random_system(
        dict(n=8, seed=2, boundary="lees-edwards", frictional=True, clip_tension=True, dashpot=True, grid=False,
             damping="restitution", spring_scale=1e-2, area_fraction=1.0))
    fresh = numba.njit(**options)(compiled._make_evaluator(True, True, "linear").py_func)
    original = compiled._evaluator.kernels.get((True, True, "linear"))
    compiled._evaluator.kernels[(True, True, "linear")] = fresh
    try:
        compiled.evaluate_contacts(box, position, velocity, omega, radius, cache, law, 1e-3, 1.0, velocity, omega,
                                   resolved=True)
    finally:
        if original is None:
            del compiled._evaluator.kernels[(True, True, "linear")]
        else:
            compiled._evaluator.kernels[(True, True, "linear")] = original
    asm = "\n".join(fresh.inspect_asm().values())
    assert "sqrtsd" in asm and "divsd" in asm
    assert not re.search(r"vf(n?)m(add|sub)", asm)


# ---------------------------------------------------------------- random systems
BOUNDARIES = ("periodic", "walls", "open", "lees-edwards")


@st.composite
def systems(draw):
    """A small random system: boundary, law, positions (some on a grid, for rounding ties),
    radii, velocities, springs; all candidate pairs i < j."""
    return dict(n=draw(st.integers(2, 24)), seed=draw(st.integers(0, 2**32 - 1)),
                boundary=draw(st.sampled_from(BOUNDARIES)), frictional=draw(st.booleans()),
                clip_tension=draw(st.booleans()), dashpot=draw(st.booleans()), grid=draw(st.booleans()),
                damping=draw(st.sampled_from(("restitution", "gamma_n"))),
                spring_scale=draw(st.sampled_from((0.0, 1e-4, 1e-2, 1.0))),
                area_fraction=draw(st.floats(0.2, 1.5)), scheme=draw(st.sampled_from(SCHEMES)),
                first=draw(st.sampled_from(SCHEMES)), step=draw(st.sampled_from((0.02, 0.05, 0.15))))


def random_system(spec):
    rng = np.random.default_rng(spec["seed"])
    n = spec["n"]
    radius = 0.5 * rng.choice([1.0, 1.4], n) * rng.uniform(0.9, 1.1, n)
    side = float(np.sqrt(np.sum(np.pi * radius**2) / spec["area_fraction"]))
    size = (side, side * rng.uniform(0.7, 1.3))
    boundary = spec["boundary"]
    if boundary == "lees-edwards":
        box = LeesEdwardsBox(size, (True, True), shear_rate=float(rng.uniform(0.1, 2.0)), shear_start=float(rng.uniform(0, 1)))
    else:
        box = Box(size, {"periodic": (True, True), "walls": (True, False), "open": (False, False)}[boundary])
    if spec["grid"]:
        # multiples of L/8: separations of exactly L/2 (ties of rint, rounded to even)
        cell = rng.choice(64, n, replace=False)  # distinct points (coincident disks give NaN normals)
        position = np.column_stack([cell % 8 * (size[0] / 8), cell // 8 * (size[1] / 8)])
        position += rng.integers(0, 2, (n, 2)) * 1e-3
    else:
        position = rng.uniform(0.0, 1.0, (n, 2)) * np.array(size)
    mass = np.pi * radius**2
    glued = rng.random(n) < (0.3 if boundary == "walls" else 0.05)
    friction = float(rng.uniform(0.1, 1.0)) if spec["frictional"] else 0.0
    kn = float(rng.choice([1e2, 1e4]))
    law = LAWS[spec.get("law", "linear")](kn=kn, kt=kn * 2 / 7 if friction else 0.0, friction=friction,
                                          restitution=float(rng.uniform(0.2, 1.0)) if spec["damping"] == "restitution"
                                          else None,
                                          gamma_n=float(rng.uniform(0.0, 50.0)) if spec["damping"] == "gamma_n" else None,
                                          tangential_damping=float(rng.choice([0.0, 0.5, 1.0])),
                                          clip_tension=spec["clip_tension"])
    pair_i, pair_j = (a.astype(np.int64) for a in np.triu_indices(n, 1))
    # as the neighbour list does: no pairs of two wall particles (infinite m_eff)
    keep = ~(glued[pair_i] & glued[pair_j])
    pair_i, pair_j = pair_i[keep], pair_j[keep]
    cache = forces.pair_cache(pair_i, pair_j, radius, mass, glued, law)
    # existing springs on some pairs (touching or not: those not touching are released),
    # large enough at spring_scale >= 1e-2 for many contacts to slide
    cache.spring[:] = rng.normal(size=len(pair_i)) * spec["spring_scale"] * (rng.random(len(pair_i)) < 0.6)
    velocity = rng.normal(size=(n, 2))
    omega = rng.normal(size=n) * 2.0 if spec["frictional"] else None
    return box, position, velocity, omega, radius, cache, law, rng


def evaluate_in_a_row(spec, evaluations=4, check=True):
    """Evaluations of one random system in a row, the disks moved in between (contacts start
    and end, springs are released, the history of one evaluation feeds the next). The first
    evaluation has no history (``cache.contacts`` is None) and uses the scheme ``first``
    (a Simulation starts with a plain evaluation). Returns the reference tables."""
    box, position, velocity, omega, radius, cache, law, rng = random_system(spec)
    dt = float(rng.choice([1e-4, 1e-3, 1e-2]))
    time = float(rng.uniform(0.0, 50.0))
    cache_ref, cache_cmp = copy.deepcopy(cache), copy.deepcopy(cache)
    frictional = omega is not None
    tables = []
    for step in range(evaluations):
        # the dashpots see a predicted velocity (or the half-step one); the work uses full-step velocities
        dashpot_v = velocity + rng.normal(size=velocity.shape) * 0.1 if spec["dashpot"] else None
        dashpot_w = omega + rng.normal(size=omega.shape) * 0.1 if (spec["dashpot"] and frictional) else None
        full_v = velocity + rng.normal(size=velocity.shape) * 0.1
        full_w = omega + rng.normal(size=omega.shape) * 0.1 if frictional else None
        scheme = spec["first"] if step == 0 else spec["scheme"]
        if check:
            table, _ = compare_evaluation(box, position, velocity, omega, radius, cache_ref, cache_cmp, law, dt,
                                          time + step * dt, dashpot_v, dashpot_w, full_v, full_w,
                                          resolved=scheme == "resolved")
        else:
            table = compiled.evaluate_contacts(box, position, velocity, omega, radius, cache_cmp, law, dt,
                                               time + step * dt, dashpot_v, dashpot_w, resolved=scheme == "resolved")
        tables.append(table)
        # next evaluation: moved particles (some contacts end and release their springs, some start)
        position = position + rng.normal(size=position.shape) * spec["step"]
        velocity = velocity + rng.normal(size=velocity.shape) * 0.3
        if box.periodic[0]:
            box.wrap(position, None, time)
    return tables


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(systems())
def test_random_systems_are_byte_identical(spec):
    evaluate_in_a_row(spec)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(systems())
def test_buffers_too_short_for_every_count_give_the_same_bytes(spec):
    """Table buffers, work arrays and event arrays of one entry: every evaluation starts with more
    old contacts than they hold (new ones before pass 1), then finds more touching pairs and ended
    springs than they hold (new ones, and pass 1 again), and an evaluation with two events or more
    grows its event arrays inside pass 2; the bytes are the reference's."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(compiled, "EVENT_ROWS_START", 1)
        patch.setattr(compiled, "table_buffers",
                      lambda pair_i, contacts, lees_edwards: (
                          np.empty(1, np.int64), np.empty((2, 1), pair_i.dtype),
                          np.empty((compiled.output_rows(lees_edwards), 1)), np.empty(1, np.bool_)))
        patch.setattr(compiled, "_WORK", compiled._Workspace())
        evaluate_in_a_row(spec)


def test_grown_event_arrays_keep_the_front_and_the_back():
    """compiled._grown_events (run as Python): twice the length and 64 more; the started contacts'
    rows stay at the front, the vertex events' rows (written from the back) at the back."""
    rows = np.array([10, 11, 0, 0, 20, 21, 22], np.int32)
    real = np.arange(6 * 7, dtype=float).reshape(6, 7)
    new_rows, new_real = compiled._grown_events(rows, real, 2, 3)
    assert new_rows.dtype == rows.dtype and new_rows.shape == (78,) and new_real.shape == (6, 78)
    assert list(new_rows[:2]) == [10, 11] and list(new_rows[-3:]) == [20, 21, 22]
    assert np.array_equal(new_real[:, :2], real[:, :2]) and np.array_equal(new_real[:, -3:], real[:, -3:])


@pytest.mark.slow
@settings(max_examples=1500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(systems())
def test_random_systems_are_byte_identical_thorough(spec):
    """The same property on 1500 systems (.ci/run; the default suite draws 12)."""
    evaluate_in_a_row(spec)


@pytest.mark.slow
def test_random_systems_cover_the_branches(monkeypatch):
    """The strategy above reaches, in both schemes, sliding, sticking, released and clipped
    contacts, Lees-Edwards images, and contacts that start and end between evaluations
    (events of both kinds, with and without friction; tangential dashpots of events capped
    by the Coulomb limit, also by a zero limit; theta at 0 and inside (0, 1)) (checked on a
    fixed sample of it, compared byte for byte)."""
    seen = dict.fromkeys(("sliding", "sticking", "released", "clipped", "image", "contacts", "started", "ended",
                          "started frictionless", "ended frictionless", "capped", "zero limit", "theta 0",
                          "theta inside"), 0)
    capped_dashpot = forces.capped_dashpot

    def counting(v_t, eta_t, dashpot_n, friction):
        limit = friction * np.abs(dashpot_n)
        seen["capped"] += int(np.sum(np.abs(-eta_t * v_t) > limit))
        seen["zero limit"] += int(np.sum((limit == 0.0) & (eta_t * v_t != 0.0)))
        return capped_dashpot(v_t, eta_t, dashpot_n, friction)

    monkeypatch.setattr(forces, "capped_dashpot", counting)
    for seed in range(80):
        spec = dict(n=20, seed=seed, boundary=BOUNDARIES[seed % 4], frictional=seed % 5 != 0,
                    clip_tension=bool(seed % 2), dashpot=True, grid=seed % 3 == 0, damping="restitution",
                    spring_scale=(1e-4, 1e-2, 1.0)[seed % 3], area_fraction=1.0, scheme="resolved",
                    first=SCHEMES[seed % 2], step=0.05)
        for table in evaluate_in_a_row(spec):
            events = table.events
            seen["contacts"] += len(table)
            if table.released is not None:
                seen["sliding"] += int(table.sliding.sum())
                seen["sticking"] += int((~table.sliding).sum())
                seen["released"] += len(table.released[0])
            seen["clipped"] += int((table.force_n == 0.0).sum())
            seen["image"] += 0 if table.image is None else int((table.image != 0).sum())
            if events is None:
                continue
            started = np.isin(events.i * 100 + events.j, table.i * 100 + table.j)
            without = "" if events.arm_i is not None else " frictionless"
            seen["started" + without] += int(started.sum())
            seen["ended" + without] += int((~started).sum())
            seen["theta 0"] += int((events.theta == 0.0).sum())
            seen["theta inside"] += int(((events.theta > 0.0) & (events.theta < 1.0)).sum())
    assert all(count > 10 for count in seen.values()), seen


def test_coincident_disks_give_nan_in_the_same_places():
    """Bit identity holds for finite values. Two disks at the same point have a 0/0 normal:
    both paths give NaN in the same entries (the sign and payload bits of a NaN depend on
    operand order inside the CPU and are not compared; a simulation stops on NaN anyway)."""
    box, position, velocity, omega, radius, cache, law, rng = random_system(
        dict(n=8, seed=3, boundary="periodic", frictional=True, clip_tension=False, dashpot=False, grid=False,
             damping="restitution", spring_scale=1e-2, area_fraction=0.8))
    position[1] = position[0]
    cache_ref, cache_cmp = copy.deepcopy(cache), copy.deepcopy(cache)
    with np.errstate(invalid="ignore", divide="ignore"):
        table_ref = forces.evaluate_contacts(box, position, velocity, omega, radius, cache_ref, law, 1e-3, 0.0)
    table_cmp = compiled.evaluate_contacts(box, position, velocity, omega, radius, cache_cmp, law, 1e-3, 0.0)
    assert np.isnan(table_ref.normal_x).any()
    for name, value in vars(table_ref).items():
        if isinstance(value, np.ndarray):
            assert value.dtype == getattr(table_cmp, name).dtype
            np.testing.assert_array_equal(value, getattr(table_cmp, name), err_msg=name)  # NaN == NaN here
    np.testing.assert_array_equal(cache_ref.spring, cache_cmp.spring)


def test_image_count_and_capped_dashpot_edge_values():
    """The scalar replacements of ``np.rint(d / L)`` and ``np.clip`` against numpy on the
    values where they could differ: separations at and next to +-L/2, +-L, 3L/2, signed zeros,
    NaN, inf; clip with a zero or NaN limit and signed-zero, NaN and inf trials."""
    sizes = np.array([1.0, 3.0, 0.1, 7.3, 1e-3, 1e6])
    for size in sizes:
        special = np.array([0.0, -0.0, np.nan, np.inf, -np.inf, 1e-300])
        base = np.array([0.5, 1.0, 1.5, 2.5, 0.25]) * size
        near = np.concatenate([base, np.nextafter(base, 0.0), np.nextafter(base, np.inf)])
        d = np.concatenate([special, near, -near])
        expected = np.rint(d / size)
        got = np.array([scalar_image_count(float(x), float(size)) for x in d])
        np.testing.assert_array_equal(expected.view(np.int64), got.view(np.int64))
    trials = np.array([0.0, -0.0, 1.0, -1.0, np.nan, np.inf, -np.inf, 0.3, -0.3])
    for dashpot_n in (0.0, -0.0, 2.0, -2.0, np.nan, np.inf):
        for friction in (0.5, 0.0):
            for eta in (1.0, -1.0, 0.0):
                with np.errstate(invalid="ignore"):  # inf * 0
                    expected = forces.capped_dashpot(trials, np.full(trials.shape, eta),
                                                     np.full(trials.shape, dashpot_n), friction)
                got = np.array([scalar_capped_dashpot(float(v), eta, dashpot_n, friction) for v in trials])
                np.testing.assert_array_equal(expected.view(np.int64), got.view(np.int64))
                limit = np.full(trials.shape, friction * abs(dashpot_n))
                with np.errstate(invalid="ignore"):  # the kernel is np.clip, bit for bit
                    clipped = np.clip(-np.full(trials.shape, eta) * trials, -limit, limit)
                np.testing.assert_array_equal(expected.view(np.int64), clipped.view(np.int64))
    outside = np.array([0.0, -0.0, 0.3, -0.3, np.nan, np.inf, 1e-300])
    for inside in (0.0, -0.0, 0.2, np.nan, np.inf):
        with np.errstate(invalid="ignore"):
            expected = forces.event_fraction(outside, np.full(outside.shape, inside))
        got = np.array([scalar_event_fraction(float(o), inside) for o in outside])
        np.testing.assert_array_equal(expected.view(np.int64), got.view(np.int64))


@numba.njit(fastmath=False, error_model="numpy")
def scalar_image_count(d, size):
    return refdem.engine.boundary.image_count(d, size)


@numba.njit(fastmath=False, error_model="numpy")
def scalar_capped_dashpot(v_t, eta_t, dashpot_n, friction):
    return refdem.engine.kernels.capped_dashpot(refdem.engine.kernels.dashpot_force_t(eta_t, v_t),
                                         refdem.engine.kernels.coulomb_limit(friction, dashpot_n))


@numba.njit(fastmath=False, error_model="numpy")
def scalar_event_fraction(outside, inside):
    return refdem.engine.kernels.event_fraction(outside, inside)


@pytest.mark.parametrize("scheme", SCHEMES)
def test_minimum_image_ties_round_to_even(scheme):
    """Separations of exactly +-L/2 (rint(+-0.5) = +-0) and a Lees-Edwards shift."""
    radius = np.full(4, 0.6)
    position = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    law = ContactLaw(kn=1e3, kt=1e3 * 2 / 7, friction=0.5, restitution=0.5, gamma_n=None, tangential_damping=0.5,
                     clip_tension=False)
    pair_i, pair_j = (a.astype(np.int64) for a in np.triu_indices(4, 1))
    for box in (Box((2.0, 2.0), (True, True)), LeesEdwardsBox((2.0, 2.0), (True, True), shear_rate=0.25, shear_start=0.5),
                Box((2.0, 2.0), (True, False))):
        for flip in (1.0, -1.0):
            pos = np.mod(flip * position, 2.0)
            cache = forces.pair_cache(pair_i, pair_j, radius, np.ones(4), np.zeros(4, bool), law)
            cache_cmp = copy.deepcopy(cache)
            velocity, omega = np.ones((4, 2)), np.zeros(4)
            table, _ = compare_evaluation(box, pos, velocity, omega, radius, cache, cache_cmp, law, 1e-3, 2.5, None,
                                          None, velocity, omega, resolved=scheme == "resolved")
            assert len(table) >= 2


@pytest.mark.parametrize("scheme", SCHEMES)
def test_lees_edwards_with_a_shear_offset(scheme):
    """A sheared periodic packing: contacts across the y boundary with a nonzero image
    offset, evaluated twice (contacts that start and end across the boundary)."""
    rng = np.random.default_rng(5)
    n = 120
    radius = 0.5 * rng.choice([1.0, 1.4], n)
    side = float(np.sqrt(np.sum(np.pi * radius**2) / 0.9))
    box = LeesEdwardsBox((side, side), (True, True), shear_rate=0.7, shear_start=1.0)
    time = 4.3
    assert 0.5 < box.image_offset(time) < side - 0.5
    position = rng.uniform(0.0, side, (n, 2))
    law = ContactLaw(kn=1e4, kt=1e4 * 2 / 7, friction=0.5, restitution=0.7, gamma_n=None, tangential_damping=0.5,
                     clip_tension=False)
    from refdem.engine.neighbours import all_pairs_within
    pair_i, pair_j = all_pairs_within(box, position, radius, 0.3, time)
    cache = forces.pair_cache(pair_i, pair_j, radius, np.pi * radius**2, np.zeros(n, bool), law)
    cache.spring[:] = rng.normal(size=len(pair_i)) * 1e-3
    velocity = rng.normal(size=(n, 2))
    velocity[:, 0] += 0.7 * (position[:, 1] - 0.5 * side)
    omega = rng.normal(size=n)
    cache_cmp = copy.deepcopy(cache)
    resolved = scheme == "resolved"
    for step in range(3):
        table, _ = compare_evaluation(box, position, velocity, omega, radius, cache, cache_cmp, law, 1e-3,
                                      time + 1e-3 * step, velocity + 0.01, omega + 0.01, velocity + 0.02,
                                      omega + 0.02, resolved=resolved and step > 0)
        assert np.count_nonzero(table.image) >= 3
        position = np.mod(position + rng.normal(size=position.shape) * 0.05, side)
    if resolved:
        assert len(table.events) > 3 and table.events.image is not None


# ---------------------------------------------------------------- scenes
def shear_cell_scene(scheme="resolved", n=60, stiffness=100.0):
    """The generator's rough-wall shear cell, small and soft (kn/P = 100) so that the
    compression reaches a contact network within a few hundred steps."""
    from refdem.cli.scene import DEFAULTS, shear_cell_toml
    import argparse

    args = dict(DEFAULTS, inertial_number=None, savage_number=None, width=None, from_packing=None, prepare_only=False,
                n=n, stiffness=stiffness)
    return refdem.scene_from_text(text_with_scheme(shear_cell_toml(argparse.Namespace(**args)), scheme))


@pytest.fixture(scope="module")
def sheared_cell():
    """A shear-cell state (rough walls of glued disks, the top wall moving)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = refdem.Simulation(shear_cell_scene())
        sim.run(400)
        sim._start_shear()  # the top wall moves from now on
        sim.run(300)
    return sim


@pytest.mark.parametrize("scheme", SCHEMES)
def test_rough_wall_shear_cell_state(sheared_cell, scheme):
    """The shear-cell state: two evaluations in a row (glued particles: pairs with one
    infinite mass, inv_mass of the free partner), from the simulation's own pair cache."""
    sim = sheared_cell
    s = sim.state
    assert sim.walls is not None and np.any(s.wall != 0)
    cache_ref, cache_cmp = copy.deepcopy(sim.cache), copy.deepcopy(sim.cache)
    dashpot_v, dashpot_w = s.velocity + 0.5 * sim.dt * s.force / s.mass[:, None], s.omega + 1e-3
    position = s.position.copy()
    for step in range(2):
        table, _ = compare_evaluation(sim.box, position, s.velocity, s.omega, s.radius, cache_ref, cache_cmp, sim.law,
                                      sim.dt, s.time, dashpot_v, dashpot_w, s.velocity, s.omega,
                                      resolved=scheme == "resolved")
        position = position + np.where(s.wall[:, None] != 0, 0.0, 0.02 * np.sin(np.arange(s.n))[:, None])
    glued = s.wall != 0
    assert len(table) > 30 and np.any(glued[table.i] | glued[table.j])
    if scheme == "resolved":
        events = table.events
        assert len(events) and np.any(glued[events.i] | glued[events.j])


def counted(monkeypatch):
    """Count the calls of the compiled functions (so that a test notices if a Simulation no
    longer reaches them); returns the counts."""
    calls = dict.fromkeys(FUNCTIONS, 0)

    def counter(name):
        function = getattr(compiled, name)

        def call(*args, **kw):
            calls[name] += 1
            return function(*args, **kw)
        return call

    for name in FUNCTIONS:
        monkeypatch.setattr(compiled, name, counter(name))
    return calls


def soft_packing(scheme, extra=None, **kw):
    return packing_scene(extra=with_scheme(copy.deepcopy(extra or {}), scheme), **kw)


TRAJECTORIES = {
    "frictional": lambda scheme: soft_packing(scheme, n=200, area_fraction=0.55, kn=500.0, friction=0.5, speed=2.0),
    "frictionless": lambda scheme: soft_packing(scheme, n=200, area_fraction=0.55, kn=500.0, friction=0.0,
                                                speed=2.0),
    "clipped, gamma_n": lambda scheme: soft_packing(
        scheme, n=150, area_fraction=0.55, kn=500.0, friction=0.3, speed=2.0, gamma_n=5.0,
        extra={"contact": {"clip_tension": True}}),
    "half-step": lambda scheme: soft_packing(
        scheme, n=150, area_fraction=0.55, kn=500.0, friction=0.3, speed=2.0,
        extra={"time": {"dashpot_velocity": "half-step"}}),
    "lees-edwards": lambda scheme: refdem.scene_from_dict(with_scheme({
        "domain": {"size": [18.0, 18.0], "periodic": [True, True]},
        "particles": {"count": 150, "size_ratio": 1.4, "seed": 3, "speed": 0.5},
        "contact": {"kn": 1e3, "restitution": 0.7, "friction": 0.5, "kt_over_kn": 2 / 7},
        "shear": {"shear_rate": 0.5, "strain": 1.0},
        "time": {"dt_over_tc": 0.02}, "output": {"every": 100}}, scheme)),
    "shear cell": shear_cell_scene,
    "oblique pair, sliding": lambda scheme: pair_scene(
        0.5, 50.0, gap=0.013, friction=0.3, offset_y=0.4, tangential_speed=1.5, omega=(3.0, -2.0), scheme=scheme),
}
#: the resolved scheme builds on the predicted dashpot velocity
CASES = [(case, scheme) for case in TRAJECTORIES for scheme in SCHEMES
         if not (case == "half-step" and scheme == "resolved")]


def run_trajectory(scene, compiled_functions, steps=400, restart_at=None):
    """``steps`` steps of the scene (the shear cell: compression, then as many of shear with the
    top wall moving); ``restart_at``: a restart from ``restart_data()`` after that many steps."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = refdem.Simulation(scene, engine="compiled" if compiled_functions else "reference")
        plan = [steps, "shear", steps] if sim.walls is not None else [steps]
        done = 0
        for item in plan:
            if item == "shear":
                sim._start_shear()
                continue
            for _ in range(item):
                if restart_at is not None and done == restart_at:
                    sim = refdem.Simulation.from_restart(scene, sim.restart_data(),
                                                        engine="compiled" if compiled_functions else "reference")
                    assert sim.forces is (compiled if compiled_functions else forces)
                sim.run(1)
                done += 1
    return sim


def assert_same_simulation(reference, fast, cache=True):
    """State, forces, contact table (with the events), closing-kick forces, restart data and
    (``cache``) the pair cache; after a restart the neighbour list was rebuilt at another
    step, so its candidate pairs (not state) differ."""
    for name in ("position", "velocity", "omega", "force", "torque", "dissipated", "radius"):
        assert_same(getattr(reference.state, name), getattr(fast.state, name), f"state.{name}")
    assert_same_table(reference.contacts, fast.contacts)
    if cache:
        assert_same_cache(reference.cache, fast.cache)
    assert_same(reference.kick_force, fast.kick_force, "kick_force")
    assert_same(reference.kick_torque, fast.kick_torque, "kick_torque")
    data_ref, data_fast = reference.restart_data(), fast.restart_data()
    assert data_ref.keys() == data_fast.keys()
    for key, value in data_ref.items():
        assert_same(value, data_fast[key], f"restart_data[{key!r}]")


@pytest.fixture(scope="module")
def reference_runs():
    """The reference trajectories (shared by the plain and the restarted comparisons)."""
    return {}


def reference_run(reference_runs, case, scheme):
    if (case, scheme) not in reference_runs:
        reference_runs[case, scheme] = run_trajectory(TRAJECTORIES[case](scheme), False)
    return reference_runs[case, scheme]


@pytest.mark.parametrize("case, scheme", CASES)
def test_trajectories_are_byte_identical(case, scheme, reference_runs, monkeypatch):
    reference = reference_run(reference_runs, case, scheme)
    assert reference.resolved == (scheme == "resolved")
    calls = counted(monkeypatch)
    fast = run_trajectory(TRAJECTORIES[case](scheme), True)
    assert fast.forces is compiled
    # every step went through the compiled path (the events' work in the steps that have events)
    assert all(count >= 400 for name, count in calls.items() if name != "event_work"), calls
    assert (calls["event_work"] > 0) == (scheme == "resolved"), calls
    assert_same_simulation(reference, fast)
    # the runs really exercised the physics
    assert np.any(reference.state.dissipated > 0)
    if case != "oblique pair, sliding":
        assert len(reference.contacts) > 5
        if reference.frictional:
            assert reference.contacts.sliding.any()
    if case == "lees-edwards":
        assert reference.box.lees_edwards and reference.contacts.image is not None


def test_pair_collision_has_both_events():
    """The oblique pair of the trajectories touches, slides and separates: the resolved scheme
    sees its start, the step in which it goes from sticking (for a few steps near the largest
    overlap) back to sliding (it meets the cone: a tangential correction only), the sign change
    of F_n before the end (the cone's vertex: a tangential correction only) and its end, with
    friction (compared byte for byte above)."""
    scene = TRAJECTORIES["oblique pair, sliding"]("resolved")
    sim = refdem.Simulation(scene, engine="compiled")
    kinds, touched, previous_n = [], False, None
    for _ in range(400):
        sim.step()
        events = sim.contacts.events
        if len(events):
            if not len(sim.contacts):
                kinds.append("end")
            elif not touched:
                kinds.append("start")
            else:
                kinds.append("vertex" if previous_n * sim.contacts.force_n[0] < 0 else "cone")
                assert events.force_n[0] == 0.0 and events.force_t[0] != 0.0
                assert kinds[-1] == "vertex" or (not sliding and sim.contacts.sliding[0])
            assert events.arm_i is not None and 0.0 <= events.theta[0] <= 1.0
        touched = bool(len(sim.contacts))
        if touched:
            previous_n, sliding = sim.contacts.force_n[0], sim.contacts.sliding[0]
    assert kinds == ["start", "cone", "vertex", "end"]


@pytest.mark.parametrize("case, scheme", [("frictional", "resolved"), ("lees-edwards", "resolved"),
                                          ("shear cell", "resolved"), ("frictional", "plain")])
def test_restart_continues_byte_identically(case, scheme, reference_runs):
    """Compiled run, restart from ``restart_data()`` with ``engine="compiled"`` after 150 steps
    (the history of the resolved scheme is rebuilt from the contact table), compared with the
    uninterrupted reference run."""
    reference = reference_run(reference_runs, case, scheme)
    fast = run_trajectory(TRAJECTORIES[case](scheme), True, restart_at=150)
    assert fast.forces is compiled
    assert_same_simulation(reference, fast, cache=False)


# ---------------------------------------------------------------- parallel (mpirun -n 2 ... --with-mpi -m mpi)
@pytest.mark.mpi(min_size=2)
@pytest.mark.parametrize("case", ["frictional", "lees-edwards"])
def test_parallel_run_from_a_compiled_simulation(case):
    """``Simulation(scene, engine="compiled")`` distributed over COMM_WORLD
    (it uses the same force functions) against a serial reference run: the gathered global
    state and contact table, byte for byte, every 100 steps."""
    MPI = pytest.importorskip("mpi4py.MPI")
    from parallel import distribute

    comm = MPI.COMM_WORLD
    scene = TRAJECTORIES[case]("resolved")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        serial = refdem.Simulation(scene, engine="reference")
        par = distribute(comm, refdem.Simulation(scene, engine="compiled"))
        assert par.forces is compiled and par.engine == "compiled"
        bad = []
        for step in range(1, 601):
            serial.step()
            par.step()
            if step % 100 == 0:
                view = par.decomposition.gather(par)
                if comm.rank == 0:
                    for name in ("position", "velocity", "omega", "force", "torque", "dissipated", "radius"):
                        if getattr(view.state, name).tobytes() != getattr(serial.state, name).tobytes():
                            bad.append((step, f"state.{name}"))
                    for name, value in vars(serial.contacts).items():
                        if name in forces.TRANSIENT_FIELDS:
                            continue
                        other = getattr(view.contacts, name)
                        if value is None or other is None:
                            if (value is None) != (other is None):
                                bad.append((step, f"contacts.{name}"))
                        elif value.dtype != other.dtype or value.tobytes() != other.tobytes():
                            bad.append((step, f"contacts.{name}"))
                if comm.bcast(bool(bad), root=0):
                    break
    bad = comm.bcast(bad, root=0)
    assert not bad, f"{comm.size} ranks: first difference at step {bad[0][0]}: {bad[0][1]}"
    assert par.decomposition.rebuilds > 2
    stats = comm.allgather(par.decomposition.stats(par))
    assert all(s["owned"] > 0 and s["ghosts"] > 0 for s in stats), stats
    assert len(serial.contacts) > 10


CACHE_PROBE = """
import warnings
import refdem
from refdem.engine import compiled
from conftest import packing_scene
warnings.simplefilter("ignore")
sim = refdem.Simulation(packing_scene(n=60, area_fraction=0.5, friction=0.5, steps=5), engine="compiled")
sim.run(5)
kernels = [k for k in list(compiled._evaluator.kernels.values()) + list(compiled._dashpot_work.kernels.values())]
print(len(kernels), sum(sum(k.stats.cache_misses.values()) for k in kernels))
"""


@pytest.mark.slow
def test_variant_kernels_load_from_the_cache_in_a_new_process(tmp_path):
    """A second process loads the factory-made kernels from numba's cache instead of compiling them
    (their key is the physics sources' digest, not the pickled closure, which changes per process)."""
    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path),
               PYTHONPATH=os.pathsep.join([str(root), str(root / "tests"), os.environ.get("PYTHONPATH", "")]))
    runs = [subprocess.run([sys.executable, "-c", CACHE_PROBE], capture_output=True, text=True, env=env, timeout=600)
            for _ in range(2)]
    assert all(r.returncode == 0 for r in runs), runs[-1].stderr
    (count, first_misses), (_, second_misses) = [tuple(map(int, r.stdout.split())) for r in runs]
    assert count >= 2 and first_misses >= count  # the first process compiled each variant it used
    assert second_misses == 0


def _fsum_or_error(values):
    import math

    try:
        result = math.fsum(list(values))
    except (OverflowError, ValueError) as exc:
        return type(exc).__name__
    return np.float64(result).tobytes()  # the bits: the sign of a zero, a NaN


def _compiled_sum_or_error(values):
    try:
        result = compiled.exact_sum(np.array(values, dtype=float))
    except (OverflowError, ValueError) as exc:
        return type(exc).__name__
    return np.float64(result).tobytes()


@settings(max_examples=400, deadline=None)
@given(st.lists(st.floats(width=64), max_size=40))
def test_the_compiled_exact_sum_is_math_fsum(values):
    """``compiled.exact_sum`` (Shewchuk's algorithm, CPython's steps) against ``math.fsum``: the same
    float, the same sign of a zero, the same exception (overflow, inf - inf), for any floats."""
    assert _compiled_sum_or_error(values) == _fsum_or_error(values)


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**31), n=st.integers(1, 3000), spread=st.integers(0, 1000))
def test_the_compiled_exact_sum_is_math_fsum_on_long_cancelling_sums(seed, n, spread):
    """Long arrays of terms over up to 2000 binary orders of magnitude, half of them nearly
    cancelled by their negatives (many partials, ties in the last rounding)."""
    rng = np.random.default_rng(seed)
    values = rng.normal(size=n) * 2.0 ** rng.integers(-spread, spread + 1, n)
    values = np.concatenate([values, -values[: n // 2] * (1.0 + 2.0**-52), [2.0**-1074] * (n % 3)])
    rng.shuffle(values)
    assert _compiled_sum_or_error(values) == _fsum_or_error(values)


@settings(max_examples=300, deadline=None)
@given(scale=st.integers(-900, 900), sign=st.sampled_from([1.0, -1.0]),
       nudges=st.lists(st.tuples(st.integers(1, 70), st.sampled_from([1.0, -1.0])), max_size=6),
       split=st.integers(0, 4), seed=st.integers(0, 2**31))
def test_the_compiled_exact_sum_rounds_near_half_way_points_as_fsum(scale, sign, nudges, split, seed):
    """Exact sums at, or a few units of 2^-70 ulp from, a half-way point between two floats, with
    the half ulp split over several terms and shuffled: the cases where the certified fast path
    (compiled._certified_sum) must either decline or give fsum's rounding."""
    base = sign * 2.0**scale
    half_ulp = sign * 2.0 ** (scale - 53)
    parts = [half_ulp / 2**split] * 2**split
    values = np.array([base, *parts, *(s * abs(half_ulp) * 2.0**-j for j, s in nudges)])
    np.random.default_rng(seed).shuffle(values)
    assert _compiled_sum_or_error(values) == _fsum_or_error(values)


def test_the_certified_sum_decides_ordinary_sums_and_declines_ties():
    """The fast path gives fsum's float for the sums of a run's observables (so it is the path they
    take), and declines an exact tie (1 + 2^-53: fsum rounds it to even) and sums near an overflow."""
    import math

    rng = np.random.default_rng(3)
    for values in (rng.normal(size=2300), rng.random(4001) * 1e-3, rng.normal(size=7) * 10.0 ** rng.integers(-8, 8, 7)):
        assert compiled._certified_sum(values) == math.fsum(values)
    assert np.isnan(compiled._certified_sum(np.array([1.0, 2.0**-53])))
    assert compiled.exact_sum(np.array([1.0, 2.0**-53])) == 1.0
    assert np.isnan(compiled._certified_sum(np.array([1.7e308, -1.6e308])))


def test_the_certified_sum_bounds_what_its_floating_point_error_sum_loses():
    """1 + (2^-53 - 2^-90) + 2^19 terms 2^-108, all in one lane: the error sum holds 2^-53 - 2^-90 and
    loses every 2^-108 (below its half ulp), 2^-89 in all, which puts the exact sum above the
    half-way point 1 + 2^-53: fsum gives 1 + 2^-52. Without the bound B the fast path would give 1."""
    import math

    count = 2**19
    values = np.zeros(4 * (count + 2))
    values[0], values[4], values[8::4] = 1.0, 2.0**-53 - 2.0**-90, 2.0**-108
    assert math.fsum(values) == 1.0 + 2.0**-52
    assert compiled.exact_sum(values) == 1.0 + 2.0**-52


def test_observables_use_the_compiled_exact_sum_once_it_is_loaded():
    from refdem.engine import observe

    assert observe.exact_sum_kernel() is compiled.exact_sum
    assert observe.exact_sum(np.array([1.0, 1e100, 1.0, -1e100])) == 2.0
