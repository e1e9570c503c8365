import pytest

import eshpc
from eshpc.reference.flatness import flat_reference


@pytest.fixture(scope="module")
def ref(params):
    return flat_reference(params, eshpc.Lissajous(peak_speed=2.4, duration=6.0))
