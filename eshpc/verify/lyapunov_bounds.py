"""Numerical verification of every inequality of the paper's Section IV.

Each check samples the inequality's whole domain (errors from 1e-6 to 1e2 in size,
aligned, opposed and random directions, attitudes from identity to 180 deg of error,
anisotropic inertias), evaluates both sides in plain numpy (no CasADi, so the
:mod:`eshpc.control.lyapunov` expressions are checked too, in the tests) and reports the
worst ratio and where it occurs.

The V-dot checks differentiate V along an actual motion by central finite
differences (no formula for e_R-dot or Psi-dot is assumed), in the ideal closed loops
of the geometric controllers from which the W matrices come: m e_v-dot = -k_p e_x - k_v e_v
for the translations and J e_w-dot = -k_R e_R - k_w e_w for the attitude.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from eshpc.control.lyapunov import ClfGains
from eshpc.params import SystemParams
from eshpc.model.so3 import exp_so3 as expm_so3  # re-exported: pages import it from here
from eshpc.model.so3 import exp_so3_minus_identity as expm_so3_minus_identity
from eshpc.model.so3 import quat_to_rot_np

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = ["BoundReport", "check_inequality", "random_rotations", "error_vectors", "psi", "attitude_error",
           "V_translational", "V_rotational", "quad_form", "run_all_checks", "expm_so3"]


@dataclass
class BoundReport:
    """Outcome of one inequality check: ``lhs <= rhs`` over ``n`` samples."""

    name: str
    statement: str
    n: int
    holds: bool
    worst_ratio: float  # max lhs / rhs (<= 1 where the inequality holds, for rhs > 0)
    worst_excess: float  # max lhs - rhs
    worst_sample: dict = field(default_factory=dict)
    domain: str = ""
    worst_relative_excess: float = 0.0  # max (lhs - rhs) / |rhs|: <= 0 where it holds

    def row(self) -> dict:
        """The report as one row of a results table (formatted numbers)."""
        return {"check": self.name, "statement": self.statement, "samples": self.n,
                "holds": "yes" if self.holds else "NO", "worst lhs/rhs": f"{self.worst_ratio:.4g}",
                "worst (lhs-rhs)/|rhs|": f"{self.worst_relative_excess:.3g}",
                "worst lhs-rhs": f"{self.worst_excess:.3g}", "domain": self.domain}


def check_inequality(name: str, statement: str, lhs: ArrayLike, rhs: ArrayLike, samples: dict | None = None,
                     domain: str = "", rtol: float = 1e-9) -> BoundReport:
    """Check lhs <= rhs elementwise (to a relative round-off tolerance ``rtol``)."""
    lhs = np.asarray(lhs, float)
    rhs = np.asarray(rhs, float)
    excess = lhs - rhs
    tol = rtol * (np.abs(lhs) + np.abs(rhs)) + 1e-300
    holds = bool(np.all(excess <= tol))
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(np.abs(rhs) > 0, lhs / np.abs(rhs), np.where(lhs > 0, np.inf, 0.0))
    k = int(np.argmax(excess / np.maximum(np.abs(rhs), 1e-300))) if not holds else int(np.argmax(ratio))
    sample = {key: np.asarray(v)[k] for key, v in (samples or {}).items()}
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(np.abs(rhs) > 0, excess / np.abs(rhs), np.where(excess > tol, np.inf, 0.0))
    return BoundReport(name, statement, lhs.size, holds, float(np.max(ratio)), float(np.max(excess)), sample, domain,
                       float(np.max(rel)))


# -- samplers -------------------------------------------------------------------

def random_rotations(n: int, rng: np.random.Generator) -> np.ndarray:
    """n rotations covering SO(3): a third uniform (Haar), a third with angles log-uniform
    in [1e-6, 1] rad, a third within [1e-6, 1] rad of 180 deg."""
    out = np.empty((n, 3, 3))
    for i in range(n):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        kind = i % 3
        if kind == 0:
            q = rng.normal(size=4)
            q /= np.linalg.norm(q)
            out[i] = quat_to_rot_np(q)
        elif kind == 1:
            out[i] = expm_so3(axis * 10 ** rng.uniform(-6, 0))
        else:
            out[i] = expm_so3(axis * (np.pi - 10 ** rng.uniform(-6, 0)))
    return out


def error_vectors(n: int, rng: np.random.Generator, low: float = -6, high: float = 2
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (a, b) of 3-vectors with log-uniform sizes in [10^low, 10^high] and
    directions random, aligned or opposed (Cauchy-Schwarz's equality cases)."""
    a = rng.normal(size=(n, 3))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = rng.normal(size=(n, 3))
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    kind = np.arange(n) % 3
    b[kind == 1] = a[kind == 1]
    b[kind == 2] = -a[kind == 2]
    a *= 10 ** rng.uniform(low, high, size=(n, 1))
    b *= 10 ** rng.uniform(low, high, size=(n, 1))
    return a, b


