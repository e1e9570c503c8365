"""Every public entry point rejects bad input with a ValueError that names the problem
(never an AttributeError from deep inside, never a silent NaN)."""

import numpy as np
import pytest

import eshpc
from eshpc.viz.animation import animate_record
from eshpc.estimation import StateEstimator
from eshpc.study.experiments import line_with_pushes
from eshpc.study.flights import fly
from eshpc.control.mpc import EsHpcMpc, MpcConfig
from eshpc.study.robustness import fault_flights, limit_map, long_flight
from eshpc.estimation.sensors import Sensors
from eshpc.study.table1 import load_rows, trials

P = eshpc.SystemParams()

CASES = [
    (lambda: eshpc.hybrid_dynamics("x"), "SystemParams"),
    (lambda: eshpc.payload_in_camera(None), "SystemParams"),
    (lambda: eshpc.Plant(P).reset(np.zeros(5)), "shape"),
    (lambda: eshpc.simulate(eshpc.QuadrotorSE3Controller(P), np.zeros(3), 1.0), "shape"),
    (lambda: fly("pid"), "valid: es-hpc-mpc"),
    (lambda: fly("geometric", speed=-1.0), "peak_speed"),
    (lambda: fly("geometric", duration=float("nan")), "duration"),
    (lambda: fly("geometric", disturbance=["push"]), "StepForce"),
    (lambda: fly("geometric", seed="a"), "seed"),
    (lambda: fly("geometric", state="truth"), "state"),
    (lambda: line_with_pushes(state="truth"), "state"),
    (lambda: trials(2, speeds=[-1.0, 2.0]), "speeds"),
    (lambda: trials(2, variant="magic"), "variant"),
    (lambda: load_rows("/nonexistent/x.json"), "no Table I results"),
    (lambda: limit_map(directions=("up",)), "direction"),
    (lambda: fault_flights(faults=("fire",)), "unknown fault"),
    (lambda: long_flight("geometric", minutes=-1), "minutes"),
    (lambda: animate_record("x", "/tmp/a.html"), "Record"),
    (lambda: MpcConfig(N=1), "MpcConfig.N"),
    (lambda: EsHpcMpc(P, "ref"), "FlatReference"),
    (lambda: StateEstimator(P, "sensors"), "Sensors"),
    (lambda: Sensors(P, "cfg"), "SensorConfig"),
    (lambda: eshpc.flat_reference(P, "lissajous"), "Trajectory"),
    (lambda: eshpc.default_barrier(P, margin=2), "margin"),
    (lambda: eshpc.clf_functions(P, "g"), "ClfGains"),
    (lambda: eshpc.Record.load("/tmp"), "folder"),
]


@pytest.mark.parametrize("call,words", CASES, ids=[w for _, w in CASES])
def test_bad_input_gets_a_clear_value_error(call, words):
    with pytest.raises(ValueError, match=words):
        call()
