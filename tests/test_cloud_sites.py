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
from fastslam.core.consider import placed_error, site_covs
from fastslam.core.site import MergeConfig, RunView, SiteMap, merge, prior_origin
from fastslam.evaluation.runner import run_filter
from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate
from tests.cloud_harness import (
    SCENARIO,
    Cloud,
    PoseWatch,
    assert_same_run,
    cli_gates,
    wait_until,
)

PARTICLES = 30
FILTER_SEED = 3
# The two robots' drives through the one world: simulation seeds and how far they go (B past
# where A stopped: it continues A's landmarks and adds its own).
SEEDS = (4, 5)
MAX_TIMES_S = (20.0, 40.0)


def handed(result, start: SiteMap) -> np.ndarray:
    """`(N, 2, 2)`: the covariances a robot's run hands the site it started from at `start`:
    with known association, those of the landmarks it placed with the map's inherited error
    (the robot sends its first sightings, the mapper takes the site's out:
    cloud_mapper.map_queries); with unknown association the mixture."""
    lm, seen = result.landmarks, result.sighted
    if seen is None:
        return lm.covs
    return site_covs(lm.ids, lm.covs, placed_error(seen.ids, seen.inherited[:, :2, :2], start.ids))


def offline(association: str):
    """The sequence without the cloud: robot A from the empty site, its map merged (version
    1), robot B from version 1 and its map merged (version 2)."""
    cfg = FilterConfig(
        particles=PARTICLES, seed=FILTER_SEED, association=association, **cli_gates(association)
    )
    merging = MergeConfig(association=association)
    site, runs, versions = SiteMap.empty(), [], [SiteMap.empty()]
    for seed, max_time_s in zip(SEEDS, MAX_TIMES_S, strict=True):
        recording = simulate(load_scenario(SCENARIO), seed, max_time_s=max_time_s)
        start = site
        result = run_filter(
            recording, cfg, progress=False, prior=start.prior() if len(start) else None
        )
        lm, sensor = result.landmarks, recording.robot.sensor
        origin = prior_origin(lm.ids, start) if association == "unknown" else None
        view = RunView(result.poses, sensor.max_range_m, sensor.fov_rad)
        covs = handed(result, start)
        if association == "known" and len(start) == 0:
            assert np.trace(covs - lm.covs, axis1=1, axis2=2).min() > 1e-3  # not the mixture
        site, _ = merge(site, lm.ids, lm.means, covs, start, merging, origin, view)
        runs.append(result)
        versions.append(site)
    return runs, versions


def assert_merged_once(cloud: Cloud, robot: str, seed: int) -> None:
    """A robot's merge asked again (its reply lost) gets the same reply and changes nothing;
    one naming another version than its session started from is refused, saying why."""
    from fastslam.net import keys, wire
    from fastslam.net.transport import Refused, request

    frames = simulate(load_scenario(SCENARIO), seed, max_time_s=MAX_TIMES_S[0]).frames
    last = max(f.seq for f in frames if f.z.shape[0])
    fields = {"robot": robot, "site": "yard", "last_seq": last, "poses": np.zeros((1, 3))}
    session = cloud.client()
    try:
        same = wire.encode("site_merge", {**fields, "site_version": 0})
        again = request(session, keys.site_merge(robot), same, "site_merged", 10.0)
        assert again is not None and (again["from_version"], again["version"]) == (0, 1)
        other = wire.encode("site_merge", {**fields, "site_version": 3})
        said = "started from site 'yard' version 0, not site 'yard' version 3"
        with pytest.raises(Refused, match=said):
            request(session, keys.site_merge(robot), other, "site_merged", 10.0)
    finally:
        session.close()
    cloud.wait_log("mapper", "site yard: robot robot_a's map merged .from version 0.: version 1")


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
            cloud.robot(out, MAX_TIMES_S[k], seed, "--realtime-factor", 0, "--site", "yard",
                        "--robot-id", name, name=name)  # fmt: skip
            assert cloud.wait(name, 180.0) == 0, cloud.tails()
            if k == 0 and not kill:
                assert_merged_once(cloud, name, seed)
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
    assert len(versions[2]) > len(versions[1])  # B mapped more than A: both are in the site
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


