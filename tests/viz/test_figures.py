"""The figures of record: complete (every panel labelled) and showing what they claim."""

import pytest

from eshpc.study.experiments import camera_images
from eshpc.viz.figures import FIGURES

from tests.helpers import labelled


@pytest.mark.slow
def test_pushes_figure_and_camera_images(pushes):
    fig = FIGURES["line_with_pushes"](pushes)
    labelled(fig)
    imgs = camera_images(pushes.flights["es-hpc-mpc"].record, [0.5, 2.1])
    assert imgs[0].shape == (180, 320) and 0 <= imgs[0].min() < 0.5  # the dark payload disk is in the image


def test_pareto_fronts_draws_both_controllers_labelled():
    import matplotlib.pyplot as plt

    from eshpc.viz.figures import pareto_fronts

    fig, ax = plt.subplots()
    fronts = {"es-hpc-mpc": [(0.05, -0.01), (0.04, 0.002)], "baseline": [(0.07, -0.02)]}
    pareto_fronts(ax, fronts, chosen={"es-hpc-mpc": (0.05, -0.01)})
    labelled(fig)
    assert "[cm]" in ax.get_xlabel() and "min h" in ax.get_ylabel()
    xs = sorted(x for line in ax.lines if line.get_marker() == "o" for x in line.get_xdata())
    assert xs[0] == pytest.approx(4.0) and xs[-1] == pytest.approx(7.0)  # RMSE drawn in cm
    plt.close(fig)


def test_best_so_far_curves_draw_cm_on_a_log_axis_and_mark_the_safe_budgets():
    import matplotlib.pyplot as plt

    from eshpc.viz.figures import best_so_far_curves

    fig, ax = plt.subplots()
    curve = [{"k": 1, "payload_rmse_m": 0.2, "neg_min_h_m2": 0.1}, {"k": 2, "payload_rmse_m": 0.05, "neg_min_h_m2": -0.01}]
    best_so_far_curves(ax, {"ES-HPC-MPC, seed 0": curve}, {"ES-HPC-MPC, seed 0": "es-hpc-mpc"})
    labelled(fig)
    assert ax.get_yscale() == "log" and "[cm]" in ax.get_ylabel()
    filled = [ln for ln in ax.lines if ln.get_marker() == "."]
    hollow = [ln for ln in ax.lines if ln.get_marker() == "o"]
    assert list(filled[0].get_ydata()) == pytest.approx([5.0]) and list(hollow[0].get_ydata()) == pytest.approx([20.0])
    plt.close(fig)
