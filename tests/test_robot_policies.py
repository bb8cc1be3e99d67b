"""Offloading policies with the cloud cut off for a while: `deadline` keeps answering within
its deadline from the onboard fallback and goes back to the cloud when the link returns;
`cloud` misses every deadline while the link is down."""

import csv

import numpy as np
import pytest

from tests.cloud_harness import run_demo

MAX_TIME_S = 10.0
# Shorter than the 25 ms between frames: the robot takes one frame at a time, so a longer
# deadline would hold back the next frame.
DEADLINE_MS = 20.0
OUTAGE = (3.0, 5.0)  # seconds on the robot's clock (real time)
RESUMED_S = 6.0  # the link is back and the cloud has caught up by then


def run(tmp_path, policy):
    out = tmp_path / policy
    run_demo(
        out,
        MAX_TIME_S,
        60,
        2,
        "--workers",
        1,
        "--realtime-factor",
        1,
        "--policy",
        policy,
        "--deadline-ms",
        DEADLINE_MS,
        "--onboard-particles",
        30,
        "--delay-ms",
        2,
        "--outage",
        *OUTAGE,
        "--resend-s",
        0.2,
    )
    with open(out / "latency.csv") as fh:
        rows = list(csv.DictReader(fh))
    sent = np.array([float(r["sent_s"]) for r in rows])
    return rows, sent


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("policies")
    return {policy: run(tmp, policy) for policy in ("deadline", "cloud")}


def test_deadline_answers_from_the_fallback_while_the_cloud_is_cut_off(runs):
    """What the policy guarantees, frame by frame, on any machine: the fallback answers
    while the link is down; a cloud pose counts as on time only when it was back within the
    deadline, and a miss is answered by the fallback (or, if the robot itself ran late, by
    the cloud's pose that had come meanwhile, marked late); the robot goes back to the cloud
    once the link is up. How close to the deadline the fallback's answers come is the
    study's to measure."""
    rows, sent = runs["deadline"]
    during = (sent >= OUTAGE[0]) & (sent < OUTAGE[1])
    after = sent >= RESUMED_S
    assert during.sum() > 70 and after.sum() > 140
    decision = np.array([r["decision"] for r in rows])
    miss = np.array([int(r["deadline_miss"]) for r in rows])
    latency_ms = np.array([float(r["latency_s"]) for r in rows]) * 1e3
    # `late`: the robot's own thread was held up past the deadline (a loaded machine), found
    # the cloud's pose already there and used it, neither estimate being ready in time.
    assert set(decision) <= {"cloud", "onboard", "late"}
    assert (decision[during] == "onboard").all()
    cloud = decision == "cloud"
    assert (latency_ms[cloud] <= DEADLINE_MS).all()
    assert (latency_ms[decision == "late"] > DEADLINE_MS).all()
    assert np.isin(decision[miss == 1], ["onboard", "late"]).all()
    # Resynced: the cloud's estimate is used again once the link is back.
    assert cloud[after].any()
    # The fallback plans to be ready by the deadline from its own measured step times, so on
    # a machine however loaded its typical answer comes near it (a ratio within this run).
    used_ms = np.array([float(r["used_latency_s"]) for r in rows]) * 1e3
    assert np.median(used_ms[during]) <= 1.5 * DEADLINE_MS, np.median(used_ms[during])


def test_cloud_misses_every_deadline_while_cut_off(runs):
    rows, sent = runs["cloud"]
    during = (sent >= OUTAGE[0]) & (sent < OUTAGE[1])
    after = sent >= RESUMED_S
    miss = np.array([int(r["deadline_miss"]) for r in rows])
    assert miss[during].all()
    # The cloud policy uses every cloud pose, however late: `late` exactly where it was used
    # after the deadline, from the frame's start, which is where every miss is (its pose
    # came after the deadline from the frame's sending, a moment later).
    decision = np.array([r["decision"] for r in rows])
    used_s = np.array([float(r["used_latency_s"]) for r in rows])
    np.testing.assert_array_equal(decision == "late", used_s > DEADLINE_MS / 1e3)
    assert (decision[miss == 1] == "late").all()
    assert set(decision) <= {"cloud", "late"}
    # Every frame got its pose, the ones sent during the outage included, and once the link
    # is back poses are on time again.
    latency = np.array([float(r["latency_s"]) for r in rows])
    assert len(rows) == MAX_TIME_S / 0.025 and np.isfinite(latency).all()
    assert (miss[after] == 0).any()