@pytest.mark.parametrize("killed", ["mapper", "tracker"])
def test_a_service_killed_mid_run_reopens_the_maps_from_the_version_the_run_started_from(
    tmp_path, killed
):
    """Robot B runs from version 1, and the mapper or the tracker is SIGKILLed mid-run and
    started again. Before the mapper's kill robot C, from version 1 too, ends and makes
    version 2: the tracker's journal still opens B's maps from version 1, which the new
    mapper reads back from its --state-dir, and B's merge makes version 3 from it. B's run
    and merge equal the run without the kill; C's equal the offline ones."""
    state, out, c_out = tmp_path / "mapper_state", tmp_path / "b", tmp_path / "c"
    runs, versions = offline("known")
    store = SiteStore(state)  # version 1 as robot A's merge left it (test above)
    store.open("yard", "known")
    store.commit("yard", versions[1])
    c_seed, c_time_s = 6, 10.0
    cfg = FilterConfig(particles=PARTICLES, seed=FILTER_SEED)
    c_rec = simulate(load_scenario(SCENARIO), c_seed, max_time_s=c_time_s)
    c_run = run_filter(c_rec, cfg, progress=False, prior=versions[1].prior())
    tracker = ("cloud_tracker", "--particles", PARTICLES, "--seed", FILTER_SEED,
               "--state-dir", tmp_path / "tracker_state")  # fmt: skip
    cloud = Cloud(tmp_path / "logs")
    try:
        cloud.router()
        cloud.service("mapper", "cloud_mapper", "--state-dir", state)
        cloud.service("tracker", *tracker)
        cloud.worker("w0")
        watch = PoseWatch(cloud, "robot_b")
        try:
            # At twice real time (20 s), so that the kill comes mid-run.
            cloud.robot(out, MAX_TIMES_S[1], SEEDS[1], "--realtime-factor", 2, "--site", "yard",
                        "--robot-id", "robot_b", name="robot_b")  # fmt: skip
            wait_until(lambda: watch.seq >= 100, 90.0, "the run to get going")
            if killed == "mapper":
                cloud.robot(c_out, c_time_s, c_seed, "--realtime-factor", 0, "--site", "yard",
                            "--robot-id", "robot_c", name="robot_c")  # fmt: skip
                assert cloud.wait("robot_c", 120.0) == 0, cloud.tails()
            cloud.kill(killed)
            at_kill = watch.seq
            cloud.service(f"{killed}2", *(("cloud_mapper", "--state-dir", state)
                                          if killed == "mapper" else tracker))  # fmt: skip
            assert cloud.wait("robot_b", 180.0) == 0, cloud.tails()
        finally:
            watch.close()
        assert at_kill < MAX_TIMES_S[1] / 0.025 - 400, "the kill came too late to test anything"
        if killed == "mapper":
            said = rf"robot robot_b: .*site yard version 1 \({len(versions[1])} landmarks\)"
            cloud.wait_log("mapper2", said)
        else:
            cloud.wait_log("tracker2", "robot robot_b: session recovered")
    finally:
        cloud.close()
    assert_same_run(out, runs[1])
    b = json.loads((out / "metrics.json").read_text())
    site = SiteStore(state).get("yard")
    merging, lm, c_lm = MergeConfig(), runs[1].landmarks, c_run.landmarks
    if killed == "tracker":
        assert (b["site_version_start"], b["site_version"]) == (1, 2)
        assert_same_site(site.versions[2], versions[2])
        return
    assert_same_run(c_out, c_run)
    c = json.loads((c_out / "metrics.json").read_text())
    assert (c["site_version_start"], c["site_version"]) == (1, 2)
    assert (b["site_version_start"], b["site_version"]) == (1, 3)
    c_covs, covs = handed(c_run, versions[1]), handed(runs[1], versions[1])
    v2, _ = merge(versions[1], c_lm.ids, c_lm.means, c_covs, versions[1], merging)
    v3, _ = merge(v2, lm.ids, lm.means, covs, versions[1], merging)
    assert_same_site(site.versions[2], v2)
    assert_same_site(site.versions[3], v3)


