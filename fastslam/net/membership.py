"""Which instance of a service serves which robot, without a coordinator: rendezvous hashing.

Every tracker (and every mapper) declares a liveliness token `fastslam/services/<kind>/<id>`;
each instance watches the tokens of its own kind and serves robot R exactly when its id has
the highest hash of (id, R) among the live ones (highest random weight, Thaler and Ravishankar
1998). Every instance computes the same owner from the same set of tokens, with no messages
of its own; when an instance leaves, only its robots move (each to the next highest hash),
and when one joins it takes about 1/n of them. For the short time two instances see
different sets, both may serve a robot: the services are built so that this is harmless (a
frame taken twice gives the same pose twice, the mapper keeps the first copy of a record,
the journal's replay skips an entry written twice).
"""

from __future__ import annotations

import hashlib
import logging
import threading

import zenoh

from fastslam.net import keys

log = logging.getLogger("fastslam.net.membership")

STARTUP_QUERY_S = 1.0


def weight(instance: str, robot: str) -> int:
    digest = hashlib.blake2b(f"{instance}\x00{robot}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "big")


def owner(instances, robot: str) -> str | None:
    """The instance among `instances` that serves `robot` (None if there are none)."""
    return max(instances, key=lambda i: (weight(i, robot), i), default=None)


def site_member(site: str) -> str:
    """What the mappers hash in place of a robot id to agree on the one that serves `site`
    (stores, merges and answers it): never a robot id, which has no '/'."""
    return f"sites/{keys.check_name(site, 'site name')}"


class Membership:
    """The live instances of one kind of service, this one included, kept current by a
    liveliness subscriber (history: those already up)."""

    def __init__(self, session: zenoh.Session, kind: str, me: str) -> None:
        self.kind = kind
        self.me = me
        self._live = {me}
        self._lock = threading.Lock()
        self._prefix = keys.service_token(kind, me).rsplit("/", 1)[0] + "/"
        self._sub = session.liveliness().declare_subscriber(
            self._prefix + "*", self._on_token, history=True
        )
        # The history comes on the subscriber's thread; ask as well, so that the instances up
        # already are known before this one serves anything.
        for reply in session.liveliness().get(self._prefix + "*", timeout=STARTUP_QUERY_S):
            if reply.ok is not None:
                self._on_token(reply.ok)

    def _on_token(self, sample: zenoh.Sample) -> None:
        ident = str(sample.key_expr).removeprefix(self._prefix)
        if ident == self.me:
            return
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._live.add(ident)
            else:
                self._live.discard(ident)
            n = len(self._live)
        joined = "joined" if sample.kind == zenoh.SampleKind.PUT else "left"
        log.info("%s %s %s (%d live)", self.kind, ident, joined, n)

    def live(self) -> list[str]:
        with self._lock:
            return sorted(self._live)

    def owner(self, robot: str) -> str | None:
        with self._lock:
            return owner(self._live, robot)

    def mine(self, robot: str) -> bool:
        return self.owner(robot) == self.me
