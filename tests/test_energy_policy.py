"""The `energy` policy's choice (robot_agent.energy_policy, docs/energy.md): worked cases."""

from __future__ import annotations

import itertools
import math

import pytest

from fastslam.evaluation.energy import PROFILES, FrameUsage, frame_energy
from robot_agent.energy_policy import (
    choose,
    fallback_j,
    frame_marginal_j,
    keep_awake_j,
    probe_s,
)
from robot_agent.recent import RoundTrips

PI, LTE = PROFILES["pi4-wifi"], PROFILES["jetson-nano-lte"]


def test_expected_energies_by_hand():
    c = choose(PI, p_cloud=0.9, fallback_s=0.004, deadline_s=0.02, period_s=0.025, miss_target=0.05)
    fb = (PI.compute_w - 2.7) * 0.004  # 0.925 W for 4 ms
    assert c.expected_onboard_j == pytest.approx(fb)
    assert c.expected_cloud_j == pytest.approx(PI.radio_idle_w * 0.025 + 0.1 * fb)
    assert (c.meet_cloud, c.meet_onboard) == (1.0, 1.0)
    assert c.option == "cloud"


def test_a_cloud_that_is_never_in_time_is_not_asked_on_wifi():
    c = choose(PI, p_cloud=0.0, fallback_s=0.004, deadline_s=0.02, period_s=0.025, miss_target=0.05)
    assert c.option == "onboard"  # the same step, without keeping the radio awake


def test_on_lte_the_tail_makes_onboard_cheaper_even_with_a_good_cloud():
    # Keeping the radio in its tail for a 25 ms frame: 1.06 W x 25 ms = 26.5 mJ, more than a
    # 4 ms step's (1.9 + 3.1 / 2 - 1.9) W x 4 ms = 6.2 mJ.
    c = choose(
        LTE, p_cloud=1.0, fallback_s=0.004, deadline_s=0.02, period_s=0.025, miss_target=0.05
    )
    assert keep_awake_j(LTE, 0.025) == pytest.approx(0.0265)
    assert fallback_j(LTE, 0.004) == pytest.approx(0.0062)
    assert c.option == "onboard"


def test_a_fallback_too_slow_for_the_deadline_leaves_the_cloud():
    # The fallback cannot be ready by D (q = 0): onboard never meets the deadline, the cloud
    # does with p = 0.97 >= 0.95, so the cloud, however the energies compare.
    c = choose(
        LTE, p_cloud=0.97, fallback_s=0.05, deadline_s=0.02, period_s=0.025, miss_target=0.05
    )
    assert c.meet_onboard == 0.0 and c.option == "cloud"
    # Neither qualifies: the likelier to meet it.
    c = choose(LTE, p_cloud=0.5, fallback_s=0.05, deadline_s=0.02, period_s=0.025, miss_target=0.05)
    assert c.option == "cloud"


def test_round_trips_count_outstanding_frames_as_late():
    rt = RoundTrips(window=4)
    assert rt.p_within(0.02) == 1.0  # nothing known yet: try the cloud
    for r in (0.005, 0.010, 0.030, math.inf, 0.001):  # the window keeps the last 4
        rt.add(r)
    assert rt.p_within(0.02) == pytest.approx(2 / 4)
    assert rt.p_within(0.02, pending_ages_s=[0.05, 0.01]) == pytest.approx(2 / 5)


def test_probing_lets_a_cellular_radio_sleep():
    assert probe_s(PI) == 1.0
    assert probe_s(LTE) == pytest.approx(2 * 11.576)


def test_measured_costs_pick_onboard_when_a_frame_costs_less_there():
    # What frames cost as measured (above idle, J): a frame the cloud answers 7.4 mJ (about
    # 8 ms of the robot's CPU: sending, the wait, the pose), one computed onboard 5.6 mJ (its
    # 2 ms fallback step and its share of sending the owed frames). The fallback's step alone
    # (1.9 mJ) is not what an onboard frame costs, nor is the cloud free.
    kw = dict(p_cloud=1.0, fallback_s=0.002, deadline_s=0.02, period_s=0.025, miss_target=0.05)
    c = choose(PI, **kw, cloud_j=0.0074, onboard_j=0.0056)
    assert c.expected_onboard_j == pytest.approx(0.0056)
    assert c.expected_cloud_j == pytest.approx(PI.radio_idle_w * 0.025 + 0.0074)
    assert (c.meet_cloud, c.meet_onboard) == (1.0, 1.0) and c.option == "onboard"
    # The same cloud frame with a dearer onboard one: the cloud.
    assert choose(PI, **kw, cloud_j=0.0074, onboard_j=0.0090).option == "cloud"
    # Cheaper onboard, but its fallback is seldom ready by the deadline (q = 0.8): the cloud.
    assert choose(PI, **kw, cloud_j=0.0074, onboard_j=0.0056, q_fallback=0.8).option == "cloud"


