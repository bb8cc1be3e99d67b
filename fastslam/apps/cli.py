"""The umbrella command line: `fastslam run | demo | router | worker | tracker | mapper | robot`.

`run` is the onboard filter over a recording; `demo` starts the whole cloud on this machine;
the others start one service each (the same as `python -m <service package>`)."""

from __future__ import annotations

import argparse
import gc
import logging
import signal
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from fastslam.apps.memory import keep_freed_memory
from fastslam.apps.service_args import (
    add_gate_arguments,
    add_link_arguments,
    add_power_profile_argument,
    add_rerun_arguments,
    gate_argv,
    gate_overrides,
    link_argv,
    open_rerun,
    power_profile,
    rerun_target,
)
from fastslam.core.config import FilterConfig
from fastslam.core.frames import Recording


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread like Ctrl-C's KeyboardInterrupt."""


def _raise_terminated(signum: int, frame) -> None:
    raise Terminated


@contextmanager
def stop_on_sigterm() -> Iterator[None]:
    """Within, SIGTERM stops a command the way Ctrl-C does: `fastslam demo` and `study` stop
    the processes they started instead of dying and leaving them running (Python's default
    for SIGTERM is to exit at once). Only the main thread can set handlers."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def interrupted(command: str, exc: KeyboardInterrupt) -> int:
    """Report a stopped command; the exit status is 128 + the signal's number."""
    terminated = isinstance(exc, Terminated)
    how, signum = ("terminated", signal.SIGTERM) if terminated else ("interrupted", signal.SIGINT)
    print(f"{command} {how}; every process stopped", file=sys.stderr)
    return 128 + signum


def add_source_arguments(parser: argparse.ArgumentParser, max_time: bool = True):
    """--scenario FILE | --mrclam DIR --robot N | --victoria DIR (and --max-time-s), shared by
    every command that drives a robot; returns the group of the three (one is required)."""
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--scenario", type=Path, help="scenario JSON file (simulated robot)")
    source.add_argument("--mrclam", type=Path, help="UTIAS MRCLAM dataset directory")
    source.add_argument(
        "--victoria", type=Path, metavar="DIR", help="Victoria Park dataset directory"
    )
    parser.add_argument("--robot", type=int, help="MRCLAM robot number 1-5 (with --mrclam)")
    if max_time:
        parser.add_argument(
            "--max-time-s",
            type=float,
            default=None,
            help="use only the first seconds of the source",
        )
    return source


def add_filter_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--particles", type=int, default=100, help="number of particles")
    parser.add_argument("--seed", type=int, default=0, help="random seed (simulation and filter)")
    parser.add_argument(
        "--association",
        choices=("known", "unknown"),
        default=None,
        help="data association (default: known; unknown with --victoria, which has no ids)",
    )
    parser.add_argument(
        "--order",
        choices=("resample_first", "draw_first"),
        default="resample_first",
        help="step order (docs/ALGORITHM.md): drawing first, each particle's whole step is one job",
    )
    add_gate_arguments(parser)


def association_of(args: argparse.Namespace) -> str:
    """--association, or its default for the source: Victoria Park has no identities."""
    if args.association is not None:
        return args.association
    return "unknown" if getattr(args, "victoria", None) is not None else "known"


def load_source(args: argparse.Namespace, parser: argparse.ArgumentParser) -> Recording:
    """The recording named by --scenario, --mrclam/--robot or --victoria; parser errors name
    the cause."""
    if args.robot is not None and args.mrclam is None:
        parser.error("--robot goes with --mrclam")
    if args.victoria is not None:
        from fastslam.sources.victoria import VictoriaError, load_victoria

        try:
            return load_victoria(args.victoria, args.max_time_s)
        except VictoriaError as exc:
            parser.error(str(exc))
    if args.scenario is not None:
        from fastslam.sources.scenario import ScenarioError, load_scenario
        from fastslam.sources.simulator import simulate

        try:
            scenario = load_scenario(args.scenario)
        except ScenarioError as exc:
            parser.error(f"{args.scenario}: {exc}")
        return simulate(scenario, args.seed, max_time_s=args.max_time_s)
    if args.robot is None:
        parser.error("--mrclam needs --robot N")
    from fastslam.sources.mrclam import load_mrclam

    try:
        recording = load_mrclam(args.mrclam, args.robot)
    except (OSError, ValueError) as exc:
        parser.error(str(exc))
    if args.max_time_s is not None:
        from fastslam.core.frames import truncate

        recording = truncate(recording, args.max_time_s)
    return recording


