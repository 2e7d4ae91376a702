"""The docs stay true: the examples of docs/api.md run, the scene keys and the trajectory
layout documented in docs/scenes.md and docs/trajectory.md match the code and a real file."""

import doctest
import re
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from refdem.cli.main import main
from refdem.io.scene import SCHEMA

DOCS = Path(__file__).resolve().parents[1] / "docs"
BENCH = Path(__file__).resolve().parents[1] / "bench"

#: sections described in docs/shear_cell.md (written separately) rather than docs/scenes.md
SHEAR_CELL_SECTIONS = {"walls", "shear", "prepare"}


def python_blocks(path):
    """The ```python fenced blocks of a markdown file, in order."""
    return re.findall(r"^```python\n(.*?)^```", path.read_text(), flags=re.S | re.M)


# --------------------------------------------------------------------------- docs/api.md
def test_api_examples_run(tmp_path, monkeypatch):
    blocks = python_blocks(DOCS / "api.md")
    assert blocks, "docs/api.md has no ```python blocks"
    for k, block in enumerate(blocks):
        assert ">>>" in block, f"block {k + 1} of docs/api.md is not a doctest session"
    monkeypatch.chdir(tmp_path)  # the examples write files
    parser = doctest.DocTestParser()
    test = parser.get_doctest("\n".join(blocks), {"__name__": "docs_api"}, "docs/api.md", str(DOCS / "api.md"), 0)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    out = []
    runner.run(test, out=out.append)
    assert runner.failures == 0, "docs/api.md examples failed:\n" + "".join(out)
    assert runner.tries > 20


# --------------------------------------------------------------------------- docs/scenes.md
def documented_keys(text):
    """Keys named in backticks (`key`) or written as an assignment (key = ...)."""
    return set(re.findall(r"`([a-z_]+)`", text)) | set(re.findall(r"\b([a-z_]+) = ", text))


def test_every_scene_key_is_documented():
    scenes = (DOCS / "scenes.md").read_text()
    shear_cell = DOCS / "shear_cell.md"
    extra = shear_cell.read_text() if shear_cell.exists() else None
    missing = []
    for section, keys in SCHEMA.items():
        if section in SHEAR_CELL_SECTIONS:
            if extra is None:
                continue  # docs/shear_cell.md not written yet
            text = scenes + extra
        else:
            text = scenes
        if section and f"[{section}]" not in text:
            missing.append(f"[{section}]")
        missing += [f"[{section}].{key}" if section else key for key in sorted(keys) if key not in documented_keys(text)]
    assert not missing, f"scene keys not documented in docs/scenes.md (or docs/shear_cell.md): {missing}"


def test_scene_examples_are_valid():
    import warnings

    import refdem

    blocks = re.findall(r"^```toml\n(.*?)^```", (DOCS / "scenes.md").read_text(), flags=re.S | re.M)
    assert blocks
    for text in blocks:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # an example must not even warn
            refdem.scene_from_text(text)


# --------------------------------------------------------------------------- docs/trajectory.md
SCENE = """
name = "docs-check"
[domain]
size = [12.0, 12.0]
[particles]
count = 60
size_ratio = 1.4
speed = 1.0
seed = 3
[contact]
kn = 5000.0
restitution = 0.7
friction = 0.5
[time]
dt_over_tc = 0.02
steps = 120
[output]
every = 40
observe_every = 20
"""


def layout_rows():
    """(path, attribute or None, shape text, dtype text) of the table in docs/trajectory.md section 1."""
    text = (DOCS / "trajectory.md").read_text()
    section = text.split("## 1. Layout", 1)[1].split("\n## ", 1)[0]
    rows = []
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) < 4 or not cells[0].startswith("`/"):
            continue
        path = cells[0].strip("`")
        attr = None
        if "@" in path:
            path, attr = path.split("@")
        rows.append((path or "/", attr, cells[1], cells[2]))
    return rows


def dtype_matches(value, dtype_text):
    kind = np.asarray(value).dtype
    if dtype_text == "string":
        return isinstance(value, str) or kind.kind in "OUS"
    if dtype_text == "bool":
        return kind == np.bool_
    return kind == np.dtype(dtype_text)