def test_a_late_cloud_frame_costs_what_late_frames_were_measured_to_cost():
    kw = dict(fallback_s=0.002, deadline_s=0.02, period_s=0.025, miss_target=0.05)
    awake = PI.radio_idle_w * 0.025
    # p = 0.9: nine frames in ten cost a cloud frame, one a late one (wait, then fallback).
    c = choose(PI, p_cloud=0.9, **kw, cloud_j=0.006, late_j=0.02, onboard_j=0.005)
    assert c.expected_cloud_j == pytest.approx(awake + 0.9 * 0.006 + 0.1 * 0.02)
    # Before a late frame is measured it costs both a cloud frame and an onboard one.
    c = choose(PI, p_cloud=0.9, **kw, cloud_j=0.006, onboard_j=0.005)
    assert c.expected_cloud_j == pytest.approx(awake + 0.9 * 0.006 + 0.1 * (0.006 + 0.005))


@pytest.mark.parametrize("cpu_s, span_s", [(0.008, 0.025), (0.025, 0.025), (0.05, 0.025)])
def test_a_frames_measured_cost_is_its_energy_above_idle_as_accounted(cpu_s, span_s):
    # Within its span, compute above idle; beyond it (a frame that took longer than its
    # period), also the idle power the accounting charges for the excess CPU time.
    energy, _ = frame_energy(PI, FrameUsage(span_s, cpu_s), radio=False)
    above_idle = energy.total_j - PI.cpu_idle_w * span_s
    assert frame_marginal_j(PI, cpu_s, span_s) == pytest.approx(above_idle, abs=1e-12)
    assert frame_marginal_j(PI, cpu_s, span_s) >= fallback_j(PI, cpu_s)


class FakeLink:
    """What EnergyDecider reads of a CloudLink, with a clock the test moves."""

    def __init__(self) -> None:
        self.t = 0.0
        self.sent: dict[int, float] = {}
        self.urgent: list[bool] = []
        self.quiet: list[bool] = []
        self.started: dict[int, float] = {}
        self.started_cpu: dict[int, float] = {}
        self.poses: dict = {}
        self.newest_pose = -1

    def now(self) -> float:
        return self.t

    def send(self, frame, urgent: bool = True, quiet: bool = False) -> None:
        self.sent.setdefault(frame.seq, self.t)
        self.urgent.append(urgent)
        self.quiet.append(quiet)


