"""Differential flatness of the quadrotor with a taut cable (Sreenath, Lee and Kumar,
CDC 2013): the payload position x_L(t) and the yaw psi(t) determine everything else.

::

    a        = x_L'' + g e3
    xi       = -a / |a|,               tension T = m_L |a|
    x_Q      = x_L - l xi              (and its derivatives v_Q, a_Q)
    f R e3   = m_Q (a_Q + g e3) + m_L a       (quadrotor Newton, with T xi = -m_L a)
    b3 = f R e3 / f,  b2 = b3 x b1c / |b3 x b1c|,  b1 = b2 x b3,  b1c = (cos psi, sin psi, 0)
    omega_d  = (R_d^T R_d')^vee,  tau_d = J omega_d' + omega_d x J omega_d

All time derivatives come from CasADi's automatic differentiation of the
trajectory's expression, so they are exact (x_L is needed up to its 6th derivative).
"""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from eshpc.model.codegen import BoundedDict, compiled
from eshpc.params import SystemParams
from eshpc.model.so3 import rot_to_quat, rot_to_quat_many, vee
from eshpc.state import NR, NX, X
from eshpc.reference.trajectories import Trajectory
from eshpc.model.dynamics import payload_in_camera

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = ["FlatReference", "flat_reference"]

_E3 = ca.DM([0.0, 0.0, 1.0])


def _d(expr, t):
    return ca.jacobian(expr, t)


class FlatReference:
    """The full taut-mode reference of a payload trajectory.

    ``at(t)`` returns a dict of numpy arrays: x_L, v_L, a_L, x_Q, v_Q, a_Q, xi, xi_dot,
    tension, f, R_d (3x3), q_d, omega_d, omega_dot_d, tau_d, psi; ``state(t)`` the
    22-dimensional reference state (x_L^C filled from the geometry), and ``rate(t)`` the
    time derivative of its first 19 entries, which the ES-CLF's V-dot needs."""

    def __init__(self, params: SystemParams, trajectory: Trajectory):
        if not isinstance(trajectory, Trajectory):
            raise ValueError(f"trajectory must be an eshpc Trajectory, got {type(trajectory).__name__}")
        self.params = params
        self.trajectory = trajectory
        _reference_function(params, trajectory)  # the expression now: a bad trajectory fails here
        self._fn = None  # (compiled Function, rows of each output, numbers): on first use, :meth:`_compiled`
        self._last_q = None

    def _compiled(self) -> tuple[ca.Function, dict, np.ndarray | None]:
        """:func:`_table_function` of this reference, looked up once."""
        if self._fn is None:
            self._fn = _table_function(self.params, self.trajectory)
        return self._fn

    def at(self, t: float) -> dict:
        """The reference at time ``t``: a dict of numpy arrays and numbers (see the class docstring)."""
        # the compiled function of table(): the same values as the interpreted one, in a tenth
        # of the time (the geometric controller asks for one sample every step)
        fn, rows, numbers = self._compiled()
        v = np.asarray(fn(float(t)) if numbers is None else fn(float(t), numbers)).reshape(-1)
        r = {k: v[sl] for k, sl in rows.items()}
        r["R_d"] = r["R_d"].reshape(3, 3, order="F")  # CasADi is column-major
        r["tension"] = float(r["tension"][0])
        r["f"] = float(r["f"][0])
        r["psi"] = float(r["psi"][0])
        q = rot_to_quat(r["R_d"])
        if self._last_q is not None and q @ self._last_q < 0:  # keep the quaternion continuous
            q = -q
        self._last_q = q
        r["q_d"] = q
        r["u"] = np.concatenate([[r["f"]], r["tau_d"]])
        return r

    def table(self, times: ArrayLike) -> dict:
        """The reference at many times in one vectorised call: arrays r (K, 19) laid out like
        the state's first 19 entries, r_dot (K, 19), u (K, 4) and x_LC (K, 3)."""
        times = np.asarray(times, dtype=float).reshape(-1)
        K = len(times)
        fn, rows, numbers = self._compiled()
        args = [times[None, :]] if numbers is None else [times[None, :], np.repeat(numbers[:, None], K, axis=1)]
        out = np.asarray(fn.map(K, "serial")(*args))
        o = {n: out[sl] for n, sl in rows.items()}
        Rd = o["R_d"].T.reshape(K, 3, 3).transpose(0, 2, 1)  # column-major 9-vectors
        q = rot_to_quat_many(Rd)
        # continuous sign: q_k flips when q_k . q_(k-1) < 0 after q_(k-1)'s own flips, i.e. when
        # an odd number of the original neighbours' dot products before it are negative
        dots = np.einsum("ij,ij->i", q[1:], q[:-1])
        flips = np.concatenate([[False], np.logical_xor.accumulate(dots < 0)])
        q[flips] = -q[flips]
        w = o["omega_d"].T
        qv, qw = q[:, 1:], q[:, 0]
        q_dot = 0.5 * np.column_stack([-(qv * w).sum(1), qw[:, None] * w + np.cross(qv, w)])
        r = np.column_stack([o["x_L"].T, o["v_L"].T, o["x_Q"].T, o["v_Q"].T, q, w])
        r_dot = np.column_stack([o["v_L"].T, o["a_L"].T, o["v_Q"].T, o["a_Q"].T, q_dot, o["omega_dot_d"].T])
        u = np.column_stack([o["f"].T, o["tau_d"].T])
        cam = payload_in_camera(self.params).map(K, "serial")
        x22 = np.zeros((K, NX))
        x22[:, :NR] = r
        xlc = np.asarray(cam(x22.T)).T
        return {"t": times, "r": r, "r_dot": r_dot, "u": u, "x_LC": xlc}

    def payload_positions(self, times: ArrayLike) -> np.ndarray:
        """Reference payload positions x_L (K, 3) at many times in one call."""
        times = np.asarray(times, dtype=float).reshape(-1)
        return np.asarray(_position_function(self.trajectory).map(len(times), "serial")(times[None, :])).T

    def state(self, t: float, r: dict | None = None) -> np.ndarray:
        """The 22-dimensional reference state at ``t`` (``r``: a result of :meth:`at` to reuse)."""
        r = self.at(t) if r is None else r
        x = np.zeros(NX)
        x[X.xL], x[X.vL], x[X.xQ], x[X.vQ] = r["x_L"], r["v_L"], r["x_Q"], r["v_Q"]
        x[X.q], x[X.omega] = r["q_d"], r["omega_d"]
        x[X.xLC] = np.asarray(payload_in_camera(self.params)(x)).ravel()
        return x

    def rate(self, t: float, r: dict | None = None) -> np.ndarray:
        """d/dt of the reference state's first 19 entries (x_L^C excluded)."""
        r = self.at(t) if r is None else r
        q, w = r["q_d"], r["omega_d"]
        qw, qv = q[0], q[1:]
        q_dot = 0.5 * np.concatenate([[-qv @ w], qw * w + np.cross(qv, w)])
        return np.concatenate([r["v_L"], r["a_L"], r["v_Q"], r["a_Q"], q_dot, r["omega_dot_d"]])


