"""Tests of gpfl_drake.dynamics: the finiteness check of the control step, check_vector, the
component estimates of eq. 8-10 on a known affine model, and the model contract: every
implementation (SE and GIP GPs, Drake's exact model, a residual sum, the joint friction, a user's
model with only the required methods) against its own inverse dynamics through eq. 8-10, and
against Drake's dynamics or a closed form where there is one."""

import numpy as np
import pytest
from pydrake.multibody.tree import JointIndex, MultibodyForces

from gpfl_drake.dynamics import (DynamicsComponents, InverseDynamicsModel, LearnedInverseDynamicsModel, StepEvaluator, all_finite,
                                 check_protocol, check_vector, estimate_components, missing_members)
from gpfl_drake.gp import TrainingOptions
from gpfl_drake.mismatch.friction import JointFrictionModel
from gpfl_drake.mismatch.options import JointFriction
from gpfl_drake.plant import ExactInverseDynamics
from gpfl_drake.residual import ResidualInverseDynamics, train_residual
from helpers import N, inputs_near_data


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("where", [0, N // 2, N - 1])
def test_all_finite_finds_every_non_finite_entry(bad, where):
    x = np.linspace(-2.0, 2.0, N)
    assert all_finite(x)
    x[where] = bad
    assert not all_finite(x)
    assert all_finite(x) == bool(np.isfinite(x).all())


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
def test_all_finite_is_not_fooled_by_overflow_of_its_shortcut():
    big = np.finfo(float).max
    x = np.array([big, big, 1e300, 0.0])  # the sum overflows to inf, though every entry is finite
    assert all_finite(x)
    x[1] = np.nan
    assert not all_finite(x)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # inf + (-inf) in the sum
def test_all_finite_matches_numpy_on_random_vectors():
    rng = np.random.default_rng(3)
    specials = np.array([np.nan, np.inf, -np.inf, 1e160, -1e308, np.finfo(float).max, 0.0, 5e-324])
    for _ in range(500):
        x = rng.normal(0, 10, 2 * N)  # a state [q, v]
        k = rng.integers(0, 3)
        x[rng.choice(2 * N, k, replace=False)] = rng.choice(specials, k)
        assert all_finite(x) == bool(np.isfinite(x).all()), x


def test_check_vector_names_the_problem():
    assert check_vector([1, 2, 3], 3, "q").dtype == np.float64
    with pytest.raises(ValueError, match=r"q must have shape \(3,\), got \(2,\)"):
        check_vector([1.0, 2.0], 3, "q")
    with pytest.raises(ValueError, match="vdot has non-finite entries"):
        check_vector([1.0, np.nan, 3.0], 3, "vdot")
    assert check_vector([1e200, 1.0, -1e300], 3, "v")[0] == 1e200  # large but finite: kept, not clamped


def test_components_plain_orientation_on_a_known_affine_model():
    """estimate_components (behind components_plain) on f(q, v, a) = B a + h(q, v) with B not symmetric."""
    B = np.array([[2.0, -1.0, 0.5], [3.0, 1.0, 0.0], [-4.0, 0.25, 6.0]])

    def f(Q, V, A):
        return A @ B.T + np.sin(Q) + V**2 + 1.5

    q, v = np.array([0.1, -0.7, 2.0]), np.array([0.3, -1.2, 0.0])
    c = estimate_components(f, q, v)
    np.testing.assert_allclose(c.M, B, rtol=0, atol=1e-15)
    np.testing.assert_allclose(c.g, np.sin(q) + 1.5, rtol=0, atol=1e-15)
    np.testing.assert_allclose(c.n, np.sin(q) + v**2 + 1.5, rtol=0, atol=1e-15)
    np.testing.assert_allclose(c.torque(np.array([1.0, 2.0, 3.0])), f(q[None], v[None], np.array([[1.0, 2.0, 3.0]]))[0], atol=1e-14)


# -- the model contract ------------------------------------------------------------------------------
class UserModel(InverseDynamicsModel):
    """A user's model with only what the contract requires: ``f = A q̈ + sin q + q̇ ∘ |q̇|``, A not symmetric."""

    def __init__(self, joint_names):
        self.joint_names, self.num_joints, self.fingerprint = tuple(joint_names), len(joint_names), ""
        self.A = 3.0 * np.eye(self.num_joints) + np.random.default_rng(7).normal(0.0, 0.3, (self.num_joints, self.num_joints))

    def inverse_dynamics(self, q, v, vdot):
        q, v, vdot = (np.asarray(x, dtype=float) for x in (q, v, vdot))
        return vdot @ self.A.T + np.sin(q) + v * np.abs(v)

    def components(self, q, v):
        q, v = check_vector(q, self.num_joints, "q"), check_vector(v, self.num_joints, "v")
        return DynamicsComponents(M=self.A.copy(), n=np.sin(q) + v * np.abs(v), g=np.sin(q))


FRICTION = JointFriction(coulomb=tuple(np.linspace(1.0, 3.0, N)), viscous=tuple(np.linspace(0.1, 0.7, N)), width=0.05)


def drake_truth(plant, q, v, a):
    """τ, M, n, g from MultibodyPlant alone: CalcInverseDynamics with the force elements, the mass
    matrix, ``n = C q̇ − τ_g + D q̇`` from the bias term and the joints' damping, ``g = −τ_g``."""
    context, forces = plant.CreateDefaultContext(), MultibodyForces(plant)
    plant.SetPositions(context, q)
    plant.SetVelocities(context, v)
    plant.CalcForceElementsContribution(context, forces)
    damping = np.zeros(plant.num_velocities())
    for i in range(plant.num_joints()):
        joint = plant.get_joint(JointIndex(i))
        if joint.num_velocities() == 1:
            damping[joint.velocity_start()] = joint.default_damping()
    g = -plant.CalcGravityGeneralizedForces(context)
    return plant.CalcInverseDynamics(context, a, forces), plant.CalcMassMatrix(context), plant.CalcBiasTerm(context) + g + damping * v, g


def friction_truth(q, v, a):
    Fc, Fv = np.array(FRICTION.coulomb), np.array(FRICTION.viscous)
    tau = Fc * np.tanh(v / FRICTION.width) + Fv * v
    return tau, np.zeros((N, N)), tau, np.zeros(N)


@pytest.fixture(scope="module")
def residual_model(controller_plant, tiny_dataset, single_thread_math):
    """Drake's exact model plus a small GIP GP trained on what it misses in the tiny data set."""
    options = TrainingOptions(subset_size=40, max_iterations=3, verbose=False)
    return train_residual(tiny_dataset, ExactInverseDynamics(controller_plant), "gip", options=options)


#: name → (the model, its ground truth ``(q, v, a) → (τ, M, n, g)`` or None, whether f is affine in q̈,
#: the tolerance relative to the torque's and M's size). The SE GP's M̂ is a unit-step difference
#: of two posterior means, not a derivative (f is not affine in q̈), so only its eq. 8-10 identity
#: holds, and there the compiled components and the plain batched mean behind its ``inverse_dynamics``
#: differ most (measured 7e-9; GIP 7e-11, the others 2e-15 or less).
CASES = {
    "se": (lambda r: r.getfixturevalue("gp_models")["se"], None, False, 5e-7),
    "gip": (lambda r: r.getfixturevalue("gp_models")["gip"], None, True, 1e-8),
    "exact": (lambda r: r.getfixturevalue("exact_model"), "drake", True, 1e-12),
    "residual": (lambda r: r.getfixturevalue("residual_model"), None, True, 1e-10),
    "friction": (lambda r: JointFrictionModel(FRICTION, r.getfixturevalue("exact_model").joint_names, "", ""), friction_truth, True, 1e-12),
    "user": (lambda r: UserModel(r.getfixturevalue("exact_model").joint_names), None, True, 1e-12),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_every_model_keeps_the_contract(request, name):
    """The step evaluator equals the checked methods; ``components_torque`` (the model's and the
    evaluator's, own or default) equals ``components(q, v).torque(a)``; the components are those of
    the model's own inverse dynamics through eq. 8-10 (ĝ = f(q, 0, 0), M̂ e_j = f(q, 0, e_j) − ĝ,
    n̂ = f(q, q̇, 0)), ``components_torque`` is ``f(q, q̇, a)`` where f is affine in q̈; and Drake's
    dynamics or a closed form, where there is one, agree with all of it."""
    make, truth, affine, rtol = CASES[name]
    model = make(request)
    if truth == "drake":
        plant = model.plant
        truth = lambda q, v, a: drake_truth(plant, q, v, a)  # noqa: E731
    step = model.evaluator()
    assert isinstance(model, InverseDynamicsModel) and isinstance(step, StepEvaluator)
    rng = np.random.default_rng(11)
    for _ in range(3):
        q, v, _, _, _ = inputs_near_data(rng)
        a = rng.normal(0.0, 3.0, N)
        tau = model.inverse_dynamics(q, v, a)
        c = model.components(q, v)
        scale = max(1.0, np.abs(tau).max(), np.abs(c.M).max())

        def close(got, want, what):
            np.testing.assert_allclose(got, want, rtol=0, atol=rtol * scale, err_msg=f"{name}: {what}")

        close(step.inverse_dynamics(q, v, a), tau, "evaluator's inverse dynamics")
        cs = step.components(q, v)
        for field in ("M", "n", "g"):
            close(getattr(cs, field), getattr(c, field), f"evaluator's {field}")
        torque = c.torque(a)
        close(model.components_torque(q, v, a), torque, "model's components_torque")
        close(step.components_torque(q, v, a), torque, "evaluator's components_torque")
        eq = estimate_components(model.inverse_dynamics, q, v)  # eq. 8-10 on the model's own (batched) inverse dynamics
        for field in ("M", "n", "g"):
            close(getattr(c, field), getattr(eq, field), f"{field} against eq. 8-10 of inverse_dynamics")
        if affine:
            close(torque, tau, "components' torque against inverse_dynamics")
        if truth is not None:
            t_tau, t_M, t_n, t_g = truth(q, v, a)
            for got, want, what in ((tau, t_tau, "τ"), (c.M, t_M, "M"), (c.n, t_n, "n"), (c.g, t_g, "g"),
                                    (model.components_torque(q, v, a), t_M @ a + t_n, "M a + n")):
                close(got, want, f"{what} against the ground truth")


def test_a_model_missing_a_required_method_cannot_be_made_and_duck_types_are_named():
    class NoComponents(InverseDynamicsModel):
        def inverse_dynamics(self, q, v, vdot):
            return vdot

    with pytest.raises(TypeError, match="abstract method.*components"):
        NoComponents()

    class Duck:
        joint_names, num_joints, fingerprint = ("a",), 1, ""

        def inverse_dynamics(self, q, v, vdot):
            return vdot

        def components(self, q, v):
            return DynamicsComponents(M=np.eye(1), n=np.zeros(1), g=np.zeros(1))

    assert missing_members(Duck(), InverseDynamicsModel) == ["components_torque", "evaluator"]
    assert not isinstance(Duck(), InverseDynamicsModel)
    with pytest.raises(TypeError, match=r"^the model must be an InverseDynamicsModel \(gpfl_drake.dynamics\): Duck has no "
                                        r"components_torque, evaluator$"):
        check_protocol(Duck(), InverseDynamicsModel, "the model")


def test_learned_models_are_the_gp_and_a_residual_with_a_learned_residual(gp_models, residual_model, exact_model, tiny_dataset):
    gp = gp_models["se"]
    assert isinstance(gp, LearnedInverseDynamicsModel) and gp.kernel_name == "se"
    assert isinstance(residual_model, LearnedInverseDynamicsModel) and residual_model.kernel_name == "gip"
    assert np.array_equal(residual_model.training_inputs, tiny_dataset.X)  # the states the residual GP was trained on
    oracle = ResidualInverseDynamics(exact_model, JointFrictionModel(FRICTION, exact_model.joint_names, "", ""))
    for model in (exact_model, oracle, UserModel(exact_model.joint_names)):
        assert not isinstance(model, LearnedInverseDynamicsModel)
        assert missing_members(model, LearnedInverseDynamicsModel) == ["training_inputs", "kernel_name"]
