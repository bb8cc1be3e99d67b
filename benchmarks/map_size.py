"""Does a tracking step grow with the map? Time the pieces of one observation step with M
landmarks in every particle's map (shared by all, as a prior map is; the 35 within reach
changed in each particle) and the same two in view.

    python -m benchmarks.map_size [--particles 100 1000] [--landmarks 35 500 5000]

The pieces are the ones the services run (fastslam.core.mapping, fastslam.core.tracking): the
mapper's slices for the frame (known: by identity; unknown: the candidates in range), a worker's
association + proposal + weight, the tracker's weighing, resampling and draw, and, off the
tracking path, the mapper's application of the step record (landmark updates, following the
ancestry). The robot stands at the origin with 35 landmarks within 25 m; the other M - 35
lie on a grid 1 km away, out of range.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from fastslam.core.config import FilterConfig, RobotModel
from fastslam.core.frames import Frame
from fastslam.core.identities import IdTable
from fastslam.core.mapping import apply_record, map_slices
from fastslam.core.observation import observe
from fastslam.core.state import ParticleState
from fastslam.core.store import Landmarks
from fastslam.core.tracking import conclude, track_particles

NEAR = 35


def synthetic_state(p: int, m: int, rng: np.random.Generator, association: str) -> ParticleState:
    """M landmarks shared by every particle (a prior map), the NEAR ones in reach changed in
    each particle (its own estimates of what it has seen)."""
    near = rng.uniform(-25, 25, (NEAR, 2))
    side = int(np.ceil(np.sqrt(max(m - NEAR, 1))))
    grid = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2) * 5.0
    far = 1000.0 + grid[: m - NEAR]
    truth = np.concatenate([near, far])[:m]
    cov = np.tile(np.eye(2) * 0.01, (m, 1, 1))
    shared = Landmarks.shared(p, truth, cov)
    k = min(NEAR, m)
    own = truth[None, :k] + rng.normal(0, 0.1, (p, k, 2))
    landmarks = shared.write(
        np.repeat(np.arange(p), k),
        np.tile(np.arange(k), p),
        own.reshape(-1, 2),
        np.tile(cov[:k], (p, 1, 1)),
    )
    poses = rng.normal(0, 0.05, (p, 3))
    return ParticleState(
        poses=poses,
        pose_cov=np.tile(np.diag([0.01, 0.01, 0.001]), (p, 1, 1)),
        log_w=np.full(p, -np.log(p)),
        landmarks=landmarks,
        ids=IdTable.of(np.arange(m)) if association == "known" else None,
    ), truth


def median_ms(fn, repeats: int = 7) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times) * 1e3


def time_pieces(association: str, p: int, m: int) -> tuple[float, float, float, float]:
    """Median ms of: the mapper's slices, a worker's job, the tracker's conclusion, and the
    mapper's application of the record."""
    sensor = RobotModel().sensor
    state, truth = synthetic_state(p, m, np.random.default_rng(0), association)
    seen = [0, 1]
    z, _, _ = observe(np.zeros((1, 3)), truth[seen][None])
    frame = Frame.make(1, 0.2, 0.025, [3.0, 0.0], z[0], seen)
    # Threshold 1: every step resamples, so the record's application follows an ancestry.
    cfg = FilterConfig(particles=p, association=association, resample_threshold=1.0)
    margin = cfg.candidate_margin_m
    sl = map_slices(state, state.poses, frame.z_ids, sensor, association, margin)
    prop, assoc = track_particles(state.poses, state.pose_cov, frame.z, sl, sensor, cfg)
    record = conclude(state.log_w, prop, assoc, 1, frame.z, frame.z_ids, cfg).record
    return (
        median_ms(lambda: map_slices(state, state.poses, frame.z_ids, sensor, association, margin)),
        median_ms(lambda: track_particles(state.poses, state.pose_cov, frame.z, sl, sensor, cfg)),
        median_ms(lambda: conclude(state.log_w, prop, assoc, 1, frame.z, frame.z_ids, cfg)),
        median_ms(lambda: apply_record(state, record, sensor, cfg)),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--particles", type=int, nargs="+", default=[100, 1000])
    parser.add_argument("--landmarks", type=int, nargs="+", default=[35, 500, 5000])
    args = parser.parse_args()
    print(
        "| association | P | M | mapper slices ms | worker ms | tracker ms | tracking total ms "
        "| mapper apply ms |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for association in ("known", "unknown"):
        for p in args.particles:
            for m in args.landmarks:
                t_sl, t_w, t_c, t_a = time_pieces(association, p, m)
                print(
                    f"| {association} | {p:,} | {m:,} | {t_sl:.2f} | {t_w:.2f} | {t_c:.2f} | "
                    f"{t_sl + t_w + t_c:.2f} | {t_a:.2f} |",
                    flush=True,
                )


if __name__ == "__main__":
    main()
