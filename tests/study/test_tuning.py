"""Equal-budget tuning (eshpc.study.tuning): a tuning set disjoint from Table I's, search spaces
around the configuration of record, failed flights scored and counted, a resumable and
seeded study, the saved result read back (and refused when damaged)."""

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from eshpc.control.mpc import BaselineWeights, MpcConfig
from eshpc.control.perception import default_barrier
from eshpc.params import SystemParams
from eshpc.study import sweep, table1, tuning
from eshpc.study.tuning import (FORMAT, H_PENALTY_M2, RMSE_PENALTY_M, SEARCH_SPACES, TUNING_SEEDS, TUNING_SPEEDS,
                                TuningSet, choose, config_from_params, default_params, load_tuned_config, load_tuning,
                                pareto_front, tune)

#: one short flight per trial: 2.5 s of Lissajous at one tuning speed, a push at 1 s
SHORT = TuningSet(speeds=(TUNING_SPEEDS[1],), seeds=(TUNING_SEEDS[1],), scenarios=("force",), duration=2.5,
                  disturbance_start=1.0)


def test_tuning_set_is_disjoint_from_the_evaluation_set():
    evaluation = table1.trials()
    speeds = np.array(sorted({t.speed for t in evaluation}))
    assert len(speeds) == 20 and np.allclose(speeds, np.linspace(1.5, 3.5, 20))
    tset = TuningSet()
    flights = tset.flights("es-hpc-mpc", MpcConfig())
    assert len(flights) == 4 * len(table1.SCENARIOS) and {f.scenario for f in flights} == set(table1.SCENARIOS)
    for v in {f.speed for f in flights}:
        assert np.min(np.abs(speeds - v)) > 0.05  # midpoints: 1/19 m/s from the nearest Table I speed
    assert min(tset.speeds) < 1.6 and max(tset.speeds) > 3.4  # spread over Table I's range
    assert not {t.seed for t in evaluation} & {f.seed for f in flights}
    for seed in range(0, 21):  # Table I's seeds for --seed 0..20, and beyond any of them
        table_seeds = {t.seed for t in table1.trials(seed=seed, controllers=("baseline",), scenarios=("ideal",))}
        assert min(tset.seeds) > max(table_seeds) + 99_999
    assert len(set(tset.seeds)) == len(tset.seeds)


def test_search_spaces_contain_the_configuration_of_record():
    es = config_from_params("es-hpc-mpc", default_params("es-hpc-mpc"))
    ref = MpcConfig()
    for name in ("clf_cost_scale", "decay_gamma", "clf_slack", "cbf_slack", "input_weight"):
        assert getattr(es, name) == getattr(ref, name), name
    assert es.barrier == default_barrier(SystemParams())
    bl = config_from_params("baseline", default_params("baseline"))
    assert bl.baseline == BaselineWeights() and bl.input_weight == ref.input_weight
    for space in SEARCH_SPACES.values():
        for p in space.values():
            assert 0 < p.low <= p.default <= p.high and p.log
    assert SEARCH_SPACES["es-hpc-mpc"]["decay_gamma"].high == 1.0
    with pytest.raises(ValueError, match="exactly"):
        config_from_params("baseline", default_params("es-hpc-mpc"))
    with pytest.raises(ValueError, match="cannot tune"):
        default_params("geometric")


def test_tuning_set_validation():
    with pytest.raises(ValueError, match="does not fit"):
        TuningSet(duration=2.5)  # the 6 s push of Table I after the end of the flight
    with pytest.raises(ValueError, match="one seed per speed"):
        TuningSet(speeds=(2.0, 3.0), seeds=(1,))
    with pytest.raises(ValueError, match="scenarios"):
        TuningSet(scenarios=("wind",))
    assert TuningSet.from_dict(SHORT.to_dict()) == SHORT


def _row(n, rmse, **h):
    """A saved trial row: overall RMSE, and -min h per scenario (the overall -min h is their worst)."""
    return {"trial": n, "values": {"payload_rmse_m": rmse, "neg_min_h_m2": max(h.values())},
            "per_scenario": {sc: {"payload_rmse_m": rmse, "neg_min_h_m2": v} for sc, v in h.items()}}


def test_pareto_front():
    T = lambda n, r, h: SimpleNamespace(number=n, values=(r, h))  # noqa: E731
    trials = [T(0, 0.05, 0.01), T(1, 0.06, -0.01), T(2, 0.07, -0.02), T(3, 0.08, -0.01), T(4, 0.04, 0.03)]
    assert [t.number for t in pareto_front(trials)] == [4, 0, 1, 2]  # trial 3 is dominated by trial 1


