"""Rotor limits, as the MPC's input constraints.

The paper gives no input bounds. We use four rotors, each producing 0.2 to 5.5 N (the
limits of the same group's acados payload MPC, see the book's *Sources and notes*), in an X configuration
with arm length 0.12 m and a drag-to-thrust ratio of 0.013 m for the yaw torque. Those two
geometric numbers are assumptions typical of a 0.7 kg quadrotor (the paper's vehicle is
not specified further); the bounds act on u = [f, tau] through the mixer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from eshpc.validate import positive_fields

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = ["RotorLimits"]


@dataclass(frozen=True)
class RotorLimits:
    """Per-rotor thrust bounds [N] and mixer geometry."""

    thrust_min: float = 0.2
    thrust_max: float = 5.5
    arm_length: float = 0.12
    torque_coefficient: float = 0.013

    def __post_init__(self) -> None:
        positive_fields(self, ("thrust_max", "arm_length", "torque_coefficient"))
        if not (0 <= self.thrust_min < self.thrust_max):
            raise ValueError(f"RotorLimits needs 0 <= thrust_min < thrust_max, got {self.thrust_min}, {self.thrust_max}")

    @property
    def mixer(self) -> np.ndarray:
        """M with u = M T for rotor thrusts T (rotors at 45, 135, 225, 315 deg; spins +,-,+,-)."""
        d = self.arm_length / math.sqrt(2.0)
        c = self.torque_coefficient
        return np.array([[1.0, 1.0, 1.0, 1.0],
                         [d, d, -d, -d],
                         [-d, d, d, -d],
                         [c, -c, c, -c]])

    @property
    def allocation(self) -> np.ndarray:
        """M^-1: rotor thrusts from u."""
        return np.linalg.inv(self.mixer)

    def feasible(self, u: ArrayLike) -> bool:
        """Whether the rotor thrusts of u = [f, tau] all lie within the bounds (to 1e-9 N)."""
        T = self.allocation @ np.asarray(u, float)
        return bool(np.all(T >= self.thrust_min - 1e-9) and np.all(T <= self.thrust_max + 1e-9))

    def to_dict(self) -> dict:
        """The limits and geometry as a JSON-serialisable dict."""
        return {"thrust_min": self.thrust_min, "thrust_max": self.thrust_max,
                "arm_length": self.arm_length, "torque_coefficient": self.torque_coefficient}
