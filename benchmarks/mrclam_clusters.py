"""What unknown association can do on MRCLAM Dataset 6, whose landmarks stand in clusters
(docs/accuracy.md, "MRCLAM's landmarks stand in clusters").

    python -m benchmarks.mrclam_clusters --seeds 3 [--robots 1 2 3 4 5] [--dataset DIR]

Per robot and filter seed, three runs at 100 particles: known association; known association
with each landmark's identity replaced by its cluster's (landmarks closer than `--within-m`,
joined transitively: association that is right up to the cluster and no better); and unknown
association with `--gate-accept` / `--gate-new` / `--existence-miss` (Victoria Park's gates by
default, as in docs/accuracy.md), where the heaviest particle's associations are checked
against the data's identities: the share that agrees with the identity its landmark slot was
most often given, and the share within that identity's cluster. For every landmark created
after the first minute, the position error of the estimate and the spread of the particles
(the root of the trace of their position covariance) at that frame: a duplicate made where
the particles are sure of a pose that is wrong.
"""

from __future__ import annotations

import argparse
import statistics
from collections import Counter, defaultdict
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np

from fastslam.core.config import FilterConfig
from fastslam.core.filter import step
from fastslam.core.frames import Recording, truncate
from fastslam.core.state import initial_state
from fastslam.evaluation.runner import evaluate, run_filter
from fastslam.sources.mrclam import MRCLAM_ROBOT_MODEL, load_mrclam

ROOT = Path(__file__).parents[1]
SETTLE_S = 60.0


def clusters(points: np.ndarray, within_m: float) -> np.ndarray:
    """`(L,)` cluster labels of `points (L, 2)`: single linkage, points closer than
    `within_m` share a label (the lowest index of the cluster)."""
    near = np.linalg.norm(points[:, None] - points[None], axis=2) < within_m
    labels = np.arange(points.shape[0])
    changed = True
    while changed:  # propagate the least label along the links (L is 15)
        lowest = np.where(near, labels[None, :], labels.size).min(axis=1)
        changed = bool((lowest < labels).any())
        labels = np.minimum(labels, lowest)
    return labels


def with_cluster_ids(recording: Recording, cluster_of: dict[int, int]) -> Recording:
    frames = [
        replace(f, z_ids=np.array([cluster_of.get(int(k), int(k)) for k in f.z_ids], np.int64))
        for f in recording.frames
    ]
    return replace(recording, frames=frames)


def association_check(recording: Recording, cfg: FilterConfig, cluster_of: dict[int, int]):
    """Unknown association over `recording` (the run that `run_filter` scores, stepped again
    here to see each frame's association): the shares of the heaviest particle's associations
    that agree with the identity and with the cluster, and the pose errors and particle
    spreads `(lists, m)` at the frames where it created landmarks after SETTLE_S."""
    state = initial_state(recording.robot, cfg)
    t0 = recording.frames[0].t_s
    pairs: list[tuple[int, int]] = []
    errors, spreads = [], []
    for i, frame in enumerate(recording.frames):
        state, info = step(state, frame, recording.robot, cfg)
        if info.association is None:
            continue
        a, best = info.association, int(np.argmax(info.weights))
        for j, identity in enumerate(frame.z_ids.tolist()):
            if identity not in cluster_of:
                continue
            if a.associated[best, j]:
                pairs.append((int(a.slots[best, j]), identity))
            elif a.new[best, j] and frame.t_s - t0 > SETTLE_S:
                errors.append(np.linalg.norm(info.estimate.mean[:2] - recording.truth_poses[i, :2]))
                spreads.append(float(np.sqrt(np.trace(np.cov(state.poses[:, :2].T)))))
    given = defaultdict(Counter)
    for slot, identity in pairs:
        given[slot][identity] += 1
    usual = {slot: c.most_common(1)[0][0] for slot, c in given.items()}
    same_id = np.mean([usual[s] == t for s, t in pairs]) if pairs else np.nan
    same_cluster = (
        np.mean([cluster_of[usual[s]] == cluster_of[t] for s, t in pairs]) if pairs else np.nan
    )
    return same_id, same_cluster, errors, spreads


