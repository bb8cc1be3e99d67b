"""Site maps on MRCLAM Dataset 6 (docs/accuracy.md, "Site maps on MRCLAM").

    python -m benchmarks.site_sequence [--seeds 5] [--first-seed 0] [--particles 100]
    python -m benchmarks.site_sequence --quick      # the excerpt, robot 1 twice, 60 s

Per association mode and filter seed: each robot alone (no prior); the robots one after
another at one site (the first from the empty site, each later one from the site map the
robots before it left, its final map merged in: `fastslam.core.site.merge`); and all at once
(every robot from the empty site, all maps merged at the end, by information and by
covariance intersection). The first robot of the sequence starts from the empty site with the
same seed, so its run is its run alone and is not repeated. Unknown association uses the
settings of docs/accuracy.md ("MRCLAM Dataset 6, unknown association"): gates 9.21 / 50,
existence miss 0.15. With known association each run hands the site its landmarks with the
map's inherited error (`--landmark-cov lost`, the default: fastslam.core.consider.site_covs);
as the cloud's mapper does; `--landmark-cov mixture` the particles' mixture alone.
Runs go to at most `--workers` processes (default 2), one per mode and seed. `--json FILE`
keeps every number.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import replace
from pathlib import Path

import numpy as np

from fastslam.core.config import FilterConfig
from fastslam.core.consider import placed_error, site_covs
from fastslam.core.frames import truncate
from fastslam.core.site import MergeConfig, RunView, SiteMap, merge, prior_origin
from fastslam.evaluation import metrics
from fastslam.evaluation.runner import ASSIGNMENT_GATE_M, RunResult, evaluate, run_filter
from fastslam.sources.mrclam import load_mrclam

ROOT = Path(__file__).parents[1]
DATASET = ROOT.parent / "shared" / "datasets" / "mrclam" / "MRCLAM_Dataset6"
EXCERPT = ROOT / "tests" / "data" / "mrclam6_excerpt"
UNKNOWN_GATES = {"gate_accept": 9.21, "gate_new": 50.0, "existence_miss": 0.15}


def run_origin(result: RunResult, prior: SiteMap) -> np.ndarray:
    """`(N,)` site id each landmark of an unknown-association run continues, -1 for its own
    (`fastslam.core.site.prior_origin`, which the mapper uses too)."""
    return prior_origin(result.landmarks.ids, prior)


# How a run's landmark covariances go to the site: the particles' mixture, or with the map's
# inherited error (fastslam.core.consider.site_covs, by its share rule) of the landmarks the run
# placed ("lost", "whole", "max") or of every landmark it saw, a prior's included ("sighted-").
LANDMARK_COVS = ("mixture", "lost", "whole", "max", "sighted-lost", "sighted-max")


def handed_covs(result: RunResult, how: str, prior: SiteMap) -> np.ndarray:
    """`(N, 2, 2)`: the covariances of `result`'s final map as it hands them to the site, by
    `how` (LANDMARK_COVS); the mixture's where the run has no consider term (unknown
    association). The landmarks it placed are taken from its first sightings less its prior
    `prior`'s, as the cloud's mapper takes them from the robot's merge request."""
    lm, seen = result.landmarks, result.sighted
    if how == "mixture" or seen is None:
        return lm.covs
    if how.startswith("sighted-"):
        return site_covs(lm.ids, lm.covs, seen, how.removeprefix("sighted-"))
    error = placed_error(seen.ids, seen.inherited[:, :2, :2], prior.ids)
    return site_covs(lm.ids, lm.covs, error, how)


def variant_key(run_error_m: float, how: str) -> str:
    """The key of a merge variant in the results (the run error alone for the mixture)."""
    return str(run_error_m) if how == "mixture" else f"{run_error_m} {how}"


def map_error_m(ids: np.ndarray, means: np.ndarray, recording, association: str) -> float:
    """RMSE of landmarks `ids (M,)`, `means (M, 2)` against the truth (by identity with known
    association, by assignment with unknown)."""
    if len(ids) == 0:
        return float("nan")
    if association == "known":
        return metrics.landmark_rmse_known_m(
            ids, means, recording.truth_landmark_ids, recording.truth_landmarks
        )
    return metrics.landmark_rmse_assigned_m(
        means, recording.truth_landmarks, max_distance_m=ASSIGNMENT_GATE_M
    )[0]


