"""The FastSLAM 2.0 proposal, the pose sample and its importance weight (ALGORITHM.md, 3-4).

This is the tracking half of a step. It needs only the map slices of the observed landmarks,
`lm_mean (P, Z, 2)` and `lm_cov (P, Z, 2, 2)` (row j: the landmark that observation j is
associated with, in each particle), so a tracker or worker never holds the whole map.

The recursion runs in the whitened coordinates u of the prediction, `x = x_pred + L0 u` with
`Pv = L0 L0^T` (L0 lower Cholesky, pivots clamped): the prior on u is N(0, I), the proposal's
covariance Su has eigenvalues in (0, 1], and the weight `like * prior / proposal` needs no
inverse of Pv. Pv is singular right after a sample (a single motion step has rank 2), which
breaks Bailey's `inv(Pv)` form; in exact arithmetic both give the same sample,
`x_m + chol(Pm) n` with `chol(Pm) = L0 chol(Su)`, and the same weight.

The loop over particles is compiled (fastslam.core.kernels): numpy's whole-array form of this
recursion spends its time on temporaries.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fastslam.core.kernels import draw_kernel, proposal_kernel
from fastslam.core.rng import Stream, counter_words


@dataclass(frozen=True, eq=False)
class Proposal:
    """Per particle: the proposal's mean `(P, 3)`, the lower Cholesky factor of its covariance
    `(P, 3, 3)`, and the log marginal likelihood of the frame's associated observations `(P,)`,
    log N(z; h(x), L) of the linearised model, which is the FastSLAM 2.0 importance weight
    (Montemerlo et al. 2003; the paper's eq. 7)."""

    mean: np.ndarray
    chol: np.ndarray
    log_weight: np.ndarray


def proposal(
    poses: np.ndarray,
    pose_cov: np.ndarray,
    z: np.ndarray,
    associated: np.ndarray,
    lm_mean: np.ndarray,
    lm_cov: np.ndarray,
    obs_cov: np.ndarray,
) -> Proposal:
    """Refine each particle's pose through its associated observations, in frame order.

    poses `(P, 3)`, pose_cov `(P, 3, 3)`: the prediction. z `(Z, 2)`: the frame's
    observations. associated `(P, Z)` bool: which observations each particle folds in (rows of
    `lm_mean (P, Z, 2)` and `lm_cov (P, Z, 2, 2)` elsewhere are ignored). obs_cov: R, `(Z, 2,
    2)` per observation or one `(2, 2)` for all.

    Per particle, in whitened coordinates u (x = x_pred + L0 u, Pv = L0 L0^T): for each
    associated observation j, with Hv, Hf and v at the running mean and Sf = Hf Sigma Hf^T + R,
    Ht = Hv L0, S = Ht Su Ht^T + Sf, K = Su Ht^T S^-1, u += K v, Su -= K Ht Su; the factor
    log N(v; 0, S) is added to the weight. The weight is the chain rule p(z_1..z_n) =
    prod_j p(z_j | z_<j) of the linearised model, which equals likelihood x prior / proposal
    exactly for that model and does not depend on the draw. Compiled:
    `fastslam.core.kernels.proposal_kernel`.
    """
    prop, _ = _run(poses, pose_cov, z, associated, lm_mean, lm_cov, obs_cov, np.zeros((0, 3)))
    return prop


@dataclass(frozen=True, eq=False)
class Sample:
    """Per particle: the pose drawn from its proposal `(P, 3)` and that draw's importance
    weight `(P,)`, log(likelihood x prior / proposal) at the draw."""

    poses: np.ndarray
    log_weight: np.ndarray


def sample_proposal(
    poses: np.ndarray,
    pose_cov: np.ndarray,
    z: np.ndarray,
    associated: np.ndarray,
    lm_mean: np.ndarray,
    lm_cov: np.ndarray,
    obs_cov: np.ndarray,
    normals: np.ndarray,
) -> tuple[Proposal, Sample]:
    """The proposal (as `proposal`) and a draw from it with standard normals `(P, 3)`,
    weighed at the draw as Bailey's Version 2.0 `sample_proposal` does: the likelihood of the
    associated observations with h and Hf evaluated at the sampled pose, times the prior over
    the proposal density there (both in the whitened coordinates u, where the prior is N(0, I);
    the log-determinant of chol(Su) is the proposal's normaliser). For a linear observation
    model this equals the proposal's marginal `log_weight` for every draw; the difference is
    the nonlinearity, which it lets the weight see. The draw equals `draw(mean, chol,
    normals)` to rounding."""
    return _run(poses, pose_cov, z, associated, lm_mean, lm_cov, obs_cov, normals)


def _run(poses, pose_cov, z, associated, lm_mean, lm_cov, obs_cov, normals):
    p = poses.shape[0]
    mean = np.empty((p, 3))
    chol = np.empty((p, 3, 3))
    log_weight = np.empty(p)
    sampled = np.empty((normals.shape[0], 3))
    sample_log_weight = np.empty(normals.shape[0])
    proposal_kernel(
        np.ascontiguousarray(poses, dtype=np.float64),
        np.ascontiguousarray(pose_cov, dtype=np.float64),
        np.ascontiguousarray(z, dtype=np.float64),
        np.ascontiguousarray(associated, dtype=np.bool_),
        np.ascontiguousarray(lm_mean, dtype=np.float64),
        np.ascontiguousarray(lm_cov, dtype=np.float64),
        np.ascontiguousarray(np.broadcast_to(obs_cov, (z.shape[0], 2, 2)), dtype=np.float64),
        mean,
        chol,
        log_weight,
        np.ascontiguousarray(normals, dtype=np.float64),
        sampled,
        sample_log_weight,
    )
    return Proposal(mean, chol, log_weight), Sample(sampled, sample_log_weight)


def draw(
    mean: np.ndarray, chol: np.ndarray, rows: np.ndarray, seed: int, step: int, first: int = 0
) -> np.ndarray:
    """Poses `(P, 3)`: row i drawn from N(mean[rows[i]], L L^T), L = chol[rows[i]], with the
    standard normals of `Stream.PROPOSAL` for (seed, step, index first + i), its heading
    wrapped: `mean[rows] + L n_i` (`rows (P,)`: the resampling's ancestors, or every row in
    order; `first`: the set's row of row 0, for a block of rows drawn apart).
    Compiled: `fastslam.core.kernels.draw_kernel`, gather, normals and draw in one loop."""
    out = np.empty((rows.shape[0], 3))
    draw_kernel(
        np.ascontiguousarray(mean, dtype=np.float64),
        np.ascontiguousarray(chol, dtype=np.float64),
        np.ascontiguousarray(rows, dtype=np.int64),
        first,
        *counter_words(seed, Stream.PROPOSAL, step),
        out,
    )
    return out
