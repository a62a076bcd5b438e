"""The randomised-run engine and its two distributions: the reliability campaign (torque limit before
the clip, per-run reproducibility against the committed campaign, resume, settings, CLI) and the
Monte Carlo of Section V (pool against serial, falls, cache, tables, CLI)."""

from __future__ import annotations

import concurrent.futures
import dataclasses
import json
import math
import pickle
import re
import types

import numpy as np
import pytest

from cmdlib.analysis import campaign as camp
from cmdlib.analysis.campaign import (CampaignCase, CampaignSettings, campaign_reference, campaign_summary, draw_run,
                                      load_campaign, record_columns, replay, run_campaign, run_case, run_cases,
                                      summary_rows)
from cmdlib.analysis.montecarlo import MonteCarloCase, monte_carlo, monte_carlo_cases, run_figures
from cmdlib.cli import main
from cmdlib.closedloop import NPZ_NAME, SUMMARY_NAME
from cmdlib.controller import INPUT_LIMIT_TOL
from cmdlib.model import STATE_NAMES
from cmdlib.report import to_jsonable

#: Short runs: 2 s each, steps in the first second.
SHORT = CampaignSettings(duration=2.0, step_window=(0.0, 1.0))
SEED = 11


@pytest.fixture(scope="module")
def small():
    """Eight short runs, computed once for the module."""
    return run_campaign(SHORT, 8, seed=SEED)


def test_small_campaign_holds_the_torque_limit_in_every_run(small):
    c = small.columns
    assert len(small) == 8 and c["index"].tolist() == list(range(8))
    assert np.all(c["input_violation"] <= INPUT_LIMIT_TOL) and np.all(c["n_clipped"] == 0)
    assert np.all(c["max_abs_tau"] <= small.torque_limit + INPUT_LIMIT_TOL)
    assert np.max(c["max_abs_tau"]) > 0.5 * small.torque_limit  # the runs do push against the limit
    summary = campaign_summary(small)
    assert summary["torque"]["held"] and summary["torque"]["n_clipped_runs"] == 0
    assert summary["runs"] == 8 and summary["falls"]["count"] == int(np.sum(c["fell"]))
    assert 0 < summary["falls"]["upper_95"] <= 1
    rows = summary_rows(summary)
    assert rows[0]["figure"] == "runs" and all(set(r) == {"figure", "value"} for r in rows)


def test_the_record_is_the_time_series_measured(small):
    result, record = replay(SHORT, SEED, 3)
    assert record == small.run(3) and small.same_run(3, record)
    assert record.max_abs_tau == float(np.max(np.abs(result.u)))
    assert record.input_violation == float(np.max(result.excess)) and record.n_clipped == int(np.sum(result.clipped))
    assert record.max_abs_tau <= float(result.settings["torque_limit"]) + INPUT_LIMIT_TOL
    assert record.n_steps == result.health.n_control_steps
    np.testing.assert_array_equal(result.x[0], record_columns([record])["x0"][0])
    if not record.fell:
        np.testing.assert_array_equal(record.final_error, result.x[-1, :3] - result.ref[-1])


def test_run_alone_equals_run_in_the_campaign_bit_for_bit(small):
    for i in (7, 0, 4):  # another order than the campaign's
        alone = run_case(CampaignCase(SHORT, SEED, i))
        assert alone == small.run(i) and small.same_run(i, alone)
        for name, column in record_columns([alone]).items():
            if name != "wall_s":
                np.testing.assert_array_equal(column[0], small.columns[name][i], err_msg=name)
    other_seed = run_case(CampaignCase(SHORT, SEED + 1, 0))
    assert other_seed != small.run(0)


def test_the_draw_follows_the_distribution():
    s = CampaignSettings(initial={"v_y": (-2, 2), "theta_p_dot": (1.0, 1.0)}, step_probability=0.0)
    for i in range(20):
        d = draw_run(s, 3, i)
        assert -2 <= d.x0[STATE_NAMES.index("v_y")] <= 2
        assert d.x0[STATE_NAMES.index("theta_p_dot")] == 1.0
        assert np.count_nonzero(d.x0) == 2
        assert np.all(np.isnan(d.step_time)) and np.all(d.step_amplitude == 0)
    d = draw_run(CampaignSettings(), 3, 5)
    assert np.all((d.step_time >= 0) & (d.step_time <= 3)) and np.all(np.abs(d.step_amplitude) <= 1)
    ref = campaign_reference(d, 0.035)
    for j, (t, a) in enumerate(zip(d.step_time, d.step_amplitude)):
        k = math.ceil(t / 0.035 - 1e-9)
        assert ref.at(k)[j] == a and (k == 0 or ref.at(k - 1)[j] == 0.0)


