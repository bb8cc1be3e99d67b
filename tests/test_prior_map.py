"""Prior maps: the reader names the bad field; a run from a prior map equals the per-particle
reference started from the same map; a robot continues from an earlier run's map.json."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fastslam.core.config import FilterConfig
from fastslam.core.estimate import state_map
from fastslam.core.filter import caught_up, step
from fastslam.core.state import PriorMap, initial_state, spatial_order
from fastslam.evaluation.outputs import read_map_json, write_map_json
from fastslam.sources.prior import PriorMapError, load_prior_map, parse_prior_map
from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate
from tests.reference_fastslam2 import initial_particles, reference_step
from tests.test_filter_vs_reference import TOL, assert_same

DATA = Path(__file__).parent / "data"
SCENARIO = DATA / "example_webmap.json"


def good_document() -> dict:
    return {
        "landmarks": [
            {"id": 4, "mean": [1.0, 2.0], "cov": [[0.5, 0.1], [0.1, 0.4]]},
            {"id": 9, "mean": [-3, 0.25], "cov": [[1, 0], [0, 1]]},
        ]
    }


def test_a_written_map_reads_back_exactly(tmp_path):
    rng = np.random.default_rng(0)
    ids = np.array([3, 17, 2, 40])
    means = rng.normal(size=(4, 2)) * 100
    a = rng.normal(size=(4, 2, 2))
    covs = a @ np.swapaxes(a, 1, 2) + 0.1 * np.eye(2)
    write_map_json(tmp_path / "map.json", ids, means, covs)
    prior = load_prior_map(tmp_path / "map.json")
    np.testing.assert_array_equal(prior.ids, ids)
    np.testing.assert_array_equal(prior.means, means)
    np.testing.assert_array_equal(prior.covs, covs)


def _with(doc, index, **changes):
    doc = json.loads(json.dumps(doc))
    doc["landmarks"][index].update(changes)
    return doc


@pytest.mark.parametrize(
    ("document", "message"),
    [
        ([1, 2], "a map must be a JSON object"),
        ({"landmarks": [], "extra": 1}, r"^extra: unknown field"),
        ({}, r"^landmarks: required field is missing"),
        ({"landmarks": {"id": 1}}, r"^landmarks: must be a list"),
        ({"landmarks": [7]}, r"^landmarks\[0\]: must be"),
        (
            _with(good_document(), 1, id=4),
            r"^landmarks\[1\]\.id: duplicate id 4 \(also landmarks\[0\]\)",
        ),
        (_with(good_document(), 0, id=-1), r"^landmarks\[0\]\.id: must be an integer in"),
        (_with(good_document(), 0, id=2.0), r"^landmarks\[0\]\.id: must be an integer in"),
        (_with(good_document(), 0, id=True), r"^landmarks\[0\]\.id: must be an integer in"),
        (_with(good_document(), 0, id=2**40), r"^landmarks\[0\]\.id: must be an integer in"),
        (_with(good_document(), 1, mean=[1.0]), r"^landmarks\[1\]\.mean: must be \[x, y\]"),
        (_with(good_document(), 1, mean=[1.0, "a"]), r"^landmarks\[1\]\.mean: must be \[x, y\]"),
        (_with(good_document(), 1, mean=[1.0, 10**400]), r"^landmarks\[1\]\.mean"),
        (
            _with(good_document(), 0, cov=[[1, 0], [0, -1]]),
            r"^landmarks\[0\]\.cov: must be symmetric positive definite",
        ),
        (
            _with(good_document(), 0, cov=[[1, 0.5], [0, 1]]),
            r"^landmarks\[0\]\.cov: must be symmetric positive definite",
        ),
        (
            _with(good_document(), 0, cov=[[1, 2], [2, 1]]),
            r"^landmarks\[0\]\.cov: must be symmetric positive definite",
        ),
        (
            _with(good_document(), 0, cov=[1, 0, 0, 1]),
            r"^landmarks\[0\]\.cov: must be a 2x2 matrix",
        ),
        (_with(good_document(), 0, colour="red"), r"^landmarks\[0\]\.colour: unknown field"),
    ],
)
def test_bad_maps_are_refused_naming_the_field(document, message):
    with pytest.raises(PriorMapError, match=message):
        parse_prior_map(document)


def test_bad_files_are_refused_naming_the_file(tmp_path):
    with pytest.raises(PriorMapError, match="no such prior map file"):
        load_prior_map(tmp_path / "none.json")
    broken = tmp_path / "broken.json"
    broken.write_text('{"landmarks": [', encoding="utf-8")
    with pytest.raises(PriorMapError, match=r"broken\.json: invalid JSON at line 1"):
        load_prior_map(broken)
    missing = tmp_path / "missing.json"
    missing.write_text(json.dumps({"landmarks": [{"id": 1, "mean": [0, 0]}]}), encoding="utf-8")
    with pytest.raises(
        PriorMapError, match=r"missing\.json: landmarks\[0\]\.cov: required"
    ) as info:
        load_prior_map(missing)
    assert info.value.field == "landmarks[0].cov"


def true_prior(recording, std_m=0.3, count=None) -> PriorMap:
    rng = np.random.default_rng(1)
    ids = recording.truth_landmark_ids[:count]
    means = recording.truth_landmarks[: len(ids)] + rng.normal(0, std_m, (len(ids), 2))
    covs = np.broadcast_to(std_m**2 * np.eye(2), (len(ids), 2, 2)).copy()
    return PriorMap(ids.copy(), means, covs)


@pytest.mark.parametrize("association", ["known", "unknown"])
def test_a_run_from_a_prior_map_equals_the_reference_from_it(association):
    """The reference starts every particle with the prior's landmarks, keyed as the core keys
    them (identity, or creation order = the prior's spatial order with unknown association)."""
    recording = simulate(load_scenario(SCENARIO), seed=2, max_steps=8 * 30)
    prior = true_prior(recording, count=20)  # 20 of 35 known; the others are new
    cfg = FilterConfig(particles=10, seed=4, association=association, resample_threshold=0.9)
    state = initial_state(recording.robot, cfg, prior)
    refs = initial_particles(recording.robot, cfg)
    order = spatial_order(prior.means)
    keys = prior.ids[order] if association == "known" else np.arange(len(order))
    for ref in refs:
        ref.landmarks = {
            int(k): (prior.means[i].copy(), prior.covs[i].copy())
            for k, i in zip(keys, order, strict=True)
        }
    updated = 0
    for frame in recording.frames:
        state, info = step(state, frame, recording.robot, cfg)
        result = reference_step(refs, frame, recording.robot, cfg)
        refs = result.particles
        np.testing.assert_allclose(info.estimate.mean, result.mean_pose, rtol=0, atol=TOL)
        if info.association is not None:
            updated += int(info.association.associated.sum())
        assert_same(caught_up(state, recording.robot.motion), refs)
    assert updated > 100  # prior landmarks were re-observed and updated
    landmarks = state_map(state, association)
    assert len(landmarks.ids) > 20


def test_every_particle_shares_the_prior_stored_once():
    recording = simulate(load_scenario(SCENARIO), seed=2, max_steps=10)
    prior = true_prior(recording)
    state = initial_state(recording.robot, FilterConfig(particles=1000), prior)
    stats = state.landmarks.stats()
    leaf = state.landmarks.layout.leaf
    assert stats.leaves == -(-35 // leaf)  # 35 landmarks in blocks, once, not 35 x 1000
    assert stats.bytes_per_particle < 100


def fastslam(*args):
    return subprocess.run(
        [sys.executable, "-m", "fastslam", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_a_robot_continues_from_an_earlier_runs_map(tmp_path):
    """Run 1 maps the first 40 s; run 2 starts from its map.json and keeps its landmarks."""
    first, second = tmp_path / "first", tmp_path / "second"
    common = ["--scenario", SCENARIO, "--particles", 30, "--seed", 5]
    proc = fastslam("run", *common, "--max-time-s", 40, "--out", first)
    assert proc.returncode == 0, proc.stderr
    ids, means, _ = read_map_json(first / "map.json")
    proc = fastslam(
        "run", *common, "--max-time-s", 10, "--prior-map", first / "map.json", "--out", second
    )
    assert proc.returncode == 0, proc.stderr
    ids2, means2, _ = read_map_json(second / "map.json")
    assert set(ids2) == set(ids)  # the first 10 s saw nothing the first 40 s had not
    # Landmarks the second run did not see again are the first run's (to round-off: the map
    # is a mixture over particles that all hold the same values); the others moved.
    lookup = dict(zip(ids.tolist(), means.tolist(), strict=True))
    diff = np.array(
        [np.abs(np.subtract(lookup[i], m)).max() for i, m in zip(ids2, means2, strict=True)]
    )
    assert (diff < 1e-9).sum() >= 3 and (diff > 1e-6).sum() >= 1


def test_run_refuses_a_bad_prior_map_naming_the_field(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(_with(good_document(), 1, cov=[[1, 0], [0, 0]])), encoding="utf-8")
    proc = fastslam("run", "--scenario", SCENARIO, "--max-time-s", 1, "--prior-map", bad)
    assert proc.returncode == 2
    assert "landmarks[1].cov: must be symmetric positive definite" in proc.stderr
