"""Statistical consistency: Monte Carlo NEES of the mean pose against chi-square bounds.

30 seeded runs of the first 60 s of example_webmap with 1,000 particles (the issue's test).
FastSLAM turns optimistic on long runs (Bailey, Nieto and Nebot, ICRA 2006); over 60 s the
average NEES must stay within the 95 % bounds, and the share of time steps above the upper
bound is reported and limited.
"""

from pathlib import Path

import numpy as np

from fastslam.core.config import FilterConfig
from fastslam.evaluation.metrics import nees_bounds, pose_nees
from fastslam.evaluation.runner import run_filter
from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate

SCENARIO = Path(__file__).parent / "data" / "example_webmap.json"
RUNS = 30


def test_mean_pose_nees_within_chi_square_bounds():
    scenario = load_scenario(SCENARIO)
    nees = []
    for run in range(RUNS):
        recording = simulate(scenario, 1000 + run, max_time_s=60.0)
        result = run_filter(recording, FilterConfig(particles=1000, seed=1000 + run))
        nees.append(pose_nees(result.poses, result.pose_covs, recording.truth_poses))
    per_step = np.mean(nees, axis=0)[40:]  # from 1 s on: the first steps have ~zero covariance
    lo, hi = nees_bounds(dof=3, runs=RUNS)
    assert np.all(np.isfinite(per_step))
    assert lo <= per_step.mean() <= hi, (per_step.mean(), lo, hi)
    share_above = float(np.mean(per_step > hi))
    share_below = float(np.mean(per_step < lo))
    print(
        f"mean NEES {per_step.mean():.2f} in [{lo:.2f}, {hi:.2f}]; "
        f"{share_above:.0%} of steps above, {share_below:.0%} below"
    )
    assert share_above < 0.35 and share_below < 0.05