_calls = {"n": 0, "limit": 0}


def interrupted_run_case(case):
    """:func:`run_case` that raises KeyboardInterrupt once ``limit`` runs are done."""
    if _calls["n"] >= _calls["limit"]:
        raise KeyboardInterrupt
    _calls["n"] += 1
    return run_case(case)


def test_an_interrupted_campaign_continues_to_the_same_result(small, tmp_path, monkeypatch):
    out = tmp_path / "c"
    _calls.update(n=0, limit=5)
    monkeypatch.setattr(camp, "run_case", interrupted_run_case)
    with pytest.raises(KeyboardInterrupt):
        run_campaign(SHORT, 8, seed=SEED, out=out, chunk=2)
    monkeypatch.undo()
    assert len(load_campaign(out)) == 4  # the finished chunks, written atomically
    assert json.loads((out / camp.SUMMARY_FILE).read_text())["runs"] == 4
    resumed = run_campaign(SHORT, 8, seed=SEED, out=out, chunk=3)
    assert resumed.n_computed == 4
    for name in camp.RECORD_FIELDS:
        if name != "wall_s":
            np.testing.assert_array_equal(resumed.columns[name], small.columns[name], err_msg=name)
    stored = load_campaign(out)
    assert all(stored.run(i) == small.run(i) and stored.same_run(i, small.run(i)) for i in range(8))
    again = run_campaign(SHORT, 8, seed=SEED, out=out)
    assert again.n_computed == 0
    with pytest.raises(ValueError, match="other settings or another seed"):
        run_campaign(SHORT, 8, seed=SEED + 1, out=out)


def test_settings_round_trip_through_json():
    s = CampaignSettings(initial={"v_x": (-0.5, 0.5)}, step_probability=0.25, plant="experiment", n_c=4)
    assert CampaignSettings.from_dict(json.loads(json.dumps(to_jsonable(s)))) == s
    assert s.controller_settings().n_c == 4 and max(s.controller_settings().n_i) <= 4


@pytest.mark.parametrize("kwargs, field", [
    ({"step_window": (2.0, 1.0)}, "step_window"),
    ({"step_amplitude": (1.0, -1.0)}, "step_amplitude"),
    ({"initial": {"v_y": (2.0, -2.0)}}, r"initial\['v_y'\]"),
    ({"initial": {"v_z": (0.0, 1.0)}}, "initial: unknown state 'v_z'"),
    ({"initial": {"v_y": (0.0, math.inf)}}, r"initial\['v_y'\]"),
    ({"step_probability": 1.5}, "step_probability"),
    ({"duration": 0.0}, "duration"),
    ({"duration": 2.0}, "step_window"),  # the default window [0, 3] s does not fit a 2 s run
    ({"n_c": 0}, "n_c"),
    ({"plant": "linear"}, "plant"),
    ({"backend": "nope"}, "backend"),
    ({"initial": {"theta_p": (-10.0, 10.0)}}, r"initial\['theta_p'\].*inside the fall angle"),
    ({"initial": {"theta_p": (0.0, camp.FALL_THETA_P)}}, r"initial\['theta_p'\]"),   # at the fall angle: fallen
    ({"initial": {"v_y": (-6.0, 6.0)}}, r"initial\['v_y'\].*INITIAL_BOUNDS"),
    ({"step_amplitude": (-11.0, 1.0)}, "step_amplitude"),
    ({"duration": 601.0}, "duration must be <= MAX_DURATION"),
    ({"fall_angle": 2.0}, "fall_angle"),
])
def test_bad_settings_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        CampaignSettings(**kwargs)


@pytest.mark.parametrize("kwargs, field", [({"runs": 0}, "runs"), ({"runs": 2, "seed": -1}, "seed"),
                                           ({"runs": 2, "chunk": 0}, "chunk"),
                                           ({"runs": camp.MAX_RUNS + 1}, "MAX_RUNS")])
def test_bad_campaign_arguments_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        run_campaign(SHORT, **kwargs)