def test_selection_rule_requires_the_view_only_where_some_trial_keeps_it():
    from eshpc.study.tuned import attainable_scenarios, select, select_previous

    # "force" is left by every trial: it does not decide; "ideal" is kept by trials 1 and 2
    rows = [_row(0, 0.03, ideal=0.01, force=0.20), _row(1, 0.05, ideal=-0.01, force=0.10),
            _row(2, 0.04, ideal=-0.02, force=0.15), _row(3, 0.02, ideal=0.05, force=0.30)]
    assert attainable_scenarios(rows) == ("ideal",)
    assert select(rows)["trial"] == 2  # in view where attainable, then the lowest RMSE (not trial 1's smaller excursion)
    # the previous rule: nobody in view overall, so the least excursion, the worst-tracking end
    front = [{"trial": r["trial"], "values": r["values"]} for r in rows]
    assert select_previous(front)["trial"] == 1
    # nothing attainable at all: the lowest RMSE; a tie in RMSE goes to the earlier trial
    none = [_row(0, 0.03, force=0.2), _row(1, 0.02, force=0.3), _row(2, 0.02, force=0.1)]
    assert attainable_scenarios(none) == () and select(none)["trial"] == 1
    # fewest attainable scenarios left first: trial 1 keeps both, trial 0 tracks better but leaves one
    two = [_row(0, 0.01, ideal=-0.1, mass=0.1), _row(1, 0.09, ideal=-0.1, mass=-0.1)]
    assert select(two)["trial"] == 1
    # a failed flight (NaN RMSE, a penalty -min h) never wins on RMSE
    bad = [_row(0, float("nan"), ideal=-1.0), _row(1, 0.5, ideal=-0.1)]
    assert select(bad)["trial"] == 1
    with pytest.raises(ValueError, match="no finished trial"):
        select([])


def test_choose_reads_optuna_trials_through_the_same_rule(monkeypatch):
    def trial(n, rmse, h_ideal, h_force):
        flights = [{"scenario": "ideal", "payload_rmse_m": rmse, "min_h": -h_ideal, "error": None},
                   {"scenario": "force", "payload_rmse_m": rmse, "min_h": -h_force, "error": None}]
        return SimpleNamespace(number=n, values=(rmse, max(h_ideal, h_force)), user_attrs={"flights": flights})
    ts = [trial(0, 0.02, 0.01, 0.3), trial(1, 0.05, -0.01, 0.1), trial(2, 0.04, -0.02, 0.2)]
    assert choose(ts).number == 2


def _no_compile(monkeypatch):
    monkeypatch.setattr(tuning, "compile_controllers", lambda configs: None)


def _fake_flight(flight):
    """A deterministic stand-in for a flight: smooth in the configuration's weights."""
    w = np.log(np.array(flight.cfg.input_weight[:2]) / np.array(MpcConfig().input_weight[:2]))
    b = np.log(flight.cfg.baseline.perception / BaselineWeights().perception)
    return {"scenario": flight.scenario, "speed": flight.speed, "seed": flight.seed,
            "payload_rmse_m": float(0.05 + 0.01 * np.sum((w - 0.5) ** 2) + 0.001 * flight.speed),
            "min_h": float(0.01 * b - 0.005), "violation": bool(0.01 * b - 0.005 < 0), "diverged": False,
            "fallbacks": 0, "error": None, "wall_s": 0.0}


def test_a_flight_that_raises_is_counted_not_a_crash(tmp_path, monkeypatch):
    _no_compile(monkeypatch)

    def boom(*args, **kwargs):
        raise RuntimeError("solver exploded")

    monkeypatch.setattr(sweep, "fly", boom)
    tset = TuningSet(speeds=TUNING_SPEEDS[:2], seeds=TUNING_SEEDS[:2], scenarios=("ideal",), duration=2.0)
    doc = tune("baseline", 1, study=tmp_path / "s.db", tuning_set=tset, progress=False)
    assert doc["new_trials"] == 1 and doc["failed_flights"] == 2 and doc["trials_with_failed_flights"] == 1
    assert doc["chosen"]["values"] == {"payload_rmse_m": RMSE_PENALTY_M, "neg_min_h_m2": H_PENALTY_M2}
    import optuna

    t = optuna.load_study(study_name="eshpc-tune-baseline", storage=f"sqlite:///{tmp_path / 's.db'}").trials[0]
    assert t.user_attrs["failed_flights"] == 2
    assert t.user_attrs["failure_reasons"] == {"RuntimeError: solver exploded": 2}


