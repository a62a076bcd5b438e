"""The attribution study: variants, the velocity polygon, the root searches, the table and the causes."""

import dataclasses
import math

import numpy as np
import pytest

from cmdlib.analysis import attribution as at
from cmdlib.analysis import scoreboard as sb
from cmdlib.controller import design_controller, paper_settings, polygon_design
from cmdlib.controller.polygon import polygon_rows
from cmdlib.paper import AUTHOR_VELOCITY_OCTAGON, CLAIMS, SIMULATION

SQUARE = ((1.0, -1.0), (1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0))


def test_variant_applies_its_changes():
    base = paper_settings()
    v = sb.Variant("x", "weights", changes=(("torque", 0.2), ("R", 0.1), ("preview", "authors"),
                                             ("slack_order", (1, 0, 2, 3))))
    s = v.apply(base)
    assert s.limits.torque == 0.2 and s.R_matrix[0, 0] == 0.1 and s.n_preview == base.n_c - 1
    assert s.slack_weights_initial == tuple(base.slack_weights_initial[i] for i in (1, 0, 2, 3))
    assert v.with_torque(0.05).apply(base).limits.torque == 0.05          # the last change wins
    with pytest.raises(ValueError, match="velocity"):
        sb.Variant("x", "limits", velocity="circle")
    with pytest.raises(TypeError, match="Model"):
        sb.Variant("x", "model", model="prototype")


def test_affects_follows_the_mas_fields():
    slack = sb.Variant("s", "weights", changes=(("slack_order", (1, 0, 2, 3)),))
    w = sb.Variant("w", "weights", changes=(("c_inf_weight", 5.0),))
    r = sb.Variant("r", "weights", changes=(("R", 0.1),))
    mas_claims = [c for c in at.STUDIED if c not in sb.RUN_CLAIMS]
    assert "mas_output_rows" in mas_claims and "fig5_min_nc" in mas_claims and "stopping_distance" not in mas_claims
    for claim in mas_claims:
        assert not at.affects(claim, slack) and not at.affects(claim, w) and at.affects(claim, r)
    assert at.affects("fig9_overshoot", slack)
    count = sb.Variant("c", "counting", counting="input rows")
    assert at.affects("mas_output_rows", count) and not at.affects("dof_without_slack", count)


def test_slack_order_variants_are_distinct_readings():
    variants = at.slack_order_variants()
    applied = {(v.apply(paper_settings()).slack_weights_initial, v.apply(paper_settings()).slack_weights_shared)
               for v in variants}
    assert len(applied) == len(variants) > 0
    base = paper_settings()
    assert (base.slack_weights_initial, base.slack_weights_shared) not in applied


def test_octagon_rows():
    normals, h = polygon_rows(AUTHOR_VELOCITY_OCTAGON, 1.0, 1.0)
    assert normals.shape == (8, 2) and np.allclose(np.linalg.norm(normals, axis=1), 1.0)
    assert np.allclose(h, math.cos(math.pi / 8))
    with pytest.raises(ValueError, match="origin"):
        polygon_rows(SQUARE[::-1], 1.0, 1.0)           # clockwise: normals point inwards


def test_a_square_polygon_is_the_box():
    """The polygon design with the box's own square gives the box design's MAS and QP sizes."""
    s = paper_settings()
    box = design_controller(s)
    sq = polygon_design(s, vertices=SQUARE)
    assert sq.n_output_rows == box.n_output_rows
    assert sq.mas.F.shape == box.mas.F.shape and sq.n_s == box.n_s and sq.slack_labels == box.slack_labels
    oct_ = polygon_design(s)
    assert oct_.n_output_rows > box.n_output_rows        # 8 edges instead of 4 box sides


def test_counting_conventions_on_table_i():
    """The paper's 52 is 4 n_c + n_s on cmdlib's own design; cmdlib's count is 4 n_c + 4."""
    d = design_controller(paper_settings())
    table = sb.COUNTING["dof_without_slack"]
    assert table["4 n_c + 4 (c_hat, c_inf)"](d) == d.dof_by_scheme()["none"]
    assert table["4 n_c + n_s (c_hat and the shared slacks, no c_inf)"](d) == CLAIMS["dof_without_slack"].value
    assert sb.COUNTING["mas_output_rows"]["output rows"](d) == at.AUTHOR_SCRIPT_FACTS["mas_rows"]["output"]
    assert sb.COUNTING["mas_output_rows"]["(output, step) pairs (upper and lower bound once)"](d) * 2 == d.n_output_rows


