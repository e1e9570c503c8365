"""The hybrid mode detector (paper Section V, eq. (35) ``slack_taut_condition_2``).

:class:`ModeDetector` - s = 0 if ``|x_L - x_Q| < l - eps`` (eps = 0.05 m, eq.
slack_taut_condition_2) on the estimated positions, after a first-order low-pass filter,
with hysteresis so that it does not chatter at the threshold.
"""

from __future__ import annotations

__all__ = ["ModeDetector"]


class ModeDetector:
    """Hybrid mode from estimated positions (paper eq. slack_taut_condition_2)."""

    def __init__(self, l: float, eps: float = 0.05, tau: float = 0.02, hysteresis: float = 0.02):
        if not (0 < eps < l):
            raise ValueError(f"eps must lie in (0, l = {l}), got {eps!r}")
        if tau < 0 or hysteresis < 0 or hysteresis >= eps:
            raise ValueError(f"need tau >= 0 and 0 <= hysteresis < eps, got tau={tau!r}, hysteresis={hysteresis!r}")
        self.l, self.eps, self.tau, self.hysteresis = l, eps, tau, hysteresis
        self.reset()

    def reset(self, s: int = 1) -> None:
        """Start in mode ``s`` with an empty filter."""
        self.d = None
        self.s = int(s)

    def update(self, distance: float, dt: float) -> int:
        """The mode (1 taut, 0 slack) after filtering the new ``distance`` [m], ``dt`` [s] after the last."""
        a = 1.0 if self.tau == 0 or self.d is None else min(1.0, dt / self.tau)
        self.d = distance if self.d is None else self.d + a * (distance - self.d)
        if self.s == 1 and self.d < self.l - self.eps:
            self.s = 0
        elif self.s == 0 and self.d > self.l - self.eps + self.hysteresis:
            self.s = 1
        return self.s