def test_experiment_like_plant_runs():
    s = CampaignSettings(duration=1.0, step_window=(0.0, 0.5), plant="experiment")
    result, record = replay(s, 0, 0)
    assert result.Ts == pytest.approx(0.01) and record.input_violation <= INPUT_LIMIT_TOL
    assert run_case(CampaignCase(s, 0, 0)) == record


def test_cli_writes_the_campaign_and_replays_a_run(tmp_path, capsys):
    out = tmp_path / "camp"
    args = ["campaign", "--runs", "3", "--seed", "5", "--duration", "1.5", "--step-window", "0", "1",
            "--initial", "v_y", "-1", "1", "--workers", "1", "--no-progress", "--out", str(out)]
    assert main(args) == 0
    for name in (camp.CAMPAIGN_FILE, camp.RUNS_FILE, camp.SUMMARY_FILE):
        assert (out / name).is_file()
    stored = load_campaign(out)
    assert len(stored) == 3 and stored.seed == 5 and stored.settings.initial == (("v_y", (-1.0, 1.0)),)
    assert "- limit over all runs | 0 N m" in capsys.readouterr().out
    assert main(["campaign", "--runs", "4", "--workers", "1", "--no-progress", "--out", str(out)]) == 0
    assert len(load_campaign(out)) == 4  # continued with the directory's own settings and seed
    run_dir = tmp_path / "run2"
    assert main(["campaign", "--from", str(out), "--only", "2", "--no-progress", "--out", str(run_dir)]) == 0
    summary = json.loads((run_dir / SUMMARY_NAME).read_text())
    assert (run_dir / NPZ_NAME).is_file() and summary["campaign"]["matches_stored_record"] is True
    assert summary["campaign"]["record"]["index"] == 2
    assert "matches its stored record" in capsys.readouterr().out