def filter_config(args: argparse.Namespace, parser: argparse.ArgumentParser) -> FilterConfig:
    try:
        return FilterConfig(
            particles=args.particles,
            seed=args.seed,
            association=association_of(args),
            order=getattr(args, "order", "resample_first"),
            **gate_overrides(args),
        )
    except ValueError as exc:
        parser.error(str(exc))


def check_site(args: argparse.Namespace, parser: argparse.ArgumentParser) -> None:
    """--site: a valid site name, and not with --prior-map (parser errors)."""
    if args.site is None:
        return
    from fastslam.net.keys import check_name

    try:
        check_name(args.site, "site name")
    except ValueError as exc:
        parser.error(f"--site: {exc}")
    if args.prior_map is not None:
        parser.error("--site and --prior-map: a run starts from one map or the other")


def load_prior(args: argparse.Namespace, parser: argparse.ArgumentParser):
    """The map named by --prior-map (None without); parser errors name the bad field."""
    if args.prior_map is None:
        return None
    from fastslam.sources.prior import PriorMapError, load_prior_map

    try:
        return load_prior_map(args.prior_map)
    except PriorMapError as exc:
        parser.error(str(exc))


def cmd_run(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    import math
    import time

    from fastslam.core.filter import step
    from fastslam.evaluation.runner import run_filter, write_outputs

    recording = load_source(args, parser)
    cfg = filter_config(args, parser)
    prior = load_prior(args, parser)
    viewer = None
    target = rerun_target(args, parser)
    if target is not None:
        from fastslam.apps.viz import Viewer

        viewer = Viewer(target, recording_id=f"{recording.name}-seed{cfg.seed}")
    if not args.robot_cpu_factor >= 1:
        parser.error("--robot-cpu-factor must be >= 1")
    profile = power_profile(args, parser)
    cpu_s: list[float] = []

    def timed_step(*step_args):
        # The step's CPU time on the robot's computer, for its energy (docs/energy.md).
        cpu0 = time.thread_time()
        out = step(*step_args)
        cpu_s.append(args.robot_cpu_factor * (time.thread_time() - cpu0))
        return out

    result = run_filter(recording, cfg, viewer=viewer, prior=prior, step_fn=timed_step)
    if viewer is not None:
        viewer.close()
    extra = None
    if profile is not None:
        from fastslam.evaluation.energy import account, energy_summary, paced_usages

        usages = paced_usages([f.t_s for f in recording.frames], cpu_s)
        energies = account(profile, usages, radio=False)
        wall_s = math.fsum(u.wall_s for u in usages)
        extra = energy_summary(profile, energies, wall_s, radio=False)
        extra |= {"robot_cpu_factor": args.robot_cpu_factor, "robot_cpu_s": math.fsum(cpu_s)}
    summary = write_outputs(args.out, result, extra)
    if profile is not None:
        from fastslam.evaluation.energy import energy_columns, write_energy_csv

        write_energy_csv(
            args.out / "energy.csv",
            [
                {"seq": f.seq, "t_s": f.t_s, **energy_columns(u, e)}
                for f, u, e in zip(recording.frames, usages, energies, strict=True)
            ],
        )
    energy = (
        f", {summary['energy_per_frame_j'] * 1e3:.1f} mJ/frame "
        f"({100 * summary['battery_share_per_h']:.1f} % battery/h)"
        if profile is not None
        else ""
    )
    print(
        f"{recording.name}: {summary['steps']} steps, {cfg.particles} particles, "
        f"{accuracy_text(summary)}, {summary['wall_s']:.1f} s{energy} -> {args.out}"
    )
    return 0


def accuracy_text(m: dict) -> str:
    """A run's error and map from its metrics (metrics.json writes NaN as null): the ATE
    against ground truth poses, or the RMS against position fixes (GPS)."""

    def num(key: str) -> str:
        value = m.get(key)
        return "n/a" if value is None or value != value else f"{value:.3f}"

    if m.get("fixes_matched"):
        error = f"RMS against {m['fixes_matched']} GPS fixes {num('fix_rmse_m')} m"
        if m.get("scans_matched"):
            error += (
                f" (at the {m['scans_matched']} scans with a fix, as PHD-SLAM 3.0 scores: "
                f"{num('scan_fix_rmse_m')} m)"
            )
    else:
        error = f"ATE {num('ate_rmse_m')} m"
    lm = f"landmarks {m['landmarks_mapped']}"
    if num("landmark_rmse_m") != "n/a":
        lm += f" (RMSE {num('landmark_rmse_m')} m)"
    return f"{error}, {lm}"


def cmd_scenario(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from fastslam.evaluation.outputs import write_json, write_map_json
    from fastslam.sources.scenario import scenario_document
    from fastslam.sources.worldgen import WorldSpec, make_world, true_map

    try:
        spec = WorldSpec(
            area_km2=args.area_km2,
            landmarks=args.landmarks,
            seed=args.seed,
            waypoints=args.waypoints,
            loops=args.loops,
        )
        scenario = make_world(spec, name=args.out.stem)
        prior = true_map(scenario, args.prior_std_m, args.seed)
    except ValueError as exc:
        parser.error(str(exc))
    write_json(args.out, scenario_document(scenario))
    print(
        f"{args.out}: {args.landmarks} landmarks on {args.area_km2} km², {args.waypoints} waypoints"
    )
    if args.prior_map is not None:
        write_map_json(args.prior_map, prior.ids, prior.means, prior.covs)
        print(f"{args.prior_map}: its true map, std {args.prior_std_m} m")
    return 0


def cmd_demo(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from fastslam.apps import demo

    if args.workers < 1:
        parser.error("--workers must be >= 1")
    load_prior(args, parser)  # a bad map is an error here, not in the demo's robot
    check_site(args, parser)
    if args.scenario is None and args.mrclam is None and args.victoria is None:
        args.scenario = demo.default_scenario()  # its gates, with unknown association
    robot_args = link_argv(args) + policy_argv(args)
    if args.ros2:
        defaults = build_parser("demo").parse_args(["demo"])
        if link_argv(args) + policy_argv(args) != link_argv(defaults) + policy_argv(defaults):
            parser.error("--ros2: the link emulation and the policies are `fastslam robot`'s")
        if args.prior_map is not None or args.rerun is not None:
            parser.error("--ros2 takes no --prior-map or --rerun yet")
        robot_args = []
    power_profile(args, parser)  # a bad profile is an error here, not in the demo's robot
    if args.power_profile is not None:
        robot_args += ["--power-profile", args.power_profile]
    try:
        with stop_on_sigterm():
            m = demo.run(
                scenario=args.scenario,
                workers=args.workers,
                particles=args.particles,
                seed=args.seed,
                association=association_of(args),
                out=args.out,
                staleness=args.staleness,
                max_time_s=args.max_time_s,
                realtime_factor=args.realtime_factor,
                mrclam=args.mrclam,
                robot=args.robot,
                victoria=args.victoria,
                mapper_delay_s=args.mapper_delay_s,
                robot_args=robot_args,
                tracker_args=[*gate_argv(gate_overrides(args)), "--order", args.order],
                rerun=demo_rerun_target(args, parser),
                prior_map=args.prior_map,
                site=args.site,
                sites_dir=args.sites_dir,
                ros2=args.ros2,
                via_router=args.via_router,
                worker_hosts=args.worker_hosts,
                show=True,
            )
    except (RuntimeError, TimeoutError, OSError) as exc:
        print(f"demo failed: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as exc:
        return interrupted("demo", exc)
    energy = energy_text(m)
    if args.ros2:
        print(
            f"{m['source']}: {m['steps']} steps of a ROS 2 robot through the adapter and the "
            f"cloud ({args.workers} workers), {accuracy_text(m)}; {m['wall_s']:.1f} s -> {args.out}"
            + energy
        )
        return 0
    print(
        f"{m['source']}: {m['steps']} steps through the cloud ({args.workers} workers, "
        f"{m['particles']} particles), {accuracy_text(m)}\n"
        f"latency per step p50 {m['latency_p50_ms']:.2f} ms, p95 {m['latency_p95_ms']:.2f} ms; "
        f"observation steps p50 {m['obs_latency_p50_ms']:.2f} ms, "
        f"p95 {m['obs_latency_p95_ms']:.2f} ms; {m['wall_s']:.1f} s -> {args.out}"
        + energy
        + site_text(m)
    )
    return 0


def site_text(m: dict) -> str:
    """The site line of a run's summary ("" without a site)."""
    if "site" not in m:
        return ""
    if "site_version" not in m:
        return f"\nsite {m['site']}: the run's map was not merged ({m.get('site_merge_refused')})"
    return (
        f"\nsite {m['site']}: from version {m['site_version_start']} "
        f"({m['site_landmarks_start']} landmarks) to version {m['site_version']} "
        f"({m['site_landmarks']} landmarks)"
    )


def energy_text(m: dict) -> str:
    """The robot's energy in a line (docs/energy.md), or nothing without a power profile."""
    if "energy_j" not in m:
        return ""
    return (
        f"\nenergy {m['energy_j']:.2f} J ({m['energy_per_frame_j'] * 1e3:.1f} mJ/frame: compute "
        f"{m['energy_compute_j']:.2f}, radio {m['energy_radio_j']:.2f}, idle "
        f"{m['energy_idle_j']:.2f} J), {100 * m['battery_share_per_h']:.1f} % of the battery "
        f"an hour ({m['power_profile']})"
    )


def demo_rerun_target(args: argparse.Namespace, parser: argparse.ArgumentParser):
    target = rerun_target(args, parser)
    if target is not None and target.mode == "serve":
        parser.error("--rerun serve is for one process; use spawn, save:DIR or connect here")
    return target


def policy_argv(args: argparse.Namespace) -> list[str]:
    """The demo's policy options, passed on to its robot."""
    argv = ["--policy", args.policy, "--robot-cpu-factor", str(args.robot_cpu_factor)]
    if args.deadline_ms is not None:
        argv += ["--deadline-ms", str(args.deadline_ms)]
    if args.onboard_particles is not None:
        argv += ["--onboard-particles", str(args.onboard_particles)]
    if args.miss_target is not None:
        argv += ["--miss-target", str(args.miss_target)]
    return argv


def cmd_study(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from fastslam.apps import study_energy
    from fastslam.apps.study import StudyConfig, check_experiments, run
    from fastslam.apps.study_common import CloudPool

    if not args.cpu_factor >= 1:
        parser.error("--cpu-factor must be >= 1")
    # g, the robot's energy, runs apart (fastslam.apps.study_energy); its section is added
    # to the report.
    energy = "g" in args.experiments
    others = args.experiments.replace("g", "")
    profile = power_profile(args, parser)
    try:
        if others or not energy:
            check_experiments(args.out, others)
    except ValueError as exc:
        parser.error(str(exc))
    cfg = StudyConfig.make(
        args.quick,
        seed=args.seed,
        cpu_factor=args.cpu_factor,
        deadline_ms=args.deadline_ms,
    )
    viz = open_rerun(args, parser)
    try:
        with stop_on_sigterm(), CloudPool(args.out, cfg.seed) as clouds:
            report = run(cfg, args.out, viz, others, clouds) if others else None
            if energy:
                profiles = None if profile is None else [profile]
                section = study_energy.run(cfg, args.out, profiles, clouds)
                report = report or args.out / "report.md"
                with open(report, "a") as fh:
                    fh.write("\n" + section.read_text())
    except KeyboardInterrupt as exc:
        return interrupted("study", exc)
    finally:
        if viz is not None:
            viz.close()
    print(f"study written to {report}")
    return 0


def cmd_router(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    import threading

    from fastslam.net.transport import run_router, stop_on_signals

    with stop_on_signals(threading.Event()) as stop:
        run_router(args.listen, args.config, stop)
    return 0


def _service(module: str):
    """A subcommand that hands its arguments to a service's own CLI (`module`, or its
    `__main__` if it is a package)."""

    def add(parser: argparse.ArgumentParser) -> None:
        import importlib

        cli = importlib.import_module(module if "." in module else f"{module}.__main__")
        cli.add_arguments(parser)

        def handler(args, parser):
            import inspect

            params = inspect.signature(cli.handle).parameters
            return cli.handle(args, parser) if len(params) == 2 else cli.handle(args)

        parser.set_defaults(handler=handler)

    return add


def cmd_certs(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from fastslam.apps.certs import make_certs

    try:
        issued = make_certs(args.out, tuple(args.robots), tuple(args.hosts))
    except ValueError as exc:
        parser.error(str(exc))
    print(
        f"wrote {issued.ca}, the router's {issued.router[0].name} and certificates for "
        f"{', '.join(issued.identities)} in {args.out} (a test CA: for trying TLS out only)"
    )
    return 0


SERVICES = (
    ("worker", "particle_workers", "a stateless particle worker"),
    ("tracker", "cloud_tracker", "the tracking service"),
    ("mapper", "cloud_mapper", "the mapping service"),
    ("robot", "robot_agent", "a robot streaming a source to the cloud"),
    ("ros2", "ros2_adapter", "the adapter that lets a ROS 2 robot on rmw_zenoh use the cloud"),
    ("ros2-robot", "ros2_adapter.robot", "a replaying ROS 2 robot on rmw_zenoh"),
)


def command_of(argv: list[str]) -> str | None:
    """The subcommand `argv` names (its first word that is not an option), or None."""
    return next((a for a in argv if not a.startswith("-")), None)


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The whole command line; with `command`, the services' own options (each service's
    CLI module, which imports Zenoh and the wire) only for that one, so that `fastslam run`
    does not import them (the other services' subcommands are still listed)."""
    parser = argparse.ArgumentParser(prog="fastslam", description=__doc__)
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run FastSLAM 2.0 onboard (offline) over a source")
    add_source_arguments(run)
    add_filter_arguments(run)
    run.add_argument("--out", type=Path, default=Path("out/run"), help="output directory")
    run.add_argument(
        "--prior-map", type=Path, default=None, help="start from this map (a run's map.json)"
    )
    run.add_argument(
        "--rerun",
        default=None,
        metavar="spawn|save:PATH|connect[:URL]|serve",
        help="show the run in Rerun (nothing is logged, nor rerun imported, without)",
    )
    run.add_argument(
        "--robot-cpu-factor",
        type=float,
        default=1.0,
        help="the robot's computer is F times slower than this one (its energy's CPU time)",
    )
    add_power_profile_argument(run)
    run.set_defaults(handler=cmd_run)

    demo = sub.add_parser("demo", help="router, mapper, tracker, workers and robot on this machine")
    source = demo.add_mutually_exclusive_group()
    source.add_argument("--scenario", type=Path, help="scenario JSON (default: example_webmap)")
    source.add_argument("--mrclam", type=Path, help="UTIAS MRCLAM dataset directory")
    source.add_argument(
        "--victoria", type=Path, metavar="DIR", help="Victoria Park dataset directory"
    )
    demo.add_argument("--robot", type=int, help="MRCLAM robot number 1-5 (with --mrclam)")
    demo.add_argument(
        "--max-time-s", type=float, default=None, help="use only the first seconds of the source"
    )
    add_filter_arguments(demo)
    demo.add_argument("--workers", type=int, default=2, help="particle workers (default 2)")
    demo.add_argument("--staleness", type=int, default=0, help="tracker staleness K")
    demo.add_argument(
        "--via-router",
        action="store_true",
        help="the services send everything through the router (default: they link up directly)",
    )
    demo.add_argument(
        "--worker-hosts",
        action="store_true",
        help="each worker on a host of its own: a network namespace on a bridge, real TCP "
        "between hosts (needs root and iproute2)",
    )
    demo.add_argument(
        "--realtime-factor",
        type=float,
        default=0.0,
        help="robot pace: 0 lock-step (default), X > 0 X times real time",
    )
    demo.add_argument(
        "--mapper-delay-s",
        type=float,
        default=0.0,
        help="delay the mapper's record application (stands for a slower mapper)",
    )
    demo.add_argument("--out", type=Path, default=Path("out/demo"), help="output directory")
    demo.add_argument(
        "--prior-map", type=Path, default=None, help="start from this map (a run's map.json)"
    )
    demo.add_argument(
        "--site",
        default=None,
        help="start from this site's map and merge the run's map into it at the end (the "
        "mapper keeps the sites in --sites-dir, so the next demo at the site starts from it)",
    )
    demo.add_argument(
        "--sites-dir",
        type=Path,
        default=Path("out/sites"),
        help="the mapper's --state-dir with --site (default out/sites)",
    )
    demo.add_argument(
        "--policy",
        choices=("cloud", "deadline", "energy"),
        default="cloud",
        help="the robot's offloading policy",
    )
    demo.add_argument("--deadline-ms", type=float, default=None, help="per-step deadline")
    demo.add_argument(
        "--miss-target",
        type=float,
        default=None,
        help="the energy policy's allowed share of deadline misses (default 0.05)",
    )
    add_power_profile_argument(demo)
    demo.add_argument(
        "--onboard-particles",
        type=int,
        default=None,
        help="particles of the robot's fallback filter",
    )
    demo.add_argument(
        "--robot-cpu-factor",
        type=float,
        default=1.0,
        help="the robot's computer is F times slower than this one",
    )
    demo.add_argument(
        "--rerun",
        default=None,
        metavar="spawn|save:DIR|connect[:URL]",
        help="one Rerun recording from robot, tracker and mapper (save: a .rrd file each in DIR)",
    )
    demo.add_argument(
        "--ros2",
        action="store_true",
        help="the robot is a ROS 2 robot on rmw_zenoh (`fastslam ros2-robot`) served by the "
        "adapter (`fastslam ros2`) instead of `fastslam robot`",
    )
    add_link_arguments(demo)
    demo.set_defaults(handler=cmd_demo)

    scenario = sub.add_parser("scenario", help="write a large simulated world and its true map")
    scenario.add_argument("--area-km2", type=float, default=5.6, help="area of the square world")
    scenario.add_argument("--landmarks", type=int, default=100_000, help="landmarks in it")
    scenario.add_argument("--seed", type=int, default=0, help="seed of the world")
    scenario.add_argument("--waypoints", type=int, default=24, help="waypoints of the route")
    scenario.add_argument("--loops", type=int, default=1, help="times round the route")
    scenario.add_argument("--out", type=Path, required=True, help="scenario file to write")
    scenario.add_argument(
        "--prior-map", type=Path, default=None, help="also write the true map here (map.json)"
    )
    scenario.add_argument(
        "--prior-std-m", type=float, default=0.1, help="position error of that map's landmarks"
    )
    scenario.set_defaults(handler=cmd_scenario)

    study = sub.add_parser("study", help="the offloading study: CSV, plots and report.md")
    study.add_argument("--quick", action="store_true", help="a small study, under 3 minutes")
    study.add_argument("--out", type=Path, default=Path("out/study"), help="output directory")
    study.add_argument("--seed", type=int, default=1, help="seed of simulation, filter and link")
    study.add_argument(
        "--cpu-factor",
        type=float,
        default=8.0,
        help="the robot's computer is F times slower than this machine",
    )
    study.add_argument(
        "--deadline-ms", type=float, default=20.0, help="the deadline policy's per-step deadline"
    )
    study.add_argument(
        "--experiments",
        default="abcdefg",
        metavar="LETTERS",
        help="which to run (a-g; g: the robot's energy, docs/energy.md); the others' tables "
        "are read back from --out for the report",
    )
    add_power_profile_argument(study)  # g with this profile only (default: both built-in)
    add_rerun_arguments(study)  # every robot run of the study, each under its run name
    study.set_defaults(handler=cmd_study)

    certs = sub.add_parser(
        "certs", help="a test CA and TLS certificates (router, cloud, robots) for trying TLS"
    )
    certs.add_argument("--out", type=Path, default=Path("certs"), help="directory (default certs)")
    certs.add_argument(
        "--robots", nargs="*", default=["robot1", "robot2"], help="robot ids to certify"
    )
    certs.add_argument(
        "--hosts", nargs="*", default=[], help="more names or addresses for the router"
    )
    certs.set_defaults(handler=cmd_certs)

    router = sub.add_parser("router", help="a Zenoh router through the Python API")
    router.add_argument("--config", type=Path, default=None, help="router config (JSON5)")
    router.add_argument("--listen", default=None, help="endpoint, e.g. tcp/127.0.0.1:7447")
    router.set_defaults(handler=cmd_router)

    site = sub.add_parser("site", help="the site maps the mappers keep: list, show, export, delete")
    if command in (None, "site"):
        from fastslam.apps import sites

        sites.add_arguments(site)
        site.set_defaults(handler=sites.handle)

    for name, module, text in SERVICES:
        service = sub.add_parser(name, help=text)
        if command in (None, name):
            _service(module)(service)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser(command_of(argv))
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    keep_freed_memory()  # an onboard run's frames allocate as the services' do
    try:
        return args.handler(args, parser)
    finally:
        # The interpreter's last collection would walk every object numba and matplotlib
        # made (a third of a second of a short run); frozen, they are left to the exit.
        gc.freeze()


if __name__ == "__main__":
    sys.exit(main())
