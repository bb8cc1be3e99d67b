"""Staleness K: with a slow mapper, K = 0 waits for every landmark update and stays exact;
K > 0 tracks on maps up to K records old (never older) instead of waiting, and is the exact
run until the first frame tracked on an older map."""

import csv
import json

import numpy as np
import pytest

from cloud_mapper.slices import rows_through
from fastslam.core.angles import wrap_angle
from fastslam.core.config import FilterConfig
from fastslam.core.estimate import pose_estimate
from fastslam.core.mapping import apply_record, known_slices
from fastslam.core.motion import predict
from fastslam.core.state import initial_state, weights_from_log
from fastslam.core.tracking import conclude, track_particles
from fastslam.evaluation.outputs import read_tum
from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate
from tests.cloud_harness import SCENARIO, assert_same_run, onboard, run_demo

MAX_TIME_S = 10.0
PARTICLES = 40
SEED = 3
# Ten times what the tracker needs between two observation frames, even on a loaded machine:
# with K >= 1 the mapper falls behind by K records and stays there.
MAPPER_DELAY_S = 0.2


def demo(out, staleness):
    run_demo(
        out,
        MAX_TIME_S,
        PARTICLES,
        SEED,
        "--workers",
        1,
        "--staleness",
        staleness,
        "--mapper-delay-s",
        MAPPER_DELAY_S,
    )
    with open(out / "latency.csv") as fh:
        rows = list(csv.DictReader(fh))
    lags = np.array([int(r["map_lag"]) if int(r["observations"]) else -1 for r in rows])
    map_seqs = np.array([int(r["map_seq"]) for r in rows])
    return lags, map_seqs, json.loads((out / "metrics.json").read_text())


def replay(map_seqs: np.ndarray) -> np.ndarray:
    """The tracker and the mapper of a run with staleness, in this process: each frame with
    observations tracked on the map after record `map_seqs[k]` (the one its pose says it
    used), the tracker's particles mapped onto that map through the ancestries of the
    records since (as the mapper does), every record applied to the newest map. Returns the
    estimate `(T, 3)` of every frame."""
    recording = simulate(load_scenario(SCENARIO), SEED, max_time_s=MAX_TIME_S)
    robot, sensor = recording.robot, recording.robot.sensor
    cfg = FilterConfig(particles=PARTICLES, seed=SEED)
    state = initial_state(robot, cfg)
    poses, pose_cov, log_w = state.poses, state.pose_cov, state.log_w
    maps, newest, records = {-1: state}, -1, []
    out = np.empty((len(recording.frames), 3))
    for i, frame in enumerate(recording.frames):
        poses, pose_cov = predict(poses, pose_cov, frame.control, frame.dt_s, robot.motion)
        if not len(frame.z):
            out[i] = pose_estimate(poses, pose_cov, weights_from_log(log_w)).mean
            continue
        used = int(map_seqs[i])
        ancestry = [a for seq, a in records if seq > used and a is not None]
        rows = rows_through(ancestry, PARTICLES)
        view = maps[used].select(rows)
        slices = known_slices(view, frame.z_ids)
        prop, assoc = track_particles(poses, pose_cov, frame.z, slices, sensor, cfg)
        done = conclude(log_w, prop, assoc, frame.seq, frame.z, frame.z_ids, cfg)
        out[i] = done.estimate.mean
        record = done.record
        poses, pose_cov, log_w = record.poses, np.zeros_like(pose_cov), record.log_w
        maps[frame.seq] = apply_record(maps[newest], record, sensor, cfg)
        newest = frame.seq
        records.append((frame.seq, record.ancestors))
    return out


@pytest.fixture(scope="module")
def reference():
    return onboard(MAX_TIME_S, PARTICLES, SEED, "known")


def test_staleness_zero_waits_and_stays_exact(tmp_path, reference):
    lags, _, _ = demo(tmp_path / "k0", 0)
    assert (lags[lags >= 0] == 0).all()
    assert_same_run(tmp_path / "k0", reference)


@pytest.mark.parametrize("staleness", [1, 2])
def test_staleness_uses_older_maps_within_the_bound(tmp_path, reference, staleness):
    out = tmp_path / f"k{staleness}"
    lags, map_seqs, metrics = demo(out, staleness)
    obs = lags[lags >= 0]
    assert obs.max() <= staleness
    # The slow mapper falls behind, so most frames track on an older map.
    assert (obs > 0).mean() > 0.5, np.bincount(obs)
    assert metrics["landmarks_mapped"] == len(reference.landmarks.ids)
    # Exactly what tracking on those older maps gives: the services' run equals a replay in
    # this process that uses, frame by frame, the map each pose says it used (a tracker that
    # ignored the map, or a mapper that mapped the particles wrongly, would not).
    _, poses = read_tum(out / "estimate.tum")
    expected = replay(map_seqs)
    np.testing.assert_allclose(poses[:, :2], expected[:, :2], rtol=0, atol=1e-9)
    np.testing.assert_allclose(wrap_angle(poses[:, 2] - expected[:, 2]), 0.0, atol=1e-9)
    # ... and not the exact run, which it leaves at the first frame on an older map.
    assert np.abs(poses[:, :2] - reference.poses[:, :2]).max() > 1e-6
