"""The ground ends a flight as a crash: a vehicle that cuts its thrust from hover falls with its
payload, and the flight stops when the payload reaches z = 0, after the free-fall time
sqrt(2 h / g) (to within a control period); without a ground it runs to the end."""

from __future__ import annotations

import math

import numpy as np
import pytest

from eshpc.params import SystemParams
from eshpc.sim.initial_states import make_state
from eshpc.sim.plant import Plant
from eshpc.sim.runner import simulate
from eshpc.study.metrics import classify
from eshpc.state import X

P = SystemParams()


def _off(t, x, s):
    return np.zeros(4)  # no thrust, no torque: the pair falls


def test_a_free_fall_ends_when_the_payload_reaches_the_ground():
    x0 = make_state(P, x_Q=(0.0, 0.0, 2.0))  # the payload hangs a cable length below
    h = float(x0[X.xL][2])
    rec = simulate(_off, x0, 3.0, plant=Plant(P))
    contact = rec.metadata["ground_contact"]
    assert contact["body"] == "payload"
    assert contact["t"] == pytest.approx(math.sqrt(2 * h / P.g), abs=1.0 / 150 + 1e-9)
    assert rec.t[-1] < 3.0 - 1.0 and [e for e in rec.events if e["kind"] == "ground_contact"]
    assert classify({"final_error_m": 0.0, "ground_contact": bool(contact)}) == "crashed"


def test_without_a_ground_the_flight_runs_to_its_end():
    rec = simulate(_off, make_state(P, x_Q=(0.0, 0.0, 2.0)), 1.0, plant=Plant(P, ground=None))
    assert rec.metadata["ground_contact"] is None
    assert rec.t[-1] == pytest.approx(1.0, abs=0.01)
    assert rec.x[-1, X.xL][2] < 0


def test_the_ground_height_is_checked():
    with pytest.raises(ValueError, match="ground"):
        Plant(P, ground=float("nan"))
