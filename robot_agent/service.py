"""The robot: streams its frames to the cloud, collects the poses, and writes the same files
as `fastslam run` (plus latency.csv) for the run it drove.

It says hello with its own description (motion and sensor model, noise, initial pose), so the
cloud needs no copy of its configuration. Frames go out at the sensor's pace scaled by the
real-time factor (0: lock-step, each frame once the previous pose is back). A frame whose
pose does not come back within the resend timeout (`resend_s`, or the measured round trip
when the cloud is slower) is sent again (the tracker ignores repeats and re-publishes their
pose, and keeps the frames after a gap until the lost one comes), so a lost message delays a
step but never loses one. While the oldest frame's pose does not come the resends back off
(doubling, up to 8 x), and after two unanswered rounds the robot asks the tracker, off its
own thread, where it has the session (a hello that resumes): a tracker that restarted from
its journal answers with the frame it takes next, one that lost the session starts it again
from frame 0, and the robot sends from there. Either way
the run ends with every pose, the same as without the fault.
"""

from __future__ import annotations

import itertools
import logging
import math
import threading
import time
from pathlib import Path

import numpy as np

from fastslam.core.config import FilterConfig
from fastslam.core.consider import applies
from fastslam.core.estimate import state_map
from fastslam.core.frames import Recording
from fastslam.core.state import PriorMap
from fastslam.core.warmup import warm_up
from fastslam.evaluation.energy import PowerProfile
from fastslam.evaluation.runner import RunResult, write_outputs
from fastslam.net import keys, wire
from fastslam.net.link import LinkConfig
from fastslam.net.transport import Counters, open_client
from fastslam.sources.prior import read_prior_map
from robot_agent.deadline import Fallback
from robot_agent.decider import Decider
from robot_agent.energy_policy import EnergyDecider
from robot_agent.link import CloudLink, NetLink
from robot_agent.live_view import LiveView
from robot_agent.maps import fetch_map, merge_into_site, refresh_map, sighted_error
from robot_agent.onboard import OnboardFilter
from robot_agent.outputs import (
    RobotRun,
    finish,
    latency_summary,
    onboard_energy,
    write_latency_csv,
)
from robot_agent.resume import resume_from
from robot_agent.session import SessionRefused, frame_rate_hz, hello_until_welcome
from robot_agent.stream import stream

log = logging.getLogger("robot_agent")


