"""Tests of benchmarks/bench_control.py's pairing of each controller with exact-FL runs: the runs
alternate (exact, GP, exact, GP, ...), and the ratio is the pooled medians' with each pair's own
beside it. The simulation is replaced by a stand-in whose step times are set here, so the medians
are known by hand."""

import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import bench_control  # noqa: E402


def test_phases_alternate_the_factories_and_pool_each_ones_runs(monkeypatch):
    calls = []
    step_s = {"exact": [0.030e-3, 0.050e-3, 0.040e-3], "gp": [0.120e-3, 0.150e-3, 0.200e-3]}  # per run, every step alike

    def fake_timed(factory, config):
        name = factory()
        run = sum(c == name for c in calls)
        calls.append(name)
        steps = np.full(5, step_s[name][run])
        samples = {"step": steps, "step_with_inputs": steps + 1e-6, "model_in_step": steps / 2}
        return SimpleNamespace(realtime_factor=3.0 + run), samples, [{"wall_ms": 1.5, "cause": "ran"}] if run == 2 else [], name

    monkeypatch.setattr(bench_control, "timed", fake_timed)
    (exact, _), (gp, system) = bench_control.phases([lambda: "exact", lambda: "gp"], None, 3, 0, limit_s=10.0)
    assert calls == ["exact", "gp"] * 3
    assert system == "gp"
    np.testing.assert_allclose(exact["run_step_medians_ms"], [0.030, 0.050, 0.040])
    np.testing.assert_allclose(gp["run_step_medians_ms"], [0.120, 0.150, 0.200])
    assert gp["step"]["count"] == 15 and np.isclose(gp["step"]["median_ms"], 0.150)  # pooled over the three runs
    assert gp["realtime_factors"] == [3.0, 4.0, 5.0] and gp["long_steps"] == [{"wall_ms": 1.5, "cause": "ran", "repeat": 2}]
    assert gp["long_step_causes"] == {"ran": 1} and exact["long_steps"] == [{"wall_ms": 1.5, "cause": "ran", "repeat": 2}]

    ratio = bench_control.step_ratio(gp, exact)
    assert np.isclose(ratio["exact_fl_step_median_ms"], 0.040)
    assert np.isclose(ratio["step_median_over_exact_fl"], 0.150 / 0.040)
    np.testing.assert_allclose(ratio["run_step_medians_over_exact_fl"], [4.0, 3.0, 5.0])


def test_phase_is_phases_of_one_factory(monkeypatch):
    monkeypatch.setattr(bench_control, "timed", lambda factory, config: (
        SimpleNamespace(realtime_factor=2.0), {k: np.full(3, 1e-4) for k in ("step", "step_with_inputs", "model_in_step")}, [], "s"))
    record, system = bench_control.phase(lambda: None, None, 2, 0, limit_s=10.0)
    assert system == "s" and record["step"]["count"] == 6 and record["run_step_medians_ms"] == [0.1, 0.1]
