"""Tests of gpfl_drake.gp: exact GP regression against scikit-learn and GPyTorch, the analytic
marginal-likelihood gradient against finite differences, jittered Cholesky, and the
hyperparameter search on a synthetic problem."""

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from gpfl_drake.gp import (
    GPPosterior,
    NotPositiveDefiniteError,
    TrainingOptions,
    cholesky_with_jitter,
    fit_hyperparameters,
    negative_log_marginal_likelihood,
    options_key,
    select_candidates,
    train_posterior,
)
from gpfl_drake.kernels import GIP, SquaredExponential, ViscousFriction
from helpers import randomize

pytestmark = pytest.mark.usefixtures("single_thread_math")

J, N, D = 3, 80, 4


@pytest.fixture(scope="module")
def se_problem():
    """A fixed-hyperparameter SE posterior of J = 3 outputs on N = 80 random points (seeded)."""
    rng = np.random.default_rng(7)
    X = rng.uniform(-2.0, 2.0, (N, D))
    ell = rng.uniform(0.7, 2.5, (J, D))
    lam = np.array([0.8, 2.5, 40.0])
    noise = np.array([0.01, 0.2, 1.5])
    Y = np.stack([np.sin(X[:, 0]) * 3 + X[:, 1] ** 2, np.cos(X @ np.ones(D)), 5 * X[:, 2] * X[:, 3]]) + rng.normal(0, 0.1, (J, N))
    Xq = rng.uniform(-2.5, 2.5, (30, D))
    kernel = SquaredExponential(range(D), J, lengthscale=ell, variance=lam)
    post = GPPosterior(kernel, X, Y, noise)
    return dict(X=X, Y=Y, Xq=Xq, ell=ell, lam=lam, noise=noise, post=post)


def test_se_posterior_matches_scikit_learn(se_problem):
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel

    p = se_problem
    post = p["post"]
    mean, var = post.mean_and_variance(p["Xq"])
    mean_only = post.mean(p["Xq"])
    mean_c, cov = post.mean_and_covariance(p["Xq"])
    assert cov.shape == (J, 30, 30)
    np.testing.assert_array_equal(mean_c, mean)
    lml = post.log_marginal_likelihood()
    assert mean.shape == var.shape == (30, J) and lml.shape == (J,)
    assert np.array_equal(mean, mean_only)
    for j in range(J):
        kern = ConstantKernel(p["lam"][j], "fixed") * RBF(p["ell"][j], "fixed")
        gpr = GaussianProcessRegressor(kernel=kern, alpha=p["noise"][j], optimizer=None, normalize_y=False).fit(p["X"], p["Y"][j])
        ref_mean, ref_std = gpr.predict(p["Xq"], return_std=True)
        _, ref_cov = gpr.predict(p["Xq"], return_cov=True)
        np.testing.assert_allclose(cov[j], ref_cov, rtol=1e-8, atol=1e-8 * p["lam"][j])  # the joint covariance
        ref_lml = gpr.log_marginal_likelihood_value_
        np.testing.assert_allclose(lml[j], ref_lml, rtol=1e-10)
        np.testing.assert_allclose(mean[:, j], ref_mean, rtol=1e-8, atol=1e-8 * np.abs(ref_mean).max())
        np.testing.assert_allclose(var[:, j], ref_std**2, rtol=1e-8, atol=1e-8 * p["lam"][j])
        np.testing.assert_allclose(post.alpha[j], gpr.alpha_, rtol=1e-8, atol=1e-8 * np.abs(gpr.alpha_).max())
    # include_noise adds exactly sigma^2
    _, var_y = post.mean_and_variance(p["Xq"], include_noise=True)
    np.testing.assert_allclose(var_y - var, np.broadcast_to(p["noise"], var.shape), rtol=1e-12)


def test_a_large_posterior_solves_one_output_at_a_time_as_scikit_learn_does(se_problem, monkeypatch):
    """Above BATCHED_SOLVE_BYTES the weights are solved output by output (one N × N matrix in
    memory, built by blocks of rows): the same α as scikit-learn's, and its jitter per output where
    one needs it."""
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel

    import gpfl_drake.gp as gp_module

    p = se_problem
    monkeypatch.setattr(gp_module, "BATCHED_SOLVE_BYTES", 0)
    monkeypatch.setattr(gp_module, "GRAM_BLOCK_BYTES", 8 * 3 * len(p["X"]))  # Gram matrices built 3 rows at a time
    kernel = SquaredExponential(range(D), J, lengthscale=p["ell"], variance=p["lam"])
    post = GPPosterior(kernel, p["X"], p["Y"], p["noise"])
    assert post._L is None  # no factor kept
    for j in range(J):
        kern = ConstantKernel(p["lam"][j], "fixed") * RBF(p["ell"][j], "fixed")
        gpr = GaussianProcessRegressor(kernel=kern, alpha=p["noise"][j], optimizer=None, normalize_y=False).fit(p["X"], p["Y"][j])
        np.testing.assert_allclose(post.alpha[j], gpr.alpha_, rtol=1e-8, atol=1e-8 * np.abs(gpr.alpha_).max())
    # duplicate noise-free points: jitter on that output only
    k = SquaredExponential([0], 2, lengthscale=1.0, variance=1.0)
    dup = GPPosterior(k, np.array([[0.0], [0.0], [1.0]]), [[1.0, 1.0, 2.0], [1.0, 0.0, 2.0]], [0.0, 0.5])
    assert dup.jitter[0] > 0.0 and dup.jitter[1] == 0.0
    np.testing.assert_allclose(dup.mean(np.array([[0.0], [1.0]]))[:, 0], [1.0, 2.0], rtol=1e-5)


