"""The plant: the truth the controllers fly against.

RK4 on the paper's hybrid model (:mod:`eshpc.model.dynamics`) with real mode switching:

* taut -> slack when the cable tension the taut model needs would be negative
  (a cable can pull, not push);
* slack -> taut when the payload reaches the cable length; the instant is located
  inside the step by bisection, and a perfectly inelastic impulse along the cable
  removes the relative velocity along xi while conserving linear momentum
  (the collision model of the group's simulator RotorTM, see the book's *Sources and notes*).

After every step the quaternion is renormalised and, in taut mode, positions and
velocities are projected back onto ``|x_L - x_Q| = l`` and xi . (v_L - v_Q) = 0 with
the mass metric (which keeps the centre of mass and the linear momentum), so
neither constraint drifts on long runs. The x_L^C entries of the state are
re-derived from positions and attitude (eq. loadpos_in_cam_fram) for the same reason.

Speed: a control period's steps (three or four at 500 Hz under a 150 Hz controller) run in one
compiled call (:meth:`Plant.advance`, :func:`fused_period`) whenever no step in it switches
mode; the period is taken step by step otherwise. Both give the same bits (tested).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Iterable

import casadi as ca
import numpy as np

from eshpc.sim.disturbances import PayloadMotion, StepForce, StepMoment
from eshpc.model.codegen import compiled
from eshpc.model.fastcall import NumpyFunction
from eshpc.model.integrators import rk4_step
from eshpc.model.dynamics import (NW, held_payload_dynamics, held_payload_tension, payload_in_camera,
                    plant_dynamics, tension_expr)
from eshpc.params import SystemParams
from eshpc.state import NX, NU, X, check_input, check_state
from eshpc.validate import finite_number

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = ["Plant", "SimulationDiverged", "ImpactEvent", "inelastic_impact", "cable_tension_with_disturbance"]


class SimulationDiverged(RuntimeError):
    """The plant state became non-finite (e.g. a controller commanded absurd inputs)."""


@dataclass
class ImpactEvent:
    """A slack -> taut impact: time, relative speed along the cable before it [m/s],
    the impulse magnitude [N s] and the kinetic energy it dissipated [J]."""

    t: float
    closing_speed: float
    impulse: float
    energy_loss: float

    def to_dict(self) -> dict:
        """The impact as an event dict (``kind`` ``impact``), as stored in a record."""
        return {"kind": "impact", "t": self.t, "closing_speed": self.closing_speed,
                "impulse": self.impulse, "energy_loss": self.energy_loss}


def cable_tension_with_disturbance(params: SystemParams) -> ca.Function:
    """``(x, u, w) -> f_c``: the taut-mode tension including exogenous forces."""
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    w = ca.SX.sym("w", NW)
    return ca.Function("tension_w", [x, u, w], [tension_expr(params, x, u, w[0:3], w[3:6])])


def fused_step(params: SystemParams) -> ca.Function:
    """``(x, u, s, w, dt) -> (f_c, xdot, x_next)``: the taut-mode tension with disturbances, the
    state derivative and one RK4 step (w held over the step) in one Function, so that a plant
    step costs one CasADi call instead of three. The same expressions as
    :func:`cable_tension_with_disturbance`, ``plant_dynamics`` and ``rk4_step`` (inlined), so the
    same numbers."""
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    s = ca.SX.sym("s")
    w = ca.SX.sym("w", NW)
    dt = ca.SX.sym("dt")
    xdot = plant_dynamics(params)
    rk4 = rk4_step(xdot, "plant_rk4")
    return ca.Function("plant_fused_step", [x, u, s, w, dt],
                       [cable_tension_with_disturbance(params)(x, u, w), xdot(x, u, s, w), rk4(x, u, s, w, w, w, dt)],
                       ["x", "u", "s", "w", "dt"], ["f_c", "xdot", "x_next"])


def _projection_coefficients(params: SystemParams) -> tuple[float, ...]:
    """(k_L, k_Q, w_L, w_Q, M) of the taut projection: the cable's ends at k_L, -k_Q along xi from the
    centre of mass, the relative velocity shared in the mass ratios w_L, w_Q; M the total mass."""
    M = params.total_mass
    return params.m_Q / M * params.l, params.m_L / M * params.l, params.m_Q / M, params.m_L / M, M


def _finish_values(v: list, taut: bool, params: SystemParams, proj: tuple, sqrt) -> list:
    """The state's first 16 entries ``v`` (a list of Python floats or of CasADi scalars) with the
    quaternion renormalised and, ``taut``, positions and velocities projected onto the cable
    constraint with the mass metric (centre of mass and momentum kept), in place. One body for the
    plant's scalar code and its compiled period, so both run the same operations in the same order
    (3-term sums left to right, as numpy's dot does them): the same bits."""
    qw, qx, qy, qz = v[12:16]
    n = sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    v[12:16] = qw / n, qx / n, qy / n, qz / n
    if taut:
        kL, kQ, wL, wQ, M = proj
        mL, mQ = params.m_L, params.m_Q
        d0, d1, d2 = v[0] - v[6], v[1] - v[7], v[2] - v[8]
        nd = sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        x0, x1, x2 = d0 / nd, d1 / nd, d2 / nd
        r0, r1, r2 = v[3] - v[9], v[4] - v[10], v[5] - v[11]
        a = x0 * r0 + x1 * r1 + x2 * r2
        t0, t1, t2 = r0 - a * x0, r1 - a * x1, r2 - a * x2
        c = [(mL * v[i] + mQ * v[i + 6]) / M for i in range(6)]  # centre of mass, its velocity
        v[0:12] = (c[0] + kL * x0, c[1] + kL * x1, c[2] + kL * x2,
                   c[3] + wL * t0, c[4] + wL * t1, c[5] + wL * t2,
                   c[0] - kQ * x0, c[1] - kQ * x1, c[2] - kQ * x2,
                   c[3] - wQ * t0, c[4] - wQ * t1, c[5] - wQ * t2)
    return v


def _finish_expr(params: SystemParams, x: ca.SX, taut: bool) -> ca.SX:
    """:meth:`Plant._finish_free` as an expression (:func:`_finish_values` on CasADi scalars), x_L^C
    re-derived from the result."""
    v = _finish_values([x[i] for i in range(NX)], taut, params, _projection_coefficients(params), ca.sqrt)
    y = ca.vertcat(*v)
    return ca.vertcat(y[:19], payload_in_camera(params)(y))


def fused_period(params: SystemParams, K: int, taut: bool) -> ca.Function:
    """``(x, u, s, W[9 x K], dts[K]) -> (X[22 x K], f_c[K], xdot[22 x K], dist[K])``: K plant steps
    of one control period in one Function, the mode held (``taut``; ``s`` its value for the
    model): for each step k from the state x_k (x_0 = x), under the disturbance W[:, k] and the
    input u held, the taut-mode tension f_c[k] and the state derivative at x_k (what the
    tension check and the IMU read), the RK4 step over dts[k], and ``|x_L - x_Q|`` of that raw step
    (the slack-mode impact check); X[:, k] is x_{k+1} after :func:`_finish_expr`. Each step is
    the expression of :func:`fused_step` and :meth:`Plant._finish_free`, so a period without
    mode changes gives the numbers of K single steps; the plant uses it only for such periods
    (:meth:`Plant.advance`)."""
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    s = ca.SX.sym("s")
    W = ca.SX.sym("W", NW, K)
    dts = ca.SX.sym("dts", K)
    xdot = plant_dynamics(params)
    rk4 = rk4_step(xdot, "plant_rk4")
    tension = cable_tension_with_disturbance(params)
    xs, fcs, xds, ds = [], [], [], []
    xk = x
    for k in range(K):
        w = W[:, k]
        fcs.append(tension(xk, u, w))
        xds.append(xdot(xk, u, s, w))
        x1 = rk4(xk, u, s, w, w, w, dts[k])
        e = x1[0:3] - x1[6:9]
        ds.append(ca.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2]))
        xk = _finish_expr(params, x1, taut)
        xs.append(xk)
    return ca.Function(f"plant_period{K}_{'taut' if taut else 'slack'}", [x, u, s, W, dts],
                       [ca.horzcat(*xs), ca.vertcat(*fcs), ca.horzcat(*xds), ca.vertcat(*ds)],
                       ["x", "u", "s", "W", "dts"], ["X", "f_c", "xdot", "dist"])


