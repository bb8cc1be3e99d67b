"""The maps a worker keeps (particle_workers.held) are the onboard filter's maps of its rows
after every record, bit for bit: brought up to each record from the record's rows alone,
parents from other rows fetched at the record before, and rows that are new to a worker (one
joins, one leaves) fetched whole; in both association modes and step orders, with and without
a prior map. The fetches here read the onboard run's own maps after each record, as the
mapper's would."""

from pathlib import Path

import numpy as np
import pytest

from fastslam.core.config import FilterConfig
from fastslam.core.filter import step
from fastslam.core.map_pack import BaseIndex, pack_maps, unpack_maps
from fastslam.core.mapping import StepRecord
from fastslam.core.sharded import rows_of_record
from fastslam.core.shards import worker_ranges
from fastslam.core.state import initial_state
from fastslam.net import wire
from fastslam.net.messages import held_job_fields, held_record_from, map_rows_fields, map_rows_from
from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate
from particle_workers.held import HeldMaps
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
    if onboard.ids is not None:
        np.testing.assert_array_equal(held.ids.ids_of_slots(), onboard.ids.ids_of_slots())


@pytest.mark.parametrize(
    ("association", "order", "with_prior"),
    [
        ("known", "resample_first", False),
        ("known", "draw_first", True),
        ("unknown", "resample_first", True),
        ("unknown", "draw_first", False),
    ],
)
def test_held_maps_are_the_onboard_maps_of_their_rows(association, order, with_prior):
    recording = simulate(load_scenario(SCENARIO), seed=3, max_steps=8 * 120)
    prior = true_prior(recording, count=20) if with_prior else None
    cfg = FilterConfig(
        particles=30, seed=5, association=association, order=order, shards=8,
        resample_threshold=0.9, existence_miss=0.3 if association == "unknown" else 0.0,
        gate_accept=20.0, gate_new=200.0,
    )  # fmt: skip
    state = initial_state(recording.robot, cfg, prior)
    base = BaseIndex.of(state.landmarks) if prior is not None else None
    history = {-1: state}
    fetched = []

    def fetch(robot, map_seq, rows, with_prior):
        fetched.append((map_seq, rows.size))
        maps = history[map_seq]
        ids = maps.ids.ids_of_slots() if maps.ids is not None else None
        return pack_maps(maps.landmarks, rows, base), ids, prior if with_prior else None

    workers = [HeldMaps(fetch) for _ in range(max(WORKERS))]
    record, record_base, last = None, -1, -1
    records = moved = expected_whole = 0
    served = {}  # worker: the rows of its last job
    for frame in recording.frames:
        state, info = step(state, frame, recording.robot, cfg)
        if info.record is None:
            continue
        # The job of this frame, on the maps after the record before it.
        count = WORKERS[records % len(WORKERS)]
        before, served = served, {}
        for k, (lo, hi) in enumerate(worker_ranges(cfg.particles, cfg.shards, count)):
            part = None
            if record is not None:
                _, part = rows_of_record(record, lo, hi)
            held = workers[k].maps(
                "r1", "e1", lo, hi, last, record_base, part, prior is not None,
                recording.robot.sensor, cfg,
            )  # fmt: skip
            assert_same_maps(held, history[last], lo, hi)
            expected_whole += before.get(k) != (lo, hi)
            served[k] = (lo, hi)
        record, record_base, last = info.record, last, info.record.seq
        history[last] = state
        records += 1
        moved += record.ancestors is not None
    assert records >= 40 and moved >= 5
    counts = [w.counts for w in workers]
    assert sum(c.parents for c in counts) > 0  # copies of other workers' particles came in
    assert sum(c.advanced for c in counts) > records  # most jobs needed no whole rows
    # Whole rows exactly where a worker did not hold these rows after the record before.
    assert sum(c.whole for c in counts) == expected_whole


