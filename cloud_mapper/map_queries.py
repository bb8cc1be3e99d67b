"""The queries of the mapper's map server thread (cloud_mapper.service.Mapper.serve_maps): a
robot's assembled map in pages; and the site maps (docs/ARCHITECTURE.md, "Site maps"): a
robot's map merged into its site at the end of its run, a site's map in pages (one reply per
site for a wildcard, a listing), and a site removed. A merge waits for the robot's map after
its last record, as a map query does."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from urllib.parse import parse_qs

import numpy as np
import zenoh

from cloud_mapper.sites import RunMark, SiteError, SiteStore
from fastslam.apps.viz import log_site
from fastslam.core.consider import placed_error, site_covs
from fastslam.core.estimate import state_map
from fastslam.core.site import (
    MergeConfig,
    RunView,
    SiteMap,
    evidence,
    information,
    merge,
    moments,
    prior_origin,
    soften,
)
from fastslam.net import keys, wire
from fastslam.net.membership import site_member
from fastslam.net.transport import Refused, payload_bytes, request

log = logging.getLogger("cloud_mapper")

MAP_PAGE = 10_000  # landmarks per map reply unless the query asks for fewer
READY_TIMEOUT_S = 10.0
SITE_PAGE = 10_000  # landmarks per site_map reply unless the query asks for fewer
# How long a mapper waits for the one serving a site (a merge at 10^5 landmarks and its
# write take about 0.8 s, behind other merges into the site).
SITE_TIMEOUT_S = 30.0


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
    msg = wire.decode_on_key(payload_bytes(query), "site_merge", "robot", robot)
    last = msg["last_seq"]
    rm = mapper._ready(robot, last, last)
    with rm.merging:  # not while a merge of the run while it goes on is under way
        return _merge_at_end(mapper, rm, robot, msg, last)


def _merge_at_end(mapper, rm, robot: str, msg, last: int) -> bytes:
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
    run = SiteRun(
        robot, rm.site, start.version, last, association, est.ids, est.means, covs, origin,
        RunView(msg["poses"], sensor.max_range_m, sensor.fov_rad),
    )  # fmt: skip
    reply = merge_run(mapper, run) if not site_other(mapper, rm.site) else _merge_there(mapper, run)
    with mapper.cond:
        rm.merged = (last, reply)
    return reply


def merge_early(mapper, rm) -> None:
    """Merge `rm`'s map as it is now into its site, the run going on (the mapper's
    `--site-merge-s`; known association). Its end merges only what it learns after."""
    with rm.merging:
        with mapper.cond:
            if rm.merged is not None or mapper.robots.get(rm.robot) is not rm:
                return
            state, seq = rm.state, rm.seq
        est = state_map(state, "known")
        sensor = rm.model.sensor
        run = SiteRun(
            rm.robot, rm.site, rm.site_start.version, seq, "known", est.ids, est.means,
            est.covs, None, RunView(np.zeros((0, 3)), sensor.max_range_m, sensor.fov_rad),
            final=False,
        )  # fmt: skip
        if site_other(mapper, rm.site):
            _merge_there(mapper, run)
        else:
            merge_run(mapper, run)
        rm.early_seq = seq


@dataclass(frozen=True)
class SiteRun:
    """A robot's run to merge into a site (`site_run` on the wire): its session's map at the
    end, from version `from_version` (fastslam.core.site.merge's arguments)."""

    robot: str
    site: str
    from_version: int
    last_seq: int
    association: str
    ids: np.ndarray
    means: np.ndarray
    covs: np.ndarray
    origin: np.ndarray | None
    view: RunView
    final: bool = True  # at the run's end; else a merge while it goes on (--site-merge-s)


def site_other(mapper, site: str) -> bool:
    """Whether `site` is another mapper's to serve (store, merge, answer): the one whose id
    hashes highest with it among the live mappers, as for robots (fastslam.net.membership)."""
    return mapper.members is not None and not mapper.members.mine(site_member(site))


def _ask(mapper, site: str, key: str, data: bytes, expected: str) -> wire.Message:
    """The serving mapper's answer about `site`; SiteError saying why there is none."""
    owner = mapper.members.owner(site_member(site))
    try:
        msg = request(mapper.session, key, data, expected, SITE_TIMEOUT_S)
    except Refused as exc:
        raise SiteError(f"site {site!r}: its mapper {owner} refused: {exc}") from None
    if msg is None:
        raise SiteError(f"site {site!r}: its mapper {owner} did not answer")
    return msg


def _open_here(store: SiteStore, robot: str, site: str, association: str, version: int):
    with store.writing(site):
        start = store.start(site, association, version)
        if version < 0:  # a new session: the robot's earlier run at the site is over
            store.end_run(site, robot)
        return start


def open_site(mapper, robot: str, site: str, association: str, version: int) -> SiteMap:
    """Version `version` of `site` for `robot`'s session to start from (-1: the current one,
    the site made empty if there is none), here or from the mapper that serves it."""
    if not site_other(mapper, site):
        start = _open_here(mapper.sites, robot, site, association, version)
    else:
        fields = {
            "robot": robot, "site": site, "association": association, "site_version": version,
        }  # fmt: skip
        msg = _ask(
            mapper, site, keys.mapper_site_open(site), wire.encode("site_open", fields), "site_map"
        )
        if msg["site"] != site or msg["start"] != 0 or msg["ids"].shape[0] != msg["total"]:
            raise SiteError(f"site {site!r}: its mapper sent another site or a part of it")
        start = SiteMap(
            ids=msg["ids"], means=msg["mean"], covs=msg["cov"], existence=msg["existence"],
            seen=msg["seen"], version=msg["version"], next_id=msg["next_id"],
        )  # fmt: skip
    if mapper.viz is not None:  # the site as the session starts from it, beside its map
        mapper.viz.put(log_site, site, 0, start)
    return start


def _merge_there(mapper, run: SiteRun) -> bytes:
    origin = np.zeros(0, np.int64) if run.origin is None else run.origin
    fields = {
        "final": run.final, "robot": run.robot, "site": run.site, "site_version": run.from_version,
        "last_seq": run.last_seq, "association": run.association, "ids": run.ids,
        "mean": run.means, "cov": run.covs, "origin": origin, "poses": run.view.poses,
        "max_range_m": run.view.max_range_m, "fov_rad": run.view.fov_rad,
    }  # fmt: skip
    data = wire.encode("site_run", fields)
    msg = _ask(mapper, run.site, keys.mapper_site_merge(run.site), data, "site_merged")
    return wire.encode("site_merged", {k: msg[k] for k in wire.SCHEMAS["site_merged"].fields})


def merge_run(mapper, run: SiteRun) -> bytes:
    """Merge `run` into its site (this mapper serves it) and write the new version; the
    `site_merged` reply. The same run again (a lost reply, asked again) gets the same reply
    and is merged once. A run merged before while it went on (`--site-merge-s`) adds only
    what it has learnt since: its map at that merge stands for the version it started from
    (docs/ALGORITHM.md, "Merging a run while it goes on")."""
    store: SiteStore = mapper.sites
    memo = (run.site, run.robot, run.from_version, run.last_seq, run.final)
    with store.writing(run.site):  # the current version read and the next one written as one
        last, done = mapper.site_runs.get((run.site, run.robot), (None, None))
        if last == memo:
            mapper.counters.add("site_merges_repeated")
            return done
        site = store.get(run.site)
        if site is None:
            raise SiteError(f"site {run.site!r}: no such site (deleted while the robot ran)")
        if site.association != run.association:
            raise SiteError(f"site {run.site!r} maps with {site.association} association")
        if not run.final and run.association != "known":
            raise SiteError("merges while a run goes on need known association")
        mark = site.runs.get(run.robot)
        if mark is not None and mark.from_version != run.from_version:
            mark = None  # another session's, which ended without its final merge
        if mark is not None and not run.final and run.last_seq <= mark.last_seq:
            raise SiteError(f"robot {run.robot!r}: merged already after record {mark.last_seq}")
        start = store.version(run.site, run.from_version)
        cfg = MergeConfig(association=run.association)
        current = site.current if mark is None else _taken_out(site.current, mark, cfg)
        new, report = merge(
            current, run.ids, run.means, run.covs, start, cfg, run.origin, run.view,
        )  # fmt: skip
        follow = None if run.final else _put_in(run, start, current, report, cfg)
        store.commit(run.site, new, run.robot, follow)
        if mapper.viz is not None:
            mapper.viz.put(log_site, run.site, max(run.last_seq, 0), new)
        reply = wire.encode(
            "site_merged",
            {
                "site": run.site,
                "from_version": start.version,
                "version": new.version,
                "landmarks": len(new),
                "continued": len(report.continued),
                "matched": len(report.matched),
                "added": len(report.added),
                "removed": len(report.removed),
            },
        )
        mapper.site_runs[(run.site, run.robot)] = (memo, reply)
    mapper.counters.add("site_merges" if run.final else "site_merges_early")
    log.info(
        "site %s: robot %s's map %s (from version %d%s): version %d, %d landmarks (%d "
        "continued, %d matched, %d added, %d removed)",
        run.site, run.robot, "merged" if run.final else f"after record {run.last_seq} merged",
        start.version, "" if mark is None else f", after record {mark.last_seq}",
        new.version, len(new), len(report.continued), len(report.matched),
        len(report.added), len(report.removed),
    )  # fmt: skip
    return reply


def _taken_out(site: SiteMap, mark: RunMark, cfg: MergeConfig) -> SiteMap:
    """`site` without what the run's previous merge put in (`mark`): its evidence taken out
    of the landmarks it continued, the landmarks it added removed (unless another run has
    fused into one since: then it stays, as the other run's too), and its counts of the
    landmarks it observed taken back. The same version number: the merge that follows makes
    the next one."""
    j, h = information(site.means, site.covs)
    rows = np.searchsorted(site.ids, mark.evidence_ids)
    ok = rows < len(site)
    ok[ok] = site.ids[rows[ok]] == mark.evidence_ids[ok]  # a landmark removed since: gone
    j[rows[ok]] -= mark.evidence_j[ok]
    h[rows[ok]] -= mark.evidence_h[ok]
    means, covs = moments(j, h) if len(site) else (site.means, site.covs)
    counted = np.isin(site.ids, mark.counted).astype(np.int64)
    existence = site.existence - cfg.existence_hit * counted
    seen = site.seen - counted
    # An added landmark as it was added: nothing else has touched it, so it goes.
    at = np.searchsorted(mark.added.ids, site.ids).clip(0, max(len(mark.added) - 1, 0))
    drop = np.zeros(len(site), dtype=bool)
    if len(mark.added):
        drop = (
            (mark.added.ids[at] == site.ids)
            & np.all(mark.added.means[at] == site.means, axis=1)
            & np.all(mark.added.covs[at] == site.covs, axis=(1, 2))
        )
    keep = ~drop
    # Means and covariances of the untouched landmarks exactly as they were (no round trip).
    touched = np.zeros(len(site), dtype=bool)
    touched[rows[ok]] = True
    means = np.where(touched[:, None], means, site.means)
    covs = np.where(touched[:, None, None], covs, site.covs)
    return SiteMap(
        site.ids[keep], means[keep], covs[keep], existence[keep], seen[keep],
        site.version, site.next_id,
    )  # fmt: skip


def _put_in(run: SiteRun, start: SiteMap, before: SiteMap, report, cfg: MergeConfig) -> RunMark:
    """What `merge` put into the site for `run` (known association): the evidence of the
    landmarks it continued from `start` that `before` had (computed as merge computes it),
    the landmarks it added, and those it counted as observed."""
    cont = np.flatnonzero(np.isin(run.ids, start.ids) & np.isin(run.ids, before.ids))
    pk = np.searchsorted(start.ids, run.ids[cont])
    j_e, h_e, _ = evidence(run.means[cont], run.covs[cont], start.means[pk], start.covs[pk])
    j_e, h_e = soften(j_e, h_e, cfg.run_error_m**2)
    own = np.flatnonzero(np.isin(run.ids, report.added))
    m = own.size
    added = SiteMap(
        run.ids[own], run.means[own], run.covs[own] + cfg.run_error_m**2 * np.eye(2),
        np.zeros(m), np.zeros(m, np.int64),
        next_id=int(run.ids[own].max()) + 1 if m else 0,
    )  # fmt: skip
    counted = np.unique(np.concatenate([report.continued, report.matched, report.added]))
    return RunMark(
        run.from_version, run.last_seq, run.ids[cont], j_e, h_e, added, counted.astype(np.int64)
    )


def site_open_reply(mapper, query, key: str) -> bytes | None:
    """Another mapper's `site_open`: the version whole, as one `site_map`."""
    site = keys.site_of(key)
    if site_other(mapper, site):
        return None
    msg = wire.decode_on_key(payload_bytes(query), "site_open", "site", site)
    store: SiteStore = mapper.sites
    with store.lock:
        the = _open_here(store, msg["robot"], site, msg["association"], msg["site_version"])
        kept = sorted(store.get(site).versions)
    return _site_map(site, the, kept, msg["association"], 0, len(the))


def site_run_reply(mapper, query, key: str) -> bytes | None:
    """Another mapper's `site_run`: merged here, this mapper serving the site."""
    site = keys.site_of(key)
    if site_other(mapper, site):
        return None
    msg = wire.decode_on_key(payload_bytes(query), "site_run", "site", site)
    m, known = msg["ids"].shape[0], msg["association"] == "known"
    if msg["origin"].shape[0] != (0 if known else m):
        raise wire.WireError("site_run.origin: empty with known association, one per landmark else")
    run = SiteRun(
        msg["robot"], site, msg["site_version"], msg["last_seq"], msg["association"],
        msg["ids"], msg["mean"], msg["cov"], None if known else msg["origin"],
        RunView(msg["poses"], msg["max_range_m"], msg["fov_rad"]), msg["final"],
    )  # fmt: skip
    return merge_run(mapper, run)


def _site_map(name: str, the: SiteMap, kept, association: str, start: int, count: int) -> bytes:
    page = slice(start, start + count)
    return wire.encode(
        "site_map",
        {
            "site": name,
            "version": the.version,
            "versions": kept,
            "association": association,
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
    return _site_map(name, the, kept, site.association, start, count)


def map_reply(mapper, query, key: str) -> bytes | None:
    """A page of a site's map (`?start=&count=&version=`; count 0: the header alone). For a
    wildcard site (`fastslam/sites/*/map`) one reply per site the key matches, each on its
    own key (a corrupt site's a refusal saying why), and none if there is none."""
    params = {k: v[-1] for k, v in parse_qs(str(query.parameters)).items()}
    try:
        name = keys.site_of(key)
    except ValueError:
        if "*" not in key:
            raise
    else:
        return None if site_other(mapper, name) else _page(mapper.sites, name, params)
    asked = zenoh.KeyExpr(key)
    for name in mapper.sites.names():
        own = keys.site_map(name)
        if not asked.intersects(zenoh.KeyExpr(own)) or site_other(mapper, name):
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
    if site_other(mapper, name):
        return None
    with mapper.sites.writing(name):
        deleted = mapper.sites.delete(name)
    if not deleted:
        raise wire.WireError(f"site {name!r}: no such site")
    mapper.counters.add("sites_deleted")
    return wire.ack(True, f"site {name!r} deleted")
