"""Exact GP regression for ``J`` independent outputs sharing one input set (torch, float64).

No pydrake. Shapes: inputs ``X [N, D]``, targets ``Y [J, N]`` (one row per output), hyperparameters
with a leading axis ``J``. Zero prior mean (paper eq. 5):

    f̂_j(x*) = K_j(x*, X) α_j,     α_j = (K_j(X, X) + σ_j² I)⁻¹ y_j

Training maximizes the log marginal likelihood (type-II ML) with L-BFGS on the unconstrained
hyperparameters, with the analytic gradient ∂(−log p)/∂K = ½(C⁻¹ − ααᵀ) (autograd only through
the kernel); optionally on a random subset of the data, each output's noise then chosen by
marginal likelihood on other training points (:class:`TrainingOptions`), after which the exact
posterior is formed on all N points.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch
from scipy import optimize

from gpfl_drake.kernels import DTYPE, Kernel
from gpfl_drake.progress import bar
from gpfl_drake.validation import boolean, integer, real


class NotPositiveDefiniteError(np.linalg.LinAlgError):
    """The covariance matrix stayed indefinite after the largest allowed jitter."""


def cholesky_with_jitter(K: torch.Tensor, initial: float = 1e-10, max_jitter: float = 1e-4, what: str = "K + σ²I"):
    """Batched Cholesky ``K = L Lᵀ`` with bounded jitter escalation.

    Where ``K[j]`` is not numerically positive definite, ``ε · mean(diag K[j])`` is added to its
    diagonal, with ``ε`` growing ×10 from ``initial`` up to ``max_jitter``; beyond that
    :class:`NotPositiveDefiniteError` names the output. Returns ``(L, jitter [J])`` (absolute jitter
    added to each output, 0 where none was needed).
    """
    L, info = torch.linalg.cholesky_ex(K)
    jitter = torch.zeros(K.shape[0], dtype=K.dtype)
    if not torch.any(info > 0):
        return L, jitter
    scale = torch.diagonal(K, dim1=-2, dim2=-1).mean(-1).detach().abs().clamp_min(1e-300)
    eps = initial
    while eps <= max_jitter * (1 + 1e-12):
        bad = info > 0
        jitter = torch.where(bad, eps * scale, jitter)
        del L
        Kj = K + torch.diag_embed(jitter[:, None].expand(K.shape[:-1])) if K.requires_grad else K.clone()
        if not K.requires_grad:  # no N × N identity: the jitter goes onto a copy's diagonal
            Kj.diagonal(dim1=-2, dim2=-1).add_(jitter[:, None])
        L, info = torch.linalg.cholesky_ex(Kj)
        del Kj
        if not torch.any(info > 0):
            return L, jitter
        eps *= 10.0
    bad = torch.nonzero(info > 0).flatten().tolist()
    raise NotPositiveDefiniteError(
        f"{what} is not positive definite for output(s) {bad} even with jitter {max_jitter:g} × mean diagonal; "
        "the data may contain duplicate inputs with a noise variance near zero, or non-finite values"
    )


class _GaussianNLL(torch.autograd.Function):
    """``−log N(y | 0, K + σ²I)`` per output, with the analytic gradient

        ∂(−log p)/∂K = W = ½ (C⁻¹ − α αᵀ),   ∂(−log p)/∂σ² = tr W,   C = K + σ²I, α = C⁻¹ y

    (Rasmussen & Williams eq. 5.9), so autograd differentiates only the kernel, never the
    Cholesky factorization: one factorization and one inverse, O(N³) per output.
    """

    @staticmethod
    def forward(ctx, K, noise_var, Y):
        C = K.clone()
        C.diagonal(dim1=-2, dim2=-1).add_(noise_var[:, None])
        L, _ = cholesky_with_jitter(C)
        del C
        alpha = torch.cholesky_solve(Y[:, :, None], L)  # [J, N, 1]
        logdet_half = torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)
        N = K.shape[-1]
        nll = 0.5 * (Y * alpha[:, :, 0]).sum(-1) + logdet_half + 0.5 * N * math.log(2 * math.pi)
        if ctx.needs_input_grad[0] or ctx.needs_input_grad[1]:
            ctx.save_for_backward(L, alpha)
        return nll

    @staticmethod
    def backward(ctx, grad_nll):
        L, alpha = ctx.saved_tensors
        W = torch.cholesky_inverse(L)
        W = torch.baddbmm(W, alpha, alpha.transpose(1, 2), beta=1.0, alpha=-1.0)
        W.mul_(0.5 * grad_nll[:, None, None])
        g_noise = W.diagonal(dim1=-2, dim2=-1).sum(-1)
        return W, g_noise, None


def negative_log_marginal_likelihood(kernel: Kernel, X: torch.Tensor, Y: torch.Tensor, noise_var: torch.Tensor) -> torch.Tensor:
    """``−log p(y_j | X)`` for every output, ``[J]``:  ½ yᵀ(K + σ²I)⁻¹y + ½ log|K + σ²I| + N/2 log 2π.

    Differentiable in the kernel hyperparameters and ``noise_var``.
    """
    return _GaussianNLL.apply(kernel.forward(X, X), noise_var, Y)


#: Revision of the hyperparameter search, for cache keys of trained models (2: each output's noise
#: chosen by marginal likelihood on a selection set of training points the search did not see,
#: optionally among several searches; 1: one search per output on one subset, its own noise). Bump it
#: when the search changes in a way :class:`TrainingOptions`' fields do not show.
SEARCH_REVISION = 2


#: The rules :class:`TrainingOptions` sets the final noise variances by.
NOISE_RULES = ("likelihood", "blocks")
#: ``noise_rule="blocks"``: the share of the points held out, in how many runs of consecutive rows.
HELD_OUT_FRACTION, HELD_OUT_BLOCKS = 0.2, 10


@dataclass(frozen=True)
class TrainingOptions:
    """How hyperparameters are searched.

    The search: L-BFGS on the marginal likelihood of a random ``subset_size``-point subset (per
    output, with ``per_output``); then each output's noise variance is chosen by marginal
    likelihood on a **selection set** of up to ``selection_size`` other training points, with its
    kernel fixed (``select_noise``: a 1-D maximization, exact through one eigendecomposition per
    output). On noise-free data the subset's likelihood drives the noise towards zero by chance
    (a subset of 500 points can be fitted nearly exactly); points it did not see say how much
    noise the kernel needs, and that halves the spread of test nMSE over subsets (docs/fidelity.md).
    With ``candidates`` > 1, as many searches run on disjoint subsets and each output keeps the one
    of highest marginal likelihood on the selection set (at its chosen noise). Only training data
    are used.

    Attributes
    ----------
    subset_size : int or None
        Points drawn at random (without replacement) for each hyperparameter search; None or ≥ N
        uses all (then there is one search and no selection step). The posterior is always formed
        on all N points.
    max_iterations : int
        L-BFGS iterations (of each search).
    seed : int
        Seed of the draws (the first subset is the one drawn before the selection step existed).
    noise_floor : float
        Lower bound of each noise variance, relative to the mean square of that output
        (σ² = exp(raw) + floor · mean(y²)); keeps noise-free data well conditioned.
    verbose : bool
        Show a progress bar over the iterations while training (on a terminal only; False: never).
    per_output : bool
        One L-BFGS search per output (default) instead of one over the sum of their
        −log-likelihoods. The outputs are independent GPs; a joint search shares one line search
        and one curvature memory among them and can leave one output far from its optimum (on
        wide iiwa data: joint 3's test nMSE 0.20 % instead of 0.05 %, docs/fidelity.md).
    candidates : int
        Searches, each on its own subset (default 1); fewer when the data do not hold that many
        disjoint subsets and a point for the selection set.
    selection_size : int or None
        Most points of the selection set, drawn from the points in no search subset (default
        1000); None: all of them; 0: no selection step (the search's own noise is kept).
    select_noise : bool
        Choose each output's noise variance by marginal likelihood on the selection set (kernel
        fixed), between ``noise_floor`` and mean(y²) (default). Without it the candidates are
        compared at the noise of their own search.
    noise_rule : {"likelihood", "blocks"}
        How each output's final noise variance is set. ``"likelihood"`` (default): as above.
        ``"blocks"``: after the kernel is chosen, the noise that best predicts held-out stretches
        of the data from the posterior on the rest (:func:`noise_by_held_out_blocks`): the rows
        must be in time order (a logged trajectory), so that a held-out stretch is not
        interpolated from its own neighbours. On noise-free, central-difference data the
        likelihood's noise lets the posterior follow the differences' error, which is smooth in
        time; held-out stretches measure it (docs/fidelity.md, the noise rule).
    """

    subset_size: int | None = 500
    max_iterations: int = 200
    seed: int = 0
    noise_floor: float = 1e-8
    verbose: bool = True
    per_output: bool = True
    candidates: int = 1
    selection_size: int | None = 1000
    select_noise: bool = True
    noise_rule: str = "likelihood"

    def key(self) -> dict:
        """The options as cache keys hash them (:func:`options_key`)."""
        return options_key(vars(self))

    def __post_init__(self):
        if self.subset_size is not None:
            integer(self.subset_size, "TrainingOptions.subset_size", minimum=2)
        integer(self.max_iterations, "TrainingOptions.max_iterations", minimum=1)
        integer(self.seed, "TrainingOptions.seed", minimum=0)
        real(self.noise_floor, "TrainingOptions.noise_floor", nonnegative=True)
        boolean(self.verbose, "TrainingOptions.verbose")
        boolean(self.per_output, "TrainingOptions.per_output")
        integer(self.candidates, "TrainingOptions.candidates", minimum=1)
        if self.selection_size is not None:
            integer(self.selection_size, "TrainingOptions.selection_size", minimum=0)
            if self.selection_size == 1:
                raise ValueError("TrainingOptions.selection_size must be 0 (no selection), >= 2 or None (all points left), got 1")
        boolean(self.select_noise, "TrainingOptions.select_noise")
        if self.noise_rule not in NOISE_RULES:
            raise ValueError(f"TrainingOptions.noise_rule must be one of {NOISE_RULES}, got {self.noise_rule!r}")
        if self.candidates > 1 and self.selection_size == 0:
            raise ValueError(f"TrainingOptions.candidates={self.candidates} needs a selection set to choose among them; "
                             "selection_size is 0 (use candidates=1, or selection_size >= 2 or None)")


def options_key(values: dict) -> dict:
    """Training options (a :class:`TrainingOptions`' fields, or a model file's record of them) as
    cache keys hash them and cached models are compared by: ``verbose`` left out (it changes
    nothing), ``noise_rule`` only when it is not ``"likelihood"`` (so that the keys and records
    made before it existed still match)."""
    return {k: v for k, v in dict(values).items() if k != "verbose" and not (k == "noise_rule" and v == "likelihood")}


class _Objective:
    """Flattens kernel + noise hyperparameters into one vector for scipy."""

    def __init__(self, kernel: Kernel, X, Y, raw_noise, floor):
        self.kernel, self.X, self.Y, self.floor = kernel, X, Y, floor
        self.names = list(kernel.named_parameters())
        self.shapes = [kernel.named_parameters()[k].shape for k in self.names] + [raw_noise.shape]
        self.x0 = np.concatenate([kernel.named_parameters()[k].detach().numpy().ravel() for k in self.names] + [raw_noise.numpy()])
        self.evaluations = 0
        self.last = None

    def unpack(self, x):
        out, i = [], 0
        for shape in self.shapes:
            size = int(np.prod(shape)) if len(shape) else 1
            out.append(torch.tensor(x[i : i + size].reshape(shape), dtype=DTYPE, requires_grad=True))
            i += size
        return out

    def __call__(self, x):
        tensors = self.unpack(x)
        self.kernel.load_parameters(dict(zip(self.names, tensors[:-1])))
        self.kernel.requires_grad_(True)
        params = list(self.kernel.named_parameters().values())
        raw_noise = tensors[-1]
        noise_var = torch.exp(raw_noise) + self.floor
        try:
            nll = negative_log_marginal_likelihood(self.kernel, self.X, self.Y, noise_var)
        except NotPositiveDefiniteError:
            return 1e10, np.zeros_like(x)
        loss = nll.sum() / self.X.shape[0]
        grads = torch.autograd.grad(loss, params + [raw_noise])
        self.evaluations += 1
        self.last = nll.detach().numpy() / self.X.shape[0]
        g = np.concatenate([gr.numpy().ravel() for gr in grads])
        if not np.all(np.isfinite(g)) or not np.isfinite(loss.item()):
            return 1e10, np.zeros_like(x)
        return loss.item(), g


def _output_copy(kernel: Kernel, j: int) -> Kernel:
    """A one-output copy of ``kernel`` holding output ``j``'s hyperparameters (every one has a leading axis J)."""
    single = copy.deepcopy(kernel.detach_())
    nodes = [single]
    while nodes:
        node = nodes.pop()
        node.num_outputs = 1
        nodes.extend(node.children())
    for name, t in kernel.named_parameters().items():
        single._set_raw(name, t[j : j + 1])
    return single


def _lbfgs(objective: "_Objective", max_iterations: int, shown, say, label: str, start: float):
    """L-BFGS-B from ``objective.x0``; returns scipy's result (``objective.last``: its values there)."""
    iteration = [0]

    def callback(xk):
        iteration[0] += 1
        shown.update(1)
        if iteration[0] % 10 == 0 or iteration[0] == 1:
            nll = objective.last
            shown.set_postfix_str(f"{label}mean -log p(y)/N {float(np.mean(nll)):.3f}")
            say(f"  {label}iter {iteration[0]:4d}  -log p(y)/N: {np.array2string(nll, precision=3)}  ({time.perf_counter() - start:.1f} s)")

    value0, _ = objective(objective.x0)
    if value0 >= 1e10:
        raise NotPositiveDefiniteError("the initial hyperparameters give a covariance that is not positive definite; "
                                       "check the data for non-finite or duplicated inputs, or raise the initial noise")
    result = optimize.minimize(objective, objective.x0, jac=True, method="L-BFGS-B", callback=callback,
                               options={"maxiter": max_iterations})
    shown.update(max_iterations - iteration[0])  # a search that converged early
    objective(result.x)  # sets objective.last to the values at the optimum
    return result


def _draws(N: int, options: TrainingOptions) -> tuple[list[np.ndarray], np.ndarray]:
    """The search subsets (disjoint, sorted) and the selection set of ``options`` on ``N`` points.

    The first subset is ``default_rng(seed).choice(N, subset_size)`` (what a single search draws);
    the others and the selection set come from the points not drawn yet, by the same generator.
    """
    size = options.subset_size
    if size is None or size >= N:
        return [np.arange(N)], np.arange(0)
    rng = np.random.default_rng(options.seed)
    subsets = [np.sort(rng.choice(N, size, replace=False))]
    free = np.setdiff1d(np.arange(N), subsets[0])
    while len(subsets) < options.candidates and len(free) > size:  # leave a point for the selection set
        pick = np.sort(rng.choice(free, size, replace=False))
        subsets.append(pick)
        free = np.setdiff1d(free, pick)
    if options.selection_size == 0 or len(free) < 2:
        return subsets, np.arange(0)
    m = len(free) if options.selection_size is None else min(options.selection_size, len(free))
    return subsets, np.sort(rng.choice(free, m, replace=False))


def _eigen_nll(lam: np.ndarray, proj2: np.ndarray, noise) -> np.ndarray:
    """``−log N(y | 0, K + σ²I) − M/2 log 2π`` for each σ² of ``noise`` (any shape; the result has
    its shape), from the eigenvalues ``lam ≥ 0`` of ``K`` and ``proj2 = (Uᵀy)²``:
    ``½ Σ_i (u_iᵀy)² / (λ_i + σ²) + ½ Σ_i log(λ_i + σ²)``."""
    d = lam + np.asarray(noise, dtype=float)[..., None]
    return 0.5 * (proj2 / d).sum(-1) + 0.5 * np.log(d).sum(-1)


def _noise_by_marginal_likelihood(lam: np.ndarray, proj2: np.ndarray, lower: float, upper: float) -> tuple[float, float]:
    """The noise variance ``σ² ∈ [lower, upper]`` that maximizes ``log N(y | 0, K + σ²I)`` given the
    eigenvalues ``lam`` of ``K`` and the squared projections ``proj2 = (Uᵀy)²`` of ``y`` on its
    eigenvectors; returns ``(σ², −log p / M)``.

        −log p(σ²) = ½ Σ_i (u_iᵀy)² / (λ_i + σ²) + ½ Σ_i log(λ_i + σ²) + M/2 log 2π

    A log-spaced grid of 49 values brackets the best one, bounded Brent refines it.
    """
    lam = np.maximum(lam, 0.0)
    M = lam.shape[0]
    noise, best = _least_noise(lambda grid: _eigen_nll(lam, proj2, np.exp(grid)), lambda t: float(_eigen_nll(lam, proj2, math.exp(t))),
                               lower, upper, points=49, xatol=1e-6)
    return noise, (best + 0.5 * M * math.log(2 * math.pi)) / M


def _least_noise(on_grid, at, lower: float, upper: float, points: int, xatol: float) -> tuple[float, float]:
    """The noise variance ``σ² ∈ [lower, upper]`` minimizing a function of ``t = log σ²`` and that
    minimum: ``on_grid(t [points])`` on a log-spaced grid brackets the best value, bounded Brent
    on ``at(t)`` refines it (to ``xatol`` in ``t``)."""
    grid = np.linspace(math.log(lower), math.log(upper), points)
    values = on_grid(grid)
    i = int(np.argmin(values))
    best_t, best = grid[i], values[i]
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
    if hi > lo:
        result = optimize.minimize_scalar(at, bounds=(lo, hi), method="bounded", options={"xatol": xatol})
        if result.fun < best:
            best_t, best = float(result.x), float(result.fun)
    return float(np.clip(math.exp(best_t), lower, upper)), best


def select_candidates(kernels: list[Kernel], noise_vars: list[np.ndarray], X, Y, floor, select_noise: bool = True) -> dict:
    """Per output, the candidate ``(kernel, noise)`` with the highest exact log marginal likelihood
    on ``(X [M, D], Y [J, M])``; with ``select_noise`` each candidate's noise is first set to its
    maximum-likelihood value on that data (kernel fixed, bounded below by ``floor [J]`` and above
    by ``mean(y²)``).

    Returns ``{"chosen": [J] candidate index, "noise_var": [k, J] the noises compared,
    "lml_per_point": [k, J] log p / M there}``.
    """
    X = torch.as_tensor(np.asarray(X), dtype=DTYPE)
    Y = np.asarray(Y, dtype=float)
    J, M = Y.shape
    floor = np.broadcast_to(np.asarray(floor, dtype=float), (J,))
    upper = np.maximum(np.mean(Y**2, axis=1), floor * (1 + 1e-9))
    lower = np.maximum(floor, 1e-12 * upper)
    noises, lml = np.zeros((len(kernels), J)), np.zeros((len(kernels), J))
    for c, (kernel, noise_var) in enumerate(zip(kernels, noise_vars)):
        with torch.no_grad():
            K = kernel.forward(X, X)
            lam, U = torch.linalg.eigh(K)  # [J, M], [J, M, M]
        proj2 = torch.einsum("jnm,jn->jm", U, torch.from_numpy(Y)).square().numpy()
        lam = lam.numpy()
        for j in range(J):
            if select_noise:
                noises[c, j], nll = _noise_by_marginal_likelihood(lam[j], proj2[j], lower[j], upper[j])
            else:
                noises[c, j] = noise_var[j]
                nll = (float(_eigen_nll(np.maximum(lam[j], 0.0), proj2[j], noise_var[j])) + 0.5 * M * math.log(2 * math.pi)) / M
            lml[c, j] = -nll
    return {"chosen": np.argmax(lml, axis=0), "noise_var": noises, "lml_per_point": lml}


def held_out_blocks(N: int, fraction: float = HELD_OUT_FRACTION, blocks: int = HELD_OUT_BLOCKS) -> np.ndarray:
    """A mask of ``N`` rows: ``blocks`` runs of consecutive rows, ``fraction`` of them in all,
    evenly spread from the first row to the last."""
    length = max(1, int(fraction * N / blocks))
    mask = np.zeros(N, dtype=bool)
    for start in np.linspace(0, N - length, blocks).astype(int):
        mask[start : start + length] = True
    return mask


def noise_by_held_out_blocks(kernel: Kernel, X, Y, floor, fraction: float = HELD_OUT_FRACTION,
                             blocks: int = HELD_OUT_BLOCKS) -> tuple[np.ndarray, np.ndarray]:
    """Per output, the noise variance ``σ² ∈ [floor, mean(y²)]`` whose posterior mean on the other
    rows best predicts the held-out runs of :func:`held_out_blocks` (mean squared error), the
    kernel fixed. Exact for every σ² through one eigendecomposition per output of the other rows'
    Gram matrix ``K = U Λ Uᵀ``: the prediction is ``K_vf U (Λ + σ²)⁻¹ Uᵀ y_f``. A log-spaced grid
    of 161 values brackets the best one, bounded Brent refines it. One output at a time: its Gram
    matrix of ``(1 − fraction) N`` rows and their eigenvectors (2 × 128 MB at N = 5,000).

    Returns ``(noise_var [J], held_out_nmse [J])``, the second the held-out error at the chosen
    noise relative to the held-out torques' variance.
    """
    X = torch.as_tensor(np.asarray(X), dtype=DTYPE)
    Y = np.asarray(Y, dtype=float)
    J, N = Y.shape
    held = held_out_blocks(N, fraction, blocks)
    fit, val = np.flatnonzero(~held), np.flatnonzero(held)
    if len(fit) < 2 or len(val) < 1:
        raise ValueError(f"noise_by_held_out_blocks: {N} points do not split into held-out runs and a rest")
    floor = np.broadcast_to(np.asarray(floor, dtype=float), (J,))
    noise, error = np.zeros(J), np.zeros(J)
    for j in range(J):
        single = _output_copy(kernel, j) if J > 1 else kernel
        with torch.no_grad():
            K = gram_by_blocks(single, X[fit], 0.0)[0].numpy()
            K_vf = single.forward(X[val], X[fit])[0].numpy()
        lam, U = np.linalg.eigh(K)
        del K
        lam = np.maximum(lam, 0.0)
        W, Uy, yv = K_vf @ U, U.T @ Y[j, fit], Y[j, val]
        del U, K_vf

        def mse(t):
            return float(np.mean((W @ (Uy / (lam + math.exp(t))) - yv) ** 2))

        upper = max(float(np.mean(Y[j] ** 2)), floor[j] * (1 + 1e-9))
        noise[j], best = _least_noise(lambda grid: [mse(t) for t in grid], mse, max(floor[j], 1e-12 * upper), upper, points=161, xatol=1e-4)
        error[j] = best / max(float(np.var(yv)), 1e-300)
    return noise, error


@dataclass
class _Search:
    """One hyperparameter search's end point: the kernel's raw hyperparameters (by name, leading
    axis J), the noise variances [J], −log p / N per output on its subset, scipy's results (one per
    L-BFGS search, in order) and the objective's evaluations."""

    raw: dict[str, torch.Tensor]
    noise_var: np.ndarray
    nll: np.ndarray
    results: list
    evaluations: int


def _output_groups(J: int, per_output: bool) -> list[list[int]]:
    """The outputs each L-BFGS search covers: one each (``per_output``, J > 1), else all together."""
    return [[j] for j in range(J)] if per_output and J > 1 else [list(range(J))]


def _search(kernel: Kernel, X: torch.Tensor, Y: torch.Tensor, start_raw: dict, raw_noise: torch.Tensor, floor: torch.Tensor,
            groups: list[list[int]], max_iterations: int, shown, say, label: str, start: float) -> _Search:
    """L-BFGS from ``start_raw`` (kernel) and ``raw_noise`` on ``(X [M, D], Y [J, M])``, one search per
    group of outputs (:func:`_output_groups`); ``kernel`` is left holding ``start_raw``, detached."""
    J = Y.shape[0]
    raw = {name: t.clone() for name, t in start_raw.items()}
    raw_noise_out, nll = raw_noise.clone(), np.zeros(J)
    results, evaluations = [], 0
    kernel.load_parameters(start_raw)
    for group in groups:
        part = _output_copy(kernel, group[0]) if len(groups) > 1 else kernel
        sl = slice(group[0], group[-1] + 1)
        objective = _Objective(part, X, Y[sl], raw_noise[sl], floor[sl])
        result = _lbfgs(objective, max_iterations, shown, say, label + (f"output {group[0] + 1}: " if len(groups) > 1 else ""), start)
        for name, t in zip(objective.names, objective.unpack(result.x)[:-1]):
            raw[name][sl] = t.detach()
        raw_noise_out[sl] = objective.unpack(result.x)[-1].detach()
        nll[sl] = objective.last
        results.append(result)
        evaluations += objective.evaluations
    return _Search(raw, (torch.exp(raw_noise_out) + floor).numpy(), nll, results, evaluations)


def _select(kernel: Kernel, found: list[_Search], X: torch.Tensor, Y: torch.Tensor, selection: np.ndarray, floor: torch.Tensor,
            select_noise: bool) -> tuple[dict | None, np.ndarray]:
    """Per output, the search whose kernel has the highest marginal likelihood on the selection set
    (:func:`select_candidates`); ``(picked, chosen [J])``, ``picked`` None (and search 0 chosen)
    without a selection set."""
    if not len(selection):
        return None, np.zeros(Y.shape[0], dtype=int)
    candidates = []
    for search in found:
        kernel.load_parameters(search.raw)
        candidates.append(copy.deepcopy(kernel.detach_()))
    picked = select_candidates(candidates, [f.noise_var for f in found], X[selection], Y[:, selection].numpy(), floor.numpy(), select_noise)
    return picked, picked["chosen"]


def _adopt(kernel: Kernel, found: list[_Search], chosen: np.ndarray, picked: dict | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Load into ``kernel`` (detached) each output's hyperparameters from its chosen search; returns
    ``(noise_var, search_noise_var, nll)`` [J] each: the noise chosen on the selection set (the
    search's own without one), the search's noise and its −log p / N."""
    J = len(chosen)
    raw = {name: torch.stack([found[chosen[j]].raw[name][j] for j in range(J)]) for name in found[0].raw}
    kernel.load_parameters(raw)
    kernel.detach_()
    search_noise = np.array([found[chosen[j]].noise_var[j] for j in range(J)])
    noise_var = search_noise if picked is None else np.array([picked["noise_var"][chosen[j], j] for j in range(J)])
    nll = np.array([found[chosen[j]].nll[j] for j in range(J)])
    return noise_var, search_noise, nll


def fit_hyperparameters(
    kernel: Kernel,
    X,
    Y,
    noise_var_init,
    options: TrainingOptions = TrainingOptions(),
    progress: Callable[[str], None] | None = None,
) -> tuple[Kernel, np.ndarray, dict]:
    """Maximize the log marginal likelihood over ``kernel``'s hyperparameters and the noise.

    ``options.candidates`` searches from the same start (``kernel``'s hyperparameters and
    ``noise_var_init``), each on its own random subset; then, per output, the candidate of
    highest marginal likelihood on the selection set, its noise chosen there by marginal
    likelihood (:class:`TrainingOptions`, :func:`select_candidates`). With ``options.per_output``
    (default) each output's GP has its own L-BFGS search (the outputs are independent: a joint
    search over all of them shares one line search and one curvature memory between unrelated
    problems, and stops when the slowest has used the iterations); otherwise one search over the
    sum of their −log-likelihoods.

    Steps: draw the subsets and the selection set (:func:`_draws`), search on each subset
    (:func:`_search`), choose per output (:func:`_select`), load the choice (:func:`_adopt`).

    Returns ``(kernel, noise_var [J], info)``; the kernel is updated in place (detached).
    ``info`` holds the iterations (the most of any search, and per search), evaluations, final
    −log-likelihood per point per output of the chosen search, the selection (candidate chosen
    per output, the selection set's size and log-likelihoods, the noise before and after) and time.
    """
    X = torch.as_tensor(np.asarray(X), dtype=DTYPE)
    Y = torch.as_tensor(np.asarray(Y), dtype=DTYPE)
    N, J = X.shape[0], Y.shape[0]
    subsets, selection = _draws(N, options)
    floor = options.noise_floor * (Y * Y).mean(-1)
    raw_noise = torch.log((torch.as_tensor(np.asarray(noise_var_init, dtype=float)) - floor).clamp_min(1e-300))
    say = progress or (lambda msg: None)
    start = time.perf_counter()
    groups = _output_groups(J, options.per_output)
    shown = bar(options.max_iterations * len(groups) * len(subsets), "marginal-likelihood search", None if options.verbose else False, unit="iter")
    say(f"  marginal-likelihood search on {len(subsets)} subset(s) of {len(subsets[0])} of {N} points, "
        f"{sum(t.numel() for t in kernel.named_parameters().values()) + J} hyperparameters, "
        f"{'one search per output' if len(groups) > 1 else 'one search'}"
        + (f"; selection on {len(selection)} other points" if len(selection) else ""))
    start_raw = {name: t.detach().clone() for name, t in kernel.named_parameters().items()}
    with shown:
        found = [_search(kernel, X[idx], Y[:, idx], start_raw, raw_noise, floor, groups, options.max_iterations, shown, say,
                         f"subset {c + 1}: " if len(subsets) > 1 else "", start)
                 for c, idx in enumerate(subsets)]
    picked, chosen = _select(kernel, found, X, Y, selection, floor, options.select_noise)
    noise_var, search_noise, nll = _adopt(kernel, found, chosen, picked)
    held_out = None
    if options.noise_rule == "blocks":
        likelihood_noise = noise_var
        noise_var, held_out = noise_by_held_out_blocks(kernel, X, Y.numpy(), floor.numpy())
        say(f"  noise from held-out runs of the data: {np.array2string(noise_var / likelihood_noise, precision=2)} × the likelihood's")
    results = [r for search in found for r in search.results]
    iterations = [int(r.nit) for r in results]
    evaluations = sum(search.evaluations for search in found)
    info = {
        "iterations": max(iterations),
        "iterations_per_search": iterations,
        "evaluations": int(evaluations),
        "subset_size": int(len(subsets[0])),
        "candidates": len(subsets),
        "selection_size": int(len(selection)),
        "chosen_candidate": [int(c) for c in chosen],
        "selection_lml_per_point": None if picked is None else picked["lml_per_point"].tolist(),
        "search_noise_var": search_noise.tolist(),
        **({} if held_out is None else {"likelihood_noise_var": likelihood_noise.tolist(), "held_out_nmse": held_out.tolist()}),
        "nll_per_point": [float(v) for v in nll],
        "message": "; ".join(sorted({str(r.message) for r in results})),
        "converged": all(bool(r.success) for r in results),
        "final_objective": float(nll.sum()),
        "seconds": time.perf_counter() - start,
    }
    say(f"  done: {iterations} iterations, {evaluations} evaluations, {info['seconds']:.1f} s ({info['message']})"
        + (f"; chosen subset per output {[c + 1 for c in chosen]}" if picked is not None else ""))
    return kernel, noise_var, info


#: Above this size of the batched ``J × N × N`` Gram matrix [bytes], a posterior computes α one
#: output at a time: the memory of one output's Gram matrix and factor, and of the kernel's
#: intermediate products for that output, instead of ``J``'s (at N = 10,000 and 7 joints about
#: 2.5 GB instead of 17). That output's Gram matrix is built a block of rows at a time
#: (:data:`GRAM_BLOCK_BYTES`): at N = 20,000 the kernel's intermediates for a whole output would reach
#: 18.6 GB for GIP; blocked, the solve holds the Gram matrix and its factor (6.4 GB).
BATCHED_SOLVE_BYTES = 2**32
#: The most bytes of one block of the kernel's intermediates while a Gram matrix is built by blocks
#: of rows (the kernel's forward pass on ``rows × N`` pairs holds a few such arrays).
GRAM_BLOCK_BYTES = 2**28


def gram_by_blocks(kernel: Kernel, X: torch.Tensor, noise_var: float) -> torch.Tensor:
    """``K(X, X) + σ² I`` [1, N, N] of a one-output ``kernel``, built a block of rows at a time (the
    kernel's intermediates never hold more than about :data:`GRAM_BLOCK_BYTES` per array)."""
    N = X.shape[0]
    rows = max(1, GRAM_BLOCK_BYTES // (8 * N))
    K = torch.empty(1, N, N, dtype=DTYPE)
    with torch.no_grad():
        for start in range(0, N, rows):
            K[:, start : start + rows] = kernel.forward(X[start : start + rows], X)
    K.diagonal(dim1=-2, dim2=-1).add_(float(noise_var))
    return K


class GPPosterior:
    """The exact posterior of ``J`` independent GPs on all training points, cached for prediction.

    Parameters
    ----------
    kernel : Kernel
        With its hyperparameters fixed.
    X : array [N, D]; Y : array [J, N]; noise_var : array [J]
    alpha : array [J, N], optional
        A stored ``(K + σ²I)⁻¹ y`` (for instance from a model file); computed when omitted.
    keep_factor : bool
        Keep the Cholesky factor used to compute α (J·N² floats: 1.4 GB at N = 5000, J = 7) for
        variances; by default it is dropped and :meth:`factor` recomputes it on demand.
    """

    def __init__(self, kernel: Kernel, X, Y, noise_var, alpha=None, keep_factor: bool = False):
        self.kernel = kernel.detach_()
        self.X = np.ascontiguousarray(X, dtype=float)
        self.Y = np.ascontiguousarray(Y, dtype=float)
        self.noise_var = np.asarray(noise_var, dtype=float)
        J, N = self.Y.shape
        if self.X.shape[0] != N or self.noise_var.shape != (J,) or kernel.num_outputs != J:
            raise ValueError(f"inconsistent sizes: X {self.X.shape}, Y {self.Y.shape}, noise {self.noise_var.shape}, kernel J={kernel.num_outputs}")
        self._L = None
        self.jitter = np.zeros(J)
        if alpha is None:
            if keep_factor or J * N * N * 8 <= BATCHED_SOLVE_BYTES:
                L = self.factor()
                Yt = torch.from_numpy(self.Y)
                alpha = torch.cholesky_solve(Yt[:, :, None], L)[:, :, 0].numpy()
                if not keep_factor:
                    self._L = None
            else:
                alpha = self._solve_by_output()
        self.alpha = np.ascontiguousarray(alpha, dtype=float)
        if self.alpha.shape != (J, N):
            raise ValueError(f"alpha has shape {self.alpha.shape}, expected {(J, N)}")
        self._Xt = torch.from_numpy(self.X)
        self._alpha_t = torch.from_numpy(self.alpha)

    @property
    def num_outputs(self) -> int:
        return self.Y.shape[0]

    def _solve_by_output(self) -> np.ndarray:
        """``α = (K + σ²I)⁻¹ y`` one output at a time (one output's ``N × N`` matrices in memory, not
        ``J``'s); the jitter per output as :meth:`factor` adds it."""
        Xt = torch.from_numpy(self.X)
        alpha = np.empty_like(self.Y)
        with torch.no_grad():
            for j in range(self.num_outputs):
                K = gram_by_blocks(_output_copy(self.kernel, j), Xt, self.noise_var[j])
                L, jitter = cholesky_with_jitter(K, what=f"K + σ²I of output {j + 1}")
                del K
                alpha[j] = torch.cholesky_solve(torch.from_numpy(self.Y[j])[None, :, None], L)[0, :, 0].numpy()
                self.jitter[j] = float(jitter[0])
                del L
        return alpha

    def factor(self) -> torch.Tensor:
        """The Cholesky factor of ``K + σ²I`` ``[J, N, N]`` (computed once, O(N³), then cached)."""
        if self._L is None:
            Xt = torch.from_numpy(self.X)
            with torch.no_grad():
                K = self.kernel.forward(Xt, Xt) + torch.from_numpy(self.noise_var)[:, None, None] * torch.eye(self.X.shape[0], dtype=DTYPE)
                self._L, jitter = cholesky_with_jitter(K)
            self.jitter = jitter.numpy()
        return self._L

    def mean(self, Xq) -> np.ndarray:
        """Posterior mean ``[M, J]`` at query inputs ``Xq [M, D]``."""
        with torch.no_grad():
            Ks = self.kernel.forward(torch.as_tensor(np.asarray(Xq, dtype=float)), self._Xt)  # [J, M, N]
            return torch.einsum("jmn,jn->mj", Ks, self._alpha_t).numpy()

    def _mean_and_whitened(self, Xq_t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Posterior mean ``[M, J]`` and ``V = L⁻¹ K(X, Xq)`` ``[J, N, M]`` (factors on first use)."""
        L = self.factor()
        Ks = self.kernel.forward(Xq_t, self._Xt)  # [J, M, N]
        mean = torch.einsum("jmn,jn->mj", Ks, self._alpha_t)
        return mean, torch.linalg.solve_triangular(L, Ks.transpose(1, 2), upper=False)

    def mean_and_variance(self, Xq, include_noise: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean and variance of ``f`` (``+ σ²`` with ``include_noise``), each ``[M, J]``.

        The first call factors ``K + σ²I`` (O(N³)); the factor is cached.
        """
        Xq_t = torch.as_tensor(np.asarray(Xq, dtype=float))
        with torch.no_grad():
            mean, V = self._mean_and_whitened(Xq_t)
            var = (self.kernel.diag(Xq_t) - (V * V).sum(1)).clamp_min(0.0)  # [J, M]
            if include_noise:
                var = var + torch.from_numpy(self.noise_var)[:, None]
        return mean.numpy(), var.T.numpy()

    def mean_and_covariance(self, Xq) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean ``[M, J]`` and joint covariance of ``f`` at the query points ``[J, M, M]``."""
        Xq_t = torch.as_tensor(np.asarray(Xq, dtype=float))
        with torch.no_grad():
            mean, V = self._mean_and_whitened(Xq_t)
            cov = self.kernel.forward(Xq_t, Xq_t) - V.transpose(1, 2) @ V
        return mean.numpy(), cov.numpy()

    def log_marginal_likelihood(self) -> np.ndarray:
        """``log p(y_j | X)`` on all training points, per output ``[J]``."""
        with torch.no_grad():
            nll = negative_log_marginal_likelihood(self.kernel, self._Xt, torch.from_numpy(self.Y), torch.from_numpy(self.noise_var))
        return -nll.numpy()


#: The noise variance a search starts from, relative to each output's mean square (σ²₀ = 1e-3 · mean(y²)).
INITIAL_NOISE = 1e-3


def train_posterior(kernel: Kernel, X, Y, options: TrainingOptions = TrainingOptions(),
                    progress: Callable[[str], None] | None = None) -> tuple[GPPosterior, dict]:
    """The training recipe: ``kernel``'s hyperparameters and the noise by marginal likelihood
    (:func:`fit_hyperparameters` from ``kernel``'s hyperparameters and σ²₀ = :data:`INITIAL_NOISE` ·
    mean(y²) per output), then the exact posterior on all N points.

    Parameters
    ----------
    kernel : Kernel
        With its initial hyperparameters; updated in place (detached).
    X : array [N, D]; Y : array [J, N]
    options : TrainingOptions
    progress : callable, optional
        Receives status lines.

    Returns ``(posterior, info)`` (:func:`fit_hyperparameters`' ``info``).
    """
    X, Y = np.asarray(X, dtype=float), np.asarray(Y, dtype=float)
    kernel, noise_var, info = fit_hyperparameters(kernel, X, Y, INITIAL_NOISE * np.mean(Y**2, axis=1), options, progress=progress)
    return GPPosterior(kernel, X, Y, noise_var), info
