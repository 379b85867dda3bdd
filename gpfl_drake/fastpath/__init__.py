"""Exact structured evaluators of a GP posterior mean for the 1 kHz control loop (numpy, no pydrake).

The controllers query the posterior mean at points that share structure:

- GP-FL-DCE needs ``f̂`` at ``(q, 0, 0)``, ``(q, 0, 1_j)`` and ``(q, q̇, 0)``: all share ``q``.
  The SE kernel factors over the input groups, ``k = λ E_q E_q̇ E_q̈``, so ``E_q`` is computed once
  per step and the ``q̇ = 0``, ``q̈ ∈ {0, 1_j}`` factors are constants of the training set.
- The GIP posterior mean is affine in ``q̈`` and its velocity part is a quadratic form, so ĝ, M̂
  and n̂ come from one pass over the training points.
- The LIP posterior mean (:class:`LIPEvaluator`) is exactly ``M̂(q) q̈ + n̂(q, q̇)``: GP-FL-DCE's
  torque is the mean at the commanded acceleration, one pass (:mod:`gpfl_drake.fastpath._lipkernel`).

Nothing here is approximate: results equal the plain kernel evaluation to round-off. Training
inputs are centred, scaled and combined with α once, at construction. A step is one or two
compiled passes over the training points (numba, private modules of this package, generated for
the joint count or joint types so that they vectorise), each over two fixed chunks summed in a
fixed order: on the calling thread (``threads=1``, the default) or on two of numba's threads
(``threads=2``; :mod:`gpfl_drake.fastpath.threads` says when that pays). The results are the same
bits either way.

Each call allocates its own (small) output arrays, so an evaluator holds no per-call state and may
be used from several threads at once (for ``threads=2`` with numba's ``omp`` or ``tbb`` threading
layer, the default where either is installed; its ``workqueue`` fallback refuses concurrent
parallel calls).

The passes are generated for numba and use llvmlite for a few LLVM attributes and options
(:mod:`gpfl_drake.fastpath._codegen`); pyproject.toml caps both at the versions tested
(:data:`TESTED`). Where compiling fails all the same (another numba or llvmlite, say),
:func:`make_fast_evaluator` warns (:class:`FastPathWarning`, naming the cause) and returns the plain
evaluator: the same posterior mean, slower.
"""

from __future__ import annotations

import copy
import warnings
from contextlib import contextmanager

import numpy as np
import torch

from gpfl_drake.fastpath._codegen import CHUNKS, check_threads
from gpfl_drake.fastpath._gipkernel import compiled_pass
from gpfl_drake.fastpath._lipkernel import lip_torque
from gpfl_drake.fastpath._sekernel import compiled_passes, foldable
from gpfl_drake.dynamics import DynamicsComponents, StepEvaluator, estimate_components
from gpfl_drake.lip import LIPKernel
from gpfl_drake.kernels import (Linear, PrismaticFactor, Quadratic, RevoluteFactor, SquaredExponential, ViscousFriction,
                                acceleration_dims, gip_terms, velocity_dims)


#: Byte alignment of the training constants: a 512-bit vector load that straddles two cache lines
#: costs more (measured: SE passes ~5 % slower with the constants 8 bytes off a 64-byte boundary).
ALIGNMENT = 64


#: The numba and llvmlite versions the compiled passes are tested with (pyproject.toml's bounds).
TESTED = "numba 0.61 to 0.68 with llvmlite 0.44 to 0.50"


class CompileError(RuntimeError):
    """The compiled passes of an evaluator could not be built or run (numba or llvmlite failed);
    ``__cause__`` is the original exception."""


class FastPathWarning(RuntimeWarning):
    """The compiled fast path is unavailable and the plain (slower) evaluation is used instead."""


@contextmanager
def _compiling(what: str):
    """Raise any failure inside the block (building or first calling ``what``'s compiled passes) as
    :class:`CompileError`, chained to its cause."""
    try:
        yield
    except Exception as exc:
        raise CompileError(f"{what}: {type(exc).__name__}: {exc}") from exc


