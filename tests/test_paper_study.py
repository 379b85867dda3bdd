"""Tests of gpfl_drake.paper.study: the study's runs and report entries, the data protocol's rule,
and the study's refusal of bad settings before it simulates."""

import numpy as np
import pytest

from gpfl_drake.app.controllers import GP_CONTROLLERS
from gpfl_drake.experiments import TrackingConfig
from gpfl_drake.paper.study import run_study

pytestmark = pytest.mark.usefixtures("single_thread_math")


def test_study_refuses_unknown_controllers_and_bare_strings_before_simulating():
    with pytest.raises(ValueError, match="unknown controller 'bogus'"):
        run_study({}, controllers=("bogus",))
    with pytest.raises(TypeError, match="controllers must be a sequence of names"):
        run_study({}, controllers="GP-FL")
    with pytest.raises(TypeError, match="experiments must be a sequence of names"):
        run_study({}, experiments="no_error")


def test_the_default_study_runs_the_default_controllers():
    assert run_study.__defaults__[0] == tuple(GP_CONTROLLERS)


def test_study_recordings_need_a_meshcat(tmp_path):
    with pytest.raises(ValueError, match="recordings need a meshcat"):
        run_study({}, base=TrackingConfig(duration=0.01), recordings=tmp_path)
    assert not list(tmp_path.iterdir())


def test_supervised_study_entry_switches_before_the_unsupervised_failure_and_reports_it(gp_models):
    from gpfl_drake.paper.report import study_metrics, supervision_records, supervision_table

    base = TrackingConfig(duration=0.4)
    results = run_study({"se": gp_models["se"]}, ("GP-FL", "GP-FL (supervised)"), ("initial_error",), base, progress=False)
    runs = results["initial_error"]
    assert set(runs) == {"exact FL", "GP-FL (SE)", "GP-FL (supervised) (SE)"}
    metrics = study_metrics(results)
    assert metrics["initial_error"]["GP-FL (SE)"]["failed"] and not metrics["initial_error"]["GP-FL (supervised) (SE)"]["failed"]
    record = supervision_records(results, metrics, {"se": gp_models["se"]}, base)["initial_error"]["GP-FL (supervised) (SE)"]
    assert record["switches"][0]["time"] < record["unsupervised_failure_time"] and record["first_switch_before_unsupervised_failure"]
    assert record["num_switches"] == len(record["switches"]) and record["failure_time"] is None
    assert "GP-FL (supervised) (SE)" in supervision_table({"initial_error": {"GP-FL (supervised) (SE)": record}})


def test_default_training_data_cover_the_positions_of_the_study_references():
    """The data protocol's rule (LearningConfig): the default excitation spans, on every joint, the
    positions the paper's reference visits on reference seeds 0-3 over 5 s; its amplitude is the
    smallest multiple of 0.05 rad that does; the old ±0.3 rad data cover no joint."""
    from dataclasses import replace

    from gpfl_drake.app.learning import LearningConfig
    from gpfl_drake.paper.study import REFERENCE_SEEDS, covering_amplitude, data_coverage, reference_states
    from gpfl_drake.plant import NOMINAL_Q0

    default = LearningConfig()
    assert REFERENCE_SEEDS == (0, 1, 2, 3)
    q, v = reference_states()
    # closed form: |r − q0| = A t |sin(2πFt)| ≤ A · 5 s, and every joint swings most of that way on some seed
    reach = np.abs(q - NOMINAL_Q0).max(axis=0)
    assert np.all(reach <= 0.165 * 5.0) and np.all(reach > 0.75), reach
    cov = data_coverage(default)
    assert cov.positions_covered, cov.table(NOMINAL_Q0)
    assert covering_amplitude(default) == default.amplitude
    assert not data_coverage(replace(default, amplitude=default.amplitude - 0.05)).positions_covered
    assert not np.any(data_coverage(replace(default, amplitude=0.3, limit_margin=0.2)).covered)
    with pytest.raises(ValueError, match="none of the candidates"):
        covering_amplitude(default, largest=0.5)


def test_collected_default_training_set_covers_the_reference_positions_clear_of_the_limits(controller_plant):
    """The arm, which lags the excitation (PD without a model), still spans the reference's
    positions on seeds 0-3 and stays clear of the joint limits (no limit forces in the torques)."""
    from gpfl_drake.app.learning import LearningConfig
    from gpfl_drake.collection import collect_dataset
    from gpfl_drake.paper.study import data_coverage
    from gpfl_drake.plant import joint_limits

    default = LearningConfig()
    data = collect_dataset(default.collection(default.train_seed), progress=False)
    assert data_coverage(default, data=data).positions_covered
    lower, upper = joint_limits(controller_plant)
    assert np.all(data.q - lower > 0.05) and np.all(upper - data.q > 0.05), (np.min(data.q - lower), np.min(upper - data.q))
