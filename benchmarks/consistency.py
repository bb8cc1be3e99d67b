"""How long the particles' pose covariance stays honest, per particle count
(docs/accuracy.md, "Consistency of the pose covariance"): the filter's own mixture, without the
consider term that the published covariance adds (`--published`: with it).

    python -m benchmarks.consistency [--particles 100 1000 10000] [--seeds 20]
        [--sources webmap world] [--max-time-s S] [--jobs 2] [--plot docs/consistency.png]
        [--json PATH] [--quick] [--published]

For each source and particle count, `--seeds` seeded runs (the world simulated with seed s
and filtered with seed s, known association, the simulation's own noise model), and their
Monte Carlo average NEES of the mean pose over time against its 95 % chi-square band: for N
runs of a consistent 3-dof estimate, N * average ~ chi2(3N), so the band is
chi2.ppf([0.025, 0.975], 3N) / N (Bar-Shalom, Li and Kirubarajan 2001, sec. 5.4.2). The
consistency horizon is the time from which the average stays outside the band to the end of
the run ("left for good"); a run whose average ends inside the band has a horizon of at least
its length (printed with ">="). FastSLAM's average NEES grows with time (Bailey, Nieto and
Nebot, "Consistency of the FastSLAM algorithm", ICRA 2006); more particles push the growth
back.

Sources: `webmap` is example_webmap (two loops); `world` a generated world
(fastslam.sources.worldgen: WORLD_SPEC, 300 landmarks on 0.25 km², about as many in view as
example_webmap). The first second is skipped: the filter starts from a known pose, with a
covariance near zero. Runs go to a pool of `--jobs` processes (the machine is shared).
`--quick` is a small smoke size for the tests. A table row per source and particle count;
`--json` writes the curves' summary, `--plot` the average NEES over time with its band.
"""

from __future__ import annotations

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np

from fastslam.core.config import FilterConfig
from fastslam.evaluation.metrics import band_horizon, chi2_inside, nees_bounds, pose_nees
from fastslam.evaluation.runner import run_filter
from fastslam.sources.scenario import Scenario, load_scenario
from fastslam.sources.simulator import simulate
from fastslam.sources.worldgen import WorldSpec, make_world

ROOT = Path(__file__).parents[1]
WEBMAP = ROOT / "tests" / "data" / "example_webmap.json"
WORLD_SPEC = WorldSpec(area_km2=0.25, landmarks=300, seed=0)
SKIP_S = 1.0


@cache
def scenario(source: str) -> Scenario:
    if source == "webmap":
        return load_scenario(WEBMAP)
    if source == "world":
        return make_world(WORLD_SPEC, name="world")
    raise ValueError(f"unknown source {source!r}")


def one_run(
    source: str, particles: int, seed: int, max_time_s: float | None, published: bool = False
):
    """(t_s (T,), NEES (T,), wall_s) of one seeded run; `published`: of the covariance with
    the consider term."""
    rec = simulate(scenario(source), seed, max_time_s=max_time_s)
    cfg = FilterConfig(particles=particles, seed=seed, consider_map_error=published)
    result = run_filter(rec, cfg, progress=False, innovations=False)
    nees = pose_nees(result.poses, result.pose_covs, rec.truth_poses)
    return result.t_s, nees, result.wall_s


@dataclass(frozen=True)
class Curve:
    """The average NEES `anees (T,)` over `runs` runs at times `t_s (T,)` (from the run's
    start), its band (lo, hi), the horizon in seconds and whether it is censored (the
    average ends inside the band: the horizon is at least the run's length)."""

    source: str
    particles: int
    runs: int
    t_s: np.ndarray
    anees: np.ndarray
    lo: float
    hi: float
    horizon_s: float
    censored: bool
    in_95: float  # the fraction of the runs' frames inside the 3-dof 95 % region
    wall_s: float  # the filter's mean wall time per run

    def at(self, fraction: float) -> float:
        return float(self.anees[min(int(fraction * len(self.anees)), len(self.anees) - 1)])


