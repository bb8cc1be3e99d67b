"""The `energy` policy's choice for each frame (docs/energy.md, "The energy policy"): ask the
cloud, or compute onboard with the radio asleep, whichever is expected to cost the robot less
energy while meeting the deadline D with probability at least 1 - eps (`--miss-target`).

The two options, per frame (the frame period's idle power is paid either way, so only what
differs counts):

- `cloud`: send the frame and wait for the cloud's pose until D minus the fallback's expected
  time; if it is not back by then, the onboard fallback computes (the `deadline` policy).
  Expected energy: the radio kept awake for the frame (`keep_awake_j`: its tail or idle power
  above its sleeping power over the frame period; the transfer itself is paid whichever option
  runs, see below), p times what a frame the cloud answers costs the robot and (1 - p) times
  what a frame whose cloud pose is late costs it (the wait, then the fallback: both), p the
  probability that the cloud's pose is back in time. The deadline is met if the pose is back
  in time or the fallback is ready by D: P = p + (1 - p) q_late.
- `onboard`: the fallback computes at once; the frame is not sent now but owed, and the owed
  frames go to the cloud at the next probe (`probe_s`), at most OWED_PER_FRAME a frame from
  then on until none is owed (so that no frame takes longer than its period), or all at once
  when the policy returns to the cloud, so the cloud's session and map stay whole and the
  bytes are the same bytes (hence the transfer energy cancels out of the choice). Expected
  energy: what a frame costs the robot under this option (its fallback step, and its share
  of sending the owed frames and taking in their poses); P(meet) = q, the probability that
  the fallback is ready by D.

What a frame costs: its energy above idle power as the accounting counts it
(fastslam.evaluation.energy, `frame_marginal_j`: its CPU time on the robot at the compute
power above idle, and idle power for CPU time beyond the frame's span), the mean over the
last COST_WINDOW frames of each kind (cloud answered, cloud late, onboard), measured from
frame to frame, so that it holds everything the robot did for the frame: the choice itself,
the waiting, the fallback, the sending and the poses taken in; the frame that switched from
one option to the other pays for the switch and is not a sample. Before a kind has a sample:
nothing for a cloud frame, the fallback's expected step for an onboard frame (`fallback_j`),
and both for a late one.

The costs are learnt by trying (a bandit's exploration): each option is taken for its first
EXPLORE_FRAMES frames (onboard, then the cloud), and the option not taken is taken again for
as many, its cost measured afresh, once its newest cost is REFRESH_S old, that interval
doubling after each try that left the choice as it was. A try is made only where the option
meets the deadline often enough, as the choice itself would ask, and could win at all: never
the cloud where keeping the radio awake alone costs more than an onboard frame (LTE's tail).

q is the share of the recent frames the fallback answered whose estimate was ready by D,
apart for the two options (at once, or after the wait for a late cloud pose; before there
are MIN_SAMPLES of them: 1 when its expected time fits D, else 0): on a computer shared with
other work the fallback's step is not always as fast as its median.
p is estimated online from the round trips the robot has measured: the share of the last
WINDOW frames sent (once, not behind a burst of owed ones) whose pose came back within the
time the cloud option waits; a frame still outstanding past that counts as late, so loss
shows as lateness. Of the options with P(meet) >= 1 - eps the cheaper is taken; if neither
qualifies, the likelier to meet the deadline. While the cloud cannot win even if it answered
every frame in time (`EnergyDecider.cloud_cannot_win`), p does not matter: the robot computes
onboard without weighing it and does not probe; and whenever it computes onboard it does not
wake for the cloud between frames (`quiet`): each wake-up costs the robot CPU.

This is Kumar & Lu's rule (IEEE Computer 2010: offload when the energy to compute locally
exceeds the energy to wait and to transfer) made per frame, with the probability of the
cloud's answer in it and MAUI's latency constraint (MobiSys 2010) as a chance constraint.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass, replace

import numpy as np

from fastslam.evaluation.energy import PowerProfile
from robot_agent.deadline import Fallback
from robot_agent.decider import Decider
from robot_agent.link import CloudLink
from robot_agent.recent import RecentMean, RoundTrips

WINDOW = 50  # round trips the estimate of p is made from (and of q)
COST_WINDOW = 200  # frames of each kind a frame's expected cost is the mean of (8 s at 25 Hz)
MIN_SAMPLES = 5  # fallback answers before q is their share in time
PROBE_S = 1.0  # while onboard, the owed frames go to the cloud at least this often
OWED_PER_FRAME = 8  # owed frames sent in one frame while onboard (a second's: 5 frames)
# Each option is tried for this many frames before its measured cost is trusted (two seconds
# at 25 Hz, two probes' cycles of an onboard frame's costs): a cost from a frame or five,
# one of them the frame that switched, decided whole runs.
EXPLORE_FRAMES = 50
# The option not taken is tried again, its cost measured afresh, when its newest cost is
# older than this: both drift as the map grows and the machine's load changes, and an option
# not taken is otherwise never measured again. Each try that leaves the choice as it was
# doubles the interval (up to MAX_REFRESH_S), so that a long run spends a vanishing share of
# its frames on the dearer option; a try that changes it starts again from REFRESH_S.
REFRESH_S = 10.0
MAX_REFRESH_S = 160.0


def probe_s(profile: PowerProfile) -> float:
    """How often the owed frames go while onboard: every PROBE_S, or every two tails on a
    radio with one (each burst keeps a cellular radio awake for its tail: probing more often
    than that would never let it sleep)."""
    return max(PROBE_S, 2.0 * profile.tail_s)


@dataclass(frozen=True)
class Choice:
    """One frame's choice and the numbers it was made from."""

    option: str  # "cloud" or "onboard"
    p_cloud: float  # P(the cloud's pose is back in time)
    expected_cloud_j: float
    expected_onboard_j: float
    meet_cloud: float
    meet_onboard: float


