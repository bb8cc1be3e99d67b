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
from fastslam.core.map_pack import BaseIndex, pack_maps
from fastslam.core.sharded import rows_of_record
from fastslam.core.shards import worker_ranges
from fastslam.core.state import initial_state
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
