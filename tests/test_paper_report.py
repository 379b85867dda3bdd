"""Tests of gpfl_drake.paper.report on made-up results (no simulation): the metrics of a study,
the markdown tables (degrees, failures, the paper's findings beside ours) and the files written."""

import json
from types import SimpleNamespace

import numpy as np

from gpfl_drake.experiments import TrackingConfig
from gpfl_drake.metrics import tracking_metrics
from gpfl_drake.paper.numbers import PAPER_NMSE, PAPER_TRACKING
from gpfl_drake.paper.report import (
    nmse_table,
    per_joint_table,
    study_metrics,
    summary_table,
    write_learning_report,
    write_tracking_report,
)
from gpfl_drake.app.controllers import EXACT
from helpers import assert_png, N, made_up_result


def made_up_study():
    """The exact model tracking within 0.12°, and a GP-FL run 0.3 rad off, 0.4 on joint 3 (failed from t = 0)."""
    gp_error = np.where(np.arange(N) == 2, 0.4, 0.3)
    return {"no_error": {EXACT: made_up_result(EXACT, error=0.001), "GP-FL (SE)": made_up_result("GP-FL", "se", error=gp_error)},
            "initial_error": {EXACT: made_up_result(EXACT, error=0.002)}}


def test_study_metrics_are_the_tracking_metrics_of_every_run():
    results = made_up_study()
    metrics = study_metrics(results)
    assert {e: set(runs) for e, runs in metrics.items()} == {e: set(runs) for e, runs in results.items()}
    for experiment, runs in results.items():
        for label, r in runs.items():
            assert metrics[experiment][label] == tracking_metrics(r.t, r.error, r.tau)


def test_summary_table_has_a_row_per_run_with_its_failure_and_the_paper_finding():
    results = made_up_study()
    rows = summary_table(results, study_metrics(results)).splitlines()[2:]
    assert len(rows) == 3
    exact, gp, _ = rows
    assert exact.startswith("| no_error | exact FL | no |") and "baseline (eq. 4)" in exact
    assert gp.startswith("| no_error | GP-FL (SE) | yes (0.000 s) |")
    assert f"| {np.rad2deg(0.4):.3f} (j3) |" in gp  # worst late error, in degrees
    assert PAPER_TRACKING[("no_error", "GP-FL", "se")] in gp
    assert "| 3.0 |" in gp  # real-time factor: 1.5 s simulated in 0.5 s


def test_per_joint_table_is_in_degrees():
    error = np.linspace(0.01, 0.07, N)
    lines = per_joint_table("one run", tracking_metrics(*_columns(made_up_result("x", error=error)))).splitlines()
    assert lines[1] == "one run" and len(lines) == 4 + N
    for j, line in enumerate(lines[4:]):
        e = f"{np.rad2deg(error[j]):.4f}"
        assert line == f"| {j + 1} | {e} | {e} | {e} | 2.0 |"
    short = per_joint_table("short", tracking_metrics(*_columns(made_up_result("x", duration=0.5))))
    assert short.splitlines()[4].split(" | ")[3] == "–"  # no samples after the 1 s transient


def _columns(result):
    return result.t, result.error, result.tau


def test_nmse_table_puts_the_paper_beside_ours():
    lines = nmse_table({"gip": np.arange(1, N + 1) / 10}, N).splitlines()
    assert lines[0] == "| model | " + " | ".join(f"τ{j}" for j in range(1, N + 1)) + " |"
    assert lines[2] == "| GIP (ours) | " + " | ".join(f"{j / 10:.4f}" for j in range(1, N + 1)) + " |"
    assert lines[3] == "| GIP (paper) | " + " | ".join(f"{v:.2f}" for v in PAPER_NMSE["gip"]) + " |"


def test_tracking_report_writes_metrics_json_and_figures(tmp_path):
    results = {"initial_error": made_up_study()["initial_error"]}
    base = TrackingConfig(duration=1.5)
    out = tmp_path / "report"
    printed = write_tracking_report(results, {}, None, base, out, extra={"note": "made up"})
    assert "Results (failure" in printed and "Diagnostics" not in printed  # no GP models: no diagnostics
    report = json.loads((out / "metrics.json").read_text())
    assert report["note"] == "made up" and report["diagnostics"] == {}
    assert report["config"]["frequencies"] == base.reference().frequencies.tolist()
    assert report["metrics"] == json.loads(json.dumps(study_metrics(results)))
    assert report["realtime_factor"] == {"initial_error": {EXACT: 3.0}}
    for name in ("initial_error_joints", "initial_error_torques", "initial_error_errors", "paper_initial_error_error"):
        assert_png(out / f"{name}.png")


def test_tracking_report_states_the_data_protocol_and_its_coverage(tmp_path):
    from gpfl_drake.coverage import coverage
    from gpfl_drake.app.learning import LearningConfig

    results = {"initial_error": made_up_study()["initial_error"]}
    base = TrackingConfig(duration=1.5)
    r, rd, _ = base.reference().evaluate(np.linspace(0, 1.5, 50))
    cov = coverage(r, rd, r[:25], rd[:25], np.full(N, -3.0), np.full(N, 3.0))
    learning = LearningConfig(amplitude=0.4, amplitude_measure="std")
    printed = write_tracking_report(results, {}, None, base, tmp_path, learning=learning, coverage=cov)
    assert "amplitude 0.4 rad (std)" in printed and "Training data against this reference" in printed
    report = json.loads((tmp_path / "metrics.json").read_text())
    assert report["learning"]["amplitude"] == 0.4 and report["learning"]["amplitude_measure"] == "std"
    assert report["coverage"] == json.loads(json.dumps(cov.to_dict()))


def test_learning_report_writes_nmse_json_and_the_boxplot(tmp_path):
    nmse = np.arange(1, N + 1) / 10
    evaluations = {"gip": {"nmse": nmse, "abs_error": np.abs(np.random.default_rng(0).normal(size=(50, N)))}}
    models = {"gip": SimpleNamespace(info={"train_seconds": 2.5, "iterations": 3})}
    written = write_learning_report("config", evaluations, models, tmp_path, seconds=4.0)
    report = json.loads((tmp_path / "nmse.json").read_text())
    assert report["seconds"] == 4.0 and report["config"] == repr("config")
    assert report["models"]["gip"] == {"nmse_percent": nmse.tolist(), "paper_nmse_percent": list(PAPER_NMSE["gip"]),
                                       "train_seconds": 2.5, "iterations": 3}
    assert written == [tmp_path / "nmse.json", tmp_path / "abs_errors_boxplot.png"]
    assert_png(written[1], 10, 4)