def keep_awake_j(profile: PowerProfile, period_s: float) -> float:
    """The energy of keeping the radio awake for one frame period, above letting it sleep:
    its tail power (or, without a tail, its idle power) over the period; a sleeping radio
    draws nothing (the `onboard` policy's radio)."""
    awake_w = profile.tail_w if profile.tail_s > 0 else profile.radio_idle_w
    return awake_w * max(period_s, 0.0)


def fallback_j(profile: PowerProfile, fallback_s: float) -> float:
    """The fallback's step above idle power: one thread busy for `fallback_s` (robot time)."""
    return (profile.compute_w - profile.cpu_idle_w) * max(fallback_s, 0.0)


def frame_marginal_j(profile: PowerProfile, cpu_s: float, span_s: float) -> float:
    """A frame's energy above idle power without its radio, as the accounting counts it
    (fastslam.evaluation.energy.frame_energy: compute power for its CPU time, idle power for
    the rest of its span): `cpu_s` of the robot's CPU (robot seconds) at the compute power
    above idle, and idle power for CPU time beyond the frame's `span_s`. Plain arithmetic:
    it runs every frame."""
    cpu_s = max(cpu_s, 0.0)
    beyond_s = max(cpu_s - max(span_s, 0.0), 0.0)
    return (profile.compute_w - profile.cpu_idle_w) * cpu_s + profile.cpu_idle_w * beyond_s


def choose(
    profile: PowerProfile,
    p_cloud: float,
    fallback_s: float,
    deadline_s: float,
    period_s: float,
    miss_target: float,
    cloud_j: float | None = None,
    late_j: float | None = None,
    onboard_j: float | None = None,
    q_fallback: float | None = None,
    q_late_fallback: float | None = None,
) -> Choice:
    """The cheaper option that meets the deadline with probability >= 1 - miss_target (module
    docstring); ties go to the cloud (it keeps the fallback asleep and the map current).
    What a frame costs the robot above idle power (joules, without the radio; measured
    online): `cloud_j` one the cloud answers in time (None: nothing), `late_j` one whose
    cloud pose is late, so the fallback answers after the wait (None: both, `cloud_j` and
    `onboard_j`), `onboard_j` one the fallback answers at once (None: its step alone,
    `fallback_j` of `fallback_s`). `q_fallback`: the probability that the fallback's
    estimate is ready by the deadline when it starts at once (the onboard option),
    `q_late_fallback` when it starts after the wait for a late cloud pose (the cloud option),
    as observed (None: 1 if its expected time fits the deadline, else 0)."""
    fits = 1.0 if fallback_s <= deadline_s else 0.0
    q = fits if q_fallback is None else q_fallback
    q_late = fits if q_late_fallback is None else q_late_fallback
    e_onboard = fallback_j(profile, fallback_s) if onboard_j is None else onboard_j
    e_answered = 0.0 if cloud_j is None else cloud_j
    e_late = e_answered + e_onboard if late_j is None else late_j
    e_cloud = keep_awake_j(profile, period_s) + p_cloud * e_answered + (1.0 - p_cloud) * e_late
    meet_cloud = p_cloud + (1.0 - p_cloud) * q_late
    meet_onboard = q
    floor = 1.0 - miss_target
    if meet_cloud >= floor and meet_onboard >= floor:
        option = "cloud" if e_cloud <= e_onboard else "onboard"
    elif meet_cloud >= floor or meet_onboard >= floor:
        option = "cloud" if meet_cloud >= floor else "onboard"
    else:
        option = "cloud" if meet_cloud >= meet_onboard else "onboard"
    return Choice(option, p_cloud, e_cloud, e_onboard, meet_cloud, meet_onboard)


