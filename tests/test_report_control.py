"""Tests of benchmarks/report_control.py: issue #10's targets judged from a bench_control JSON.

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
    assert "before #10" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        report_control.main([str(tmp_path / "missing.json")])
    assert "cannot read" in capsys.readouterr().err
