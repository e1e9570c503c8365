"""The figures of record of the experiments, one function per paper figure.

Each ``*_figure`` takes an :class:`~eshpc.study.experiments.Experiment` (or Table I rows) and
returns a matplotlib Figure: this module draws what it is given and runs no flight. The chapters
show them; ``python -m eshpc figures`` runs the experiments and saves them to ``figures/`` as
PNG and SVG (:func:`eshpc.viz.figure_files.write_figures`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import matplotlib.pyplot as plt
import numpy as np

from eshpc.study.experiments import LABELS, Experiment, camera_images
from eshpc.viz.plotting import shade_slack
from eshpc.state import X
from eshpc.control.perception import safe_ellipse_pixels
from eshpc.study.experiments import swing_angle_deg
from eshpc.study.metrics import payload_estimate_error
from eshpc.study.metrics import OUTCOMES
from eshpc.study.robustness import FAULTS
from eshpc.study.table1 import PAPER_TABLE1, SCENARIOS

if TYPE_CHECKING:
    from collections.abc import Iterable, Mapping, Sequence
    from typing import Any

    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = ["lissajous_disturbance_figure", "line_with_pushes_figure", "infeasible_step_figure",
           "payload_manipulation_figure", "camera_strip_figure", "table1_figure", "hover_push_figure",
           "fault_figure", "limit_map_figure", "detector_chatter_figure", "pareto_fronts", "best_so_far_curves",
           "FIGURES"]

COLORS = {"es-hpc-mpc": "tab:blue", "baseline": "tab:orange", "geometric": "tab:green",
          "aspect_K": "tab:blue", "symmetric_K": "tab:purple", "es-no-cbf": "tab:cyan"}
WINDOW = "#f2d94e"  # the paper's yellow disturbance window


def _color(key, flight):
    return COLORS.get(key, COLORS.get(flight.controller, "k"))


def _windows(ax, exp: Experiment, label=True):
    for i, (a, b, name) in enumerate(exp.windows):
        ax.axvspan(a, b, color=WINDOW, alpha=0.35, lw=0, label=name if (label and i == 0) else None)


def lissajous_disturbance_figure(exp: Experiment) -> Figure:
    """(a) top view of each controller against the reference, (b) ES-CLF V, (c) payload
    position error (log scale), (d) barrier h; the force window shaded."""
    fig = plt.figure(figsize=(11, 7), layout="constrained")
    gs = fig.add_gridspec(3, 2, width_ratios=[1.0, 1.25])
    ax_top = fig.add_subplot(gs[:, 0])
    ax_v, ax_e, ax_h = (fig.add_subplot(gs[i, 1]) for i in range(3))
    first = next(iter(exp.flights.values()))
    ref = first.reference.payload_positions(first.record.t)
    ax_top.plot(ref[:, 0], ref[:, 1], "k--", lw=1, label="reference")
    for key, f in exp.flights.items():
        c = _color(key, f)
        x = f.record.x[:, X.xL]
        ax_top.plot(x[:, 0], x[:, 1], color=c, lw=1.3, label=f.label)
        win = (f.record.t >= exp.windows[0][0]) & (f.record.t < exp.windows[0][1]) if exp.windows else None
        if win is not None and win.any():
            ax_top.plot(x[win, 0], x[win, 1], color=WINDOW, lw=4, alpha=0.8, zorder=0)
        V = f.clf()["V"]
        ax_v.semilogy(f.record.t, np.maximum(V, 1e-8), color=c, label=f.label)
        ax_e.semilogy(f.record.t, 100 * np.linalg.norm(f.payload_error(), axis=1), color=c, label=f.label)
        ax_h.plot(f.record.t, f.cbf()["h"], color=c, label=f.label)
    ax_top.plot([], [], color=WINDOW, lw=4, label="force applied")
    ax_top.set_xlabel("x [m]")
    ax_top.set_ylabel("y [m]")
    ax_top.set_aspect("equal", adjustable="datalim")
    ax_top.set_title("(a) top view, payload")
    ax_top.legend(fontsize=8, loc="lower left")
    ax_v.set_ylabel("ES-CLF $V$ [J]")
    ax_v.set_title("(b) ES-CLF values", fontsize=10)
    ax_e.set_ylabel(r"$\|x_L - x_{L,d}\|$ [cm]")
    ax_e.set_title("(c) payload position error", fontsize=10)
    ax_h.axhline(0, color="r", lw=0.8)
    ax_h.set_ylabel(r"$h(x)$ [m$^2$]")
    ax_h.set_title("(d) CBF values ($h<0$: payload outside the safe set)", fontsize=10)
    for ax in (ax_v, ax_e, ax_h):
        _windows(ax, exp, label=ax is ax_e)
        ax.grid(alpha=0.3)
    ax_top.grid(alpha=0.3)
    ax_h.set_xlabel("time [s]")
    ax_e.legend(fontsize=8)
    fig.suptitle(exp.title)
    return fig


def camera_strip_figure(exp: Experiment, key: str, times: Sequence[float], title: str | None = None,
                        ax_row: Sequence[Axes] | np.ndarray | None = None) -> Figure:
    """Simulated onboard camera images of flight ``key`` at ``times`` [s], with the safe
    ellipse (h = 0) drawn at the hover depth."""
    f = exp.flights[key]
    imgs = camera_images(f.record, times)
    if ax_row is None:
        fig, ax_row = plt.subplots(1, len(times), figsize=(2.6 * len(times), 1.9), layout="constrained")
    else:
        fig = ax_row[0].figure
    depth = f.reference.params.l - abs(float(f.reference.params.camera_position[2]))
    ell = safe_ellipse_pixels(f.barrier, depth)
    for ax in list(np.atleast_1d(ax_row))[len(times):]:
        ax.set_visible(False)
    for ax, img, t in zip(np.atleast_1d(ax_row), imgs, times):
        ax.imshow(img, cmap="gray", vmin=0, vmax=1, extent=(0, 1280, 720, 0))
        ax.plot(ell[:, 0], ell[:, 1], color="tab:green", lw=0.8)
        k = min(np.searchsorted(f.record.t, t), len(f.record) - 1)
        ax.set_title(f"t = {t:.2f} s ({'taut' if f.record.s[k] else 'slack'})", fontsize=8)
        ax.set_xticks([])
        ax.set_yticks([])
    if title:
        fig.suptitle(title, fontsize=9)
    return fig


def _image_times(f, exp, n=4):
    """Instants worth looking at: before the first window, the lowest h, and after it."""
    t = f.record.t
    h = f.cbf()["h"]
    k = int(np.argmin(h))
    a = exp.windows[0][0] if exp.windows else t[0]
    picks = [max(a - 0.3, t[0]), t[k], min(t[k] + 0.5, t[-1] - 0.6), t[-1] - 0.05]
    return sorted(set(round(float(p), 2) for p in picks))[:n]


def _panels_with_strip(figsize, heights):
    """Four stacked time panels sharing x, and a row of four camera images below."""
    fig = plt.figure(figsize=figsize, layout="constrained")
    gs = fig.add_gridspec(5, 4, height_ratios=heights)
    top = fig.add_subplot(gs[0, :])
    axs = [top] + [fig.add_subplot(gs[i, :], sharex=top) for i in (1, 2, 3)]
    return fig, axs, [fig.add_subplot(gs[4, i]) for i in range(4)]


def line_with_pushes_figure(exp: Experiment, image_key: str = "es-hpc-mpc") -> Figure:
    """(b) ES-CLF, (c) payload velocity and position errors, (d) h, (e) camera images;
    pushes shaded yellow, slack intervals orange."""
    fig, (ax_v, ax_ev, ax_ex, ax_h), row = _panels_with_strip((11, 9), [1, 1, 1, 1, 0.9])
    for key, f in exp.flights.items():
        c = _color(key, f)
        ax_v.semilogy(f.record.t, np.maximum(f.clf()["V"], 1e-8), color=c, label=f.label)
        ax_ev.plot(f.record.t, np.linalg.norm(f.payload_velocity_error(), axis=1), color=c, label=f.label)
        ax_ex.plot(f.record.t, 100 * np.linalg.norm(f.payload_error(), axis=1), color=c, label=f.label)
        ax_h.plot(f.record.t, f.cbf()["h"], color=c, label=f.label)
    main = exp.flights[image_key]
    for ax in (ax_v, ax_ev, ax_ex, ax_h):
        _windows(ax, exp, label=ax is ax_v)
        shade_slack(ax, main.record, label=ax is ax_v)
        ax.grid(alpha=0.3)
    ax_v.set_ylabel("ES-CLF $V$ [J]")
    ax_v.set_title("(b) ES-CLF values (slack shading: " + main.label + ")", fontsize=10)
    ax_ev.set_ylabel(r"$\|v_L - v_{L,d}\|$ [m/s]")
    ax_ev.set_title("(c) payload velocity and position errors", fontsize=10)
    ax_ex.set_ylabel(r"$\|x_L - x_{L,d}\|$ [cm]")
    ax_h.axhline(0, color="r", lw=0.8)
    ax_h.set_ylabel(r"$h(x)$ [m$^2$]")
    ax_h.set_title("(d) CBF values", fontsize=10)
    ax_h.set_xlabel("time [s]")
    ax_v.legend(fontsize=8, ncol=4, loc="upper right")
    times = _image_times(main, exp)
    camera_strip_figure(exp, image_key, times, ax_row=row)
    row[0].set_ylabel("(e) camera", fontsize=9)
    fig.suptitle(exp.title)
    return fig


def infeasible_step_figure(exp: Experiment) -> Figure:
    """(b) ES-CLF, (c) payload position error, (d) angular velocity (omega_z bold),
    (e) h, for the aspect-ratio K, the symmetric K and the baseline; (f) camera images
    at the lowest h of the aspect-ratio flight."""
    fig, (ax_v, ax_e, ax_w, ax_h), row = _panels_with_strip((11, 10), [1, 1, 1.2, 1, 0.9])
    for key, f in exp.flights.items():
        c = _color(key, f)
        t = f.record.t
        ax_v.semilogy(t, np.maximum(f.clf()["V"], 1e-8), color=c, label=f.label)
        ax_e.plot(t, 100 * np.linalg.norm(f.payload_error(), axis=1), color=c, label=f.label)
        w = f.record.x[:, X.omega]
        ax_w.plot(t, w[:, 2], color=c, lw=1.8, label=rf"$\omega_z$, {f.label}")
        ax_w.plot(t, w[:, 1], color=c, lw=0.8, ls=":", label=rf"$\omega_y$, {f.label}")
        ax_h.plot(t, f.cbf()["h"], color=c, label=f"{f.label} (own K)")
    for ax in (ax_v, ax_e, ax_w, ax_h):
        _windows(ax, exp, label=ax is ax_v)
        ax.grid(alpha=0.3)
    ax_v.set_ylabel("ES-CLF $V$ [J]")
    ax_v.set_title("(b) ES-CLF values", fontsize=10)
    ax_v.legend(fontsize=8, ncol=4, loc="upper right")
    ax_e.set_ylabel(r"$\|x_L - x_{L,d}\|$ [cm]")
    ax_e.set_title("(c) payload position error", fontsize=10)
    ax_w.set_ylabel("body rate [rad/s]")
    ax_w.set_title(r"(d) quadrotor angular velocity: yaw rate $\omega_z$ (solid), pitch rate $\omega_y$ (dotted)",
                   fontsize=10)
    ax_w.legend(fontsize=7, ncol=3, loc="upper right")
    ax_h.axhline(0, color="r", lw=0.8)
    ax_h.set_ylabel(r"$h(x)$ [m$^2$]")
    ax_h.set_title("(e) CBF values, each flight against its own barrier", fontsize=10)
    ax_h.set_xlabel("time [s]")
    main = exp.flights["aspect_K"]
    k = int(np.argmin(main.cbf()["h"]))
    tk = float(main.record.t[k])
    times = [round(v, 2) for v in (0.9, tk - 0.3, tk, min(tk + 0.6, main.record.t[-1] - 0.05))]
    camera_strip_figure(exp, "aspect_K", times, ax_row=row)
    row[0].set_ylabel("(f) camera", fontsize=9)
    fig.suptitle(exp.title + ": perception safety during a dynamically infeasible move")
    return fig


def payload_manipulation_figure(exp: Experiment) -> Figure:
    """Panels (b) payload and quadrotor positions per axis and (c) h; the held interval shaded."""
    fig, axs = plt.subplots(4, 1, figsize=(10, 9), sharex=True, layout="constrained")
    for key, f in exp.flights.items():
        c = _color(key, f)
        t = f.record.t
        for i, ax in enumerate(axs[:3]):
            ax.plot(t, f.record.x[:, X.xQ][:, i], color=c, label=f"quadrotor, {f.label}")
            if key == next(iter(exp.flights)):
                ax.plot(t, f.record.x[:, X.xL][:, i], color="k", ls="--", lw=1, label="payload (gripper)")
        axs[3].plot(t, f.cbf()["h"], color=c, label=f.label)
    main = next(iter(exp.flights.values()))
    for ax, name in zip(axs[:3], "xyz"):
        ax.set_ylabel(f"{name} [m]")
    axs[0].set_title("(b) payload and quadrotor positions", fontsize=10)
    axs[3].axhline(0, color="r", lw=0.8)
    axs[3].set_ylabel(r"$h(x)$ [m$^2$]")
    axs[3].set_title("(c) CBF values", fontsize=10)
    axs[3].set_xlabel("time [s]")
    for ax in axs:
        _windows(ax, exp, label=ax is axs[0])
        shade_slack(ax, main.record, label=ax is axs[0])
        ax.grid(alpha=0.3)
    axs[0].legend(fontsize=8, ncol=2, loc="upper left")
    fig.suptitle(exp.title)
    return fig


def hover_push_figure(exp: Experiment) -> Figure:
    """Cable angle from the vertical, payload position error (log scale: one controller's error
    is centimetres while another's is metres) and the barrier h after the push, per controller."""
    fig, axs = plt.subplots(3, 1, figsize=(10, 7), sharex=True, layout="constrained")
    for key, f in exp.flights.items():
        c = _color(key, f)
        t = f.record.t
        axs[0].plot(t, swing_angle_deg(f.record), color=c, label=f.label)
        axs[1].semilogy(t, 100 * np.linalg.norm(f.payload_error(), axis=1), color=c, label=f.label)
        axs[2].plot(t, f.cbf()["h"], color=c, label=f.label)
    axs[0].set_ylabel("cable angle from vertical [deg]")
    axs[1].set_ylabel(r"$\|x_L - x_{L,d}\|$ [cm]")
    axs[2].set_ylabel(r"$h(x)$ [m$^2$]")
    axs[2].axhline(0, color="r", lw=0.8)
    axs[2].set_xlabel("time [s]")
    for ax in axs:
        _windows(ax, exp, label=ax is axs[0])
        ax.grid(alpha=0.3)
    axs[0].legend(fontsize=8)
    fig.suptitle(exp.title)
    return fig


def table1_figure(rows: Iterable[dict[str, Any]]) -> Figure:
    """Table I as bars: payload RMSE (mean +- std over trials) per scenario and controller,
    this reproduction beside the paper's, and the violation rates. The RMSE axis is logarithmic:
    a few flights that lose the reference carry a mean far above the others, and a linear axis
    would flatten every other bar."""
    by = {(r["scenario"], r["controller"]): r for r in rows}
    controllers = [c for c in ("es-hpc-mpc", "baseline", "geometric") if any(k[1] == c for k in by)]
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12, 4.2), layout="constrained", gridspec_kw={"width_ratios": [2, 1]})
    xs = np.arange(len(SCENARIOS))
    paper = ("es-hpc-mpc", "baseline")
    bars = len(controllers) + len(paper)  # per scenario: this reproduction's, then the paper's
    width = 0.8 / bars

    def percent(c: str, key: str) -> np.ndarray:
        """100 x ``key`` of controller ``c``'s row in each scenario (NaN where it has none)."""
        return np.array([100 * by.get((s, c), {}).get(key, np.nan) for s in SCENARIOS])

    for j, c in enumerate(controllers):
        m, e = percent(c, "rmse_mean_m"), percent(c, "rmse_std_m")
        # an RMSE is positive: on the log axis a spread wider than the mean (one flight flown away)
        # stops at a tenth of the mean
        ax.bar(xs + j * width, m, width, yerr=[np.minimum(e, 0.9 * m), e], color=COLORS[c],
               label=f"{LABELS.get(c, c)} (this reproduction)", capsize=2)
        ax.plot(xs + j * width, percent(c, "rmse_median_m"), "k.", ms=7,
                label="median over trials" if j == 0 else None)
        ax2.bar(xs + j * width, percent(c, "violation_rate"), width, color=COLORS[c], label=LABELS.get(c, c))
    for j, c in enumerate(paper, start=len(controllers)):
        m = [100 * PAPER_TABLE1[s][c][0] for s in SCENARIOS]
        e = [100 * PAPER_TABLE1[s][c][1] for s in SCENARIOS]
        ax.bar(xs + j * width, m, width, yerr=[np.minimum(e, 0.9 * np.asarray(m)), e], color=COLORS[c], alpha=0.35,
               hatch="//", capsize=2, label=f"{LABELS.get(c, c)} (paper)")
        v = [100 * PAPER_TABLE1[s][c][2] for s in SCENARIOS]
        ax2.bar(xs + j * width, v, width, color=COLORS[c], alpha=0.35, hatch="//", label=f"{LABELS.get(c, c)} (paper)")
    for a in (ax, ax2):
        a.set_xticks(xs + width * (bars - 1) / 2, ["ideal", "mass\n+50 %", "force\n0.6 N", "moment\n0.04 N m"])
        a.grid(alpha=0.3, axis="y")
        a.set_xlabel("scenario")
    ax.set_ylabel("payload position RMSE [cm], log scale")
    ax.set_yscale("log")
    ax.set_title("Table I: tracking (mean $\\pm$ std over trials, dots the median)")
    ax.legend(fontsize=7, ncol=2)
    ax2.set_ylabel("trials with $h(x) < 0$ [%]")
    ax2.set_title("perception violation rate")
    ax2.legend(fontsize=7)
    return fig


