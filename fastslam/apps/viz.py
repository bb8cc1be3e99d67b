"""Rerun views of a run: `--rerun spawn | save:PATH | connect[:URL] | serve`.

Rerun is imported only when a view is asked for (the wheel is large and slow to import). One
recording per run; processes that pass the same recording id merge into one recording.

Entities (2-D, metres):
- `world/truth/landmarks` (static), `world/truth/trajectory`, `world/truth/pose`;
- `world/estimate/trajectory`, `world/estimate/pose`, `world/particles` (coloured by weight);
- `world/map/landmarks` and `world/map/ellipses` (2-sigma covariance ellipses);
- `world/observations` (rays from the estimated pose to each observation);
- `metrics/ate_m` (position error over time).
Timelines: `step` (frame sequence number) and `sim_time` (the frame's time).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

ELLIPSE_POINTS = 24
# A trajectory is a growing polyline: logging it whole every frame would cost O(T^2). The
# pose is logged every frame, the polyline every TRAJECTORY_EVERY frames and at the end.
TRAJECTORY_EVERY = 200


@dataclass(frozen=True)
class RerunTarget:
    """Where a recording goes: mode `spawn`, `save` (path), `connect` (url or None), `serve`."""

    mode: str
    arg: str | None = None

    @staticmethod
    def parse(spec: str) -> RerunTarget:
        mode, _, arg = spec.partition(":")
        if mode == "save" and arg:
            return RerunTarget("save", arg)
        if mode in ("spawn", "serve") and not arg:
            return RerunTarget(mode)
        if mode == "connect":
            return RerunTarget("connect", arg or None)
        raise ValueError(f"--rerun must be spawn, save:PATH, connect[:URL] or serve, got {spec!r}")


def observation_rays(pose: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Segments `(Z, 2, 2)` from `pose (3,)` to where each range-bearing observation `z (Z, 2)`
    puts its landmark."""
    ends = pose[None, :2] + z[:, :1] * np.stack(
        [np.cos(pose[2] + z[:, 1]), np.sin(pose[2] + z[:, 1])], axis=-1
    )
    return np.stack([np.repeat(pose[None, :2], len(z), axis=0), ends], axis=1)


def _log_rays(rr, stream, entity: str, pose: np.ndarray, z: np.ndarray) -> None:
    """The frame's observation rays, or a clear (no rays) on a frame without observations."""
    if len(z):
        stream.log(entity, rr.LineStrips2D(observation_rays(pose, z), colors=[250, 160, 30]))
    else:
        stream.log(entity, rr.Clear(recursive=False))


def ellipse_strips(means: np.ndarray, covs: np.ndarray, sigma: float = 2.0) -> np.ndarray:
    """`(M, K, 2)` closed polylines of the `sigma` ellipses of `means (M, 2)`, `covs (M, 2, 2)`
    (Rerun's Ellipses2D is axis-aligned only, so rotated ellipses are drawn as line strips)."""
    angles = np.linspace(0.0, 2.0 * np.pi, ELLIPSE_POINTS)
    circle = np.stack([np.cos(angles), np.sin(angles)], axis=-1)  # (K, 2)
    vals, vecs = np.linalg.eigh(0.5 * (covs + np.swapaxes(covs, 1, 2)))
    axes = vecs * np.sqrt(np.clip(vals, 0.0, None))[:, None, :]  # columns scaled
    return means[:, None, :] + sigma * np.einsum("mij,kj->mki", axes, circle)


def weight_colours(weights: np.ndarray) -> np.ndarray:
    """`(P, 3)` uint8: dark blue for the lightest particle to yellow for the heaviest."""
    w = np.asarray(weights, dtype=float)
    span = w.max() - w.min()
    t = (w - w.min()) / span if span > 0 else np.full_like(w, 0.5)
    low, high = np.array([40, 40, 160]), np.array([250, 220, 40])
    return (low + t[:, None] * (high - low)).astype(np.uint8)


