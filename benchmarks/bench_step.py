"""Time per FastSLAM 2.0 observation step on the example_webmap world, against the
plainly written per-particle reference (tests/reference_fastslam2.py) in the same run.

    python -m benchmarks.bench_step [--particles 100 1000 10000 100000] [--reference-max 1000]
                                    [--order resample_first|draw_first] [--leaf 4]

The filter first runs onboard over the first `--warmup-s` seconds (to build a map), then the
next observation frames with at least one observation are timed, each from the same starting
state, for the vectorised core and, up to `--reference-max` particles, for the reference.
Both start from the particles moved through the frames without observations before (the
core's coast, `fastslam.core.coast`); the core's catching up on those frames is timed apart,
and so is a frame without observations.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from fastslam.core.config import FilterConfig
from fastslam.core.filter import caught_up, step
from fastslam.core.state import initial_state
from fastslam.core.store import StoreLayout
from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate
from tests.reference_fastslam2 import RefParticle, reference_step

SCENARIO = Path(__file__).parents[1] / "tests" / "data" / "example_webmap.json"


def to_reference(state) -> list[RefParticle]:
    """The core's particle set as reference particles (known association)."""
    out = []
    for p in range(state.particles):
        slots, mean, cov = state.landmarks.particle(p)
        lms = {int(s): (mean[k], cov[k]) for k, s in enumerate(slots)}
        out.append(
            RefParticle(state.poses[p].copy(), state.pose_cov[p].copy(), float(state.log_w[p]), lms)
        )
    return out


def time_calls(fn, repeats: int) -> float:
    """Median wall time of `fn()` in seconds."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--particles", type=int, nargs="+", default=[100, 1000, 10000, 100000])
    parser.add_argument("--reference-max", type=int, default=1000)
    parser.add_argument("--warmup-s", type=float, default=30.0)
    parser.add_argument("--frames", type=int, default=10, help="observation frames timed")
    parser.add_argument(
        "--order", choices=("resample_first", "draw_first"), default="resample_first"
    )
    parser.add_argument(
        "--leaf", type=int, default=StoreLayout().leaf, help="landmarks per leaf of the store"
    )
    parser.add_argument(
        "--fanout", type=int, default=StoreLayout().fanout, help="children per node of the store"
    )
    args = parser.parse_args()
    layout = StoreLayout(leaf=args.leaf, fanout=args.fanout)

    scenario = load_scenario(SCENARIO)
    recording = simulate(scenario, seed=1)
    robot = recording.robot
    warm = [f for f in recording.frames if f.t_s <= args.warmup_s]
    timed = [f for f in recording.frames[len(warm) :] if len(f.z)][: args.frames]
    print(
        f"# {len(timed)} observation frames, {np.mean([len(f.z) for f in timed]):.2f} "
        f"observations each, after {args.warmup_s:.0f} s of warm-up; order {args.order}; "
        f"leaves of {args.leaf}, fanout {args.fanout}"
    )
    print(
        "| particles | core ms/step | reference ms/step | ratio | catching up ms/step "
        "(frames) | predict-only ms/step: first after a record, next |"
    )
    print("|---:|---:|---:|---:|---:|---:|")
    for p in args.particles:
        cfg = FilterConfig(particles=p, seed=1, order=args.order)
        state = initial_state(robot, cfg, layout=layout)
        for f in warm:
            state, _ = step(state, f, robot, cfg)
        # Time each observation frame from the state just before it (predict-only frames in
        # between are applied untimed), so both implementations see identical inputs.
        core_s, ref_s, catch_s, behind = [], [], [], []
        # Frames without observations: the first after an observation frame takes the set's
        # moments (a pass over it), the ones after it are O(1) (fastslam.core.coast).
        after = recording.frames[len(warm) :]
        seen = next(i for i, f in enumerate(after) if len(f.z))
        drawn = state
        for f in after[: seen + 1]:
            drawn, _ = step(drawn, f, robot, cfg)
        first, then = after[seen + 1], after[seen + 2]
        assert not len(first.z) and not len(then.z)
        coasting, _ = step(drawn, first, robot, cfg)
        repeats = 5 if p <= 10000 else 2
        pred_s = [
            time_calls(lambda s=drawn, f=first, c=cfg: step(s, f, robot, c), repeats),
            time_calls(lambda s=coasting, f=then, c=cfg: step(s, f, robot, c), repeats),
        ]
        current = state
        frames = recording.frames[len(warm) :]
        k = 0
        for f in frames:
            if k >= len(timed):
                break
            if not len(f.z):
                current, _ = step(current, f, robot, cfg)
                continue
            behind.append(current.coast.count if current.coast else 0)
            catch_s.append(time_calls(lambda s=current: caught_up(s, robot.motion), repeats))
            current = caught_up(current, robot.motion)
            core_s.append(time_calls(lambda s=current, f=f, c=cfg: step(s, f, robot, c), repeats))
            if p <= args.reference_max:
                refs = to_reference(current)
                ref_s.append(
                    time_calls(lambda r=refs, f=f, c=cfg: reference_step(r, f, robot, c), 1)
                )
            current, _ = step(current, f, robot, cfg)
            k += 1
        core = statistics.mean(core_s) * 1e3
        catching = f"{statistics.mean(catch_s) * 1e3:.2f} ({statistics.mean(behind):.1f})"
        tail = f"{catching} | {pred_s[0] * 1e3:.3f}, {pred_s[1] * 1e3:.3f} |"
        if ref_s:
            ref = statistics.mean(ref_s) * 1e3
            print(f"| {p:,} | {core:.2f} | {ref:.1f} | {ref / core:.0f}x | {tail}")
        else:
            print(f"| {p:,} | {core:.2f} | - | - | {tail}")


if __name__ == "__main__":
    main()
