"""The simulation study (Table I): the trial grid, aggregation against hand-computed numbers,
failing trials reported, determinism serial vs parallel, the variants."""

import json
import math

import numpy as np

import pytest

from eshpc.control.mpc import MpcConfig
from eshpc.study.table1 import PAPER_TABLE1, VARIANTS, Trial, aggregate, run_trial, trials, variant_options, write_results


def test_trial_grid_and_validation():
    t = trials(20)
    assert len(t) == 20 * 3 * 4
    speeds = sorted({x.speed for x in t})
    assert speeds[0] == 1.5 and speeds[-1] == 3.5 and len(speeds) == 20
    assert len({x.seed for x in t if x.scenario == "ideal" and x.controller == "baseline"}) == 20
    with pytest.raises(ValueError, match="scenario"):
        trials(2, scenarios=("wind",))
    with pytest.raises(ValueError, match="n_trials"):
        trials(0)


def test_aggregate_against_hand_computed_numbers(tmp_path):
    res = []
    for ctrl, vals, viol in (("es-hpc-mpc", [0.05, 0.07], [False, False]), ("baseline", [0.1, 0.14], [True, False])):
        for i, (v, h) in enumerate(zip(vals, viol)):
            res.append({"scenario": "force", "controller": ctrl, "index": i, "payload_rmse_m": v, "violation": h,
                        "final_error_m": 0.8 if v > 0.12 else 0.1, "min_quad_height_m": 1.4})
    res.append({"scenario": "force", "controller": "baseline", "index": 2, "payload_rmse_m": math.nan,
                "violation": None, "error": "RuntimeError: boom"})
    rows = {r["controller"]: r for r in aggregate(res)}
    es, bl = rows["es-hpc-mpc"], rows["baseline"]
    assert es["rmse_mean_m"] == pytest.approx(0.06) and es["rmse_std_m"] == pytest.approx(0.0141421356)
    assert bl["failed"] == 1 and bl["violation_rate"] == pytest.approx(0.5)
    # outcome classes by classify's rules: the error is crashed, the 0.14 m flight ends 0.8 m off
    assert bl["outcomes"] == {"ok": 0, "left view": 1, "diverged": 1, "crashed": 1} and bl["failed_flights"] == 2
    assert es["outcomes"]["ok"] == 2 and es["failed_flights"] == 0
    assert es["reduction_pct"] == pytest.approx(50.0)
    assert es["paper_reduction_pct"] == PAPER_TABLE1["force"]["reduction"]
    paths = write_results(res, list(rows.values()), tmp_path, {"trials": 2})
    data = json.loads(open(paths["json"]).read())
    assert data["format"] == "eshpc-table1/1" and data["environment"]["packages"]["numpy"]


def test_a_failing_trial_is_reported_not_raised():
    bad = Trial("ideal", "geometric", -1.0, 0, 0, 1.0, "ideal", 6.0)  # negative speed: invalid trajectory
    r = run_trial(bad)
    assert r["error"] and "peak_speed" in r["error"] and math.isnan(r["payload_rmse_m"])


@pytest.mark.slow
def test_same_seed_same_numbers_in_serial_and_parallel():
    from eshpc.study.table1 import run_table1

    grid = trials(2, controllers=("baseline", "geometric"), scenarios=("force",), duration=5.0,
                  disturbance_start=2.0)
    a = run_table1(grid, jobs=1, progress=False)
    b = run_table1(grid, jobs=2, progress=False)
    keys = ("payload_rmse_m", "min_h", "violation", "impacts")
    assert [[r[k] for k in keys] for r in a] == [[r[k] for k in keys] for r in b]
    c = run_table1(trials(2, controllers=("geometric",), scenarios=("force",), duration=5.0, disturbance_start=2.0,
                          seed=1), jobs=1, progress=False)
    assert c[0]["payload_rmse_m"] != a[2]["payload_rmse_m"]  # another seed, other sensor noise


def test_variants_are_single_changes_and_validated():
    assert "default" in VARIANTS
    assert variant_options("default", "es-hpc-mpc") == ({}, {"verbose": False, "cfg": MpcConfig()})
    fly_kw, opts = variant_options("horizon-N40", "baseline")
    assert opts["cfg"].N == 40 and fly_kw == {}
    assert variant_options("payload-loop-x2", "baseline") == ({}, {"verbose": False, "cfg": MpcConfig()})  # a CLF change only touches ES
    with pytest.raises(ValueError, match="unknown variant"):
        trials(2, variant="magic")


