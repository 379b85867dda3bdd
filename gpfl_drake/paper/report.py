"""The main job's report: metrics, diagnostics, tables (markdown), figures (PNG) and metrics.json.

Used by ``examples/track.py`` and ``examples/learn.py``; everything here works on plain results
(:class:`~gpfl_drake.experiments.TrackingResult`), no simulation.

Every number is in its joint's unit (:func:`~gpfl_drake.metrics.joint_units`): tracking errors in
degrees on a revolute joint and in millimetres on a prismatic one, efforts in N·m and N, the
protocol's amplitudes and margins in rad and m. Where a robot's joints mix types, each column or
row says which unit it holds. The paper's numbers (its nMSE table and its findings) go beside runs
of the robot it measured only, the KUKA LBR iiwa 14 (:func:`is_paper_robot`); a report on another
robot names that robot and its joints' units instead.
"""

from __future__ import annotations

import json
from dataclasses import asdict, replace
from os import PathLike
from pathlib import Path

import numpy as np

from gpfl_drake.app.controllers import EXACT, EXPERIMENTS, SUPERVISED
from gpfl_drake.metrics import FAILURE_BOUND, JOINT_UNITS, joint_units, tracking_metrics
from gpfl_drake.paper.diagnostics import max_by_type, run_diagnostics
from gpfl_drake.paper.numbers import PAPER_NMSE, PAPER_TRACKING
from gpfl_drake.paper.study import supervised_replay
from gpfl_drake.plotting import error_boxplot, plot_tracking
from gpfl_drake.robot import RobotDescription, load_robot

#: The shipped robot the paper's numbers go with: the KUKA LBR iiwa 14 R820 (the paper measured a
#: PyBullet model of an iiwa).
PAPER_ROBOT = "iiwa14"

#: The paper's figure selections: Fig. 3-4 (experiment 1) and Fig. 5 (experiment 2).
PAPER_FIGURES = {
    "no_error": (["GP-FL (SE)", "GP-FL (GIP)", "GP-FL-DCE (SE)"], {"q": "3", "tau": "4"}),
    "initial_error": ([EXACT, "GP-FL (GIP)", "GP-FL-DCE (SE)"], {"error": "5"}),
}


def is_paper_robot(robot) -> bool:
    """Whether ``robot`` (a :class:`~gpfl_drake.robot.RobotDescription`, or a name or YAML path for
    :func:`~gpfl_drake.robot.load_robot`) is the robot of the paper's numbers: its model file is
    the shipped iiwa 14's (:data:`PAPER_ROBOT`), whatever its ``q0``, gains or name."""
    mine = load_robot(robot).model_file.resolve()
    return mine == load_robot(PAPER_ROBOT).model_file.resolve()


def _types(robot_or_types) -> tuple[str, ...]:
    """Joint types of a RobotDescription, or the sequence of types itself."""
    if isinstance(robot_or_types, RobotDescription):
        return robot_or_types.facts.joint_types
    return tuple(robot_or_types)


def _kinds(joint_types) -> list[str]:
    """The joint types present, in the order of their first joint (an unknown type refused by name)."""
    joint_units(joint_types)
    return list(dict.fromkeys(joint_types))


def in_joint_units(value: str, joint_types, unit: str = "position") -> str:
    """``value`` (text) with the unit it has on the robot's joints: ``"0.1 rad"`` on an all-revolute
    robot, ``"0.1 m"`` on an all-prismatic one, ``"0.1 m on prismatic, 0.1 rad on revolute joints"``
    where they mix (the types in the order of their first joint). ``unit``: a field of
    :class:`~gpfl_drake.metrics.JointUnits` ("position", "velocity", "effort", "display")."""
    kinds = _kinds(joint_types)
    if len(kinds) == 1:
        return f"{value} {getattr(JOINT_UNITS[kinds[0]], unit)}"
    return ", ".join(f"{value} {getattr(JOINT_UNITS[k], unit)} on {k}" for k in kinds) + " joints"


def robot_line(robot: RobotDescription) -> str:
    """The robot's name and its joints' units, one line: what a report on a robot other than the
    paper's starts with."""
    facts = robot.facts
    groups = []
    for kind in _kinds(facts.joint_types):
        idx = [j for j, t in enumerate(facts.joint_types) if t == kind]
        u = JOINT_UNITS[kind]
        groups.append(f"{kind} joint{'s' if len(idx) > 1 else ''} {', '.join(str(j + 1) for j in idx)} "
                      f"({', '.join(facts.joint_names[j] for j in idx)}) in {u.position}, {u.velocity}, {u.effort} "
                      f"(errors shown in {u.display})")
    return f"robot {robot.name}: " + "; ".join(groups)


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


