"""`fastslam demo` (router, mapper, tracker, workers and robot as real processes on loopback)
reproduces `fastslam run` exactly, whatever the number of workers, in both association
modes and both step orders."""

import json
import re

import pytest

from tests.cloud_harness import assert_same_run, onboard, run_demo

MAX_TIME_S = 25.0
PARTICLES = 40
SEED = 3


@pytest.mark.parametrize(
    ("association", "workers", "order"),
    [
        ("known", 1, "resample_first"),
        ("known", 3, "resample_first"),
        ("unknown", 1, "resample_first"),
        ("unknown", 3, "resample_first"),
        # Drawing first, the workers draw (keyed by global row) and weigh at the draw.
        ("known", 3, "draw_first"),
        ("unknown", 1, "draw_first"),
    ],
)
def test_demo_equals_onboard(tmp_path, workers, association, order):
    out = tmp_path / "demo"
    said = run_demo(
        out, MAX_TIME_S, PARTICLES, SEED, "--workers", workers, "--association", association,
        "--order", order,
    )  # fmt: skip
    result = onboard(MAX_TIME_S, PARTICLES, SEED, association, order=order)
    # The stretch must exercise what could break: resampling and new landmarks.
    assert result.resamples > 0
    assert len(result.landmarks.ids) >= 3
    assert_same_run(out, result)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["resamples"] == result.resamples
    assert metrics["steps"] == len(result.t_s)
    lines = (out / "latency.csv").read_text().splitlines()
    assert lines[0].startswith("seq,t_s,observations,sent_s,received_s,latency_s,compute_s")
    assert len(lines) == len(result.t_s) + 1
    # The workers kept their rows' maps: each brought them up to nearly every record itself
    # (advanced); whole rows came from the mapper at its first job (and again only if the
    # workers' blocks changed, a worker joining late or a job retried elsewhere), and the
    # mapper applied every record off the step (reading the landmarks again).
    mapper_log = (out / "logs" / "mapper.log").read_text()
    assert "'records_read_again'" in mapper_log, mapper_log[-2000:] + "\ndemo:\n" + said[-2000:]
    crossed = 0
    for i in range(workers):
        log = (out / "logs" / f"worker{i}.log").read_text()
        held = re.search(
            r"after (\d+) jobs; maps held: HeldCounts\(whole=(\d+), whole_rows=\d+, "
            r"parents=(\d+), parent_rows=\d+, advanced=(\d+)",
            log,
        )
        assert held is not None, log[-2000:]
        jobs, _whole, parents, advanced = (int(g) for g in held.groups())
        assert advanced >= 0.9 * jobs, log[-2000:]
        crossed += parents
    assert workers == 1 or crossed > 0  # copies of another worker's particles came in
    # Every worker served shards.
    for i in range(workers):
        log = (out / "logs" / f"worker{i}.log").read_text()
        assert "stopped after 0 jobs" not in log and "stopped after" in log, log
