"""Every study's numbers stay what they were: small runs of Table I (with its store and
variants), the limit map, the fault flights and a two-trial tuning study, compared with the
results the code gave when this file's data were recorded (``tests/data/study_results.json``).

Guards refactors of the sweep machinery (the sweep runner, the studies' adapters, the store):
a change there must not move a single result. The flights are 2.5-4.5 s long, far from where
rounding parts twin flights (:mod:`eshpc.study.twins`), so another CPU's rounding stays below
the relative tolerance; a behaviour change moves them by far more. After a deliberate change
of the studies' behaviour, record the data again (and say why in the commit)::

    ESHPC_RECORD_STUDY_RESULTS=1 .venv/bin/python -m pytest tests/study/test_study_results.py
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path

import pytest

from eshpc.atomic import write_text

DATA = Path(__file__).resolve().parents[1] / "data" / "study_results.json"
RTOL = 1e-6
#: fields that are wall-clock times or paths, not results
VOLATILE = ("wall_s", "max_step_ms", "median_step_ms", "run_wall_s", "saved", "study", "created", "environment",
            "date", "record", "reference")


def _clean(x):
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items() if k not in VOLATILE}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return repr(x)
    if hasattr(x, "item") and not isinstance(x, (str, bytes)):  # numpy scalars
        return _clean(x.item())
    return x if isinstance(x, (str, int, float, bool, type(None))) else str(x)


def study_results() -> dict:
    """The small runs, as JSON-ready dicts."""
    from eshpc.study import robustness, tuning
    from eshpc.study.table1 import protocol_trials, run_table1, trials
    from eshpc.study.trial_store import TrialStore

    out = {}
    grid = protocol_trials(1, seeds=1, duration=3.0, disturbance_start=1.5)
    grid += trials(1, controllers=("baseline", "es-hpc-mpc"), scenarios=("force", "ideal"), variant="force-0.7N",
                   duration=3.0, disturbance_start=1.5)
    grid += trials(1, controllers=("es-hpc-mpc",), scenarios=("ideal", "force"), variant="no-cbf", duration=3.0,
                   disturbance_start=1.5)
    out["table1"] = _clean(run_table1(grid, jobs=1, progress=False))
    with tempfile.TemporaryDirectory() as d:
        first = run_table1(grid[:4], jobs=2, progress=False, store=TrialStore(d, "table1"))
        store = TrialStore(d, "table1")
        again = run_table1(grid[:4], jobs=1, progress=False, store=store)
        out["table1_store"] = [_clean(first), _clean(again), store.reused]
    kw = dict(controllers=("baseline", "es-hpc-mpc"), forces=(1.8,), directions=("+x", "-z"), moments=(0.16,),
              mass_factors=(1.0, 1.5), duration=3.0)
    out["limit_map"] = _clean(robustness.limit_map(**kw))
    out["faults"] = _clean(robustness.fault_flights(faults=("none", "QP fails for 1 s"), duration=4.5))
    with tempfile.TemporaryDirectory() as d:
        tset = tuning.TuningSet(speeds=tuning.TUNING_SPEEDS[:2], seeds=tuning.TUNING_SEEDS[:2], duration=2.5,
                                disturbance_start=1.0)
        doc = tuning.tune("baseline", 2, study=Path(d) / "s.db", tuning_set=tset, progress=False)
        out["tune"] = _clean({k: doc[k] for k in ("chosen", "failed_flights", "trials")})
    return out


def _differences(a, b, where="") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            return [f"{where}: keys {sorted(set(a) ^ set(b))} differ"]
        return [d for k in a for d in _differences(a[k], b[k], f"{where}.{k}" if where else k)]
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{where}: {len(a)} against {len(b)} entries"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in _differences(x, y, f"{where}[{i}]")]
    if isinstance(a, float) and isinstance(b, (int, float)) and not isinstance(b, bool):
        return [] if math.isclose(a, b, rel_tol=RTOL, abs_tol=1e-12) else [f"{where}: {a!r} against {b!r}"]
    return [] if a == b else [f"{where}: {a!r} against {b!r}"]


@pytest.mark.slow
def test_every_study_gives_the_results_it_gave():
    now = study_results()
    if os.environ.get("ESHPC_RECORD_STUDY_RESULTS") == "1":
        write_text(DATA, json.dumps(now, indent=1, sort_keys=True) + "\n")
        pytest.skip(f"recorded {DATA}")
    recorded = json.loads(DATA.read_text(encoding="utf-8"))
    diffs = _differences(now, recorded)
    assert not diffs, f"{len(diffs)} results moved, e.g.:\n" + "\n".join(diffs[:15])


def test_the_comparison_sees_a_moved_result():
    a = {"t": [{"rmse": 0.05, "error": None}], "n": 3}
    assert _differences(a, a) == []
    assert _differences(a, {"t": [{"rmse": 0.05 * (1 + 1e-9), "error": None}], "n": 3}) == []
    assert _differences(a, {"t": [{"rmse": 0.0501, "error": None}], "n": 3}) == ["t[0].rmse: 0.05 against 0.0501"]
    assert _differences(a, {"t": [], "n": 3}) == ["t: 1 against 0 entries"]
