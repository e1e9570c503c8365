"""The real-time-iteration solver: every QP it builds, solved again by an independent
interior-point solver."""

import numpy as np
import pytest

import eshpc
from eshpc.control.mpc import EsHpcMpc, MpcConfig
from eshpc.control.mpc.ocp import STAGE_OUTPUTS
from eshpc.control.perception import default_barrier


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


def _flight_qps(c, duration, push_start):
    """Every QP the controller ``c`` solves in a disturbed flight, with DAQP's answer."""
    c.solver.keep_qp = True
    qps = []
    orig = c.solver.solve

    def spy(*a):
        u = orig(*a)
        qps.append((c.solver.last_qp, c.solver._last_solution))
        return u

    c.solver.solve = spy
    plant = eshpc.Plant(c.params, disturbances=[eshpc.StepForce(0.6, (1, 0, 0), start=push_start, duration=0.5)])
    eshpc.simulate(c, c.reference.state(0.0), duration, plant=plant)
    return qps


def _assert_clarabel_agrees(qps):
    """Each QP solved again by an interior-point solver at tight tolerance: same objective, and
    DAQP's answer satisfies every constraint and bound."""
    for (H, f, A, bu, bl), x in qps:
        xc = _clarabel(H, f, A, bu, bl)
        obj = lambda z: 0.5 * z @ H @ z + f @ z  # noqa: E731
        assert obj(x) == pytest.approx(obj(xc), rel=1e-6, abs=1e-8)
        Ax = A @ x
        assert np.all(Ax <= bu[len(x):] + 1e-6) and np.all(Ax >= bl[len(x):] - 1e-6)
        assert np.all(x <= bu[:len(x)] + 1e-6) and np.all(x >= bl[:len(x)] - 1e-6)


def test_rti_qps_agree_with_clarabel(params, ref):
    """Every 15th QP of a disturbed flight agrees with Clarabel."""
    qps = _flight_qps(EsHpcMpc(params, ref, verbose=False), 2.5, push_start=1.0)
    assert len(qps) > 300
    _assert_clarabel_agrees(qps[::15])


def _dense_condensing(solver, x0, UREF):
    """The condensed Hessian and gradient by the textbook formula: Su built node by node,
    Q = sum_k w_k Su_k^T H_k Su_k + R, q = sum_k w_k Su_k^T (H_k m_k + g_k) + R (u - u_ref)."""
    from eshpc.state import NU, NX
    cfg, N = solver.cfg, solver.cfg.N
    n1, nu = N + 1, NU * N
    o = solver._out
    xn = o["x_next"]
    A = o["A"].reshape(n1, NX, NX).transpose(0, 2, 1)
    B = o["B"].reshape(n1, NU, NX).transpose(0, 2, 1)
    g, H = o["g"], o["H"].reshape(n1, NX, NX)
    Su = np.zeros((n1, NX, nu))
    m = np.zeros((n1, NX))
    m[0] = x0 - solver._X_lin[0]
    for k in range(N):
        Su[k + 1] = A[k] @ Su[k]
        Su[k + 1][:, NU * k:NU * (k + 1)] += B[k]
        m[k + 1] = A[k] @ m[k] + xn[k] - solver._X_lin[k + 1]
    w = np.full(n1, cfg.dt)
    w[N] = cfg.terminal_weight
    Q = sum(w[k] * Su[k].T @ H[k] @ Su[k] for k in range(n1)) + solver.Rw * (1 + cfg.step_damping)
    q = sum(w[k] * Su[k].T @ (H[k] @ m[k] + g[k]) for k in range(n1)) + solver.Rw @ (solver._U_lin - UREF).ravel()
    return Q, q


