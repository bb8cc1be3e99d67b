"""Two mappers on one --state-dir agree on which of them serves a site (rendezvous hashing, as
for robots: fastslam.net.membership.site_member): a robot mapped by one has its run started
from and merged into the site by the other, which alone answers the site's queries; that one
SIGKILLed, the survivor takes the site over, reads it from the shared directory, and the next
robot's run starts from what the first left. The runs and the versions each run ends with
equal the same sequence offline (tests/test_cloud_sites.py) to 1e-9, also with both mappers
merging the runs every 0.1 s while they go on (`--site-merge-s`). Real processes on
loopback."""

import json

import pytest
import zenoh

from cloud_mapper.sites import SiteStore
from fastslam.core.site import SiteMap
from fastslam.net import keys, wire
from fastslam.net.membership import owner, site_member
from tests.cloud_harness import Cloud, assert_same_run, cli_gates
from tests.test_cloud_sites import (
    FILTER_SEED,
    MAX_TIMES_S,
    PARTICLES,
    SEEDS,
    assert_same_site,
    offline,
)

MAPPERS = ("m1", "m2")
SITE = "yard"
SERVES_SITE = owner(MAPPERS, site_member(SITE))
OTHER = next(m for m in MAPPERS if m != SERVES_SITE)
# Robots that the mapper not serving the site maps (while both are up).
ROBOTS = [r for r in (f"robot{k}" for k in range(50)) if owner(MAPPERS, r) == OTHER][:2]


def site_replies(cloud: Cloud, key: str) -> list[wire.Message]:
    session = cloud.client()
    try:
        replies = session.get(f"{key}?count=0", timeout=5.0, target=zenoh.QueryTarget.ALL)
        return [wire.decode(a.ok.payload.to_bytes(), "site_map") for a in replies if a.ok]
    finally:
        session.close()


@pytest.mark.parametrize("early", [False, True])
def test_one_mapper_serves_a_site_and_another_takes_it_over_from_disk(tmp_path, early):
    """With `early`, the mappers also merge each run every 0.1 s while it goes on (through
    the site's mapper, for the first robot): the versions the runs end with are the same."""
    state = tmp_path / "mapper_state"
    merge_s = ("--site-merge-s", 0.1) if early else ()
    gates = [str(v) for k, g in cli_gates("known").items() for v in (f"--{k.replace('_', '-')}", g)]
    cloud = Cloud(tmp_path / "logs")
    outs = [tmp_path / r for r in ROBOTS]
    try:
        cloud.router()
        for m in MAPPERS:
            cloud.service(m, "cloud_mapper", "--id", m, "--state-dir", state, *merge_s)
        for m in MAPPERS:
            other = next(x for x in MAPPERS if x != m)
            cloud.wait_log(m, f"mapper {other} joined", 60.0)
        cloud.service("tracker", "cloud_tracker", "--particles", PARTICLES, "--seed",
                      FILTER_SEED, *gates)  # fmt: skip
        cloud.worker("w0")
        # The first robot: mapped by OTHER, its run started from and merged into the site by
        # SERVES_SITE.
        cloud.robot(outs[0], MAX_TIMES_S[0], SEEDS[0], "--realtime-factor", 0, "--site", SITE,
                    "--robot-id", ROBOTS[0], name=ROBOTS[0])  # fmt: skip
        assert cloud.wait(ROBOTS[0], 180.0) == 0, cloud.tails()
        assert f"robot {ROBOTS[0]}: " in cloud.log(OTHER)
        first = json.loads((outs[0] / "metrics.json").read_text())["site_version"]
        merged = f"site {SITE}: robot {ROBOTS[0]}'s map merged (from version 0"
        assert merged in cloud.log(SERVES_SITE), cloud.log(SERVES_SITE)
        assert f"site {SITE}:" not in cloud.log(OTHER), cloud.log(OTHER)
        early_merges = cloud.log(SERVES_SITE).count(f"robot {ROBOTS[0]}'s map after record")
        assert first == 1 + early_merges and (early_merges >= 2) == early
        # One answer to the site's map query and one entry in the listing: from SERVES_SITE.
        for key in (keys.site_map(SITE), keys.ALL_SITE_MAPS):
            got = [(m["site"], m["version"]) for m in site_replies(cloud, key)]
            assert got == [(SITE, first)]
        # SERVES_SITE gone: OTHER serves the site, read from the shared directory.
        mark = cloud.log_mark(OTHER)
        cloud.kill(SERVES_SITE)
        cloud.wait_log(OTHER, f"mapper {SERVES_SITE} left", 30.0, since=mark)
        cloud.robot(outs[1], MAX_TIMES_S[1], SEEDS[1], "--realtime-factor", 0, "--site", SITE,
                    "--robot-id", ROBOTS[1], name=ROBOTS[1])  # fmt: skip
        assert cloud.wait(ROBOTS[1], 180.0) == 0, cloud.tails()
        later = cloud.log(OTHER)[mark:]
        assert f"site {SITE}: read" in later, later
        assert f"site {SITE}: robot {ROBOTS[1]}'s map merged (from version {first}" in later
    finally:
        cloud.close()
    runs, versions = offline("known")
    metrics = [json.loads((out / "metrics.json").read_text()) for out in outs]
    ends = [m["site_version"] for m in metrics]
    assert [m["site_version_start"] for m in metrics] == [0, ends[0]]
    for out, result in zip(outs, runs, strict=True):
        assert_same_run(out, result)
    site = SiteStore(state).get(SITE)
    assert sorted(site.versions) == list(range(ends[1] + 1)) and site.runs == {}
    assert early or ends == [1, 2]
    for k, end in zip((1, 2), ends, strict=True):  # what each run ended with, as offline
        got = site.versions[end]
        want = versions[k]
        assert_same_site(
            got,
            SiteMap(want.ids, want.means, want.covs, want.existence, want.seen, end, want.next_id),
        )
