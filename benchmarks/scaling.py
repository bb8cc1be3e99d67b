"""A scaling model of the cloud's observation step, built from measured parts and checked
against whole cloud runs (docs/benchmarks.md, "The scaling model").

    python -m benchmarks.scaling [--particles 10000] [--workers 1 2] [--predict 4 8 16 32 64]
                                 [--order draw_first] [--max-time-s 20]

The parts, measured in this run:
- per shard of s = P / n particles, in this process: the tracker's encode of the job and decode
  of the result, the worker's decode of the job, and its compute on the maps it keeps (which
  begins with bringing them up to the record before and ends with the result's encode), on a
  real job: the filter's state after 30 s of example_webmap (seed 1), one observation step
  through n workers, and the job of the next observation frame, as the tracker shards it;
- the transport: a Zenoh `get` between two service sessions on loopback (peers linked
  directly, as the tracker and the workers are), timed over request and reply sizes,
  fitted as t0 + bytes / bandwidth;
- the rest of an observation step (robot to tracker and back, the conclusion, the pose): a
  whole cloud (`fastslam demo`) with one worker, its observation steps' latency p50 minus the
  model's job round trip for one shard.
Moving maps at resampling (a worker's fetch of parents from other workers' rows) is left out:
most observation steps do not resample, and those that do move about 1 % of the rows
(`python -m benchmarks.migration`).

The job round trip with n shards, each on its own host: the tracker encodes the n jobs and
decodes the n results one after another, and the shards travel and compute at once:
    RT(n) = n (encode(s) + decode_result(s)) + t0 + bytes(s) / bandwidth + decode(s) + compute(s)
and an observation step takes rest + RT(n). The model's n = 2 (and any other measured n) is
checked against a whole cloud with that many workers; on this 2-core machine two workers
have the cores to themselves while the tracker waits for them.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.bench_step import time_calls
from benchmarks.cloud_latency import read_latency
from benchmarks.held_local import LocalCloud
from fastslam.apps import demo
from fastslam.core.config import FilterConfig
from fastslam.core.filter import step
from fastslam.core.state import initial_state
from fastslam.net import wire
from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate
from particle_workers.service import compute_held

SCENARIO = Path(__file__).parents[1] / "tests" / "data" / "example_webmap.json"
ECHO_KEY = "bench/echo"


def median_s(fn, repeats: int = 15) -> float:
    """The median time of `fn()` after one call to warm it up."""
    fn()
    return time_calls(fn, repeats)


def shard_parts(particles: int, order: str, shards: list[int]) -> dict[int, dict[str, float]]:
    """Per shard count n: seconds to encode the job, decode it, compute, decode the result,
    and the job's and result's bytes, for shard 0 of n, on the workers' kept maps: the
    filter's state after 30 s of example_webmap, then one observation step through n workers
    in this process (the tracker's jobs, the workers' computation, the conclusion), then the
    next observation frame's job, whose compute brings the worker's maps up to that step's
    record before it tracks: drawing first, only the resampling and the few parents from
    other workers, the rows' own update made between the jobs (`HeldMaps.update_idle`, off
    the step's path)."""
    rec = simulate(load_scenario(SCENARIO), 1, max_time_s=40.0)
    cfg = FilterConfig(particles=particles, seed=1, order=order)
    state = initial_state(rec.robot, cfg)
    for frame in rec.frames[:1200]:
        state, info = step(state, frame, rec.robot, cfg)
        if info.record is not None:
            last = info.record.seq
    obs = [i for i in range(1200, len(rec.frames)) if len(rec.frames[i].z)][:2]
    out = {}
    for n in shards:
        cloud = LocalCloud(rec.robot, cfg, state, last, n)
        onboard = state
        for frame in rec.frames[1200 : obs[1]]:
            onboard, _ = step(onboard, frame, rec.robot, cfg)
            cloud.frame(frame, onboard)
        data = cloud.jobs(rec.frames[obs[1]])[0]
        decoded = wire.decode(data, "held_job")
        worker = cloud.workers[0]
        kept = worker.snapshot()

        def held_compute(d=decoded, w=worker, k=kept):
            w.restore(k)  # the maps as before this job, each time
            return compute_held(d, w)

        result = held_compute()
        out[n] = {
            "encode": median_s(lambda d=decoded: wire.encode("held_job", dict(d.fields))),
            "decode": median_s(lambda j=data: wire.decode(j, "held_job")),
            "compute": median_s(held_compute),
            "decode_result": median_s(lambda r=result: wire.decode(r, "track_result")),
            "bytes": len(data) + len(result),
            "rows": decoded["hi"] - decoded["lo"],
        }
    return out


