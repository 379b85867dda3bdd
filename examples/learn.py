"""Model accuracy of Section V-A: collect training and test data on the simulated iiwa, train SE
and GIP GP models by marginal likelihood, and print the nMSE table next to the paper's.

    python examples/learn.py                 # uses/creates the cache in ./cache
    python examples/learn.py --no-cache --out out/learn
"""

import argparse
import sys
import time
from pathlib import Path

from gpfl_drake.paper.learning import LearningConfig, run_learning
from gpfl_drake.paper.report import nmse_table, write_learning_report
from gpfl_drake.validation import writable_folder


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--kernels", nargs="+", default=["se", "gip"], choices=["se", "gip"])
    p.add_argument("--train-seed", type=int, default=1)
    p.add_argument("--test-seed", type=int, default=2)
    p.add_argument("--data-duration", type=float, default=50.0, help="seconds of data per set (50 → 5,000 samples)")
    p.add_argument("--subset", type=int, default=500, help="points for the hyperparameter search")
    p.add_argument("--iterations", type=int, default=200, help="L-BFGS iterations")
    p.add_argument("--train-amplitude", type=float, default=0.3, help="largest excursion of the data references from q0 [rad]")
    p.add_argument("--noise", type=float, default=0.0, help="torque measurement noise std [N·m]")
    p.add_argument("--no-friction", action="store_true", help="GIP without the viscous-friction term")
    p.add_argument("--cache", type=Path, default=Path("cache"))
    p.add_argument("--no-cache", action="store_true")
    p.add_argument("--out", type=Path, default=Path("out/learn"))
    p.add_argument("--quiet", action="store_true", help="no progress bars or status lines")
    args = p.parse_args(argv)
    try:  # every setting checked before any work: a bad value is a usage error, named
        config = LearningConfig(train_seed=args.train_seed, test_seed=args.test_seed, subset_size=args.subset,
                                max_iterations=args.iterations, torque_noise_std=args.noise, amplitude=args.train_amplitude,
                                duration=args.data_duration, friction=not args.no_friction)
        writable_folder(args.out, "--out")
        if not args.no_cache:
            writable_folder(args.cache, "--cache")
    except (TypeError, ValueError) as exc:
        p.error(str(exc))
    start = time.perf_counter()
    models, evaluations, train = run_learning(config, args.kernels, None if args.no_cache else args.cache,
                                              progress=False if args.quiet else None)
    print("\nnMSE [%] on the test set")
    print(nmse_table({k: ev["nmse"] for k, ev in evaluations.items()}, train.num_joints))
    seconds = time.perf_counter() - start
    written = write_learning_report(config, evaluations, models, args.out, seconds)
    print(f"\nwrote {', '.join(str(p) for p in written)} ({seconds:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
