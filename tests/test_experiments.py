"""The experiments of Section VI: each must show what it claims to re-enact (checked on the
recorded physics, not on the code's own summary), and its figure must be complete."""

import json
import os
import subprocess
import sys

import matplotlib

matplotlib.use("Agg")  # tests draw off-screen (the book's kernels never force a backend)

import numpy as np
import pytest

from eshpc.study.experiments import camera_images, infeasible_step, line_with_pushes, payload_manipulation, symmetric_barrier
from eshpc.viz.figures import FIGURES, table1_figure
from eshpc.control.perception import default_barrier
from eshpc.state import X
from eshpc.study.table1 import VARIANTS, aggregate, load_rows, trials, variant_options, verdicts, write_results


def _labelled(fig):
    for ax in fig.axes:
        if ax.images:  # camera images carry a title instead of axis labels
            assert ax.get_title()
            continue
        assert ax.get_ylabel(), f"unlabelled y axis in {fig.texts or fig._suptitle}"
    assert any(ax.get_xlabel() for ax in fig.axes)


@pytest.fixture(scope="module")
def pushes():
    return line_with_pushes(state="ideal", controllers=("es-hpc-mpc",))


def test_pushes_make_the_cable_slack_and_snap_taut(pushes):
    f = pushes.flights["es-hpc-mpc"]
    rec = f.record
    d = np.linalg.norm(rec.x[:, X.xL] - rec.x[:, X.xQ], axis=1)
    l = f.reference.params.l
    for t0, t1, _ in pushes.windows:
        after = (rec.t >= t0) & (rec.t < t1 + 0.6)
        assert (rec.s[after] == 0).any(), f"push at {t0} s left the cable taut"
        assert d[after].min() < l - 0.01  # geometrically slack, not only flagged
    impacts = rec.impacts()
    assert len(impacts) >= len(pushes.windows)
    assert all(ev["energy_loss"] >= 0 and ev["closing_speed"] > 0 for ev in impacts)
    assert np.isfinite(rec.x).all() and not rec.metadata["diverged"]


def test_pushes_figure_and_camera_images(pushes):
    fig = FIGURES["line_with_pushes"](pushes)
    _labelled(fig)
    imgs = camera_images(pushes.flights["es-hpc-mpc"].record, [0.5, 2.1])
    assert imgs[0].shape == (180, 320) and 0 <= imgs[0].min() < 0.5  # the dark payload disk is in the image


def test_symmetric_barrier_is_the_inscribed_circle():
    b, s = default_barrier(), symmetric_barrier()
    assert s.semi_axes[0] == pytest.approx(s.semi_axes[1]) == pytest.approx(min(b.semi_axes))


def test_manipulation_holds_the_payload_with_a_slack_cable():
    exp = payload_manipulation(state="ideal", controllers=("geometric",))
    f = exp.flights["geometric"]
    rec = f.record
    lifted = (rec.t > 2.6) & (rec.t < 3.4)  # held 0.25 m up, paused: the cable cannot be taut
    d = np.linalg.norm(rec.x[:, X.xL] - rec.x[:, X.xQ], axis=1)
    assert (rec.s[lifted] == 0).all() and d[lifted].max() < f.reference.params.l - 0.1
    kinds = {e["kind"] for e in rec.events}
    assert {"grasp", "release"} <= kinds
    _labelled(FIGURES["payload_manipulation"](exp))


def test_variants_are_single_changes_and_validated():
    assert "default" in VARIANTS
    assert variant_options("default", "es-hpc-mpc") == ({}, {"verbose": False})
    fly_kw, opts = variant_options("horizon-N40", "baseline")
    assert opts["cfg"].N == 40 and fly_kw == {}
    assert variant_options("payload-loop-x2", "baseline") == ({}, {"verbose": False})  # a CLF change only touches ES
    with pytest.raises(ValueError, match="unknown variant"):
        trials(2, variant="magic")


def test_saved_table1_round_trip_and_foreign_files(tmp_path):
    res = [{"scenario": s, "controller": c, "index": i, "payload_rmse_m": 0.05 + 0.01 * i, "cbf_violation": i == 1}
           for s in ("ideal", "mass", "force", "moment") for c in ("es-hpc-mpc", "baseline") for i in range(2)]
    rows = aggregate(res)
    write_results(res, rows, tmp_path, {"trials": 2})
    assert load_rows(tmp_path) == rows
    v = {x["claim"]: x["verdict"] for x in verdicts(rows)}
    assert v and all(x in ("reproduced", "not reproduced") or x.startswith("partly") for x in v.values())
    # equal errors: a reduction of 0 has neither the paper's positive nor its negative sign
    assert sum(x == "not reproduced" for x in v.values()) >= 4
    _labelled(table1_figure(rows))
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


def test_the_barrier_is_what_keeps_the_payload_swinging_after_a_push():
    """The book's explanation of ES-HPC-MPC's poor recovery (chapter Simulation study):
    with its CBF switched off the same controller damps the swing; with it, it does not."""
    from eshpc.study.experiments import hover_push, swing_angle_deg

    exp = hover_push(duration=6.0)
    late = {k: swing_angle_deg(f.record)[f.record.t > 4.0].max() for k, f in exp.flights.items()}
    assert late["es-no-cbf"] < 0.7 * late["es-hpc-mpc"], late
    assert late["baseline"] < 5.0, late  # the baseline's cost damps it to a few degrees
    for f in exp.flights.values():
        assert f.summary["solver_failures"] == 0 and not f.record.metadata["diverged"]


def test_the_aspect_ratio_barrier_turns_the_vehicle_during_the_fast_move():
    """Section VI-C2's mechanism: the aspect-ratio K makes the MPC yaw (tens of degrees) so
    the swing falls on the image's wide axis; the swing is along the short axis at zero yaw."""
    from eshpc.study.experiments import heading_deg

    exp = infeasible_step(state="ideal", include_baseline=False)
    turn = np.abs(heading_deg(exp.flights["aspect_K"].record)).max()
    assert turn >= 30.0, turn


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


def test_figures_of_record_are_byte_identical_when_redrawn(tmp_path):
    import matplotlib.pyplot as plt

    from eshpc.viz.plotting import save_figure

    out = []
    for k in range(2):
        fig, ax = plt.subplots()
        ax.plot([0, 1, 4])
        ax.set_xlabel("t [s]")
        ax.set_ylabel("e [m]")
        save_figure(fig, "same", tmp_path / str(k))
        plt.close(fig)
        out.append([(tmp_path / str(k) / f"same.{e}").read_bytes() for e in ("png", "svg")])
    assert out[0] == out[1]
