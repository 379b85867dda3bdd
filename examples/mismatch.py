"""GP control when the nominal model is wrong: the study of docs/mismatch.md.

On a true robot that differs from its model file, collects data, fits SE and GIP models black-box
and residual (over the model file's rigid-body model), scores them, and runs nominal FL, oracle FL,
GP-FL, GP-FL-DCE and FF-PD in the paper's two experiments at several ω. Prints the tables, writes
mismatch.json and steady_state_vs_omega.png to --out.

The default is the iiwa 14 scenario (--scenario default: a 5 kg payload, joint friction, link
masses ±15 %, noisy sensors; gpfl_drake.mismatch.default_robot), whose link names and friction are
the iiwa 14's. --scenario payload is a payload alone on the end-effector frame of any robot (a third
of its rated payload unless --payload says otherwise; gpfl_drake.mismatch.payload_robot).

    python examples/mismatch.py
    python examples/mismatch.py --robot panda --scenario payload   # 1 kg on the Panda's flange
    python examples/mismatch.py --payload-sweep     # also: against payload mass, 0 to the rated payload (longer)
    python examples/mismatch.py --ablation --targets  # the levers one at a time; the chosen model on both iiwa 14 scenarios
    python examples/mismatch.py --targets --target-variant lip   # the same with a LIP residual
"""

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

from gpfl_drake.app.cli import add_robot_argument, configure_logging, plant_from_args
from gpfl_drake.experiments import check_fits_in_memory
from gpfl_drake.gp_model import FILE_KERNELS, KERNELS
from gpfl_drake.mismatch.ablation import TARGET_VARIANTS, check_scenarios, run_ablation, run_targets
from gpfl_drake.mismatch.options import PAYLOAD_FRACTION, PAYLOAD_LIMIT_FACTOR, default_robot, payload_robot
from gpfl_drake.mismatch.report import write_ablation_report, write_payload_report, write_study_report, write_target_report
from gpfl_drake.mismatch.study import MismatchConfig, payload_sweep, run_mismatch_study, sweep_masses, with_payload_mass
from gpfl_drake.mismatch.world import check_fits
from gpfl_drake.plant import joint_limits, make_controller_plant
from gpfl_drake.validation import writable_folder

#: --scenario: the iiwa 14 study's scenario, or a payload alone on any robot.
SCENARIO_CHOICES = ("default", "payload")


