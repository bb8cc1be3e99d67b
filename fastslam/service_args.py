"""Command-line pieces shared by the services' own CLIs and `fastslam <service>`."""

from __future__ import annotations

import argparse
import logging
import threading
from pathlib import Path

from fastslam.transport import DEFAULT_ENDPOINT


def add_connection_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--connect", default=DEFAULT_ENDPOINT, help=f"router endpoint (default {DEFAULT_ENDPOINT})"
    )
    parser.add_argument(
        "--config",
        type=Path,
        default=None,
        help="Zenoh session config file (JSON5); overrides --connect",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")


def setup_logging(verbose: bool) -> None:
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.INFO,
        format="%(asctime)s %(processName)s %(name)s %(levelname)s %(message)s",
    )
    logging.getLogger("zenoh").setLevel(logging.WARNING)


def new_stop() -> threading.Event:
    return threading.Event()