def test_tolerance_edge():
    assert at.tolerance_edge(CLAIMS["mas_output_rows"], 138) == pytest.approx(108)
    assert at.tolerance_edge(CLAIMS["step_without_cinf"], 0.5) == pytest.approx(0.2)
    assert at.tolerance_edge(CLAIMS["cross_coupling"], 4e-3) == pytest.approx(1e-2)
    assert at.tolerance_edge(CLAIMS["fig9_overshoot"], 0.02) == pytest.approx(5e-3)
    assert at.tolerance_edge(CLAIMS["fig5_min_nc"], 18) == 8
    with pytest.raises(ValueError, match="tolerance"):
        at.tolerance_edge(CLAIMS["exec_peak_nc10"], 1e-3)


def _fake(values):
    def claim_value(claim, variant):
        return values(claim, variant.apply(paper_settings()).limits.torque)
    return claim_value


def test_torque_search_bisects_an_integer_claim(monkeypatch):
    nominal = SIMULATION["torque"]
    monkeypatch.setattr(at, "claim_value", _fake(lambda c, tau: float(round(138 * tau / nominal))))
    s = at.torque_search("mas_output_rows")
    assert s.method == "bisection" and s.needed is not None and s.needed < nominal
    assert CLAIMS["mas_output_rows"].agrees(s.value_needed)
    assert s.needed == pytest.approx(108.5 / 138 * nominal, rel=0.02)    # the last torque with <= 108 rows


def test_torque_search_brentq_and_printed_value(monkeypatch):
    monkeypatch.setattr(at, "claim_value", _fake(lambda c, tau: 5.0 * tau))    # 0.5 m at 0.1 N m
    s = at.torque_search("step_without_cinf")
    assert s.method == "brentq"
    assert s.needed == pytest.approx(0.04, rel=0.02) and CLAIMS["step_without_cinf"].agrees(s.value_needed)
    assert s.exact == pytest.approx(0.02, rel=0.02)                        # 5 tau = 0.1 m


def test_torque_search_reports_no_reproduction(monkeypatch):
    monkeypatch.setattr(at, "claim_value", _fake(lambda c, tau: 4e-3))       # insensitive to the torque
    s = at.torque_search("cross_coupling")
    assert s.needed is None and len(s.evaluations) == 7                    # nominal + 3 doublings each way


def test_torque_for_covering_bisects(monkeypatch):
    monkeypatch.setattr(at, "covers", lambda settings, **kw: settings.limits.torque >= 0.013 * settings.n_c)
    assert at.torque_for_covering(8) == pytest.approx(0.104, rel=0.02)
    assert at.torque_for_covering(100) is None


def _study():
    claims = ("mas_output_rows", "cross_coupling")
    factors = (at.FactorResult("mas_output_rows", "authors' prototype model", "model", 132.0, False, False),
               at.FactorResult("mas_output_rows", "counting: input rows", "counting", 306.0, False, False),
               at.FactorResult("cross_coupling", "authors' prototype model", "model", 9.3e-3, False, False),
               at.FactorResult("cross_coupling", "slack weights", "weights", 4.4e-3, False, True))
    search = at.TorqueSearch("mas_output_rows", 0.1, 0.0527, 108.0, None, "bisection", ((0.1, 138.0), (0.05, 98.0)))
    return at.AttributionStudy(baseline={c: {"mas_output_rows": 138.0, "cross_coupling": 4.4e-3}[c] for c in claims},
                               differing=claims, factors=factors, searches={"mas_output_rows": search},
                               combination={"mas_output_rows": 120.0, "cross_coupling": 8e-3})


