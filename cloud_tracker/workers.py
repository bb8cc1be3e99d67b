"""The tracker's view of the particle workers: who is alive (Zenoh liveliness), and running
one frame's shards on them with retries, so a worker that dies mid-job costs a retry on
another worker, never a particle."""

from __future__ import annotations

import itertools
import logging
import threading
import time
from dataclasses import dataclass

import zenoh

from fastslam.net import keys, wire
from fastslam.net.messages import check_rows, tracked_from
from fastslam.net.transport import Counters, payload_bytes

log = logging.getLogger("cloud_tracker.workers")


class WorkerPool:
    """Live worker ids, kept current by a liveliness subscriber (history: those already up)."""

    def __init__(self, session: zenoh.Session) -> None:
        self._live: set[str] = set()
        self._cond = threading.Condition()
        self._sub = session.liveliness().declare_subscriber(
            keys.ALL_WORKERS, self._on_token, history=True
        )

    def _on_token(self, sample: zenoh.Sample) -> None:
        try:
            worker = keys.worker_of(str(sample.key_expr))
        except ValueError:
            return
        with self._cond:
            if sample.kind == zenoh.SampleKind.PUT:
                self._live.add(worker)
                log.info("worker %s joined (%d alive)", worker, len(self._live))
            else:
                self._live.discard(worker)
                log.info("worker %s left (%d alive)", worker, len(self._live))
            self._cond.notify_all()

    def live(self) -> list[str]:
        with self._cond:
            return sorted(self._live)

    def wait_any(self, stop: threading.Event, what: str, log_every_s: float = 5.0) -> list[str]:
        """The live workers, waiting (and saying so) while there are none; [] if stopped."""
        first = time.monotonic()
        said = False
        with self._cond:
            while not self._live and not stop.is_set():
                if not said or time.monotonic() - said >= log_every_s:
                    log.warning("no particle workers alive: %s waits for one", what)
                    said = time.monotonic()
                self._cond.wait(0.2)
            if said and self._live:
                log.info("workers back after %.1f s: %s resumes", time.monotonic() - first, what)
            return sorted(self._live)


@dataclass(frozen=True)
class Shard:
    lo: int
    hi: int
    job: bytes


def shard_bounds(particles: int, shards: int) -> list[tuple[int, int]]:
    """Contiguous row ranges of near-equal size."""
    shards = max(1, min(shards, particles))
    edges = [particles * i // shards for i in range(shards + 1)]
    return list(itertools.pairwise(edges))


def run_shards(
    session: zenoh.Session,
    pool: WorkerPool,
    shards: list[Shard],
    robot: str,
    seq: int,
    stop: threading.Event,
    counters: Counters,
    timeout_s: float,
    order: str,
    on_refusal=None,
) -> dict[int, wire.Message] | None:
    """Every shard's track_result, keyed by `lo`, each checked to carry what the step `order`
    needs (`tracked_from`); None if stopped first. `on_refusal(detail)` hears each worker's
    refusal of a job (its reason) before the job is retried."""
    done: dict[int, wire.Message] = {}
    todo = list(shards)
    rounds = 0
    while todo:
        live = pool.wait_any(stop, f"frame {seq} of robot {robot}")
        if not live:
            return None
        if rounds:
            counters.add("shard_retries", len(todo))
            log.warning("frame %d of %s: retrying %d shard(s) on %s", seq, robot, len(todo), live)
        flights = [
            (
                shard,
                worker,
                session.get(keys.worker_job(worker), payload=shard.job, timeout=timeout_s),
            )
            # A retried shard goes to another worker than last time where there is one.
            for shard, worker in zip(
                todo, (live[(i + rounds) % len(live)] for i in range(len(todo))), strict=True
            )
        ]
        rounds += 1
        todo = []
        for shard, worker, replies in flights:
            result = _first_valid(replies, shard, worker, robot, seq, counters, order, on_refusal)
            if result is None:
                todo.append(shard)
            else:
                done[shard.lo] = result
        if todo:
            stop.wait(0.01)
    return done


def _first_valid(
    replies, shard: Shard, worker: str, robot: str, seq: int, counters: Counters, order: str,
    on_refusal=None,
) -> wire.Message | None:  # fmt: skip
    result = None
    for answer in replies:
        if result is not None:
            continue
        if answer.ok is None:
            log.warning("worker %s, frame %d: %s", worker, seq, payload_bytes(answer.err)[:200])
            continue
        try:
            msg = wire.decode(answer.ok.payload.to_bytes(), ("track_result", "ack"))
            if msg.kind == "ack":
                if on_refusal is not None:
                    on_refusal(msg["detail"])
                raise wire.WireError(f"worker refused the job: {msg['detail']}")
            check_rows(msg, msg["log_weight"].shape[0])
            tracked_from(msg, order)
            held = msg["held_centre"].shape[0]
            if held not in (0, msg["slots"].shape[1]) or msg["held_spread"].shape[0] != held:
                raise wire.WireError("track_result: held moments of other observations")
            if (msg["robot"], msg["seq"], msg["lo"], msg["hi"]) != (robot, seq, shard.lo, shard.hi):
                raise wire.WireError("result for another job")
            result = msg
        except wire.WireError as exc:
            counters.add("bad_results")
            log.warning("worker %s, frame %d: %s", worker, seq, exc)
    if result is None:
        counters.add("failed_jobs")
    return result
