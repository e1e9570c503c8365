"""Plain helpers shared by several test modules (fixtures live in the conftest files)."""

from pathlib import Path

import numpy as np

#: the repository root (tools/, book/, _toc.yml)
ROOT = Path(__file__).resolve().parent.parent


def random_unit(rng, n=3):
    v = rng.normal(size=n)
    return v / np.linalg.norm(v)


def labelled(fig):
    """Every panel of a figure is labelled (camera images carry a title instead)."""
    for ax in fig.axes:
        if ax.images:  # camera images carry a title instead of axis labels
            assert ax.get_title()
            continue
        assert ax.get_ylabel(), f"unlabelled y axis in {fig.texts or fig._suptitle}"
    assert any(ax.get_xlabel() for ax in fig.axes)