def test_reduction_interval_is_paired_and_brackets_the_reduction():
    from eshpc.study.table1 import reduction_interval

    rng = np.random.default_rng(1)
    base = [{"index": i, "seed": 7, "payload_rmse_m": float(v)} for i, v in enumerate(rng.uniform(0.05, 0.2, 20))]
    half = [dict(r, payload_rmse_m=0.5 * r["payload_rmse_m"]) for r in base]
    assert reduction_interval(half, base) == pytest.approx([50.0, 50.0])  # a constant ratio: no spread
    noisy = [dict(r, payload_rmse_m=r["payload_rmse_m"] * float(rng.uniform(0.3, 0.9))) for r in base]
    lo, hi = reduction_interval(noisy, base)
    point = 100 * (1 - np.mean([r["payload_rmse_m"] for r in noisy]) / np.mean([r["payload_rmse_m"] for r in base]))
    assert lo < point < hi and 0 < hi - lo < 40
    shuffled = [dict(r, seed=8) for r in base]  # no pair shares (speed, seed): nothing to compare
    assert all(math.isnan(v) for v in reduction_interval(noisy, shuffled))


def test_pushes_are_paired_across_controllers_and_span_the_papers_range():
    from eshpc.study.table1 import push_magnitude

    grid = trials(20, controllers=("es-hpc-mpc", "baseline"), scenarios=("force",), seeds=3)
    assert len(grid) == 120 and len({t.seed for t in grid}) == 60
    by = {}
    for t in grid:
        by.setdefault((t.index, t.seed), set()).add(push_magnitude(t))
    assert all(len(v) == 1 for v in by.values())  # the same push for both controllers of a pair
    pushes = np.array([next(iter(v)) for v in by.values()])
    assert pushes.min() >= 0.5 and pushes.max() <= 0.7 and pushes.std() > 0.03
    with pytest.raises(ValueError, match="seeds"):
        trials(2, seeds=0)


def test_wilson_interval_matches_scipy_and_stays_inside_unit_interval():
    from scipy.stats import binomtest

    from eshpc.study.table1 import wilson_interval
    for k, n in ((0, 3), (1, 3), (3, 3), (2, 20), (7, 40)):
        ref = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
        lo, hi = wilson_interval(k, n)
        assert lo == pytest.approx(ref.low, abs=1e-9) and hi == pytest.approx(ref.high, abs=1e-9)
        assert 0.0 <= lo <= k / n <= hi <= 1.0
    assert all(math.isnan(v) for v in wilson_interval(0, 0))
    with pytest.raises(ValueError, match="0 <= k <= n"):
        wilson_interval(4, 3)


def test_mean_interval_covers_the_true_mean_about_95_percent_of_the_time():
    from eshpc.study.table1 import mean_interval
    rng = np.random.default_rng(7)
    hits = 0
    for i in range(300):
        lo, hi = mean_interval(rng.normal(2.0, 1.0, size=30), resamples=1000, seed=i)
        hits += lo <= 2.0 <= hi
    # the percentile bootstrap of a mean of 30 normal draws under-covers slightly (about 93-94 %)
    assert 0.89 <= hits / 300 <= 0.98
    assert mean_interval([1.0, 1.0, 1.0]) == [1.0, 1.0]
    assert all(math.isnan(v) for v in mean_interval([1.0, float("nan")]))


def _fly_call(trial, monkeypatch):
    """The arguments of fly that fly ``trial`` (the flight itself is not flown)."""
    import eshpc.study.sweep as sweep

    seen = {}

    def fake_fly(*args, **kw):
        seen["call"] = (args, kw)
        raise RuntimeError("not flown")

    monkeypatch.setattr(sweep, "fly", fake_fly)
    run_trial(trial)
    args, kw = seen["call"]
    dist = kw.get("disturbance")
    if isinstance(dist, list):  # StepForce objects: compare what they do
        kw = {**kw, "disturbance": [(d.magnitude, tuple(d.direction), d.start, d.duration, d.target) for d in dist]}
    return args, kw