def _mean(values: list) -> str:
    return f"{statistics.mean(values):.2f}"


def _median(values: list) -> str:
    return f"{statistics.median(values):.3f}" if values else "-"


def add_mrclam_arguments(parser: argparse.ArgumentParser, seeds: int) -> None:
    """The options of the MRCLAM association benchmarks: filter seeds 0 to `--seeds` - 1,
    robots, particles, unknown association's gates and pruning (Victoria Park's by default),
    and the data."""
    parser.add_argument("--seeds", type=int, default=seeds)
    parser.add_argument("--robots", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    parser.add_argument("--particles", type=int, default=100)
    parser.add_argument("--gate-accept", type=float, default=9.21)
    parser.add_argument("--gate-new", type=float, default=50.0)
    parser.add_argument("--existence-miss", type=float, default=0.15)
    parser.add_argument("--max-time-s", type=float, default=None)
    parser.add_argument("--dataset", type=Path, default=None)


def unknown_settings(args: argparse.Namespace) -> dict:
    """FilterConfig's unknown association settings from `add_mrclam_arguments`' options."""
    return {
        "association": "unknown",
        "gate_accept": args.gate_accept,
        "gate_new": args.gate_new,
        "existence_miss": args.existence_miss,
    }


def recordings(args: argparse.Namespace) -> Iterator[tuple[int, Recording]]:
    """Each robot of `--robots` and its recording (cut at `--max-time-s`)."""
    directory = args.dataset or ROOT.parent / "shared" / "datasets" / "mrclam" / "MRCLAM_Dataset6"
    for robot in args.robots:
        recording = load_mrclam(directory, robot, MRCLAM_ROBOT_MODEL)
        if args.max_time_s is not None:
            recording = truncate(recording, args.max_time_s)
        yield robot, recording


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_mrclam_arguments(parser, seeds=3)
    parser.add_argument("--within-m", type=float, default=0.5)
    args = parser.parse_args()
    unknown = unknown_settings(args)
    print(
        "| robot | known ATE m | cluster-known ATE m | unknown ATE m | unknown landmarks "
        "| same identity | same cluster | new after 60 s: pose error m | particle spread m |"
    )
    print("|---:|---:|---:|---:|---|---:|---:|---:|---:|")
    for robot, recording in recordings(args):
        ids = recording.truth_landmark_ids.tolist()
        labels = clusters(recording.truth_landmarks, args.within_m)
        cluster_of = {identity: ids[labels[k]] for k, identity in enumerate(ids)}
        clustered = with_cluster_ids(recording, cluster_of)
        rows = defaultdict(list)
        for seed in range(args.seeds):
            known = FilterConfig(particles=args.particles, seed=seed, association="known")
            rows["known"].append(evaluate(run_filter(recording, known, False))["ate_rmse_m"])
            m = evaluate(run_filter(clustered, known, False))
            rows["cluster"].append(m["ate_rmse_m"])
            cfg = FilterConfig(particles=args.particles, seed=seed, **unknown)
            m = evaluate(run_filter(recording, cfg, False))
            rows["unknown"].append(m["ate_rmse_m"])
            rows["landmarks"].append(m["landmarks_mapped"])
            same_id, same_cluster, errors, spreads = association_check(recording, cfg, cluster_of)
            rows["same_id"].append(same_id)
            rows["same_cluster"].append(same_cluster)
            rows["errors"] += errors
            rows["spreads"] += spreads

        print(
            f"| {robot} | {_mean(rows['known'])} | {_mean(rows['cluster'])} | "
            f"{_mean(rows['unknown'])} | {', '.join(map(str, rows['landmarks']))} | "
            f"{_mean(rows['same_id'])} | {_mean(rows['same_cluster'])} | "
            f"{_median(rows['errors'])} | {_median(rows['spreads'])} |",
            flush=True,
        )
    print(f"\n{len(set(cluster_of.values()))} clusters of {len(ids)} landmarks")


if __name__ == "__main__":
    main()
