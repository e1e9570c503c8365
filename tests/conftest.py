import numpy as np
import pytest

from eshpc import SystemParams


@pytest.fixture(scope="session")
def params():
    return SystemParams()


@pytest.fixture
def rng():
    return np.random.default_rng(20250411)


def random_unit(rng, n=3):
    v = rng.normal(size=n)
    return v / np.linalg.norm(v)
