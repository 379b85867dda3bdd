"""The paper's tracking experiments (Section V-B/C) on a simulated arm in Drake (default: the KUKA iiwa 14).

Trains (or reuses from ./cache) SE and GIP GP models of the inverse dynamics, runs GP-FL, GP-FL-DCE
and feed-forward + PD with each, and the exact-model feedback linearization, on the reference
r_j(t) = q0_j + 0.165 t sin(2π F_j t) for 5 s at 1 kHz, (1) with zero initial error and (2) with
0.1 rad on every joint. Prints the results, writes figures (PNG) and metrics (JSON) to --out.

    python examples/track.py
    python examples/track.py --kernels gip --controllers GP-FL --experiments initial_error
    python examples/track.py --exact-only          # only the true-model baseline, no training
    python examples/track.py --robot panda         # another robot: a shipped one or a YAML description
    python examples/track.py --train-amplitude 0.3 --limit-margin 0.2   # the narrow data (±0.3 rad peak)
"""

import argparse
import sys
import time
from pathlib import Path

from pydrake.geometry import StartMeshcat

from gpfl_drake.app.cli import add_robot_argument, configure_logging, plant_from_args
from gpfl_drake.app.controllers import EXPERIMENTS, GP_CONTROLLERS, OPT_IN_CONTROLLERS
from gpfl_drake.gp_model import FILE_KERNELS, KERNELS
from gpfl_drake.app.learning import add_learning_arguments, learning_from_args, load_or_collect, load_or_train
from gpfl_drake.experiments import TrackingConfig, check_fits_in_memory
from gpfl_drake.paper.report import write_tracking_report
from gpfl_drake.paper.study import data_coverage, run_study
from gpfl_drake.plant import ExactInverseDynamics, joint_limits, make_controller_plant
from gpfl_drake.validation import writable_folder


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--kernels", nargs="+", default=list(KERNELS), choices=list(FILE_KERNELS),
                   help="GP kernels (default %(default)s; lip: the LIP model, LearningConfig's lip_* settings)")
    p.add_argument("--controllers", nargs="+", default=list(GP_CONTROLLERS), choices=[*GP_CONTROLLERS, *OPT_IN_CONTROLLERS])
    p.add_argument("--experiments", nargs="+", default=list(EXPERIMENTS), choices=list(EXPERIMENTS))
    p.add_argument("--exact-only", action="store_true", help="run only the exact-model baseline (no GP training)")
    p.add_argument("--seed", type=int, default=0, help="seed of the reference frequencies F_j ~ N(0.5, 1)")
    p.add_argument("--duration", type=float, default=5.0, help="horizon [s]")
    p.add_argument("--omega", type=float, default=100.0,
                   help="Kp = ω² I, Kd = 2 ζ ω I [rad/s]. At most what the 1 ms loop realises: the sampled loop (torque from the "
                        "state at the step, one semi-implicit Euler step of the plant) goes unstable at ω·dt = 2/(ζ + √(ζ² + 1)), "
                        "so ω·dt is kept to half that: ω ≤ 236 rad/s at ζ = 2 (618 at ζ = 0.5); and ω² must not underflow")
    p.add_argument("--zeta", type=float, default=2.0, help="damping ratio ζ of the FL loop (> 0; it sets the largest --omega)")
    add_robot_argument(p)
    add_learning_arguments(p)
    p.add_argument("--cache", type=Path, default=Path("cache"), help="folder for data sets and model files")
    p.add_argument("--no-cache", action="store_true", help="collect and train anew, write nothing to the cache")
    p.add_argument("--out", type=Path, default=Path("out/track"))
    p.add_argument("--meshcat", action="store_true", help="show the runs live in Meshcat, save each as HTML in --out")
    p.add_argument("--quiet", action="store_true", help="no progress bars or status lines")
    args = p.parse_args(argv)
    configure_logging(args.quiet)
    progress = False if args.quiet else None
    start = time.perf_counter()
    try:  # every setting checked before any work: a bad value is a usage error, named
        robot = plant_from_args(args)
        base = TrackingConfig(duration=args.duration, seed=args.seed, omega=args.omega, zeta=args.zeta, plant=robot)
        plant = make_controller_plant(base.plant)
        check_fits_in_memory(base, plant.num_positions())
        base.reference().check_limits(*joint_limits(plant), base.duration)
        learning = learning_from_args(args, robot)
        data_coverage(learning, (args.seed,), base)  # the excitation fits inside the joint limits
        writable_folder(args.out, "--out")
        if not (args.no_cache or args.exact_only):
            writable_folder(args.cache, "--cache")
    except (TypeError, ValueError) as exc:
        p.error(str(exc))
    models, covered = {}, None
    if not args.exact_only:
        cache = None if args.no_cache else args.cache
        train = load_or_collect(learning, "train", cache, progress)
        covered = data_coverage(learning, (args.seed,), base, data=train)
        models = {kernel: load_or_train(learning, kernel, train, cache, progress) for kernel in args.kernels}
    meshcat = StartMeshcat() if args.meshcat else None
    results = run_study(models, args.controllers, args.experiments, base, progress=progress, meshcat=meshcat,
                        recordings=args.out if args.meshcat else None)
    true_model = ExactInverseDynamics(make_controller_plant(base.plant))
    print(write_tracking_report(results, models, true_model, base, args.out, {"seconds": time.perf_counter() - start},
                                learning=learning if models else None, coverage=covered))
    print(f"\nwrote figures and {args.out / 'metrics.json'} in {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
