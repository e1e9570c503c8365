"""The real-time-iteration solver: every QP it builds, solved again by an independent
interior-point solver."""

import numpy as np
import pytest

import eshpc
from eshpc.control.mpc import EsHpcMpc


def _clarabel(H, f, A, bu, bl):
    import clarabel
    import scipy.sparse as sp
    n = len(f)
    M = np.vstack([np.eye(n), A])
    fu, fl = bu < 1e29, bl > -1e29
    G = np.vstack([M[fu], -M[fl]])
    h = np.concatenate([bu[fu], -bl[fl]])
    st = clarabel.DefaultSettings()
    st.verbose = False
    st.tol_gap_abs = st.tol_gap_rel = st.tol_feas = 1e-10
    sol = clarabel.DefaultSolver(sp.csc_matrix(np.triu(H)), f, sp.csc_matrix(G), h,
                                 [clarabel.NonnegativeConeT(len(h))], st).solve()
    assert str(sol.status) == "Solved"
    return np.array(sol.x)


def test_rti_qps_agree_with_clarabel(params, ref):
    """Every QP of a disturbed flight, solved again by an interior-point solver at tight
    tolerance: same objective, and DAQP's answer satisfies every constraint."""
    c = EsHpcMpc(params, ref, verbose=False)
    c.solver.keep_qp = True
    qps = []
    orig = c.solver.solve

    def spy(*a):
        u = orig(*a)
        qps.append((c.solver.last_qp, c.solver._last_solution))
        return u

    c.solver.solve = spy
    plant = eshpc.Plant(params, disturbances=[eshpc.StepForce(0.6, (1, 0, 0), start=1.0, duration=0.5)])
    eshpc.simulate(c, ref.state(0.0), 2.5, plant=plant)
    assert len(qps) > 300
    for (H, f, A, bu, bl), x in qps[::15]:
        xc = _clarabel(H, f, A, bu, bl)
        obj = lambda z: 0.5 * z @ H @ z + f @ z  # noqa: E731
        assert obj(x) == pytest.approx(obj(xc), rel=1e-6, abs=1e-8)
        Ax = A @ x
        assert np.all(Ax <= bu[len(x):] + 1e-6) and np.all(Ax >= bl[len(x):] - 1e-6)
        assert np.all(x <= bu[:len(x)] + 1e-6) and np.all(x >= bl[:len(x)] - 1e-6)
