"""The book's execution cache (``tools/book_cache.py`` + MyST-NB's cache mode), on a one-page
book built with the real jupyter-book: a prose edit re-executes nothing, a changed package (or
mode) re-executes, and MyST-NB's cache alone would have shown the stale result."""

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from tools import book_cache

pytestmark = pytest.mark.slow


PAGE = """\
---
jupytext:
  text_representation:
    format_name: myst
kernelspec:
  display_name: Python 3
  language: python
  name: python3
---
# A page

{prose}

```{{code-cell}} ipython3
import minipkg
open("runs.log", "a").write("ran\\n")
print("package value", minipkg.VALUE)
```
"""


@pytest.fixture
def book(tmp_path, monkeypatch):
    root = tmp_path / "book-root"
    (root / "book" / "_static" / "anim").mkdir(parents=True)
    (root / "book" / "_static" / "anim" / "scene.html").write_text("<html></html>")
    (root / "_config.yml").write_text(textwrap.dedent("""\
        title: cache test
        only_build_toc_files: true
        exclude_patterns: ["_build/*"]
        execute:
          execute_notebooks: cache
          timeout: 120
          raise_on_error: true
        """))
    (root / "_toc.yml").write_text("format: jb-book\nroot: book/page\n")
    pkg = root / "book" / "minipkg.py"
    # the package the page imports stands in for eshpc: its hash is the key's "package"
    import hashlib
    import eshpc.study.trial_store as ts
    monkeypatch.setattr(ts, "code_hash", lambda: hashlib.sha256(pkg.read_bytes()).hexdigest())
    monkeypatch.delenv("ESHPC_FAST", raising=False)
    return root


def _write(root: Path, prose: str, value: int) -> None:
    (root / "book" / "page.md").write_text(PAGE.format(prose=prose))
    (root / "book" / "minipkg.py").write_text(f"VALUE = {value}\n")


def _build(root: Path, *, refresh: bool = True) -> tuple[str, str]:
    msg = book_cache.refresh(root / "_build", root)[1] if refresh else ""
    jb = Path(sys.executable).parent / "jupyter-book"
    proc = subprocess.run([str(jb), "build", str(root), "--all", "-W"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return msg, (root / "_build" / "html" / "book" / "page.html").read_text()


def _runs(root: Path) -> int:
    return len((root / "book" / "runs.log").read_text().splitlines())


def test_prose_edits_reuse_outputs_and_package_changes_recompute(book, monkeypatch):
    _write(book, "First wording.", 1)
    msg, html = _build(book)
    assert "emptied (no cache yet)" in msg and "package value 1" in html and _runs(book) == 1

    _write(book, "Second wording, prose only.", 1)
    msg, html = _build(book)
    assert "kept" in msg and "Second wording" in html and "package value 1" in html
    assert _runs(book) == 1  # rendered from the cache: not executed

    _write(book, "Second wording, prose only.", 2)  # the package changed, the page did not
    _, html = _build(book, refresh=False)
    assert "package value 1" in html and _runs(book) == 1  # MyST-NB's cache alone: stale
    msg, html = _build(book)
    assert "emptied" in msg and "package" in msg
    assert "package value 2" in html and _runs(book) == 2

    monkeypatch.setenv("ESHPC_FAST", "1")  # another mode: other numbers
    msg, _ = _build(book)
    assert "emptied" in msg and "mode" in msg and _runs(book) == 3


def test_missing_animations_or_a_damaged_key_empty_the_cache(book):
    _write(book, "Words.", 1)
    _build(book)
    kept, _ = book_cache.refresh(book / "_build", book)
    assert kept
    (book / "_build" / ".jupyter_cache" / book_cache.KEY_FILE).write_text("{not json")
    kept, msg = book_cache.refresh(book / "_build", book)
    assert not kept and "no readable key" in msg
    for f in (book / "book" / "_static" / "anim").iterdir():
        f.unlink()
    kept, msg = book_cache.refresh(book / "_build", book)
    assert not kept and "animations" in msg


def test_a_file_one_page_reads_re_executes_that_page_only(book, monkeypatch):
    """``PAGE_INPUTS``: when a file a single page reads changes, that page's cached execution is
    removed and it runs again; the other pages stay cached."""
    reader = PAGE.format(prose="Reads a file.").replace(
        'print("package value", minipkg.VALUE)', 'print("data says", open("data.txt").read())')
    reader = reader.replace('open("runs.log", "a")', 'open("reader.log", "a")')
    (root := book).joinpath("book", "reader.md").write_text(reader)
    (root / "_toc.yml").write_text("format: jb-book\nroot: book/page\nchapters:\n- file: book/reader\n")
    (root / "book" / "data.txt").write_text("first")
    monkeypatch.setattr(book_cache, "PAGE_INPUTS", {"book/reader": ("book/data.txt",)})
    _write(root, "Words.", 1)
    _build(root)
    reader_html = root / "_build" / "html" / "book" / "reader.html"
    assert "data says first" in reader_html.read_text() and _runs(root) == 1
    (root / "book" / "data.txt").write_text("second")
    msg, _ = _build(root)
    assert "kept" in msg and "book/reader executes again" in msg
    assert "data says second" in reader_html.read_text()
    assert _runs(root) == 1 and len((root / "book" / "reader.log").read_text().splitlines()) == 2


def test_a_failing_cell_fails_the_cached_build_and_is_not_kept(book):
    """Cache mode keeps the strict build: a raising cell fails it (raise_on_error), and the failed
    execution is not cached, so the next build runs the page again."""
    _write(book, "Words.", 1)
    page = book / "book" / "page.md"
    page.write_text(page.read_text() + '\n```{code-cell} ipython3\nraise RuntimeError("boom")\n```\n')
    book_cache.refresh(book / "_build", book)
    jb = Path(sys.executable).parent / "jupyter-book"
    for _ in range(2):
        proc = subprocess.run([str(jb), "build", str(book), "--all", "-W"], capture_output=True, text=True,
                              timeout=600)
        assert proc.returncode != 0 and "CellExecutionError" in proc.stdout + proc.stderr
    assert _runs(book) == 2
