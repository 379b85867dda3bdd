"""The main job's report: metrics, diagnostics, tables (markdown), figures (PNG) and metrics.json.

Used by ``examples/track.py`` and ``examples/learn.py``; everything here works on plain results
(:class:`~gpfl_drake.experiments.TrackingResult`), no simulation.
"""

from __future__ import annotations

import json
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from gpfl_drake.app.controllers import EXACT, EXPERIMENTS, SUPERVISED
from gpfl_drake.metrics import tracking_metrics
from gpfl_drake.paper.diagnostics import run_diagnostics
from gpfl_drake.paper.numbers import PAPER_NMSE, PAPER_TRACKING
from gpfl_drake.paper.study import supervised_replay
from gpfl_drake.plotting import error_boxplot, plot_tracking

DEG = 180.0 / np.pi

#: The paper's figure selections: Fig. 3-4 (experiment 1) and Fig. 5 (experiment 2).
PAPER_FIGURES = {
    "no_error": (["GP-FL (SE)", "GP-FL (GIP)", "GP-FL-DCE (SE)"], {"q": "3", "tau": "4"}),
    "initial_error": ([EXACT, "GP-FL (GIP)", "GP-FL-DCE (SE)"], {"error": "5"}),
}


def study_metrics(results: dict) -> dict:
    """``{experiment: {label: tracking_metrics}}`` of :func:`~gpfl_drake.paper.study.run_study`'s results."""
    return {e: {label: tracking_metrics(r.t, r.error, r.tau) for label, r in runs.items()} for e, runs in results.items()}


def study_diagnostics(results: dict, metrics: dict, models: dict, true_model, q0) -> dict:
    """``{experiment: {label: run_diagnostics}}`` for every GP run (those with a kernel in ``models``)."""
    out = {}
    for experiment, runs in results.items():
        for label, r in runs.items():
            if r.kernel in models:
                out.setdefault(experiment, {})[label] = run_diagnostics(
                    r, models[r.kernel], true_model, q0, metrics[experiment][label]["failure_time"])
    return out


def per_joint_table(title: str, m: dict) -> str:
    """Per-joint RMS and max error, late max error and peak torque of one run, as markdown."""
    n = len(m["rms_error"])
    lines = [f"\n{title}", "| joint | RMS e [deg] | max |e| [deg] | max |e|, t > 1 s [deg] | peak |τ| [N·m] |", "|---|---|---|---|---|"]
    for j in range(n):
        late = m["max_error_after"][j]
        late = "–" if late is None else f"{late * DEG:.4f}"
        lines.append(f"| {j + 1} | {m['rms_error'][j] * DEG:.4f} | {m['max_error'][j] * DEG:.4f} | {late} | {m['peak_torque'][j]:.1f} |")
    return "\n".join(lines)


def summary_table(results: dict, metrics: dict) -> str:
    """One row per run: failure, late max error (worst joint), RMS error, peak torque, real-time factor, the paper's finding."""
    lines = ["| experiment | controller | failed (first t) | max |e|, t > 1 s [deg] (worst joint) | RMS e [deg] (mean over joints) | peak |τ| [N·m] | real-time factor | paper |",
             "|---|---|---|---|---|---|---|---|---|"]
    for experiment, runs in results.items():
        for label, r in runs.items():
            m = metrics[experiment][label]
            paper = PAPER_TRACKING.get((experiment, r.controller, r.kernel), "baseline (eq. 4)" if r.controller == EXACT else "not in the paper")
            failed = f"yes ({m['failure_time']:.3f} s)" if m["failed"] else "no"
            after = np.asarray(m["max_error_after"], dtype=float)
            late = f"{np.max(after) * DEG:.3f} (j{int(np.argmax(after)) + 1})" if np.all(np.isfinite(after)) else "– (horizon ≤ 1 s)"
            lines.append(f"| {experiment} | {label} | {failed} | {late} | {np.mean(m['rms_error']) * DEG:.3f} | "
                         f"{max(m['peak_torque']):.0f} | {r.realtime_factor:.1f} | {paper} |")
    return "\n".join(lines)