def run(
    recording: Recording,
    robot_id: str = "robot1",
    connect: str = "tcp/127.0.0.1:7447",
    realtime_factor: float = 1.0,
    out_dir: Path | None = None,
    stop: threading.Event | None = None,
    config_file=None,
    resend_s: float = 0.5,
    uplink: LinkConfig | None = None,
    downlink: LinkConfig | None = None,
    link_seed: int = 0,
    cpu_factor: float = 1.0,
    viz=None,
    deadline_s: float | None = None,
    fallback_cfg: FilterConfig | None = None,
    map_refresh_s: float = 2.0,
    prior_map: Path | None = None,
    resume: bool = False,
    power_profile: PowerProfile | None = None,
    energy_policy: bool = False,
    miss_target: float = 0.05,
    site: str | None = None,
) -> RobotRun | None:
    """Drive one run through the cloud (the `cloud` policy); None if stopped before it ended.
    `uplink` and `downlink` model the robot's network link (default: ideal). The robot's CPU
    time (its process, Zenoh's threads included, times `cpu_factor`) is in the metrics.

    With `fallback_cfg` (the `deadline` policy) a frame whose pose is not back within
    `deadline_s` is answered by the onboard fallback (robot_agent.deadline); without it, a
    `deadline_s` only counts the misses.

    `prior_map`: the session starts from this map file; the hello names it by its file name
    and SHA-256, which the mapper finds in its maps directory. Raises SessionRefused if the
    cloud refuses the session (the reason in the message).

    `resume`: a robot started again after it was killed continues the session the cloud has:
    the poses of the frames the tracker already took come from it (`decision` "resumed" in
    latency.csv, no latency), and the robot sends from the frame the tracker takes next. If
    the cloud has no such session, the run starts from the beginning.

    `site`: the session starts from the site's current map (kept by the mapper) and, at the
    end of the run, the run's map is merged into it (robot_agent.maps.merge_into_site); the
    metrics say from which version and into which (`site_version_start`, `site_version`).
    Raises SessionRefused if the cloud refuses it (e.g. a corrupt site).

    `power_profile` (fastslam.evaluation.energy): count the robot's energy per frame, into
    latency.csv and the metrics (docs/energy.md). `energy_policy` (with `fallback_cfg`, a
    deadline and a profile): the `energy` policy instead of the `deadline` one, each frame
    to the cloud or onboard, whichever is expected to cost less energy while meeting the
    deadline with probability >= 1 - `miss_target` (robot_agent.energy_policy)."""
    if realtime_factor < 0:
        raise ValueError(f"realtime factor must be >= 0, got {realtime_factor}")
    keys.check_name(robot_id)
    if site is not None:
        keys.check_name(site, "site name")
        if prior_map is not None:
            raise ValueError("a run starts from a prior map or from a site, not both")
    stop = stop or threading.Event()
    counters = Counters()
    if fallback_cfg is not None:
        warm_up()  # the fallback's kernels ready before the first frame goes out
    session = open_client(connect, config_file, stop)
    refresh_stop = threading.Event()
    refresher = None
    try:
        net = NetLink.make(uplink or LinkConfig(), downlink or LinkConfig(), link_seed)
        view = None
        if viz is not None:
            view = LiveView(viz, robot_id, recording, deadline_s, fallback_cfg is None)
        link = CloudLink(session, robot_id, recording.frames, counters, net, view)
        prior = wire.prior_fields()
        if prior_map is not None:
            prior = wire.prior_fields(prior_map.name, read_prior_map(prior_map)[1])
        description = {
            "robot": robot_id,
            "frame_rate_hz": frame_rate_hz(recording, realtime_factor),
            **wire.robot_fields(recording.robot),
            **prior,
            "site": site or "",
        }
        welcome, link.prober = hello_until_welcome(session, description, resume, stop)
        if welcome is None:
            return None
        link.welcome = welcome
        cfg = wire.filter_from(welcome)
        at_site = wire.site_start_from(welcome)
        if at_site[0] != (site or ""):
            raise wire.WireError(f"welcome: site {at_site[0]!r}, the robot asked for {site!r}")
        if site is not None:
            log.info(
                "robot %s: at site %s, from its version %d (%d landmarks)",
                robot_id, site, at_site[1], at_site[2],
            )  # fmt: skip
        start_at = welcome["next_seq"]
        if start_at and not resume:
            raise wire.WireError(f"welcome: a new session starting at frame {start_at}")
        if start_at > len(recording.frames):
            raise SessionRefused(
                f"the cloud's session is at frame {start_at}, this run has "
                f"{len(recording.frames)} frames: not the same run"
            )
        if start_at:
            if not resume_from(session, link, robot_id, start_at, stop):
                return None
            log.info("robot %s: resumed, the cloud had frames 0-%d", robot_id, start_at - 1)
        log.info(
            "robot %s: welcomed (%d particles), %d frames to send",
            robot_id,
            cfg.particles,
            len(recording.frames),
        )
        decider = None
        refresher = None
        if fallback_cfg is not None:
            if deadline_s is None:
                raise ValueError("the deadline policy needs a deadline")
            fallback = Fallback(recording.robot, fallback_cfg, cpu_factor)
            if energy_policy:
                if power_profile is None:
                    raise ValueError("the energy policy needs a power profile")
                period_s = None  # lock-step: measured frame to frame
                if realtime_factor > 0 and len(recording.frames) > 1:
                    dt = np.diff([f.t_s for f in recording.frames])
                    period_s = float(np.median(dt)) / realtime_factor
                decider = EnergyDecider(deadline_s, fallback, power_profile, miss_target, period_s)
            else:
                decider = Decider(deadline_s, fallback)
            for seq in range(start_at):
                pr = link.poses[seq]
                decider.used[seq] = (pr.mean, pr.cov, "resumed", np.nan)
            awake = (lambda d=decider: d.radio_awake) if energy_policy else None
            refresher = threading.Thread(
                target=refresh_map,
                args=(session, robot_id, fallback, link, map_refresh_s, refresh_stop, awake),
                daemon=True,
            )
            refresher.start()
        start, cpu0 = time.perf_counter(), time.process_time()
        streamed = stream(link, recording, realtime_factor, resend_s, stop, decider, start_at)
        if view is not None:
            view.flush()
        if not streamed:
            return None
        wall_s = time.perf_counter() - start
        counters.add("cpu_us", int(1e6 * cpu_factor * (time.process_time() - cpu0)))
        last_obs = max((f.seq for f in recording.frames if f.z.shape[0]), default=-1)
        landmarks = fetch_map(session, robot_id, last_obs, stop)
        if landmarks is None:
            return None
        site_metrics = None
        if site is not None:
            trajectory = np.array([link.poses[f.seq].mean for f in recording.frames])
            at_site = wire.site_start_from(link.welcome)
            # With the consider term, the map's inherited error goes with the map (the mapper
            # holds the particles' maps, not the term).
            inherited = (
                sighted_error(recording.frames, link.poses, recording.robot.sensor)
                if applies(cfg)
                else None
            )
            merged = merge_into_site(
                session, robot_id, at_site, last_obs, trajectory.reshape(-1, 3), stop, inherited
            )
            if merged is None:
                return None
            site_metrics = {
                "site": site,
                "site_version_start": at_site[1],
                "site_landmarks_start": at_site[2],
            }
            if isinstance(merged, str):
                log.error("robot %s: the run's map was not merged into site %s: %s",
                          robot_id, site, merged)  # fmt: skip
                site_metrics["site_merge_refused"] = merged
            else:
                log.info(
                    "robot %s: merged into site %s: version %d, %d landmarks (%d added)",
                    robot_id, site, merged["version"], merged["landmarks"], merged["added"],
                )  # fmt: skip
                site_metrics |= {
                    "site_version": merged["version"],
                    "site_landmarks": merged["landmarks"],
                    "site_added": merged["added"],
                }
    finally:
        refresh_stop.set()
        if refresher is not None:
            refresher.join(timeout=5.0)
        session.close()
    return finish(
        recording,
        cfg,
        link,
        landmarks,
        wall_s,
        out_dir,
        counters,
        deadline_s,
        decider,
        power_profile,
        cpu_factor,
        site_metrics,
    )