def test_seeded_study_is_reproducible_and_resumes(tmp_path, monkeypatch):
    """With flights a function of the configuration, the proposals depend on the seed only:
    a fresh study and one interrupted after 5 trials propose the same 12 (past TPE's 10
    random start-up trials); a rerun with the same budget runs nothing."""
    _no_compile(monkeypatch)
    monkeypatch.setattr(sweep, "fly_group", lambda adapter, group: [_fake_flight(f) for f in group])
    kw = {"tuning_set": SHORT, "progress": False}
    a = tune("baseline", 12, study=tmp_path / "a.db", seed=7, **kw)
    assert a["new_trials"] == 12 and a["finished_trials"] == 12
    assert tune("baseline", 5, study=tmp_path / "b.db", seed=7, **kw)["new_trials"] == 5
    b = tune("baseline", 12, study=tmp_path / "b.db", seed=7, **kw)
    assert b["new_trials"] == 7
    assert tune("baseline", 12, study=tmp_path / "b.db", seed=7, **kw)["new_trials"] == 0
    c = tune("baseline", 12, study=tmp_path / "c.db", seed=8, **kw)

    import optuna

    def params(name):
        st = optuna.load_study(study_name="eshpc-tune-baseline", storage=f"sqlite:///{tmp_path / name}")
        return [t.params for t in sorted(st.trials, key=lambda t: t.number)]

    pa, pb, pc = params("a.db"), params("b.db"), params("c.db")
    assert pa == pb
    assert pa[0] == pc[0] == default_params("baseline")  # every study starts from the configuration of record
    assert pa[1] != pc[1]
    assert a["pareto_front"] == b["pareto_front"] and a["chosen"] == b["chosen"]
    with pytest.raises(ValueError, match="another seed"):
        tune("baseline", 13, study=tmp_path / "a.db", seed=9, **kw)
    with pytest.raises(ValueError, match="not a database|cannot open"):
        (tmp_path / "junk.db").write_text("not sqlite")
        tune("baseline", 1, study=tmp_path / "junk.db", **kw)


def test_bad_tuning_files_give_a_clear_error(tmp_path):
    good = {"format": FORMAT, "controller": "baseline", "chosen": {"params": default_params("baseline")},
            "pareto_front": []}
    p = tmp_path / "t.json"
    p.write_text(json.dumps(good))
    assert load_tuned_config(p).baseline == BaselineWeights()
    cases = [("not json {", "not a JSON file"), (json.dumps({"format": "other"}), "not an eshpc tuning result"),
             (json.dumps({**good, "controller": "geometric"}), "'controller'"),
             (json.dumps({**good, "chosen": {}}), "chosen.params"),
             (json.dumps({**good, "chosen": {"params": {**default_params("baseline"), "extra": 1.0}}}), "unknown"),
             (json.dumps({**good, "chosen": {"params": {**default_params("baseline"), "omega": 1e9}}}), "omega"),
             (json.dumps({**good, "chosen": {"params": {**default_params("baseline"), "omega": "x"}}}), "omega")]
    for text, msg in cases:
        p.write_text(text)
        with pytest.raises(ValueError, match=msg) as exc:
            load_tuned_config(p)
        assert str(p) in str(exc.value)
    with pytest.raises(ValueError, match="no tuning result"):
        load_tuned_config(tmp_path / "missing.json")


@pytest.mark.slow
def test_a_real_budget_2_study_saves_resumes_and_repeats(tmp_path):
    doc = tune("baseline", 2, study=tmp_path / "s.db", seed=3, tuning_set=SHORT, progress=False)
    out = tmp_path / "tuned-baseline.json"
    assert doc["new_trials"] == 2 and doc["saved"] == str(out) and out.is_file()
    saved = load_tuning(out)
    assert saved["budget"] == 2 and saved["tuning_set"] == SHORT.to_dict() and saved["environment"]["packages"]
    assert saved["chosen"]["trial"] in {e["trial"] for e in saved["pareto_front"]}
    assert saved["default"]["params"] == default_params("baseline")
    for e in saved["pareto_front"]:
        assert math.isfinite(e["values"]["payload_rmse_m"]) and e["failed_flights"] == 0
    assert load_tuned_config(out) == config_from_params("baseline", saved["chosen"]["params"])
    assert tune("baseline", 2, study=tmp_path / "s.db", seed=3, tuning_set=SHORT, progress=False)["new_trials"] == 0
    assert tune("baseline", 3, study=tmp_path / "s.db", seed=3, tuning_set=SHORT, progress=False)["new_trials"] == 1
    again = tune("baseline", 2, study=tmp_path / "fresh.db", seed=3, tuning_set=SHORT, progress=False,
                 out=tmp_path / "again.json")
    assert again["pareto_front"] == saved["pareto_front"]  # the same proposals, the same flights


