"""The ES-CLF variants (eshpc.control.clf_variants) flown in the MPC: the stage's CLF row is the time
derivative of the stage's own cost V plus the demanded decay (checked by a finite difference in time
along the model and the reference, with the demand recovered from two values of gamma and checked
against W_c written out as a matrix), the converged IPOPT solve and the RTI iterated at one state
meet, and the paper's configuration keeps the stage it had (no jerk input, the same numbers)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from eshpc.control.actuators import RotorLimits
from eshpc.control.clf_variants import CLF_VARIANTS, ClfVariant, coupled_decay_matrix, coupled_gains, reference_jerk
from eshpc.control.lyapunov import clf_functions
from eshpc.control.mpc import EsHpcMpc, MpcConfig
from eshpc.control.mpc.ocp import stage_function, stage_key, stage_numbers
from eshpc.control.mpc.rti import RtiSolver
from eshpc.model.dynamics import dynamics_expr
from eshpc.params import SystemParams
from eshpc.state import NU, NX, X

from tests.control.test_decay_margin import _states

P = SystemParams()
LIM = RotorLimits()
GAINS = coupled_gains(P)[0]  # W_c positive definite: the coupled variant certifies something with these


def _cfg(name: str, gamma: float = 1.0, **kw) -> MpcConfig:
    return MpcConfig(clf_variant=CLF_VARIANTS[name], gains=GAINS, decay_gamma=gamma, **{"eps_norm": 0.0, **kw})


def _eval(fn, x, u, r, rd, s, rdd):
    args = {"x": x, "u": u, "r": r, "r_dot": rd, "s": s}
    if "r_ddot" in fn.name_in():
        args["r_ddot"] = rdd
    return {k: np.asarray(v).ravel() for k, v in fn(**args).items()}


@pytest.mark.parametrize("name", list(CLF_VARIANTS))
def test_the_stage_clf_row_is_the_time_derivative_of_its_cost_plus_the_demanded_decay(name, ref):
    """(V(t + h) - V(t - h)) / 2h of the stage's own V output, the state moved along the model's
    x-dot(u) and the reference read at t +- h, against the row with the demand taken out; the demand
    is 2 (row(gamma = 1) - row(gamma = 1/2))."""
    f1, fh = stage_function(P, _cfg(name), "es-hpc-mpc"), stage_function(P, _cfg(name, 0.5), "es-hpc-mpc")
    x, u, s = ca.SX.sym("x", NX), ca.SX.sym("u", NU), ca.SX.sym("s")
    xdot = ca.Function("xdot", [x, u, s], [dynamics_expr(P, x, u, s)])
    rng = np.random.default_rng(11)
    xs, _, _ = _states(3, seed=4, s=1.0)
    h = 1e-5
    for k, t in enumerate((1.3, 2.6, 4.2)):
        uk = LIM.mixer @ rng.uniform(LIM.thrust_min, LIM.thrust_max, 4)
        tab = ref.table([t - h, t, t + h])
        jerk = reference_jerk(ref, [t - h, t, t + h])
        o1 = _eval(f1, xs[k], uk, tab["r"][1], tab["r_dot"][1], 1.0, jerk[1])
        oh = _eval(fh, xs[k], uk, tab["r"][1], tab["r_dot"][1], 1.0, jerk[1])
        demand = 2 * (o1["clf"][0] - oh["clf"][0])
        vdot = o1["clf"][0] - demand
        dx = np.asarray(xdot(xs[k], uk, 1.0)).ravel()
        V = [_eval(f1, xs[k] + sgn * h * dx, uk, tab["r"][i], tab["r_dot"][i], 1.0, jerk[i])["V"][0]
             for sgn, i in ((-1, 0), (1, 2))]
        assert vdot == pytest.approx((V[1] - V[0]) / (2 * h), rel=1e-5, abs=1e-6)
        if CLF_VARIANTS[name] == ClfVariant("flat", "coupled"):  # the demand is z^T W_c z, W_c as a matrix
            z = np.asarray(clf_functions(P, GAINS, 0.0)["z"](xs[k], tab["r"][1])).ravel()
            Wc = coupled_decay_matrix(GAINS, P, CLF_VARIANTS[name].bound(P))
            assert demand == pytest.approx(z @ Wc @ z, rel=1e-9)


def test_the_paper_configuration_keeps_its_stage():
    cfg = MpcConfig()
    assert stage_key(P, cfg, "es-hpc-mpc")[4] == ("flat", "block")
    assert stage_function(P, cfg, "es-hpc-mpc").name_in() == ["x", "u", "r", "r_dot", "s"]
    assert not {"thrust_bound", "geometric_w_load"} & set(stage_numbers(P, cfg, "es-hpc-mpc"))
    # the baseline has no ES-CLF: a variant in its configuration selects nothing
    assert stage_key(P, _cfg("commanded"), "baseline") == stage_key(P, MpcConfig(eps_norm=0.0), "baseline")


def test_a_commanded_attitude_stage_needs_the_reference_jerk(ref):
    solver = RtiSolver(P, _cfg("commanded"), "es-hpc-mpc", verbose=False)
    assert solver.needs_jerk
    tab = ref.table(np.arange(solver.cfg.N + 1) * solver.cfg.dt)
    solver.initialize(np.tile(ref.state(0.0), (solver.cfg.N + 1, 1)), tab["u"][:-1])
    with pytest.raises(ValueError, match="jerk"):
        solver.solve(ref.state(0.0), 1, tab["r"], tab["r_dot"], tab["u"][:-1])


@pytest.mark.parametrize("name", ["commanded+coupled"])
def test_the_rti_iterated_at_one_state_converges_to_the_ipopt_solution(name, params, ref):
    cfg = _cfg(name, N=6, eps_norm=1e-3)
    t0 = 1.0
    x = ref.state(t0).copy()
    x[X.vL] += [0.3, -0.2, -0.3]
    ipopt = EsHpcMpc(params, ref, cfg, solver="ipopt", verbose=False, tol=1e-10)
    u_ipopt = ipopt(t0, x, 1)
    rti = EsHpcMpc(params, ref, cfg, verbose=False)
    rti(t0, x, 1)
    idx = rti._nodes(t0)
    tab = rti._table
    for _ in range(40):
        u_rti = rti.solver.solve(x, 1, tab["r"][idx], tab["r_dot"][idx], tab["u"][idx[:-1]], tab["r_ddot"][idx])
    np.testing.assert_allclose(u_ipopt, u_rti, rtol=0, atol=1e-6)
    np.testing.assert_allclose(ipopt.solver.U, rti.solver.U, rtol=0, atol=1e-5)


def test_bad_variant_in_the_configuration_says_what_is_wrong():
    with pytest.raises(ValueError, match="clf_variant must be a ClfVariant"):
        MpcConfig(clf_variant="commanded")
