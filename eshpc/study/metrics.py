"""Quantities evaluated along a recorded flight (ES-CLF, its decay bound, the barrier, errors) and
:func:`flight_summary`, the one set of numbers every study judges a flight by."""

from __future__ import annotations

import math

import numpy as np

from eshpc.reference.flatness import FlatReference
from eshpc.control.lyapunov import ClfGains, clf_functions
from eshpc.params import SystemParams
from eshpc.control.perception import PerceptionBarrier, barrier_functions, default_barrier
from eshpc.sim.record import Record
from eshpc.state import X

__all__ = ["clf_series", "cbf_series", "payload_rmse", "payload_estimate_error", "flight_summary", "OUTCOMES",
           "classify", "FAILED_OUTCOMES"]


def clf_series(record: Record, reference: FlatReference, params: SystemParams | None = None,
               gains: ClfGains = ClfGains(), mode: str = "true") -> dict:
    """V, its blocks, V-dot (Lie derivative with the applied input and the reference's
    rate) and ``-|z|^2_W`` at every sample. ``mode='true'`` uses the plant's mode s."""
    params = params or reference.params
    F = clf_functions(params, gains)
    K = len(record)
    tab = reference.table(record.t)
    X_, U_, R_, RD_ = record.x.T, record.u.T, tab["r"].T, tab["r_dot"].T
    S_ = np.asarray(record.s, float)[None, :]

    def mapped(name: str, *args: np.ndarray) -> list[np.ndarray]:
        res = F[name].map(K, "serial")(*args)
        return [np.asarray(v).ravel() for v in (res if isinstance(res, (list, tuple)) else [res])]

    out = {"V": mapped("V", X_, R_, S_)[0], "Vdot": mapped("Vdot", X_, U_, R_, RD_, S_)[0],
           "bound": -mapped("zWz", X_, R_, S_)[0]}
    for name, v in zip(("V_xQ", "V_q", "V_xL", "Psi"), mapped("blocks", X_, R_)):
        out[name] = v
    for name, v in zip(("V_xQ_dot", "V_q_dot", "V_xL_dot", "W1_bound", "W2_bound", "W3_bound"),
                       mapped("blocks_dot", X_, U_, R_, RD_, S_)):
        out[name] = v
    out["t"] = record.t
    out["s"] = record.s
    return out


def cbf_series(record: Record, params: SystemParams, barrier: PerceptionBarrier) -> dict:
    """h and h-dot at every sample, and whether h < 0 ever happened."""
    F = barrier_functions(params, barrier)
    K = len(record)
    h = np.asarray(F["h"].map(K, "serial")(record.x.T)).ravel()
    hdot = np.asarray(F["hdot"].map(K, "serial")(record.x.T, record.u.T, np.asarray(record.s, float)[None, :])).ravel()
    return {"t": record.t, "h": h, "hdot": hdot, "violation": bool(np.any(h < 0)), "min_h": float(h.min())}


def payload_rmse(record: Record, reference: FlatReference) -> float:
    """Root-mean-square payload position error [m] over the record."""
    ref = reference.payload_positions(record.t)
    return float(np.sqrt(np.mean(np.sum((record.x[:, X.xL] - ref) ** 2, axis=1))))


def payload_estimate_error(record: Record) -> tuple[np.ndarray, np.ndarray]:
    """(times, x_L estimate - true x_L (K, 3) [m]) at the controller's samples of a flight
    flown on the estimator (``record.controller['x_hat']``)."""
    if "x_hat" not in record.controller:
        raise ValueError("this record was flown on the true state: it has no estimates (x_hat)")
    tc = np.asarray(record.controller["t"])
    k = np.clip(np.searchsorted(record.t, tc), 0, len(record) - 1)
    return tc, record.controller["x_hat"][:, 0:3] - record.x[k][:, 0:3]


def _row_activity(controller: dict) -> dict:
    """Shares of control steps with the CLF / CBF row active and the rows' mean slacks (NaN
    when the controller recorded none, e.g. the baseline or the geometric controller)."""
    out = {}
    for row in ("clf", "cbf"):
        node = "0" if row == "clf" else "1"
        act = np.asarray(controller.get(f"{row}_active", []), float)
        slk = np.asarray(controller.get(f"slack_{row}{node}", []), float)
        ok = np.isfinite(act)
        out[f"{row}_active_share"] = float(act[ok].mean()) if ok.any() else float("nan")
        ok = np.isfinite(slk)
        out[f"mean_slack_{row}"] = float(slk[ok].mean()) if ok.any() else float("nan")
    return out


