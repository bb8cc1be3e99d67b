"""Suite-wide set-up."""

import pytest

from fastslam.core.warmup import warm_up


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels():
    """Compile the numba kernels once, before any test: timed tests then time the filter, not
    the compiler, and the service processes that tests start load the kernels from the cache."""
    warm_up()
