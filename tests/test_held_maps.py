"""The maps a worker keeps (particle_workers.held) are the onboard filter's maps of its rows
after every record, bit for bit, and the step through workers that keep them is the onboard
step: the tracker's jobs (cloud_tracker.held_jobs) and the workers' computation
(particle_workers.service.compute_held) run here in one process, over the wire format, the
workers bringing their maps up to each record from their own tracking and the resampling,
parents from other rows fetched at the record before, and rows that are new to a worker (one
joins, one leaves) fetched whole; in both association modes and step orders, with and without
a prior map. The fetches read the onboard run's own maps after each record, as the mapper's
would."""

from pathlib import Path

import numpy as np
import pytest

from cloud_tracker.held_jobs import held_jobs, tracked_of
from cloud_tracker.track import Track
from fastslam.core.coast import coast_moves
from fastslam.core.config import FilterConfig
from fastslam.core.consider import combine_held
from fastslam.core.filter import step
from fastslam.core.map_pack import BaseIndex, pack_maps, unpack_maps
from fastslam.core.state import initial_state
from fastslam.core.tracking import conclude, conclude_drawn
from fastslam.net import wire
from fastslam.net.messages import held_step_from, map_rows_fields, map_rows_from
from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate
from particle_workers.held import HeldMaps
from particle_workers.service import compute_held
from tests.test_prior_map import true_prior

SCENARIO = Path(__file__).parent / "data" / "example_webmap.json"
# Workers serving the set, by record: they join and leave as the run goes.
WORKERS = (1, 1, 2, 2, 2, 3, 3, 1, 2, 2, 2, 2)


