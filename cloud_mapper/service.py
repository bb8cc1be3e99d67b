"""The mapper: owns each robot's per-particle maps, applies step records strictly in order,
serves map slices to the tracker and the assembled map to anyone.

Six threads share one lock: the *receiver* validates, orders and acknowledges records (so the
tracker never waits for a landmark update), the *applier* applies them in sequence, the
*server* answers the tracker's slice queries and the *map server* everyone's map queries, both
from the newest applied map. (A map query may wait for a record the tracker has not sent yet;
on the slice server's thread that wait would hold up the very slices the tracker needs to
send it.) The *site server* answers other mappers about the sites this one serves, and the
*early merger* merges site sessions while they run (`--site-merge-s`). A slice request waits for
the map after record `min_seq` (staleness 0: the record just before it) and maps the tracker's
particles onto this map through the ancestry of the records received but not yet applied, so
tracking may run on a map a few steps old (the paper's "previous sub-optimal map").
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cloud_mapper.early import merge_while_running
from cloud_mapper.grants import SiteGrants
from cloud_mapper.map_queries import (
    READY_TIMEOUT_S,
    delete_reply,
    map_reply,
    merge_reply,
    open_site,
    robot_map_reply,
    site_open_reply,
    site_run_reply,
)
from cloud_mapper.priors import PriorMapRefused, PriorMaps
from cloud_mapper.rows import ApplierPriority, remember, rows_reply
from cloud_mapper.sites import SiteError, SiteStore
from cloud_mapper.slices import rows_through, seen_of, slices_reply
from fastslam.apps.viz import log_map
from fastslam.core.config import FilterConfig, RobotModel
from fastslam.core.estimate import MapEstimate, state_map
from fastslam.core.map_pack import BaseIndex
from fastslam.core.mapping import (
    KnownSlices,
    StepRecord,
    apply_record,
)
from fastslam.core.site import SiteMap
from fastslam.core.state import ParticleState, PriorMap, initial_state
from fastslam.core.warmup import warm_up
from fastslam.net import keys, wire
from fastslam.net.membership import Membership
from fastslam.net.messages import record_from
from fastslam.net.transport import Counters, Inbox, answer_queries, open_service, payload_bytes

log = logging.getLogger("cloud_mapper")

MAX_FUTURE_RECORDS = 10_000


@dataclass
class RobotMap:
    """One robot's maps. `state` is the map after record `seq` (-1: none yet); `received`
    holds acknowledged records after it, in order; `future` those that arrived early."""

    robot: str
    model: RobotModel
    cfg: FilterConfig
    state: ParticleState
    # What a start that resumes must match: model, cfg, prior map name, digest, site, version.
    session: tuple
    seq: int = -1
    received: deque[StepRecord] = field(default_factory=deque)
    future: dict[int, StepRecord] = field(default_factory=dict)
    applying: StepRecord | None = None
    # The assembled map of `state` (seq, MapEstimate): one computation per map, however many
    # pages are asked for.
    assembled: tuple[int, MapEstimate] | None = None
    # Known association: the slices last served (frame seq, the map's seq, KnownSlices), read
    # from the whole current map. The frame's record, applied to that same map, takes them
    # instead of reading its landmarks again (`seen`, as onboard): a fifth of the record's
    # application at P = 100,000 (docs/benchmarks.md).
    served: tuple[int, int, KnownSlices] | None = None
    # The maps after the newest records applied, (seq, state), for workers that fetch rows
    # (cloud_mapper.rows); the prior map and its index in the store, which packs leave out.
    history: deque[tuple[int, ParticleState]] = field(default_factory=deque)
    prior: PriorMap | None = None
    base: BaseIndex | None = None
    # The site the session started from ("": none) and that version of it, which the merge at
    # the end of the run subtracts; the merge's record and reply, once merged.
    site: str = ""
    site_start: SiteMap | None = None
    merged: tuple[int, bytes] | None = None
    # Merges while the run goes on (--site-merge-s): the record the last one was after, when
    # it was tried; held by each merge of the run, early or at its end, so they never cross.
    early_seq: int = -1
    early_t: float = field(default_factory=time.monotonic)
    merging: threading.Lock = field(default_factory=threading.Lock)

    @property
    def last_seq(self) -> int:
        """The newest record in order (applied, being applied or waiting)."""
        if self.received:
            return self.received[-1].seq
        if self.applying is not None:
            return self.applying.seq
        return self.seq

    def pending_ancestry(self) -> list[np.ndarray]:
        records = ([self.applying] if self.applying is not None else []) + list(self.received)
        return [r.ancestors for r in records if r.ancestors is not None]


@dataclass
class MapperStats:
    robots: dict[str, int]
    counters: dict[str, int]


def _log_state_map(log, robot: str, seq: int, state: ParticleState, association) -> None:
    log_map(log, robot, seq, None, state_map(state, association))


class Mapper:
    def __init__(
        self,
        session,
        stop: threading.Event,
        apply_delay_s: float = 0.0,
        viz=None,
        maps_dir: Path | None = None,
        members: Membership | None = None,
        state_dir: Path | None = None,
        grants: SiteGrants | None = None,
        site_merge_s: float = 0.0,
    ) -> None:
        self.session = session
        self.site_merge_s = site_merge_s  # 0: a run is merged into its site at its end only
        self.grants = grants  # cloud_mapper.grants; None: every robot may use every site
        self.members = members  # None: this mapper serves every robot
        self.priors = PriorMaps(maps_dir)
        self.sites = SiteStore(state_dir)  # cloud_mapper.sites; None: in memory only
        self.viz = viz  # fastslam.apps.viz.BackgroundLog, or None
        self.stop = stop
        self.apply_delay_s = apply_delay_s
        self.robots: dict[str, RobotMap] = {}
        self.cond = threading.Condition()
        self.counters = Counters()
        self.writes = Inbox()
        self.reads = Inbox()  # slice queries
        self.map_reads = Inbox()  # map queries
        # Other mappers' queries about the sites this one serves: on a thread of their own
        # that asks nothing of anyone, so two mappers asking each other cannot wait on each
        # other (cloud_mapper.map_queries.open_site, merge_run).
        self.site_reads = Inbox()
        # Each robot's newest merge into each site here: (site, robot, version started from,
        # last record, at its end) and its reply, so that a merge asked again (its reply
        # lost) is merged once. The newest only: a robot asks again for nothing older.
        self.site_runs: dict[tuple[str, str], tuple[tuple, bytes]] = {}
        self.priority = ApplierPriority()

    # receiver thread

    def receive(self) -> None:
        handlers = {"start": self._start, "record": self._record}
        answer_queries(self.writes, self.stop, handlers, log, self.counters)

    def _other(self, robot: str) -> bool:
        """Whether `robot` is another mapper instance's (its maps here, if any, are dropped)."""
        if self.members is None or self.members.mine(robot):
            return False
        with self.cond:
            if self.robots.pop(robot, None) is not None:
                log.info("robot %s: now mapped by %s", robot, self.members.owner(robot))
        return True

    def check_grant(self, robot: str, site: str) -> None:
        """SiteError unless `robot` is granted `site` (cloud_mapper.grants): its hello and
        merge come on its own keys, so the router cannot tell; this mapper acts for it."""
        why = None if self.grants is None else self.grants.refusal(robot, site)
        if why is not None:
            self.counters.add("sites_not_granted")
            raise SiteError(why)

    def _start(self, query, key: str) -> bytes | None:
        robot = keys.robot_of(key)
        if self._other(robot):
            return None
        msg = wire.decode_on_key(payload_bytes(query), "start", "robot", robot)
        model, cfg = wire.robot_from(msg), wire.filter_from(msg)
        prior, site, start = None, msg["site"], None
        try:
            if msg["prior_map"] and site:
                raise SiteError("a session starts from a prior map or from a site, not both")
            if msg["prior_map"]:
                prior = self.priors.get(msg["prior_map"], msg["prior_map_sha256"])
            if site:
                self.check_grant(robot, site)
                start = open_site(self, robot, site, cfg.association, msg["site_version"])
                prior = start.prior() if len(start) else None
        except (PriorMapRefused, SiteError) as exc:
            log.warning("robot %s: %s", robot, exc)
            return wire.ack(False, str(exc))
        version = -1 if start is None else start.version
        session = (model, cfg, msg["prior_map"], msg["prior_map_sha256"], site, version)
        started = {
            "robot": robot,
            "site_version": version,
            "site_landmarks": 0 if start is None else len(start),
        }
        with self.cond:
            rm = self.robots.get(robot)
            if msg["resume"] and rm is not None and rm.session == session:
                log.info("robot %s: maps kept, records up to %d", robot, rm.last_seq)
                return wire.encode("started", {**started, "last_seq": rm.last_seq})
        state = initial_state(model, cfg, prior)
        base = BaseIndex.of(state.landmarks) if prior is not None and prior.ids.size else None
        rm = RobotMap(robot, model, cfg, state, session, prior=prior, base=base, site=site)
        rm.site_start = start
        remember(rm, -1, state)
        with self.cond:
            self.robots[robot] = rm
            self.cond.notify_all()
        log.info(
            "robot %s: %d particles, %s association, %s",
            robot,
            cfg.particles,
            cfg.association,
            f"site {site} version {version} ({started['site_landmarks']} landmarks)"
            if site
            else f"prior map {msg['prior_map']} ({len(prior.ids)} landmarks)"
            if prior
            else "no prior map",
        )
        return wire.encode("started", {**started, "last_seq": -1})

    def _record(self, query, key: str) -> bytes | None:
        robot = keys.robot_of(key)
        if self._other(robot):
            return None
        msg = wire.decode(payload_bytes(query), "record")
        record = record_from(msg)
        with self.cond:
            rm = self.robots.get(robot)
            if rm is None:
                raise wire.WireError(f"{wire.NO_SESSION} {robot!r}")
            if record.poses.shape[0] != rm.cfg.particles:
                raise wire.WireError(
                    f"record has {record.poses.shape[0]} particles, robot has {rm.cfg.particles}"
                )
            last = rm.last_seq
            if record.seq <= last or record.seq in {r.seq for r in rm.future.values()}:
                self.counters.add("repeated_records")
                return wire.ack(True, "already have it")
            if msg["prev_seq"] != last:
                if msg["prev_seq"] < last:
                    raise wire.WireError(
                        f"record {record.seq} follows {msg['prev_seq']}, but {last} came since"
                    )
                if len(rm.future) >= MAX_FUTURE_RECORDS:
                    raise wire.WireError("too many records out of order")
                rm.future[msg["prev_seq"]] = record
                return wire.ack(True, "held until the records before it arrive")
            rm.received.append(record)
            while rm.received[-1].seq in rm.future:
                rm.received.append(rm.future.pop(rm.received[-1].seq))
            self.cond.notify_all()
        return wire.ack(True, "queued")

    # applier thread

    def apply(self) -> None:
        while not self.stop.is_set():
            with self.cond:
                self.priority.settle(self.robots)  # cloud_mapper.rows.ApplierPriority
                work = next((rm for rm in self.robots.values() if rm.received), None)
                if work is None:
                    self.cond.wait(0.2)
                    continue
                record = work.received.popleft()
                work.applying = record
                state, cfg, model = work.state, work.cfg, work.model
                served, work.served = (work.served, work.seq), None
            seen = seen_of(*served, record)  # outside the lock: it may copy the rows
            if self.apply_delay_s:
                self.stop.wait(self.apply_delay_s)  # stands for a slower mapper (study, tests)
            try:
                new_state = apply_record(state, record, model.sensor, cfg, seen)
                self.counters.add("records_with_served_slices" if seen else "records_read_again")
            except (ValueError, IndexError) as exc:
                # A record that passed decoding but does not fit this map: keep the map as it
                # is and go on (the step is lost for the map, and said so).
                self.counters.add("bad_records")
                log.error("robot %s: record %d not applied: %s", work.robot, record.seq, exc)
                new_state = state
            except Exception:
                # A bug here: going on would serve maps that skipped a record, and ending
                # only this thread would leave a mapper that holds its token and never
                # answers ("not ready"). Stop the mapper instead: its token goes, a
                # supervisor restarts it or another instance takes its robots, and the
                # tracker sends their records again (docs/ARCHITECTURE.md, "Crashes").
                log.exception(
                    "robot %s: record %d: the applier failed; the mapper stops",
                    work.robot,
                    record.seq,
                )
                self.counters.add("applier_errors")
                self.stop.set()
                return
            with self.cond:
                if self.robots.get(work.robot) is work:
                    work.state, work.seq, work.applying = new_state, record.seq, None
                    remember(work, record.seq, new_state)
                self.cond.notify_all()
            if self.viz is not None:  # the map is computed and logged on the logging thread
                self.viz.put(_log_state_map, work.robot, record.seq, new_state, cfg.association)

    # server thread

    def serve(self) -> None:
        handlers = {"slices": self._slices, "rows": self._rows}
        answer_queries(self.reads, self.stop, handlers, log, self.counters)

    # map server thread

    def serve_maps(self) -> None:
        handlers = {
            "map": lambda q, k: robot_map_reply(self, q, k),
            "site_merge": lambda q, k: merge_reply(self, q, k),
            "site_map": lambda q, k: map_reply(self, q, k),
            "site_delete": lambda q, k: delete_reply(self, q, k),
        }
        answer_queries(self.map_reads, self.stop, handlers, log, self.counters)

    # site server thread

    def serve_sites(self) -> None:
        handlers = {
            "site_open": lambda q, k: site_open_reply(self, q, k),
            "site_run": lambda q, k: site_run_reply(self, q, k),
        }
        answer_queries(self.site_reads, self.stop, handlers, log, self.counters)

    def _ready(
        self, robot: str, min_seq: int, received: int = -1, wait_s: float = READY_TIMEOUT_S
    ) -> RobotMap:
        """The robot's maps once the map after record `min_seq` is applied and every record
        up to `received` has arrived (so that the ancestry of those not yet applied is
        complete); refused if that takes more than `wait_s`."""

        def ready() -> bool:
            rm = self.robots.get(robot)
            return rm is None or (rm.seq >= min_seq and rm.last_seq >= received)

        with self.cond:
            waited = self.cond.wait_for(ready, timeout=wait_s)
            rm = self.robots.get(robot)
            if rm is None:  # never started here, or started before this mapper restarted
                raise wire.WireError(f"{wire.NO_SESSION} {robot!r}")
            if not waited and rm.last_seq < received:  # sent to another instance, or lost
                raise wire.WireError(
                    f"{wire.RECORDS_MISSING} {robot!r}: records up to {received} asked for, "
                    f"up to {rm.last_seq} here"
                )
            if not waited:
                raise wire.WireError(
                    f"map after record {min_seq} with records up to {received} not ready (the "
                    f"map after record {rm.seq}, records up to {rm.last_seq})"
                )
            return rm

    def _slices(self, query, key: str) -> bytes | None:
        robot = keys.robot_of(key)
        if self._other(robot):
            return None
        msg = wire.decode(payload_bytes(query), "slice_request")
        # The tracker's particles have followed the ancestry of every record up to
        # `last_record`: wait until all of them are here, applied or not.
        rm = self._ready(robot, msg["min_seq"], msg["last_record"])
        with self.cond:
            state, seq, ancestry = rm.state, rm.seq, rm.pending_ancestry()
        rows = rows_through(ancestry, state.particles)
        reply, slices, whole = slices_reply(state, rm.cfg, rm.model, msg, seq, rows)
        if whole and isinstance(slices, KnownSlices):
            with self.cond:
                rm.served = (msg["seq"], seq, slices)
        return reply

    def _rows(self, query, key: str) -> bytes | None:
        robot = keys.robot_of(key)
        if self._other(robot):
            return None
        msg = wire.decode_on_key(payload_bytes(query), "rows_request", "robot", robot)
        with self.cond:
            self.priority.want(robot, msg["map_seq"])
        rm = self._ready(robot, msg["map_seq"])
        with self.cond:
            history = list(rm.history)
        self.counters.add("rows_served", msg["rows"].shape[0])
        return rows_reply(rm, history, msg)


