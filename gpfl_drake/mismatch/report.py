"""Tables (markdown), figures (PNG) and JSON of the mismatch study; plain results, no simulation."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from gpfl_drake.mismatch.episodes import summary
from gpfl_drake.mismatch.study import FF_PD
from gpfl_drake.plotting import figure, save

TITLES = {"no_error": "experiment 1 (e(0) = 0)", "initial_error": "experiment 2 (e(0) = 0.1 rad)"}


def _cell(s: dict) -> str:
    if "stopped" in s:
        return "**stopped**: torque not finite"
    text = f"{s['error_deg']:.3g} (j{s['joint']})"
    return f"**failed ({s['failure_time']:.2f} s)** {text}" if s["failed"] else text


def _at(runs: dict, omega):
    return runs.get("any") or runs.get(omega) or runs.get(str(omega)) or runs.get(float(omega))


def steady_state_table(steady: dict, omegas, early: bool = False) -> str:
    """One row per controller: its steady-state error at each ``ω`` of ``omegas``, per experiment
    (``early``: over the early window, 1 s < t ≤ 2 s, instead of t > 1 s)."""
    experiments = list(steady)
    head = " | ".join(f"{e.replace('_', ' ')}, ω = {w:g}" for e in experiments for w in omegas)
    lines = [f"| controller | {head} |", "|---" * (1 + len(experiments) * len(omegas)) + "|"]
    for label in steady[experiments[0]]:
        cells = [_early(_at(steady[e][label], w)) if early else _cell(_at(steady[e][label], w)) for e in experiments for w in omegas]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _early(s: dict) -> str:
    return "–" if s.get("early_deg") is None else f"{s['early_deg']:.3g}"


def nmse_table(nmse: dict) -> str:
    """nMSE [%] per joint of every model on the true robot's test set."""
    n = len(next(iter(nmse.values())))
    lines = ["| model | " + " | ".join(f"τ{j + 1}" for j in range(n)) + " |", "|---" * (n + 1) + "|"]
    lines += [f"| {name} | " + " | ".join(f"{x:.3g}" for x in values) + " |" for name, values in nmse.items()]
    return "\n".join(lines)


def _style(label: str) -> dict:
    if label.startswith("nominal"):
        return {"color": "k", "ls": "-", "lw": 2.2}
    if label.startswith("oracle"):
        return {"color": "0.5", "ls": "-", "lw": 2.2}
    if label == FF_PD:
        return {"color": "tab:brown", "ls": ":", "lw": 1.8}
    colour = {"SE": "tab:blue", "GIP": "tab:red"}[label.split("(")[1].split()[0].rstrip(")")]
    dashed = label.startswith("GP-FL-DCE")
    return {"color": colour, "ls": "--" if dashed else "-", "marker": "s" if "residual" in label else "o", "lw": 1.2,
            "alpha": 1.0 if "residual" in label else 0.55}


def _line(ax, xs, values, label, key: str = "error_deg") -> None:
    """One controller's steady-state errors (``key``) over ``xs``; failed runs ringed; the y axis
    logarithmic once it holds a positive value (a window the horizon does not reach has none)."""
    ys = [np.nan if v.get(key) is None else v[key] for v in values]
    ax.plot(xs, ys, label=label, **_style(label))
    failed = [(x, y) for x, y, v in zip(xs, ys, values) if v["failed"] and np.isfinite(y)]
    if failed:
        ax.scatter(*zip(*failed), s=70, facecolors="none", edgecolors=_style(label)["color"], zorder=5)
    if np.any(np.asarray(ys, dtype=float) > 0):
        ax.set_yscale("log")


#: The two rows of :func:`omega_figure`: result key → what it measures.
WINDOWS = {"error_deg": "max |e|, t > 1 s", "early_deg": "max |e|, 1 s < t ≤ 2 s (near the data)"}