def echo(connect: str) -> None:
    """A queryable answering each query with as many bytes as its payload's first 8 say."""
    from fastslam.net.transport import open_service

    session = open_service(connect)

    def answer(query):
        size = int.from_bytes(query.payload.to_bytes()[:8], "little")
        query.reply(ECHO_KEY, bytes(size))

    queryable = session.declare_queryable(ECHO_KEY, answer)
    print("echo ready", flush=True)
    sys.stdin.read()  # until the parent closes our stdin
    queryable.undeclare()
    session.close()


def transport_fit(sizes: list[int]) -> tuple[float, float]:
    """(t0 seconds, bytes per second) of a get with request and reply of the given total
    size, split evenly, between two service sessions on loopback (peers linked directly, as
    the tracker and the workers are)."""
    from benchmarks.loopback import peer, router
    from fastslam.net.transport import open_service

    with router() as endpoint, peer("benchmarks.scaling", "--echo", endpoint):
        session = open_service(endpoint)
        warm = (8).to_bytes(8, "little")
        deadline = time.monotonic() + 10.0
        while not any(r.ok is not None for r in session.get(ECHO_KEY, payload=warm, timeout=1.0)):
            if time.monotonic() > deadline:  # the echo's queryable never became reachable
                raise TimeoutError("no echo")
        times = []
        for size in sizes:
            payload = (size // 2).to_bytes(8, "little") + bytes(max(size // 2 - 8, 0))

            def get(p=payload):
                replies = list(session.get(ECHO_KEY, payload=p, timeout=10.0))
                assert replies and replies[0].ok is not None

            times.append(median_s(get, 30))
        session.close()
    slope, t0 = np.polyfit(np.array(sizes, dtype=float), np.array(times), 1)
    return float(t0), float(1.0 / slope)


def cloud_p50(particles: int, workers: int, order: str, max_time_s: float) -> dict[str, float]:
    """A whole cloud with `workers` workers, p50 over its observation steps (s): latency and
    transport (robot to tracker and back)."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "demo"
        demo.run(
            scenario=SCENARIO,
            workers=workers,
            particles=particles,
            seed=1,
            out=out,
            max_time_s=max_time_s,
            tracker_args=["--order", order],
        )
        lat = read_latency(out / "latency.csv")
    obs = lat["observations"] > 0
    parts = ("latency", "transport")
    return {k: float(np.percentile(lat[f"{k}_s"][obs], 50)) for k in parts}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--particles", type=int, default=10000)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--predict", type=int, nargs="+", default=[4, 8, 16, 32, 64])
    parser.add_argument("--order", choices=("resample_first", "draw_first"), default="draw_first")
    parser.add_argument("--max-time-s", type=float, default=20.0)
    parser.add_argument("--echo", metavar="ENDPOINT", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.echo:
        echo(args.echo)
        return
    shards = sorted({1, *args.workers, *args.predict})
    parts = shard_parts(args.particles, args.order, shards)
    t0, bandwidth = transport_fit([1_000, 100_000, 500_000, 1_000_000, 2_000_000])
    measured = {n: cloud_p50(args.particles, n, args.order, args.max_time_s) for n in args.workers}

    def round_trip(n: int) -> float:
        s = parts[n]
        return (
            n * (s["encode"] + s["decode_result"])
            + t0
            + s["bytes"] / bandwidth
            + s["decode"]
            + s["compute"]
        )

    one = measured[1]
    rest = one["latency"] - round_trip(1)
    print(
        f"P = {args.particles:,}, order {args.order}; transport t0 {t0 * 1e3:.2f} ms, "
        f"{bandwidth / 1e6:.0f} MB/s; the rest of a step (one worker's run minus the model's "
        f"round trip) {rest * 1e3:.2f} ms: robot-tracker transport "
        f"{one['transport'] * 1e3:.2f}, the tracker's own {(rest - one['transport']) * 1e3:.2f}; "
        "times in ms\n"
    )
    print(
        "| workers | rows per shard | encode + decode result x n | transport | worker decode "
        "| compute | round trip | step, model | step, measured | speedup, model |"
    )
    print("|---:" * 10 + "|")
    for n in shards:
        s = parts[n]
        model = rest + round_trip(n)
        got = f"{measured[n]['latency'] * 1e3:.2f}" if n in measured else "-"
        print(
            f"| {n} | {s['rows']:,} | {n * (s['encode'] + s['decode_result']) * 1e3:.2f} | "
            f"{(t0 + s['bytes'] / bandwidth) * 1e3:.2f} | {s['decode'] * 1e3:.2f} | "
            f"{s['compute'] * 1e3:.2f} | {round_trip(n) * 1e3:.2f} | {model * 1e3:.2f} | {got} | "
            f"{(rest + round_trip(1)) / model:.2f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
