"""Staleness K: with a slow mapper, K = 0 waits for every landmark update and stays exact;
K > 0 tracks on maps up to K records old (never older) instead of waiting."""

import csv
import json

import numpy as np
import pytest

from tests.cloud_harness import assert_same_run, onboard, run_demo

MAX_TIME_S = 25.0
PARTICLES = 40
SEED = 3
MAPPER_DELAY_S = 0.02  # longer than the tracker needs between two observation frames


def demo(out, staleness):
    run_demo(
        out,
        MAX_TIME_S,
        PARTICLES,
        SEED,
        "--workers",
        1,
        "--staleness",
        staleness,
        "--mapper-delay-s",
        MAPPER_DELAY_S,
    )
    with open(out / "latency.csv") as fh:
        rows = [r for r in csv.DictReader(fh) if int(r["observations"])]
    lags = np.array([int(r["map_lag"]) for r in rows])
    return lags, json.loads((out / "metrics.json").read_text())


@pytest.fixture(scope="module")
def reference():
    return onboard(MAX_TIME_S, PARTICLES, SEED, "known")


def test_staleness_zero_waits_and_stays_exact(tmp_path, reference):
    lags, _ = demo(tmp_path / "k0", 0)
    assert (lags == 0).all()
    assert_same_run(tmp_path / "k0", reference)


@pytest.mark.parametrize("staleness", [1, 2])
def test_staleness_uses_older_maps_within_the_bound(tmp_path, reference, staleness):
    lags, metrics = demo(tmp_path / f"k{staleness}", staleness)
    assert lags.max() <= staleness
    # The slow mapper falls behind, so most frames track on an older map.
    assert (lags > 0).mean() > 0.5, np.bincount(lags)
    assert metrics["landmarks_mapped"] == len(reference.landmarks.ids)
    assert metrics["ate_rmse_m"] < 3.0 * reference_ate(reference) + 0.5


def reference_ate(result):
    from fastslam.evaluation.runner import evaluate

    return evaluate(result)["ate_rmse_m"]
