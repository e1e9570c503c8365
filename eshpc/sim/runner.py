"""Closed-loop runner: the plant at its rate, a controller at its rate with a
zero-order hold, everything recorded.

Time advances on an integer grid of ticks of 1/lcm(plant rate, control rate)
seconds (1/1500 s for 500 Hz and 150 Hz), so control updates fall exactly where
they should: a plant step that a control instant splits is integrated in two parts.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from eshpc.model.dynamics import hover_input
from eshpc.numerics import twin_index, twin_perturbation
from eshpc.params import SystemParams
from eshpc.sim.plant import Plant, SimulationDiverged
from eshpc.sim.provenance import environment_info
from eshpc.sim.record import Record
from eshpc.validate import finite_number
from eshpc.state import NU, X, check_state

if TYPE_CHECKING:
    from collections.abc import Callable

    from numpy.typing import ArrayLike

__all__ = ["Controller", "Estimator", "Flight", "simulate"]


@runtime_checkable
class Controller(Protocol):
    """What :func:`simulate` flies. ``__call__(t, x, s)`` returns u = [f, tau] from the
    (true or estimated) state and mode; an optional ``diagnostics`` dict (numbers) is
    read after every call; ``reset()`` is called before a flight."""

    def __call__(self, t: float, x: np.ndarray, s: int) -> np.ndarray: ...

    def reset(self) -> None:
        """Prepare for a new flight (called before it starts)."""


@runtime_checkable
class Estimator(Protocol):
    """What :func:`simulate` accepts as ``estimator``: ``reset(x0, s0)`` before the flight,
    then, once per control period, ``step(t, x, xdot, u, s_true) -> (x_hat, s_hat)`` with the
    true state and its derivative (to draw measurements from) and the last input. Optional:
    a ``diagnostics`` dict (recorded with an ``est_`` prefix) and ``on_plant_step(t, x, xdot)``,
    called at every plant step (the IMU rate). :class:`eshpc.estimation.StateEstimator` is the
    paper's (Section V)."""

    def reset(self, x0: np.ndarray, s0: int = 1) -> None:
        """Start from the initial state ``x0`` and mode ``s0`` (before a flight)."""

    def step(self, t: float, x: np.ndarray, xdot: np.ndarray, u: np.ndarray,
             s_true: int) -> tuple[np.ndarray, int]:
        """The estimate (x_hat[22], s_hat) at ``t`` from this control period's measurements."""


def _rate(name: str, value: Any) -> int:
    try:
        f = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a whole number of Hz, got {value!r}") from None
    if not math.isfinite(f) or f <= 0 or f != int(f):
        raise ValueError(f"{name} must be a positive whole number of Hz, got {value!r}")
    return int(f)


def simulate(controller: Controller | Callable[[float, np.ndarray, int], ArrayLike], x0: ArrayLike, duration: float,
             *, plant: Plant | None = None, params: SystemParams = SystemParams(), control_rate_hz: int = 150,
             s0: int | None = None, seed: int | None = None, progress: bool = False,
             metadata: dict | None = None, estimator: Estimator | None = None, twin: int | None = None) -> Record:
    """Fly ``controller`` on ``plant`` (default: a 500 Hz plant with ``params``) from
    ``x0`` for ``duration`` seconds and return the :class:`~eshpc.sim.record.Record`.

    ``estimator`` (e.g. :class:`eshpc.estimation.StateEstimator`): if given, the controller
    flies on its estimate ``(x_hat, s_hat)`` instead of the true state and mode; the
    estimates are recorded in ``record.controller['x_hat']`` and ``['s_hat']``.

    Controller exceptions and non-finite commands never end the flight: the previous
    command is held, the failure is counted in ``metadata['controller_failures']`` and
    logged as an event. A plant that diverges ends the flight early, flagged in
    ``metadata['diverged']``; so does the vehicle or the payload reaching the plant's ground
    (``plant.ground``), checked at every control instant and recorded in
    ``metadata['ground_contact']`` (``{"t": ..., "body": "vehicle" | "payload"}``, None if it never did).

    ``twin``: fly the rounding twin ``twin`` of this flight instead (vehicle and payload start
    :data:`eshpc.numerics.TWIN_SHIFT_M` away, :func:`eshpc.numerics.twin_perturbation`); None
    takes ``$ESHPC_TWIN`` (0: the flight itself). Recorded in ``metadata['twin']``.
    """
    return Flight(controller, x0, duration, plant=plant, params=params, control_rate_hz=control_rate_hz, s0=s0,
                  seed=seed, progress=progress, metadata=metadata, estimator=estimator, twin=twin).run().record()


