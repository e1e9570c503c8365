"""Plain helpers shared by several test modules (fixtures live in the conftest files)."""

import importlib.util
import sys
import threading
from pathlib import Path

import numpy as np

#: the repository root (tools/, book/, _toc.yml)
ROOT = Path(__file__).resolve().parent.parent
_TOOL_LOCK = threading.RLock()  # reentrant: a tool may load another while it is being loaded


def load_tool(name: str):
    """Import ``tools/<name>.py`` (a script, not a package) by its path, once per process. Under a
    lock: a module is in ``sys.modules`` before it has run, so another thread could see it half made."""
    with _TOOL_LOCK:
        if name not in sys.modules:
            spec = importlib.util.spec_from_file_location(name, ROOT / "tools" / f"{name}.py")
            module = importlib.util.module_from_spec(spec)
            sys.modules[name] = module
            try:
                spec.loader.exec_module(module)
            except BaseException:
                del sys.modules[name]
                raise
        return sys.modules[name]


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