class Viewer:
    """Logs a run to one Rerun recording (see the module docstring)."""

    def __init__(self, target: RerunTarget, app_id: str = "fastslam", recording_id=None):
        import rerun as rr

        self.rr = rr
        self.stream = rr.RecordingStream(app_id, recording_id=recording_id)
        if target.mode == "save":
            self.stream.save(target.arg)
        elif target.mode == "spawn":
            self.stream.spawn()
        elif target.mode == "connect":
            self.stream.connect_grpc(target.arg) if target.arg else self.stream.connect_grpc()
        else:
            self.stream.serve_grpc()
        self._estimate: list[np.ndarray] = []
        self._truth: list[np.ndarray] = []

    def static(self, truth_landmarks: np.ndarray) -> None:
        rr = self.rr
        if len(truth_landmarks):
            self.stream.log(
                "world/truth/landmarks",
                rr.Points2D(truth_landmarks, colors=[120, 120, 120], radii=0.4),
                static=True,
            )

    def frame(self, seq, t_s, particles, weights, mean, truth_pose, z, landmarks=None):
        """One frame: `particles (P, 3)`, `weights (P,)`, the mean pose `(3,)`, the true pose
        `(3,)` (NaN where unknown), observations `z (Z, 2)`, the map (MapEstimate) if new."""
        rr, s = self.rr, self.stream
        s.set_time("step", sequence=int(seq))
        s.set_time("sim_time", duration=float(t_s))
        self._estimate.append(mean[:2].copy())
        s.log(
            "world/particles",
            rr.Points2D(particles[:, :2], colors=weight_colours(weights), radii=0.15),
        )
        s.log("world/estimate/pose", rr.Points2D(mean[None, :2], colors=[230, 60, 60], radii=0.5))
        if len(self._estimate) % TRAJECTORY_EVERY == 1:
            self._trajectories()
        if np.all(np.isfinite(truth_pose)):
            self._truth.append(truth_pose[:2].copy())
            s.log(
                "world/truth/pose",
                rr.Points2D(truth_pose[None, :2], colors=[60, 200, 60], radii=0.5),
            )
            s.log("metrics/ate_m", rr.Scalars(float(np.hypot(*(mean[:2] - truth_pose[:2])))))
        _log_rays(rr, s, "world/observations", mean, z)
        if landmarks is not None and len(landmarks.ids):
            s.log(
                "world/map/landmarks",
                rr.Points2D(
                    landmarks.means,
                    colors=[60, 120, 250],
                    radii=0.3,
                    labels=[str(i) for i in landmarks.ids],
                ),
            )
            s.log(
                "world/map/ellipses",
                rr.LineStrips2D(
                    ellipse_strips(landmarks.means, landmarks.covs), colors=[60, 120, 250]
                ),
            )

    def _trajectories(self) -> None:
        rr, s = self.rr, self.stream
        s.log(
            "world/estimate/trajectory",
            rr.LineStrips2D([np.array(self._estimate)], colors=[230, 60, 60]),
        )
        if self._truth:
            s.log(
                "world/truth/trajectory",
                rr.LineStrips2D([np.array(self._truth)], colors=[60, 200, 60]),
            )

    def close(self) -> None:
        if self._estimate:
            self._trajectories()
        self.stream.flush()
        self.stream.disconnect()


class BackgroundLog:
    """Rerun logging off the hot path: callers enqueue (never block; a full queue drops the item
    and counts it), one thread logs. For the services (tracker, mapper, robot)."""

    def __init__(self, target: RerunTarget, recording_id: str, app_id: str = "fastslam"):
        import queue
        import threading

        self.viewer = Viewer(target, app_id, recording_id)
        self.rr = self.viewer.rr
        self.stream = self.viewer.stream
        self.dropped = 0
        self._queue: queue.Queue = queue.Queue(maxsize=256)
        self._thread = threading.Thread(target=self._run, name="rerun-log", daemon=True)
        self._thread.start()

    def put(self, fn, *args) -> None:
        import queue

        try:
            self._queue.put_nowait((fn, args))
        except queue.Full:
            self.dropped += 1

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            fn, args = item
            fn(self, *args)

    def close(self) -> None:
        self._queue.put(None)
        self._thread.join(timeout=10.0)
        self.viewer.close()
        if self.dropped:
            logging.getLogger("fastslam.apps.viz").warning(
                "rerun: %d log items dropped (the logging thread fell behind)", self.dropped
            )


def _at(log: BackgroundLog, seq: int, t_s: float | None) -> None:
    log.stream.set_time("step", sequence=int(seq))
    if t_s is not None:
        log.stream.set_time("sim_time", duration=float(t_s))


class Series:
    """Per-frame values of a few entities, sent as columns (`rr.send_columns`) in batches: one
    call per entity per batch rather than one per frame and entity, so a live view costs the
    process that logs it little (docs/benchmarks.md). Kinds: `scalar` (a float), `text`,
    `point` (an `(2,)` position, drawn in `colour`), `rays` (segments `(Z, 2, 2)`) and
    `cloud` (particles: positions `(P, 2)` and weights `(P,)`, coloured by weight)."""

    def __init__(self) -> None:
        self._rows: dict[str, tuple[str, list | None, list, list, list]] = {}

    def add(self, entity: str, kind: str, seq: int, t_s: float, value, colour=None) -> None:
        if entity not in self._rows:
            self._rows[entity] = (kind, colour, [], [], [])
        _, _, seqs, times, values = self._rows[entity]
        seqs.append(int(seq))
        times.append(float(t_s))
        values.append(value)

    def take(self) -> dict:
        """The rows added since the last take (for `send_series`), and forget them."""
        rows, self._rows = self._rows, {}
        return rows