def test_se_posterior_matches_gpytorch(se_problem):
    gpytorch = pytest.importorskip("gpytorch")
    p = se_problem
    X = torch.as_tensor(p["X"])
    lml = p["post"].log_marginal_likelihood()

    class Model(gpytorch.models.ExactGP):
        def __init__(self, x, y, likelihood):
            super().__init__(x, y, likelihood)
            self.mean_module = gpytorch.means.ZeroMean()
            self.covar_module = gpytorch.kernels.ScaleKernel(gpytorch.kernels.RBFKernel(ard_num_dims=D))

        def forward(self, x):
            return gpytorch.distributions.MultivariateNormal(self.mean_module(x), self.covar_module(x))

    for j in range(J):
        y = torch.as_tensor(p["Y"][j])
        likelihood = gpytorch.likelihoods.GaussianLikelihood().double()
        model = Model(X, y, likelihood).double()
        model.covar_module.outputscale = p["lam"][j]
        model.covar_module.base_kernel.lengthscale = torch.as_tensor(p["ell"][j])[None]
        likelihood.noise = p["noise"][j]
        mll = gpytorch.mlls.ExactMarginalLogLikelihood(likelihood, model)
        with gpytorch.settings.fast_computations(False, False, False), gpytorch.settings.max_cholesky_size(10**6), torch.no_grad():
            model.train()
            likelihood.train()
            value = mll(model(X), y).item() * N
            model.eval()
            likelihood.eval()
            pred = model(torch.as_tensor(p["Xq"]))
            gp_mean, gp_var = pred.mean.numpy(), pred.variance.numpy()
        np.testing.assert_allclose(value, lml[j], rtol=1e-8)
        mean, var = p["post"].mean_and_variance(p["Xq"])
        np.testing.assert_allclose(mean[:, j], gp_mean, rtol=1e-8, atol=1e-8 * np.abs(gp_mean).max())
        np.testing.assert_allclose(var[:, j], gp_var, rtol=1e-8, atol=1e-8 * p["lam"][j])


def test_log_marginal_likelihood_closed_form_one_point():
    """N = 1: log N(y | 0, lambda + sigma^2) by hand."""
    k = SquaredExponential([0], 1, lengthscale=0.3, variance=2.0)
    post = GPPosterior(k, [[0.4]], [[1.5]], [0.5])
    expected = -0.5 * 1.5**2 / 2.5 - 0.5 * math.log(2 * math.pi * 2.5)
    np.testing.assert_allclose(post.log_marginal_likelihood(), [expected], rtol=1e-14)
    np.testing.assert_allclose(post.alpha, [[1.5 / 2.5]], rtol=1e-14)
    m, var = post.mean_and_variance([[0.4], [10.0]])
    np.testing.assert_allclose(m[:, 0], [2.0 * 1.5 / 2.5, 0.0], atol=1e-15)
    np.testing.assert_allclose(var[:, 0], [2.0 - 4.0 / 2.5, 2.0], rtol=1e-13)


def test_posterior_rejects_inconsistent_sizes():
    k = SquaredExponential([0], 2)
    X, Y = np.zeros((5, 1)), np.zeros((2, 5))
    with pytest.raises(ValueError, match="inconsistent"):
        GPPosterior(k, np.zeros((4, 1)), Y, [1.0, 1.0])
    with pytest.raises(ValueError, match="inconsistent"):
        GPPosterior(k, X, Y, [1.0])
    with pytest.raises(ValueError, match="inconsistent"):
        GPPosterior(SquaredExponential([0], 3), X, Y, [1.0, 1.0])
    with pytest.raises(ValueError, match="alpha"):
        GPPosterior(k, X, Y, [1.0, 1.0], alpha=np.zeros((2, 4)))


