"""Model accuracy of Section V-A: collect training and test data on a simulated arm (default: the iiwa 14), train SE
and GIP GP models by marginal likelihood, and print the nMSE table next to the paper's.

    python examples/learn.py                 # uses/creates the cache in ./cache
    python examples/learn.py --no-cache --out out/learn
    python examples/learn.py --coverage      # the data protocol's rule: coverage of the study's references
    python examples/learn.py --robot panda   # another robot: a shipped one or a YAML description
"""

import argparse
import sys
import time
from pathlib import Path

from gpfl_drake.app.cli import add_robot_argument, configure_logging, plant_from_args
from gpfl_drake.gp_model import FILE_KERNELS, KERNELS
from gpfl_drake.app.learning import add_learning_arguments, learning_from_args, run_learning
from gpfl_drake.paper.report import nmse_table, write_learning_report
from gpfl_drake.paper.study import coverage_report
from gpfl_drake.validation import writable_folder


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--kernels", nargs="+", default=list(KERNELS), choices=list(FILE_KERNELS),
                   help="GP kernels (default %(default)s; lip: the LIP model, LearningConfig's lip_* settings)")
    add_robot_argument(p)
    add_learning_arguments(p)
    p.add_argument("--cache", type=Path, default=Path("cache"))
    p.add_argument("--no-cache", action="store_true")
    p.add_argument("--out", type=Path, default=Path("out/learn"))
    p.add_argument("--quiet", action="store_true", help="no progress bars or status lines")
    p.add_argument("--coverage", action="store_true", help="print how the training data cover the study's references, and stop")
    args = p.parse_args(argv)
    configure_logging(args.quiet)
    try:  # every setting checked before any work: a bad value is a usage error, named
        config = learning_from_args(args, plant_from_args(args))
        writable_folder(args.out, "--out")
        if not args.no_cache:
            writable_folder(args.cache, "--cache")
        if args.coverage:
            print(coverage_report(config))
            return 0
    except (TypeError, ValueError) as exc:
        p.error(str(exc))
    start = time.perf_counter()
    models, evaluations, train = run_learning(config, args.kernels, None if args.no_cache else args.cache,
                                              progress=False if args.quiet else None)
    print("\nnMSE [%] on the test set")
    print(nmse_table({k: ev["nmse"] for k, ev in evaluations.items()}, config.plant.robot))
    seconds = time.perf_counter() - start
    written = write_learning_report(config, evaluations, models, args.out, seconds)
    print(f"\nwrote {', '.join(str(p) for p in written)} ({seconds:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