@functools.lru_cache(maxsize=64)
def _compiled_period(params: SystemParams, K: int, taut: bool) -> ca.Function:
    """:func:`fused_period` compiled to C (cached on disk), loaded once per process."""
    return compiled(fused_period(params, K, taut), verbose=False)[0]


@functools.lru_cache(maxsize=16)
def _compiled_plant_functions(params: SystemParams) -> dict[str, ca.Function]:
    """The plant's per-step Functions compiled to C (cached on disk by
    :func:`eshpc.model.codegen.compiled`, loaded once per process and parameter set): the fused
    step, the bare RK4 step, the tension and the camera-frame payload position. Compiled code
    runs the same floating-point operations as CasADi's interpreter (no fast-math), three times
    faster for the fused step (about 6 against 18 us). Without a compiler the interpreted
    Functions are used, with the warning of :func:`compiled`."""
    fns = {"fused": fused_step(params), "rk4": rk4_step(plant_dynamics(params), "plant_rk4"),
           "tension": cable_tension_with_disturbance(params), "cam": payload_in_camera(params)}
    return {k: compiled(f, verbose=False)[0] for k, f in fns.items()}


def inelastic_impact(params: SystemParams, x: ArrayLike, t: float = 0.0, *, held: bool = False
                     ) -> tuple[np.ndarray, ImpactEvent]:
    """Perfectly inelastic slack -> taut impulse along xi (the RotorTM collision model).

    With v_n = xi . (v_L - v_Q) > 0 the closing speed, the impulse P = mu v_n (mu the
    reduced mass) acts as -P xi on the payload and +P xi on the quadrotor: linear momentum
    is conserved, the relative velocity along xi vanishes, and the kinetic energy drops by
    mu v_n^2 / 2 >= 0. With ``held=True`` the payload is held by a gripper (infinite mass):
    only the quadrotor's velocity changes. A state that is not separating is returned as is.
    """
    x = check_state(x).copy()
    d = x[X.xL] - x[X.xQ]
    xi = d / np.linalg.norm(d)
    v_n = float(xi @ (x[X.vL] - x[X.vQ]))
    if v_n <= 0.0:
        return x, ImpactEvent(t, v_n, 0.0, 0.0)
    if held:
        impulse = params.m_Q * v_n
        x[X.vQ] += v_n * xi
        loss = 0.5 * params.m_Q * v_n**2
    else:
        mu = params.reduced_mass
        impulse = mu * v_n
        x[X.vL] -= impulse / params.m_L * xi
        x[X.vQ] += impulse / params.m_Q * xi
        loss = 0.5 * mu * v_n**2
    return x, ImpactEvent(t, v_n, impulse, loss)


