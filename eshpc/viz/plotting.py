"""Figures of a flight, kept out of the pages' way (labelled axes, SI units)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import matplotlib.pyplot as plt
import numpy as np

from eshpc.params import SystemParams
from eshpc.sim.record import Record
from eshpc.state import X
from eshpc.atomic import atomic_files

if TYPE_CHECKING:
    from pathlib import Path

    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = ["shade_slack", "plot_flight", "save_figure"]

TAUT_COLOR, SLACK_COLOR = "#2ca02c", "#ff7f0e"


def shade_slack(ax: Axes, record: Record, label: bool = True) -> None:
    """Shade the intervals where the cable was slack."""
    s = record.s
    t = record.t
    edges = np.flatnonzero(np.diff(np.r_[1, s, 1] == 0))
    for i, (a, b) in enumerate(zip(edges[::2], edges[1::2])):
        ax.axvspan(t[a], t[min(b, len(t) - 1)], color=SLACK_COLOR, alpha=0.15,
                   label="slack cable" if (label and i == 0) else None, lw=0)


def plot_flight(record: Record, params: SystemParams, title: str = "") -> Figure:
    """Four panels: heights, horizontal payload offset, cable length, tension."""
    fig, axs = plt.subplots(2, 2, figsize=(10, 6), sharex=True, layout="constrained")
    t, x = record.t, record.x
    ax = axs[0, 0]
    ax.plot(t, x[:, X.xQ][:, 2], label="quadrotor $z_Q$")
    ax.plot(t, x[:, X.xL][:, 2], label="payload $z_L$")
    ax.set_ylabel("height [m]")
    ax = axs[0, 1]
    rel = x[:, X.xL] - x[:, X.xQ]
    ax.plot(t, np.degrees(np.arctan2(np.linalg.norm(rel[:, :2], axis=1), -rel[:, 2])))
    ax.set_ylabel("cable angle from vertical [deg]")
    ax = axs[1, 0]
    ax.plot(t, np.linalg.norm(rel, axis=1), color="k")
    ax.axhline(params.l, color=TAUT_COLOR, ls="--", lw=1, label="cable length $l$")
    ax.set_ylabel(r"$\|x_L - x_Q\|$ [m]")
    ax = axs[1, 1]
    ax.plot(t, record.tension, color="tab:purple")
    ax.set_ylabel("cable tension $f_c$ [N]")
    for ax in axs.flat:
        shade_slack(ax, record, label=ax is axs[1, 0])
        ax.grid(alpha=0.3)
    for ax in axs[1]:
        ax.set_xlabel("time [s]")
    axs[0, 0].legend(loc="best", fontsize=8)
    axs[1, 0].legend(loc="best", fontsize=8)
    if title:
        fig.suptitle(title)
    return fig


def save_figure(fig: Figure, name: str, directory: Path | str | None = None) -> Path:
    """Save ``fig`` as PNG and SVG under ``figures/`` (the figures of record), both or neither
    (written to temporary files and renamed into place). The figure's layout is frozen first
    (:func:`_freeze_layout`), so that the files are the same in every process."""
    from pathlib import Path

    root = Path(directory) if directory is not None else Path(__file__).resolve().parents[2] / "figures"
    root.mkdir(parents=True, exist_ok=True)
    import matplotlib

    _freeze_layout(fig)  # the same bits in every process (its layout engine is then off)
    with matplotlib.rc_context({"svg.hashsalt": "eshpc"}):  # stable element ids: same figure, same file
        atomic_files({root / f"{name}.png": lambda fh: fig.savefig(fh, format="png", dpi=150, metadata={"Software": None}),
                      root / f"{name}.svg": lambda fh: fh.write(_svg_bytes(fig))},
                     binary=True)
    return root / f"{name}.png"


def _svg_bytes(fig: Figure) -> bytes:
    """The SVG of ``fig`` with its clip-path ids numbered in order of appearance. Matplotlib names
    a clip path by a hash of its rectangle's coordinates at full precision, and constrained layout
    places axes with differences in the last bits from one process to the next (it depends on
    Python's hash seed), so the same figure would otherwise get other ids, and another file, in
    another process. The drawn coordinates are printed to 6 decimals and do not change."""
    import io
    import re

    buf = io.BytesIO()
    fig.savefig(buf, format="svg", metadata={"Date": None, "Creator": None})
    text = buf.getvalue().decode("utf-8")
    ids: dict[str, str] = {}
    for old in re.findall(r'<clipPath id="(p[0-9a-f]+)"', text):
        ids.setdefault(old, f"clip{len(ids)}")
    text = re.sub(r'(?<=id=")p[0-9a-f]+(?=")|(?<=url\(#)p[0-9a-f]+(?=\))', lambda m: ids.get(m.group(0), m.group(0)), text)
    return text.encode("utf-8")


def _freeze_layout(fig: Figure) -> None:
    """Run the figure's layout engine once, round every axes' position to 1e-9 of the figure and
    switch the engine off. Constrained layout sums its constraints in an order that depends on
    object addresses, so the same figure is placed differently in the last bits from one process
    to the next, and a coordinate printed to 6 decimals then flips now and then; rounded
    positions give every later coordinate the same bits."""
    if fig.get_layout_engine() is None:
        return
    fig.draw_without_rendering()
    for ax in fig.get_axes():
        box = ax.get_position(original=False)
        ax.set_position([round(v, 9) for v in (box.x0, box.y0, box.width, box.height)], which="both")
    fig.set_layout_engine("none")