class Flight:
    """A flight in progress, the state of :func:`simulate` between ticks (same arguments):
    ``Flight(...).run().record()`` is ``simulate(...)``.

    ``run(until)`` flies up to the last control instant at or before ``until`` seconds (to the
    end without it); :meth:`branch` then copies the whole flight (plant, controller, estimator
    with its random generator, everything recorded so far) and adds disturbances to the copy's
    plant, so that flights which share their first seconds (Table I's scenarios before the
    push) fly them once. A branch continued to the end is the flight that starts with those
    disturbances, bit for bit, if none of them acts before the branching instant (checked)."""

    def __init__(self, controller, x0, duration, *, plant: Plant | None = None, params: SystemParams = SystemParams(),
                 control_rate_hz: int = 150, s0: int | None = None, seed: int | None = None, progress: bool = False,
                 metadata: dict | None = None, estimator: Estimator | None = None, twin: int | None = None):
        if not callable(controller):
            raise ValueError(f"controller must be callable as controller(t, x, s), got {type(controller).__name__}")
        self.duration = finite_number("duration [s]", duration, positive=True)
        plant = Plant(params) if plant is None else plant
        self.plant_rate = _rate("plant rate_hz", plant.rate_hz)
        self.ctrl_rate = _rate("control_rate_hz", control_rate_hz)
        self.base = math.lcm(self.plant_rate, self.ctrl_rate)
        self.plant_every, self.ctrl_every = self.base // self.plant_rate, self.base // self.ctrl_rate
        self.n_ticks = int(round(self.duration * self.base))
        self.controller, self.plant, self.estimator = controller, plant, estimator
        self.seed, self.metadata = seed, metadata
        self.twin = twin_index() if twin is None else int(twin)
        if self.twin:  # a translation of the whole system: the cable's length and mode stay exact
            x0 = check_state(x0, "x0").copy()  # the caller's state is not moved
            shift = twin_perturbation(self.twin)
            x0[X.xL] += shift
            x0[X.xQ] += shift
        plant.reset(x0, 0.0, s0)
        if hasattr(controller, "reset"):
            controller.reset()
        if estimator is not None:
            estimator.reset(plant.x, plant.s)
        self.x_hat_rows: list = []
        self.rows: dict[str, list] = {k: [] for k in ("t", "x", "u", "s", "tension", "w")}
        self.diag: dict[str, list] = {"t": [], "step_ms": []}
        self.events: list[dict] = []
        self.failures = 0
        self.diverged = False
        self.ground_contact: dict | None = None
        self.finished = False
        self.u = hover_input(plant.params)
        self.tick = 0
        # wall-clock accumulators [s]: controller calls, plant (stepping and its tension / xdot
        # evaluations), estimator (filters; minus the sensors when the estimator times them), the
        # rest is the runner's own bookkeeping; a branch carries its trunk's
        self.t_ctrl = self.t_plant = self.t_est = self.loop_s = 0.0
        self.sensors_before = float(getattr(estimator, "sensor_time_s", 0.0) or 0.0) if estimator is not None else 0.0
        self.bar = None
        if progress:
            from tqdm.auto import tqdm
            self.bar = tqdm(total=self.n_ticks, desc=f"flight ({getattr(controller, 'name', type(controller).__name__)})",
                            unit_scale=1.0 / self.base, unit="s", bar_format="{l_bar}{bar}| {n:.2f}/{total:.2f} s")

    def split_tick(self, until: float) -> int:
        """The last control tick at or before ``until`` seconds (where :meth:`run` stops)."""
        k = math.floor(finite_number("until [s]", until) * self.base / self.ctrl_every + 1e-9) * self.ctrl_every
        return min(max(k, 0), self.n_ticks)

    def branch(self, disturbances=()) -> "Flight":
        """A copy of this flight, to be continued on its own, with ``disturbances`` added to the
        copy's plant. They must not act before the current instant: from here on the copy is the
        flight that had them from the start.

        Plant, controller and estimator are copied with :func:`copy.deepcopy` (one memo, so what
        they share stays shared); the package's own are tested to copy completely. A controller
        that keeps its state outside itself (in a closure or a global) would be shared by the
        copies, not copied: fly such a one from the start for each disturbance instead."""
        import copy

        new = tuple(disturbances)
        t_now = self.tick / self.base
        for d in new:
            start = getattr(d, "start", None)
            if start is None or start < t_now:
                raise ValueError(f"a branch at t = {t_now:.4f} s cannot add {d!r}: it must start at or after "
                                 "the branching instant")
        other = copy.copy(self)
        memo: dict = {}
        other.plant = copy.deepcopy(self.plant, memo)
        other.controller = copy.deepcopy(self.controller, memo)
        other.estimator = copy.deepcopy(self.estimator, memo)
        other.rows = {k: list(v) for k, v in self.rows.items()}  # the rows' arrays are never changed
        other.diag = {k: list(v) for k, v in self.diag.items()}
        other.events = [dict(e) for e in self.events]
        other.x_hat_rows = list(self.x_hat_rows)
        other.metadata = copy.deepcopy(self.metadata)
        other.bar = None
        if new:
            other.plant.add_disturbances(new)
        return other

    def run(self, until: float | None = None) -> "Flight":
        """Fly on to the end, or to the last control instant at or before ``until`` seconds.

        At each control instant: the estimate (if any), the controller and its diagnostics
        (:meth:`_control`); then the whole control period in one compiled call of the plant when
        it can (:meth:`_advance_period`), else tick by tick: a row of the record at each plant
        step (:meth:`_plant_tick`) and the plant stepped to the next plant or control instant
        (:meth:`_step_plant`)."""
        stop_tick = self.n_ticks if until is None else self.split_tick(until)
        if self.finished:
            return self
        plant, estimator = self.plant, self.estimator
        plant_every, ctrl_every, n_ticks = self.plant_every, self.ctrl_every, self.n_ticks
        # the plant's and the estimator's optional hooks, looked up once per run (a branch has its own)
        prepare = getattr(plant, "prepare", None)
        advance = getattr(plant, "advance", None)
        imu = estimator.on_plant_step if estimator is not None and hasattr(estimator, "on_plant_step") else None
        clock = time.perf_counter
        loop_start = clock()
        tick = self.tick
        while not (tick == stop_tick and stop_tick < n_ticks):
            if tick % ctrl_every == 0 and tick < n_ticks:
                if self._on_ground(tick):
                    break
                self._control(tick)
                if advance is not None:
                    end = self._advance_period(tick, advance, imu)
                    if end is not None:
                        tick = end
                        continue
            nxt = min((tick // plant_every + 1) * plant_every, (tick // ctrl_every + 1) * ctrl_every, n_ticks)
            if tick % plant_every == 0:
                self._plant_tick(tick, nxt, prepare, imu)
            if tick >= n_ticks or not self._step_plant(tick, nxt):
                break
            tick = nxt
        self.loop_s += clock() - loop_start
        self.tick = tick
        if tick >= n_ticks or self.diverged or self.ground_contact:
            self.finished = True
            if self.bar is not None:
                self.bar.close()
        return self

    def _record_row(self, t: float, x: np.ndarray, s: int, tension: float) -> None:
        """One plant-rate row of the record at time ``t``: state, the held input, mode, tension
        and the disturbance acting."""
        rows = self.rows
        rows["t"].append(t)
        rows["x"].append(x)
        rows["u"].append(self.u.copy())
        rows["s"].append(s)
        rows["tension"].append(tension)
        rows["w"].append(self.plant.w(t))

    def _control(self, tick: int) -> None:
        """The control instant ``tick``: the estimate from this period's measurements (if an
        estimator flies), the controller's new command (the previous one held if it fails or
        returns anything but 4 finite numbers) and its diagnostics."""
        clock = time.perf_counter
        plant, estimator, u = self.plant, self.estimator, self.u
        t = tick / self.base
        if estimator is not None:
            c0 = clock()
            xd = plant.xdot(u)
            c1 = clock()
            x_in, s_in = estimator.step(t, plant.x, xd, u, plant.s)
            self.t_est += clock() - c1
            self.t_plant += c1 - c0
            self.x_hat_rows.append(x_in)
        else:
            x_in, s_in = plant.x, plant.s
        start = clock()
        try:
            cmd = np.asarray(self.controller(t, x_in, s_in), dtype=float).reshape(-1)
            if cmd.shape != (NU,) or not np.all(np.isfinite(cmd)):
                raise FloatingPointError(f"controller returned {cmd!r}, not 4 finite numbers")
            self.u = cmd
        except Exception as exc:  # a failing controller must not end the flight
            self.failures += 1
            if self.failures <= 20:
                self.events.append({"kind": "controller_failure", "t": t, "error": f"{type(exc).__name__}: {exc}"})
        stop = clock()
        self.t_ctrl += stop - start
        self._record_diagnostics(t, 1e3 * (stop - start))

    def _record_diagnostics(self, t: float, step_ms: float) -> None:
        """The control-rate row of ``diag``: time, the controller's wall time and the controller's
        and estimator's ``diagnostics`` (``est_`` prefixed), NaN-padded where a name is new or
        missing so that every column has one entry per control instant."""
        diag, estimator = self.diag, self.estimator
        diag["step_ms"].append(step_ms)
        diag["t"].append(t)
        extra = dict(getattr(self.controller, "diagnostics", None) or {})
        if estimator is not None:
            extra.update({f"est_{k}": v for k, v in (estimator.diagnostics or {}).items()})
        n_rows = len(diag["t"])
        for k, v in extra.items():
            col = diag.get(k)
            if col is None:  # a diagnostic seen for the first time: NaN for the steps before
                col = diag[k] = [math.nan] * (n_rows - 1)
            col.append(float(v))
        if len(diag) != len(extra) + 2 or "t" in extra or "step_ms" in extra:
            for col in diag.values():  # a diagnostic missing at this step: NaN
                if len(col) < n_rows:
                    col.append(math.nan)

    def _advance_period(self, tick: int, advance, imu) -> int | None:
        """The control period from ``tick`` in one compiled call of the plant (``advance``), with
        its rows recorded and the IMU hook ``imu`` fed at its plant steps; the tick it ends at, or
        None when the plant declines (a mode change, impact or divergence inside the period: the
        caller then steps it tick by tick)."""
        base, plant_every, plant = self.base, self.plant_every, self.plant
        end = min(tick + self.ctrl_every, self.n_ticks)
        starts = [tick, *range((tick // plant_every + 1) * plant_every, end, plant_every)]
        clock = time.perf_counter
        c0 = clock()
        res = advance(self.u, tuple((b - a) / base for a, b in zip(starts, [*starts[1:], end])))
        self.t_plant += clock() - c0
        if res is None:
            return None
        Xs, fcs, xds, _ = res
        s_now = plant.s
        at = [k for k, a in enumerate(starts) if a % plant_every == 0]  # the plant ticks
        for k in at:  # the rows _plant_tick would record, from the period's states and tensions
            self._record_row(starts[k] / base, Xs[k], s_now, max(float(fcs[k]), 0.0) if s_now == 1 else 0.0)
        if imu is not None:
            c1 = clock()
            for k in at:
                imu(starts[k] / base, Xs[k], xds[k])
            self.t_est += clock() - c1
        if self.bar is not None:
            self.bar.update(end - tick)
        return end

    def _plant_tick(self, tick: int, nxt: int, prepare, imu) -> None:
        """At the plant step ``tick``: evaluate the coming step once (``prepare``, for the step
        to ``nxt``), record the row and feed the IMU hook ``imu``."""
        clock = time.perf_counter
        plant, u, base = self.plant, self.u, self.base
        live = tick < self.n_ticks  # the last tick only records the final state
        if prepare is not None and live:
            c0 = clock()
            prepare(u, (nxt - tick) / base)  # tension, xdot and the step in one evaluation
            self.t_plant += clock() - c0
        self._record_row(tick / base, plant.x, plant.s, plant.tension(u))
        if imu is not None and live:
            c0 = clock()
            xd = plant.xdot(u)
            c1 = clock()
            imu(tick / base, plant.x, xd)
            self.t_est += clock() - c1
            self.t_plant += c1 - c0

    def _on_ground(self, tick: int) -> bool:
        """Whether the vehicle or the payload has reached the plant's ground by the control instant
        ``tick`` (a crash: the plant has no contact model, so the flight ends), logged as an event."""
        ground = getattr(self.plant, "ground", None)
        if ground is None:
            return False
        x = self.plant.x
        for body, z in (("vehicle", x[X.xQ][2]), ("payload", x[X.xL][2])):
            if z <= ground:
                self.ground_contact = {"t": tick / self.base, "body": body}
                self.events.append({"kind": "ground_contact", **self.ground_contact})
                return True
        return False

    def _step_plant(self, tick: int, nxt: int) -> bool:
        """Step the plant from ``tick`` to ``nxt`` under the held input, its events logged;
        False when it diverged (flagged in ``diverged``, the flight ends)."""
        clock = time.perf_counter
        try:
            c0 = clock()
            info = self.plant.step(self.u, (nxt - tick) / self.base)
            self.t_plant += clock() - c0
        except SimulationDiverged as exc:
            self.diverged = True
            self.events.append({"kind": "diverged", "t": tick / self.base, "error": str(exc)})
            return False
        self.events.extend(info.events)
        if self.bar is not None:
            self.bar.update(nxt - tick)
        return True

    def record(self) -> Record:
        """The flight's :class:`~eshpc.sim.record.Record` (after :meth:`run` to the end)."""
        if not self.finished:
            raise RuntimeError("Flight.record() before the flight has run to its end (call run())")
        plant, controller, estimator, rows, diag = self.plant, self.controller, self.estimator, self.rows, self.diag
        loop_s, t_ctrl, t_plant, t_est = self.loop_s, self.t_ctrl, self.t_plant, self.t_est
        t_sens = (float(getattr(estimator, "sensor_time_s", 0.0) or 0.0) - self.sensors_before) if estimator is not None else 0.0
        timing = {"total_s": loop_s, "controller_s": t_ctrl, "plant_s": t_plant, "sensors_s": t_sens,
                  "estimator_s": t_est - t_sens, "runner_s": loop_s - t_ctrl - t_plant - t_est}

        w = np.asarray(rows["w"]).reshape(-1, 9)
        meta = {
            "plant_params": plant.params.to_dict(),
            "plant_rate_hz": self.plant_rate,
            "control_rate_hz": self.ctrl_rate,
            "duration_s": self.duration,
            "seed": self.seed,
            "controller": getattr(controller, "name", type(controller).__name__),
            "controller_config": getattr(controller, "config", lambda: {})() if callable(getattr(controller, "config", None)) else {},
            "disturbances": [d.to_dict() for d in plant.disturbances],
            "payload_motion": plant.payload_motion.to_dict() if plant.payload_motion else None,
            "controller_failures": self.failures,
            "estimator": None if estimator is None else {"ideal": bool(getattr(estimator, "ideal", False)),
                                                         "sensors": getattr(getattr(estimator, "sensors", None), "config", None)
                                                         and estimator.sensors.config.to_dict()},
            "diverged": self.diverged,
            "ground_contact": self.ground_contact,
            "twin": self.twin,
            "environment": environment_info(),
            "timing_s": timing,
        }
        meta.update(self.metadata or {})
        return Record(t=np.asarray(rows["t"]), x=np.asarray(rows["x"]), u=np.asarray(rows["u"]),
                      s=np.asarray(rows["s"]), tension=np.asarray(rows["tension"]),
                      F_L=w[:, 0:3], F_Q=w[:, 3:6], tau_ext=w[:, 6:9],
                      controller={**{k: np.asarray(v) for k, v in diag.items()},
                                  **({"x_hat": np.asarray(self.x_hat_rows)} if estimator is not None else {})},
                      events=self.events, metadata=meta)
