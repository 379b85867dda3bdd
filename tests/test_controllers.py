"""GP-FL, GP-FL-DCE and FF-PD with fitted GP models, inside Drake diagrams."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from gpfl_drake.collection import CollectionConfig, collect_dataset
from gpfl_drake.experiments import TrackingConfig, exact_model_controller, run_tracking
from gpfl_drake.paper.study import gp_controller
from gpfl_drake.gp import TrainingOptions
from gpfl_drake.gp_model import train_inverse_dynamics
from gpfl_drake.metrics import tracking_metrics
from gpfl_drake.plant import NOMINAL_Q0, PlantOptions, add_iiwa, joint_names, joint_types, make_controller_plant
from gpfl_drake.laws import FeedbackLinearizationDCE, pd_gains
from gpfl_drake.systems import ModelBasedController, ReferenceSource, TorqueUncertainty

pytestmark = pytest.mark.usefixtures("single_thread_math")


@pytest.fixture(scope="module")
def models():
    """SE and GIP models of the iiwa from 10 s of PD data (1000 samples; 300 for hyperparameters)."""
    data = collect_dataset(CollectionConfig(duration=10.0, seed=5), progress=False)
    data.meta["joint_types"] = list(joint_types(make_controller_plant()))
    options = TrainingOptions(subset_size=300, max_iterations=60, seed=0, verbose=False)
    return {k: train_inverse_dynamics(data, k, options=options) for k in ("se", "gip")}


class PlainPath:
    """The same GP model evaluated only through the plain kernel path (no structured evaluator)."""

    def __init__(self, model):
        self._m = model
        self.joint_names, self.num_joints, self.fingerprint = model.joint_names, model.num_joints, model.fingerprint

    def inverse_dynamics(self, q, v, vdot):
        return self._m.predict(q, v, vdot)

    def components(self, q, v):
        return self._m.components_plain(q, v)

    def evaluator(self):
        return self


def dce_std(model, q, v, a):
    """Std of ``B̂ a + n̂`` through GP-FL-DCE's law, with r = q, ṙ = q̇ so that it commands ``a``."""
    return FeedbackLinearizationDCE().torque_std(model, q, v, q, v, a, 0.0, 0.0)


def torque_at(system, x, xd, rdd):
    context = system.CreateDefaultContext()
    system.GetInputPort("estimated_state").FixValue(context, x)
    system.GetInputPort("desired_state").FixValue(context, xd)
    system.GetInputPort("desired_acceleration").FixValue(context, rdd)
    return system.GetOutputPort("generalized_force").Eval(context)


def random_inputs(rng):
    q = NOMINAL_Q0 + rng.uniform(-0.3, 0.3, 7)
    v = rng.normal(0, 0.5, 7)
    return np.concatenate([q, v]), np.concatenate([q + rng.normal(0, 0.02, 7), v + rng.normal(0, 0.1, 7)]), rng.normal(0, 3, 7)


def test_gip_fl_and_fl_dce_agree_to_round_off(models, rng):
    """The GIP mean is affine in q̈, so f̂(q, q̇, a) = B̂ a + n̂: GP-FL and GP-FL-DCE are one law.

    Checked through independent code paths: GP-FL by one plain kernel evaluation at (q, q̇, a),
    GP-FL-DCE by the n + 2 plain queries of eq. 8-10 (and the fast GP-FL against the latter). The
    fast evaluator alone would not do: its GP-FL is B̂ a + n̂ by construction.
    """
    model = models["gip"]
    plain = PlainPath(model)
    fl_plain, dce_plain = ModelBasedController(plain, "fl"), ModelBasedController(plain, "fl_dce")
    fl_fast = ModelBasedController(model, "fl")
    for _ in range(20):
        x, xd, rdd = random_inputs(rng)
        a, b, c = torque_at(fl_plain, x, xd, rdd), torque_at(dce_plain, x, xd, rdd), torque_at(fl_fast, x, xd, rdd)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9 * max(1.0, np.abs(a).max()))
        np.testing.assert_allclose(c, b, rtol=0, atol=1e-9 * max(1.0, np.abs(a).max()))


