"""The mapper's map, fetched page by page: the whole map at the end of a run (fetch_map), one
query's pages (map_pages), and the fallback's neighbourhood kept fresh (refresh_map); and the
run's map merged into its site at the end (merge_into_site)."""

from __future__ import annotations

import logging
import threading

import numpy as np

from fastslam.core.consider import MapError, sighted_by
from fastslam.core.estimate import MapEstimate
from fastslam.net import keys, wire
from fastslam.net.transport import Refused, request, request_until
from robot_agent.deadline import Fallback
from robot_agent.link import CloudLink

log = logging.getLogger("robot_agent")

# The fallback's map: the cloud's landmarks within this distance of the newest cloud pose.
FALLBACK_MAP_RADIUS_M = 300.0


def fetch_map(session, robot_id: str, min_seq: int, stop: threading.Event) -> MapEstimate | None:
    """The mapper's map after record `min_seq`, page by page."""
    ids, means, covs = [], [], []
    start, total = 0, None
    while total is None or start < total:
        try:
            msg = request_until(
                session,
                keys.map_(robot_id),
                b"",
                "map",
                stop,
                what="the map",
                parameters=f"start={start}&min_seq={min_seq}",
            )
        except Refused as exc:  # e.g. not ready yet: ask again
            log.warning("map: %s", exc)
            stop.wait(0.2)
            continue
        if msg is None:
            return None
        total = msg["total"]
        ids.append(msg["ids"])
        means.append(msg["mean"])
        covs.append(msg["cov"])
        start += msg["ids"].shape[0]
        if msg["ids"].shape[0] == 0:
            break
    return MapEstimate(
        np.concatenate(ids),
        np.concatenate(means).reshape(-1, 2),
        np.concatenate(covs).reshape(-1, 2, 2),
    )


def sighted_error(frames, poses, sensor) -> tuple[np.ndarray, np.ndarray]:
    """Every landmark a run observed `(K,)` and the inherited position covariance of its first
    sighting `(K, 2, 2)`, from its `frames` and the published poses it received for them
    (`poses[seq]`: `PoseRecord`, the consider term `map_term` included in `cov`), as
    `run_filter` keeps them (`RunResult.sighted`)."""
    seen = MapError.empty()
    for f in frames:
        pr = poses[f.seq]
        seen = sighted_by(seen, pr.map_term, pr.mean, pr.cov, f, sensor)
    return seen.ids, seen.inherited[:, :2, :2]


MERGE_TIMEOUT_S = 30.0  # a merge of a large map takes a while: asked again after this


def merge_into_site(
    session,
    robot_id: str,
    site: tuple[str, int, int],
    last_seq: int,
    poses: np.ndarray,
    stop: threading.Event,
    inherited: tuple[np.ndarray, np.ndarray] | None = None,
) -> wire.Message | str | None:
    """Ask the mapper to merge the robot's map after record `last_seq` (the run's last) into
    the site its session started from (`site`: name, version, landmarks, as the welcome
    said); `poses (T, 3)` the run's trajectory; `inherited`: every landmark the run observed
    `(K,)` and the inherited position covariance of its first sighting `(K, 2, 2)`
    (`sighted_error`; None: the mapper merges the particles' mixture). The mapper's
    `site_merged`, why it refused, or None if stopped."""
    fields = {
        "robot": robot_id,
        "site": site[0],
        "site_version": site[1],
        "last_seq": last_seq,
        "poses": poses,
    }
    if inherited is not None:
        fields["inherited_ids"] = np.ascontiguousarray(inherited[0], dtype=np.int64)
        fields["inherited"] = np.ascontiguousarray(inherited[1], dtype=np.float64).reshape(-1, 2, 2)
    request = wire.encode("site_merge", fields)
    try:
        return request_until(
            session, keys.site_merge(robot_id), request, "site_merged", stop,
            timeout_s=MERGE_TIMEOUT_S, what="the site merge",
        )  # fmt: skip
    except Refused as exc:
        return exc.detail


def map_pages(
    session, robot_id: str, parameters: str, timeout_s: float
) -> tuple[int, MapEstimate] | None:
    """(the record the map is after, its landmarks): every page of one map query (one try
    each), or None if any is not answered or the map changed between pages."""
    ids, means, covs = [], [], []
    start, total, seq = 0, None, None
    while total is None or start < total:
        try:
            page = request(
                session, keys.map_(robot_id), b"", "map", timeout_s, f"{parameters}&start={start}"
            )
        except Refused:
            return None
        if page is None or (seq is not None and page["map_seq"] != seq):
            return None
        total, seq = page["total"], page["map_seq"]
        if page["ids"].shape[0] == 0 and start < total:
            return None
        ids.append(page["ids"])
        means.append(page["mean"])
        covs.append(page["cov"])
        start += page["ids"].shape[0]
    return seq, MapEstimate(
        np.concatenate(ids),
        np.concatenate(means).reshape(-1, 2),
        np.concatenate(covs).reshape(-1, 2, 2),
    )


def refresh_map(
    session, robot_id, fallback: Fallback, link: CloudLink, every_s, stop, awake=None
) -> None:
    """Keep the fallback's copy of the cloud's map fresh while the link is up: the landmarks
    within FALLBACK_MAP_RADIUS_M of the newest cloud pose (all of a small map, the
    neighbourhood of a large one), page by page; a refresh that fails is skipped whole.
    `awake`: a callable, False while the robot keeps its radio asleep (the `energy` policy
    computing onboard): no refresh then. The bytes of the pages go to `link.received_bytes` (their
    arrays' bytes: the energy's count, docs/energy.md)."""
    while not stop.wait(every_s):
        if link.net is not None and (link.net.up.cfg.out(link.now())):
            continue
        if awake is not None and not awake():
            continue
        newest = link.poses.get(link.newest_pose)
        if newest is None:
            continue
        x, y = float(newest.mean[0]), float(newest.mean[1])
        got = map_pages(session, robot_id, f"near={x!r},{y!r}&radius={FALLBACK_MAP_RADIUS_M}", 2.0)
        if got is not None:
            lm = got[1]
            n_bytes = lm.ids.nbytes + lm.means.nbytes + lm.covs.nbytes
            link.received_bytes.append((link.now(), n_bytes))
            fallback.set_map(lm)
