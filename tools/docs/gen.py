"""Render the generated docs from their templates and the code, all of them in one command:

    .venv/bin/python tools/docs/gen.py            # rewrite docs/cli.md and docs/wire.md
    .venv/bin/python tools/docs/gen.py --check    # exit 1, naming the stale files

docs/cli.md takes every command and option from the argparse parsers
(`fastslam.apps.cli.build_parser`, whose service subcommands are the services' own parsers);
docs/wire.md takes the key expressions from `fastslam.net.keys` and the messages from
`fastslam.net.wire.SCHEMAS`. tests/test_docs.py fails when a generated file is stale."""

from __future__ import annotations

import argparse
import functools
import importlib
import re
import sys
import textwrap
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
REGENERATE = ".venv/bin/python tools/docs/gen.py"

# The generated files and their templates.
TARGETS = {
    "docs/cli.md": "cli.tmpl.md",
    "docs/wire.md": "wire.tmpl.md",
}

# `fastslam <name>` subcommands that are a service's own CLI, and the command that starts the
# same service on its own (its parser is built by the same `add_arguments`).
SERVICES = {
    "worker": "particle_workers",
    "tracker": "cloud_tracker",
    "mapper": "cloud_mapper",
    "robot": "robot_agent",
    "ros2": "ros2_adapter",
    "ros2-robot": "ros2_adapter.robot",
}

METAVARS = {
    "scenario": "FILE",
    "mrclam": "DIR",
    "robot": "N",
    "max_time_s": "T",
    "connect": "ENDPOINT",
    "config": "FILE",
    "seed": "S",
    "robot_id": "ID",
    "realtime_factor": "X",
    "out": "DIR",
    "resend_s": "S",
    "particles": "P",
    "workers": "N",
    "staleness": "K",
    "mapper_delay_s": "S",
    "apply_delay_s": "S",
    "job_timeout_s": "S",
    "listen": "ENDPOINT",
    "id": "ID",
    "delay_ms": "MS",
    "jitter_ms": "MS",
    "loss": "P",
    "bandwidth_kbps": "KBPS",
    "trace": "FILE",
    "link_seed": "S",
    "deadline_ms": "D",
    "onboard_particles": "Q",
    "robot_cpu_factor": "F",
    "cpu_factor": "F",
    "filter_seed": "S",
    "prior_map": "FILE",
    "maps_dir": "DIR",
    "state_dir": "DIR",
    "gate_accept": "G",
    "gate_new": "G",
    "existence_miss": "L",
    "unmatched_nis": "N",
    "resample_threshold": "F",
    "description": "FILE",
    "area_km2": "A",
    "landmarks": "N",
    "waypoints": "W",
    "loops": "L",
    "prior_std_m": "S",
    "recording_id": "ID",
    "max_load": "F",
    "frame_rate_hz": "HZ",
    "timeout_s": "S",
    "max_burst_ms": "MS",
    "hold_s": "S",
    "map_every_s": "S",
    "namespace": "NS",
    "domain": "N",
}
FALLBACK_HELP = {
    "association": "`known`: landmark identities from the data; "
    "`unknown`: per-particle maximum likelihood with gates"
}


@functools.cache
def subparsers() -> dict[str, argparse.ArgumentParser]:
    from fastslam.apps.cli import build_parser

    for a in build_parser()._actions:
        if isinstance(a, argparse._SubParsersAction):
            return dict(a.choices)
    raise SystemExit("fastslam has no subcommands")


@functools.cache
def command_help() -> dict[str, str]:
    from fastslam.apps.cli import build_parser

    for a in build_parser()._actions:
        if isinstance(a, argparse._SubParsersAction):
            return {c.dest: c.help for c in a._choices_actions}
    raise SystemExit("fastslam has no subcommands")


