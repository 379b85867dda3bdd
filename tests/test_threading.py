"""Tests of the evaluators' thread choice (gpfl_drake.fastpath.threads): one thread by default,
two on request, per evaluator and per controller, and the same results bit for bit either way (the
same fixed chunks, summed in the same order, by one compiled span) — for the SE passes with the
training constants folded into the weights and without (short lengthscales), and for GIP."""

import os

import numpy as np
import pytest
import torch

from gpfl_drake.dynamics import InverseDynamicsModel
from gpfl_drake.fastpath import GIPEvaluator, PlainEvaluator, SEEvaluator, make_fast_evaluator
from gpfl_drake.fastpath.threads import ThreadedModel, configure_control_thread, with_threads
from gpfl_drake.gp import GPPosterior
from gpfl_drake.gp_model import GPInverseDynamics
from gpfl_drake.kernels import GIP, Linear, SquaredExponential, ViscousFriction, gip_terms, velocity_dims
from gpfl_drake.systems import ModelBasedController


def synthetic(kernel, types, seed=4, N=120, log_lengthscale=0.0):
    """A GP model over random data and random hyperparameters (no training); SE lengthscales around
    ``exp(log_lengthscale)``."""
    rng = np.random.default_rng(seed)
    n = len(types)
    kernel.load_parameters({k: torch.as_tensor(rng.normal(log_lengthscale if k == "lengthscale" else 0.0, 0.5, tuple(t.shape)))
                            for k, t in kernel.named_parameters().items()})
    revolute = np.array(types) == "revolute"
    X = np.hstack([np.where(revolute, rng.uniform(-3, 3, (N, n)), rng.uniform(-1, 1, (N, n))), rng.normal(0, 1, (N, n)), rng.normal(0, 2, (N, n))])
    post = GPPosterior(kernel, X, rng.normal(0, 5.0, (n, N)), np.full(n, 1e-2))
    return GPInverseDynamics(post, "gip" if gip_terms(kernel) is not None else "se", [f"j{i}" for i in range(n)], types)


# joint counts odd and even (the passes take outputs in pairs), every joint kind
MODELS = {
    "se-1": lambda: synthetic(SquaredExponential(range(3), 1), ("revolute",)),
    "se-2": lambda: synthetic(SquaredExponential(range(6), 2), ("revolute", "revolute")),
    "se-2-short": lambda: synthetic(SquaredExponential(range(6), 2), ("revolute", "revolute"), log_lengthscale=-2.5),
    "gip-pr": lambda: synthetic(GIP(("prismatic", "revolute"), 2) + ViscousFriction(velocity_dims(2), 2), ("prismatic", "revolute")),
    "gip-prr": lambda: synthetic(GIP(("prismatic", "revolute", "revolute"), 3), ("prismatic", "revolute", "revolute")),
}


@pytest.fixture(scope="module", params=sorted(MODELS))
def model(request):
    return MODELS[request.param]()


def states(n, count=10, seed=3):
    rng = np.random.default_rng(seed)
    return zip(rng.uniform(-3, 3, (count, n)), rng.normal(0, 1, (count, n)), rng.normal(0, 2, (count, n)))


def same_bits(a, b) -> bool:
    return np.array_equal(a, b) and np.asarray(a).dtype == np.asarray(b).dtype


def test_one_thread_is_the_default(model):
    fast = model.evaluator()
    assert isinstance(fast, (SEEvaluator, GIPEvaluator))
    assert fast.threads == 1
    assert make_fast_evaluator(model.posterior, model.num_joints).threads == 1


def test_results_are_the_same_bits_on_one_and_two_threads(model):
    import numba

    one = model.evaluator()
    two = one.with_threads(2)
    assert two.threads == 2 and one.threads == 1  # a new evaluator; the model's own is unchanged
    previous = numba.get_num_threads()
    try:
        for numba_threads in sorted({1, min(2, numba.config.NUMBA_NUM_THREADS)}):  # the prange on one or two of numba's threads
            numba.set_num_threads(numba_threads)
            for q, v, a in states(model.num_joints):
                assert same_bits(one.inverse_dynamics(q, v, a), two.inverse_dynamics(q, v, a))
                assert same_bits(one.components_torque(q, v, a), two.components_torque(q, v, a))
                c1, c2 = one.components(q, v), two.components(q, v)
                assert same_bits(c1.M, c2.M) and same_bits(c1.n, c2.n) and same_bits(c1.g, c2.g)
    finally:
        numba.set_num_threads(previous)


def test_se_folds_its_constants_only_where_no_exponent_leaves_the_safe_range():
    assert MODELS["se-2"]().evaluator().folded
    assert not MODELS["se-2-short"]().evaluator().folded  # lengthscales ~0.08 against data spread over ±3


