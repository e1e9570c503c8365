"""The FAST book, built once per session for the tests of the built book (``test_book.py``) and
the downloaded-notebook run (``test_notebooks.py``), which share its xdist group: with ``pytest -n``
they run on the worker that built it, after the build."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.helpers import ROOT

BUILD = ROOT / "_build" / "test-book"
HTML = BUILD / "_build" / "html"


@pytest.fixture(scope="session")
def book_cache(fresh_compile_cache) -> Path:
    """The compiled-function cache of this session's book build (empty at its start, as on a
    fresh machine; shared with the downloaded-notebook run)."""
    return fresh_compile_cache


@pytest.fixture(scope="session")
def built_book(book_cache, fresh_study_store):
    """Build the whole book once per session, in FAST mode, strictly (-W), with an empty
    compiled-function cache and study store, as on a fresh machine (both shared with the
    downloaded-notebook run, conftest). The same three steps as ``make book``: the cache check,
    the pages executed several at a time, longest first (``tools/pre_execute.py``), then the
    build, which finds every page executed."""
    env = dict(os.environ, ESHPC_FAST="1", ESHPC_BOOK_BUILD="1", ESHPC_CACHE=str(book_cache),
               ESHPC_STUDY_STORE=str(fresh_study_store))
    if BUILD.exists():
        shutil.rmtree(BUILD)
    jb = Path(sys.executable).parent / "jupyter-book"
    steps = [[sys.executable, str(ROOT / "tools" / "book_cache.py"), str(BUILD / "_build")],
             [sys.executable, str(ROOT / "tools" / "pre_execute.py"), str(BUILD / "_build")],
             [str(jb), "build", str(ROOT), "--all", "-W", "--keep-going", "--path-output", str(BUILD)]]
    for cmd in steps:
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=3000)
        log = proc.stdout + proc.stderr
        assert proc.returncode == 0, f"book build failed in {Path(cmd[1 if cmd[0] == sys.executable else 0]).name}:\n" + log[-6000:]
    return HTML
