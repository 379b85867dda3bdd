"""The controller registry: one vocabulary from the names the studies, sweeps and command lines use
to the control laws and systems that implement them.

=========================  ===============================================================
name                       what it builds
=========================  ===============================================================
``"exact FL"``             :func:`exact_model_controller`: Drake's exact inverse dynamics, law ``"fl"``
``"GP-FL"``                ``τ = f̂(q, q̇, a)`` (law ``"fl"``)
``"GP-FL-DCE"``            ``τ = M̂(q) a + n̂(q, q̇)`` (law ``"fl_dce"``)
``"FF-PD"``                ``τ = f̂(r, ṙ, r̈) + Kp e + Kd ė`` at :data:`FF_PD_GAINS` (law ``"ff_pd"``)
``"GP-FL (supervised)"``   GP-FL under the novelty :class:`~gpfl_drake.supervisor.Supervisor`
``"GP-FL-DCE (PD M̂)"``     GP-FL-DCE with M̂ made positive definite at the model's training floor
=========================  ===============================================================

The last two are opt-in (:data:`OPT_IN_CONTROLLERS`): run when named, never by default.
:data:`EXPERIMENTS` names the paper's two experiments by their initial error.
"""

from __future__ import annotations

from gpfl_drake.collection import COLLECTION_PD_GAINS
from gpfl_drake.experiments import TrackingConfig
from gpfl_drake.laws import FeedbackLinearizationDCE
from gpfl_drake.plant import ExactInverseDynamics, make_controller_plant
from gpfl_drake.supervisor import Supervisor, training_pd_floor
from gpfl_drake.systems import ModelBasedController

#: The true-model baseline's name.
EXACT = "exact FL"
#: Controllers run with a learned model by default: name → control law (:mod:`gpfl_drake.laws`).
GP_CONTROLLERS = {"GP-FL": "fl", "GP-FL-DCE": "fl_dce", "FF-PD": "ff_pd"}
#: Opt-in controllers (docs/supervisor.md): GP-FL under the novelty supervisor (its default modes),
#: and GP-FL-DCE with M̂ made positive definite at the floor of the model's own training states.
SUPERVISED, PD_DCE = "GP-FL (supervised)", "GP-FL-DCE (PD M̂)"
OPT_IN_CONTROLLERS = (SUPERVISED, PD_DCE)
#: Joint-space PD gains of the feed-forward + PD comparison [N·m/rad], [N·m·s/rad]: those of the
#: hand-tuned data-collection controller.
FF_PD_GAINS = COLLECTION_PD_GAINS
#: The paper's two experiments: name → initial error on every joint [rad].
EXPERIMENTS = {"no_error": 0.0, "initial_error": 0.1}


def exact_model_controller(config: TrackingConfig = TrackingConfig(), law: str = "fl",
                           model: ExactInverseDynamics | None = None) -> ModelBasedController:
    """The true-model feedback-linearization baseline (Drake's exact inverse dynamics).

    ``model`` reuses an :class:`~gpfl_drake.plant.ExactInverseDynamics` (one per thread); by
    default a new one is made for ``config.plant``.
    """
    model = model if model is not None else ExactInverseDynamics(make_controller_plant(config.plant))
    kp, kd = config.gains()
    name = {"fl": "exact FL controller", "fl_dce": "exact FL-DCE controller", "ff_pd": "exact FF-PD controller"}.get(law)
    return ModelBasedController(model, law, kp, kd, joint_names=model.joint_names, plant_fingerprint=model.fingerprint, name=name)


def gp_controller(model, controller: str, config: TrackingConfig = TrackingConfig(), joint_names=None,
                  plant_fingerprint=None) -> "ModelBasedController | Supervisor":
    """A controller of ``model`` by name (``"GP-FL"``, ``"GP-FL-DCE"``, ``"FF-PD"`` or one of
    :data:`OPT_IN_CONTROLLERS`) with ``config``'s gains.

    A model for another robot than the one ``config`` simulates (other joints, or another
    :func:`~gpfl_drake.plant.plant_fingerprint`) is refused; ``joint_names`` and
    ``plant_fingerprint`` default to those of that plant.
    """
    if controller not in GP_CONTROLLERS and controller not in OPT_IN_CONTROLLERS:
        raise ValueError(f"unknown controller {controller!r}; choose from {sorted(GP_CONTROLLERS) + sorted(OPT_IN_CONTROLLERS)}")
    law = GP_CONTROLLERS.get(controller)
    kp, kd = FF_PD_GAINS if law == "ff_pd" else config.gains()
    name = f"{controller} ({model.kernel_name.upper()})"
    if joint_names is None or plant_fingerprint is None:  # the plant that run_tracking simulates for this config
        exact = ExactInverseDynamics(make_controller_plant(config.plant))
        joint_names = exact.joint_names if joint_names is None else joint_names
        plant_fingerprint = exact.fingerprint if plant_fingerprint is None else plant_fingerprint
    if controller == SUPERVISED:
        return Supervisor(model, kp=kp, kd=kd, period=config.plant.time_step, joint_names=joint_names,
                          plant_fingerprint=plant_fingerprint, name=name)
    if controller == PD_DCE:
        law = FeedbackLinearizationDCE(pd_floor=training_pd_floor(model))
    return ModelBasedController(model, law, kp, kd, joint_names=joint_names, plant_fingerprint=plant_fingerprint, name=name)