def omega_figure(steady: dict, omegas, path) -> Path:
    """Steady-state error against ω for every controller (log-log): one column per experiment, one
    row per window (t > 1 s; 1 s < t ≤ 2 s); failed runs (|e| > 0.25 rad at some time) ringed."""
    fig, axes = figure(len(WINDOWS), len(steady), figsize=(6.5 * len(steady), 4.4 * len(WINDOWS)), squeeze=False)
    for row, (key, what) in enumerate(WINDOWS.items()):
        for ax, (experiment, runs) in zip(axes[row], steady.items()):
            for label, by_omega in runs.items():
                _line(ax, omegas, [_at(by_omega, w) for w in omegas], label, key)
            ax.set_xscale("log")
            ax.set_xticks(omegas, [f"{w:g}" for w in omegas])
            ax.set_xlabel("ω [rad/s]  (Kp = ω², Kd = 2ζω)")
            ax.set_ylabel(f"{what}, worst joint [deg]", fontsize=8)
            ax.set_title(TITLES.get(experiment, experiment))
            ax.grid(alpha=0.3, which="both")
    axes[0, 0].legend(fontsize=7, ncol=2)
    return save(fig, path)


def payload_figure(sweep: dict, path) -> Path:
    """Steady-state error against payload mass: one column per ω, one row per window (as :func:`omega_figure`)."""
    masses, omegas = sweep["masses"], sweep["omegas"]
    fig, axes = figure(len(WINDOWS), len(omegas), figsize=(6.5 * len(omegas), 4.4 * len(WINDOWS)), squeeze=False)
    labels = list(sweep["steady_state"][str(masses[0])])
    for row, (key, what) in enumerate(WINDOWS.items()):
        for ax, omega in zip(axes[row], omegas):
            for label in labels:
                _line(ax, masses, [_at(sweep["steady_state"][str(m)][label], omega) for m in masses], label, key)
            rated = sweep.get("rated_payload")
            ax.set_xlabel("payload mass [kg]" + (f" (rated: {rated:g})" if rated is not None else ""))
            ax.set_ylabel(f"{what}, worst joint [deg]", fontsize=8)
            ax.set_title(f"{TITLES.get(sweep['experiment'], sweep['experiment'])}, ω = {omega:g}")
            ax.grid(alpha=0.3, which="both")
    axes[0, 0].legend(fontsize=7, ncol=2)
    return save(fig, path)


def write_study_report(results: dict, out) -> str:
    """``mismatch.json``, ``steady_state_vs_omega.png`` in ``out``; returns the printed tables."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    omegas = results["config"]["omegas"]
    omega_figure(results["steady_state"], omegas, out / "steady_state_vs_omega.png")
    (out / "mismatch.json").write_text(json.dumps(results, indent=2, default=str))
    return "\n".join([
        f"Model accuracy: nMSE [%] on {results['num_test']} test samples from the true robot "
        f"(noisy torques and accelerations; {results['num_train']} training samples)",
        nmse_table(results["nmse_percent"]),
        "\nSteady-state error: max |e| for t > 1 s, worst joint [deg] (failed: |e| > 0.25 rad at some time)",
        steady_state_table(results["steady_state"], omegas),
        "\nThe same over 1 s < t ≤ 2 s only (the reference still near the training data: |r − q0| ≤ 0.33 rad) [deg]",
        steady_state_table(results["steady_state"], omegas, early=True),
    ])


def write_payload_report(sweep: dict, out) -> str:
    """``payload_sweep.json``, ``steady_state_vs_payload.png`` in ``out``; returns the printed table."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    payload_figure(sweep, out / "steady_state_vs_payload.png")
    (out / "payload_sweep.json").write_text(json.dumps(sweep, indent=2, default=str))
    masses, omegas = sweep["masses"], sweep["omegas"]
    labels = list(sweep["steady_state"][str(masses[0])])
    head = " | ".join(f"{m:g} kg, ω = {w:g}" for w in omegas for m in masses)
    lines = [f"\nSteady-state error [deg] against payload mass ({sweep['experiment']})", f"| controller | {head} |",
             "|---" * (1 + len(omegas) * len(masses)) + "|"]
    for label in labels:
        cells = [_cell(_at(sweep["steady_state"][str(m)][label], w)) for w in omegas for m in masses]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


# ---- the ablation and the target table (gpfl_drake.mismatch.ablation) ----

def _fmt(x: float) -> str:
    return "stopped" if not np.isfinite(x) else f"{x:.3g}"


def _worst(runs: dict) -> dict:
    return {e: {w: max(s["error_deg"] for s in by_seed.values()) for w, by_seed in by_omega.items()} for e, by_omega in runs.items()}


