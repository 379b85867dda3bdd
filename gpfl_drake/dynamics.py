"""Inverse-dynamics models and the estimation of their dynamics components (paper eq. 8-10).

No pydrake here. Glossary: ``q`` positions, ``v`` velocities (q̇), ``vdot`` accelerations (q̈),
``tau`` joint torques, all of length ``n``; batches carry a leading axis ``[B, n]``.

The dynamics are ``B(q) q̈ + n(q, q̇) = τ`` with ``n = c + g + F`` (paper eq. 1); ``M`` is used for
``B`` in code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


def all_finite(x: np.ndarray) -> bool:
    """Whether every entry of the float vector ``x`` is finite, cheaply enough for a 1 kHz step.

    ``x.sum()`` is finite exactly when every entry is, unless the sum overflows (entries near the
    largest float, 1.8e308); only then, or when it is not finite, is the entrywise check run. One
    reduction instead of an ``isfinite`` array and a reduction (about half the time per vector).
    """
    return math.isfinite(x.sum()) or bool(np.isfinite(x).all())


def check_vector(x, size: int, name: str) -> np.ndarray:
    """``x`` as a float64 vector of ``size`` finite entries, or a ValueError naming ``name``."""
    if np.iscomplexobj(x):
        raise TypeError(f"{name} is complex; it must be real")
    arr = np.asarray(x, dtype=float)
    if arr.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {arr.shape}")
    if not all_finite(arr):
        raise ValueError(f"{name} has non-finite entries: {arr}")
    return arr


@dataclass(frozen=True)
class DynamicsComponents:
    """Components of ``B(q) q̈ + n(q, q̇) = τ`` at one state.

    Attributes
    ----------
    M : ndarray [n, n]
        Inertia matrix ``B(q)`` (an estimate need not be symmetric or positive definite).
    n : ndarray [n]
        Everything independent of q̈: ``c(q, q̇) + g(q) + F(q̇)``.
    g : ndarray [n]
        Gravity torque ``g(q)`` (the torque that holds the robot still).
    """

    M: np.ndarray
    n: np.ndarray
    g: np.ndarray

    @property
    def c(self) -> np.ndarray:
        """Velocity-dependent part ``n − g`` (Coriolis, centrifugal and friction terms)."""
        return self.n - self.g

    def torque(self, vdot) -> np.ndarray:
        """``M vdot + n``: the feedback-linearization torque for the acceleration ``vdot``."""
        return self.M @ vdot + self.n


class StepEvaluator(Protocol):
    """The hot path of a model: what a controller calls once per control step.

    Inputs are single float64 vectors ``[n]`` that the caller has already checked (finite, right
    size): an evaluator checks nothing again. It holds no per-call state unless its model says so.

    An evaluator may also have ``components_torque(q, v, vdot)``, equal to
    ``components(q, v).torque(vdot)`` to round-off but cheaper (the fast GP evaluators form it in
    their compiled pass); :func:`components_torque` uses it where it is there.
    """

    def inverse_dynamics(self, q, v, vdot) -> np.ndarray:
        ...

    def components(self, q, v) -> "DynamicsComponents":
        ...


def components_torque(evaluator: StepEvaluator, q, v, vdot) -> np.ndarray:
    """``B̂(q) vdot + n̂(q, q̇)`` from a step evaluator (GP-FL-DCE's torque, paper eq. 12): its own
    ``components_torque`` where it has one, else ``evaluator.components(q, v).torque(vdot)``."""
    own = getattr(evaluator, "components_torque", None)
    return own(q, v, vdot) if own is not None else evaluator.components(q, v).torque(vdot)


@runtime_checkable
class InverseDynamicsModel(Protocol):
    """What a controller needs of a model: ``f(q, q̇, q̈) → τ``, its components, and its step evaluator.

    Implemented by :class:`gpfl_drake.gp_model.GPInverseDynamics` (a fitted GP) and by
    :class:`gpfl_drake.plant.ExactInverseDynamics` (Drake's rigid-body dynamics).

    Attributes
    ----------
    joint_names : tuple of str
        The joints the model is for, in velocity order.
    num_joints : int
    fingerprint : str
        :func:`gpfl_drake.plant.plant_fingerprint` of the robot the model describes ("" if unknown).

    Methods
    -------
    inverse_dynamics(q, v, vdot), components(q, v)
        Checked entry points for users (one point or, for ``inverse_dynamics``, a batch).
    evaluator()
        The one seam between a model and a controller: a :class:`StepEvaluator` for the control
        loop, built (and compiled, for the GP fast path) when called, so a controller calls it
        once, at construction. Its results equal ``inverse_dynamics`` and ``components``.
    """

    joint_names: tuple[str, ...]
    num_joints: int
    fingerprint: str

    def inverse_dynamics(self, q, v, vdot) -> np.ndarray:
        ...

    def components(self, q, v) -> DynamicsComponents:
        ...

    def evaluator(self) -> StepEvaluator:
        ...


@runtime_checkable
class ProbabilisticInverseDynamicsModel(InverseDynamicsModel, Protocol):
    """A model with a posterior: the predictive uncertainty that :class:`~gpfl_drake.systems.TorqueUncertainty` reports.

    ``torque_std(q, v, vdot)`` is the posterior std of ``f`` at one point ``[n]``;
    ``joint_covariance(Q, V, A)`` the posterior covariance of ``f`` over a batch of ``M`` points,
    per output ``[n, M, M]``; ``prepare_uncertainty()`` does the one-time work both need (the
    O(N³) factorization of a GP), so that it is not done inside a simulation.
    """

    def torque_std(self, q, v, vdot) -> np.ndarray:
        ...

    def joint_covariance(self, Q, V, A) -> np.ndarray:
        ...

    def prepare_uncertainty(self) -> None:
        ...


class IncompatibleModelError(ValueError):
    """A model for another robot: other joints, or another plant fingerprint."""


def check_compatible(model, joint_names=None, plant_fingerprint: str | None = None, require_fingerprint: bool = False) -> None:
    """Refuse a model for another robot: the one robot-compatibility check of the library.

    ``joint_names`` must equal the model's joints (when given); ``plant_fingerprint`` the model's
    fingerprint, when both are known (a model with ``fingerprint == ""`` describes an unknown plant
    and is not compared, unless ``require_fingerprint``, as when a model file is loaded for a
    known robot). Raises :class:`IncompatibleModelError`, naming what differs.
    """
    if joint_names is not None and tuple(joint_names) != tuple(model.joint_names):
        raise IncompatibleModelError(f"the model's joints {tuple(model.joint_names)} do not match the plant's joints {tuple(joint_names)}")
    if plant_fingerprint is not None:
        if not isinstance(plant_fingerprint, str):
            raise TypeError(f"plant_fingerprint must be a str (gpfl_drake.plant.plant_fingerprint(plant)), got {plant_fingerprint!r}")
        theirs = model.fingerprint
        if require_fingerprint and not theirs:
            raise IncompatibleModelError(f"the model does not record the robot it was made for (no fingerprint; this robot's "
                                         f"{plant_fingerprint[:12]}…)")
        if theirs and plant_fingerprint and theirs != plant_fingerprint:
            raise IncompatibleModelError(
                f"the model was trained on another robot or plant configuration (fingerprint {theirs[:12]}…, "
                f"this robot's {plant_fingerprint[:12]}…): other masses, damping or rotor-inertia options")


def component_queries(q, v) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ``n + 2`` query points of eq. 8-10, as batches ``(Q, V, A)`` of shape [n + 2, n].

    Rows: ``0`` → (q, 0, 0) for ĝ; ``1..n`` → (q, 0, 1_j) for B̂'s columns; ``n + 1`` → (q, q̇, 0) for n̂.
    """
    q = np.asarray(q, dtype=float)
    if q.ndim != 1:
        raise ValueError(f"q must be a vector, got shape {q.shape}")
    n = q.shape[0]
    q = check_vector(q, n, "q")
    v = check_vector(v, n, "v")
    Q = np.tile(q, (n + 2, 1))
    V = np.zeros((n + 2, n))
    V[n + 1] = v
    A = np.zeros((n + 2, n))
    A[1 : n + 1] = np.eye(n)
    return Q, V, A


def estimate_components(inverse_dynamics, q, v) -> DynamicsComponents:
    """Dynamics components of any inverse-dynamics function (paper eq. 8-10).

    ``ĝ(q) = f(q, 0, 0)``; ``B̂_ij(q) = f_i(q, 0, 1_j) − ĝ_i(q)``; ``n̂(q, q̇) = f(q, q̇, 0)``.

    Parameters
    ----------
    inverse_dynamics : callable
        ``f(Q, V, A) → tau`` on batches ``[B, n]`` (for example a model's ``inverse_dynamics``).
    q, v : array_like [n]
    """
    Q, V, A = component_queries(q, v)
    tau = np.asarray(inverse_dynamics(Q, V, A), dtype=float)
    n = Q.shape[1]
    g = tau[0]
    M = (tau[1 : n + 1] - g).T  # column j is f(q, 0, 1_j) − ĝ
    return DynamicsComponents(M=M, n=tau[n + 1], g=g)
