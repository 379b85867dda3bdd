"""Tests of benchmarks/report_control.py: the control step's targets judged from a bench_control JSON,
and benchmarks/README.md's control tables, which are the kept result files' own.

The reports here are written by hand, so each verdict is known independently of the code: one
controller over a bound turns that target to "missed", and the numbers printed are the file's."""

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import report_control  # noqa: E402


def _condition(median, p99, over, ratio=None):
    r = {"step": {"median_ms": median, "p99_ms": p99, "p999_ms": p99, "max_ms": p99, "over_1ms": over, "count": 15003},
         "realtime_factor": 3.0, "other_processes_cores": 0.01, "long_step_causes": {"preempted": over} if over else {}}
    if ratio is not None:
        r["step_median_over_exact_fl"] = ratio
    return r


def _report(gip_p99=0.3, gip_over=0, gip_ratio=3.5):
    runs = [{"kernel": "exact", "controller": "exact FL", "threads": None,
             "quiet": _condition(0.02, 0.05, 0), "loaded": _condition(0.02, 0.06, 0)},
            {"kernel": "se", "controller": "GP-FL", "threads": 1,
             "quiet": _condition(0.08, 0.2, 0, 3.9), "loaded": _condition(0.08, 0.21, 0)},
            {"kernel": "se", "controller": "GP-FL", "threads": 2,  # two threads: not judged by the targets
             "quiet": _condition(0.05, 0.1, 9, 9.0), "loaded": _condition(9.0, 15.0, 900)},
            {"kernel": "gip", "controller": "GP-FL", "threads": 1,
             "quiet": _condition(0.07, 0.2, 0, gip_ratio), "loaded": _condition(0.07, gip_p99, gip_over)}]
    return {"command": "python benchmarks/bench_control.py --load 1", "busy_processes": 1, "runs": runs}


def test_targets_met_and_missed():
    verdicts = [met for _, met, _ in report_control.targets(_report())]
    assert verdicts == [True, True, True]
    p99, over, ratio = report_control.targets(_report(gip_p99=0.51, gip_over=2, gip_ratio=4.1))
    assert not p99[1] and "GIP GP-FL 0.510" in p99[2]
    assert not over[1] and "GIP GP-FL 2 of 15003 (preempted 2)" in over[2]
    assert not ratio[1] and "GIP GP-FL 4.1×" in ratio[2] and "SE GP-FL 3.9×" in ratio[2]


def test_the_ratio_target_shows_the_range_of_the_runs_ratios():
    report = _report()
    report["runs"][1]["quiet"]["run_step_medians_over_exact_fl"] = [4.4, 3.1, 3.6]
    (*_, ratio) = report_control.targets(report)
    assert ratio[1] and "SE GP-FL 3.9× (runs 3.1-4.4×, ≤ 4× in 2 of 3)" in ratio[2]  # judged by the pooled ratio, the runs shown
    assert ratio[2].endswith("GIP GP-FL 3.5×")  # none recorded: none shown


def test_main_refuses_files_it_cannot_read(tmp_path, capsys):
    old = tmp_path / "old.json"
    old.write_text(json.dumps({"runs": [{"kernel": "se", "step": {}}]}))
    with pytest.raises(SystemExit):
        report_control.main([str(old)])
    assert "older bench_control.py" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        report_control.main([str(tmp_path / "missing.json")])
    assert "cannot read" in capsys.readouterr().err


def _with_scheduling(report, policy, ratio):
    report["control_thread"] = {"policy": policy} if policy else None
    for e in report["runs"][1:]:
        e["loaded"]["step_median_over_exact_fl"] = ratio
    return report


