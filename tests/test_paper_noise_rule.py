"""The noise rules' comparison: its likelihood row is what the library's default training gives, the
held-out row changes the noise only, rows are kept and read back, and a peer's files are read
without executing anything (or refused by name)."""

import json
from dataclasses import replace

import numpy as np
import pytest

import gpfl_drake.paper.noise_rule as noise_rule
from gpfl_drake.app.learning import LearningConfig, load_or_collect
from gpfl_drake.gp import TrainingOptions, train_posterior
from gpfl_drake.gp_model import make_kernel
from gpfl_drake.metrics import nmse_percent
from gpfl_drake.paper.noise_rule import compare_rules, noise_rule_markdown, peer_sets, run_noise_rules

pytestmark = pytest.mark.usefixtures("single_thread_math")
TINY = TrainingOptions(subset_size=40, max_iterations=3, selection_size=40, seed=1, verbose=False)


@pytest.fixture(scope="module")
def data():
    config = LearningConfig(duration=1.0)
    return load_or_collect(config, "train", None, False), load_or_collect(config, "test", None, False)


def test_the_likelihood_row_is_the_default_training_and_the_held_out_row_changes_the_noise(data):
    train, test = data
    row = compare_rules(train, test, "mpk", TINY)
    types = tuple(train.joint_types)
    posterior, _ = train_posterior(make_kernel("gip", types, train.X, train.tau.T), train.X, train.tau.T, TINY)
    np.testing.assert_allclose(row["nmse"]["likelihood"], nmse_percent(posterior.mean(test.X), test.tau), rtol=1e-9)
    var = train.tau.var(axis=0)
    np.testing.assert_allclose(row["noise_over_variance"]["likelihood"], np.asarray(posterior.noise_var).ravel() / var, rtol=1e-12)
    assert not np.allclose(row["noise_over_variance"]["blocks"], row["noise_over_variance"]["likelihood"])
    assert len(row["nmse"]["blocks"]) == len(row["held_out_nmse"]) == train.num_joints


def test_rows_are_kept_and_read_back(data, tmp_path, monkeypatch):
    calls = []
    real = noise_rule.compare_rules
    monkeypatch.setattr(noise_rule, "compare_rules", lambda *a, **k: calls.append(a[2]) or real(*a, TINY))
    first = run_noise_rules({"tiny": data}, tmp_path / "rules.json", velocities=("mpk",), progress=False)
    assert calls == ["mpk"] and json.loads((tmp_path / "rules.json").read_text()) == first
    again = run_noise_rules({"tiny": data}, tmp_path / "rules.json", velocities=("mpk",), progress=False)
    assert calls == ["mpk"] and again == first  # read back, not run again
    table = noise_rule_markdown(first, {"tiny": ("a peer", [0.5] * 7)})
    assert "| tiny | MPK (GIP's) | likelihood (default) |" in table and "| tiny | MPK (GIP's) | held-out runs |" in table
    assert "| tiny | a peer | | 0.5000 |" in table


def _write_peer(folder, **changes):
    rng = np.random.default_rng(0)
    arrays = {a: rng.normal(size=(20, 7)) for a in ("q", "v", "vdot", "tau")}
    arrays["joint_names"] = np.array([f"j{i}" for i in range(7)])
    arrays.update(changes)
    for name in ("wide_train.npz", "wide_test.npz"):
        np.savez(folder / name, **{k: v for k, v in arrays.items() if v is not None})
    return arrays


def test_a_peers_files_are_read_as_data_sets(tmp_path):
    arrays = _write_peer(tmp_path)
    train, test = peer_sets(tmp_path)
    np.testing.assert_array_equal(train.vdot, arrays["vdot"])
    assert train.joint_names == tuple(f"j{i}" for i in range(7)) and test.joint_types == ("revolute",) * 7


@pytest.mark.parametrize("changes, message", [
    ({"vdot": None}, "no array vdot"),
    ({"tau": np.zeros((20, 6))}, r"array tau has shape \(20, 6\)"),
    ({"q": np.array([object()], dtype=object)}, r"wide_train.npz: Object arrays cannot be loaded"),
])
def test_a_bad_peer_file_is_refused_by_name(tmp_path, changes, message):
    _write_peer(tmp_path, **changes)
    with pytest.raises(ValueError, match=message):
        peer_sets(tmp_path)
    with pytest.raises(ValueError, match="no file"):
        peer_sets(tmp_path / "missing")
