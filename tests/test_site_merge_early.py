"""Merges of a run while it goes on (the mapper's `--site-merge-s`,
cloud_mapper.map_queries.merge_run with `final` false): each takes out of the site what the
run's previous merge put in, then merges the run's map so far from the version it started
from, so the merges of one run, early ones and the final one, leave the site where one merge
at the end would, to rounding, with each landmark counted as observed once. Offline, a run's
maps at 10, 20 and 30 s are the final maps of the same filter on the first 10, 20 and 30 s of
one recording (the filter is causal and seeded); in the cloud, a mapper merging every 0.1 s.
"""

from types import SimpleNamespace

import numpy as np
import pytest

from cloud_mapper.map_queries import SiteRun, merge_run
from cloud_mapper.sites import SiteError, SiteStore
from fastslam.core.config import FilterConfig
from fastslam.core.site import MergeConfig, RunView, SiteMap, merge
from fastslam.evaluation.runner import run_filter
from fastslam.net.transport import Counters
from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate
from tests.cloud_harness import SCENARIO, cli_gates

TIMES_S = (10.0, 20.0, 30.0)


@pytest.fixture(scope="module")
def run_maps():
    """The run's map at each of TIMES_S, and a first run's map that made the site it starts
    from (so that the run continues landmarks of a non-empty version, and makes new ones)."""
    cfg = FilterConfig(particles=30, seed=3, association="known", **cli_gates("known"))
    first = run_filter(simulate(load_scenario(SCENARIO), 4, max_time_s=15.0), cfg, progress=False)
    site, _ = merge(SiteMap.empty(), *lm(first), None, MergeConfig())  # version 1
    maps = []
    for t in TIMES_S:
        rec = simulate(load_scenario(SCENARIO), 5, max_time_s=t)
        maps.append(lm(run_filter(rec, cfg, progress=False, prior=site.prior())))
    return site, maps


def lm(result):
    return result.landmarks.ids, result.landmarks.means, result.landmarks.covs


def mapper_on(tmp_path, version1):
    store = SiteStore(tmp_path)
    store.open("yard", "known")
    store.commit("yard", version1)
    return SimpleNamespace(sites=store, site_runs={}, counters=Counters(), viz=None)


def run_at(k, maps, final):
    ids, means, covs = maps[k]
    view = RunView(np.zeros((0, 3)), 20.0, 3.0)
    return SiteRun("robot_b", "yard", 1, k, "known", ids, means, covs, None, view, final)


def test_early_merges_and_the_final_one_equal_one_merge_at_the_end(tmp_path, run_maps):
    version1, maps = run_maps
    once = mapper_on(tmp_path / "once", version1)
    merge_run(once, run_at(2, maps, True))
    single = once.sites.get("yard").current
    early = mapper_on(tmp_path / "early", version1)
    for k in (0, 1):
        merge_run(early, run_at(k, maps, False))
        assert "robot_b" in SiteStore(tmp_path / "early").get("yard").runs  # on disk
    merge_run(early, run_at(2, maps, True))
    site = SiteStore(tmp_path / "early").get("yard")  # read back: the marks were written
    assert sorted(site.versions) == [0, 1, 2, 3, 4] and site.runs == {}
    got = site.current
    np.testing.assert_array_equal(got.ids, single.ids)
    # Each landmark counted once as observed, as by the one merge.
    np.testing.assert_array_equal(got.seen, single.seen)
    np.testing.assert_array_equal(got.existence, single.existence)
    # Information: what each merge put in is taken out by the next, so the site holds the
    # whole run's evidence once, the same as one merge but for rounding (information form and
    # back once per merge: about 1e-13 m).
    np.testing.assert_allclose(got.means, single.means, rtol=0, atol=1e-9)
    np.testing.assert_allclose(got.covs, single.covs, rtol=1e-9, atol=1e-15)
    # What the subtraction prevents: each merge subtracting the version the run started
    # from counts the early evidence again (3.8 cm off, covariances 4 times too small here).
    naive = version1
    for ids, means, covs in maps:
        naive, _ = merge(naive, ids, means, covs, version1, MergeConfig())
    assert np.abs(naive.means - single.means).max() > 1e-3


def test_an_early_merge_after_the_same_record_is_refused_and_a_new_session_ends_the_run(
    tmp_path, run_maps
):
    from cloud_mapper.map_queries import _open_here

    version1, maps = run_maps
    mapper = mapper_on(tmp_path, version1)
    merge_run(mapper, run_at(1, maps, False))
    with pytest.raises(SiteError, match="merged already after record 1"):
        merge_run(mapper, run_at(0, maps, False))
    # A new session of the robot from the current version: the mark is gone, its final merge
    # subtracts the version it started from.
    _open_here(mapper.sites, "robot_b", "yard", "known", -1)
    assert mapper.sites.get("yard").runs == {}


def test_a_mapper_merging_every_fraction_of_a_second_ends_where_one_merge_would(tmp_path):
    """`--site-merge-s 0.1` on a real mapper (the robot in lock-step, as offline): the run is
    merged several times while it goes on, and the site's last version equals the one merge
    of the same run offline (tests/test_cloud_sites.py's first robot) to 1e-9."""
    from tests.cloud_harness import Cloud, assert_same_run
    from tests.test_cloud_sites import (
        FILTER_SEED,
        MAX_TIMES_S,
        PARTICLES,
        SEEDS,
        assert_same_site,
        offline,
    )

    state = tmp_path / "state"
    gates = [str(v) for k, g in cli_gates("known").items() for v in (f"--{k.replace('_', '-')}", g)]
    cloud = Cloud(tmp_path / "logs")
    try:
        cloud.router()
        cloud.service("mapper", "cloud_mapper", "--state-dir", state, "--site-merge-s", 0.1)
        cloud.service("tracker", "cloud_tracker", "--particles", PARTICLES, "--seed",
                      FILTER_SEED, *gates)  # fmt: skip
        cloud.worker("w0")
        out = tmp_path / "robot_a"
        cloud.robot(out, MAX_TIMES_S[0], SEEDS[0], "--realtime-factor", 0, "--site", "yard",
                    "--robot-id", "robot_a", name="robot_a")  # fmt: skip
        assert cloud.wait("robot_a", 180.0) == 0, cloud.tails()
    finally:
        cloud.close()
    log = cloud.log("mapper")
    early = log.count("robot robot_a's map after record")
    assert early >= 2, log
    import json

    metrics = json.loads((out / "metrics.json").read_text())
    site = SiteStore(state).get("yard")
    assert metrics["site_version"] == site.current.version == early + 1 and site.runs == {}
    runs, versions = offline("known")
    assert_same_run(out, runs[0])  # the run itself is the offline one
    got = site.current
    want = SiteMap(
        versions[1].ids, versions[1].means, versions[1].covs, versions[1].existence,
        versions[1].seen, got.version, versions[1].next_id,
    )  # fmt: skip
    assert_same_site(got, want)


def test_a_merge_asked_again_is_merged_once(tmp_path, run_maps):
    version1, maps = run_maps
    mapper = mapper_on(tmp_path, version1)
    first = merge_run(mapper, run_at(2, maps, True))
    assert merge_run(mapper, run_at(2, maps, True)) == first  # its reply lost: asked again
    assert mapper.sites.get("yard").current.version == 2
    assert mapper.counters.snapshot()["site_merges_repeated"] == 1
