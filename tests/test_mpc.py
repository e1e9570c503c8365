"""The MPCs: QPs checked against an independent solver, closed-loop behaviour, fallbacks,
the compiled-function cache and the CLI."""

import json
import subprocess
import sys

import numpy as np
import pytest

import eshpc
from eshpc.study.metrics import cbf_series, payload_rmse
from eshpc.reference.flatness import flat_reference
from eshpc.study.flights import fly, summarize
from eshpc.control.mpc import BaselineMpc, EsHpcMpc, MpcConfig
from eshpc.control.perception import default_barrier


@pytest.fixture(scope="module")
def ref(params):
    return flat_reference(params, eshpc.Lissajous(peak_speed=2.4, duration=6.0))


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


def test_es_hpc_mpc_tracks_and_keeps_the_payload_in_view(params, ref):
    rec, r = fly("es-hpc-mpc", "lissajous", disturbance="force", duration=6.0)
    s = summarize(rec, r)
    assert not s["cbf_violation"] and s["solver_failures"] == 0 and not s["diverged"]
    rec_b, _ = fly("baseline", "lissajous", disturbance="force", duration=6.0)
    sb = summarize(rec_b, r)
    assert sb["cbf_violation"]  # without the barrier the push takes the payload out of the safe set
    rec0, _ = fly("es-hpc-mpc", "lissajous", duration=6.0)
    assert summarize(rec0, r)["payload_rmse_m"] < 0.01


def test_qp_failures_fall_back_and_are_counted(params, ref, monkeypatch):
    import daqp
    c = EsHpcMpc(params, ref, verbose=False)
    real = daqp.solve
    calls = {"n": 0}

    def flaky(*a, **k):
        calls["n"] += 1
        if 50 <= calls["n"] < 53 or 200 <= calls["n"] < 220:
            return np.full(len(a[1]), np.nan), np.nan, -1, {}
        return real(*a, **k)

    monkeypatch.setattr("eshpc.control.mpc.rti.daqp.solve", flaky)
    rec = eshpc.simulate(c, ref.state(0.0), 2.0)
    fb = rec.controller["fallback"]
    assert np.sum(fb == 1) >= 3 + 5 and np.sum(fb == 2) >= 1  # shifted plan first, then hover
    assert c.failures == 23 and not rec.metadata["diverged"]
    assert np.all(np.isfinite(rec.x))


def test_compiled_functions_are_cached(params, ref, tmp_path, monkeypatch):
    monkeypatch.setenv("ESHPC_CACHE", str(tmp_path))
    from eshpc.control.mpc import rti
    rti.stage_function.cache_clear()
    a = EsHpcMpc(params, ref, MpcConfig(N=5), verbose=False)
    b = EsHpcMpc(params, ref, MpcConfig(N=5), verbose=False)
    assert not a.solver.build_info["cached"] and b.solver.build_info["cached"]
    assert len(list(tmp_path.glob("*.so"))) == 1


def test_bad_configuration_is_rejected(params, ref):
    with pytest.raises(ValueError, match="whole number of control periods"):
        EsHpcMpc(params, ref, MpcConfig(dt=0.015), verbose=False)
    with pytest.raises(ValueError, match="MpcConfig.N"):
        MpcConfig(N=1)
    with pytest.raises(ValueError, match="valid: lissajous"):
        fly("es-hpc-mpc", "circle")
    with pytest.raises(ValueError, match="mass_factor"):
        fly("geometric", "hover", mass_factor=-1)


def test_fly_cli_json_and_usage_errors(tmp_path):
    out = tmp_path / "f.npz"
    r = subprocess.run([sys.executable, "-m", "eshpc", "fly", "--controller", "baseline", "--trajectory", "hover",
                        "--duration", "1.0", "--json", "--out", str(out)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    for key in ("payload_rmse_m", "min_cbf", "cbf_violation", "max_step_ms", "median_step_ms", "solver_failures"):
        assert key in s
    assert eshpc.Record.load(out).metadata["summary"]["solver_failures"] == 0
    r = subprocess.run([sys.executable, "-m", "eshpc", "fly", "--disturbance", "gust"], capture_output=True, text=True)
    assert r.returncode == 2 and "force" in r.stderr and "Traceback" not in r.stderr