@pytest.mark.parametrize("condensing", ["c", "numpy"])
@pytest.mark.parametrize("kind", ["es-hpc-mpc", "baseline"])
def test_condensing_matches_the_dense_formula(params, ref, kind, condensing):
    """The O(N^2) sweeps (the compiled kernel and the numpy code) give the textbook condensed
    QP, also after many steps (the buffers' upper block triangle is never written and must stay
    zero). N = 7 leaves column blocks of every width the kernel has (8, 4 and single columns)."""
    from eshpc.control.mpc import BaselineMpc, MpcConfig
    cls = EsHpcMpc if kind == "es-hpc-mpc" else BaselineMpc
    c = cls(params, ref, MpcConfig(N=7), verbose=False, condensing=condensing)
    assert c.solver.condensing == condensing
    c.solver.keep_qp = True
    checked = []
    orig = c.solver.solve

    def spy(x0, s, R, RD, UREF):
        c.solver._X_lin, c.solver._U_lin = c.solver.X.copy(), c.solver.U.copy()
        u = orig(x0, s, R, RD, UREF)
        if len(checked) < 6 or len(checked) % 40 == 0:
            Q, q = _dense_condensing(c.solver, x0, UREF)
            Hq, fq = c.solver.last_qp[:2]
            nu = len(q)
            scale = max(1.0, np.abs(Q).max())
            assert np.allclose(Hq[:nu, :nu], Q, rtol=1e-10, atol=1e-12 * scale)
            assert np.allclose(fq[:nu], q, rtol=1e-10, atol=1e-12 * max(1.0, np.abs(q).max()))
        checked.append(1)
        return u

    c.solver.solve = spy
    plant = eshpc.Plant(params, disturbances=[eshpc.StepForce(0.6, (1, 0, 0), start=0.5, duration=0.3)])
    rec = eshpc.simulate(c, ref.state(0.0), 1.5, plant=plant)
    assert len(checked) > 200 and np.all(rec.controller["fallback"] == 0)


@pytest.mark.slow
def test_warm_started_qps_at_n40_agree_with_clarabel(params, ref):
    """The longest horizon the benchmark sweeps: the warm-started DAQP answers are the
    optimum of each QP (same objective as an interior-point solve, every constraint held)."""
    from eshpc.control.mpc import MpcConfig
    c = EsHpcMpc(params, ref, MpcConfig(N=40), verbose=False)
    assert c.solver.warm_start
    _assert_clarabel_agrees(_flight_qps(c, 1.5, push_start=0.5)[60::25])


def _stage_points(params, n, seed):
    rng = np.random.default_rng(seed)
    x = np.tile(eshpc.hover_state(params), (n, 1)) + 0.05 * rng.normal(size=(n, 22))
    x[:, 12:16] /= np.linalg.norm(x[:, 12:16], axis=1)[:, None]
    u = rng.normal(size=(n, 4))
    r, rd = x[:, :19] + 0.01, 0.1 * rng.normal(size=(n, 19))
    return x, u, r, rd, np.ones(n)


def _other_numbers(kind):
    """A configuration whose every stage number differs from the default's."""
    from dataclasses import replace
    from eshpc.control.lyapunov import ClfGains, derive_gains
    from eshpc.control.mpc.ocp import BaselineWeights
    bar = replace(default_barrier(eshpc.SystemParams()), alpha=13.0, r_max=0.41, kappa_x=1.3, kappa_y=0.8)
    if kind == "es-hpc-mpc":
        return MpcConfig(N=8, dt=0.04, gains=derive_gains(eshpc.SystemParams(), c_1=0.7, c_2=0.04, c_3=1.5, margin=2.0),
                         clf_cost_scale=7.0, decay_gamma=0.6, barrier=bar, input_weight=(1.0, 100.0, 100.0, 100.0))
    return MpcConfig(N=8, dt=0.04, barrier=bar, baseline=BaselineWeights(
        payload_position=70.0, payload_velocity=11.0, quad_position=130.0, quad_velocity=3.0,
        attitude=(40.0, 45.0, 90.0), omega=0.3, perception=20.0))


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["es-hpc-mpc", "baseline"])
def test_compiled_stages_are_cached_on_disk_and_loaded_once_per_process(params, ref, tmp_path, monkeypatch, kind):
    monkeypatch.setenv("ESHPC_CACHE", str(tmp_path))
    from eshpc.control.mpc import BaselineMpc, rti
    from eshpc.control.mpc.ocp import stage_function
    from eshpc.model.codegen import forget_compiled
    Ctl = EsHpcMpc if kind == "es-hpc-mpc" else BaselineMpc
    rti.parametric_stage_function.cache_clear()
    forget_compiled()
    a = Ctl(params, ref, MpcConfig(N=5), verbose=False)
    forget_compiled()  # a new process: only the disk cache is left
    b = Ctl(params, ref, MpcConfig(N=5), verbose=False)
    c = Ctl(params, ref, MpcConfig(N=5), verbose=False)  # same process: the loaded library
    assert not a.solver.build_info["cached"] and b.solver.build_info["cached"] and c.solver.build_info["cached"]
    assert c.solver._fn is b.solver._fn and a.solver._fn is not b.solver._fn
    assert len(list(tmp_path.glob("*eshpc_pstage_*.so"))) == 1
    # another horizon and other numbers everywhere (step, gains, cost scale, gamma, barrier,
    # weights): the same library, called at 9 nodes with the other numbers
    d = Ctl(params, ref, _other_numbers(kind), verbose=False)
    assert d.solver.build_info["cached"] and len(list(tmp_path.glob("*eshpc_pstage_*.so"))) == 1
    # and what it computes at each node is that of the stage built with those numbers folded in
    # as constants (interpreted, not through the parameter input): the numbers reach their places
    x, u, r, rd, s = _stage_points(params, 9, 1)
    mapped = d.solver._fn(x=x.T, u=u.T, r=r.T, r_dot=rd.T, s=s[None, :], p=d.solver._in["p"].T)
    stage = stage_function(params, d.cfg, kind)
    for k in range(9):
        own = stage(x=x[k], u=u[k], r=r[k], r_dot=rd[k], s=s[k])
        for name in STAGE_OUTPUTS:
            cols = np.asarray(own[name]).shape[1]
            got = np.asarray(mapped[name])[:, k * cols:(k + 1) * cols]
            assert np.allclose(got, np.asarray(own[name]), rtol=1e-10, atol=1e-10), name


