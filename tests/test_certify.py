"""The worst-case certificate: hit-and-run, the feasible set, the scenario bound, the search, the CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from cmdlib.analysis import certify as cert
from cmdlib.analysis.certify import chord, hit_and_run, lag_autocorrelation
from cmdlib.cli import certify as cli_certify
from cmdlib.cli.common import ArgumentParser, CLIError
from cmdlib.controller import design_controller
from cmdlib.model import STATE_NAMES
from cmdlib.sets import Polytope


@pytest.fixture(scope="module")
def fs10():
    return cert.feasible_set(design_controller(cert.certificate_settings(10)))


@pytest.fixture(scope="module")
def samples10(fs10):
    return hit_and_run(fs10.poly, 128, seed=3, chains=32, thin=5, burn_in=400)


# ------------------------------------------------------------------ hit-and-run
def test_chord_of_a_box():
    lo, hi = chord(np.array([[1.0, 3.0]]), np.array([[2.0, -1.0]]))   # rows x <= 1 (slack 1), -x <= 3
    assert lo[0] == pytest.approx(-3.0) and hi[0] == pytest.approx(0.5)


def test_hit_and_run_covers_a_box_uniformly():
    box = Polytope.from_box([-1.0, 0.0], [1.0, 4.0])
    s = hit_and_run(box, 4000, seed=1, chains=40, thin=3, burn_in=50)
    pts = s.points
    assert pts.shape == (4000, 2)
    assert box.contains(pts).all()
    assert np.allclose(pts.mean(axis=0), [0.0, 2.0], atol=0.08)
    # uniform on [a, b]: standard deviation (b - a) / sqrt(12)
    assert np.allclose(pts.std(axis=0), [2 / math.sqrt(12), 4 / math.sqrt(12)], rtol=0.06)
    # every quarter of the box is visited about equally
    q = (pts[:, 0] > 0).astype(int) * 2 + (pts[:, 1] > 2).astype(int)
    assert np.allclose(np.bincount(q, minlength=4) / pts.shape[0], 0.25, atol=0.04)


def test_hit_and_run_is_seeded():
    tri = Polytope(np.array([[-1.0, 0.0], [0.0, -1.0], [1.0, 1.0]]), np.array([0.0, 0.0, 1.0]))
    a = hit_and_run(tri, 50, seed=7, chains=5, thin=2, burn_in=20)
    b = hit_and_run(tri, 50, seed=7, chains=5, thin=2, burn_in=20)
    c = hit_and_run(tri, 50, seed=8, chains=5, thin=2, burn_in=20)
    assert np.array_equal(a.points, b.points)
    assert not np.array_equal(a.points, c.points)
    assert tri.contains(a.points).all()


def test_hit_and_run_rejects_bad_input():
    box = Polytope.from_box([0.0], [1.0])
    with pytest.raises(ValueError, match="thin"):
        hit_and_run(box, 10, thin=0)
    with pytest.raises(ValueError, match="burn_in"):
        hit_and_run(box, 10, burn_in=-1)
    flat = Polytope(np.array([[1.0], [-1.0]]), np.array([0.0, 0.0]))     # the point {0}: no interior
    with pytest.raises(ValueError, match="interior"):
        hit_and_run(flat, 10)


def test_lag_autocorrelation_sees_a_random_walk():
    rng = np.random.default_rng(0)
    walk = np.cumsum(rng.standard_normal(400))
    noise = rng.standard_normal(400)
    chain = np.zeros(400, dtype=int)
    assert lag_autocorrelation(walk, chain) > 0.9
    assert abs(lag_autocorrelation(noise, chain)) < 0.15


# ------------------------------------------------------------------ the feasible set
def test_state_box_is_the_expected_violation_set():
    box = cert.state_box()
    assert set(box) == set(STATE_NAMES)
    assert box["v_y"] == 3.0 and box["theta_p"] == 0.4 and box["x"] == cert.POSE_BOX
    assert cert.state_box(2.0)["v_y"] == 6.0 and cert.state_box(2.0)["y"] == cert.POSE_BOX
    with pytest.raises(ValueError, match="box_scale"):
        cert.state_box(0.0)


def test_samples_are_in_the_box_and_qp_feasible(fs10, samples10):
    assert fs10.poly.contains(samples10.points, tol=1e-7).all()
    Z = samples10.points[:, :fs10.n_z]
    assert np.all(Z >= fs10.z_lower - 1e-9) and np.all(Z <= fs10.z_upper + 1e-9)
    probe = cert.StepProbe(fs10)
    for z in Z[::4]:
        res = probe.cold(z)
        assert res.success and not res.used_safe_action, res.status


def test_cold_and_warm_counts_are_reproducible(fs10, samples10):
    Z = samples10.points[:20, :fs10.n_z]
    a = cert.evaluate(cert.StepProbe(fs10), Z)
    b = cert.evaluate(cert.StepProbe(fs10), Z)
    assert np.array_equal(a.iterations, b.iterations) and a.iterations.shape == (2, 20)
    assert a.ok.all()
    # a warm start from the previous working set needs fewer iterations than a cold one on average
    assert a.iterations[1].mean() < a.iterations[0].mean()


def test_calibration_replays_the_cold_and_warm_steps_of_the_probe(fs10, samples10):
    """The timed replay (timing.replay, a reset before each cold step) solves the probe's very QPs."""
    probe = cert.StepProbe(fs10)
    Z = samples10.points[:12, :fs10.n_z]
    cal = cert.per_iteration_cost(probe, Z, repeats=2)
    expected = [(res.iterations, start) for z in Z for res, start in zip(probe.pair(z), ("cold", "warm"))
                if res.success and not res.in_mas]
    assert list(zip(cal["iterations"].tolist(), cal["start"].tolist())) == expected
    assert cal["n_points"] == len(expected) and cal["repeats"] == 2
    assert np.all(cal["min_ms"] <= cal["median_ms"]) and cal["per_iteration_ms"] > 0


