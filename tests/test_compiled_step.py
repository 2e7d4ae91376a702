"""The compiled per-step loops (refdem/engine/compiled_step.py) give the reference's bytes (docs/compiled.md).

Each loop against the numpy function it replaces, on arrays with the awkward values
(signed zeros, rows of glued disks with a zero kick factor, coordinates that round to L,
Lees-Edwards crossings of several periods, NaN); then whole trajectories with the compiled
engine and with the compiled force functions but the reference loops.
"""

import math
import os

import numpy as np
import pytest

pytest.importorskip("numba")

import refdem  # noqa: E402
from refdem.engine import compiled_step, integrate  # noqa: E402
from refdem.engine.boundary import Box, LeesEdwardsBox  # noqa: E402
from refdem.engine.neighbours import VerletList  # noqa: E402
from refdem.engine.simulate import ReferenceLoops  # noqa: E402

from conftest import packing_scene  # noqa: E402


def same(a, b):
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


@pytest.fixture
def arrays():
    rng = np.random.default_rng(7)
    n = 257
    v = rng.normal(size=(n, 2)) * 10.0 ** rng.integers(-8, 3, size=(n, 1))
    f = rng.normal(size=(n, 2)) * 1e3
    v[:3] = [[0.0, -0.0], [-0.0, 0.0], [1e-300, -1e-300]]
    f[3] = [-0.0, np.inf]
    h = np.where(rng.random(n) < 0.1, 0.0, rng.random(n) * 1e-3)  # 0: glued rows
    return v, f, h


def test_kicks_drift_and_predicted_velocities_are_the_reference(arrays):
    v, f, h = arrays
    loops = compiled_step.CompiledLoops()
    for name in ("kick", "drift"):
        ref, ours = v.copy(), v.copy()
        args = (f, h[:, None]) if name == "kick" else (f, 3.7e-3)
        getattr(integrate, name)(ref, *args)
        getattr(loops, name)(ours, *args)
        assert same(ref, ours), name
    w, t = v[:, 0].copy(), f[:, 1].copy()
    ref, ours = w.copy(), w.copy()
    integrate.kick_rotation(ref, t, h)
    loops.kick_rotation(ours, t, h)
    assert same(ref, ours)
    first = loops.predicted_velocity(v, f, h[:, None])
    assert same(first, integrate.predicted_velocity(v, f, h[:, None]))
    assert loops.predicted_velocity(v, f, h[:, None]) is first  # a buffer, not an allocation per step
    assert same(loops.predicted_omega(w, t, h), integrate.predicted_omega(w, t, h))


BOXES = [Box((7.0, 5.0), (True, True)), Box((7.0, 5.0), (True, False)), Box((7.0, 5.0), (False, True)),
         Box((7.0, 5.0), (False, False)), LeesEdwardsBox((7.0, 5.0), (True, True), shear_rate=0.31, shear_start=0.4)]


@pytest.mark.parametrize("box", BOXES, ids=["periodic", "x", "y", "open", "lees-edwards"])
@pytest.mark.parametrize("with_velocity", [True, False])
def test_wrap_is_box_wrap(box, with_velocity):
    rng = np.random.default_rng(3)
    n = 400
    x = rng.uniform(-3, 3, size=(n, 2)) * [7.0, 5.0] * 2 - 1.0
    x[:6] = [[-1e-17, -1e-17], [7.0, 5.0], [-0.0, 0.0], [0.0, -0.0], [np.nan, 1.0], [1.0, np.nan]]
    x[6:20] = rng.uniform(0, 1, size=(14, 2)) * [7.0, 5.0]  # inside
    v = rng.normal(size=(n, 2))
    loops = compiled_step.CompiledLoops()
    for time in (0.0, 2.9, 1e3):
        ref_x, our_x = x.copy(), x.copy()
        ref_v, our_v = (v.copy(), v.copy()) if with_velocity else (None, None)
        moved = box.wrap(ref_x, ref_v, time)
        assert loops.wrap(box, our_x, our_v, time) == moved
        assert same(ref_x, our_x)
        if with_velocity:
            assert same(ref_v, our_v)
    inside = x[6:20].copy()
    assert loops.wrap(box, inside, None, 1.0) is False and same(inside, x[6:20])


