"""GP inverse-dynamics models: one GP per joint torque on ``x = (q, q̇, q̈)`` (no pydrake).

:func:`train_inverse_dynamics` fits SE or GIP models by marginal likelihood;
:class:`GPInverseDynamics` is the fitted model (an :class:`~gpfl_drake.dynamics.InverseDynamicsModel`
with a posterior and training data: :class:`~gpfl_drake.dynamics.ProbabilisticInverseDynamicsModel`,
:class:`~gpfl_drake.dynamics.LearnedInverseDynamicsModel`) with safe model files (npz,
``allow_pickle=False``: loading never executes code).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

from gpfl_drake import npzfile
from gpfl_drake.data import InverseDynamicsDataset
from gpfl_drake.dynamics import (
    DynamicsComponents,
    IncompatibleModelError,
    LearnedInverseDynamicsModel,
    ProbabilisticInverseDynamicsModel,
    check_compatible,
    check_vector,
    estimate_components,
    FittedModel,
)
from gpfl_drake.fastpath import make_fast_evaluator
from gpfl_drake.gp import GPPosterior, TrainingOptions, train_posterior
from gpfl_drake.kernels import GIP, Kernel, SquaredExponential, ViscousFriction, gip_terms, kernel_from_spec, upgrade_spec, velocity_dims
from gpfl_drake.lip_model import DEFAULT_OPTIONS as LIP_OPTIONS
from gpfl_drake.lip_model import LIPInverseDynamics, check_model_compatible, train_lip
from gpfl_drake.model_file import FORMAT, FORMAT_VERSION, INPUT_ORDER, ModelFileError  # noqa: F401  (re-exported)
from gpfl_drake.model_file import header as model_header
from gpfl_drake.validation import boolean

KERNELS = ("se", "gip")
#: Kernels a model file may hold: the per-joint GPs' and LIP (one GP over all joints,
#: :class:`gpfl_drake.lip_model.LIPInverseDynamics`).
FILE_KERNELS = (*KERNELS, "lip")


def make_kernel(name: str, joint_types, X: np.ndarray, Y: np.ndarray, friction: bool = True) -> Kernel:
    """A kernel for ``len(joint_types)`` joints with hyperparameters initialized from the data.

    ``"se"``: lengthscale ``ℓ_d = std(x_d) √D / 2`` (so the typical exponent is O(1), not O(D)),
    variance ``mean(y²)``. ``"gip"``: :class:`~gpfl_drake.kernels.GIP` with weights scaled so each
    term of ``k(x, x)`` is of the order of ``mean(y²)``, position factors ≈ 1; with ``friction``,
    ``+`` :class:`~gpfl_drake.kernels.ViscousFriction` at a tenth of that scale.
    """
    n = len(joint_types)
    J = Y.shape[0]
    X = np.asarray(X, dtype=float)
    if X.shape[1] != 3 * n:
        raise ValueError(f"GP inputs must be [q, v, vdot] with {3 * n} columns, got {X.shape[1]}")
    y2 = np.mean(Y**2, axis=1)  # [J]
    if name == "se":
        std = np.std(X, axis=0)
        std = np.where(std > 0, std, 1.0)
        ell = np.tile(std * np.sqrt(X.shape[1]) / 2.0, (J, 1))
        return SquaredExponential(range(3 * n), J, lengthscale=ell, variance=y2)
    if name == "gip":
        a2 = np.mean(X[:, 2 * n :] ** 2, axis=0) + 1e-12
        v2 = np.mean(X[:, n : 2 * n] ** 2, axis=0) + 1e-12
        s = y2[:, None] / 3.0
        k = GIP(joint_types, J)  # each part's raw (log) hyperparameters set from numpy's logs
        k.acc.load_parameters({"weights": np.log(s / (n * a2)), "offset": np.log(y2 / 3.0)})
        k.vel.load_parameters({"w1": np.log(np.sqrt(s) / (n * v2)), "w2": np.log(np.sqrt(s) / (n * v2))})
        for kind, factor in zip(joint_types, k.pos):
            ka = 2 if kind == "revolute" else 1
            factor.load_parameters({"a": np.log(np.full((J, ka + 1), 0.4 if ka == 2 else 0.5)),
                                    "b": np.log(np.full((J, ka), 0.45)), "d": np.log(np.full((J, ka), 0.45))})
        if not friction:
            return k
        damping = ViscousFriction(velocity_dims(n), J)
        damping.load_parameters({"weights": np.log(0.1 * y2[:, None] / (n * v2))})
        return k + damping
    raise ValueError(f"unknown kernel {name!r}; choose one of {KERNELS}")


#: Points of a model file's training set at which :meth:`GPInverseDynamics.load` checks the stored
#: posterior against the stored targets, and the relative tolerance of that check.
CHECK_POINTS, CHECK_RTOL = 64, 1e-10
#: The most joints a model file may declare: its outputs, and a third of its input columns.
MAX_JOINTS = 256
#: Entries of the kernel blocks (outputs × points × points) that the load-time check evaluates at once.
_CHECK_BLOCK_ENTRIES = 2**20


def _check_kernel_spec(spec, n: int, cap: int, path) -> None:
    """Refuse a kernel spec that is malformed or could make the loader build a kernel of more than
    ``cap`` bytes for ``n`` outputs: at most ``4n + 64`` parts, every ``dims`` a list of distinct
    input columns ``0 … 3n − 1``, every ``dim`` one such column, every ``joint_types`` one per joint.

    The bound counts, per output, ``D(D + 1)/2 + 8`` hyperparameters for pairwise products on ``D``
    inputs, ``2D + 8`` for any other part on ``D`` inputs (SE, linear, quadratic; a position factor
    counts as ``D = 1``) and ``11n + 8`` more for a GIP part, whose default parts are built from its
    joint types (a type :func:`~gpfl_drake.kernels.kernel_from_spec` does not know is refused there,
    before anything is allocated).
    """
    columns, limit = 3 * n, 4 * n + 64
    stack, parts, per_output = [spec], 0, 0
    if not isinstance(spec, dict):
        raise ModelFileError(f"{path}: kernel_spec must be a JSON object, got {type(spec).__name__}")
    while stack:
        node = stack.pop()
        if isinstance(node, list):
            stack.extend(node)
            continue
        if not isinstance(node, dict):
            continue
        parts += 1
        if parts > limit:
            raise ModelFileError(f"{path}: kernel_spec has more than {limit} parts for {n} joints")
        kind = node.get("type")
        width = 0
        if "dims" in node:
            dims = node["dims"]
            if not (isinstance(dims, list) and all(type(d) is int and 0 <= d < columns for d in dims) and len(set(dims)) == len(dims)):
                shown = repr(dims) if len(repr(dims)) <= 200 else repr(dims)[:200] + "…"
                raise ModelFileError(f"{path}: kernel_spec part {kind!r}: dims must be distinct input columns 0..{columns - 1} "
                                     f"of the {n} joints, got {shown}")
            width = len(dims)
        if "dim" in node:
            if not (type(node["dim"]) is int and 0 <= node["dim"] < columns):
                raise ModelFileError(f"{path}: kernel_spec part {kind!r}: dim must be an input column 0..{columns - 1}, got {node['dim']!r}")
            width = max(width, 1)
        if "joint_types" in node and not (isinstance(node["joint_types"], list) and len(node["joint_types"]) == n):
            shown = repr(node["joint_types"])[:200]
            raise ModelFileError(f"{path}: kernel_spec part {kind!r}: joint_types must list the {n} joints' types, got {shown}")
        per_output += (width * (width + 1) // 2 if kind == "QuadraticProducts" else 2 * width) + 8 + (11 * n + 8 if kind == "GIP" else 0)
        stack.extend(v for v in node.values() if isinstance(v, (dict, list)))
    if 8 * n * per_output > cap:
        raise ModelFileError(f"{path}: kernel_spec describes a kernel whose hyperparameters for {n} outputs may take "
                             f"{8 * n * per_output / 2**20:.1f} MiB, more than the cap of {cap / 2**20:.1f} MiB")


def _check_declared(path):
    """``check`` for :func:`gpfl_drake.npzfile.read`: refuse a model file by its header and its arrays'
    declared shapes and dtypes, before any array is read (nothing is sized by the file before this)."""

    def check(header: dict, declared: dict) -> None:
        if header.get("kernel_name") not in FILE_KERNELS:
            raise ModelFileError(f"{path}: unknown kernel name {header.get('kernel_name')!r}; this version knows {FILE_KERNELS}")
        fingerprint, info = header.get("fingerprint", ""), header.get("info")
        if not isinstance(fingerprint, str):
            raise ModelFileError(f"{path}: fingerprint must be a string (gpfl_drake.plant.plant_fingerprint), got {repr(fingerprint)[:200]}")
        if info is not None and not isinstance(info, dict):
            raise ModelFileError(f"{path}: info must be a JSON object (the training record), got {repr(info)[:200]}")
        names, types = header.get("joint_names"), header.get("joint_types")
        if not (isinstance(names, list) and all(isinstance(x, str) for x in names) and len(set(names)) == len(names)):
            raise ModelFileError(f"{path}: joint_names must be a list of distinct strings, got {repr(names)[:200]}")
        n = len(names)
        if not 1 <= n <= MAX_JOINTS:
            raise ModelFileError(f"{path}: the model declares {n} joints; a gpfl_drake model has 1 to {MAX_JOINTS}")
        if not (isinstance(types, list) and len(types) == n and all(x in ("revolute", "prismatic") for x in types)):
            raise ModelFileError(f"{path}: joint_types must list 'revolute'/'prismatic' for each of the {n} joints, got {repr(types)[:200]}")
        missing = [k for k in ("X", "Y", "alpha", "noise_var") if k not in declared]
        if missing:
            raise ModelFileError(f"{path}: inconsistent model file: it has no array {missing[0]!r}")
        not_float64 = {k: str(dtype) for k, (_, dtype) in declared.items() if dtype != np.float64}
        if not_float64:
            raise ModelFileError(f"{path}: arrays {list(not_float64)} are not real float64 numbers (dtypes {not_float64})")
        shape = {k: v[0] for k, v in declared.items()}
        if len(shape["X"]) != 2 or shape["X"][1] != 3 * n:
            raise ModelFileError(f"{path}: inputs X of shape {shape['X']} do not fit {n} joints (3 inputs per joint)")
        N = shape["X"][0]
        lip = header["kernel_name"] == "lip"
        expected = {"Y": (n, N), "alpha": (n, N), "noise_var": (n,), "jitter": (1,) if lip else (n,)}
        for k, want in expected.items():
            if k in shape and shape[k] != want:
                raise ModelFileError(f"{path}: inconsistent model file: {k} has shape {shape[k]}, expected {want} "
                                     f"for {n} joints (one output each) and {N} training points")
        if N < 1:
            raise ModelFileError(f"{path}: inconsistent model file: it holds no training points (X has shape {shape['X']})")
        if lip:
            pairs = n * (n + 1) // 2
            want = {"param:kinetic_velocity": (pairs,), "param:kinetic_position": (pairs, 3), "param:potential": (n, 3),
                    "param:friction": (n, n)}
            for k, got in shape.items():
                if k.startswith("param:") and want.get(k) != got:
                    raise ModelFileError(f"{path}: inconsistent model file: LIP hyperparameter {k[len('param:'):]!r} has shape "
                                         f"{got}, expected {want.get(k, 'none (not a LIP hyperparameter)')} for {n} joints")
            spec = header.get("kernel_spec")
            if not (isinstance(spec, dict) and spec.get("type") == "LIP" and spec.get("joint_types") == types
                    and isinstance(spec.get("friction"), bool)):
                raise ModelFileError(f"{path}: kernel name 'lip' needs a LIP kernel_spec with the header's joint types and a "
                                     f"friction flag, got {repr(spec)[:200]}")
            return
        for k, got in shape.items():
            if k.startswith("param:") and (len(got) < 1 or got[0] != n):
                raise ModelFileError(f"{path}: inconsistent model file: hyperparameter {k[len('param:'):]!r} has shape {got}; "
                                     f"its first dimension must be the {n} outputs")
        _check_kernel_spec(header.get("kernel_spec"), n, npzfile.max_bytes(), path)

    return check


def _check_reproduces_targets(posterior: GPPosterior, path) -> None:
    """Refuse a posterior whose α does not solve ``(K + σ²I + jitter) α = y`` at a sample of its own
    training points: ``|K α + (σ² + jitter) α − y| ≤ CHECK_RTOL (Σ_n |α_n k_n| + |y|)`` per point and
    output (round-off reaches about 1e-16 of that bound; a doctored or mismatched α, X or Y does not pass).
    Hyperparameters that make ``K`` non-finite are refused too. ``K`` is evaluated a block of
    training points at a time, so the check's memory does not grow with the training set."""
    X, Y, alpha = posterior.X, posterior.Y, posterior.alpha
    jitter = np.asarray(posterior.jitter, dtype=float)
    if jitter.shape != posterior.noise_var.shape or not np.all((jitter >= 0) & np.isfinite(jitter)):
        raise ModelFileError(f"{path}: the stored jitter {jitter} is not a non-negative value per output")
    J, N = Y.shape
    idx = np.sort(np.random.default_rng(0).choice(N, min(N, CHECK_POINTS), replace=False))
    block = max(1, min(N, _CHECK_BLOCK_ENTRIES // (J * max(len(idx), X.shape[1] + 2))))
    Ka = np.zeros((J, len(idx)))
    scale = np.abs(Y[:, idx])
    Xq = torch.from_numpy(X[idx])
    with torch.no_grad(), np.errstate(over="ignore", invalid="ignore"):
        for start in range(0, N, block):
            K = posterior.kernel.forward(Xq, torch.from_numpy(X[start : start + block])).numpy()  # [J, M, block]
            if not np.all(np.isfinite(K)):
                raise ModelFileError(f"{path}: the stored hyperparameters give non-finite predictions (values out of range)")
            a = alpha[:, start : start + block]
            Ka += np.einsum("jmn,jn->jm", K, a)
            scale += np.einsum("jmn,jn->jm", np.abs(K), np.abs(a))
        residual = np.abs(Ka + (posterior.noise_var + jitter)[:, None] * alpha[:, idx] - Y[:, idx])
        bad = ~(residual <= CHECK_RTOL * scale) | ~np.isfinite(Ka)
    if np.any(bad):
        j, m = (int(x[0]) for x in np.nonzero(bad))
        raise ModelFileError(f"{path}: the stored posterior does not reproduce its own training targets (output {j + 1}, "
                             f"training point {int(idx[m])}: |K α + σ² α − y| = {residual[j, m]:.3g} against a tolerance of "
                             f"{CHECK_RTOL * scale[j, m]:.3g}); α, X or Y was altered or belongs to another model")


class GPInverseDynamics(FittedModel, LearnedInverseDynamicsModel, ProbabilisticInverseDynamicsModel):
    """A fitted GP model of ``τ = f(q, q̇, q̈)``, one GP per joint.

    Attributes
    ----------
    posterior : GPPosterior
    kernel_name : str
        ``"se"`` or ``"gip"``.
    joint_names, joint_types : tuple of str
        Of the robot the data came from; inputs are ordered ``(q, v, vdot)``.
    fingerprint : str
        ``gpfl_drake.plant.plant_fingerprint`` of that robot ("" if unknown).
    info : dict
        Training record (JSON-able).
    """

    def __init__(self, posterior: GPPosterior, kernel_name: str, joint_names, joint_types, fingerprint: str = "", info=None):
        self.posterior = posterior
        self.kernel_name = kernel_name
        self._identify(joint_names, joint_types, fingerprint, info)
        if posterior.X.shape[1] != 3 * self.num_joints or posterior.num_outputs != self.num_joints:
            raise ValueError("posterior sizes do not match the number of joints")
        self._fast = None

    # -- prediction ------------------------------------------------------------------------------
    def predict(self, q, v, vdot, return_std: bool = False):
        """Posterior mean torque (and std of f) at one point ``[n]`` or a batch ``[B, n]``.

        Plain batched evaluation through the kernel (the reference the fast path is tested on).
        """
        X, single = self._inputs(q, v, vdot)
        if return_std:
            mean, var = self.posterior.mean_and_variance(X)
            std = np.sqrt(var)
            return (mean[0], std[0]) if single else (mean, std)
        mean = self.posterior.mean(X)
        return mean[0] if single else mean

    def torque_std(self, q, v, vdot) -> np.ndarray:
        """Posterior std of ``f(q, q̇, q̈)`` at one point ``[n]`` (the GP-FL torque's uncertainty).

        O(N²) per call (a triangular solve per joint); the first call factors ``K + σ²I``.
        """
        return self.predict(q, v, vdot, return_std=True)[1]

    def joint_covariance(self, Q, V, A) -> np.ndarray:
        """Posterior covariance of ``f`` over the ``M`` points ``(Q, V, A)`` [M, n] each, per joint ``[n, M, M]``.

        O(M N²) per joint; the first call factors ``K + σ²I`` (:meth:`prepare_uncertainty`).
        """
        X, _ = self._inputs(Q, V, A)
        return self.posterior.mean_and_covariance(X)[1]

    def prepare_uncertainty(self) -> None:
        """Factor ``K + σ²I`` now (O(N³), seconds at N = 5000), so that no later call pays for it."""
        self.posterior.factor()

    def evaluator(self):
        """The step evaluator for the control loop (:mod:`gpfl_drake.fastpath`; built and compiled
        once, on first call): the exact structured posterior mean, unchecked inputs."""
        if self._fast is None:
            self._fast = make_fast_evaluator(self.posterior, self.num_joints, plain=self)
        return self._fast

    def components_plain(self, q, v) -> DynamicsComponents:
        """ĝ, M̂, n̂ from the n + 2 plain GP queries of eq. 8-10."""
        n = self.num_joints
        return estimate_components(self.predict, check_vector(q, n, "q"), check_vector(v, n, "v"))

    # -- files -----------------------------------------------------------------------------------
    def save(self, path) -> Path:
        """Write an npz model file (arrays + a JSON header; nothing that executes on load)."""
        kernel = self.posterior.kernel
        header = model_header(self.kernel_name, kernel.spec(), self.joint_names, self.joint_types, self.fingerprint, self.info)
        arrays = {f"param:{k}": v.detach().numpy() for k, v in kernel.named_parameters().items()}
        p = self.posterior
        return npzfile.write(path, header, dict(X=p.X, Y=p.Y, alpha=p.alpha, noise_var=p.noise_var, jitter=p.jitter, **arrays))

    @classmethod
    def load(cls, path, expected_fingerprint: str | None = None, joint_names=None) -> "GPInverseDynamics":
        """Read a model file written by :meth:`save` (or by :meth:`gpfl_drake.lip_model.LIPInverseDynamics.save`:
        a LIP model file gives that model).

        Raises :class:`ModelFileError` for a truncated or corrupt file, a newer format version, or
        a model for another robot (``expected_fingerprint`` or ``joint_names`` differ). Before any
        array is read, the header and the arrays' declared shapes are checked against each other
        (one output per joint, at most :data:`MAX_JOINTS` joints, one training point per row of
        ``X``) and the kernel the header describes against the size cap
        (:func:`gpfl_drake.npzfile.max_bytes`), so nothing is sized by an unchecked number.
        """
        header, arrays = npzfile.read(path, FORMAT, FORMAT_VERSION, ModelFileError, "GP model file", check=_check_declared(path))
        if header["kernel_name"] == "lip":
            return _load_lip(path, header, arrays, expected_fingerprint, joint_names)
        try:
            X, Y, alpha, noise_var = (arrays[k] for k in ("X", "Y", "alpha", "noise_var"))
            jitter = arrays.get("jitter", np.zeros(Y.shape[0]))  # absent in files from before it was stored
            types = header["joint_types"]
            J = Y.shape[0]
            params = {k[len("param:") :]: torch.from_numpy(v) for k, v in arrays.items() if k.startswith("param:")}
            spec, params = upgrade_spec(header["kernel_spec"], params)  # format 1: GIP's friction term inside GIP
            kernel = kernel_from_spec(spec, J)
            gip = gip_terms(kernel)
            if (header["kernel_name"] == "se" and not isinstance(kernel, SquaredExponential)) or (header["kernel_name"] == "gip" and gip is None):
                raise ModelFileError(f"{path}: kernel name {header['kernel_name']!r} does not match its structure {spec.get('type')!r}")
            unknown = sorted(set(params) - set(kernel.named_parameters()))
            if unknown:
                raise ModelFileError(f"{path}: hyperparameters {unknown} do not belong to the kernel {spec.get('type')}")
            kernel.load_parameters(params)
            if gip is not None and tuple(gip[0].joint_types) != tuple(types):
                raise ModelFileError(f"{path}: the kernel's joint types {list(gip[0].joint_types)} differ from the header's {types}")
            posterior = GPPosterior(kernel, X, Y, noise_var, alpha=alpha)
            posterior.jitter = jitter
            model = cls(posterior, header["kernel_name"], header["joint_names"], header["joint_types"], header.get("fingerprint", ""), header.get("info"))
            # The hyperparameters are stored as logs: a finite raw value can still mean a zero
            # lengthscale or an infinite weight. The model must give finite predictions at its own data.
            _check_reproduces_targets(posterior, path)
        except ModelFileError:
            raise
        except Exception as exc:
            raise ModelFileError(f"{path}: inconsistent model file ({type(exc).__name__}: {exc})") from exc
        bad = [k for k, a in arrays.items() if a.dtype.kind == "f" and not np.all(np.isfinite(a))]
        if bad:
            raise ModelFileError(f"{path}: model file holds non-finite numbers in {bad}")
        if not np.all(noise_var > 0):
            raise ModelFileError(f"{path}: noise variances must be positive, got {noise_var}")
        try:
            check_compatible(model, joint_names, expected_fingerprint, require_fingerprint=expected_fingerprint is not None)
        except IncompatibleModelError as exc:
            raise ModelFileError(f"{path}: {exc}") from None
        return model


def _load_lip(path, header: dict, arrays: dict, expected_fingerprint, joint_names):
    """The :class:`~gpfl_drake.lip_model.LIPInverseDynamics` of a LIP model file (its header and shapes checked)."""
    bad = [k for k, a in arrays.items() if a.dtype.kind == "f" and not np.all(np.isfinite(a))]
    if bad:
        raise ModelFileError(f"{path}: model file holds non-finite numbers in {bad}")
    if not np.all(arrays["noise_var"] > 0):
        raise ModelFileError(f"{path}: noise variances must be positive, got {arrays['noise_var']}")
    model = LIPInverseDynamics.from_file(path, header, arrays, ModelFileError)
    check_model_compatible(model, joint_names, expected_fingerprint, path, ModelFileError)
    return model


def train_inverse_dynamics(
    dataset: InverseDynamicsDataset,
    kernel: str = "gip",
    joint_types=None,
    options: TrainingOptions | None = None,
    friction: bool = True,
    progress=None,
):
    """Fit one GP per joint (SE, GIP) or one LIP GP on ``dataset`` by marginal likelihood; posterior
    on all samples. Returns a :class:`GPInverseDynamics` or, for LIP, a
    :class:`~gpfl_drake.lip_model.LIPInverseDynamics`.

    Parameters
    ----------
    kernel : "se", "gip" or "lip"
        ``"lip"``: one GP over all joints with the LIP kernel (:mod:`gpfl_drake.lip_model`; one
        search on one subset, without the selection step: ``options`` must say
        ``selection_size=0``, and its ``subset_size`` sets a Gram matrix ``n · subset_size`` square).
        Its posterior's Gram matrix is ``n N`` square: 9.8 GB at N = 5,000 for 7 joints.
    joint_types : sequence of "revolute"/"prismatic"
        Needed by GIP; default the data set's :attr:`~gpfl_drake.data.InverseDynamicsDataset.joint_types`,
        else (None there) all revolute.
    options : TrainingOptions, optional
        The search; default ``TrainingOptions()`` for SE and GIP,
        :data:`gpfl_drake.lip_model.DEFAULT_OPTIONS` for LIP.
    friction : bool
        GIP and LIP: add the linear viscous-friction term (see :class:`~gpfl_drake.kernels.GIP`).
    """
    if kernel not in FILE_KERNELS:
        raise ValueError(f"unknown kernel {kernel!r}; choose one of {FILE_KERNELS}")
    if not isinstance(dataset, InverseDynamicsDataset):
        raise TypeError(f"dataset must be an InverseDynamicsDataset, got {type(dataset).__name__}")
    if options is None:
        options = LIP_OPTIONS if kernel == "lip" else TrainingOptions()
    if not isinstance(options, TrainingOptions):
        raise TypeError(f"options must be a TrainingOptions, got {type(options).__name__}")
    boolean(friction, "friction")
    if len(dataset) < 2:
        raise ValueError(f"training needs at least 2 samples, the data set has {len(dataset)}")
    if not np.any(dataset.tau):
        raise ValueError("every torque in the data set is zero: there is nothing to learn (wrong column?)")
    n = dataset.num_joints
    if joint_types is None:
        joint_types = dataset.joint_types if dataset.joint_types is not None else ("revolute",) * n
    joint_types = tuple(joint_types)
    if len(joint_types) != n:
        raise ValueError(f"{len(joint_types)} joint types for {n} joints")
    X, Y = dataset.X, dataset.tau.T
    wall, cpu = time.perf_counter(), time.process_time()
    if kernel == "lip":
        posterior, info = train_lip(X, Y, joint_types, options, friction=friction, progress=progress)
    else:
        posterior, info = train_posterior(make_kernel(kernel, joint_types, X, Y, friction=friction), X, Y, options, progress=progress)
    info.update({"num_points": int(X.shape[0]), "options": dict(vars(options)), "dataset_meta": dataset.meta,
                 "train_wall_seconds": time.perf_counter() - wall, "train_cpu_seconds": time.process_time() - cpu})
    if kernel == "lip":
        return LIPInverseDynamics(posterior, dataset.joint_names, joint_types, dataset.plant_fingerprint or "", info)
    return GPInverseDynamics(posterior, kernel, dataset.joint_names, joint_types, dataset.plant_fingerprint or "", info)