# -- gradient of the negative log marginal likelihood ---------------------------------------------------
@pytest.mark.parametrize("kind", ["se", "gip"])
def test_nll_gradient_matches_central_finite_differences(kind):
    rng = np.random.default_rng(3 if kind == "se" else 4)
    n_pts, joints = 25, 2
    if kind == "se":
        kernel = randomize(SquaredExponential(range(3), 2, lengthscale=1.0), 5, 0.4)
        X = rng.uniform(-2, 2, (n_pts, 3))
    else:
        kernel = randomize(GIP(("revolute", "prismatic"), 2) + ViscousFriction([2, 3], 2), 6, 0.4)
        X = np.hstack([rng.uniform(-3, 3, (n_pts, 1)), rng.uniform(-1, 1, (n_pts, 1)), rng.normal(0, 1, (n_pts, 2 * joints))])
    X = torch.as_tensor(X)
    Y = torch.as_tensor(rng.normal(0, 1.0, (2, n_pts)))
    raw_noise = torch.as_tensor(np.log([0.3, 0.05]))
    names = list(kernel.named_parameters())
    base = {n: t.detach().clone() for n, t in kernel.named_parameters().items()}

    def loss(params, rn):
        kernel.load_parameters(params)
        return negative_log_marginal_likelihood(kernel, X, Y, torch.exp(rn)).sum()

    params = {n: t.clone().requires_grad_(True) for n, t in base.items()}
    rn = raw_noise.clone().requires_grad_(True)
    value = loss(params, rn)
    grads = torch.autograd.grad(value, [params[n] for n in names] + [rn])
    analytic = np.concatenate([g.numpy().ravel() for g in grads])

    # independent reference: plain autograd through torch.linalg.cholesky
    params2 = {n: t.clone().requires_grad_(True) for n, t in base.items()}
    rn2 = raw_noise.clone().requires_grad_(True)
    kernel.load_parameters(params2)
    C = kernel.forward(X, X) + torch.exp(rn2)[:, None, None] * torch.eye(n_pts, dtype=torch.float64)
    L = torch.linalg.cholesky(C)
    a = torch.cholesky_solve(Y[:, :, None], L)[:, :, 0]
    nll_ref = 0.5 * (Y * a).sum() + torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum() + 0.5 * 2 * n_pts * math.log(2 * math.pi)
    np.testing.assert_allclose(value.item(), nll_ref.item(), rtol=1e-12)
    grads2 = torch.autograd.grad(nll_ref, [params2[n] for n in names] + [rn2])
    autograd_ref = np.concatenate([g.numpy().ravel() for g in grads2])
    np.testing.assert_allclose(analytic, autograd_ref, rtol=1e-9, atol=1e-9 * np.abs(autograd_ref).max())

    # central finite differences in the raw (log) parameters, h = 1e-5
    h = 1e-5
    fd = []
    with torch.no_grad():
        for n in names + ["noise"]:
            ref = raw_noise if n == "noise" else base[n]
            for i in range(ref.numel()):
                vals = []
                for sign in (1.0, -1.0):
                    p = {m: t.clone() for m, t in base.items()}
                    r = raw_noise.clone()
                    target = r if n == "noise" else p[n]
                    target.view(-1)[i] += sign * h
                    vals.append(loss(p, r).item())
                fd.append((vals[0] - vals[1]) / (2 * h))
    fd = np.array(fd)
    assert analytic.shape == fd.shape
    scale = np.abs(fd).max()
    assert scale > 1.0
    np.testing.assert_allclose(analytic, fd, rtol=1e-6, atol=1e-6 * scale)


# -- jittered Cholesky -------------------------------------------------------------------------------
def test_cholesky_pd_gets_no_jitter():
    rng = np.random.default_rng(1)
    A = torch.as_tensor(rng.normal(size=(2, 6, 6)))
    K = A @ A.transpose(1, 2) + 0.5 * torch.eye(6, dtype=torch.float64)
    L, jitter = cholesky_with_jitter(K)
    assert torch.equal(jitter, torch.zeros(2, dtype=torch.float64))
    assert torch.allclose(L, torch.linalg.cholesky(K), rtol=0, atol=0)
    assert torch.allclose(L @ L.transpose(1, 2), K, rtol=1e-13, atol=1e-13)


def test_cholesky_rank_deficient_gets_small_jitter_on_that_output_only():
    rng = np.random.default_rng(2)
    A = torch.as_tensor(rng.normal(size=(6, 6)))
    pd = A @ A.T + torch.eye(6, dtype=torch.float64)
    ones = torch.ones(6, 6, dtype=torch.float64)  # PSD with rank 1, exactly singular
    K = torch.stack([pd, 3.0 * ones])
    L, jitter = cholesky_with_jitter(K)
    assert jitter[0] == 0.0
    assert 0.0 < jitter[1] <= 1e-4 * 3.0 * (1 + 1e-12)
    eye = torch.eye(6, dtype=torch.float64)
    recon = L @ L.transpose(1, 2)
    assert torch.allclose(recon[0], pd, rtol=1e-13, atol=1e-13)
    assert torch.allclose(recon[1], K[1] + jitter[1] * eye, rtol=1e-12, atol=1e-12)
    assert torch.all(torch.tril(L) == L)


