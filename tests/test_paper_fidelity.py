"""Tests of gpfl_drake.paper.fidelity on a tiny case (a few hundred points, a few iterations):
the ablation's rows against an independent training through the library's entry point, their
kernels composed from the library's parts, their cache, the comparison's table and its report files."""

import json
from dataclasses import replace

import numpy as np
import pytest

import torch

from gpfl_drake.gp import TrainingOptions
from gpfl_drake.gp_model import make_kernel, train_inverse_dynamics
from gpfl_drake.kernels import GIP, Quadratic, QuadraticProducts, ViscousFriction, gip_terms
from gpfl_drake.metrics import nmse_percent
from gpfl_drake.paper import fidelity
from gpfl_drake.paper.fidelity import (BASELINE, FIDELITY_TARGETS, WideData, run_ablation, run_fidelity, variant_kernel, wide_data,
                                       write_fidelity_report)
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


@pytest.mark.parametrize("velocity", ["mpk", "products"])
@pytest.mark.parametrize("without_q1", [False, True])
@pytest.mark.parametrize("friction", [True, False])
def test_variant_kernel_is_gip_composed_of_the_rows_parts(velocity, without_q1, friction):
    """A row's kernel is GIP from the library's parts (make_kernel's, with their initial values),
    the row's velocity part or no factor for q1, plus make_kernel's friction term; the free monomial
    weights start at mean(y²) / 3 shared over the monomials, over each one's mean square (written
    out here), and the Gram matrix is (k_acc + k_vel) · Π_kept k_pos + k_fric of those parts."""
    rng = np.random.default_rng(21)
    n, N = 3, 30
    types = ("revolute", "prismatic", "revolute")
    X = np.hstack([rng.uniform(-2, 2, (N, n)), rng.normal(0, 1, (N, n)), rng.normal(0, 2, (N, n))])
    Y = rng.normal(0, 3, (n, N)) * np.array([[1.0], [4.0], [0.5]])
    row = replace(BASELINE, velocity=velocity, without_q1=without_q1, friction=friction)
    kernel = variant_kernel(row, types, X, Y)
    gip, damping = gip_terms(kernel)
    library, library_damping = gip_terms(make_kernel("gip", types, X, Y, friction=friction))
    assert (damping is None) == (not friction) and gip.joint_types == types
    if friction:
        assert isinstance(damping, ViscousFriction) and torch.equal(damping.raw["weights"], library_damping.raw["weights"])
    assert torch.equal(gip.acc.raw["weights"], library.acc.raw["weights"]) and torch.equal(gip.acc.raw["offset"], library.acc.raw["offset"])
    kept = library.pos[1:] if without_q1 else library.pos
    assert [f.dim for f in gip.pos] == ([1, 2] if without_q1 else [0, 1, 2])
    assert all(torch.equal(f.raw[name], g.raw[name]) for f, g in zip(gip.pos, kept) for name in "abd")
    if velocity == "mpk":
        assert type(gip.vel) is Quadratic and all(torch.equal(gip.vel.raw[w], library.vel.raw[w]) for w in ("w1", "w2"))
    else:
        assert type(gip.vel) is QuadraticProducts
        V = X[:, n : 2 * n]
        pairs = [(d, e) for d in range(n) for e in range(d, n)]
        share = np.array([[np.mean(Y[j] ** 2) / 3.0 / (len(pairs) * (np.mean((V[:, d] * V[:, e]) ** 2) + 1e-12)) for d, e in pairs]
                          for j in range(n)])
        np.testing.assert_allclose(gip.vel.value("weights").numpy(), share, rtol=1e-12)
    Xt = torch.as_tensor(X[:7])
    expected = (library.acc(Xt) + gip.vel(Xt)) * torch.stack([f(Xt) for f in kept]).prod(0) + (library_damping(Xt) if friction else 0.0)
    torch.testing.assert_close(kernel(Xt), expected, rtol=1e-12, atol=1e-12 * float(expected.abs().max()))
    assert isinstance(kernel, GIP) != friction


def test_comparison_table_and_report(tmp_path):
    result = run_fidelity(TINY, tmp_path, progress=False, gpytorch=False, training={"subset_size": 30, "max_iterations": 3})
    rows = result["rows"]
    assert set(rows) >= {"ours, GIP", "ours, SE"}
    assert rows["paper, GIP (PyBullet iiwa, other data)"] == list(PAPER_NMSE["gip"])
    # the measured peer belongs to WIDE's seeds only; TINY shares them but not the duration
    assert all(len(v) == 7 and np.all(np.isfinite(v)) for v in rows.values())
    train, test = wide_data(TINY, tmp_path, progress=False)
    assert result["training"] == {"subset_size": 30, "max_iterations": 3, "friction": True}
    assert result["targets"] == {k: list(v) for k, v in FIDELITY_TARGETS.items()}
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
    from gpfl_drake.app.learning import LearningConfig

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