@dataclass
class _StepInfo:
    tension: float = 0.0
    events: list = field(default_factory=list)


class Plant:
    """Hybrid quadrotor-payload plant.

    Parameters
    ----------
    params
        the plant's physical parameters (may differ from a controller's model,
        e.g. ``params.replace(m_L=1.5 * params.m_L)`` for the mass-mismatch study).
    rate_hz
        integration rate (Table II: 500 Hz).
    disturbances
        :class:`StepForce` / :class:`StepMoment` objects.
    payload_motion
        optional :class:`PayloadMotion` (a gripper holding the payload).
    ground
        height [m] of the ground plane (world z). The plant has no contact model: a flight in
        which the vehicle or the payload reaches the ground ends there, as a crash
        (:class:`~eshpc.sim.runner.Flight`, ``metadata['ground_contact']``). None: no ground.
    """

    #: relative tolerance on ``|x_L - x_Q| = l`` when a state is declared taut
    TAUT_TOL = 1e-6
    #: a taut cable whose tension is below this [N] at a step start has its period taken step by
    #: step by :meth:`advance` (where :meth:`step` decides, at zero, whether it goes slack)
    SWITCH_MARGIN_N = 1e-6

    def __init__(self, params: SystemParams = SystemParams(), *, rate_hz: float = 500.0,
                 disturbances: Iterable[StepForce | StepMoment] = (), payload_motion: PayloadMotion | None = None,
                 ground: float | None = 0.0):
        if not isinstance(params, SystemParams):
            raise ValueError(f"params must be a SystemParams, got {type(params).__name__}")
        rate_hz = finite_number("rate_hz [Hz]", rate_hz, positive=True)
        self.params = params
        self.rate_hz = rate_hz
        self.dt = 1.0 / rate_hz
        self.disturbances = tuple(disturbances)
        for d in self.disturbances:
            if not isinstance(d, (StepForce, StepMoment)):
                raise ValueError(f"disturbances must be StepForce or StepMoment, got {type(d).__name__}")
        if payload_motion is not None and not isinstance(payload_motion, PayloadMotion):
            raise ValueError(f"payload_motion must be a PayloadMotion, got {type(payload_motion).__name__}")
        self.payload_motion = payload_motion
        self.ground = None if ground is None else finite_number("ground [m]", ground)
        fns = _compiled_plant_functions(params)
        self._rk4 = NumpyFunction(fns["rk4"])
        self._rk4_held = NumpyFunction(rk4_step(held_payload_dynamics(params), "held_rk4"))  # gripper flights only
        self._tension = NumpyFunction(fns["tension"])
        self._held_tension = NumpyFunction(held_payload_tension(params))
        self._cam = NumpyFunction(fns["cam"])
        self._fused = NumpyFunction(fns["fused"])
        self._period: dict = {}  # (steps, mode) -> NumpyFunction of _compiled_period, made at first use
        self._pre = None  # (t, s, u bytes, dt, f_c, xdot, x_next) from prepare()
        self._w_cache = None  # (t, w)
        self._proj = _projection_coefficients(params)
        self._xdot = None
        self._xdot_held = None
        self._fc_cache = None  # (t, u bytes, tension) of the current state
        self._x = None
        self._s = 1
        self._t = 0.0
        self._grasp_origin: np.ndarray | None = None

    # -- state ---------------------------------------------------------------
    @property
    def x(self) -> np.ndarray:
        """Current true state (a copy)."""
        return self._x.copy()

    @property
    def s(self) -> int:
        """Current true mode: 1 taut, 0 slack."""
        return self._s

    @property
    def t(self) -> float:
        """Current time [s]."""
        return self._t

    def reset(self, x0: ArrayLike, t0: float = 0.0, s0: int | None = None) -> None:
        """Set the state. ``s0=None`` infers the mode from the cable length; a cable
        longer than l is rejected. The x_L^C entries are recomputed from x0."""
        x = check_state(x0, "x0").copy()
        qn = np.linalg.norm(x[X.q])
        if abs(qn - 1.0) > 1e-6:
            raise ValueError(f"x0 quaternion must have unit norm, got norm {qn:.6g}")
        l = self.params.l
        d = np.linalg.norm(x[X.xL] - x[X.xQ])
        if d > l * (1 + self.TAUT_TOL):
            raise ValueError(f"x0 has |x_L - x_Q| = {d:.6g} m, longer than the cable l = {l:.6g} m")
        taut_geom = d >= l * (1 - self.TAUT_TOL)
        if s0 is None:
            s0 = 1 if taut_geom else 0
        if s0 not in (0, 1):
            raise ValueError(f"s0 must be 0 (slack), 1 (taut) or None, got {s0!r}")
        if s0 == 1 and not taut_geom:
            raise ValueError(f"s0 = 1 (taut) but |x_L - x_Q| = {d:.6g} m < l = {l:.6g} m")
        self._t = float(t0)
        self._s = int(s0)
        self._fc_cache = None
        self._pre = None
        self._grasp_origin = None
        if self._held(self._t):
            self._grasp_origin = x[X.xL].copy()
        self._x = self._finish(x, self._s, self._held(self._t))

    def prepare(self, u: ArrayLike, dt: float | None = None) -> None:
        """Evaluate, in one CasADi call, the tension, the state derivative and the RK4 step of
        the coming ``step(u, dt)`` from the current state; :meth:`tension`, :meth:`xdot` and
        :meth:`step` with the same input then reuse them (the runner calls this once per plant
        step). Only an optimisation: without it the results are the same."""
        if self._x is None or self._held(self._t):
            return
        u = check_input(u, "u")
        dt = self.dt if dt is None else float(dt)
        fc, xd, x1 = self._fused(self._x, u, self._s, self.w(self._t), dt)
        self._pre = (self._t, self._s, u.tobytes(), dt, float(fc[0]), xd, x1)

    def _prepared(self, u: np.ndarray):
        pre = self._pre
        if (pre is not None and pre[0] == self._t and pre[1] == self._s and u.dtype == np.float64 and u.shape == (NU,)
                and pre[2] == u.tobytes()):
            return pre
        return None

    def tension(self, u: ArrayLike) -> float:
        """Cable tension [N] now under input u: the taut-mode constraint force, or 0
        when the cable is slack (or when taut-mode dynamics would need it to push)."""
        if self._s == 0:
            return 0.0
        pre = self._prepared(u) if type(u) is np.ndarray else None  # prepare() checked this u
        if pre is None:
            u = check_input(u, "u")
        else:
            self._fc_cache = (self._t, pre[2], pre[4])
            return max(pre[4], 0.0)
        fc = self._tension_now(self._x, u, self.w(self._t), self._t, self._held(self._t))
        # the runner asks for this right before stepping with the same input: step() reuses it
        self._fc_cache = (self._t, u.tobytes(), fc)
        return max(fc, 0.0)

    def xdot(self, u: ArrayLike) -> np.ndarray:
        """The true state derivative now under input u (what an IMU feels)."""
        pre = self._prepared(u) if type(u) is np.ndarray else None  # prepare() checked this u
        if pre is not None:
            return pre[5].copy()
        u = check_input(u, "u")
        w = self.w(self._t)
        if self._held(self._t):
            if self._xdot_held is None:
                self._xdot_held = NumpyFunction(held_payload_dynamics(self.params))
            return self._xdot_held(self._x, u, self._s, self._held_w(self._t, w))
        if self._xdot is None:
            self._xdot = NumpyFunction(plant_dynamics(self.params))
        return self._xdot(self._x, u, self._s, w)

    # -- exogenous inputs ----------------------------------------------------
    def w(self, t: float) -> np.ndarray:
        """Disturbance vector [F_L, F_Q, tau_ext] at time t."""
        cached = self._w_cache
        if cached is not None and cached[0] == t:
            return cached[1].copy()
        w = np.zeros(NW)
        for d in self.disturbances:
            w += d.w(t)
        self._w_cache = (t, w.copy())
        return w

    def _held(self, t: float) -> bool:
        return self.payload_motion is not None and self.payload_motion.held(t)

    def _held_w(self, t: float, w: np.ndarray) -> np.ndarray:
        _, _, a = self.payload_motion.offset(t)
        return np.concatenate([a, w[3:9]])

    # -- one step --------------------------------------------------------------
    def step(self, u: ArrayLike, dt: float | None = None) -> _StepInfo:
        """Advance by ``dt`` (default 1/rate_hz) under the input u held constant.
        Returns the tension at the step's start and any events (mode switches, impacts)."""
        if self._x is None:
            raise RuntimeError("call Plant.reset(x0) before Plant.step")
        pre = self._prepared(u) if type(u) is np.ndarray else None
        if pre is None:  # prepare() checked a prepared u
            u = check_input(u, "u")
            pre = self._prepared(u)
        dt = self.dt if dt is None else float(dt)
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        info = _StepInfo()
        t = self._t
        held = self._held(t)
        if held and self._grasp_origin is None:
            self._grasp_origin = self._x[X.xL].copy()
            info.events.append({"kind": "grasp", "t": t})
        if not held and self._grasp_origin is not None:
            self._grasp_origin = None
            info.events.append({"kind": "release", "t": t})
        w = self.w(t)
        x, s = self._x, self._s
        if held:
            pre = None
        if pre is not None and pre[3] != dt:
            pre = None
        remaining = dt
        for _ in range(8):  # at most a few mode changes inside one step
            if s == 1:
                cached = self._fc_cache
                if remaining == dt and pre is not None:
                    fc = pre[4]
                elif remaining == dt and cached is not None and cached[0] == t and cached[1] == u.tobytes():
                    fc = cached[2]
                else:
                    fc = self._tension_now(x, u, w, t, held)
                if remaining == dt:
                    info.tension = max(fc, 0.0)
                if fc < 0.0:
                    s = 0
                    info.events.append({"kind": "slack", "t": t})
            if remaining == dt and pre is not None and s == pre[1]:
                x1 = pre[6]  # the prepared RK4 step (same state, input, mode, w and dt)
            else:
                x1 = self._integrate(x, u, s, w, t, remaining, held)
            if s == 0 and self._dist(x1) >= self.params.l:
                tau = self._locate_impact(x, u, w, t, remaining, held)
                x = self._integrate(x, u, 0, w, t, tau, held)
                x, ev = self._impact(x, t + tau, held)
                info.events.append(ev.to_dict())
                info.events.append({"kind": "taut", "t": t + tau})
                s = 1
                t += tau
                remaining -= tau
                if remaining <= 1e-12:
                    break
                continue
            x = x1
            t += remaining
            break
        self._t = self._t + dt
        self._s = s
        self._fc_cache = None
        self._pre = None
        self._x = self._finish(x, s, self._held(self._t) or held)
        if not math.isfinite(self._x.sum()):  # NaN or inf anywhere (or an overflowing sum: diverged too)
            raise SimulationDiverged(f"plant state became non-finite at t = {self._t:.4f} s")
        return info

    def add_disturbances(self, disturbances: Iterable[StepForce | StepMoment]) -> None:
        """Add disturbances to the plant from now on (a branched flight, :meth:`eshpc.sim.runner.Flight.branch`)."""
        new = tuple(disturbances)
        for d in new:
            if not isinstance(d, (StepForce, StepMoment)):
                raise ValueError(f"disturbances must be StepForce or StepMoment, got {type(d).__name__}")
        self.disturbances = self.disturbances + new
        self._w_cache = None
        self._pre = None
        self._fc_cache = None

    def advance(self, u: np.ndarray, dts: tuple[float, ...]):
        """Several plant steps under the input ``u`` (4 floats, checked by the caller) in one
        compiled call (:func:`fused_period`), when that is exactly what :meth:`step` would do:
        no gripper, the mode unchanged throughout (a taut cable's tension positive at every
        step, a slack cable short of its length after every step, both with a margin) and every
        number finite. Then the plant is moved on and ``(X, f_c, xdot, w)`` is returned: the
        states at the steps' starts (K + 1 rows, the last the new state), the taut-mode tension,
        the state derivative and the disturbance at each start (the runner records them and
        feeds the IMU). Otherwise nothing changes and None is returned: the caller takes the
        steps one by one (:meth:`step` then handles the switch, the impact or the divergence)."""
        if self._x is None or self.payload_motion is not None:
            return None
        K = len(dts)
        t = self._t
        ts, W = [], np.empty((K, NW))
        for k, dt in enumerate(dts):
            ts.append(t)
            W[k] = self.w(t)
            t = t + dt
        s = self._s
        fn = self._period.get((K, s))
        if fn is None:
            fn = self._period[(K, s)] = NumpyFunction(_compiled_period(self.params, K, s == 1))
        Xn, fc, xd, dist = fn(self._x, u, float(s), W.ravel(), np.asarray(dts, dtype=float))
        if s == 1:
            if fc.min() < self.SWITCH_MARGIN_N:
                return None
        elif dist.max() >= self.params.l * (1.0 - self.TAUT_TOL):
            return None
        if not math.isfinite(Xn.sum() + xd.sum()):
            return None
        X_ = np.empty((K + 1, NX))
        X_[0] = self._x
        X_[1:] = Xn.reshape(K, NX)
        self._x = X_[K].copy()
        self._t = t
        self._fc_cache = None
        self._pre = None
        return X_, fc, xd.reshape(K, NX), W

    # -- helpers ---------------------------------------------------------------
    def _tension_now(self, x, u, w, t, held) -> float:
        if held:
            return float(self._held_tension(x, u, self._held_w(t, w))[0])
        return float(self._tension(x, u, w)[0])

    def _integrate(self, x, u, s, w, t, tau, held) -> np.ndarray:
        if held:
            return self._rk4_held(x, u, s, self._held_w(t, w), self._held_w(t + tau / 2, w),
                                  self._held_w(t + tau, w), tau)
        return self._rk4(x, u, s, w, w, w, tau)

    def _dist(self, x) -> float:
        d = x[X.xL] - x[X.xQ]
        return math.sqrt(d.dot(d))  # = np.linalg.norm(d), the same operations

    def _locate_impact(self, x, u, w, t, dt, held) -> float:
        """Bisection for the first time in (0, dt] at which the slack-mode flow reaches
        ``|x_L - x_Q| = l`` (to ~1e-12 s)."""
        lo, hi = 0.0, dt
        l = self.params.l
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            if self._dist(self._integrate(x, u, 0, w, t, mid, held)) >= l:
                hi = mid
            else:
                lo = mid
            if hi - lo < 1e-12:
                break
        return hi

    def _impact(self, x, t, held) -> tuple[np.ndarray, ImpactEvent]:
        return inelastic_impact(self.params, x, t, held=held)

    def _finish(self, x, s, held) -> np.ndarray:
        """Renormalise q, project onto the taut constraint, re-derive x_L^C, and impose
        the gripper's prescribed payload motion."""
        if not held:
            return self._finish_free(x, s)
        p = self.params
        x = x.copy()
        q = x[X.q]
        q /= math.sqrt(q.dot(q))  # = np.linalg.norm(q): sqrt of the same dot product
        if self._grasp_origin is not None:
            off, vel, _ = self.payload_motion.offset(self._t)
            x[X.xL] = self._grasp_origin + off
            x[X.vL] = vel
        if s == 1:
            d = x[X.xL] - x[X.xQ]
            xi = d / math.sqrt(d.dot(d))
            v_rel = x[X.vL] - x[X.vQ]
            v_rel_t = v_rel - (xi @ v_rel) * xi
            x[X.xQ] = x[X.xL] - p.l * xi
            x[X.vQ] = x[X.vL] - v_rel_t
        x[X.xLC] = self._cam(x)
        return x

    def _finish_free(self, x, s) -> np.ndarray:
        """:meth:`_finish` without a gripper, in scalar arithmetic: the same floating-point
        operations, in the same order, as the vector form (3- and 4-term dot products summed
        left to right, as numpy's dot does them), at a fraction of the cost of a dozen tiny
        numpy calls. The state's layout is [x_L, v_L, x_Q, v_Q, q, omega, x_L^C]."""
        v = _finish_values(x.tolist(), s == 1, self.params, self._proj, math.sqrt)
        out = np.array(v)
        out[19:22] = self._cam(out)
        return out
