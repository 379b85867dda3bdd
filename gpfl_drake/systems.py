"""Drake systems: the reference source and the model-based controllers.

One controller family, :class:`ModelBasedController`, takes any :class:`InverseDynamicsModel`
and a control law; GP-FL, GP-FL-DCE, the feed-forward + PD comparison and the exact-model baseline
differ only in the model and the law. Ports follow Drake's ``InverseDynamicsController``:
``estimated_state`` [q, v], ``desired_state`` [r, ṙ], ``desired_acceleration`` r̈ in,
``generalized_force`` τ out. The output is direct feedthrough: with a discrete plant the torque
applied over step n is computed from the state at step n (no added delay).
"""

from __future__ import annotations


import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from gpfl_drake.dynamics import InverseDynamicsModel, all_finite
from gpfl_drake.validation import integer, real


def pd_gains(omega: float = 100.0, zeta: float = 2.0, num_joints: int = 7) -> tuple[np.ndarray, np.ndarray]:
    """``Kp = ω² I`` and ``Kd = 2 ζ ω I`` as diagonal vectors (paper Section II-A)."""
    omega, zeta = real(omega, "omega", positive=True), real(zeta, "zeta", positive=True)
    num_joints = integer(num_joints, "num_joints", minimum=1)
    return np.full(num_joints, omega**2), np.full(num_joints, 2.0 * zeta * omega)


