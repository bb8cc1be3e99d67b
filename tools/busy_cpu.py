"""Run a command and say how much CPU the whole machine was busy for meanwhile (Linux
/proc/stat: user, nice, system, irq, softirq and steal time), beside the wall time. For runs
whose CPU is spent in processes that are not the command's children to wait for (the
launcher's forked services are its fork server's), where `time` would miss it.

    python tools/busy_cpu.py python -m pytest -q
"""

import os
import subprocess
import sys
import time


def busy_s() -> float:
    with open("/proc/stat") as fh:
        user, nice, system, _idle, _iowait, irq, softirq, steal = map(
            int, fh.readline().split()[1:9]
        )
    return (user + nice + system + irq + softirq + steal) / os.sysconf("SC_CLK_TCK")


def main() -> int:
    if len(sys.argv) < 2:
        print(__doc__, file=sys.stderr)
        return 2
    cpu0, wall0 = busy_s(), time.monotonic()
    status = subprocess.call(sys.argv[1:])
    cpu_s, wall_s = busy_s() - cpu0, time.monotonic() - wall0
    print(f"busy CPU {cpu_s:.0f} s over {wall_s:.0f} s wall (status {status})", file=sys.stderr)
    return status


if __name__ == "__main__":
    raise SystemExit(main())
