"""python -m particle_workers [--connect ENDPOINT] [--id ID]: one stateless particle worker."""

from __future__ import annotations

import argparse
import threading

from fastslam.apps.memory import keep_freed_memory
from fastslam.apps.service_args import add_service_arguments, setup_logging
from fastslam.net.transport import stop_on_signals


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_service_arguments(parser)
    parser.add_argument("--id", default=None, help="worker id (default: random)")


def handle(args: argparse.Namespace) -> int:
    from particle_workers.service import run

    setup_logging(args.verbose)
    keep_freed_memory()  # MB-sized buffers every frame (fastslam.apps.memory)
    with stop_on_signals(threading.Event()) as stop:
        run(args.connect, args.id, stop, args.config, direct=not args.via_router)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="particle_workers", description=__doc__)
    add_arguments(parser)
    return handle(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