def test_cholesky_indefinite_raises_naming_the_output():
    eye = torch.eye(2, dtype=torch.float64)
    K = torch.stack([eye, torch.diag(torch.tensor([1.0, -1.0], dtype=torch.float64)), 2 * eye])
    with pytest.raises(NotPositiveDefiniteError, match=r"output\(s\) \[1\]") as err:
        cholesky_with_jitter(K)
    assert isinstance(err.value, np.linalg.LinAlgError)
    # a clearly negative diagonal beyond the largest jitter too
    with pytest.raises(NotPositiveDefiniteError, match=r"\[0\]"):
        cholesky_with_jitter(torch.diag(torch.tensor([1.0, -1e-3], dtype=torch.float64))[None])


def test_posterior_with_duplicate_noise_free_points_reports_jitter():
    k = SquaredExponential([0], 1, lengthscale=1.0, variance=1.0)
    X = np.array([[0.0], [0.0], [1.0]])
    post = GPPosterior(k, X, [[1.0, 1.0, 2.0]], [0.0])
    assert post.jitter[0] > 0.0
    np.testing.assert_allclose(post.mean(X)[:, 0], [1.0, 1.0, 2.0], rtol=1e-5)


# -- hyperparameter search ---------------------------------------------------------------------------
def test_fit_hyperparameters_improves_likelihood_and_recovers_noise():
    rng = np.random.default_rng(11)
    n_pts = 300
    X = rng.uniform(0.0, 10.0, (n_pts, 1))
    true_noise = np.array([0.1, 0.3]) ** 2
    f = np.stack([np.sin(X[:, 0]), 2.0 * np.cos(0.5 * X[:, 0])])
    Y = f + rng.normal(0.0, 1.0, (2, n_pts)) * np.sqrt(true_noise)[:, None]
    noise0 = np.array([1.0, 1.0])

    def make():
        return SquaredExponential([0], 2, lengthscale=3.0, variance=1.0)

    lml0 = GPPosterior(make(), X, Y, noise0).log_marginal_likelihood()
    messages = []
    kernel, noise_var, info = fit_hyperparameters(
        make(), X, Y, noise0, TrainingOptions(subset_size=None, max_iterations=60, verbose=False), progress=messages.append
    )
    lml1 = GPPosterior(kernel, X, Y, noise_var).log_marginal_likelihood()
    assert np.all(lml1 > lml0 + 50.0), (lml0, lml1)
    ratio = noise_var / true_noise
    assert np.all((ratio > 0.5) & (ratio < 2.0)), noise_var
    assert info["subset_size"] == n_pts and info["iterations"] >= 1
    np.testing.assert_allclose(np.array(info["nll_per_point"]) * n_pts, -lml1, rtol=1e-6)
    assert messages and "marginal-likelihood search" in messages[0]
    # the fitted kernel is detached (no autograd graph kept)
    assert all(not t.requires_grad for t in kernel.named_parameters().values())
    # the lengthscale moved to the scale of the signals (true periods ~6 and ~12)
    ell = kernel.value("lengthscale").numpy()[:, 0]
    assert np.all((ell > 0.5) & (ell < 6.0)), ell


def _numpy_lml(kernel, X, Y, noise_var) -> np.ndarray:
    """``log N(y_j | 0, K_j + σ_j² I)`` per output with numpy's Cholesky (kernel values from gpfl_drake)."""
    with torch.no_grad():
        K = kernel(X).numpy()
    out = []
    for Kj, yj, s2 in zip(K, Y, noise_var):
        L = np.linalg.cholesky(Kj + s2 * np.eye(len(yj)))
        z = np.linalg.solve(L, yj)
        out.append(-0.5 * z @ z - np.log(np.diag(L)).sum() - 0.5 * len(yj) * math.log(2 * math.pi))
    return np.array(out)


def test_train_posterior_improves_on_its_start_and_conditions_on_every_point():
    """The recipe starts from the kernel's hyperparameters and σ²₀ = 1e-3 mean(y²), searches on a
    subset and forms the posterior on all N points: its α solves (K + σ²I) α = y (numpy), and its
    likelihood on all points beats the start's (numpy)."""
    rng = np.random.default_rng(14)
    X = rng.uniform(0.0, 6.0, (150, 1))
    Y = np.stack([np.sin(X[:, 0]), 3.0 * np.cos(0.7 * X[:, 0])]) + rng.normal(0.0, 0.05, (2, 150))
    start = SquaredExponential([0], 2, lengthscale=3.0, variance=1.0)
    lml0 = _numpy_lml(start, X, Y, 1e-3 * np.mean(Y**2, axis=1))
    posterior, info = train_posterior(SquaredExponential([0], 2, lengthscale=3.0, variance=1.0), X, Y,
                                      TrainingOptions(subset_size=60, max_iterations=15, selection_size=50, verbose=False))
    assert info["subset_size"] == 60 and info["selection_size"] == 50
    assert posterior.X.shape == (150, 1) and np.array_equal(posterior.Y, Y)
    with torch.no_grad():
        K = posterior.kernel(X).numpy()
    for Kj, yj, s2, aj in zip(K, Y, posterior.noise_var, posterior.alpha):
        np.testing.assert_allclose(aj, np.linalg.solve(Kj + s2 * np.eye(150), yj), rtol=1e-7, atol=1e-9 * np.abs(aj).max())
    assert np.all(_numpy_lml(posterior.kernel, X, Y, posterior.noise_var) > lml0 + 20.0)  # measured: +177, +41
    ratio = posterior.noise_var / 0.05**2  # the noise drawn (measured 0.71, 1.06)
    assert np.all((ratio > 0.5) & (ratio < 2.0)), posterior.noise_var