def send_series(log: BackgroundLog, rows: dict) -> None:
    """Log a `Series.take()` batch, each entity as columns on the `step` and `sim_time`
    timelines."""
    rr = log.rr
    for entity, (kind, colour, seqs, times, values) in rows.items():
        n = len(seqs)
        if kind == "scalar":
            cols = rr.Scalars.columns(scalars=np.asarray(values, dtype=float))
        elif kind == "text":
            cols = rr.TextLog.columns(text=values)
        elif kind == "point":
            cols = rr.Points2D.columns(
                positions=np.asarray(values, dtype=float).reshape(n, 2),
                colors=np.tile(colour, (n, 1)),
                radii=np.full(n, 0.5),
            )
        elif kind == "cloud":
            cols = rr.Points2D.columns(
                positions=np.concatenate([xy for xy, _ in values]),
                colors=np.concatenate([weight_colours(w) for _, w in values]),
                radii=np.full(sum(len(w) for _, w in values), 0.15),
            ).partition([len(w) for _, w in values])
        elif kind == "rays":
            strips = [segment for frame in values for segment in frame]
            cols = rr.LineStrips2D.columns(
                strips=strips, colors=np.tile([250, 160, 30], (len(strips), 1))
            ).partition([len(frame) for frame in values])
        else:
            raise ValueError(f"unknown series kind {kind!r}")
        log.stream.send_columns(
            entity,
            indexes=[
                rr.TimeColumn("step", sequence=seqs),
                rr.TimeColumn("sim_time", duration=times),
            ],
            columns=cols,
        )


def log_robot_run(log: BackgroundLog, robot, result) -> None:
    """Robot, at the end of its run: the true landmarks, and the true and used trajectories
    (every TRAJECTORY_EVERY frames and the last, on the step timeline)."""
    rr, s = log.rr, log.stream
    truth = result.recording.truth_poses
    if len(truth):
        s.log(
            f"robots/{robot}/truth/landmarks",
            rr.Points2D(result.recording.truth_landmarks, colors=[120, 120, 120], radii=0.4),
            static=True,
        )
    frames = result.recording.frames
    for i, frame in enumerate(frames):
        if i % TRAJECTORY_EVERY and i != len(frames) - 1:
            continue
        _at(log, frame.seq, frame.t_s)
        known = truth[: i + 1, :2][np.isfinite(truth[: i + 1, 0])]
        s.log(
            f"robots/{robot}/trajectory",
            rr.LineStrips2D([result.poses[: i + 1, :2]], colors=[230, 60, 60]),
        )
        s.log(f"robots/{robot}/truth/trajectory", rr.LineStrips2D([known], colors=[60, 200, 60]))


def log_map(log: BackgroundLog, robot, seq, t_s, landmarks) -> None:
    """Mapper: the map after a step record (means and 2-sigma ellipses)."""
    rr = log.rr
    _at(log, seq, t_s)
    if len(landmarks.ids):
        log.stream.log(
            f"robots/{robot}/map/landmarks",
            rr.Points2D(
                landmarks.means,
                colors=[60, 120, 250],
                radii=0.3,
                labels=[str(i) for i in landmarks.ids],
            ),
        )
        log.stream.log(
            f"robots/{robot}/map/ellipses",
            rr.LineStrips2D(ellipse_strips(landmarks.means, landmarks.covs), colors=[60, 120, 250]),
        )


def log_site(log: BackgroundLog, site: str, seq: int, site_map) -> None:
    """Mapper: a site's map (fastslam.core.site.SiteMap) as a session starts from it (`seq`
    0) or after a merge (`seq`: the run's last record), beside the sessions' maps, in the
    same frame; grey-green, labelled with the landmarks' ids."""
    rr = log.rr
    _at(log, seq, None)
    entity = f"sites/{site}/map"
    if len(site_map.ids) == 0:
        log.stream.log(entity, rr.Clear(recursive=True))
        return
    colour = [120, 170, 120]
    labels = [str(i) for i in site_map.ids]
    log.stream.log(
        f"{entity}/landmarks",
        rr.Points2D(site_map.means, colors=colour, radii=0.35, labels=labels),
    )
    log.stream.log(
        f"{entity}/ellipses",
        rr.LineStrips2D(ellipse_strips(site_map.means, site_map.covs), colors=colour),
    )
    log.stream.log(f"{entity}/version", rr.TextLog(f"version {site_map.version}"))


def energy_series(robot, latency_rows: list[dict]) -> dict:
    """A robot's energy as Rerun time series (docs/energy.md), for `send_series`: per frame
    its energy (mJ) and each part's, the mean power over the frame (W), and the energy so far
    (J). `latency_rows`: latency.csv's rows with their energy columns."""
    series, total = Series(), 0.0
    p = f"robots/{robot}/metrics"
    for row in latency_rows:
        seq, t_s, energy = row["seq"], row["t_s"], row["energy_j"]
        total += energy
        series.add(f"{p}/energy_mj", "scalar", seq, t_s, 1e3 * energy)
        for part in ("compute", "radio", "idle"):
            series.add(f"{p}/energy_{part}_mj", "scalar", seq, t_s, 1e3 * row[f"energy_{part}_j"])
        if row.get("wall_s", 0) > 0:
            series.add(f"{p}/power_w", "scalar", seq, t_s, energy / row["wall_s"])
        series.add(f"{p}/energy_total_j", "scalar", seq, t_s, total)
    return series.take()
