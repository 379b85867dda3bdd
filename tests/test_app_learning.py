"""Tests of gpfl_drake.app.learning: the file cache of data sets and models (keys, reuse,
recovery) and the scoring of a model on the test set."""

import logging

import numpy as np
import pytest
from helpers import N

from gpfl_drake.app import learning
from gpfl_drake.app.learning import LearningConfig, evaluate_model, load_or_collect, load_or_train
from gpfl_drake.data import InverseDynamicsDataset
from gpfl_drake.gp_model import GPInverseDynamics

pytestmark = pytest.mark.usefixtures("single_thread_math")

SMALL = LearningConfig(duration=1.0, subset_size=40, max_iterations=3)


def forbid(monkeypatch, name):
    def fail(*args, **kwargs):
        raise AssertionError(f"{name} was called although the cache holds the result")

    monkeypatch.setattr(learning, name, fail)


def test_keys_change_with_what_changes_the_result():
    base = SMALL
    # a data set depends on how it was collected, not on how a model is trained on it
    assert base.data_key("train") == LearningConfig(duration=1.0, subset_size=80, max_iterations=9).data_key("train")
    assert base.data_key("train") != base.data_key("test")
    for other in (LearningConfig(duration=1.0, subset_size=40, max_iterations=3, train_seed=5),
                  LearningConfig(duration=1.0, subset_size=40, max_iterations=3, amplitude=0.2),
                  LearningConfig(duration=1.0, subset_size=40, max_iterations=3, torque_noise_std=0.1)):
        assert other.data_key("train") != base.data_key("train")
    # a model depends on everything, and on the robot
    assert base.model_key("gip", "fp") != LearningConfig(duration=1.0, subset_size=80, max_iterations=3).model_key("gip", "fp")
    assert base.model_key("gip", "fp") != base.model_key("se", "fp") != base.model_key("se", "other")
    # the LIP model's settings make the LIP model only; the per-joint search's do not make it
    lip = LearningConfig(duration=1.0, subset_size=40, max_iterations=3, lip_points=300)
    assert lip.model_key("gip", "fp") == base.model_key("gip", "fp") and lip.model_key("se", "fp") == base.model_key("se", "fp")
    assert lip.model_key("lip", "fp") != base.model_key("lip", "fp")
    assert LearningConfig(duration=1.0, subset_size=80, max_iterations=9).model_key("lip", "fp") == base.model_key("lip", "fp")
    assert LearningConfig(duration=1.0, subset_size=40, max_iterations=3, friction=False).model_key("lip", "fp") != base.model_key("lip", "fp")
    # the noise rule makes SE and GIP models; at its default it is not hashed (keys made before it stay valid)
    blocks = LearningConfig(duration=1.0, subset_size=40, max_iterations=3, noise_rule="blocks")
    assert blocks.model_key("gip", "fp") != base.model_key("gip", "fp") and blocks.model_key("lip", "fp") == base.model_key("lip", "fp")
    assert "noise_rule" not in base.settings("gip") and blocks.settings("gip")["noise_rule"] == "blocks"
    assert blocks.training_options().noise_rule == "blocks" and blocks.training_options("lip").noise_rule == "likelihood"


def test_data_set_is_cached_reused_and_recollected_when_unusable(tmp_path, monkeypatch, caplog):
    first = load_or_collect(SMALL, "train", tmp_path)
    (path,) = tmp_path.glob("data-train-*.npz")
    assert first.joint_types == ("revolute",) * N
    with monkeypatch.context() as m:
        forbid(m, "collect_dataset")
        again = load_or_collect(SMALL, "train", tmp_path)
    np.testing.assert_array_equal(again.X, first.X)
    np.testing.assert_array_equal(again.tau, first.tau)
    path.write_bytes(path.read_bytes()[:100])  # truncated: unusable
    with caplog.at_level(logging.INFO, logger="gpfl_drake"):
        recollected = load_or_collect(SMALL, "train", tmp_path)
    assert "cached data set unusable" in caplog.text
    np.testing.assert_array_equal(recollected.tau, first.tau)  # seeded: the same data again
    assert InverseDynamicsDataset.load(path).X.shape == first.X.shape  # and the file was rewritten


