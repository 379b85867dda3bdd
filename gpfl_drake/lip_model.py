"""The LIP inverse-dynamics model: one GP over all joint torques with the LIP kernel, trained by
marginal likelihood, its components from the energies (no pydrake).

:class:`LIPPosterior` is the joint GP on ``N`` samples (its Gram matrix is ``nN × nN``, outputs
joint-major, a noise variance per joint); :func:`train_lip` (and :func:`gpfl_drake.gp_model.train_inverse_dynamics` with ``kernel="lip"``) fits the kernel's hyperparameters and
the noise by L-BFGS on the exact marginal likelihood of a random subset (as the SE and GIP models
are fitted) and forms the posterior on every sample; :class:`LIPInverseDynamics` is the fitted
model, an :class:`~gpfl_drake.dynamics.InverseDynamicsModel` with the model files of
:mod:`gpfl_drake.gp_model` (kernel name ``"lip"``).

The posterior mean of the torque is the Euler-Lagrange operator applied to the posterior mean of
the Lagrangian, which is quadratic in ``q̇`` (kinetic energy) plus a function of ``q``
(potential): ``τ̂ = M̂(q) q̈ + n̂(q, q̇)`` exactly, so eq. 8-10's ``ĝ, M̂, n̂`` decompose it without
error. The inertia matrix also follows from the posterior kinetic energy ``T̂(q, q̇) = ½ q̇ᵀ M̂ q̇``
(:meth:`LIPInverseDynamics.inertia_from_kinetic_energy`, symmetric by construction).
"""

from __future__ import annotations

import math
import time

import numpy as np
import torch
from scipy import optimize
from scipy.linalg import lapack

from gpfl_drake import npzfile
from gpfl_drake.dynamics import (
    IncompatibleModelError,
    check_compatible,
    FittedModel,
    model_inputs,
)
from gpfl_drake.fastpath import make_fast_evaluator
from gpfl_drake.gp import NotPositiveDefiniteError, TrainingOptions
from gpfl_drake.lip import DTYPE, LIPKernel
from gpfl_drake.model_file import header as model_header
from gpfl_drake.progress import bar

#: The largest Cholesky factor a posterior keeps for its covariance and likelihood [bytes]; a larger one
#: is made again when asked for, so that a model of many points holds only its weights.
KEEP_FACTOR_BYTES = 2**30

#: Pairs of points whose covariance blocks are built at once (bounds the kernel's intermediates:
#: about 3 KB per pair at 7 joints).
PAIRS_PER_BLOCK = 2**16


