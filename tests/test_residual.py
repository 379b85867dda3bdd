"""Tests of gpfl_drake.residual: a zero GP gives the nominal model exactly; the sum's components are
the sums of components; the residual's data, fingerprints and refusals; on noise-free data from a
robot with a payload the residual model beats the nominal model."""

import copy
import dataclasses

import numpy as np
import pytest

from gpfl_drake.collection import CollectionConfig, collect_dataset
from gpfl_drake.dynamics import IncompatibleModelError
from gpfl_drake.gp import GPPosterior, TrainingOptions
from gpfl_drake.gp_model import GPInverseDynamics
from gpfl_drake.metrics import nmse_percent
from gpfl_drake.mismatch.friction import JointFrictionModel
from gpfl_drake.mismatch.options import JointFriction, Payload, TrueRobot
from gpfl_drake.mismatch.world import TrueWorld, nominal_model
from gpfl_drake.plant import PlantOptions, joint_types
from gpfl_drake.residual import ResidualInverseDynamics, nominal_fingerprint_of, residual_dataset, train_residual
from gpfl_drake.systems import ModelBasedController
from helpers import NARROW, N, controller_torque, inputs_near_data

pytestmark = pytest.mark.usefixtures("single_thread_math")


def recorded_as_residual(model: GPInverseDynamics, nominal, alpha=None) -> GPInverseDynamics:
    """The same GP (with ``alpha`` if given) whose training record says its targets are residuals of
    ``nominal``, as :func:`residual_dataset` writes it: for tests of the sum's arithmetic only."""
    p = model.posterior
    posterior = p if alpha is None else GPPosterior(p.kernel, p.X, p.Y, p.noise_var, alpha=alpha)
    return GPInverseDynamics(posterior, model.kernel_name, model.joint_names, model.joint_types, model.fingerprint,
                             {"dataset_meta": {"target": "residual", "residual_of": nominal.fingerprint}})


def zeroed(model: GPInverseDynamics, nominal) -> GPInverseDynamics:
    """The same GP with α = 0: a posterior mean of exactly zero everywhere."""
    return recorded_as_residual(model, nominal, alpha=np.zeros_like(model.posterior.alpha))


@pytest.fixture(scope="module")
def nominal():
    return nominal_model()


@pytest.mark.parametrize("kernel", ["se", "gip"])
def test_a_zero_gp_residual_is_the_nominal_model_exactly(gp_models, nominal, kernel, rng):
    model = ResidualInverseDynamics(nominal, zeroed(gp_models[kernel], nominal))
    step, nominal_step = model.evaluator(), nominal.evaluator()
    for _ in range(3):
        q, v, r, rd, rdd = inputs_near_data(rng)
        assert np.array_equal(model.inverse_dynamics(q, v, rdd), nominal.inverse_dynamics(q, v, rdd))
        assert np.array_equal(step.inverse_dynamics(q, v, rdd), nominal_step.inverse_dynamics(q, v, rdd))
        c, cn = model.components(q, v), nominal.components(q, v)
        assert np.array_equal(c.M, cn.M) and np.array_equal(c.n, cn.n) and np.array_equal(c.g, cn.g)
        fl = [controller_torque(ModelBasedController(m, "fl"), q, v, r, rd, rdd) for m in (model, nominal)]
        assert np.array_equal(*fl)
        # GP-FL-DCE's M̂ a is a BLAS product, whose rounding may follow the arrays' memory alignment:
        # equal components, torques equal to a few ulp
        dce = [controller_torque(ModelBasedController(m, "fl_dce"), q, v, r, rd, rdd) for m in (model, nominal)]
        assert np.allclose(*dce, rtol=1e-14, atol=1e-12)
    Q = np.stack([inputs_near_data(rng)[0] for _ in range(4)])
    assert np.array_equal(model.inverse_dynamics(Q, 0 * Q, Q), nominal.inverse_dynamics(Q, 0 * Q, Q))


