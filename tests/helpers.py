"""Helpers shared by the gpfl_drake tests: sizes, random inputs, controller ports, small trained
models, an independent numpy GP posterior and bad-file makers. Fixtures live in conftest.py."""

from __future__ import annotations

import json
from contextlib import contextmanager

import numpy as np
import pytest
import torch
from scipy.linalg import cho_solve, solve_triangular

from gpfl_drake.dynamics import InverseDynamicsModel
from gpfl_drake.plant import NOMINAL_Q0, joint_limits, make_controller_plant

#: Joints of the project's iiwa14 plant, from the plant itself.
N = make_controller_plant().num_positions()
#: Viscous damping of every joint in the iiwa14 model file [N·m·s/rad].
DAMPING = 0.5


@contextmanager
def one_thread():
    """Pin torch (and BLAS via threadpoolctl, if present) to one thread inside the block.

    The GP tests factor many small (≤ 1000²) matrices; on a 2-core machine that is also running
    other work, multi-threaded LAPACK calls spin against each other and run 30-60× slower.
    One thread is also the fastest setting on an idle machine for these sizes.
    """
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover
        threadpool_limits = None
    limiter = threadpool_limits(limits=1) if threadpool_limits is not None else None
    try:
        yield
    finally:
        if limiter is not None:
            limiter.restore_original_limits()
        torch.set_num_threads(previous)


