"""The map's inherited error as a consider term (fastslam.evaluation.inherited): a frame
sequence computed by hand, and the property that the term can only widen the covariance."""

import numpy as np

from fastslam.core.config import SensorConfig
from fastslam.core.frames import Frame
from fastslam.evaluation.inherited import inherited_covs, measurement_cov

SENSOR = SensorConfig(range_std_m=0.2, bearing_std_rad=0.05)


def frame(seq, z, ids):
    z = np.asarray(z, dtype=float).reshape(-1, 2)
    return Frame.make(seq, 0.1 * seq, 0.1, [1.0, 0.0], z, ids)


def test_a_sequence_by_hand():
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, np.pi / 2], [2.0, 0.0, 0.0], [3.0, 0.0, 0.0]])
    covs = np.stack([np.diag([1.0, 2.0, 3.0]) * (k + 1) * 1e-2 for k in range(4)])
    frames = [
        frame(0, [[2.0, 0.0]], [7]),  # landmark 7 placed: nothing inherited yet
        frame(1, [[3.0, 0.5], [1.0, 0.0]], [7, 9]),  # 7 known, 9 placed
        frame(2, np.zeros((0, 2)), []),  # nothing seen: the term is kept
        frame(3, [[1.0, 0.0], [2.0, 0.0]], [9, 7]),  # both known: their mean
    ]
    got = inherited_covs(poses, covs, frames, SENSOR)
    # Landmark 7: frame 0's published covariance (no term yet) and its measurement's.
    a7 = covs[0].copy()
    a7[:2, :2] += np.diag([0.2**2, (2.0 * 0.05) ** 2])  # along x at heading 0: range on x
    # Frame 1 sees 7: its term is a7; landmark 9 inherits frame 1's published covariance.
    np.testing.assert_allclose(got[0], covs[0], atol=1e-15)
    np.testing.assert_allclose(got[1], covs[1] + a7, atol=1e-15)
    a9 = got[1].copy()
    a9[:2, :2] += np.diag([(1.0 * 0.05) ** 2, 0.2**2])  # heading pi/2: range along y
    np.testing.assert_allclose(got[2], covs[2] + a7, atol=1e-15)
    np.testing.assert_allclose(got[3], covs[3] + (a7 + a9) / 2, atol=1e-15)


def test_the_measurement_covariance_turns_with_the_bearing():
    pose = np.array([0.0, 0.0, 0.3])
    z = np.array([[4.0, 0.2], [4.0, -0.7]])
    got = measurement_cov(pose, z, SENSOR)
    for cov, (r, b) in zip(got, z, strict=True):
        phi = pose[2] + b
        along = np.array([np.cos(phi), np.sin(phi)])
        across = np.array([-np.sin(phi), np.cos(phi)])
        np.testing.assert_allclose(along @ cov @ along, 0.2**2)
        np.testing.assert_allclose(across @ cov @ across, (r * 0.05) ** 2)
        np.testing.assert_allclose(along @ cov @ across, 0.0, atol=1e-15)


def test_the_term_only_widens():
    rng = np.random.default_rng(3)
    n = 50
    poses = rng.normal(size=(n, 3))
    root = rng.normal(size=(n, 3, 3)) * 0.1
    covs = root @ np.swapaxes(root, 1, 2)
    frames = [
        frame(k, np.c_[rng.uniform(1, 5, 2), rng.uniform(-1, 1, 2)], rng.integers(0, 6, 2))
        for k in range(n)
    ]
    added = inherited_covs(poses, covs, frames, SENSOR) - covs
    assert np.all(np.linalg.eigvalsh(0.5 * (added + np.swapaxes(added, 1, 2))) > -1e-12)
    assert np.all(np.abs(added[-1]) > 0)  # it has taken in the landmarks seen


def test_the_lost_share_adds_only_what_the_particles_no_longer_hold():
    poses = np.zeros((3, 3))
    covs = np.stack([np.eye(3) * 1e-2] * 3)
    frames = [frame(0, [[2.0, 0.0]], [7]), frame(1, [[2.0, 0.0]], [7]), frame(2, [[2.0, 0.0]], [7])]
    whole = inherited_covs(poses, covs, frames, SENSOR)
    a7 = whole[1] - covs[1]  # landmark 7's inherited covariance
    trace = np.trace(a7[:2, :2])
    # Frame 1: the particles hold all of it (nothing added); frame 2: a quarter of it.
    held = [np.zeros(1), np.array([trace]), np.array([0.25 * trace])]
    got = inherited_covs(poses, covs, frames, SENSOR, held)
    np.testing.assert_allclose(got[:2], covs[:2], atol=1e-15)
    np.testing.assert_allclose(got[2], covs[2] + 0.75 * a7, atol=1e-15)
