import matplotlib

matplotlib.use("Agg")  # tests draw off-screen (the book's kernels never force a backend)

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from eshpc import SystemParams  # noqa: E402


@pytest.fixture(scope="session")
def params():
    return SystemParams()


@pytest.fixture
def rng():
    return np.random.default_rng(20250411)


@pytest.fixture(scope="session")
def pushes():
    """The line-with-pushes experiment (ideal state, ES-HPC-MPC only), flown once for the
    experiment's checks (tests/study) and its figure's (tests/viz)."""
    from eshpc.study.experiments import line_with_pushes

    return line_with_pushes(state="ideal", controllers=("es-hpc-mpc",))


@pytest.fixture(scope="session")
def fresh_compile_cache(tmp_path_factory):
    """A compiled-function cache that is empty when the session starts (as on a fresh machine),
    shared by the book build and the downloaded-notebook run: with ``pytest -n`` they run in
    different workers, and the cache's file locks let whichever needs a library first compile it
    while the other waits and loads it."""
    import os

    base = tmp_path_factory.getbasetemp()
    root = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base  # all workers' parent
    d = root / "eshpc-fresh-cache"
    d.mkdir(mode=0o700, exist_ok=True)
    return d


@pytest.fixture(scope="session", autouse=True)
def session_compile_cache(fresh_compile_cache):
    """Every test of the session compiles into, and loads from, the session's fresh cache (tests of
    the cache itself set their own): the library a test compiles is the one the book build
    loads, and the other way round, so a session compiles each library once, from an empty
    cache, instead of once for ``~/.cache/eshpc`` and again for the book."""
    import os

    old = os.environ.get("ESHPC_CACHE")
    os.environ["ESHPC_CACHE"] = str(fresh_compile_cache)
    yield fresh_compile_cache
    if old is None:
        os.environ.pop("ESHPC_CACHE", None)
    else:
        os.environ["ESHPC_CACHE"] = old


@pytest.fixture(scope="session")
def fresh_study_store(tmp_path_factory):
    """A store of finished study flights (``ESHPC_STUDY_STORE``) that is empty when the session
    starts, shared by the FAST book build and the downloaded-notebook run like the compiled-function
    cache: a study flight (Table I, variants, ladder, limit map, long flights) is flown by whichever
    run needs it first and read back by the other, as a reader's second run reads it, so the
    suite does not fly the same FAST studies twice. Both runs still execute every cell."""
    import os

    base = tmp_path_factory.getbasetemp()
    root = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base
    d = root / "eshpc-fresh-study-store"
    d.mkdir(mode=0o700, exist_ok=True)
    return d
