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

from gpfl_drake.dynamics import (InverseDynamicsModel, ProbabilisticInverseDynamicsModel, StepEvaluator, all_finite, check_compatible,
                                 check_protocol, missing_members)
from gpfl_drake.laws import make_law, resolve_gains
from gpfl_drake.validation import integer, real


class ModelBasedController(LeafSystem):
    """Torque controller ``τ = law(model, q, q̇, r, ṙ, r̈)`` as a Drake LeafSystem.

    Parameters
    ----------
    model : InverseDynamicsModel
        A fitted GP, Drake's exact dynamics, or any :class:`~gpfl_drake.dynamics.InverseDynamicsModel`;
        the controller takes its step evaluator (``model.evaluator()``, a
        :class:`~gpfl_drake.dynamics.StepEvaluator`) once, here. A model or evaluator that lacks a
        member of its protocol is refused here, naming the members.
    law : str or law object
        ``"fl"`` (GP-FL / exact FL), ``"fl_dce"`` (GP-FL-DCE) or ``"ff_pd"`` (:mod:`gpfl_drake.laws`).
    kp, kd : float or array_like [n]
        Positive gains; for the FL laws use :func:`gpfl_drake.laws.pd_gains` (ω = 100, ζ = 2 by default).
    joint_names : sequence of str, optional
        The plant's joints (``gpfl_drake.plant.joint_names(plant)``); a model for other joints is
        refused here, when the system is built.
    plant_fingerprint : str, optional
        ``gpfl_drake.plant.plant_fingerprint(plant)``; a GP model trained on a plant with another
        fingerprint (an iiwa7 has the iiwa14's joint names) is refused here too.

    Raises RuntimeError during simulation if an input or the computed torque is not finite. The
    inputs are checked once per step, here; the evaluator checks nothing again.

    The system holds only configuration. The GP models keep no per-call state (their fast
    evaluators allocate their own small outputs), so one GP controller may serve several contexts
    and threads (see :mod:`gpfl_drake.fastpath` for the one numba condition); Drake's exact model
    (:class:`gpfl_drake.plant.ExactInverseDynamics`) reuses one plant context, so give each thread
    its own exact-model controller.
    """

    def __init__(self, model: InverseDynamicsModel, law="fl", kp=None, kd=None, joint_names=None, name=None,
                 plant_fingerprint=None):
        super().__init__()
        check_protocol(model, InverseDynamicsModel, "model")
        n = model.num_joints
        check_compatible(model, joint_names, plant_fingerprint)
        self._law = make_law(law)
        self._kp, self._kd = resolve_gains(kp, kd, n)
        self._model = model
        self._evaluator = model.evaluator()  # built (and compiled) now, not inside the first step
        check_protocol(self._evaluator, StepEvaluator, f"the step evaluator of {type(model).__name__}")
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
        try:
            tau = self._law.torque(self._evaluator, x[:n], x[n:], xd[:n], xd[n:], rdd, self._kp, self._kd)
        except ArithmeticError as exc:  # an evaluator's intermediate overflowed on a finite but extreme input
            raise RuntimeError(f"{self.get_name()}: the torque cannot be computed at t = {context.get_time()} "
                               f"(state {x}, reference {xd}, {rdd}): {exc}") from exc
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
    of ``M̂(q) a + n̂(q, q̇)`` with the joint covariance of its ``n + 2`` GP values; FF-PD: of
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
        self._law = make_law(law)
        if not callable(getattr(self._law, "torque_std", None)):
            raise TypeError(f"law {self._law.name} has no torque_std(); it cannot report an uncertainty")
        missing = missing_members(model, ProbabilisticInverseDynamicsModel)
        if missing:
            raise TypeError(f"{type(model).__name__} has no predictive uncertainty (it has no {', '.join(missing)} of "
                            f"gpfl_drake.dynamics.ProbabilisticInverseDynamicsModel); it needs a GP model")
        real(period, "period", positive=True)
        n = model.num_joints
        check_compatible(model, joint_names, plant_fingerprint)
        self._kp, self._kd = resolve_gains(kp, kd, n)
        self._model, self._n = model, n
        model.prepare_uncertainty()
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
        for port, value in (("estimated_state", x), ("desired_state", xd), ("desired_acceleration", rdd)):
            if not all_finite(value):
                raise RuntimeError(f"{self.get_name()}: input port {port} is not finite at t = {context.get_time()}: {value}")
        std = self._law.torque_std(self._model, x[:n], x[n:], xd[:n], xd[n:], rdd, self._kp, self._kd)
        if not all_finite(std):
            raise RuntimeError(f"{self.get_name()}: the torque std is not finite at t = {context.get_time()} "
                               f"(state {x}, reference {xd}, {rdd}): {std}")
        discrete_state.get_mutable_vector().SetFromVector(std)