def test_two_robots_at_once_both_from_the_empty_site(tmp_path):
    """Two robots at the same time, both from version 0: their merges go one after the other,
    each subtracting the version it started from, so the site holds both runs' evidence, the
    same to rounding whichever merged first (docs/ALGORITHM.md, "Merging a run into a site
    map")."""
    state = tmp_path / "mapper_state"
    cfg = FilterConfig(particles=PARTICLES, seed=FILTER_SEED)
    results = [
        run_filter(simulate(load_scenario(SCENARIO), seed, max_time_s=t), cfg, progress=False)
        for seed, t in zip(SEEDS, MAX_TIMES_S, strict=True)
    ]
    cloud = Cloud(tmp_path / "logs")
    outs = [tmp_path / "a", tmp_path / "b"]
    try:
        cloud.router()
        cloud.service("mapper", "cloud_mapper", "--state-dir", state)
        cloud.service("tracker", "cloud_tracker", "--particles", PARTICLES, "--seed", FILTER_SEED)
        cloud.worker("w0")
        for k, (seed, out) in enumerate(zip(SEEDS, outs, strict=True)):
            name = f"robot_{'ab'[k]}"
            cloud.robot(out, MAX_TIMES_S[k], seed, "--realtime-factor", 0, "--site", "yard",
                        "--robot-id", name, name=name)  # fmt: skip
        for name in ("robot_a", "robot_b"):
            assert cloud.wait(name, 180.0) == 0, cloud.tails()
    finally:
        cloud.close()
    metrics = [json.loads((out / "metrics.json").read_text()) for out in outs]
    assert [m["site_version_start"] for m in metrics] == [0, 0]
    assert sorted(m["site_version"] for m in metrics) == [1, 2]
    for out, result in zip(outs, results, strict=True):
        assert_same_run(out, result)

    def merged(order):
        site, empty = SiteMap.empty(), SiteMap.empty()
        for result in order:
            lm = result.landmarks
            site, _ = merge(site, lm.ids, lm.means, handed(result, empty), empty, MergeConfig())
        return site

    in_order = results if metrics[0]["site_version"] == 1 else results[::-1]
    site = SiteStore(state).get("yard")
    assert_same_site(site.current, merged(in_order))
    assert_same_site(site.current, merged(in_order[::-1]))  # either order: the same
    np.testing.assert_array_equal(site.current.ids, np.union1d(*(r.landmarks.ids for r in results)))


def big_site(count: int, version: int) -> SiteMap:
    rng = np.random.default_rng(version)
    ids = np.arange(count, dtype=np.int64) * 3
    covs = np.broadcast_to(np.diag([0.04, 0.09]), (count, 2, 2)).copy()
    return SiteMap(
        ids, rng.normal(0.0, 100.0, (count, 2)), covs, rng.uniform(0.0, 3.0, count),
        rng.integers(0, 5, count), version, int(ids[-1]) + 1,
    )  # fmt: skip