def per_joint_table(title: str, m: dict, joint_types) -> str:
    """Per-joint RMS and max error, late max error and peak torque of one run, as markdown.

    ``joint_types`` (or a RobotDescription) sets each joint's units: errors in deg or mm, efforts in
    N·m or N; where the types mix, the header names none and each row names its joint's.
    """
    joint_types = _types(joint_types)
    units = joint_units(joint_types)
    n = len(m["rms_error"])
    if len(units) != n:
        raise ValueError(f"joint_types has {len(units)} entries, the metrics have {n} joints")
    kinds = _kinds(joint_types)
    if len(kinds) == 1:
        u = units[0]
        header = f"| joint | RMS e [{u.display}] | max |e| [{u.display}] | max |e|, t > 1 s [{u.display}] | peak |τ| [{u.effort}] |"
    else:
        header = "| joint [e, τ] | RMS e | max |e| | max |e|, t > 1 s | peak |τ| |"
    lines = [f"\n{title}", header, "|---|---|---|---|---|"]
    for j, u in enumerate(units):
        late = m["max_error_after"][j]
        late = "–" if late is None else f"{late * u.scale:.4f}"
        joint = f"{j + 1}" if len(kinds) == 1 else f"{j + 1} [{u.display}, {u.effort}]"
        lines.append(f"| {joint} | {m['rms_error'][j] * u.scale:.4f} | {m['max_error'][j] * u.scale:.4f} | {late} | {m['peak_torque'][j]:.1f} |")
    return "\n".join(lines)


def summary_table(results: dict, metrics: dict, robot) -> str:
    """One row per run: failure, late max error (worst joint), RMS error, peak torque, real-time
    factor, and, on the paper's robot (:func:`is_paper_robot`), the paper's finding.

    ``robot``: the RobotDescription the runs are of (or a name for ``load_robot``). Where its joints
    mix types, the error and torque columns come once per type (worst joint, mean and peak over the
    joints of that type, each in its unit).
    """
    robot = load_robot(robot)
    joint_types = robot.facts.joint_types
    kinds = _kinds(joint_types)
    paper = is_paper_robot(robot)
    joints = {k: np.flatnonzero(np.asarray(joint_types) == k) for k in kinds}
    of = {k: "" if len(kinds) == 1 else f"{k} " for k in kinds}  # "(worst joint)" or "(worst prismatic joint)"
    header = ([f"max |e|, t > 1 s [{JOINT_UNITS[k].display}] (worst {of[k]}joint)" for k in kinds]
              + [f"RMS e [{JOINT_UNITS[k].display}] (mean over {of[k]}joints)" for k in kinds]
              + [f"peak |τ| [{JOINT_UNITS[k].effort}]" + (f" ({k} joints)" if of[k] else "") for k in kinds])
    columns = ["experiment", "controller", "failed (first t)", *header, "real-time factor", *(["paper"] if paper else [])]
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for experiment, runs in results.items():
        for label, r in runs.items():
            m = metrics[experiment][label]
            failed = f"yes ({m['failure_time']:.3f} s)" if m["failed"] else "no"
            after = np.array([np.nan if x is None else x for x in m["max_error_after"]], dtype=float)
            rms, peak = np.asarray(m["rms_error"], dtype=float), np.asarray(m["peak_torque"], dtype=float)
            late, mean, top = [], [], []
            for k in kinds:
                scale, idx = JOINT_UNITS[k].scale, joints[k]
                if np.all(np.isfinite(after[idx])):
                    worst = idx[np.argmax(after[idx])]
                    late.append(f"{after[worst] * scale:.3f} (j{worst + 1})")
                else:
                    late.append("– (horizon ≤ 1 s)")
                mean.append(f"{np.mean(rms[idx]) * scale:.3f}")
                top.append(f"{np.max(peak[idx]):.0f}")
            cells = [experiment, label, failed, *late, *mean, *top, f"{r.realtime_factor:.1f}"]
            if paper:
                cells.append(PAPER_TRACKING.get((experiment, r.controller, r.kernel),
                                                "baseline (eq. 4)" if r.controller == EXACT else "not in the paper"))
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def diagnostics_table(diagnostics: dict, joint_types) -> str:
    """The diagnostics of :func:`study_diagnostics` as markdown.

    ``joint_types`` (or a RobotDescription) sets the units of the position and velocity columns
    (rad and rad/s, m and m/s); where the types mix, those columns come once per type, each the
    largest over the joints of that type.
    """
    joint_types = _types(joint_types)
    kinds = _kinds(joint_types)
    of = {k: "" if len(kinds) == 1 else f", {k} joints" for k in kinds}
    header = ([f"max |q − q0| [{JOINT_UNITS[k].position}] (training){of[k]}" for k in kinds]
              + [f"max |q̇| [{JOINT_UNITS[k].velocity}] (training){of[k]}" for k in kinds])
    columns = ["experiment", "run", "left training range at [s]", "min eig(M⁻¹M̂)", "first eig < 0.5 at [s]", *header]
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]

    def by_type(d: dict, key: str) -> dict:
        if len(kinds) == 1:
            return {kinds[0]: d[key]}
        return max_by_type(d[f"{key}_per_joint"], joint_types)

    for experiment, runs in diagnostics.items():
        for label, d in runs.items():
            t_exit = "never" if d["left_training_range_at"] is None else f"{d['left_training_range_at']:.3f}"
            t_low = "never" if d["first_time_min_eig_below_0.5"] is None else f"{d['first_time_min_eig_below_0.5']:.2f}"
            q, q_train = by_type(d, "max_abs_q_minus_q0_until_failure"), by_type(d, "train_max_abs_q_minus_q0")
            v, v_train = by_type(d, "max_abs_v_until_failure"), by_type(d, "train_max_abs_v")
            cells = ([experiment, label, t_exit, f"{d['min_eig_Minv_Mhat_before_failure']:.3f}", t_low]
                     + [f"{q[k]:.2f} ({q_train[k]:.2f})" for k in kinds] + [f"{v[k]:.1f} ({v_train[k]:.1f})" for k in kinds])
            lines.append("| " + " | ".join(cells) + " |")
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