@pytest.mark.parametrize("alter", ["fingerprint", "joint_names", "config"])
def test_a_cached_data_set_for_another_robot_or_configuration_is_recollected(tmp_path, alter):
    first = load_or_collect(SMALL, "train", tmp_path)
    (path,) = tmp_path.glob("data-train-*.npz")
    meta, fingerprint = dict(first.meta), first.plant_fingerprint
    names = first.joint_names
    if alter == "fingerprint":
        fingerprint = "0" * 64
    elif alter == "joint_names":
        names = tuple(f"other_{j}" for j in range(N))
    else:
        meta["config"] = {**meta["config"], "kp": 1.0}
    foreign = InverseDynamicsDataset(first.q, first.v, first.vdot, first.tau + 1.0, first.dt, names, meta,
                                     joint_types=first.joint_types, plant_fingerprint=fingerprint)
    foreign.save(path)  # found under this configuration's key
    with pytest.warns(RuntimeWarning, match="not made for this robot and configuration"):
        again = load_or_collect(SMALL, "train", tmp_path)
    np.testing.assert_array_equal(again.tau, first.tau)  # recollected, not the foreign torques
    assert InverseDynamicsDataset.load(path).plant_fingerprint == first.plant_fingerprint


def test_model_is_cached_reused_and_retrained_when_unusable(tmp_path, monkeypatch, caplog):
    train = load_or_collect(SMALL, "train", tmp_path)
    model = load_or_train(SMALL, "gip", train, tmp_path)
    (path,) = tmp_path.glob("model-gip-*.npz")
    with monkeypatch.context() as m:
        forbid(m, "train_inverse_dynamics")
        cached = load_or_train(SMALL, "gip", train, tmp_path)
    np.testing.assert_array_equal(cached.posterior.alpha, model.posterior.alpha)
    # a file in the model's place that was trained for another robot is not used
    alien = GPInverseDynamics(model.posterior, "gip", model.joint_names, model.joint_types, fingerprint="0" * 64)
    alien.save(path)
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="gpfl_drake"):
        retrained = load_or_train(SMALL, "gip", train, tmp_path)
    err = caplog.text
    assert "cached model unusable" in err and "another robot" in err, err
    assert retrained.fingerprint == model.fingerprint
    assert GPInverseDynamics.load(path).fingerprint == model.fingerprint
    with pytest.raises(ValueError, match="unknown kernel"):
        load_or_train(SMALL, "rbf", train, tmp_path)


def test_the_lip_model_trains_on_its_share_of_the_data_with_its_own_search_and_is_cached(tmp_path, monkeypatch):
    config = LearningConfig(duration=1.0, subset_size=40, max_iterations=3, lip_points=30, lip_subset=12, lip_iterations=2)
    train = load_or_collect(config, "train", tmp_path)
    assert len(train) > config.lip_points
    model = load_or_train(config, "lip", train, tmp_path, progress=False)
    (path,) = tmp_path.glob("model-lip-*.npz")
    assert model.kernel_name == "lip" and model.info["num_points"] == 30
    assert model.info["options"]["subset_size"] == 12 and model.info["options"]["max_iterations"] == 2
    assert model.info["options"]["selection_size"] == 0
    rows = [np.flatnonzero(np.all(train.X == x, axis=1)) for x in model.posterior.X]  # every point is one of the training set's
    assert all(len(r) == 1 for r in rows) and len({int(r[0]) for r in rows}) == 30
    with monkeypatch.context() as m:
        forbid(m, "train_inverse_dynamics")
        cached = load_or_train(config, "lip", train, tmp_path)
    np.testing.assert_array_equal(cached.posterior.alpha, model.posterior.alpha)
    # a LIP file in this place trained on another number of points is not used
    fewer = LearningConfig(duration=1.0, subset_size=40, max_iterations=3, lip_points=20, lip_subset=12, lip_iterations=2)
    path.write_bytes(load_or_train(fewer, "lip", train, None, progress=False).save(tmp_path / "other.npz").read_bytes())
    with pytest.warns(RuntimeWarning, match="trained on 20 points, asked 30"):
        again = load_or_train(config, "lip", train, tmp_path, progress=False)
    assert again.info["num_points"] == 30


