"""fastslam.apps.memory: with the allocator told to keep freed memory, a frame's pattern of
MB-sized buffers stops faulting its pages in again (counted by the kernel, in a fresh process
each way, since the setting lasts for the process)."""

from __future__ import annotations

import platform
import subprocess
import sys

import pytest

# Buffers of 2-6 MB whose lifetimes overlap, freed in another order than allocated: a job,
# its slices and the results of a frame at P = 10,000 are of these sizes.
FRAMES = """
import resource, sys
import numpy as np
from fastslam.apps.memory import keep_freed_memory
print(keep_freed_memory() if sys.argv[1] == "keep" else "-")
start = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for i in range(50):
    job = np.empty((1 << 18) * (1 + i % 3))
    job.fill(1.0)
    slices = np.empty(3 << 18)
    slices.fill(2.0)
    del job
    results = np.empty(5 << 17)
    results.fill(3.0)
    del slices, results
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - start)
"""


def faults(mode: str) -> tuple[str, int]:
    out = subprocess.run(
        [sys.executable, "-c", FRAMES, mode], capture_output=True, text=True, check=True, timeout=60
    ).stdout.split()
    return out[0], int(out[1])


def test_kept_memory_is_not_faulted_in_again():
    if not sys.platform.startswith("linux") or platform.libc_ver()[0] != "glibc":
        pytest.skip("mallopt is glibc's, and minor faults are counted this way on Linux")
    kept, with_setting = faults("keep")
    assert kept == "True"
    _, without = faults("plain")
    # 50 frames of 10-14 MB each: ~1,000 pages a frame refaulted without the setting; with it,
    # only the first frame's pages (about 3,600) and the interpreter's own.
    assert without > 20_000
    assert with_setting < without / 5
