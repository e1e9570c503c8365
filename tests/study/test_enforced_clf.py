"""eshpc.study.enforced_clf: the row held with zero slack only where the decay margin lets it
(a consequence of the margin being the exact minimum over the rotor box), the paired report,
failures caught, and bad names refused."""

from __future__ import annotations

import pytest

from eshpc.study import enforced_clf as ec


def test_an_enforced_row_holds_with_zero_slack_only_where_it_can(monkeypatch):
    """At a step where the margin is positive no input meets the row, so its slack cannot be zero:
    the zero-slack share is at most the feasible share (up to the RTI's linearisation of the row
    about its plan, a few steps)."""
    monkeypatch.setattr(ec, "_duration", lambda scenario: 3.0)
    r = ec.fly_spec(ec.flight_spec("hover push", "enforced", "node 0"))
    assert "error" not in r, r.get("error")
    assert r["steps"] == 450
    assert 0 < r["achievable_share"] < 1  # the push leaves the region: the check is not vacuous
    assert r["zero_slack_share"] <= r["achievable_share"] + 0.05
    assert r["achievable_relaxed_share"] < 0.05  # the penalty is exact to within the RTI
    rec = ec.fly_spec(ec.flight_spec("hover push", "of record", "node 0"))
    assert rec["achievable_relaxed_share"] > r["achievable_relaxed_share"]  # the light penalty relaxes it at will


def test_a_flight_that_raises_is_a_result(monkeypatch):
    def boom(spec):
        raise FloatingPointError("solver exploded")

    monkeypatch.setattr(ec, "enforced_flight", boom)
    r = ec.fly_spec(ec.flight_spec("Table I force", "enforced", "every node", speed=2.5))
    assert r["error"] == "FloatingPointError: solver exploded" and r["outcome"] == "crashed"


def test_summary_rows_take_medians_and_count_outcomes():
    base = {"scenario": "Table I ideal", "penalty": "enforced", "nodes": "node 0", "solver": "rti", "envelope_runs": 2}
    rs = [{**base, "zero_slack_share": z, "achievable_share": 0.5, "achievable_relaxed_share": 0.0,
           "payload_rmse_m": e, "envelope_broken_runs": b, "outcome": o}
          for z, e, b, o in ((0.2, 0.1, 0, "ok"), (0.4, 0.3, 1, "ok"), (0.9, 0.2, 2, "diverged"))]
    rs.append({**base, "scenario": "Table I mass", "error": "x", "outcome": "crashed"})
    (row,) = ec.summary_rows(rs)
    assert row["flights"] == 4 and row["zero slack"] == 0.4 and row["payload RMSE [m]"] == 0.2
    assert row["V above envelope"] == 3 / 6
    assert row["outcomes"] == {"ok": 2, "diverged": 1, "crashed": 1}


