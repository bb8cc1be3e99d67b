"""The vectorised FastSLAM 2.0 step equals the plainly written per-particle reference.

Both run on the same simulated frames with the same counter-based draws; every particle's pose,
log-weight and map, the resampling ancestors and the estimates must agree to 1e-9, in both
association modes, over steps that create landmarks and steps that resample.
"""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from fastslam.core.config import FilterConfig
from fastslam.core.estimate import state_map
from fastslam.core.filter import caught_up, step
from fastslam.core.mapping import map_slices
from fastslam.core.motion import predict
from fastslam.core.state import initial_state
from fastslam.core.tracking import sample_particles, track_particles
from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate
from tests.reference_fastslam2 import initial_particles, reference_step

SCENARIO = Path(__file__).parent / "data" / "example_webmap.json"
TOL = 1e-9


def assert_same(state, particles):
    for p, ref in enumerate(particles):
        np.testing.assert_allclose(state.poses[p], ref.pose, rtol=0, atol=TOL)
        np.testing.assert_allclose(state.pose_cov[p], ref.pose_cov, rtol=0, atol=TOL)
        assert state.log_w[p] == pytest.approx(ref.log_w, abs=1e-8)
        # The reference's key: the identity (known) or the creation order (unknown, the slot).
        slots, mean, cov = state.landmarks.particle(p)
        keys = slots if state.ids is None else state.ids.ids_of_slots()[slots]
        assert sorted(keys.tolist()) == sorted(ref.landmarks)
        for k, key in enumerate(keys):
            np.testing.assert_allclose(mean[k], ref.landmarks[key][0], rtol=0, atol=TOL)
            np.testing.assert_allclose(cov[k], ref.landmarks[key][1], rtol=0, atol=TOL)


def assert_same_map(state, ref, association):
    """The map estimate: known, the mixture per identity; unknown, the heaviest particle's map
    (where the final weights tie to round-off, the reference's map of the particle we chose)."""
    ref_map = ref.map_estimate
    if association == "unknown":
        best = int(np.argmax(state.weights()))
        ref_w = np.exp([r.log_w for r in ref.particles])
        assert ref_w[best] >= ref_w.max() * (1 - 1e-9)
        ref_map = ref.particles[best].landmarks
    est = state_map(state, association)
    assert est.ids.tolist() == sorted(ref_map)
    for k, key in enumerate(est.ids):
        np.testing.assert_allclose(est.means[k], ref_map[key][0], rtol=0, atol=TOL)
        np.testing.assert_allclose(est.covs[k], ref_map[key][1], rtol=0, atol=TOL)


@pytest.mark.parametrize(
    ("association", "particles", "threshold", "range_std_per_m", "order", "unmatched_nis"),
    [
        ("known", 16, 0.75, 0.0, "resample_first", None),
        ("known", 9, 0.95, 0.01, "resample_first", None),
        ("unknown", 12, 0.9, 0.0, "resample_first", None),
        ("unknown", 12, 0.9, 0.02, "resample_first", None),
        ("unknown", 12, 0.9, 0.0, "resample_first", 9.0),
        ("known", 16, 0.75, 0.0, "draw_first", None),
        ("unknown", 12, 0.9, 0.02, "draw_first", None),
        ("unknown", 12, 0.9, 0.02, "draw_first", 9.0),
    ],
)
def test_vectorised_step_equals_reference(
    association, particles, threshold, range_std_per_m, order, unmatched_nis
):
    scenario = load_scenario(SCENARIO)
    recording = simulate(scenario, seed=5, max_steps=8 * 45)
    # The filter's range noise may grow with range (each observation its own R).
    robot = replace(
        recording.robot, sensor=replace(recording.robot.sensor, range_std_per_m=range_std_per_m)
    )
    cfg = FilterConfig(
        particles=particles,
        seed=11,
        association=association,
        resample_threshold=threshold,
        order=order,
        unmatched_nis=unmatched_nis,
    )
    state = initial_state(robot, cfg)
    refs = initial_particles(robot, cfg)
    resampled = new_landmarks = 0
    for frame in recording.frames:
        state, info = step(state, frame, robot, cfg)
        ref = reference_step(refs, frame, robot, cfg)
        refs = ref.particles
        np.testing.assert_allclose(info.estimate.mean, ref.mean_pose, rtol=0, atol=TOL)
        np.testing.assert_allclose(info.estimate.cov, ref.mean_cov, rtol=0, atol=TOL)
        if ref.weights is not None:
            np.testing.assert_allclose(info.weights, ref.weights, rtol=1e-8, atol=1e-12)
            # The heaviest particle; where weights tie to round-off, any of the tied ones.
            best = info.estimate.best
            assert best == ref.best or ref.weights[best] >= ref.weights.max() - 1e-12
        assert (info.ancestors is None) == (ref.ancestors is None), frame.seq
        if ref.ancestors is not None:
            np.testing.assert_array_equal(info.ancestors, ref.ancestors)
            resampled += 1
        if info.association is not None:
            new_landmarks += int(info.association.new.sum())
        assert_same(caught_up(state, robot.motion), refs)
        assert_same_map(state, ref, association)
    # The comparison covered what it is meant to cover.
    assert resampled >= 3
    assert new_landmarks >= particles


@pytest.mark.parametrize("order", ["resample_first", "draw_first"])
def test_unmatched_weight_moves_each_particle_by_its_unmatched_observations(order):
    """FilterConfig.unmatched_nis: a particle's frame log-weight rises by (gate_new - N) / 2
    for each observation it does not associate, and by nothing else (the association, the
    proposal and the draws are the same)."""
    recording = simulate(load_scenario(SCENARIO), seed=5, max_steps=8 * 45)
    robot, frames = recording.robot, recording.frames
    base = FilterConfig(particles=12, seed=11, association="unknown", order=order)
    state = initial_state(robot, base)
    seen = 0
    for frame in frames:
        before = caught_up(state, robot.motion)
        state, _ = step(state, frame, robot, base)
        if frame.z.shape[0] == 0 or before.lm_count.min() == 0:
            continue
        poses, pose_cov = predict(
            before.poses, before.pose_cov, frame.control, frame.dt_s, robot.motion
        )
        slices = map_slices(before, poses, frame.z_ids, robot.sensor, "unknown", 5.0)
        rows = np.arange(base.particles)
        out = {}
        for nis in (None, 9.0):
            cfg = replace(base, unmatched_nis=nis)
            if order == "draw_first":
                out[nis] = sample_particles(
                    poses, pose_cov, frame.z, slices, robot.sensor, cfg, rows, frame.seq
                )
            else:
                out[nis] = track_particles(poses, pose_cov, frame.z, slices, robot.sensor, cfg)
        (tracked, assoc), (moved, assoc9) = out[None], out[9.0]
        np.testing.assert_array_equal(assoc.associated, assoc9.associated)
        unmatched = (~assoc.associated).sum(axis=1)
        np.testing.assert_allclose(
            moved.log_weight - tracked.log_weight,
            unmatched * (base.gate_new - 9.0) / 2.0,
            rtol=0,
            atol=1e-9,
        )
        seen += int((unmatched > 0).any() and (unmatched < frame.z.shape[0]).any())
    assert seen >= 5  # frames where some observations associate and some do not
