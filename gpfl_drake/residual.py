"""A semi-parametric model: a nominal model plus a learned (or analytic) residual (numpy, no pydrake).

``f(q, q̇, q̈) = f_nom(q, q̇, q̈) + f_res(q, q̇, q̈)``: the nominal rigid-body model a user has (the
URDF's exact inverse dynamics, :class:`~gpfl_drake.plant.ExactInverseDynamics`) and a GP trained
on what it misses, ``τ − τ_nom(q, q̇, q̈)`` (:func:`residual_dataset`, :func:`train_residual`).
Both laws work with it: its components are the sums of the two models' components, so with a GP
residual ``M̂ = M_nom + M̂_res``, ``n̂ = n_nom + n̂_res``, ``ĝ = g_nom + ĝ_res`` (eq. 8-10 applied
to the residual GP). Its step evaluator adds the two models' evaluators (the GP's is the
compiled fast path of :mod:`gpfl_drake.fastpath`). With a learned residual the sum is a
:class:`~gpfl_drake.dynamics.LearnedInverseDynamicsModel` too: its training inputs are the
residual GP's, so the novelty score and the supervisor work with it.

The same composition serves the oracle of :mod:`gpfl_drake.mismatch`: the true robot's exact
rigid-body model plus its analytic joint friction (:class:`~gpfl_drake.mismatch.friction.JointFrictionModel`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from gpfl_drake.data import InverseDynamicsDataset
from gpfl_drake.dynamics import (
    DynamicsComponents,
    IncompatibleModelError,
    InverseDynamicsModel,
    LearnedInverseDynamicsModel,
    StepEvaluator,
    check_protocol,
    check_vector,
)
from gpfl_drake.gp_model import train_inverse_dynamics


def nominal_fingerprint_of(residual) -> str | None:
    """The fingerprint of the nominal model a residual was made against, if recorded.

    A GP model records it in its training data's metadata (``info["dataset_meta"]["nominal_fingerprint"]``,
    written by :func:`residual_dataset`); another residual may carry ``nominal_fingerprint`` itself.
    """
    recorded = getattr(residual, "nominal_fingerprint", None)
    if recorded is None:
        recorded = (getattr(residual, "info", None) or {}).get("dataset_meta", {}).get("nominal_fingerprint")
    return recorded or None


class ResidualInverseDynamics(InverseDynamicsModel):
    """``f = f_nom + f_res``, an :class:`~gpfl_drake.dynamics.InverseDynamicsModel`.

    Parameters
    ----------
    nominal, residual : InverseDynamicsModel
        Of the same joints. A residual that records the nominal model it was learned against
        (:func:`nominal_fingerprint_of`) is refused with another nominal model.
    fingerprint : str, optional
        The robot this sum describes; default the residual's (a GP residual trained on the true
        robot carries that robot's fingerprint).

    Attributes
    ----------
    training_inputs : ndarray [N, 3n]
        The residual's training inputs, when the residual is a
        :class:`~gpfl_drake.dynamics.LearnedInverseDynamicsModel`; otherwise (an analytic residual)
        there is no such attribute, and the sum is not a learned model.
    kernel_name : str
        The residual's kernel (``"se"``, ``"gip"``), likewise only for a learned residual.
    """

    def __init__(self, nominal: InverseDynamicsModel, residual: InverseDynamicsModel, fingerprint: str | None = None):
        check_protocol(nominal, InverseDynamicsModel, "the nominal model")
        check_protocol(residual, InverseDynamicsModel, "the residual model")
        if tuple(nominal.joint_names) != tuple(residual.joint_names):
            raise IncompatibleModelError(f"the residual's joints {tuple(residual.joint_names)} differ from the nominal model's "
                                         f"{tuple(nominal.joint_names)}")
        recorded = nominal_fingerprint_of(residual)
        if recorded is not None and nominal.fingerprint and recorded != nominal.fingerprint:
            raise IncompatibleModelError(f"the residual was learned against another nominal model (fingerprint {recorded[:12]}…, "
                                         f"this nominal model's {nominal.fingerprint[:12]}…)")
        self.nominal, self.residual = nominal, residual
        self.joint_names = tuple(nominal.joint_names)
        self.num_joints = nominal.num_joints
        self.fingerprint = residual.fingerprint if fingerprint is None else fingerprint
        self._learned = isinstance(residual, LearnedInverseDynamicsModel)

    def _learned_residual(self, name: str) -> LearnedInverseDynamicsModel:
        if not self._learned:
            raise AttributeError(f"{name}: the residual {type(self.residual).__name__} is not learned from data")
        return self.residual

    @property
    def training_inputs(self) -> np.ndarray:
        """The residual's training inputs ``X = [q, q̇, q̈]`` [N, 3n] (AttributeError for an analytic residual)."""
        return self._learned_residual("training_inputs").training_inputs

    @property
    def kernel_name(self) -> str:
        """The residual's kernel name (AttributeError for an analytic residual)."""
        return self._learned_residual("kernel_name").kernel_name

    def inverse_dynamics(self, q, v, vdot) -> np.ndarray:
        """``τ_nom + τ_res`` for one state ``[n]`` or a batch ``[B, n]``."""
        return np.asarray(self.nominal.inverse_dynamics(q, v, vdot)) + np.asarray(self.residual.inverse_dynamics(q, v, vdot))

    def components(self, q, v) -> DynamicsComponents:
        """The sums of the two models' ``M``, ``n`` and ``g``."""
        n = self.num_joints
        q, v = check_vector(q, n, "q"), check_vector(v, n, "v")
        return _add(self.nominal.components(q, v), self.residual.components(q, v))

    def components_torque(self, q, v, vdot) -> np.ndarray:
        """``M̂ vdot + n̂`` [n]: the sum of the two models' own ``components_torque``."""
        return self.nominal.components_torque(q, v, vdot) + self.residual.components_torque(q, v, vdot)

    def evaluator(self) -> "_SumStep":
        """The step evaluator: the nominal's plus the residual's (built once, here)."""
        return _SumStep(self.nominal.evaluator(), self.residual.evaluator())


