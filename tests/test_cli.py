"""The command line (``python -m eshpc ...``): every subcommand's output, and usage errors
exit 2 with one line and no traceback."""

import json
import os
import subprocess
import sys

import pytest

import eshpc
from eshpc.viz.figures import table1_figure
from eshpc.study.table1 import aggregate, load_rows, verdicts, write_results

from tests.helpers import labelled


def run(*args):
    return subprocess.run([sys.executable, "-m", "eshpc", *args], capture_output=True, text=True, timeout=300)


def test_help_and_usage_errors():
    r = run("--help")
    assert r.returncode == 0 and "simulate" in r.stdout
    r = run("simulate", "--initial", "loop")
    assert r.returncode == 2 and "invalid choice" in r.stderr and "hover" in r.stderr
    assert "Traceback" not in r.stderr
    r = run("simulate", "--duration", "-3")
    assert r.returncode == 2 and "positive" in r.stderr


def test_simulate_save_and_show(tmp_path):
    out = tmp_path / "drop.npz"
    r = run("simulate", "--initial", "drop", "--duration", "1.0", "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["impacts"] == 1 and out.is_file()
    r = run("show", str(out))
    assert r.returncode == 0, r.stderr
    shown = json.loads(r.stdout)
    assert shown["samples"] == 501 and shown["impacts"] == 1 and shown["max_taut_length_error_m"] < 1e-12


def test_check_lock_passes_on_the_locked_environment_and_names_each_difference(tmp_path):
    from tests.helpers import ROOT

    r = run("check-lock", str(ROOT / "constraints.txt"))
    assert r.returncode == 0 and "match" in r.stdout, r.stdout + r.stderr
    bad = tmp_path / "lock.txt"
    bad.write_text("numpy==0.0.1\nno-such-package-eshpc==1.0\n")
    r = run("check-lock", str(bad))
    assert r.returncode == 1 and "numpy: locked at 0.0.1, installed" in r.stderr
    assert "no-such-package-eshpc: locked at 1.0, not installed" in r.stderr and "Traceback" not in r.stderr
    bad.write_text("numpy>=2\n")
    r = run("check-lock", str(bad))
    assert r.returncode == 2 and "not a 'name==version' pin" in r.stderr
    r = run("check-lock", str(tmp_path / "missing.txt"))
    assert r.returncode == 2 and "no such lock file" in r.stderr


def test_show_rejects_foreign_files(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_text("not a record")
    r = run("show", str(bad))
    assert r.returncode == 2 and "not a readable" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.slow
def test_fly_cli_json_and_usage_errors(tmp_path):
    out = tmp_path / "f.npz"
    r = subprocess.run([sys.executable, "-m", "eshpc", "fly", "--controller", "baseline", "--trajectory", "hover",
                        "--duration", "1.0", "--json", "--sensitivity", "--out", str(out)], capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    for key in ("payload_rmse_m", "min_h", "violation", "max_step_ms", "median_step_ms", "fallbacks"):
        assert key in s
    assert s["twin_gap_m"] < 1e-7 and not s["chaotic"]  # the baseline at hover forgets a 1e-9 m start
    assert eshpc.Record.load(out).metadata["summary"]["fallbacks"] == 0
    r = subprocess.run([sys.executable, "-m", "eshpc", "fly", "--disturbance", "gust"], capture_output=True, text=True)
    assert r.returncode == 2 and "force" in r.stderr and "Traceback" not in r.stderr


def test_saved_table1_round_trip_and_foreign_files(tmp_path):
    res = [{"scenario": s, "controller": c, "index": i, "seed": i, "payload_rmse_m": 0.05 + 0.01 * i,
            "rmse_after_ramp_m": 0.04 + 0.01 * i, "violation": i == 1, "min_h": 0.01 - 0.02 * i,
            "clf_active_share": 0.5, "cbf_active_share": 0.25, "slack_share": 0.0}
           for s in ("ideal", "mass", "force", "moment") for c in ("es-hpc-mpc", "baseline") for i in range(2)]
    rows = aggregate(res)
    write_results(res, rows, tmp_path, {"trials": 2})
    assert load_rows(tmp_path) == rows
    v = {x["claim"]: x["verdict"] for x in verdicts(rows)}
    assert v and all(x in ("reproduced", "not reproduced") or x.startswith(("partly", "inconclusive"))
                     for x in v.values())
    # equal errors: the paired interval of a zero reduction spans 0, so no tracking claim is decided
    assert sum(x.startswith("inconclusive") for x in v.values()) == 4
    labelled(table1_figure(rows))
    bad = tmp_path / "other.json"
    bad.write_text(json.dumps({"format": "something-else"}))
    with pytest.raises(ValueError, match="not an eshpc Table I"):
        load_rows(bad)
    r = subprocess.run([sys.executable, "-m", "eshpc", "figures", "--table1", str(bad)], capture_output=True,
                       text=True)
    assert r.returncode == 2 and "not an eshpc Table I" in r.stderr and "Traceback" not in r.stderr


def test_experiment_cli_help_and_usage():
    r = subprocess.run([sys.executable, "-m", "eshpc", "experiment", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "infeasible_step" in r.stdout
    r = subprocess.run([sys.executable, "-m", "eshpc", "experiment", "loop"], capture_output=True, text=True)
    assert r.returncode == 2 and "invalid choice" in r.stderr


@pytest.mark.slow
def test_figures_command_writes_png_and_svg(tmp_path):
    out, rec = tmp_path / "fig", tmp_path / "rec"
    r = subprocess.run([sys.executable, "-m", "eshpc", "figures", "--skip-table1", "--only", "infeasible_step",
                        "--state", "ideal", "--out", str(out), "--records", str(rec)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    for ext in ("png", "svg"):
        assert (out / f"experiment_infeasible_step.{ext}").stat().st_size > 10_000
    saved = json.loads((rec / "infeasible_step.json").read_text())
    assert set(saved["flights"]) == {"aspect_K", "symmetric_K", "baseline"} and saved["settings"]["state"] == "ideal"


@pytest.mark.slow
def test_experiment_command_saves_records_and_animations(tmp_path):
    r = subprocess.run([sys.executable, "-m", "eshpc", "experiment", "line_with_pushes", "--state", "ideal",
                        "--animate", "--json", "--out", str(tmp_path)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    summary = json.loads(r.stdout)
    assert len(summary["animations"]) == 2
    assert all(os.path.getsize(p) > 10_000 for p in summary["animations"])
    from eshpc.sim.record import Record

    rec = Record.load(tmp_path / "line_with_pushes_es-hpc-mpc.npz")
    assert rec.impacts() and rec.metadata["flight"]["state"] == "ideal"


def test_table1_cli_usage_error():
    r = subprocess.run([sys.executable, "-m", "eshpc", "table1", "--trials", "0"], capture_output=True, text=True)
    assert r.returncode == 2 and "--trials" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("args", [["fly", "--speed", "-2"], ["fly", "--controller", "pid"],
                                  ["experiment", "nope"], ["figures", "--only", "nope"], ["table1", "--jobs", "0"],
                                  ["show", "/nonexistent.npz"], ["fly", "--state", "truth"]])
def test_cli_usage_errors_exit_2_with_one_line(args):
    r = subprocess.run([sys.executable, "-m", "eshpc", *args], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, (args, r.returncode, r.stderr)
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) <= 2, r.stderr


@pytest.mark.parametrize("args", [["fly", "--seed", "-1"], ["fly", "--seed", "1.5"], ["experiment", "infeasible_step", "--seed", "-1"],
                                  ["table1", "--seed", "-1"], ["figures", "--trials", "0"], ["figures", "--jobs", "0"],
                                  ["simulate", "--seed", "x"]])
def test_values_the_parser_used_to_let_through_exit_2(args):
    r = run(*args)
    assert r.returncode == 2 and "Traceback" not in r.stderr, (args, r.stderr)
    assert len(r.stderr.strip().splitlines()) == 1 and ("seed" in r.stderr or ">= 1" in r.stderr), r.stderr


def test_out_is_checked_before_any_flying(tmp_path):
    occupied = tmp_path / "a-file"
    occupied.write_text("previous result")
    for args in (["table1", "--out", str(occupied)], ["experiment", "hover_push", "--out", str(occupied)],
                 ["figures", "--out", str(occupied / "below")], ["fly", "--out", str(tmp_path)],
                 ["simulate", "--out", str(occupied / "x.npz")]):
        r = run(*args)
        assert r.returncode == 2 and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, (args, r.stderr)
    assert occupied.read_text() == "previous result"


def test_json_output_is_strict_json(tmp_path):
    """NaN and infinities print as null: a strict parser reads every --json output."""
    r = run("fly", "--controller", "geometric", "--duration", "0.5", "--json")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c} in {r.stdout}"))
    assert summary["max_step_ms"] is None or summary["max_step_ms"] >= 0


@pytest.mark.slow
def test_an_interrupted_table1_resumes_and_a_failed_one_exits_nonzero(tmp_path):
    out = tmp_path / "t1"
    args = ("table1", "--trials", "1", "--seeds", "1", "--duration", "1.0", "--jobs", "1", "--out", str(out), "--json")
    first = run(*args)
    assert first.returncode == 0, first.stderr
    done = sorted((out / "trials").glob("*.json"))
    assert len(done) == 8  # 4 scenarios x the two tuned MPCs, each saved as it finished
    done[0].unlink()        # as if the run had been interrupted before the last trial
    again = run(*args)
    assert again.returncode == 0, again.stderr
    a, b = json.loads(first.stdout), json.loads(again.stdout)
    assert b["reused_trials"] == 7 and b["failed_trials"] == 0 and a["rows"] == b["rows"]
    saved = json.loads((out / "table1.json").read_text())
    assert saved["config"]["variant"] == "tuned" and saved["config"]["seeds_per_speed"] == 1


def test_a_table1_in_which_every_trial_failed_exits_nonzero(tmp_path, monkeypatch, capsys):
    """Every trial failing is an error with its reasons, not a table of NaNs and exit 0."""
    from dataclasses import asdict

    import eshpc.study.sweep as sweep
    import eshpc.study.table1.protocol as protocol
    from eshpc.__main__ import main

    def broken(trial):
        return {"payload_rmse_m": float("nan"), "min_h": float("nan"), "violation": None,
                "error": "RuntimeError: the solver is broken", **asdict(trial)}

    monkeypatch.setattr(sweep, "fly_group", lambda adapter, group: [broken(t) for t in group])
    monkeypatch.setattr(protocol, "compile_trial_controllers", lambda trial_list=(): None)
    code = main(["table1", "--trials", "1", "--jobs", "1", "--out", str(tmp_path / "bad"), "--json"])
    out, err = capsys.readouterr()
    summary = json.loads(out)
    assert code == 1 and "every trial failed" in err
    assert summary["failed_trials"] == summary["trials"] == 40  # 4 scenarios x 5 seeds x the two MPCs
    assert summary["failure_reasons"] == {"RuntimeError: the solver is broken": 40}


def test_tune_usage_errors_and_a_tuning_run(tmp_path, monkeypatch, capsys):
    """tune: settings that cannot fly exit 2 with one line; a run (flights faked) prints its
    summary and saves the result beside the study; a rerun with the same budget runs nothing."""
    import eshpc.study.sweep as sweep
    import eshpc.study.tuning as tuning
    from eshpc.__main__ import main

    r = run("tune", "--controller", "baseline", "--duration", "2.5", "--study", str(tmp_path / "s.db"))
    assert r.returncode == 2 and "does not fit" in r.stderr and "Traceback" not in r.stderr
    r = run("tune", "--controller", "baseline", "--study", str(tmp_path))
    assert r.returncode == 2 and "is a folder" in r.stderr
    r = run("tune", "--controller", "geometric")
    assert r.returncode == 2 and "invalid choice" in r.stderr

    def fake(flight):
        return {"scenario": flight.scenario, "speed": flight.speed, "seed": flight.seed, "payload_rmse_m": 0.05,
                "min_h": 0.01, "violation": False, "diverged": False, "fallbacks": 0, "error": None, "wall_s": 0.0}

    monkeypatch.setattr(sweep, "fly_group", lambda adapter, group: [fake(f) for f in group])
    monkeypatch.setattr(tuning, "compile_controllers", lambda configs: None)
    args = ["tune", "--controller", "es-hpc-mpc", "--budget", "2", "--jobs", "1", "--study", str(tmp_path / "s.db"),
            "--json"]
    assert main(args) == 0
    first = json.loads(capsys.readouterr().out)
    assert first["new_trials"] == 2 and first["saved"] == str(tmp_path / "tuned-es-hpc-mpc.json")
    assert main(args) == 0
    assert json.loads(capsys.readouterr().out)["new_trials"] == 0


def test_tune_stopped_by_sigterm_marks_its_running_trial_failed(tmp_path):
    """A study stopped by SIGTERM (kill, a scheduler; a background job ignores Ctrl-C) leaves no
    trial RUNNING in its file: the interrupted one is FAIL, the finished ones COMPLETE, and the
    same command resumes from them."""
    import signal
    import subprocess
    import sys
    import time

    import optuna

    db = tmp_path / "s.db"
    cmd = [sys.executable, "-m", "eshpc", "tune", "--controller", "baseline", "--budget", "50", "--jobs", "1",
           "--scenario", "ideal", "--duration", "7", "--study", str(db), "--json"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def states():
        st = optuna.load_study(study_name="eshpc-tune-baseline", storage=f"sqlite:///{db}")
        return [t.state.name for t in st.trials]
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline:
        time.sleep(1.0)
        try:
            s = states()
        except Exception:  # noqa: BLE001 - the study is not created yet
            continue
        if s.count("COMPLETE") >= 1 and s[-1] == "RUNNING":
            break
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode != 0 and "Traceback" not in err, err
    s = states()
    assert "RUNNING" not in s and s.count("FAIL") == 1 and s.count("COMPLETE") >= 1, s
