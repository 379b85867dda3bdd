"""A semi-parametric model: a nominal model plus a learned (or analytic) residual (numpy, no pydrake).

``f(q, q̇, q̈) = f_nom(q, q̇, q̈) + f_res(q, q̇, q̈)``: the nominal rigid-body model a user has (the
URDF's exact inverse dynamics, :class:`~gpfl_drake.plant.ExactInverseDynamics`) and a GP trained
on what it misses, ``τ − τ_nom(q, q̇, q̈)`` (:func:`residual_dataset`, :func:`train_residual`).
Both laws work with it: its components are the sums of the two models' components, so with a GP
residual ``B̂ = B_nom + B̂_res``, ``n̂ = n_nom + n̂_res``, ``ĝ = g_nom + ĝ_res`` (eq. 8-10 applied
to the residual GP). Its step evaluator adds the two models' evaluators (the GP's is the
compiled fast path of :mod:`gpfl_drake.fastpath`).

The same composition serves the oracle of :mod:`gpfl_drake.mismatch`: the true robot's exact
rigid-body model plus its analytic joint friction.
"""

from __future__ import annotations

import numpy as np

from gpfl_drake.data import InverseDynamicsDataset
from gpfl_drake.dynamics import DynamicsComponents, IncompatibleModelError, InverseDynamicsModel, check_vector, components_torque


def nominal_fingerprint_of(residual) -> str | None:
    """The fingerprint of the nominal model a residual was made against, if recorded.

    A GP model records it in its training data's metadata (``info["dataset_meta"]["nominal_fingerprint"]``,
    written by :func:`residual_dataset`); another residual may carry ``nominal_fingerprint`` itself.
    """
    recorded = getattr(residual, "nominal_fingerprint", None)
    if recorded is None:
        recorded = (getattr(residual, "info", None) or {}).get("dataset_meta", {}).get("nominal_fingerprint")
    return recorded or None


class ResidualInverseDynamics:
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
    kernel_name : str or None
        The residual's kernel (``"se"``, ``"gip"``), None for a residual without one.
    """

    def __init__(self, nominal: InverseDynamicsModel, residual: InverseDynamicsModel, fingerprint: str | None = None):
        for what, model in (("nominal", nominal), ("residual", residual)):
            if not isinstance(model, InverseDynamicsModel):
                raise TypeError(f"the {what} model must be an InverseDynamicsModel (gpfl_drake.dynamics), got {type(model).__name__}")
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
        self.kernel_name = getattr(residual, "kernel_name", None)

    def inverse_dynamics(self, q, v, vdot) -> np.ndarray:
        """``τ_nom + τ_res`` for one state ``[n]`` or a batch ``[B, n]``."""
        return np.asarray(self.nominal.inverse_dynamics(q, v, vdot)) + np.asarray(self.residual.inverse_dynamics(q, v, vdot))

    def components(self, q, v) -> DynamicsComponents:
        """The sums of the two models' ``M``, ``n`` and ``g``."""
        n = self.num_joints
        q, v = check_vector(q, n, "q"), check_vector(v, n, "v")
        return _add(self.nominal.components(q, v), self.residual.components(q, v))

    def evaluator(self) -> "_SumStep":
        """The step evaluator: the nominal's plus the residual's (built once, here)."""
        return _SumStep(self.nominal.evaluator(), self.residual.evaluator())


def _add(a: DynamicsComponents, b: DynamicsComponents) -> DynamicsComponents:
    return DynamicsComponents(M=a.M + b.M, n=a.n + b.n, g=a.g + b.g)


class _SumStep:
    """Two step evaluators added (inputs unchecked, as every step evaluator)."""

    def __init__(self, a, b):
        self._a, self._b = a, b

    def inverse_dynamics(self, q, v, vdot):
        return self._a.inverse_dynamics(q, v, vdot) + self._b.inverse_dynamics(q, v, vdot)

    def components(self, q, v):
        return _add(self._a.components(q, v), self._b.components(q, v))

    def components_torque(self, q, v, vdot):
        return components_torque(self._a, q, v, vdot) + components_torque(self._b, q, v, vdot)


def residual_dataset(data: InverseDynamicsDataset, nominal: InverseDynamicsModel) -> InverseDynamicsDataset:
    """``data`` with ``tau`` replaced by the residual ``τ − τ_nom(q, q̇, q̈)``.

    The metadata records the nominal model's fingerprint (``nominal_fingerprint``) and
    ``target = "residual"``; the robot's ``plant_fingerprint`` is kept (the residual is of that robot).
    """
    if tuple(data.joint_names) != tuple(nominal.joint_names):
        raise IncompatibleModelError(f"the data's joints {tuple(data.joint_names)} differ from the nominal model's "
                                     f"{tuple(nominal.joint_names)}")
    tau_nominal = np.asarray(nominal.inverse_dynamics(data.q, data.v, data.vdot), dtype=float)
    meta = dict(data.meta, target="residual", nominal_fingerprint=nominal.fingerprint)
    return InverseDynamicsDataset(data.q, data.v, data.vdot, data.tau - tau_nominal, data.dt, data.joint_names, meta)


def train_residual(data: InverseDynamicsDataset, nominal: InverseDynamicsModel, kernel: str = "gip", **training) -> ResidualInverseDynamics:
    """The nominal model plus a GP trained on the residual of ``data`` (:func:`gpfl_drake.gp_model.train_inverse_dynamics`
    with ``training``: ``joint_types``, ``options``, ``friction``, ``progress``)."""
    from gpfl_drake.gp_model import train_inverse_dynamics

    return ResidualInverseDynamics(nominal, train_inverse_dynamics(residual_dataset(data, nominal), kernel, **training))
