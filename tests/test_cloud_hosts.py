"""Particle workers on hosts of their own: each in a network namespace on a bridge
(fastslam.apps.hosts), so their traffic crosses the kernel's TCP/IP stack and a veth pair as
between machines. The run equals onboard, both workers serve shards, and the tracker links to
them directly over the bridge, not through the router. Skips where the machine does not
permit network namespaces (not root, no iproute2)."""

import re

import pytest

from fastslam.apps import hosts
from fastslam.net.transport import direct_listen
from tests.cloud_harness import Cloud, assert_same_run, onboard, run_demo

WHY_NOT = hosts.unavailable()
pytestmark = pytest.mark.skipif(WHY_NOT is not None, reason=f"no separate hosts: {WHY_NOT}")

MAX_TIME_S = 25.0
PARTICLES = 40
SEED = 3


def test_workers_on_hosts_of_their_own_equal_onboard(tmp_path):
    out = tmp_path / "out"
    with hosts.Hosts(2) as net:
        cloud = Cloud(tmp_path / "logs", host=net.lan_ip)
        try:
            cloud.router()
            cloud.service("mapper", "cloud_mapper")
            cloud.service("tracker", "cloud_tracker", "--particles", PARTICLES, "--seed", SEED)
            for i in range(2):
                cloud.worker(f"w{i}", wrap=lambda argv, i=i: net.command(i, argv))
            for i in range(2):
                cloud.wait_log("tracker", rf"worker w{i} joined")
            cloud.robot(out, MAX_TIME_S, SEED)
            assert cloud.wait("robot", 120.0) == 0, cloud.tails()
            router = f"{net.lan_ip}:{cloud.port}"
            for i in range(2):
                peers = net.tcp_peers(i)
                # Host i reaches the machine's namespace only over its veth pair: its links
                # are to the router and, directly, to the tracker and the mapper.
                assert router in peers, peers
                assert {p for p in peers if p.startswith(f"{net.lan_ip}:")} - {router}, peers
            for i in range(2):
                assert cloud.stop(f"w{i}") == 0
                served = re.search(r"stopped after (\d+) jobs", cloud.log(f"w{i}"))
                assert served and int(served.group(1)) > 0, cloud.log(f"w{i}")
        finally:
            cloud.close()
    assert_same_run(out, onboard(MAX_TIME_S, PARTICLES, SEED, "known"))


def test_a_service_takes_direct_links_on_the_address_it_reaches_its_router_from():
    with hosts.Hosts(1) as net:
        # In the machine's own namespace the bridge's address is local: that one.
        assert direct_listen(f"tcp/{net.lan_ip}:7447") == f"tcp/{net.lan_ip}:0"


def test_demo_with_its_workers_on_hosts_of_their_own_equals_onboard(tmp_path):
    out = tmp_path / "demo"
    run_demo(out, 10.0, PARTICLES, SEED, "--workers", 2, "--worker-hosts")
    assert_same_run(out, onboard(10.0, PARTICLES, SEED, "known"))
    for i in range(2):
        log = (out / "logs" / f"worker{i}.log").read_text()
        assert "stopped after 0 jobs" not in log and "stopped after" in log, log
