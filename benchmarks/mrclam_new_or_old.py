"""The new-or-old decision on MRCLAM Dataset 6: unknown association told only that
(docs/accuracy.md, "The new-or-old decision, given").

    python -m benchmarks.mrclam_new_or_old --seeds 5 [--robots 1 2 3 4 5] [--dataset DIR]

Issue 14 cites a public Python FastSLAM 2.0 at 0.74 m on an MRCLAM recording "with maximum
likelihood". Its rule is this one: a sighting whose barcode the particle has not mapped
starts a landmark, and a later sighting goes to the particle's maximum-likelihood landmark,
with no gate and no pruning. The identity decides new against old, and nothing else. This
script runs that rule in this project's FastSLAM 2.0 (the steps of `fastslam.core.filter`,
with the association replaced), beside known association and this project's unknown
association (`--gate-accept` / `--gate-new` / `--existence-miss`), at 100 particles, filter
seeds 0 to N-1. `--rule-gate G` makes the rule ignore a sighting of a mapped identity whose
least-cost landmark is at NIS G or more, as this project's accept gate does. A row per robot:
the mean ATE of each, each seed's ATE of the rule, issue 14's target (1.5 x known, or known +
0.3 m) and the rule's landmark counts.
"""

from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import replace

import numpy as np

from benchmarks.mrclam_clusters import add_mrclam_arguments, recordings, unknown_settings
from fastslam.core.angles import wrap_angle
from fastslam.core.association import Association, first_uses
from fastslam.core.coast import catch_up, coast_moves
from fastslam.core.config import FilterConfig, RobotModel
from fastslam.core.estimate import state_map
from fastslam.core.filter import StepInfo, step
from fastslam.core.frames import Frame, Recording
from fastslam.core.mapping import Candidates, apply_record, map_slices
from fastslam.core.observation import observe
from fastslam.core.state import ParticleState, initial_state
from fastslam.core.tracking import conclude, weigh
from fastslam.evaluation.runner import RunResult, evaluate, run_filter


def associate_by_identity(
    poses: np.ndarray,
    pose_cov: np.ndarray,
    z: np.ndarray,
    z_ids: np.ndarray,
    cands: Candidates,
    mapped: set[int],
    robot: RobotModel,
    cfg: FilterConfig,
    accept_nis: float = np.inf,
) -> tuple[Association, np.ndarray, np.ndarray]:
    """The rule: an observation whose identity is not in `mapped` (the identities seen before
    this frame) is new in every particle; the others go to each particle's least-cost candidate
    (NIS + log det S, S as in `associate_unknown`), taken at most once a frame, if its NIS is
    below `accept_nis` (by default whatever it is; else the sighting is ignored). Every
    particle sees the same identities and none prunes, so every particle holds the same
    identities in the same slots. Returns the association and the associated landmarks'
    mean `(P, Z, 2)` and cov `(P, Z, 2, 2)`; `mapped` gains the frame's new identities."""
    p, nz, c = poses.shape[0], z.shape[0], cands.slots.shape[1]
    sensor = robot.sensor
    rows = np.arange(p)
    cols = np.full((p, nz), -1, np.int64)
    slots = np.full((p, nz), -1, np.int64)
    associated = np.zeros((p, nz), bool)
    new = np.zeros((p, nz), bool)
    n_new = 0
    if c:
        z_hat, hv, hf = observe(poses[:, None, :], cands.mean)
        spread = hv @ pose_cov[:, None] @ np.swapaxes(hv, -1, -2)
        spread += hf @ cands.cov @ np.swapaxes(hf, -1, -2)
        reach = sensor.max_range_m + cfg.candidate_margin_m
        usable = (cands.slots >= 0) & (z_hat[..., 0] <= reach)
    obs_covs = sensor.obs_covs(z)
    for j in np.flatnonzero(first_uses(z_ids)):
        if int(z_ids[j]) not in mapped:
            mapped.add(int(z_ids[j]))
            slots[:, j] = cands.count + n_new
            new[:, j] = True
            n_new += 1
            continue
        if c == 0:
            continue
        s = spread + obs_covs[j]
        s = 0.5 * (s + np.swapaxes(s, -1, -2))
        v = z[j] - z_hat
        v[..., 1] = wrap_angle(v[..., 1])
        nis = np.einsum("pci,pcij,pcj->pc", v, np.linalg.inv(s), v)
        cost = np.where(usable, nis + np.linalg.slogdet(s)[1], np.inf)
        best = cost.argmin(axis=1)
        take = np.isfinite(cost[rows, best]) & (nis[rows, best] < accept_nis)
        cols[take, j] = best[take]
        slots[take, j] = cands.slots[rows[take], best[take]]
        associated[take, j] = True
        usable[rows[take], best[take]] = False  # one observation per landmark a frame
    picked = np.clip(cols, 0, None)
    held = (cols >= 0)[..., None]
    mean = np.where(held, cands.mean[rows[:, None], picked], 0.0) if c else np.zeros((p, nz, 2))
    cov = (
        np.where(held[..., None], cands.cov[rows[:, None], picked], 0.0)
        if c
        else np.zeros((p, nz, 2, 2))
    )
    return Association(slots, associated, new), mean, cov