@pytest.mark.parametrize("args, message", [
    (["--runs", "0"], "--runs"),
    (["--initial", "v_y", "2", "-2"], "initial"),
    (["--only", "1", "--runs", "3"], "--runs does not apply"),
    (["--csv"], "apply to --only"),
])
def test_cli_bad_arguments_exit_2(tmp_path, capsys, args, message):
    assert main(["campaign", *args, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_plots_draw_every_panel(small):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cmdlib.plots.campaign import INITIAL_PANELS, plot_final_errors, plot_initial_states, plot_torque

    assert set(plot_final_errors(small).axes) == {"position", "heading"}
    drawn = plot_initial_states(small)
    assert set(drawn.axes) == set(INITIAL_PANELS)
    assert drawn.artists["v_y-theta_p"]["all"][0].get_offsets().shape == (8, 2)
    torque = plot_torque(small)
    assert torque.artists["limit"][0].get_ydata()[0] == small.torque_limit
    np.testing.assert_array_equal(torque.artists["runs"][0].get_offsets()[:, 1],
                                  small.torque_limit + small.columns["input_violation"])   # before the clip
    plt.close("all")


def _with_falls(small, falls):
    """``small`` with the runs ``falls`` marked as fallen (a synthetic campaign for the tables)."""
    fell = np.zeros(len(small), dtype=bool)
    fell[list(falls)] = True
    return dataclasses.replace(small, columns={**small.columns, "fell": fell})


def test_fall_tables_count_every_run_once(small):
    c = _with_falls(small, [1, 5, 6])
    v_y = np.abs(c.state("v_y"))
    rows = camp.fall_rates(c, "v_y", [0.0, 1.0, 2.0])
    assert sum(r["runs"] for r in rows) == 8 and sum(r["falls"] for r in rows) == 3
    assert rows[0]["runs"] == int(np.sum(v_y < 1.0)) and rows[1]["|v_y|"] == "[1, 2]"
    into = camp.lean_into_motion(c)
    np.testing.assert_array_equal(into, c.state("v_y") * c.state("theta_p") < 0)
    masked = camp.fall_rates(c, "v_y", [0.0, 2.0], mask=into)
    assert masked[0]["runs"] == int(np.sum(into)) and masked[0]["falls"] == int(np.sum(into[[1, 5, 6]]))
    assert all(r["upper_95"] is None or r["upper_95"] >= (r["rate"] or 0) for r in rows)
    signed = camp.fall_rates(c, "v_x", [-1.0, 0.0, 1.0], absolute=False)
    assert [r["runs"] for r in signed] == [int(np.sum(c.state("v_x") < 0)), int(np.sum(c.state("v_x") >= 0))]
    assert signed[0]["v_x"] == "[-1, 0)"
    assert [r["run"] for r in camp.fall_rows(c)] == [1, 5, 6]
    assert camp.fall_rows(c)[0]["v_x v_y phi_dot"] == pytest.approx(
        float(np.prod(c.columns["x0"][1, [STATE_NAMES.index(n) for n in ("v_x", "v_y", "phi_dot")]])))
    assert campaign_summary(c)["falls"]["indices"] == [1, 5, 6]
    with pytest.raises(ValueError, match="edges"):
        camp.fall_rates(c, "v_y", [1.0, 0.0])
    with pytest.raises(ValueError, match="state"):
        camp.fall_rates(c, "speed", [0.0, 1.0])


def test_agreement_rows_find_a_difference(small):
    assert all(r["max |difference|"] == 0 for r in camp.agreement_rows(small, small))
    shifted = dataclasses.replace(small, columns={**small.columns,
                                                  "max_abs_tau": small.columns["max_abs_tau"] + 1e-12})
    rows = {r["field"]: r["max |difference|"] for r in camp.agreement_rows(shifted, _with_falls(small, [2]))}
    assert rows["max_abs_tau"] == pytest.approx(1e-12, rel=1e-3) and rows["fell"] == 1 and rows["x0"] == 0
    with pytest.raises(ValueError, match="same settings and seed"):
        camp.agreement_rows(small, dataclasses.replace(small, seed=SEED + 1))


def test_cli_replay_never_writes_into_a_campaign_directory(tmp_path, capsys):
    out = tmp_path / "camp"
    run_campaign(SHORT, 1, seed=SEED, out=out)
    before = (out / camp.SUMMARY_FILE).read_bytes()
    assert main(["campaign", "--from", str(out), "--only", "0", "--out", str(out)]) == 2
    assert "holds a campaign" in capsys.readouterr().err
    assert (out / camp.SUMMARY_FILE).read_bytes() == before and not (out / NPZ_NAME).exists()


# ---------------------------------------------------------------------------
# campaign directories are verified on every read (issue 19)
# ---------------------------------------------------------------------------
#: Four runs of 0.5 s: the damaged directories below are copies of one such campaign.
TINY = CampaignSettings(duration=0.5, step_window=(0.0, 0.3))


@pytest.fixture(scope="module")
def tiny_dir(tmp_path_factory):
    """A 4-run campaign directory (seed 3), computed once for the module; tests damage copies of it."""
    out = tmp_path_factory.mktemp("tiny") / "camp"
    run_campaign(TINY, 4, seed=3, out=out)
    return out


@pytest.fixture
def copy_of(tiny_dir, tmp_path):
    """A fresh copy of ``tiny_dir`` to damage."""
    import shutil

    return shutil.copytree(tiny_dir, tmp_path / "camp")


def _one_error_line(capsys, *needles):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("cmdlib campaign: error: "), err
    assert all(n in err[0] for n in needles) and "Traceback" not in err[0], err
    return err[0]


def _refused(directory, tmp_path, capsys, *needles, resume: bool = True) -> None:
    """``directory`` is refused with one error line holding ``needles`` by ``load_campaign``, by
    ``--from DIR --only 0`` (nothing written) and, with ``resume``, by continuing it."""
    with pytest.raises(camp.CampaignDirectoryError, match=re.escape(needles[-1])):
        load_campaign(directory)
    replay = ["campaign", "--from", str(directory), "--only", "0", "--no-progress", "--out", str(tmp_path / "r")]
    assert main(replay) == 2
    _one_error_line(capsys, *needles)
    assert not (tmp_path / "r").exists()
    if resume:
        assert main(["campaign", "--no-progress", "--workers", "1", "--out", str(directory)]) == 2
        _one_error_line(capsys, *needles)


def _edit_json(path, edit):
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))


def _same_runs(a, b):
    return all(np.array_equal(a.columns[k], b.columns[k], equal_nan=True) for k in camp.RECORD_FIELDS if k != "wall_s")