def random_inertias(n: int, rng: np.random.Generator, lo: float = 0.001, hi: float = 0.004) -> np.ndarray:
    """SPD inertias with eigenvalues in [lo, hi] and random principal axes."""
    out = np.empty((n, 3, 3))
    for i, R in enumerate(random_rotations(n, rng)):
        out[i] = R @ np.diag(rng.uniform(lo, hi, size=3)) @ R.T
    return out


# -- the paper's functions, in numpy -----------------------------------------------

def psi(R: np.ndarray, Rd: np.ndarray) -> float:
    """Psi(R, R_d) = 1/2 tr(I - R_d^T R), evaluated as ``|R - R_d|_F^2 / 4`` (the same number
    for rotations, without the cancellation of 3 - tr at small errors)."""
    D = R - Rd
    return 0.25 * float(np.sum(D * D))


def attitude_error(R: np.ndarray, Rd: np.ndarray) -> np.ndarray:
    """e_R = 1/2 (R_d^T R - R^T R_d)^vee."""
    M = 0.5 * (Rd.T @ R - R.T @ Rd)
    return np.array([M[2, 1], M[0, 2], M[1, 0]])


def V_translational(k: float, m: float, c: float, e_x: np.ndarray, e_v: np.ndarray) -> float:
    """V = 1/2 k e_x . e_x + 1/2 m e_v . e_v + c e_x . e_v, a translational ES-CLF block."""
    return 0.5 * k * e_x @ e_x + 0.5 * m * e_v @ e_v + c * e_x @ e_v


def V_rotational(k_R: float, c2: float, J: np.ndarray, R: np.ndarray, Rd: np.ndarray, e_w: np.ndarray) -> float:
    """V_q = k_R Psi(R, R_d) + 1/2 e_w . J e_w + c_2 e_R . e_w, the rotational ES-CLF block."""
    return k_R * psi(R, Rd) + 0.5 * e_w @ J @ e_w + c2 * attitude_error(R, Rd) @ e_w


def quad_form(M: np.ndarray, a: float, b: float) -> float:
    """[a, b] M [a, b]^T: the quadratic form of the symmetric 2x2 matrix M at (a, b)."""
    return M[0, 0] * a * a + 2 * M[0, 1] * a * b + M[1, 1] * b * b


# -- all checks ------------------------------------------------------------------

def _translational_checks(tag, k, m, c, kv, lower, upper, W, n, rng, reports):
    ex, ev = error_vectors(n, rng)
    V = np.array([V_translational(k, m, c, a, b) for a, b in zip(ex, ev)])
    za, zb = np.linalg.norm(ex, axis=1), np.linalg.norm(ev, axis=1)
    s = {"|e_x|": za, "|e_v|": zb, "cos angle": np.einsum("ij,ij->i", ex, ev) / (za * zb)}
    reports.append(check_inequality(f"{tag} lower", f"|z|^2 lower <= V ({tag})", [quad_form(lower, a, b) for a, b in zip(za, zb)], V, s, "all errors"))
    reports.append(check_inequality(f"{tag} upper", f"V <= |z|^2 upper ({tag})", V, [quad_form(upper, a, b) for a, b in zip(za, zb)], s, "all errors"))
    # V-dot along the ideal closed loop m e_v' = -k e_x - kv e_v, by central differences
    h = 1e-6
    Vdot = []
    for a, b in zip(ex, ev):
        acc = (-k * a - kv * b) / m
        ap, bp = a + h * b, b + h * acc
        am, bm = a - h * b, b - h * acc
        Vdot.append((V_translational(k, m, c, ap, bp) - V_translational(k, m, c, am, bm)) / (2 * h))
    reports.append(check_inequality(f"{tag} decay", f"V-dot <= -|z|^2_W ({tag}, ideal PD loop)",
                                    Vdot, [-quad_form(W, a, b) for a, b in zip(za, zb)], s,
                                    "all errors, ideal closed loop", rtol=1e-5))