@pytest.mark.parametrize("kind", ["es-hpc-mpc", "baseline"])
def test_every_stage_number_changes_the_stage(params, kind):
    """Each entry of the parametric stage's input p is read: changing it alone changes an output
    (a number the stage ignored would let two configurations share a library wrongly)."""
    from eshpc.control.mpc.ocp import parametric_stage_function, stage_key, stage_numbers
    cfg = _other_numbers(kind)
    nums = stage_numbers(params, cfg, kind)
    F = parametric_stage_function(stage_key(params, cfg, kind), tuple(nums))
    x, u, r, rd, s = _stage_points(params, 1, 2)
    x[0, 19:] = (0.1, -0.05, 0.4)  # the payload off the camera's axis: the barrier's numbers all act
    p0 = np.fromiter(nums.values(), float)

    def outputs(p):  # in both modes: the baseline's quadrotor weights act only when slack
        return [np.asarray(o) for mode in (0.0, 1.0) for o in F(x[0], u[0], r[0], rd[0], mode, p)]

    base = outputs(p0)
    for i, name in enumerate(nums):
        p = p0.copy()
        p[i] *= 1.1
        assert any(not np.allclose(o, b, rtol=1e-9, atol=0) for o, b in zip(outputs(p), base)), name


@pytest.mark.parametrize("N", [2, 3, 5, 12])
def test_the_condensing_kernel_equals_the_numpy_sweeps_on_random_stages(params, N):
    """Random dense stage data with random exact zeros (the kernel skips zero coefficients):
    the compiled sweeps and the numpy ones agree to rounding, for horizons whose column counts
    hit every block width."""
    from eshpc.control.mpc.rti import RtiSolver

    sv = RtiSolver(params, MpcConfig(N=N), "es-hpc-mpc", verbose=False, condensing="c")
    rng = np.random.default_rng(N)
    for _ in range(3):
        for name in ("x_next", "A", "B", "g", "H"):  # what the sweeps read
            o = sv._out[name]
            o[:] = rng.normal(size=o.shape) * (rng.random(o.shape) > 0.3)
        H = sv._out["H"].reshape(N + 1, 22, 22)
        H[:] = H + H.transpose(0, 2, 1)  # the stage Hessians are symmetric
        sv.X = rng.normal(size=(N + 1, 22))
        sv._in["x"][:] = sv.X
        x0 = rng.normal(size=22)
        sv._Z[:, :22, :] = 0.0
        sv._Qbuf[:] = 0.0
        sv._condense_numpy(sv._out, x0)
        Z, Q = sv._Z.copy(), sv._Qbuf.copy()
        # the kernel must write every (nonzero) entry it is responsible for and leave the zero
        # upper block triangle alone: everything else starts as NaN
        sv._Z[:, :22, :] = np.where(Z[:, :22, :] == 0, 0.0, np.nan)
        sv._Qbuf[:] = np.where(Q == 0, 0.0, np.nan)
        sv._kernel(sv._out, x0)
        assert np.allclose(sv._Z, Z, rtol=1e-12, atol=1e-12 * np.abs(Z).max())
        assert np.allclose(sv._Qbuf, Q, rtol=1e-12, atol=1e-12 * np.abs(Q).max())


