"""State and input layout of the paper's eq. (hybrid_dynamics_control_affine).

x = [x_L, v_L, x_Q, v_Q, q_WQ (w, x, y, z), omega^Q, x_L^C]  in R^22
u = [f, tau]                                               in R^4

Every module indexes states through these names, never through bare numbers.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = ["X", "U", "NX", "NU", "NR", "STATE_NAMES", "INPUT_NAMES", "check_state", "check_input"]


class X:
    """Slices into the 22-dimensional state vector."""

    xL = slice(0, 3)  #: payload position in W [m]
    vL = slice(3, 6)  #: payload velocity in W [m/s]
    xQ = slice(6, 9)  #: quadrotor position in W [m]
    vQ = slice(9, 12)  #: quadrotor velocity in W [m/s]
    q = slice(12, 16)  #: attitude quaternion q_WQ, w first
    omega = slice(16, 19)  #: body angular velocity omega^Q [rad/s]
    xLC = slice(19, 22)  #: payload position in the camera frame x_L^C [m]


class U:
    """Slices into the 4-dimensional input vector."""

    f = 0  #: collective thrust [N]
    tau = slice(1, 4)  #: body torques [N m]


#: size of the state vector (paper eq. hybrid_dynamics_control_affine; layout in :class:`X`)
NX = 22
#: size of the input vector u = (f, tau) (layout in :class:`U`)
NU = 4
#: size of a reference state r: the state's first entries, up to omega (x_L^C follows from them)
NR = X.omega.stop

#: a readable name for each of the NX state entries, in order
STATE_NAMES = (
    [f"x_L[{i}]" for i in "xyz"]
    + [f"v_L[{i}]" for i in "xyz"]
    + [f"x_Q[{i}]" for i in "xyz"]
    + [f"v_Q[{i}]" for i in "xyz"]
    + [f"q[{i}]" for i in "wxyz"]
    + [f"omega[{i}]" for i in "xyz"]
    + [f"x_L^C[{i}]" for i in "xyz"]
)
#: a readable name for each of the NU inputs, in order
INPUT_NAMES = ["f", "tau[x]", "tau[y]", "tau[z]"]


def _check(name: str, value, size: int) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be numeric, got {type(value).__name__}") from None
    if arr.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = [i for i in range(size) if not np.isfinite(arr[i])]
        raise ValueError(f"{name} has non-finite entries at indices {bad}")
    return arr


def check_state(x: ArrayLike, name: str = "state") -> np.ndarray:
    """Return ``x`` as a float array of shape (22,), or raise ``ValueError``."""
    return _check(name, x, NX)


def check_input(u: ArrayLike, name: str = "input") -> np.ndarray:
    """Return ``u`` as a float array of shape (4,), or raise ``ValueError``."""
    return _check(name, u, NU)
