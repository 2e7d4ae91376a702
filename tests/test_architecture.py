"""The step calls its boundaries at fixed points, the decomposition answers what involves other
processes, and the box owns its images (docs/architecture.md)."""

import copy
import inspect
import math
from pathlib import Path

import numpy as np
import pytest

import refdem
from refdem.engine.boundary import Boundary, Box, LeesEdwardsBox
from refdem.engine.decomposition import SERIAL
from refdem.engine.neighbours import VerletList, all_pairs_within
from refdem.engine.simulate import Simulation
from refdem.engine.walls import Walls

from tools_scenes import lees_edwards_scene, small_walls_scene


class Recorder(Boundary):
    """A boundary that does nothing but note which hook the step calls, in order."""

    def __init__(self):
        self.calls = []

    def kick(self, force, half_dt, total=math.fsum):
        self.calls.append("kick")

    def drift(self, dt):
        self.calls.append("drift")

    def predict(self, velocity):
        self.calls.append("predict")

    def place(self, position, velocity):
        self.calls.append("place")

    def wrap(self, position, velocity=None, time=0.0):
        self.calls.append("wrap")
        return False


def test_the_step_has_no_branch_per_boundary():
    source = inspect.getsource(Simulation.step)
    assert "walls" not in source and "lees_edwards" not in source and " if " not in source


def test_an_added_boundary_is_called_at_the_fixed_points_and_changes_nothing(tmp_path):
    scene = refdem.load_scene(small_walls_scene(tmp_path))
    plain, recorded = Simulation(scene), Simulation(scene)
    recorder = Recorder()
    recorded.boundaries = (recorder,) + recorded.boundaries
    assert isinstance(recorded.walls, Walls) and recorded.box is recorded.boundaries[-1]
    for _ in range(20):
        plain.step()
        recorded.step()
    assert recorder.calls == ["kick", "drift", "place", "wrap", "predict", "kick", "place"] * 20
    for name in ("position", "velocity", "omega", "force"):
        assert getattr(plain.state, name).tobytes() == getattr(recorded.state, name).tobytes()


def test_serial_decomposition_is_the_one_rank_case():
    terms = np.array([1e16, 1.0, -1e16, 1e-3])
    assert SERIAL.total(terms) == math.fsum(terms.tolist()) == 1.001
    assert SERIAL.maximum([2.0, 3.0]).tolist() == [2.0, 3.0]
    assert SERIAL.first_error(None) is None and SERIAL.first_error("x") == "x"
    assert not hasattr(Walls, "total")


def test_skin_criterion_takes_the_reduction():
    box = LeesEdwardsBox((10.0, 10.0), (True, True), shear_rate=0.1)
    rng = np.random.default_rng(0)
    position = rng.uniform(0, 10, (50, 2))
    nlist = VerletList(box, np.full(50, 0.5), 0.4)
    nlist.build(position, 0.0)
    moved = position + rng.uniform(-0.05, 0.05, position.shape)
    alone = nlist.excess(moved, 0.3)
    assert nlist.excess(moved, 0.3, maximum=SERIAL.maximum) == alone
    # a reduction that sees a larger displacement elsewhere moves the decision with it
    assert nlist.excess(moved, 0.3, maximum=lambda v: np.maximum(v, [0.3 ** 2, 0.0])) > alone
    assert box.skin_slide(0.3) == 0.5 * abs(0.1 * 10.0 * 0.3)
    assert Box((10.0, 10.0), (True, True)).skin_slide(0.3) == 0.0


def test_box_pairs_through_lees_edwards_images_are_all_pairs():
    box = LeesEdwardsBox((6.0, 5.0), (True, True), shear_rate=0.37)
    rng = np.random.default_rng(1)
    position = rng.uniform(0, 1, (80, 2)) * [6.0, 5.0]
    radius = np.full(80, 0.4)
    nlist = VerletList(box, radius, 0.2)
    i, j = nlist.build(position, 2.7)
    ref_i, ref_j = all_pairs_within(box, position, radius, 0.2, 2.7)
    np.testing.assert_array_equal(i, ref_i)
    np.testing.assert_array_equal(j, ref_j)


