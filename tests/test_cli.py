import json
import subprocess
import sys


def run(*args):
    return subprocess.run([sys.executable, "-m", "eshpc", *args], capture_output=True, text=True, timeout=300)


def test_help_and_usage_errors():
    r = run("--help")
    assert r.returncode == 0 and "simulate" in r.stdout
    r = run("simulate", "--scenario", "loop")
    assert r.returncode == 2 and "invalid choice" in r.stderr and "hover" in r.stderr
    assert "Traceback" not in r.stderr
    r = run("simulate", "--duration", "-3")
    assert r.returncode == 2 and "positive" in r.stderr


def test_simulate_save_and_show(tmp_path):
    out = tmp_path / "drop.npz"
    r = run("simulate", "--scenario", "drop", "--duration", "1.0", "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["impacts"] == 1 and out.is_file()
    r = run("show", str(out))
    assert r.returncode == 0, r.stderr
    shown = json.loads(r.stdout)
    assert shown["samples"] == 501 and shown["impacts"] == 1 and shown["max_taut_length_error_m"] < 1e-12


def test_show_rejects_foreign_files(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_text("not a record")
    r = run("show", str(bad))
    assert r.returncode == 2 and "not a readable" in r.stderr and "Traceback" not in r.stderr