def chain(
    dataset: str,
    robots: list[int],
    mode: str,
    seed: int,
    particles: int,
    max_time_s: float | None,
    run_errors_m: list[float],
    landmark_covs: list[str],
) -> dict:
    """One mode and seed: every robot alone, then per run error (MergeConfig.run_error_m) and
    way of handing the runs' covariances to the site (LANDMARK_COVS) the sequence and all at
    once. With unknown association only the mixture is run (no consider term)."""
    gates = UNKNOWN_GATES if mode == "unknown" else {}
    cfg = FilterConfig(particles=particles, seed=seed, association=mode, **gates)
    cache: dict[int, object] = {}

    def recording(robot: int):
        if robot not in cache:
            rec = load_mrclam(dataset, robot)
            cache[robot] = truncate(rec, max_time_s) if max_time_s is not None else rec
        return cache[robot]

    def view(result: RunResult) -> RunView:
        sensor = result.recording.robot.sensor
        return RunView(result.poses, sensor.max_range_m, sensor.fov_rad)

    began = time.perf_counter()
    alone = [run_filter(recording(robot), cfg, progress=False) for robot in robots]
    truth = recording(robots[0])
    out: dict = {"mode": mode, "seed": seed, "robots": robots}
    out["alone_ate_m"] = [evaluate(a)["ate_rmse_m"] for a in alone]
    out["alone_landmarks"] = [len(a.landmarks.ids) for a in alone]
    out["alone_wall_s"] = [a.wall_s for a in alone]
    out["alone_error_m"] = [
        map_error_m(a.landmarks.ids, a.landmarks.means, truth, mode) for a in alone
    ]
    out["sequence"], out["together"] = {}, {}
    hows = landmark_covs if mode == "known" else ["mixture"]
    for run_error_m, how in [(s, h) for s in run_errors_m for h in hows]:
        key = variant_key(run_error_m, how)
        merging = MergeConfig(association=mode, run_error_m=run_error_m)
        # The robots one after another.
        site = SiteMap.empty()
        ate, counts, walls, reports = [], [], [], []
        for k, robot in enumerate(robots):
            start = site
            if len(start) == 0:
                result = alone[k]  # from the empty site: the same run as alone
            else:
                result = run_filter(recording(robot), cfg, progress=False, prior=start.prior())
            lm = result.landmarks
            origin = run_origin(result, start) if mode == "unknown" else None
            covs = handed_covs(result, how, start)
            site, report = merge(
                site, lm.ids, lm.means, covs, start, merging, origin=origin, view=view(result)
            )
            ate.append(evaluate(result)["ate_rmse_m"])
            counts.append(len(site))
            walls.append(result.wall_s)
            reports.append(
                {
                    "continued": len(report.continued),
                    "matched": len(report.matched),
                    "added": len(report.added),
                    "missed": len(report.missed),
                    "removed": len(report.removed),
                    "clamped": report.clamped,
                    "run_landmarks": len(lm.ids),
                }
            )
        out["sequence"][key] = {
            "ate_m": ate,
            "landmarks": counts,
            "wall_s": walls,
            "reports": reports,
            "error_m": map_error_m(site.ids, site.means, truth, mode),
        }
        # All at once: every robot from the empty site, merged at the end.
        empty = SiteMap.empty()
        variants = {"info": merging, "ci": replace(merging, correlation="unknown")}
        for name, merging_all in variants.items():
            together = SiteMap.empty()
            for res in alone:
                lm = res.landmarks
                together, _ = merge(
                    together, lm.ids, lm.means, handed_covs(res, how, empty), empty, merging_all,
                    view=view(res),
                )  # fmt: skip
            entry = {
                "landmarks": len(together),
                "error_m": map_error_m(together.ids, together.means, truth, mode),
            }
            if mode == "known":
                # Per identity: the site's determinant over the best single robot's (as the
                # robots hand their maps to the site).
                ratios = []
                maps = [(a.landmarks.ids, handed_covs(a, how, empty)) for a in alone]
                for i, ident in enumerate(together.ids):
                    dets = [np.linalg.det(c[ids == ident][0]) for ids, c in maps if ident in ids]
                    ratios.append(float(np.linalg.det(together.covs[i]) / min(dets)))
                entry["det_ratio_max"] = max(ratios) if ratios else float("nan")
                entry["det_ratio_median"] = float(np.median(ratios)) if ratios else float("nan")
                entry["no_less_certain"] = int(sum(r <= 1.0 + 1e-9 for r in ratios))
            out["together"][f"{key} {name}"] = entry
    out["wall_s"] = time.perf_counter() - began
    return out