def test_maps_of_another_session_are_not_used():
    recording = simulate(load_scenario(SCENARIO), seed=3, max_steps=8 * 10)
    cfg = FilterConfig(particles=8, seed=1, shards=2)
    state = initial_state(recording.robot, cfg)
    calls = []

    def fetch(robot, map_seq, rows, with_prior):
        calls.append(map_seq)
        return pack_maps(state.landmarks, rows), state.ids.ids_of_slots(), None

    held = HeldMaps(fetch)
    sensor = recording.robot.sensor
    held.maps("r1", "e1", 0, 8, -1, -2, None, False, sensor, cfg)
    held.maps("r1", "e1", 0, 8, -1, -2, None, False, sensor, cfg)
    assert calls == [-1] and held.counts.reused == 1
    held.maps("r1", "e2", 0, 8, -1, -2, None, False, sensor, cfg)  # the robot's new session
    assert calls == [-1, -1]


def _record(p=12, z=3, resample_after=True):
    rng = np.random.default_rng(4)
    associated = rng.random((p, z)) < 0.5
    new = ~associated & (rng.random((p, z)) < 0.5)
    return StepRecord(
        seq=9, z=rng.uniform(1, 5, (z, 2)), z_ids=np.array([3, 7, 11]),
        ancestors=np.array([0, 0, 1, 5, 5, 5, 2, 7, 11, 11, 8, 9]), poses=rng.normal(size=(p, 3)),
        log_w=-rng.uniform(0, 3, p), slots=np.where(associated | new, 2, -1),
        associated=associated, new=new, resample_after=resample_after,
    )  # fmt: skip


@pytest.mark.parametrize("resample_after", [False, True])
def test_a_held_job_carries_its_rows_of_the_record(resample_after):
    recording = simulate(load_scenario(SCENARIO), seed=3, max_steps=8)
    record = _record(resample_after=resample_after)
    cfg = FilterConfig(particles=12, shards=4, order="draw_first" if resample_after else
                       "resample_first")  # fmt: skip
    lo, hi = 3, 9
    rows, part = rows_of_record(record, lo, hi)
    # Drawing first, the parents from other rows (2 and 11) come along, sorted.
    extra = [2, 11] if resample_after else []
    np.testing.assert_array_equal(rows, [*range(lo, hi), *extra])
    fields = held_job_fields(
        "r1", "e1", 10, lo, hi, recording.robot, cfg, ("", ""), np.zeros((12, 3)),
        np.zeros((0, 3, 3)), (np.zeros((1, 2)), np.full(1, 0.025)), recording.frames[0], 9,
        (7, rows, part),
    )  # fmt: skip
    job = wire.decode(wire.encode("held_job", fields), "held_job")
    got = held_record_from(job)
    for name in ("z", "z_ids", "ancestors", "poses", "log_w", "slots", "associated", "new"):
        np.testing.assert_array_equal(getattr(got, name), getattr(part, name))
    assert (got.seq, got.resample_after, job["base_seq"]) == (9, resample_after, 7)
    # Rows that are not the holder's: refused.
    fields["rec_rows"] = rows[::-1].copy()
    with pytest.raises(wire.WireError, match="rec_rows"):
        held_record_from(wire.decode(wire.encode("held_job", fields), "held_job"))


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
    data = wire.encode("map_rows", map_rows_fields("r1", 40, pack, ids, prior))
    got_pack, got_ids, got_prior = map_rows_from(wire.decode(data, "map_rows"))
    np.testing.assert_array_equal(got_ids, ids)
    np.testing.assert_array_equal(got_prior.means, prior.means)
    # Into a store of the receiver's own, built from the prior it was sent.
    start = initial_state(recording.robot, FilterConfig(particles=1), got_prior).landmarks
    maps = unpack_maps(got_pack, start, BaseIndex.of(start))
    for a, b in zip(maps.dense(), state.landmarks.dense(rows), strict=True):
        np.testing.assert_array_equal(a, b)
