"""The MPC controllers: closed-loop behaviour (under the push, ES-HPC-MPC's barrier holds h at
the boundary where the same controller without it, and the baseline, let it fall far below),
fallbacks on failed QPs, configuration checks."""

import numpy as np
import pytest

import eshpc
from eshpc.study.flights import fly
from eshpc.study.metrics import flight_summary
from eshpc.control.mpc import EsHpcMpc, MpcConfig
from eshpc.control.perception import default_barrier


@pytest.mark.slow
def test_es_hpc_mpc_tracks_and_its_barrier_holds_h_under_a_push(params, ref):
    # the mechanism of the configuration of record, against the same configuration with the barrier's
    # slack made free: the tuned configurations trade this margin for tracking (Simulation study)
    r2 = default_barrier(params).r_max ** 2
    rec, r = fly("es-hpc-mpc", "lissajous", disturbance="force", duration=6.0, config="default")
    s = flight_summary(rec, r)
    assert s["fallbacks"] == 0 and not s["diverged"]
    assert s["min_h"] > -0.1 * r2  # the slack-relaxed CBF keeps h within a tenth of r_max^2 of the boundary
    off = MpcConfig(cbf_slack=(1e-6, 1e-6))
    rec_off, _ = fly("es-hpc-mpc", "lissajous", disturbance="force", duration=6.0,
                     controller_options={"cfg": off, "verbose": False})
    assert flight_summary(rec_off, r)["min_h"] < -r2  # the same controller without it: far outside
    rec_b, _ = fly("baseline", "lissajous", disturbance="force", duration=6.0, config="default")
    assert flight_summary(rec_b, r)["violation"]  # a soft perception cost: the push takes the payload out
    rec0, _ = fly("es-hpc-mpc", "lissajous", duration=6.0, config="default")
    s0 = flight_summary(rec0, r)
    assert s0["payload_rmse_m"] < 0.01 and not s0["violation"]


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


def test_bad_configuration_is_rejected(params, ref):
    with pytest.raises(ValueError, match="whole number of control periods"):
        EsHpcMpc(params, ref, MpcConfig(dt=0.015), verbose=False)
    with pytest.raises(ValueError, match="MpcConfig.N"):
        MpcConfig(N=1)
    with pytest.raises(ValueError, match="valid: lissajous"):
        fly("es-hpc-mpc", "circle")
    with pytest.raises(ValueError, match="mass_factor"):
        fly("geometric", "hover", mass_factor=-1)
