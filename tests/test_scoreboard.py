"""The scoreboard and its one claim evaluator; the full recomputation runs as the 00_scoreboard notebook test."""

import ast
import inspect
import json

import pytest

from cmdlib.analysis import attribution, scoreboard
from cmdlib.analysis.scoreboard import Claim
from cmdlib.cli import main
from cmdlib.paper import CLAIMS
from cmdlib.report import markdown_table, write_json


def _claims():
    return [
        Claim("a", "claim a", "1", "1.0", 1.0, 1.0, "exact", "reproduced"),
        Claim("b", "claim | b", "2 ms", "0.2 ms", 2e-3, 2e-4, "faster", "improved", "note"),
        Claim("c", "claim c", "0.53 m", "0.40 m", 0.53, 0.40, "10 %", "differs", "model differs"),
    ]


def test_claim_rejects_unknown_verdict():
    with pytest.raises(ValueError, match="verdict must be one of"):
        Claim("x", "x", "1", "1", 1.0, 1.0, "exact", "close enough")


def test_relative_verdict():
    stop = CLAIMS["stopping_distance"]          # 0.53 m within 10 %
    assert scoreboard.verdict(stop, 0.55) == "reproduced"
    assert scoreboard.verdict(stop, 0.40) == "differs"
    assert scoreboard.verdict(stop, None) == "differs"
    peak = CLAIMS["exec_peak_nc10"]             # faster than the paper is an improvement
    assert scoreboard.verdict(peak, 0.5 * peak.value) == "improved"
    assert scoreboard.verdict(peak, 2.0 * peak.value) == "differs"


def test_measured_claim_takes_the_paper_side_from_cmdlib_paper():
    pc = CLAIMS["mas_output_rows"]
    c = Claim.measure("mas_output_rows", "95", 95.0, "note")
    assert (c.paper, c.paper_value, c.tolerance) == (pc.shown, pc.value, pc.describe_tolerance())
    assert pc.text in c.claim and pc.section in c.claim and c.verdict == "reproduced"
    assert Claim.measure("mas_output_rows", "200", 200.0, "").verdict == "differs"
    assert Claim.measure("step_with_cinf", "unbounded", None, "", "reproduced").verdict == "reproduced"
    with pytest.raises(KeyError):
        Claim.measure("no such claim", "1", 1.0, "")


def test_no_paper_number_is_typed_in_the_scoreboard():
    """Every paper value is read from cmdlib.paper: no claim's printed value is a literal here."""
    tree = ast.parse(inspect.getsource(scoreboard))
    literals = {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, (int, float))
                and not isinstance(n.value, bool)}
    paper_values = {c.value for c in CLAIMS.values() if c.value not in (None, 0.0)}
    assert not literals & paper_values


def test_markdown_marks_differences_and_escapes_pipes():
    md = markdown_table(scoreboard.table_rows(_claims()))
    assert md.count("\n") == 4
    assert "**differs**" in md and "**reproduced**" not in md
    assert "claim \\| b" in md


def test_json_written_with_counts(tmp_path):
    path = write_json(tmp_path / "sb.json", scoreboard.scoreboard_report(_claims()))
    data = json.loads(path.read_text())
    assert data["counts"] == {"reproduced": 1, "differs": 1, "improved": 1}
    assert {"key", "paper", "measured", "tolerance", "verdict", "note"} <= set(data["claims"][0])
    assert scoreboard.verdict_counts([]) == {v: 0 for v in scoreboard.VERDICTS}


