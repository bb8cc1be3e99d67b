"""Landmark existence (FilterConfig.existence_hit / existence_miss): a landmark seen once and
then in view but not seen again goes; one out of view, or seen again, stays; and the mapper's
way of applying a record (reading the map again) equals the onboard step's."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from fastslam.core.coast import COAST_FRAMES, catch_up
from fastslam.core.config import FilterConfig, MotionConfig, RobotModel, SensorConfig
from fastslam.core.filter import step
from fastslam.core.frames import Frame
from fastslam.core.mapping import apply_record, map_slices
from fastslam.core.rng import Stream, normals
from fastslam.core.state import initial_state
from fastslam.core.tracking import (
    associate,
    conclude,
    conclude_drawn,
    sample_and_weigh,
    track_particles,
)
from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate
from tests.test_cloud_staleness import SCENARIO

# A robot that stands still at the origin facing +x, with a sensor of 20 m and 180 degrees.
ROBOT = RobotModel(
    MotionConfig("unicycle", 0.0, (0.01, 0.001)),
    SensorConfig(range_std_m=0.05, bearing_std_rad=0.002, max_range_m=20.0, fov_rad=np.pi),
)
AHEAD = [10.0, 0.0]  # a landmark 10 m ahead: in view
SIDE = [5.0, 1.0]  # one 5 m away, 57 degrees to the left: in view
BEHIND = [8.0, np.pi]  # one behind: out of view


def frame(seq: int, *z) -> Frame:
    return Frame.make(seq, 0.1 * seq, 0.1, [0.0, 0.0], list(z))


def landmark_counts(state) -> list[int]:
    """How many landmarks each particle holds."""
    return [len(state.landmarks.particle(p)[0]) for p in range(state.particles)]


def test_a_landmark_in_view_that_is_not_seen_again_goes_after_its_misses():
    cfg = FilterConfig(particles=4, association="unknown", existence_hit=1.0, existence_miss=0.4)
    state = initial_state(ROBOT, cfg)
    state, _ = step(state, frame(0, AHEAD, SIDE, BEHIND), ROBOT, cfg)
    assert landmark_counts(state) == [3] * 4
    slot_of = {}
    for slot, mean in zip(*state.landmarks.particle(0)[:2], strict=True):
        slot_of[tuple(np.round(mean))] = slot
    ahead, side, behind = slot_of[(10.0, 0.0)], slot_of[(3.0, 4.0)], slot_of[(-8.0, 0.0)]
    # Then only SIDE is seen: AHEAD, in view, loses 0.4 a frame (1.0, 0.6, 0.2, -0.2: gone at
    # the third miss); BEHIND is out of view and keeps its score; SIDE gains 1.0 a frame.
    for seq in (1, 2):
        state, _ = step(state, frame(seq, SIDE), ROBOT, cfg)
        assert landmark_counts(state) == [3] * 4
    state, _ = step(state, frame(3, SIDE), ROBOT, cfg)
    assert landmark_counts(state) == [2] * 4
    p_idx = np.arange(4)
    for slot, score, has in ((behind, 1.0, True), (side, 4.0, True), (ahead, 0.0, False)):
        slots = np.full(4, slot)
        np.testing.assert_allclose(state.landmarks.scores(p_idx, slots), score, atol=1e-12)
        assert (state.landmarks.get(p_idx, slots)[2] == has).all()


def test_without_a_miss_nothing_is_pruned():
    cfg = FilterConfig(particles=4, association="unknown")  # existence_miss 0: off
    state = initial_state(ROBOT, cfg)
    state, _ = step(state, frame(0, AHEAD, SIDE), ROBOT, cfg)
    for seq in range(1, 8):
        state, _ = step(state, frame(seq, SIDE), ROBOT, cfg)
    assert landmark_counts(state) == [2] * 4


@pytest.mark.parametrize(
    ("miss", "order"), [(0.0, "resample_first"), (1.0, "resample_first"), (1.0, "draw_first")]
)
def test_the_mappers_application_equals_the_onboard_step(miss, order):
    """The mapper reads the associated landmarks and the scores from its own map again
    (apply_record without `seen`); onboard hands tracking's over. Same maps, bit for bit, in
    either step order (draw first: the record's rows are before resampling)."""
    recording = simulate(load_scenario(SCENARIO), 3, max_time_s=60.0)
    # The filter thinks its sensor reaches 10 m further than the simulated one does: the
    # landmarks the robot leaves behind are in its view there and not seen, so they go.
    sensor = replace(recording.robot.sensor, max_range_m=recording.robot.sensor.max_range_m + 10)
    robot = replace(recording.robot, sensor=sensor)
    cfg = FilterConfig(
        particles=20,
        seed=5,
        association="unknown",
        existence_hit=0.1,
        existence_miss=miss,
        order=order,
    )
    onboard = mapper = initial_state(robot, cfg)
    moves = []  # the frames not yet predicted, predicted in one pass as onboard (the coast)

    def caught_up(state):
        controls, dt_s = np.array([c for c, _ in moves]), np.array([d for _, d in moves])
        return catch_up(state.poses, state.pose_cov, controls, dt_s, robot.motion)

    for f in recording.frames:
        onboard, _ = step(onboard, f, robot, cfg)
        if not len(f.z) and len(moves) == COAST_FRAMES:  # a coast that long is caught up
            poses, pose_cov = caught_up(mapper)
            mapper, moves = replace(mapper, poses=poses, pose_cov=pose_cov), []
        moves.append((f.control, f.dt_s))
        if not len(f.z):
            continue
        poses, pose_cov = caught_up(mapper)
        moves = []
        slices = map_slices(mapper, poses, f.z_ids, sensor, "unknown", cfg.candidate_margin_m)
        if order == "draw_first":
            assoc, seen_mean, seen_cov = associate(poses, pose_cov, f.z, slices, sensor, cfg)
            draws = normals(cfg.seed, Stream.PROPOSAL, f.seq, np.arange(20), 3)
            sample = sample_and_weigh(
                poses, pose_cov, f.z, assoc, seen_mean, seen_cov, sensor, cfg, draws
            )
            done = conclude_drawn(mapper.log_w, sample, assoc, f.seq, f.z, f.z_ids, cfg)
        else:
            prop, assoc = track_particles(poses, pose_cov, f.z, slices, sensor, cfg)
            done = conclude(mapper.log_w, prop, assoc, f.seq, f.z, f.z_ids, cfg)
        mapper = apply_record(mapper, done.record, sensor, cfg)
    assert moves == [] or onboard.coast is not None
    np.testing.assert_array_equal(mapper.poses, onboard.poses)  # as drawn, before the coast
    for a, b in zip(mapper.landmarks.dense(), onboard.landmarks.dense(), strict=True):
        np.testing.assert_array_equal(a, b)
    p_idx = np.repeat(np.arange(20), int(mapper.lm_count.max()))
    slots = np.tile(np.arange(int(mapper.lm_count.max())), 20)
    np.testing.assert_array_equal(
        mapper.landmarks.scores(p_idx, slots), onboard.landmarks.scores(p_idx, slots)
    )
    # Slots are taken in order, so a hole below a particle's count is a landmark pruned: the
    # run does exercise the pruning.
    used = mapper.landmarks.dense()[2]
    holes = ~used & (np.arange(used.shape[1]) < mapper.lm_count[:, None])
    assert holes.any() == (miss > 0)