def assert_same_maps(held, onboard, lo, hi):
    np.testing.assert_array_equal(held.landmarks.count, onboard.landmarks.count[lo:hi])
    got = held.landmarks.dense()
    want = onboard.landmarks.dense(np.arange(lo, hi))
    for a, b in zip(got, want, strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(held.poses, onboard.poses[lo:hi])
    if onboard.ids is not None:
        np.testing.assert_array_equal(held.ids.ids_of_slots(), onboard.ids.ids_of_slots())


@pytest.mark.parametrize(
    ("association", "order", "with_prior", "idle"),
    [
        ("known", "resample_first", False, False),
        ("known", "draw_first", True, False),
        ("known", "draw_first", True, True),
        ("unknown", "resample_first", True, False),
        ("unknown", "draw_first", False, False),
        ("unknown", "draw_first", False, True),
    ],
)
def test_the_step_through_workers_that_keep_maps_is_the_onboard_step(
    association, order, with_prior, idle
):
    # `idle`: each worker makes its rows' next update between jobs, as the service does
    # while its inbox is empty (HeldMaps.update_idle), on some of the records.
    recording = simulate(load_scenario(SCENARIO), seed=3, max_steps=8 * 120)
    robot = recording.robot
    prior = true_prior(recording, count=20) if with_prior else None
    cfg = FilterConfig(
        particles=30, seed=5, association=association, order=order, shards=8,
        resample_threshold=0.9, existence_miss=0.3 if association == "unknown" else 0.0,
        gate_accept=20.0, gate_new=200.0,
    )  # fmt: skip
    state = initial_state(robot, cfg, prior)
    base = BaseIndex.of(state.landmarks) if prior is not None else None
    history = {-1: state}
    fetched = []

    def fetch(robot_id, map_seq, rows, with_prior):
        fetched.append((map_seq, rows.size))
        maps = history[map_seq]
        ids = maps.ids.ids_of_slots() if maps.ids is not None else None
        pack = pack_maps(maps.landmarks, rows, base)
        return pack, ids, prior if with_prior else None, maps.poses[rows], maps.log_w[rows]

    workers = [HeldMaps(fetch) for _ in range(max(WORKERS))]
    tr = Track.start("r1", robot, cfg, ("prior.json", "ab" * 32) if prior else ("", ""))
    records = moved = expected_whole = 0
    served: dict[int, tuple[int, int]] = {}  # worker: the rows of its last job
    for frame in recording.frames:
        state, info = step(state, frame, robot, cfg)
        if frame.z.shape[0] == 0:
            tr.coast_frame(frame)
            continue
        moves = coast_moves(tr.coast, frame.control, frame.dt_s)
        pose_cov = tr.pose_cov[:0] if tr.drawn else tr.pose_cov
        count = WORKERS[records % len(WORKERS)]
        before, served = served, {}
        parts = []
        for k, (lo, hi, fields) in enumerate(
            held_jobs(tr, frame, tr.poses, pose_cov, moves, count)
        ):
            job = wire.decode(wire.encode("held_job", fields), "held_job")
            parts.append(wire.decode(compute_held(job, workers[k]), "track_result"))
            held = workers[k].held("r1", lo, hi)
            assert_same_maps(held, history[tr.last_record], lo, hi)
            # The rows' weights relative to each other are the set's.
            offset = held.log_w - history[tr.last_record].log_w[lo:hi]
            np.testing.assert_allclose(offset, offset[0], rtol=0, atol=1e-9)
            expected_whole += before.get(k) != (lo, hi)
            served[k] = (lo, hi)
            if idle and records % 3 != 2:  # (and some records without: the job makes it)
                assert workers[k].update_idle()
                assert not workers[k].update_idle()
        tracked, assoc = tracked_of(parts, order)
        finish = conclude_drawn if order == "draw_first" else conclude
        done = finish(tr.log_w, tracked, assoc, frame.seq, frame.z, frame.z_ids, cfg)
        for name in ("poses", "log_w", "slots", "associated", "new"):
            np.testing.assert_array_equal(getattr(done.record, name), getattr(info.record, name))
        if association == "known":  # what the workers' rows hold, added up, is the whole set's
            held_whole = combine_held([
                (done.weights[m["lo"] : m["hi"]].sum(), m["held_centre"], m["held_spread"])
                for m in parts
            ])  # fmt: skip
            np.testing.assert_allclose(held_whole, info.held, rtol=1e-9, atol=1e-12)
        else:
            assert all(m["held_centre"].shape[0] == 0 for m in parts)
        tr.take_record(done.record)
        tr.tracked, tr.assoc = tracked, assoc
        tr.note_record(frame.seq, 0)
        np.testing.assert_array_equal(tr.poses, state.poses)
        history[frame.seq] = state
        records += 1
        moved += done.record.ancestors is not None
    assert records >= 40 and moved >= 5
    counts = [w.counts for w in workers]
    assert sum(c.parents for c in counts) > 0  # copies of other workers' particles came in
    assert sum(c.advanced for c in counts) > records  # most jobs needed no whole rows
    updated_idle = sum(c.updated_idle for c in counts)
    assert (updated_idle > records // 2) if idle else (updated_idle == 0)
    # Whole rows exactly where a worker did not hold these rows after the record before.
    assert sum(c.whole for c in counts) == expected_whole


def test_maps_of_another_session_are_not_used():
    recording = simulate(load_scenario(SCENARIO), seed=3, max_steps=8 * 10)
    cfg = FilterConfig(particles=8, seed=1, shards=2)
    state = initial_state(recording.robot, cfg)
    calls = []

    def fetch(robot, map_seq, rows, with_prior):
        calls.append(map_seq)
        return (
            pack_maps(state.landmarks, rows), state.ids.ids_of_slots(), None, state.poses[rows],
            state.log_w[rows],
        )  # fmt: skip

    held = HeldMaps(fetch)
    sensor = recording.robot.sensor
    held.maps("r1", "e1", 0, 8, -1, None, False, sensor, cfg)
    held.maps("r1", "e1", 0, 8, -1, None, False, sensor, cfg)
    assert calls == [-1] and held.counts.reused == 1
    held.maps("r1", "e2", 0, 8, -1, None, False, sensor, cfg)  # the robot's new session
    assert calls == [-1, -1]


def test_map_rows_round_trip_with_a_prior_map():
    recording = simulate(load_scenario(SCENARIO), seed=3, max_steps=8 * 40)
    prior = true_prior(recording, count=20)
    cfg = FilterConfig(particles=10, seed=2, shards=2)
    state = initial_state(recording.robot, cfg, prior)
    base = BaseIndex.of(state.landmarks)
    for frame in recording.frames:
        state, _ = step(state, frame, recording.robot, cfg)
    rows = np.array([1, 4, 5, 9])
    pack = pack_maps(state.landmarks, rows, base)
    ids = state.ids.ids_of_slots()
    fields = map_rows_fields("r1", 40, state.poses[rows], state.log_w[rows], pack, ids, prior)
    got_pack, got_ids, got_prior, poses, log_w = map_rows_from(
        wire.decode(wire.encode("map_rows", fields), "map_rows")
    )
    np.testing.assert_array_equal(poses, state.poses[rows])
    np.testing.assert_array_equal(log_w, state.log_w[rows])
    np.testing.assert_array_equal(got_ids, ids)
    np.testing.assert_array_equal(got_prior.means, prior.means)
    # Into a store of the receiver's own, built from the prior it was sent.
    start = initial_state(recording.robot, FilterConfig(particles=1), got_prior).landmarks
    maps = unpack_maps(got_pack, start, BaseIndex.of(start))
    for a, b in zip(maps.dense(), state.landmarks.dense(rows), strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_held_job_whose_parents_are_not_its_rows_parents_is_refused():
    from tests.test_wire import valid_fields

    fields = valid_fields("held_job")  # rows 2..5, ancestors 0, 3, 3: parent 0 from elsewhere
    assert held_step_from(wire.decode(wire.encode("held_job", fields), "held_job")) is not None
    for bad in ({"parent_rows": np.array([1])}, {"ancestors": np.array([0, 3, 9])}):
        job = wire.decode(wire.encode("held_job", {**fields, **bad}), "held_job")
        with pytest.raises(wire.WireError, match="held_job"):
            held_step_from(job)
