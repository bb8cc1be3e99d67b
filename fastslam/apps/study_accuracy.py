"""The study's experiment f, accuracy bought in the cloud: for each deadline D and one-way delay
d, the largest particle count that the robot meets onboard (its computer `cpu_factor` times
slower than this machine) and the largest that the cloud meets, and the ATE those particle
counts give over whole runs (the paper's central claim: offloading lets a robot run more
particles, for better poses and maps), and the consistency they buy: how long the particles'
own covariance (the mixture, the consider term off) stays honest (docs/accuracy.md,
"Consistency of the pose covariance").

A particle count meets D when the observation steps' pose latency p95 is at most D (at most 5 %
of them miss): onboard, the robot's own step; in the cloud, the pose's round trip through a
real cloud (2 workers) over the emulated link with delay d each way, lock-step. The ATE does not
depend on where the filter ran (the cloud equals onboard exactly, tests/test_cloud_equivalence),
so it is measured offline: example_webmap's two loops over `accuracy_seeds` seeds (simulation
and filter seed s) and MRCLAM Dataset 6's five robots (filter seed 0), known association.
"""

from __future__ import annotations

import logging
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from fastslam.net.link import LinkConfig

log = logging.getLogger("fastslam.apps.study")


def largest_meeting(p95_by_particles: dict[int, float], deadline_ms: float) -> int | None:
    """The largest particle count whose p95 is within the deadline (None: none is)."""
    met = [p for p, v in p95_by_particles.items() if v <= deadline_ms]
    return max(met) if met else None


def _webmap_run(particles: int, seed: int, max_time_s: float | None):
    """(ATE m, the frames' times `(T,)`, their pose NEES `(T,)`) of one seeded run."""
    from fastslam.apps.demo import default_scenario
    from fastslam.core.config import FilterConfig
    from fastslam.evaluation.metrics import pose_nees
    from fastslam.evaluation.runner import evaluate, run_filter
    from fastslam.sources.scenario import load_scenario
    from fastslam.sources.simulator import simulate

    rec = simulate(load_scenario(default_scenario()), seed, max_time_s=max_time_s)
    cfg = FilterConfig(particles=particles, seed=seed, consider_map_error=False)
    result = run_filter(rec, cfg, progress=False, innovations=False)
    nees = pose_nees(result.poses, result.pose_covs, rec.truth_poses)
    return float(evaluate(result)["ate_rmse_m"]), result.t_s, nees


def _mrclam_run(particles: int, path: str, robot: int, max_time_s: float | None):
    """(ATE m, the fraction of frames inside the 95 % region) of one robot's run."""
    from fastslam.core.config import FilterConfig
    from fastslam.core.frames import truncate
    from fastslam.evaluation.runner import evaluate, run_filter
    from fastslam.sources.mrclam import load_mrclam

    rec = load_mrclam(Path(path), robot)
    if max_time_s is not None:
        rec = truncate(rec, max_time_s)
    cfg = FilterConfig(particles=particles, seed=0, consider_map_error=False)
    metrics = evaluate(run_filter(rec, cfg, progress=False, innovations=False))
    return float(metrics["ate_rmse_m"]), float(metrics["pose_in_95"])


@dataclass(frozen=True)
class Bought:
    """What a particle count gives: example_webmap's mean ATE over the seeds, its consistency
    horizon (s; `consistency_horizon` of the seeds' average NEES) and its fraction of frames
    inside the 95 % region; MRCLAM's mean ATE and fraction inside over the robots."""

    webmap_ate_m: float
    webmap_horizon_s: float
    webmap_in_95: float
    mrclam_ate_m: float
    mrclam_in_95: float


def _bought(web: list, mr: list) -> Bought:
    from fastslam.evaluation.metrics import chi2_inside, consistency_horizon

    nees = np.array([n for _, _, n in web])
    horizon_s, _ = consistency_horizon(web[0][1], nees)
    return Bought(
        float(np.mean([a for a, _, _ in web])),
        horizon_s,
        float(np.mean(chi2_inside(nees, 3))),
        float(np.mean([a for a, _ in mr])),
        float(np.mean([f for _, f in mr])),
    )