def test_the_committed_configurations_were_tuned_equally_and_load():
    """The configurations Table I's 'tuned' variant flies: both present, tuned with the same
    budget, seed and tuning set, valid inside their search spaces, and each the one its own
    selection rule picks from its own front."""
    from eshpc.study.table1 import tuned_config, tuned_config_path
    from eshpc.study.tuning import load_tuning, same_conditions

    docs = [load_tuning(tuned_config_path(c)) for c in ("es-hpc-mpc", "baseline")]
    same_conditions(*docs)
    for doc in docs:
        assert doc["budget"] >= 10 and len(doc["pareto_front"]) >= 1
        cfg = tuned_config(doc["controller"])
        assert cfg != type(cfg)()  # the tuning moved the configuration of record
        # the rule written out again: in view wherever some trial keeps it, then the lowest RMSE
        scen = doc["tuning_set"]["scenarios"]
        kept = [sc for sc in scen if any(t["per_scenario"][sc]["neg_min_h_m2"] <= 0 for t in doc["trials"])]
        pick = sorted(doc["trials"], key=lambda t: (sum(t["per_scenario"][sc]["neg_min_h_m2"] > 0 for sc in kept),
                                                    t["values"]["payload_rmse_m"], t["trial"]))[0]
        assert pick["trial"] == doc["chosen"]["trial"]
        assert next(e for e in doc["pareto_front"] if e["trial"] == pick["trial"])["params"] == doc["chosen"]["params"]
        # every trial's per-scenario objectives are kept (the book's per-scenario fronts), and they
        # add up to the trial's objectives (four scenarios of four flights each)
        assert len(doc["trials"]) == doc["trials_used"] == doc["budget"]
        for t in doc["trials"]:
            per = t["per_scenario"]
            assert set(per) == set(doc["tuning_set"]["scenarios"])
            assert np.mean([v["payload_rmse_m"] for v in per.values()]) == pytest.approx(t["values"]["payload_rmse_m"])
            assert max(v["neg_min_h_m2"] for v in per.values()) == pytest.approx(t["values"]["neg_min_h_m2"])


def test_per_scenario_objectives_add_up_to_the_trials_and_give_each_scenarios_front():
    """The per-scenario values the result keeps: on scenarios of equal size their mean RMSE is
    the trial's RMSE objective and their largest -min h its violation objective (as _score
    computes them over all flights, failures penalised); the per-scenario front is the set of
    points no other trial beats on both, worked out by hand for four made-up trials."""
    from types import SimpleNamespace

    from eshpc.study.tuning import H_PENALTY_M2, RMSE_PENALTY_M, _scenario_values, _score, scenario_pareto_points

    rng = np.random.default_rng(3)
    flights = [{"scenario": sc, "payload_rmse_m": float(rng.uniform(0.01, 0.1)), "min_h": float(rng.uniform(-0.05, 0.1)),
                "violation": False, "error": None} for sc in ("ideal", "mass", "force", "moment") for _ in range(4)]
    flights[5] = {"scenario": "mass", "payload_rmse_m": None, "min_h": None, "violation": None, "error": "boom"}
    values, attrs = _score(flights)
    per = _scenario_values(SimpleNamespace(user_attrs=attrs))
    assert set(per) == {"ideal", "mass", "force", "moment"}
    assert np.mean([v["payload_rmse_m"] for v in per.values()]) == pytest.approx(values[0], rel=1e-12)
    assert max(v["neg_min_h_m2"] for v in per.values()) == pytest.approx(values[1], rel=1e-12)
    assert per["mass"]["neg_min_h_m2"] == H_PENALTY_M2
    ok = [f["payload_rmse_m"] for f in flights if f["scenario"] == "mass" and not f["error"]]
    assert per["mass"]["payload_rmse_m"] == pytest.approx((sum(ok) + RMSE_PENALTY_M) / 4)

    pts = {0: (0.05, 0.02), 1: (0.04, 0.03), 2: (0.06, 0.01), 3: (0.05, 0.04)}  # 3 is beaten by 0 (and 1)
    doc = {"controller": "baseline", "chosen": {"trial": 1},
           "trials": [{"trial": k, "per_scenario": {"force": {"payload_rmse_m": a, "neg_min_h_m2": b}}}
                      for k, (a, b) in pts.items()]}
    front, chosen = scenario_pareto_points(doc, "force")
    assert front == sorted([pts[0], pts[1], pts[2]]) and chosen == pts[1]
    with pytest.raises(ValueError, match="per-scenario"):
        scenario_pareto_points(doc, "moment")