def true_robot(args, plant):
    """The true robot of --scenario, --payload and --friction-scale on the robot of ``plant``."""
    if args.scenario == "default":
        return default_robot(5.0 if args.payload is None else args.payload, args.friction_scale)
    if args.friction_scale != 1.0:
        raise ValueError("--friction-scale applies to --scenario default only (--scenario payload has no friction)")
    if args.payload is None:
        return payload_robot(plant.robot)
    return payload_robot(mass=args.payload)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_robot_argument(p)
    p.add_argument("--scenario", choices=SCENARIO_CHOICES, default="default",
                   help="default: the iiwa 14 scenario (its link names; refused on a robot without them); payload: a payload "
                        "alone on the robot's end-effector frame, any robot")
    p.add_argument("--payload", type=float, default=None,
                   help=f"payload mass [kg] of the true robot, at most {PAYLOAD_LIMIT_FACTOR:g} times the robot's rated payload "
                        f"(default: 5 for --scenario default, {PAYLOAD_FRACTION:.3g} of the rated payload for --scenario payload)")
    p.add_argument("--friction-scale", type=float, default=1.0,
                   help="times the identified friction of Stürz et al. (2017) (--scenario default); refused where a joint's "
                        "friction exceeds its effort limit")
    p.add_argument("--omegas", type=float, nargs="+", default=[10.0, 30.0, 100.0],
                   help="ω of the FL gains [rad/s] (must hold 100); each at most what the 1 ms loop realises, half the ω at which "
                        "the sampled loop goes unstable (ω·dt = 2/(ζ + √(ζ² + 1))): 236 rad/s at ζ = 2")
    p.add_argument("--low-omega", type=float, default=10.0, help="the compliant ω of the summary table")
    p.add_argument("--kernels", nargs="+", default=list(KERNELS), choices=list(FILE_KERNELS),
                   help="GP kernels of the study (default %(default)s; lip: one LIP GP, its search on --subset points)")
    p.add_argument("--train-duration", type=float, default=15.0, help="seconds of training data (100 samples per s)")
    p.add_argument("--test-duration", type=float, default=10.0)
    p.add_argument("--subset", type=int, default=250, help="points for the hyperparameter search")
    p.add_argument("--iterations", type=int, default=50, help="L-BFGS iterations")
    p.add_argument("--horizon", type=float, default=5.0,
                   help="tracking horizon [s]; the paper's reference must stay inside the joint limits over it, and its logs fit in memory")
    p.add_argument("--payload-sweep", action="store_true", help="also sweep the payload mass (default --masses)")
    p.add_argument("--masses", type=float, nargs="+", default=None,
                   help="payload masses of --payload-sweep [kg], none twice (default 0, 1/4, 1/2, 3/4 and 1 times the robot's "
                        "rated payload: 0 to 14 kg on the iiwa 14)")
    p.add_argument("--ablation", action="store_true", help="only the ablation of the levers (ablation.json, mismatch_ablation.png)")
    p.add_argument("--targets", action="store_true", help="only the chosen model against nominal FL on both scenarios (targets.json)")
    p.add_argument("--target-variant", choices=list(TARGET_VARIANTS), default="chosen",
                   help="--targets with the chosen model (GIP residual; targets.json) or a LIP residual on the same data "
                        "(targets-lip.json, mismatch_targets-lip.png)")
    p.add_argument("--cache", type=Path, default=Path("cache/mismatch"), help="data sets and models of --ablation/--targets")
    p.add_argument("--out", type=Path, default=Path("out/mismatch"))
    p.add_argument("--quiet", action="store_true", help="no progress bars or status lines")
    args = p.parse_args(argv)
    configure_logging(args.quiet)
    progress = False if args.quiet else None
    start = time.perf_counter()
    try:  # every setting checked before any work: a bad value is a usage error, named
        plant_options = plant_from_args(args)
        if args.ablation or args.targets:
            check_scenarios(plant_options)
        robot = true_robot(args, plant_options)
        try:
            check_fits(robot, plant_options)
        except ValueError as exc:
            what = "an iiwa 14 scenario" if args.scenario == "default" else "a payload"
            raise ValueError(f"--scenario {args.scenario} ({what}) does not fit --robot {args.robot}: {exc}") from None
        config = MismatchConfig(robot=robot, plant=plant_options, omegas=tuple(args.omegas),
                                low_omega=args.low_omega, kernels=tuple(args.kernels), train_duration=args.train_duration,
                                test_duration=args.test_duration, subset_size=args.subset, max_iterations=args.iterations,
                                horizon=args.horizon)
        plant = make_controller_plant(config.plant)
        tracking = config.tracking(100.0)
        try:
            check_fits_in_memory(tracking, plant.num_positions())
            tracking.reference().check_limits(*joint_limits(plant), config.horizon)
        except ValueError as exc:
            raise ValueError(f"--horizon {args.horizon:g}: {exc}") from None
        if args.payload_sweep:
            try:
                args.masses = list(sweep_masses(config.plant)) if args.masses is None else args.masses
            except ValueError as exc:
                raise ValueError(f"--payload-sweep: {exc} (--masses)") from None
            masses = []
            for m in args.masses:
                try:
                    heavier = with_payload_mass(config.robot, m)
                    check_fits(heavier, config.plant)
                    masses.append(heavier.payload.mass)
                except ValueError as exc:
                    raise ValueError(f"--masses {m:g}: {exc}") from None
            repeated = sorted({m for m in masses if masses.count(m) > 1})
            if repeated:
                raise ValueError(f"--masses names {', '.join(f'{m:g}' for m in repeated)} kg more than once")
        writable_folder(args.out, "--out")
    except (TypeError, ValueError) as exc:
        p.error(str(exc))
    if args.ablation or args.targets:  # the ablation's and targets' runs, resumed from --out and --cache
        if args.ablation:
            print(write_ablation_report(run_ablation(args.out, args.cache, plant=plant_options, progress=progress), args.out))
        if args.targets:
            name = "targets" if args.target_variant == "chosen" else f"targets-{args.target_variant}"
            record = run_targets(args.out, args.cache, TARGET_VARIANTS[args.target_variant], plant=plant_options, progress=progress, name=name)
            print(write_target_report(record, args.out, name))
        return 0
    print(write_study_report(run_mismatch_study(config, progress), args.out))
    if args.payload_sweep:
        sweep_config = replace(config, omegas=tuple(sorted({args.low_omega, 100.0})))
        print(write_payload_report(payload_sweep(sweep_config, args.masses, progress=progress), args.out))
    print(f"\nwrote {args.out} in {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
