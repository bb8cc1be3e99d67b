"""The benchmark scripts still run (tiny sizes): a benchmark that breaks should break here,
not when its numbers are next needed."""

import subprocess
import sys


def test_map_size_runs_in_both_association_modes():
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "benchmarks.map_size",
            "--particles",
            "8",
            "--landmarks",
            "40",
            "90",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    rows = [
        line
        for line in proc.stdout.splitlines()
        if line.startswith("| known") or line.startswith("| unknown")
    ]
    assert len(rows) == 4