def test_folding_the_constants_changes_se_results_by_round_off_only(monkeypatch):
    """The same model through the folded and the general SE passes: equal to the sum's rounding,
    ``eps · Σ_k |λ α_k| e^{…}`` (the scale on which any two summation orders differ)."""
    from gpfl_drake.fastpath import _sekernel

    model = MODELS["se-2"]()
    folded = SEEvaluator(model.posterior.kernel, model.posterior.X, model.posterior.alpha, 2)
    monkeypatch.setattr(_sekernel, "FOLD_LIMIT", -1.0)  # nothing may be folded
    general = SEEvaluator(model.posterior.kernel, model.posterior.X, model.posterior.alpha, 2)
    assert folded.folded and not general.folded
    post = model.posterior
    for q, v, a in states(2, count=5, seed=6):
        X = np.hstack([q, v, a])[None]
        with torch.no_grad():
            K = post.kernel.forward(torch.as_tensor(X), torch.as_tensor(post.X)).numpy()[:, 0]  # [J, N]
        scale = 1e3 * np.finfo(float).eps * (np.abs(K * post.alpha).sum(1) + 1.0)
        assert np.all(np.abs(folded.inverse_dynamics(q, v, a) - general.inverse_dynamics(q, v, a)) <= scale)
        c1, c2 = folded.components(q, v), general.components(q, v)
        assert np.all(np.abs(c1.g - c2.g) <= scale) and np.all(np.abs(c1.n - c2.n) <= 10 * scale)
        assert np.all(np.abs(c1.M - c2.M) <= scale[:, None])
        t1, t2 = folded.components_torque(q, v, a), general.components_torque(q, v, a)
        assert np.all(np.abs(t1 - t2) <= (10 + np.abs(a).sum()) * scale)


def test_two_threads_from_the_constructor_equal_the_default(model):
    direct = make_fast_evaluator(model.posterior, model.num_joints, threads=2)
    assert direct.threads == 2
    for q, v, a in states(model.num_joints, count=3, seed=5):
        assert same_bits(direct.inverse_dynamics(q, v, a), model.evaluator().inverse_dynamics(q, v, a))


def test_a_controller_over_with_threads_uses_its_own_evaluator(model):
    view = with_threads(model, 2)
    assert isinstance(view, ThreadedModel) and isinstance(view, InverseDynamicsModel)
    assert view.joint_names == model.joint_names and view.fingerprint == model.fingerprint
    n = model.num_joints
    two = ModelBasedController(view, "fl_dce", np.full(n, 100.0), np.full(n, 20.0))
    one = ModelBasedController(model, "fl_dce", np.full(n, 100.0), np.full(n, 20.0))
    assert two._evaluator.threads == 2 and one._evaluator.threads == 1
    assert model.evaluator().threads == 1
    x = np.concatenate([np.full(n, 0.2), np.full(n, -0.1)])
    taus = []
    for system in (one, two):
        context = system.CreateDefaultContext()
        system.GetInputPort("estimated_state").FixValue(context, x)
        system.GetInputPort("desired_state").FixValue(context, x + 0.05)
        system.GetInputPort("desired_acceleration").FixValue(context, np.full(n, 0.5))
        taus.append(system.GetOutputPort("generalized_force").Eval(context))
    assert same_bits(taus[0], taus[1])


def test_the_view_copies_and_delegates_only_what_it_does_not_have():
    import copy

    model = MODELS["se-1"]()
    view = with_threads(model, 2)
    twin = copy.copy(view)
    assert twin.evaluator() is view.evaluator() and twin.num_joints == model.num_joints
    with pytest.raises(AttributeError):
        view.no_such_attribute


@pytest.mark.parametrize("bad, error", [(0, ValueError), (3, ValueError), (True, TypeError), (1.0, TypeError), ("2", TypeError)])
def test_bad_thread_counts_are_refused(bad, error):
    model = MODELS["se-1"]()
    with pytest.raises(error, match="threads"):
        model.evaluator().with_threads(bad)
    with pytest.raises(error, match="threads"):
        make_fast_evaluator(model.posterior, model.num_joints, threads=bad)
    with pytest.raises(error, match="threads"):
        with_threads(model, bad)


def test_plain_evaluator_has_no_passes_to_split():
    model = synthetic(SquaredExponential(range(6), 2) + Linear(range(6), 2), ("revolute", "revolute"))
    plain = make_fast_evaluator(model.posterior, model.num_joints, plain=model, threads=2)
    assert isinstance(plain, PlainEvaluator) and plain.threads == 1 and plain.with_threads(2) is plain


def test_with_threads_refuses_a_model_without_a_fastpath_evaluator(exact_model):
    with pytest.raises(TypeError, match="choice of threads"):
        with_threads(exact_model, 2)


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="needs os.sched_setaffinity")
def test_configure_control_thread_pins_and_names_what_the_os_refuses():
    previous = os.sched_getaffinity(0)
    try:
        cpu = min(previous)
        done = configure_control_thread(cpus=[cpu])
        assert done["cpus"] == [cpu] and done["refused"] == [] and done["policy"] == "SCHED_OTHER"
        refused = configure_control_thread(cpus=[10**6])  # no such CPU: named, not raised
        assert refused["cpus"] == [cpu] and "sched_setaffinity" in refused["refused"][0]
    finally:
        os.sched_setaffinity(0, previous)
