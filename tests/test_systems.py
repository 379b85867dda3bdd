"""Tests of gpfl_drake.systems (controllers, reference source) and of PaperReference, against
Drake's own inverse dynamics, Drake's InverseDynamicsController and analytic formulas."""

import numpy as np
import pytest
from pydrake.multibody.tree import MultibodyForces
from pydrake.systems.controllers import InverseDynamicsController

from gpfl_drake.experiments import TrackingConfig
from gpfl_drake.plant import NOMINAL_Q0, ExactInverseDynamics, PlantOptions, joint_limits, joint_names, make_controller_plant
from gpfl_drake.laws import pd_gains
from gpfl_drake.systems import ModelBasedController, ReferenceSource
from gpfl_drake.trajectories import PaperReference

N = 7
KP, KD = np.full(N, 1e4), np.full(N, 400.0)


def assert_rel_close(a, b, rtol=1e-9, what=""):
    """Norm-relative comparison ||a − b|| <= rtol · max(1, ||b||)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape, f"{what}: shape {a.shape} != {b.shape}"
    err = np.linalg.norm(a - b)
    assert err <= rtol * max(1.0, np.linalg.norm(b)), f"{what}: ||a-b|| = {err:.3e}, ||b|| = {np.linalg.norm(b):.3e}"


def random_inputs(plant, rng):
    lo, hi = joint_limits(plant)
    q = rng.uniform(0.8 * lo, 0.8 * hi)
    v = rng.standard_normal(N)
    r = q + 0.05 * rng.standard_normal(N)
    rd = rng.standard_normal(N)
    rdd = 5.0 * rng.standard_normal(N)
    return q, v, r, rd, rdd


def fix_inputs(system, context, q, v, r, rd, rdd):
    system.GetInputPort("estimated_state").FixValue(context, np.concatenate([q, v]))
    system.GetInputPort("desired_state").FixValue(context, np.concatenate([r, rd]))
    system.GetInputPort("desired_acceleration").FixValue(context, rdd)


def controller_torque(controller, q, v, r, rd, rdd):
    context = controller.CreateDefaultContext()
    fix_inputs(controller, context, q, v, r, rd, rdd)
    return controller.GetOutputPort("generalized_force").Eval(context)


def drake_inverse_dynamics(plant, q, v, vdot):
    """τ from MultibodyPlant.CalcInverseDynamics with the plant's force elements (damping) applied."""
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q)
    plant.SetVelocities(context, v)
    forces = MultibodyForces(plant)
    plant.CalcForceElementsContribution(context, forces)
    return plant.CalcInverseDynamics(context, vdot, forces)


# ---------------------------------------------------------------------------------------------
# 1. The FL laws with the exact model are Drake's inverse dynamics of the commanded acceleration.


def test_fl_controller_equals_drake_inverse_dynamics(controller_plant, exact_model, rng):
    fl = ModelBasedController(exact_model, "fl", KP, KD, joint_names=joint_names(controller_plant))
    dce = ModelBasedController(exact_model, "fl_dce", KP, KD)
    assert [fl.get_input_port(i).get_name() for i in range(3)] == ["estimated_state", "desired_state", "desired_acceleration"]
    for _ in range(10):
        q, v, r, rd, rdd = random_inputs(controller_plant, rng)
        a = rdd + KP * (r - q) + KD * (rd - v)
        expected = drake_inverse_dynamics(controller_plant, q, v, a)
        tau = controller_torque(fl, q, v, r, rd, rdd)
        assert_rel_close(tau, expected, what="FL torque")
        assert_rel_close(controller_torque(dce, q, v, r, rd, rdd), tau, what="FL-DCE torque")


def test_ff_pd_law(controller_plant, exact_model, rng):
    kp, kd = np.full(N, 300.0), np.full(N, 20.0)
    ffpd = ModelBasedController(exact_model, "ff_pd", kp, kd)
    q, v, r, rd, rdd = random_inputs(controller_plant, rng)
    expected = drake_inverse_dynamics(controller_plant, r, rd, rdd) + kp * (r - q) + kd * (rd - v)
    assert_rel_close(controller_torque(ffpd, q, v, r, rd, rdd), expected, what="FF-PD torque")


def test_scalar_gains_broadcast(controller_plant, exact_model, rng):
    q, v, r, rd, rdd = random_inputs(controller_plant, rng)
    scalar = ModelBasedController(exact_model, "fl", 1e4, 400.0)
    default = ModelBasedController(exact_model, "fl")  # pd_gains(100, 2)
    vector = ModelBasedController(exact_model, "fl", KP, KD)
    tau = controller_torque(vector, q, v, r, rd, rdd)
    np.testing.assert_array_equal(controller_torque(scalar, q, v, r, rd, rdd), tau)
    np.testing.assert_array_equal(controller_torque(default, q, v, r, rd, rdd), tau)


