"""Tables (markdown), figures (PNG) and JSON of the mismatch study; plain results, no simulation."""

from __future__ import annotations

import json
from pathlib import Path

from gpfl_drake.plotting import _save  # first: it selects matplotlib's headless backend

import matplotlib.pyplot as plt  # noqa: E402

import numpy as np  # noqa: E402

from gpfl_drake.mismatch.study import FF_PD  # noqa: E402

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
    fig, axes = plt.subplots(len(WINDOWS), len(steady), figsize=(6.5 * len(steady), 4.4 * len(WINDOWS)), squeeze=False)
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
    return _save(fig, path)


def payload_figure(sweep: dict, path) -> Path:
    """Steady-state error against payload mass: one column per ω, one row per window (as :func:`omega_figure`)."""
    masses, omegas = sweep["masses"], sweep["omegas"]
    fig, axes = plt.subplots(len(WINDOWS), len(omegas), figsize=(6.5 * len(omegas), 4.4 * len(WINDOWS)), squeeze=False)
    labels = list(sweep["steady_state"][str(masses[0])])
    for row, (key, what) in enumerate(WINDOWS.items()):
        for ax, omega in zip(axes[row], omegas):
            for label in labels:
                _line(ax, masses, [_at(sweep["steady_state"][str(m)][label], omega) for m in masses], label, key)
            ax.set_xlabel("payload mass [kg] (rated: 14)")
            ax.set_ylabel(f"{what}, worst joint [deg]", fontsize=8)
            ax.set_title(f"{TITLES.get(sweep['experiment'], sweep['experiment'])}, ω = {omega:g}")
            ax.grid(alpha=0.3, which="both")
    axes[0, 0].legend(fontsize=7, ncol=2)
    return _save(fig, path)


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
