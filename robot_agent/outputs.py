"""What a robot's run leaves: the run (RobotRun), per-frame latency rows (latency.csv) and
their summary in the metrics, written as `fastslam run` writes its outputs."""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fastslam.core.config import FilterConfig
from fastslam.evaluation.energy import (
    ENERGY_COLUMNS,
    FrameUsage,
    PowerProfile,
    account,
    energy_columns,
    energy_summary,
    frame_spans_s,
    per_frame_bytes,
    run_spans_s,
)
from fastslam.evaluation.runner import RunResult, write_outputs
from robot_agent.decider import Decider
from robot_agent.link import CloudLink
from robot_agent.live_view import decision_for

LATENCY_COLUMNS = (
    "seq",
    "t_s",
    "observations",
    "sent_s",
    "received_s",
    "latency_s",
    "compute_s",
    "workers_s",
    "map_wait_s",
    "transport_s",
    "map_seq",
    "map_lag",
    "resends",
    "decision",
    "used_latency_s",
    "deadline_miss",
)


@dataclass
class RobotRun:
    """What the robot saw: the run (same shape as `fastslam run`'s), per-frame latency rows,
    the metrics written, and counters."""

    result: RunResult
    latency: list[dict]
    metrics: dict
    counters: dict[str, int]


def latency_summary(rows: list[dict]) -> dict:
    """Over the frames this process sent (not those of a resumed session's earlier run)."""
    rows = [r for r in rows if np.isfinite(r["latency_s"])]
    obs = np.array([r["latency_s"] for r in rows if r["observations"]]) * 1e3
    every = np.array([r["latency_s"] for r in rows]) * 1e3
    pct = lambda v, q: float(np.percentile(v, q)) if v.size else float("nan")  # noqa: E731
    return {
        "latency_p50_ms": pct(every, 50),
        "latency_p95_ms": pct(every, 95),
        "obs_latency_p50_ms": pct(obs, 50),
        "obs_latency_p95_ms": pct(obs, 95),
    }


def cloud_energy(
    profile: PowerProfile, link: CloudLink, frames, factor: float
) -> tuple[dict[int, dict], dict]:
    """The energy of the frames this process ran through the cloud (docs/energy.md): per
    frame its latency.csv columns (by seq), and the metrics' totals. A frame lasts from its
    start to the next one's (the last: to the end of the stream loop, at least a frame
    period, `run_spans_s`); its CPU is the process's over that span times `factor`; its
    bytes, those the radio sent and took in during the span (the last frame's: also those
    after it, the poses still to come and the frames kept back)."""
    seqs = [f.seq for f in frames if f.seq in link.started]
    end_s, end_cpu_s = link.loop_end
    starts = [link.started[s] for s in seqs]
    spans = run_spans_s(starts, end_s)
    cpu = frame_spans_s([link.started_cpu[s] for s in seqs], end_cpu_s)
    up = per_frame_bytes(starts, link.sent_bytes)
    down = per_frame_bytes(starts, link.received_bytes)
    usages = [
        FrameUsage(w, factor * c, u, d) for w, c, u, d in zip(spans, cpu, up, down, strict=True)
    ]
    energies = account(profile, usages)
    columns = {s: energy_columns(u, e) for s, u, e in zip(seqs, usages, energies, strict=True)}
    return columns, energy_summary(profile, energies, math.fsum(spans))


def onboard_energy(profile: PowerProfile, rows: list[dict], end_s: float) -> dict:
    """An onboard run's energy: no radio; each frame from its start (`sent_s`) to the next's
    (`run_spans_s`), its CPU the process's over it (`robot_cpu_s`). Adds the energy columns
    to `rows`; the totals."""
    spans = run_spans_s([r["sent_s"] for r in rows], end_s)
    usages = [FrameUsage(w, r["robot_cpu_s"]) for w, r in zip(spans, rows, strict=True)]
    energies = account(profile, usages, radio=False)
    for row, u, e in zip(rows, usages, energies, strict=True):
        row.update(energy_columns(u, e))
    return energy_summary(profile, energies, math.fsum(spans), radio=False)