@pytest.mark.parametrize("call, match", [
    (lambda: ec.flight_spec("nowhere", "enforced", "node 0"), "unknown scenario"),
    (lambda: ec.flight_spec("hover push", "harsh", "node 0"), "unknown penalty"),
    (lambda: ec.flight_spec("hover push", "enforced", "node 7"), "unknown nodes"),
    (lambda: ec.flight_spec("hover push", "enforced", "node 0", "sqp"), "unknown solver"),
    (lambda: ec.flight_spec("Table I force", "enforced", "node 0", speed=2.0), "speed in"),
])
def test_bad_names_say_what_is_valid(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def _flight(penalty, zero, relaxed, feasible, runs=3, broken=0):
    return {"penalty": penalty, "zero_slack_share": zero, "achievable_relaxed_share": relaxed,
            "achievable_share": feasible, "envelope_runs": runs, "envelope_broken_runs": broken}


def test_stability_verdicts_follow_their_rules():
    swing_dead = [{"ablation": "ES-HPC-MPC of record", "late_swing_deg": d} for d in (1.0, 2.0)]
    swing_alive = [{"ablation": "ES-HPC-MPC of record", "late_swing_deg": d} for d in (1.0, 90.0)]
    good = [_flight("of record", 1.0, 0.0, 1.0), _flight("enforced", 1.0, 0.0, 1.0)]
    v = ec.stability_verdicts(good, [], swing_dead)
    assert [r["verdict"] for r in v] == ["reproduced", "reproduced"]
    exact_only = [_flight("of record", 0.3, 0.4, 0.6), _flight("enforced", 0.3, 0.01, 0.3, broken=1)]
    v = ec.stability_verdicts(exact_only, [], swing_alive)
    assert [r["verdict"] for r in v] == ["partly", "not reproduced"]
    v = ec.stability_verdicts(exact_only, [_flight("enforced", 0.3, 0.2, 0.3)], swing_dead)
    assert [r["verdict"] for r in v] == ["not reproduced", "partly"]  # a relaxed converged row: not exact
    with pytest.raises(ValueError, match="needs finished"):
        ec.stability_verdicts([], [], swing_dead)


def test_the_thresholds_are_the_values_the_page_states():
    """The page's prose names the verdict thresholds by value (99 %, 5 %, 5 degrees, 10^-6 W):
    a change of a constant must change the prose too."""
    from eshpc.control.mpc.rti import ACTIVE_SLACK_TOL
    from eshpc.study.enforced_clf import DEAD_SWING_DEG, EXACT_RELAXED_SHARE, HOLDS_SHARE

    assert (HOLDS_SHARE, EXACT_RELAXED_SHARE, DEAD_SWING_DEG, ACTIVE_SLACK_TOL) == (0.99, 0.05, 5.0, 1e-6)


def test_a_variant_is_in_its_spec_and_the_papers_spec_is_unchanged():
    assert "variant" not in ec.flight_spec("hover push", "enforced", "node 0")
    assert ec.flight_spec("hover push", "enforced", "node 0", variant="commanded")["variant"] == "commanded"
    with pytest.raises(ValueError, match="unknown variant"):
        ec.flight_spec("hover push", "enforced", "node 0", variant="sideways")


def test_a_coupled_variant_flies_gains_whose_decay_matrix_is_positive_definite():
    import numpy as np

    from eshpc.control.clf_variants import coupled_decay_matrix
    from eshpc.params import SystemParams

    P = SystemParams()
    for name in ("coupled", "commanded+coupled"):
        cfg = ec.enforced_config("enforced", "node 0", variant=name)
        assert np.linalg.eigvalsh(coupled_decay_matrix(cfg.gains, P, cfg.clf_variant.bound(P))).min() > 0
    assert ec.enforced_config("enforced", "node 0", variant="commanded").gains == ec.MpcConfig().gains


def test_a_commanded_attitude_row_holds_with_zero_slack_only_where_its_own_margin_lets_it(monkeypatch):
    """The MPC's CLF row and the decay margin's linear programme are built from one V: where the
    variant's margin is positive no input meets the row, so the zero-slack share is at most the
    feasible share; enforced, the row is relaxed only where it cannot hold."""
    monkeypatch.setattr(ec, "_duration", lambda scenario: 3.0)
    r = ec.fly_spec(ec.flight_spec("hover push", "enforced", "node 0", variant="commanded"))
    assert "error" not in r, r.get("error")
    assert 0 < r["achievable_share"] <= 1
    assert r["zero_slack_share"] <= r["achievable_share"] + 0.05
    assert r["achievable_relaxed_share"] < 0.05


def test_variant_flights_do_not_enter_the_papers_verdicts():
    swing = [{"ablation": "ES-HPC-MPC of record", "late_swing_deg": 1.0}]
    good = [_flight("of record", 1.0, 0.0, 1.0), _flight("enforced", 1.0, 0.0, 1.0)]
    bad = [{**_flight("of record", 0.0, 1.0, 1.0), "variant": "commanded"}]
    assert ec.stability_verdicts(good + bad, [], swing) == ec.stability_verdicts(good, [], swing)
