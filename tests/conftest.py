import numpy as np
import pytest

from estimators.measurements import Motion, Ranges


def subset(obj, index):
    """The vehicles ``index`` of a batched Motion or Ranges."""
    if isinstance(obj, Motion):
        return Motion(obj.displacement[index], obj.covariance[index])
    return Ranges(*(getattr(obj, f)[index] for f in ("range", "sigma", "anchor", "depth_difference", "offset", "mask")))


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