def test_no_probes_while_the_cloud_cannot_win_yet_every_owed_frame_goes():
    # Measured: a frame the cloud answered costs 9 mJ, one computed onboard 7 mJ, and the
    # fallback is always in time. Even answering every frame in time, the cloud would cost
    # more: no frame's round trip is sampled (none watched), p is not weighed, and the robot
    # does not wake for the cloud between frames; yet the owed frames go at the probes' times,
    # a few a frame, and the rest at the end, so the cloud gets every frame once.
    from types import SimpleNamespace

    from robot_agent.energy_policy import EXPLORE_FRAMES, PROBE_S, EnergyDecider

    fallback = SimpleNamespace(cpu_factor=1.0, at=-1, live=True, expected_s=lambda frames: 0.002)
    decider = EnergyDecider(0.02, fallback, PI, period_s=0.025)
    for _ in range(EXPLORE_FRAMES):
        decider.cost_j["cloud"].add(0.009)
        decider.cost_j["onboard"].add(0.007)
        decider.in_time["onboard"].add(True)
    decider.measured_s = {"cloud": 0.0, "onboard": 0.0}  # both tried, lately
    assert decider.cloud_cannot_win(0.025)
    link = FakeLink()
    frames = [SimpleNamespace(seq=k, t_s=0.025 * k) for k in range(200)]
    for i, frame in enumerate(frames):
        link.t = frame.t_s
        link.started[frame.seq], link.started_cpu[frame.seq] = link.t, 0.0
        assert decider.send_now(link, frames, i) is False
        assert decider.choices[frame.seq].option == "onboard"
        assert decider.quiet() is not None and not decider.quiet()  # nothing to wake for
    assert not decider.watch and len(decider.round_trips.samples) == 0
    bursts = {int(t // PROBE_S) for t in link.sent.values()}
    assert bursts == {1, 2, 3, 4} and 0 < len(link.sent) < len(frames)  # each second, 5 s
    assert not any(link.urgent)  # nobody waits for them: Zenoh may batch them
    # The poses of a frame's owed ones come back in one message: all but its last are quiet.
    by_time: dict[float, list[bool]] = {}
    for seq, quiet in zip(sorted(link.sent), link.quiet, strict=True):
        by_time.setdefault(link.sent[seq], []).append(quiet)
    assert all(q == [True] * (len(q) - 1) + [False] for q in by_time.values())
    before = len(link.quiet)
    decider.flush(link)
    assert sorted(link.sent) == list(range(len(frames))) and len(link.urgent) == len(frames)
    flushed = link.quiet[before:]
    assert len(flushed) > 1 and flushed == [True] * (len(flushed) - 1) + [False]
    # A dearer onboard frame (13 mJ against the cloud's 9): the cloud could win, p counts.
    for _ in range(200):
        decider.cost_j["onboard"].add(0.013)
    assert not decider.cloud_cannot_win(0.025)


def test_recent_mean_is_the_mean_of_the_window():
    from robot_agent.recent import RecentMean

    m = RecentMean(4)
    assert m.mean() is None
    values = [0.1 * k + 1e-9 * k * k for k in range(1, 23)]
    for k, v in enumerate(values, start=1):
        m.add(v)
        window = values[max(k - 4, 0) : k]
        assert m.mean() == pytest.approx(sum(window) / len(window), rel=1e-12)


def _drive(decider, frames, cost_j, meet=True):
    """Run `decider` over `frames` on a FakeLink where a frame costs `cost_j[option]` joules
    above idle (or `cost_j(option, switched)`, `switched`: the option differs from the frame
    before's), as its CPU time on PI at cpu factor 1, and its estimate is used in time
    (`meet`); the options chosen, in order."""
    from types import SimpleNamespace

    cost = cost_j if callable(cost_j) else (lambda option, switched: cost_j[option])
    link = FakeLink()
    per_s = PI.compute_w - PI.cpu_idle_w
    cpu, options = 0.0, []
    for i, frame in enumerate(frames):
        link.t = frame.t_s
        link.started[frame.seq], link.started_cpu[frame.seq] = link.t, cpu
        decider.send_now(link, frames, i)
        option = decider.choices[frame.seq].option
        switched = bool(options) and options[-1] != option
        options.append(option)
        # The cloud answers each frame it is sent at once; the fallback's estimate is used
        # at once (in time) or after the deadline.
        used_at = link.t + (0.001 if meet else 0.05)
        decider.used[frame.seq] = (None, None, option, used_at)
        for seq in decider.watch:
            link.poses.setdefault(seq, SimpleNamespace(received_s=link.t + 0.002))
        cpu += cost(option, switched) / per_s
    return options


def _fresh(period_s=0.025, fallback_s=0.002):
    from types import SimpleNamespace

    from robot_agent.energy_policy import EnergyDecider

    fallback = SimpleNamespace(cpu_factor=1.0, at=-1, live=True, expected_s=lambda f: fallback_s)
    return EnergyDecider(0.02, fallback, PI, period_s=period_s)


def runs(options):
    """`options` as (option, length) runs."""
    out = []
    for o in options:
        if out and out[-1][0] == o:
            out[-1][1] += 1
        else:
            out.append([o, 1])
    return [tuple(r) for r in out]


@pytest.mark.parametrize("cheaper", ["cloud", "onboard"])
def test_each_option_is_tried_before_its_cost_is_trusted(cheaper):
    # Onboard's first frames are tried, then the cloud's, each EXPLORE_FRAMES frames (the
    # frame that switched is not a sample): then the cheaper as measured, whichever it is.
    from types import SimpleNamespace

    from robot_agent.energy_policy import EXPLORE_FRAMES

    frames = [SimpleNamespace(seq=k, t_s=0.025 * k) for k in range(200)]  # 5 s: no refresh
    cost = {"cloud": 0.006, "onboard": 0.009} if cheaper == "cloud" else {
        "cloud": 0.009, "onboard": 0.006}  # fmt: skip
    got = runs(_drive(_fresh(), frames, cost))
    assert [o for o, _ in got] == ["onboard", "cloud"] + (
        ["onboard"] if cheaper == "onboard" else []
    )
    assert EXPLORE_FRAMES <= got[0][1] <= EXPLORE_FRAMES + 3
    assert got[1][1] >= EXPLORE_FRAMES
    if cheaper == "onboard":
        assert got[1][1] <= EXPLORE_FRAMES + 3


def test_the_cloud_is_not_tried_where_the_radio_alone_costs_more_than_onboard():
    # LTE at 25 Hz: keeping the radio in its tail costs 26.5 mJ a frame, more than an onboard
    # frame (6 mJ): the cloud could not win, so it is never tried (one cloud frame would
    # keep the radio in its tail for 11.6 s), not even when its cost is old.
    from types import SimpleNamespace

    from robot_agent.energy_policy import REFRESH_S, EnergyDecider

    fallback = SimpleNamespace(cpu_factor=1.0, at=-1, live=True, expected_s=lambda f: 0.002)
    decider = EnergyDecider(0.02, fallback, LTE, period_s=0.025)
    frames = [SimpleNamespace(seq=k, t_s=0.025 * k) for k in range(int(1.5 * REFRESH_S / 0.025))]
    options = _drive(decider, frames, {"cloud": 0.001, "onboard": 0.006})
    assert set(options) == {"onboard"}


def test_a_dear_first_frame_after_a_switch_does_not_decide_the_run():
    # The frame that switched to onboard costs 30 mJ (the fallback catching up), the others
    # 6 mJ against the cloud's 9: onboard after the tries, not the cloud for good (as when
    # one such frame was the whole of the onboard option's estimate).
    from types import SimpleNamespace

    def cost(option: str, switched: bool) -> float:
        if option == "onboard":
            return 0.030 if switched else 0.006
        return 0.009

    frames = [SimpleNamespace(seq=k, t_s=0.025 * k) for k in range(200)]
    decider = _fresh()
    options = _drive(decider, frames, cost)
    assert options[-50:] == ["onboard"] * 50
    assert decider.cost_j["onboard"].mean() == pytest.approx(0.006)


def test_the_option_not_taken_is_tried_again_less_and_less_often():
    # Onboard cheaper throughout: after the first tries the cloud is tried again after
    # REFRESH_S, then after twice that, and so on (each try leaves the choice as it was);
    # its cost is measured afresh each time.
    from types import SimpleNamespace

    from robot_agent.energy_policy import EXPLORE_FRAMES, MAX_REFRESH_S, REFRESH_S

    period = 0.025
    seconds = REFRESH_S * (1 + 2 + 4) + 8
    frames = [SimpleNamespace(seq=k, t_s=period * k) for k in range(int(seconds / period))]
    decider = _fresh(period)
    options = _drive(decider, frames, {"cloud": 0.009, "onboard": 0.006})
    starts = [k for k in range(1, len(options)) if options[k] == "cloud" != options[k - 1]]
    gaps = [(b - a) * period for a, b in itertools.pairwise(starts)]
    # The first try after onboard's, then each once the cloud's cost is REFRESH_S old, then
    # twice, four times that (counted from the end of the try before, EXPLORE_FRAMES long).
    try_s = EXPLORE_FRAMES * period
    assert len(starts) == 4 and try_s <= starts[0] * period <= try_s + 3 * period
    for gap, want in zip(gaps, (REFRESH_S, 2 * REFRESH_S, 4 * REFRESH_S), strict=True):
        assert want + try_s < gap <= want + try_s + 3 * period
    assert decider.refresh_s == 8 * REFRESH_S <= MAX_REFRESH_S
    share = options.count("cloud") / len(options)
    assert share < 0.1  # 50 frames a try


def test_a_try_that_misses_the_deadline_too_often_is_not_made():
    # The fallback, started at once, is late every time (q = 0 as observed): onboard is not
    # tried; the cloud is kept.
    from types import SimpleNamespace

    frames = [SimpleNamespace(seq=k, t_s=0.025 * k) for k in range(200)]
    decider = _fresh()
    for _ in range(10):
        decider.in_time["onboard"].add(False)
    options = _drive(decider, frames, {"cloud": 0.009, "onboard": 0.006})
    assert set(options) == {"cloud"}
