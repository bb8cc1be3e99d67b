"""The floor under a frame without observations: a put / subscribe ping-pong between two
Python processes through a Zenoh router on loopback, the way the robot and the tracker talk
(issue 12's target for such frames is 0.6 ms or less at the robot).

    python -m benchmarks.transport_floor [--pings 2000] [--bytes 200]

The echo process answers each ping by a put on the reply key, either straight from Zenoh's
callback, or (as our services do: callbacks must not block or call Zenoh) from a thread that
takes the ping from a queue. The pinging process puts, and waits on an event that its
subscriber's callback sets. Both publishers use congestion control BLOCK and express, as the
robot's frames and the tracker's poses do. p50 and p95 of the round trip, in ms.
"""

from __future__ import annotations

import argparse
import queue
import sys
import threading
import time

import numpy as np
import zenoh

from benchmarks.loopback import peer, router
from fastslam.net.transport import open_client

PING, PONG = "bench/floor/ping", "bench/floor/pong"


def publisher(session: zenoh.Session, key: str):
    return session.declare_publisher(
        key, express=True, congestion_control=zenoh.CongestionControl.BLOCK
    )


def echo(connect: str, handoff: bool) -> None:
    session = open_client(connect)
    pong = publisher(session, PONG)
    inbox: queue.Queue = queue.Queue()

    def on_ping(sample):
        if handoff:
            inbox.put(sample.payload.to_bytes())
        else:
            pong.put(sample.payload.to_bytes())

    def serve():
        while (item := inbox.get()) is not None:
            pong.put(item)

    server = threading.Thread(target=serve, daemon=True)
    server.start()
    sub = session.declare_subscriber(PING, on_ping)
    print("echo ready", flush=True)
    sys.stdin.read()  # until the parent closes our stdin
    inbox.put(None)
    sub.undeclare()
    session.close()


def ping_pong(connect: str, handoff: bool, pings: int, size: int) -> np.ndarray:
    echo_args = ["--handoff"] if handoff else []
    with peer("benchmarks.transport_floor", "--echo", connect, *echo_args):
        session = open_client(connect)
        got = threading.Event()
        sub = session.declare_subscriber(PONG, lambda sample: got.set())
        ping = publisher(session, PING)
        payload = bytes(size)
        times = []
        for i in range(pings + 50):
            got.clear()
            start = time.perf_counter()
            ping.put(payload)
            if not got.wait(5.0):
                raise TimeoutError("no pong")
            if i >= 50:  # the first ones set up the routes
                times.append(time.perf_counter() - start)
        sub.undeclare()
        session.close()
    return np.array(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pings", type=int, default=2000)
    parser.add_argument("--bytes", type=int, default=200)
    parser.add_argument("--echo", metavar="ENDPOINT", help=argparse.SUPPRESS)
    parser.add_argument("--handoff", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.echo:
        echo(args.echo, args.handoff)
        return
    with router() as endpoint:
        print(f"{args.pings} pings of {args.bytes} bytes through a router on loopback, ms\n")
        print("| echo answers | p50 | p95 |")
        print("|---|---:|---:|")
        for handoff in (False, True):
            t = ping_pong(endpoint, handoff, args.pings, args.bytes) * 1e3
            how = "from a thread, through a queue" if handoff else "from Zenoh's callback"
            print(f"| {how} | {np.percentile(t, 50):.3f} | {np.percentile(t, 95):.3f} |")


if __name__ == "__main__":
    main()
