"""Filter the exact data of a run of Bailey's own FastSLAM 2.0 with the `fastslam` core.

    python -m benchmarks.bailey_log_replay LOG [LOG ...] [--particles 100] [--filter-seeds 10]

Not part of the product. Single runs on example_webmap vary widely with the noise drawn, so
comparing our error with the few numbers Bailey's Matlab code gave says little. This takes
the noisy controls and observations that his simulator drew in one run (logged from his main
loop, see docs/accuracy.md) and filters them with the core over several filter seeds: the
core and his code then face the same data, and only the filters' own draws differ.

LOG is text, one line per event, in the order his `fastslam2_sim.m` produces them:

    c V G x y phi     after each control step: the noisy control (m/s, rad) given to the
                      filter and the true pose after the step (m, m, rad)
    z id r b          an observation of landmark `id` (1-based, his `ftag`): range m,
                      bearing rad (not wrapped, as his `compute_range_bearing`)
    o                 the end of an observation step (the z lines since the last c line)

He observes when his float `dtsum` reaches 0.2 s, i.e. every 9th step; the log says which.
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

import numpy as np

from fastslam.core.config import FilterConfig
from fastslam.core.frames import Frame, Recording
from fastslam.evaluation.metrics import ate_rmse_m
from fastslam.evaluation.runner import run_filter
from fastslam.sources.scenario import load_scenario

SCENARIO = Path(__file__).parents[1] / "tests" / "data" / "example_webmap.json"


class LogError(ValueError):
    """A malformed line in a Bailey-run log."""


def read_log(path: Path, dt_s: float) -> tuple[list[Frame], np.ndarray]:
    """Frames (one per control step, observations on the `o` steps) and true poses `(T, 3)`."""
    controls, truth, observations = [], [], {}
    pending: list[tuple[int, float, float]] = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        fields = line.split()
        if not fields:
            continue
        tag, values = fields[0], fields[1:]
        try:
            if tag == "c" and len(values) == 5:
                if pending:
                    raise LogError("observations not closed by an 'o' line")
                controls.append([float(v) for v in values[:2]])
                truth.append([float(v) for v in values[2:]])
            elif tag == "z" and len(values) == 3 and controls:
                pending.append((int(values[0]) - 1, float(values[1]), float(values[2])))
            elif tag == "o" and not values and controls:
                observations[len(controls) - 1] = pending
                pending = []
            else:
                raise LogError(f"unexpected line {line!r}")
        except ValueError as error:
            raise LogError(f"{path}:{number}: {error}") from None
    frames = []
    for seq, control in enumerate(controls):
        seen = observations.get(seq)
        z = ids = None
        if seen is not None:
            ids = np.array([s[0] for s in seen], dtype=np.int64)
            z = np.array([s[1:] for s in seen], dtype=np.float64).reshape(-1, 2)
        frames.append(Frame.make(seq, (seq + 1) * dt_s, dt_s, np.array(control), z, ids))
    return frames, np.array(truth, dtype=np.float64).reshape(-1, 3)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("logs", nargs="+", type=Path)
    parser.add_argument("--particles", type=int, default=100)
    parser.add_argument("--filter-seeds", type=int, default=10)
    args = parser.parse_args()
    scenario = load_scenario(SCENARIO)
    landmark_ids = np.arange(len(scenario.landmarks), dtype=np.int64)
    means = []
    for path in args.logs:
        frames, truth = read_log(path, scenario.vehicle.dt_controls_s)
        recording = Recording(
            path.stem, scenario.robot_model(), frames, truth, landmark_ids, scenario.landmarks
        )
        ates = []
        for seed in range(args.filter_seeds):
            result = run_filter(
                recording, FilterConfig(particles=args.particles, seed=seed), progress=False
            )
            ates.append(ate_rmse_m(result.poses, truth))
        means.append(statistics.mean(ates))
        observed = sum(1 for f in frames if f.z.shape[0] > 0)
        print(
            f"{path}: {len(frames)} steps, {observed} with observations; ATE per filter seed "
            f"{', '.join(f'{a:.2f}' for a in ates)}; mean {means[-1]:.2f} m, "
            f"median {statistics.median(ates):.2f} m",
            flush=True,
        )
    if len(means) > 1:
        print(f"mean over logs {statistics.mean(means):.2f} m")


if __name__ == "__main__":
    main()
