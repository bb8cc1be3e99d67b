"""Suite-wide set-up."""

import os

# Every message encoded in the tests, here and in the service processes they start (which
# inherit the environment), is decoded again by its sender: nothing invalid leaves
# (fastslam.net.wire.CHECK_ENCODED). Set before the project is imported.
os.environ["FASTSLAM_WIRE_CHECK"] = "1"

import pytest

from fastslam.core.warmup import warm_up


def pytest_configure(config):
    """Compile the numba kernels once, in the process that starts the test processes
    (pytest-xdist's controller, or the only one), before any of them: they then load the
    kernels from the cache instead of compiling them at once, each for itself."""
    if not hasattr(config, "workerinput"):
        warm_up()


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels():
    """The kernels loaded in each test process before any test: timed tests then time the
    filter, not the loading, and the service processes that tests start load the kernels
    from the cache."""
    warm_up()