@pytest.mark.parametrize("box", BOXES, ids=["periodic", "x", "y", "open", "lees-edwards"])
def test_rebuild_test_is_the_reference(box):
    rng = np.random.default_rng(5)
    n = 300
    position = rng.uniform(0, 1, size=(n, 2)) * [7.0, 5.0]
    nlist = VerletList(box, np.full(n, 0.2), 0.3)
    nlist.build(position, 0.5)
    moved = position + rng.normal(scale=0.1, size=position.shape)
    moved[:5] += [7.0, 0.0]  # whole periods away: the minimum image
    for time in (0.5, 3.3):
        ref = nlist.largest_squared_displacement(moved, time)
        ours = compiled_step.CompiledLoops.largest_squared_displacement(nlist, moved, time)
        assert ref.hex() == ours.hex() and ref > 0.0
        assert nlist.excess(moved, time) == nlist.excess(moved, time, displacement=ours_of())
    moved[7, 1] = np.nan
    assert math.isnan(compiled_step.CompiledLoops.largest_squared_displacement(nlist, moved, 0.5))
    assert math.isnan(nlist.largest_squared_displacement(moved, 0.5))
    empty = VerletList(box, np.zeros(0), 0.3)
    empty.build(np.zeros((0, 2)), 0.0)
    assert compiled_step.CompiledLoops.largest_squared_displacement(empty, np.zeros((0, 2))) == 0.0


def ours_of():
    return compiled_step.CompiledLoops.largest_squared_displacement


def test_the_engines_hold_their_loops():
    scene = packing_scene(n=20, area_fraction=0.5)
    assert isinstance(refdem.Simulation(scene, engine="compiled").loops, compiled_step.CompiledLoops)
    assert isinstance(refdem.Simulation(scene, engine="reference").loops, ReferenceLoops)


@pytest.mark.parametrize("case", ["periodic", "lees-edwards", "walls"])
def test_trajectories_with_compiled_loops_are_the_reference(case, tmp_path):
    """500 steps: the reference engine, the compiled engine, and the compiled force functions with the
    reference loops, byte for byte (the wrap, the rebuild test and the kicks inside a real run)."""
    from tools_scenes import lees_edwards_scene, small_walls_scene

    if case == "periodic":
        scene = packing_scene(n=150, area_fraction=0.5, speed=3.0, friction=0.5)
    elif case == "lees-edwards":
        scene = refdem.load_scene(lees_edwards_scene(tmp_path))
    else:
        scene = refdem.load_scene(small_walls_scene(tmp_path))
    sims = [refdem.Simulation(scene, engine="reference"), refdem.Simulation(scene, engine="compiled"),
            refdem.Simulation(scene, engine="compiled")]
    sims[2].loops = ReferenceLoops()
    for sim in sims:
        sim.run(500)
    if case == "periodic":
        assert sims[0].nlist.builds > 1
    for other in sims[1:]:
        for name in ("position", "velocity", "omega", "force", "torque", "dissipated"):
            assert same(getattr(sims[0].state, name), getattr(other.state, name)), name
        for name in ("i", "j", "overlap", "force_n", "force_t", "spring_t", "loss"):
            assert same(getattr(sims[0].contacts, name), getattr(other.contacts, name)), name
        assert other.nlist.builds == sims[0].nlist.builds


def test_drag_and_wall_placing_are_the_reference(tmp_path):
    from tools_scenes import small_walls_scene

    sim = refdem.Simulation(refdem.load_scene(small_walls_scene(tmp_path)), engine="reference")
    sim.run(50)
    loops = compiled_step.CompiledLoops()
    s = sim.state
    s.omega[:] = np.random.default_rng(2).normal(size=s.n)
    for factor in (0.999, 0.5):
        ref, ours = s.copy(), s.copy()
        integrate.drag(ref, sim.glued, factor)
        loops.drag(ours, sim.glued, factor)
        for name in ("velocity", "omega", "dissipated"):
            assert same(getattr(ref, name), getattr(ours, name)), name
    walls = sim.walls
    for x_top in (0.3, -2.1, 7 * walls.length_x - 1e-15, 1e3):
        walls.x_top, walls.y_top, walls.v_top, walls.speed = x_top, 0.01, -0.2, 0.7
        ref_x, ref_v, our_x, our_v = s.position.copy(), s.velocity.copy(), s.position.copy(), s.velocity.copy()
        walls.place(ref_x, ref_v)
        loops.place(walls, our_x, our_v)
        assert same(ref_x, our_x) and same(ref_v, our_v)


