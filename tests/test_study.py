"""The study's trade-off experiment is reproducible: the same seed gives the same numbers for
everything that is not a wall-clock time (the cloud and onboard policies' ATE); with Rerun
every robot run is logged under its run name; and the break-even delay is read off its table
correctly."""

from collections import Counter

import pytest

from fastslam.apps.study import StudyConfig, break_even, exp_tradeoff, webmap


def test_same_seed_same_numbers(tmp_path):
    cfg = StudyConfig.make(True, particles=(30,), run_s=2.0, delays_ms=(0.0, 10.0), losses=(0.0,))
    rec = webmap(cfg, cfg.run_s)
    first = exp_tradeoff(cfg, tmp_path / "one", rec, "t")
    again = exp_tradeoff(cfg, tmp_path / "two", rec, "t")
    assert len(first) == len(again) == 6
    for a, b in zip(first, again, strict=True):
        assert (a["delay_ms"], a["loss"], a["policy"]) == (b["delay_ms"], b["loss"], b["policy"])
        if a["policy"] != "deadline":  # deadline decisions follow the wall clock
            assert a["ate_rmse_m"] == b["ate_rmse_m"]
    # The link's delay shows in the cloud's latency: a frame and its pose each wait 10 ms on
    # the link, so no pose comes back sooner than 20 ms (a bound, whatever the machine's load).
    cloud = {r["delay_ms"]: r for r in first if r["policy"] == "cloud"}
    assert cloud[10.0]["latency_p50_ms"] >= 20.0, cloud[10.0]["latency_p50_ms"]


def test_study_logs_every_robot_run_under_its_name(tmp_path):
    from rerun.chunk import RrdReader

    from fastslam.apps.viz import BackgroundLog, RerunTarget

    cfg = StudyConfig.make(True, particles=(30,), run_s=2.0, delays_ms=(5.0,), losses=(0.0,))
    rec = webmap(cfg, cfg.run_s)
    viz = BackgroundLog(RerunTarget.parse(f"save:{tmp_path / 'study.rrd'}"), "study-test")
    rows = exp_tradeoff(cfg, tmp_path / "out", rec, "t", viz=viz)
    viz.close()
    assert viz.dropped == 0
    counts = Counter()
    for chunk in RrdReader(str(tmp_path / "study.rrd")).stream():
        counts[str(chunk.entity_path)] += chunk.num_rows
    names = ["t_p30_onboard"] + [f"t_p30_d5ms_loss0_{p}" for p in ("cloud", "deadline")]
    for name in names:
        for entity in ("decision", "pose", "metrics/latency_ms"):
            assert counts[f"/robots/{name}/{entity}"] == len(rec.frames), (name, entity)
        assert counts[f"/robots/{name}/trajectory"] >= 1, name
    # Only cloud runs receive cloud poses.
    assert counts["/robots/t_p30_onboard/live/cloud_pose"] == 0
    assert counts["/robots/t_p30_d5ms_loss0_cloud/live/cloud_pose"] == len(rec.frames)
    assert len(rows) == 3


def test_break_even_interpolates_where_the_cloud_gets_slower_than_onboard():
    rows = [
        {"particles": 100, "loss": 0.0, "policy": "cloud", "delay_ms": d, "obs_latency_p50_ms": v}
        for d, v in ((0.0, 8.0), (20.0, 48.0), (100.0, 208.0))
    ] + [
        {
            "particles": 100,
            "loss": 0.0,
            "policy": "onboard",
            "delay_ms": 0.0,
            "obs_latency_p50_ms": 28.0,
        }
    ]
    assert break_even(rows, 100) == pytest.approx(10.0)
    rows[-1]["obs_latency_p50_ms"] = 5.0
    assert break_even(rows, 100) == 0.0
    rows[-1]["obs_latency_p50_ms"] = 500.0
    assert break_even(rows, 100) is None
