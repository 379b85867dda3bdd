"""A controller of the project over Drake's iiwa LCM interface, in torque-only mode.

Waits for lcmt_iiwa_status on IIWA_STATUS, starts the paper's reference from the arm's measured
position (plus --initial-error) after --start-delay seconds, and answers every status with one
torque-only lcmt_iiwa_command on IIWA_COMMAND. The torque is clipped at the robot's effort limits;
without a fresh status for --watchdog seconds the controller commands its safe mode (damping plus
the model's gravity, or damping alone when the arm compensates gravity) and after --stop-after
seconds stops publishing. With --arm-compensates-gravity (the default, as a KUKA in torque mode)
it commands τ − ĝ_arm(q), the arm's model with the configured --payload. Ends after --duration
seconds of reference; --out DIR writes metrics.json (tracking against the reference, the
status-to-command latencies, the safety counters) and figures.

    python examples/iiwa_lcm_controller.py --controller "exact FL" --duration 10
    python examples/iiwa_lcm_controller.py --controller GP-FL-DCE --model cache/model-gip-….npz --out out/lcm
    python examples/iiwa_lcm_controller.py --controller GP-FL-DCE --residual residual.npz   # a residual GP of the URDF model
    python examples/iiwa_lcm_controller.py --controller "ĝ+PD" --model model.npz           # the supervisor's safe mode

Against a mismatch scenario's arm, "exact FL" is nominal FL (the model file's exact model).
docs/robot.md says what to run on the robot PC and on this one, and the safety checklist.
"""

import argparse
import gc
import os
import signal
import sys
from pathlib import Path

import numpy as np
from pydrake.lcm import DrakeLcm

from gpfl_drake.app.cli import add_robot_argument, configure_logging, plant_from_args
from gpfl_drake.app.controllers import EXACT, GP_CONTROLLERS, OPT_IN_CONTROLLERS, exact_model_controller, gp_controller
from gpfl_drake.experiments import TrackingConfig
from gpfl_drake.gp_model import GPInverseDynamics, ModelFileError
from gpfl_drake.lcm.arm import ArmLoad
from gpfl_drake.lcm.messages import COMMAND_CHANNEL, STATUS_CHANNEL
from gpfl_drake.lcm_log import LogRecorder
from gpfl_drake.lcm.controller import ControllerSettings, LcmController, gravity_pd_controller, rt_runtime_us, spin_refusal
from gpfl_drake.plant import ExactInverseDynamics, joint_names, make_controller_plant, plant_fingerprint
from gpfl_drake.residual import ResidualInverseDynamics
from gpfl_drake.validation import writable_folder

#: The supervisor's model-light safe mode, run as a controller of its own.
SAFE_MODE = "ĝ+PD"
CONTROLLERS = (EXACT, *GP_CONTROLLERS, *OPT_IN_CONTROLLERS, SAFE_MODE)


def load_model(args, robot):
    """The model of --model or --residual (None for neither), checked against the robot."""
    plant = make_controller_plant(robot)
    names, fingerprint = joint_names(plant), plant_fingerprint(plant)
    if args.residual is not None:
        residual = GPInverseDynamics.load(args.residual, joint_names=names)
        return ResidualInverseDynamics(ExactInverseDynamics(plant), residual)
    if args.model is not None:
        expected = None if args.model_from_arm else fingerprint
        return GPInverseDynamics.load(args.model, expected_fingerprint=expected, joint_names=names)
    return None