def test_fit_hyperparameters_on_subset_is_seeded():
    rng = np.random.default_rng(12)
    X = rng.uniform(0.0, 5.0, (120, 1))
    Y = np.sin(X.T) + 0.05 * rng.normal(size=(1, 120))
    opts = TrainingOptions(subset_size=40, max_iterations=5, seed=3, verbose=False)
    runs = [fit_hyperparameters(SquaredExponential([0], 1), X, Y, [0.1], opts) for _ in range(2)]
    assert runs[0][2]["subset_size"] == 40
    assert np.array_equal(runs[0][1], runs[1][1])
    assert torch.equal(runs[0][0].raw["lengthscale"], runs[1][0].raw["lengthscale"])
    other = fit_hyperparameters(SquaredExponential([0], 1), X, Y, [0.1], TrainingOptions(subset_size=40, max_iterations=5, seed=4, verbose=False))
    assert not np.array_equal(other[1], runs[0][1])


def test_noise_floor_bounds_noise_from_below():
    rng = np.random.default_rng(13)
    X = rng.uniform(0.0, 5.0, (60, 1))
    Y = np.sin(X.T)  # noise-free
    floor = 1e-3
    _, noise_var, _ = fit_hyperparameters(SquaredExponential([0], 1), X, Y, [1e-2], TrainingOptions(subset_size=None, max_iterations=20, noise_floor=floor, verbose=False))
    assert noise_var[0] >= floor * np.mean(Y**2)  # holds by construction (σ² = exp(raw) + floor · mean(y²)) ...
    # ... and on noise-free data the search drives the free part to ~0, so the floor is what binds
    # (measured: 1.00001 × the floor); a floor that were ignored would leave σ² near its 1e-2 start
    assert noise_var[0] <= 1.01 * floor * np.mean(Y**2), noise_var[0] / (floor * np.mean(Y**2))


# -- settings --------------------------------------------------------------------------------------
TRAINING = [
    (dict(max_iterations=0), ValueError, "max_iterations"),
    (dict(subset_size=0), ValueError, "subset_size"),
    (dict(subset_size=2.5), TypeError, "subset_size"),
    (dict(subset_size="50"), TypeError, "subset_size"),
    (dict(noise_floor=-1.0), ValueError, "noise_floor"),
    (dict(noise_floor=float("nan")), ValueError, "noise_floor"),
    (dict(seed=-1), ValueError, "seed"),
    (dict(verbose="no"), TypeError, "verbose"),
    (dict(candidates=0), ValueError, "candidates must be >= 1"),
    (dict(candidates=2.0), TypeError, "candidates"),
    (dict(selection_size=1), ValueError, "selection_size must be 0"),
    (dict(selection_size=-3), ValueError, "selection_size"),
    (dict(selection_size=10.5), TypeError, "selection_size"),
    (dict(select_noise="yes"), TypeError, "select_noise"),
    (dict(candidates=2, selection_size=0), ValueError, "needs a selection set"),
    (dict(noise_rule="cv"), ValueError, r"noise_rule must be one of \('likelihood', 'blocks'\)"),
]


@pytest.mark.parametrize("kwargs, error, message", TRAINING, ids=[str(k) for k, _, _ in TRAINING])
def test_training_options_refuse_bad_settings(kwargs, error, message):
    with pytest.raises(error, match=message):
        TrainingOptions(**kwargs)


def test_numpy_numbers_are_accepted():
    assert TrainingOptions(subset_size=np.int64(10), noise_floor=np.float32(1e-6)).subset_size == 10