def test_a_variant_flown_as_the_default_flight_is_the_same_flight(monkeypatch):
    """run_table1 flies each distinct flight once: a variant that changes nothing for a controller
    and scenario is flown as the default trial. That is only right if run_trial would call fly
    with exactly the same arguments for both; checked for every variant, controller and scenario,
    and the ones that do change something must not be merged."""
    from eshpc.study.table1 import SCENARIOS, flown_trial

    merged = kept = 0
    for v in VARIANTS:
        for c in ("es-hpc-mpc", "baseline"):
            for sc in SCENARIOS:
                t = Trial(sc, c, 2.5, 1, 101, 12.0, "estimated", 6.0, v)
                f = flown_trial(t)
                if f == t:
                    kept += 1
                    if v != "default":  # a kept variant really changes the flight
                        assert _fly_call(t, monkeypatch) != _fly_call(Trial(sc, c, 2.5, 1, 101, 12.0, "estimated", 6.0),
                                                                     monkeypatch), (v, c, sc)
                    continue
                merged += 1
                assert f.variant == "default"
                assert _fly_call(f, monkeypatch) == _fly_call(t, monkeypatch), (v, c, sc)
    assert merged > 60 and kept > 40


def test_run_table1_gives_each_trial_its_own_name_and_flies_duplicates_once(monkeypatch):
    import eshpc.study.sweep as sweep
    from dataclasses import asdict

    import eshpc.study.table1 as t1
    import eshpc.study.table1.protocol as protocol

    flown = []

    def fake_run(adapter, group):
        flown.extend(group)
        return [{"payload_rmse_m": 0.01 * trial.index, "error": None, **asdict(trial)} for trial in group]

    monkeypatch.setattr(sweep, "fly_group", fake_run)
    monkeypatch.setattr(protocol, "compile_trial_controllers", lambda trial_list=(): None)
    grid = (trials(2, controllers=("baseline",), scenarios=("ideal",), variant="no-cbf")
            + trials(2, controllers=("baseline",), scenarios=("ideal",)))
    out = t1.run_table1(grid, jobs=1, progress=False)
    assert len(flown) == 2 and {f.variant for f in flown} == {"default"}
    assert [r["variant"] for r in out] == ["no-cbf", "no-cbf", "default", "default"]
    assert [r["payload_rmse_m"] for r in out] == [0.0, 0.01, 0.0, 0.01]


def test_variants_fly_the_duration_and_push_start_they_are_given(monkeypatch):
    from dataclasses import asdict

    import eshpc.study.table1 as t1
    import eshpc.study.table1.protocol as protocol

    seen = []
    monkeypatch.setattr(protocol, "run_table1", lambda tl, **kw: seen.extend(tl) or [
        {"payload_rmse_m": 0.1, "violation": False, "error": None, **asdict(t)} for t in tl])
    t1.run_variants(("default", "no-cbf"), speeds=(2.5,), scenarios=("force",), duration=6.0, disturbance_start=4.0,
                    progress=False)
    assert len(seen) == 4 and {(t.duration, t.disturbance_start) for t in seen} == {(6.0, 4.0)}
    seen.clear()
    t1.run_variants(("default",), speeds=(2.5,), scenarios=("force",), progress=False)
    assert {(t.duration, t.disturbance_start) for t in seen} == {(12.0, t1.TABLE1_PUSH_START_S)}