# ---------------------------------------------------------------------------------------------
# 2. Same torque as Drake's InverseDynamicsController.
#
# Drake's InverseDynamicsController does include joint damping: its InverseDynamics system calls
# CalcForceElementsContribution (which adds −D v) before CalcInverseDynamics. Checked here by
# running the comparison with the file's damping (0.5), with none and with a large one (50, whose
# term 50 |v| is about 1e-2 of ||τ|| at these inputs, 1e7 times the tolerance), each time with the
# same plant for both controllers: a controller that left damping out would fail the 50 case.


@pytest.mark.parametrize("damping", [None, 0.0, 50.0])
def test_fl_controller_matches_drake_inverse_dynamics_controller(damping, rng):
    plant = make_controller_plant(PlantOptions(joint_damping=damping))
    ours = ModelBasedController(ExactInverseDynamics(plant), "fl", KP, KD)
    drake = InverseDynamicsController(plant, KP, np.zeros(N), KD, has_reference_acceleration=True)
    for _ in range(5):
        q, v, r, rd, rdd = random_inputs(plant, rng)
        context = drake.CreateDefaultContext()  # integrator state 0; irrelevant with ki = 0
        drake.get_input_port_estimated_state().FixValue(context, np.concatenate([q, v]))
        drake.get_input_port_desired_state().FixValue(context, np.concatenate([r, rd]))
        drake.get_input_port_desired_acceleration().FixValue(context, rdd)
        expected = drake.GetOutputPort("generalized_force").Eval(context)
        assert_rel_close(controller_torque(ours, q, v, r, rd, rdd), expected, what=f"damping={damping}")


def test_damping_matters_in_the_drake_comparison(rng):
    """The 50 N·m·s/rad case above is discriminating: the damping term exceeds the tolerance."""
    plant = make_controller_plant(PlantOptions(joint_damping=50.0))
    undamped = ModelBasedController(ExactInverseDynamics(make_controller_plant(PlantOptions(joint_damping=0.0))), "fl", KP, KD)
    drake = InverseDynamicsController(plant, KP, np.zeros(N), KD, has_reference_acceleration=True)
    q, v, r, rd, rdd = random_inputs(plant, rng)
    context = drake.CreateDefaultContext()
    fix_inputs(drake, context, q, v, r, rd, rdd)
    expected = drake.GetOutputPort("generalized_force").Eval(context)
    difference = controller_torque(undamped, q, v, r, rd, rdd) - expected
    np.testing.assert_allclose(difference, -50.0 * v, rtol=1e-6, atol=1e-6)
    assert np.linalg.norm(difference) > 1e-6 * np.linalg.norm(expected)


# ---------------------------------------------------------------------------------------------
# 3. Errors.


def test_wrong_port_size_raises(exact_model):
    controller = ModelBasedController(exact_model, "fl")
    context = controller.CreateDefaultContext()
    with pytest.raises(RuntimeError, match="estimated_state"):
        controller.GetInputPort("estimated_state").FixValue(context, np.zeros(13))
    with pytest.raises(RuntimeError, match="desired_acceleration"):
        controller.GetInputPort("desired_acceleration").FixValue(context, np.zeros(14))


@pytest.mark.parametrize("port", ["estimated_state", "desired_state", "desired_acceleration"])
def test_non_finite_input_raises_naming_the_port(port, exact_model):
    controller = ModelBasedController(exact_model, "fl")
    context = controller.CreateDefaultContext()
    fix_inputs(controller, context, NOMINAL_Q0, np.zeros(N), NOMINAL_Q0, np.zeros(N), np.zeros(N))
    bad = controller.GetInputPort(port).Eval(context).copy()
    bad[3] = np.nan
    controller.GetInputPort(port).FixValue(context, bad)
    with pytest.raises(RuntimeError, match=port):
        controller.GetOutputPort("generalized_force").Eval(context)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_computed_torque_raises(bad, exact_model):
    """A model that returns a non-finite torque (a GP far outside its data can overflow) stops the
    simulation with an error naming the controller and the time, instead of driving the plant."""

    class Overflowing:
        num_joints, joint_names, fingerprint = exact_model.num_joints, exact_model.joint_names, ""

        def inverse_dynamics(self, q, v, vdot):
            tau = exact_model.inverse_dynamics(q, v, vdot)
            tau[2] = bad
            return tau

        def components(self, q, v):
            return exact_model.components(q, v)

        def evaluator(self):
            return self

    controller = ModelBasedController(Overflowing(), "fl", name="overflowing FL")
    context = controller.CreateDefaultContext()
    fix_inputs(controller, context, NOMINAL_Q0, np.zeros(N), NOMINAL_Q0, np.zeros(N), np.zeros(N))
    with pytest.raises(RuntimeError, match="overflowing FL: computed torque is not finite at t = 0"):
        controller.GetOutputPort("generalized_force").Eval(context)


