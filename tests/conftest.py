import numpy as np
import pytest

from sos_safety.scenarios import named_shapes


@pytest.fixture(params=list(named_shapes()))
def shape_name(request):
    return request.param


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
