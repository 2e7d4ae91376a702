"""The docs site builds with warnings as errors (``mkdocs build --strict``, as .ci/run does)."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_docs_site_builds_strict(tmp_path):
    pytest.importorskip("mkdocs")
    pytest.importorskip("mkdocstrings")
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    site = tmp_path / "site"
    for page in ("index.html", "tutorial.html", "interop.html", "animate.html", "reference/compare.html"):
        assert (site / page).exists(), page
    assert "block_permutation_ks" in (site / "reference" / "compare.html").read_text()
    assert (site / "tutorial" / "figures" / "01_collision.png").exists()
    shutil.rmtree(site)