def ate_by_particles(cfg, particles: set[int], mrclam: tuple[Path, tuple[int, ...]]) -> dict:
    """{P: Bought} over the seeds and robots, two processes at a time (the runs are
    independent and do not time anything)."""
    webmap_s = cfg.run_s if cfg.quick else None
    mrclam_s = cfg.mrclam_s if cfg.quick else None
    path, robots = mrclam
    with ProcessPoolExecutor(max_workers=2) as pool:
        jobs = {
            p: (
                [pool.submit(_webmap_run, p, s, webmap_s) for s in range(cfg.accuracy_seeds)],
                [pool.submit(_mrclam_run, p, str(path), r, mrclam_s) for r in robots],
            )
            for p in sorted(particles)
        }
        return {
            p: _bought([f.result() for f in web], [f.result() for f in mr])
            for p, (web, mr) in jobs.items()
        }


def deadline_counts(cfg, out: Path, viz=None, clouds=None) -> tuple[list[dict], list[tuple]]:
    """f's first half: the observation steps' pose latency p95 per particle count (onboard;
    the cloud per delay), and per deadline and delay the largest counts that meet it.
    Returns (latency rows, [(deadline, delay, onboard count or None, cloud count or None)]).
    `clouds`: the study's fastslam.apps.study_common.CloudPool (else this experiment's own)."""
    from fastslam.apps.study_common import pool_of

    with pool_of(clouds, out, cfg.seed) as pool:
        return _deadline_counts(cfg, viz, pool)


def _deadline_counts(cfg, viz, clouds) -> tuple[list[dict], list[tuple]]:
    from fastslam.apps.study_common import drive, webmap

    rec = webmap(cfg, cfg.accuracy_run_s)
    onboard: dict[int, float] = {}
    cloud: dict[float, dict[int, float]] = {d: {} for d in cfg.accuracy_delays_ms}
    latency_rows = []
    for p in cfg.accuracy_particles:
        on = drive(rec, "onboard", None, cfg, p, realtime_factor=0, name=f"f_p{p}_onboard", viz=viz)
        onboard[p] = on["obs_latency_p95_ms"]
        row = {"particles": p, "onboard_obs_p95_ms": onboard[p]}
        sc = clouds.get(p, 2)
        for d in cfg.accuracy_delays_ms:
            link = LinkConfig(delay_ms=d) if d > 0 else None
            m = drive(
                rec, "cloud", sc.endpoint, cfg, p, link, realtime_factor=0,
                name=f"f_p{p}_d{d:g}ms", viz=viz,
            )  # fmt: skip
            cloud[d][p] = m["obs_latency_p95_ms"]
            row[f"cloud_obs_p95_ms_d{d:g}"] = cloud[d][p]
        latency_rows.append(row)
        log.info("f: P=%d %s", p, row)
    choices = [
        (deadline, d, largest_meeting(onboard, deadline), largest_meeting(cloud[d], deadline))
        for deadline in cfg.accuracy_deadlines_ms
        for d in cfg.accuracy_delays_ms
    ]
    return latency_rows, choices


def exp_accuracy(cfg, out: Path, viz=None, clouds=None) -> tuple[list[dict], list[dict]]:
    """f. The latencies per particle count and the counts each deadline and delay meets
    (`deadline_counts`), then the ATE those counts give. Returns (latency rows, table rows)."""
    from fastslam.apps.study_common import mrclam_path

    latency_rows, choices = deadline_counts(cfg, out, viz, clouds)
    needed = {p for _, _, a, b in choices for p in (a, b) if p is not None}
    ate = ate_by_particles(cfg, needed, mrclam_path(cfg))
    table = []
    for deadline, d, on_p, cl_p in choices:

        def pick(p, name):
            return getattr(ate[p], name) if p is not None else "-"

        row = {
            "deadline_ms": deadline,
            "delay_ms": d,
            "onboard_particles": on_p if on_p is not None else "-",
            "cloud_particles": cl_p if cl_p is not None else "-",
        }
        for name in (f.name for f in fields(Bought)):
            row[f"onboard_{name}"] = pick(on_p, name)
            row[f"cloud_{name}"] = pick(cl_p, name)
        table.append(row)
    return latency_rows, table