def service_parser(name: str) -> argparse.ArgumentParser:
    """The parser of `python -m <service>`, built as its `main` builds it."""
    module = SERVICES[name]
    cli = importlib.import_module(module if "." in module else f"{module}.__main__")
    parser = argparse.ArgumentParser(prog=module)
    cli.add_arguments(parser)
    return parser


def options(parser: argparse.ArgumentParser) -> list[tuple[tuple[str, ...], object]]:
    """Every option of a parser with its default: what `python -m <service>` must share with
    `fastslam <name>` (tests/test_docs.py)."""
    return [
        (tuple(a.option_strings), a.default)
        for a in parser._actions
        if not isinstance(a, argparse._HelpAction)
    ]


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def _arg(a: argparse.Action) -> str:
    if a.nargs == 0:
        return ""
    if a.choices:
        return " " + "|".join(a.choices)
    mv = a.metavar or METAVARS.get(a.dest, a.dest.upper())
    text = " ".join(mv) if isinstance(mv, tuple) else mv
    if a.nargs in ("*", "+"):
        text += " ..."
    return " " + text


def _default(a: argparse.Action) -> str:
    """The default as argparse holds it; '-' where it has none (None), 'off' for a flag."""
    if a.required:
        return "required"
    d = a.default
    if d is None or d is argparse.SUPPRESS:
        return "-"
    if a.nargs == 0 and d is False:
        return "off"
    if isinstance(d, list):
        return "`" + " ".join(map(str, d)) + "`" if d else "none"
    return f"`{d}`"


def options_table(name: str) -> str:
    sp = subparsers()[name]
    rows = ["| option | default | meaning |", "|---|---|---|"]
    for a in sp._actions:
        if isinstance(a, argparse._HelpAction) or a.help == argparse.SUPPRESS:
            continue
        arg = _arg(a)
        flag = " / ".join(f"`{_cell(o + arg)}`" for o in a.option_strings)
        h = _cell(a.help or FALLBACK_HELP.get(a.dest, ""))
        assert h, f"fastslam {name} {a.option_strings}: no help text"
        rows.append(f"| {flag} | {_default(a)} | {h} |")
    notes = []
    for g in sp._mutually_exclusive_groups:
        names = " or ".join(f"`{x.option_strings[0]}`" for x in g._group_actions)
        notes.append(f"One of {names}{' is required' if g.required else ' at most'}.")
    return "\n".join(rows) + ("\n\n" + " ".join(notes) if notes else "")


def synopsis(name: str) -> str:
    """`fastslam NAME (--a X | --b Y) [options]`, and the service's own command."""
    sp = subparsers()[name]
    parts = [f"fastslam {name}"]
    for g in sp._mutually_exclusive_groups:
        alts = " | ".join(f"{x.option_strings[0]}{_arg(x)}" for x in g._group_actions)
        parts.append(f"({alts})" if g.required else f"[{alts}]")
    required = [a for a in sp._actions if a.required and a.option_strings]
    parts += [f"{a.option_strings[0]}{_arg(a)}" for a in required]
    parts.append("[options]")
    line = "    " + " ".join(parts)
    if name in SERVICES:
        line += f"\n    python -m {SERVICES[name]} ...    # the same options"
    return line


def command_index() -> str:
    rows = ["| command | what it does |", "|---|---|"]
    for name, text in command_help().items():
        also = f" (also `python -m {SERVICES[name]}`)" if name in SERVICES else ""
        rows.append(f"| [`fastslam {name}`](#fastslam-{name}) | {_cell(text)}{also} |")
    return "\n".join(rows)


# ---- docs/wire.md ----------------------------------------------------------------------


def num(v):
    if isinstance(v, float) and v.is_integer():
        v = int(v)
    if isinstance(v, int):
        for e in (62, 63, 22):
            if v == 2**e:
                return f"2^{e}"
            if v == 2**e - 1:
                return f"2^{e} - 1"
    return str(v)


def fmt_bytes(n):
    from fastslam.net.wire import MIB

    return f"{n // MIB} MiB" if n % MIB == 0 else f"{n // 1024} KiB"