@pytest.mark.parametrize("kernel", ["se", "gip"])
def test_components_are_the_sums_of_the_nominal_and_the_gp_components(gp_models, nominal, kernel, rng):
    gp = recorded_as_residual(gp_models[kernel], nominal)
    model = ResidualInverseDynamics(nominal, gp)
    q, v, _, _, a = inputs_near_data(rng)
    c, cn, cg = model.components(q, v), nominal.components(q, v), gp.components(q, v)  # eq. 8-10 on the GP
    for got, want in ((c.M, cn.M + cg.M), (c.n, cn.n + cg.n), (c.g, cn.g + cg.g)):
        assert np.array_equal(got, want)
    assert np.array_equal(model.evaluator().inverse_dynamics(q, v, a), nominal.inverse_dynamics(q, v, a) + gp.inverse_dynamics(q, v, a))
    # GP-FL-DCE's torque: the nominal's exact M a + n (Drake) plus the GP's own compiled one
    want = cn.M @ a + cn.n + gp.evaluator().components_torque(q, v, a)
    assert np.array_equal(model.evaluator().components_torque(q, v, a), want)
    np.testing.assert_allclose(want, c.torque(a), rtol=1e-12, atol=1e-9)
    assert model.fingerprint == gp.fingerprint and model.kernel_name == kernel


def test_residual_dataset_holds_the_residual_and_records_the_nominal(tiny_dataset, nominal):
    world = dict(tiny_dataset.meta, nominal_fingerprint="cd" * 32)  # what a world describes, as TrueWorld does
    data = dataclasses.replace(tiny_dataset, joint_types=joint_types(nominal.plant), plant_fingerprint="ab" * 32, meta=world)
    res = residual_dataset(data, nominal)
    assert np.allclose(res.tau + nominal.inverse_dynamics(res.q, res.v, res.vdot), data.tau, rtol=1e-12, atol=1e-9)
    assert res.meta["residual_of"] == nominal.fingerprint and res.meta["target"] == "residual"
    assert res.meta["nominal_fingerprint"] == "cd" * 32  # the world's description, kept as it was
    assert (res.plant_fingerprint, res.joint_types) == ("ab" * 32, ("revolute",) * N)  # the robot's, kept
    assert "target" not in data.meta  # the original is untouched
    with pytest.raises(ValueError, match="already residuals"):
        residual_dataset(res, nominal)
    anonymous = copy.copy(nominal)
    anonymous.fingerprint = ""
    with pytest.raises(ValueError, match="has no fingerprint"):
        residual_dataset(data, anonymous)


def test_a_residual_learned_against_another_nominal_model_is_refused(tiny_dataset, nominal):
    options = TrainingOptions(subset_size=40, max_iterations=2, verbose=False)
    model = train_residual(tiny_dataset, nominal, "gip", options=options)
    assert model.residual.info["dataset_meta"]["residual_of"] == nominal.fingerprint  # the model's record
    ResidualInverseDynamics(nominal_model(), model.residual)  # the same URDF and options: accepted
    other = nominal_model(PlantOptions(joint_damping=0.1))
    with pytest.raises(IncompatibleModelError, match="learned against another nominal model") as err:
        ResidualInverseDynamics(other, model.residual)
    assert nominal.fingerprint in str(err.value) and other.fingerprint in str(err.value)
    with pytest.raises(TypeError, match="the residual model must be an InverseDynamicsModel .*object has no joint_names"):
        ResidualInverseDynamics(nominal, object())


