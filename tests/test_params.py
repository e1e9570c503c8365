import math

import numpy as np
import pytest

from eshpc import SystemParams


def test_defaults_are_table_ii():
    p = SystemParams()
    assert (p.m_Q, p.m_L, p.l, p.g) == (0.715, 0.103, 0.481, 9.81)
    np.testing.assert_array_equal(p.J, 0.002 * np.eye(3))
    np.testing.assert_allclose(p.camera_position, [0, 0, -0.075])
    np.testing.assert_allclose(p.camera_quaternion, [0, -math.sqrt(0.5), math.sqrt(0.5), 0])


@pytest.mark.parametrize("field,value", [
    ("m_Q", 0.0), ("m_Q", -1.0), ("m_L", 0), ("l", -0.4), ("g", 0.0),
    ("m_Q", float("nan")), ("l", float("inf")), ("m_L", "heavy"),
    ("J", np.eye(2)), ("J", [[1, 0.1, 0], [0, 1, 0], [0, 0, 1]]), ("J", -np.eye(3)),
    ("J", np.diag([1.0, 0.0, 1.0])), ("J", np.full((3, 3), np.nan)),
    ("camera_position", [0, 0]), ("camera_position", [0, np.nan, 0]),
    ("camera_quaternion", [1, 0, 0]), ("camera_quaternion", [1, 1, 0, 0]),
    ("camera_quaternion", [np.nan, 0, 0, 0]),
])
def test_bad_values_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        SystemParams(**{field: value})


def test_frozen_and_replace():
    p = SystemParams()
    with pytest.raises(Exception):
        p.m_L = 1.0
    q = p.replace(m_L=1.5 * p.m_L)
    assert q.m_L == pytest.approx(0.1545) and p.m_L == 0.103
    with pytest.raises(ValueError, match="no field"):
        p.replace(mass=1.0)
    with pytest.raises(ValueError, match="m_L"):
        p.replace(m_L=-1)


def test_dict_round_trip_and_hash():
    p = SystemParams(J=np.diag([0.002, 0.003, 0.004]))
    q = SystemParams.from_dict(p.to_dict())
    assert p == q and hash(p) == hash(q)
    with pytest.raises(ValueError, match="unknown"):
        SystemParams.from_dict({**p.to_dict(), "colour": "red"})


def test_arrays_are_read_only():
    p = SystemParams()
    with pytest.raises(ValueError):
        p.J[0, 0] = 5.0