def test_per_output_search_gives_each_output_its_own_optimum():
    """Two independent outputs with very different scales: one search per output lands each
    output where a search on that output alone lands (its hyperparameters in its own row), and at
    a stationary point of that output's likelihood (the gradient is ~0 there)."""
    rng = np.random.default_rng(14)
    X = rng.uniform(0.0, 10.0, (150, 1))
    Y = np.stack([np.sin(3.0 * X[:, 0]), 5.0 * np.cos(0.3 * X[:, 0])]) + 0.05 * rng.normal(size=(2, 150))
    opts = TrainingOptions(subset_size=None, max_iterations=100, per_output=True, verbose=False)
    kernel, noise_var, info = fit_hyperparameters(SquaredExponential([0], 2, lengthscale=1.0), X, Y, [0.1, 0.1], opts)
    assert len(info["iterations_per_search"]) == 2 and info["iterations"] == max(info["iterations_per_search"])
    for j in range(2):
        alone, noise_j, _ = fit_hyperparameters(SquaredExponential([0], 1, lengthscale=1.0), X, Y[j : j + 1], [0.1], opts)
        np.testing.assert_allclose(kernel.raw["lengthscale"][j].numpy(), alone.raw["lengthscale"][0].numpy(), rtol=1e-10)
        np.testing.assert_allclose(noise_var[j], noise_j[0], rtol=1e-10)
    ell = kernel.value("lengthscale").numpy()[:, 0]
    assert ell[0] < 1.0 < 2.0 < ell[1], ell  # the fast output short, the slow one long
    # stationarity, by the likelihood's own gradient in log-hyperparameters
    k = SquaredExponential([0], 2)
    k.load_parameters(kernel.named_parameters())
    k.requires_grad_(True)
    raw_noise = torch.log(torch.as_tensor(noise_var) - 1e-8 * torch.as_tensor((Y * Y).mean(1))).requires_grad_(True)
    nll = negative_log_marginal_likelihood(k, torch.as_tensor(X), torch.as_tensor(Y), torch.exp(raw_noise) + 1e-8 * torch.as_tensor((Y * Y).mean(1)))
    grads = torch.autograd.grad(nll.sum() / len(X), [k.raw["lengthscale"], k.raw["variance"], raw_noise])
    assert max(float(g.abs().max()) for g in grads) < 1e-3, grads


# -- candidates and their selection ---------------------------------------------------------------
def _sklearn_lml(ell, lam, noise, X, y):
    """scikit-learn's log marginal likelihood of a fixed SE kernel (the independent computation)."""
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel

    kern = ConstantKernel(lam, "fixed") * RBF(ell, "fixed")
    return GaussianProcessRegressor(kernel=kern, alpha=noise, optimizer=None).fit(X, y).log_marginal_likelihood()


@pytest.fixture(scope="module")
def selection_problem():
    """Three SE candidates (lengthscales 0.3, 1, 3) for two outputs on 60 points (seeded)."""
    rng = np.random.default_rng(21)
    X = rng.uniform(0.0, 6.0, (60, 1))
    Y = np.stack([np.sin(2.5 * X[:, 0]), 3.0 * np.cos(0.4 * X[:, 0])]) + 0.05 * rng.normal(size=(2, 60))
    ells, lam = (0.3, 1.0, 3.0), np.array([1.0, 9.0])
    kernels = [SquaredExponential([0], 2, lengthscale=ell, variance=lam) for ell in ells]
    noises = [np.array([0.01, 0.02]), np.array([0.003, 0.05]), np.array([0.02, 0.004])]
    return X, Y, ells, lam, kernels, noises


def test_selection_picks_the_candidate_of_highest_likelihood_at_its_own_noise(selection_problem):
    X, Y, ells, lam, kernels, noises = selection_problem
    picked = select_candidates(kernels, noises, X, Y, floor=np.zeros(2), select_noise=False)
    reference = np.array([[_sklearn_lml(ell, lam[j], noises[c][j], X, Y[j]) for j in range(2)] for c, ell in enumerate(ells)])
    np.testing.assert_allclose(picked["lml_per_point"] * len(X), reference, rtol=1e-9)
    np.testing.assert_array_equal(picked["chosen"], np.argmax(reference, axis=0))
    assert picked["chosen"].tolist() == [1, 2]  # the short lengthscale fits neither output best
    np.testing.assert_array_equal(picked["noise_var"], np.stack(noises))


def test_selection_chooses_the_noise_of_highest_likelihood(selection_problem):
    """With ``select_noise``, each candidate's noise maximizes its likelihood (kernel fixed): no
    value of a dense grid does better by scikit-learn's likelihood, and the candidates are
    compared there."""
    X, Y, ells, lam, kernels, noises = selection_problem
    floor = np.array([1e-6, 1e-6])
    picked = select_candidates(kernels, noises, X, Y, floor=floor, select_noise=True)
    grid = np.geomspace(1e-6, 1.0, 400)
    for c, ell in enumerate(ells):
        for j in range(2):
            best = _sklearn_lml(ell, lam[j], picked["noise_var"][c, j], X, Y[j])
            np.testing.assert_allclose(picked["lml_per_point"][c, j] * len(X), best, rtol=1e-9)
            assert best >= max(_sklearn_lml(ell, lam[j], s, X, Y[j]) for s in grid) - 1e-6
    np.testing.assert_array_equal(picked["chosen"], np.argmax(picked["lml_per_point"], axis=0))
    assert np.all(picked["noise_var"] >= floor)


def test_selection_noise_respects_the_floor():
    """Noise-free data: the likelihood wants σ² → 0, the floor is what binds."""
    X = np.linspace(0.0, 5.0, 40)[:, None]
    Y = np.sin(X.T)
    floor = np.array([1e-4])
    picked = select_candidates([SquaredExponential([0], 1, lengthscale=1.0)], [np.array([0.1])], X, Y, floor=floor)
    np.testing.assert_allclose(picked["noise_var"][0, 0], 1e-4, rtol=1e-6)