def test_front_relation_on_hand_made_fronts():
    from eshpc.study.tuning import front_relation

    a = [(1.0, 3.0), (2.0, 1.0)]
    assert front_relation(a, [(1.5, 3.0), (2.0, 2.0)]) == "dominates"
    assert front_relation([(1.5, 3.0), (2.0, 2.0)], a) == "dominated"
    assert front_relation(a, [(0.5, 4.0)]) == "neither"   # b wins on RMSE at one end
    assert front_relation(a, list(a)) == "equal"
    with pytest.raises(ValueError):
        front_relation([], a)


def test_a_speeds_scenarios_share_their_start_with_the_same_results():
    """A trial's ideal, force and moment flights of one speed are flown as branches of one flight
    (eshpc.study.sweep.fly_group): the summaries are those of flights flown one by one, all but the wall time."""
    cfg = tuning.config_from_params("baseline", tuning.default_params("baseline"))
    tset = TuningSet(speeds=TUNING_SPEEDS[:1], seeds=TUNING_SEEDS[:1], scenarios=("ideal", "mass", "force", "moment"),
                     duration=2.5, disturbance_start=1.0)
    flights = tset.flights("baseline", cfg)
    groups = [tuple(flights[i] for i in g) for g in sweep.branch_groups(tuning.TUNING, flights)]
    assert sorted(len(g) for g in groups) == [1, 3]
    together = {f: r for g in groups for f, r in zip(g, sweep.fly_group(tuning.TUNING, g))}
    for f in flights:
        alone = sweep.fly_item(tuning.TUNING, f)
        assert {k: v for k, v in together[f].items() if k != "wall_s"} == {k: v for k, v in alone.items() if k != "wall_s"}


# -- the wide search space (issue #32 item 4) -------------------------------------------------------

def test_the_wide_space_reaches_the_methods_own_knobs_and_starts_from_the_configuration_of_record():
    from eshpc.study.tuning import Choice, SPACES, WIDE_SEARCH_SPACES

    wide = WIDE_SEARCH_SPACES["es-hpc-mpc"]
    assert wide["clf_slack_lin"].low <= 1e-3 and wide["clf_slack_lin"].high >= 1e4  # cheap to effectively hard
    assert isinstance(wide["clf_variant"], Choice) and set(wide["clf_variant"].choices) == {
        "paper", "commanded", "coupled", "commanded+coupled"}
    assert SPACES["wide"]["baseline"] is SEARCH_SPACES["baseline"]  # the baseline keeps its own knobs
    # the first trial of a wide study is the configuration of record itself, gains included
    assert config_from_params("es-hpc-mpc", default_params("es-hpc-mpc", "wide"), "wide") == \
        config_from_params("es-hpc-mpc", default_params("es-hpc-mpc"))
    assert config_from_params("es-hpc-mpc", default_params("es-hpc-mpc", "wide"), "wide").gains == MpcConfig().gains


def test_every_point_of_the_wide_space_has_positive_definite_bounds_and_decay():
    """Sampled corners and random points: the V bounds (Q lower) and the decay matrices W are positive
    definite (an independent check of the gains rule: eigenvalues of the matrices the paper prints),
    and a coupled decay's W_c too."""
    import numpy as np

    from eshpc.control.clf_variants import coupled_decay_matrix
    from eshpc.control.lyapunov import bound_matrices
    from eshpc.params import SystemParams
    from eshpc.study.tuning import WIDE_SEARCH_SPACES, Choice

    P = SystemParams()
    space = WIDE_SEARCH_SPACES["es-hpc-mpc"]
    rng = np.random.default_rng(7)
    for _ in range(60):
        p = {k: (v.choices[rng.integers(len(v.choices))] if isinstance(v, Choice) else
                 float(np.exp(rng.uniform(np.log(v.low), np.log(v.high)))) if v.log else float(rng.uniform(v.low, v.high)))
             for k, v in space.items()}
        cfg = config_from_params("es-hpc-mpc", p, "wide")
        m = bound_matrices(cfg.gains, P)
        for name in ("Q1_lower", "Q2_lower", "L1_lower", "W1", "W2", "W3"):
            assert np.linalg.eigvalsh(m[name]).min() > 0, (name, p)
        if cfg.clf_variant.decay == "coupled" and p["w_att"] < 100:
            assert np.linalg.eigvalsh(coupled_decay_matrix(cfg.gains, P, cfg.clf_variant.bound(P))).min() > 0, p
        assert cfg.clf_nodes == (None if p["clf_nodes"] == cfg.N else p["clf_nodes"])


