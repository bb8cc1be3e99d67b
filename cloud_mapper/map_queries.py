"""The queries of the mapper's map server thread (cloud_mapper.service.Mapper.serve_maps): a
robot's assembled map in pages; and the site maps (docs/ARCHITECTURE.md, "Site maps"): a
robot's map merged into its site at the end of its run, a site's map in pages (one reply per
site for a wildcard, a listing), and a site removed. A merge waits for the robot's map after
its last record, as a map query does."""

from __future__ import annotations

import logging
from urllib.parse import parse_qs

import numpy as np
import zenoh

from cloud_mapper.sites import SiteError, SiteStore
from fastslam.core.consider import placed_error, site_covs
from fastslam.core.estimate import state_map
from fastslam.core.site import MergeConfig, RunView, merge, prior_origin
from fastslam.net import keys, wire
from fastslam.net.transport import payload_bytes

log = logging.getLogger("cloud_mapper")

MAP_PAGE = 10_000  # landmarks per map reply unless the query asks for fewer
READY_TIMEOUT_S = 10.0
SITE_PAGE = 10_000  # landmarks per site_map reply unless the query asks for fewer


def robot_map_reply(mapper, query, key: str) -> bytes | None:
    """A page of the assembled map; with `near=x,y&radius=r` only the landmarks within r
    of (x, y) (the robot's fallback asks for the map round it, not a whole city's); with
    `min_seq=Q` the map after record Q or a later one, waited for at most `wait_s`
    (default READY_TIMEOUT_S; a client that asks often asks for less, so that its queries
    do not pile up here while the map is not there)."""
    robot = keys.robot_of(key)
    if mapper._other(robot):
        return None
    params = {k: v[-1] for k, v in parse_qs(str(query.parameters)).items()}
    try:
        start = int(params.get("start", 0))
        count = int(params.get("count", MAP_PAGE))
        min_seq = int(params.get("min_seq", -1))
        wait_s = float(params.get("wait_s", READY_TIMEOUT_S))
        near = [float(v) for v in params["near"].split(",")] if "near" in params else None
        radius = float(params["radius"]) if "radius" in params else None
    except ValueError:
        raise wire.WireError(f"map parameters must be numbers: {params}") from None
    if start < 0 or not 0 < count <= MAP_PAGE:
        raise wire.WireError(f"map page start={start} count={count} out of range")
    if not 0.0 <= wait_s <= READY_TIMEOUT_S:  # also NaN
        raise wire.WireError(f"map wait_s={wait_s} not in [0, {READY_TIMEOUT_S}]")
    if (near is None) != (radius is None) or (
        near is not None and (len(near) != 2 or not np.isfinite([*near, radius]).all())
    ):
        raise wire.WireError("map parameters near=x,y and radius=r go together, finite")
    rm = mapper._ready(robot, min_seq, wait_s=wait_s)
    with mapper.cond:
        state, seq, cfg, assembled = rm.state, rm.seq, rm.cfg, rm.assembled
    if assembled is not None and assembled[0] == seq:
        est = assembled[1]
    else:
        est = state_map(state, cfg.association)
        with mapper.cond:
            rm.assembled = (seq, est)
    ids, means, covs = est.ids, est.means, est.covs
    if near is not None:
        keep = np.sum((means - np.asarray(near)) ** 2, axis=1) <= radius * radius
        ids, means, covs = ids[keep], means[keep], covs[keep]
    page = slice(start, start + count)
    return wire.encode(
        "map",
        {
            "robot": robot,
            "map_seq": seq,
            "association": cfg.association,
            "total": len(ids),
            "start": start,
            "ids": ids[page],
            "mean": means[page],
            "cov": covs[page],
        },
    )


