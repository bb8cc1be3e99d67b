"""Sites granted to robots by router_config/secured_tls.json5 (cloud_mapper.grants): robot1,
granted site `yard`, runs a session there and reads its map; robot2, granted none, is refused
its `--site yard` session with the reason, and reads and writes nothing of the site: its map
queries get nothing, its merge is refused, the site's version is unchanged. Real services
behind a real mutual-TLS router on loopback, with `fastslam certs`' test CA."""

from __future__ import annotations

import json
from contextlib import ExitStack
from pathlib import Path

import numpy as np
import pytest
import zenoh

from cloud_mapper.grants import SiteGrants
from fastslam.apps.certs import make_certs
from fastslam.net import keys, wire
from fastslam.net.transport import Refused, request
from tests.cloud_harness import Cloud
from tests.test_router_config import (
    CONFIGS,
    assert_refused,
    echo_queryable,
    get_until_answered,
    opened,
)
from tests.test_router_tls import tls_client, tls_endpoint, tls_router

PARTICLES = 20
TLS = CONFIGS / "secured_tls.json5"


@pytest.mark.parametrize("config", ["secured_tls.json5", "secured.json5"])
def test_the_secured_configs_grant_robot1_site_yard_only(config):
    grants = SiteGrants.from_file(CONFIGS / config)
    # The cloud may say any robot's hello, robot1 its own only.
    assert grants.speakers("robot1") == ["cloud", "robot1"]
    assert grants.speakers("robot2") == ["cloud", "robot2"]
    assert grants.refusal("robot1", "yard") is None
    assert grants.refusal("robot1", "yard", write=False) is None
    for robot, site in (("robot1", "depot"), ("robot2", "yard")):
        for write in (True, False):
            why = grants.refusal(robot, site, write)
            assert why is not None and f"robot {robot!r} is not granted site {site!r}" in why
    # Only the cloud can be robot3 (no rule of its own): what the cloud may, it may.
    assert grants.refusal("robot3", "depot") is None


def test_a_read_grant_is_not_a_write_grant_and_deny_rules_win(tmp_path):
    acl = json.loads(zenoh.Config.from_file(str(TLS)).get_json("access_control"))
    by_id = {r["id"]: r for r in acl["rules"]}
    by_id["robot1-sites"]["key_exprs"] = ["fastslam/sites/yard/map", "fastslam/sites/dock/**"]
    acl["rules"].append(
        {
            "id": "no-dock",
            "permission": "deny",
            "flows": ["ingress"],
            "messages": ["query"],
            "key_exprs": ["fastslam/sites/dock/merge"],
        }
    )
    acl["policies"].append({"rules": ["no-dock"], "subjects": ["robot1"]})
    path = tmp_path / "router.json5"
    path.write_text(json.dumps({"mode": "router", "access_control": acl}))
    grants = SiteGrants.from_file(path)
    assert grants.refusal("robot1", "yard", write=False) is None
    assert "may not run sessions at it" in grants.refusal("robot1", "yard")
    assert grants.refusal("robot1", "dock", write=False) is None
    assert grants.refusal("robot1", "dock") is not None
    # A config that allows what it does not list grants nothing for certain: refused.
    acl["default_permission"] = "allow"
    path.write_text(json.dumps({"mode": "router", "access_control": acl}))
    with pytest.raises(ValueError, match="default deny"):
        SiteGrants.from_file(path)
    with pytest.raises(ValueError, match="access control"):
        SiteGrants.from_file(CONFIGS / "loopback.json5")


def session_file(path: Path, certs: Path, listen: str, ident: str) -> Path:
    """client_tls.json5 for identity `ident`, on `listen`, its files named absolutely."""
    base = zenoh.Config.from_file(str(CONFIGS / "client_tls.json5"))
    cfg = {k: json.loads(base.get_json(k)) for k in ("mode", "connect", "scouting", "transport")}
    tls = cfg["transport"]["link"]["tls"]
    cfg["connect"]["endpoints"] = [listen]
    tls["root_ca_certificate"] = str(certs / "certs" / "ca.pem")
    tls["connect_certificate"] = str(certs / "certs" / f"{ident}.pem")
    tls["connect_private_key"] = str(certs / "certs" / f"{ident}-key.pem")
    path.write_text(json.dumps(cfg))
    return path