def _blocks(M: int, N: int):
    rows = max(1, PAIRS_PER_BLOCK // max(N, 1))
    for start in range(0, M, rows):
        yield slice(start, min(M, start + rows))


def _joint_major(K: torch.Tensor) -> torch.Tensor:
    """[N1, N2, n, n] → [n N1, n N2], rows and columns joint-major."""
    N1, N2, n, _ = K.shape
    return K.permute(2, 0, 3, 1).reshape(n * N1, n * N2)


def _check_inputs(X, n: int, what: str) -> torch.Tensor:
    X = torch.as_tensor(np.asarray(X, dtype=float), dtype=DTYPE)
    if X.ndim != 2 or X.shape[1] != 3 * n:
        raise ValueError(f"{what} must be [q, q̇, q̈] rows of {3 * n} columns, got shape {tuple(X.shape)}")
    return X


class LIPPosterior:
    """The LIP GP conditioned on ``(X, Y)``.

    Parameters
    ----------
    kernel : LIPKernel
    X : array_like [N, 3n]
        Inputs ``[q, q̇, q̈]``.
    Y : array_like [n, N]
        Torques, one row per joint.
    noise_var : array_like [n]
        Each joint's noise variance (> 0).
    alpha : array_like [n, N], optional
        The weights ``(K + Σ)⁻¹ y`` (a model file's); solved here when absent.
    """

    def __init__(self, kernel: LIPKernel, X, Y, noise_var, alpha=None, jitter: float = 0.0):
        n = kernel.num_joints
        self.kernel = kernel
        self.X = np.ascontiguousarray(np.asarray(X, dtype=float))
        self.Y = np.ascontiguousarray(np.asarray(Y, dtype=float))
        self.noise_var = np.asarray(noise_var, dtype=float).reshape(-1)
        if self.X.ndim != 2 or self.X.shape[1] != 3 * n or self.Y.shape != (n, self.X.shape[0]) or self.noise_var.shape != (n,):
            raise ValueError(f"LIPPosterior: X [N, {3 * n}], Y [{n}, N] and noise_var [{n}] expected, got "
                             f"{self.X.shape}, {self.Y.shape}, {self.noise_var.shape}")
        self.jitter = float(jitter)
        self._L = None
        if alpha is None:
            L = self.factor()
            solved, info = lapack.dpotrs(L.numpy(), self.Y.reshape(-1), lower=1)  # L is column-major: no copy
            if info != 0:
                raise np.linalg.LinAlgError(f"LIPPosterior: the solve with the factor of K + Σ failed (LAPACK info {info})")
            alpha = solved.reshape(n, -1)
            if L.numel() * 8 > KEEP_FACTOR_BYTES:
                self._L = None  # a large factor is made again when the covariance or the likelihood needs it
        self.alpha = np.ascontiguousarray(np.asarray(alpha, dtype=float))
        if self.alpha.shape != self.Y.shape:
            raise ValueError(f"LIPPosterior: alpha has shape {self.alpha.shape}, expected {self.Y.shape}")

    @property
    def num_joints(self) -> int:
        return self.kernel.num_joints

    def gram(self) -> torch.Tensor:
        """``K(X, X) + Σ`` [nN, nN] (joint-major), built a block of rows at a time."""
        X = torch.from_numpy(self.X)
        N, n = X.shape[0], self.num_joints
        K = torch.empty(n, N, n, N, dtype=DTYPE)
        with torch.no_grad():
            for rows in _blocks(N, N):
                K[:, rows] = self.kernel.torque_covariance(X[rows], X).permute(2, 0, 3, 1)
        K = K.reshape(n * N, n * N)
        K.diagonal().add_(torch.from_numpy(np.repeat(self.noise_var, N)))
        return K

    def factor(self) -> torch.Tensor:
        """The lower Cholesky factor of ``K + Σ`` (with the jitter it needed), kept when it is at most
        :data:`KEEP_FACTOR_BYTES`.

        Factored in place (LAPACK ``dpotrf`` on the Gram matrix's own memory), so that the largest
        array is the Gram matrix itself (``n N`` square: 9.8 GB at N = 5,000 for 7 joints). Where it
        is not numerically positive definite, the Gram matrix is built again with ``ε · mean(diag)``
        on its diagonal, ``ε`` growing ×10 from 1e-10 to 1e-4; beyond that
        :class:`~gpfl_drake.gp.NotPositiveDefiniteError`. The result is a column-major tensor.
        """
        if self._L is not None:
            return self._L
        extra, eps = 0.0, 1e-10
        while True:
            K = self.gram()
            if self.jitter + extra:
                K.diagonal().add_(self.jitter + extra)
            scale = float(K.diagonal().mean())
            factor, info = lapack.dpotrf(K.numpy().T, lower=1, clean=1, overwrite_a=1)  # the transpose is column-major
            if info < 0:
                raise np.linalg.LinAlgError(f"LIPPosterior: LAPACK dpotrf refused argument {-info}")
            if info == 0:
                break
            del K, factor
            if eps > 1e-4 * (1 + 1e-12):
                raise NotPositiveDefiniteError("the LIP Gram matrix K + Σ is not positive definite even with jitter 0.0001 × "
                                               "mean diagonal; the data may contain duplicate inputs with a noise variance near "
                                               "zero, or non-finite values")
            extra, eps = eps * scale, eps * 10.0
        self.jitter += extra
        L = torch.from_numpy(factor)
        if L.numel() * 8 <= KEEP_FACTOR_BYTES:
            self._L = L
        return L

    def mean(self, Xq) -> np.ndarray:
        """Posterior mean torque [M, n] at the rows of ``Xq`` [M, 3n]."""
        Xq = _check_inputs(Xq, self.num_joints, "Xq")
        X, alpha = torch.from_numpy(self.X), torch.from_numpy(self.alpha)
        out = torch.empty(Xq.shape[0], self.num_joints, dtype=DTYPE)
        with torch.no_grad():
            for rows in _blocks(Xq.shape[0], X.shape[0]):
                out[rows] = torch.einsum("miab,bi->ma", self.kernel.torque_covariance(Xq[rows], X), alpha)
        return out.numpy()

    def energies(self, Xq) -> tuple[np.ndarray, np.ndarray]:
        """Posterior means of the kinetic and the potential energy [M] each at the rows of ``Xq``
        (their ``q̈`` columns unused; the potential is defined up to a constant)."""
        Xq = _check_inputs(Xq, self.num_joints, "Xq")
        X, alpha = torch.from_numpy(self.X), torch.from_numpy(self.alpha)
        T = torch.empty(Xq.shape[0], dtype=DTYPE)
        U = torch.empty(Xq.shape[0], dtype=DTYPE)
        with torch.no_grad():
            for rows in _blocks(Xq.shape[0], X.shape[0]):
                cT, cU = self.kernel.energy_covariance(Xq[rows], X)
                T[rows] = torch.einsum("mib,bi->m", cT, alpha)
                U[rows] = torch.einsum("mib,bi->m", cU, alpha)
        return T.numpy(), U.numpy()

    def covariance(self, Xq) -> np.ndarray:
        """Posterior covariance of the torque [M, n, M, n] at the rows of ``Xq`` (O(M n² N²))."""
        Xq = _check_inputs(Xq, self.num_joints, "Xq")
        X = torch.from_numpy(self.X)
        M, n = Xq.shape[0], self.num_joints
        with torch.no_grad():
            C = _joint_major(self.kernel.torque_covariance(X, Xq))  # [nN, nM]
            W = torch.linalg.solve_triangular(self.factor(), C, upper=False)
            prior = _joint_major(self.kernel.torque_covariance(Xq, Xq))
            post = prior - W.T @ W
        return post.reshape(n, M, n, M).permute(1, 0, 3, 2).numpy()

    def log_marginal_likelihood(self) -> float:
        """``log p(y | X)`` of the joint GP at its hyperparameters and noise."""
        L = self.factor()
        y = torch.from_numpy(self.Y.reshape(-1))
        m = y.shape[0]
        return float(-0.5 * (y @ torch.from_numpy(self.alpha.reshape(-1))) - torch.log(L.diagonal()).sum() - 0.5 * m * math.log(2 * math.pi))


class _Objective:
    """The joint GP's ``−log p(y | X) / (nN)`` and its gradient over the raw hyperparameters and noise."""

    def __init__(self, kernel: LIPKernel, X: torch.Tensor, Y: torch.Tensor, raw_noise: torch.Tensor, floor: torch.Tensor):
        self.kernel, self.X, self.y, self.floor = kernel, X, Y.reshape(-1), floor
        self.N = X.shape[0]
        self.names = list(kernel.named_parameters())
        self.shapes = [kernel.named_parameters()[k].shape for k in self.names] + [raw_noise.shape]
        self.x0 = np.concatenate([kernel.named_parameters()[k].detach().numpy().ravel() for k in self.names] + [raw_noise.numpy()])
        self.last = None

    def unpack(self, x):
        out, i = [], 0
        for shape in self.shapes:
            size = int(np.prod(shape))
            out.append(torch.tensor(x[i : i + size].reshape(shape), dtype=DTYPE, requires_grad=True))
            i += size
        return out

    def __call__(self, x):
        tensors = self.unpack(x)
        self.kernel.raw = dict(zip(self.names, tensors[:-1]))  # the leaves themselves: the graph reaches them
        noise = torch.exp(tensors[-1]) + self.floor
        K = _joint_major(self.kernel.torque_covariance(self.X, self.X))
        K = K + torch.diag(noise.repeat_interleave(self.N))
        L, info = torch.linalg.cholesky_ex(K)
        if info.item() > 0:
            return 1e10, np.zeros_like(x)
        alpha = torch.cholesky_solve(self.y[:, None], L)[:, 0]
        m = self.y.shape[0]
        nll = 0.5 * (self.y @ alpha) + torch.log(L.diagonal()).sum() + 0.5 * m * math.log(2 * math.pi)
        loss = nll / m
        grads = torch.autograd.grad(loss, tensors)
        g = np.concatenate([gr.numpy().ravel() for gr in grads])
        if not (np.all(np.isfinite(g)) and math.isfinite(loss.item())):
            return 1e10, np.zeros_like(x)
        self.last = loss.item()
        return loss.item(), g


def _initial_scale(kernel: LIPKernel, X: torch.Tensor, Y: torch.Tensor) -> None:
    """Shift the kernel's scales so that its prior torque variance on ``X`` is the data's mean
    square, split evenly between the kinetic and the potential part."""
    with torch.no_grad():
        n = kernel.num_joints
        y2 = float((Y * Y).mean())
        K = kernel.torque_covariance(X, X)
        diag = torch.diagonal(torch.diagonal(K, dim1=0, dim2=1), dim1=0, dim2=1)  # [n, N] → per joint, per point
        total = float(diag.mean())
        if kernel.friction:
            total -= float((X[:, n : 2 * n] ** 2 @ torch.exp(kernel.raw["friction"]).T).mean())
        zero = kernel.torque_covariance(torch.cat([X[:, :n], torch.zeros_like(X[:, n:])], 1), torch.cat([X[:, :n], torch.zeros_like(X[:, n:])], 1))
        potential = float(torch.diagonal(torch.diagonal(zero, dim1=0, dim2=1), dim1=0, dim2=1).mean())
        kinetic = max(total - potential, 1e-300)
        raw = kernel.named_parameters()
        raw["kinetic_velocity"] = raw["kinetic_velocity"] + 0.5 * math.log(0.5 * y2 / kinetic)  # the kinetic part scales as a²
        raw["potential"] = raw["potential"] + math.log(0.5 * y2 / max(potential, 1e-300)) / n  # n factors of degree 1
        if kernel.friction:
            v2 = (X[:, n : 2 * n] ** 2).mean(0) + 1e-12
            raw["friction"] = torch.log(0.1 * torch.as_tensor(y2) / (n * v2)).expand(n, n).clone()
        kernel.load_parameters(raw)


#: LIP's default search: L-BFGS, 100 iterations, on a 200-point subset (a 1,400-square Gram matrix
#: for 7 joints), no selection step (docs/fidelity.md, LIP against GIP).
DEFAULT_OPTIONS = TrainingOptions(subset_size=200, max_iterations=100, selection_size=0)


def train_lip(X, Y, joint_types, options: TrainingOptions = DEFAULT_OPTIONS, friction: bool = True,
              progress=None) -> tuple[LIPPosterior, dict]:
    """Fit a LIP kernel and the noise by L-BFGS on the exact marginal likelihood of the joint GP on
    a random subset of ``options.subset_size`` points (drawn with ``options.seed``; the Gram matrix
    is ``n · subset_size`` square, with automatic derivatives through the kernel: 200 points for
    7 joints take minutes on two cores), for
    ``options.max_iterations`` iterations; each joint's noise variance is at least
    ``options.noise_floor`` times its torques' mean square. The posterior is formed on all points.

    Returns ``(posterior, info)``.
    """
    types = tuple(joint_types)
    n = len(types)
    X = _check_inputs(X, n, "X")
    Y = torch.as_tensor(np.asarray(Y, dtype=float), dtype=DTYPE)
    N = X.shape[0]
    if Y.shape != (n, N):
        raise ValueError(f"Y must be [{n}, {N}] (a row of torques per joint), got {tuple(Y.shape)}")
    if options.candidates != 1 or options.selection_size != 0:
        raise ValueError("LIP training is one search on one subset, without the selection step: give TrainingOptions("
                         f"candidates=1, selection_size=0) (got candidates={options.candidates}, selection_size={options.selection_size}); "
                         f"its subset's Gram matrix is {n} × subset_size square (subset_size=200 for 7 joints: 1,400)")
    if options.noise_rule != "likelihood":
        raise ValueError(f"LIP training sets its noise by the search's marginal likelihood; noise_rule={options.noise_rule!r} "
                         "is for the per-joint GPs (SE, GIP)")
    size = N if options.subset_size is None else min(options.subset_size, N)
    idx = np.sort(np.random.default_rng(options.seed).choice(N, size, replace=False)) if size < N else np.arange(N)
    Xs, Ys = X[idx], Y[:, idx]
    kernel = LIPKernel(types, friction=friction)
    _initial_scale(kernel, Xs, Ys)
    floor = options.noise_floor * (Ys * Ys).mean(1)
    raw_noise = torch.log(1e-3 * (Ys * Ys).mean(1))
    objective = _Objective(kernel, Xs, Ys, raw_noise, floor)
    say = progress or (lambda msg: None)
    start = time.perf_counter()
    say(f"  LIP marginal-likelihood search on {size} of {N} points ({n * size} torques), {objective.x0.size} hyperparameters")
    value0, _ = objective(objective.x0)
    if value0 >= 1e10:
        raise NotPositiveDefiniteError("the LIP kernel's initial hyperparameters give a covariance that is not positive definite; "
                                       "check the data for non-finite or duplicated inputs")
    shown = bar(options.max_iterations, "LIP marginal-likelihood search", None if options.verbose else False, unit="iter")
    iteration = [0]

    def callback(xk):
        iteration[0] += 1
        shown.update(1)
        shown.set_postfix_str(f"-log p(y)/nN {objective.last:.3f}")

    with shown:
        result = optimize.minimize(objective, objective.x0, jac=True, method="L-BFGS-B", callback=callback,
                                   options={"maxiter": options.max_iterations})
    objective(result.x)
    tensors = [t.detach() for t in objective.unpack(result.x)]
    kernel.load_parameters(dict(zip(objective.names, tensors[:-1])))
    kernel.detach_()
    noise_var = (torch.exp(tensors[-1]) + floor).numpy()
    search_seconds = time.perf_counter() - start
    posterior = LIPPosterior(kernel, X.numpy(), Y.numpy(), noise_var)
    info = {"iterations": int(result.nit), "evaluations": int(result.nfev), "subset_size": int(size),
            "nll_per_torque": float(objective.last), "message": str(result.message), "converged": bool(result.success),
            "search_seconds": search_seconds, "jitter": posterior.jitter, "seconds": time.perf_counter() - start}
    say(f"  done: {info['iterations']} iterations, {info['seconds']:.1f} s ({info['message']})")
    return posterior, info


class LIPInverseDynamics(FittedModel):
    """A fitted LIP model of ``τ = f(q, q̇, q̈)`` (an :class:`~gpfl_drake.dynamics.InverseDynamicsModel`).

    Attributes
    ----------
    posterior : LIPPosterior
    kernel_name : str
        ``"lip"``.
    joint_names, joint_types : tuple of str
    fingerprint : str
        ``gpfl_drake.plant.plant_fingerprint`` of the robot the data came from ("" if unknown).
    info : dict
        The training record (JSON-able).
    """

    kernel_name = "lip"

    def __init__(self, posterior: LIPPosterior, joint_names, joint_types, fingerprint: str = "", info=None):
        self.posterior = posterior
        self._identify(joint_names, joint_types, fingerprint, info)
        if posterior.num_joints != self.num_joints or tuple(posterior.kernel.joint_types) != self.joint_types:
            raise ValueError("the posterior's joints do not match the model's joint names and types")
        self._fast = None

    def predict(self, q, v, vdot, return_std: bool = False):
        """Posterior mean torque (and its std) at one point ``[n]`` or a batch ``[B, n]``."""
        X, single = self._inputs(q, v, vdot)
        mean = self.posterior.mean(X)
        if not return_std:
            return mean[0] if single else mean
        std = np.stack([np.sqrt(np.clip(np.diagonal(self.posterior.covariance(x[None])[0, :, 0, :]), 0, None)) for x in X])
        return (mean[0], std[0]) if single else (mean, std)

    def torque_std(self, q, v, vdot) -> np.ndarray:
        """Posterior std of ``f(q, q̇, q̈)`` at one point ``[n]``."""
        return self.predict(q, v, vdot, return_std=True)[1]

    def joint_covariance(self, Q, V, A) -> np.ndarray:
        """Posterior covariance of each joint's torque over the ``M`` points ``(Q, V, A)``, ``[n, M, M]``."""
        X, _ = self._inputs(Q, V, A)
        C = self.posterior.covariance(X)  # [M, n, M, n]
        return np.stack([C[:, a, :, a] for a in range(self.num_joints)])

    def prepare_uncertainty(self) -> None:
        """Factor ``K + Σ`` now, so that no later call pays for it."""
        self.posterior.factor()

    def evaluator(self):
        """The step evaluator for the control loop (:func:`~gpfl_drake.fastpath.make_fast_evaluator`:
        the compiled :class:`~gpfl_drake.fastpath.LIPEvaluator`, built once, on first call; the plain
        batched posterior, with a :class:`~gpfl_drake.fastpath.FastPathWarning`, where it does not
        compile). ``components`` takes its ``n + 2`` passes (eq. 8-10, exact for LIP: its mean is
        affine in q̈); ``components_torque`` one, the mean at the commanded acceleration."""
        if self._fast is None:
            self._fast = make_fast_evaluator(self.posterior, self.num_joints, plain=self)
        return self._fast

    def energies(self, q, v) -> tuple[np.ndarray, np.ndarray]:
        """Posterior kinetic and potential energy at ``(q, q̇)`` (one point: floats; a batch [B]: arrays).
        The potential is defined up to a constant."""
        zero = np.zeros_like(np.asarray(q, dtype=float))
        X, single = self._inputs(q, v, zero)
        T, U = self.posterior.energies(X)
        return (float(T[0]), float(U[0])) if single else (T, U)

    def inertia_from_kinetic_energy(self, q) -> np.ndarray:
        """``M̂(q)`` [n, n] (or [B, n, n] for ``q`` [B, n]) from the posterior kinetic energy:
        ``M̂_kk = 2 T̂(q, e_k)``, ``M̂_kl = T̂(q, e_k + e_l) − T̂(q, e_k) − T̂(q, e_l)`` (symmetric by construction)."""
        n = self.num_joints
        Q, single = model_inputs(q, np.zeros_like(np.asarray(q, dtype=float)), np.zeros_like(np.asarray(q, dtype=float)), n)
        Q = Q[:, :n]
        pairs = [(k, k) for k in range(n)] + [(k, l) for k in range(n) for l in range(k + 1, n)]
        V = np.zeros((len(pairs), n))
        for row, (k, l) in enumerate(pairs):
            V[row, k] = V[row, l] = 1.0
        B, P = Q.shape[0], len(pairs)
        T, _ = self.energies(np.repeat(Q, P, axis=0), np.tile(V, (B, 1)))
        T = T.reshape(B, P)
        M = np.zeros((B, n, n))
        for row, (k, _) in enumerate(pairs[:n]):
            M[:, k, k] = 2 * T[:, row]
        for row, (k, l) in enumerate(pairs[n:], start=n):
            M[:, k, l] = M[:, l, k] = T[:, row] - T[:, k] - T[:, l]
        return M[0] if single else M

    # -- files ---------------------------------------------------------------------------------
    def save(self, path):
        """Write an npz model file (:mod:`gpfl_drake.model_file`, kernel name ``"lip"``)."""
        header = model_header("lip", self.posterior.kernel.spec(), self.joint_names, self.joint_types, self.fingerprint, self.info)
        p = self.posterior
        arrays = {f"param:{k}": v.detach().numpy() for k, v in p.kernel.named_parameters().items()}
        return npzfile.write(path, header, dict(X=p.X, Y=p.Y, alpha=p.alpha, noise_var=p.noise_var, jitter=np.array([p.jitter]), **arrays))

    @classmethod
    def from_file(cls, path, header: dict, arrays: dict, error) -> "LIPInverseDynamics":
        """The model of a read LIP model file (``header`` and ``arrays`` checked for shape by the reader);
        ``error`` is raised for an inconsistent one."""
        n = len(header["joint_names"])
        try:
            kernel = LIPKernel.from_spec(header["kernel_spec"])
            if list(kernel.joint_types) != list(header["joint_types"]):
                raise error(f"{path}: the kernel's joint types {list(kernel.joint_types)} differ from the header's {header['joint_types']}")
            params = {k[len("param:") :]: v for k, v in arrays.items() if k.startswith("param:")}
            missing = sorted(set(kernel.named_parameters()) - set(params))
            unknown = sorted(set(params) - set(kernel.named_parameters()))
            if missing or unknown:
                raise error(f"{path}: LIP hyperparameters missing {missing} or unknown {unknown}")
            kernel.load_parameters(params)
            jitter = arrays.get("jitter", np.zeros(1))
            if jitter.shape != (1,) or not (jitter[0] >= 0):
                raise error(f"{path}: the stored jitter {jitter} is not one non-negative value")
            posterior = LIPPosterior(kernel, arrays["X"], arrays["Y"], arrays["noise_var"], alpha=arrays["alpha"], jitter=float(jitter[0]))
        except (ValueError, KeyError, TypeError) as exc:
            if isinstance(exc, error):
                raise
            raise error(f"{path}: inconsistent LIP model file ({type(exc).__name__}: {exc})") from exc
        if posterior.X.shape[1] != 3 * n:
            raise error(f"{path}: inputs X of shape {posterior.X.shape} do not fit {n} joints")
        _check_reproduces_targets(posterior, path, error)
        return cls(posterior, header["joint_names"], header["joint_types"], header.get("fingerprint", ""), header.get("info"))


#: Training points at which a loaded LIP model's weights are checked against its targets, and the tolerance.
CHECK_POINTS, CHECK_RTOL = 32, 1e-10


def _check_reproduces_targets(posterior: LIPPosterior, path, error) -> None:
    """Refuse a posterior whose α does not solve ``(K + Σ + jitter) α = y`` at a sample of its own
    training points (a doctored or mismatched α, X or Y does not pass)."""
    X, Y, alpha = posterior.X, posterior.Y, posterior.alpha
    n, N = Y.shape
    idx = np.sort(np.random.default_rng(0).choice(N, min(N, CHECK_POINTS), replace=False))
    Xq, Xt, a = torch.from_numpy(X[idx]), torch.from_numpy(X), torch.from_numpy(alpha)
    Ka = torch.zeros(len(idx), n, dtype=DTYPE)
    scale = torch.from_numpy(np.abs(Y[:, idx]).T.copy())
    with torch.no_grad():
        for cols in _blocks(N, len(idx)):
            C = posterior.kernel.torque_covariance(Xq, Xt[cols])  # [M, B, n, n]
            if not torch.all(torch.isfinite(C)):
                raise error(f"{path}: the stored hyperparameters give non-finite covariances (values out of range)")
            Ka += torch.einsum("miab,bi->ma", C, a[:, cols])
            scale += torch.einsum("miab,bi->ma", C.abs(), a[:, cols].abs())
    diag = torch.from_numpy(((posterior.noise_var[:, None] + posterior.jitter) * alpha[:, idx]).T.copy())
    residual = (Ka + diag - torch.from_numpy(Y[:, idx].T.copy())).abs()
    bad = ~(residual <= CHECK_RTOL * scale)
    if bool(bad.any()):
        m, j = (int(x[0]) for x in torch.nonzero(bad, as_tuple=True))
        raise error(f"{path}: the stored posterior does not reproduce its own training targets (joint {j + 1}, training point "
                    f"{int(idx[m])}: |K α + σ² α − y| = {float(residual[m, j]):.3g} against a tolerance of "
                    f"{float(CHECK_RTOL * scale[m, j]):.3g}); α, X or Y was altered or belongs to another model")


def check_model_compatible(model: LIPInverseDynamics, joint_names, expected_fingerprint, path, error) -> None:
    try:
        check_compatible(model, joint_names, expected_fingerprint, require_fingerprint=expected_fingerprint is not None)
    except IncompatibleModelError as exc:
        raise error(f"{path}: {exc}") from None
