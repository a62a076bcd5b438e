"""Scoreboard plumbing; the full recomputation runs as the 00_scoreboard notebook test."""

import json

import pytest

from cmdlib import cli, scoreboard
from cmdlib.scoreboard import Claim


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
    assert scoreboard._rel_verdict(0.53, 0.55, 0.1) == "reproduced"
    assert scoreboard._rel_verdict(0.53, 0.40, 0.1) == "differs"


def test_markdown_marks_differences_and_escapes_pipes():
    md = scoreboard.scoreboard_markdown(_claims())
    assert md.count("\n") == 4
    assert "**differs**" in md and "**reproduced**" not in md
    assert "claim \\| b" in md


def test_json_written_with_counts(tmp_path):
    path = scoreboard.write_json(_claims(), tmp_path / "sb.json")
    data = json.loads(path.read_text())
    assert data["counts"] == {"reproduced": 1, "differs": 1, "improved": 1}
    assert {"key", "paper", "measured", "tolerance", "verdict", "note"} <= set(data["claims"][0])


def test_cli_scoreboard_writes_json(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(scoreboard, "compute_scoreboard", lambda **kw: _claims())
    assert cli.main(["scoreboard", "--json", str(tmp_path / "out.json"), "--repeats", "1"]) == 0
    assert "claim a" in capsys.readouterr().out
    assert len(json.loads((tmp_path / "out.json").read_text())["claims"]) == 3


def test_compute_scoreboard_rejects_bad_repeats():
    with pytest.raises(ValueError, match="repeats"):
        scoreboard.compute_scoreboard(repeats=0)
