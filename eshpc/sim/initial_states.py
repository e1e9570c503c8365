"""Initial states for the demos and tests, built from physical quantities."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from eshpc.model.dynamics import payload_in_camera
from eshpc.params import SystemParams
from eshpc.state import NX, X

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = ["make_state", "hover_state", "swing_state", "drop_state", "INITIAL_STATES"]


def make_state(params: SystemParams, x_Q: ArrayLike = (0.0, 0.0, 1.0), v_Q: ArrayLike = (0.0, 0.0, 0.0),
               x_L: ArrayLike | None = None, v_L: ArrayLike | None = None,
               q: ArrayLike = (1.0, 0.0, 0.0, 0.0), omega: ArrayLike = (0.0, 0.0, 0.0)) -> np.ndarray:
    """A full 22-state with x_L^C filled in from positions and attitude. The payload
    defaults to hanging at rest a cable length below the quadrotor."""
    x = np.zeros(NX)
    x[X.xQ] = x_Q
    x[X.vQ] = v_Q
    x[X.xL] = np.asarray(x_Q, float) - np.array([0.0, 0.0, params.l]) if x_L is None else x_L
    x[X.vL] = x[X.vQ] if v_L is None else v_L
    q = np.asarray(q, dtype=float)
    x[X.q] = q / np.linalg.norm(q)
    x[X.omega] = omega
    x[X.xLC] = np.asarray(payload_in_camera(params)(x)).reshape(-1)
    return x


def hover_state(params: SystemParams = SystemParams(), position: ArrayLike = (0.0, 0.0, 1.0)) -> np.ndarray:
    """Quadrotor at ``position``, level, payload hanging below it, all at rest."""
    return make_state(params, x_Q=position)


def swing_state(params: SystemParams = SystemParams(), angle_deg: float = 30.0,
                position: ArrayLike = (0.0, 0.0, 1.0)) -> np.ndarray:
    """Payload displaced by ``angle_deg`` from the vertical in the x-z plane, taut, at rest."""
    a = np.deg2rad(angle_deg)
    xi = np.array([np.sin(a), 0.0, -np.cos(a)])
    return make_state(params, x_Q=position, x_L=np.asarray(position, float) + params.l * xi)


def drop_state(params: SystemParams = SystemParams(), drop: float = 0.3,
               position: ArrayLike = (0.0, 0.0, 1.0), offset_x: float = 0.05) -> np.ndarray:
    """Payload held ``drop`` metres above its hanging position (cable slack), at rest,
    slightly off-axis by ``offset_x`` so the catch also starts a swing."""
    if not 0.0 < drop < params.l:
        raise ValueError(f"drop must lie in (0, l = {params.l}) m, got {drop!r}")
    p = np.asarray(position, float)
    x_L = p + np.array([offset_x, 0.0, -(params.l - drop)])
    return make_state(params, x_Q=p, x_L=x_L)


#: the first chapter's initial states by name (``python -m eshpc simulate --initial NAME``)
INITIAL_STATES = {"hover": hover_state, "swing": swing_state, "drop": drop_state}
