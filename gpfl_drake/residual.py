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

A learned residual must have been trained on residuals of *that* nominal model: a GP of the full
torque added to the nominal model would count the rigid-body torque twice. :func:`residual_dataset`
records in the data set's metadata ``target = "residual"`` and ``residual_of`` (the nominal model's
fingerprint); training copies the metadata into the model's ``info["dataset_meta"]`` (also in its
model file), and :class:`ResidualInverseDynamics` refuses a learned residual without that record
or with another nominal model's (:func:`nominal_fingerprint_of`).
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


#: The data set metadata key under which :func:`residual_dataset` records the nominal model's
#: fingerprint (with ``target = "residual"``).
RESIDUAL_OF = "residual_of"


def nominal_fingerprint_of(residual) -> str | None:
    """The fingerprint of the nominal model that ``residual`` is a residual of, if recorded; else None.

    A model with a training record (``info``, as :class:`~gpfl_drake.gp_model.GPInverseDynamics`)
    is a residual only if the data it was trained on say so: ``info["dataset_meta"]`` with
    ``target == "residual"`` and ``residual_of`` (written by :func:`residual_dataset`; a model file
    from before ``residual_of`` was written records the nominal's fingerprint as
    ``nominal_fingerprint`` beside ``target == "residual"``). Any other ``nominal_fingerprint`` in
    the data's metadata describes the world the data came from, not a residual, and is not read.
    A model without a training record (an analytic part, such as the friction model) may declare
    ``nominal_fingerprint`` itself.
    """
    info = getattr(residual, "info", None)
    if isinstance(info, dict):
        meta = info.get("dataset_meta")
        if not isinstance(meta, dict) or meta.get("target") != "residual":
            return None
        # files from before residual_of was written record the nominal's fingerprint as nominal_fingerprint
        recorded = meta[RESIDUAL_OF] if RESIDUAL_OF in meta else meta.get("nominal_fingerprint")
    else:
        recorded = getattr(residual, "nominal_fingerprint", None)
    return recorded if isinstance(recorded, str) and recorded else None


def _check_residual_of(nominal: InverseDynamicsModel, residual: InverseDynamicsModel) -> None:
    """Refuse ``residual`` unless it is a residual of ``nominal`` (see :class:`ResidualInverseDynamics`)."""
    recorded = nominal_fingerprint_of(residual)
    ours = nominal.fingerprint or None
    if not isinstance(residual, LearnedInverseDynamicsModel):
        if recorded is not None and ours is not None and recorded != ours:
            raise IncompatibleModelError(f"the residual {type(residual).__name__} was made against another nominal model "
                                         f"(fingerprint {recorded}, this nominal model's {ours})")
        return
    if recorded is None:
        raise IncompatibleModelError(
            f"the residual model {type(residual).__name__} was not trained on residuals of a nominal model: its training record "
            f"names none (recorded fingerprint: none; this nominal model's: {ours or 'none'}). Added to the nominal model, a "
            "model of the full torque counts the rigid-body torque twice. Train the residual with train_residual(data, nominal) "
            "or on residual_dataset(data, nominal); retrain a residual model file that has no such record")
    if ours is None:
        raise IncompatibleModelError(f"the nominal model {type(nominal).__name__} has no fingerprint, so the residual model's "
                                     f"record (trained on residuals of the nominal model with fingerprint {recorded}) cannot be "
                                     "matched to it")
    if recorded != ours:
        raise IncompatibleModelError(f"the residual was learned against another nominal model (fingerprint {recorded}, "
                                     f"this nominal model's {ours}); retrain it on residual_dataset(data, nominal) of this one")


class ResidualInverseDynamics(InverseDynamicsModel):
    """``f = f_nom + f_res``, an :class:`~gpfl_drake.dynamics.InverseDynamicsModel`.

    Parameters
    ----------
    nominal, residual : InverseDynamicsModel
        Of the same joints. A learned residual (a
        :class:`~gpfl_drake.dynamics.LearnedInverseDynamicsModel`, such as a GP) must record that
        it was trained on residuals of this nominal model (:func:`nominal_fingerprint_of`, equal to
        ``nominal.fingerprint``); one that records none (a full-torque model) or another nominal
        model is refused with :class:`~gpfl_drake.dynamics.IncompatibleModelError` naming both
        fingerprints. An analytic residual (not learned from data) that declares a
        ``nominal_fingerprint`` is refused with another nominal model; one that declares none is taken
        as it is.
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
        _check_residual_of(nominal, residual)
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

    The metadata records ``target = "residual"`` and which nominal model the targets are residuals
    of (``residual_of``: its fingerprint), which a model trained on it carries in
    ``info["dataset_meta"]``; the rest of the metadata (the world's description), the robot's
    ``plant_fingerprint`` and ``joint_types`` are kept (the residual is of that robot). Refused for
    a nominal model without a fingerprint (the record could not name it) and for data whose
    torques are residuals already.
    """
    check_protocol(nominal, InverseDynamicsModel, "the nominal model")
    if not isinstance(data, InverseDynamicsDataset):
        raise TypeError(f"data must be an InverseDynamicsDataset, got {type(data).__name__}")
    if tuple(data.joint_names) != tuple(nominal.joint_names):
        raise IncompatibleModelError(f"the data's joints {tuple(data.joint_names)} differ from the nominal model's "
                                     f"{tuple(nominal.joint_names)}")
    if not isinstance(nominal.fingerprint, str) or not nominal.fingerprint:
        raise ValueError(f"the nominal model {type(nominal).__name__} has no fingerprint: a residual data set records which "
                         "nominal model its targets are residuals of, so the nominal model needs one")
    if data.meta.get("target") == "residual":
        before = data.meta.get(RESIDUAL_OF, data.meta.get("nominal_fingerprint"))
        raise ValueError(f"the data set's torques are already residuals (of the nominal model with fingerprint {before}); "
                         "residual_dataset takes measured torques")
    tau_nominal = np.asarray(nominal.inverse_dynamics(data.q, data.v, data.vdot), dtype=float)
    meta = dict(data.meta, target="residual", residual_of=nominal.fingerprint)
    return dataclasses.replace(data, tau=data.tau - tau_nominal, meta=meta)


def train_residual(data: InverseDynamicsDataset, nominal: InverseDynamicsModel, kernel: str = "gip", **training) -> ResidualInverseDynamics:
    """The nominal model plus a GP trained on the residual of ``data`` (:func:`residual_dataset`;
    :func:`gpfl_drake.gp_model.train_inverse_dynamics` with ``training``: ``joint_types``,
    ``options``, ``friction``, ``progress``). The GP's ``info["dataset_meta"]`` records the nominal
    model's fingerprint, in memory and in its model file."""
    return ResidualInverseDynamics(nominal, train_inverse_dynamics(residual_dataset(data, nominal), kernel, **training))