def assert_rel_close(a, b, rtol=1e-9, what=""):
    """Norm-relative comparison ||a − b|| <= rtol · max(1, ||b||)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape, f"{what}: shape {a.shape} != {b.shape}"
    err = np.linalg.norm(a - b)
    assert err <= rtol * max(1.0, np.linalg.norm(b)), f"{what}: ||a-b|| = {err:.3e}, ||b|| = {np.linalg.norm(b):.3e}"


def randomize(kernel, seed: int, scale: float):
    """Give every hyperparameter a random value (raw ~ N(0, scale), seeded), distinct per output."""
    rng = np.random.default_rng(seed)
    kernel.load_parameters({name: torch.as_tensor(rng.normal(0.0, scale, tuple(t.shape))) for name, t in kernel.named_parameters().items()})
    return kernel


# -- controller inputs ------------------------------------------------------------------------------
def random_inputs(plant, rng):
    """``(q, v, r, ṙ, r̈)`` anywhere in 80 % of the joint range (for Drake's exact model)."""
    lo, hi = joint_limits(plant)
    q = rng.uniform(0.8 * lo, 0.8 * hi)
    v = rng.standard_normal(N)
    r = q + 0.05 * rng.standard_normal(N)
    rd = rng.standard_normal(N)
    rdd = 5.0 * rng.standard_normal(N)
    return q, v, r, rd, rdd


def inputs_near_data(rng):
    """``(q, v, r, ṙ, r̈)`` near the nominal configuration, where the GP models of
    :func:`train_models` have data (their PD runs stay within ±0.3 rad of it)."""
    q = NOMINAL_Q0 + rng.uniform(-0.3, 0.3, N)
    v = rng.normal(0, 0.5, N)
    r = q + rng.normal(0, 0.02, N)
    rd = v + rng.normal(0, 0.1, N)
    rdd = rng.normal(0, 3, N)
    return q, v, r, rd, rdd


def fix_inputs(system, context, q, v, r, rd, rdd):
    """Fix a controller's three input ports, by name."""
    system.GetInputPort("estimated_state").FixValue(context, np.concatenate([q, v]))
    system.GetInputPort("desired_state").FixValue(context, np.concatenate([r, rd]))
    system.GetInputPort("desired_acceleration").FixValue(context, rdd)


def controller_torque(system, q, v, r, rd, rdd):
    """The ``generalized_force`` output of a controller at fixed inputs (fresh context)."""
    context = system.CreateDefaultContext()
    fix_inputs(system, context, q, v, r, rd, rdd)
    return system.GetOutputPort("generalized_force").Eval(context)


# -- results without a simulation -------------------------------------------------------------------
def made_up_result(controller, kernel=None, error=0.01, duration=1.5, dt=0.01, torque=2.0):
    """A :class:`~gpfl_drake.experiments.TrackingResult` without a simulation: the arm at rest at
    ``NOMINAL_Q0 − error`` (error [rad], a scalar or [n]) under a constant torque, tracking ``r = NOMINAL_Q0``."""
    from gpfl_drake.experiments import TrackingResult
    from gpfl_drake.plant import joint_names

    t = np.arange(round(duration / dt) + 1) * dt
    r = np.tile(NOMINAL_Q0, (t.size, 1))
    zeros = np.zeros_like(r)
    return TrackingResult(controller=controller, kernel=kernel, t=t, q=r - error, v=zeros, r=r, rd=zeros, rdd=zeros,
                          tau=np.full_like(r, torque), joint_names=joint_names(make_controller_plant()), wall_time=0.5)


# -- small trained models ---------------------------------------------------------------------------
#: The narrow data protocol (±0.3 rad peak, 0.2 rad clear of the limits) the small fixtures are sized on.
NARROW = {"amplitude": 0.3, "limit_margin": 0.2}


def train_models():
    """SE and GIP models of the iiwa from 10 s of PD data (1000 samples; 300 for hyperparameters)."""
    from gpfl_drake.collection import CollectionConfig, collect_dataset
    from gpfl_drake.gp import TrainingOptions
    from gpfl_drake.gp_model import train_inverse_dynamics

    data = collect_dataset(CollectionConfig(duration=10.0, seed=5, **NARROW), progress=False)
    options = TrainingOptions(subset_size=300, max_iterations=60, seed=0, verbose=False)
    return {k: train_inverse_dynamics(data, k, options=options) for k in ("se", "gip")}


def collect_tiny_dataset():
    """1 s of PD data on the iiwa (100 samples)."""
    from gpfl_drake.collection import CollectionConfig, collect_dataset

    return collect_dataset(CollectionConfig(duration=1.0, seed=1, **NARROW), progress=False)


def train_tiny_model(data):
    """A barely trained GIP model (40 points, 3 iterations): for argument checks, not accuracy."""
    from gpfl_drake.gp import TrainingOptions
    from gpfl_drake.gp_model import train_inverse_dynamics

    return train_inverse_dynamics(data, "gip", options=TrainingOptions(subset_size=40, max_iterations=3, verbose=False))


class PlainPath(InverseDynamicsModel):
    """The same GP model evaluated only through the plain kernel path (no structured evaluator)."""

    def __init__(self, model):
        self._m = model
        self.joint_names, self.num_joints, self.fingerprint = model.joint_names, model.num_joints, model.fingerprint

    def inverse_dynamics(self, q, v, vdot):
        return self._m.predict(q, v, vdot)

    def components(self, q, v):
        return self._m.components_plain(q, v)


# -- an independent posterior -----------------------------------------------------------------------
class NumpyPosterior:
    """A fitted model's GP posterior written out with numpy and scipy, independent of gpfl_drake.gp.

    Per joint j: ``K = k_j(X, X) + σ_j² I``, ``L = chol(K)``, ``W = L⁻¹ k_j(X, X*)`` and
    ``cov(f_j(X*)) = k_j(X*, X*) − Wᵀ W``; the mean is ``k_j(X*, X) K⁻¹ y_j``. Only the kernel values
    come from gpfl_drake (its kernels are checked against naive loops in test_kernels).
    """

    def __init__(self, model):
        post = model.posterior
        self.kernel, self.X = post.kernel, post.X
        with torch.no_grad():
            K = post.kernel.forward(torch.from_numpy(post.X), torch.from_numpy(post.X)).numpy()
        K = K + post.noise_var[:, None, None] * np.eye(post.X.shape[0])
        self.L = np.stack([np.linalg.cholesky(Kj) for Kj in K])  # fails, rather than adds jitter, if K is not PD
        self.alpha = np.stack([cho_solve((Lj, True), yj) for Lj, yj in zip(self.L, post.Y)])

    def _k(self, A, B):
        with torch.no_grad():
            return self.kernel.forward(torch.as_tensor(A, dtype=torch.float64), torch.as_tensor(B, dtype=torch.float64)).numpy()

    def mean(self, Xq) -> np.ndarray:
        """Posterior mean ``[M, J]``."""
        return np.einsum("jmn,jn->mj", self._k(Xq, self.X), self.alpha)

    def covariance(self, Xq) -> np.ndarray:
        """Joint posterior covariance of ``f`` at the rows of ``Xq`` ``[J, M, M]``."""
        Kqx, Kqq = self._k(Xq, self.X), self._k(Xq, Xq)
        W = np.stack([solve_triangular(Lj, Kj.T, lower=True) for Lj, Kj in zip(self.L, Kqx)])  # [J, N, M]
        return Kqq - np.einsum("jnm,jnk->jmk", W, W)

    def point_std(self, q, v, vdot) -> np.ndarray:
        """Posterior std of ``f(q, q̇, q̈)`` at one point ``[n]``."""
        cov = self.covariance(np.concatenate([q, v, vdot])[None])
        return np.sqrt(np.maximum(cov[:, 0, 0], 0.0))

    def dce_std(self, q, v, a) -> np.ndarray:
        """Posterior std of GP-FL-DCE's torque ``M̂ a + n̂`` (paper eq. 8-10, 12) ``[n]``.

        ``M̂ a + n̂ = Σ_j a_j (f(q, 0, 1_j) − f(q, 0, 0)) + f(q, q̇, 0) = wᵀ f`` over the ``n + 2``
        queries ``(q, 0, 0), (q, 0, 1_1), …, (q, 0, 1_n), (q, q̇, 0)`` with ``w = (−Σ a, a, 1)``;
        its variance is ``wᵀ Σ w`` with ``Σ`` their joint covariance.
        """
        n = len(q)
        zero = np.zeros(n)
        queries = [np.concatenate([q, zero, zero])]
        queries += [np.concatenate([q, zero, np.eye(n)[j]]) for j in range(n)]
        queries += [np.concatenate([q, v, zero])]
        w = np.concatenate([[-np.sum(a)], a, [1.0]])
        cov = self.covariance(np.array(queries))
        return np.sqrt(np.maximum(np.einsum("m,jmk,k->j", w, cov, w), 0.0))


# -- bad files (for the model and data-set loaders) -------------------------------------------------
def truncated(raw: bytes, path):
    path.write_bytes(raw[: len(raw) // 2])


def corrupted(raw: bytes, path):
    b = bytearray(raw)
    mid = len(b) // 2
    b[mid : mid + 16] = bytes(x ^ 0xA5 for x in b[mid : mid + 16])
    path.write_bytes(bytes(b))


def text_file(raw: bytes, path):
    path.write_text("q,v,vdot,tau\n0.1,0.2,0.3,0.4\n")


def empty_file(raw: bytes, path):
    path.write_bytes(b"")


def rewrite_header(raw: bytes, path, **changes):
    """Write ``raw`` (an npz file's bytes) to ``path`` with its JSON header updated by ``changes``."""
    src = path.with_name("src.npz")
    src.write_bytes(raw)
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    header = json.loads(str(arrays["header"]))
    header.update(changes)
    arrays["header"] = np.array(json.dumps(header))
    with open(path, "wb") as f:
        np.savez(f, **arrays)


def newer_version(raw, path):
    rewrite_header(raw, path, format_version=999)


def other_format(raw, path):
    rewrite_header(raw, path, format="somebody.else")


BAD_FILES = [truncated, corrupted, text_file, empty_file, newer_version, other_format]


def load_bad_file(good, make_bad, tmp_path, load, error) -> tuple:
    """Write ``make_bad``'s version of the file ``good``, load it with ``load``, which must raise
    ``error``; return the bad file's path and the error's message."""
    bad = tmp_path / "bad.npz"
    make_bad(good.read_bytes(), bad)
    with pytest.raises(error) as err:
        load(bad)
    return bad, str(err.value)


def npz_arrays(path) -> dict:
    """Every array of an npz file (header included), loaded without pickle."""
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


# -- figures ------------------------------------------------------------------------------------------
def assert_png(path, width_in: float | None = None, height_in: float | None = None, dpi: int = 110, colours: int = 3):
    """``path`` is a PNG (of ``width_in × height_in`` inches at ``dpi`` where given, else at least
    4 × 3 inches) with at least ``colours`` distinct colours: drawn on, not a blank canvas."""
    import matplotlib.image

    image = matplotlib.image.imread(path)
    height, width = image.shape[:2]
    if width_in is None:
        assert width >= 4 * dpi and height >= 3 * dpi, (path, width, height)
    else:
        assert (width, height) == (round(width_in * dpi), round(height_in * dpi)), (path, width, height)
    distinct = np.unique(image.reshape(-1, image.shape[-1])[::7], axis=0).shape[0]
    assert distinct >= colours, (path, distinct)