def test_the_written_directory_verifies_and_records_its_checksum(tiny_dir):
    import hashlib

    manifest = json.loads((tiny_dir / camp.CAMPAIGN_FILE).read_text())
    assert manifest["runs"] == 4 and manifest["seed"] == 3
    assert manifest["runs_sha256"] == hashlib.sha256((tiny_dir / camp.RUNS_FILE).read_bytes()).hexdigest()
    assert len(load_campaign(tiny_dir)) == 4


@pytest.mark.parametrize("recorded", [False, True], ids=["checksum-differs", "checksum-of-the-cut-file"])
def test_a_truncated_runs_file_is_one_error_line_on_from_and_on_resume(copy_of, tmp_path, capsys, recorded):
    import hashlib

    runs = copy_of / camp.RUNS_FILE
    payload = runs.read_bytes()
    runs.write_bytes(payload[: len(payload) // 2])
    if recorded:  # the manifest records the cut file's checksum: the zip itself must be refused cleanly
        _edit_json(copy_of / camp.CAMPAIGN_FILE,
                   lambda m: m.update(runs_sha256=hashlib.sha256(runs.read_bytes()).hexdigest()))
    needle = "not a readable campaign file" if recorded else "SHA-256"
    _refused(copy_of, tmp_path, capsys, f"{runs}: ", needle, resume=False)
    assert main(["campaign", "--runs", "4", "--no-progress", "--workers", "1", "--out", str(copy_of)]) == 2
    _one_error_line(capsys, f"{runs}: ", "--recompute-damaged")
    assert runs.stat().st_size == len(payload) // 2        # refused: nothing rewritten


def test_recompute_damaged_recomputes_the_runs_of_a_cut_file(copy_of, tiny_dir, capsys):
    runs = copy_of / camp.RUNS_FILE
    runs.write_bytes(runs.read_bytes()[:100])
    assert main(["campaign", "--runs", "4", "--recompute-damaged", "--no-progress", "--workers", "1",
                 "--out", str(copy_of)]) == 0
    assert "4 runs (4 computed; repaired the damaged directory" in capsys.readouterr().out
    assert _same_runs(load_campaign(copy_of), load_campaign(tiny_dir))     # runs are deterministic
    repairs = json.loads((copy_of / camp.CAMPAIGN_FILE).read_text())["repairs"]
    assert len(repairs) == 1 and repairs[0]["runs_recomputed"] == 4 and camp.RUNS_FILE in repairs[0]["note"]


def test_an_edited_runs_file_is_detected_by_its_checksum(copy_of, tiny_dir):
    with np.load(copy_of / camp.RUNS_FILE) as data:
        arrays = {k: data[k] for k in data.files}
    arrays["max_abs_tau"] = arrays["max_abs_tau"] * 0.5            # a consistent, readable file: only the sum knows
    np.savez_compressed(copy_of / camp.RUNS_FILE, **arrays)
    with pytest.raises(camp.CampaignDirectoryError, match="runs.npz: its SHA-256"):
        load_campaign(copy_of)
    with pytest.raises(camp.CampaignDirectoryError, match="recompute_damaged"):
        run_campaign(TINY, 4, seed=3, out=copy_of)
    repaired = run_campaign(TINY, 4, seed=3, out=copy_of, recompute_damaged=True)
    assert repaired.n_recomputed == 4 and repaired.n_computed == 4 and _same_runs(repaired, load_campaign(tiny_dir))


@pytest.mark.parametrize("edit, message", [
    (lambda m: m["settings"].update(duration=-5), "campaign.json: settings: duration must be finite and > 0, got -5"),
    (lambda m: m.update(seed="abc"), "campaign.json: seed must be an integer >= 0, got 'abc'"),
    (lambda m: m.update(seed=-1), "campaign.json: seed must be an integer >= 0"),
    (lambda m: m.update(seed=4), "its settings or seed"),                  # a valid seed, not the runs' one
    (lambda m: m.update(runs=5), "holds 4 runs, campaign.json says 5"),
    (lambda m: m.pop("runs_sha256"), "campaign.json: runs_sha256"),
    (lambda m: m.update(format=1), "campaign.json: format must be 2"),
], ids=["duration", "seed-abc", "seed-negative", "other-seed", "runs", "no-checksum", "format"])
def test_an_edited_manifest_is_refused_naming_the_file_and_field(copy_of, tmp_path, capsys, edit, message):
    _edit_json(copy_of / camp.CAMPAIGN_FILE, edit)
    _refused(copy_of, tmp_path, capsys, message)


def test_recompute_damaged_keeps_runs_that_verify_and_rewrites_the_manifest(copy_of, tiny_dir, capsys):
    _edit_json(copy_of / camp.CAMPAIGN_FILE, lambda m: m.update(seed="abc"))
    before = (copy_of / camp.RUNS_FILE).read_bytes()
    assert main(["campaign", "--recompute-damaged", "--no-progress", "--workers", "1", "--out", str(copy_of)]) == 0
    assert "4 runs (0 computed; repaired the damaged directory" in capsys.readouterr().out  # settings from runs.npz
    assert (copy_of / camp.RUNS_FILE).read_bytes() == before
    stored = load_campaign(copy_of)
    assert stored.seed == 3 and _same_runs(stored, load_campaign(tiny_dir))
    assert json.loads((copy_of / camp.CAMPAIGN_FILE).read_text())["repairs"][0]["runs_recomputed"] == 0


@pytest.mark.parametrize("edit, message", [
    (lambda s: s.update(runs=7, seed=9), "summary.json: does not match the 4 runs (seed 3) of runs.npz: runs, seed"),
    (lambda s: s["falls"].update(count=0, indices=[]) if s["falls"]["count"] else s["falls"].update(count=1),
     "summary.json: does not match the 4 runs (seed 3) of runs.npz: falls"),
], ids=["counts-and-seed", "falls"])
def test_an_edited_summary_is_refused(copy_of, tmp_path, capsys, edit, message):
    _edit_json(copy_of / camp.SUMMARY_FILE, edit)
    _refused(copy_of, tmp_path, capsys, message, resume=False)


def test_a_deleted_summary_is_refused_and_rebuilt_only_on_request(copy_of, tiny_dir, tmp_path, capsys):
    (copy_of / camp.SUMMARY_FILE).unlink()
    _refused(copy_of, tmp_path, capsys, "summary.json: missing")
    resumed = run_campaign(TINY, 4, seed=3, out=copy_of, recompute_damaged=True)
    assert resumed.n_computed == 0 and resumed.n_recomputed == 0 and "summary.json: missing" in resumed.repairs[0]
    assert (copy_of / camp.SUMMARY_FILE).read_bytes() == (tiny_dir / camp.SUMMARY_FILE).read_bytes()
    assert len(load_campaign(copy_of)) == 4


def test_a_write_interrupted_between_the_runs_and_the_manifest_is_detected(tmp_path, tiny_dir, monkeypatch):
    from cmdlib.analysis import campaign_store

    out, real, calls = tmp_path / "c", campaign_store.write_json, {"manifests": 0}

    def interrupted(path, obj, **kw):
        if path.name == camp.CAMPAIGN_FILE:
            calls["manifests"] += 1
            if calls["manifests"] == 2:   # the second chunk: runs.npz and summary.json written, not the manifest
                raise KeyboardInterrupt
        return real(path, obj, **kw)

    monkeypatch.setattr(campaign_store, "write_json", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run_campaign(TINY, 4, seed=3, out=out, chunk=2)
    monkeypatch.undo()
    with pytest.raises(camp.CampaignDirectoryError, match="runs.npz: its SHA-256"):
        load_campaign(out)
    resumed = run_campaign(TINY, 4, seed=3, out=out, recompute_damaged=True)
    assert resumed.n_recomputed == 4 and _same_runs(load_campaign(out), load_campaign(tiny_dir))


def test_only_outside_the_campaign_is_refused(tiny_dir, tmp_path, capsys):
    for i in ("4", "99"):
        assert main(["campaign", "--from", str(tiny_dir), "--only", i, "--no-progress", "--out", str(tmp_path / i)]) == 2
        _one_error_line(capsys, f"--only {i}: the campaign in {tiny_dir} has 4 runs (0 to 3)")
        assert not (tmp_path / i).exists()
    assert main(["campaign", "--only", str(camp.MAX_RUNS), "--out", str(tmp_path / "m")]) == 2   # past any campaign
    assert "--only" in capsys.readouterr().err
    assert main(["campaign", "--from", str(tiny_dir), "--only", "3", "--no-progress", "--out", str(tmp_path / "3")]) == 0
    assert json.loads((tmp_path / "3" / SUMMARY_NAME).read_text())["campaign"]["matches_stored_record"] is True


@pytest.mark.parametrize("args, message", [
    (["--initial", "theta_p", "-10", "10"], "initial['theta_p'] must lie in (-1.471, 1.471) (inside the fall angle)"),
    (["--initial", "v_x", "-100", "1"], "initial['v_x'] must lie in [-5, 5]"),
    (["--runs", "99999999999"], "--runs: must be an integer in [1, 1000000]"),
    (["--duration", "1e9", "--step-window", "0", "1"], "duration must be <= MAX_DURATION = 600 s"),
    (["--step", "-50", "50"], "step_amplitude must lie in [-10, 10]"),
])
def test_cli_refuses_unbounded_ranges_and_run_counts_at_once(tmp_path, capsys, monkeypatch, args, message):
    monkeypatch.setattr(camp, "run_cases", lambda *a, **k: pytest.fail("a run started"))
    assert main(["campaign", *args, "--no-progress", "--out", str(tmp_path / "x")]) == 2
    assert message in capsys.readouterr().err


# ---------------------------------------------------------------------------
# the committed campaigns: runs replay seed for seed, and the clip is reported
# ---------------------------------------------------------------------------
def test_committed_runs_replay_seed_for_seed_and_the_clip_is_reported(tmp_path, capsys):
    committed, corner = load_campaign(), load_campaign(camp.CORNER_DIR)
    for stored, i in ((committed, 0), (committed, 4262), (corner, 1517)):
        assert stored.same_run(i, replay(stored.settings, stored.seed, i)[1]), i
    # run 7758 fell after failed QP solves: the safe action exceeded the limit and was clipped
    result, record = replay(committed.settings, committed.seed, 7758)
    assert committed.same_run(7758, record) and record.fell and record.n_clipped > 0
    assert record.input_violation > INPUT_LIMIT_TOL >= record.tau_excess   # applied: clipped; before: beyond
    torque = campaign_summary(camp.Campaign(committed.settings, 0, record_columns([record])))["torque"]
    assert not torque["held"] and torque["n_clipped_runs"] == 1 and torque["indices"] == [0]
    assert torque["input_violation"] == record.input_violation and torque["max_excess"] <= 0
    whole = campaign_summary(committed)["torque"]
    assert not whole["held"] and whole["n_clipped_runs"] == 2 and 7758 in whole["indices"]
    assert main(["campaign", "--from", str(camp.CAMPAIGN_DIR), "--only", "7758", "--no-progress",
                 "--out", str(tmp_path / "r")]) == 1
    assert json.loads((tmp_path / "r" / SUMMARY_NAME).read_text())["campaign"]["matches_stored_record"] is True
    assert "exceeded the torque limit" in capsys.readouterr().err


# ---------------------------------------------------------------------------
# the Monte Carlo distribution
# ---------------------------------------------------------------------------
def test_monte_carlo_runs_identically_on_a_process_pool_and_serially():
    cases = monte_carlo_cases([0.0, 20.0], 1, duration=0.25, scenario="disturbance-vy")
    assert all(pickle.loads(pickle.dumps(c)) == c for c in cases)
    serial = run_cases(cases, max_workers=1, progress=False)
    with concurrent.futures.ProcessPoolExecutor(max_workers=2) as pool:
        pooled = run_cases(cases, executor=pool, progress=False)
    assert serial.executor == "serial" and pooled.executor == "ProcessPoolExecutor"
    assert list(serial.values) == list(pooled.values)
    assert serial.values[0] != serial.values[1]  # the mismatch changed the run
    assert all(run_figures(r)["status"] == "ok" for r in serial.values)
    with pytest.raises(ValueError, match="unknown scenario"):
        MonteCarloCase(scenario="nope")


def test_monte_carlo_falls_tables_and_cache(tmp_path):
    kw = dict(scenario="disturbance-vy", duration=0.3, fall_angle=0.01, max_workers=1, progress=False,
              cache_root=tmp_path)
    study = monte_carlo([0.0, 10.0], 1, **kw)
    assert study.n_computed == 2
    figures = [run_figures(r) for r in study.results]
    assert all(f["status"] == "fell" and not f["upright"] for f in figures)
    assert all(f["max_abs_theta_p"] > 0.01 and math.isnan(f["rms_position_error"]) for f in figures)
    row = study.table()[0]
    assert row["runs"] == 1 and row["fraction_ok"] == 0.0 and row["fraction_upright"] == 0.0
    again = monte_carlo([0.0, 10.0], 1, **kw)
    assert again.n_computed == 0 and again.results == study.results
    md = study.to_markdown()
    assert md.count("\n") == 3 and "| 0 | 1 | 1 | 0.00 |" in md
    json.dumps(study.to_json(), allow_nan=False)
    summary = study.summary_rows()
    assert [r["mismatch_percent"] for r in summary] == [0.0, 10.0]
    assert [repr(r["v_y_violation"]) for r in summary] == [repr(t["worst_violation"]["v_y"]) for t in study.table()]
    assert all(math.isnan(r["theta_p_violation"]) for r in summary)          # no run stayed upright
    failed = study.failed_rows()
    assert len(failed) == 2 and {r["status"] for r in failed} == {"fell"}
    assert failed[0]["plant_factors"].startswith("alpha [1.0, 1.0, 1.0, 1.0]")   # 0 %: Table I
    assert "m_p [1.0]" not in failed[1]["plant_factors"]                          # 10 %: drawn


def test_montecarlo_command_and_the_clip_before_it(tmp_path, capsys):
    out = tmp_path / "mc.json"
    rc = main(["montecarlo", "--runs", "1", "--levels", "0", "5", "--duration", "0.2", "--scenario", "disturbance-vy",
               "--no-cache", "--no-progress", "--workers", "1", "--json", str(out)])
    assert rc == 0
    data = json.loads(out.read_text())
    assert [r["mismatch_percent"] for r in data["table"]] == [0.0, 5.0] and len(data["runs"]) == 2
    assert "| mismatch (%)" in capsys.readouterr().out
    # at 60 % mismatch seed 1 loses its QP and falls: the safe action needs the clip (exit 1)
    rc = main(["montecarlo", "--runs", "2", "--levels", "60", "--duration", "0.6", "--scenario", "disturbance-vy",
               "--no-cache", "--no-progress", "--workers", "1", "--json", str(out)])
    assert rc == 1 and "before the safety clip (1 runs)" in capsys.readouterr().err
    data = json.loads(out.read_text())
    runs, row = data["runs"], data["table"][0]
    assert runs[0]["n_clipped"] == 0 and runs[1]["n_clipped"] > 0 and not runs[1]["feasible"]
    assert runs[1]["input_violation"] > INPUT_LIMIT_TOL and row["runs_clipped"] == 1
    assert row["worst_input_violation"] == runs[1]["input_violation"] and row["worst_input"] <= 0.1


def test_montecarlo_command_rejects_bad_arguments_before_running(tmp_path, capsys, monkeypatch):
    assert main(["montecarlo", "--levels", "150", "--no-cache"]) == 2
    assert main(["montecarlo", "--refresh", "--no-cache"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 2 and "--refresh" in err and "--no-cache" in err
    assert main(["montecarlo", "--json", str(tmp_path), "--no-cache"]) == 2   # a directory, not a file
    assert "is a directory" in capsys.readouterr().err
    from cmdlib.cli import montecarlo as mc_cli

    monkeypatch.setattr(mc_cli, "montecarlo", types.SimpleNamespace(monte_carlo=lambda *a, **k: pytest.fail(
        "the study started")))
    for args in (["--duration", "1e9"], ["--duration", "601"], ["--runs", "99999999999"]):
        assert main(["montecarlo", *args, "--no-cache", "--no-progress"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "SweepItemError" not in err[0] and args[0] in err[0], err
    with pytest.raises(ValueError, match="MAX_DURATION"):
        MonteCarloCase(duration=1e9)


# --------------------------------------------------------------------------- the book's committed snapshot
def test_the_book_monte_carlo_is_a_committed_snapshot_that_replays(monkeypatch):
    """The Section V chapter reads its Monte Carlo from the committed snapshot (nothing computed), and
    runs of it recomputed now from their cases equal the stored records exactly (the worst one and a
    run at the highest mismatch level and noise)."""
    from cmdlib.analysis import campaign, montecarlo
    monkeypatch.setattr(montecarlo, "monte_carlo", lambda **kw: pytest.fail("the snapshot was recomputed"))
    study = montecarlo.book_study()
    assert len(study.results) == 24
    worst = max(study.results, key=lambda r: (r.input_violation, r.fell, r.n_qp_failures))
    for record in (worst, study.results[-1]):
        assert campaign.run_case(record.case) == record, record.case