@pytest.mark.parametrize(
    "kp, kd",
    [(0.0, 400.0), (1e4, -1.0), (np.nan, 400.0), (1e4, np.inf), (np.r_[KP[:6], 0.0], KD), (KP[:6], KD)],
)
def test_invalid_gains_raise(kp, kd, exact_model):
    with pytest.raises(ValueError, match="kp|kd"):
        ModelBasedController(exact_model, "fl", kp, kd)


def test_unknown_law_raises_naming_it(exact_model):
    with pytest.raises(ValueError, match="bogus_law"):
        ModelBasedController(exact_model, "bogus_law")


def test_joint_name_mismatch_raises(exact_model):
    names = list(exact_model.joint_names)
    names[2], names[3] = names[3], names[2]
    with pytest.raises(ValueError, match="do not match"):
        ModelBasedController(exact_model, "fl", joint_names=names)
    with pytest.raises(ValueError):
        ModelBasedController(exact_model, "fl", joint_names=names[:6])
    ModelBasedController(exact_model, "fl", joint_names=list(exact_model.joint_names))  # accepted


def test_only_one_gain_raises(exact_model):
    with pytest.raises(ValueError, match="kp and kd"):
        ModelBasedController(exact_model, "fl", kp=KP)
    with pytest.raises(ValueError, match="kp and kd"):
        ModelBasedController(exact_model, "fl", kd=KD)


def test_model_without_the_protocol_raises():
    with pytest.raises(TypeError):
        ModelBasedController(object(), "fl")


def test_custom_law_object(controller_plant, exact_model, rng):
    """A law object (not a name) is used as is; it receives the split inputs and gains."""

    class Recorder:
        name = "recorder"

        def torque(self, model, q, v, r, rd, rdd, kp, kd):
            self.args = (q, v, r, rd, rdd, kp, kd)
            return np.arange(N, dtype=float)

    law = Recorder()
    controller = ModelBasedController(exact_model, law, KP, KD)
    inputs = random_inputs(controller_plant, rng)
    np.testing.assert_array_equal(controller_torque(controller, *inputs), np.arange(N))
    for got, want in zip(law.args, inputs + (KP, KD)):
        np.testing.assert_array_equal(got, want)


# ---------------------------------------------------------------------------------------------
# 4. Gains.


def test_pd_gains():
    kp, kd = pd_gains(100, 2)
    np.testing.assert_array_equal(kp, np.full(7, 1e4))
    np.testing.assert_array_equal(kd, np.full(7, 400.0))
    kp3, kd3 = pd_gains(10.0, 0.5, num_joints=3)
    np.testing.assert_array_equal(kp3, [100.0] * 3)
    np.testing.assert_array_equal(kd3, [10.0] * 3)
    for omega, zeta in [(0, 2), (100, 0), (-1, 2), (np.nan, 2), (100, np.inf)]:
        with pytest.raises(ValueError):
            pd_gains(omega, zeta)


# ---------------------------------------------------------------------------------------------
# 5. ReferenceSource and PaperReference.


def analytic_reference(q0, F, A, t):
    """r = q0 + A t sin(2πFt) and its first two time derivatives, written out by hand."""
    w = 2.0 * np.pi * np.asarray(F)
    r = q0 + A * t * np.sin(w * t)
    rd = A * np.sin(w * t) + A * t * w * np.cos(w * t)
    rdd = 2.0 * A * w * np.cos(w * t) - A * t * w**2 * np.sin(w * t)
    return r, rd, rdd