def identity_step(
    state: ParticleState,
    frame: Frame,
    robot: RobotModel,
    cfg: FilterConfig,
    mapped: set[int],
    accept_nis: float = np.inf,
) -> tuple[ParticleState, StepInfo]:
    """`fastslam.core.filter.step` (resample first) with `associate_by_identity` as the
    association."""
    if frame.z.shape[0] == 0:
        return step(state, frame, robot, cfg)
    moves = coast_moves(state.coast, frame.control, frame.dt_s)
    poses, pose_cov = catch_up(state.poses, state.pose_cov, *moves, robot.motion)
    cands = map_slices(
        state, poses, frame.z_ids, robot.sensor, cfg.association, cfg.candidate_margin_m
    )
    assoc, seen_mean, seen_cov = associate_by_identity(
        poses, pose_cov, frame.z, frame.z_ids, cands, mapped, robot, cfg, accept_nis
    )
    prop = weigh(poses, pose_cov, frame.z, assoc, seen_mean, seen_cov, robot.sensor, cfg)
    done = conclude(state.log_w, prop, assoc, frame.seq, frame.z, frame.z_ids, cfg)
    rows = done.record.ancestors
    seen = (seen_mean, seen_cov) if rows is None else (seen_mean[rows], seen_cov[rows])
    state = apply_record(state, done.record, robot.sensor, cfg, seen)
    return state, StepInfo(done.estimate, done.weights, rows, assoc, done.record)


def run_identity_rule(
    recording: Recording, cfg: FilterConfig, accept_nis: float = np.inf
) -> RunResult:
    """The rule over `recording` with unknown association's settings `cfg` (its gates set only
    the weight of an unassociated observation, p0), without pruning: the cited code has none."""
    cfg = replace(cfg, association="unknown", existence_miss=0.0)
    state = initial_state(recording.robot, cfg)
    mapped: set[int] = set()
    n = len(recording.frames)
    poses, covs = np.empty((n, 3)), np.empty((n, 3, 3))
    start = time.perf_counter()
    for i, frame in enumerate(recording.frames):
        state, info = identity_step(state, frame, recording.robot, cfg, mapped, accept_nis)
        poses[i], covs[i] = info.estimate.mean, info.estimate.cov
    wall_s = time.perf_counter() - start
    t_s = np.array([f.t_s for f in recording.frames])
    landmarks = state_map(state, cfg.association)
    return RunResult(recording, cfg, t_s, poses, covs, landmarks, 0, wall_s)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_mrclam_arguments(parser, seeds=5)
    parser.add_argument(
        "--rule-gate",
        type=float,
        default=np.inf,
        help="NIS below which the rule takes a sighting of a mapped identity (default: any)",
    )
    args = parser.parse_args()
    unknown = unknown_settings(args)
    print(
        "| robot | known ATE m | target m | identity decides new: ATE m | per seed "
        "| unknown ATE m | rule's landmarks |"
    )
    print("|---:|---:|---:|---:|---|---:|---|")
    for robot, recording in recordings(args):
        known, rule, ours, counts = [], [], [], []
        for seed in range(args.seeds):
            cfg = FilterConfig(particles=args.particles, seed=seed, association="known")
            known.append(evaluate(run_filter(recording, cfg, False))["ate_rmse_m"])
            cfg = FilterConfig(particles=args.particles, seed=seed, **unknown)
            m = evaluate(run_identity_rule(recording, cfg, args.rule_gate))
            rule.append(m["ate_rmse_m"])
            counts.append(m["landmarks_mapped"])
            ours.append(evaluate(run_filter(recording, cfg, False))["ate_rmse_m"])
        known_mean = statistics.mean(known)
        target = max(1.5 * known_mean, known_mean + 0.3)
        print(
            f"| {robot} | {known_mean:.2f} | {target:.2f} | {statistics.mean(rule):.2f} | "
            f"{', '.join(f'{a:.2f}' for a in rule)} | {statistics.mean(ours):.2f} | "
            f"{', '.join(map(str, counts))} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
