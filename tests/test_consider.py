"""The pose covariance's consider term (fastslam.core.consider): a frame sequence computed by
hand, the term only widening the covariance, what the particles hold of a landmark against
their mixture read from the store, the same added up over any blocks of rows, and a run's
published covariance with the term and without (the same estimates)."""

from pathlib import Path

import numpy as np
import pytest

from fastslam.core.config import FilterConfig, SensorConfig
from fastslam.core.consider import MapError, combine_held, held_moments, placement_cov, publish
from fastslam.core.filter import step
from fastslam.core.frames import Frame
from fastslam.core.state import initial_state
from fastslam.evaluation.runner import run_filter
from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate

SENSOR = SensorConfig(range_std_m=0.2, bearing_std_rad=0.05)
SCENARIO = Path(__file__).parent / "data" / "example_webmap.json"


def frame(seq, z, ids):
    z = np.asarray(z, dtype=float).reshape(-1, 2)
    return Frame.make(seq, 0.1 * seq, 0.1, [1.0, 0.0], z, ids)


def published_covs(poses, covs, frames, sensor, held, prior=()):
    """Each frame's published covariance, frame after frame; `held[k]` what the particles
    hold of frame k's landmarks (zeros: nothing, the whole inherited covariance is lost).
    A landmark is created at its first sighting, unless it is one of `prior`'s."""
    error, out, mapped = MapError.empty(), [], set(prior)
    for k, f in enumerate(frames):
        h = held[k] if f.z.shape[0] else None
        created = np.array([i not in mapped for i in f.z_ids.tolist()], dtype=bool)
        created &= np.unique(f.z_ids, return_index=True)[1][
            np.searchsorted(np.unique(f.z_ids), f.z_ids)
        ] == np.arange(f.z_ids.shape[0])  # the first of a landmark seen twice
        mapped |= set(f.z_ids.tolist())
        error, cov = publish(error, poses[k], covs[k], f.z, f.z_ids, h, created, sensor)
        out.append(cov)
    return np.array(out)


def nothing_held(frames):
    return [np.zeros(f.z.shape[0]) for f in frames]


def test_a_sequence_by_hand():
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, np.pi / 2], [2.0, 0.0, 0.0], [3.0, 0.0, 0.0]])
    covs = np.stack([np.diag([1.0, 2.0, 3.0]) * (k + 1) * 1e-2 for k in range(4)])
    frames = [
        frame(0, [[2.0, 0.0]], [7]),  # landmark 7 placed: nothing inherited yet
        frame(1, [[3.0, 0.5], [1.0, 0.0]], [7, 9]),  # 7 known, 9 placed
        frame(2, np.zeros((0, 2)), []),  # nothing seen: the term is kept
        frame(3, [[1.0, 0.0], [2.0, 0.0]], [9, 7]),  # both known: their mean
    ]
    got = published_covs(poses, covs, frames, SENSOR, nothing_held(frames))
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


def test_a_landmark_seen_twice_in_its_first_frame_is_placed_once():
    error, _ = publish(
        MapError.empty(), np.zeros(3), np.eye(3) * 1e-2, np.array([[2.0, 0.0], [2.1, 0.0]]),
        np.array([4, 4]), np.zeros(2), np.array([True, False]), SENSOR,
    )  # fmt: skip
    assert error.ids.tolist() == [4]
    np.testing.assert_allclose(error.inherited[0][0, 0], 1e-2 + 0.2**2)


def test_the_placement_covariance_turns_with_the_bearing():
    pose = np.array([0.0, 0.0, 0.3])
    z = np.array([[4.0, 0.2], [4.0, -0.7]])
    got = placement_cov(pose, z, SENSOR)
    for cov, (r, b) in zip(got, z, strict=True):
        phi = pose[2] + b
        along = np.array([np.cos(phi), np.sin(phi)])
        across = np.array([-np.sin(phi), np.cos(phi)])
        np.testing.assert_allclose(along @ cov @ along, 0.2**2)
        np.testing.assert_allclose(across @ cov @ across, (r * 0.05) ** 2)
        np.testing.assert_allclose(along @ cov @ across, 0.0, atol=1e-15)
    # The sensor's map noise, where given, places the landmarks instead of the filter's R.
    wider = SensorConfig(range_std_m=0.2, bearing_std_rad=0.05, map_range_std_m=0.5)
    along = np.array([np.cos(0.5), np.sin(0.5)])
    np.testing.assert_allclose(along @ placement_cov(pose, z, wider)[0] @ along, 0.5**2)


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
    held = [rng.uniform(0.0, 0.02, 2) for _ in frames]  # below the inherited traces
    added = published_covs(poses, covs, frames, SENSOR, held) - covs
    assert np.all(np.linalg.eigvalsh(0.5 * (added + np.swapaxes(added, 1, 2))) > -1e-12)
    assert np.all(np.abs(added[-1]) > 0)  # it has taken in the landmarks seen