STALE_S = 10.0  # a watched frame whose pose is not back after this long is a lost one


class EnergyDecider(Decider):
    """The `energy` policy on the robot (module docstring): per frame, `choose` between the
    cloud (sent now, then the `deadline` policy's wait and fallback) and onboard (kept back,
    the fallback at once, the radio asleep); kept-back frames go at the probes, a few a
    frame."""

    name = "energy"

    def __init__(
        self,
        deadline_s: float,
        fallback: Fallback,
        profile: PowerProfile,
        miss_target: float = 0.05,
        period_s: float | None = None,
    ) -> None:
        if not 0.0 <= miss_target < 1.0:
            raise ValueError(f"miss target must be in [0, 1), got {miss_target}")
        super().__init__(deadline_s, fallback)
        self.profile = profile
        self.miss_target = miss_target
        self.period_s = period_s  # None: measured, frame to frame (lock-step)
        self.round_trips = RoundTrips(WINDOW)
        self.watch: dict[int, float] = {}  # frames whose round trip is a sample: sent when
        self.owed: deque = deque()  # frames kept back, in order
        self.last_burst_s = 0.0  # when the last probe began
        self.sending_owed = False  # a probe's owed frames are going, a few a frame
        self.carried: set[int] = set()  # frames that sent owed ones (their cost: onboard's)
        self.choices: dict[int, Choice] = {}
        self._last_option = "cloud"
        self.last_p = 1.0  # the newest estimate of p (kept while it is not weighed)
        self.radio_awake = True  # read by the map refresher's thread
        self.fallback_s = 0.0  # the fallback's expected time for the current frame
        # What a frame costs the robot above idle (joules, fastslam.evaluation.energy's
        # count), by kind: cloud answered in time, cloud late (the fallback answered after
        # the wait), onboard (the fallback at once, the owed frames' sending included).
        self.cost_j = {k: RecentMean(COST_WINDOW) for k in ("cloud", "late", "onboard")}
        # Whether the fallback's estimate was ready by the deadline, by the option chosen.
        self.in_time = {"cloud": RecentMean(WINDOW), "onboard": RecentMean(WINDOW)}
        # Exploration: the option being tried and the frames left of its try, and when each
        # option's cost was last measured (link time).
        self.trying: tuple[str, int] | None = None
        self.measured_s = {"cloud": -math.inf, "onboard": -math.inf}
        self.refresh_s = REFRESH_S
        self.refreshed_from: str | None = None  # the option taken before the try going on

    def _sample(self, link: CloudLink) -> None:
        if not self.watch:
            return
        now = link.now()
        for seq, sent in list(self.watch.items()):
            if seq in link.poses:
                self.round_trips.add(link.poses[seq].received_s - sent)
            elif now - sent > STALE_S:
                self.round_trips.add(math.inf)
            else:
                continue
            del self.watch[seq]

    def _send_owed(self, link: CloudLink, at_most: int | None = None, probe: bool = True) -> bool:
        """Send the kept-back frames, in order (`at_most` of them; None: all); with `probe`,
        the first one of a probe's has its round trip sampled (the others wait behind it at
        the tracker). Whether there were any."""
        if not self.owed:
            return False
        n = len(self.owed) if at_most is None else min(at_most, len(self.owed))
        for k in range(n):
            frame = self.owed.popleft()
            watched = probe and k == 0 and not self.sending_owed
            # Quiet but the last and a probe's: their poses come back with the last one's,
            # one message for the robot to take in instead of one each (each costs its CPU).
            link.send(frame, urgent=False, quiet=not watched and k < n - 1)
            if watched:
                self.watch[frame.seq] = link.sent[frame.seq]
        self.sending_owed = bool(self.owed)
        return True

    def _period_s(self, link: CloudLink, frames, i: int) -> float:
        if self.period_s is not None:
            return self.period_s
        if i == 0 or frames[i - 1].seq not in link.started:
            return frames[1].t_s - frames[0].t_s if len(frames) > 1 else 0.0
        return link.started[frames[i].seq] - link.started[frames[i - 1].seq]

    def _measure(self, link: CloudLink, frames, i: int) -> None:
        """Frame i-1's cost and whether its fallback was in time, now that frame i has begun."""
        if i == 0:
            return
        prev, seq = frames[i - 1].seq, frames[i].seq
        choice, used = self.choices.get(prev), self.used.get(prev)
        if choice is None or used is None or prev not in link.started_cpu:
            return
        if used[2] == "onboard":
            self.in_time[choice.option].add(used[3] - link.started[prev] <= self.deadline_s)
        if i == 1:  # not the first frame's cost: it warms the process up
            return
        before = self.choices.get(frames[i - 2].seq) if i >= 2 else None
        if before is not None and before.option != choice.option:
            # The frame that switched pays for the switch (the fallback catching up from the
            # cloud's pose, or the owed frames going at once), not the option's steady cost.
            return
        cpu = self.fallback.cpu_factor * (link.started_cpu[seq] - link.started_cpu[prev])
        cost = frame_marginal_j(self.profile, cpu, link.started[seq] - link.started[prev])
        if choice.option == "onboard" or prev in self.carried:
            kind = "onboard"  # the owed frames' sending is the onboard option's
        else:
            kind = "cloud" if used[2] == "cloud" else "late"
        self.cost_j[kind].add(cost)
        self.measured_s["onboard" if kind == "onboard" else "cloud"] = link.started[prev]

    def _samples(self, option: str) -> int:
        """How many frames the cost of `option` is measured from."""
        if option == "onboard":
            return len(self.cost_j["onboard"])
        return len(self.cost_j["cloud"]) + len(self.cost_j["late"])

    def _could_win(self, option: str, period_s: float) -> bool:
        """Whether `option` could be the cheaper at all: the cloud unless keeping the radio
        awake alone costs what an onboard frame does (on LTE its tail: 26.5 mJ a frame at
        25 Hz), onboard unless the fallback's step alone costs what a cloud frame does."""
        onboard = self.cost_j["onboard"].mean()
        step_j = fallback_j(self.profile, self.fallback_s)
        if option == "cloud":
            if onboard is None and step_j <= 0.0:
                return True  # nothing known of onboard yet
            return keep_awake_j(self.profile, period_s) < (step_j if onboard is None else onboard)
        cloud = self.cost_j["cloud"].mean()
        return cloud is None or step_j < keep_awake_j(self.profile, period_s) + cloud

    def _try(self, now: float, period_s: float) -> str | None:
        """The option to try for this frame, if any: each until it has EXPLORE_FRAMES costs
        (onboard first: trying it costs no radio, and on LTE one cloud frame keeps the radio
        in its tail for seconds), and the one not taken again, measured afresh, once its cost
        is older than REFRESH_S; never one that could not win (`_could_win`)."""
        if self.trying is not None:
            option, left = self.trying
            self.trying = (option, left - 1) if left > 1 else None
            return option
        for option in ("onboard", "cloud"):
            if self._samples(option) < EXPLORE_FRAMES and self._could_win(option, period_s):
                self.trying = (option, EXPLORE_FRAMES - self._samples(option) - 1)
                return option
        other = "cloud" if self._last_option == "onboard" else "onboard"
        if now - self.measured_s[other] > self.refresh_s and self._could_win(other, period_s):
            for kind in ("onboard",) if other == "onboard" else ("cloud", "late"):
                self.cost_j[kind] = RecentMean(COST_WINDOW)
            self.trying = (other, EXPLORE_FRAMES - 1)
            self.refreshed_from = self._last_option
            return other
        return None

    def _chosen(self, seq: int, choice: Choice, trying: str | None) -> None:
        """Keep frame `seq`'s choice; after a try of the option not taken, the next try
        comes twice as late if the choice stays as it was, else after REFRESH_S."""
        if trying is None and self.refreshed_from is not None:
            same = choice.option == self.refreshed_from
            self.refresh_s = min(2.0 * self.refresh_s, MAX_REFRESH_S) if same else REFRESH_S
            self.refreshed_from = None
        self.choices[seq] = choice
        self._last_option = choice.option

    def cloud_cannot_win(self, period_s: float) -> bool:
        """Whether the cloud could not be the cheaper option even if it answered every frame
        in time: a frame it answered (as measured) with the radio kept awake costs at least
        what an onboard frame does (as measured), and the fallback, starting at once, meets
        the deadline often enough. Then p does not matter: the robot neither probes nor
        weighs it."""
        onboard, in_time = self.cost_j["onboard"], self.in_time["onboard"]
        e_c = self.cost_j["cloud"].mean()
        if e_c is None or len(onboard) < EXPLORE_FRAMES or len(in_time) < MIN_SAMPLES:
            return False
        if in_time.mean() < 1.0 - self.miss_target:
            return False
        return keep_awake_j(self.profile, period_s) + e_c >= onboard.mean()

    def send_now(self, link: CloudLink, frames, i: int) -> bool:
        self._sample(link)
        self._measure(link, frames, i)
        frame, fb = frames[i], self.fallback
        period_s = self._period_s(link, frames, i)
        trying = self._try(link.now(), period_s)
        if trying != "cloud" and self.cloud_cannot_win(period_s):
            # Onboard, without weighing p: the owed frames still go at the probes' times (the
            # cloud's session stays whole), none of them watched, so the robot never wakes
            # for the cloud (`quiet`).
            e_c = self.cost_j["cloud"].mean()
            choice = Choice(
                "onboard",
                self.last_p,
                keep_awake_j(self.profile, period_s) + e_c,
                self.cost_j["onboard"].mean(),
                math.nan,
                self.in_time["onboard"].mean(),
            )
            self._chosen(frame.seq, choice, trying)
            self.radio_awake = False
            self.owed.append(frame)
            now = link.now()
            if self.sending_owed or now - self.last_burst_s >= probe_s(self.profile):
                if not self.sending_owed:
                    self.last_burst_s = now
                self._send_owed(link, OWED_PER_FRAME, probe=False)
            return False
        # The fallback's work if it must answer: from the newest estimate it can start from.
        since = fb.at if fb.live else link.newest_pose
        self.fallback_s = fallback_s = fb.expected_s(frames[since + 1 : i + 1])
        wait_s = self.deadline_s - fallback_s - 1e-3
        now = link.now()
        pending = [now - t for t in self.watch.values()] if self.watch else ()
        self.last_p = p = self.round_trips.p_within(wait_s, pending)
        q_now, q_late = (
            v.mean() if len(v) >= MIN_SAMPLES else None
            for v in (self.in_time["onboard"], self.in_time["cloud"])
        )
        choice = choose(
            self.profile,
            p,
            fallback_s,
            self.deadline_s,
            period_s,
            self.miss_target,
            self.cost_j["cloud"].mean(),
            self.cost_j["late"].mean(),
            self.cost_j["onboard"].mean(),
            q_now,
            q_late,
        )
        if trying is not None and choice.option != trying:
            # Tried if it meets the deadline often enough, as the choice itself would ask.
            meet = choice.meet_cloud if trying == "cloud" else choice.meet_onboard
            if meet >= 1.0 - self.miss_target:
                choice = replace(choice, option=trying)
        self._chosen(frame.seq, choice, trying)
        if choice.option == "cloud":
            self.radio_awake = True
            behind = self._send_owed(link)
            if behind:
                self.carried.add(frame.seq)
                self.last_burst_s = now
            link.send(frame)
            if not behind:
                self.watch[frame.seq] = link.sent[frame.seq]
        else:
            self.radio_awake = False
            self.owed.append(frame)
            if self.sending_owed:  # a probe's owed frames going on
                self._send_owed(link, OWED_PER_FRAME)
            elif now - self.last_burst_s >= probe_s(self.profile):
                self.last_burst_s = now
                self._send_owed(link, OWED_PER_FRAME)
        return False  # sent here, or kept back

    def decide(self, link: CloudLink, frames, i: int, stop: threading.Event) -> None:
        frame = frames[i]
        if self.choices[frame.seq].option == "cloud":
            sent = link.sent[frame.seq]
            self.wait_then_fall_back(link, frames, i, stop, sent, self.fallback_s)
        else:
            self.fall_back(link, frames, i, link.started[frame.seq])

    def quiet(self):
        """While it computes onboard the robot needs no pose before the next frame: it does
        not wake for the cloud, but for the probes' round trips (measured as they arrive)."""
        return self.watch if self._last_option == "onboard" else None

    def flush(self, link: CloudLink) -> None:
        self.radio_awake = True
        self._send_owed(link, probe=False)  # the run's end: no round trip left to measure

    def summary(self) -> dict:
        choices = list(self.choices.values())
        return {
            "miss_target": self.miss_target,
            "energy_policy_onboard_choices": sum(c.option == "onboard" for c in choices),
            "energy_policy_mean_p_cloud": float(np.mean([c.p_cloud for c in choices]))
            if choices
            else float("nan"),
        }