def _table_function(params: SystemParams, trajectory: Trajectory) -> tuple[ca.Function, dict, np.ndarray | None]:
    """:func:`_reference_function` compiled to C with its outputs stacked in one column, the rows
    of each output in it, and the numbers to feed it (for :meth:`FlatReference.table` and
    :meth:`FlatReference.at`). The interpreted Function costs about 0.14 ms per sample (its sixth
    derivatives are some 20 000 operations), so a 12 s table took a quarter of a second per
    flight; compiled, a few ms. One output, not sixteen: a single sample converts one array."""
    fn, numbers = _reference_function(params, trajectory)
    compiled_fn, rows = _compiled_reference(fn)
    return compiled_fn, rows, numbers


@functools.lru_cache(maxsize=64)
def _compiled_reference(fn: ca.Function) -> tuple[ca.Function, dict]:
    """``fn`` with its outputs stacked (the same operations), compiled (cached on disk under a hash
    of the Function, :func:`eshpc.model.codegen.compiled`), and each output's rows in the stack."""
    ins = [ca.SX.sym(fn.name_in(i), fn.size_in(i)) for i in range(fn.n_in())]
    outs = fn(*ins)
    outs = outs if isinstance(outs, (list, tuple)) else [outs]
    rows, start = {}, 0
    for name, o in zip(fn.name_out(), outs):
        rows[name] = slice(start, start + o.numel())
        start += o.numel()
    stacked = ca.Function(fn.name() + "_stacked", ins, [ca.vertcat(*[ca.vec(o) for o in outs])],
                          fn.name_in(), ["stacked"])
    return compiled(stacked, verbose=False)[0], rows