def run_onboard(
    recording: Recording,
    cfg: FilterConfig,
    realtime_factor: float = 0.0,
    cpu_factor: float = 1.0,
    out_dir: Path | None = None,
    stop: threading.Event | None = None,
    robot_id: str = "robot1",
    viz=None,
    prior: PriorMap | None = None,
    cloud_refused: str | None = None,
    power_profile: PowerProfile | None = None,
) -> RobotRun | None:
    """The `onboard` policy: the robot runs the filter itself (from the map `prior`, if given)
    and never touches the network. Frames are paced as for the cloud (0: each as soon as the
    previous pose is ready). `cloud_refused`: why the cloud refused the session (the
    `deadline` policy then runs onboard), kept in the metrics. `power_profile`: count the
    robot's energy (no radio: it is off), into latency.csv and the metrics."""
    stop = stop or threading.Event()
    warm_up()
    view = None if viz is None else LiveView(viz, robot_id, recording, None, False)
    counters = Counters()
    onboard = OnboardFilter(recording.robot, cfg, cpu_factor, prior)
    frames = recording.frames
    t_first = frames[0].t_s if frames else 0.0
    origin = time.monotonic()
    poses = np.empty((len(frames), 3))
    covs = np.empty((len(frames), 3, 3))
    rows, resamples, step_cpu_s = [], 0, 0.0
    cpu_marks: list[float] = []  # the process's CPU time at each frame's start
    start = time.perf_counter()
    for i, frame in enumerate(frames):
        if stop.is_set():
            return None
        if realtime_factor > 0:
            stop.wait(max(origin + (frame.t_s - t_first) / realtime_factor - time.monotonic(), 0))
        sent = time.monotonic() - origin
        cpu_marks.append(time.process_time())
        done = onboard.step(frame)
        poses[i], covs[i] = done.estimate.mean, done.estimate.cov
        resamples += done.resampled
        step_cpu_s += done.cpu_s
        if view is not None:
            view.used(frame.seq, frame.t_s, poses[i], "onboard", done.latency_s)
        rows.append(
            {
                "seq": frame.seq,
                "t_s": frame.t_s,
                "observations": frame.z.shape[0],
                "sent_s": sent,
                "received_s": time.monotonic() - origin,
                "latency_s": done.latency_s,
                "compute_s": done.latency_s,
                "workers_s": 0.0,
                "map_wait_s": 0.0,
                "transport_s": 0.0,
                "map_seq": -1,
                "map_lag": 0,
                "resends": 0,
                "decision": "onboard",
                "used_latency_s": done.latency_s,
                "deadline_miss": 0,
            }
        )
    wall_s = time.perf_counter() - start
    # The robot's CPU: its process's, frame by frame, times the factor (as through the cloud).
    cpu_marks.append(time.process_time())
    frame_cpu_s = [cpu_factor * (b - a) for a, b in itertools.pairwise(cpu_marks)]
    energy = {}
    if power_profile is not None:
        for row, cpu in zip(rows, frame_cpu_s, strict=True):
            row["robot_cpu_s"] = cpu
        energy = onboard_energy(power_profile, rows, time.monotonic() - origin)
    if view is not None:
        view.flush()
    t_s = np.array([f.t_s for f in frames])
    landmarks = state_map(onboard.state, cfg.association)
    result = RunResult(recording, cfg, t_s, poses, covs, landmarks, resamples, wall_s)
    extra = {
        "mode": "onboard",
        "robot_id": robot_id,
        "robot_cpu_factor": cpu_factor,
        "robot_cpu_s": math.fsum(frame_cpu_s),
        "robot_step_cpu_s": step_cpu_s,  # the filter's steps alone
        **latency_summary(rows),
        **({"cloud_refused": cloud_refused} if cloud_refused else {}),
        **energy,
    }
    metrics = extra
    if out_dir is not None:
        metrics = write_outputs(out_dir, result, extra)
        write_latency_csv(Path(out_dir) / "latency.csv", rows)
    return RobotRun(result, rows, metrics, counters.snapshot())
