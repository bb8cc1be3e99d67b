"""python -m cloud_tracker [--particles P] [--seed S] [--association known|unknown]
[--staleness K] [--state-dir DIR] [--connect ENDPOINT]: the tracking service."""

from __future__ import annotations

import argparse
import threading
from pathlib import Path

from fastslam.apps.memory import keep_freed_memory
from fastslam.apps.service_args import (
    add_gate_arguments,
    add_rerun_arguments,
    add_service_arguments,
    gate_overrides,
    open_rerun,
    setup_logging,
)
from fastslam.net.transport import stop_on_signals


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_service_arguments(parser)
    add_rerun_arguments(parser)
    parser.add_argument("--particles", type=int, default=100, help="number of particles")
    parser.add_argument("--seed", type=int, default=0, help="filter random seed")
    parser.add_argument("--association", choices=("known", "unknown"), default="known")
    parser.add_argument(
        "--order",
        choices=("resample_first", "draw_first"),
        default="resample_first",
        help="step order (docs/ALGORITHM.md): drawing first, the workers draw and weigh",
    )
    add_gate_arguments(parser)
    parser.add_argument(
        "--staleness",
        type=int,
        default=0,
        help="track on a map up to K records old (0: exact FastSLAM 2.0)",
    )
    parser.add_argument(
        "--job-timeout-s",
        type=float,
        default=30.0,
        help="give a worker this long for a shard before retrying elsewhere",
    )
    parser.add_argument(
        "--id",
        default=None,
        help="this tracker's id among several (default: random); each robot is tracked by one",
    )
    parser.add_argument(
        "--state-dir",
        type=Path,
        default=None,
        help="journal every robot's session here, and continue the sessions found here when "
        "started again (a crash loses nothing); default: none (a restart starts them again)",
    )
    parser.add_argument(
        "--max-load",
        type=float,
        default=0.7,
        help="admit robots while their frames take at most this fraction of the tracker's "
        "time (measured); refuse the hello of one more beyond it (default 0.7)",
    )
    parser.add_argument(
        "--max-burst-ms",
        type=float,
        default=40.0,
        help="admit robots while one observation frame from each, arriving together, waits "
        "at most this long in all (measured; default 40, for a 50 ms p95 at the robot)",
    )
    parser.add_argument(
        "--fsync",
        action="store_true",
        help="flush each journal entry to disk (survives power loss, not only a crash)",
    )


def handle(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    viz = open_rerun(args, parser)
    from cloud_tracker.service import run
    from fastslam.core.config import FilterConfig

    setup_logging(args.verbose)
    keep_freed_memory()  # MB-sized buffers every frame (fastslam.apps.memory)
    if args.staleness < 0:
        parser.error("--staleness must be >= 0")
    if not args.max_load > 0 or not args.max_burst_ms > 0:
        parser.error("--max-load and --max-burst-ms must be > 0")
    try:
        cfg = FilterConfig(
            particles=args.particles,
            seed=args.seed,
            association=args.association,
            order=args.order,
            **gate_overrides(args),
        )
    except ValueError as exc:
        parser.error(str(exc))
    with stop_on_signals(threading.Event()) as stop:
        stats = run(
            args.connect,
            cfg,
            args.staleness,
            stop,
            args.config,
            args.job_timeout_s,
            viz=viz,
            state_dir=args.state_dir,
            service_id=args.id,
            fsync=args.fsync,
            max_load=args.max_load,
            max_burst_s=args.max_burst_ms / 1e3,
            direct=not args.via_router,
        )
    if viz is not None:
        viz.close()
    print(f"tracker stopped: {stats.frames} {stats.counters}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cloud_tracker", description=__doc__)
    add_arguments(parser)
    return handle(parser.parse_args(argv), parser)


if __name__ == "__main__":
    raise SystemExit(main())
