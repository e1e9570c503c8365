"""The book's page helpers: Markdown tables, the FAST-mode banner, animation embedding and
where the API reference documents a name."""

import sys

import pytest

from eshpc.viz.notebook import animation_bundle, animation_path, documented_at, mode_banner, table_markdown


def test_table_markdown_against_hand_written_text():
    rows = [{"controller": "es-hpc-mpc", "RMSE [cm]": 1.25}, {"controller": "a|b", "RMSE [cm]": 3}]
    assert table_markdown(rows) == ("| controller | RMSE [cm] |\n"
                                    "|---|---|\n"
                                    "| es-hpc-mpc | 1.25 |\n"
                                    "| a\\|b | 3 |")
    # chosen columns in the chosen order; a missing entry is an empty cell
    assert table_markdown([{"a": 1, "b": 2}, {"b": 4}], columns=["b", "a"]) == ("| b | a |\n|---|---|\n"
                                                                               "| 2 | 1 |\n| 4 |  |")
    assert table_markdown(iter([{"x": None}])) == "| x |\n|---|\n| None |"
    with pytest.raises(ValueError, match="at least one row"):
        table_markdown([])


@pytest.fixture
def shown(monkeypatch):
    """What a helper displays: IPython.display.display is replaced by a recorder."""
    import IPython.display

    out = []
    monkeypatch.setattr(IPython.display, "display", lambda obj, **kw: out.append(obj))
    return out


@pytest.mark.parametrize("fast", ["1", "0"])
@pytest.mark.parametrize("in_book", [True, False])
def test_mode_banner_says_whether_the_page_ran_in_fast_mode(shown, monkeypatch, fast, in_book):
    monkeypatch.setenv("ESHPC_FAST", fast)
    if in_book:
        monkeypatch.setenv("ESHPC_BOOK_BUILD", "1")
    else:
        monkeypatch.delenv("ESHPC_BOOK_BUILD", raising=False)
    mode_banner()
    assert len(shown) == 1
    text = shown[0].data
    if fast == "1":
        assert "FAST mode" in text and "ESHPC_FAST=1" in text and "make book" in text
        assert "Full run" not in text
    else:
        assert "Full run" in text and "not in FAST mode" in text and "ESHPC_FAST=1" not in text
    if in_book:  # a MyST admonition, its class by the mode
        assert text.startswith("```{admonition}") and text.rstrip().endswith("```")
        assert (":class: warning" if fast == "1" else ":class: tip") in text
    else:  # a downloaded notebook renders plain Markdown only
        assert text.startswith("> **") and "{admonition}" not in text


def test_animation_path_and_bundle(tmp_path, monkeypatch):
    monkeypatch.setenv("ESHPC_STATIC_DIR", str(tmp_path / "static"))
    assert animation_path("drop.html") == tmp_path / "static" / "anim" / "drop.html"
    for bad in ("drop.htm", "sub/drop.html", "..\\drop.html"):
        with pytest.raises(ValueError, match="plain file name"):
            animation_path(bad)
    page = tmp_path / "drop.html"
    page.write_text('<html>"x" & y</html>')
    monkeypatch.delenv("ESHPC_BOOK_URL", raising=False)
    monkeypatch.setenv("ESHPC_BOOK_BUILD", "1")
    b = animation_bundle(page, height=300, title="Drop")
    assert 'src="../_static/anim/drop.html"' in b["text/html"] and 'height="300"' in b["text/html"]
    assert "_static/anim/drop.html" in b["text/markdown"] and "Still frame" not in b["text/markdown"]
    monkeypatch.delenv("ESHPC_BOOK_BUILD")
    monkeypatch.setenv("ESHPC_BOOK_URL", "https://example.org/book/")
    page.with_suffix(".png").write_bytes(b"png")
    b = animation_bundle(page, title="Drop")
    assert 'srcdoc="&lt;html&gt;&quot;x&quot; &amp; y&lt;/html&gt;"' in b["text/html"]  # inlined, escaped
    assert "(https://example.org/book/_static/anim/drop.html)" in b["text/markdown"]
    assert b["text/markdown"].startswith("![Still frame: Drop]")
    with pytest.raises(FileNotFoundError):
        animation_bundle(tmp_path / "missing.html")


def test_documented_at_names_the_defining_module():
    assert documented_at("eshpc", "Plant") == "eshpc.sim.plant.Plant"
    assert documented_at("eshpc.sim.plant", "Plant") == "eshpc.sim.plant.Plant"
    assert documented_at("eshpc", "simulate") == "eshpc.sim.runner.simulate"
    assert documented_at("eshpc", "NX") == "eshpc.state.NX"  # data: the submodule that lists it
    assert documented_at("eshpc.state", "NX") == "eshpc.state.NX"


def test_documented_at_for_data_of_a_package(tmp_path, monkeypatch):
    """A throw-away package: data re-exported from a submodule that lists it in ``__all__`` is
    documented there; data no submodule lists cannot be placed."""
    pkg = tmp_path / "fakepkg_docat"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("from fakepkg_docat.listed import LIMIT\nfrom fakepkg_docat.unlisted import SPEED\n"
                                     "__all__ = ['LIMIT', 'SPEED']\n")
    (pkg / "listed.py").write_text("LIMIT = (1.5, 2.5)\n__all__ = ['LIMIT']\n")
    (pkg / "unlisted.py").write_text("SPEED = [3.0]\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        assert documented_at("fakepkg_docat", "LIMIT") == "fakepkg_docat.listed.LIMIT"
        with pytest.raises(LookupError, match="SPEED"):
            documented_at("fakepkg_docat", "SPEED")
    finally:
        for name in [m for m in sys.modules if m.startswith("fakepkg_docat")]:
            del sys.modules[name]


def test_study_store_is_kept_only_in_a_book_build_or_where_asked(tmp_path, monkeypatch):
    from eshpc.viz.notebook import study_store

    monkeypatch.delenv("ESHPC_STUDY_STORE", raising=False)
    monkeypatch.delenv("ESHPC_BOOK_BUILD", raising=False)
    assert study_store("table1") is None  # a reader's notebook computes everything
    monkeypatch.setenv("ESHPC_BOOK_BUILD", "1")
    assert study_store("table1").directory.parts[-3:] == ("_build", ".eshpc-trials", "table1")
    monkeypatch.setenv("ESHPC_STUDY_STORE", str(tmp_path))
    assert study_store("limit-map").directory == tmp_path / "limit-map"


def test_sci_writes_powers_of_ten_as_a_reader_does():
    from eshpc.viz.notebook import sci

    assert sci(5.2e-9) == "5 × 10⁻⁹"
    assert sci(1234.5, 2) == "1.2 × 10³"
    assert sci(-2.5e-3, 2) == "-2.5 × 10⁻³"
    assert sci(0.0) == "0" and sci(float("nan")) == "nan"
    assert sci(1e-9) == "10⁻⁹" and sci(-1e3) == "-10³" and sci(1.04e-9, 2) == "1.0 × 10⁻⁹"