def test_causes_and_table_come_from_the_study():
    study = _study()
    causes = at.claim_causes(study)
    assert causes["mas_output_rows"].startswith("torque limit (tau_bar <= 0.0527 N m (108))")
    assert causes["cross_coupling"].startswith("not reproduced by any tested factor (nearest: authors' prototype")
    rows = at.attribution_rows(study)
    assert rows[0]["reproduced by"] == "torque limit" and "0.05 -> 98" in rows[0]["evidence"]
    assert rows[1]["reproduced by"] == "not reproduced by any tested factor"
    assert [r["reproduces"] for r in at.combination_rows(study)] == ["", ""]
    assert len(at.factor_rows(study, "cross_coupling")) == 2
    assert at.search_rows(study)[0]["tau_bar needed (N m)"] == 0.0527


def test_factor_variants_cover_every_family():
    families = {v.family for v in at.factor_variants()}
    assert {"model", "limits", "weights", "convention", "counting"} <= families
    assert set(at.FAMILY_ORDER) >= families | {"torque", "combination"}
    assert dataclasses.replace(at.COMBINATION).velocity == "octagon"


def test_studied_claims_are_the_numbers_the_evaluator_measures_under_a_variant():
    assert "mas_output_rows" in at.STUDIED and "fig9_overshoot" in at.STUDIED
    assert not set(at.STUDIED) & set(sb.BASELINE_ONLY)
    assert "step_with_cinf" not in at.STUDIED and "fig6_small_nc" not in at.STUDIED  # statements


def test_steady_state_finding_compares_with_the_authors_counts(monkeypatch):
    def rows(input_, output, steady, plain=True):
        return {"input": input_, "output": output, "steady_input": steady, "steady_output": 0, "plain": plain,
                "worst_excess": 0.0, "lps": 1}

    table = {None: rows(306, 138, 2), "prototype": rows(290, 132, 2)}
    monkeypatch.setattr(at, "steady_state_rows", lambda v: table[None if v.model is None else "prototype"])
    text = at.steady_state_finding()
    assert text.endswith("they are the whole difference.") and "304 and 138 rows against the authors' 304 and 138" in text
    table["prototype"] = rows(290, 132, 1)
    assert at.steady_state_finding().endswith("they are not the whole difference.")
    table["prototype"] = rows(290, 132, 2, plain=False)
    assert "not the plain MAS" in at.steady_state_finding()


# --------------------------------------------------------------------------- the committed snapshot
@pytest.fixture(scope="module")
def book():
    return at.book_results()


def test_the_snapshot_is_committed_and_loads_without_computing(monkeypatch):
    """On a clean clone the chapter reads the committed snapshot: loading it computes nothing."""
    monkeypatch.setattr(at, "_compute_book_results", lambda progress: pytest.fail("the snapshot was recomputed"))
    assert isinstance(at.book_results(), at.BookResults)
    summary = at.rebuild_cache(refresh=False, progress=False)   # cache rebuild --missing-only: read, not recomputed
    assert summary["claims"] == len(at.book_results().study.differing) > 0


def test_the_snapshot_replays_from_the_current_code(book):
    """Parts of the snapshot recomputed now equal it exactly, so it cannot silently go stale: the
    baseline of every studied claim, a sample of factor results (one per claim, the first whose
    factor can change it), the authors'-script comparison and the steady-state finding."""
    study = book.study
    assert {c: at.claim_value(c, sb.BASELINE) for c in at.STUDIED} == study.baseline
    variants = {v.label: v for v in at.factor_variants(book.identification.model)}
    for claim in study.differing:
        sample = next(r for r in study.results(claim) if not r.by_construction)
        assert at.claim_value(claim, variants[sample.factor]) == sample.value, (claim, sample.factor)
    assert at.author_script_rows() == book.author_rows
    assert at.steady_state_finding() == book.steady_state
    assert at.claim_causes() == at.claim_causes(study)


def test_a_snapshot_of_other_settings_is_not_used(tmp_path, monkeypatch):
    """The snapshot is keyed by its settings: another claim value is a miss, computed afresh."""
    calls = []
    monkeypatch.setattr(at, "_compute_book_results", lambda progress: calls.append(1) or "fresh")
    claims = dict(at.CLAIMS)
    claims["mas_output_rows"] = dataclasses.replace(claims["mas_output_rows"], value=1.0)
    monkeypatch.setattr(at, "CLAIMS", claims)
    assert at.book_results(root=tmp_path) == "fresh" and calls == [1]
