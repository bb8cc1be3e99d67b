"""A service idle in short queue waits stops on its first SIGINT.

CPython's SimpleQueue.get, when a signal interrupts its wait and the deadline passes
meanwhile, waits again with a negative timeout, which is forever: an idle service then missed
its stop until a message came (CI, 2026-12-19: the ROS 2 adapter still running 10 s after
SIGINT). `transport.get_with_timeout` holds the stop signals off while it waits. Each round
here is a service's loop: waits of 0.1 or 1 ms on an empty inbox until the SIGINT handler
sets `stop`, with the signal sent by another thread at a random moment; a watchdog frees a
round still waiting after 0.2 s and counts it as hung. The same rounds with the plain
SimpleQueue.get show the hang, so the rounds can tell the two apart."""

import subprocess
import sys
import textwrap

import pytest

ROUND_SCRIPT = textwrap.dedent(
    """
    import os, queue, random, signal, sys, threading, time
    from fastslam.net.transport import Inbox, stop_on_signals

    plain, wait_s = sys.argv[1] == "plain", float(sys.argv[3])
    hung = 0
    for r in range(int(sys.argv[2])):
        inbox = Inbox()
        if plain:
            inbox.get = lambda t, q=inbox._queue: q.get(timeout=t) if t > 0 else q.get_nowait()
        done = threading.Event()
        with stop_on_signals(threading.Event()) as stop:
            def interrupt():
                time.sleep(random.uniform(0.0, 0.003))
                os.kill(os.getpid(), signal.SIGINT)
                if not done.wait(0.2):  # the round still waits: free it, and count it
                    inbox.callback("wake")(None)
            threading.Thread(target=interrupt, daemon=True).start()
            t0 = time.monotonic()
            while not stop.is_set():
                try:
                    inbox.get(wait_s)
                except queue.Empty:
                    pass
            done.set()
            hung += time.monotonic() - t0 > 0.15
    print(hung)
    """
)


def hung_rounds(mode: str, rounds: int, wait_s: float) -> int:
    out = subprocess.run(
        [sys.executable, "-c", ROUND_SCRIPT, mode, str(rounds), str(wait_s)],
        capture_output=True,
        text=True,
        timeout=rounds * 0.5 + 30,
        check=True,
    )
    return int(out.stdout.split()[-1])


@pytest.mark.parametrize("wait_s", [0.0001, 0.001])
def test_an_idle_inbox_wait_sees_the_stop_signal_every_time(wait_s):
    assert hung_rounds("masked", 150, wait_s) == 0


def test_the_rounds_reproduce_the_hang_of_a_plain_simplequeue_wait():
    # With 0.1 ms waits about a third of the rounds hang here (CPython 3.11: 93 of 300, and
    # 3-8 of 300 with the services' 1 ms waits). None in 40 would mean the rounds no longer
    # reproduce it (a CPython that checks the time left, as threading.Lock.acquire does),
    # and the test above then shows nothing.
    assert hung_rounds("plain", 40, 0.0001) > 0