def shape_matches(shape, shape_text, sizes):
    alternatives = [s.strip() for s in shape_text.split(" or ")]
    for alternative in alternatives:
        dims = [d.strip() for d in alternative.strip("()").split(",") if d.strip()]
        if len(dims) != len(shape):
            continue
        if all((int(d) if d.isdigit() else sizes[d]) == got for d, got in zip(dims, shape)):
            return True
    return False


@pytest.fixture(scope="module")
def trajectory(tmp_path_factory):
    folder = tmp_path_factory.mktemp("docs")
    scene = folder / "scene.toml"
    scene.write_text(SCENE)
    out = folder / "out.h5"
    assert main(["run", str(scene), "-o", str(out), "--quiet"]) == 0
    return out


def test_trajectory_layout_table_matches_a_real_file(trajectory):
    rows = layout_rows()
    assert len(rows) > 40
    with h5py.File(trajectory, "r") as f:
        frames = int(f.attrs["frames"])
        sizes = {"F": frames, "F+1": frames + 1, "O": int(f.attrs["observable_rows"]),
                 "N": f["particles/all/id"].shape[0], "C": int(f["contacts/offset"][frames]),
                 "M": f["restart/contact_i"].shape[0]}
        assert sizes["O"] > sizes["F"]  # observe_every < every in this scene
        problems = []
        for path, attr, shape, dtype in rows:
            names = [path.replace("<name>", name) for name in f["observables"]] if "<name>" in path else [path]
            for name in names:
                if name not in f:
                    problems.append(f"{name} missing")
                    continue
                obj = f[name]
                if attr is not None:
                    if attr not in obj.attrs:
                        problems.append(f"{name}@{attr} missing")
                        continue
                    value = obj.attrs[attr]
                    got_shape = np.shape(value)
                else:
                    if not isinstance(obj, h5py.Dataset):
                        problems.append(f"{name} is not a dataset")
                        continue
                    value = obj[()] if obj.shape == () else obj[:0]
                    got_shape = obj.shape
                if not shape_matches(got_shape, shape, sizes):
                    problems.append(f"{name}{'@' + attr if attr else ''}: shape {got_shape}, documented {shape}")
                if not dtype_matches(value, dtype):
                    problems.append(f"{name}{'@' + attr if attr else ''}: dtype {np.asarray(value).dtype}, documented {dtype}")
    assert not problems, problems


def test_every_dataset_of_a_file_is_documented(trajectory):
    rows = layout_rows()
    documented = {path for path, _, _, _ in rows}
    text = (DOCS / "trajectory.md").read_text()
    observables = text.split("## 3. Observables", 1)[1].split("\n## ", 1)[0]
    missing = []
    with h5py.File(trajectory, "r") as f:
        def visit(name, obj):
            path = "/" + name
            if not isinstance(obj, h5py.Dataset):
                return
            if path.startswith("/observables/"):
                observable = path.split("/")[2]
                if f"`{observable}`" not in observables:
                    missing.append(f"observable {observable}")
                return
            if path.startswith("/restart/contact_") or path.startswith("/restart/wall_"):
                return  # described by pattern
            if path not in documented:
                missing.append(path)
        f.visititems(visit)
        for attr in f.attrs:
            if f"/@{attr}" not in text:
                missing.append(f"/@{attr}")
    assert not missing, f"not documented in docs/trajectory.md: {missing}"


def test_contact_columns_are_documented():
    from refdem.io.h5md import CONTACT_COLUMNS

    text = (DOCS / "trajectory.md").read_text().split("## 2. The contact table", 1)[1].split("\n## ", 1)[0]
    assert [c for c in CONTACT_COLUMNS if f"`{c}`" not in text] == []


# --------------------------------------------------------------------------- benchmark commands
def test_documented_bench_commands_exist():
    sys.path.insert(0, str(BENCH))
    try:
        import bench_core
    finally:
        sys.path.remove(str(BENCH))
    parser_choices = set(re.findall(r'^    p = sub.add_parser\("(\w+)"', (BENCH / "bench_core.py").read_text(), re.M))
    parser_choices |= set(re.findall(r'\("(\w+)", cmd_\w+, "', (BENCH / "bench_core.py").read_text()))
    assert {"collisions", "energy", "throughput"} <= parser_choices
    used = set()
    for page in ("physics.md", "performance.md"):
        path = DOCS / page
        if path.exists():
            used |= set(re.findall(r"bench/bench_core\.py (\w+)", path.read_text()))
    assert used and used <= parser_choices, used - parser_choices
    assert callable(bench_core.main)