def schema_comments() -> dict[str, str]:
    """The comment above each message type in SCHEMAS (wire.py), as a sentence."""
    from fastslam.net import wire

    src = Path(wire.__file__).read_text()
    body = src[src.index("SCHEMAS: dict") :]
    out, block = {}, []
    for line in body.splitlines():
        m = re.match(r"^    # (.*)$", line)
        if m:
            block.append(m.group(1))
            continue
        m = re.match(r'^    "(\w+)": Schema\(', line)
        if m:
            if block:
                out[m.group(1)] = " ".join(block)
            block = []
        elif line.strip():
            block = (
                [] if not line.startswith("        ") and not line.startswith("    }") else block
            )
    return out


def field_notes() -> dict[str, str]:
    from fastslam.net import wire

    return dict(
        re.findall(
            r'^\s+"(\w+)": (?:Arr|Num|Str)\(.*\),\s+# (.*)$', Path(wire.__file__).read_text(), re.M
        )
    )


def wire_tables() -> str:
    from fastslam.net.wire import NESTED, SCHEMAS, Arr, Num

    comments, notes = schema_comments(), field_notes()
    out = []
    for kind, sch in SCHEMAS.items():
        out.append(f"### `{kind}` (payload at most {fmt_bytes(sch.max_bytes)})\n")
        if kind in comments:
            text = re.sub(r"(fastslam/[^\s),]+)", r"`\1`", comments[kind])
            out.append(
                textwrap.fill(text, 96, break_long_words=False, break_on_hyphens=False) + "\n"
            )
        out.append("| field | type | dtype, shape | bounds |")
        out.append("|---|---|---|---|")
        for name, spec in sch.fields.items():
            opt = " (optional)" if name in sch.optional else ""
            if isinstance(spec, Arr):
                shape = (
                    "("
                    + ", ".join(str(d) for d in spec.shape)
                    + ("," if len(spec.shape) == 1 else "")
                    + ")"
                )
                b = []
                if spec.lo is not None:
                    b.append(f">= {spec.lo}")
                if spec.hi is not None:
                    b.append(f"< {spec.hi}")
                if spec.dtype == "<f8":
                    b.append("finite")
                if spec.dtype == "|b1":
                    b.append("bytes 0 or 1")
                dt = spec.dtype.replace("|", "\\|")
                b += [notes[name]] if name in notes else []
                out.append(f"| `{name}`{opt} | array | `{dt}` {shape} | {', '.join(b)} |")
            elif isinstance(spec, Num):
                t = spec.kind.__name__
                b = []
                if spec.lo is not None and spec.hi is not None:
                    b.append(f"{num(spec.lo)} to {num(spec.hi)}")
                elif spec.lo is not None:
                    b.append(f">= {num(spec.lo)}")
                elif spec.hi is not None:
                    b.append(f"<= {num(spec.hi)}")
                if t == "float":
                    b.append("finite")
                b += [notes[name]] if name in notes else []
                out.append(f"| `{name}`{opt} | {t} | | {', '.join(b)} |")
            else:
                if spec.choices:
                    b = " or ".join(f"`{c}`" for c in spec.choices)
                elif spec.name:
                    b = f"a {spec.what} (see Key expressions)"
                    b += ', or "": none' if spec.empty else ""
                else:
                    b = f"at most {spec.max_len} characters"
                out.append(f"| `{name}`{opt} | str | | {b} |")
        if kind in NESTED:
            f, kinds = NESTED[kind]
            out.append(
                f"| `{f}` | map | a whole {' or '.join('`' + k + '`' for k in kinds)} message "
                "(with its own `v` and `type`); its P and Z are this message's | |"
            )
        out.append("")
    return "\n".join(out).rstrip()


