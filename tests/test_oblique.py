"""``refdem bench accuracy --oblique`` (docs/accuracy.md section G): the quick command and its
JSON, the no-slip reference (an ODE of refdem's continuous model, checked against the closed
form it tends to), convergence of the no-slip case to it, determinism."""

import json
import math

import numpy as np
import pytest

from bench.accuracy import QUANTITIES, REGIMES, rebound_error, worst
from bench.collisions import frozen_arm_rebound, oblique_collide, sticking_reference
from bench.peer import needed_ratio, peer_numbers, steps_for_error
from bench.report import fit_slope
from refdem.cli.main import main

RESOLVED = {"scheme": "resolved"}


def test_quick_command_writes_the_keys(tmp_path, capsys):
    out = tmp_path / "oblique.json"
    assert main(["bench", "accuracy", "--oblique", "--quick", "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["command"] == "refdem bench accuracy --quick --oblique" and r["quick"]
    assert r["schemes"] == ["resolved", "plain/predicted", "plain/half-step"]
    g = r["oblique"]
    assert {"setup", "cases", "schemes", "reference_check", "no_slip"} <= set(g)
    assert g["setup"]["ratios"] == [10, 20] and g["setup"]["reference_scheme"] == "resolved"
    for case in g["cases"]:
        assert case["regime"] in REGIMES and 0 <= case["sliding_fraction"] <= 1
        assert set(case["reference"]) == {"e_n", "e_t", "omega"}
    for label in r["schemes"]:
        s = g["schemes"][label]
        assert [x["tc_over_dt"] for x in s["sweep"]] == [10, 20]
        for x in s["sweep"]:
            assert x["cpu_per_collision_s"] > 0
            assert set(x["worst"]) == {"all", *REGIMES}
            assert all(0 < x["worst"]["all"][q] < 0.2 for q, _, _ in QUANTITIES)
        assert all(math.isfinite(s["orders"]["all"][q]) for q, _, _ in QUANTITIES)
        assert len(s["runs"]) == len(g["cases"]) and len(s["runs"][0]["sweep"][0]["phases"]) == 2
        ns = g["no_slip"]["schemes"][label]
        assert [x["tc_over_dt"] for x in ns["sweep"]] == [10, 20] and set(ns["orders"]) == {"e_n", "e_t", "omega"}
    assert g["no_slip"]["friction"] == 1e6 and len(g["no_slip"]["cases"]) == 2
    check_equal_accuracy(g["equal_accuracy"], g["schemes"])
    text = capsys.readouterr().out
    assert "G. oblique frictional impacts" in text and "| scheme | t_c/dt | regime |" in text
    assert "equal accuracy, oblique impacts" in text and "| target | scheme | force functions |" in text


def check_equal_accuracy(eq, schemes):
    """The equal-accuracy block of the quick scan: each t_c/dt is the log-log interpolation of the
    scheme's own sweep, the binding one the larger of e_t and omega', the times (t_c/dt) / rate,
    the peer's t_c/dt that of plain/half-step at the peer's rate; the resolved scheme needs fewer
    steps than the peer's scheme and fewer at 5e-3 than at 1e-3."""
    peer = peer_numbers()
    assert eq["targets"] == [5e-3, 1e-3] and eq["peer_scheme"] == "plain/half-step" and eq["n"] == 1000
    assert eq["peer_particle_steps_per_s"] == max(peer["particle_steps_per_s"].values())
    for entry in eq["by_target"]:
        target = entry["target_error"]
        for label, s in entry["schemes"].items():
            sweep = schemes[label]["sweep"]
            for q in ("e_t", "omega"):
                errors = [x["worst"]["all"][q] for x in sweep]
                assert s["tc_over_dt"][q] == steps_for_error([10, 20], errors, target)
                assert s["extrapolated"][q] == (min(errors) > target)
            assert s["binding_tc_over_dt"] == max(s["tc_over_dt"].values())
            for engine, e in s["engines"].items():
                assert e["particle_steps_per_s"] > 1e4
                assert e["us_per_particle_tc"] == pytest.approx(1e6 * s["binding_tc_over_dt"] / e["particle_steps_per_s"],
                                                                rel=1e-12)
                assert e["peer_time_over_this"] == pytest.approx(entry["peer"]["us_per_particle_tc"]
                                                                 / e["us_per_particle_tc"], rel=1e-12)
        half = entry["schemes"]["plain/half-step"]
        assert entry["peer"]["tc_over_dt"] == half["binding_tc_over_dt"]
        assert all(e["peer_scheme_time_over_this"] == 1.0 for e in half["engines"].values())
        assert entry["schemes"]["resolved"]["binding_tc_over_dt"] < half["binding_tc_over_dt"]
    coarse, fine = (entry["schemes"]["resolved"]["binding_tc_over_dt"] for entry in eq["by_target"])
    assert coarse < fine


def test_needed_ratio_interpolates_log_log():
    """An error C (t_c/dt)^-2: the target's t_c/dt exactly, inside the sweep and beyond it (flagged)."""
    sweep = [{"tc_over_dt": r, "worst": {"all": {"e_t": 4.0 / r**2, "omega": 1.0 / r}}} for r in (10, 20, 50)]
    ratio, extrapolated = needed_ratio(sweep, "e_t", 4.0 / 30**2)
    assert ratio == pytest.approx(30, rel=1e-12) and not extrapolated
    ratio, extrapolated = needed_ratio(sweep, "omega", 1e-3)
    assert ratio == pytest.approx(1000, rel=1e-12) and extrapolated


def test_ode_reference_is_converged_and_tends_to_the_closed_form():
    """The no-slip ODE at rtol 1e-12 against 1e-10; at a tiny angle e_n is the head-on e; for
    kn -> infinity it tends to the frozen-arm oscillator as 1/sqrt(kn) (overlap/R and the turn
    of the normal both scale as t_c)."""
    for vertex in (True, False):
        fine, coarse = sticking_reference(0.5, 45, vertex=vertex), sticking_reference(0.5, 45, rtol=1e-10, vertex=vertex)
        assert np.allclose(fine, coarse, rtol=1e-9, atol=0)
        assert sticking_reference(0.5, 1e-3, vertex=vertex)[0] == pytest.approx(0.5, abs=1e-9)
        gaps = [np.abs(np.subtract(sticking_reference(0.9, 30, kn=kn, vertex=vertex),
                                   frozen_arm_rebound(0.9, 30, kn=kn, vertex=vertex))) for kn in (1e4, 1e6, 1e8)]
        assert np.all(gaps[0] > 0) and np.all(gaps[0] < 1e-2)
        for coarser, finer in zip(gaps, gaps[1:]):
            assert np.allclose(finer / coarser, 0.1, rtol=0.03), (vertex, gaps)
    # the reset at the vertex changes e_t by about 1e-2 (e 0.9, 30 degrees)
    assert abs(frozen_arm_rebound(0.9, 30)[1] - frozen_arm_rebound(0.9, 30, vertex=False)[1]) > 5e-3


def test_no_slip_case_converges_to_the_ode_at_the_observed_order():
    """mu = 1e6 (slides only at the cone's vertex), e 0.5, 45 degrees, t_c/dt 50, 100, 200, worst over
    4 phases: the resolved scheme against the ODE with the reset at the vertex, plain/predicted
    (no vertex event: its steps miss the instant of zero cap) against the uncapped ODE. Measured orders
    (fit over the three): resolved 1.80 in e_n, 2.49 in e_t and omega'; plain/predicted 1.23, 1.13, 1.13."""
    ratios = (50, 100, 200)
    for keys, exact, bounds in (
            (RESOLVED, sticking_reference(0.5, 45), {"e_n": (1.6, 2.3), "e_t": (1.8, 3.0), "omega": (1.8, 3.0)}),
            ("predicted", sticking_reference(0.5, 45, vertex=False),
             {"e_n": (0.9, 1.4), "e_t": (0.9, 1.4), "omega": (0.9, 1.4)})):
        errors = []  # worst over 4 impact phases (at one phase an error can change sign)
        for ratio in ratios:
            collisions = [oblique_collide(0.5, 1e6, 45, ratio, k / 4, keys) for k in range(4)]
            assert all(c.sliding_fraction == 0.0 for c in collisions)
            errors.append(worst([rebound_error((c.e_n, c.e_t, c.omega), exact) for c in collisions]))
        for q, (low, high) in bounds.items():
            values = [e[q] for e in errors]
            assert values[0] > values[1] > values[2] > 0, (keys, q, values)
            assert low < -fit_slope(ratios, values) < high, (keys, q, values)


def test_oblique_collisions_are_deterministic():
    """The same collision twice gives the same bits."""
    first = oblique_collide(0.9, 0.1, 60, 20, 0.375, RESOLVED)
    again = oblique_collide(0.9, 0.1, 60, 20, 0.375, RESOLVED)
    assert first[:5] == again[:5] and 0 < first.sliding_fraction <= 1


@pytest.mark.slow
def test_oblique_collisions_are_the_same_bits_compiled():
    """The compiled engine gives the bits of the reference one (numba's first compilation: ~30 s)."""
    pytest.importorskip("numba")
    for keys in (RESOLVED, "half-step"):
        reference = oblique_collide(0.9, 0.1, 60, 20, 0.375, keys)
        assert oblique_collide(0.9, 0.1, 60, 20, 0.375, keys, engine="compiled")[:5] == reference[:5]


def test_regimes_by_sliding_fraction():
    from bench.accuracy import regime

    assert [regime(f) for f in (0.0, 0.099, 0.1, 0.98, 1.0)] == ["sticking", "sticking", "mixed", "mixed", "sliding"]


def test_lammps_check_skips_cleanly_without_lmp(tmp_path, monkeypatch, capsys):
    from bench.peer import lammps_oblique_check

    empty = tmp_path / "bin"
    empty.mkdir()
    monkeypatch.setenv("PATH", str(empty))
    assert lammps_oblique_check(tmp_path) == {"skipped": "no lmp or lmp_serial on PATH"}
    assert "skipped" in capsys.readouterr().out


def test_lammps_integrates_oblique_impacts_as_plain_half_step(tmp_path):
    """Where LAMMPS is installed: one impact per regime at t_c/50. The normal restitution is the same
    to 1e-5 (the same normal law and Verlet steps; measured 2e-6), the sliding case the same in e_t; the
    peer's e_t and omega' errors lie within a factor 2 of plain/half-step's (measured: the same when
    sliding, 0.67-0.9 of them when the contact sticks)."""
    from bench.peer import PEER_SCHEME, lammps_oblique_check
    from refdem.io.lammps_export import lammps_binary

    if lammps_binary() is None:
        pytest.skip("no lmp or lmp_serial on PATH")
    check = lammps_oblique_check(tmp_path)
    assert set(check["cases"]) == set(REGIMES)
    for name, case in check["cases"].items():
        peer, twin = case["errors"]["lammps"], case["errors"][PEER_SCHEME]
        assert case["lammps"]["e_n"] == pytest.approx(case[PEER_SCHEME]["e_n"], rel=1e-5), name
        for q in ("e_t", "omega"):
            assert 0.5 < peer[q] / twin[q] < 2.0, (name, q, peer, twin)
    sliding = check["cases"]["sliding"]["errors"]
    assert sliding["lammps"]["e_t"] == pytest.approx(sliding[PEER_SCHEME]["e_t"], rel=1e-2)
