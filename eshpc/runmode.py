"""Run-time switches. ``ESHPC_FAST=1`` shortens long runs (CI, quick reading)."""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from typing import TypeVar

    T = TypeVar("T")

__all__ = ["fast_mode", "fast_or_full"]


def fast_mode() -> bool:
    """True when the environment variable ESHPC_FAST is set to 1 (or true/yes)."""
    return os.environ.get("ESHPC_FAST", "0").strip().lower() in ("1", "true", "yes", "on")


def fast_or_full(fast: T, full: T) -> T:
    """``fast`` in FAST mode, ``full`` otherwise (sample counts, durations)."""
    return fast if fast_mode() else full