def tracking_figures(results: dict, out: Path, joint_types) -> list[Path]:
    """Every run per experiment (``{experiment}_{joints,torques,errors}.png``) and the paper's
    selections (``paper_{experiment}_{q,tau,error}.png``, as its Fig. 3-5). ``joint_types`` (or a
    RobotDescription) sets each panel's unit (:func:`~gpfl_drake.plotting.plot_tracking`)."""
    joint_types = _types(joint_types)
    out = Path(out)
    paths = []
    for experiment, runs in results.items():
        every = list(runs.values())
        for quantity, stem, what in (("q", "joints", "Joint trajectories"), ("tau", "torques", "Joint torques"), ("error", "errors", "Tracking errors")):
            paths.append(plot_tracking(every, out / f"{experiment}_{stem}.png", quantity, f"{what}, {experiment}", joint_types=joint_types))
        labels, figures = PAPER_FIGURES.get(experiment, ([], {}))
        chosen = [runs[k] for k in labels if k in runs]
        if chosen:
            for quantity, number in figures.items():
                paths.append(plot_tracking(chosen, out / f"paper_{experiment}_{quantity}.png", quantity, f"As paper Fig. {number}: {experiment}",
                                           joint_types=joint_types))
    return paths


def write_tracking_report(results: dict, models: dict, true_model, base, out: Path, extra: dict | None = None,
                          learning=None, coverage=None) -> str:
    """Metrics, diagnostics, figures and ``metrics.json`` of a study in ``out``; returns the printed report.

    The robot is ``base.plant.robot``: its joint types set the units; a robot other than the
    paper's (:func:`is_paper_robot`) is named in the report's first line, with its joints' units,
    and gets no paper column. ``learning``: the :class:`~gpfl_drake.app.learning.LearningConfig`
    the models were trained with (its data protocol goes into the report); ``coverage``: the
    training data against this run's reference (:func:`~gpfl_drake.paper.study.data_coverage`).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    robot = base.plant.robot
    types = robot.facts.joint_types
    metrics = study_metrics(results)
    diagnostics = study_diagnostics(results, metrics, models, true_model, base.q0) if models else {}
    tracking_figures(results, out, types)
    frequencies = ", ".join(f"{f:.2f}" for f in base.reference().frequencies)
    parts = [] if is_paper_robot(robot) else [robot_line(robot)]
    parts.append(f"reference seed {base.seed}: F_j = {frequencies} Hz")
    if learning is not None:
        parts.append(f"training data: seed {learning.train_seed}, {learning.duration:g} s, amplitude {in_joint_units(f'{learning.amplitude:g}', types)} "
                     f"({learning.amplitude_measure}), {in_joint_units(f'{learning.limit_margin:g}', types)} from the joint limits")
    if coverage is not None:
        parts += ["\nTraining data against this reference (positions to cover: the reference's, limit margin in)", coverage.table(base.q0)]
    parts += [per_joint_table(f"exact-model FL, {e} (e0 = {in_joint_units(EXPERIMENTS[e], types)})", metrics[e][EXACT], types)
              for e in results if EXACT in metrics[e]]
    kinds = _kinds(types)
    bound = f"|e| > {FAILURE_BOUND:g} {JOINT_UNITS[kinds[0]].position} on any joint" if len(kinds) == 1 else \
        "|e| > " + ", ".join(f"{FAILURE_BOUND:g} {JOINT_UNITS[k].position} on a {k}" for k in kinds) + " joint"
    parts += [f"\nResults (failure: {bound}; real-time factor: simulated s per wall s)", summary_table(results, metrics, robot)]
    if diagnostics:
        parts += ["\nDiagnostics (state leaves the training inputs' range; smallest eigenvalue of M⁻¹M̂ along the run, up to failure)",
                  diagnostics_table(diagnostics, types)]
    supervision = supervision_records(results, metrics, models, base) if models else {}
    if supervision:
        parts += ["\nSupervision (modes: 0 = GP-FL, 1 = GP-FL-DCE with PD M̂; switches replayed from the run's inputs)",
                  supervision_table(supervision)]
    report = {"config": {"seed": base.seed, "duration": base.duration, "omega": base.omega, "zeta": base.zeta,
                         "frequencies": base.reference().frequencies.tolist(),
                         "robot": {"name": robot.name, "joint_names": list(robot.facts.joint_names), "joint_types": list(types)}},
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


def nmse_table(evaluations: dict, robot) -> str:
    """nMSE [%] per joint: ``evaluations`` maps a kernel to its nMSE [n] on ``robot`` (a
    RobotDescription, or a name for ``load_robot``). On the paper's robot (:func:`is_paper_robot`)
    each row of ours has the paper's beside it; on another robot, a first line names the robot and
    the paper's rows are left out (they were measured on an iiwa)."""
    if not isinstance(robot, (RobotDescription, str, PathLike)):
        raise TypeError(f"nmse_table: robot must be a RobotDescription or a robot name, got {robot!r}")
    robot = load_robot(robot)
    n = robot.facts.num_joints
    paper = is_paper_robot(robot)
    lines = [] if paper else [f"robot {robot.name} (the paper's nMSE, measured on a PyBullet iiwa, is not shown)"]
    lines += ["| model | " + " | ".join(f"τ{j + 1}" for j in range(n)) + " |", "|---|" + "---|" * n]
    for kernel, nmse in evaluations.items():
        if len(nmse) != n:
            raise ValueError(f"nmse_table: {kernel} has {len(nmse)} entries, robot {robot.name!r} has {n} joints")
        lines.append(f"| {kernel.upper()} (ours) | " + " | ".join(f"{v:.4f}" for v in nmse) + " |")
        if paper and kernel in PAPER_NMSE:  # the paper has SE and GIP, not LIP
            lines.append(f"| {kernel.upper()} (paper) | " + " | ".join(f"{v:.2f}" for v in PAPER_NMSE[kernel]) + " |")
    return "\n".join(lines)


