"""Quantities evaluated along a recorded flight: ES-CLF, its decay bound, the barrier."""

from __future__ import annotations

import numpy as np

from .flatness import FlatReference
from .lyapunov import ClfGains, clf_functions
from .params import SystemParams
from .perception import PerceptionBarrier, barrier_functions
from .record import Record

__all__ = ["clf_series", "cbf_series", "payload_rmse"]


def clf_series(record: Record, reference: FlatReference, params: SystemParams | None = None,
               gains: ClfGains = ClfGains(), mode: str = "true") -> dict:
    """V, its blocks, V-dot (Lie derivative with the applied input and the reference's
    rate) and -|z|^2_W at every sample. ``mode='true'`` uses the plant's mode s."""
    params = params or reference.params
    F = clf_functions(params, gains)
    keys = ("V", "Vdot", "bound", "V_xQ", "V_q", "V_xL", "Psi", "V_xQ_dot", "V_q_dot", "V_xL_dot",
            "W1_bound", "W2_bound", "W3_bound")
    out = {k: np.empty(len(record)) for k in keys}
    for k, (t, x, u, s) in enumerate(zip(record.t, record.x, record.u, record.s)):
        r = reference.at(t)
        rv = reference.state(t, r)[:19]
        rd = reference.rate(t, r)
        out["V"][k] = float(F["V"](x, rv, s))
        out["Vdot"][k] = float(F["Vdot"](x, u, rv, rd, s))
        out["bound"][k] = -float(F["zWz"](x, rv, s))
        b = F["blocks"](x, rv)
        out["V_xQ"][k], out["V_q"][k], out["V_xL"][k], out["Psi"][k] = (float(v) for v in b)
        bd = F["blocks_dot"](x, u, rv, rd, s)
        for name, v in zip(("V_xQ_dot", "V_q_dot", "V_xL_dot", "W1_bound", "W2_bound", "W3_bound"), bd):
            out[name][k] = float(v)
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
