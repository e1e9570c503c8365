"""The one-iteration RTI against the OCP solved to convergence, on the same closed-loop flight.

The paper solves its OCP (Sec. IV-A, Eq. 11) with acados's real-time iteration scheme (Sec. VI):
one Gauss-Newton SQP step per control period. Whether one step is enough is checked here the
direct way: the same flight is flown with the same controller twice, once with its RTI solver and
once with IPOPT iterating the same OCP (cost, RK4 dynamics, thrust limits, CLF/CBF rows with their
slacks) to convergence at every step (:class:`eshpc.control.mpc.ipopt.IpoptSolver`), and their
payload errors compared.

IPOPT takes about a hundred times longer per step than the RTI, so these flights are the
expensive part of the *ES-HPC-MPC* page; with a ``store`` each finished flight is kept under the
package's code hash (:mod:`eshpc.study.trial_store`) and read back instead of flown again.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Iterable

import numpy as np

from eshpc.validate import finite_number, jobs as check_jobs
from eshpc.params import SystemParams
from eshpc.reference.flatness import flat_reference
from eshpc.reference.trajectories import Lissajous
from eshpc.sim.disturbances import StepForce
from eshpc.sim.plant import Plant
from eshpc.sim.runner import simulate
from eshpc.study.flights import make_controller
from eshpc.study.metrics import payload_rmse
from eshpc.study.parallel import map_flights

if TYPE_CHECKING:
    from eshpc.study.trial_store import TrialStore

__all__ = ["CONTROLLERS", "SOLVERS", "rti_against_converged"]

#: the controllers compared, by their names in :func:`eshpc.study.flights.make_controller`
CONTROLLERS = ("es-hpc-mpc", "baseline")
#: the two ways of solving the OCP at each control step
SOLVERS = ("rti", "ipopt")


def _converged_flight(spec: dict) -> dict:
    """One flight of :func:`rti_against_converged` (module level: it runs in worker processes)."""
    params = SystemParams()
    ref = flat_reference(params, Lissajous(peak_speed=spec["speed"], duration=spec["reference_duration"]))
    push = [StepForce(spec["magnitude"], tuple(spec["direction"]), start=spec["push_start"],
                      duration=spec["push_duration"])]
    c = make_controller(spec["controller"], params, ref, verbose=False, solver=spec["solver"])
    r = simulate(c, ref.state(0.0), spec["duration"], plant=Plant(params, disturbances=push))
    failed = [e for e in r.events if e["kind"] == "controller_failure"]  # the first 20 are logged
    return {"controller": spec["controller"], "solver": spec["solver"],
            "rmse_m": float(payload_rmse(r, ref)),
            "median_step_ms": float(np.median(r.controller["step_ms"][1:])),
            "failures": int(r.metadata.get("controller_failures", len(failed))),
            "steps": int(len(r.controller["t"])),
            "first_error": failed[0]["error"] if failed else None}


def rti_against_converged(duration: float, push_start: float, *, controllers: Iterable[str] = CONTROLLERS,
                          magnitude: float = 0.6, direction: tuple[float, float, float] = (1.0, 0.0, 0.0),
                          push_duration: float = 0.5, speed: float = 2.4, reference_duration: float = 4.0,
                          jobs: int = 1, store: TrialStore | None = None) -> dict[str, dict[str, dict]]:
    """``{controller: {"rti": result, "ipopt": result}}``: each controller (``CONTROLLERS``) flown
    on the true state along a Lissajous of peak speed ``speed`` for ``duration`` s, pushed on the
    payload by ``magnitude`` N along ``direction`` from ``push_start`` for ``push_duration`` s,
    once with each solver (``SOLVERS``). A result holds the payload RMSE ``rmse_m`` [m], the
    median step time ``median_step_ms`` [ms] (the first step, which builds the plan, left out),
    the number of steps at which the solver raised (``failures``; the flight then continues on
    the fallback input), of all ``steps``, and the ``first_error``.

    The flights run ``jobs`` at a time; with ``store`` each is kept and reused while the
    package's source is unchanged. Step times are measured while the flights share the machine."""
    controllers = tuple(controllers)
    for c in controllers:
        if c not in CONTROLLERS:
            raise ValueError(f"unknown controller {c!r}; valid: {', '.join(CONTROLLERS)}")
    if not controllers:
        raise ValueError("controllers is empty; give at least one of " + ", ".join(CONTROLLERS))
    duration = finite_number("duration", duration, positive=True)
    push_start = finite_number("push_start", push_start, nonneg=True)
    base = {"duration": duration, "push_start": push_start, "magnitude": finite_number("magnitude", magnitude),
            "direction": [finite_number("direction", d) for d in direction],
            "push_duration": finite_number("push_duration", push_duration, positive=True),
            "speed": finite_number("speed", speed, positive=True),
            "reference_duration": finite_number("reference_duration", reference_duration, positive=True)}
    if len(base["direction"]) != 3:
        raise ValueError(f"direction must have 3 components, got {len(base['direction'])}")
    specs = [{**base, "controller": c, "solver": s} for c in controllers for s in SOLVERS]

    results = map_flights(_converged_flight, specs, jobs=check_jobs(jobs), store=store)
    out: dict[str, dict[str, dict]] = {}
    for spec, res in zip(specs, results):
        out.setdefault(spec["controller"], {})[spec["solver"]] = res
    return out
