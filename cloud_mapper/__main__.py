"""python -m cloud_mapper [--connect ENDPOINT]: the map service (per-particle maps)."""

from __future__ import annotations

import argparse
import math
import threading
from pathlib import Path

from fastslam.apps.memory import keep_freed_memory
from fastslam.apps.service_args import (
    add_rerun_arguments,
    add_service_arguments,
    open_rerun,
    setup_logging,
)
from fastslam.net.transport import stop_on_signals


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_service_arguments(parser)
    add_rerun_arguments(parser)
    parser.add_argument(
        "--apply-delay-s",
        type=float,
        default=0.0,
        help="delay each record's application, standing for a slower mapper (studies, tests)",
    )
    parser.add_argument(
        "--id",
        default=None,
        help="this mapper's id among several (default: random); each robot is mapped by one",
    )
    parser.add_argument(
        "--maps-dir",
        type=Path,
        default=None,
        help="directory of the prior maps robots may name in their hello (map.json files)",
    )
    parser.add_argument(
        "--state-dir",
        type=Path,
        default=None,
        help="keep the site maps here, one file per site, every version (default: in memory "
        "only, lost when the mapper stops); mappers sharing one serve its sites between them",
    )
    parser.add_argument(
        "--site-merge-s",
        type=float,
        default=0.0,
        metavar="S",
        help="merge each site session's map into its site every S seconds while it runs, "
        "each merge replacing what the session's previous one put in (known association; "
        "default 0: at the end only)",
    )
    parser.add_argument(
        "--site-grants",
        type=Path,
        default=None,
        metavar="ROUTER_CONFIG",
        help="the secured router's config file (secured_tls.json5 or secured.json5): a "
        "robot's session at a site it is not granted there is refused (default: every robot "
        "may use every site)",
    )


def handle(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from cloud_mapper.service import run

    setup_logging(args.verbose)
    keep_freed_memory()  # MB-sized buffers every frame (fastslam.apps.memory)
    if args.maps_dir is not None and not args.maps_dir.is_dir():
        parser.error(f"--maps-dir {args.maps_dir}: not a directory")
    grants = None
    if args.site_grants is not None:
        from cloud_mapper.grants import SiteGrants

        try:
            grants = SiteGrants.from_file(args.site_grants)
        except ValueError as exc:
            parser.error(f"--site-grants: {exc}")
    if not (args.site_merge_s >= 0 and math.isfinite(args.site_merge_s)):
        parser.error(f"--site-merge-s {args.site_merge_s}: must be finite and >= 0")
    viz = open_rerun(args, parser)
    with stop_on_signals(threading.Event()) as stop:
        stats = run(
            args.connect,
            stop,
            args.config,
            apply_delay_s=args.apply_delay_s,
            viz=viz,
            maps_dir=args.maps_dir,
            state_dir=args.state_dir,
            grants=grants,
            site_merge_s=args.site_merge_s,
            service_id=args.id,
            direct=not args.via_router,
        )
    if viz is not None:
        viz.close()
    print("mapper stopped")  # its counts were logged before its session closed
    return 1 if stats.counters.get("applier_errors") else 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cloud_mapper", description=__doc__)
    add_arguments(parser)
    return handle(parser.parse_args(argv), parser)


if __name__ == "__main__":
    raise SystemExit(main())
