"""Tests of gpfl_drake.paper.fidelity on a tiny case (a few hundred points, a few iterations):
the ablation's rows against an independent training through the library's entry point, their
cache, the comparison's table and its report files."""

import json
from dataclasses import replace

import numpy as np
import pytest

from gpfl_drake.gp import TrainingOptions
from gpfl_drake.gp_model import train_inverse_dynamics
from gpfl_drake.metrics import nmse_percent
from gpfl_drake.paper import fidelity
from gpfl_drake.paper.fidelity import BASELINE, WideData, run_ablation, run_fidelity, wide_data, write_fidelity_report
from gpfl_drake.paper.numbers import PAPER_NMSE

pytestmark = pytest.mark.usefixtures("single_thread_math")

TINY = WideData(duration=2.0)  # 200 points per set
TINY_ROW = replace(BASELINE, subset_size=30, max_iterations=3)


def test_ablation_row_is_what_the_library_trains_and_is_cached(tmp_path, monkeypatch):
    rows = run_ablation(TINY, [TINY_ROW, replace(TINY_ROW, name="SE", kernel="se")], tmp_path, progress=False)
    train, test = wide_data(TINY, tmp_path, progress=False)
    # the row's GIP is the library's GIP with the row's search: trained here through train_inverse_dynamics
    model = train_inverse_dynamics(train, "gip", options=TrainingOptions(subset_size=30, max_iterations=3, seed=0, per_output=False, verbose=False,
                                                                          candidates=1, selection_size=0))
    expected = nmse_percent(model.predict(test.q, test.v, test.vdot), test.tau)
    np.testing.assert_allclose(rows[0]["nmse"], expected, rtol=1e-6)
    assert rows[1]["variant"]["kernel"] == "se" and not np.allclose(rows[1]["nmse"], rows[0]["nmse"])
    assert all(r["wall_s"] > 0 and r["cpu_s"] > 0 and r["num_points"] == len(train) for r in rows)
    # a second run reads the rows from the cache and trains nothing
    monkeypatch.setattr(fidelity, "run_variant", lambda *a, **k: (_ for _ in ()).throw(AssertionError("retrained a cached row")))
    assert run_ablation(TINY, [TINY_ROW], tmp_path, progress=False)[0]["nmse"] == rows[0]["nmse"]


def test_comparison_table_and_report(tmp_path):
    result = run_fidelity(TINY, tmp_path, progress=False, gpytorch=False, training={"subset_size": 30, "max_iterations": 3})
    rows = result["rows"]
    assert set(rows) >= {"ours, GIP", "ours, SE"}
    assert rows["paper, GIP (PyBullet iiwa, other data)"] == list(PAPER_NMSE["gip"])
    # the measured peer belongs to WIDE's seeds only; TINY shares them but not the duration
    assert all(len(v) == 7 and np.all(np.isfinite(v)) for v in rows.values())
    train, test = wide_data(TINY, tmp_path, progress=False)
    assert result["training"] == {"subset_size": 30, "max_iterations": 3, "friction": True}
    written = write_fidelity_report(tmp_path / "out", result, None)
    record = json.loads(written[0].read_text())
    assert record["comparison"]["rows"]["ours, GIP"] == rows["ours, GIP"]
    text = written[1].read_text()
    assert f"| ours, GIP | {rows['ours, GIP'][0]:.4f} |" in text and "τ7" in text


def test_spread_rows_default_search_is_the_comparisons_and_table(tmp_path):
    """The spread study's *default* row on the comparison's subset seed (its training seed) is the
    comparison's own model (same search, same subset, same selection set); its *before* row is the
    single search (one candidate, no selection); the table shows every seed and the spread."""
    from gpfl_drake.paper.fidelity import SPREAD, spread_markdown
    from gpfl_drake.paper.learning import LearningConfig

    small = dict(subset_size=30, max_iterations=3)
    chosen = [replace(v, **small) for v in SPREAD if v.kernel == "gip" and v.seed in (0, TINY.train_seed) and "candidates" not in v.name]
    assert [v.name for v in chosen] == ["gip before, seed 0", "gip before, seed 11", "gip default, seed 0", "gip default, seed 11"]
    defaults = LearningConfig()
    assert (chosen[-1].candidates, chosen[-1].selection_size, chosen[-1].select_noise) == (defaults.candidates, defaults.selection_size,
                                                                                         defaults.select_noise)
    assert (chosen[0].candidates, chosen[0].selection_size, chosen[0].per_output) == (1, 0, True)
    rows = run_ablation(TINY, chosen, tmp_path, progress=False)
    comparison = run_fidelity(TINY, tmp_path, progress=False, gpytorch=False, training=small)
    np.testing.assert_allclose(rows[-1]["nmse"], comparison["rows"]["ours, GIP"], rtol=1e-9)
    assert not np.allclose(rows[1]["nmse"], rows[-1]["nmse"])
    text = spread_markdown(rows)
    assert "| GIP | before | 11 |" in text and "| GIP | default | largest / smallest |" in text
    worst = np.max([rows[2]["nmse"], rows[3]["nmse"]], axis=0)
    assert "| GIP | default | **largest** | " + " | ".join(f"{x:.4f}" for x in worst) + " | |" in text
