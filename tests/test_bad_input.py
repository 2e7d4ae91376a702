"""Every kind of bad input ends with one line naming the problem, exit status 2, no traceback."""

import subprocess
import sys

import pytest

from refdem.cli.main import main

GOOD = {
    "domain": 'size = [10.0, 10.0]\nperiodic = [true, true]',
    "particles": 'position = [[2.0, 2.0], [5.0, 5.0]]\ndiameter = [1.0, 1.0]\ndensity = 1.0',
    "contact": "kn = 1000.0\nrestitution = 0.8\nkt_over_kn = 0.3\nfriction = 0.5",
    "time": "dt_over_tc = 0.02\nsteps = 10",
    "output": "every = 5",
}


def scene_text(**replace):
    sections = dict(GOOD)
    sections.update(replace)
    return "\n".join(f"[{name}]\n{body}" for name, body in sections.items() if body is not None) + "\n"


CASES = {
    "unknown key": (scene_text(contact="kn = 1000.0\nrestitution = 0.8\nkm = 3.0"), "[contact].km"),
    "unknown section": (scene_text() + "[walls]\nx = 1\n", "walls"),
    "wrong type": (scene_text(contact='kn = "stiff"\nrestitution = 0.8'), "[contact].kn"),
    "non-positive diameter": (scene_text(particles="position = [[2.0, 2.0], [5.0, 5.0]]\ndiameter = [1.0, -1.0]"),
                              "[particles].diameter[1]"),
    "zero stiffness": (scene_text(contact="kn = 0.0\nrestitution = 0.8"), "[contact].kn"),
    "stiffness that underflows": (scene_text(contact="kn = 1e-300\nrestitution = 0.8\nkt_over_kn = 1e-300\nfriction = 0.5"),
                                  "no finite nonzero frequency"),
    "negative friction": (scene_text(contact="kn = 10.0\nrestitution = 0.8\nfriction = -1.0"), "[contact].friction"),
    "mismatched lengths": (scene_text(particles="position = [[2.0, 2.0], [5.0, 5.0]]\ndiameter = [1.0, 1.0, 1.0]"),
                           "[particles].diameter has 3 entries"),
    "ragged positions": (scene_text(particles="position = [[2.0, 2.0], [5.0]]\ndiameter = 1.0"),
                         "[particles].position"),
    "nan": (scene_text(particles="position = [[2.0, nan], [5.0, 5.0]]\ndiameter = 1.0"), "not finite"),
    "inf": (scene_text(contact="kn = inf\nrestitution = 0.8"), "[contact].kn must be finite"),
    "outside the box": (scene_text(particles="position = [[2.0, 2.0], [10.5, 5.0]]\ndiameter = 1.0"),
                        "outside the box"),
    "overlapping": (scene_text(particles="position = [[2.0, 2.0], [2.5, 2.0]]\ndiameter = 1.0"),
                    "overlap by 0.5 of the smaller diameter"),
    "restitution and gamma": (scene_text(contact="kn = 10.0\nrestitution = 0.8\ngamma_n = 1.0"),
                              "exactly one of restitution"),
    "restitution above one": (scene_text(contact="kn = 10.0\nrestitution = 1.5"), "[contact].restitution"),
    "dt beyond stability": (scene_text(time="dt = 0.5\nsteps = 10"), "stability limit"),
    "no time step": (scene_text(time="steps = 10"), "exactly one of dt"),
    "bad TOML": ("[domain\nsize = 3", "not valid TOML"),
    "missing section": (scene_text(contact=None), "missing section [contact]"),
    "friction without spring": (scene_text(contact="kn = 10.0\nrestitution = 0.8\nfriction = 0.5\nkt_over_kn = 0.0"),
                                "kt_over_kn must be > 0"),
    "velocity with generated particles": (scene_text(particles="count = 5\nvelocity = [[1.0, 0.0]]"),
                                          "[particles].velocity only applies to listed particles"),
    "periodic box too small": (scene_text(domain="size = [2.5, 10.0]\nperiodic = [true, true]",
                                          particles="position = [[0.5, 2.0], [1.8, 5.0]]\ndiameter = 1.0"),
                               "is too small"),
    "bad scheme": (scene_text(time='dt_over_tc = 0.02\nsteps = 10\ndashpot_velocity = "full"'),
                   "[time].dashpot_velocity"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_scene_one_line_exit_2(case, tmp_path, capsys):
    text, expected = CASES[case]
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert main(["run", str(path), "-o", str(tmp_path / "out.h5"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("refdem: error: ") and err.count("\n") == 1, err
    assert expected in err, err
    assert not (tmp_path / "out.h5").exists()  # nothing is written for a scene that does not validate


def test_good_scene_runs(tmp_path):
    path = tmp_path / "good.toml"
    path.write_text(scene_text())
    assert main(["run", str(path), "-o", str(tmp_path / "out.h5"), "--quiet"]) == 0


@pytest.mark.parametrize("option", [["--engine", "compiled"], ["--compiled"]])
def test_compiled_engine_without_numba_one_line(option, tmp_path, capsys, monkeypatch):
    from refdem.engine import compiled

    monkeypatch.setattr(compiled, "available", lambda: False)
    path = tmp_path / "good.toml"
    path.write_text(scene_text())
    assert main(["run", str(path), "-o", str(tmp_path / "out.h5"), "--quiet", *option]) == 2
    err = capsys.readouterr().err
    assert err.startswith("refdem: error: the compiled engine needs numba") and err.count("\n") == 1, err
    assert not (tmp_path / "out.h5").exists()


def test_large_step_warns(tmp_path, capsys):
    path = tmp_path / "coarse.toml"
    path.write_text(scene_text(time="dt_over_tc = 0.2\nsteps = 10"))
    assert main(["run", str(path), "-o", str(tmp_path / "out.h5"), "--quiet"]) == 0
    assert "refdem: warning:" in capsys.readouterr().err


@pytest.mark.parametrize("argv, expected", [
    (["run", "missing.toml"], "cannot read scene file"),
    (["info", "missing.h5"], "no such file"),
    (["run", "--steps", "-3"], "--steps must be >= 0"),
    (["run", "--steps", "many"], "invalid int value"),
    (["frobnicate"], "invalid choice"),
    (["run", "--engine", "numba"], "argument --engine: invalid choice: 'numba'"),
])
def test_bad_arguments_subprocess(argv, expected, tmp_path):
    """Through the real entry point: no traceback, one line, exit 2."""
    proc = subprocess.run([sys.executable, "-m", "refdem", *argv], capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert expected in proc.stderr
    assert proc.stderr.strip().splitlines()[-1].startswith("refdem: error:")


def test_info_on_a_non_trajectory(tmp_path, capsys):
    import h5py

    path = tmp_path / "other.h5"
    with h5py.File(path, "w") as f:
        f["x"] = [1, 2, 3]
    assert main(["info", str(path)]) == 2
    assert "is not a refdem trajectory" in capsys.readouterr().err


def test_scene_name_survives_validation(tmp_path):
    path = tmp_path / "named.toml"
    path.write_text('name = "my-scene"\n' + scene_text())
    import refdem

    assert refdem.load_scene(path).name == "my-scene"


def test_step_beyond_the_damped_limit_one_line(tmp_path, capsys):
    """Strong damping lowers the stability limit below 2/omega: e = 0.05 (damping ratio c = 0.69) with the
    default predicted dashpot velocity is stable only for omega_0 dt < 0.648, i.e. dt < 0.149 t_c."""
    path = tmp_path / "damped.toml"
    path.write_text(scene_text(contact="kn = 1000.0\nrestitution = 0.05", time="dt_over_tc = 0.155\nsteps = 10"))
    assert main(["run", str(path), "-o", str(tmp_path / "out.h5"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("refdem: error: [time].dt_over_tc: ") and err.count("\n") == 1, err
    assert "stability limit" in err and "damping ratio c = 0.69" in err and "predicted dashpot velocity" in err
    assert not (tmp_path / "out.h5").exists()
    path.write_text(scene_text(contact="kn = 1000.0\nrestitution = 0.05", time="dt_over_tc = 0.145\nsteps = 10"))
    assert main(["run", str(path), "-o", str(tmp_path / "out.h5"), "--quiet"]) == 0


def test_the_command_ends_after_its_exit_handlers_and_with_its_output_flushed(tmp_path):
    """``refdem`` (refdem.cli.main.entry) ends its process without the interpreter's module teardown:
    the exit status is main's, the exit handlers have run and what they print (buffered, into a
    pipe) comes out."""
    code = ("import atexit; atexit.register(lambda: print('the exit handler ran')); "
            "from refdem.cli.main import entry; entry(['run', 'missing.toml', '-o', 'out.h5'])")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stdout == "the exit handler ran\n"
    assert proc.stderr.startswith("refdem: error: ") and proc.stderr.count("\n") == 1
    assert not (tmp_path / "out.h5").exists()
