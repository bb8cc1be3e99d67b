"""Particles' maps and poses for the workers that keep them (docs/ARCHITECTURE.md, "Maps
held by the workers"): the mapper keeps the maps after its newest few records, and answers a
worker's request for some rows after one of them with their poses and a pack of their maps
(the prior map left out: the worker builds its own from the prior map, sent along when asked
for)."""

from __future__ import annotations

import contextlib
import os
import threading

from fastslam.core.map_pack import pack_maps
from fastslam.core.state import ParticleState
from fastslam.net import wire
from fastslam.net.messages import map_rows_fields

# The maps after this many of the newest records are kept: a worker asks for the maps after
# the record before the one it applies, or after the newest (the mapper may be one ahead).
HISTORY = 4


def remember(rm, seq: int, state: ParticleState) -> None:
    """Keep `state`, the maps after record `seq`, among `rm`'s newest (a RobotMap)."""
    rm.history.append((seq, state))
    while len(rm.history) > HISTORY:
        rm.history.popleft()


def rows_reply(rm, history: list[tuple[int, ParticleState]], msg: wire.Message) -> bytes:
    """The map_rows reply to a rows_request, from `history` (`rm.history`, as it stood)."""
    seq = msg["map_seq"]
    state = next((s for q, s in history if q == seq), None)
    if state is None:
        kept = [q for q, _ in history]
        raise wire.WireError(f"the maps after record {seq} are not kept here (kept: {kept})")
    rows = msg["rows"]
    if rows.size and rows.max() >= state.particles:
        raise wire.WireError(f"rows_request.rows: beyond the {state.particles} particles")
    pack = pack_maps(state.landmarks, rows, rm.base)
    ids = state.ids.ids_of_slots() if state.ids is not None else None
    prior = rm.prior if msg["with_prior"] else None
    fields = map_rows_fields(rm.robot, seq, state.poses[rows], state.log_w[rows], pack, ids, prior)
    return wire.encode("map_rows", fields)


class ApplierPriority:
    """The applier thread's scheduling. The workers keep their own maps up to date, so the
    mapper's application is off the step's path, and on a machine it shares with workers it
    should take only the CPU they leave: SCHED_IDLE, which runs it only when no other thread
    wants a core. A worker that waits for maps after a record not applied yet lends it the
    normal policy until that record is applied (a thread's policy is its own on Linux;
    elsewhere this does nothing)."""

    def __init__(self) -> None:
        self.wanted: dict[str, int] = {}  # robot: the newest record a worker waited for
        self._urgent: bool | None = None

    def want(self, robot: str, seq: int) -> None:
        self.wanted[robot] = max(self.wanted.get(robot, -1), seq)

    def settle(self, robots: dict) -> None:
        """From the applier thread: its policy for the robots' maps as they stand (robot ->
        RobotMap)."""
        urgent = any(rm.seq < self.wanted.get(robot, -1) for robot, rm in robots.items())
        if urgent == self._urgent:
            return
        self._urgent = urgent
        policy = os.SCHED_OTHER if urgent else os.SCHED_IDLE
        with contextlib.suppress(AttributeError, OSError):
            os.sched_setscheduler(threading.get_native_id(), policy, os.sched_param(0))