def test_candidates_searched_on_disjoint_subsets_and_selected_on_the_rest():
    """``candidates`` searches on disjoint subsets; the selection set holds only points no search
    saw; the first candidate is what a single search finds; per output the model keeps the
    candidate of highest likelihood on the selection set, with the noise chosen there."""
    from gpfl_drake.gp import _draws

    rng = np.random.default_rng(22)
    X = rng.uniform(0.0, 10.0, (200, 1))
    Y = np.stack([np.sin(X[:, 0]), 2.0 * np.cos(0.5 * X[:, 0])]) + 0.05 * rng.normal(size=(2, 200))
    opts = TrainingOptions(subset_size=40, max_iterations=20, seed=5, candidates=3, selection_size=70, verbose=False)
    subsets, selection = _draws(200, opts)
    assert [len(s) for s in subsets] == [40, 40, 40] and len(selection) == 70
    everything = np.concatenate(subsets + [selection])
    assert len(np.unique(everything)) == len(everything)  # disjoint
    single = TrainingOptions(subset_size=40, max_iterations=20, seed=5, candidates=1, selection_size=0, verbose=False)
    np.testing.assert_array_equal(_draws(200, single)[0][0], subsets[0])
    assert len(_draws(200, single)[1]) == 0

    kernel, noise_var, info = fit_hyperparameters(SquaredExponential([0], 2), X, Y, [0.1, 0.1], opts)
    assert info["candidates"] == 3 and info["selection_size"] == 70 and len(info["iterations_per_search"]) == 6
    lml = np.array(info["selection_lml_per_point"])
    assert info["chosen_candidate"] == np.argmax(lml, axis=0).tolist()
    # the chosen model's likelihood on the selection set, computed by scikit-learn, is the best one's
    ell, lam = kernel.value("lengthscale").numpy()[:, 0], kernel.value("variance").numpy()
    for j in range(2):
        ref = _sklearn_lml(ell[j], lam[j], noise_var[j], X[selection], Y[j, selection])
        np.testing.assert_allclose(ref, lml[:, j].max() * 70, rtol=1e-8)
    # candidate 1 of each output is the single search's result
    first, first_noise, first_info = fit_hyperparameters(SquaredExponential([0], 2), X, Y, [0.1, 0.1], single)
    assert first_info["candidates"] == 1 and first_info["selection_lml_per_point"] is None
    assert 0 in info["chosen_candidate"] or not np.allclose(kernel.raw["lengthscale"].numpy(), first.raw["lengthscale"].numpy())
    for j, c in enumerate(info["chosen_candidate"]):
        if c == 0:
            np.testing.assert_allclose(kernel.raw["lengthscale"][j].numpy(), first.raw["lengthscale"][j].numpy(), rtol=1e-12)
            np.testing.assert_allclose(info["search_noise_var"][j], first_noise[j], rtol=1e-12)


def test_data_too_small_for_the_candidates():
    """Fewer disjoint subsets fit than asked: as many as fit, a point kept for selection; a subset
    that covers the data: one search on all of it and no selection step."""
    from gpfl_drake.gp import _draws

    subsets, selection = _draws(100, TrainingOptions(subset_size=40, candidates=5))
    assert len(subsets) == 2 and len(selection) == 20
    subsets, selection = _draws(80, TrainingOptions(subset_size=40, candidates=5))
    assert len(subsets) == 1 and len(selection) == 40
    subsets, selection = _draws(30, TrainingOptions(subset_size=40, candidates=5))
    assert len(subsets) == 1 and len(subsets[0]) == 30 and len(selection) == 0
    subsets, selection = _draws(100, TrainingOptions(subset_size=40, selection_size=None))
    assert len(subsets) == 1 and len(selection) == 60  # the default: one search, every other point for the noise
    assert len(_draws(100, TrainingOptions(subset_size=40, selection_size=None, candidates=2))[1]) == 20