def build_controller(args, robot, config):
    """``(system, label, kernel)`` of --controller."""
    model = load_model(args, robot)
    plant = make_controller_plant(robot)
    names = joint_names(plant)
    own = model is not None and (args.residual is not None or args.model_from_arm)  # a model of the arm itself
    fingerprint = model.fingerprint if own else plant_fingerprint(plant)
    if args.controller == EXACT:
        if model is not None:
            raise ValueError(f"--controller {EXACT!r} uses the model file's exact model; --model and --residual are for the GP controllers")
        return exact_model_controller(config), EXACT, None
    if args.controller == SAFE_MODE:
        model = model if model is not None else ExactInverseDynamics(plant)
        kernel = getattr(model, "kernel_name", None)
        return gravity_pd_controller(model, robot, joint_names=names, plant_fingerprint=fingerprint), SAFE_MODE, kernel
    if model is None:
        raise ValueError(f"--controller {args.controller!r} needs a model: --model FILE (a GP model) or --residual FILE "
                         "(a residual GP of the model file's rigid-body model)")
    system = gp_controller(model, args.controller, config, joint_names=names, plant_fingerprint=fingerprint)
    return system, args.controller, model.kernel_name


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--controller", default=EXACT, choices=CONTROLLERS)
    p.add_argument("--model", type=Path, default=None, help="a GP model file (examples/track.py's cache holds some)")
    p.add_argument("--residual", type=Path, default=None, help="a residual GP model file over the model file's rigid-body model")
    p.add_argument("--model-from-arm", action="store_true",
                   help="accept a --model trained on data from this arm (its fingerprint is not the model file's plant's)")
    add_robot_argument(p)
    p.add_argument("--lcm-url", default="", help="LCM URL (default: LCM's default, or $LCM_DEFAULT_URL)")
    p.add_argument("--duration", type=float, default=10.0, help="reference seconds to run")
    p.add_argument("--seed", type=int, default=0, help="seed of the reference frequencies F_j ~ N(0.5, 1)")
    p.add_argument("--initial-error", type=float, default=0.0, help="e(0) = r(0) − q(0) on every joint [rad]")
    p.add_argument("--amplitude-rate", type=float, default=0.165,
                   help="the reference's amplitude growth [rad/s] (the paper's 0.165; smaller for a long run)")
    p.add_argument("--omega", type=float, default=100.0, help="Kp = ω² I, Kd = 2 ζ ω I [rad/s]")
    p.add_argument("--zeta", type=float, default=2.0)
    p.add_argument("--arm-compensates-gravity", action=argparse.BooleanOptionalAction, default=True,
                   help="the arm adds its own gravity compensation (a KUKA in torque mode does): command τ − ĝ_arm(q)")
    p.add_argument("--payload", type=float, default=0.0, metavar="KG", help="the load configured on the arm [kg]")
    p.add_argument("--payload-com", type=float, nargs=3, default=(0.0, 0.0, 0.0), metavar=("X", "Y", "Z"),
                   help="the configured load's centre of mass in --payload-frame [m]")
    p.add_argument("--payload-frame", default=None, help="the frame the load is fixed to (default: the robot's end-effector frame)")
    p.add_argument("--watchdog", type=float, default=0.02, help="[s] without a fresh status before the safe mode")
    p.add_argument("--stop-after", type=float, default=0.5, help="[s] without a fresh status before publishing stops")
    p.add_argument("--start-delay", type=float, default=0.3,
                   help="[s] after the first status before the first command (drake-iiwa-driver aborts on a command within 0.25 s)")
    p.add_argument("--out", type=Path, default=None, help="write metrics.json and figures here")
    p.add_argument("--log", type=Path, default=None,
                   help="record IIWA_STATUS and IIWA_COMMAND into this LCM log file (gpfl_drake.iiwa_log reads it as a data set)")
    p.add_argument("--spin", action="store_true",
                   help="poll for statuses without blocking: faster answers for a whole core (not under SCHED_FIFO with "
                        "the kernel's real-time throttling on; docs/robot.md)")
    p.add_argument("--quiet", action="store_true", help="only warnings and the summary")
    args = p.parse_args(argv)
    logger = configure_logging(args.quiet)
    try:
        if args.model is not None and args.residual is not None:
            raise ValueError("give --model or --residual, not both")
        robot = plant_from_args(args)
        config = TrackingConfig(duration=args.duration, initial_error=args.initial_error, seed=args.seed, omega=args.omega,
                                zeta=args.zeta, plant=robot)
        settings = ControllerSettings(duration=args.duration, initial_error=args.initial_error, seed=args.seed,
                                      amplitude_rate=args.amplitude_rate,
                                      start_delay=args.start_delay, watchdog=args.watchdog, stop_after=args.stop_after,
                                      arm_compensates_gravity=args.arm_compensates_gravity,
                                      load=ArmLoad(args.payload, tuple(args.payload_com), args.payload_frame))
        if args.out is not None:
            writable_folder(args.out, "--out")
        if args.spin and (why := spin_refusal(os.sched_getscheduler(0), rt_runtime_us())) is not None:
            raise ValueError(f"--spin: {why}")
        system, label, kernel = build_controller(args, robot, config)
        lcm = DrakeLcm(args.lcm_url) if args.lcm_url else DrakeLcm()
        controller = LcmController(lcm, system, robot, settings, label=label, kernel=kernel,
                                   say=logger.warning if args.quiet else logger.info)
    except (OSError, TypeError, ValueError, ModelFileError) as exc:
        p.error(str(exc))
    stopping = []
    signal.signal(signal.SIGTERM, lambda *_: stopping.append("SIGTERM"))
    logger.info(f"{label}: waiting for {args.duration:g} s of statuses on {lcm.get_lcm_url()}")
    recorder = LogRecorder(lcm, args.log, (STATUS_CHANNEL, COMMAND_CHANNEL), overwrite=True) if args.log is not None else None
    gc.collect()
    gc.freeze()  # what exists now is never collected: short collections during the run
    try:
        run = controller.run(stop=lambda: bool(stopping), spin=args.spin)
    except KeyboardInterrupt:
        run = controller.result()
    except ValueError as exc:  # the reference from the measured start leaves the joint limits: nothing was commanded
        logger.error(f"not started: {exc}")
        return 2
    finally:
        if recorder is not None:
            recorder.close()
            logger.info(f"recorded {recorder.events} messages in {recorder.path}")
    metrics = run.metrics()
    lat, c, sat = metrics["latency"], metrics["counters"], run.saturation
    print(f"\n{label} over LCM: {c['answered']} statuses answered in {metrics['duration']:.3f} s; {c['skipped']} skipped, "
          f"{c['gaps']} never received, "
          f"{sum(c['refused'].values())} refused {c['refused'] or ''}, {c['before_start']} before the start")
    if lat["count"]:
        print(f"status → command: median {lat['median_ms']:.3f} ms, p99 {lat['p99_ms']:.3f} ms, max {lat['max_ms']:.3f} ms")
    print(f"torque saturated on {sat['saturated_steps']} of {sat['steps']} steps" +
          (f" (first at t = {sat['intervals'][0][0]:.3f} s)" if sat["intervals"] else ""))
    tracking = metrics["tracking"]
    if tracking is not None and tracking["max_error_after"][0] is not None:
        print(f"max |e| after t = 1 s: {np.degrees(max(tracking['max_error_after'])):.4f} deg (worst joint)")
    for event in run.watchdog[1:]:
        print(f"watchdog: {event['state']} at t = {event['t']}: {event['why']}")
    if args.out is not None:
        print(f"wrote {run.write(args.out)} and figures")
    if run.stopped is not None:
        print(f"stopped: {run.stopped}")
        return 3
    return 0


if __name__ == "__main__":
    sys.exit(main())
