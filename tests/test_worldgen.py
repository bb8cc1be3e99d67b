"""Large worlds (`fastslam scenario`, fastslam.sources.worldgen): deterministic, inside their
area, drivable, as dense as asked, and read back by the scenario and prior-map readers."""

import json
import subprocess
import sys

import numpy as np
import pytest

from fastslam.sources.prior import load_prior_map
from fastslam.sources.scenario import load_scenario, parse_scenario, scenario_document
from fastslam.sources.simulator import simulate, true_path
from fastslam.sources.worldgen import WorldSpec, make_world, true_map


def test_a_world_is_a_function_of_its_spec():
    a = make_world(WorldSpec(area_km2=0.5, landmarks=2000, seed=3))
    b = make_world(WorldSpec(area_km2=0.5, landmarks=2000, seed=3))
    c = make_world(WorldSpec(area_km2=0.5, landmarks=2000, seed=4))
    np.testing.assert_array_equal(a.landmarks, b.landmarks)
    np.testing.assert_array_equal(a.waypoints, b.waypoints)
    assert not np.array_equal(a.landmarks, c.landmarks)


def test_landmarks_fill_the_area_and_the_route_stays_inside():
    spec = WorldSpec(area_km2=0.2, landmarks=5000, seed=1)
    world = make_world(spec)
    side = spec.side_m
    assert world.landmarks.shape == (5000, 2)
    assert (world.landmarks >= 0).all() and (world.landmarks <= side).all()
    # Uniform: each quarter of the square holds about a quarter.
    quarter = np.bincount(
        (world.landmarks[:, 0] > side / 2) * 2 + (world.landmarks[:, 1] > side / 2), minlength=4
    )
    assert (np.abs(quarter - 1250) < 150).all()
    path = true_path(world)
    assert path.complete
    assert (path.poses[:, :2] > 0).all() and (path.poses[:, :2] < side).all()


def test_landmarks_in_view_match_the_density():
    # 100,000 landmarks on 5.6 km² and a 30 m half disc: 0.0179 / m² x 1414 m² = 25 in view.
    spec = WorldSpec(area_km2=5.6 / 20, landmarks=5000, seed=2)
    rec = simulate(make_world(spec), seed=0, max_time_s=60)
    seen = [len(f.z) for f in rec.frames if len(f.z)]
    assert 20 < np.mean(seen) < 30


def test_the_true_map_is_the_world_within_its_error():
    world = make_world(WorldSpec(area_km2=0.1, landmarks=3000, seed=5))
    prior = true_map(world, std_m=0.2, seed=5)
    assert prior.ids.tolist() == list(range(3000))
    err = prior.means - world.landmarks
    assert abs(err.std() - 0.2) < 0.01 and abs(err.mean()) < 0.01
    np.testing.assert_allclose(prior.covs, np.broadcast_to(0.04 * np.eye(2), (3000, 2, 2)))
    with pytest.raises(ValueError, match="std_m"):
        true_map(world, std_m=0.0, seed=0)


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("area_km2", 0.0, "area_km2"),
        ("landmarks", 0, "landmarks"),
        ("waypoints", 2, "waypoints"),
        ("route_radius", 0.95, "inside the square"),
        ("loops", 0, "loops"),
    ],
)
def test_bad_specs_are_refused(field, value, match):
    with pytest.raises(ValueError, match=match):
        WorldSpec(**{field: value})


def test_a_scenario_document_reads_back_as_the_same_scenario():
    world = make_world(WorldSpec(area_km2=0.05, landmarks=300, seed=6, loops=2))
    back = parse_scenario(json.loads(json.dumps(scenario_document(world))), "x")
    np.testing.assert_array_equal(back.landmarks, world.landmarks)
    np.testing.assert_array_equal(back.waypoints, world.waypoints)
    np.testing.assert_array_equal(back.start_pose, world.start_pose)
    assert (back.name, back.loops, back.vehicle, back.sensor) == (
        world.name,
        world.loops,
        world.vehicle,
        world.sensor,
    )


def test_fastslam_scenario_writes_a_world_and_its_map(tmp_path):
    out, prior = tmp_path / "w.json", tmp_path / "w_map.json"
    args = ["--area-km2", "0.05", "--landmarks", "400", "--seed", "7", "--out", out]
    proc = subprocess.run(
        [sys.executable, "-m", "fastslam", "scenario", *map(str, args), "--prior-map", prior],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    world = load_scenario(out)
    np.testing.assert_array_equal(
        world.landmarks, make_world(WorldSpec(area_km2=0.05, landmarks=400, seed=7)).landmarks
    )
    assert load_prior_map(prior).ids.shape == (400,)
    bad = subprocess.run(
        [sys.executable, "-m", "fastslam", "scenario", "--landmarks", "0", "--out", out],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert bad.returncode == 2 and "landmarks must be in" in bad.stderr