def _add(a: DynamicsComponents, b: DynamicsComponents) -> DynamicsComponents:
    return DynamicsComponents(M=a.M + b.M, n=a.n + b.n, g=a.g + b.g)


class _SumStep(StepEvaluator):
    """Two step evaluators added (inputs unchecked, as every step evaluator)."""

    def __init__(self, a: StepEvaluator, b: StepEvaluator):
        self._a, self._b = a, b

    def inverse_dynamics(self, q, v, vdot):
        return self._a.inverse_dynamics(q, v, vdot) + self._b.inverse_dynamics(q, v, vdot)

    def components(self, q, v):
        return _add(self._a.components(q, v), self._b.components(q, v))

    def components_torque(self, q, v, vdot):
        return self._a.components_torque(q, v, vdot) + self._b.components_torque(q, v, vdot)


def residual_dataset(data: InverseDynamicsDataset, nominal: InverseDynamicsModel) -> InverseDynamicsDataset:
    """``data`` with ``tau`` replaced by the residual ``τ − τ_nom(q, q̇, q̈)``.

    The metadata records the nominal model's fingerprint (``nominal_fingerprint``) and
    ``target = "residual"``; the robot's ``plant_fingerprint`` and ``joint_types`` are kept (the
    residual is of that robot).
    """
    if tuple(data.joint_names) != tuple(nominal.joint_names):
        raise IncompatibleModelError(f"the data's joints {tuple(data.joint_names)} differ from the nominal model's "
                                     f"{tuple(nominal.joint_names)}")
    tau_nominal = np.asarray(nominal.inverse_dynamics(data.q, data.v, data.vdot), dtype=float)
    meta = dict(data.meta, target="residual", nominal_fingerprint=nominal.fingerprint)
    return dataclasses.replace(data, tau=data.tau - tau_nominal, meta=meta)


def train_residual(data: InverseDynamicsDataset, nominal: InverseDynamicsModel, kernel: str = "gip", **training) -> ResidualInverseDynamics:
    """The nominal model plus a GP trained on the residual of ``data`` (:func:`gpfl_drake.gp_model.train_inverse_dynamics`
    with ``training``: ``joint_types``, ``options``, ``friction``, ``progress``)."""
    return ResidualInverseDynamics(nominal, train_inverse_dynamics(residual_dataset(data, nominal), kernel, **training))
