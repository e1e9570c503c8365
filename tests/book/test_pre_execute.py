"""``tools/pre_execute.py``: pages executed several at a time into MyST-NB's cache, so that the
real jupyter-book build that follows executes none of them and renders their outputs; a page
that reads another's output starts after it; a failing page is reported and not cached."""

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from tests.helpers import load_tool

pytestmark = pytest.mark.slow

pre_execute = load_tool("pre_execute")

HEAD = """\
---
jupytext:
  text_representation:
    format_name: myst
kernelspec:
  display_name: Python 3
  language: python
  name: python3
---
# {title}

```{{code-cell}} ipython3
{code}
```
"""

WRITER = """\
import time
time.sleep(1.5)  # the reader, started at once, would find no file
open("shared.txt", "w").write("42")
open("runs.log", "a").write("writer\\n")
print("writer done")"""
READER = """\
open("runs.log", "a").write("reader\\n")
print("reader sees", open("shared.txt").read())"""
OTHER = """\
open("runs.log", "a").write("other\\n")
print("other value", 7 * 6)"""


@pytest.fixture
def book(tmp_path, monkeypatch):
    root = tmp_path / "book-root"
    (root / "book").mkdir(parents=True)
    (root / "_config.yml").write_text(textwrap.dedent("""\
        title: pre-execute test
        only_build_toc_files: true
        exclude_patterns: ["_build/*"]
        execute:
          execute_notebooks: cache
          timeout: 120
          raise_on_error: true
        """))
    (root / "_toc.yml").write_text("format: jb-book\nroot: book/reader\nchapters:\n  - file: book/other\n"
                                   "  - file: book/writer\n")
    for name, code in (("writer", WRITER), ("reader", READER), ("other", OTHER)):
        (root / "book" / f"{name}.md").write_text(HEAD.format(title=name, code=code))
    monkeypatch.setattr(pre_execute, "DEPENDS", {"book/reader": ("book/writer",)})
    return root


def _runs(root):
    return (root / "book" / "runs.log").read_text().splitlines()


def test_pages_run_together_into_the_cache_and_the_build_executes_none(book):
    failed = pre_execute.run(book / "_build", 2, book, log=lambda m: None)
    assert failed == []
    runs = _runs(book)
    assert sorted(runs) == ["other", "reader", "writer"] and runs.index("writer") < runs.index("reader")
    jb = Path(sys.executable).parent / "jupyter-book"
    proc = subprocess.run([str(jb), "build", str(book), "--all", "-W"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert len(_runs(book)) == 3  # the build executed nothing: every page came from the cache
    html = book / "_build" / "html" / "book"
    assert "reader sees 42" in (html / "reader.html").read_text()
    assert "other value 42" in (html / "other.html").read_text()
    assert pre_execute.pending(__import__("jupyter_cache").get_cache(str(book / "_build" / ".jupyter_cache")),
                               book) == []


def test_a_failing_page_is_reported_not_cached_and_its_readers_not_run(book, monkeypatch):
    (book / "book" / "writer.md").write_text(HEAD.format(title="writer", code="raise RuntimeError('broken page')"))
    logs = []
    failed = pre_execute.run(book / "_build", 2, book, log=logs.append)
    assert sorted(failed) == ["book/reader", "book/writer"]
    assert any("broken page" in m for m in logs)
    assert _runs(book) == ["other"]
    from jupyter_cache import get_cache
    assert pre_execute.pending(get_cache(str(book / "_build" / ".jupyter_cache")), book) == ["book/reader", "book/writer"]
    monkeypatch.setattr(pre_execute, "ROOT", book)  # the command line runs the book it lives in
    assert pre_execute.main([str(book / "_build"), "--jobs", "2"]) == 1
