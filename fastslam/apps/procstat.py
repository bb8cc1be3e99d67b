"""What the kernel says a process has used so far (Linux /proc; NaN where it cannot say)."""

from __future__ import annotations

import math
import os
from pathlib import Path


def cpu_s(pid: int) -> float:
    """User plus system CPU seconds of a process so far (/proc/PID/stat, fields 14 and 15);
    NaN once it has ended or where there is no /proc."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return math.nan
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def rss_mb(pid: int) -> float:
    """Resident memory of a process in MiB (/proc/PID/status VmRSS); NaN if unknown."""
    try:
        lines = Path(f"/proc/{pid}/status").read_text().splitlines()
    except OSError:
        return math.nan
    for line in lines:
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return math.nan