def mean(values) -> float:
    return statistics.mean(values) if values else float("nan")


def fmt(values, spec="{:.2f}") -> str:
    return ", ".join(spec.format(v) for v in values)


def report(results: list[dict], robots: list[int], keys: list[str]) -> None:
    """The tables of docs/accuracy.md from the chains' results, per merge variant `keys`
    (`variant_key`; a variant that a mode has not run is left out of its rows)."""
    modes = [m for m in ("known", "unknown") if any(r["mode"] == m for r in results)]
    runs = {
        m: sorted((r for r in results if r["mode"] == m), key=lambda r: r["seed"]) for m in modes
    }
    have = {m: [k for k in keys if all(k in r["sequence"] for r in runs[m])] for m in modes}
    print(
        "\nMean ATE m over filter seeds; at the site, per run error s (MergeConfig.run_error_m) "
        "and the runs' landmark covariances (mixture unless named)"
    )
    print(
        "\n| mode | robot | alone: per seed | mean | "
        + " | ".join(f"site, s = {k} m: per seed | mean" for k in keys)
        + " |"
    )
    print("|---|---:|---|---:|" + "---|---:|" * len(keys))
    summary = {}
    for mode in modes:
        for k, robot in enumerate(robots):
            a = [r["alone_ate_m"][k] for r in runs[mode]]
            cells = []
            for key in keys:
                if key not in have[mode]:
                    cells.append("- | -")
                    continue
                s = [r["sequence"][key]["ate_m"][k] for r in runs[mode]]
                summary[mode, key, k] = mean(s)
                cells.append(f"{fmt(s)} | {mean(s):.2f}")
            summary[mode, "alone", k] = mean(a)
            print(f"| {mode} | {robot} | {fmt(a)} | {mean(a):.2f} | " + " | ".join(cells) + " |")
    print(
        "\n| mode | s m | seeds | site landmarks after each robot, per seed | site landmark "
        "RMSE m | all at once, information: landmarks | RMSE m | covariance intersection: "
        "landmarks | RMSE m | each robot alone: landmark RMSE m, mean |"
    )
    print("|---|---:|---|---|---|---|---|---|---|---|")
    for mode in modes:
        rs = runs[mode]
        alone_err = mean([mean(r["alone_error_m"]) for r in rs])
        for key in have[mode]:
            seq = [r["sequence"][key] for r in rs]
            info = [r["together"][f"{key} info"] for r in rs]
            ci = [r["together"][f"{key} ci"] for r in rs]
            print(
                f"| {mode} | {key} | {fmt([r['seed'] for r in rs], '{}')} | "
                f"{'; '.join(fmt(q['landmarks'], '{}') for q in seq)} | "
                f"{fmt([q['error_m'] for q in seq])} | "
                f"{fmt([q['landmarks'] for q in info], '{}')} | "
                f"{fmt([q['error_m'] for q in info])} | "
                f"{fmt([q['landmarks'] for q in ci], '{}')} | "
                f"{fmt([q['error_m'] for q in ci])} | {alone_err:.2f} |"
            )
    if "known" in modes:
        print("\nAll at once, known association: landmarks no less certain than the best robot's")
        for key in have["known"]:
            for name in ("info", "ci"):
                entries = [(r["seed"], r["together"][f"{key} {name}"]) for r in runs["known"]]
                print(
                    f"  s = {key} m, {name}: "
                    + "; ".join(
                        f"seed {seed}: {e['no_less_certain']} of {e['landmarks']} (det ratio "
                        f"median {e['det_ratio_median']:.3g}, max {e['det_ratio_max']:.3g})"
                        for seed, e in entries
                    )
                )
    # The acceptance lines.
    later = range(1, len(robots))
    if "known" not in modes or len(robots) < 2:
        return
    for key in have["known"]:
        alone_known = mean([summary["known", "alone", k] for k in later])
        site_known = mean([summary["known", key, k] for k in later])
        print(
            f"\ns = {key} m: known, robots {robots[1:]}: mean ATE at the site {site_known:.3f} m, "
            f"alone {alone_known:.3f} m, ratio {site_known / alone_known:.3f} (target <= 0.8)"
        )
        if "unknown" in modes:
            for k in later:
                known_alone = summary["known", "alone", k]
                bound = max(1.5 * known_alone, known_alone + 0.3)
                # Unknown association has no consider term: its runs hand the mixture.
                got = summary.get(("unknown", key, k), summary.get(("unknown", key.split()[0], k)))
                if got is None:
                    continue
                print(
                    f"  unknown, robot {robots[k]} at the site: {got:.3f} m, bound {bound:.3f} m "
                    f"({'met' if got <= bound else 'not met'})"
                )


