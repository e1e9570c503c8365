"""Saving figures: a figure drawn twice is saved byte for byte the same (PNG and SVG)."""


def test_figures_of_record_are_byte_identical_when_redrawn(tmp_path):
    import matplotlib.pyplot as plt

    from eshpc.viz.plotting import save_figure

    out = []
    for k in range(2):
        fig, ax = plt.subplots()
        ax.plot([0, 1, 4])
        ax.set_xlabel("t [s]")
        ax.set_ylabel("e [m]")
        save_figure(fig, "same", tmp_path / str(k))
        plt.close(fig)
        out.append([(tmp_path / str(k) / f"same.{e}").read_bytes() for e in ("png", "svg")])
    assert out[0] == out[1]


_DRAW = """
import sys
import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from eshpc.viz.plotting import save_figure
fig = plt.figure(figsize=(11, 10), layout="constrained")
sub = fig.subfigures(2, 1, height_ratios=[4, 1])
axes = sub[0].subplots(4, 1, sharex=True)
for k, ax in enumerate(axes):
    t = np.linspace(0, 10, 500)
    ax.plot(t, np.sin((k + 1) * t) * 10 ** k, label=f"curve {k}")
    ax.set_title(f"({k}) a panel title of some length", fontsize=10)
    ax.set_ylabel(f"y$_{k}$ [unit]")
    ax.legend(fontsize=8, ncol=3, loc="upper right")
for ax in sub[1].subplots(1, 4):
    ax.imshow(np.arange(12).reshape(3, 4))
    ax.set_title("image", fontsize=8)
save_figure(fig, "fig", sys.argv[1])
"""


def test_the_svg_is_the_same_in_another_process(tmp_path):
    """Python's hash seed moves constrained layout in the last bits; the SVG must not change
    (its clip-path ids are numbered, not hashed from those bits)."""
    import os
    import re
    import subprocess
    import sys

    svgs = []
    for seed in ("1", "2", "3"):
        out = tmp_path / seed
        env = {**os.environ, "PYTHONHASHSEED": seed}
        subprocess.run([sys.executable, "-c", _DRAW, str(out)], check=True, env=env)
        svgs.append((out / "fig.svg").read_bytes())
    assert svgs[0] == svgs[1] == svgs[2]
    text = svgs[0].decode()
    assert re.search(r'clip-path="url\(#clip0\)"', text) and not re.search(r'id="p[0-9a-f]{10}"', text)
