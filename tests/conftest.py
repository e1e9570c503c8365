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
