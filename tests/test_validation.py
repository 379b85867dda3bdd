"""Bad settings are refused when they are given, with a message that names them (never a process
exit from inside Drake, never a silent clamp or a late, unrelated error)."""

import numpy as np
import pytest

from gpfl_drake.collection import CollectionConfig
from gpfl_drake.data import InverseDynamicsDataset
from gpfl_drake.experiments import TrackingConfig, run_tracking, exact_model_controller
from gpfl_drake.paper.study import run_study
from gpfl_drake.gp import TrainingOptions
from gpfl_drake.plant import PlantOptions
from gpfl_drake.laws import pd_gains
from gpfl_drake.systems import ModelBasedController, ReferenceSource, TorqueUncertainty
from gpfl_drake.trajectories import PaperReference, SampledTrajectory, filtered_noise_reference
from gpfl_drake.validation import integer, real, real_vector

@pytest.fixture(scope="module")
def tiny_model():
    from gpfl_drake.collection import collect_dataset
    from gpfl_drake.gp_model import train_inverse_dynamics

    data = collect_dataset(CollectionConfig(duration=1.0, seed=1), progress=False)
    return train_inverse_dynamics(data, "gip", options=TrainingOptions(subset_size=40, max_iterations=3, verbose=False))


TRACKING = [
    (dict(duration=-1.0), ValueError, "duration"),
    (dict(duration=float("nan")), ValueError, "duration"),
    (dict(duration="5"), TypeError, "duration"),
    (dict(duration=1e-4), ValueError, "shorter than one plant step"),
    (dict(initial_error=float("nan")), ValueError, "initial_error"),
    (dict(initial_error=[0.1, np.inf] + [0.0] * 5), ValueError, "initial_error"),
    (dict(seed=-1), ValueError, "seed"),
    (dict(seed=1.5), TypeError, "seed"),
    (dict(omega=0.0), ValueError, "omega"),
    (dict(zeta=True), TypeError, "zeta"),
    (dict(q0=[0.0, np.nan] + [0.0] * 5), ValueError, "q0"),
    (dict(plant={"time_step": 1e-3}), TypeError, "PlantOptions"),
]


@pytest.mark.parametrize("kwargs, error, message", TRACKING, ids=[str(k) for k, _, _ in TRACKING])
def test_tracking_config_refuses_bad_settings(kwargs, error, message):
    with pytest.raises(error, match=message):
        TrackingConfig(**kwargs)


def test_tracking_refuses_an_initial_error_outside_the_joint_limits():
    config = TrackingConfig(duration=0.01, initial_error=1e3)
    with pytest.raises(ValueError, match="initial_error .* outside the joint limits"):
        run_tracking(exact_model_controller(config), config)


def test_tracking_refuses_q0_of_another_size_by_name():
    with pytest.raises(ValueError, match="q0 must have shape \\(7,\\)"):
        run_tracking(lambda plant: None, TrackingConfig(duration=0.01, q0=np.zeros(6)))


def test_study_refuses_unknown_controllers_and_bare_strings_before_simulating():
    with pytest.raises(ValueError, match="unknown controller 'bogus'"):
        run_study({}, controllers=("bogus",))
    with pytest.raises(TypeError, match="controllers must be a sequence of names"):
        run_study({}, controllers="GP-FL")
    with pytest.raises(TypeError, match="experiments must be a sequence of names"):
        run_study({}, experiments="no_error")


TRAINING = [
    (dict(max_iterations=0), ValueError, "max_iterations"),
    (dict(subset_size=0), ValueError, "subset_size"),
    (dict(subset_size=2.5), TypeError, "subset_size"),
    (dict(subset_size="50"), TypeError, "subset_size"),
    (dict(noise_floor=-1.0), ValueError, "noise_floor"),
    (dict(noise_floor=float("nan")), ValueError, "noise_floor"),
    (dict(seed=-1), ValueError, "seed"),
    (dict(verbose="no"), TypeError, "verbose"),
]


@pytest.mark.parametrize("kwargs, error, message", TRAINING, ids=[str(k) for k, _, _ in TRAINING])
def test_training_options_refuse_bad_settings(kwargs, error, message):
    with pytest.raises(error, match=message):
        TrainingOptions(**kwargs)