def finish(
    recording,
    cfg: FilterConfig,
    link: CloudLink,
    landmarks,
    wall_s,
    out_dir,
    counters,
    deadline_s: float | None = None,
    decider: Decider | None = None,
    profile: PowerProfile | None = None,
    cpu_factor: float = 1.0,
    site: dict | None = None,
):
    """The run's outputs; with `profile`, its energy too; `site`: the site's metrics (the
    versions the run started from and merged into)."""
    frames = recording.frames
    if decider is None:
        used = {
            f.seq: (
                link.poses[f.seq].mean,
                link.poses[f.seq].cov,
                "cloud" if f.seq in link.sent else "resumed",
                link.poses[f.seq].received_s,
            )
            for f in frames
        }
    else:
        used = decider.used
    poses = np.array([used[f.seq][0] for f in frames]).reshape(-1, 3)
    covs = np.array([used[f.seq][1] for f in frames]).reshape(-1, 3, 3)
    t_s = np.array([f.t_s for f in frames])
    resamples = sum(link.poses[f.seq].resampled for f in frames)
    result = RunResult(recording, cfg, t_s, poses, covs, landmarks, resamples, wall_s)
    rows = []
    records: list[int] = []  # frames with observations so far: the tracker's step records
    for f in frames:
        pr = link.poses[f.seq]
        # How many records before this frame its map did not include (0: the newest map).
        lag = sum(1 for s in records[-64:] if s > pr.map_seq) if f.z.shape[0] else 0
        if f.z.shape[0]:
            records.append(f.seq)
        sent = link.sent.get(f.seq, np.nan)  # none: resumed, taken before this process ran
        began = link.started.get(f.seq, sent)  # a kept-back frame began before it was sent
        latency = pr.received_s - sent
        rows.append(
            {
                "seq": f.seq,
                "t_s": f.t_s,
                "observations": f.z.shape[0],
                "sent_s": sent,
                "received_s": pr.received_s,
                "latency_s": latency,
                "compute_s": pr.tracker_s,
                "workers_s": pr.workers_s,
                "map_wait_s": pr.map_wait_s,
                "transport_s": max(latency - pr.tracker_s, 0.0),
                "map_seq": pr.map_seq,
                "map_lag": lag,
                "decision": decision_for(used[f.seq][2], used[f.seq][3] - began, deadline_s),
                "used_latency_s": used[f.seq][3] - began,
                "deadline_miss": int(deadline_s is not None and latency > deadline_s),
                "resends": link.resends.get(f.seq, 0),
            }
        )
    energy = {}
    if profile is not None:
        columns, energy = cloud_energy(profile, link, frames, cpu_factor)
        for row in rows:
            row.update(columns.get(row["seq"], dict.fromkeys(ENERGY_COLUMNS, np.nan)))
    extra = {
        "mode": "cloud",
        "robot_id": link.robot_id,
        "robot_cpu_s": counters.snapshot().get("cpu_us", 0) / 1e6,
        "policy": "cloud" if decider is None else decider.name,
        "deadline_ms": None if deadline_s is None else deadline_s * 1e3,
        "deadline_misses": sum(r["deadline_miss"] for r in rows),
        # Frames whose estimate, wherever it came from, was used after the deadline.
        "used_deadline_misses": None
        if deadline_s is None
        else sum(r["used_latency_s"] > deadline_s for r in rows),
        "onboard_frames": sum(r["decision"] == "onboard" for r in rows),
        **latency_summary(rows),
        **{f"count_{k}": v for k, v in counters.snapshot().items()},
        **({} if decider is None else decider.summary()),
        **energy,
        **(site or {}),
    }
    metrics = extra
    if out_dir is not None:
        metrics = write_outputs(out_dir, result, extra)
        write_latency_csv(Path(out_dir) / "latency.csv", rows)
    return RobotRun(result, rows, metrics, counters.snapshot())


def write_latency_csv(path: Path, rows: list[dict]) -> None:
    """latency.csv: LATENCY_COLUMNS, and the energy columns when the run counted energy."""
    path.parent.mkdir(parents=True, exist_ok=True)
    columns = LATENCY_COLUMNS
    if rows and "energy_j" in rows[0]:
        columns = (*LATENCY_COLUMNS, *ENERGY_COLUMNS)
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _cell(k, v) for k, v in row.items()})


def _cell(key: str, value):
    """Seconds to the microsecond; energies (and the frame's energy inputs) to 9 digits."""
    if not isinstance(value, float):
        return value
    return f"{value:.9g}" if key in ENERGY_COLUMNS else f"{value:.6f}"
