"""The Rerun view of a run: saved to a file, read back with Rerun's own reader; rerun is not
imported without --rerun; covariance ellipses have the right size and orientation."""

import subprocess
import sys
from collections import Counter

import numpy as np
import pytest

from fastslam.apps.viz import RerunTarget, Viewer, ellipse_strips
from fastslam.core.config import FilterConfig
from fastslam.evaluation.runner import run_filter
from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate
from tests.cloud_harness import SCENARIO

PER_FRAME = (
    "/world/particles",
    "/world/estimate/pose",
    "/world/truth/pose",
    "/world/observations",
    "/metrics/ate_m",
)


def test_saved_recording_reads_back_with_every_entity(tmp_path):
    from rerun.chunk import RrdReader

    rec = simulate(load_scenario(SCENARIO), 2, max_time_s=8.0)
    path = tmp_path / "run.rrd"
    viewer = Viewer(RerunTarget.parse(f"save:{path}"), recording_id="test")
    run_filter(rec, FilterConfig(particles=25, seed=2), progress=False, viewer=viewer)
    viewer.close()
    rows = Counter()
    for chunk in RrdReader(str(path)).stream():
        rows[str(chunk.entity_path)] += chunk.num_rows
    for entity in PER_FRAME:
        assert rows[entity] == len(rec.frames), entity
    observing = sum(1 for f in rec.frames if f.z.shape[0])
    assert rows["/world/map/landmarks"] == rows["/world/map/ellipses"] == observing
    assert rows["/world/truth/landmarks"] == 1  # static, logged once
    # Trajectories: every 200 frames and at the end (a whole polyline each frame is O(T^2)).
    assert rows["/world/estimate/trajectory"] == len(rec.frames) // 200 + 2


def test_rerun_is_not_imported_without_the_flag(tmp_path):
    code = (
        "import sys; from fastslam.apps.cli import main; "
        f"main(['run', '--scenario', r'{SCENARIO}', '--max-time-s', '2', '--out', r'{tmp_path}']);"
        " print('rerun' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "False"


def test_services_do_not_import_rerun_until_asked():
    code = (
        "import sys, robot_agent.__main__, cloud_tracker.__main__, cloud_mapper.__main__, "
        "particle_workers.__main__, fastslam.apps.study, fastslam.apps.demo; "
        "print('rerun' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


def test_ellipse_extents_and_orientation():
    c = np.array([[[4.0, 0.0], [0.0, 1.0]]])
    strip = ellipse_strips(np.array([[1.0, 2.0]]), c)[0]
    np.testing.assert_allclose(strip[:, 0].max() - 1.0, 4.0, atol=1e-2)  # 2 sigma of 2 m
    np.testing.assert_allclose(strip[:, 1].max() - 2.0, 2.0, atol=1e-2)  # 2 sigma of 1 m
    rot = np.array([[np.cos(0.5), -np.sin(0.5)], [np.sin(0.5), np.cos(0.5)]])
    turned = ellipse_strips(np.zeros((1, 2)), (rot @ c[0] @ rot.T)[None])[0]
    back = turned @ rot  # rotate the points back by -0.5 rad
    np.testing.assert_allclose(np.abs(back[:, 0]).max(), 4.0, atol=1e-2)


@pytest.mark.parametrize("spec", ["save:", "nope", "spawn:x"])
def test_bad_rerun_targets_are_refused(spec):
    with pytest.raises(ValueError, match="--rerun"):
        RerunTarget.parse(spec)


def test_demo_records_robot_tracker_and_mapper(tmp_path):
    from rerun.chunk import RrdReader

    from tests.cloud_harness import run_demo

    run_demo(tmp_path / "out", 6.0, 20, 1, "--workers", 2, "--rerun", f"save:{tmp_path / 'rr'}")
    rows = {}
    for name in ("robot", "tracker", "mapper"):
        counts = Counter()
        for chunk in RrdReader(str(tmp_path / "rr" / f"{name}.rrd")).stream():
            counts[str(chunk.entity_path)] += chunk.num_rows
        rows[name] = counts
    frames = 240
    observing = rows["mapper"]["/robots/robot1/map/landmarks"]
    assert 20 <= observing <= frames // 8
    assert rows["tracker"]["/robots/robot1/particles"] == frames
    shards = [k for k in rows["tracker"] if "/timing/shard_" in k]
    assert len(shards) == 2 and all(rows["tracker"][k] == observing for k in shards)
    robot = rows["robot"]
    for entity in (
        "decision",
        "observations",
        "metrics/latency_ms",
        "metrics/cloud_latency_ms",
        "metrics/deadline_miss",
        "metrics/position_error_m",
        "pose",
        "live/cloud_pose",
    ):
        assert robot[f"/robots/robot1/{entity}"] == frames, entity
    assert robot["/robots/robot1/truth/landmarks"] == 1  # static
    assert robot["/robots/robot1/trajectory"] == 3  # frames 0, 200 and the last
