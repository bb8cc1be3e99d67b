"""Site maps through the cloud: two robots one after another at one site, the second starting
from what the first left (its welcome names site version 1, its particles hold the merge of
the first run's map), equal to the same sequence offline (`fastslam.core.site.merge` between
two `run_filter` runs) to 1e-9, with the mapper SIGKILLed and started again between them
(the site read back from its --state-dir) or not. Real processes on loopback."""

import json

import numpy as np
import pytest

from cloud_mapper.sites import SiteStore
from fastslam.core.config import FilterConfig
from fastslam.core.site import MergeConfig, RunView, SiteMap, merge, prior_origin
from fastslam.evaluation.runner import run_filter
from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate
from tests.cloud_harness import SCENARIO, Cloud, assert_same_run, cli_gates

MAX_TIME_S = 20.0
PARTICLES = 30
FILTER_SEED = 3
SEEDS = (4, 5)  # the two robots' drives (simulation seeds) through the one world


def offline(association: str):
    """The sequence without the cloud: robot A from the empty site, its map merged (version
    1), robot B from version 1 and its map merged (version 2)."""
    cfg = FilterConfig(
        particles=PARTICLES, seed=FILTER_SEED, association=association, **cli_gates(association)
    )
    merging = MergeConfig(association=association)
    site, runs, versions = SiteMap.empty(), [], [SiteMap.empty()]
    for seed in SEEDS:
        recording = simulate(load_scenario(SCENARIO), seed, max_time_s=MAX_TIME_S)
        start = site
        result = run_filter(
            recording, cfg, progress=False, prior=start.prior() if len(start) else None
        )
        lm, sensor = result.landmarks, recording.robot.sensor
        origin = prior_origin(lm.ids, start) if association == "unknown" else None
        view = RunView(result.poses, sensor.max_range_m, sensor.fov_rad)
        site, _ = merge(site, lm.ids, lm.means, lm.covs, start, merging, origin, view)
        runs.append(result)
        versions.append(site)
    return runs, versions


def assert_same_site(a: SiteMap, b: SiteMap, tol: float = 1e-9) -> None:
    assert (a.version, a.next_id) == (b.version, b.next_id)
    np.testing.assert_array_equal(a.ids, b.ids)
    np.testing.assert_array_equal(a.seen, b.seen)
    np.testing.assert_allclose(a.means, b.means, rtol=0, atol=tol)
    np.testing.assert_allclose(a.covs, b.covs, rtol=0, atol=tol)
    np.testing.assert_allclose(a.existence, b.existence, rtol=0, atol=tol)


@pytest.mark.parametrize(
    ("association", "kill"), [("known", False), ("known", True), ("unknown", True)]
)
def test_robots_one_after_another_at_a_site(tmp_path, association, kill):
    state = tmp_path / "mapper_state"
    gates = [
        str(v) for k, g in cli_gates(association).items() for v in (f"--{k.replace('_', '-')}", g)
    ]
    cloud = Cloud(tmp_path / "logs")
    try:
        cloud.router()
        cloud.service("mapper", "cloud_mapper", "--state-dir", state)
        cloud.service(
            "tracker", "cloud_tracker", "--particles", PARTICLES, "--seed", FILTER_SEED,
            "--association", association, *gates,
        )  # fmt: skip
        cloud.worker("w0")
        outs = [tmp_path / "a", tmp_path / "b"]
        for k, (seed, out) in enumerate(zip(SEEDS, outs, strict=True)):
            if k == 1 and kill:
                cloud.kill("mapper")  # the site's version 1 is on disk, nothing else
                cloud.service("mapper2", "cloud_mapper", "--state-dir", state)
                cloud.wait_log("mapper2", "mapper ready", 60.0)
            name = f"robot_{'ab'[k]}"
            cloud.robot(out, MAX_TIME_S, seed, "--realtime-factor", 0, "--site", "yard",
                        "--robot-id", name, name=name)  # fmt: skip
            assert cloud.wait(name, 180.0) == 0, cloud.tails()
        mapper = "mapper2" if kill else "mapper"
        assert "site yard: read" in cloud.log(mapper) or not kill, cloud.log(mapper)
    finally:
        cloud.close()
    runs, versions = offline(association)
    metrics = [json.loads((out / "metrics.json").read_text()) for out in outs]
    # A from the empty site into version 1; B from version 1 (its welcome said so, with the
    # merge's landmarks) into version 2.
    assert [m["site_version_start"] for m in metrics] == [0, 1]
    assert [m["site_version"] for m in metrics] == [1, 2]
    assert metrics[1]["site_landmarks_start"] == len(versions[1]) > 0
    assert "at site yard, from its version 1" in (tmp_path / "logs" / "robot_b.log").read_text()
    for out, result in zip(outs, runs, strict=True):
        assert_same_run(out, result)
    # B started from the merge: the landmarks of version 1 are in its map, continued.
    b_ids = runs[1].landmarks.ids
    if association == "known":
        assert np.isin(versions[1].ids, b_ids).all()
    else:
        assert (prior_origin(b_ids, versions[1]) >= 0).sum() == len(versions[1])
    # The mapper's site file: every version, equal to the offline merges.
    site = SiteStore(state).get("yard")
    assert sorted(site.versions) == [0, 1, 2] and site.association == association
    for v in (1, 2):
        assert_same_site(site.versions[v], versions[v])