def _random_condensed_qp(sv, rng):
    """Random data of the shapes and structure the sweeps leave behind: sensitivities Z with
    their zero upper block triangle and e_0 row, a random positive definite condensed Hessian in
    the lower block triangle of Qbuf, random CLF / CBF linearisations, plan and reference."""
    N, nu = sv.cfg.N, 4 * sv.cfg.N
    Z = sv._Z
    Z[:] = 0.0
    for k in range(N + 1):
        Z[k, :22, :1 + 4 * k] = rng.normal(size=(22, 1 + 4 * k)) * (rng.random((22, 1 + 4 * k)) > 0.2)
        Z[k, 22, 0] = 1.0
    G = rng.normal(size=(nu, nu))
    Q = G @ G.T / nu + 0.1 * np.eye(nu)
    Qb = sv._Qbuf.reshape(nu, 1 + nu)
    Qb[:] = 0.0
    Qb[:, 0] = rng.normal(size=nu)
    for i in range(N):  # rows of stage i reach the columns of stages 0..i
        Qb[4 * i:4 * i + 4, 1:1 + 4 * (i + 1)] = Q[4 * i:4 * i + 4, :4 * (i + 1)]
    for name in ("clf", "clf_x", "clf_u", "cbf", "cbf_x"):
        sv._out[name][:] = rng.normal(size=sv._out[name].shape)
    sv.U = rng.uniform(0.5, 2.0, size=(N, 4)) * np.array([8.0, 0.05, 0.05, 0.01])
    sv.X = rng.normal(size=(N + 1, 22))
    return rng.normal(size=(N, 4)) * 0.1 + sv.U


@pytest.mark.parametrize("N, kind, clf_nodes, cbf_nodes",
                         [(2, "es-hpc-mpc", None, None), (3, "es-hpc-mpc", 1, 2), (5, "baseline", None, None),
                          (7, "es-hpc-mpc", None, 3), (12, "es-hpc-mpc", 4, None)])
def test_the_least_distance_kernel_equals_lapack_on_random_qps(params, N, kind, clf_nodes, cbf_nodes):
    """condense.c's least-distance QP (its own Cholesky factorisation and forward substitution,
    which skips the zeros of the rotor columns) and its step back equal the numpy path, which
    factorises and solves with LAPACK (dpotrf, dtrtrs): rows, bounds, M, fz, the mapped
    solution and the moved plan, for horizons hitting every panel and block width and with the
    CLF / CBF rows on some nodes or none."""
    from eshpc.control.mpc.rti import RtiSolver

    cfg = MpcConfig(N=N, clf_nodes=clf_nodes, cbf_nodes=cbf_nodes)
    sv = RtiSolver(params, cfg, kind, verbose=False, condensing="c")
    assert sv._ldp is not None
    rng = np.random.default_rng(100 + N)
    for _ in range(3):
        UREF = _random_condensed_qp(sv, rng)
        Qb0 = sv._Qbuf.copy()
        X0, U0 = sv.X.copy(), sv.U.copy()
        M, fz = (a.copy() for a in sv._ldp(UREF))
        got = (M, fz, sv._Aq.copy(), sv._bu.copy(), sv._bl.copy())
        sv._Qbuf[:] = Qb0  # the numpy path adds the step damping into Qbuf itself
        Mn, fzn = sv._ldp_numpy(sv._out, UREF)
        want = (Mn, fzn, sv._Aq, sv._bu, sv._bl)
        for g, w in zip(got, want):
            assert np.allclose(g, w, rtol=1e-9, atol=1e-10 * max(1.0, np.abs(w[np.abs(w) < 1e29]).max()))
        z = rng.normal(size=sv.nw)
        sv._in["x"][:] = X0  # what a step linearised at
        w_c = sv._apply(z)
        Xc, Uc = sv.X.copy(), sv.U.copy()
        sv.X, sv.U = X0.copy(), U0.copy()
        w_n = sv._apply_numpy(z)
        assert np.allclose(w_c, w_n, rtol=1e-9, atol=1e-10 * np.abs(w_n).max())
        assert np.allclose(Xc, sv.X, rtol=1e-9, atol=1e-10) and np.allclose(Uc, sv.U, rtol=1e-9, atol=1e-12)
        assert np.allclose(np.linalg.norm(Xc[:, 12:16], axis=1), 1.0)


