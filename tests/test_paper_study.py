"""Tests of gpfl_drake.paper.study: the GP controllers by name in short closed-loop runs (the
paper's Section V-C finding included), and the study's refusal of bad settings before it simulates."""

import numpy as np
import pytest

from gpfl_drake.experiments import TrackingConfig, exact_model_controller, run_tracking
from gpfl_drake.metrics import tracking_metrics
from gpfl_drake.paper.study import gp_controller, run_study
from gpfl_drake.plant import PlantOptions

pytestmark = pytest.mark.usefixtures("single_thread_math")


@pytest.mark.parametrize("kernel", ["se", "gip"])
@pytest.mark.parametrize("controller", ["GP-FL", "GP-FL-DCE", "FF-PD"])
def test_short_closed_loop_run(gp_models, kernel, controller):
    config = TrackingConfig(duration=0.5)
    result = run_tracking(gp_controller(gp_models[kernel], controller, config), config)
    m = tracking_metrics(result.t, result.error, result.tau)
    assert not m["failed"]
    assert np.all(np.isfinite(result.tau))
    # Inside the training region every controller tracks; the FL laws like the exact model (< 0.1°).
    bound = 0.01 if controller == "FF-PD" else np.deg2rad(0.1)
    assert np.abs(result.error).max() < bound


def test_initial_error_breaks_se_gp_fl_but_not_se_gp_fl_dce(gp_models):
    """The paper's Section V-C finding: a = Kp e is far outside the training accelerations, where
    the SE posterior reverts to its zero mean; GP-FL-DCE evaluates the GP only at q̈ ∈ {0, 1_j}."""
    config = TrackingConfig(duration=0.5, initial_error=0.1)
    fl = run_tracking(gp_controller(gp_models["se"], "GP-FL", config), config)
    dce = run_tracking(gp_controller(gp_models["se"], "GP-FL-DCE", config), config)
    exact = run_tracking(exact_model_controller(config), config)
    assert tracking_metrics(fl.t, fl.error, fl.tau)["failed"]
    assert not tracking_metrics(dce.t, dce.error, dce.tau)["failed"]
    assert np.abs(dce.error[-1]).max() < 2 * np.abs(exact.error[-1]).max() + np.deg2rad(0.1)


def test_gp_controller_refuses_a_model_for_another_plant_configuration(tiny_model):
    with pytest.raises(ValueError, match="another robot or plant configuration"):
        gp_controller(tiny_model, "GP-FL", TrackingConfig(plant=PlantOptions(joint_damping=5.0)))
    with pytest.raises(ValueError, match="unknown controller 'bogus'"):
        gp_controller(tiny_model, "bogus")


def test_study_refuses_unknown_controllers_and_bare_strings_before_simulating():
    with pytest.raises(ValueError, match="unknown controller 'bogus'"):
        run_study({}, controllers=("bogus",))
    with pytest.raises(TypeError, match="controllers must be a sequence of names"):
        run_study({}, controllers="GP-FL")
    with pytest.raises(TypeError, match="experiments must be a sequence of names"):
        run_study({}, experiments="no_error")


def test_study_recordings_need_a_meshcat(tmp_path):
    with pytest.raises(ValueError, match="recordings need a meshcat"):
        run_study({}, base=TrackingConfig(duration=0.01), recordings=tmp_path)
    assert not list(tmp_path.iterdir())


def test_opt_in_controllers_are_not_in_the_default_study():
    from gpfl_drake.paper.study import GP_CONTROLLERS, OPT_IN_CONTROLLERS

    assert tuple(GP_CONTROLLERS) == ("GP-FL", "GP-FL-DCE", "FF-PD")
    assert run_study.__defaults__[0] == tuple(GP_CONTROLLERS)
    assert OPT_IN_CONTROLLERS == ("GP-FL (supervised)", "GP-FL-DCE (PD B̂)")
    assert not set(OPT_IN_CONTROLLERS) & set(GP_CONTROLLERS)


def test_pd_b_hat_dce_equals_gp_fl_dce_where_b_hat_is_positive_definite(gp_models):
    """Where B̂ is positive definite the floor leaves it alone: the same torques as GP-FL-DCE, to the
    round-off of forming B̂ a + n̂ (numpy's product here, the compiled pass's own in GP-FL-DCE)
    grown over 300 closed-loop steps; a floor that changed B̂ would move them by orders more."""
    config = TrackingConfig(duration=0.3)
    for kernel in ("se", "gip"):
        pd = run_tracking(gp_controller(gp_models[kernel], "GP-FL-DCE (PD B̂)", config), config)
        plain = run_tracking(gp_controller(gp_models[kernel], "GP-FL-DCE", config), config)
        np.testing.assert_allclose(pd.tau, plain.tau, rtol=1e-7, atol=1e-5)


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

    from gpfl_drake.paper.learning import LearningConfig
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
    from gpfl_drake.collection import collect_dataset
    from gpfl_drake.paper.learning import LearningConfig
    from gpfl_drake.paper.study import data_coverage
    from gpfl_drake.plant import joint_limits

    default = LearningConfig()
    data = collect_dataset(default.collection(default.train_seed), progress=False)
    assert data_coverage(default, data=data).positions_covered
    lower, upper = joint_limits(controller_plant)
    assert np.all(data.q - lower > 0.05) and np.all(upper - data.q > 0.05), (np.min(data.q - lower), np.min(upper - data.q))