COLLECTION = [
    (dict(torque_noise_std=-1.0), ValueError, "torque_noise_std"),
    (dict(torque_noise_std=float("nan")), ValueError, "torque_noise_std"),
    (dict(downsample=2.5), TypeError, "downsample"),
    (dict(downsample=0), ValueError, "downsample"),
    (dict(kp=-1500.0), ValueError, "kp"),
    (dict(limit_margin=-1.0), ValueError, "limit_margin"),
    (dict(center=[np.nan] * 7), ValueError, "center"),
    (dict(duration=0.0), ValueError, "duration"),
]


@pytest.mark.parametrize("kwargs, error, message", COLLECTION, ids=[str(k) for k, _, _ in COLLECTION])
def test_collection_config_refuses_bad_settings(kwargs, error, message):
    with pytest.raises(error, match=message):
        CollectionConfig(**kwargs)


def test_controller_refuses_bad_laws_and_gains(tiny_model):
    with pytest.raises(TypeError, match="law must be one of"):
        ModelBasedController(tiny_model, None)
    with pytest.raises(TypeError, match="law must be one of"):
        ModelBasedController(tiny_model, 3)
    with pytest.raises(TypeError, match="kp must be a number"):
        ModelBasedController(tiny_model, "fl", kp="100", kd="10")
    with pytest.raises(TypeError, match="kp must be a number"):
        ModelBasedController(tiny_model, "fl", kp=True, kd=1.0)
    for bad in ("0.02", None, True, np.array([0.02, 0.02])):
        with pytest.raises(TypeError, match="period"):
            TorqueUncertainty(tiny_model, "fl", period=bad)
    with pytest.raises(TypeError, match="omega"):
        pd_gains("100")


def test_controller_refuses_a_model_for_another_plant_configuration(tiny_model):
    from gpfl_drake.plant import joint_names, make_controller_plant, plant_fingerprint

    other = make_controller_plant(PlantOptions(joint_damping=5.0, reflected_inertia=False))
    assert tiny_model.fingerprint and plant_fingerprint(other) != tiny_model.fingerprint
    with pytest.raises(ValueError, match="trained on another robot or plant configuration"):
        ModelBasedController(tiny_model, "fl", joint_names=joint_names(other), plant_fingerprint=plant_fingerprint(other))
    with pytest.raises(ValueError, match="trained on another robot or plant configuration"):
        TorqueUncertainty(tiny_model, "fl", plant_fingerprint=plant_fingerprint(other))
    same = make_controller_plant(PlantOptions())
    ModelBasedController(tiny_model, "fl", joint_names=joint_names(same), plant_fingerprint=plant_fingerprint(same))
    from gpfl_drake.paper.study import gp_controller

    with pytest.raises(ValueError, match="another robot or plant configuration"):
        gp_controller(tiny_model, "GP-FL", TrackingConfig(plant=PlantOptions(joint_damping=5.0)))


class BadTrajectory:
    num_joints = 7

    def __init__(self, sizes):
        self.sizes = sizes

    def evaluate(self, t):
        return tuple(np.zeros(s) for s in self.sizes)


@pytest.mark.parametrize("sizes", [(6, 7, 7), (8, 8, 8), ((1, 7), (1, 7), (1, 7))], ids=str)
def test_reference_source_refuses_samples_of_the_wrong_shape(sizes):
    source = ReferenceSource(BadTrajectory(sizes))
    context = source.CreateDefaultContext()
    with pytest.raises(RuntimeError, match=r"must return \(r, ṙ, r̈\), each of shape \(7,\)"):
        source.GetOutputPort("desired_state").Eval(context)
    with pytest.raises(TypeError, match="trajectory must have evaluate"):
        ReferenceSource(None)


def test_trajectories_refuse_bad_input():
    r = np.zeros((5, 7))
    with pytest.raises(ValueError, match="share one shape"):
        SampledTrajectory(0.1, r, r[:4], r)
    for dt in (0.0, -0.1, float("nan")):
        with pytest.raises(ValueError, match="dt"):
            SampledTrajectory(dt, r, r, r)
    with pytest.raises(ValueError, match="non-finite"):
        SampledTrajectory(0.1, np.full((5, 7), np.nan), r, r)
    with pytest.raises(ValueError, match="time must be finite"):
        SampledTrajectory(0.1, r, r, r).evaluate(np.nan)
    ref = PaperReference.from_seed(np.zeros(7), 0)
    with pytest.raises(ValueError, match="time must be finite"):
        ref.evaluate(np.nan)
    with pytest.raises(ValueError, match="lower has non-finite"):
        ref.check_limits(np.full(7, np.nan), np.full(7, np.nan), 1.0)
    with pytest.raises(ValueError, match="horizon"):
        ref.check_limits(-np.ones(7), np.ones(7), -1.0)
    for kwargs, message in ((dict(duration=-1.0), "duration"), (dict(duration=1e-4), "at least 2 steps"), (dict(dt=0.0), "dt"),
                            (dict(cutoff_hz=0.0), "cutoff_hz"), (dict(cutoff_hz=600.0), "Nyquist"), (dict(center=[np.nan] * 7), "center")):
        args = dict(center=np.zeros(7), amplitude=0.3, duration=1.0, dt=1e-3, seed=0) | kwargs
        with pytest.raises(ValueError, match=message):
            filtered_noise_reference(**args)