def diagnostics_table(diagnostics: dict) -> str:
    """The diagnostics of :func:`study_diagnostics` as markdown."""
    lines = ["| experiment | run | left training range at [s] | min eig(M⁻¹M̂) | first eig < 0.5 at [s] | max |q − q0| [rad] (training) | max |q̇| [rad/s] (training) |",
             "|---|---|---|---|---|---|---|"]
    for experiment, runs in diagnostics.items():
        for label, d in runs.items():
            t_exit = "never" if d["left_training_range_at"] is None else f"{d['left_training_range_at']:.3f}"
            t_low = "never" if d["first_time_min_eig_below_0.5"] is None else f"{d['first_time_min_eig_below_0.5']:.2f}"
            lines.append(f"| {experiment} | {label} | {t_exit} | {d['min_eig_Minv_Mhat_before_failure']:.3f} | {t_low} | "
                         f"{d['max_abs_q_minus_q0_until_failure']:.2f} ({d['train_max_abs_q_minus_q0']:.2f}) | "
                         f"{d['max_abs_v_until_failure']:.1f} ({d['train_max_abs_v']:.1f}) |")
    return "\n".join(lines)


def supervision_records(results: dict, metrics: dict, models: dict, base) -> dict:
    """``{experiment: {label: record}}`` for every supervised run (:data:`~gpfl_drake.app.controllers.SUPERVISED`):
    its switches (time, from, to, score; :func:`~gpfl_drake.paper.study.supervised_replay`), their
    number, its failure time, and the failure time of the unsupervised GP-FL run with the same
    kernel in the same experiment (when the study ran it). Empty when no run was supervised."""
    out = {}
    for experiment, runs in results.items():
        for label, r in runs.items():
            if r.controller != SUPERVISED or r.kernel not in models:
                continue
            config = replace(base, initial_error=EXPERIMENTS[experiment])
            replay = supervised_replay(r, models[r.kernel], config)
            plain = metrics[experiment].get(f"GP-FL ({r.kernel.upper()})")
            first = replay.switches[0].time if replay.switches else None
            failure = None if plain is None else plain["failure_time"]
            out.setdefault(experiment, {})[label] = {
                "switches": [{"time": s.time, "from": s.source, "to": s.target, "score": s.score} for s in replay.switches],
                "num_switches": len(replay.switches),
                "failure_time": metrics[experiment][label]["failure_time"],
                "unsupervised_failure_time": failure,
                "first_switch_before_unsupervised_failure": None if failure is None or first is None else first < failure,
                "fraction_in_mode": [float(np.mean(replay.mode == j)) for j in range(int(replay.mode.max()) + 1)],
            }
    return out


def supervision_table(supervision: dict) -> str:
    """The records of :func:`supervision_records` as markdown: switch times against the unsupervised failure."""
    lines = ["| experiment | run | failed | switches (t [s]: from → to, score) | unsupervised GP-FL failed at [s] |", "|---|---|---|---|---|"]
    for experiment, runs in supervision.items():
        for label, rec in runs.items():
            switches = "; ".join(f"{s['time']:.3f}: {s['from']} → {s['to']} ({s['score']:.3g})" for s in rec["switches"]) or "none"
            failed = "no" if rec["failure_time"] is None else f"yes ({rec['failure_time']:.3f} s)"
            plain = "–" if rec["unsupervised_failure_time"] is None else f"{rec['unsupervised_failure_time']:.3f}"
            lines.append(f"| {experiment} | {label} | {failed} | {switches} | {plain} |")
    return "\n".join(lines)


def tracking_figures(results: dict, out: Path) -> list[Path]:
    """Every run per experiment (``{experiment}_{joints,torques,errors}.png``) and the paper's
    selections (``paper_{experiment}_{q,tau,error}.png``, as its Fig. 3-5)."""
    out = Path(out)
    paths = []
    for experiment, runs in results.items():
        every = list(runs.values())
        for quantity, stem, what in (("q", "joints", "Joint trajectories"), ("tau", "torques", "Joint torques"), ("error", "errors", "Tracking errors")):
            paths.append(plot_tracking(every, out / f"{experiment}_{stem}.png", quantity, f"{what}, {experiment}"))
        labels, figures = PAPER_FIGURES.get(experiment, ([], {}))
        chosen = [runs[k] for k in labels if k in runs]
        if chosen:
            for quantity, number in figures.items():
                paths.append(plot_tracking(chosen, out / f"paper_{experiment}_{quantity}.png", quantity, f"As paper Fig. {number}: {experiment}"))
    return paths