#: figure name -> the function that draws it from its experiment (``python -m eshpc figures --only``)
FIGURES = {"lissajous_disturbance": lissajous_disturbance_figure, "line_with_pushes": line_with_pushes_figure,
           "infeasible_step": infeasible_step_figure, "payload_manipulation": payload_manipulation_figure,
           "hover_push": hover_push_figure}


OUTCOME_COLORS = {"ok": "#2ca02c", "left view": "#f2d94e", "diverged": "#ff7f0e", "crashed": "#d62728"}


def fault_figure(results: Sequence[dict[str, Any]]) -> Figure:
    """One panel per injected fault: true payload error and payload-estimate error; the
    fault starts at t = 3 s (the window is shaded where it has an end)."""
    n = len(results)
    cols = 3
    rows = -(-n // cols)
    fig, axs = plt.subplots(rows, cols, figsize=(12, 2.3 * rows), sharex=True, layout="constrained", squeeze=False)
    for ax, r in zip(axs.flat, results):
        rec, ref = r["record"], r["reference"]
        e = 100 * np.linalg.norm(rec.x[:, X.xL] - ref.payload_positions(rec.t), axis=1)
        ax.semilogy(rec.t, np.maximum(e, 1e-2), color="tab:blue", lw=1, label="payload error")
        if "x_hat" in rec.controller:
            tc, de = payload_estimate_error(rec)
            ee = 100 * np.linalg.norm(de, axis=1)
            ax.semilogy(tc, np.maximum(ee, 1e-2), color="tab:red", lw=0.8, label="payload estimate error")
        cfg, _, solver = FAULTS[r["fault"]]
        windows = list(cfg.blackouts) + list(cfg.vio_dropouts) + ([solver[1:]] if solver else [])
        for a, b in windows:
            ax.axvspan(a, b, color=WINDOW, alpha=0.4, lw=0)
        if cfg.imu_bias_steps or cfg.camera_outlier_rate:
            ax.axvline(3.0 if cfg.imu_bias_steps else 0.0, color="k", lw=0.8, ls=":")
        ax.set_title(f"{r['fault']}: {r['outcome']}", fontsize=9, color="k" if r["outcome"] == "ok" else "tab:red")
        ax.set_ylabel("error [cm]")
        ax.grid(alpha=0.3)
    for ax in list(axs.flat)[n:]:
        ax.set_visible(False)
    for ax in axs[-1]:
        ax.set_xlabel("time [s]")
    axs[0, 0].legend(fontsize=7)
    fig.suptitle("ES-HPC-MPC on the estimator, one injected fault per flight (shaded: while it lasts)")
    return fig


def limit_map_figure(rows: Sequence[dict[str, Any]]) -> Figure:
    """Outcome of every (disturbance, magnitude) per controller and payload-mass factor."""
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    ctrls = list(dict.fromkeys(r["controller"] for r in rows))
    masses = sorted({r["mass_factor"] for r in rows})
    lines = list(dict.fromkeys((r["kind"], r["direction"]) for r in rows))
    fig, axs = plt.subplots(len(masses), len(ctrls), figsize=(4.2 * len(ctrls), 0.55 * len(lines) * len(masses) + 1.6),
                            layout="constrained", squeeze=False)
    cmap = ListedColormap([OUTCOME_COLORS[o] for o in OUTCOMES])
    for i, m in enumerate(masses):
        for j, c in enumerate(ctrls):
            ax = axs[i, j]
            sel = [r for r in rows if r["controller"] == c and r["mass_factor"] == m]
            mags = {ln: sorted({r["magnitude"] for r in sel if (r["kind"], r["direction"]) == ln}) for ln in lines}
            ncol = max(len(v) for v in mags.values())
            grid = np.full((len(lines), ncol), np.nan)
            for r in sel:
                ln = (r["kind"], r["direction"])
                y, x = lines.index(ln), mags[ln].index(r["magnitude"])
                grid[y, x] = OUTCOMES.index(r["outcome"])
                ax.text(x, y, f"{r['magnitude']:g}", ha="center", va="center", fontsize=7)
            ax.imshow(grid, cmap=cmap, vmin=-0.5, vmax=len(OUTCOMES) - 0.5, aspect="auto")
            ax.set_yticks(range(len(lines)), [f"{k} {d}" for k, d in lines], fontsize=8)
            ax.set_xticks(range(ncol), [f"step {k + 1}" for k in range(ncol)], fontsize=7)
            ax.set_xlabel("magnitude (N or N m, in the cells)")
            ax.set_ylabel("disturbance")
            ax.set_title(f"{c}, payload mass x{m:g}", fontsize=9)
    fig.legend(handles=[Patch(color=OUTCOME_COLORS[o], label=o) for o in OUTCOMES], loc="outside upper center",
               ncol=4, fontsize=8)
    return fig


def detector_chatter_figure(r: dict[str, Any]) -> Figure:
    """A cable length hovering at the detector's threshold, and the three mode signals."""
    fig, (a0, a1) = plt.subplots(2, 1, figsize=(10, 5), sharex=True, layout="constrained")
    a0.plot(r["t"], 100 * r["distance"], color="0.5", lw=0.6, label=r"$\|x_L - x_Q\|$ (measured)")
    a0.axhline(100 * r["threshold"], color="k", lw=1, label=r"threshold $l - \epsilon$")
    a0.axhline(100 * (r["threshold"] + r["hysteresis"]), color="k", lw=1, ls="--", label="return threshold (hysteresis)")
    a0.set_ylabel("distance [cm]")
    a0.legend(fontsize=8, loc="upper right")
    for k, (name, off) in enumerate((("bare", 0.0), ("lowpass", 1.5), ("detector", 3.0))):
        a1.step(r["t"], r[name] + off, where="post", lw=0.8,
                label={"bare": "bare threshold", "lowpass": "low-pass only", "detector": "low-pass + hysteresis"}[name])
    a1.set_yticks([0, 1, 1.5, 2.5, 3, 4], ["slack", "taut"] * 3)
    a1.set_ylabel("mode")
    a1.set_xlabel("time [s]")
    a1.legend(fontsize=8, loc="upper right", ncol=3)
    for ax in (a0, a1):
        ax.grid(alpha=0.3)
    sw = r["switches"]
    fig.suptitle("Mode detector at its threshold: switches " + ", ".join(f"{k} {v}" for k, v in sw.items()))
    return fig


def best_so_far_curves(ax: Axes, curves: dict[str, Sequence[Mapping]], controllers: dict[str, str] | None = None) -> Axes:
    """The payload RMSE [cm] of the configuration each study would choose after k trials, against k
    (:func:`eshpc.study.tuning.best_so_far`), one line per study (``controllers``: label -> the
    study's controller, which colours it); filled markers where that
    configuration kept the payload in view on the tuning set, open where it did not. A flat tail is
    what :func:`eshpc.study.tuning.flattened` asks for."""
    for name, curve in curves.items():
        k = np.array([c["k"] for c in curve])
        y = 100 * np.array([c["payload_rmse_m"] for c in curve])
        safe = np.array([c["neg_min_h_m2"] <= 0 for c in curve])
        color = COLORS.get((controllers or {}).get(name, ""))
        (line,) = ax.step(k, y, where="post", lw=1.2, color=color, label=name)
        ax.plot(k[safe], y[safe], ".", color=line.get_color(), ms=4)
        ax.plot(k[~safe], y[~safe], "o", mfc="none", color=line.get_color(), ms=4)
    ax.set_yscale("log")
    ax.set_xlabel("trials finished (budget so far)")
    ax.set_ylabel("chosen configuration's payload RMSE [cm], log scale")
    ax.set_title("best so far: filled, payload kept in view; open, not", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    return ax


def pareto_fronts(ax: Axes, fronts: dict[str, Sequence[tuple[float, float]]],
                  chosen: dict[str, tuple[float, float]] | None = None) -> Axes:
    """Each controller's Pareto front of an equal-budget tuning (:mod:`eshpc.study.tuning`) on
    one axes: payload RMSE [m] against the violation measure -min h [m^2] (above 0: some tuning
    flight left the camera's safe set), per controller a staircase through its points; with
    ``chosen``, the configuration each controller's selection rule picked, ringed. Points come
    from :func:`eshpc.study.tuning.pareto_points` of the saved results."""
    for name, pts in fronts.items():
        p = np.asarray(sorted(pts), float).reshape(-1, 2)
        c = COLORS.get(name, None)
        ax.step(100 * p[:, 0], p[:, 1], where="post", color=c, lw=1.0, alpha=0.6)
        ax.plot(100 * p[:, 0], p[:, 1], "o", color=c, ms=4, label=f"{name} ({len(p)} Pareto-optimal)")
        if chosen and name in chosen:
            x, y = chosen[name]
            ax.plot([100 * x], [y], "o", ms=11, mfc="none", mec=c, mew=1.8, label=f"{name}: chosen")
    ax.axhline(0.0, color="r", lw=0.8, ls="--", label="$h = 0$ (above: the payload left the view)")
    ax.set_xlabel("payload RMSE [cm]")
    ax.set_ylabel(r"violation measure $-\min h(x)$ [m$^2$]")
    ax.set_title("equal-budget tuning: Pareto fronts on the tuning set", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return ax