def test_the_horizon_space_gives_both_controllers_the_same_horizon_knobs_and_starts_from_record():
    """Issue #32 item 6: N and dt are tuned by both controllers, from the same choices; every node step
    is a whole number of control periods (the MPC refuses any other), and the first trial is the
    configuration of record, so a horizon study starts where the wide one did."""
    from eshpc.control.mpc import EsHpcMpc
    from eshpc.params import SystemParams
    from eshpc import Hover, flat_reference
    from eshpc.study.tuning import HORIZON_SEARCH_SPACES, SPACES, WIDE_SEARCH_SPACES

    es, bl = HORIZON_SEARCH_SPACES["es-hpc-mpc"], HORIZON_SEARCH_SPACES["baseline"]
    for k in ("horizon_nodes", "node_periods"):
        assert es[k] == bl[k]
    assert set(es) - set(WIDE_SEARCH_SPACES["es-hpc-mpc"]) == {"horizon_nodes", "node_periods"}
    assert set(bl) - set(SEARCH_SPACES["baseline"]) == {"horizon_nodes", "node_periods"}
    assert SPACES["horizon"] is HORIZON_SEARCH_SPACES
    assert config_from_params("es-hpc-mpc", default_params("es-hpc-mpc", "horizon"), "horizon") == \
        config_from_params("es-hpc-mpc", default_params("es-hpc-mpc", "wide"), "wide")
    assert config_from_params("baseline", default_params("baseline", "horizon"), "horizon") == MpcConfig(
        baseline=config_from_params("baseline", default_params("baseline")).baseline)
    params = SystemParams()
    ref = flat_reference(params, Hover(duration=1.0))
    for n in es["horizon_nodes"].choices:
        for k in es["node_periods"].choices:
            p = {**default_params("es-hpc-mpc", "horizon"), "horizon_nodes": n, "node_periods": k, "clf_nodes": 5}
            cfg = config_from_params("es-hpc-mpc", p, "horizon")
            assert cfg.N == n and cfg.dt == pytest.approx(k / 150, abs=1e-15)
            assert cfg.clf_nodes == (None if n <= 5 else 5)
            EsHpcMpc(params, ref, cfg, verbose=False)  # a step of whole control periods: accepted
            bcfg = config_from_params("baseline", {**default_params("baseline", "horizon"), "horizon_nodes": n,
                                                   "node_periods": k}, "horizon")
            assert (bcfg.N, bcfg.dt) == (cfg.N, cfg.dt)
    p = {**default_params("es-hpc-mpc", "horizon"), "horizon_nodes": 40}
    assert config_from_params("es-hpc-mpc", p, "horizon").clf_nodes is None  # 'all' is every node of any N
    with pytest.raises(ValueError, match="horizon_nodes must be one of"):
        config_from_params("baseline", {**default_params("baseline", "horizon"), "horizon_nodes": 25}, "horizon")


def test_a_choice_outside_its_choices_says_what_is_valid():
    bad = {**default_params("es-hpc-mpc", "wide"), "clf_variant": "sideways"}
    with pytest.raises(ValueError, match="clf_variant must be one of"):
        config_from_params("es-hpc-mpc", bad, "wide")
    with pytest.raises(ValueError, match="unknown search space"):
        default_params("es-hpc-mpc", "huge")


def test_the_record_space_binds_a_study_to_the_settings_it_always_had():
    from eshpc.study.tuning import _settings

    assert "space" not in _settings("baseline", 0, TuningSet())
    assert _settings("baseline", 0, TuningSet(), "wide")["space"] == "wide"  # a wide study is another study