def _versions() -> str:
    """The installed numba and llvmlite, as the fallback warning names them."""
    from importlib import metadata

    found = []
    for name in ("numba", "llvmlite"):
        try:
            found.append(f"{name} {metadata.version(name)}")
        except metadata.PackageNotFoundError:
            found.append(f"no {name}")
    return ", ".join(found)


def _contiguous(x) -> np.ndarray:
    """``x`` as a C-contiguous float64 array (itself where it is one): every call of a compiled pass
    then has the one signature it was compiled for."""
    return np.ascontiguousarray(x, dtype=np.float64)


def _aligned(array) -> np.ndarray:
    """A C-contiguous float64 copy of ``array`` whose data start on an :data:`ALIGNMENT`-byte boundary
    (numpy guarantees 16; its rows are aligned too where a row's bytes are a multiple of it)."""
    array = np.asarray(array, dtype=np.float64)
    step = ALIGNMENT // 8
    buffer = np.empty(array.size + step)
    start = (-(buffer.ctypes.data // 8)) % step
    out = buffer[start : start + array.size].reshape(array.shape)
    out[...] = array
    return out


class PlainEvaluator(StepEvaluator):
    """Fallback for kernels without a structured path: the plain batched evaluation of ``model``."""

    def __init__(self, model):
        self._model = model

    def inverse_dynamics(self, q, v, vdot):
        return self._model.predict(q, v, vdot)

    def components(self, q, v):
        return estimate_components(self._model.predict, q, v)

    threads = 1  # the plain path is torch's batched evaluation, on torch's threads

    def with_threads(self, threads: int) -> "PlainEvaluator":
        """This evaluator (the plain path has no passes of its own to split)."""
        check_threads(threads)
        return self


class SEEvaluator(StepEvaluator):
    """Posterior mean of SE GPs over ``x = (q, q̇, q̈)``, factored by input group.

    ``f_i(x) = Σ_n λ_i α_in exp(−½ Σ_d (x_d − X_nd)² / ℓ_id²)``. With ``u = x − μ`` and
    ``U = X − μ`` (μ the training mean) the exponent is ``C_in − ½ Σ_d W_di u_d² + Σ_d W_di u_d U_nd``,
    ``W = 1/ℓ²``, with the training constant ``C_in = −½ Σ_d W_di U_nd²`` (:mod:`gpfl_drake.fastpath._sekernel`).
    GP-FL-DCE shares the position factor across its n + 2 queries; the ``q̇ = 0`` and
    ``q̈ ∈ {0, 1_j}`` factors are training-set constants folded into one weight tensor ``H``, so ĝ, M̂
    and n̂ come from two exponent rows per output and one weighted pass. M̂ uses ``expm1`` of the
    exact exponent change, not a difference of two posterior means. GP-FL-DCE's torque
    (:meth:`components_torque`) has a pass of its own, with M̂'s weights combined with the
    acceleration per training point.
    """

    def __init__(self, kernel: SquaredExponential, X: np.ndarray, alpha: np.ndarray, n: int, threads: int = 1):
        threads = check_threads(threads)
        if kernel.dims != list(range(3 * n)):
            raise ValueError("SEEvaluator needs an SE kernel over all 3n inputs")
        ell = kernel.value("lengthscale").numpy()  # [J, 3n]
        lam = kernel.value("variance").numpy()  # [J]
        J, N = alpha.shape
        self.n, self.J = n, J
        self.mu = X.mean(axis=0)
        U = X - self.mu
        self.W = (1.0 / ell**2).T  # [3n, J]
        self.WT = np.ascontiguousarray(self.W.T)  # [J, 3n]
        self.UT = np.ascontiguousarray(U.T)  # [3n, N]
        half_sq = -0.5 * U**2  # [N, 3n]
        C_fl = (half_sq @ self.W).T  # [J, N]
        Wq, Wv = self.W[:n], self.W[n : 2 * n]
        C_dce = np.stack([(half_sq[:, :n] @ Wq).T, (half_sq[:, n : 2 * n] @ Wv).T])  # [2, J, N]
        lam_alpha = lam[:, None] * alpha  # [J, N]
        # Constant factors at q̇ = 0 and q̈ ∈ {0, 1_j} (exact, from the definition).
        Wa = self.W[2 * n :].T  # [J, n]
        Vq, Aq = X[:, n : 2 * n], X[:, 2 * n :]
        log_v0 = -0.5 * np.einsum("nd,jd->jn", Vq**2, Wv.T)  # [J, N]
        log_a0 = -0.5 * np.einsum("nd,jd->jn", Aq**2, Wa)  # [J, N]
        P0 = lam_alpha * np.exp(log_v0 + log_a0)  # ĝ weights (with E_q)
        Pn = lam_alpha * np.exp(log_a0)  # n̂ weights (with E_q E_v)
        # f_i(q, 0, 1_j): the q̈ exponent changes by −½ W_a,ij (1 − 2 A_nj).
        # M̂ weights P0 (e^shift − 1) [J, n, N]: expm1 keeps the digits of a small shift; a large one
        # (short q̈ lengthscales) would overflow it, so there e^{log_a0 + shift} − e^{log_a0} (≤ 1
        # each: the exponent of the point (q̈ = 1_j) itself, and nothing cancels when e^shift > e).
        shift = -0.5 * Wa[:, :, None] * (1.0 - 2.0 * Aq.T[None, :, :])  # [J, n, N]
        with np.errstate(over="ignore", invalid="ignore"):
            small = P0[:, None, :] * np.expm1(np.minimum(shift, 1.0))
            large = (lam_alpha * np.exp(log_v0))[:, None, :] * (np.exp(log_a0[:, None, :] + shift) - np.exp(log_a0)[:, None, :])
        D = np.where(shift <= 1.0, small, large)
        H = np.concatenate([P0[:, None, :], D], axis=1)  # [J, n + 1, N]
        # Where no exponent can leave a safe range (_sekernel.foldable), e^C rides in the weights:
        # one array read and one addition fewer per output and training point.
        self.folded = foldable(C_fl, C_dce[0], C_dce[0] + C_dce[1])
        c = _aligned
        self.UT = c(self.UT)
        if self.folded:
            self._fl_constants = (self.UT, c(lam_alpha * np.exp(C_fl)))
            self._dce_constants = (self.UT, c(H * np.exp(C_dce[0])[:, None, :]), c(Pn * np.exp(C_dce[0] + C_dce[1])))
        else:
            self._fl_constants = (self.UT, c(C_fl), c(lam_alpha))
            self._dce_constants = (self.UT, c(C_dce), c(H), c(Pn))
        self._threads = threads
        with _compiling(f"the SE passes for {n} joints"):
            self._passes = compiled_passes(n, threads, self.folded)  # loads (or compiles) every variant now, not in a control step
            self.inverse_dynamics(np.zeros(n), np.zeros(n), np.zeros(n))  # and with the arguments' own types
            self.components(np.zeros(n), np.zeros(n))
            self.components_torque(np.zeros(n), np.zeros(n), np.zeros(n))

    threads = property(lambda self: self._threads, doc="Threads each pass runs on (1 or 2; the results do not depend on it).")

    def with_threads(self, threads: int) -> "SEEvaluator":
        """This evaluator on ``threads`` threads (1 or 2), sharing its training constants."""
        other = copy.copy(self)
        other._threads = check_threads(threads)
        other._passes = compiled_passes(self.n, other._threads, self.folded)
        return other

    def inverse_dynamics(self, q, v, vdot):
        out = np.empty((CHUNKS + 1, self.J))  # the chunks' sums and the result, per call
        # C-contiguous float64 arguments: one compiled signature
        self._passes[0](_contiguous(q), _contiguous(v), _contiguous(vdot), self.mu, self.WT, *self._fl_constants, out)
        return out[CHUNKS]

    def components(self, q, v):
        n = self.n
        out = np.empty((CHUNKS + 1, self.J, n + 2))  # the chunks' sums and the result
        self._passes[1](_contiguous(q), _contiguous(v), self.mu, self.WT, *self._dce_constants, out)
        acc = out[CHUNKS]
        return DynamicsComponents(M=acc[:, 1 : n + 1], n=acc[:, n + 1], g=acc[:, 0])

    def components_torque(self, q, v, vdot):
        """``components(q, v).torque(vdot)`` (GP-FL-DCE's torque) from a pass of its own: per output
        two running sums, ``Σ_k e^{e_q} (H_k · vdot)`` and n̂'s, instead of n + 2 (ĝ's weights are
        not read); the same terms, summed in another order (round-off)."""
        out = np.empty((CHUNKS + 1, self.J, 2))
        self._passes[2](_contiguous(q), _contiguous(v), _contiguous(vdot), self.mu, self.WT, *self._dce_constants, out)
        return out[CHUNKS, :, 0]


def _fast_gip_terms(kernel, n: int):
    """``(gip, friction)`` (:func:`~gpfl_drake.kernels.gip_terms`) where ``kernel`` is the paper's GIP
    for ``n`` joints, with or without ``+ ViscousFriction`` on the velocities: a :class:`Linear` with
    offset on q̈, a :class:`Quadratic` on q̇ and one position factor per joint, in joint order, of
    that joint's type. None for any other kernel (a GIP composed of other parts included)."""
    terms = gip_terms(kernel)
    if terms is None:
        return None
    gip, friction = terms
    factor_type = {"revolute": RevoluteFactor, "prismatic": PrismaticFactor}
    standard = (
        len(gip.joint_types) == n
        and type(gip.acc) is Linear and gip.acc.has_offset and gip.acc.dims == acceleration_dims(n)
        and type(gip.vel) is Quadratic and gip.vel.dims == velocity_dims(n)
        and len(gip.pos) == n
        and all(type(f) is factor_type[kind] and f.dim == i for i, (f, kind) in enumerate(zip(gip.pos, gip.joint_types)))
        and (friction is None or (type(friction) is ViscousFriction and friction.dims == velocity_dims(n)))
    )
    return terms if standard else None


class GIPEvaluator(StepEvaluator):
    """Posterior mean of GIP GPs, using its polynomial structure.

    ``f_i = Σ_n α_in [(σ0_i + Σ_j wa_ij q̈_j A_nj + (V_n·(w1_i∘q̇))(V_n·(w2_i∘q̇))) P_in(q) + V_n·(wf_i∘q̇)]``
    with ``P_in(q) = Π_j φ(q_j)ᵀ diag(W_ij) φ(Q_nj)``, so with ``R = α ∘ P``:
    ``ĝ = σ0 Σ_n R``, ``M̂ = wa ∘ (R A)``, ``n̂ = ĝ + Σ_n R (V w1 q̇)(V w2 q̇) + F q̇`` and
    ``f̂ = n̂ + M̂ q̈``: one pass over the training points serves ĝ, M̂, n̂ and f̂ alike. The pass is
    one compiled loop (:mod:`gpfl_drake.fastpath._gipkernel`) that builds the training points' features in
    registers and keeps no intermediate arrays; F is a constant (zero for ``kernel`` a GIP alone,
    ``wf`` the weights of its :class:`~gpfl_drake.kernels.ViscousFriction` for ``GIP + ViscousFriction``).
    Each call allocates its own small output, so one evaluator may serve several threads.
    """

    def __init__(self, kernel, X: np.ndarray, alpha: np.ndarray, n: int, threads: int = 1):
        threads = check_threads(threads)
        terms = _fast_gip_terms(kernel, n)
        if terms is None:
            raise ValueError(f"GIPEvaluator needs the paper's GIP for {n} joints, alone or + ViscousFriction on the velocities")
        kernel, friction = terms
        J, N = alpha.shape
        self.n, self.J = n, J
        Q, V, A = X[:, :n], X[:, n : 2 * n], X[:, 2 * n :]
        self.alpha = _aligned(alpha)
        self.AT = _aligned(A.T)
        self.VT = _aligned(V.T)
        self.sigma0 = kernel.acc.value("offset").numpy()  # [J]
        self.wa = kernel.acc.value("weights").numpy()  # [J, n]
        self.w1 = kernel.vel.value("w1").numpy()  # [J, n]
        self.w2 = kernel.vel.value("w2").numpy()
        S, Cc = np.zeros((n, N)), np.zeros((n, N))
        W = np.zeros((n, J, 6))
        kinds = []
        for j, factor in enumerate(kernel.pos):
            feats = factor.features(torch.from_numpy(Q[:, j])).numpy()  # the plain path's own features
            revolute = feats.shape[1] == 6
            kinds.append("revolute" if revolute else "prismatic")
            S[j] = feats[:, 0]  # sin q, or q
            if revolute:
                Cc[j] = feats[:, 1]  # cos q
            W[j, :, : feats.shape[1]] = factor.feature_weights().numpy()
        self.S, self.Cc, self.W = _aligned(S), _aligned(Cc), W
        self.kinds = tuple(kinds)
        if friction is not None:
            wf = friction.value("weights").numpy()  # [J, n]
            self.Fmat = np.ascontiguousarray(wf * (alpha @ V))  # [J, n]
        else:
            self.Fmat = np.zeros((J, n))
        self._no_acceleration = np.zeros(n)  # read only: the torque column of components() is n̂
        self._threads = threads
        with _compiling(f"the GIP pass for joints {''.join(kind[0] for kind in self.kinds)}"):
            self._pass = compiled_pass(self.kinds, threads)  # loads (or compiles) every variant now, not in a control step
            self.components(np.zeros(n), np.zeros(n))  # and with the arguments' own types

    threads = property(lambda self: self._threads, doc="Threads the pass runs on (1 or 2; the results do not depend on it).")

    def with_threads(self, threads: int) -> "GIPEvaluator":
        """This evaluator on ``threads`` threads (1 or 2), sharing its training constants."""
        other = copy.copy(self)
        other._threads = check_threads(threads)
        other._pass = compiled_pass(self.kinds, other._threads)
        return other

    def _run(self, q, v, a) -> np.ndarray:
        """``[M̂ | ĝ | n̂ | M̂ a + n̂]`` [J, n + 3] at ``(q, q̇)`` and the acceleration ``a`` (one pass)."""
        out = np.zeros((CHUNKS + 1, self.J, self.n + 3))  # per call: no state shared between calls
        self._pass(_contiguous(q), _contiguous(v), a, self.W, self.S, self.Cc, self.AT, self.VT, self.alpha, self.w1, self.w2,
                   self.sigma0, self.wa, self.Fmat, out)
        return out[CHUNKS]

    def components(self, q, v):
        n = self.n
        res = self._run(q, v, self._no_acceleration)
        return DynamicsComponents(M=res[:, :n], n=res[:, n + 1], g=res[:, n])

    def inverse_dynamics(self, q, v, vdot):
        """``M̂ vdot + n̂``, formed inside the compiled pass (the GIP posterior mean is affine in q̈)."""
        return self._run(q, v, _contiguous(vdot))[:, self.n + 2]

    components_torque = inverse_dynamics  # components(q, v).torque(vdot): the same sums


class LIPEvaluator(StepEvaluator):
    """Posterior mean of a LIP model (:mod:`gpfl_drake.lip_model`): one compiled pass over the training
    points per point (:mod:`gpfl_drake.fastpath._lipkernel`), friction a constant matrix times ``q̇``.

    The LIP mean is exactly ``M̂(q) q̈ + n̂(q, q̇)``, so GP-FL-DCE's torque ``M̂ a + n̂`` is the mean at
    ``(q, q̇, a)``: :meth:`components_torque` is one pass, as :meth:`inverse_dynamics`;
    :meth:`components` takes ``n + 2`` (eq. 8-10). One thread.
    """

    threads = 1

    def __init__(self, kernel, X: np.ndarray, alpha: np.ndarray):
        n = kernel.num_joints
        q = X[:, :n]
        self._prismatic = np.array([t == "prismatic" for t in kernel.joint_types])
        # the training points by joint ([n, N]): the pass's inner loops run over points
        self._S = np.ascontiguousarray(np.where(self._prismatic, q, np.sin(q)).T)
        self._C = np.ascontiguousarray(np.where(self._prismatic, 0.0, np.cos(q)).T)
        self._Qd = np.ascontiguousarray(X[:, n : 2 * n].T)
        self._Qdd = np.ascontiguousarray(X[:, 2 * n :].T)
        self._A = np.ascontiguousarray(np.asarray(alpha, dtype=float))
        sigma = {k: torch.exp(v).detach().numpy().copy() for k, v in kernel.named_parameters().items()}
        self._a, self._kpos, self._pot = sigma["kinetic_velocity"], sigma["kinetic_position"], sigma["potential"]
        # Σ_i α_ia Σ_d W_ad q̇*_d q̇_id = (W ⊙ αᵀ Q̇)_a · q̇*
        self._friction = sigma["friction"] * (self._A @ self._Qd.T) if "friction" in sigma else np.zeros((n, n))
        self.n = n
        try:
            self.inverse_dynamics(np.zeros(n), np.zeros(n), np.zeros(n))  # compiles now, not in a control step
        except Exception as exc:  # numba or llvmlite failing to compile
            raise CompileError(f"the LIP pass did not compile ({type(exc).__name__}: {exc})") from exc

    def with_threads(self, threads: int) -> "LIPEvaluator":
        """This evaluator (its pass runs on the calling thread); ``threads`` must be 1."""
        if check_threads(threads) != 1:
            raise ValueError("the LIP evaluator runs on one thread")
        return self

    def inverse_dynamics(self, q, v, vdot):
        out = self._friction @ v
        lip_torque(q, v, vdot, self._prismatic, self._S, self._C, self._Qd, self._Qdd, self._A, self._a, self._kpos, self._pot, out)
        return out

    def components_torque(self, q, v, vdot):
        return self.inverse_dynamics(q, v, vdot)

    def components(self, q, v):
        return estimate_components(lambda Q, V, A: np.stack([self.inverse_dynamics(*x) for x in zip(Q, V, A)]), q, v)


def make_fast_evaluator(posterior, num_joints: int, plain=None, threads: int = 1):
    """The structured evaluator of ``posterior`` (a :class:`~gpfl_drake.gp.GPPosterior` or a
    :class:`~gpfl_drake.lip_model.LIPPosterior` over ``x = (q, q̇, q̈)`` of ``num_joints`` joints):
    :class:`LIPEvaluator` for LIP (one thread), :class:`GIPEvaluator` for the paper's GIP (alone or
    ``+ ViscousFriction``), :class:`SEEvaluator` for an SE kernel over all inputs, else
    :class:`PlainEvaluator` over ``plain`` (an object with ``predict(q, v, vdot)``, the model's plain
    batched evaluation).

    Where the compiled passes fail to build (:class:`CompileError`: another numba or llvmlite than
    those tested, say), a :class:`FastPathWarning` names the cause and the result is the
    :class:`PlainEvaluator` over ``plain``; without ``plain`` the :class:`CompileError` is raised.

    ``threads``: 1 (default) runs each pass on the calling thread; 2 splits it over numba's
    threads (:mod:`gpfl_drake.fastpath.threads` says when that pays). The results are the same bits.
    """
    kernel, X, alpha, n = posterior.kernel, posterior.X, posterior.alpha, num_joints
    threads = check_threads(threads)
    try:
        if isinstance(kernel, LIPKernel):
            return LIPEvaluator(kernel, X, alpha).with_threads(threads)
        if _fast_gip_terms(kernel, n) is not None:
            return GIPEvaluator(kernel, X, alpha, n, threads)
        if isinstance(kernel, SquaredExponential) and kernel.dims == list(range(3 * n)):
            return SEEvaluator(kernel, X, alpha, n, threads)
    except CompileError as exc:
        if plain is None:
            raise
        warnings.warn(f"gpfl_drake: the compiled fast path is unavailable ({exc}; installed: {_versions()}; tested: {TESTED}); "
                      "using the plain evaluation, the same posterior mean, slower", FastPathWarning, stacklevel=2)
        return PlainEvaluator(plain)
    if plain is None:
        raise TypeError(f"no structured evaluator for a {type(kernel).__name__} kernel, and no plain evaluation given")
    return PlainEvaluator(plain)
