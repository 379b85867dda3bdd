"""Fidelity on wide-excitation data: the nMSE table of SE and GIP trained with the
library's defaults, beside the paper's numbers and the peers' (the authors' GIP with friction,
measured on the same data; GPyTorch's SE-ARD, trained here when GPyTorch is installed), and the
ablation that shows what sets GIP's accuracy.

    python examples/fidelity.py                 # the comparison (cache in ./cache)
    python examples/fidelity.py --ablation      # and the ablation (several minutes per row)
    python examples/fidelity.py --spread        # and the spread of test nMSE over subset seeds
    python examples/fidelity.py --ablation-only --out out/fidelity
    python examples/fidelity.py --lip-only      # LIP against GIP on the default data, N = 500 and 1,000
    python examples/fidelity.py --lip-only --lip-sizes 500 1000 5000
    python examples/fidelity.py --lip-only --lip-data wide    # LIP against GIP on the wide data
    python examples/fidelity.py --lip-tracking --lip-sizes 500 1000   # and their GP-FL / GP-FL-DCE runs, seeds 0-3
    python examples/fidelity.py --noise-rules [--peer-data DIR]   # each joint's noise: likelihood or held-out runs
"""

import argparse
import sys
import time
from pathlib import Path

from gpfl_drake.app.cli import configure_logging
from gpfl_drake.paper.fidelity import (
    ABLATION,
    SPREAD,
    WideData,
    ablation_markdown,
    nmse_markdown,
    run_ablation,
    run_fidelity,
    spread_markdown,
    write_fidelity_report,
)
from gpfl_drake.paper.noise_rule import AUTHORS_GIP_PEER, NOISE_SETS, noise_rule_markdown, peer_sets, run_noise_rules
from gpfl_drake.paper.lip_study import LIPStudy, lip_markdown, run_lip_study, run_lip_tracking, tracking_markdown, write_lip_report
from gpfl_drake.validation import writable_folder


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--train-seed", type=int, default=WideData.train_seed)
    p.add_argument("--test-seed", type=int, default=WideData.test_seed)
    p.add_argument("--ablation", action="store_true", help="also run the ablation")
    p.add_argument("--ablation-only", action="store_true", help="run the ablation, not the comparison")
    p.add_argument("--rows", nargs="+", choices=[v.name for v in ABLATION], metavar="ROW", help="ablation rows to run (default: all)")
    p.add_argument("--spread", action="store_true", help="also run the spread study: SE and GIP over subset seeds, "
                   "before and with the default search (rows are cached)")
    p.add_argument("--spread-rows", nargs="+", choices=[v.name for v in SPREAD], metavar="ROW", help="spread rows to run (default: all)")
    p.add_argument("--lip", action="store_true", help="also run LIP against GIP on the default data (gpfl_drake.paper.lip_study)")
    p.add_argument("--lip-only", action="store_true", help="run only LIP against GIP")
    p.add_argument("--lip-tracking", action="store_true",
                   help="run only the tracking of the LIP study's models (GP-FL, GP-FL-DCE, both experiments, --lip-seeds)")
    p.add_argument("--lip-seeds", type=int, nargs="+", default=[0, 1, 2, 3], metavar="SEED", help="reference seeds of --lip-tracking")
    p.add_argument("--lip-sizes", type=int, nargs="+", default=list(LIPStudy.sizes), metavar="N", help="training-set sizes of the LIP study")
    p.add_argument("--lip-figure", type=Path, default=None, help="where the LIP study's figure goes (default: --out/lip.png)")
    p.add_argument("--lip-data", choices=("default", "wide"), default="default",
                   help="the LIP study's data: the default learning table's, or the wide data of --train-seed/--test-seed "
                        "(then lip-wide.json, lip-wide.md, lip-wide.png)")
    p.add_argument("--noise-rules", action="store_true",
                   help="run only the noise rules' comparison (gpfl_drake.paper.noise_rule) on the wide and default data sets")
    p.add_argument("--peer-data", type=Path, default=None,
                   help="with --noise-rules: a folder with a peer's wide_train.npz and wide_test.npz (arrays q, v, vdot, tau, joint_names)")
    p.add_argument("--no-gpytorch", action="store_true", help="do not train GPyTorch's SE-ARD")
    p.add_argument("--cache", type=Path, default=Path("cache"))
    p.add_argument("--no-cache", action="store_true")
    p.add_argument("--out", type=Path, default=Path("out/fidelity"))
    p.add_argument("--quiet", action="store_true", help="no progress bars or status lines")
    args = p.parse_args(argv)
    configure_logging(args.quiet)
    try:
        data = WideData(train_seed=args.train_seed, test_seed=args.test_seed)
        data.learning_config()  # checks the seeds by name
        study = LIPStudy(sizes=tuple(args.lip_sizes))
        writable_folder(args.out, "--out")
        if not args.no_cache:
            writable_folder(args.cache, "--cache")
        try:
            peer = peer_sets(args.peer_data) if args.peer_data is not None else None
        except ValueError as exc:
            raise ValueError(f"--peer-data {args.peer_data}: {exc}") from None
    except (TypeError, ValueError) as exc:
        p.error(str(exc))
    cache, progress = None if args.no_cache else args.cache, False if args.quiet else None
    start = time.perf_counter()
    if args.noise_rules:
        sets = {**NOISE_SETS, **({"peer": peer} if peer is not None else {})}
        record = run_noise_rules(sets, args.out / "noise_rules.json", cache_dir=cache, progress=progress)
        print("\nnMSE [%] on each set's test data: each joint's noise by marginal likelihood or by held-out runs")
        print(noise_rule_markdown(record, {"peer": ("the authors' GIP + friction", AUTHORS_GIP_PEER)}))
        print(f"wrote {args.out / 'noise_rules.json'} ({time.perf_counter() - start:.0f} s)")
        return 0
    comparison = ablation = spread = None
    if args.lip_tracking:
        tracking = run_lip_tracking(study, tuple(args.lip_seeds), cache, progress)
        print("\nTracking with the LIP study's models (failed runs, worst max |e| for t > 1 s)")
        print(tracking_markdown(tracking))
        written = write_lip_report(args.out, tracking=tracking)
        print(f"wrote {', '.join(str(w) for w in written)} ({time.perf_counter() - start:.0f} s)")
        return 0
    if args.lip or args.lip_only:
        wide = args.lip_data == "wide"
        result = run_lip_study(study, cache, progress, config=data.learning_config() if wide else None)
        title = f"the wide data (seeds {data.train_seed}/{data.test_seed})" if wide else "the default data"
        print(f"\nLIP against GIP on {title}: test nMSE [%], inertia and gravity against Drake")
        print(lip_markdown(result))
        written = write_lip_report(args.out, result, args.lip_figure, name="lip-wide" if wide else "lip", data=title.replace("the ", "", 1))
        print(f"wrote {', '.join(str(w) for w in written)}")
        if args.lip_only:
            return 0
    if not args.ablation_only:
        comparison = run_fidelity(data, cache, progress, gpytorch=not args.no_gpytorch)
        print("\nnMSE [%] on the wide test set")
        print(nmse_markdown(comparison["rows"]))
    if args.ablation or args.ablation_only or args.rows:
        rows = [v for v in ABLATION if not args.rows or v.name in args.rows]
        ablation = run_ablation(data, rows, cache, progress)
        print("\nAblation: nMSE [%] on the wide test set")
        print(ablation_markdown(ablation))
    if args.spread or args.spread_rows:
        spread = run_ablation(data, [v for v in SPREAD if not args.spread_rows or v.name in args.spread_rows], cache, progress)
        print("\nSpread over subset seeds: nMSE [%] on the wide test set")
        print(spread_markdown(spread))
    written = write_fidelity_report(args.out, comparison, ablation, spread)
    print(f"\nwrote {', '.join(str(w) for w in written)} ({time.perf_counter() - start:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
