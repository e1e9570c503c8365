"""Argument checks shared by the whole package: each raises ``ValueError`` with a message that
names the argument, what it must be and what it got, so bad input never reaches the maths."""

from __future__ import annotations

import math
from typing import Any

__all__ = ["finite_number", "positive_fields", "whole_number", "seed", "jobs", "state_kind", "STATE_KINDS"]

#: what a flight may fly on: the true state, or the onboard estimator's estimate
STATE_KINDS = ("ideal", "estimated")


def finite_number(name: str, value: Any, *, positive: bool = False, nonneg: bool = False) -> float:
    """``value`` as a finite float (``positive``: > 0; ``nonneg``: >= 0)."""
    if isinstance(value, bool):
        raise ValueError(f"{name} must be a number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if positive and v <= 0:
        raise ValueError(f"{name} must be a positive number, got {value!r}")
    if nonneg and v < 0:
        raise ValueError(f"{name} must be >= 0, got {value!r}")
    return v


def positive_fields(obj: Any, names: Any) -> None:
    """Check that the fields ``names`` of a (data)class instance are positive finite numbers
    (the ``__post_init__`` of the package's gain and limit classes)."""
    for name in names:
        v = getattr(obj, name)
        if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f"{type(obj).__name__}.{name} must be a positive number, got {v!r}")


def whole_number(name: str, value: Any, minimum: int = 0) -> int:
    """``value`` as an int >= ``minimum`` (bools and fractional numbers refused)."""
    import numpy as np

    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be a whole number >= {minimum}, got {value!r}")
    return int(value)


def seed(value: Any, name: str = "seed") -> int:
    """A random seed: a whole number >= 0 (numpy's generators refuse negative seeds)."""
    return whole_number(name, value, 0)


def jobs(value: Any) -> int:
    """A number of worker processes: a whole number >= 1."""
    return whole_number("jobs", value, 1)


def state_kind(value: Any) -> str:
    """'ideal' (fly on the true state) or 'estimated' (fly on the onboard estimator)."""
    if value not in STATE_KINDS:
        raise ValueError(f"state must be 'ideal' or 'estimated', got {value!r}")
    return value
