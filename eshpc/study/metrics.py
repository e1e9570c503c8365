"""Quantities evaluated along a recorded flight: ES-CLF, its decay bound, the barrier."""

from __future__ import annotations

import numpy as np

from eshpc.reference.flatness import FlatReference
from eshpc.control.lyapunov import ClfGains, clf_functions
from eshpc.params import SystemParams
from eshpc.control.perception import PerceptionBarrier, barrier_functions
from eshpc.sim.record import Record

__all__ = ["clf_series", "cbf_series", "payload_rmse", "payload_estimate_error"]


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
    return float(np.sqrt(np.mean(np.sum((record.x[:, 0:3] - ref) ** 2, axis=1))))


def payload_estimate_error(record: Record) -> tuple[np.ndarray, np.ndarray]:
    """(times, x_L estimate - true x_L (K, 3) [m]) at the controller's samples of a flight
    flown on the estimator (``record.controller['x_hat']``)."""
    if "x_hat" not in record.controller:
        raise ValueError("this record was flown on the true state: it has no estimates (x_hat)")
    tc = np.asarray(record.controller["t"])
    k = np.clip(np.searchsorted(record.t, tc), 0, len(record) - 1)
    return tc, record.controller["x_hat"][:, 0:3] - record.x[k][:, 0:3]
