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
