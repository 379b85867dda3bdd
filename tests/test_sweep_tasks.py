"""Tests of gpfl_drake.sweep.tasks: expansion into tasks, stable ids, rows of a run and of a failure."""

import copy
try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from gpfl_drake.sweep.spec import parse_spec
from gpfl_drake.sweep.tasks import expand, row_metrics, run_task

TINY = tomllib.loads((Path(__file__).resolve().parents[1] / "sweeps" / "tiny.toml").read_text())


def spec(**grid):
    data = copy.deepcopy(TINY)
    data["grid"].update(grid)
    return parse_spec(data)


def test_one_task_per_model_controller_experiment_and_seed():
    tasks = expand(spec(train_seeds=[1, 2], omegas=[50.0, 100.0], controllers=["exact FL", "GP-FL", "FF-PD"]))
    count = lambda c: sum(t.controller == c for t in tasks)
    assert count("exact FL") == 2 * 2 * 2               # experiments × reference seeds × ω: no model
    assert count("GP-FL") == 2 * 2 * 2 * 2 * 2          # × training seeds × kernels
    assert count("FF-PD") == 2 * 2 * 2 * 2              # its gains are fixed: ω does not make it another task
    assert all(t.omega is None and t.zeta is None for t in tasks if t.controller == "FF-PD")
    assert all(t.learning is None and t.kernel is None for t in tasks if t.controller == "exact FL")
    assert len({t.task_id for t in tasks}) == len(tasks)


def test_ids_are_stable_and_follow_every_setting():
    a, b = expand(spec()), expand(spec())
    assert [t.task_id for t in a] == [t.task_id for t in b]
    task = next(t for t in a if t.kernel == "se")
    changed = [replace(task, reference_seed=7), replace(task, omega=50.0), replace(task, mismatch="other"),
               replace(task, learning=replace(task.learning, amplitude=0.6)), replace(task, transient=0.2)]
    assert len({task.task_id, *(t.task_id for t in changed)}) == 6
    # a setting that does not make the task's model does not change its id, and the config it records omits it
    assert replace(task, learning=replace(task.learning, lip_points=123)).task_id == task.task_id
    assert "lip_points" not in task.config()["learning"] and "noise_rule" not in task.config()["learning"]
    assert replace(task, learning=replace(task.learning, noise_rule="blocks")).task_id != task.task_id
    lip = replace(task, kernel="lip")
    assert replace(lip, learning=replace(lip.learning, lip_points=123)).task_id != lip.task_id
    assert replace(lip, learning=replace(lip.learning, subset_size=77)).task_id == lip.task_id


def test_overlapping_grids_share_their_tasks():
    data = copy.deepcopy(TINY)
    data["grid"] = [dict(TINY["grid"]), dict(TINY["grid"], reference_seeds=[1, 2])]
    assert len(expand(parse_spec(data))) == len(expand(spec(reference_seeds=[0, 1, 2])))


def test_the_row_of_an_exact_model_run():
    task = next(t for t in expand(spec()) if t.controller == "exact FL" and t.experiment == "initial_error")
    row = run_task(task, None, threads=1)
    assert row["status"] == "ok" and row["error"] is None and row["task_id"] == task.task_id
    assert row["config"] == task.config() and row["label"] == "exact FL" and len(row["plant_fingerprint"]) == 64
    m = row["metrics"]
    assert not m["failed"] and len(m["max_error_after_deg"]) == 7 and m["worst_joint"] in range(1, 8)
    assert m["max_peak_torque"] > 1000  # Kp e(0) = 10⁴ × 0.1 rad on the first step
    assert row["run"]["realtime_factor"] > 0 and row["run"]["threads"] == 1


def test_a_task_that_raises_returns_its_error_as_a_row(tmp_path):
    task = next(t for t in expand(spec()) if t.kernel == "gip")
    row = run_task(task, str(tmp_path / "no-model.npz"))
    assert row["status"] == "error" and row["metrics"] is None
    assert row["error"]["type"] == "FileNotFoundError" and "no-model.npz" in row["error"]["message"]
    assert row["model_key"] == task.learning.model_key("gip", row["plant_fingerprint"])


def test_row_metrics_in_degrees_with_the_worst_joint_and_no_nan():
    t = np.arange(0, 2.0, 0.001)
    error = np.zeros((t.size, 3))
    error[t > 1.5, 1] = 0.01
    error[-1, 2] = np.nan  # a diverged joint: recorded as failed, its errors as None
    result = SimpleNamespace(t=t, error=error, tau=np.ones((t.size, 3)))
    m = row_metrics(result, transient=1.0)
    assert m["failed"] and m["failure_time"] == pytest.approx(t[-1])
    assert m["max_error_after_deg"][1] == pytest.approx(np.degrees(0.01))
    assert m["worst_joint"] in (2, 3) and None not in m["peak_torque"]


def test_the_row_of_another_robots_run_is_sized_by_its_joints():
    """A Panda task simulates the Panda (its fingerprint, its q0) and sizes every per-joint metric by its joints."""
    from gpfl_drake.plant import make_controller_plant, plant_fingerprint
    from gpfl_drake.robot import load_robot

    task = next(t for t in expand(spec(robots=["panda"])) if t.controller == "exact FL" and t.experiment == "initial_error")
    row = run_task(task, None, threads=1)
    assert row["status"] == "ok", row["error"]
    assert row["config"]["plant"]["robot"]["name"] == "panda"
    assert row["plant_fingerprint"] == plant_fingerprint(make_controller_plant(task.plant))
    n = load_robot("panda").facts.num_joints
    m = row["metrics"]
    assert not m["failed"] and all(len(m[k]) == n for k in ("max_error_after_deg", "rms_error_deg", "peak_torque"))