def site_header(session: zenoh.Session, key: str = keys.site_map("yard")) -> list[wire.Message]:
    replies = session.get(f"{key}?count=0", timeout=5.0, target=zenoh.QueryTarget.ALL)
    return [wire.decode(a.ok.payload.to_bytes(), "site_map") for a in replies if a.ok is not None]


def test_only_the_granted_robot_uses_the_site_behind_the_tls_router(tmp_path):
    certs = tmp_path / "tls"
    make_certs(certs / "certs", ("robot1", "robot2"))
    listen = tls_endpoint()
    files = {
        i: session_file(tmp_path / f"{i}.json5", certs, listen, i)
        for i in ("cloud", "robot1", "robot2")
    }
    cloud = Cloud(tmp_path / "logs")
    with ExitStack() as stack:
        stack.enter_context(opened(tls_router(certs, listen)))
        stack.callback(cloud.close)
        via = ("--config", files["cloud"])
        cloud.service("mapper", "cloud_mapper", *via, "--state-dir", tmp_path / "state",
                      "--site-grants", TLS)  # fmt: skip
        cloud.service("tracker", "cloud_tracker", *via, "--particles", PARTICLES)
        cloud.service("w0", "particle_workers", *via, "--id", "w0")
        # robot1, granted yard: its run is merged into the site's version 1.
        out1 = tmp_path / "robot1"
        cloud.robot(out1, 10.0, 4, "--realtime-factor", 0, "--site", "yard", "--robot-id",
                    "robot1", "--config", files["robot1"], name="robot1")  # fmt: skip
        assert cloud.wait("robot1", 240.0) == 0, cloud.tails()
        metrics = json.loads((out1 / "metrics.json").read_text())
        assert (metrics["site_version_start"], metrics["site_version"]) == (0, 1)
        # robot2, granted no site: refused at its hello, with the reason.
        cloud.robot(tmp_path / "robot2", 10.0, 5, "--realtime-factor", 0, "--site", "yard",
                    "--robot-id", "robot2", "--config", files["robot2"], name="robot2")  # fmt: skip
        assert cloud.wait("robot2", 120.0) == 1, cloud.tails()
        said = "robot 'robot2' is not granted site 'yard'"
        assert said in cloud.log("robot2"), cloud.log("robot2")
        assert said in cloud.log("mapper")
        assert not (tmp_path / "robot2" / "metrics.json").exists()

        admin = stack.enter_context(opened(tls_client(certs, listen, "cloud")))
        r1 = stack.enter_context(opened(tls_client(certs, listen, "robot1")))
        r2 = stack.enter_context(opened(tls_client(certs, listen, "robot2")))
        held = [echo_queryable(admin, f"fastslam/{r}/echo") for r in ("robot1", "robot2")]
        # robot1 reads the site directly, through the router; it may not delete it.
        get_until_answered(r1, keys.site_map("yard"))
        assert [m["version"] for m in site_header(r1)] == [1]
        assert_refused(r1, keys.site_delete("yard"), allowed="fastslam/robot1/echo")
        # Nor reach the mappers' own keys of the site (a merge of any map it likes).
        for key in (keys.mapper_site_merge("yard"), keys.mapper_site_open("yard")):
            assert_refused(r1, key, allowed="fastslam/robot1/echo")
        # robot2 gets nothing of the site: neither by name nor in a listing.
        for key in (keys.site_map("yard"), f"{keys.site_map('yard')}?count=0", keys.ALL_SITE_MAPS):
            assert_refused(r2, key, allowed="fastslam/robot2/echo")
        assert_refused(r2, keys.site_delete("yard"), allowed="fastslam/robot2/echo")
        # Its merge into the site, on its own keys, is refused by the mapper: no session.
        merge = wire.encode(
            "site_merge",
            {"robot": "robot2", "site": "yard", "site_version": 1, "last_seq": 0,
             "poses": np.zeros((1, 3))},
        )  # fmt: skip
        with pytest.raises(Refused, match=wire.NO_SESSION):
            request(r2, keys.site_merge("robot2"), merge, "site_merged", 10.0)
        # The site is as robot1 left it: version 1, its only merge.
        assert [(m["version"], list(m["versions"])) for m in site_header(admin)] == [(1, [0, 1])]
        held.clear()
        assert cloud.stop("mapper") == 0
    assert "'sites_not_granted': 1" in cloud.log("mapper")