def flight_summary(record: Record, reference: FlatReference, params: SystemParams | None = None,
                   barrier: PerceptionBarrier | None = None) -> dict:
    """The numbers a flight is judged by, in every study (Table I, the experiments, robustness):

    * payload_rmse_m : root-mean-square payload error over the flight [m];
      final_error_m : mean payload error over its last 50 samples (0.1 s) [m];
    * min_h, violation : the least barrier value h [m^2] and whether h < 0 ever happened
      (``barrier``, default: the default barrier of ``params``);
    * median_step_ms, max_step_ms : the controller's wall time per call (the first call,
      which builds the plan, excluded) [ms];
    * fallbacks, hover_fallbacks : control steps whose solve failed (the shifted plan or,
      after several in a row, the hover command was applied) and those that fell back to hover;
      controller_failures : calls that raised or returned a non-finite command;
    * clf_active_share, cbf_active_share : share of control steps whose CLF row at node 0
      (CBF row at node 1, the first the input moves) is active: on its bound or with a slack
      above ``eshpc.control.mpc.rti.ACTIVE_SLACK_TOL`` (NaN for a controller without these rows);
      mean_slack_clf, mean_slack_cbf : mean of those rows' slacks over the control steps;
    * slack_share : share of samples with a slack cable; impacts : slack-to-taut impacts;
    * diverged : the plant diverged; ground_contact : the vehicle or the payload reached the ground,
      which ends a flight (the plant has no contact model); min_quad_height_m : the quadrotor's
      lowest height [m];
    * max_payload_estimate_error_m : largest payload estimate error [m] (on the estimator only);
      estimator_ukf_repairs, estimator_ekf_failures : the estimator's numerical repairs (UKF
      covariances made positive definite; payload-EKF updates dropped or restarted), counted.
    """
    params = params or reference.params
    cb = cbf_series(record, params, barrier or default_barrier(params))
    err = np.linalg.norm(record.x[:, X.xL] - reference.payload_positions(record.t), axis=1)
    steps = np.asarray(record.controller.get("step_ms", [np.nan]), float)[1:]
    fb = np.asarray(record.controller.get("fallback", [0.0]), float)
    out = {
        "payload_rmse_m": float(np.sqrt(np.mean(err**2))),
        "final_error_m": float(err[-50:].mean()),
        "min_h": cb["min_h"],
        "violation": cb["violation"],
        "max_step_ms": float(np.nanmax(steps)) if steps.size and np.isfinite(steps).any() else float("nan"),
        "median_step_ms": float(np.nanmedian(steps)) if steps.size and np.isfinite(steps).any() else float("nan"),
        "fallbacks": int(np.nansum(fb > 0)),
        "hover_fallbacks": int(np.nansum(fb == 2)),
        "controller_failures": int(record.metadata.get("controller_failures", 0)),
        **_row_activity(record.controller),
        "slack_share": float(np.mean(record.s == 0)),
        "impacts": len(record.impacts()),
        "diverged": bool(record.metadata.get("diverged")),
        "ground_contact": bool(record.metadata.get("ground_contact")),
        "min_quad_height_m": float(record.x[:, X.xQ][:, 2].min()),
    }
    if "x_hat" in record.controller:
        out["max_payload_estimate_error_m"] = float(np.abs(payload_estimate_error(record)[1]).max())
        for key in ("ukf_repairs", "ekf_failures"):
            v = np.asarray(record.controller.get(f"est_{key}", []), float)
            out[f"estimator_{key}"] = int(np.nanmax(v)) if v.size and np.isfinite(v).any() else 0
    return out


#: the outcome classes of a flight (limit map, Table I), in order of severity (rules in :func:`classify`)
OUTCOMES = ("ok", "left view", "diverged", "crashed")
#: the classes that count as a failed flight
FAILED_OUTCOMES = ("diverged", "crashed")


def classify(r: dict) -> str:
    """The outcome class of a flight's summary (:func:`flight_summary`, with ``error`` when it
    could not be flown): ``crashed``: it could not be flown, the plant diverged, or the vehicle or
    the payload reached the ground (z = 0, which ends the flight: :class:`~eshpc.sim.plant.Plant`);
    ``diverged``: the payload ends more than 0.5 m off its reference; ``left view``: h < 0 at some
    time; ``ok`` otherwise. A flight *fails* when it is crashed or diverged: one rule for every
    study."""
    if r.get("error") or r.get("diverged") or r.get("ground_contact"):
        return "crashed"
    if not (r.get("final_error_m", math.inf) < 0.5):
        return "diverged"
    if r.get("violation"):
        return "left view"
    return "ok"