def _resolve_gains(kp, kd, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Both gains given, or neither (then ω = 100, ζ = 2); checked to be positive vectors of size n."""
    if kp is None and kd is None:
        return pd_gains(num_joints=n)
    if kp is None or kd is None:
        raise ValueError("give both kp and kd, or neither (then ω = 100, ζ = 2)")
    return _check_gains(kp, kd, n)


def _check_robot(model, joint_names, plant_fingerprint) -> None:
    """Refuse a model for another robot: other joints, or another plant fingerprint (when both the
    caller and the model know one; see :func:`gpfl_drake.plant.plant_fingerprint`)."""
    if joint_names is not None and tuple(joint_names) != tuple(model.joint_names):
        raise ValueError(f"the model's joints {tuple(model.joint_names)} do not match the plant's joints {tuple(joint_names)}")
    if plant_fingerprint is not None:
        if not isinstance(plant_fingerprint, str):
            raise TypeError(f"plant_fingerprint must be a str (gpfl_drake.plant.plant_fingerprint(plant)), got {plant_fingerprint!r}")
        theirs = getattr(model, "fingerprint", "")
        if theirs and theirs != plant_fingerprint:
            raise ValueError(f"the model was trained on another robot or plant configuration (fingerprint {theirs[:12]}…, "
                             f"this plant's {plant_fingerprint[:12]}…): other masses, damping or rotor-inertia options")


def _law(law):
    if isinstance(law, str):
        return make_law(law)
    if not (hasattr(law, "torque") and hasattr(law, "name")):
        raise TypeError(f"law must be one of {sorted(LAWS)} or a law object with torque() and name; got {law!r}")
    return law


def _check_gains(kp, kd, n: int) -> tuple[np.ndarray, np.ndarray]:
    out = []
    for name, k in (("kp", kp), ("kd", kd)):
        dtype = np.asarray(k).dtype
        if dtype == bool or not (np.issubdtype(dtype, np.integer) or np.issubdtype(dtype, np.floating)):
            raise TypeError(f"{name} must be a number or a vector of numbers, got {k!r}")
        k = np.broadcast_to(np.asarray(k, dtype=float), (n,)).copy() if np.ndim(k) == 0 else np.asarray(k, dtype=float)
        if k.shape != (n,):
            raise ValueError(f"{name} must be a scalar or have shape ({n},), got {k.shape}")
        if not np.all(np.isfinite(k) & (k > 0)):
            raise ValueError(f"{name} must be positive and finite, got {k}")
        out.append(k)
    return out[0], out[1]


# ----------------------------------------------------------------------------------------------
# Control laws: small strategies, each one formula.


class FeedbackLinearization:
    """GP-FL (paper eq. 11): ``τ = f̂(q, q̇, a)``, ``a = r̈ + Kp e + Kd ė``, ``e = r − q``.

    With Drake's exact model this is the true-model feedback linearization of eq. 2.
    """

    name = "FL"

    def torque(self, model, q, v, r, rd, rdd, kp, kd):
        a = rdd + kp * (r - q) + kd * (rd - v)
        return model.inverse_dynamics(q, v, a)

    def torque_std(self, model, q, v, r, rd, rdd, kp, kd):
        a = rdd + kp * (r - q) + kd * (rd - v)
        return model.torque_std(q, v, a)


class FeedbackLinearizationDCE:
    """GP-FL-DCE (paper eq. 12): ``τ = B̂(q) a + n̂(q, q̇)`` with the estimated components."""

    name = "FL-DCE"

    def torque(self, model, q, v, r, rd, rdd, kp, kd):
        a = rdd + kp * (r - q) + kd * (rd - v)
        return model.components(q, v).torque(a)

    def torque_std(self, model, q, v, r, rd, rdd, kp, kd):
        a = rdd + kp * (r - q) + kd * (rd - v)
        return model.dce_torque_std(q, v, a)


class FeedforwardPD:
    """The scheme the paper argues against: ``τ = f̂(r, ṙ, r̈) + Kp e + Kd ė`` (decentralized PD).

    Its ``kp``, ``kd`` are joint-space stiffness [N·m/rad] and damping [N·m·s/rad], not the
    acceleration-level gains of the FL laws.
    """

    name = "FF-PD"

    def torque(self, model, q, v, r, rd, rdd, kp, kd):
        return model.inverse_dynamics(r, rd, rdd) + kp * (r - q) + kd * (rd - v)

    def torque_std(self, model, q, v, r, rd, rdd, kp, kd):
        return model.torque_std(r, rd, rdd)  # the PD part is deterministic


LAWS = {"fl": FeedbackLinearization, "fl_dce": FeedbackLinearizationDCE, "ff_pd": FeedforwardPD}


def make_law(name: str):
    """A control law by name: one of ``"fl"``, ``"fl_dce"``, ``"ff_pd"``."""
    try:
        return LAWS[name]()
    except KeyError:
        raise ValueError(f"unknown control law {name!r}; choose one of {sorted(LAWS)}") from None


# ----------------------------------------------------------------------------------------------


class ModelBasedController(LeafSystem):
    """Torque controller ``τ = law(model, q, q̇, r, ṙ, r̈)`` as a Drake LeafSystem.

    Parameters
    ----------
    model : InverseDynamicsModel
        A fitted GP, Drake's exact dynamics, or anything with ``inverse_dynamics`` and ``components``.
    law : str or law object
        ``"fl"`` (GP-FL / exact FL), ``"fl_dce"`` (GP-FL-DCE) or ``"ff_pd"``.
    kp, kd : float or array_like [n]
        Positive gains; for the FL laws use :func:`pd_gains` (ω = 100, ζ = 2 by default).
    joint_names : sequence of str, optional
        The plant's joints (``gpfl_drake.plant.joint_names(plant)``); a model for other joints is
        refused here, when the system is built.
    plant_fingerprint : str, optional
        ``gpfl_drake.plant.plant_fingerprint(plant)``; a GP model trained on a plant with another
        fingerprint (an iiwa7 has the iiwa14's joint names) is refused here too.

    Raises RuntimeError during simulation if the state or the computed torque is not finite.

    The system holds only configuration. The GP models keep no per-call state (their fast
    evaluators allocate their own small outputs), so one GP controller may serve several contexts
    and threads (see :mod:`gpfl_drake.fastpath` for the one numba condition); Drake's exact model (:class:`gpfl_drake.plant.ExactInverseDynamics`) reuses one
    plant context, so give each thread its own exact-model controller.
    """

    def __init__(self, model: InverseDynamicsModel, law="fl", kp=None, kd=None, joint_names=None, name=None,
                 plant_fingerprint=None):
        super().__init__()
        if not isinstance(model, InverseDynamicsModel):
            raise TypeError(f"model must provide inverse_dynamics(), components(), num_joints and joint_names; got {type(model).__name__}")
        n = model.num_joints
        _check_robot(model, joint_names, plant_fingerprint)
        self._law = _law(law)
        self._kp, self._kd = _resolve_gains(kp, kd, n)
        self._model = model
        if hasattr(model, "fast_evaluator"):
            model.fast_evaluator()  # build the structured evaluator now, not inside the first step
        self._n = n
        self.set_name(name or f"{self._law.name} controller")
        self._x = self.DeclareVectorInputPort("estimated_state", 2 * n)
        self._xd = self.DeclareVectorInputPort("desired_state", 2 * n)
        self._ad = self.DeclareVectorInputPort("desired_acceleration", n)
        self.DeclareVectorOutputPort("generalized_force", n, self._CalcTorque)

    @property
    def model(self):
        return self._model

    @property
    def law(self):
        return self._law

    def _CalcTorque(self, context, output: BasicVector):
        n = self._n
        x = self._x.Eval(context)
        xd = self._xd.Eval(context)
        rdd = self._ad.Eval(context)
        if not (all_finite(x) and all_finite(xd) and all_finite(rdd)):
            for port, value in (("estimated_state", x), ("desired_state", xd), ("desired_acceleration", rdd)):
                if not all_finite(value):
                    raise RuntimeError(f"{self.get_name()}: input port {port} is not finite at t = {context.get_time()}: {value}")
        tau = self._law.torque(self._model, x[:n], x[n:], xd[:n], xd[n:], rdd, self._kp, self._kd)
        if not all_finite(tau):
            raise RuntimeError(f"{self.get_name()}: computed torque is not finite at t = {context.get_time()}: {tau}")
        output.SetFromVector(tau)


class ReferenceSource(LeafSystem):
    """A trajectory as a Drake source: ``desired_state`` = [r, ṙ], ``desired_acceleration`` = r̈.

    ``trajectory`` is any object with ``evaluate(t) -> (r, rd, rdd)`` and ``num_joints``
    (see :mod:`gpfl_drake.trajectories`). The trajectory is evaluated once per time, into a cache
    entry that both output ports read.
    """

    def __init__(self, trajectory, name: str = "reference"):
        super().__init__()
        if not (callable(getattr(trajectory, "evaluate", None)) and hasattr(trajectory, "num_joints")):
            raise TypeError(f"trajectory must have evaluate(t) -> (r, ṙ, r̈) and num_joints; got {trajectory!r}")
        self._trajectory = trajectory
        n = integer(trajectory.num_joints, "trajectory.num_joints", minimum=1)
        self.set_name(name)
        self._sample = self.DeclareCacheEntry(
            "reference sample [r, ṙ, r̈]",
            ValueProducer(allocate=AbstractValue.Make(np.zeros(3 * n)).Clone, calc=self._CalcSample),
            {self.time_ticket()},
        )
        ticket = {self._sample.ticket()}
        self.DeclareVectorOutputPort("desired_state", 2 * n, self._CalcState, ticket)
        self.DeclareVectorOutputPort("desired_acceleration", n, self._CalcAcceleration, ticket)
        self._n = n

    @property
    def trajectory(self):
        return self._trajectory

    def _CalcSample(self, context, value):
        t = context.get_time()
        parts = self._trajectory.evaluate(t)
        shape = (self._n,)
        if len(parts) != 3 or any(np.shape(p) != shape for p in parts):
            raise RuntimeError(f"{self.get_name()}: trajectory.evaluate({t}) must return (r, ṙ, r̈), each of shape {shape}; "
                               f"got shapes {[np.shape(p) for p in parts]}")
        value.set_value(np.concatenate(parts))

    def _CalcState(self, context, output):
        output.SetFromVector(self._sample.Eval(context)[: 2 * self._n])

    def _CalcAcceleration(self, context, output):
        output.SetFromVector(self._sample.Eval(context)[2 * self._n :])


class TorqueUncertainty(LeafSystem):
    """The GP's predictive std of a controller's commanded torque, at a lower rate.

    Same inputs as :class:`ModelBasedController`; output ``torque_std`` [n] holds the posterior
    standard deviation of the torque that ``law`` commands (GP-FL: of ``f̂(q, q̇, a)``; GP-FL-DCE:
    of ``B̂(q) a + n̂(q, q̇)`` with the joint covariance of its ``n + 2`` GP values; FF-PD: of
    ``f̂(r, ṙ, r̈)``). It is recomputed by a periodic discrete update every ``period`` seconds and
    held in between (zero before the first update at t = 0), so it never runs inside the
    controller's output evaluation. Each update costs O(N²) per joint (see the README); the O(N³)
    factorization it needs is done here, when the system is built. Wire it beside the controller,
    to the same input signals. ``joint_names`` and ``plant_fingerprint`` refuse a model for another
    robot, as in :class:`ModelBasedController`.
    """

    def __init__(self, model, law="fl", kp=None, kd=None, period: float = 0.02, joint_names=None, name=None,
                 plant_fingerprint=None):
        super().__init__()
        self._law = _law(law)
        needs = "dce_torque_std" if isinstance(self._law, FeedbackLinearizationDCE) else "torque_std"
        if not hasattr(model, needs):
            raise TypeError(f"{type(model).__name__} has no predictive uncertainty ({needs}); it needs a GP model")
        real(period, "period", positive=True)
        n = model.num_joints
        _check_robot(model, joint_names, plant_fingerprint)
        self._kp, self._kd = _resolve_gains(kp, kd, n)
        self._model, self._n = model, n
        if hasattr(model, "posterior"):
            model.posterior.factor()
        self.set_name(name or f"{self._law.name} torque std")
        self._x = self.DeclareVectorInputPort("estimated_state", 2 * n)
        self._xd = self.DeclareVectorInputPort("desired_state", 2 * n)
        self._ad = self.DeclareVectorInputPort("desired_acceleration", n)
        self._state = self.DeclareDiscreteState(n)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._Update)
        self.DeclareStateOutputPort("torque_std", self._state)

    def _Update(self, context, discrete_state):
        n = self._n
        x, xd, rdd = self._x.Eval(context), self._xd.Eval(context), self._ad.Eval(context)
        std = self._law.torque_std(self._model, x[:n], x[n:], xd[:n], xd[n:], rdd, self._kp, self._kd)
        discrete_state.get_mutable_vector().SetFromVector(std)