def test_shared_starts_give_the_results_of_separate_flights():
    """Table I flies one pair's ideal, force and moment trials as branches of one flight (their
    first seconds are the same flight) and the limit map its pushes likewise: every result is
    the one a flight of its own gives, all but the wall-clock fields."""
    import json

    from eshpc.study import robustness
    from eshpc.study.flights import fly, fly_branches
    from eshpc.study.sweep import branch_groups, fly_item
    from eshpc.study.table1 import TABLE1, protocol_trials, run_table1, run_trial

    timing = ("wall_s", "max_step_ms", "median_step_ms")

    def same(a, b):
        return [json.dumps({k: v for k, v in x.items() if k not in timing}, sort_keys=True, default=str)
                for x in a] == [json.dumps({k: v for k, v in x.items() if k not in timing}, sort_keys=True, default=str)
                                for x in b]

    grid = protocol_trials(1, seeds=1, duration=3.0, disturbance_start=1.5)
    groups = branch_groups(TABLE1, grid)
    assert sorted(len(g) for g in groups) == [1, 1, 3, 3]  # mass alone, ideal + force + moment together
    assert same(run_table1(grid, jobs=1, progress=False), [run_trial(t) for t in grid])
    kw = dict(controllers=("baseline",), forces=(1.8,), directions=("+x", "-z"), moments=(0.16,),
              mass_factors=(1.0,), duration=4.0)
    assert len(branch_groups(robustness.ROBUSTNESS, _limit_specs(robustness, kw))) == 1
    grouped = robustness.limit_map(**kw)
    assert same(grouped, [fly_item(robustness.ROBUSTNESS, s) for s in _limit_specs(robustness, kw)])
    with pytest.raises(ValueError, match="may set only"):
        fly_branches("geometric", branches=[{"speed": 2.0}])
    with pytest.raises(ValueError, match="controller_hook"):
        fly_branches("geometric", branches=[{}], controller_hook=lambda c: None)
    (r, _), = fly_branches("geometric", branches=[{"disturbance": "moment", "disturbance_start": 0.5}], duration=1.0)
    r0, _ = fly("geometric", disturbance="moment", disturbance_start=0.5, duration=1.0)
    assert np.array_equal(r.x, r0.x) and r.metadata["flight"] == r0.metadata["flight"]


def _limit_specs(robustness, kw):
    """The specs limit_map flies for ``kw`` (captured from its call of run_specs)."""
    captured = []
    real = robustness.run_specs
    robustness.run_specs = lambda specs, **_: captured.extend(specs) or []
    try:
        robustness.limit_map(**kw)
    finally:
        robustness.run_specs = real
    return captured


def test_the_verdict_rules_use_the_intervals():
    """Tracking: the paper's reduction inside the 95 % interval widened by the tolerance is
    reproduced; an interval across 0 is inconclusive; the sign alone is partly. Violations: a
    claimed 0 % against any measured violation is not reproduced."""
    from eshpc.study.table1.report import TRACKING_TOLERANCE_PTS as tol
    from eshpc.study.table1.report import _tracking_verdict, verdicts

    paper = 56.7
    assert _tracking_verdict(40.0, paper, [30.0, paper - tol + 0.1]) == "reproduced"
    assert _tracking_verdict(40.0, paper, [30.0, paper - tol - 0.1]).startswith("partly")
    assert _tracking_verdict(10.0, paper, [-5.0, 30.0]).startswith("inconclusive")
    assert _tracking_verdict(-20.0, paper, [-30.0, -10.0]) == "not reproduced"
    assert _tracking_verdict(paper - 1.0, paper, None) == "reproduced"  # no interval: within the tolerance
    rows = [{"scenario": s, "controller": c, "variant": "default", "reduction_pct": 50.0,
             "reduction_ci95": [45.0, 60.0], "violation_rate": rate, "violation_ci95": ci}
            for s in ("ideal", "mass", "force", "moment")
            for c, rate, ci in (("es-hpc-mpc", 1.0 if s == "force" else 0.0, [0.6, 1.0] if s == "force" else [0.0, 0.4]),
                                ("baseline", 1.0, [0.6, 1.0]))]
    v = {x["claim"]: x["verdict"] for x in verdicts(rows)}
    assert v["ES-HPC-MPC keeps the payload in view in every trial (0 % violations everywhere)"] == "not reproduced"
    assert v["0.6 N force: the baseline loses the payload from view, ES-HPC-MPC does not"] == "not reproduced"
    assert v["0.04 N m moment: the baseline loses the payload from view, ES-HPC-MPC does not"].startswith("partly")
    # neither violates in a few trials: the baseline's wide interval still holds the paper's 10 %,
    # but that does not show the baseline losing the payload
    few = [dict(r, violation_rate=0.0, violation_ci95=[0.0, 0.5]) for r in rows]
    v = {x["claim"]: x["verdict"] for x in verdicts(few)}
    assert v["0.04 N m moment: the baseline loses the payload from view, ES-HPC-MPC does not"].startswith("inconclusive")
    both = [dict(r, violation_rate=0.1, violation_ci95=[0.05, 0.2]) if r["controller"] == "baseline" else
            dict(r, violation_rate=0.0, violation_ci95=[0.0, 0.05]) for r in rows]
    v = {x["claim"]: x["verdict"] for x in verdicts(both)}
    assert v["0.04 N m moment: the baseline loses the payload from view, ES-HPC-MPC does not"] == "reproduced"


