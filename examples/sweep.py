"""Run a sweep spec (sweeps/*.toml): every task once, resumable, on joblib workers, Dask or Ray.

Trains each model of the spec once (or finds it in --cache), runs one task per (model, controller,
experiment, seed), appends each row to OUT/rows.jsonl as it arrives, and prints the failure rates
(95 % Wilson intervals) and steady-state errors; OUT/summary.md has them with a per-seed table,
OUT/boxplot_<experiment>.png the runs. Running it again skips the finished tasks.

    python examples/sweep.py sweeps/claims.toml --workers 2
    python examples/sweep.py sweeps/claims.toml --scheduler tcp://10.0.0.5:8786    # a Dask cluster
    python examples/sweep.py sweeps/claims.toml --backend ray --workers 2
"""

import argparse
import sys
from pathlib import Path

from gpfl_drake.app.cli import configure_logging
from gpfl_drake.sweep import BACKENDS, Engine, SpecError, SweepStopped, load_spec, run_sweep
from gpfl_drake.sweep.summary import per_seed_table, rates_table
from gpfl_drake.validation import writable_folder


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("spec", type=Path, help="the sweep's TOML file")
    p.add_argument("--workers", type=int, default=1, help="local worker processes (joblib, a local Dask cluster or Ray)")
    p.add_argument("--backend", choices=BACKENDS, default=None, help="default: joblib, or dask with --scheduler")
    p.add_argument("--scheduler", default=None, help="address of a running Dask scheduler (or, with --backend ray, a Ray cluster)")
    p.add_argument("--out", type=Path, default=None, help="output folder (default out/sweeps/<spec name>)")
    p.add_argument("--cache", type=Path, default=Path("cache"), help="folder for data sets and model files")
    p.add_argument("--retry-errors", action="store_true", help="run again the tasks whose rows hold an error")
    p.add_argument("--per-seed", action="store_true", help="print the per-seed table too")
    p.add_argument("--quiet", action="store_true", help="no progress bars or status lines")
    args = p.parse_args(argv)
    configure_logging(args.quiet)
    try:  # the spec, the engine and the folders checked before any work
        spec = load_spec(args.spec)
        backend = args.backend or ("dask" if args.scheduler else "joblib")
        engine = Engine(backend, args.workers, args.scheduler)
        out = args.out or Path("out/sweeps") / spec.name
        writable_folder(out, "--out")
        writable_folder(args.cache, "--cache")
    except (SpecError, TypeError, ValueError) as exc:
        p.error(str(exc))
    try:
        report = run_sweep(spec, out, args.cache, engine, progress=False if args.quiet else None, retry_errors=args.retry_errors)
    except KeyboardInterrupt:
        print(f"\ninterrupted: the finished rows are in {out / 'rows.jsonl'}; run the same command to resume", file=sys.stderr)
        return 130
    except SweepStopped as exc:
        print(f"\n{exc}", file=sys.stderr)
        return 1
    print(rates_table(report.rows))
    if args.per_seed:
        print("\n" + per_seed_table(report.rows))
    for row in report.errors:
        print(f"error in {row['label']} {row['config']['experiment']} seed {row['config']['reference_seed']}: "
              f"{row['error']['type']}: {row['error']['message']}", file=sys.stderr)
    print(f"\n{len(report.tasks)} tasks ({report.skipped} done before, {report.executed} run now, {len(report.errors)} errors) "
          f"on {engine.describe()} in {report.seconds:.1f} s; rows in {report.results}, summary in {out / 'summary.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