@pytest.mark.parametrize("N", [2, 5, 20])
def test_the_compiled_shift_equals_the_numpy_shift(params, N):
    """The warm start's shift in C equals the numpy interpolation for fractions below, at and
    above a whole stage (the last node and input held), quaternions back on the unit sphere."""
    from eshpc.control.mpc.rti import RtiSolver

    sv = RtiSolver(params, MpcConfig(N=N), "baseline", verbose=False, condensing="c")
    rng = np.random.default_rng(N)
    for fraction in (1 / 3, 1.0, 0.999999, 2.7, N + 0.5):
        X0, U0 = rng.normal(size=(N + 1, 22)), rng.normal(size=(N, 4))
        sv.initialize(X0, U0)
        sv.shift(fraction)
        Xc, Uc = sv.X.copy(), sv.U.copy()
        shift_c, sv._shift_c = sv._shift_c, None
        sv.initialize(X0, U0)
        sv.shift(fraction)
        sv._shift_c = shift_c
        assert np.allclose(Xc, sv.X, rtol=1e-13, atol=1e-13) and np.allclose(Uc, sv.U, rtol=1e-13, atol=1e-13)
        assert np.allclose(np.linalg.norm(Xc[:, 12:16], axis=1), 1.0)
    # whole stages move the nodes exactly (independent of both codes)
    sv.initialize(X0, U0)
    sv.shift(1.0)
    assert np.allclose(sv.U[:-1], U0[1:]) and np.allclose(sv.U[-1], U0[-1])
    assert np.allclose(sv.X[:-1, :12], X0[1:, :12]) and np.allclose(sv.X[-1, :12], X0[-1, :12])


@pytest.mark.parametrize("condensing", ["c", "numpy"])
def test_a_broken_condensed_qp_is_a_qp_failure_that_says_why(params, condensing):
    """An indefinite condensed Hessian and a NaN in a linearisation are refused with the reason,
    by the compiled path and by the numpy path alike (the controller then falls back)."""
    from eshpc.control.mpc.rti import QpFailure, RtiSolver

    sv = RtiSolver(params, MpcConfig(N=4), "es-hpc-mpc", verbose=False, condensing=condensing)
    ldp = (lambda U: sv._ldp(U)) if condensing == "c" else (lambda U: sv._ldp_numpy(sv._out, U))
    rng = np.random.default_rng(7)
    UREF = _random_condensed_qp(sv, rng)
    Qb = sv._Qbuf.reshape(16, 17)
    Qb[9, 1 + 9] = -50.0  # a negative diagonal entry: not positive definite
    with pytest.raises(QpFailure, match="not positive definite"):
        ldp(UREF)
    UREF = _random_condensed_qp(sv, rng)
    sv._out["clf_x"][3] = np.nan  # a CLF gradient entry
    with pytest.raises(QpFailure, match="non-finite"):
        ldp(UREF)


@pytest.mark.filterwarnings("ignore:eshpc.*interpreted CasADi Function:RuntimeWarning")  # the stages, too
def test_without_a_compiler_the_numpy_condensing_is_used(params, tmp_path, monkeypatch):
    """No C compiler (and nothing cached): a warning, the numpy sweeps, the same QP; asking
    for the kernel explicitly is then an error that says why."""
    from eshpc.control.mpc.rti import RtiSolver
    from eshpc.model import codegen

    monkeypatch.setattr(codegen, "_KERNELS", {})
    monkeypatch.setenv("ESHPC_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("CC", "no-such-compiler-eshpc")
    with pytest.warns(RuntimeWarning, match="condensing kernel is not available .*no C compiler"):
        sv = RtiSolver(params, MpcConfig(N=3), "baseline", verbose=False)
    assert sv.condensing == "numpy"
    with pytest.raises(RuntimeError, match="no C compiler"):
        RtiSolver(params, MpcConfig(N=3), "baseline", verbose=False, condensing="c")
    with pytest.raises(ValueError, match="condensing must be"):
        RtiSolver(params, MpcConfig(N=3), "baseline", verbose=False, condensing="fortran")


def test_a_solve_runs_blas_on_one_thread_and_restores_the_count():
    """Inside a numpy-path solve every loaded BLAS library runs one thread (threads of a
    small-matrix BLAS only wait on each other when the other core is busy; the compiled path
    calls no BLAS); afterwards each has its count back."""
    from threadpoolctl import threadpool_info, threadpool_limits

    from eshpc.control.mpc.rti import _OneBlasThread

    def counts():
        return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]

    with threadpool_limits(limits=2, user_api="blas"):
        before = counts()
        assert before and max(before) == 2
        with _OneBlasThread():
            assert counts() == [1] * len(before)
        assert counts() == before