def test_se_fl_and_fl_dce_differ(models, rng):
    """For SE, B̂ is a unit-step finite difference, so the laws differ (a check that can fail)."""
    model = models["se"]
    fl, dce = ModelBasedController(model, "fl"), ModelBasedController(model, "fl_dce")
    x, xd, rdd = random_inputs(rng)
    xd[:7] += 0.05  # a sizeable commanded acceleration
    assert np.abs(torque_at(fl, x, xd, rdd) - torque_at(dce, x, xd, rdd)).max() > 1e-3


def test_laws_follow_their_formulas(models, rng):
    model = models["gip"]
    kp, kd = pd_gains(100.0, 2.0)
    x, xd, rdd = random_inputs(rng)
    q, v, r, rd = x[:7], x[7:], xd[:7], xd[7:]
    a = rdd + kp * (r - q) + kd * (rd - v)
    np.testing.assert_allclose(torque_at(ModelBasedController(model, "fl"), x, xd, rdd), model.predict(q, v, a), rtol=1e-9, atol=1e-9)
    comps = model.components_plain(q, v)
    np.testing.assert_allclose(torque_at(ModelBasedController(model, "fl_dce"), x, xd, rdd), comps.M @ a + comps.n, rtol=1e-9, atol=1e-8)
    ff = ModelBasedController(model, "ff_pd", kp=1500.0, kd=80.0)
    expected = model.predict(r, rd, rdd) + 1500.0 * (r - q) + 80.0 * (rd - v)
    np.testing.assert_allclose(torque_at(ff, x, xd, rdd), expected, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("kernel", ["se", "gip"])
@pytest.mark.parametrize("controller", ["GP-FL", "GP-FL-DCE", "FF-PD"])
def test_short_closed_loop_run(models, kernel, controller):
    config = TrackingConfig(duration=0.5)
    result = run_tracking(gp_controller(models[kernel], controller, config), config)
    m = tracking_metrics(result.t, result.error, result.tau)
    assert not m["failed"]
    assert np.all(np.isfinite(result.tau))
    # Inside the training region every controller tracks; the FL laws like the exact model (< 0.1°).
    bound = 0.01 if controller == "FF-PD" else np.deg2rad(0.1)
    assert np.abs(result.error).max() < bound


def test_initial_error_breaks_se_gp_fl_but_not_se_gp_fl_dce(models):
    """The paper's Section V-C finding: a = Kp e is far outside the training accelerations, where
    the SE posterior reverts to its zero mean; GP-FL-DCE evaluates the GP only at q̈ ∈ {0, 1_j}."""
    config = TrackingConfig(duration=0.5, initial_error=0.1)
    fl = run_tracking(gp_controller(models["se"], "GP-FL", config), config)
    dce = run_tracking(gp_controller(models["se"], "GP-FL-DCE", config), config)
    exact = run_tracking(exact_model_controller(config), config)
    assert tracking_metrics(fl.t, fl.error, fl.tau)["failed"]
    assert not tracking_metrics(dce.t, dce.error, dce.tau)["failed"]
    assert np.abs(dce.error[-1]).max() < 2 * np.abs(exact.error[-1]).max() + np.deg2rad(0.1)


@pytest.mark.parametrize("kernel", ["se", "gip"])
@pytest.mark.parametrize("law", ["fl", "fl_dce"])
def test_fast_path_leaves_closed_loop_torques_unchanged(models, kernel, law):
    config = TrackingConfig(duration=0.3, initial_error=0.05)
    kp, kd = config.gains()
    fast = run_tracking(ModelBasedController(models[kernel], law, kp, kd), config)
    plain = run_tracking(ModelBasedController(PlainPath(models[kernel]), law, kp, kd), config)
    scale = np.abs(plain.tau).max()
    # SE + DCE: the plain path's B̂ = f(q,0,1_j) − f(q,0,0) subtracts two sums with Σ|αk| ≫ |f| and
    # carries ~1e-7 absolute rounding error (see the extended-precision test below), multiplied by
    # |a| ≈ Kp e0 = 500 rad/s²; the closed loop then agrees to ~1e-7 relative, not 1e-9.
    rtol = 1e-6 if (kernel, law) == ("se", "fl_dce") else 1e-9
    assert np.abs(fast.tau - plain.tau).max() <= rtol * scale
    assert np.abs(fast.q - plain.q).max() <= rtol


def test_model_for_other_joints_is_refused(models):
    plant = make_controller_plant()
    with pytest.raises(ValueError, match="do not match the plant's joints"):
        ModelBasedController(models["gip"], "fl", joint_names=tuple(f"other_{i}" for i in range(7)))
    # The right joints pass.
    ModelBasedController(models["gip"], "fl", joint_names=joint_names(plant))


def test_user_diagram_in_a_few_lines(models):
    """The README's composition example: a GP-FL-DCE controller wired into a user's own diagram."""
    builder = DiagramBuilder()
    plant, _, _ = add_iiwa(builder, PlantOptions())
    controller = builder.AddSystem(ModelBasedController(models["gip"], "fl_dce", joint_names=joint_names(plant)))
    reference = builder.AddSystem(ReferenceSource(TrackingConfig().reference()))
    builder.Connect(plant.get_state_output_port(), controller.GetInputPort("estimated_state"))
    builder.Connect(reference.GetOutputPort("desired_state"), controller.GetInputPort("desired_state"))
    builder.Connect(reference.GetOutputPort("desired_acceleration"), controller.GetInputPort("desired_acceleration"))
    builder.Connect(controller.GetOutputPort("generalized_force"), plant.get_actuation_input_port())
    std = builder.AddSystem(TorqueUncertainty(models["gip"], "fl_dce", period=0.05))
    for port in ("estimated_state",):
        builder.Connect(plant.get_state_output_port(), std.GetInputPort(port))
    builder.Connect(reference.GetOutputPort("desired_state"), std.GetInputPort("desired_state"))
    builder.Connect(reference.GetOutputPort("desired_acceleration"), std.GetInputPort("desired_acceleration"))
    log = LogVectorOutput(std.GetOutputPort("torque_std"), builder, 0.05)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    plant.SetPositions(plant.GetMyMutableContextFromRoot(simulator.get_mutable_context()), NOMINAL_Q0)
    simulator.AdvanceTo(0.2)
    stds = log.FindLog(simulator.get_context()).data()
    assert stds.shape[0] == 7 and np.all(np.isfinite(stds)) and np.all(stds[:, -1] > 0)


def test_gip_dce_torque_std_equals_the_point_std(models, rng):
    """Closed form: every GIP sample function is affine in q̈ with no q̇-q̈ cross terms, so
    ``B̂ a + n̂`` (from the n + 2 GP values, eq. 8-10) equals ``f(q, q̇, a)`` sample by sample, and the
    std that GP-FL-DCE's uncertainty computes from the 9 × 9 joint covariance must equal the point
    std of ``f(q, q̇, a)``. (The joint covariance itself is checked against scikit-learn in test_gp.)"""
    model = models["gip"]
    for _ in range(5):
        x, _, _ = random_inputs(rng)
        q, v, a = x[:7], x[7:], rng.normal(0, 5, 7)
        point = model.predict(q, v, a, return_std=True)[1]
        # Each variance is a prior variance minus the explained part, through the Cholesky factor of
        # a nearly noise-free K, so they agree only to 1e-11 - 7e-9 relative (measured); a wrong
        # weight or query (a sign of Σa, a missing column) changes the combination itself.
        np.testing.assert_allclose(dce_std(model, q, v, a), point, rtol=1e-6)
        np.testing.assert_array_equal(model.torque_std(q, v, a), point)


def test_se_dce_torque_std_differs_from_the_point_std(models, rng):
    """For SE the identity above does not hold (B̂ is a finite difference): a check that can fail."""
    model = models["se"]
    x, _, _ = random_inputs(rng)
    q, v, a = x[:7], x[7:], rng.normal(0, 5, 7)
    assert np.max(np.abs(dce_std(model, q, v, a) / model.torque_std(q, v, a) - 1.0)) > 1e-3


@pytest.mark.parametrize("law", ["fl", "fl_dce", "ff_pd"])
def test_uncertainty_system_outputs_the_law_std_held_between_updates(models, law, rng):
    """The output is zero before the first update, then the law's std at the inputs of the latest
    update, held until the next one."""

    model = models["gip"]
    x, xd, rdd = random_inputs(rng)
    builder = DiagramBuilder()
    std = builder.AddSystem(TorqueUncertainty(model, law, period=0.01))
    for port, value in (("estimated_state", x), ("desired_state", xd), ("desired_acceleration", rdd)):
        builder.Connect(builder.AddSystem(ConstantVectorSource(value)).get_output_port(), std.GetInputPort(port))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = std.GetMyContextFromRoot(simulator.get_context())
    np.testing.assert_array_equal(std.GetOutputPort("torque_std").Eval(context), np.zeros(7))
    simulator.AdvanceTo(0.015)  # updates at t = 0 and 0.01
    q, v, r, rd = x[:7], x[7:], xd[:7], xd[7:]
    kp, kd = pd_gains()
    a = rdd + kp * (r - q) + kd * (rd - v)
    expected = {"fl": lambda: model.torque_std(q, v, a), "fl_dce": lambda: dce_std(model, q, v, a),
                "ff_pd": lambda: model.torque_std(r, rd, rdd)}[law]()
    got = std.GetOutputPort("torque_std").Eval(context)
    np.testing.assert_allclose(got, expected, rtol=1e-12)
    assert np.all(got > 0)


def test_uncertainty_system_rejects_bad_settings(models, exact_model):
    with pytest.raises(TypeError, match="no predictive uncertainty"):
        TorqueUncertainty(exact_model)

    class OnlyPointStd(PlainPath):
        def torque_std(self, q, v, vdot):
            return np.zeros(7)

    for law in ("fl", "fl_dce"):
        with pytest.raises(TypeError, match="joint_covariance"):
            TorqueUncertainty(OnlyPointStd(models["gip"]), law)
    with pytest.raises(ValueError, match="period"):
        TorqueUncertainty(models["gip"], period=0.0)
    with pytest.raises(ValueError, match="give both kp and kd"):
        TorqueUncertainty(models["gip"], kp=100.0)
    with pytest.raises(ValueError, match="do not match"):
        TorqueUncertainty(models["gip"], joint_names=tuple("abcdefg"))


def _se_mean_longdouble(model, Xq):
    """The SE posterior mean in extended precision (np.longdouble), from the stored α."""
    k = model.posterior.kernel
    ell = k.value("lengthscale").numpy().astype(np.longdouble)  # [J, D]
    lam = k.value("variance").numpy().astype(np.longdouble)
    X = model.posterior.X.astype(np.longdouble)
    alpha = model.posterior.alpha.astype(np.longdouble)
    out = np.empty((Xq.shape[0], alpha.shape[0]), dtype=np.longdouble)
    for m, x in enumerate(np.asarray(Xq, dtype=np.longdouble)):
        d2 = (((x - X)[None, :, :] / ell[:, None, :]) ** 2).sum(-1)  # [J, N]
        out[m] = (lam[:, None] * np.exp(-0.5 * d2) * alpha).sum(-1)
    return out


def test_se_fast_inertia_is_more_accurate_than_the_plain_difference(models, rng):
    """The SE posterior mean is a sum of large cancelling terms (Σ|α k| ≫ |f|); B̂ from two such
    sums (plain, eq. 9) loses digits that the structured evaluator's folded weights
    λα E_v(0) E_a(0) (e^{Δ} − 1) keep. Judge both against extended precision."""
    from gpfl_drake.dynamics import component_queries

    if np.finfo(np.longdouble).eps >= np.finfo(float).eps:
        pytest.skip("np.longdouble is not wider than float64 on this platform")
    model = models["se"]
    x, _, _ = random_inputs(rng)
    q, v = x[:7], x[7:]
    Q, V, A = component_queries(q, v)
    ref = _se_mean_longdouble(model, np.hstack([Q, V, A]))
    M_ref = (ref[1:8] - ref[0]).T
    err_fast = np.abs(model.components(q, v).M - M_ref).max()
    err_plain = np.abs(model.components_plain(q, v).M - M_ref).max()
    # measured on 10 states: fast 3e-11 - 8e-11, plain 1e-7 - 4e-7 (2000-7000× less accurate)
    assert err_fast <= 0.01 * err_plain, (err_fast, err_plain)
