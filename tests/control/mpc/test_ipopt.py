"""The converged IPOPT solve of the MPC's OCP: its plan is a flight of the model within the
rotor limits, and its first input is the point the real-time iteration converges to when it
is iterated at one state (Gauss-Newton and exact-Hessian SQP share their fixed points)."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import eshpc
from eshpc import X
from eshpc.control.actuators import RotorLimits
from eshpc.control.mpc import BaselineMpc, EsHpcMpc, MpcConfig

#: a per-rotor ceiling just above hover (m g / 4 = 2.0 N), so the input bounds are active
THRUST_MAX = 2.05
CFG = MpcConfig(N=6, limits=RotorLimits(thrust_max=THRUST_MAX))
T0 = 1.0


@pytest.fixture(scope="module", params=[EsHpcMpc, BaselineMpc], ids=["es-hpc-mpc", "baseline"])
def solved(request, params, ref, tmp_path_factory):
    """One converged solve and the RTI iterated to convergence at the same state, from a
    disturbed point of the reference (the payload pushed sideways and down). The RTI uses
    the interpreted CasADi Function (no C compiler: nothing to build), same numbers."""
    cls = request.param
    x = ref.state(T0).copy()
    x[X.vL] += [0.3, -0.2, -0.3]
    ipopt = cls(params, ref, CFG, solver="ipopt", verbose=False, tol=1e-10)
    u_ipopt = ipopt(T0, x, 1)
    from eshpc.model.codegen import forget_compiled

    forget_compiled()  # as in a new process: a stage loaded by an earlier test would be used instead
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("CC", "no-such-compiler-eshpc")
        mp.setenv("ESHPC_CACHE", str(tmp_path_factory.mktemp("empty-cache")))
        with pytest.warns(RuntimeWarning, match="interpreted"):
            rti = cls(params, ref, CFG, verbose=False)
    u_first = rti(T0, x, 1)  # one real-time iteration, as in flight
    idx = rti._nodes(T0)
    R, RD, UREF = rti._table["r"][idx], rti._table["r_dot"][idx], rti._table["u"][idx[:-1]]
    for _ in range(30):
        u_rti = rti.solver.solve(x, 1, R, RD, UREF)
    return {"x": x, "ipopt": ipopt, "u_ipopt": u_ipopt, "rti": rti, "u_first": u_first, "u_rti": u_rti}


def _rotor_thrusts(u):
    """Rotor thrusts of u = [f, tau] for the X quadrotor (arm 0.12 m, rotors at 45, 135, 225,
    315 deg spinning +, -, +, -, drag-to-thrust 0.013 m), written out here, not taken from the package."""
    d, c = 0.12 / math.sqrt(2.0), 0.013
    mixer = np.array([[1, 1, 1, 1], [d, d, -d, -d], [-d, d, d, -d], [c, -c, c, -c]])
    return np.linalg.solve(mixer, np.asarray(u, float).T).T


def test_first_input_is_what_the_rti_converges_to(solved):
    np.testing.assert_allclose(solved["u_ipopt"], solved["u_rti"], rtol=0, atol=1e-6)
    np.testing.assert_allclose(solved["ipopt"].solver.U, solved["rti"].solver.U, rtol=0, atol=1e-5)
    np.testing.assert_allclose(solved["ipopt"].solver.X, solved["rti"].solver.X, rtol=0, atol=1e-5)
    assert np.abs(solved["u_first"] - solved["u_rti"]).max() > 1e-4  # one iteration alone is not converged
    assert solved["ipopt"].solver.last["ipopt_iterations"] >= 1


def test_converged_plan_is_a_flight_of_the_model_within_the_rotor_limits(solved, params):
    sol = solved["ipopt"].solver
    Xp, Up = sol.X, sol.U
    assert Xp.shape == (CFG.N + 1, eshpc.NX) and Up.shape == (CFG.N, 4)
    np.testing.assert_allclose(Xp[0], solved["x"], atol=1e-9)
    np.testing.assert_allclose(Up[0], solved["u_ipopt"], atol=0)
    f = eshpc.hybrid_dynamics(params)
    for k in range(CFG.N):  # each stage against an adaptive 8th-order integration of the model
        ode = solve_ivp(lambda t, y: np.asarray(f(y, Up[k], 1)).ravel(), (0.0, CFG.dt), Xp[k], method="DOP853",
                        rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(Xp[k + 1], ode.y[:, -1], atol=1e-6)
    T = _rotor_thrusts(Up)
    assert T.min() >= 0.2 - 1e-6 and T.max() <= THRUST_MAX + 1e-6
    assert T.max() >= THRUST_MAX - 1e-6  # the ceiling is active: the check is not vacuous
    assert sol.last["slack_clf"] >= -1e-7 and sol.last["slack_cbf"] >= -1e-7


def test_the_converged_controller_flies_several_steps_without_a_fallback(params, ref):
    """Each step after the first shifts the previous plan (the RTI's shift) before solving:
    the IPOPT controller must do that too, not fall back on a failed step."""
    ctrl = EsHpcMpc(params, ref, MpcConfig(N=6), solver="ipopt", verbose=False)
    for k in range(4):
        t = T0 + k / ctrl.rate
        ctrl(t, ref.state(t), 1)
        assert ctrl.diagnostics["fallback"] == 0.0, getattr(ctrl, "last_error", "")
    assert ctrl.failures == 0


@pytest.mark.parametrize("push", [(0.3, -0.2, -0.3), (2.5, 0.0, 1.5)], ids=["feasible-row", "infeasible-row"])
def test_an_enforced_clf_row_at_node_0_is_relaxed_by_exactly_the_decay_margin(push, params, ref):
    """With the row at node 0 only and a heavy l1 slack penalty, the converged slack is the exact
    margin of the decay condition at the state (eshpc.control.lyapunov.decay_margin, the box LP)
    when it is positive, and zero when it is not: the penalty is exact, and the solver's node
    handling matches the margin's."""
    from eshpc.control.lyapunov import decay_margin

    cfg = MpcConfig(N=6, clf_nodes=1, clf_slack=(1e3, 1e-4))
    x = ref.state(T0).copy()
    x[X.vL] += push
    ctrl = EsHpcMpc(params, ref, cfg, solver="ipopt", verbose=False, tol=1e-10)
    ctrl(T0, x, 1)
    tab = ref.table([T0])
    m = decay_margin(x, tab["r"], tab["r_dot"], 1.0, params=params, gains=cfg.gains, gamma=cfg.decay_gamma,
                     eps=cfg.eps_norm, limits=cfg.limits).margin[0]
    slack0 = ctrl.solver.last["slack_clf0"]
    if push[0] < 1:
        assert m < 0
        assert slack0 == pytest.approx(0.0, abs=1e-6)
    else:
        assert m > 0.1
        assert slack0 == pytest.approx(m, rel=1e-4)
