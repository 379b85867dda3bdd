"""A/B of the compiled GIP pass: a git revision's ``gpfl_drake/fastpath/_gipkernel.py`` against the
working tree's (its defaults, or other outputs-per-loop and block sizes), in one process, calls
interleaved (old, new, old, new, ...), on a seeded synthetic GIP posterior of the iiwa's size
(7 revolute joints with friction, N = 5000).

On a shared machine absolute times drift by tens of percent within minutes; the ratio of
interleaved medians does not. Each module is built in memory (no kernel cache) with its own
warm-up, and all get the same training constants (the working tree's evaluator's). Compiled code
also varies from process to process by a few percent (code placement), so compare over several
processes (``--processes``).

    python benchmarks/ab_gip_passes.py                                 # HEAD against the working tree, 3 processes
    python benchmarks/ab_gip_passes.py --rev eb867d3 --evict-mb 4 --variants 2:512 2:256 7:512 2:none

Prints one line per process and round: the medians [µs] and new/old of each variant (``G:B``:
G outputs per loop in one fused loop, all outputs over each block of B training points; ``split:B``: each
output's work on a block in short loops, ``_gipkernel.SPLIT``; ``none``: no blocks;
``G:B:I``: compiled with LLVM's loop interleave fixed at I; ``default``: the working tree's own), one thread, with ``--evict-mb`` MB of other memory read between calls
(what the simulator's own work between control steps does to the caches; 0: warm).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from ab_se_passes import bound_call, interleaved_medians_us, module_at  # benchmarks/ab_se_passes.py (this directory is on sys.path)

ROOT = Path(__file__).resolve().parent.parent
KINDS = ("revolute",) * 7


def synthetic_evaluator(n: int = 7, N: int = 5000, seed: int = 0):
    """A GIPEvaluator over seeded random data and hyperparameters, and its inputs X."""
    import torch

    from gpfl_drake.fastpath import GIPEvaluator
    from gpfl_drake.kernels import GIP

    rng = np.random.default_rng(seed)
    kernel = GIP(KINDS[:n], n, friction=True)
    kernel.load_parameters({k: torch.as_tensor(rng.normal(0.0, 0.5, tuple(t.shape))) for k, t in kernel.named_parameters().items()})
    X = np.hstack([rng.uniform(-2, 2, (N, n)), rng.normal(0, 1, (N, n)), rng.normal(0, 2, (N, n))])
    return GIPEvaluator(kernel, X, rng.normal(0, 1e4, (n, N)), n), X


def _variant(text: str):
    """``(group, block, interleave, split)`` of ``G:B[:I]`` (the fused loop) or ``split:B[:I]``; None for ``default``."""
    if text == "default":
        return None
    group, block, *interleave = text.split(":")
    if len(interleave) > 1:
        raise ValueError(text)
    split = group == "split"
    return 1 if split else int(group), None if block == "none" else int(block), int(interleave[0]) if interleave else None, split


def one_process(rev: str, variants: list[str], rounds: int, calls: int, evict_mb: float) -> None:
    from gpfl_drake.fastpath import _gipkernel as new_kernel
    from gpfl_drake.fastpath import _kernelcache
    from gpfl_drake.fastpath._codegen import CHUNKS

    old_kernel = module_at(rev, "_gipkernel")
    ev, X = synthetic_evaluator()
    n = J = ev.n
    modules = [("old", _kernelcache._run(old_kernel.module_source(KINDS), "ab_old", "<ab old>", cache=False))]
    old_kernel._warm_up(modules[0][1], n)
    from gpfl_drake.fastpath._sekernel import _vector_interleave

    for text in variants:
        parameters = _variant(text)
        source = new_kernel.module_source(KINDS) if parameters is None else new_kernel.module_source(KINDS, *parameters[:2], split=parameters[3])
        module = _kernelcache._run(source, f"ab_{len(modules)}", f"<ab {text}>", cache=False)
        if parameters is not None and parameters[2] is not None:
            with _vector_interleave(parameters[2]):  # LLVM's loop interleave fixed while it compiles
                new_kernel._warm_up(module, n)
        else:
            new_kernel._warm_up(module, n)
        modules.append((text, module))
    q, v = X[3, :n] + 0.05, X[3, n : 2 * n] + 0.05
    named = {"q": q, "v": v, "a": X[3, 2 * n :] + 0.3, "W": ev.W, "S": ev.S, "Cc": ev.Cc, "A": ev.AT, "V": ev.VT, "alpha": ev.alpha,
             "w1": ev.w1, "w2": ev.w2, "sigma0": ev.sigma0, "wa": ev.wa, "F": ev.Fmat}
    bound = [bound_call(m.run_1, named, (CHUNKS + 1, J, n + 3)) for _, m in modules]  # the chunks' sums, the result and its torque

    def components_of(call):  # (M, n, g), from a revision's wrapper that returned them or from one that wrote them in place
        result = call()
        return result if isinstance(result, tuple) else (result[:, :n], result[:, n + 1], result[:, n])

    fns = [lambda call=call: components_of(call) for call in bound]
    ref = fns[0]()
    scale = max(np.abs(part).max() for part in ref)
    diffs = ", ".join(f"{label} {max(np.abs(a - b).max() for a, b in zip(fn(), ref)) / scale:.1e}" for (label, _), fn in zip(modules[1:], fns[1:]))
    print(f"pid {os.getpid()}: max |new − old| / max |old|: {diffs}")
    junk = np.ones(max(1, int(evict_mb * 2**20 / 8)))
    for r in range(rounds):
        med = interleaved_medians_us(fns, calls, junk if evict_mb else None)
        parts = [f"old {med[0]:.1f} µs"] + [f"{label} {m:.1f} µs ({m / med[0]:.3f})" for (label, _), m in zip(modules[1:], med[1:])]
        print(f"pid {os.getpid()} round {r + 1}: " + ", ".join(parts), flush=True)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rev", default="HEAD", help="the git revision whose _gipkernel.py is 'old' (default HEAD)")
    parser.add_argument("--variants", nargs="+", default=["default"], help="G:B[:I] (fused loop, outputs per loop : block size or 'none' [: LLVM loop interleave]), split:B[:I], or 'default'")
    parser.add_argument("--processes", type=int, default=3)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--calls", type=int, default=400, help="calls of each module per round")
    parser.add_argument("--evict-mb", type=float, default=0.0, help="MB of other memory read before each call (0: warm caches)")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if min(args.processes, args.rounds, args.calls) < 1 or args.evict_mb < 0:
        parser.error("--processes, --rounds and --calls must be >= 1, --evict-mb >= 0")
    for text in args.variants:
        try:
            _variant(text)
        except ValueError:
            parser.error(f"--variants: {text!r} is not G:B[:I] (e.g. 2:512, 7:none, 1:512:2), split:B[:I] or 'default'")
    if args.child:
        one_process(args.rev, args.variants, args.rounds, args.calls, args.evict_mb)
        return 0
    for _ in range(args.processes):
        subprocess.run([sys.executable, __file__, "--child", "--rev", args.rev, "--variants", *args.variants, "--rounds", str(args.rounds),
                        "--calls", str(args.calls), "--evict-mb", str(args.evict_mb)], check=True,
                       env={**os.environ, "GPFL_DRAKE_KERNEL_CACHE": "off"})
    return 0


if __name__ == "__main__":
    sys.exit(main())
