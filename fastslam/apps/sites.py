"""`fastslam site list|show|export|delete`: the site maps the mappers keep
(docs/ARCHITECTURE.md, "Site maps"), from any Zenoh client.

    fastslam site list                        # every site: version, landmarks, association
    fastslam site show NAME [--version V]     # one site's map, a landmark a line
    fastslam site export NAME FILE            # its map.json, which --prior-map reads
    fastslam site delete NAME

A site's map is read page by page from `fastslam/sites/<site>/map` (message `site_map`), every
page of one version; a listing asks `fastslam/sites/*/map?count=0`, to which each site
answers with its header.
"""

from __future__ import annotations

import argparse
import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

import numpy as np

from fastslam.apps.service_args import add_connection_arguments, setup_logging

TIMEOUT_S = 10.0


@dataclass(frozen=True, eq=False)
class SiteView:
    """One version of a site as the mapper sent it: `ids (M,)`, `means (M, 2)`, `covs (M, 2,
    2)`, `existence (M,)` (log-odds), `seen (M,)` (runs that observed each); `versions`: those
    the mapper keeps."""

    name: str
    version: int
    versions: tuple[int, ...]
    association: str
    next_id: int
    ids: np.ndarray
    means: np.ndarray
    covs: np.ndarray
    existence: np.ndarray
    seen: np.ndarray


def fetch_site(session, name: str, version: int | None = None, timeout_s: float = TIMEOUT_S):
    """Site `name` at `version` (None: its current one), every page; raises Refused (no such
    site, a corrupt one, a version not kept) or TimeoutError (no mapper answered)."""
    from fastslam.net import keys
    from fastslam.net.transport import request

    pages, start, total = [], 0, None
    while total is None or start < total:
        params = f"start={start}" + ("" if version is None else f"&version={version}")
        page = request(session, keys.site_map(name), b"", "site_map", timeout_s, params)
        if page is None:
            raise TimeoutError(f"site {name!r}: no mapper answered in {timeout_s:g} s")
        version, total = page["version"], page["total"]  # the next pages: this same version
        pages.append(page)
        if page["ids"].shape[0] == 0:
            break
        start += page["ids"].shape[0]
    cat = lambda k, *shape: np.concatenate([p[k] for p in pages]).reshape(-1, *shape)  # noqa: E731
    first = pages[0]
    return SiteView(
        name, first["version"], tuple(int(v) for v in first["versions"]), first["association"],
        first["next_id"], cat("ids"), cat("mean", 2), cat("cov", 2, 2), cat("existence"),
        cat("seen"),
    )  # fmt: skip


def list_sites(session, timeout_s: float = TIMEOUT_S) -> list[tuple[str, object]]:
    """(name, its `site_map` header or why it cannot be read) of every site the mappers keep,
    sorted by name."""
    import zenoh

    from fastslam.net import keys, wire

    found: dict[str, object] = {}
    replies = session.get(
        f"{keys.ALL_SITE_MAPS}?count=0",
        timeout=timeout_s,
        target=zenoh.QueryTarget.ALL,
        consolidation=zenoh.ConsolidationMode.NONE,
    )
    for answer in replies:
        if answer.ok is None:
            continue
        try:
            name = keys.site_of(str(answer.ok.key_expr))
            msg = wire.decode(answer.ok.payload.to_bytes(), ("site_map", "ack"))
        except (ValueError, wire.WireError):
            continue
        if msg.kind == "ack":
            found.setdefault(name, msg["detail"])
        else:
            found[name] = msg
    return sorted(found.items())


def delete_site(session, name: str, timeout_s: float = TIMEOUT_S) -> str:
    """Remove site `name`; the mapper's word. Raises Refused (no such site) or TimeoutError."""
    from fastslam.net import keys
    from fastslam.net.transport import Refused, request

    ack = request(session, keys.site_delete(name), b"", "ack", timeout_s)
    if ack is None:
        raise TimeoutError(f"site {name!r}: no mapper answered in {timeout_s:g} s")
    if not ack["ok"]:
        raise Refused(keys.site_delete(name), ack["detail"])
    return ack["detail"]


def show_text(site: SiteView) -> str:
    lines = [
        f"site {site.name}: version {site.version} (kept: {', '.join(map(str, site.versions))}), "
        f"{site.association} association, {len(site.ids)} landmarks",
        "id x_m y_m sd_x_m sd_y_m runs_seen existence",
    ]
    rows = zip(site.ids, site.means, site.covs, site.seen, site.existence, strict=True)
    for i, m, c, s, e in rows:
        lines.append(
            f"{i} {m[0]:.3f} {m[1]:.3f} {np.sqrt(c[0, 0]):.3f} {np.sqrt(c[1, 1]):.3f} {s} {e:.2f}"
        )
    return "\n".join(lines)


def run(
    action: str,
    name: str | None = None,
    file: Path | None = None,
    version: int | None = None,
    connect: str | None = None,
    config: Path | None = None,
    timeout_s: float = TIMEOUT_S,
    out: TextIO | None = None,
) -> int:
    """One `fastslam site` action; its exit status (1: refused, or no mapper answered)."""
    from fastslam.evaluation.outputs import write_map_json
    from fastslam.net.keys import DEFAULT_ENDPOINT, check_name
    from fastslam.net.transport import Refused, open_client

    out = out or sys.stdout
    if action != "list":
        check_name(name, "site name")
    session = open_client(connect or DEFAULT_ENDPOINT, config, threading.Event())
    try:
        if action == "list":
            sites = list_sites(session, timeout_s)
            for site, header in sites:
                if isinstance(header, str):
                    print(f"{site}: {header}", file=out)
                else:
                    print(
                        f"{site}: version {header['version']}, {header['total']} landmarks, "
                        f"{header['association']} association, versions kept "
                        f"{len(header['versions'])}",
                        file=out,
                    )
            if not sites:
                print("no sites", file=out)
        elif action == "delete":
            print(delete_site(session, name, timeout_s), file=out)
        else:
            site = fetch_site(session, name, version, timeout_s)
            if action == "show":
                print(show_text(site), file=out)
            else:
                write_map_json(file, site.ids, site.means, site.covs)
                print(
                    f"site {name} version {site.version}: {len(site.ids)} landmarks -> {file}",
                    file=out,
                )
    except (Refused, TimeoutError) as exc:
        print(f"fastslam site {action}: {exc}", file=sys.stderr)
        return 1
    finally:
        session.close()
    return 0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    actions = parser.add_subparsers(dest="action", required=True)
    listing = actions.add_parser("list", help="every site: version, landmarks, association")
    show = actions.add_parser("show", help="a site's map, a landmark a line")
    export = actions.add_parser("export", help="a site's map as map.json (for --prior-map)")
    delete = actions.add_parser("delete", help="remove a site and every version of it")
    for sub in (show, export, delete):
        sub.add_argument("name", help="the site")
    export.add_argument("file", type=Path, help="the map.json to write")
    for sub in (show, export):
        sub.add_argument("--version", type=int, default=None, help="default: the current one")
    for sub in (listing, show, export, delete):
        add_connection_arguments(sub)
        sub.add_argument(
            "--timeout-s", type=float, default=TIMEOUT_S, help="wait this long for a mapper"
        )


def handle(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    setup_logging(args.verbose)
    if args.action != "list":
        from fastslam.net.keys import check_name

        try:
            check_name(args.name, "site name")
        except ValueError as exc:
            parser.error(str(exc))
    return run(
        args.action,
        getattr(args, "name", None),
        getattr(args, "file", None),
        getattr(args, "version", None),
        args.connect,
        args.config,
        args.timeout_s,
    )
