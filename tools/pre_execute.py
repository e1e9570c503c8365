r"""Execute the book's notebook pages several at a time into MyST-NB's execution cache, so that
the ``jupyter-book build`` that follows only renders them.

Why. Jupyter Book 1.x executes one page after another. Most pages run in one process on one
core; the long studies (*Simulation study*, *Robustness*) fly on every core. Executed one at a
time, the single-process pages leave the other cores idle for minutes. Here every page that the
cache does not hold yet runs in its own kernel, ``--jobs`` of them at once (default: the number
of cores), longest first (by the last measured page times, ``book/_static/page_times.json``),
and each is stored in the cache exactly as MyST-NB stores a page it executes itself
(``myst_nb.core.execute.cache``: the notebook read from its MyST source, executed in its own
folder with ``single_nb_execution``, kept with its execution time). The build then finds every
page in the cache. The numbers do not depend on the order: pages are seeded, and the one page
that reads another's output (*Using eshpc* loads the Table I that *Simulation study* saves,
``DEPENDS``) starts only after that page has finished.

A page that fails is not stored; its error is printed and the script exits 1 after the other
pages have run (``make book`` stops there; the same page would fail the build).

Usage, after ``tools/book_cache.py`` (``make book`` runs both)::

    python -m tools.pre_execute _build [--jobs N]

Each page's recorded time is its wall time while sharing the machine with the others, so a
page's time can be longer than when it runs alone; the build's wall time is shorter. So that
nobody reads the sum of such times as the build's duration, the run is logged in
``<build>/pre_execute.json`` (``RUN_LOG``: pages at once, each page's start and end, the wall
time of the whole run), which ``tools/page_times.py`` records beside the page times.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from pathlib import Path

from tools.check_book import is_notebook, toc_files
from tools.kernels import IpcKernelManager, run_with_start_retry
from tools.page_times import RUN_LOG, RUN_LOG_FORMAT  # the log's reader owns its name and format

ROOT = Path(__file__).resolve().parent.parent

#: page -> pages whose output it reads while it executes (it starts after they finished)
DEPENDS = {"book/using_eshpc": ("book/simulation_study",),
           # flies every experiment with the store: after the pages that fly them first, so it reads them
           "book/rounding": ("book/simulation_study", "book/robot_experiments")}
#: how MyST-NB names the reader of a MyST Markdown notebook in its cache records
READ_DATA = {"type": "plugin", "name": "myst_nb_md"}


def execution_settings(root: Path = ROOT) -> dict:
    """The ``execute`` section of ``_config.yml`` (timeout, allow_errors)."""
    import yaml

    cfg = yaml.safe_load((root / "_config.yml").read_text(encoding="utf-8")) or {}
    ex = cfg.get("execute", {}) or {}
    return {"timeout": int(ex.get("timeout", 30)), "allow_errors": bool(ex.get("allow_errors", False))}


def read_page(src: Path):
    """The notebook of a MyST page, read as MyST-NB reads it for the cache (code cells match)."""
    from myst_nb.core.read import read_myst_markdown_notebook

    return read_myst_markdown_notebook(src.read_text(encoding="utf-8"), path=str(src))


def expected_seconds(root: Path = ROOT) -> dict[str, float]:
    """The last measured execution time of each page in the current mode (0 when unknown)."""
    from eshpc.runmode import fast_mode

    mode = "FAST" if fast_mode() else "full"
    try:
        doc = json.loads((root / "book" / "_static" / "page_times.json").read_text(encoding="utf-8"))
        return {k: float(v) for k, v in doc.get(mode, {}).get("pages", {}).items()}
    except (OSError, ValueError, AttributeError):
        return {}


def pending(cache, root: Path = ROOT) -> list[str]:
    """The notebook pages of the table of contents that the cache does not hold."""
    out = []
    for page in toc_files(root / "_toc.yml"):
        if not is_notebook(page, root):
            continue
        try:
            cache.match_cache_notebook(read_page(root / f"{page}.md"))
        except KeyError:
            out.append(page)
    return out


def _execute(page: str, root: Path, settings: dict):
    from jupyter_cache.executors.utils import single_nb_execution

    src = root / f"{page}.md"

    def execute():
        nb = read_page(src)
        # Unix-socket kernels (tools/kernels.py): kernels started at once, here and in another
        # process, are never handed the same free TCP port
        return nb, single_nb_execution(nb, cwd=str(src.parent), timeout=settings["timeout"],
                                       allow_errors=settings["allow_errors"], meta_override=True,
                                       kernel_manager_class=IpcKernelManager)

    nb, result = run_with_start_retry(execute)
    return src, nb, result


def run(build: Path, jobs: int, root: Path = ROOT, log=print) -> list[str]:
    """Execute and cache every pending page, ``jobs`` at a time; returns the pages that failed."""
    from jupyter_cache import get_cache
    from jupyter_cache.base import CacheBundleIn

    cache = get_cache(str(Path(build) / ".jupyter_cache"))
    todo = pending(cache, root)
    if not todo:
        log("pre-execute: every page is in the execution cache")
        return []
    cost = expected_seconds(root)
    todo.sort(key=lambda p: -cost.get(p, 0.0))
    settings = execution_settings(root)
    log(f"pre-execute: {len(todo)} pages, {jobs} at a time: {', '.join(Path(p).name for p in todo)}")
    failed, running = [], {}
    start = time.perf_counter()
    started = {}  # page -> seconds after start
    timeline = {}  # page -> {"start_s", "end_s", "seconds"} of the pages that ran and were cached
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        while todo or running:
            for page in list(todo):
                if len(running) >= jobs:
                    break
                deps = DEPENDS.get(page, ())
                if any(d in failed for d in deps):
                    todo.remove(page)
                    failed.append(page)
                    log(f"pre-execute: {page} not run: a page it reads failed")
                elif not any(d in todo or d in running.values() for d in deps):
                    todo.remove(page)
                    started[page] = time.perf_counter() - start
                    running[pool.submit(_execute, page, root, settings)] = page
            if not running:
                if todo:  # cannot happen with an acyclic DEPENDS
                    raise RuntimeError(f"pre-execute: cannot order {todo} (DEPENDS has a cycle)")
                break
            finished, _ = wait(running, return_when=FIRST_COMPLETED)
            for fut in finished:
                page = running.pop(fut)
                src, nb, result = fut.result()
                if result.err is not None:
                    failed.append(page)
                    log(f"pre-execute: {page} failed after {result.time:.0f} s:\n{(result.exc_string or '')[-3000:]}")
                    continue
                # the cache's database is written from this thread only
                stage = cache.add_nb_to_project(str(src), read_data=READ_DATA)
                cache.cache_notebook_bundle(CacheBundleIn(nb, stage.uri, data={"execution_seconds": result.time}),
                                            check_validity=False, overwrite=True)
                elapsed = time.perf_counter() - start
                timeline[page] = {"start_s": round(started[page], 1), "end_s": round(elapsed, 1),
                                  "seconds": round(float(result.time), 1)}
                log(f"pre-execute: {page} {result.time:.0f} s ({elapsed:.0f} s elapsed)")
    write_run_log(Path(build), jobs, timeline, time.perf_counter() - start, failed)
    return failed


def write_run_log(build: Path, jobs: int, pages: dict, wall_s: float, failed: list) -> Path:
    """``<build>/pre_execute.json`` (atomically): how many pages ran at once, each cached page's
    start, end and execution time [s], the run's wall time and the pages that failed."""
    from eshpc.atomic import write_text

    doc = {"format": RUN_LOG_FORMAT, "jobs": int(jobs), "wall_s": round(float(wall_s), 1),
           "finished": time.strftime("%Y-%m-%d %H:%M"), "pages": pages, "failed": list(failed)}
    build.mkdir(parents=True, exist_ok=True)
    return write_text(build / RUN_LOG, json.dumps(doc, indent=1, sort_keys=True) + "\n")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("build", type=Path, help="the build directory (make book: _build)")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                    help="pages executed at once (default: the number of cores)")
    args = ap.parse_args(argv)
    if args.jobs < 1:
        ap.error(f"--jobs must be at least 1, got {args.jobs}")
    if args.build.exists() and not args.build.is_dir():
        ap.error(f"{args.build} is not a directory")
    failed = run(args.build, args.jobs, root=ROOT, log=lambda m: print(m, flush=True))
    if failed:
        print(f"pre-execute: error: {len(failed)} page(s) failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