# ------------------------------------------------------------------ scenario bound
@pytest.mark.parametrize("eps, beta", [(1e-2, 1e-6), (1.38e-4, 1e-6), (0.05, 0.01), (1e-3, 1e-9)])
def test_scenario_sample_size_against_the_exact_probability(eps, beta):
    n = cert.scenario_sample_size(eps, beta)
    assert n == math.ceil(math.log(1 / beta) / eps)
    # P(all N samples fall below the (1 - eps)-quantile) = (1 - eps)^N must be <= beta
    assert (1 - eps) ** n <= beta
    # and the smallest such N (exact) is not far below the formula's
    exact = math.ceil(math.log(beta) / math.log1p(-eps))
    assert exact <= n <= exact * (1 + eps) + 1
    assert cert.scenario_epsilon(n, beta) <= eps


def test_effective_sample_size_shrinks_with_correlation():
    assert cert.effective_sample_size(1000, 0.0) == 1000
    assert cert.effective_sample_size(1000, float("nan")) == 1000
    assert cert.effective_sample_size(1000, 0.5) == pytest.approx(1000 / 3)
    assert cert.effective_sample_size(1000, 0.9) < cert.effective_sample_size(1000, 0.5)
    rep = {"cold": {"lag1_autocorrelation": 0.5}, "warm": {"lag1_autocorrelation": 0.2},
           "sampling": {"n_samples": 1000}, "scenario": {"beta": 1e-6}}
    assert cert.effective_epsilon(rep) == pytest.approx(3 * math.log(1e6) / 1000)


def test_scenario_epsilon_checks_its_input():
    assert cert.scenario_epsilon(100_000) == pytest.approx(math.log(1e6) / 1e5)
    with pytest.raises(ValueError, match="beta"):
        cert.scenario_epsilon(10, 1.5)
    with pytest.raises(ValueError, match="epsilon"):
        cert.scenario_sample_size(0.0)


# ------------------------------------------------------------------ adversarial search
def test_adversarial_search_never_lowers_the_worst(fs10, samples10):
    probe = cert.StepProbe(fs10)
    Z = samples10.points[:, :fs10.n_z]
    counts = cert.evaluate(probe, Z)
    starts = Z[np.argsort(-counts.iterations[0])[:2]]
    out = cert.adversarial_search(probe, starts, "cold", steps=8, seed=0)
    assert out["start_worst"] == counts.iterations[0].max()
    assert out["found_worst"] >= out["start_worst"]
    assert all(p["found"] >= p["start"] for p in out["per_start"])
    assert probe.cold(out["z"]).iterations == out["found_worst"]
    assert np.all(out["z"] >= fs10.z_lower) and np.all(out["z"] <= fs10.z_upper)
    warm = cert.adversarial_search(probe, starts[:1], "warm", steps=4, seed=0)
    assert warm["found_worst"] >= warm["start_worst"] >= 0


