"""A Zenoh router on a free loopback port, and a peer process that says when it is ready: what
the transport benchmarks measure between."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager

from fastslam.apps import demo


@contextmanager
def router() -> Iterator[str]:
    """`fastslam router` listening on a free loopback port; yields its endpoint."""
    port = demo.free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "fastslam", "router", "--listen", endpoint],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        demo.wait_for_port(port, 15.0, proc)
        yield endpoint
    finally:
        proc.terminate()
        proc.wait(10)


@contextmanager
def peer(*args: str) -> Iterator[subprocess.Popen]:
    """`python -m ARGS` in its own process, once it has printed "ready" on its first line; it
    ends when its stdin closes."""
    proc = subprocess.Popen(
        [sys.executable, "-m", *args], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        line = proc.stdout.readline().strip()
        if not line.endswith("ready"):
            raise RuntimeError(f"{args[0]} did not start: {line!r}")
        yield proc
    finally:
        proc.stdin.close()
        proc.wait(10)