@functools.lru_cache(maxsize=64)
def _position_function(trajectory: Trajectory) -> ca.Function:
    t = ca.SX.sym("t")
    return ca.Function("payload_reference", [t], [trajectory.expr(t)[0]])


def _reference_function(params: SystemParams, trajectory: Trajectory) -> tuple[ca.Function, np.ndarray | None]:
    """The flat reference of ``trajectory`` (module docstring) as an interpreted Function, and
    the numbers to feed it. A trajectory written with :meth:`Trajectory.expr_with` (the built-in
    ones) gets the Function of its whole family, inputs t and the curve's numbers p, built once
    per form and system (:func:`_family_function`): the twenty speeds of Table I then share one
    compiled library instead of compiling twenty (under a second each). Any other gets a Function
    of t alone, built per curve (:func:`_curve_function`); ``None`` for its numbers."""
    numbers = trajectory.numbers()
    if numbers is None or type(trajectory).expr is not Trajectory.expr:
        # no numbers, or a subclass that redefines expr(t) (its curve is not expr_with's)
        return _curve_function(params, trajectory), None
    return _family_function(params, trajectory.form(), trajectory), np.asarray(numbers, dtype=float)


@functools.lru_cache(maxsize=64)
def _curve_function(params: SystemParams, trajectory: Trajectory) -> ca.Function:
    t = ca.SX.sym("t")
    xL, psi = trajectory.expr(t)
    outs = _flat_outputs(params, t, xL, psi)
    return ca.Function("flat_reference", {"t": t, **outs}, ["t"], list(outs))


#: (params, form) -> the family Function (the oldest dropped beyond 64)
_FAMILIES = BoundedDict(64)


def _family_function(params: SystemParams, form: tuple, trajectory: Trajectory) -> ca.Function:
    """The flat reference of every curve of ``form`` (``trajectory`` is one of them), inputs t and
    the curve's numbers p (:meth:`Trajectory.numbers`)."""
    key = (params, form)
    if key not in _FAMILIES:
        t = ca.SX.sym("t")
        p = ca.SX.sym("p", len(trajectory.numbers()))
        xL, psi = trajectory.expr_with(t, [p[i] for i in range(p.shape[0])])
        outs = _flat_outputs(params, t, xL, psi)
        _FAMILIES[key] = ca.Function("flat_reference_family", {"t": t, "p": p, **outs}, ["t", "p"], list(outs))
    return _FAMILIES[key]


def _flat_outputs(params: SystemParams, t: ca.SX, xL: ca.SX, psi: ca.SX) -> dict:
    """The outputs of the flat map (module docstring) for the payload path ``xL`` and yaw ``psi``
    (expressions of ``t``)."""
    vL = _d(xL, t)
    aL = _d(vL, t)
    a = aL + params.g * _E3
    na = ca.norm_2(a)
    xi = -a / na
    xQ = xL - params.l * xi
    vQ = _d(xQ, t)
    aQ = _d(vQ, t)
    F = params.m_Q * (aQ + params.g * _E3) + params.m_L * a
    f = ca.norm_2(F)
    b3 = F / f
    b1c = ca.vertcat(ca.cos(psi), ca.sin(psi), 0)
    b2 = ca.cross(b3, b1c)
    b2 = b2 / ca.norm_2(b2)
    b1 = ca.cross(b2, b3)
    Rd = ca.horzcat(b1, b2, b3)
    Rd_dot = ca.horzcat(*[_d(Rd[:, i], t) for i in range(3)])
    omega = vee(ca.mtimes(Rd.T, Rd_dot))
    omega_dot = _d(omega, t)
    J = ca.DM(params.J)
    tau = ca.mtimes(J, omega_dot) + ca.cross(omega, ca.mtimes(J, omega))
    outs = {"x_L": xL, "v_L": vL, "a_L": aL, "x_Q": xQ, "v_Q": vQ, "a_Q": aQ, "xi": xi,
            "xi_dot": _d(xi, t), "xi_ddot": _d(_d(xi, t), t), "tension": params.m_L * na, "f": f, "R_d": ca.reshape(Rd, 9, 1),
            "omega_d": omega, "omega_dot_d": omega_dot, "tau_d": tau, "psi": psi}
    return outs


def flat_reference(params: SystemParams, trajectory: Trajectory) -> FlatReference:
    """The :class:`FlatReference` of ``trajectory`` for the system ``params``."""
    return FlatReference(params, trajectory)