def write_learning_report(config, evaluations: dict, models: dict, out: Path, seconds: float) -> list[Path]:
    """``nmse.json`` and the boxplot of absolute errors (paper Fig. 2) in ``out``.

    ``config``: the :class:`~gpfl_drake.app.learning.LearningConfig` the models were trained with;
    its robot (``config.plant.robot``) sets the boxplot's units, and the paper's nMSE is recorded
    beside ours (``paper_nmse_percent``) on the paper's robot only (:func:`is_paper_robot`).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    robot = config.plant.robot
    paper = is_paper_robot(robot)
    report = {"config": repr(config), "models": {
        kernel: {"nmse_percent": ev["nmse"].tolist(), **({"paper_nmse_percent": list(PAPER_NMSE[kernel])} if paper and kernel in PAPER_NMSE else {}),
                 "train_seconds": models[kernel].info.get("train_seconds"), "iterations": models[kernel].info.get("iterations")}
        for kernel, ev in evaluations.items()}, "seconds": seconds}
    (out / "nmse.json").write_text(json.dumps(report, indent=2))
    figure = error_boxplot({k.upper(): ev["abs_error"] for k, ev in evaluations.items()}, out / "abs_errors_boxplot.png",
                           joint_types=robot.facts.joint_types)
    return [out / "nmse.json", figure]