def test_start_shear_belongs_to_the_boundaries(tmp_path):
    box = Box((4.0, 4.0), (True, False))
    assert box.start_shear(0.1, 1.0) is box  # open in y: the walls shear
    periodic = Box((4.0, 4.0), (True, True))
    sheared = periodic.start_shear(0.1, 1.0)
    assert sheared.lees_edwards and sheared.shear_start == 1.0 and not periodic.lees_edwards
    sim = Simulation(refdem.load_scene(lees_edwards_scene(tmp_path)))
    assert sim.box.lees_edwards and sim.nlist.box is sim.box and sim.walls is None
    walled = Simulation(refdem.load_scene(small_walls_scene(tmp_path)))
    assert walled.walls.speed == walled.scene.shear.shear_rate * walled.walls.gap
    snapshot = copy.copy(walled.walls)
    assert snapshot.restart_data()["wall_speed"] == walled.walls.speed


def test_lees_edwards_is_its_own_box():
    periodic = Box((4.0, 4.0), (True, True))
    sheared = periodic.start_shear(0.1, 1.0)
    assert type(sheared) is LeesEdwardsBox and type(periodic.start_shear(0.0, 1.0)) is Box
    with pytest.raises(ValueError, match="LeesEdwardsBox"):
        Box((4.0, 4.0), (True, True), shear_rate=0.1)
    # a plain box: images still, nothing slides; the sheared one slides from its start time
    assert periodic.image_offset(3.0) == 0.0 and periodic.skin_slide(2.0) == 0.0
    assert sheared.image_offset(3.0) == pytest.approx(0.1 * 4.0 * 2.0)
    assert sheared.skin_slide(2.0) == pytest.approx(0.5 * 0.1 * 4.0 * 2.0)
    # a particle through the top comes back through the bottom, shifted and slowed by the images
    x, v = np.array([[1.0, 4.25]]), np.array([[0.0, 1.0]])
    assert sheared.wrap(x, v, time=3.0)
    assert x[0, 1] == pytest.approx(0.25) and x[0, 0] == pytest.approx(1.0 - 0.8) and v[0, 0] == pytest.approx(-0.4)
    assert len(periodic.ghost_images(x, 3.0, 0.5)) == 1 and len(sheared.ghost_images(x, 3.0, 0.5)) == 3


def test_the_boundary_that_drives_the_shear_gives_the_layer(tmp_path):
    walled = Simulation(refdem.load_scene(small_walls_scene(tmp_path)))
    layers = [b.sheared_layer(walled.state, None) for b in walled.boundaries]
    assert layers[1] is None and layers[0].pressure == "normal_stress_top" and layers[0].bulk_margin == 3.0
    assert layers[0].y_high - layers[0].y_low == walled.walls.gap and "shear_stress_wall" in layers[0].observables
    le = Simulation(refdem.load_scene(lees_edwards_scene(tmp_path)))
    (layer,) = [b.sheared_layer(le.state, 0.0) for b in le.boundaries]
    assert (layer.y_low, layer.y_high, layer.shear_stress) == (0.0, le.box.size[1], "shear_stress_virial")
    assert set(layer.observables) == {"image_offset"}
    observed = le.observables()
    assert observed["image_offset"] == le.box.image_offset(le.state.time) and "shear_stress_wall" not in observed
    assert "shear_stress_wall" in walled.observables() and "image_offset" not in walled.observables()


def test_a_distributed_run_is_a_plain_simulation_with_another_decomposition(tmp_path):
    MPI = pytest.importorskip("mpi4py.MPI")
    from parallel import SlabDecomposition, distribute

    scene = refdem.load_scene(small_walls_scene(tmp_path))
    composed = Simulation(scene, decomposition=SlabDecomposition(MPI.COMM_SELF))
    later = distribute(MPI.COMM_SELF, Simulation(scene))
    serial = Simulation(scene)
    assert type(composed) is Simulation and type(later) is Simulation
    assert isinstance(composed.decomposition, SlabDecomposition) and serial.decomposition is SERIAL
    for _ in range(30):
        for sim in (composed, later, serial):
            sim.step()
    for sim in (composed, later):
        view = sim.decomposition.gather(sim)
        assert view.state.position.tobytes() == serial.state.position.tobytes()
        assert sim.decomposition.stats(sim)["owned"] == scene.n