def test_verdicts_across_lines_up_claims_and_flags_the_ones_that_change():
    """Two configurations on the same protocol: a tracking claim whose interval moves from holding
    the paper's reduction to spanning zero changes its verdict; claims whose numbers do not move
    keep theirs; a configuration without the moment scenario leaves that claim's cell empty, which
    is not 'the same'."""
    from eshpc.study.table1 import verdicts_across

    def rows(variant, ideal_ci, scenarios=("ideal", "mass", "force", "moment")):
        return [{"scenario": s, "controller": c, "variant": variant, "reduction_pct": 50.0,
                 "reduction_ci95": ideal_ci if s == "ideal" else [45.0, 60.0],
                 "violation_rate": 0.0 if c == "es-hpc-mpc" else 1.0,
                 "violation_ci95": [0.0, 0.3] if c == "es-hpc-mpc" else [0.7, 1.0], "trials": 10}
                for s in scenarios for c in ("es-hpc-mpc", "baseline")]

    a = rows("wide-s0", [30.0, 60.0])  # holds the paper's +35.5 %
    b = rows("wide-s1", [-10.0, 30.0])  # across 0: inconclusive
    by = {r["claim"]: r for r in verdicts_across(a + b, {"wide-s0": "seed 0", "wide-s1": "seed 1"})}
    ideal = next(k for k in by if k.startswith("ideal model"))
    assert by[ideal]["seed 0"] == "reproduced" and by[ideal]["seed 1"].startswith("inconclusive")
    assert by[ideal]["same"] is False
    mass = next(k for k in by if k.startswith("payload mass"))
    assert by[mass]["same"] is True
    force_view = "0.6 N force: the baseline loses the payload from view, ES-HPC-MPC does not"
    assert by[force_view]["seed 0"] == by[force_view]["seed 1"] and by[force_view]["same"] is True
    c = rows("wide-s2", [45.0, 60.0], scenarios=("ideal", "mass", "force"))
    by = {r["claim"]: r for r in verdicts_across(a + c, {"wide-s0": "seed 0", "wide-s2": "seed 2"})}
    moment = next(k for k in by if k.startswith("0.04 N m moment: ES"))
    assert by[moment]["seed 2"] is None and by[moment]["same"] is False


def test_the_wide_variants_fly_each_seeds_committed_choice():
    """wide-s<k> flies, for each MPC, the configuration of its wide study's JSON of seed k: the
    chosen structure of V and CLF nodes read back from the file itself; an unknown seed is an error."""
    from eshpc.control.clf_variants import CLF_VARIANTS
    from eshpc.study.table1 import TUNED_VARIANTS, tuned_config_path, wide_variant
    from eshpc.study.tuning import WIDE_STUDY_SEEDS

    for k in WIDE_STUDY_SEEDS:
        v = wide_variant(k)
        assert v in TUNED_VARIANTS and v in VARIANTS
        doc = json.loads(tuned_config_path("es-hpc-mpc", k).read_text())
        cfg = variant_options(v, "es-hpc-mpc")[1]["cfg"]
        p = doc["chosen"]["params"]
        assert (cfg.clf_nodes or cfg.N) == min(p["clf_nodes"], cfg.N)
        assert cfg.clf_slack[0] == pytest.approx(p["clf_slack_lin"]) and cfg.decay_gamma == pytest.approx(p["decay_gamma"])
        assert cfg.clf_variant == CLF_VARIANTS[p["clf_variant"]]
        bl = variant_options(v, "baseline")[1]["cfg"]
        q = json.loads(tuned_config_path("baseline", k).read_text())["chosen"]["params"]
        assert bl.baseline.perception == pytest.approx(q["perception"]) and bl.input_weight[0] == pytest.approx(q["input_thrust"])
    with pytest.raises(ValueError, match="no wide-space study seed"):
        wide_variant(7)