@pytest.mark.parametrize("meta", ["collected", "true_world"])
def test_a_model_of_the_full_torque_is_refused_as_a_residual(gp_models, tiny_dataset, nominal, meta, tmp_path):
    """A GP trained on measured torques already holds the nominal torque: added to the nominal model
    it would count it twice. Its data's metadata may name the nominal plant (TrueWorld's
    description does), which does not make its targets residuals. Also after a round trip through
    a model file."""
    gp = gp_models["se"]
    X = gp.posterior.X[:20]
    q, v, a = X[:, :N], X[:, N : 2 * N], X[:, 2 * N :]
    full_torque = nominal.inverse_dynamics(q, v, a)  # its data are the nominal robot's: its targets are this torque
    assert np.linalg.norm(gp.inverse_dynamics(q, v, a) - full_torque) < 0.05 * np.linalg.norm(full_torque)
    dataset_meta = dict(tiny_dataset.meta, **({"nominal_fingerprint": nominal.fingerprint} if meta == "true_world" else {}))
    full = GPInverseDynamics(gp.posterior, gp.kernel_name, gp.joint_names, gp.joint_types, gp.fingerprint,
                             dict(gp.info, dataset_meta=dataset_meta))
    for model in (full, GPInverseDynamics.load(full.save(tmp_path / "full.npz"))):
        with pytest.raises(IncompatibleModelError, match="not trained on residuals of a nominal model") as err:
            ResidualInverseDynamics(nominal, model)
        assert "recorded fingerprint: none" in str(err.value) and nominal.fingerprint in str(err.value)
        assert "retrain" in str(err.value)


def test_a_residual_model_file_from_before_residual_of_is_recognised(gp_models, nominal, tmp_path):
    """Files from before ``residual_of`` record a residual as ``target = "residual"`` with the
    nominal's fingerprint as ``nominal_fingerprint``: that is a residual of that nominal model."""
    gp = gp_models["se"]
    for fingerprint, accepted in ((nominal.fingerprint, True), ("ef" * 32, False)):
        old = GPInverseDynamics(gp.posterior, gp.kernel_name, gp.joint_names, gp.joint_types, gp.fingerprint,
                                {"dataset_meta": {"target": "residual", "nominal_fingerprint": fingerprint}})
        loaded = GPInverseDynamics.load(old.save(tmp_path / "old.npz"))
        assert nominal_fingerprint_of(loaded) == fingerprint
        if accepted:
            ResidualInverseDynamics(nominal, loaded)
        else:
            with pytest.raises(IncompatibleModelError, match="learned against another nominal model"):
                ResidualInverseDynamics(nominal, loaded)


def test_an_analytic_residual_is_checked_by_what_it_declares(nominal):
    """The friction model is not learned: it declares the nominal model it belongs to (or none)."""
    friction = JointFriction(coulomb=(1.0,) * N, viscous=(0.2,) * N, width=0.05)
    q = np.linspace(-0.5, 0.5, N)
    for declared in ("", nominal.fingerprint):
        model = ResidualInverseDynamics(nominal, JointFrictionModel(friction, nominal.joint_names, "", declared))
        np.testing.assert_allclose(model.inverse_dynamics(q, q, q), nominal.inverse_dynamics(q, q, q) + friction.torque(q), rtol=1e-15)
    with pytest.raises(IncompatibleModelError, match="made against another nominal model"):
        ResidualInverseDynamics(nominal, JointFrictionModel(friction, nominal.joint_names, "", "ef" * 32))


def test_on_noise_free_data_the_residual_model_beats_the_nominal_model(nominal):
    robot = TrueRobot(payload=Payload.solid_cylinder(6.0, 0.05, 0.15, com=(0.0, 0.0, 0.12)))
    data = {}
    for which, seed, duration in (("train", 11, 3.0), ("test", 12, 1.5)):
        data[which] = collect_dataset(CollectionConfig(duration=duration, seed=seed, **NARROW), progress=False, world=TrueWorld(robot))
    model = train_residual(data["train"], nominal, "gip", options=TrainingOptions(subset_size=100, max_iterations=15, verbose=False))
    test = data["test"]
    ours = nmse_percent(model.inverse_dynamics(test.q, test.v, test.vdot), test.tau)
    theirs = nmse_percent(nominal.inverse_dynamics(test.q, test.v, test.vdot), test.tau)
    assert np.mean(ours) < 0.2 * np.mean(theirs), f"residual {ours}, nominal {theirs}"
    wrong = theirs > 1.0  # the joints whose nominal torque the payload makes wrong (not j7: the payload is on its axis)
    assert wrong.sum() >= 5 and np.all(ours[wrong] < theirs[wrong]), f"residual {ours}, nominal {theirs}"
    assert np.all(ours[1:4] < 0.1 * theirs[1:4])  # the joints that carry the payload's weight
