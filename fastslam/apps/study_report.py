"""The study's plots (matplotlib, PNG) and report.md, from its result tables."""

from __future__ import annotations

from pathlib import Path

from fastslam.apps.study_common import StudyConfig, break_even

POLICY_STYLE = {"cloud": "o-", "deadline": "s--", "onboard": "^:"}


def _plots(out: Path, results: dict) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = []
    a = results["a_workers"]
    fig, ax = plt.subplots(figsize=(6, 4))
    for p in sorted({r["particles"] for r in a}):
        rows = [r for r in a if r["particles"] == p]
        ax.plot(
            [r["workers"] for r in rows],
            [r["cloud_obs_p50_ms"] for r in rows],
            "o-",
            label=f"cloud, P={p}",
        )
        ax.axhline(
            rows[0]["onboard_obs_p50_ms"],
            ls=":",
            color=ax.lines[-1].get_color(),
            label=f"onboard (this machine), P={p}",
        )
    ax.set(xlabel="workers", ylabel="observation step, p50 (ms)", title="a. step time vs workers")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "a_workers.png", dpi=110)
    names.append("a_workers.png")

    for key, title in (
        ("c_tradeoff", "c. trade-off (webmap)"),
        ("e_mrclam", "e. trade-off (MRCLAM)"),
    ):
        rows = results[key]
        for metric, label in (
            ("obs_latency_p50_ms", "pose latency, observation steps p50 (ms)"),
            ("deadline_miss_rate", "deadline-miss rate"),
            ("ate_rmse_m", "ATE (m)"),
        ):
            fig, ax = plt.subplots(figsize=(6, 4))
            for p in sorted({r["particles"] for r in rows}):
                for policy, style in POLICY_STYLE.items():
                    sel = sorted(
                        (r["delay_ms"], r[metric])
                        for r in rows
                        if r["particles"] == p and r["policy"] == policy and r["loss"] == 0.0
                    )
                    ax.plot(
                        [s[0] for s in sel], [s[1] for s in sel], style, label=f"{policy}, P={p}"
                    )
            ax.set(xlabel="one-way delay (ms), no loss", ylabel=label, title=title)
            ax.legend(fontsize=7)
            fig.tight_layout()
            name = f"{key}_{metric}.png"
            fig.savefig(out / name, dpi=110)
            names.append(name)
            plt.close(fig)
    return names


def _table(rows: list[dict], columns: list[str]) -> str:
    def fmt(v):
        return f"{v:.3g}" if isinstance(v, float) else str(v)

    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(fmt(r[c]) for c in columns) + " |" for r in rows]
    return "\n".join(lines)


def _accuracy_section(cfg: StudyConfig, results: dict) -> list[str]:
    if "f_accuracy" not in results:
        return []
    return [
        "## f. Accuracy bought in the cloud",
        "",
        f"The largest particle count whose observation steps meet the deadline (pose latency "
        f"p95 at most D, over {cfg.accuracy_run_s:g} s of example_webmap, lock-step): onboard "
        f"on the robot ({cfg.cpu_factor:g}x slower than this machine), "
        f"and through the cloud (2 workers) with the one-way delay on the robot's link; then "
        f"the ATE those counts give: example_webmap's two loops, mean over "
        f"{cfg.accuracy_seeds} seeds, and MRCLAM Dataset 6, mean over its robots (known "
        f"association; the cloud equals onboard, so the ATE is measured offline), and the "
        f"consistency they buy, of the particles' own covariance (the mixture, without the "
        f"consider term the pose adds): example_webmap's horizon (s from the start until "
        f"the seeds' average NEES leaves its 95 % band for good) and, on both, the fraction "
        f"of frames inside the 95 % region (docs/accuracy.md, 'Consistency of the pose "
        f"covariance'). '-': no count measured meets D. Counts tried: "
        + ", ".join(str(p) for p in cfg.accuracy_particles)
        + ".",
        "",
        _table(results["f_accuracy"], list(results["f_accuracy"][0])),
        "",
        "Observation-step latency p95 (ms) per particle count:",
        "",
        _table(results["f_latency"], list(results["f_latency"][0])),
        "",
    ]


def write_report(cfg: StudyConfig, out: Path, results: dict, mrclam_what: str) -> Path:
    plots = _plots(out, results)
    c = results["c_tradeoff"]
    lines = [
        "# Offloading study" + (" (quick)" if cfg.quick else ""),
        "",
        f"Robot computer {cfg.cpu_factor:g}x slower than this machine; deadline "
        f"{cfg.deadline_ms:g} ms; fallback {cfg.fallback_particles} particles; seed {cfg.seed}; "
        f"runs of {cfg.run_s:g} s of example_webmap. Produced by `fastslam study"
        + (" --quick" if cfg.quick else "")
        + "`. Latencies are wall-clock figures of this "
        "2-core machine; ATE of the cloud and onboard policies is fixed by the seed.",
        "",
        "## Break-even delay",
        "",
    ]
    for p in sorted({r["particles"] for r in c}):
        d = break_even(c, p)
        onboard = next(
            r["obs_latency_p50_ms"]
            for r in c
            if r["particles"] == p and r["policy"] == "onboard" and r["loss"] == 0
        )
        lines.append(
            f"- P = {p}: onboard takes {onboard:.1f} ms per observation step on the robot; the "
            + (
                f"cloud's pose comes back later than that beyond a one-way delay of about "
                f"**{d:.0f} ms**."
                if d is not None
                else "cloud stays faster over every delay measured."
            )
        )
    lines += [
        "",
        "## a. Step time against workers",
        "",
        _table(results["a_workers"], list(results["a_workers"][0])),
        "",
        "![a](a_workers.png)",
        "",
        "## b. Onboard (slow robot) against the cloud (4 workers), by control noise",
        "",
        _table(results["b_noise"], list(results["b_noise"][0])),
        "",
        "## c. Trade-off: delay and loss, for each policy (example_webmap, real time)",
        "",
        _table(
            c,
            [
                "particles",
                "delay_ms",
                "loss",
                "policy",
                "deadline_miss_rate",
                "ate_rmse_m",
                "obs_latency_p50_ms",
                "obs_latency_p95_ms",
                "latency_p50_ms",
                "robot_cpu_s",
                "onboard_fraction",
            ],
        ),
        "",
        *[f"![{n}]({n})" for n in plots if n.startswith("c_")],
        "",
        "## d. Staleness K (mapper 20 ms per record, slower than the tracker)",
        "",
        _table(results["d_staleness"], list(results["d_staleness"][0])),
        "",
        f"## e. Trade-off on real data ({mrclam_what})",
        "",
        _table(
            results["e_mrclam"],
            [
                "particles",
                "delay_ms",
                "loss",
                "policy",
                "deadline_miss_rate",
                "ate_rmse_m",
                "obs_latency_p50_ms",
                "robot_cpu_s",
                "onboard_fraction",
            ],
        ),
        "",
        *[f"![{n}]({n})" for n in plots if n.startswith("e_")],
        "",
        *_accuracy_section(cfg, results),
    ]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path