def _per_seed_ratio(runs: dict, nominal: dict, w: str) -> float:
    return max(s["error_deg"] / nominal["no_error"][w][seed]["error_deg"] for seed, s in runs["no_error"][w].items())


def ablation_table(record: dict) -> str:
    """One row per variant: at each ω, the worst max |e| over the seeds, its ratio to nominal FL's
    worst, and the largest ratio seed by seed."""
    omegas = [str(float(w)) for w in record["settings"]["omegas"]]
    nominal_runs = record["baselines"]["nominal FL"]
    nominal = _worst(nominal_runs)["no_error"]
    head = " | ".join(f"ω = {float(w):g}: worst [deg] (÷ nominal; largest per seed)" for w in omegas)
    lines = [f"| variant | lever | controller | samples | {head} | learning [s] |", "|---" * (5 + len(omegas)) + "|"]

    def cells(runs):
        values = _worst(runs)["no_error"]
        return " | ".join(f"{_fmt(values[w])} ({values[w] / nominal[w]:.2f}; {_per_seed_ratio(runs, nominal_runs, w):.2f})" for w in omegas)

    for name, runs in record["baselines"].items():
        lines.append(f"| {name} | baseline | – | – | {cells(runs)} | – |")
    for name, row in record["rows"].items():
        lines.append(f"| {name} | {row['variant']['lever']} | {row['label']} | {row['num_train']} | {cells(row['runs'])} | "
                     f"{row['learning_seconds']:.0f} |")
    return "\n".join(lines)


def _learned_label(record: dict) -> str:
    labels = [k for k in next(iter(record["rows"].values())) if k not in ("nominal FL", "oracle FL")]
    if len(labels) != 1:
        raise ValueError(f"a target record holds one learned controller beside nominal and oracle FL, this one {labels}")
    return labels[0]


def target_table(record: dict) -> str:
    """Per scenario, experiment and ω: nominal FL's and the learned controller's worst max |e| over
    the seeds, their ratio, and whether it is at most 1/2 (the target); the oracle's beside."""
    label = _learned_label(record)
    lines = [f"| scenario | experiment | ω | nominal FL [deg] | {label} [deg] | ratio | ≤ 1/2 | largest per-seed ratio | "
             "runs failed (nominal / learned) | oracle FL [deg] |", "|---" * 10 + "|"]
    for scenario, entry in record["rows"].items():
        worst = {k: _worst(v) for k, v in entry.items()}
        for experiment in worst["nominal FL"]:
            for w in worst["nominal FL"][experiment]:
                n, g, o = (worst[k][experiment][w] for k in ("nominal FL", label, "oracle FL"))
                ok = "**yes**" if g <= 0.5 * n else "no"
                seeds = {k: entry[k][experiment][w] for k in ("nominal FL", label)}
                per_seed = max(seeds[label][s]["error_deg"] / seeds["nominal FL"][s]["error_deg"] for s in seeds[label])
                failed = " / ".join(str(sum(r["failed"] for r in seeds[k].values())) for k in ("nominal FL", label))
                lines.append(f"| {scenario} | {experiment.replace('_', ' ')} | {float(w):g} | {_fmt(n)} | {_fmt(g)} | {g / n:.2f} | {ok} | "
                             f"{per_seed:.2f} | {failed} | {_fmt(o)} |")
    return "\n".join(lines)


def ablation_figure(record: dict, path) -> Path:
    """The ratio to nominal FL (worst over seeds) of every variant at each ω, horizontal bars; the target 1/2 dashed."""
    omegas = [str(float(w)) for w in record["settings"]["omegas"]]
    nominal = _worst(record["baselines"]["nominal FL"])["no_error"]
    names = ["oracle FL", *record["rows"]]
    fig, ax = figure(figsize=(8.5, 0.42 * len(names) + 1.5))
    y = np.arange(len(names))
    for i, w in enumerate(omegas):
        runs = [record["baselines"]["oracle FL"]] + [row["runs"] for row in record["rows"].values()]
        ratios = [min(_worst(r)["no_error"][w] / nominal[w], 5.0) for r in runs]
        ax.barh(y + (i - 0.5) * 0.38, ratios, height=0.38, label=f"ω = {float(w):g}")
    ax.axvline(0.5, color="k", ls="--", lw=1, label="target: 1/2")
    ax.axvline(1.0, color="0.5", ls=":", lw=1)
    ax.set_yticks(y, names, fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel("worst max |e| (t > 1 s, seeds 0-3) ÷ nominal FL's  (clipped at 5)")
    ax.set_title("Ablation, default scenario, experiment 1")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, axis="x")
    return save(fig, path)


