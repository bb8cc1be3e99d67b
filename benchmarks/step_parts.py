"""The parts of one observation step that the services run, each timed alone, in this process.

    python -m benchmarks.step_parts [--particles 10000 100000] [--association known|unknown]
        [--leaf B] [--fanout F]

The filter (drawing first) runs onboard over the first 30 s of example_webmap, then the next
frame with observations is split as the cloud splits it: the tracker's job encode and the
worker's decode, the tracker's conclusion, and the mapper's `apply_record` with its EKF
updates and its writes to the store apart. Medians of 15 calls after one, in ms, with freed
memory kept as the services keep it (`fastslam.apps.memory`). The live services take two to
five times these (docs/benchmarks.md): these say what a part costs, not what it costs there.
"""

from __future__ import annotations

import argparse

import numpy as np

from benchmarks.bench_step import SCENARIO, time_calls
from fastslam.apps.memory import keep_freed_memory
from fastslam.core.coast import coast_moves
from fastslam.core.config import FilterConfig
from fastslam.core.estimate import pose_estimate
from fastslam.core.filter import caught_up, step
from fastslam.core.kernels import map_update_kernel
from fastslam.core.mapping import apply_record, known_slots, map_slices, update_map
from fastslam.core.motion import predict
from fastslam.core.resampling import draw_ancestors
from fastslam.core.rng import Stream, normals
from fastslam.core.state import initial_state
from fastslam.core.store import StoreLayout
from fastslam.core.tracking import associate, conclude_drawn, sample_and_weigh
from fastslam.net import wire
from fastslam.net.messages import job_fields, record_fields
from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate

WARMUP_FRAMES = 1200  # 30 s at 25 ms


def after_warmup(particles: int, association: str = "known", layout: StoreLayout | None = None):
    """The recording, the filter's configuration (drawing first), its state after the first
    30 s of example_webmap, and the next frame with observations."""
    rec = simulate(load_scenario(SCENARIO), 1, max_time_s=40.0)
    cfg = FilterConfig(particles=particles, seed=1, order="draw_first", association=association)
    state = initial_state(rec.robot, cfg, layout=layout)
    for frame in rec.frames[:WARMUP_FRAMES]:
        state, _ = step(state, frame, rec.robot, cfg)
    return rec, cfg, state, next(f for f in rec.frames[WARMUP_FRAMES:] if len(f.z))