def test_best_so_far_follows_the_selection_rule_and_flattening_is_a_stated_rule():
    from eshpc.study.tuning import best_so_far, flattened

    vals = [(0.30, 0.01), (0.20, -0.01), (0.25, -0.02), (0.10, 0.05), (0.15, -0.03), (0.149, -0.01),
            (0.16, -0.05), (0.149, -0.01), (0.148, -0.02), (0.1475, -0.02), (0.2, 0.0), (0.3, -0.1)]
    doc = {"trials": [_row(i, a, ideal=b, force=0.2) for i, (a, b) in enumerate(vals)]}
    curve = best_so_far(doc)
    # by hand: trial 0 alone (nothing attainable yet: the lowest RMSE), then the ones in view by RMSE
    assert [c["trial"] for c in curve] == [0, 1, 1, 1, 4, 5, 5, 5, 8, 9, 9, 9]
    assert [c["left_view"] for c in curve[:2]] == [0, 0]
    assert flattened(curve)  # 0.148 -> 0.1475 over the last quarter: under 2 %
    assert not flattened(curve[:6])  # too short to say
    steep = [{**c, "payload_rmse_m": 1.0 / c["k"]} for c in curve]
    assert not flattened(steep)
    with pytest.raises(ValueError, match="per-scenario"):
        best_so_far({"trials": [{"trial": 0, "values": {"payload_rmse_m": 0.1, "neg_min_h_m2": 0.0}}]})


def test_a_study_row_reads_the_chosen_configuration_and_the_budget_rule(tmp_path):
    from eshpc.study.tuning import study_row

    params = {**default_params("es-hpc-mpc", "wide"), "clf_variant": "commanded", "clf_nodes": 1}
    trials = [_row(i, 0.1 - 0.001 * min(i, 3), ideal=-0.01) for i in range(12)]
    doc = {"controller": "es-hpc-mpc", "space": "wide", "seed": 2, "trials_used": 12, "trials": trials,
           "chosen": {"trial": 3, "params": params, "values": trials[3]["values"]}}
    row = study_row(doc)
    assert row["V"] == "commanded R_c, block-diagonal W" and row["CLF nodes"] == 1 and row["in view"]
    assert row["payload RMSE [cm]"] == pytest.approx(9.7) and row["budget enough"]
    assert "N" not in row  # the wide space does not tune the horizon
    hp = {**default_params("baseline", "horizon"), "horizon_nodes": 40, "node_periods": 6}
    hrow = study_row({**doc, "controller": "baseline", "space": "horizon",
                      "chosen": {"trial": 3, "params": hp, "values": trials[3]["values"]}})
    assert (hrow["N"], hrow["dt [s]"]) == (40, pytest.approx(0.04)) and "V" not in hrow


def test_selection_summary_says_where_on_the_front_each_rule_chose():
    from eshpc.study.tuned import selection_summary

    def doc(rows):
        front = [{"trial": r["trial"], "values": r["values"]} for r in rows]
        return {"controller": "baseline", "pareto_front": front, "trials": rows, "chosen": {"trial": 0}}

    # a front where nobody stays in view under the force: the previous rule took its far end
    rows = [_row(0, 0.03, ideal=-0.01, force=0.05), _row(1, 0.05, ideal=-0.01, force=0.01),
            _row(2, 0.08, ideal=-0.01, force=0.002)]
    sm = selection_summary(doc(rows))
    assert sm == {"attainable": ["ideal"], "unattainable": ["force"], "front": 3, "trial": 0, "rmse_rank": 1,
                  "end": "lowest RMSE", "previous_trial": 2, "previous_rank": 3, "previous_end": "highest RMSE"}
    # the rule's choice off the saved front has no place on it
    off = doc(rows)
    off["pareto_front"] = off["pareto_front"][1:]
    assert selection_summary(off)["rmse_rank"] is None


def test_reselection_chooses_from_the_saved_trials_and_keeps_the_earlier_choice():
    from eshpc.study.tuned import SELECTION_RULE, reselected

    params = [{**default_params("baseline"), "omega": w} for w in (0.5, 1.0, 2.0)]
    rows = [_row(0, 0.03, ideal=-0.01, force=0.05), _row(1, 0.05, ideal=-0.01, force=0.01),
            _row(2, 0.08, ideal=-0.01, force=0.002)]
    front = [{"trial": r["trial"], "params": p, "values": r["values"]} for r, p in zip(rows, params)]
    doc = {"controller": "baseline", "selection_rule": "old", "pareto_front": front, "trials": rows,
           "chosen": {**front[2]}}
    new = reselected(doc)
    assert new["chosen"]["trial"] == 0 and new["chosen"]["params"]["omega"] == 0.5
    assert new["chosen"]["mpc_config"] == config_from_params("baseline", params[0]).to_dict()
    assert new["reselection"] == {"previous_rule": "old", "previous_trial": 2} and new["selection_rule"] == SELECTION_RULE
    assert reselected(new)["reselection"] == new["reselection"]  # choosing again changes nothing
    doc["pareto_front"] = front[1:]  # the rule's trial has no saved parameters
    with pytest.raises(ValueError, match="not on the saved Pareto front"):
        reselected(doc)