def test_the_default_scene_preparation_is_the_reference():
    """The built-in demo's first steps (filling with the drag, the walls moving under the pressure)."""
    from refdem.cli.main import default_scene_path

    scene = refdem.load_scene(default_scene_path())
    ref, fast = refdem.Simulation(scene, engine="reference"), refdem.Simulation(scene, engine="compiled")
    ref.run(300)
    fast.run(300)
    assert ref.stage == "prepare" and ref.walls.v_top != 0.0
    for name in ("position", "velocity", "omega", "force", "dissipated"):
        assert same(getattr(ref.state, name), getattr(fast.state, name)), name


@pytest.mark.slow
def test_no_fused_multiply_add_in_the_loops():
    """As tests/test_compiled.py checks the force kernels: the loops recompiled with their options
    (the cached code cannot be inspected) hold no FMA and no fast-math flags, so ``v + h * f``
    and the drag's products round as numpy's do."""
    import re

    import numba

    options = dict(fastmath=False, error_model="numpy", boundscheck=False)
    a1, a2, b1 = numba.float64[::1], numba.float64[:, ::1], numba.boolean[::1]
    f, b, i1 = numba.float64, numba.boolean, numba.int64[::1]
    loops = [(compiled_step._kick, (a2, a2, a2)), (compiled_step._kick_rotation, (a1, a1, a1)),
             (compiled_step._predicted_velocity, (a2, a2, a2, a2)), (compiled_step._drift, (a2, a2, f)),
             (compiled_step._wrap, (a2, a2, b, f, f, b, b, b, f, f)),
             (compiled_step._largest_squared_displacement, (a2, a1, a1, f, f, b, b, b, f)),
             (compiled_step._drag, (a2, a1, a1, a1, a1, b1, f)),
             (compiled_step._place_walls, (a2, a2, i1, a2, f, f, f, f, f, i1))]
    for loop, signature in loops:
        fresh = numba.njit(signature, **options)(loop.py_func)
        for ir in fresh.inspect_llvm().values():
            body = "\n".join(line for line in ir.splitlines() if re.search(r"\bf(mul|add|sub|div)\b", line))
            assert not re.search(r"\b(contract|fast|reassoc)\b", body), loop.__name__
            assert "fmuladd" not in ir and ".fma." not in ir, loop.__name__
        for asm in fresh.inspect_asm().values():
            assert not re.search(r"vf(n?)m(add|sub)", asm), loop.__name__


@pytest.mark.slow
@pytest.mark.skipif(not compiled_step.available(), reason="numba is not installed")
def test_a_changed_equation_in_another_file_is_compiled_again_not_loaded_stale(tmp_path):
    """The on-disk kernel cache is keyed by every engine file, not only by the kernel's own:
    ``_kick`` (compiled_step.py) inlines ``kicked`` (integrate.py). A copy of the package runs the
    compiled kick, its integrate.py is edited (and nothing else), and a new process must run the
    new equation, not the machine code cached for the old one."""
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    import refdem

    copy = tmp_path / "pkg"
    shutil.copytree(Path(refdem.__file__).parent, copy / "refdem",
                    ignore=shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc"))
    probe = ("import numpy as np; from refdem.engine.compiled_step import CompiledLoops; "
             "from refdem.engine.compiled import _particle_sums; "
             "v = np.zeros((1, 2)); CompiledLoops().kick(v, np.ones((1, 2)), np.full((1, 1), 0.5)); "
             "one = np.ones(1); rows = np.arange(2); "
             "_, torque = _particle_sums(rows[:1], rows[1:], one, one, one, 0 * one, one, one, 2, True, np.zeros((3, 2))); "
             "print(v[0, 0], torque[0])")
    env = {**os.environ, "PYTHONPATH": str(copy), "NUMBA_CACHE_DIR": str(tmp_path / "cache")}

    def run():
        done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, env=env, cwd=tmp_path)
        assert done.returncode == 0, done.stderr
        return tuple(float(word) for word in done.stdout.split())

    def edit(name, old, new):
        path = copy / "refdem" / "engine" / name
        text = path.read_text()
        assert old in text
        path.write_text(text.replace(old, new))

    assert run() == (0.5, -1.0)
    assert run() == (0.5, -1.0)  # from the cache
    edit("integrate.py", "return velocity + half_dt_over_mass * force", "return velocity + 2.0 * half_dt_over_mass * force")
    assert run() == (1.0, -1.0)
    edit("kernels.py", "    return force_t * arm\n", "    return 3.0 * force_t * arm\n")
    assert run() == (1.0, -3.0)