def parts(particles: int, association: str, layout: StoreLayout) -> dict[str, float]:
    rec, cfg, state, frame = after_warmup(particles, association, layout)
    sensor = rec.robot.sensor
    motion = rec.robot.motion
    now = caught_up(state, motion)
    poses, pose_cov = predict(now.poses, now.pose_cov, frame.control, frame.dt_s, motion)
    # The job as the tracker sends it: known association, the poses as last drawn and the
    # frames since (the worker predicts); unknown, the poses it predicted for the mapper.
    if association == "known":
        moves = coast_moves(state.coast, frame.control, frame.dt_s)
        job_rows = (state.poses, state.pose_cov[:0], moves)
    else:
        job_rows = (poses, pose_cov, (np.zeros((0, 2)), np.zeros(0)))
    slices = map_slices(state, poses, frame.z_ids, sensor, cfg.association, cfg.candidate_margin_m)
    assoc, seen_mean, seen_cov = associate(poses, pose_cov, frame.z, slices, sensor, cfg)
    draws = normals(cfg.seed, Stream.PROPOSAL, frame.seq, np.arange(particles), 3)
    sample = sample_and_weigh(
        poses, pose_cov, frame.z, assoc, seen_mean, seen_cov, sensor, cfg, draws
    )
    done = conclude_drawn(state.log_w, sample, assoc, frame.seq, frame.z, frame.z_ids, cfg)
    record = done.record

    def ms(fn) -> float:
        fn()
        return 1e3 * time_calls(fn, 15)

    def job() -> bytes:
        fields = job_fields(
            "robot1", frame.seq, 0, particles, rec.robot, cfg, *job_rows, frame.z, slices, 0
        )
        return wire.encode("track_job", fields)

    job_bytes = job()
    out = {
        "job MB": len(job_bytes) / 1e6,
        "job encode": ms(job),
        "job decode": ms(lambda: wire.decode(job_bytes, "track_job")),
        "conclude_drawn": ms(
            lambda: conclude_drawn(state.log_w, sample, assoc, frame.seq, frame.z, frame.z_ids, cfg)
        ),
        "conclude_drawn: estimate": ms(lambda: pose_estimate(sample.poses, None, done.weights)),
        "conclude_drawn: resampling": ms(lambda: draw_ancestors(done.weights, frame.seq, cfg)),
        "apply_record": ms(lambda: apply_record(state, record, sensor, cfg)),
    }
    landmarks = state.landmarks
    if association == "known":
        slots, _ = known_slots(state.ids, record.z_ids)
        mean, cov, _ = landmarks.grid(slots)
        out["apply_record: reading (grid)"] = ms(lambda: landmarks.grid(slots))
        # The mapper's, with the slices it served for the frame (drawing first: the record's
        # rows are before resampling, so the slices as served).
        out["apply_record with the served slices"] = ms(
            lambda: apply_record(state, record, sensor, cfg, (mean, cov))
        )
        out["apply_record: update_map"] = ms(
            lambda: update_map(landmarks, record.poses, record.z, assoc, mean, cov, sensor)
        )
        n = int(assoc.associated.sum() + assoc.new.sum())
        written = (np.empty(n, np.int64), np.empty(n, np.int64), np.empty((n, 2)))
        written += (np.empty((n, 2, 2)),)
        kernel_args = (
            np.ascontiguousarray(record.poses),
            np.ascontiguousarray(record.z),
            assoc.associated,
            assoc.new,
            np.ascontiguousarray(assoc.slots, dtype=np.int64),
            mean,
            cov,
            np.ascontiguousarray(sensor.obs_covs(record.z)),
        )
        out["update_map: EKF updates"] = ms(lambda: map_update_kernel(*kernel_args, *written))
        out["update_map: store writes"] = ms(lambda: landmarks.write(*written))
        out["landmark updates"] = n
    if record.ancestors is not None:
        out["apply_record: ancestry"] = ms(lambda: landmarks.select(record.ancestors))
    record_bytes = wire.encode("record", record_fields(record, frame.seq - 1))
    out["record MB"] = len(record_bytes) / 1e6
    out["record encode"] = ms(lambda: wire.encode("record", record_fields(record, frame.seq - 1)))
    out["record decode"] = ms(lambda: wire.decode(record_bytes, "record"))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--particles", type=int, nargs="+", default=[10_000, 100_000])
    parser.add_argument("--association", choices=("known", "unknown"), default="known")
    parser.add_argument("--leaf", type=int, default=StoreLayout().leaf, help="store leaf size")
    parser.add_argument("--fanout", type=int, default=StoreLayout().fanout, help="store fanout")
    args = parser.parse_args()
    layout = StoreLayout(leaf=args.leaf, fanout=args.fanout)
    keep_freed_memory()
    table = {p: parts(p, args.association, layout) for p in args.particles}
    names = list(next(iter(table.values())))
    print(
        f"{args.association} association, drawing first; store leaves of {layout.leaf}, "
        f"fanout {layout.fanout}; ms unless named"
    )
    print()
    print("| part | " + " | ".join(f"P = {p:,}" for p in args.particles) + " |")
    print("|---|" + "---:|" * len(args.particles))
    for name in names:
        cells = [table[p].get(name, float("nan")) for p in args.particles]
        shown = [f"{c:,.0f}" if name == "landmark updates" else f"{c:.2f}" for c in cells]
        print(f"| {name} | " + " | ".join(shown) + " |")


if __name__ == "__main__":
    main()