def test_the_site_command_lists_shows_exports_and_deletes(tmp_path):
    """`fastslam site` against a mapper whose --state-dir holds a site of three pages
    (versions 0-2) and a corrupt one: the corrupt one is listed with its reason and refuses a
    robot's session, saying why; export writes the map.json that --prior-map reads."""
    from fastslam.apps import sites
    from fastslam.sources.prior import load_prior_map

    state = tmp_path / "mapper_state"
    store = SiteStore(state)
    store.open("yard", "known")
    store.commit("yard", big_site(25_000, 1))  # three pages of 10,000
    store.commit("yard", big_site(40, 2))
    (state / "broken.site").write_bytes(b"\x81\xa6format\xa4none")
    cloud = Cloud(tmp_path / "logs")

    def site(*args) -> tuple[int, str]:
        import io

        out = io.StringIO()
        action, *rest = args
        name = rest[0] if rest else None
        file = rest[1] if len(rest) > 1 else None
        version = int(rest[2]) if len(rest) > 2 else None
        status = sites.run(action, name, file, version, cloud.endpoint, timeout_s=5.0, out=out)
        return status, out.getvalue()

    try:
        cloud.router()
        cloud.service("mapper", "cloud_mapper", "--state-dir", state)
        cloud.service("tracker", "cloud_tracker", "--particles", 10)
        cloud.wait_log("mapper", "mapper ready", 60.0)
        cloud.wait_log("tracker", "tracker ready", 60.0)
        status, listing = site("list")
        assert status == 0
        lines = listing.splitlines()
        assert lines[0].startswith("broken: site 'broken': ") and "corrupt" in lines[0], listing
        assert lines[1] == "yard: version 2, 40 landmarks, known association, versions kept 3"
        status, shown = site("show", "yard")
        assert status == 0 and shown.splitlines()[0].startswith("site yard: version 2 (kept: 0")
        assert len(shown.splitlines()) == 2 + 40
        for version, expected in ((1, big_site(25_000, 1)), (None, big_site(40, 2))):
            path = tmp_path / f"v{version}.json"
            assert site("export", "yard", path, *([version] if version else []))[0] == 0
            prior = load_prior_map(path)
            np.testing.assert_array_equal(prior.ids, expected.ids)
            np.testing.assert_array_equal(prior.means, expected.means)
            np.testing.assert_array_equal(prior.covs, expected.covs)
        assert site("export", "yard", tmp_path / "x.json", 7)[0] == 1  # not kept
        # A robot naming the corrupt site is refused, saying why; the file is left as it was.
        cloud.robot(tmp_path / "r", 2.0, 1, "--site", "broken", name="r_broken")
        assert cloud.wait("r_broken", 60.0) == 1, cloud.tails()
        said = cloud.log("r_broken")
        assert "the cloud refused the session" in said and "broken.site is corrupt" in said, said
        assert (state / "broken.site").read_bytes() == b"\x81\xa6format\xa4none"
        status, done = site("delete", "yard")
        assert status == 0 and "deleted" in done
        assert site("delete", "yard")[0] == 1  # no such site
        assert site("show", "yard")[0] == 1
        assert site("list")[1].splitlines()[0].startswith("broken:")
        assert not (state / "yard.site").exists()
    finally:
        cloud.close()


@pytest.mark.parametrize(
    ("args", "said"),
    [
        (["--site", "a/b"], "--site: site name must be"),
        (["--site", "yard", "--prior-map", "x.json"], "one map or the other"),
        (["--site", "yard", "--policy", "onboard"], "needs the cloud"),
    ],
)
def test_the_robot_refuses_a_site_it_cannot_use(args, said, capsys):
    from robot_agent.__main__ import main

    with pytest.raises(SystemExit) as exc:
        main(["--scenario", str(SCENARIO), "--max-time-s", "1", *args])
    assert exc.value.code == 2 and said in capsys.readouterr().err


