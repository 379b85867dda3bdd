"""How far a controller's GP queries are from the training data: a novelty score for every 1 kHz step (no pydrake).

The score of a query ``x = (q, q̇, q̈)`` is its squared distance to the nearest training input in a
scaled input space,

    s(x) = min_k Σ_d w_d (x_d − X_kd)²,      w_d = 1 / var(X_d) by default,

so ``s`` is in units of the training data's own spread per input (``s = 9`` is three standard
deviations along one input from the nearest training point). Two scores per step:

- ``fl``: at the GP-FL query ``(q, q̇, a)``, ``a`` the commanded acceleration;
- ``dce``: the largest over the GP-FL-DCE queries ``(q, 0, 0)``, ``(q, 0, 1_j)``, ``(q, q̇, 0)``
  (paper eq. 8-10).

Both come from one compiled pass over the ``N`` training points (:mod:`gpfl_drake.fastpath.novelty`:
about ``N · 3n`` fused multiply-adds and no exponential; 0.01 ms at N = 5000 and n = 7). Why this
signal and not the posterior std it stands in for (O(N²) per query), and how well it ranks queries
like that std, is measured in ``docs/supervisor.md``.

Thresholds come from the training data (:meth:`NoveltyScore.thresholds`): the training points are
cut into contiguous folds, each fold's points (and their GP-FL-DCE queries) are scored against the
other folds, and a high quantile of those held-out scores is the low threshold; the high threshold
is ``margin`` times it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gpfl_drake.dynamics import LearnedInverseDynamicsModel, check_protocol
from gpfl_drake.fastpath.novelty import compiled_scores
from gpfl_drake.validation import integer, real

#: Score channels, in the order :meth:`NoveltyScore.scores` returns them.
CHANNELS = ("fl", "dce")


@dataclass(frozen=True)
class Hysteresis:
    """A pair of thresholds on one score: above ``high`` the query is novel; it is familiar again
    once below ``low`` (``0 ≤ low < high``, both finite)."""

    low: float
    high: float

    def __post_init__(self):
        low = real(self.low, "Hysteresis.low", nonnegative=True)
        high = real(self.high, "Hysteresis.high", positive=True)
        if not low < high:
            raise ValueError(f"Hysteresis.low must be below Hysteresis.high, got low={low!r}, high={high!r}")
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)


def data_weights(X: np.ndarray) -> np.ndarray:
    """``1 / var(X_d)`` per input ``[D]`` (an input without spread gets weight 1)."""
    var = np.var(np.asarray(X, dtype=float), axis=0)
    return np.where(var > 0, 1.0 / np.where(var > 0, var, 1.0), 1.0)


def lengthscale_weights(model) -> np.ndarray:
    """``max_j 1/ℓ_jd²`` per input ``[3n]`` for an SE model: the kernel's own metric, the shortest
    lengthscale of any output per input (an input no output depends on counts for little)."""
    kernel = model.posterior.kernel
    try:
        ell = kernel.value("lengthscale").detach().numpy()
    except (AttributeError, KeyError):
        raise TypeError(f"lengthscale_weights needs an SE model (a kernel with lengthscales), got {type(kernel).__name__}") from None
    return (1.0 / ell**2).max(axis=0)


def component_query_inputs(q: np.ndarray, v: np.ndarray) -> list[np.ndarray]:
    """The ``n + 2`` GP-FL-DCE queries of a batch of states ``q, v`` [B, n] as inputs ``[B, 3n]`` each:
    ``(q, 0, 0)``, ``(q, 0, 1_1)``, …, ``(q, 0, 1_n)``, ``(q, q̇, 0)``."""
    q, v = np.atleast_2d(q), np.atleast_2d(v)
    n = q.shape[1]
    zero = np.zeros_like(q)
    out = [np.hstack([q, zero, zero])]
    for j in range(n):
        unit = np.zeros_like(q)
        unit[:, j] = 1.0
        out.append(np.hstack([q, zero, unit]))
    out.append(np.hstack([q, v, zero]))
    return out


def nearest_squared_distance(queries, X, weights, chunk: int = 512) -> np.ndarray:
    """Plain numpy reference: ``min_k Σ_d w_d (x_d − X_kd)²`` for every row of ``queries`` [M, D] ``[M]``
    (float64, differences never expanded)."""
    queries, X = np.atleast_2d(np.asarray(queries, dtype=float)), np.asarray(X, dtype=float)
    w = np.asarray(weights, dtype=float)
    out = np.empty(len(queries))
    for i in range(0, len(queries), chunk):
        diff = queries[i : i + chunk, None, :] - X[None, :, :]
        out[i : i + chunk] = np.einsum("mkd,mkd,d->mk", diff, diff, w).min(axis=1)
    return out


class NoveltyScore:
    """The novelty scores of a controller's queries against a set of training inputs.

    Parameters
    ----------
    X : ndarray [N, 3n]
        Training inputs ``(q, q̇, q̈)`` (a model's ``training_inputs``: :class:`~gpfl_drake.dynamics.LearnedInverseDynamicsModel`).
    num_joints : int
        ``n``.
    weights : array_like [3n], optional
        Positive weight per input; default :func:`data_weights` (``1 / var``).

    The scorer holds only configuration (scaled training inputs and constants); each call
    allocates its own small output, so one scorer may serve several threads.
    """

    def __init__(self, X, num_joints: int, weights=None):
        n = integer(num_joints, "num_joints", minimum=1)
        X = np.asarray(X, dtype=float)
        if X.ndim != 2 or X.shape[1] != 3 * n or X.shape[0] < 1:
            raise ValueError(f"X must be training inputs [N, {3 * n}] (q, q̇, q̈ of {n} joints), got shape {X.shape}")
        if not np.all(np.isfinite(X)):
            raise ValueError("X has non-finite entries")
        w = data_weights(X) if weights is None else np.asarray(weights, dtype=float)
        if w.shape != (3 * n,) or not np.all(np.isfinite(w) & (w > 0)):
            raise ValueError(f"weights must be {3 * n} positive finite numbers, got {weights!r}")
        self.n, self.X, self.weights = n, X, w
        self.mu = X.mean(axis=0)
        self.s = np.sqrt(w)
        Z = (X - self.mu) * self.s  # [N, 3n], float64
        z0 = -self.mu * self.s  # the scaled zero
        self._ZT = np.ascontiguousarray(Z.T, dtype=np.float32)
        self._V0 = (((z0[n : 2 * n] - Z[:, n : 2 * n]) ** 2).sum(axis=1)).astype(np.float32)
        self._A0 = (((z0[2 * n :] - Z[:, 2 * n :]) ** 2).sum(axis=1)).astype(np.float32)
        sa = self.s[2 * n :]
        self._c = (sa**2 + 2.0 * sa * z0[2 * n :]).astype(np.float32)
        self._m = (-2.0 * sa).astype(np.float32)
        self._pass, self._monitor = compiled_scores(n)  # loads (or compiles) now, not in a control step
        self._constants = (self.mu, self.s, self._ZT, self._V0, self._A0, self._c, self._m)
        self.scores(np.zeros(n), np.zeros(n), np.zeros(n))

    @classmethod
    def from_model(cls, model, weights=None) -> "NoveltyScore":
        """The scorer of ``model``'s training inputs (``weights``: as in the constructor).

        ``model`` is a :class:`~gpfl_drake.dynamics.LearnedInverseDynamicsModel`; another model is
        refused with a TypeError naming what it lacks.
        """
        check_protocol(model, LearnedInverseDynamicsModel, "the model of a novelty score")
        return cls(model.training_inputs, model.num_joints, weights)

    @property
    def num_points(self) -> int:
        return self.X.shape[0]

    def scores(self, q, v, a) -> tuple[float, float]:
        """``(fl, dce)``: the score of the GP-FL query ``(q, q̇, a)`` and the largest score of the
        ``n + 2`` GP-FL-DCE queries at ``(q, q̇)``. Inputs: finite float64 vectors [n], unchecked
        (the controller's step has checked them)."""
        return self._pass(q, v, a, *self._constants, np.empty(self.n + 3, np.float32))

    def monitor(self, x, xd, rdd, kp, kd) -> np.ndarray:
        """``[fl, dce]`` at the measured state ``x = [q, q̇]`` [2n] and the commanded acceleration
        ``a = r̈ + Kp (r − q) + Kd (ṙ − q̇)`` (``xd = [r, ṙ]`` [2n], ``rdd``, ``kp``, ``kd`` [n]; float64):
        a controller step's scores in one compiled call (inputs checked there: NaN if one is not finite)."""
        res = np.empty(2)
        self._monitor(x, xd, rdd, kp, kd, *self._constants, np.empty(self.n + 3, np.float32), res)
        return res

    def monitor_batch(self, X, XD, RDD, kp, kd) -> np.ndarray:
        """:meth:`monitor` for each row of ``X, XD`` [T, 2n] and ``RDD`` [T, n]: ``[T, 2]``, the same bits
        as a controller step at those inputs."""
        X, XD, RDD = (np.ascontiguousarray(np.atleast_2d(a), dtype=float) for a in (X, XD, RDD))
        kp, kd = (np.ascontiguousarray(k, dtype=float) for k in (kp, kd))
        return np.array([self.monitor(x, xd, rdd, kp, kd) for x, xd, rdd in zip(X, XD, RDD)]).reshape(-1, 2)

    def query_scores(self, q, v, a) -> np.ndarray:
        """Every query's score ``[n + 3]``: GP-FL, then ``(q,0,0)``, ``(q,0,1_1..n)``, ``(q,q̇,0)``."""
        out = np.empty(self.n + 3, np.float32)
        self._pass(*(np.ascontiguousarray(x, dtype=float) for x in (q, v, a)), *self._constants, out)
        return np.maximum(out.astype(float), 0.0)

    def batch(self, Q, V, A) -> np.ndarray:
        """``(fl, dce)`` for each row of ``Q, V, A`` [B, n] ``[B, 2]`` (the compiled pass per row)."""
        Q, V, A = (np.ascontiguousarray(np.atleast_2d(x), dtype=float) for x in (Q, V, A))
        return np.array([self.scores(q, v, a) for q, v, a in zip(Q, V, A)]).reshape(-1, 2)

    def subset(self, rows) -> "NoveltyScore":
        """A scorer of the training points ``rows`` alone, with this scorer's weights (a distance
        does not depend on where the inputs are centred)."""
        return NoveltyScore(self.X[rows], self.n, self.weights)

    def heldout_scores(self, folds: int = 5) -> np.ndarray:
        """``(fl, dce)`` of every training point ``[N, 2]`` scored against the other folds: the
        points cut into ``folds`` contiguous blocks (consecutive samples of one trajectory are
        neighbours, so a random split would score each point against its own neighbours)."""
        folds = integer(folds, "folds", minimum=2)
        N, n = self.num_points, self.n
        if N < folds:
            raise ValueError(f"folds={folds} needs at least as many training points, got {N}")
        edges = np.linspace(0, N, folds + 1).round().astype(int)
        out = np.empty((N, 2))
        for lo, hi in zip(edges[:-1], edges[1:]):
            rest = np.r_[0:lo, hi:N]
            X = self.X[lo:hi]
            out[lo:hi] = self.subset(rest).batch(X[:, :n], X[:, n : 2 * n], X[:, 2 * n :])
        return out

    def thresholds(self, quantile: float = 0.999, margin: float = 2.0, folds: int = 5) -> dict[str, Hysteresis]:
        """Thresholds per channel from the training data: ``low`` = the ``quantile`` of the held-out
        scores (:meth:`heldout_scores`), ``high = margin · low``. Returns ``{"fl": …, "dce": …}``."""
        quantile = real(quantile, "quantile")
        if not 0.0 < quantile < 1.0:
            raise ValueError(f"quantile must be between 0 and 1 (exclusive), got {quantile!r}")
        margin = real(margin, "margin")
        if not margin > 1.0:
            raise ValueError(f"margin must be > 1 (high = margin · low), got {margin!r}")
        held = self.heldout_scores(folds)
        out = {}
        for i, name in enumerate(CHANNELS):
            low = float(np.quantile(held[:, i], quantile))
            if not (math.isfinite(low) and low > 0):
                raise ValueError(f"the held-out {name} scores give no usable threshold ({low!r}); are the training points all equal?")
            out[name] = Hysteresis(low, margin * low)
        return out
