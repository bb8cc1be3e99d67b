"""The tracker's admission arithmetic (cloud_tracker.admission), on a clock of its own."""

from cloud_tracker.admission import MIN_FRAMES, SETTLE_S, WINDOW_S, Load


def measured(load: Load, cost_s: float, obs_cost_s, now: float = 100.0) -> None:
    """The last two seconds at 40 frames/s, every 8th an observation frame costing
    `obs_cost_s` (or `obs_cost_s(t)` for one `t` seconds before `now`)."""
    for i in range(2 * MIN_FRAMES):
        t = 2.0 - (i + 0.5) / MIN_FRAMES
        obs = i % 8 == 0
        obs_s = obs_cost_s(t) if callable(obs_cost_s) else obs_cost_s
        load.took(obs_s if obs else cost_s, obs, now - t)


def admitted(load: Load, n: int, rate_hz: float = 40.0, now: float = 100.0) -> list[str]:
    """Hellos of r0 ... r(n-1), the first SETTLE_S before `now`, the others at `now`."""
    load.admit("r0", rate_hz, now=now - SETTLE_S)
    got = ["r0"]
    for i in range(1, n):
        if load.decide(f"r{i}", rate_hz, now=now) is None:
            load.admit(f"r{i}", rate_hz, now=now)
            got.append(f"r{i}")
    return got


def test_first_paced_robot_and_unpaced_ones_are_admitted_without_a_measurement():
    load = Load()
    assert load.decide("r1", 40.0, now=0.0) is None
    load.admit("r1", 40.0, now=0.0)
    assert load.decide("lockstep", 0.0, now=0.0) is None
    assert load.decide("r2", 40.0, now=0.0) == "wait"  # nothing measured yet


def test_throughput_bound_admits_while_the_reservations_fit_then_says_why_not():
    load = Load(max_load=0.5, max_burst_s=10.0)
    measured(load, 0.001, 0.001)  # 1 ms a frame: a robot at 40 frames/s takes 4 %
    assert len(admitted(load, 20)) == 12  # 12 x 4 % = 48 % <= 50 % < 52 %
    why = load.decide("r19", 40.0, now=100.0)
    assert why.startswith("tracker at capacity: its 12 robots take 48 % of its time (1.00 ms")
    assert why.endswith("to 52 % (limit 50 %)")


def test_burst_bound_counts_one_observation_frame_per_robot():
    load = Load(max_load=1.0, max_burst_s=0.040)
    measured(load, 0.0003, 0.007)  # 7 ms an observation frame: 5 robots wait 35 ms, 6 wait 42
    assert len(admitted(load, 10)) == 5
    why = load.decide("r9", 40.0, now=100.0)
    assert why == (
        "tracker at capacity: 6 robots observing at once would wait up to 42 ms "
        "(7.0 ms an observation frame; limit 40 ms)"
    )


def test_decision_waits_until_the_first_robot_settled_and_the_cost_is_steady():
    load = Load(max_load=1.0, max_burst_s=0.040)
    load.admit("r0", 40.0, now=100.0 - SETTLE_S + 0.5)
    measured(load, 0.0003, 0.007)
    assert load.decide("r1", 40.0, now=100.0) == "wait"  # r0 has not run SETTLE_S yet
    measured(load, 0.0003, 0.007, now=100.5)
    assert load.decide("r1", 40.0, now=100.5) is None
    # A session's first frames cost several times the steady cost: 20 ms falling to 7.
    load = Load(max_load=1.0, max_burst_s=0.040)
    load.admit("r0", 40.0, now=100.0 - SETTLE_S)
    measured(load, 0.0003, lambda t: 0.007 + 0.013 * (t > 1.0))
    assert load.decide("r1", 40.0, now=100.0) == "wait"
    measured(load, 0.0003, 0.007, now=102.0)  # the 20 ms frames are two seconds back now
    assert load.decide("r1", 40.0, now=102.0) is None


def test_a_robot_saying_hello_again_is_not_counted_twice():
    load = Load(max_load=0.1)
    measured(load, 0.002, 0.002)
    load.admit("r1", 40.0, now=100.0 - SETTLE_S)
    assert load.decide("r1", 40.0, now=100.0) is None  # 8 %, itself not counted
    assert load.decide("r2", 40.0, now=100.0) is not None  # 16 %


def test_robots_gone_quiet_hold_no_reservation_and_old_frames_leave_the_window():
    load = Load(max_load=0.1)
    measured(load, 0.002, 0.002)
    load.admit("r1", 40.0, now=100.0 - SETTLE_S)
    load.heard("r1", now=100.0)
    assert load.decide("r2", 40.0, now=100.0) is not None
    assert load.decide("r2", 40.0, now=100.0 + WINDOW_S + 1) is None  # r1's run ended
    load.took(0.002, False, now=100.0 + WINDOW_S + 1)  # only this frame is in the window now
    assert load.frame_cost_s() is None