def test_cli_scoreboard_writes_json_with_the_causes_of_the_attribution_study(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(scoreboard, "compute_scoreboard", lambda **kw: _claims())
    monkeypatch.setattr(attribution, "claim_causes", lambda: {"c": "computed"})
    assert main(["scoreboard", "--json", str(tmp_path / "out.json"), "--repeats", "1"]) == 0
    assert "claim a" in capsys.readouterr().out
    claims = json.loads((tmp_path / "out.json").read_text())["claims"]
    assert len(claims) == 3 and [c["cause"] for c in claims] == ["", "", "computed"]


def test_cli_scoreboard_checks_the_output_path_before_computing(tmp_path, monkeypatch, capsys):
    def fail(**kw):
        raise AssertionError("computed although the output path is bad")

    monkeypatch.setattr(scoreboard, "compute_scoreboard", fail)
    assert main(["scoreboard", "--json", str(tmp_path)]) == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_compute_scoreboard_rejects_bad_repeats():
    with pytest.raises(ValueError, match="repeats"):
        scoreboard.compute_scoreboard(repeats=0)


def test_with_causes_fills_only_the_differing_claims():
    claims = scoreboard.with_causes(_claims(), {"c": "torque limit (tau_bar <= 0.05 N m)", "a": "never used"})
    assert [c.cause for c in claims] == ["", "", "torque limit (tau_bar <= 0.05 N m)"]
    missing = scoreboard.with_causes(_claims(), {})
    assert missing[2].cause.startswith("not attributed")
    rows = scoreboard.table_rows(claims)
    assert list(rows[0]) == ["claim", "paper", "cmdlib", "tolerance", "verdict", "cause", "note"]
    assert rows[2]["cause"] == "torque limit (tau_bar <= 0.05 N m)"
    assert scoreboard.scoreboard_rows(claims)[2]["cause"] == claims[2].cause


def test_compact_rows_fold_the_cause_and_the_note_into_one_toggle_per_row():
    """The book's scoreboard: five short columns and a <details> toggle, so it fits a 1280 px screen."""
    claims = scoreboard.with_causes(_claims(), {"c": "torque limit (tau_bar <= 0.05 N m)"})
    rows = scoreboard.table_rows(claims, compact=True)
    assert [list(r) for r in rows] == [["claim", "paper", "cmdlib", "tolerance", "verdict", "details"]] * 3
    assert rows[1]["details"] == "<details><summary>note</summary>note</details>"
    assert rows[2]["details"] == ("<details><summary>cause, note</summary>*Cause*: torque limit (tau_bar <= 0.05 N m). "
                                  "*Note*: model differs</details>")
    full = scoreboard.table_rows(claims)
    assert [{k: r[k] for k in ("claim", "paper", "cmdlib", "tolerance", "verdict")} for r in full] == \
        [{k: r[k] for k in ("claim", "paper", "cmdlib", "tolerance", "verdict")} for r in rows]


def test_compute_scoreboard_is_the_evaluator_on_the_baseline(monkeypatch):
    """Every row is evaluate(key) on the baseline, in the order of CLAIMS; causes only where given."""
    calls = []

    def fake(key, variant=scoreboard.BASELINE, *, repeats=3):
        calls.append((key, variant, repeats))
        return Claim.measure(key, "x", None, "", "differs")

    monkeypatch.setattr(scoreboard, "evaluate", fake)
    claims = scoreboard.compute_scoreboard(repeats=2, causes={"n_s": "computed"})
    assert [c.key for c in claims] == list(CLAIMS) and {v for _, v, _ in calls} == {scoreboard.BASELINE}
    assert {r for _, _, r in calls} == {2}
    assert claims[list(CLAIMS).index("n_s")].cause == "computed" and claims[0].cause.startswith("not attributed")
    assert [c.cause for c in scoreboard.compute_scoreboard(keys=["n_s"])] == [""]


def test_evaluate_rejects_bad_requests():
    octagon = scoreboard.Variant("octagon", "limits", velocity="octagon")
    with pytest.raises(ValueError, match="key must be one of"):
        scoreboard.evaluate("no such claim")
    for key in scoreboard.BASELINE_ONLY:
        with pytest.raises(ValueError, match="baseline only"):
            scoreboard.evaluate(key, octagon)
    with pytest.raises(ValueError, match="counting"):
        scoreboard.evaluate("stopping_distance", scoreboard.Variant("c", "counting", counting="input rows"))
    with pytest.raises(ValueError, match="repeats"):
        scoreboard.evaluate("exec_peak_nc10", repeats=0)


def test_steady_state_text_says_what_was_found():
    found = {"input": 306, "output": 138, "steady_input": 2, "steady_output": 0, "plain": True,
             "worst_excess": 7e-12, "lps": 450}
    text = scoreboard._steady_state_text(found)
    assert "2 steady-state rows are input rows" in text and "304 input and 138 output rows are the plain MAS" in text
    assert "not the plain one" in scoreboard._steady_state_text(found | {"plain": False, "worst_excess": 0.01})


def test_input_limit_claim_reads_the_input_before_the_clip(monkeypatch):
    """A run whose controller exceeds the limit before the clip (applied input within it) makes the claim differ.

    The applied input is clipped, so the claim would pass whatever the QP returned if it read it.
    """
    import numpy as np
    from types import SimpleNamespace

    def fake_run(name, **kw):
        excess = np.full(20, -0.01)
        if name == "step-x":
            excess[[3, 4, 5]] = 0.02  # three steps over the limit before the clip
        return SimpleNamespace(fall_time=0.5, excess=excess, clipped=excess > 1e-9, u=np.full((20, 4), 0.1),
                               settings={"torque_limit": 0.1})

    monkeypatch.setattr(scoreboard, "cached", lambda namespace, key, compute, version: compute())
    monkeypatch.setattr(scoreboard, "design_of", lambda *a, **kw: None)
    monkeypatch.setattr(scoreboard, "run_scenario", fake_run)
    claim = scoreboard.evaluate("input_limit")
    assert claim.verdict == "differs" and claim.measured_value == pytest.approx(0.02)
    assert "(step-x)" in claim.measured and "3 of 200 steps in 1 of 10 runs needed the clip (step-x: 3)" in claim.note
