"""Statistical consistency: Monte Carlo NEES of the mean pose against chi-square bounds.

30 seeded runs of the first 60 s of example_webmap with 1,000 particles (the issue's test).
What is tested:
- the average NEES over the run lies within the 95 % bounds of a 30-run mean (it fails with
  the filter's covariance scaled by 0.8 or by 1.5);
- no drift: FastSLAM turns optimistic on long runs (Bailey, Nieto and Nebot, ICRA 2006),
  which would show as a NEES growing with time; each third of the run stays below 1.5 times
  the upper bound, and the last third's mean is at most 1.2 times the first's (measured:
  3.45, 3.99 and 3.41 against bounds 2.19-3.94).
The share of single steps above the bound is printed, not tested: the per-step means are of
the same 30 runs a step apart, so they are strongly correlated and that share is no 2.5 %
test (it is 21 % here, all of it in the middle third).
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
        # The particles' own covariance: the published one adds the consider term
        # (fastslam.core.consider; tests/test_consider.py).
        cfg = FilterConfig(particles=1000, seed=1000 + run, consider_map_error=False)
        result = run_filter(recording, cfg)
        nees.append(pose_nees(result.poses, result.pose_covs, recording.truth_poses))
    per_step = np.mean(nees, axis=0)[40:]  # from 1 s on: the first steps have ~zero covariance
    lo, hi = nees_bounds(dof=3, runs=RUNS)
    assert np.all(np.isfinite(per_step))
    assert lo <= per_step.mean() <= hi, (per_step.mean(), lo, hi)
    share_above = float(np.mean(per_step > hi))
    share_below = float(np.mean(per_step < lo))
    thirds = [float(t.mean()) for t in np.array_split(per_step, 3)]
    print(
        f"mean NEES {per_step.mean():.2f} in [{lo:.2f}, {hi:.2f}]; by thirds "
        f"{', '.join(f'{t:.2f}' for t in thirds)}; {share_above:.0%} of steps above, "
        f"{share_below:.0%} below"
    )
    assert max(thirds) < 1.5 * hi, thirds
    assert thirds[-1] <= 1.2 * thirds[0], thirds