def test_default_search_chooses_the_noise_on_points_it_did_not_see():
    """The default options (one search, ``selection_size`` 1000, ``select_noise``): the search on
    the subset, then each output's noise set to the maximum of the likelihood of the other points
    with the kernel fixed (checked on a dense grid by scikit-learn's likelihood); the search's
    kernel is kept as it is."""
    from gpfl_drake.gp import _draws

    defaults = TrainingOptions()
    assert (defaults.candidates, defaults.selection_size, defaults.select_noise, defaults.per_output) == (1, 1000, True, True)
    rng = np.random.default_rng(23)
    X = rng.uniform(0.0, 10.0, (160, 1))
    Y = np.stack([np.sin(X[:, 0]) + 0.1 * np.sin(7.0 * X[:, 0]), np.cos(0.5 * X[:, 0])]) + 0.01 * rng.normal(size=(2, 160))
    opts = TrainingOptions(subset_size=50, max_iterations=30, verbose=False)
    kernel, noise_var, info = fit_hyperparameters(SquaredExponential([0], 2), X, Y, [0.1, 0.1], opts)
    subsets, selection = _draws(160, opts)
    assert info["candidates"] == 1 and info["selection_size"] == 110 == len(selection) and info["chosen_candidate"] == [0, 0]
    alone, own_noise, _ = fit_hyperparameters(SquaredExponential([0], 2), X, Y, [0.1, 0.1], replace(opts, selection_size=0))
    torch.testing.assert_close(kernel.raw["lengthscale"], alone.raw["lengthscale"], rtol=0, atol=0)  # the search's kernel
    np.testing.assert_allclose(info["search_noise_var"], own_noise, rtol=0)
    ell, lam = kernel.value("lengthscale").numpy()[:, 0], kernel.value("variance").numpy()
    grid = np.geomspace(1e-6, 1.0, 300)
    for j in range(2):
        Xs, ys = X[selection], Y[j, selection]
        best = _sklearn_lml(ell[j], lam[j], noise_var[j], Xs, ys)
        assert best >= max(_sklearn_lml(ell[j], lam[j], s, Xs, ys) for s in grid) - 1e-6
        assert best > _sklearn_lml(ell[j], lam[j], own_noise[j], Xs, ys)  # the held-out points want another noise


# -- the noise from held-out runs of the data ------------------------------------------------------
def test_held_out_blocks_are_evenly_spread_runs_of_consecutive_rows():
    from gpfl_drake.gp import held_out_blocks

    mask = held_out_blocks(1000, 0.2, 10)
    starts = np.flatnonzero(np.diff(np.r_[0, mask.astype(int)]) == 1)
    ends = np.flatnonzero(np.diff(np.r_[mask.astype(int), 0]) == -1)
    assert mask.sum() == 200 and len(starts) == 10 and np.all(ends - starts == 19)
    assert starts[0] == 0 and ends[-1] == 999


def test_the_held_out_noise_predicts_the_held_out_runs_best():
    """Against scikit-learn's posterior mean on the other rows: the chosen noise's held-out error is
    the least over a dense grid of noises, and the reported error is that error."""
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel

    from gpfl_drake.gp import held_out_blocks, noise_by_held_out_blocks

    rng = np.random.default_rng(31)
    t = np.sort(rng.uniform(0.0, 20.0, 200))[:, None]
    # a smooth signal and a smooth error in time that the kernel can partly follow
    Y = np.stack([np.sin(t[:, 0]) + 0.05 * np.sin(9.0 * t[:, 0]), np.cos(0.3 * t[:, 0]) + 0.02 * rng.normal(size=200)])
    ell, lam = np.array([[0.4], [3.0]]), np.array([1.0, 1.0])
    kernel = SquaredExponential([0], 2, lengthscale=ell, variance=lam)
    noise, error = noise_by_held_out_blocks(kernel, t, Y, floor=np.full(2, 1e-10))
    held = held_out_blocks(200)

    def held_out_mse(j, s):
        gp = GaussianProcessRegressor(ConstantKernel(lam[j], "fixed") * RBF(ell[j], "fixed"), alpha=s, optimizer=None)
        return np.mean((gp.fit(t[~held], Y[j, ~held]).predict(t[held]) - Y[j, held]) ** 2)

    for j in range(2):
        at_choice = held_out_mse(j, noise[j])
        assert at_choice <= min(held_out_mse(j, s) for s in np.geomspace(1e-8, 1.0, 120)) * (1 + 1e-6)
        # the eigendecomposition and scikit-learn's Cholesky solve a nearly singular K (smooth kernel,
        # small noise) that agree to about a percent, not to round-off
        assert error[j] == pytest.approx(at_choice / np.var(Y[j, held]), rel=0.02)


def test_the_blocks_rule_changes_the_noise_only():
    rng = np.random.default_rng(37)
    X = np.sort(rng.uniform(0.0, 10.0, 160))[:, None]
    Y = np.stack([np.sin(X[:, 0]) + 0.05 * np.sin(11.0 * X[:, 0]), np.cos(0.5 * X[:, 0])])
    opts = TrainingOptions(subset_size=50, max_iterations=20, verbose=False)
    kernel, noise, info = fit_hyperparameters(SquaredExponential([0], 2), X, Y, [0.1, 0.1], replace(opts, noise_rule="blocks"))
    plain, likelihood_noise, plain_info = fit_hyperparameters(SquaredExponential([0], 2), X, Y, [0.1, 0.1], opts)
    torch.testing.assert_close(kernel.raw["lengthscale"], plain.raw["lengthscale"], rtol=0, atol=0)
    np.testing.assert_array_equal(info["likelihood_noise_var"], likelihood_noise)
    assert "held_out_nmse" in info and "held_out_nmse" not in plain_info and not np.allclose(noise, likelihood_noise)
    assert TrainingOptions().key() == options_key(vars(TrainingOptions())) and "noise_rule" not in TrainingOptions().key()
    assert TrainingOptions(noise_rule="blocks").key()["noise_rule"] == "blocks"
