"""Covariance functions for batched, independent GPs (torch, float64, no pydrake).

Every kernel serves ``J`` independent GPs at once (one per joint torque): hyperparameters carry a
leading axis ``[J, ...]`` and ``kernel(X1, X2)`` returns ``[J, N1, N2]`` for inputs ``X1 [N1, D]``,
``X2 [N2, D]`` shared by all outputs. Hyperparameters are stored unconstrained (``raw``) and read
through the positive transform ``exp``; kernels compose with ``+`` and ``*`` (the GIP model with
viscous friction is ``GIP(...) + ViscousFriction(...)``).

Input layout of the inverse-dynamics GPs: ``x = (q, q̇, q̈)`` ∈ R^{3n}; kernels act on index subsets.
"""

from __future__ import annotations

from typing import Sequence

import torch

DTYPE = torch.float64


def _as_tensor(x) -> torch.Tensor:
    return torch.as_tensor(x, dtype=DTYPE)


class Kernel:
    """Base class: a covariance function of ``J`` independent GPs.

    Subclasses hold their hyperparameters in ``self.raw`` (name → unconstrained tensor, leading
    axis J) and implement :meth:`forward`, :meth:`diag`, :meth:`spec` and :meth:`children`.
    """

    num_outputs: int

    def __init__(self):
        self.raw: dict[str, torch.Tensor] = {}

    # -- parameters ------------------------------------------------------------------------------
    def _param(self, name: str, positive_value, shape: tuple[int, ...]) -> None:
        value = torch.broadcast_to(_as_tensor(positive_value), shape).clone()
        if not torch.all(torch.isfinite(value) & (value > 0)):
            raise ValueError(f"{type(self).__name__}.{name} must be positive and finite")
        self.raw[name] = torch.log(value)

    def value(self, name: str) -> torch.Tensor:
        """The positive value ``exp(raw)`` of hyperparameter ``name``."""
        return torch.exp(self.raw[name])

    def children(self) -> Sequence["Kernel"]:
        return ()

    def named_parameters(self, prefix: str = "") -> dict[str, torch.Tensor]:
        """All unconstrained hyperparameters of this kernel tree, by dotted name."""
        out = {f"{prefix}{k}": v for k, v in self.raw.items()}
        for i, child in enumerate(self.children()):
            out.update(child.named_parameters(f"{prefix}{i}."))
        return out

    def load_parameters(self, params: dict[str, torch.Tensor]) -> None:
        """Set unconstrained hyperparameters by name (the inverse of :meth:`named_parameters`)."""
        own = self.named_parameters()
        missing = sorted(set(own) - set(params))
        if missing:
            raise KeyError(f"missing kernel hyperparameters {missing}")
        for name, ref in own.items():
            new = _as_tensor(params[name])
            if new.shape != ref.shape:
                raise ValueError(f"hyperparameter {name}: shape {tuple(new.shape)} != expected {tuple(ref.shape)}")
            self._set_raw(name, new)

    def _set_raw(self, dotted: str, value: torch.Tensor) -> None:
        head, _, rest = dotted.partition(".")
        if rest:
            self.children()[int(head)]._set_raw(rest, value)
        else:
            self.raw[head] = value.clone()

    def requires_grad_(self, flag: bool = True) -> "Kernel":
        for t in self.named_parameters().values():
            t.requires_grad_(flag)
        return self

    def detach_(self) -> "Kernel":
        for name, t in self.named_parameters().items():
            self._set_raw(name, t.detach())
        return self

    # -- evaluation ------------------------------------------------------------------------------
    def __call__(self, X1, X2=None) -> torch.Tensor:
        X1 = _as_tensor(X1)
        X2 = X1 if X2 is None else _as_tensor(X2)
        return self.forward(X1, X2)

    def forward(self, X1: torch.Tensor, X2: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def diag(self, X) -> torch.Tensor:
        """``k(x_i, x_i)`` for every row, ``[J, N]``."""
        raise NotImplementedError

    def spec(self) -> dict:
        """JSON-able structure (types and input indices; no hyperparameter values)."""
        raise NotImplementedError

    def __add__(self, other: "Kernel") -> "Kernel":
        return Sum(self, other)

    def __mul__(self, other: "Kernel") -> "Kernel":
        return Product(self, other)


def _check_outputs(*kernels: Kernel) -> int:
    js = {k.num_outputs for k in kernels}
    if len(js) != 1:
        raise ValueError(f"kernels serve different numbers of outputs: {sorted(js)}")
    return js.pop()


class _Binary(Kernel):
    """Two kernels combined entry by entry with ``combine`` (``+`` or ``*``)."""

    name: str

    def __init__(self, k1: Kernel, k2: Kernel):
        super().__init__()
        self.num_outputs = _check_outputs(k1, k2)
        self.k1, self.k2 = k1, k2

    @staticmethod
    def combine(a, b):
        raise NotImplementedError

    def children(self):
        return (self.k1, self.k2)

    def forward(self, X1, X2):
        return self.combine(self.k1.forward(X1, X2), self.k2.forward(X1, X2))

    def diag(self, X):
        return self.combine(self.k1.diag(X), self.k2.diag(X))

    def spec(self):
        return {"type": self.name, "children": [self.k1.spec(), self.k2.spec()]}


class Sum(_Binary):
    """``k1 + k2``."""

    name = "Sum"

    @staticmethod
    def combine(a, b):
        return a + b


class Product(_Binary):
    """``k1 · k2`` (entry by entry)."""

    name = "Product"

    @staticmethod
    def combine(a, b):
        return a * b


class SquaredExponential(Kernel):
    """SE with one lengthscale per input (paper eq. 6), written with the ½:

    ``k(x, x') = λ exp(−½ Σ_d (x_d − x'_d)² / ℓ_d²)``  (the paper's ``Σ = diag(1 / (2 ℓ²))``).

    Hyperparameters: ``variance`` λ [J], ``lengthscale`` ℓ [J, D].
    """

    def __init__(self, dims: Sequence[int], num_outputs: int, lengthscale=1.0, variance=1.0):
        super().__init__()
        self.dims = [int(d) for d in dims]
        self.num_outputs = int(num_outputs)
        self._param("lengthscale", lengthscale, (self.num_outputs, len(self.dims)))
        self._param("variance", variance, (self.num_outputs,))

    def forward(self, X1, X2):
        return _SEFunction.apply(X1[:, self.dims], X2[:, self.dims], self.raw["lengthscale"], self.raw["variance"])

    def diag(self, X):
        X = _as_tensor(X)
        return self.value("variance")[:, None].expand(self.num_outputs, X.shape[0])

    def spec(self):
        return {"type": "SquaredExponential", "dims": self.dims}


class _SEFunction(torch.autograd.Function):
    """SE Gram matrix from raw (log) hyperparameters, with a closed-form backward.

    Forward: one batched product of augmented inputs gives the exponent
    ``log λ + a·b − ½|a|² − ½|b|²`` (``a = x/ℓ``, ``b = x'/ℓ``), then one in-place ``exp``.
    Backward with ``M = ∂L/∂K ∘ K``: ``∂L/∂log λ = Σ M`` and
    ``∂L/∂log ℓ_d = Σ_ik M_ik (a_id − b_kd)² = (a_d²)ᵀ M 1 + (b_d²)ᵀ Mᵀ 1 − 2 a_dᵀ M b_d``.
    Gradients with respect to the inputs are not provided.
    """

    @staticmethod
    def forward(ctx, X1, X2, raw_lengthscale, raw_variance):
        ell = torch.exp(raw_lengthscale)[:, None, :]  # [J, 1, D]
        A, B = X1[None] / ell, X2[None] / ell  # [J, N, D]
        J = A.shape[0]
        ones1 = torch.ones(J, A.shape[1], 1, dtype=A.dtype)
        ones2 = torch.ones(J, B.shape[1], 1, dtype=A.dtype)
        left = torch.cat([A, -0.5 * (A * A).sum(-1, keepdim=True) + raw_variance[:, None, None], ones1], dim=-1)
        right = torch.cat([B, ones2, -0.5 * (B * B).sum(-1, keepdim=True)], dim=-1)
        K = torch.bmm(left, right.transpose(1, 2)).exp_()
        ctx.save_for_backward(A, B, K)
        return K

    @staticmethod
    def backward(ctx, grad_K):
        A, B, K = ctx.saved_tensors
        M = grad_K * K
        g_var = M.sum(dim=(1, 2))
        r, c = M.sum(2), M.sum(1)  # [J, N1], [J, N2]
        g_ell = (A * A * r[:, :, None]).sum(1) + (B * B * c[:, :, None]).sum(1) - 2.0 * (A * torch.bmm(M, B)).sum(1)
        return None, None, g_ell, g_var


class Linear(Kernel):
    """``k(x, x') = Σ_d w_d x_d x'_d (+ b)``: the linear kernel on ``φ(x) = [x, 1]`` (paper k_P^(1)).

    Hyperparameters: ``weights`` w [J, D] and, with ``offset=True``, ``offset`` b [J].
    """

    def __init__(self, dims: Sequence[int], num_outputs: int, weights=1.0, offset: bool | float = False):
        super().__init__()
        self.dims = [int(d) for d in dims]
        self.num_outputs = int(num_outputs)
        self.has_offset = offset is not False
        self._param("weights", weights, (self.num_outputs, len(self.dims)))
        if self.has_offset:
            self._param("offset", 1.0 if offset is True else offset, (self.num_outputs,))

    def forward(self, X1, X2):
        A = X1[:, self.dims]
        K = (A[None] * self.value("weights")[:, None, :]) @ X2[:, self.dims].T
        if self.has_offset:
            K = K + self.value("offset")[:, None, None]
        return K

    def diag(self, X):
        A = _as_tensor(X)[:, self.dims]
        d = (A * A) @ self.value("weights").T  # [N, J]
        d = d.T
        return d + self.value("offset")[:, None] if self.has_offset else d

    def spec(self):
        return {"type": "Linear", "dims": self.dims, "offset": self.has_offset}


class Quadratic(Kernel):
    """Homogeneous degree-2 multiplicative polynomial kernel (MPK, paper k_P^(2)):

    ``k(x, x') = (xᵀ W1 x') (xᵀ W2 x')`` with ``W1, W2`` diagonal: spans every quadratic form of x.
    Hyperparameters: ``w1``, ``w2`` [J, D].
    """

    def __init__(self, dims: Sequence[int], num_outputs: int, w1=1.0, w2=1.0):
        super().__init__()
        self.dims = [int(d) for d in dims]
        self.num_outputs = int(num_outputs)
        self._param("w1", w1, (self.num_outputs, len(self.dims)))
        self._param("w2", w2, (self.num_outputs, len(self.dims)))

    def forward(self, X1, X2):
        A, B = X1[:, self.dims], X2[:, self.dims].T
        return ((A[None] * self.value("w1")[:, None, :]) @ B) * ((A[None] * self.value("w2")[:, None, :]) @ B)

    def diag(self, X):
        A2 = _as_tensor(X)[:, self.dims] ** 2
        return ((A2 @ self.value("w1").T) * (A2 @ self.value("w2").T)).T

    def spec(self):
        return {"type": "Quadratic", "dims": self.dims}


class QuadraticProducts(Kernel):
    """Linear kernel on the pairwise products of the inputs, one weight per product:

    ``k(x, x') = Σ_{d ≤ e} w_de (x_d x_e)(x'_d x'_e)`` — the feature map ``φ(x) = [x_d x_e]_{d ≤ e}``
    (D(D+1)/2 features). It spans the same quadratic forms as :class:`Quadratic`, with a free
    prior weight per monomial instead of the rank-two ``w1_d w2_e + w1_e w2_d``.
    Hyperparameters: ``weights`` [J, D(D+1)/2], in the order of :meth:`pairs`.
    """

    def __init__(self, dims: Sequence[int], num_outputs: int, weights=1.0):
        super().__init__()
        self.dims = [int(d) for d in dims]
        self.num_outputs = int(num_outputs)
        self._param("weights", weights, (self.num_outputs, len(self.pairs())))

    def pairs(self) -> list[tuple[int, int]]:
        """The products ``(d, e)``, ``d ≤ e``, as positions in ``dims``, row by row."""
        D = len(self.dims)
        return [(d, e) for d in range(D) for e in range(d, D)]

    def features(self, X: torch.Tensor) -> torch.Tensor:  # [N, D] -> [N, D(D+1)/2]
        A = X[:, self.dims]
        d, e = (torch.tensor(ix) for ix in zip(*self.pairs()))
        return A[:, d] * A[:, e]

    def forward(self, X1, X2):
        P1, P2 = self.features(X1), self.features(X2)
        return (P1[None] * self.value("weights")[:, None, :]) @ P2.T

    def diag(self, X):
        P = self.features(_as_tensor(X))
        return ((P * P) @ self.value("weights").T).T

    def spec(self):
        return {"type": "QuadraticProducts", "dims": self.dims}


class _FeatureFactor(Kernel):
    """A one-input factor ``k(x, x') = Σ_f w_f φ_f(x) φ_f(x')`` with weights derived from raw ones."""

    def features(self, x: torch.Tensor) -> torch.Tensor:  # [N] -> [N, F]
        raise NotImplementedError

    def feature_weights(self) -> torch.Tensor:  # [J, F]
        raise NotImplementedError

    def forward(self, X1, X2):
        P1, P2 = self.features(X1[:, self.dim]), self.features(X2[:, self.dim])
        return (P1[None] * self.feature_weights()[:, None, :]) @ P2.T

    def diag(self, X):
        P = self.features(_as_tensor(X)[:, self.dim])
        return ((P * P) @ self.feature_weights().T).T


class RevoluteFactor(_FeatureFactor):
    """GIP position factor of a revolute joint, ``s = sin q``, ``c = cos q``:

    ``(a_s s s' + a_c c c' + a_0) + (b_s s s' + b_c c c')(d_s s s' + d_c c c')`` — every monomial of
    degree ≤ 2 in (sin q, cos q). Hyperparameters ``a`` [J, 3] (a_s, a_c, a_0), ``b``, ``d`` [J, 2].
    Feature map ``φ = [s, c, 1, s², s c, c²]`` with weights
    ``[a_s, a_c, a_0, b_s d_s, b_s d_c + b_c d_s, b_c d_c]``.
    """

    def __init__(self, dim: int, num_outputs: int, a=1.0, b=1.0, d=1.0):
        super().__init__()
        self.dim = int(dim)
        self.num_outputs = int(num_outputs)
        self._param("a", a, (self.num_outputs, 3))
        self._param("b", b, (self.num_outputs, 2))
        self._param("d", d, (self.num_outputs, 2))

    def features(self, x):
        s, c = torch.sin(x), torch.cos(x)
        return torch.stack([s, c, torch.ones_like(x), s * s, s * c, c * c], dim=-1)

    def feature_weights(self):
        a, b, d = self.value("a"), self.value("b"), self.value("d")
        return torch.cat(
            [a, (b[:, 0] * d[:, 0])[:, None], (b[:, 0] * d[:, 1] + b[:, 1] * d[:, 0])[:, None], (b[:, 1] * d[:, 1])[:, None]],
            dim=1,
        )

    def spec(self):
        return {"type": "RevoluteFactor", "dim": self.dim}


class PrismaticFactor(_FeatureFactor):
    """GIP position factor of a prismatic joint: ``(a_q q q' + a_0) + (b q q')(d q q')``.

    Hyperparameters ``a`` [J, 2] (a_q, a_0), ``b``, ``d`` [J, 1]; features ``[q, 1, q²]``.
    """

    def __init__(self, dim: int, num_outputs: int, a=1.0, b=1.0, d=1.0):
        super().__init__()
        self.dim = int(dim)
        self.num_outputs = int(num_outputs)
        self._param("a", a, (self.num_outputs, 2))
        self._param("b", b, (self.num_outputs, 1))
        self._param("d", d, (self.num_outputs, 1))

    def features(self, x):
        return torch.stack([x, torch.ones_like(x), x * x], dim=-1)

    def feature_weights(self):
        return torch.cat([self.value("a"), self.value("b") * self.value("d")], dim=1)

    def spec(self):
        return {"type": "PrismaticFactor", "dim": self.dim}


def position_dims(n: int) -> list[int]:
    """Columns of ``q`` in the inputs ``x = (q, q̇, q̈)`` of ``n`` joints."""
    return list(range(n))


def velocity_dims(n: int) -> list[int]:
    """Columns of ``q̇`` in the inputs ``x = (q, q̇, q̈)`` of ``n`` joints."""
    return list(range(n, 2 * n))


def acceleration_dims(n: int) -> list[int]:
    """Columns of ``q̈`` in the inputs ``x = (q, q̇, q̈)`` of ``n`` joints."""
    return list(range(2 * n, 3 * n))


#: The joint types a GIP position factor exists for.
JOINT_TYPES = ("revolute", "prismatic")


def position_factor(joint_type: str, dim: int, num_outputs: int) -> Kernel:
    """GIP's position factor of one joint: :class:`RevoluteFactor` or :class:`PrismaticFactor` on input ``dim``."""
    if joint_type == "revolute":
        return RevoluteFactor(dim, num_outputs)
    if joint_type == "prismatic":
        return PrismaticFactor(dim, num_outputs)
    raise ValueError(f"unknown joint type {joint_type!r} ({' or '.join(JOINT_TYPES)})")


class ViscousFriction(Linear):
    """Viscous joint friction, ``τ_f = D q̇``: the linear kernel on the velocities ``dims``,

    ``k(x, x') = Σ_d w_d q̇_d q̇'_d``  (no offset).

    Added to :class:`GIP` (``GIP(...) + ViscousFriction(velocity_dims(n), J)``) outside its
    position product: a term linear in q̇ and independent of q, which GIP (quadratic in q̇) cannot
    represent. The plant's joint damping (0.5 N·m·s/rad) is such a term. Hyperparameters:
    ``weights`` w [J, D].
    """

    def __init__(self, dims: Sequence[int], num_outputs: int, weights=1.0):
        super().__init__(dims, num_outputs, weights=weights, offset=False)

    def spec(self):
        return {"type": "ViscousFriction", "dims": self.dims}


class GIP(Kernel):
    """Geometrically Inspired Polynomial kernel (paper eq. 7; Dalla Libera & Carli 2020):

    ``k = (k_acc(q̈, q̈') + k_vel(q̇, q̇')) · Π_i k_pos,i(q_i, q_i')``

    Its parts, each a kernel of its own (by default the paper's):

    - ``acceleration`` k_acc: :class:`Linear` with offset on q̈ (the offset carries gravity);
    - ``velocity`` k_vel: :class:`Quadratic` on q̇ (Coriolis and centrifugal terms);
    - ``positions`` k_pos,i: one :class:`RevoluteFactor` or :class:`PrismaticFactor` per joint, from
      its type (:func:`position_factor`); an empty product is 1.

    Viscous friction is a kernel added to it: ``GIP(types, J) + ViscousFriction(velocity_dims(n), J)``.
    With the default acceleration part the posterior mean is affine in q̈, so M̂, n̂ and ĝ are exact
    decompositions of it. Hyperparameters: those of the parts, named ``0.`` (acceleration),
    ``1.`` (velocity), ``2.`` … (the position factors, in order).

    Parameters
    ----------
    joint_types : sequence of {"revolute", "prismatic"}
        One per joint; ``n = len(joint_types)`` sets the input layout ``x = (q, q̇, q̈)`` ∈ R^{3n}.
    num_outputs : int
        J, the independent GPs served.
    acceleration, velocity : Kernel, optional
        The parts in place of the paper's (e.g. :class:`QuadraticProducts` as ``velocity``).
    positions : sequence of Kernel, optional
        The position factors in place of one per joint (e.g. without the first joint's).
    """

    def __init__(self, joint_types: Sequence[str], num_outputs: int, acceleration: Kernel | None = None,
                 velocity: Kernel | None = None, positions: Sequence[Kernel] | None = None):
        super().__init__()
        n = len(joint_types)
        self.joint_types = tuple(joint_types)
        self.num_outputs = J = int(num_outputs)
        for i, kind in enumerate(self.joint_types):
            if kind not in JOINT_TYPES:
                raise ValueError(f"joint {i}: unknown joint type {kind!r} ({' or '.join(JOINT_TYPES)})")
        self.acc = Linear(acceleration_dims(n), J, offset=True) if acceleration is None else acceleration
        self.vel = Quadratic(velocity_dims(n), J) if velocity is None else velocity
        if positions is None:
            positions = [position_factor(kind, i, J) for i, kind in enumerate(self.joint_types)]
        self.pos = tuple(positions)
        _check_outputs(self, self.acc, self.vel, *self.pos)

    def children(self):
        return (self.acc, self.vel, *self.pos)

    def position_kernel(self, X1, X2):
        """``Π_i k_pos,i(X1, X2)`` [J, N1, N2]."""
        if not self.pos:
            return torch.ones(self.num_outputs, X1.shape[0], X2.shape[0], dtype=DTYPE)
        K = self.pos[0].forward(X1, X2)
        for f in self.pos[1:]:
            K = K * f.forward(X1, X2)
        return K

    def forward(self, X1, X2):
        return (self.acc.forward(X1, X2) + self.vel.forward(X1, X2)) * self.position_kernel(X1, X2)

    def diag(self, X):
        if self.pos:
            P = self.pos[0].diag(X)
            for f in self.pos[1:]:
                P = P * f.diag(X)
        else:
            P = torch.ones(self.num_outputs, _as_tensor(X).shape[0], dtype=DTYPE)
        return (self.acc.diag(X) + self.vel.diag(X)) * P

    def spec(self):
        return {"type": "GIP", "joint_types": list(self.joint_types), "acceleration": self.acc.spec(), "velocity": self.vel.spec(),
                "positions": [f.spec() for f in self.pos]}


def gip_terms(kernel: Kernel) -> tuple[GIP, ViscousFriction | None] | None:
    """``(gip, friction)`` of a kernel that is a :class:`GIP` (``friction`` None) or
    ``GIP + ViscousFriction``; None for any other kernel."""
    if isinstance(kernel, GIP):
        return kernel, None
    if isinstance(kernel, Sum) and isinstance(kernel.k1, GIP) and isinstance(kernel.k2, ViscousFriction):
        return kernel.k1, kernel.k2
    return None


def _is_legacy_gip(spec) -> bool:
    """A GIP spec of the layout before :class:`ViscousFriction` was a kernel of its own:
    ``{"type": "GIP", "joint_types": [...], "friction": bool}``, the friction term a child of GIP."""
    return isinstance(spec, dict) and spec.get("type") == "GIP" and "friction" in spec


def upgrade_spec(spec: dict, params: dict) -> tuple[dict, dict]:
    """A kernel spec and its hyperparameters (dotted name → array) in today's layout.

    Model files written before :class:`ViscousFriction` was a kernel of its own hold GIP as
    ``{"type": "GIP", "joint_types": [...], "friction": bool}``, the friction weights a child of
    GIP named ``"{2 + n}.weights"``. With ``friction`` false that GIP is today's (same
    hyperparameter names); with ``friction`` true it is ``GIP + ViscousFriction``: GIP's names get
    the prefix ``0.``, the friction weights become ``1.weights``. Any other spec (also inside a
    ``Sum`` or ``Product``) is returned as it is. Neither argument is modified.
    """
    params = dict(params)

    def walk(node, prefix: str):
        if _is_legacy_gip(node):
            types = list(node.get("joint_types", []))
            friction = node["friction"]
            if not isinstance(friction, bool):
                raise ValueError(f"GIP spec: friction must be true or false, got {friction!r}")
            gip = {k: v for k, v in node.items() if k != "friction"}
            if not friction:
                return gip
            n = len(types)
            for name in [k for k in params if k.startswith(prefix)]:
                rest = name[len(prefix) :]
                head, _, tail = rest.partition(".")
                new = f"{prefix}1.{tail}" if head == str(2 + n) else f"{prefix}0.{rest}"
                params[new] = params.pop(name)
            return {"type": "Sum", "children": [gip, {"type": "ViscousFriction", "dims": velocity_dims(n)}]}
        if isinstance(node, dict) and node.get("type") in ("Sum", "Product") and isinstance(node.get("children"), list):
            return {**node, "children": [walk(child, f"{prefix}{i}.") for i, child in enumerate(node["children"])]}
        return node

    return walk(spec, ""), params


def kernel_from_spec(spec: dict, num_outputs: int) -> Kernel:
    """Rebuild a kernel (with default hyperparameters) from :meth:`Kernel.spec`.

    A GIP spec of older model files (with a ``"friction"`` entry) is refused unless its friction
    is false (today's GIP): pass such a spec and its hyperparameters through :func:`upgrade_spec`.
    """
    if not isinstance(spec, dict):
        raise ValueError(f"a kernel spec must be a dict, got {type(spec).__name__}")
    kind = spec.get("type")
    J = num_outputs
    if kind == "Sum":
        a, b = (kernel_from_spec(s, J) for s in spec["children"])
        return Sum(a, b)
    if kind == "Product":
        a, b = (kernel_from_spec(s, J) for s in spec["children"])
        return Product(a, b)
    if kind == "SquaredExponential":
        return SquaredExponential(spec["dims"], J)
    if kind == "Linear":
        return Linear(spec["dims"], J, offset=bool(spec["offset"]))
    if kind == "ViscousFriction":
        return ViscousFriction(spec["dims"], J)
    if kind == "Quadratic":
        return Quadratic(spec["dims"], J)
    if kind == "QuadraticProducts":
        return QuadraticProducts(spec["dims"], J)
    if kind == "RevoluteFactor":
        return RevoluteFactor(spec["dim"], J)
    if kind == "PrismaticFactor":
        return PrismaticFactor(spec["dim"], J)
    if kind == "GIP":
        if _is_legacy_gip(spec):
            if spec["friction"] is not False:
                raise ValueError('a GIP spec with "friction": true is the layout of older model files (friction inside GIP); '
                                 "today it is GIP + ViscousFriction: convert the spec and its hyperparameters with "
                                 "gpfl_drake.kernels.upgrade_spec")
            return GIP(spec["joint_types"], J)
        parts = {}
        if "acceleration" in spec:
            parts["acceleration"] = kernel_from_spec(spec["acceleration"], J)
        if "velocity" in spec:
            parts["velocity"] = kernel_from_spec(spec["velocity"], J)
        if "positions" in spec:
            if not isinstance(spec["positions"], list):
                raise ValueError(f"GIP spec: positions must be a list of kernel specs, got {spec['positions']!r}")
            parts["positions"] = [kernel_from_spec(s, J) for s in spec["positions"]]
        return GIP(spec["joint_types"], J, **parts)
    raise ValueError(f"unknown kernel type {kind!r} in kernel spec")