def test_committed_studies_are_chosen_by_the_current_rule():
    """Every committed result says the current rule chose it, and choosing again from its own saved
    trials (an independent path: the rule on the saved rows, not tune's optuna objects) agrees."""
    from eshpc.study.tuned import SELECTION_RULE, WIDE_STUDY_SEEDS, reselected, tuned_config_path

    for c in ("es-hpc-mpc", "baseline"):
        for k in (None, *WIDE_STUDY_SEEDS):
            doc = load_tuning(tuned_config_path(c, k))
            assert doc["selection_rule"] == SELECTION_RULE, (c, k)
            assert reselected(doc)["chosen"]["trial"] == doc["chosen"]["trial"], (c, k)


def test_reduction_band_spans_every_pair_of_front_configurations():
    from eshpc.study.tuning import reduction_band

    ts = {"budget": 3, "seed": 0, "tuning_set": {"scenarios": ["ideal", "force"]}}

    def doc(c, pts):  # pts: (trial, ideal rmse, force rmse, ideal -min h)
        rows = [{"trial": n, "values": {"payload_rmse_m": (a + b) / 2, "neg_min_h_m2": 0.1},
                 "per_scenario": {"ideal": {"payload_rmse_m": a, "neg_min_h_m2": h},
                                  "force": {"payload_rmse_m": b, "neg_min_h_m2": 0.1}}} for n, a, b, h in pts]
        return {**ts, "controller": c, "trials": rows,
                "pareto_front": [{"trial": r["trial"], "values": r["values"]} for r in rows]}
    es = doc("es-hpc-mpc", [(0, 0.01, 0.10, -0.01), (1, 0.02, 0.08, -0.01)])
    bl = doc("baseline", [(0, 0.015, 0.05, -0.01), (1, 0.03, 0.04, 0.02)])
    band = reduction_band(es, bl)
    # ideal: pairs give 100(b - e)/b for e in {1, 2}, b in {1.5, 3} cm: -33, +33, +67, +33
    assert band["ideal"]["low"] == pytest.approx(-100 / 3) and band["ideal"]["high"] == pytest.approx(200 / 3)
    assert band["ideal"]["sign"] == "open" and band["ideal"]["pairs"] == 4
    assert band["force"]["sign"] == "-" and band["force"]["high"] == pytest.approx(-60)
    assert band["force"]["in_view"] == {"es-hpc-mpc": False, "baseline": False}
    # the chosen pair: ES trial 1 (both in view; the lower RMSE over both scenarios, 5 cm against 5.5),
    # baseline trial 0 (trial 1 leaves the view in the ideal flights, where trial 0 keeps it)
    assert band["ideal"]["chosen"] == pytest.approx(100 * (0.015 - 0.02) / 0.015)
    with pytest.raises(ValueError, match="differ in budget"):
        reduction_band(es, {**bl, "budget": 4})


def test_the_reselection_tool_checks_and_rewrites_atomically(tmp_path, capsys):
    import json
    import shutil

    from tools.reselect_tuning import main

    from eshpc.study.tuned import tuned_config_path

    committed = tuned_config_path("baseline")
    assert main(["--check", str(committed)]) == 0  # the committed file is what the rule chooses
    old = json.loads(committed.read_text(encoding="utf-8"))
    old["selection_rule"], old["chosen"] = "old", next(e for e in old["pareto_front"] if e["trial"] != old["chosen"]["trial"])
    path = tmp_path / "t.json"
    path.write_text(json.dumps(old), encoding="utf-8")
    assert main(["--check", str(path)]) == 1 and json.loads(path.read_text())["selection_rule"] == "old"
    assert main([str(path)]) == 0
    new = json.loads(path.read_text())
    assert new["chosen"]["trial"] == json.loads(committed.read_text())["chosen"]["trial"]
    assert new["reselection"]["previous_rule"] == "old"
    shutil.copy(path, tmp_path / "again.json")
    assert main(["--check", str(tmp_path / "again.json")]) == 0
    (tmp_path / "bad.json").write_text("{}", encoding="utf-8")
    assert main([str(tmp_path / "bad.json")]) == 2
    assert "not an eshpc tuning result" in capsys.readouterr().err