# ------------------------------------------------------------------ command line
def _run(argv):
    parser = ArgumentParser(prog="cmdlib")
    cli_certify.add_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return args.func(args)


def test_cli_writes_the_documented_json(tmp_path, capsys):
    out = tmp_path / "c.json"
    code = _run(["certify", "--nc", "5", "--samples", "200", "--seed", "1", "--thin", "5", "--chains", "16",
                 "--json", str(out), "--search-starts", "1", "--search-steps", "3"])
    assert code == 0
    text = capsys.readouterr().out
    assert "worst cold it" in text and "epsilon (ESS)" in text
    rep = json.loads(out.read_text())
    for key in ("n_c", "settings", "sampling", "cold", "warm", "scenario", "adversarial", "timing", "calibration",
                "bound", "worst_points", "worst_z", "machine", "wall_time_s", "created"):
        assert key in rep, key
    assert rep["n_c"] == 5 and rep["sampling"]["n_samples"] == 200 and rep["sampling"]["seed"] == 1
    assert rep["scenario"]["epsilon"] == pytest.approx(math.log(1e6) / 200, rel=1e-6)
    assert rep["cold"]["n_failed"] == 0 and rep["warm"]["n_failed"] == 0
    assert rep["bound"]["cold"]["iterations"] == rep["cold"]["worst_iterations"]
    assert rep["adversarial"]["cold"]["found_worst"] >= rep["cold"]["worst_iterations"]
    assert rep["timing"]["per_iteration_ms"] > 0 and rep["bound"]["cold"]["ms"] > 0
    assert sum(rep["cold"]["histogram"].values()) == 200


def test_cli_checks_the_output_path_first(tmp_path):
    with pytest.raises(CLIError, match="--json"):
        _run(["certify", "--nc", "10", "--samples", "10", "--json", str(tmp_path)])


def test_plot_worst_cases_from_a_report(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    from cmdlib.plots.certify import plot_calibration, plot_worst_cases, worst_case_coordinates

    pts = [{"cold_iterations": k, "warm_iterations": 2 * k, "x": [0.1 * k, 0, 0, 0.01 * k, 0, 0.2 * k, 0, 0],
            "r_next": [0.0, 0.0, 0.0], "r_last": [0.0, 0.0, 0.0]} for k in (5, 1, 3)]
    report = {"n_c": 10, "worst_points": pts, "sampling": {"box": cert.state_box()},
              "calibration": {"iterations": [1, 5, 9], "min_ms": [0.1, 0.2, 0.3]},
              "timing": {"intercept_ms": 0.075, "per_iteration_ms": 0.025}, "bound": {"cold": {"iterations": 9}}}
    c = worst_case_coordinates(report, "warm")
    assert list(c["iterations"]) == [2, 6, 10] and c["v_y"][-1] == pytest.approx(1.0)
    drawn = plot_worst_cases(report)
    assert set(drawn.axes) == {"cold-velocity", "cold-position", "warm-velocity", "warm-position"}
    plot_calibration(report).figure.savefig(tmp_path / "cal.png")


def test_committed_certificates_beside_the_scenario_maxima(tmp_path):
    """The committed certificates load and the comparison reads the right benchmark records."""
    from cmdlib.analysis import benchmark

    reports = [cert.load_certificate(n) for n in (10, 28)]
    records = [{"nc": 10, "backend": "daqp", "scenario": "a", "max_ms": 0.5},
               {"nc": 10, "backend": "daqp", "scenario": "b", "max_ms": 0.7},
               {"nc": 10, "backend": "clarabel", "scenario": "c", "max_ms": 9.0}]
    rows = cert.comparison_rows(reports, records)
    assert [r["n_c"] for r in rows] == [10, 28]
    assert rows[0]["worst scenario"] == "b" and rows[0]["scenario max ms"] == 0.7
    assert rows[0]["warm / scenario"] == pytest.approx(reports[0]["bound"]["warm"]["ms"] / 0.7)
    assert rows[1]["scenario max ms"] is None and rows[1]["paper ms"] == pytest.approx(6.4)
    assert rows[0]["certified cold ms"] >= rows[0]["certified warm ms"]
    (tmp_path / "nc28.json").write_text('{"n_c": 10}')
    with pytest.raises(ValueError, match="not a certificate"):
        cert.load_certificate(28, directory=tmp_path)
    committed = benchmark.load_report(benchmark.latest_report())
    assert cert.comparison_rows(reports, committed["records"])[0]["scenario max ms"] > 0