def key_expressions() -> dict[str, str]:
    """Every public key function of fastslam.net.keys, with placeholders for its arguments."""
    from fastslam.net import keys

    R, W = "ROBOTX", "WORKERX"
    got = {
        "session": keys.session(R),
        "frame": keys.frame(R),
        "pose": keys.pose(R),
        "map_": keys.map_(R),
        "mapper_start": keys.mapper_start(R),
        "mapper_record": keys.mapper_record(R),
        "mapper_slices": keys.mapper_slices(R),
        "mapper_rows": keys.mapper_rows(R),
        "site_merge": keys.site_merge(R),
        "site_map": keys.site_map("SITEX"),
        "site_delete": keys.site_delete("SITEX"),
        "mapper_site_open": keys.mapper_site_open("SITEX"),
        "mapper_site_merge": keys.mapper_site_merge("SITEX"),
        "worker_token": keys.worker_token(W),
        "worker_job": keys.worker_job(W),
        "service_token": keys.service_token("KINDX", "IDX"),
    }
    public = [
        n
        for n, v in vars(keys).items()
        if callable(v)
        and not n.startswith("_")
        and v.__module__ == keys.__name__
        and n not in ("check_name", "check_map_name", "robot_of", "worker_of", "site_of")
    ]
    assert sorted(public) == sorted(got), f"a key function is not documented: {public}"
    assert {"workers", "services", "sites"} == keys.RESERVED_NAMES
    return {
        n: v.replace(R, "<robot>")
        .replace(W, "<id>")
        .replace("KINDX", "<kind>")
        .replace("IDX", "<id>")
        .replace("SITEX", "<site>")
        for n, v in got.items()
    }


def latency_columns() -> tuple[str, ...]:
    """latency.csv's columns, each of which docs/cli.md explains."""
    from robot_agent.outputs import LATENCY_COLUMNS

    documented = {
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
    }
    assert set(LATENCY_COLUMNS) == documented, set(LATENCY_COLUMNS) ^ documented
    return tuple(LATENCY_COLUMNS)


def render(tmpl: str) -> str:
    from fastslam.net import wire

    assert wire.WIRE_VERSION == 16, "tools/docs/example.py checks the wire version: update it"

    def sub(m: re.Match) -> str:
        tag, _, arg = m.group(1).partition(":")
        if tag == "OPTIONS":
            return options_table(arg)
        if tag == "SYNOPSIS":
            return synopsis(arg)
        if tag == "COMMANDS":
            return command_index()
        if tag == "WIRE":
            return wire_tables()
        if tag == "EXAMPLE":
            return (HERE / "example.py").read_text().rstrip()
        if tag == "CSVHEADER":
            return ",".join(latency_columns())
        if tag == "KEY":
            return f"`{key_expressions()[arg]}`"
        if tag == "CONST":
            mod, _, name = arg.rpartition(".")
            v = getattr(importlib.import_module(mod), name)
            if isinstance(v, float):
                return f"{v:g}"
            if isinstance(v, int):
                return f"{v:,}"
            if isinstance(v, tuple):
                return ", ".join(f"`{x}`" for x in v)
            return str(v)
        raise KeyError(f"unknown template tag {tag!r}")

    return re.sub(r"@@([A-Z]+(?::[^@]*)?)@@", sub, tmpl)


@functools.cache
def rendered() -> dict[str, str]:
    """Every generated file's path (relative to the repository) and its text."""
    return {out: render((HERE / tmpl).read_text()) for out, tmpl in TARGETS.items()}


def stale() -> list[str]:
    return [
        out
        for out, text in rendered().items()
        if not (ROOT / out).exists() or (ROOT / out).read_text() != text
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true", help="only say which files are stale")
    args = parser.parse_args(argv)
    if args.check:
        old = stale()
        for out in old:
            print(f"{out} is stale: run {REGENERATE}", file=sys.stderr)
        return 1 if old else 0
    for out, text in rendered().items():
        (ROOT / out).write_text(text)
        print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    raise SystemExit(main())