def test_the_lost_share_adds_only_what_the_particles_no_longer_hold():
    poses = np.zeros((3, 3))
    covs = np.stack([np.eye(3) * 1e-2] * 3)
    frames = [frame(0, [[2.0, 0.0]], [7]), frame(1, [[2.0, 0.0]], [7]), frame(2, [[2.0, 0.0]], [7])]
    whole = published_covs(poses, covs, frames, SENSOR, nothing_held(frames))
    a7 = whole[1] - covs[1]  # landmark 7's inherited covariance
    trace = np.trace(a7[:2, :2])
    # Frame 1: the particles hold all of it (nothing added); frame 2: a quarter of it.
    held = [np.zeros(1), np.array([trace]), np.array([0.25 * trace])]
    got = published_covs(poses, covs, frames, SENSOR, held)
    np.testing.assert_allclose(got[:2], covs[:2], atol=1e-15)
    np.testing.assert_allclose(got[2], covs[2] + 0.75 * a7, atol=1e-15)


@pytest.mark.parametrize("order", ["resample_first", "draw_first"])
def test_what_the_particles_hold_is_their_mixture_in_the_store(order):
    """The filter's `held` is the trace of each seen landmark's mixture over the particles as
    the frame read them (fastslam.core.store.Landmarks.mixture of the set before the step,
    with the step's weights), and blocks of rows added up give it again."""
    recording = simulate(load_scenario(SCENARIO), seed=2, max_steps=8 * 60)
    cfg = FilterConfig(particles=40, seed=4, order=order, resample_threshold=0.6)
    state, checked = initial_state(recording.robot, cfg), 0
    for f in recording.frames:
        before = state
        state, info = step(state, f, recording.robot, cfg)
        if f.z.shape[0] == 0 or before.ids is None:
            continue
        slots, _, cov = before.landmarks.mixture(info.weights)
        traces = np.trace(cov, axis1=1, axis2=2)
        trace = dict(zip(before.ids.ids_of_slots()[slots].tolist(), traces, strict=True))
        known = [j for j, i in enumerate(f.z_ids.tolist()) if i in trace]
        want = np.array([trace[f.z_ids[j]] for j in known])
        np.testing.assert_allclose(info.held[known], want, rtol=1e-9)
        # The same from blocks of rows, each weighed by its share of the set's weight.
        mean, cov_seen = info.seen
        log_w = np.log(info.weights)
        parts = [
            (info.weights[lo:hi].sum(), *held_moments(mean[lo:hi], cov_seen[lo:hi], log_w[lo:hi]))
            for lo, hi in ((0, 7), (7, 31), (31, 40))
        ]
        np.testing.assert_allclose(combine_held(parts)[known], want, rtol=1e-9)
        checked += len(known)
    assert checked > 50


def test_the_term_leaves_the_estimates_alone_and_widens_the_covariance():
    recording = simulate(load_scenario(SCENARIO), seed=5, max_time_s=120.0)
    on = run_filter(recording, FilterConfig(particles=30, seed=1), progress=False)
    off = run_filter(
        recording, FilterConfig(particles=30, seed=1, consider_map_error=False), progress=False
    )
    np.testing.assert_array_equal(on.poses, off.poses)
    added = on.pose_covs - off.pose_covs
    assert np.all(np.linalg.eigvalsh(0.5 * (added + np.swapaxes(added, 1, 2))) > -1e-12)
    assert np.trace(added[-1]) > 0
    unknown = FilterConfig(particles=30, seed=1, association="unknown")
    plain = run_filter(recording, unknown, progress=False)
    bare = run_filter(
        recording,
        FilterConfig(particles=30, seed=1, association="unknown", consider_map_error=False),
        progress=False,
    )
    np.testing.assert_array_equal(plain.pose_covs, bare.pose_covs)  # known association only


def test_a_prior_maps_landmarks_add_nothing():
    """Every particle holds a prior map's landmark with its covariance, and resampling takes
    none of it away: seen again, it adds nothing, where one the run placed does."""
    poses = np.zeros((3, 3))
    covs = np.stack([np.eye(3) * 1e-2] * 3)
    frames = [frame(0, [[2.0, 0.0], [3.0, 0.2]], [7, 8]), frame(1, [[2.0, 0.0]], [7])]
    frames.append(frame(2, [[3.0, 0.2]], [8]))
    got = published_covs(poses, covs, frames, SENSOR, nothing_held(frames), prior=[7])
    np.testing.assert_allclose(got[1], covs[1], atol=1e-15)  # 7: the prior's
    assert np.trace(got[2] - covs[2]) > 0.04  # 8: placed by the run