def test_a_ros2_robot_at_a_site_merges_when_the_adapter_stops(tmp_path):
    """`fastslam ros2 --site`: the replaying ROS 2 robot's run, through the adapter, is merged
    into the site when the adapter stops, as robot_agent's is at its end, with the same
    inherited covariances."""
    from tests.cloud_harness import onboard

    state, out = tmp_path / "mapper_state", tmp_path / "out"
    seed, max_time_s = SEEDS[0], MAX_TIMES_S[0]
    cloud = Cloud(tmp_path / "logs")
    try:
        cloud.router()
        cloud.service("mapper", "cloud_mapper", "--state-dir", state)
        cloud.service("tracker", "cloud_tracker", "--particles", PARTICLES, "--seed", FILTER_SEED)
        cloud.worker("w0")
        cloud.service("adapter", "ros2_adapter", "--scenario", SCENARIO, "--seed", seed,
                      "--site", "yard")  # fmt: skip
        cloud.wait_log("adapter", "listening on")
        cloud.service(
            "rosrobot", "ros2_adapter.robot", "--scenario", SCENARIO, "--seed", seed,
            "--max-time-s", max_time_s, "--out", out,
        )  # fmt: skip
        assert cloud.wait("rosrobot", 180.0) == 0, cloud.tails()
        assert cloud.stop("adapter", 60.0) == 0, cloud.tails()
        said = cloud.log("adapter")
        assert "at site yard, from its version 0" in said
        assert "merged into site yard: version 1" in said, said
    finally:
        cloud.close()
    result = onboard(max_time_s, PARTICLES, seed, "known", filter_seed=FILTER_SEED)
    assert_same_run(out, result)
    lm, empty = result.landmarks, SiteMap.empty()
    # The adapter sends the inherited covariances of the landmarks the published frames
    # observed, as robot_agent does: the site holds what the run placed with them.
    expected, _ = merge(empty, lm.ids, lm.means, handed(result, empty), empty, MergeConfig())
    assert_same_site(SiteStore(state).get("yard").current, expected)


def test_two_demos_at_one_site(tmp_path):
    """`fastslam demo --site NAME --sites-dir DIR` twice: the second run starts from the first's
    merge, which its mapper read back from DIR. The mapper's Rerun recording shows the site's
    map as each session starts from it (none the first time) and after its merge."""
    from collections import Counter

    from rerun.chunk import RrdReader

    from tests.cloud_harness import run_demo

    sites_dir = tmp_path / "sites"
    for k in range(2):
        run_demo(tmp_path / f"d{k}", 10.0, PARTICLES, FILTER_SEED, "--workers", 1,
                 "--site", "yard", "--sites-dir", sites_dir,
                 "--rerun", f"save:{tmp_path / f'rr{k}'}")  # fmt: skip
    metrics = [json.loads((tmp_path / f"d{k}" / "metrics.json").read_text()) for k in range(2)]
    assert [(m["site_version_start"], m["site_version"]) for m in metrics] == [(0, 1), (1, 2)]
    assert metrics[1]["site_landmarks_start"] == metrics[0]["site_landmarks"] > 0
    assert sorted(SiteStore(sites_dir).get("yard").versions) == [0, 1, 2]
    for k, logged in enumerate((1, 2)):  # the merge; the second also the version it began at
        rows = Counter()
        for chunk in RrdReader(str(tmp_path / f"rr{k}" / "mapper.rrd")).stream():
            rows[str(chunk.entity_path)] += chunk.num_rows
        assert rows["/sites/yard/map/landmarks"] == rows["/sites/yard/map/ellipses"] == logged
        assert rows["/sites/yard/map/version"] == logged
        assert rows["/robots/robot1/map/landmarks"] > 0  # the session's, beside it


def test_demo_ros2_at_a_site(tmp_path):
    """`fastslam demo --ros2 --site NAME`: the adapter is stopped first, and merges the ROS 2
    robot's run while the mapper still runs."""
    from tests.cloud_harness import run_demo

    sites_dir, out = tmp_path / "sites", tmp_path / "d"
    run_demo(out, 10.0, PARTICLES, FILTER_SEED, "--workers", 1, "--ros2",
             "--site", "yard", "--sites-dir", sites_dir)  # fmt: skip
    assert "merged into site yard: version 1" in (out / "logs" / "adapter.log").read_text()
    assert sorted(SiteStore(sites_dir).get("yard").versions) == [0, 1]