def run(
    connect: str = "tcp/127.0.0.1:7447",
    stop: threading.Event | None = None,
    config_file=None,
    service_id: str | None = None,
    apply_delay_s: float = 0.0,
    viz=None,
    maps_dir: Path | None = None,
    direct: bool = True,
    state_dir: Path | None = None,
    grants: SiteGrants | None = None,
    site_merge_s: float = 0.0,
) -> MapperStats:
    """Serve every robot's maps until `stop` is set. `apply_delay_s` delays each record's
    application, standing for a slower mapper (the staleness study); `maps_dir` holds the
    prior maps that robots may name; `state_dir` the site maps (cloud_mapper.sites; None:
    they are kept in memory only); `grants` which robots may use which sites (None: all
    of them); `site_merge_s` how often a site session's map is merged while it runs (0: at
    its end only)."""
    stop = stop or threading.Event()
    warm_up()  # compiled kernels ready before this service says it is
    session = open_service(connect, config_file, direct, stop)
    service_id = service_id or f"m{uuid.uuid4().hex[:8]}"
    members = Membership(session, "mapper", service_id)
    mapper = Mapper(
        session, stop, apply_delay_s, viz, maps_dir, members, state_dir, grants, site_merge_s
    )
    threads = [
        threading.Thread(target=fn, name=f"mapper-{fn.__name__}", daemon=True)
        for fn in (
            mapper.receive,
            mapper.apply,
            mapper.serve,
            mapper.serve_maps,
            mapper.serve_sites,
            lambda: merge_while_running(mapper),
        )
    ]
    held: list = []
    try:
        # Declared entities live as long as their Python objects: hold them.
        held += [
            session.declare_queryable(keys.ALL_MAPPER_STARTS, mapper.writes.callback("start")),
            session.declare_queryable(keys.ALL_MAPPER_RECORDS, mapper.writes.callback("record")),
            session.declare_queryable(keys.ALL_MAPPER_SLICES, mapper.reads.callback("slices")),
            session.declare_queryable(keys.ALL_MAPPER_ROWS, mapper.reads.callback("rows")),
            session.declare_queryable(keys.ALL_MAPS, mapper.map_reads.callback("map")),
            session.declare_queryable(
                keys.ALL_SITE_MERGES, mapper.map_reads.callback("site_merge")
            ),
            session.declare_queryable(keys.ALL_SITE_MAPS, mapper.map_reads.callback("site_map")),
            session.declare_queryable(
                keys.ALL_SITE_DELETES, mapper.map_reads.callback("site_delete")
            ),
            session.declare_queryable(
                keys.ALL_MAPPER_SITE_OPENS, mapper.site_reads.callback("site_open")
            ),
            session.declare_queryable(
                keys.ALL_MAPPER_SITE_MERGES, mapper.site_reads.callback("site_run")
            ),
            session.liveliness().declare_token(keys.service_token("mapper", service_id)),
        ]
        for t in threads:
            t.start()
        log.info("mapper ready")
        stop.wait()
    finally:
        # Two seconds for all of them (the applier may be in a record, at idle priority on a
        # loaded machine): the stop's own grace is the demo's and the tests' (STOP_GRACE_S).
        until = time.monotonic() + 2.0
        for t in threads:
            t.join(timeout=max(until - time.monotonic(), 0.0))
        with mapper.cond:
            robots = {r: rm.seq for r, rm in mapper.robots.items()}
        stats = MapperStats(robots, mapper.counters.snapshot())
        # Said before the session closes: a close that does not return (a peer gone at the
        # same moment) still leaves the counts in the log when the process is killed.
        log.info("mapper stopping: %s %s", stats.robots, stats.counters)
        held.clear()
        session.close()
    return stats