# --- the layers of the package -------------------------------------------------------------

#: what each subpackage may import (besides itself, refdem.errors and third-party modules):
#: the engine knows no files, io knows no analysis, the analysis runs no simulation.
LAYERS = {
    "engine": set(),
    "io": {"engine"},
    "analysis": {"engine", "io"},
    "study": {"engine", "io", "analysis", "cli"},
    "cli": {"engine", "io", "analysis", "study"},
}


def refdem_imports(path):
    """(line, module) of every ``refdem`` module that the file at ``path`` imports, at any depth
    (imports inside functions included), relative imports resolved."""
    import ast

    package = path.relative_to(Path(refdem.__file__).parent.parent).with_suffix("").parts
    if package[-1] == "__init__":
        package = package + ("",)
    tree = ast.parse(path.read_text())
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = list(package[:-node.level])
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            names = [module] + [f"{module}.{a.name}" for a in node.names]
            found += [(node.lineno, m) for m in names if m.startswith("refdem")]
        elif isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names if a.name.startswith("refdem")]
    return found


def layer_of(module):
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in LAYERS else None


def test_every_subpackage_imports_only_the_layers_below_it():
    root = Path(refdem.__file__).parent
    wrong = []
    for layer, allowed in LAYERS.items():
        for path in sorted((root / layer).rglob("*.py")):
            for line, module in refdem_imports(path):
                other = layer_of(module)
                if other is not None and other != layer and other not in allowed:
                    wrong.append(f"{path.relative_to(root)}:{line} imports {module}")
    assert not wrong, "\n".join(wrong)
    assert len(list((root / "engine").rglob("*.py"))) >= 14


def test_no_module_is_left_flat_beside_the_subpackages():
    root = Path(refdem.__file__).parent
    assert sorted(p.name for p in root.glob("*.py")) == ["__init__.py", "__main__.py", "errors.py"]


def test_parallel_imports_only_public_names_of_refdem():
    root = Path(refdem.__file__).parent.parent / "parallel"
    private = [f"{path.name}:{line} {module}" for path in sorted(root.glob("*.py"))
               for line, module in refdem_imports(path) if module.rsplit(".", 1)[-1].startswith("_")]
    assert not private, "\n".join(private)


def printed_by_a_new_process(body, timeout=120):
    """What ``body`` (Python lines) prints in a new interpreter, split into words; ``body`` may
    call ``loaded()``: (numba imported, scipy.spatial imported)."""
    import subprocess
    import sys

    code = "import sys, refdem\nloaded = lambda: ('numba' in sys.modules, 'scipy.spatial' in sys.modules)\n" + body
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                          timeout=timeout).stdout.split()


def test_the_reference_engine_imports_neither_numba_nor_the_tree_until_it_needs_them():
    """The default scene is generated (random sequential addition on a numpy grid): loading it
    imports no pair-search library; the reference engine's first rebuild imports the tree."""
    lines = printed_by_a_new_process("scene = refdem.default_scene()\n"
                                     "print(loaded())\n"
                                     "sim = refdem.Simulation(scene)\n"
                                     "sim.step()\n"
                                     "print(loaded())\n")
    assert lines == ["(False,", "False)", "(False,", "True)"]


def test_reading_a_scene_with_listed_particles_imports_no_pair_search_library(tmp_path):
    """The overlap check of listed particles is numpy (engine.neighbours.pairs_closer_than): a
    scene loads without scipy.spatial or numba, and the compiled engine then runs without
    scipy.spatial at all (its pair search is the numba cell list)."""
    scene = small_walls_scene(tmp_path)
    lines = printed_by_a_new_process(
        f"scene = refdem.load_scene({str(scene)!r})\n"
        "print(loaded())\n"
        "sim = refdem.Simulation(scene, engine='auto')\n"
        "sim.step()\n"
        "print(sim.engine == 'compiled' and loaded() == (True, False) or sim.engine == 'reference')\n", timeout=300)
    assert lines == ["(False,", "False)", "True"]