def write_tracking_report(results: dict, models: dict, true_model, base, out: Path, extra: dict | None = None,
                          learning=None, coverage=None) -> str:
    """Metrics, diagnostics, figures and ``metrics.json`` of a study in ``out``; returns the printed report.

    ``learning``: the :class:`~gpfl_drake.app.learning.LearningConfig` the models were trained
    with (its data protocol goes into the report); ``coverage``: the training data against this
    run's reference (:func:`~gpfl_drake.paper.study.data_coverage`).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    metrics = study_metrics(results)
    diagnostics = study_diagnostics(results, metrics, models, true_model, base.q0) if models else {}
    tracking_figures(results, out)
    frequencies = ", ".join(f"{f:.2f}" for f in base.reference().frequencies)
    parts = [f"reference seed {base.seed}: F_j = {frequencies} Hz"]
    if learning is not None:
        parts.append(f"training data: seed {learning.train_seed}, {learning.duration:g} s, amplitude {learning.amplitude:g} rad "
                     f"({learning.amplitude_measure}), {learning.limit_margin:g} rad from the joint limits")
    if coverage is not None:
        parts += ["\nTraining data against this reference (positions to cover: the reference's, limit margin in)", coverage.table(base.q0)]
    parts += [per_joint_table(f"exact-model FL, {e} (e0 = {EXPERIMENTS[e]} rad)", metrics[e][EXACT]) for e in results if EXACT in metrics[e]]
    parts += ["\nResults (failure: |e| > 0.25 rad on any joint; real-time factor: simulated s per wall s)", summary_table(results, metrics)]
    if diagnostics:
        parts += ["\nDiagnostics (state leaves the training inputs' range; smallest eigenvalue of M⁻¹M̂ along the run, up to failure)",
                  diagnostics_table(diagnostics)]
    supervision = supervision_records(results, metrics, models, base) if models else {}
    if supervision:
        parts += ["\nSupervision (modes: 0 = GP-FL, 1 = GP-FL-DCE with PD M̂; switches replayed from the run's inputs)",
                  supervision_table(supervision)]
    report = {"config": {"seed": base.seed, "duration": base.duration, "omega": base.omega, "zeta": base.zeta,
                         "frequencies": base.reference().frequencies.tolist()},
              **(extra or {}), "metrics": metrics, "diagnostics": diagnostics,
              **({"learning": _learning_record(learning)} if learning is not None else {}),
              **({"coverage": coverage.to_dict()} if coverage is not None else {}),
              "realtime_factor": {e: {label: r.realtime_factor for label, r in runs.items()} for e, runs in results.items()},
              **({"supervision": supervision} if supervision else {})}
    (out / "metrics.json").write_text(json.dumps(report, indent=2))
    return "\n".join(parts)


def _learning_record(learning) -> dict:
    """The data protocol and training settings of a LearningConfig, JSON-able."""
    return {k: v for k, v in asdict(learning).items() if k != "plant"}


def nmse_table(evaluations: dict, num_joints: int) -> str:
    """nMSE [%] per joint, ours beside the paper's: ``evaluations`` maps a kernel to its nMSE [n]."""
    lines = ["| model | " + " | ".join(f"τ{j + 1}" for j in range(num_joints)) + " |", "|---|" + "---|" * num_joints]
    for kernel, nmse in evaluations.items():
        lines.append(f"| {kernel.upper()} (ours) | " + " | ".join(f"{v:.4f}" for v in nmse) + " |")
        lines.append(f"| {kernel.upper()} (paper) | " + " | ".join(f"{v:.2f}" for v in PAPER_NMSE[kernel]) + " |")
    return "\n".join(lines)


def write_learning_report(config, evaluations: dict, models: dict, out: Path, seconds: float) -> list[Path]:
    """``nmse.json`` and the boxplot of absolute errors (paper Fig. 2) in ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    report = {"config": repr(config), "models": {
        kernel: {"nmse_percent": ev["nmse"].tolist(), "paper_nmse_percent": list(PAPER_NMSE[kernel]),
                 "train_seconds": models[kernel].info.get("train_seconds"), "iterations": models[kernel].info.get("iterations")}
        for kernel, ev in evaluations.items()}, "seconds": seconds}
    (out / "nmse.json").write_text(json.dumps(report, indent=2))
    figure = error_boxplot({k.upper(): ev["abs_error"] for k, ev in evaluations.items()}, out / "abs_errors_boxplot.png")
    return [out / "nmse.json", figure]
