import numpy as np
import pytest

from boomd.model import default_model
from vcan_support import pytest_collection_modifyitems, vcan_bus, vcan_channel  # noqa: F401 (the vcan marker)


@pytest.fixture(scope="session")
def model():
    return default_model()


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


def random_postures(model, rng, n):
    return rng.uniform(model.q_min, model.q_max, (n, model.n_joints))
