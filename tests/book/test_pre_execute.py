"""``tools/pre_execute.py``: pages executed several at a time into MyST-NB's cache, so that the
real jupyter-book build that follows executes none of them and renders their outputs; a page
that reads another's output starts after it; a failing page is reported and not cached."""

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from tools import page_times, pre_execute

pytestmark = pytest.mark.slow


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
    with (root / "book" / "other.md").open("a") as fh:  # a mode banner, as the book's pages show
        fh.write("\n```{admonition} FAST mode\nshort runs\n```\n")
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
    # the run's log: two at a time, the reader started after the writer ended, and the page
    # times read from the build carry that (their sum is not the build's duration)
    log = json.loads((book / "_build" / pre_execute.RUN_LOG).read_text())
    assert log["jobs"] == 2 and log["failed"] == [] and set(log["pages"]) == {"book/reader", "book/writer", "book/other"}
    assert log["pages"]["book/reader"]["start_s"] >= log["pages"]["book/writer"]["end_s"] - 0.15
    assert log["wall_s"] >= max(p["end_s"] for p in log["pages"].values())
    measured = page_times.measure(book / "_build")["FAST"]
    assert set(measured["pages"]) == set(log["pages"])
    assert measured["jobs"] == 2 and measured["wall"] == log["wall_s"]
    assert measured["total"] > 0


def test_a_failing_page_is_reported_not_cached_and_its_readers_not_run(book, monkeypatch):
    (book / "book" / "writer.md").write_text(HEAD.format(title="writer", code="raise RuntimeError('broken page')"))
    logs = []
    failed = pre_execute.run(book / "_build", 2, book, log=logs.append)
    assert sorted(failed) == ["book/reader", "book/writer"]
    assert any("broken page" in m for m in logs)
    log = json.loads((book / "_build" / pre_execute.RUN_LOG).read_text())
    assert sorted(log["failed"]) == ["book/reader", "book/writer"] and list(log["pages"]) == ["book/other"]
    assert _runs(book) == ["other"]
    from jupyter_cache import get_cache
    assert pre_execute.pending(get_cache(str(book / "_build" / ".jupyter_cache")), book) == ["book/reader", "book/writer"]
    monkeypatch.setattr(pre_execute, "ROOT", book)  # the command line runs the book it lives in
    assert pre_execute.main([str(book / "_build"), "--jobs", "2"]) == 1


def test_page_times_say_one_at_a_time_unless_one_logged_run_made_exactly_these_times():
    """The pages' times are marked as run N at a time only when the log covers the same pages
    with the same times: a rebuild that re-executed some pages, or a log of another run, is not
    taken for the run that produced the recorded times."""
    pages = {"book/a": 10.0, "book/b": 5.0}
    log = {"jobs": 2, "wall_s": 11.0, "pages": {"book/a": {"seconds": 10.0}, "book/b": {"seconds": 5.0}}}
    assert page_times._parallel_run(log, pages) == (2, 11.0)
    assert page_times._parallel_run(None, pages) == (None, None)
    assert page_times._parallel_run({**log, "pages": {"book/a": {"seconds": 10.0}}}, pages) == (None, None)
    assert page_times._parallel_run({**log, "pages": {"book/a": {"seconds": 10.0}, "book/b": {"seconds": 7.0}}},
                                    pages) == (None, None)
    assert page_times._parallel_run({"jobs": "x", "wall_s": 1, "pages": log["pages"]}, pages) == (None, None)


def test_pages_run_in_unix_socket_kernels(tmp_path):
    """Kernels started at once (here and in another process) were once handed the same free TCP
    port, and one died before it answered: the pages now run in kernels that listen on Unix
    sockets (``tools/kernels.py``), which the page itself can see in its connection file."""
    code = textwrap.dedent("""\
        import json, os
        from ipykernel import get_connection_file
        info = json.load(open(get_connection_file()))
        assert info["transport"] == "ipc", info["transport"]
        print("sockets in", os.path.dirname(info["ip"]))""")
    (tmp_path / "p.md").write_text(HEAD.format(title="p", code=code))
    src, nb, result = pre_execute._execute("p", tmp_path, {"timeout": 60, "allow_errors": False})
    assert result.err is None, result.exc_string
    out = next(c for c in nb.cells if c.cell_type == "code").outputs[0]["text"]
    assert out.startswith("sockets in") and "eshpc-kernels-" in out


def test_a_kernel_that_never_answers_is_started_again_once(tmp_path, monkeypatch):
    """A kernel that died or stayed silent before it answered ran no cell: the page runs again in
    a new kernel, once; any other error (a kernel that died in a cell, say) is not retried."""
    import jupyter_cache.executors.utils as utils
    from nbclient.exceptions import DeadKernelError

    (tmp_path / "p.md").write_text(HEAD.format(title="p", code="x = 1"))
    calls = []

    def flaky(nb, **kw):
        calls.append(kw["kernel_manager_class"])
        if len(calls) == 1:
            raise RuntimeError("Kernel didn't respond in 60 seconds")
        return "ran"

    monkeypatch.setattr(utils, "single_nb_execution", flaky)
    src, nb, result = pre_execute._execute("p", tmp_path, {"timeout": 10, "allow_errors": False})
    assert result == "ran" and len(calls) == 2 and src == tmp_path / "p.md"
    assert all(c.__name__ == "IpcKernelManager" for c in calls)

    def never(nb, **kw):
        calls.append(kw)
        raise RuntimeError("Kernel died before replying to kernel_info")

    monkeypatch.setattr(utils, "single_nb_execution", never)
    with pytest.raises(RuntimeError, match="before replying"):
        pre_execute._execute("p", tmp_path, {"timeout": 10, "allow_errors": False})
    assert len(calls) == 4  # two attempts, then the error

    def dead(nb, **kw):
        calls.append(kw)
        raise DeadKernelError("Kernel died")

    monkeypatch.setattr(utils, "single_nb_execution", dead)
    with pytest.raises(DeadKernelError):
        pre_execute._execute("p", tmp_path, {"timeout": 10, "allow_errors": False})
    assert len(calls) == 5