def test_evaluate_model_scores_the_test_set(tmp_path):
    train = load_or_collect(SMALL, "train", None)
    test = load_or_collect(SMALL, "test", None)
    assert list(tmp_path.iterdir()) == []  # no cache: nothing written
    model = load_or_train(SMALL, "gip", train, None)
    scores = evaluate_model(model, test)
    assert scores["nmse"].shape == (N,) and scores["abs_error"].shape == test.tau.shape
    prediction = model.predict(test.q, test.v, test.vdot)
    expected = 100 * np.mean((prediction - test.tau) ** 2, axis=0) / np.var(test.tau, axis=0)
    np.testing.assert_allclose(scores["nmse"], expected, rtol=1e-12)


def test_command_line_defaults_are_learning_config_defaults_and_bad_values_name_their_flag():
    import argparse

    parser = argparse.ArgumentParser()
    learning.add_learning_arguments(parser)
    assert learning.learning_from_args(parser.parse_args([])) == LearningConfig()
    given = parser.parse_args(["--train-amplitude", "0.3", "--amplitude-measure", "std", "--limit-margin", "0.2", "--no-friction"])
    assert learning.learning_from_args(given) == LearningConfig(amplitude=0.3, amplitude_measure="std", limit_margin=0.2, friction=False)
    for argv, flag in ((["--limit-margin", "-0.1"], "--limit-margin"), (["--train-amplitude", "0"], "--train-amplitude"),
                       (["--subset", "1"], "--subset"), (["--candidates", "0"], "--candidates"),
                       (["--selection-size", "1"], "--selection-size"), (["--lip-points", "1"], "--lip-points"),
                       (["--lip-iterations", "0"], "--lip-iterations")):
        with pytest.raises(ValueError, match=f"^{flag} "):
            learning.learning_from_args(parser.parse_args(argv))
    # settings valid together but not alone: one search needs no selection set
    one = parser.parse_args(["--candidates", "1", "--selection-size", "0"])
    assert learning.learning_from_args(one).training_options().selection_size == 0
    with pytest.raises(ValueError, match="needs a selection set"):
        learning.learning_from_args(parser.parse_args(["--candidates", "3", "--selection-size", "0"]))
    # the search's settings reach TrainingOptions
    options = learning.learning_from_args(parser.parse_args(["--candidates", "3", "--selection-size", "200"])).training_options()
    assert (options.candidates, options.selection_size, options.select_noise) == (3, 200, True)


def test_keys_follow_the_excitation_revision(monkeypatch):
    before = (SMALL.data_key("train"), SMALL.model_key("gip", "fp"))
    monkeypatch.setattr(learning, "EXCITATION", learning.EXCITATION + 1)
    assert SMALL.data_key("train") != before[0] and SMALL.model_key("gip", "fp") != before[1]


def test_model_key_follows_the_training_revision(monkeypatch):
    """A change of the hyperparameter search (gp.SEARCH_REVISION) makes cached models stale; the data stay."""
    before = (SMALL.data_key("train"), SMALL.model_key("gip", "fp"))
    monkeypatch.setattr(learning, "SEARCH_REVISION", learning.SEARCH_REVISION + 1)
    assert SMALL.data_key("train") == before[0] and SMALL.model_key("gip", "fp") != before[1]


def test_a_cached_model_of_another_training_configuration_is_retrained(tmp_path):
    """A model file found under this configuration's key but recording other training options (or
    another friction term) is not used: the file records how it was trained."""
    train = load_or_collect(SMALL, "train", tmp_path)
    model = load_or_train(SMALL, "gip", train, tmp_path)
    (path,) = tmp_path.glob("model-gip-*.npz")
    other = LearningConfig(duration=1.0, subset_size=40, max_iterations=2)
    load_or_train(other, "gip", train, None).save(path)  # copied under SMALL's key
    with pytest.warns(RuntimeWarning, match=r"not trained with this configuration \(training options \['max_iterations'\] differ\)"):
        again = load_or_train(SMALL, "gip", train, tmp_path)
    np.testing.assert_array_equal(again.posterior.alpha, model.posterior.alpha)  # seeded: SMALL's model again
    no_friction = LearningConfig(duration=1.0, subset_size=40, max_iterations=3, friction=False)
    load_or_train(no_friction, "gip", train, None).save(path)
    with pytest.warns(RuntimeWarning, match="without the friction term"):
        load_or_train(SMALL, "gip", train, tmp_path)
