"""Inverse-dynamics models: their contract, and the estimation of their dynamics components (paper eq. 8-10).

No pydrake here. Glossary: ``q`` positions, ``v`` velocities (q̇), ``vdot`` accelerations (q̈),
``tau`` joint torques, all of length ``n``; batches carry a leading axis ``[B, n]``.

The dynamics are ``M(q) q̈ + n(q, q̇) = τ`` with ``n = c + g + F`` (paper eq. 1, which writes ``B``
for the inertia ``M``); a hat marks a model's estimate: ``M̂``, ``n̂``, ``ĝ``.

The contract is four protocols. :class:`InverseDynamicsModel` is what a controller needs of a
model and :class:`StepEvaluator` the model's hot path: derive from them and implement
``inverse_dynamics`` and ``components``; ``components_torque`` (and a model's ``evaluator``) come
with defaults. :class:`ProbabilisticInverseDynamicsModel` adds a posterior uncertainty,
:class:`LearnedInverseDynamicsModel` the training data. A class that has every member fits without
deriving; :func:`check_protocol` names the members a model lacks.
"""

from __future__ import annotations

import math
from abc import abstractmethod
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
    """Components of ``M(q) q̈ + n(q, q̇) = τ`` at one state (exact, or a model's estimate ``M̂``, ``n̂``, ``ĝ``).

    Attributes
    ----------
    M : ndarray [n, n]
        Inertia matrix ``M(q)`` (an estimate ``M̂`` need not be symmetric or positive definite).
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


@runtime_checkable
class StepEvaluator(Protocol):
    """The hot path of a model: what a controller calls once per control step.

    Inputs are single float64 vectors ``[n]`` that the caller has already checked (finite, right
    size): an evaluator checks nothing again. It holds no per-call state unless its model says so.

    Derive from it and implement :meth:`inverse_dynamics` and :meth:`components`;
    :meth:`components_torque` defaults to ``components(q, v).torque(vdot)``, and an evaluator with
    a cheaper pass that equals it to round-off (the GP fast path) overrides it.

    Methods
    -------
    inverse_dynamics(q, v, vdot) -> ndarray [n]
        ``f̂(q, q̇, q̈)``: GP-FL's torque at the commanded acceleration (paper eq. 11).
    components(q, v) -> DynamicsComponents
        ``M̂(q)`` [n, n], ``n̂(q, q̇)`` [n] and ``ĝ(q)`` [n] at one state.
    components_torque(q, v, vdot) -> ndarray [n]
        GP-FL-DCE's torque ``M̂(q) vdot + n̂(q, q̇)`` (paper eq. 12).
    """

    @abstractmethod
    def inverse_dynamics(self, q, v, vdot) -> np.ndarray:
        """``f̂(q, q̇, q̈)`` [n] at one point (inputs [n] each, unchecked)."""

    @abstractmethod
    def components(self, q, v) -> DynamicsComponents:
        """``M̂``, ``n̂``, ``ĝ`` at ``(q, q̇)`` (inputs [n] each, unchecked)."""

    def components_torque(self, q, v, vdot) -> np.ndarray:
        """``M̂(q) vdot + n̂(q, q̇)`` [n]: by default ``components(q, v).torque(vdot)``."""
        return self.components(q, v).torque(vdot)


@runtime_checkable
class InverseDynamicsModel(Protocol):
    """What a controller needs of a model: ``f(q, q̇, q̈) → τ``, its components, and its step evaluator.

    Derive from it, set the three attributes and implement :meth:`inverse_dynamics` and
    :meth:`components`; :meth:`components_torque` and :meth:`evaluator` have defaults. Implemented by
    :class:`gpfl_drake.gp_model.GPInverseDynamics` (a fitted GP), :class:`gpfl_drake.plant.ExactInverseDynamics`
    (Drake's rigid-body dynamics), :class:`gpfl_drake.residual.ResidualInverseDynamics` (a sum of two
    models) and :class:`gpfl_drake.mismatch.friction.JointFrictionModel` (analytic joint friction).

    Attributes
    ----------
    joint_names : tuple of str
        The joints the model is for, in velocity order.
    num_joints : int
        ``n``.
    fingerprint : str
        :func:`gpfl_drake.plant.plant_fingerprint` of the robot the model describes ("" if unknown).

    Methods
    -------
    inverse_dynamics(q, v, vdot) -> ndarray [n] or [B, n]
        Checked entry point, at one point (inputs [n]) or, where the model can, a batch ([B, n]). Required.
    components(q, v) -> DynamicsComponents
        ``M̂(q)``, ``n̂(q, q̇)``, ``ĝ(q)`` at one state (inputs [n], checked). Required.
    components_torque(q, v, vdot) -> ndarray [n]
        ``M̂(q) vdot + n̂(q, q̇)`` at one point (checked); default ``components(q, v).torque(vdot)``.
    evaluator() -> StepEvaluator
        The one seam between a model and a controller: the evaluator for the control loop, built
        (and compiled, for the GP fast path) when called, so a controller calls it once, at
        construction. Its results equal those of the three methods above. Default
        :class:`ModelStep` over the model's checked methods.
    """

    joint_names: tuple[str, ...]
    num_joints: int
    fingerprint: str

    @abstractmethod
    def inverse_dynamics(self, q, v, vdot) -> np.ndarray:
        """``f̂(q, q̇, q̈)`` at one point [n] or a batch [B, n] (checked inputs)."""

    @abstractmethod
    def components(self, q, v) -> DynamicsComponents:
        """``M̂``, ``n̂``, ``ĝ`` at ``(q, q̇)`` [n] each (checked inputs)."""

    def components_torque(self, q, v, vdot) -> np.ndarray:
        """``M̂(q) vdot + n̂(q, q̇)`` [n] at one point: by default ``components(q, v).torque(vdot)``."""
        return self.components(q, v).torque(check_vector(vdot, self.num_joints, "vdot"))

    def evaluator(self) -> StepEvaluator:
        """The step evaluator of the control loop: by default :class:`ModelStep` over this model."""
        return ModelStep(self)


class ModelStep(StepEvaluator):
    """The default step evaluator: a model's own checked methods, called once each.

    For models without a faster path of their own; its inputs are checked again by the model (the
    step does not skip the checks as a dedicated evaluator does).

    Parameters
    ----------
    model : InverseDynamicsModel
    """

    def __init__(self, model: InverseDynamicsModel):
        self._model = model

    def inverse_dynamics(self, q, v, vdot) -> np.ndarray:
        return self._model.inverse_dynamics(q, v, vdot)

    def components(self, q, v) -> DynamicsComponents:
        return self._model.components(q, v)

    def components_torque(self, q, v, vdot) -> np.ndarray:
        return self._model.components_torque(q, v, vdot)


@runtime_checkable
class ProbabilisticInverseDynamicsModel(InverseDynamicsModel, Protocol):
    """A model with a posterior: the predictive uncertainty that :class:`~gpfl_drake.systems.TorqueUncertainty` reports.

    Methods
    -------
    torque_std(q, v, vdot) -> ndarray [n]
        The posterior std of ``f`` at one point (inputs [n]).
    joint_covariance(Q, V, A) -> ndarray [n, M, M]
        The posterior covariance of ``f`` over a batch of ``M`` points (inputs [M, n]), per output.
    prepare_uncertainty()
        The one-time work both need (the O(N³) factorization of a GP), so that it is not done
        inside a simulation.
    """

    @abstractmethod
    def torque_std(self, q, v, vdot) -> np.ndarray:
        """Posterior std of ``f(q, q̇, q̈)`` [n]."""

    @abstractmethod
    def joint_covariance(self, Q, V, A) -> np.ndarray:
        """Posterior covariance of ``f`` over the rows of ``(Q, V, A)`` [M, n] each, per output ``[n, M, M]``."""

    @abstractmethod
    def prepare_uncertainty(self) -> None:
        """Do the one-time factorization now."""


@runtime_checkable
class LearnedInverseDynamicsModel(InverseDynamicsModel, Protocol):
    """A model learned from data: what the novelty score (:mod:`gpfl_drake.novelty`), the supervisor
    (:mod:`gpfl_drake.supervisor`) and the trajectory diagnostics read besides the model itself.

    Implemented by :class:`gpfl_drake.gp_model.GPInverseDynamics` and by a
    :class:`gpfl_drake.residual.ResidualInverseDynamics` whose residual is learned (its GP's data).

    Attributes
    ----------
    training_inputs : ndarray [N, 3n]
        The inputs ``X = [q, q̇, q̈]`` the model was trained on (read-only).
    kernel_name : str
        The kind of model, for labels (``"se"``, ``"gip"``).
    """

    training_inputs: np.ndarray
    kernel_name: str


def missing_members(obj, protocol: type) -> list[str]:
    """The members of ``protocol`` that ``obj`` lacks, in declaration order.

    A member is missing when ``hasattr`` says so: a property that raises AttributeError (a residual
    model whose residual has no training data) counts as missing.

    Parameters
    ----------
    obj : object
    protocol : type
        One of the protocols above (a class with ``typing.Protocol`` among its bases); its members
        are its own and its parent protocols' annotated attributes and public methods.
    """
    names: list[str] = []
    for base in reversed(protocol.__mro__):
        if Protocol not in base.__bases__:  # only the protocol classes themselves declare members
            continue
        for name in (*base.__dict__.get("__annotations__", {}), *base.__dict__):
            if not name.startswith("_") and name not in names:
                names.append(name)
    return [name for name in names if not hasattr(obj, name)]


def check_protocol(obj, protocol: type, what: str) -> None:
    """Refuse ``obj`` unless it has every member of ``protocol`` (:func:`missing_members`).

    Parameters
    ----------
    obj : object
    protocol : type
        One of the protocols above.
    what : str
        ``obj``'s role, for the message (e.g. ``"model"``, ``"the supervisor's model"``).

    Raises
    ------
    TypeError
        Naming ``what``, the protocol and every member ``obj`` lacks.
    """
    missing = missing_members(obj, protocol)
    if missing:
        article = "an" if protocol.__name__[0] in "AEIOU" else "a"
        raise TypeError(f"{what} must be {article} {protocol.__name__} (gpfl_drake.dynamics): {type(obj).__name__} has no "
                        f"{', '.join(missing)}")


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


def model_inputs(q, v, vdot, n: int) -> tuple[np.ndarray, bool]:
    """``(X, single)``: one point ``[n]`` each or a batch ``[B, n]`` each as the rows ``[q, q̇, q̈]`` of
    ``X`` [B, 3n], and whether it was one point; complex, misshapen or non-finite input is refused
    by the argument's name."""
    for name, x in (("q", q), ("v", v), ("vdot", vdot)):
        if np.iscomplexobj(x):
            raise TypeError(f"{name} is complex; it must be real")
    q, v, vdot = (np.asarray(x, dtype=float) for x in (q, v, vdot))
    single = q.ndim == 1
    q, v, vdot = (np.atleast_2d(x) for x in (q, v, vdot))
    for name, x in (("q", q), ("v", v), ("vdot", vdot)):
        if x.ndim != 2 or x.shape[1] != n or x.shape[0] != q.shape[0]:
            raise ValueError(f"{name} must have shape ({n},) or (B, {n}) matching q; got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError(f"{name} has non-finite entries")
    return np.hstack([q, v, vdot]), single


class FittedModel:
    """What a model fitted to data holds beside its posterior (``self.posterior``, whose ``X`` are
    the training inputs): the robot's joints, its fingerprint and the training record; the checked
    conversion of its arguments to input rows; and the one-point calls routed through its step
    evaluator (``evaluator()``, which the model provides with ``predict``)."""

    def _identify(self, joint_names, joint_types, fingerprint: str, info) -> None:
        self.joint_names = tuple(joint_names)
        self.joint_types = tuple(joint_types)
        self.num_joints = len(self.joint_names)
        self.fingerprint = fingerprint
        self.info = dict(info or {})

    @property
    def training_inputs(self) -> np.ndarray:
        """The training inputs ``X = [q, q̇, q̈]`` [N, 3n] (read-only view)."""
        X = self.posterior.X.view()
        X.flags.writeable = False
        return X

    def _inputs(self, q, v, vdot) -> tuple[np.ndarray, bool]:
        return model_inputs(q, v, vdot, self.num_joints)

    def inverse_dynamics(self, q, v, vdot) -> np.ndarray:
        """Posterior mean ``f̂(q, q̇, q̈)``; one point goes through the step evaluator
        (``self.evaluator()``), a batch through ``self.predict``."""
        if np.ndim(q) == 1:
            n = self.num_joints
            return self.evaluator().inverse_dynamics(check_vector(q, n, "q"), check_vector(v, n, "v"), check_vector(vdot, n, "vdot"))
        return self.predict(q, v, vdot)

    def components(self, q, v) -> DynamicsComponents:
        """ĝ, M̂, n̂ of eq. 8-10 at ``(q, q̇)`` [n] each, through the step evaluator."""
        n = self.num_joints
        return self.evaluator().components(check_vector(q, n, "q"), check_vector(v, n, "v"))

    def components_torque(self, q, v, vdot) -> np.ndarray:
        """``M̂(q) vdot + n̂(q, q̇)`` [n] (GP-FL-DCE's torque) through the step evaluator's own pass."""
        n = self.num_joints
        return self.evaluator().components_torque(check_vector(q, n, "q"), check_vector(v, n, "v"), check_vector(vdot, n, "vdot"))


def component_queries(q, v) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ``n + 2`` query points of eq. 8-10, as batches ``(Q, V, A)`` of shape [n + 2, n].

    Rows: ``0`` → (q, 0, 0) for ĝ; ``1..n`` → (q, 0, 1_j) for M̂'s columns; ``n + 1`` → (q, q̇, 0) for n̂.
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

    ``ĝ(q) = f(q, 0, 0)``; ``M̂_ij(q) = f_i(q, 0, 1_j) − ĝ_i(q)``; ``n̂(q, q̇) = f(q, q̇, 0)``.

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
