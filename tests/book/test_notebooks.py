"""Every notebook page, as the book offers it for download (``.ipynb`` generated from the MyST
source by ``tools/ipynb_download.py``; ``test_book.py`` checks the built downloads are these),
runs top to bottom in a plain kernel outside the book: another directory, no book-build
variables, FAST mode, the session's study store (shared with the book build). Independent of the book build, so ``pytest -n`` runs it beside it."""

import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from tests.helpers import ROOT
from tools import check_book, ipynb_download, kernels, page_times

pytestmark = pytest.mark.slow



def _execute(name: str, nb, workdir: Path, env: dict) -> str | None:
    """Run a notebook in a fresh kernel; None if it ran, else the error."""
    from nbclient import NotebookClient
    from nbclient.exceptions import CellExecutionError

    import copy

    try:
        kernels.run_with_start_retry(  # a kernel that never answered ran no cell: started again once
            lambda: NotebookClient(copy.deepcopy(nb), timeout=900, kernel_name="python3",
                                   kernel_manager_class=kernels.IpcKernelManager,
                                   resources={"metadata": {"path": str(workdir)}}).execute(env=env))
    except CellExecutionError as exc:
        return f"{name}: {str(exc)[-1500:]}"
    return None


def test_downloaded_notebooks_run_in_a_fresh_kernel(tmp_path, fresh_compile_cache, fresh_study_store):
    pages = [p for p in check_book.toc_files(ROOT / "_toc.yml") if check_book.is_notebook(p)]
    assert len(pages) >= 12
    # no ESHPC_* from the caller (no book build); the session's fresh compile cache and study
    # store, which the book build (in another worker) fills too: a study flight either run has
    # finished is read back by the other instead of flown again (the store's keys hold the code's
    # hash, so it is the same flight), every cell still runs here
    env = {k: v for k, v in os.environ.items() if not k.startswith("ESHPC_")}
    env.update(ESHPC_FAST="1", ESHPC_CACHE=str(fresh_compile_cache), ESHPC_STUDY_STORE=str(fresh_study_store))
    jobs = []
    for page in pages:
        nb = ipynb_download.notebook_from_myst(ROOT / f"{page}.md")
        assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code")
        work = tmp_path / Path(page).name / "book"  # pages that save under ../ stay inside tmp_path
        work.mkdir(parents=True)
        jobs.append((f"{Path(page).name}.ipynb", nb, work))
    # shortest first, the two sweep pages last: the book build (another worker, same session)
    # executes the longest pages first, so by the time they come here their flights are in the
    # shared store and are read back, not flown a second time at the same moment
    fast = page_times.load().get("FAST", {}).get("pages", {})
    sweeps = ("robustness.ipynb", "simulation_study.ipynb")
    jobs.sort(key=lambda j: (j[0] in sweeps, fast.get(f"book/{j[0].removesuffix('.ipynb')}", 0.0)))
    assert {j[0] for j in jobs[-2:]} == set(sweeps), [j[0] for j in jobs]
    with ThreadPoolExecutor(max_workers=2) as pool:
        errors = [e for e in pool.map(lambda job: _execute(*job, env), jobs) if e]
    assert not errors, "\n\n".join(errors)
