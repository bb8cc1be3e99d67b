"""Separate hosts on one machine: Linux network namespaces on one bridge, as hosts on a switch.

Each host is a network namespace with a loopback and one end of a veth pair; the other ends
are ports of a bridge in the machine's own namespace, which holds the bridge's address (the
"cloud's LAN"). A process started in a host (`Hosts.command`) has no other interface, so
every byte it sends to another host crosses the kernel's TCP/IP stack and a veth pair, as
between machines, never the loopback's shortcut. Used to run particle workers as if on other
hosts (tests/test_cloud_hosts.py, `fastslam demo --worker-hosts`, `benchmarks.cloud_latency
--links hosts`).

Needs root (CAP_NET_ADMIN and CAP_SYS_ADMIN) and iproute2: `unavailable()` says why not.
Names carry a random tag and addresses a random /24 of 10.0.0.0/8, so parallel runs do not
collide; `close()` (or leaving the `with`) removes every namespace and the bridge.
"""

from __future__ import annotations

import logging
import os
import secrets
import shutil
import subprocess
from collections.abc import Sequence

log = logging.getLogger("fastslam.apps.hosts")


def _ip(*args: str, netns: str | None = None) -> None:
    cmd = ["ip", *(("netns", "exec", netns, "ip") if netns else ()), *args]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=10)
    if done.returncode != 0:
        raise OSError(f"{' '.join(cmd)}: {done.stderr.strip() or done.returncode}")


def unavailable() -> str | None:
    """Why network namespaces cannot be made here (None: they can), found by making one."""
    if os.name != "posix" or not os.path.isdir("/proc/self/ns"):
        return "not Linux"
    if shutil.which("ip") is None:
        return "no iproute2 `ip`"
    if os.geteuid() != 0:
        return "not root (network namespaces need CAP_NET_ADMIN)"
    try:
        Hosts(1).close()  # namespaces, a veth pair and a bridge, all of it
    except OSError as exc:
        return f"cannot make a host: {exc}"
    return None


def _free_subnet() -> str:
    """A random 10.a.b (a /24) that no interface of this machine has an address in."""
    done = subprocess.run(
        ["ip", "-4", "-o", "addr", "show"], capture_output=True, text=True, timeout=10
    )
    used = {
        word.split("/")[0].rsplit(".", 1)[0]
        for line in done.stdout.splitlines()
        for word in line.split()
        if word.count(".") == 3 and "/" in word
    }
    while True:
        subnet = f"10.{secrets.randbelow(254) + 1}.{secrets.randbelow(256)}"
        if subnet not in used:
            return subnet


class Hosts:
    """`count` hosts (network namespaces) on a bridge; the bridge's address is `lan_ip`
    (where a router in the machine's own namespace listens for them), host i's is
    `ip(i)`."""

    def __init__(self, count: int) -> None:
        tag = secrets.token_hex(3)  # interface names are at most 15 characters
        self._subnet = _free_subnet()
        self.bridge = f"fsbr{tag}"
        self.names = [f"fsh{tag}{i}" for i in range(count)]
        self._made: list[tuple[str, ...]] = []  # what close() removes, newest first
        try:
            self._make(tag)
        except BaseException:
            self.close()
            raise

    @property
    def lan_ip(self) -> str:
        return f"{self._subnet}.1"

    def ip(self, i: int) -> str:
        return f"{self._subnet}.{i + 2}"

    def _make(self, tag: str) -> None:
        _ip("link", "add", self.bridge, "type", "bridge")
        self._made.append(("link", "del", self.bridge))
        _ip("addr", "add", f"{self.lan_ip}/24", "dev", self.bridge)
        _ip("link", "set", self.bridge, "up")
        for i, ns in enumerate(self.names):
            _ip("netns", "add", ns)
            self._made.append(("netns", "del", ns))
            port, inside = f"fsv{tag}{i}a", f"fsv{tag}{i}b"
            _ip("link", "add", port, "type", "veth", "peer", "name", inside)
            self._made.append(("link", "del", port))  # removes both ends, wherever they are
            _ip("link", "set", inside, "netns", ns)
            _ip("link", "set", port, "master", self.bridge)
            _ip("link", "set", port, "up")
            _ip("addr", "add", f"{self.ip(i)}/24", "dev", inside, netns=ns)
            _ip("link", "set", inside, "up", netns=ns)
            _ip("link", "set", "lo", "up", netns=ns)

    def command(self, i: int, argv: Sequence[str]) -> list[str]:
        """`argv` run in host i (`ip netns exec` execs it: the process is argv's own)."""
        return ["ip", "netns", "exec", self.names[i], *argv]

    def tcp_peers(self, i: int) -> set[str]:
        """The remote addresses ("ip:port") of host i's established TCP connections."""
        done = subprocess.run(
            ["ip", "netns", "exec", self.names[i], "cat", "/proc/net/tcp"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        )
        peers = set()
        for line in done.stdout.splitlines()[1:]:
            cols = line.split()
            if cols[3] != "01":  # TCP_ESTABLISHED
                continue
            addr, port = cols[2].split(":")
            octets = [str(int(addr[j : j + 2], 16)) for j in (6, 4, 2, 0)]  # little-endian
            peers.add(f"{'.'.join(octets)}:{int(port, 16)}")
        return peers

    def close(self) -> None:
        while self._made:
            undo = self._made.pop()
            try:
                _ip(*undo)
            except OSError as exc:  # keep removing the rest
                log.warning("could not remove a host's interface: %s", exc)

    def __enter__(self) -> Hosts:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
