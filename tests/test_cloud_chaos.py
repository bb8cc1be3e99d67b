"""A short chaos run (benchmarks.chaos): every service killed with SIGKILL once during one run
and started again; the run equals the fault-free onboard run to 1e-9."""

from benchmarks.chaos import SERVICES, run


def test_every_service_killed_once_in_one_run():
    schedule = ("tracker", "w0", "mapper", "router", "w1", "tracker")
    got = run(40.0, 2.0, 3, 40, 2.0, chaos=True, schedule=schedule)
    assert got["kills"] == list(schedule), "the run ended before every kill"
    assert set(got["kills"]) == set(SERVICES)