def joined(paths: list[Path]) -> tuple[list[dict], list[str]]:
    """The chains of several --json files, one per mode and seed with every merge variant
    that any file has for it; and every variant's key (`report` leaves out of a mode's rows
    the variants that some of its chains lack)."""
    chains: dict[tuple[str, int], dict] = {}
    for path in paths:
        for r in json.loads(path.read_text()):
            key = (r["mode"], r["seed"])
            if key not in chains:
                chains[key] = r
            else:
                chains[key]["sequence"].update(r["sequence"])
                chains[key]["together"].update(r["together"])
    results = list(chains.values())
    keys = set().union(*(set(r["sequence"]) for r in results))

    def order(key: str) -> tuple[float, int]:
        s, _, how = key.partition(" ")
        return float(s), LANDMARK_COVS.index(how or "mixture")

    return results, sorted(keys, key=order)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--particles", type=int, default=100)
    parser.add_argument("--robots", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    parser.add_argument("--association", nargs="+", default=["known", "unknown"],
                        choices=("known", "unknown"))  # fmt: skip
    parser.add_argument("--dataset", type=Path, default=DATASET)
    parser.add_argument("--max-time-s", type=float, default=None)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument(
        "--run-error-m",
        type=float,
        nargs="+",
        default=[0.0],
        help="MergeConfig.run_error_m values to compare",
    )
    parser.add_argument(
        "--landmark-cov",
        nargs="+",
        default=["lost"],
        choices=LANDMARK_COVS,
        help="how the runs hand their landmark covariances to the site (known association; "
        "fastslam.core.consider.site_covs): the mixture, or with the map's inherited error of "
        "the landmarks the run placed by the share rule lost / whole / max, or of every "
        "landmark it saw (sighted-)",
    )
    parser.add_argument("--json", type=Path, default=None, help="write every number here")
    parser.add_argument(
        "--tables",
        type=Path,
        nargs="+",
        default=None,
        help="run nothing: the tables of earlier runs' --json files, joined by mode and seed",
    )
    parser.add_argument(
        "--quick", action="store_true", help="the excerpt: robot 1 twice, 60 s, 10 particles"
    )
    args = parser.parse_args()
    if args.tables:
        results, keys = joined(args.tables)
        report(results, results[0]["robots"], keys)
        return
    if args.quick:
        args.dataset, args.robots, args.max_time_s = EXCERPT, [1, 1], 60.0
        args.particles, args.seeds = 10, 1
    jobs = [
        (
            str(args.dataset),
            args.robots,
            mode,
            seed,
            args.particles,
            args.max_time_s,
            args.run_error_m,
            args.landmark_cov,
        )
        for seed in range(args.first_seed, args.first_seed + args.seeds)
        for mode in args.association
    ]
    results = []
    with ProcessPoolExecutor(max_workers=max(1, min(args.workers, len(jobs)))) as pool:
        futures = [pool.submit(chain, *job) for job in jobs]
        for future in as_completed(futures):
            r = future.result()
            results.append(r)
            seq = "; ".join(
                f"s = {k}: {fmt(q['ate_m'])} ({q['landmarks'][-1]} landmarks)"
                for k, q in r["sequence"].items()
            )
            print(
                f"{r['mode']} seed {r['seed']}: alone {fmt(r['alone_ate_m'])}; at the site "
                f"{seq}; {r['wall_s']:.0f} s",
                flush=True,
            )
            if args.json is not None:
                args.json.write_text(json.dumps(results, indent=1))
    keys = [variant_key(s, h) for s in args.run_error_m for h in args.landmark_cov]
    keys += [str(s) for s in args.run_error_m if str(s) not in keys]  # unknown: the mixture
    report(results, args.robots, keys)


if __name__ == "__main__":
    main()
