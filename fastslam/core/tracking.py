"""The tracking half of a step (ALGORITHM.md, 2-6), split where the cloud splits it.

`track_particles` is a particle worker's job: association, proposal and importance weight for
any rows of the particle set, given their map slices. It is elementwise over rows, so shards
computed apart and stacked equal the whole set computed at once. `conclude` is the tracker's
part: normalise, estimate, resample and draw, over the whole set. Drawing first
(FilterConfig.order), the worker's job is `sample_particles` (the draw and its weight too) and
the tracker's `conclude_drawn` (normalise, estimate, the resampling indices).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from fastslam.core.association import Association, associate_unknown
from fastslam.core.config import FilterConfig, SensorConfig
from fastslam.core.estimate import PoseEstimate, pose_estimate
from fastslam.core.mapping import Candidates, KnownSlices, MapSlices, StepRecord
from fastslam.core.proposal import Proposal, Sample, draw, proposal, sample_proposal
from fastslam.core.resampling import draw_ancestors
from fastslam.core.rng import Stream, normals


def log_new_landmark_density(sensor: SensorConfig, cfg: FilterConfig, z: np.ndarray) -> np.ndarray:
    """log p0 `(Z,)`: the density of each observation `z (Z, 2)` at NIS
    `cfg.unmatched_weight_nis` (unknown association; the new-landmark gate unless set), with its
    own noise R."""
    _, logdet = np.linalg.slogdet(sensor.obs_covs(z))
    return -0.5 * cfg.unmatched_weight_nis - np.log(2.0 * np.pi) - 0.5 * logdet


def normalise_log_weights(log_w: np.ndarray) -> np.ndarray:
    """log_w - logsumexp(log_w), `(P,)`."""
    top = np.max(log_w)
    return log_w - (top + np.log(np.sum(np.exp(log_w - top))))


def gather_columns(
    mean: np.ndarray, cov: np.ndarray, cols: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """`(P, Z, 2)`, `(P, Z, 2, 2)`: column `cols[p, j]` of each particle's candidates `mean
    (P, C, 2)`, `cov (P, C, 2, 2)` (zeros where cols is -1)."""
    if mean.shape[1] == 0:
        return np.zeros((*cols.shape, 2)), np.zeros((*cols.shape, 2, 2))
    idx = np.clip(cols, 0, None)
    rows = np.arange(mean.shape[0])[:, None]
    picked_mean = np.where((cols >= 0)[..., None], mean[rows, idx], 0.0)
    picked_cov = np.where((cols >= 0)[..., None, None], cov[rows, idx], 0.0)
    return picked_mean, picked_cov


def associate(
    poses: np.ndarray,
    pose_cov: np.ndarray,
    z: np.ndarray,
    slices: MapSlices,
    sensor: SensorConfig,
    cfg: FilterConfig,
) -> tuple[Association, np.ndarray, np.ndarray]:
    """The association of the frame's observations `z (Z, 2)` for predicted particles `poses
    (P, 3)`, `pose_cov (P, 3, 3)`, and the associated landmarks, mean `(P, Z, 2)` and cov
    `(P, Z, 2, 2)` (zeros elsewhere)."""
    if isinstance(slices, KnownSlices):
        return slices.association, slices.mean, slices.cov
    if isinstance(slices, Candidates):
        assoc, cols = associate_unknown(
            poses, pose_cov, z, slices.mean, slices.cov, slices.slots, slices.count, sensor, cfg
        )
        return (assoc, *gather_columns(slices.mean, slices.cov, cols))
    raise TypeError(f"unknown map slices {type(slices).__name__}")


def weigh(
    poses: np.ndarray,
    pose_cov: np.ndarray,
    z: np.ndarray,
    assoc: Association,
    seen_mean: np.ndarray,
    seen_cov: np.ndarray,
    sensor: SensorConfig,
    cfg: FilterConfig,
) -> Proposal:
    """Refine and weigh the particles through their associated landmarks. The proposal's
    `log_weight` is this frame's log-likelihood factor (unknown association: with log p0 for
    each unmatched observation)."""
    prop = proposal(poses, pose_cov, z, assoc.associated, seen_mean, seen_cov, sensor.obs_covs(z))
    if cfg.association == "unknown":
        unmatched = ~assoc.associated
        prop = replace(
            prop, log_weight=prop.log_weight + unmatched @ log_new_landmark_density(sensor, cfg, z)
        )
    return prop


def sample_and_weigh(
    poses: np.ndarray,
    pose_cov: np.ndarray,
    z: np.ndarray,
    assoc: Association,
    seen_mean: np.ndarray,
    seen_cov: np.ndarray,
    sensor: SensorConfig,
    cfg: FilterConfig,
    draws: np.ndarray,
) -> Sample:
    """FilterConfig.order "draw_first": each particle's pose drawn from its own proposal with
    standard normals `draws (P, 3)` and weighed at the draw (unknown association: with log p0
    for each unmatched observation, as `weigh`)."""
    _, sample = sample_proposal(
        poses, pose_cov, z, assoc.associated, seen_mean, seen_cov, sensor.obs_covs(z), draws
    )
    if cfg.association == "unknown":
        unmatched = ~assoc.associated
        log_p0 = unmatched @ log_new_landmark_density(sensor, cfg, z)
        sample = replace(sample, log_weight=sample.log_weight + log_p0)
    return sample


def track_particles(
    poses: np.ndarray,
    pose_cov: np.ndarray,
    z: np.ndarray,
    slices: MapSlices,
    sensor: SensorConfig,
    cfg: FilterConfig,
) -> tuple[Proposal, Association]:
    """A worker's job: associate, refine and weigh predicted particles (any rows of the set)."""
    assoc, seen_mean, seen_cov = associate(poses, pose_cov, z, slices, sensor, cfg)
    return weigh(poses, pose_cov, z, assoc, seen_mean, seen_cov, sensor, cfg), assoc


def sample_particles(
    poses: np.ndarray,
    pose_cov: np.ndarray,
    z: np.ndarray,
    slices: MapSlices,
    sensor: SensorConfig,
    cfg: FilterConfig,
    rows: np.ndarray,
    seq: int,
) -> tuple[Sample, Association]:
    """A worker's job when drawing first (FilterConfig.order): associate, then draw and weigh
    predicted particles, global rows `rows (P,)` of the set; the draws are keyed by those
    rows, so any split of the set into shards gives the same numbers."""
    assoc, seen_mean, seen_cov = associate(poses, pose_cov, z, slices, sensor, cfg)
    draws = normals(cfg.seed, Stream.PROPOSAL, seq, rows, 3)
    sample = sample_and_weigh(poses, pose_cov, z, assoc, seen_mean, seen_cov, sensor, cfg, draws)
    return sample, assoc


@dataclass(frozen=True, eq=False)
class Concluded:
    """The tracker's result for one frame: the estimate and normalised weights `(P,)` before
    resampling, and the record for the mapper (sampled poses, ancestry, association)."""

    estimate: PoseEstimate
    weights: np.ndarray
    record: StepRecord


def conclude(
    log_w: np.ndarray,
    prop: Proposal,
    assoc: Association,
    seq: int,
    z: np.ndarray,
    z_ids: np.ndarray,
    cfg: FilterConfig,
) -> Concluded:
    """Weigh, estimate, resample and draw, given every particle's proposal (ALGORITHM.md 4-6).

    log_w `(P,)`: the log-weights before this frame.
    """
    p = log_w.shape[0]
    log_w = normalise_log_weights(log_w + prop.log_weight)
    weights = np.exp(log_w)
    estimate = pose_estimate(prop.mean, prop.chol, weights, factor=True)

    # The weight does not depend on the draw, so resampling comes first and the copies of a
    # particle then draw different poses (Bailey's fastslam2_sim: "resampling *before*
    # computing proposal permits better particle diversity").
    ancestors = draw_ancestors(weights, seq, cfg)
    rows = np.arange(p)
    if ancestors is not None:
        assoc = assoc.select(ancestors)
        rows = ancestors
        log_w = np.full(p, -np.log(p))
    # Row i's pose from its ancestor's proposal, with row i's normals.
    sampled = draw(prop.mean, prop.chol, rows, cfg.seed, seq)
    record = StepRecord(
        seq, z, z_ids, ancestors, sampled, log_w, assoc.slots, assoc.associated, assoc.new
    )
    return Concluded(estimate, weights, record)


def conclude_drawn(
    log_w: np.ndarray,
    sample: Sample,
    assoc: Association,
    seq: int,
    z: np.ndarray,
    z_ids: np.ndarray,
    cfg: FilterConfig,
) -> Concluded:
    """FilterConfig.order "draw_first", given every particle's weighed draw: normalise, the
    estimate (the weighted moments of the drawn poses), and the resampling that follows the
    map update (the record's `resample_after`).

    log_w `(P,)`: the log-weights before this frame.
    """
    log_w = normalise_log_weights(log_w + sample.log_weight)
    weights = np.exp(log_w)
    estimate = pose_estimate(sample.poses, None, weights)
    ancestors = draw_ancestors(weights, seq, cfg)
    record = StepRecord(
        seq, z, z_ids, ancestors, sample.poses, log_w, assoc.slots, assoc.associated, assoc.new,
        resample_after=True,
    )  # fmt: skip
    return Concluded(estimate, weights, record)