def target_figure(record: dict, path) -> Path:
    """Per-seed max |e| of nominal FL, the learned controller and the oracle: one panel per scenario × experiment."""
    rows = record["rows"]
    label = _learned_label(record)
    experiments = list(next(iter(rows.values()))["nominal FL"])
    fig, axes = figure(len(rows), len(experiments), figsize=(6 * len(experiments), 3.6 * len(rows)), squeeze=False)
    for r, (scenario, entry) in enumerate(rows.items()):
        for c, experiment in enumerate(experiments):
            ax = axes[r, c]
            for k, (name, style) in enumerate((("nominal FL", "k"), (label, "tab:red"), ("oracle FL", "0.6"))):
                by_omega = entry[name][experiment]
                xs, ys = [], []
                for i, (w, by_seed) in enumerate(by_omega.items()):
                    for j, s in enumerate(by_seed.values()):
                        xs.append(i * 5 + j + 0.25 * (k - 1))
                        ys.append(s["error_deg"])
                ax.scatter(xs, ys, color=style, s=22, label=name)
            ticks = [(i * 5 + j, f"ω={float(w):g}\ns{seed}") for i, (w, by_seed) in enumerate(entry["nominal FL"][experiment].items())
                     for j, seed in enumerate(by_seed)]
            ax.set_xticks([t for t, _ in ticks], [s for _, s in ticks], fontsize=7)
            ax.set_yscale("log")
            ax.set_ylabel("max |e|, t > 1 s [deg]")
            ax.set_title(f"{scenario}: {TITLES.get(experiment, experiment)}", fontsize=9)
            ax.grid(alpha=0.3, which="both")
    axes[0, 0].legend(fontsize=7)
    return save(fig, path)


def coverage_table(record: dict) -> str:
    """Per data set: the distance from each seed's task states to the nearest training sample, median (95th percentile)."""
    seeds = [str(s) for s in record["settings"]["seeds"]]
    lines = ["| data, samples | " + " | ".join(f"seed {s}" for s in seeds) + " |", "|---" * (1 + len(seeds)) + "|"]
    for key, by_seed in record.get("coverage", {}).items():
        lines.append(f"| {key} | " + " | ".join(f"{by_seed[s]['median']:.2f} ({by_seed[s]['p95']:.2f})" for s in seeds) + " |")
    return "\n".join(lines)


def write_ablation_report(record: dict, out) -> str:
    out = Path(out)
    ablation_figure(record, out / "mismatch_ablation.png")
    return "Ablation (default scenario, experiment 1, worst over seeds " + ", ".join(map(str, record["settings"]["seeds"])) + \
        "): max |e| for t > 1 s, worst joint [deg]\n" + ablation_table(record) + \
        "\n\nDistance from the task's states (t > 1 s) to the nearest training sample, in task standard deviations: median (95 %)\n" + \
        coverage_table(record)


def write_target_report(record: dict, out, name: str = "targets") -> str:
    """The per-seed figure ``out/mismatch_<name>.png`` and the table (returned)."""
    out = Path(out)
    target_figure(record, out / f"mismatch_{name}.png")
    return "Targets (worst over seeds " + ", ".join(map(str, record["settings"]["seeds"])) + "): max |e| for t > 1 s [deg]\n" + \
        target_table(record)


def _ordered(rows: list[dict]) -> list[str]:
    """The experiments of ``rows`` in the order of :data:`TITLES` (experiment 1 first)."""
    present = {r["experiment"] for r in rows}
    return [e for e in TITLES if e in present] + sorted(present - set(TITLES))