def test_reference_source_outputs_analytic_formula():
    reference = PaperReference.from_seed(NOMINAL_Q0, seed=3)
    F_expected = np.random.default_rng(3).normal(0.5, 1.0, size=N)
    np.testing.assert_array_equal(reference.frequencies, F_expected)
    source = ReferenceSource(reference)
    context = source.CreateDefaultContext()
    for t in [0.0, 0.013, 0.25, 1.0, 3.7]:
        context.SetTime(t)
        r, rd, rdd = analytic_reference(NOMINAL_Q0, F_expected, 0.165, t)
        np.testing.assert_allclose(source.GetOutputPort("desired_state").Eval(context), np.concatenate([r, rd]), rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(source.GetOutputPort("desired_acceleration").Eval(context), rdd, rtol=1e-13, atol=1e-13)
    # At t = 0 the reference is at q0 and at rest.
    context.SetTime(0.0)
    np.testing.assert_array_equal(source.GetOutputPort("desired_state").Eval(context), np.concatenate([NOMINAL_Q0, np.zeros(N)]))


def test_paper_reference_batched_evaluate():
    reference = PaperReference.from_seed(NOMINAL_Q0, seed=1)
    t = np.array([0.0, 0.5, 1.25])
    r, rd, rdd = reference.evaluate(t)
    assert r.shape == rd.shape == rdd.shape == (3, N)
    for k, tk in enumerate(t):
        for got, want in zip((r[k], rd[k], rdd[k]), reference.evaluate(tk)):
            np.testing.assert_array_equal(got, want)


def test_paper_reference_derivatives_match_finite_differences():
    """Central differences with step h: truncation error h²/6 · max|f'''| on [t − h, t + h], plus
    round-off about eps · max|f| / h. For r = A t sin(ωt): |r'''| <= A ω² (3 + ω t) and
    |r''''| <= A ω³ (4 + ω t), so the tolerance below is a bound, not a fitted number."""
    A = 0.165
    reference = PaperReference(q0=NOMINAL_Q0, frequencies=np.array([0.5, -1.3, 2.2, 0.05, 1.0, 3.0, -0.4]), amplitude_rate=A)
    w = np.abs(2.0 * np.pi * reference.frequencies)
    h = 1e-4
    eps = np.finfo(float).eps
    for t in [0.1, 0.37, 1.0, 2.5, 4.9]:
        r_p, rd_p, _ = reference.evaluate(t + h)
        r_m, rd_m, _ = reference.evaluate(t - h)
        _, rd, rdd = reference.evaluate(t)
        tmax = t + h
        tol_rd = h**2 / 6 * A * w**2 * (3 + w * tmax) + 4 * eps * np.maximum(np.abs(r_p), np.abs(r_m)) / h
        tol_rdd = h**2 / 6 * A * w**3 * (4 + w * tmax) + 4 * eps * np.maximum(np.abs(rd_p), np.abs(rd_m)) / h + 1e-15
        fd_rd = (r_p - r_m) / (2 * h)
        fd_rdd = (rd_p - rd_m) / (2 * h)
        assert np.all(np.abs(fd_rd - rd) <= tol_rd), (t, np.abs(fd_rd - rd), tol_rd)
        assert np.all(np.abs(fd_rdd - rdd) <= tol_rdd), (t, np.abs(fd_rdd - rdd), tol_rdd)


def test_check_limits_names_the_joint_that_leaves(controller_plant):
    lower, upper = joint_limits(controller_plant)
    # Only joint 4 moves (F = 0 elsewhere keeps r = q0): r_4 = −1.2 + t sin(πt) reaches −2.7 at
    # t = 1.5 s, beyond its lower limit −2.094 rad; up to 0.5 s it stays in [−1.2, −0.7].
    F = np.zeros(N)
    F[3] = 0.5
    reference = PaperReference(q0=NOMINAL_Q0, frequencies=F, amplitude_rate=1.0)
    reference.check_limits(lower, upper, horizon=0.5)
    with pytest.raises(ValueError, match=r"joint 4\b"):
        reference.check_limits(lower, upper, horizon=2.0)
    # A large amplitude rate makes the default reference leave the limits as well.
    big = PaperReference.from_seed(NOMINAL_Q0, seed=0, amplitude_rate=5.0)
    with pytest.raises(ValueError, match=r"joint \d"):
        big.check_limits(lower, upper, horizon=5.0)
    # A margin moves the limits inwards: a constant reference 0.05 rad inside the upper limit.
    still = PaperReference(q0=upper - 0.05, frequencies=np.zeros(N), amplitude_rate=0.0)
    still.check_limits(lower, upper, horizon=1.0, margin=0.04)
    with pytest.raises(ValueError, match="joint 1"):
        still.check_limits(lower, upper, horizon=1.0, margin=0.06)


def test_default_reference_stays_within_limits(controller_plant):
    lower, upper = joint_limits(controller_plant)
    reference = TrackingConfig().reference()
    reference.check_limits(lower, upper, 5.0)
    # Independently on a finer grid: the default reference really is inside the limits.
    r, _, _ = reference.evaluate(np.linspace(0.0, 5.0, 50001))
    assert np.all(r > lower) and np.all(r < upper)


def test_paper_reference_rejects_bad_parameters():
    with pytest.raises(ValueError):
        PaperReference(q0=np.zeros(7), frequencies=np.zeros(6))
    with pytest.raises(ValueError):
        PaperReference(q0=np.zeros(7), frequencies=np.full(7, np.nan))
