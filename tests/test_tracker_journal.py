"""The tracker's journal read back (cloud_tracker.journal.recover) is the particle set that the
onboard filter holds after the same frames, bit for bit: in both step orders (drawing first,
the records resample after the draw), through frames without observations (the coast), and
through a coast longer than COAST_FRAMES, which is caught up on the way; and the pose
covariance's consider term (fastslam.core.consider) is rebuilt from the journalled poses as
the onboard run left it."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from cloud_tracker.journal import SessionJournal, recover
from fastslam.core.coast import COAST_FRAMES, catch_up
from fastslam.core.config import FilterConfig
from fastslam.core.consider import MapError, published
from fastslam.core.filter import caught_up, step
from fastslam.core.state import initial_state
from fastslam.net import wire
from fastslam.net.messages import frame_fields, record_fields
from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate

SCENARIO = Path(__file__).parent / "data" / "example_webmap.json"
ROBOT = "robot_1"


@pytest.mark.parametrize("order", ["resample_first", "draw_first"])
def test_the_journal_replays_to_the_onboard_state(tmp_path, order):
    recording = simulate(load_scenario(SCENARIO), seed=3, max_steps=8 * 80)
    model = recording.robot
    cfg = FilterConfig(particles=25, seed=9, order=order, resample_threshold=0.9)
    # A blind stretch longer than a coast may grow: the observations of 300 frames dropped.
    frames = list(recording.frames)
    for i in range(100, 400):
        frames[i] = replace(frames[i], z=frames[i].z[:0], z_ids=frames[i].z_ids[:0])
    journal = SessionJournal(tmp_path, ROBOT)
    hello = {"robot": ROBOT, "resume": False, "frame_rate_hz": 40.0, **wire.robot_fields(model)}
    journal.begin(
        wire.encode("hello", {**hello, **wire.prior_fields("", ""), "site": ""}),
        wire.encode(
            "welcome",
            {"robot": ROBOT, "next_seq": 0, **wire.filter_fields(cfg), **wire.site_start_fields()},
        ),
    )
    state, prev, checked, longest = initial_state(model, cfg), -1, 0, 0
    error, widest = MapError.empty(), 0.0
    for frame in frames[:-1]:
        state, info = step(state, frame, model, cfg)
        error, cov = published(
            error, cfg, model.sensor, info.estimate, frame, info.held, info.record
        )
        pose = wire.encode("pose", pose_fields(frame, info.estimate.mean, cov, error.term))
        widest = max(widest, float(np.trace(error.term)))
        record = None
        if info.record is not None:
            record = wire.encode("record", record_fields(info.record, prev))
            prev = frame.seq
        longest = max(longest, state.coast.count if state.coast else 0)
        journal.frame(frame.seq, wire.encode("frame", frame_fields(frame, 0.0)), pose, record)
        # Read back where it is hardest: after records that resampled (and at the end).
        if (info.ancestors is not None and checked < 4) or frame.seq == frames[-2].seq:
            assert_replays(tmp_path, state, error, frames[frame.seq + 1], model, cfg)
            checked += 1
    journal.close()
    assert longest == COAST_FRAMES  # the coast was caught up on the way
    assert checked == 5
    assert error.ids.size >= 4 and widest > 0.1  # landmarks placed, a term of them carried


def pose_fields(frame, mean, cov, term) -> dict:
    return {
        "robot": ROBOT, "seq": frame.seq, "t_s": frame.t_s, "mean": mean, "cov": cov,
        "map_term": term, "particles": 25, "map_seq": -1, "resampled": False,
        "tracker_s": 0.0, "workers_s": 0.0, "map_wait_s": 0.0,
    }  # fmt: skip


def assert_replays(state_dir, state, error, following, model, cfg):
    """The Track read back from the journal is `state` with the consider term's `error`, and
    takes `following` (without its observations) as onboard does."""
    (track, again), *_ = recover(state_dir, staleness=0).values()
    again.close()
    for name in ("ids", "inherited", "term"):
        np.testing.assert_array_equal(getattr(track.error, name), getattr(error, name))
    assert track.next_seq == following.seq
    np.testing.assert_array_equal(track.log_w, state.log_w)
    now = caught_up(state, model.motion)
    controls, dt_s = track.coast.controls() if track.coast else (np.zeros((0, 2)), np.zeros(0))
    poses, pose_cov = catch_up(track.poses, track.pose_cov, controls, dt_s, model.motion)
    np.testing.assert_array_equal(poses, now.poses)
    np.testing.assert_array_equal(pose_cov, now.pose_cov)
    blind = replace(following, z=following.z[:0], z_ids=following.z_ids[:0])
    estimate, (_, info) = track.coast_frame(blind), step(state, blind, model, cfg)
    np.testing.assert_array_equal(estimate.mean, info.estimate.mean)
    np.testing.assert_array_equal(estimate.cov, info.estimate.cov)