def merge_reply(mapper, query, key: str) -> bytes | None:
    """Merge the robot's map after its run's last record into the site its session started
    from (`fastslam.core.site.merge`, from the version it started at), write the site's new
    version, and say which. A repeated request (its reply lost) gets the same reply; the
    session's map is merged once."""
    robot = keys.robot_of(key)
    if mapper._other(robot):
        return None
    msg = wire.decode(payload_bytes(query), "site_merge")
    if msg["robot"] != robot:
        raise wire.WireError(f"site_merge.robot {msg['robot']!r} on the key of {robot!r}")
    last = msg["last_seq"]
    rm = mapper._ready(robot, last, last)
    with mapper.cond:
        merged = rm.merged
        # The maps after `last`: the newest, or kept among the newest few (a ROS 2 robot
        # stopping while frames after its last pose were still being tracked).
        state = rm.state if rm.seq == last else next((s for q, s in rm.history if q == last), None)
    start = rm.site_start
    if start is None or (rm.site, start.version) != (msg["site"], msg["site_version"]):
        started = f"site {rm.site!r} version {start.version}" if start is not None else "no site"
        raise wire.WireError(
            f"robot {robot!r}: its session started from {started}, not site "
            f"{msg['site']!r} version {msg['site_version']}"
        )
    if merged is not None:
        if merged[0] != last:
            raise wire.WireError(f"robot {robot!r}: merged already, after record {merged[0]}")
        mapper.counters.add("site_merges_repeated")
        return merged[1]
    if state is None:
        raise wire.WireError(
            f"robot {robot!r}: the maps after record {last} are no longer kept (the newest: "
            f"after record {rm.seq})"
        )
    association = rm.cfg.association
    est = state_map(state, association)
    covs = est.covs
    if association == "known" and "inherited_ids" in msg.fields:
        # The robot's first sightings less the site's landmarks: what the run placed, with
        # the map's inherited error its particles no longer hold (docs/ALGORITHM.md,
        # "Merging a run into a site map"), as the offline site benchmark hands them.
        if "inherited" not in msg.fields:  # their lengths the schema checks (K)
            raise wire.WireError("site_merge: inherited_ids without inherited")
        error = placed_error(msg["inherited_ids"], msg["inherited"], start.ids)
        covs = site_covs(est.ids, est.covs, error)
    origin = prior_origin(est.ids, start) if association == "unknown" else None
    sensor = rm.model.sensor
    view = RunView(msg["poses"], sensor.max_range_m, sensor.fov_rad)
    store: SiteStore = mapper.sites
    with store.lock:  # the current version read and the next one written as one
        site = store.get(rm.site)
        if site is None:
            raise SiteError(f"site {rm.site!r}: no such site (deleted while the robot ran)")
        new, report = merge(
            site.current, est.ids, est.means, covs, start,
            MergeConfig(association=association), origin, view,
        )  # fmt: skip
        store.commit(rm.site, new)
    reply = wire.encode(
        "site_merged",
        {
            "site": rm.site,
            "from_version": start.version,
            "version": new.version,
            "landmarks": len(new),
            "continued": len(report.continued),
            "matched": len(report.matched),
            "added": len(report.added),
            "removed": len(report.removed),
        },
    )
    with mapper.cond:
        rm.merged = (last, reply)
    mapper.counters.add("site_merges")
    log.info(
        "site %s: robot %s's map merged (from version %d): version %d, %d landmarks (%d "
        "continued, %d matched, %d added, %d removed)",
        rm.site, robot, start.version, new.version, len(new), len(report.continued),
        len(report.matched), len(report.added), len(report.removed),
    )  # fmt: skip
    return reply


def _page(store: SiteStore, name: str, params: dict[str, str]) -> bytes:
    try:
        start = int(params.get("start", 0))
        count = int(params.get("count", SITE_PAGE))
        version = int(params["version"]) if "version" in params else None
    except ValueError:
        raise wire.WireError(f"site map parameters must be integers: {params}") from None
    if start < 0 or not 0 <= count <= SITE_PAGE:
        raise wire.WireError(f"site map page start={start} count={count} out of range")
    with store.lock:
        site = store.get(name)
        if site is None:
            raise wire.WireError(f"site {name!r}: no such site")
        kept = sorted(site.versions)
        the = site.current if version is None else store.version(name, version)
    page = slice(start, start + count)
    return wire.encode(
        "site_map",
        {
            "site": name,
            "version": the.version,
            "versions": kept,
            "association": site.association,
            "next_id": the.next_id,
            "total": len(the),
            "start": start,
            "ids": the.ids[page],
            "mean": the.means[page],
            "cov": the.covs[page],
            "existence": the.existence[page],
            "seen": the.seen[page],
        },
    )


def map_reply(mapper, query, key: str) -> bytes | None:
    """A page of a site's map (`?start=&count=&version=`; count 0: the header alone). For a
    wildcard site (`fastslam/sites/*/map`) one reply per site the key matches, each on its
    own key (a corrupt site's a refusal saying why), and none if there is none."""
    params = {k: v[-1] for k, v in parse_qs(str(query.parameters)).items()}
    try:
        return _page(mapper.sites, keys.site_of(key), params)
    except ValueError:
        if "*" not in key:
            raise
    asked = zenoh.KeyExpr(key)
    for name in mapper.sites.names():
        own = keys.site_map(name)
        if not asked.intersects(zenoh.KeyExpr(own)):
            continue
        try:
            data = _page(mapper.sites, name, params)
        except ValueError as exc:  # SiteError (corrupt), WireError (bad parameters)
            data = wire.ack(False, str(exc))
        query.reply(own, data)
    return None  # replied; the query is finished


def delete_reply(mapper, query, key: str) -> bytes:
    """Remove a site (named exactly: no wildcard)."""
    name = keys.site_of(key)
    if not mapper.sites.delete(name):
        raise wire.WireError(f"site {name!r}: no such site")
    mapper.counters.add("sites_deleted")
    return wire.ack(True, f"site {name!r} deleted")