def test_the_summary_tables_hold_the_one_thread_rows_of_each_file():
    quiet = {**_report(), "busy_processes": 0}  # a quiet file: its loaded rows are not shown
    quiet["runs"][1]["quiet"]["run_step_medians_over_exact_fl"] = [4.4, 3.1, 3.6]
    quiet["runs"][1]["quiet"]["model_in_step"] = {"median_ms": 0.061}
    for e in quiet["runs"]:
        for condition in ("quiet", "loaded"):
            e[condition].setdefault("model_in_step", {"median_ms": 0.01})
    default = _with_scheduling(_report(gip_p99=0.41, gip_over=2), None, 3.25)
    fifo = _with_scheduling(_report(), "SCHED_FIFO", 2.0)
    lines = report_control.summary_markdown([quiet, default, fifo]).splitlines()
    assert lines[2] == "| exact FL | 0.020 | 0.050 | 0 of 15003 | 0.010 | 1.0× | – | 3.0 |"
    assert lines[3] == "| SE GP-FL | 0.080 | 0.200 | 0 of 15003 | 0.061 | 3.9× | 3.1-4.4× (≤ 4× in 2 of 3) | 3.0 |"
    assert lines[4].startswith("| GIP GP-FL | 0.070 | 0.200 |") and len(lines) == 11  # the two-thread row left out
    assert lines[6].startswith("| controller | default scheduling: median [ms] (/ exact FL) |") and "SCHED_FIFO: p99 [ms]" in lines[6]
    assert lines[8] == "| exact FL | 0.020 | 0.060 | 0 of 15003 | 0.020 | 0.060 | 0 of 15003 |"
    assert lines[10] == "| GIP GP-FL | 0.070 (3.2×) | 0.410 | 2 of 15003 (preempted 2) | 0.070 (2.0×) | 0.300 | 0 of 15003 |"


RESULTS = Path(__file__).resolve().parents[1] / "benchmarks" / "results"


def test_the_readme_tables_are_the_kept_files():
    """benchmarks/README.md shows the summary of control.json, control_load.json and control_fifo.json
    line for line, and the quiet file is the default command's, the loaded ones the commands named."""
    reports = [json.loads((RESULTS / name).read_text()) for name in ("control.json", "control_load.json", "control_fifo.json")]
    assert [r["command"] for r in reports] == [
        "python benchmarks/bench_control.py --json benchmarks/results/control.json",
        "python benchmarks/bench_control.py --load 1 --threads 1 --json benchmarks/results/control_load.json",
        "python benchmarks/bench_control.py --load 1 --threads 1 --fifo 50 --json benchmarks/results/control_fifo.json"]
    assert [report_control.scheduling(r) for r in reports[1:]] == ["default scheduling", "SCHED_FIFO"]
    readme = (RESULTS.parent / "README.md").read_text().splitlines()
    summary = report_control.summary_markdown(reports).splitlines()
    missing = [line for line in summary if line and line not in readme]
    assert not missing, missing
    baselines = report_control.baselines_table(reports[0])
    assert all(line in readme for line in baselines) and len(baselines) == 6
    # one number by hand: the quiet SE GP-FL-DCE row's pooled ratio, the file's own medians
    se_dce = [e for e in reports[0]["runs"] if e["kernel"] == "se" and e["controller"] == "GP-FL-DCE"][0]["quiet"]
    assert abs(se_dce["step"]["median_ms"] / se_dce["exact_fl_step_median_ms"] - 4.30) < 0.01
    assert "| SE GP-FL-DCE | 0.158 | 0.243 | 0 of 15003 | 0.132 | 4.3× | 3.7-5.2× (≤ 4× in 2 of 3) | 3.2 |" in readme


def test_the_results_folder_holds_one_current_file_per_benchmark():
    """One file per kept script's command, each written by that command and named by benchmarks/README.md."""
    files = sorted(p.name for p in RESULTS.iterdir())
    assert files == ["bounds.json", "control.json", "control_fifo.json", "control_load.json", "episodes_control.json", "lcm.json",
                     "lcm_tracking.json", "lip_control.json", "mismatch_control.json", "novelty.json", "training.json"]
    readme = (RESULTS.parent / "README.md").read_text()
    scripts = {"bounds.json": "bench_bounds.py", "control.json": "bench_control.py", "control_fifo.json": "bench_control.py",
               "control_load.json": "bench_control.py", "episodes_control.json": "bench_mismatch.py", "lcm.json": "bench_lcm.py", "lcm_tracking.json": "bench_lcm.py",
               "lip_control.json": "bench_mismatch.py",
               "mismatch_control.json": "bench_mismatch.py",
               "novelty.json": "bench_novelty.py", "training.json": "bench_training.py"}
    for name in files:
        command = json.loads((RESULTS / name).read_text())["command"]
        assert command.startswith(f"python benchmarks/{scripts[name]}") and f"`results/{name}`" in readme
        assert (RESULTS.parent / scripts[name]).is_file()
