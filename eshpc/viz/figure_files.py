"""The figures of record as files: run the experiments, draw each figure of
:mod:`eshpc.viz.figures` and save it as PNG and SVG, as ``python -m eshpc figures`` does into
``figures/``. Unlike the rest of :mod:`eshpc.viz`, this module flies: it runs the experiments
it draws."""

from __future__ import annotations

import matplotlib.pyplot as plt

from eshpc.study.experiments import EXPERIMENTS
from eshpc.viz.figures import FIGURES, table1_figure
from eshpc.viz.plotting import save_figure

__all__ = ["write_figures"]


def write_figures(directory: str, names: list[str] | None = None, *, state: str = "estimated",
                  table1_rows: list[dict] | None = None, records_dir: str | None = None,
                  progress: bool = True) -> list:
    """Run the experiments ``names`` (default: all), draw each figure of record
    (:data:`eshpc.viz.figures.FIGURES`) and save it to ``directory`` as PNG and SVG; with
    ``table1_rows`` (aggregated Table I rows) also the Table I figure. ``records_dir`` also keeps
    each experiment's records and JSON summary. Returns the written PNG paths."""
    names = list(EXPERIMENTS) if names is None else list(names)
    for n in names:
        if n not in EXPERIMENTS:
            raise ValueError(f"unknown experiment {n!r}; valid: {', '.join(EXPERIMENTS)}")
    written = []
    it = names
    if progress:
        from tqdm.auto import tqdm
        it = tqdm(names, desc="experiments", unit="experiment")
    for n in it:
        exp = EXPERIMENTS[n](state=state)
        if records_dir is not None:
            exp.save(records_dir)
        fig = FIGURES[n](exp)
        written.append(save_figure(fig, f"experiment_{n}", directory))
        plt.close(fig)
    if table1_rows is not None:
        fig = table1_figure(table1_rows)
        written.append(save_figure(fig, "table1", directory))
        plt.close(fig)
    return written