def test_dataset_refuses_bad_metadata_and_names():
    a = np.zeros((3, 2))
    with pytest.raises(TypeError, match="joint_names must be a sequence of str"):
        InverseDynamicsDataset(a, a, a, a, 0.01, "ab")
    with pytest.raises(ValueError, match="distinct"):
        InverseDynamicsDataset(a, a, a, a, 0.01, ("j", "j"))
    with pytest.raises(ValueError, match="dt"):
        InverseDynamicsDataset(a, a, a, a, True, ("a", "b"))
    with pytest.raises(ValueError, match="no samples"):
        InverseDynamicsDataset(a[:0], a[:0], a[:0], a[:0], 0.01, ("a", "b"))
    with pytest.raises(ValueError, match="JSON"):
        InverseDynamicsDataset(a, a, a, a, 0.01, ("a", "b"), meta={"x": object()})
    with pytest.raises(TypeError, match="meta must be a dict"):
        InverseDynamicsDataset(a, a, a, a, 0.01, ("a", "b"), meta=[1])
    with pytest.raises(TypeError, match="complex"):
        InverseDynamicsDataset(a + 0j, a, a, a, 0.01, ("a", "b"))
    assert InverseDynamicsDataset(a, a, a, a, np.float32(0.01), ("a", "b")).dt == pytest.approx(0.01)


def test_model_calls_refuse_complex_input_and_name_the_right_argument(tiny_model):
    q = np.zeros(7)
    with pytest.raises(TypeError, match="q is complex"):
        tiny_model.inverse_dynamics(q + 0j, q, q)
    with pytest.raises(TypeError, match="vdot is complex"):
        tiny_model.predict(q, q, q + 0j)
    with pytest.raises(ValueError, match=r"q must have shape \(7,\)"):
        tiny_model.components_plain(q[:6], q)


def test_validation_helpers():
    assert real(3, "x") == 3.0 and integer(np.int64(4), "k") == 4
    with pytest.raises(TypeError, match="x must be a number"):
        real(True, "x")
    with pytest.raises(ValueError, match="x must be > 0"):
        real(0, "x", positive=True)
    with pytest.raises(TypeError, match="k must be an integer"):
        integer(2.0, "k")
    np.testing.assert_array_equal(real_vector(2, "v", 3, allow_scalar=True), [2.0, 2.0, 2.0])
    with pytest.raises(ValueError, match=r"v must have shape \(3,\)"):
        real_vector([1, 2], "v", 3)
    with pytest.raises(TypeError, match="real numbers"):
        real_vector(["a"], "v")


def test_numpy_numbers_are_accepted_and_stored_as_python_numbers():
    """numpy scalars and 0-d arrays are numbers too; configs keep Python numbers, because they go into
    JSON metadata and cache keys."""
    import json
    from dataclasses import asdict

    config = CollectionConfig(duration=np.float32(2.0), seed=np.int64(3), kp=np.float32(1500), downsample=np.int64(10),
                              plant=PlantOptions(time_step=np.float32(1e-3), joint_damping=np.array(0.5)))
    assert type(config.seed) is int and type(config.kp) is float and type(config.plant.time_step) is float
    json.dumps(config.to_meta(), allow_nan=False)
    tracking = TrackingConfig(initial_error=np.array(0.1), omega=np.array(100.0), seed=np.int32(2))
    assert tracking.initial_error == 0.1 and type(tracking.omega) is float and type(tracking.seed) is int
    json.dumps(asdict(tracking.plant))
    assert pd_gains(np.array(100.0))[0][0] == 1e4
    assert TrainingOptions(subset_size=np.int64(10), noise_floor=np.float32(1e-6)).subset_size == 10
