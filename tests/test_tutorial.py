"""The tutorial (docs/tutorial.md) runs: every step script executes, checks its own numbers
(restitution, by-hand cascade == solver, the fit of a known law) and writes its figure.

The scripts are plain Python in jupytext's percent format (``# %%`` cells), so they also open
as notebooks (``jupytext --to ipynb``) where jupytext is installed. Steps 2-5 share one small
sheared box (run once, about 10 s), so they are marked slow.
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("matplotlib")

TUTORIAL = Path(__file__).resolve().parents[1] / "docs" / "tutorial"
ROOT = TUTORIAL.parents[1]
STEPS = {
    "01_binary_collision.py": ("01_collision.png", "restitution asked 0.7, measured 0.700"),
    "02_small_box.py": ("02_network.png", "mean contacts per free disk"),
    "03_fragile_cluster.py": ("03_fragile.png", "by hand == solver"),
    "04_power_law.py": ("04_powerlaw.png", "drawn with alpha = 2.5: fitted"),
    "05_stick_slip.py": ("05_stickslip.png", "slip events"),
}


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    return tmp_path_factory.mktemp("tutorial")


def _run(script, out):
    env = dict(os.environ, REFDEM_TUTORIAL_OUT=str(out), PYTHONPATH=os.pathsep.join(
        [str(ROOT)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]))
    proc = subprocess.run([sys.executable, str(TUTORIAL / script)], cwd=out, env=env, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout


@pytest.mark.parametrize("script", [
    pytest.param(name, marks=[] if name.startswith("01") else [pytest.mark.slow]) for name in STEPS])
def test_tutorial_step_runs(script, out):
    figure, expected = STEPS[script]
    stdout = _run(script, out)
    assert expected in stdout
    assert (out / figure).stat().st_size > 1000


def test_every_step_is_in_the_tutorial_page():
    page = (ROOT / "docs" / "tutorial.md").read_text()
    for script, (figure, _) in STEPS.items():
        assert f"docs/tutorial/{script}" in page and f"tutorial/figures/{figure}" in page
        assert "# %%" in (TUTORIAL / script).read_text()


def test_steps_open_as_notebooks(tmp_path):
    jupytext = pytest.importorskip("jupytext")
    for script in STEPS:
        notebook = jupytext.read(TUTORIAL / script)
        assert sum(cell.cell_type == "markdown" for cell in notebook.cells) >= 1