def run_all_checks(gains: ClfGains, params: SystemParams, matrices: dict, n: int = 3000,
                   seed: int = 0, inertias: str = "params") -> list[BoundReport]:
    """Every Section IV inequality, with the given bound/decay ``matrices`` (either
    :func:`~eshpc.control.lyapunov.bound_matrices` or :func:`~eshpc.control.lyapunov.paper_bound_matrices`).
    ``inertias='random'`` also samples anisotropic J (the matrices are then rebuilt per J
    by the caller's formulas, so pass the builder's output for the params only)."""
    rng = np.random.default_rng(seed)
    g = gains
    reports: list[BoundReport] = []
    # inertia bounds, over random anisotropic J
    Js = random_inertias(n, rng)
    e = rng.normal(size=(n, 3)) * 10 ** rng.uniform(-6, 2, size=(n, 1))
    lam = np.array([np.linalg.eigvalsh(J)[[0, -1]] for J in Js])
    eJe = np.einsum("ni,nij,nj->n", e, Js, e)
    ee = np.einsum("ni,ni->n", e, e)
    reports.append(check_inequality("inertia lower", "lambda_m |e|^2 <= e.J e", lam[:, 0] * ee, eJe, domain="random SPD J"))
    reports.append(check_inequality("inertia upper", "e.J e <= lambda_M |e|^2", eJe, lam[:, 1] * ee, domain="random SPD J"))
    # Psi against |e_R|^2
    R = random_rotations(n, rng)
    Rd = random_rotations(n, rng)[rng.permutation(n)]
    # pair them so the relative rotation covers small, generic and near-180 deg errors
    rel = random_rotations(n, rng)
    R = np.einsum("nij,njk->nik", Rd, rel)
    P = np.array([psi(a, b) for a, b in zip(R, Rd)])
    eR2 = np.array([attitude_error(a, b) @ attitude_error(a, b) for a, b in zip(R, Rd)])
    ang = np.degrees(np.arccos(np.clip(1 - P, -1, 1)))
    s = {"Psi": P, "|e_R|^2": eR2, "error angle [deg]": ang}
    reports.append(check_inequality("Psi lower (paper)", "|e_R|^2 <= Psi", eR2, P, s, "all attitudes"))
    reports.append(check_inequality("Psi lower (Lee 2012)", "|e_R|^2 / 2 <= Psi", 0.5 * eR2, P, s, "all attitudes"))
    reports.append(check_inequality("Psi upper, all attitudes", "Psi <= 2 |e_R|^2", P, 2 * eR2, s, "all attitudes"))
    inside = P <= matrices["psi_max"]
    s_in = {k: v[inside] for k, v in s.items()}
    reports.append(check_inequality("Psi upper, Psi <= psi_max", "Psi <= |e_R|^2 / (2 - psi_max)", P[inside],
                                    eR2[inside] / (2 - matrices["psi_max"]), s_in, f"Psi <= {matrices['psi_max']}"))
    # translational blocks
    _translational_checks("Q1", g.k_q, params.m_Q, g.c_1, g.k_vq, matrices["Q1_lower"], matrices["Q1_upper"],
                          matrices["W1"], n, rng, reports)
    _translational_checks("L1", g.k_l, params.m_L, g.c_3, g.k_vl, matrices["L1_lower"], matrices["L1_upper"],
                          matrices["W3"], n, rng, reports)
    # rotational block
    J = params.J
    ew = rng.normal(size=(n, 3)) * 10 ** rng.uniform(-6, 2, size=(n, 1))
    kind = np.arange(n) % 3  # aligned / opposed with e_R to hit the Cauchy-Schwarz equality cases
    eR = np.array([attitude_error(a, b) for a, b in zip(R, Rd)])
    nrm = np.linalg.norm(ew, axis=1, keepdims=True)
    unit_eR = eR / np.maximum(np.linalg.norm(eR, axis=1, keepdims=True), 1e-300)
    ew[kind == 1] = (unit_eR * nrm)[kind == 1]
    ew[kind == 2] = (-unit_eR * nrm)[kind == 2]
    Vq = np.array([V_rotational(g.k_R, g.c_2, J, a, b, w) for a, b, w in zip(R, Rd, ew)])
    za, zb = np.sqrt(eR2), np.linalg.norm(ew, axis=1)
    s = {"|e_R|": za, "|e_w|": zb, "Psi": P, "error angle [deg]": ang}
    reports.append(check_inequality("Q2 lower", "|z|^2 lower <= V_q", [quad_form(matrices["Q2_lower"], a, b) for a, b in zip(za, zb)], Vq, s, "all attitudes"))
    up = np.array([quad_form(matrices["Q2_upper"], a, b) for a, b in zip(za, zb)])
    reports.append(check_inequality("Q2 upper, all attitudes", "V_q <= |z|^2 upper", Vq, up, s, "all attitudes"))
    reports.append(check_inequality("Q2 upper, Psi <= psi_max", "V_q <= |z|^2 upper", Vq[inside], up[inside],
                                    {k: v[inside] for k, v in s.items()}, f"Psi <= {matrices['psi_max']}"))
    # V_q-dot along the ideal attitude loop, by central differences of an actual motion
    h = 1e-6
    Jinv = np.linalg.inv(J)
    Vdot, rhs = [], []
    for a, b, w in zip(R, Rd, ew):
        # scale down huge rates so the finite difference stays accurate
        w = w if np.linalg.norm(w) < 30 else w * 30 / np.linalg.norm(w)
        wd = rng.normal(size=3)
        wd_dot = rng.normal(size=3)
        omega = w + a.T @ b @ wd
        eRv = attitude_error(a, b)
        ew_dot = Jinv @ (-g.k_R * eRv - g.k_omega * w)
        omega_dot = ew_dot - np.cross(omega, a.T @ b @ wd) + a.T @ b @ wd_dot

        D0 = a - b
        rest0 = 0.5 * w @ J @ w + g.c_2 * eRv @ w

        def dV(t: float) -> float:
            # V(t) - V(0), with the Psi part formed from increments: near 180 deg Psi ~ 2
            # and a plain difference of V would lose the derivative to round-off
            dR = a @ expm_so3_minus_identity(t * omega + 0.5 * t * t * omega_dot)
            dRd = b @ expm_so3_minus_identity(t * wd + 0.5 * t * t * wd_dot)
            Rt, Rdt = a + dR, b + dRd
            dD = dR - dRd
            dpsi = 0.25 * float(np.sum(dD * (2 * D0 + dD)))
            ewt = (omega + t * omega_dot) - Rt.T @ Rdt @ (wd + t * wd_dot)
            rest = 0.5 * ewt @ J @ ewt + g.c_2 * attitude_error(Rt, Rdt) @ ewt
            return g.k_R * dpsi + rest - rest0

        Vdot.append((dV(h) - dV(-h)) / (2 * h))
        rhs.append(-quad_form(matrices["W2"], np.linalg.norm(eRv), np.linalg.norm(w)))
    zs = {"|e_R|": za, "|e_w| (capped at 30)": np.minimum(zb, 30), "error angle [deg]": ang}
    reports.append(check_inequality("W2 decay", "V_q-dot <= -|z|^2_W2 (ideal attitude loop)", Vdot, rhs, zs,
                                    "all attitudes, ideal closed loop", rtol=1e-4))
    return reports
