"""Tests of gpfl_drake.sweep.runner and examples/sweep.py: a sweep that resumes after an interruption runs
only the missing tasks and ends with the table of an uninterrupted run; a failing task is recorded and
the others finish; Dask (a loopback LocalCluster) and Ray give the rows of joblib; a bad spec is a
usage error before any work."""

import importlib.util
import json
from pathlib import Path

import pytest

from gpfl_drake.sweep import Engine, load_spec, run_sweep
from gpfl_drake.sweep import tasks as task_module
from gpfl_drake.sweep.results import read_rows
from gpfl_drake.sweep.summary import per_seed_table, rates_table

ROOT = Path(__file__).resolve().parents[1]
SPEC = load_spec(ROOT / "sweeps" / "tiny.toml")


def deterministic(rows):
    """Rows without what differs between identical runs (wall times, worker ids)."""
    return [{k: v for k, v in r.items() if k != "run"} for r in rows]


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.getbasetemp() / "sweep-cache"


@pytest.fixture(scope="module")
def reference(cache, tmp_path_factory):
    """An uninterrupted run on two joblib process workers."""
    return run_sweep(SPEC, tmp_path_factory.mktemp("reference"), cache, Engine(workers=2), progress=False)


def test_an_uninterrupted_sweep_runs_every_task_on_workers_that_load_the_compiled_kernels(reference):
    assert reference.executed == len(reference.tasks) == 20 and reference.skipped == 0 and not reference.errors
    assert {r["run"]["kernel_compilations"] for r in reference.rows} == {0}
    assert len({r["run"]["worker"] for r in reference.rows}) == 2
    assert reference.summary["markdown"].is_file() and reference.damaged == 0


def test_a_rerun_of_the_same_spec_runs_nothing(reference, cache):
    again = run_sweep(SPEC, reference.results.parent, cache, progress=False)
    assert again.executed == 0 and again.skipped == 20 and again.rows == reference.rows


def test_an_interrupted_sweep_resumes_with_the_missing_tasks_only(reference, cache, tmp_path):
    seen = []

    def interrupt(row):
        seen.append(row["task_id"])
        if len(seen) == 7:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_sweep(SPEC, tmp_path, cache, progress=False, on_row=interrupt)
    assert set(read_rows(tmp_path / "rows.jsonl")[0]) == set(seen)
    ran = []
    resumed = run_sweep(SPEC, tmp_path, cache, progress=False, on_row=lambda r: ran.append(r["task_id"]))
    assert resumed.skipped == 7 and resumed.executed == 13 and not set(ran) & set(seen)
    assert deterministic(resumed.rows) == deterministic(reference.rows)
    assert rates_table(resumed.rows) == rates_table(reference.rows) and per_seed_table(resumed.rows) == per_seed_table(reference.rows)


def test_a_torn_last_row_is_ignored_and_its_task_run_again(reference, cache, tmp_path):
    lines = reference.results.read_bytes().splitlines(keepends=True)
    (tmp_path / "rows.jsonl").write_bytes(b"".join(lines[:-1]) + lines[-1][:40])  # killed while writing its last row
    resumed = run_sweep(SPEC, tmp_path, cache, progress=False)
    assert resumed.damaged == 1 and resumed.executed == 1
    assert deterministic(resumed.rows) == deterministic(reference.rows)


def test_a_failing_task_is_recorded_and_the_others_finish(reference, cache, tmp_path, monkeypatch):
    real = task_module.run_tracking

    def flaky(controller, config, **kwargs):
        if config.seed == 1 and kwargs["kernel"] == "se":
            raise RuntimeError("simulated fault in the SE runs of seed 1")
        return real(controller, config, **kwargs)

    monkeypatch.setattr(task_module, "run_tracking", flaky)
    report = run_sweep(SPEC, tmp_path, cache, progress=False)
    assert report.executed == 20 and len(report.errors) == 4  # 2 controllers × 2 experiments
    assert {(r["error"]["type"], r["error"]["message"]) for r in report.errors} == {("RuntimeError", "simulated fault in the SE runs of seed 1")}
    assert "| 1 |" in rates_table(report.rows)  # the errors column of the SE groups
    monkeypatch.setattr(task_module, "run_tracking", real)
    assert run_sweep(SPEC, tmp_path, cache, progress=False).executed == 0  # errors are rows: not rerun by default
    retried = run_sweep(SPEC, tmp_path, cache, progress=False, retry_errors=True)
    assert retried.executed == 4 and deterministic(retried.rows) == deterministic(reference.rows)


def test_a_dask_cluster_on_the_loopback_gives_the_rows_of_joblib(reference, cache, tmp_path):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address="127.0.0.1:0") as cluster:
        report = run_sweep(SPEC, tmp_path, cache, Engine("dask", scheduler=cluster.scheduler_address), progress=False)
    assert deterministic(report.rows) == deterministic(reference.rows)
    assert {r["run"]["kernel_compilations"] for r in report.rows} == {0}


@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="ray is not installed (it is in the cluster extra, not in test)")
def test_ray_gives_the_rows_of_joblib(reference, cache, tmp_path):
    report = run_sweep(SPEC, tmp_path, cache, Engine("ray", workers=2), progress=False)
    assert deterministic(report.rows) == deterministic(reference.rows)


def load_example():
    spec = importlib.util.spec_from_file_location("sweep_example", ROOT / "examples" / "sweep.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_command_prints_the_rates_and_resumes(reference, cache, capsys):
    out = reference.results.parent
    assert load_example().main([str(ROOT / "sweeps" / "tiny.toml"), "--out", str(out), "--cache", str(cache), "--quiet", "--per-seed"]) == 0
    printed = capsys.readouterr().out
    assert rates_table(reference.rows) in printed and per_seed_table(reference.rows) in printed
    assert "20 tasks (20 done before, 0 run now, 0 errors)" in printed


@pytest.mark.parametrize("line, named", [('controllers = ["LQR"]', "unknown 'LQR'"), ("colour = 1", "unknown key grid.'colour'"),
                                         ("reference_seeds = []", "grid.reference_seeds is empty"),
                                         ('amplitudes = "wide"', "grid.amplitudes[0] must be a number")])
def test_a_bad_spec_is_a_usage_error_before_any_work(line, named, tmp_path, capsys):
    key = line.split(" = ")[0]
    text = [t for t in (ROOT / "sweeps" / "tiny.toml").read_text().splitlines() if not t.startswith(key + " = ")]
    bad = tmp_path / "bad.toml"
    bad.write_text("\n".join([*text, line]) + "\n")  # [grid] is the file's last table
    with pytest.raises(SystemExit) as info:
        load_example().main([str(bad), "--out", str(tmp_path / "out"), "--cache", str(tmp_path / "cache")])
    assert info.value.code == 2 and named in capsys.readouterr().err
    assert not (tmp_path / "out").exists() and not (tmp_path / "cache").exists()
