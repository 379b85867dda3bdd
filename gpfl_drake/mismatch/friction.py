"""The true robot's joint friction as an inverse-dynamics model (numpy, no pydrake).

:class:`JointFrictionModel` is the analytic part of the oracle of :mod:`gpfl_drake.mismatch`
(:func:`~gpfl_drake.mismatch.world.oracle_model`): the true robot's exact rigid-body model plus
this friction, summed by :class:`~gpfl_drake.residual.ResidualInverseDynamics`. The friction
itself, ``τ_f(q̇) = F_c ∘ tanh(q̇/ε) + F_v ∘ q̇``, is :class:`~gpfl_drake.mismatch.options.JointFriction`.
"""

from __future__ import annotations

import numpy as np

from gpfl_drake.dynamics import DynamicsComponents, InverseDynamicsModel, StepEvaluator, check_vector
from gpfl_drake.mismatch.options import JointFriction


class JointFrictionModel(InverseDynamicsModel):
    """The friction alone as an :class:`~gpfl_drake.dynamics.InverseDynamicsModel`: ``f = τ_f(q̇)``,
    ``M = 0``, ``n = τ_f(q̇)``, ``g = 0``.

    Parameters
    ----------
    friction : JointFriction
        Given for ``len(joint_names)`` joints (or for none).
    joint_names : sequence of str
    fingerprint : str
        The fingerprint of the robot whose friction this is
        (:func:`~gpfl_drake.mismatch.world.true_fingerprint`).
    nominal_fingerprint : str
        The fingerprint of the rigid-body model it is added to; a
        :class:`~gpfl_drake.residual.ResidualInverseDynamics` refuses it with another one.
    """

    def __init__(self, friction: JointFriction, joint_names, fingerprint: str, nominal_fingerprint: str):
        if not isinstance(friction, JointFriction):
            raise TypeError(f"friction must be a gpfl_drake.mismatch.JointFriction, got {friction!r}")
        self.friction = friction
        self.joint_names = tuple(joint_names)
        self.num_joints = len(self.joint_names)
        friction.vectors(self.num_joints)  # friction given for another number of joints is refused here
        self.fingerprint, self.nominal_fingerprint = fingerprint, nominal_fingerprint
        self._step = _FrictionStep(friction, self.num_joints)

    def inverse_dynamics(self, q, v, vdot) -> np.ndarray:
        """``τ_f(q̇)`` [n] at one point (inputs [n] each) or [B, n] for a batch (inputs [B, n] each);
        ``q`` and ``q̈`` are checked, not used."""
        n = self.num_joints
        if np.ndim(v) == 2:
            for name, x in (("q", q), ("v", v), ("vdot", vdot)):
                if np.iscomplexobj(x):
                    raise TypeError(f"{name} is complex; it must be real")
                if np.shape(x) != np.shape(v) or np.shape(x)[1] != n:
                    raise ValueError(f"batched q, v, vdot must share shape (B, {n}); got {np.shape(q)}, {np.shape(v)}, {np.shape(vdot)}")
                if not np.all(np.isfinite(x)):
                    raise ValueError(f"{name} has non-finite entries")
            return self.friction.torque(v)
        return self._step.inverse_dynamics(check_vector(q, n, "q"), check_vector(v, n, "v"), check_vector(vdot, n, "vdot"))

    def components(self, q, v) -> DynamicsComponents:
        """``M = 0`` [n, n], ``n = τ_f(q̇)`` [n], ``g = 0`` [n]."""
        n = self.num_joints
        return self._step.components(check_vector(q, n, "q"), check_vector(v, n, "v"))

    def evaluator(self) -> "_FrictionStep":
        """The unchecked step evaluator (stateless: one serves every controller)."""
        return self._step


class _FrictionStep(StepEvaluator):
    """``τ_f(q̇)`` and its components (inputs unchecked)."""

    def __init__(self, friction: JointFriction, num_joints: int):
        self._torque = friction.torque
        self._zero_M, self._zero = np.zeros((num_joints, num_joints)), np.zeros(num_joints)

    def inverse_dynamics(self, q, v, vdot) -> np.ndarray:
        return self._torque(v)

    def components(self, q, v) -> DynamicsComponents:
        return DynamicsComponents(M=self._zero_M.copy(), n=self._torque(v), g=self._zero.copy())

    def components_torque(self, q, v, vdot) -> np.ndarray:
        """``M vdot + n = τ_f(q̇)`` (``M = 0``), without the product."""
        return self._torque(v)