def episodes_table(records: dict, factor: float = 3.0) -> str:
    """The episodic loop's learning curve as a table: per scenario, experiment and ω, the learned
    controller's worst evaluation seed after each episode and the one-shot row's (failed seeds
    named), nominal FL's and the oracle's; the last episode against ``factor`` × the oracle with
    no failure on a seed where the oracle tracks."""
    lines = []
    for scenario, record in records.items():
        rows = summary(record, factor)
        labels = list(dict.fromkeys(r["episode"] for r in rows))
        if not lines:
            head = ["scenario", "experiment", "ω", "nominal FL"] + [f"episode {x}" if x != "one-shot" else "one-shot" for x in labels]
            head += ["oracle FL", "last episode / oracle", f"≤ {factor:g}× oracle, no failure"]
            lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for experiment in _ordered(rows):
            for w in sorted({r["omega"] for r in rows}):
                cell = {r["episode"]: r for r in rows if r["experiment"] == experiment and r["omega"] == w}
                values = [_fmt(cell[x]["error_deg"]) + (f" (fails: {', '.join(map(str, cell[x]['failed']))})" if cell[x]["failed"] else "")
                          for x in labels]
                last = cell[[x for x in labels if x != "one-shot"][-1]]
                lines.append(f"| {scenario} | {TITLES[experiment].split(' (')[0]} | {w:g} | {_fmt(last['nominal_deg'])} | " + " | ".join(values)
                             + f" | {_fmt(last['oracle_deg'])} | {last['ratio']:.2g} | {'**yes**' if last['meets'] else 'no'} |")
    return "\n".join(lines)


def episodes_figure(records: dict, path, factor: float = 3.0) -> Path:
    """Worst-seed steady-state error against episode, with the nominal-FL and oracle lines and the
    ``factor`` × oracle target; one panel per scenario × experiment, one colour per ω; the one-shot
    row as a marker after the last episode; failed cells ringed."""
    experiments = _ordered([r for rec in records.values() for r in summary(rec, factor)])
    fig, axes = figure(len(records), len(experiments), figsize=(6 * len(experiments), 3.8 * len(records)), squeeze=False)
    colours = ["tab:red", "tab:blue", "tab:green", "tab:purple"]
    for r, (scenario, record) in enumerate(records.items()):
        rows = summary(record, factor)
        omegas = sorted({x["omega"] for x in rows})
        for c, experiment in enumerate(experiments):
            ax = axes[r, c]
            for colour, w in zip(colours, omegas):
                cell = [x for x in rows if x["experiment"] == experiment and x["omega"] == w]
                curve = [x for x in cell if x["episode"] != "one-shot"]
                xs = [int(x["episode"]) for x in curve]
                ax.plot(xs, [x["error_deg"] for x in curve], color=colour, marker="o", label=f"on the task, ω = {w:g}")
                bad = [(int(x["episode"]), x["error_deg"]) for x in curve if x["failed"]]
                if bad:
                    ax.scatter(*zip(*bad), s=90, facecolors="none", edgecolors=colour, zorder=5)
                ax.axhline(curve[0]["nominal_deg"], color=colour, ls="-", lw=2.5, alpha=0.35, label=f"nominal FL, ω = {w:g}")
                ax.axhline(curve[0]["oracle_deg"], color=colour, ls=":", lw=1.5, label=f"oracle FL, ω = {w:g}")
                ax.axhline(factor * curve[0]["oracle_deg"], color=colour, ls="--", lw=1.0, alpha=0.6, label=f"{factor:g}× oracle")
                shot = [x for x in cell if x["episode"] == "one-shot"]
                if shot:
                    ax.scatter([max(xs) + 0.5], [shot[0]["error_deg"]], marker="D", color=colour, s=40, label=f"one-shot, ω = {w:g}")
            ax.set_yscale("log")
            ax.set_xlabel("episode (0: data from nominal FL)")
            ax.set_ylabel("worst evaluation seed, max |e|, t > 1 s [deg]", fontsize=8)
            ax.set_title(f"{scenario}: {TITLES.get(experiment, experiment)}", fontsize=9)
            ax.grid(alpha=0.3, which="both")
    axes[0, 0].legend(fontsize=6, ncol=2)
    return save(fig, path)


def write_episodes_report(records: dict, out, factor: float = 3.0) -> str:
    """The table and ``out/episodes.png`` of :func:`~gpfl_drake.mismatch.episodes.run_episodes`'s records (by scenario)."""
    episodes_figure(records, Path(out) / "episodes.png", factor)
    return "Learning on the task: worst evaluation seed, max |e| for t > 1 s [deg]\n" + episodes_table(records, factor)
