"""ES-CLF: CasADi expressions against numpy, the package's bound matrices confirmed by the
verifier, gains, python-control cross-checks."""

import numpy as np
import pytest

from eshpc import SystemParams, X, make_state
from eshpc.verify.lyapunov_bounds import V_rotational, V_translational, psi, run_all_checks
from eshpc.verify.lagrangian import rotation_matrix
from eshpc.control.lyapunov import ClfGains, bound_matrices, clf_functions, derive_gains

from tests.helpers import random_unit


def _random_pair(params, rng):
    x = make_state(params, x_Q=rng.normal(size=3), v_Q=rng.normal(size=3), q=random_unit(rng, 4),
                   omega=rng.normal(size=3), x_L=None)
    xi = random_unit(rng)
    x[X.xL] = x[X.xQ] + params.l * xi
    x[X.vL] = x[X.vQ] + np.cross(rng.normal(size=3), xi)
    r = make_state(params, x_Q=rng.normal(size=3), v_Q=rng.normal(size=3), q=random_unit(rng, 4),
                   omega=rng.normal(size=3))[:19]
    r[X.xL] = r[X.xQ] + params.l * random_unit(rng)
    r[X.vL] = rng.normal(size=3)
    return x, r


def test_casadi_V_matches_numpy(params, rng):
    g = ClfGains()
    F = clf_functions(params, g)
    for _ in range(50):
        x, r = _random_pair(params, rng)
        R, Rd = rotation_matrix(x[X.q]), rotation_matrix(r[X.q])
        e_w = x[X.omega] - R.T @ Rd @ r[X.omega]
        V_xQ = V_translational(g.k_q, params.m_Q, g.c_1, x[X.xQ] - r[X.xQ], x[X.vQ] - r[X.vQ])
        V_q = V_rotational(g.k_R, g.c_2, params.J, R, Rd, e_w)
        V_xL = V_translational(g.k_l, params.m_L, g.c_3, x[X.xL] - r[X.xL], x[X.vL] - r[X.vL])
        blocks = [float(b) for b in F["blocks"](x, r)]
        np.testing.assert_allclose(blocks[:3], [V_xQ, V_q, V_xL], rtol=1e-10, atol=1e-12)
        assert blocks[3] == pytest.approx(psi(R, Rd), abs=1e-12)
        for s in (0, 1):
            assert float(F["V"](x, r, s)) == pytest.approx(V_xQ + V_q + s * V_xL, rel=1e-10, abs=1e-12)


def test_Vdot_is_the_derivative_along_model_and_reference(params, rng):
    """Lie derivative against a central difference along x-dot and r-dot together."""
    import eshpc
    g = ClfGains()
    F = clf_functions(params, g)
    f = eshpc.hybrid_dynamics(params)
    h = 1e-6
    for _ in range(30):
        x, r = _random_pair(params, rng)
        u = np.array([rng.uniform(0, 15), *rng.normal(size=3) * 0.01])
        rdot = rng.normal(size=19)
        s = int(rng.integers(2))
        xdot = np.asarray(f(x, u, s)).ravel()
        fd = (float(F["V"](x + h * xdot, r + h * rdot, s)) - float(F["V"](x - h * xdot, r - h * rdot, s))) / (2 * h)
        assert float(F["Vdot"](x, u, r, rdot, s)) == pytest.approx(fd, rel=1e-5, abs=1e-6)


def test_verifier_confirms_the_package_bounds(params):
    M = bound_matrices(ClfGains(), params)
    reports = {r.name: r for r in run_all_checks(ClfGains(), params, M, n=900, seed=3)}
    for name in ("inertia lower", "inertia upper", "Psi lower (Lee 2012)", "Psi upper, Psi <= psi_max",
                 "Q1 lower", "Q1 upper", "Q1 decay", "L1 lower", "L1 upper", "L1 decay", "Q2 lower",
                 "Q2 upper, Psi <= psi_max", "W2 decay"):
        assert reports[name].holds, reports[name]


def test_gains_validation_names_the_matrix(params):
    with pytest.raises(ValueError, match="W1 has eigenvalues"):
        bound_matrices(ClfGains(k_vq=0.9), params)  # k_vq < c_1: W1 indefinite
    with pytest.raises(ValueError, match="k_R"):
        ClfGains(k_R=-1)
    g = derive_gains(params)
    bound_matrices(g, params)  # valid by construction
    for odd in (SystemParams(J=np.diag([0.001, 0.002, 0.004])), SystemParams(m_L=0.5, m_Q=1.5)):
        bound_matrices(derive_gains(odd), odd)


def test_W1_against_a_lyapunov_equation(params):
    """python-control's Lyapunov solver, given the decay form the W1 derivation predicts for
    one axis (aligned errors), returns exactly the V_xQ matrix."""
    import control
    g = ClfGains()
    m = params.m_Q
    A = np.array([[0, 1], [-g.k_q / m, -g.k_vq / m]])
    Qd = 2 * np.array([[g.c_1 * g.k_q / m, g.c_1 * g.k_vq / (2 * m)], [g.c_1 * g.k_vq / (2 * m), g.k_vq - g.c_1]])
    P = control.lyap(A.T, Qd)
    np.testing.assert_allclose(P, [[g.k_q, g.c_1], [g.c_1, m]], rtol=1e-9)
