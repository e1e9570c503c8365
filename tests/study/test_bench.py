"""``python -m eshpc bench`` runs end to end and reports what it says it measures. No timing is
asserted (a benchmark, not a timed test): only that every number is there and finite."""

import json
import math

import pytest

pytestmark = pytest.mark.slow


def test_quick_bench_reports_every_measurement():
    from eshpc.study.bench import format_bench, run_bench

    r = json.loads(json.dumps(run_bench(quick=True, progress=False)))  # JSON-serialisable
    assert r["condensing"] in ("c", "numpy")
    for name in ("es-hpc-mpc", "baseline"):
        s = r["controllers"][name]
        for k in ("median_ms", "p95_ms", "p99_ms", "max_ms", "linearize_median_ms", "condense_median_ms",
                  "qp_median_ms"):
            assert math.isfinite(s[k]) and s[k] > 0, (name, k)
        assert s["median_ms"] <= s["p95_ms"] <= s["p99_ms"] <= s["max_ms"]
        assert s["failures"] == 0
    assert set(r["horizon_sweep"]) == {"10", "20", "40"}
    # every committed tuned configuration, both MPCs, flown with its own horizon
    from eshpc.study.tuned import CONFIGS, mpc_config

    tc = r["tuned_configs"]
    assert {(s["config"], s["controller"]) for s in tc.values()} == {
        (c, m) for c in CONFIGS if c != "default" for m in ("es-hpc-mpc", "baseline")}
    for s in tc.values():
        cfg = mpc_config(s["controller"], s["config"])
        assert (s["N"], s["dt_s"]) == (cfg.N, cfg.dt) and s["median_ms"] <= s["p95_ms"] <= s["p99_ms"]
    if r["condensing"] == "c":
        ab = r["condensing_ab"]
        assert set(ab) == {"20", "40"} and all(len(ab[n][p]["step_median_ms"]) == 2 for n in ab for p in ("c", "numpy"))
    ef = r["estimated_flight"]
    parts = sum(ef[f"{p}_s"] for p in ("controller", "plant", "sensors", "estimator", "runner"))
    assert 0 < parts <= ef["loop_s"] * 1.001 and ef["wall_s"] >= ef["loop_s"]
    text = format_bench(r)
    assert "The committed tuned configurations" in text
    assert "horizon sweep" in text and ("C kernels against numpy + LAPACK" in text or r["condensing"] == "numpy")