def curve(source: str, particles: int, runs: list) -> Curve:
    t_s = runs[0][0] - runs[0][0][0]
    keep = t_s >= SKIP_S
    nees = np.array([r[1] for r in runs])[:, keep]
    anees = np.mean(nees, axis=0)
    lo, hi = nees_bounds(dof=3, runs=len(runs))
    h, censored = band_horizon(t_s[keep], anees, lo, hi)
    in_95 = float(np.mean(chi2_inside(nees, 3)))
    wall = float(np.mean([r[2] for r in runs]))
    return Curve(source, particles, len(runs), t_s[keep], anees, lo, hi, h, censored, in_95, wall)


def measure(sources, particles, seeds, max_time_s, jobs, published=False) -> list[Curve]:
    keys = [(s, p, k) for s in sources for p in particles for k in range(seeds)]
    # The dearest first, so that the pool's last job is a short one.
    order = sorted(keys, key=lambda key: -key[1])
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        futures = {key: pool.submit(one_run, *key, max_time_s, published) for key in order}
        done = {key: f.result() for key, f in futures.items()}
    return [
        curve(s, p, [done[(s, p, k)] for k in range(seeds)]) for s in sources for p in particles
    ]


def table(curves: list[Curve]) -> str:
    lines = [
        "| source | particles | runs | band | horizon s | frames in 95 % | ANEES at 1/4 "
        "| at 1/2 | at end | filter s per run |",
        "|---|---:|---:|---|---:|---:|---:|---:|---:|---:|",
    ]
    for c in curves:
        h = f"{'>= ' if c.censored else ''}{c.horizon_s:.1f}"
        lines.append(
            f"| {c.source} | {c.particles} | {c.runs} | [{c.lo:.2f}, {c.hi:.2f}] | {h} | "
            f"{c.in_95:.0%} | {c.at(0.25):.3g} | {c.at(0.5):.3g} | {c.anees[-1]:.3g} | "
            f"{c.wall_s:.1f} |"
        )
    return "\n".join(lines)


def plot(curves: list[Curve], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sources = list(dict.fromkeys(c.source for c in curves))
    fig, axes = plt.subplots(len(sources), 1, figsize=(8, 3.2 * len(sources)), squeeze=False)
    for ax, source in zip(axes[:, 0], sources, strict=True):
        mine = [c for c in curves if c.source == source]
        for c in mine:
            (line,) = ax.semilogy(c.t_s, c.anees, lw=0.8, label=f"{c.particles} particles")
            if not c.censored:
                ax.axvline(c.horizon_s, color=line.get_color(), ls=":", lw=0.8)
        ax.axhspan(mine[0].lo, mine[0].hi, color="0.8", label=f"95 % band ({mine[0].runs} runs)")
        ax.set_title(f"{source}: average NEES of the pose (3 dof); dotted: the horizon")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("average NEES")
        ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--particles", type=int, nargs="+", default=[100, 1000, 10000])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--sources", nargs="+", choices=("webmap", "world"), default=["webmap"])
    parser.add_argument("--max-time-s", type=float, default=None, help="simulate only so long")
    parser.add_argument("--jobs", type=int, default=2, help="processes (at most 2 here)")
    parser.add_argument("--plot", type=Path, default=None, help="PNG of the curves")
    parser.add_argument("--json", type=Path, default=None, help="the summary as JSON")
    parser.add_argument("--quick", action="store_true", help="smoke size: 2 counts, 3 seeds, 15 s")
    parser.add_argument(
        "--published", action="store_true", help="the published covariance: the consider term in"
    )
    args = parser.parse_args()
    if args.quick:
        args.particles, args.seeds, args.max_time_s = [10, 100], 3, 15.0
    if args.seeds < 1 or min(args.particles) < 1:
        parser.error("seeds and particles must be positive")
    began = time.perf_counter()
    curves = measure(
        args.sources, args.particles, args.seeds, args.max_time_s, args.jobs, args.published
    )
    print(table(curves))
    print(f"\n{time.perf_counter() - began:.0f} s in all")
    if args.plot is not None:
        plot(curves, args.plot)
    if args.json is not None:
        summary = [
            {
                "source": c.source,
                "particles": c.particles,
                "runs": c.runs,
                "band": [c.lo, c.hi],
                "horizon_s": c.horizon_s,
                "censored": c.censored,
                "frames_in_95": c.in_95,
                "anees_end": float(c.anees[-1]),
                "run_s": float(c.t_s[-1]),
            }
            for c in curves
        ]
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(summary, indent=2) + "\n")


if __name__ == "__main__":
    main()
