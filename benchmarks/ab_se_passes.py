"""A/B of the compiled SE passes: a git revision's ``gpfl_drake/fastpath/_sekernel.py`` against the
working tree's, in one process, calls interleaved (old, new, old, new, ...), on a seeded synthetic
posterior of the iiwa's size (7 joints, N = 5000, foldable constants) or a trained model's (``--model``).

On a shared machine absolute times drift by tens of percent within minutes; the ratio of
interleaved medians does not. Each module is built as the evaluator builds it (the revision's own
warm-up, so its own compile settings), in memory (no kernel cache), and both get the same
training constants (the working tree's evaluator's). Compiled code also varies from process to
process by a few percent (code placement), so compare over several processes (``--processes``).

    python benchmarks/ab_se_passes.py                       # HEAD against the working tree, 3 processes
    python benchmarks/ab_se_passes.py --rev 319ed18 --evict-mb 1
    python benchmarks/ab_se_passes.py --processes 1 --evict-mb 4 --dce-blocks 256 512 1024   # and GP-FL-DCE blocked
    python benchmarks/ab_se_passes.py --processes 2 --evict-mb 4 --dce-interleaves 2 8        # and other LLVM interleaves
    python benchmarks/ab_se_passes.py --model cache/model-se-*.npz --evict-mb 4              # the trained model (examples/track.py's cache)

Prints one line per process and round: the medians [µs] and new/old of GP-FL and GP-FL-DCE, one
thread, with ``--evict-mb`` MB of other memory read between calls (what the simulator's own work
between control steps does to the caches; 0: warm).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def synthetic_evaluator(n: int = 7, N: int = 5000, seed: int = 0):
    """An SEEvaluator over seeded random data and hyperparameters (lengthscales around e^1.5)."""
    import torch

    from gpfl_drake.fastpath import SEEvaluator
    from gpfl_drake.kernels import SquaredExponential

    rng = np.random.default_rng(seed)
    kernel = SquaredExponential(range(3 * n), n)
    kernel.load_parameters({k: torch.as_tensor(rng.normal(1.5 if k == "lengthscale" else 0.0, 0.3, tuple(t.shape)))
                            for k, t in kernel.named_parameters().items()})
    X = np.hstack([rng.uniform(-1, 1, (N, n)), rng.normal(0, 1, (N, n)), rng.normal(0, 2, (N, n))])
    return SEEvaluator(kernel, X, rng.normal(0, 1e4, (n, N)), n), X


def module_at(rev: str, name: str):
    """``gpfl_drake/fastpath/<name>.py`` as it is at git revision ``rev``, imported under another
    name, with what it imports from ``_codegen`` (the wrappers around the spans, their buffers'
    shapes) taken from the same revision's ``_codegen.py`` where it has one: the revision's passes
    as they were, whose warm-up then fits its own wrappers."""
    import importlib.util

    def load(file_name: str):
        shown = subprocess.run(["git", "show", f"{rev}:gpfl_drake/fastpath/{file_name}.py"], cwd=ROOT, capture_output=True, text=True)
        if shown.returncode != 0:
            return None
        with tempfile.TemporaryDirectory() as folder:
            path = Path(folder) / f"{file_name.strip('_')}_old.py"
            path.write_text(shown.stdout)
            spec = importlib.util.spec_from_file_location(path.stem, path)
            loaded = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(loaded)
        return loaded

    module = load(name)
    if module is None:
        raise FileNotFoundError(f"gpfl_drake/fastpath/{name}.py is not in revision {rev}")
    codegen = load("_codegen") if name != "_codegen" else None
    if codegen is not None:
        for attribute in ("CHUNKS", "THREADS", "NOINLINE_SOURCE", "VECTORS_512_SOURCE", "check_threads", "chunked"):
            if hasattr(module, attribute) and hasattr(codegen, attribute):
                setattr(module, attribute, getattr(codegen, attribute))
    return module


def bound_call(fn, named: dict, out_shape: tuple):
    """Compiled wrapper ``fn`` as a call without arguments: its parameters taken by name from
    ``named`` (revisions differ in which they take: the acceleration came with the torque formed in
    the pass) and a fresh zeroed ``out`` of ``out_shape`` per call. The call returns what ``fn``
    returns, or ``out[-1]`` where it returns nothing (wrappers that write their result in place,
    into the slot after the chunks'; each revision's wrappers are its own, :func:`module_at`)."""
    code = fn.py_func.__code__
    names = code.co_varnames[: code.co_argcount]
    if names[-1] != "out":
        raise ValueError(f"{fn.__name__}: expected the last parameter to be out, got {names}")
    args = tuple(named[name] for name in names[:-1])

    def call():
        out = np.zeros(out_shape)
        result = fn(*args, out)
        return out[-1] if result is None else result

    return call


def interleaved_medians_us(fns, calls: int, junk=None) -> list[float]:
    """Each of ``fns`` called ``calls`` times, interleaved (one call of each in turn, ``junk.sum()``
    before each call where given); the median of each [µs]."""
    samples = [[] for _ in fns]
    for _ in range(calls):
        for i, fn in enumerate(fns):
            if junk is not None:
                junk.sum()
            start = time.perf_counter()
            fn()
            samples[i].append(time.perf_counter() - start)
    return [float(np.median(s)) * 1e6 for s in samples]


def model_evaluator(path):
    """The SE evaluator of a model file (``model.save``; e.g. examples/track.py's cache/model-se-*.npz)
    and its training inputs: the trained iiwa model's constants instead of the synthetic ones."""
    from gpfl_drake.gp_model import GPInverseDynamics

    model = GPInverseDynamics.load(path)
    if model.kernel_name != "se":
        raise ValueError(f"{path}: an SE model is needed, this one is {model.kernel_name!r}")
    return model.evaluator(), np.asarray(model.posterior.X)


def one_process(rev: str, rounds: int, calls: int, evict_mb: float, dce_blocks=(), dce_interleaves=(), model=None) -> None:
    from gpfl_drake.fastpath import _kernelcache
    from gpfl_drake.fastpath import _sekernel as new_kernel
    from gpfl_drake.fastpath._codegen import CHUNKS

    old_kernel = module_at(rev, "_sekernel")
    ev, X = synthetic_evaluator() if model is None else model_evaluator(model)
    n = J = ev.n
    if not ev.folded:
        raise ValueError("the A/B times the folded SE passes; these training constants are not foldable (_sekernel.foldable)")
    modules = []
    default_interleave = new_kernel.DCE_INTERLEAVE
    variants = [("old", old_kernel, None, None), ("new", new_kernel, None, None), *(("block", new_kernel, b, None) for b in dce_blocks),
                *(("interleave", new_kernel, None, i) for i in dce_interleaves)]
    for label, kernel, block, interleave in variants:
        if interleave is not None:
            new_kernel.DCE_INTERLEAVE = interleave  # read by module_source (in its text) and _warm_up
        try:
            source = kernel.module_source(n, True) if block is None else kernel.module_source(n, True, dce_block=block)
            module = _kernelcache._run(source, f"ab_{label}_{block}_{interleave}", f"<ab {label}>", cache=False)
            kernel._warm_up(module, n, True)
        finally:
            new_kernel.DCE_INTERLEAVE = default_interleave
        modules.append(module)
    q, v, a = X[3, :n] + 0.05, X[3, n : 2 * n] + 0.05, X[3, 2 * n :] + 0.3
    U, la = ev._fl_constants
    _, H, Pn = ev._dce_constants
    named = {"x0": q, "x1": v, "x2": a, "mu": ev.mu, "W": ev.WT, "U": U, "la": la, "H": H, "Pn": Pn}
    junk = np.ones(max(1, int(evict_mb * 2**20 / 8)))
    calls_of = {
        "GP-FL": [bound_call(m.fl_1, named, (CHUNKS + 1, J)) for m in modules],
        "GP-FL-DCE": [bound_call(m.dce_1, named, (CHUNKS + 1, J, n + 3)) for m in modules],  # room for a revision that added the torque
    }
    if all(hasattr(m, "dce_torque_1") for m in modules):  # GP-FL-DCE's torque pass, where both sides have one
        calls_of["GP-FL-DCE torque"] = [bound_call(m.dce_torque_1, named, (CHUNKS + 1, J, 2)) for m in modules]
    fl = [call() for call in calls_of["GP-FL"]]
    dce = [call()[:, : n + 2] for call in calls_of["GP-FL-DCE"]]
    print(f"pid {os.getpid()}: max |new − old| / max |old|: GP-FL {np.max(np.abs(fl[1] - fl[0])) / np.abs(fl[0]).max():.1e}, "
          f"GP-FL-DCE {np.max(np.abs(dce[1] - dce[0])) / np.abs(dce[0]).max():.1e}")
    for r in range(rounds):
        parts = []
        for name, fns in calls_of.items():
            old, new, *others = interleaved_medians_us(fns, calls, junk if evict_mb else None)
            labels = [f"DCE blocks of {b}" for b in dce_blocks] + [f"DCE interleave {i}" for i in dce_interleaves]
            parts.append(f"{name} old {old:.1f} µs, new {new:.1f} µs, new/old {new / old:.3f}"
                         + "".join(f", {label}: {t:.1f} µs ({t / old:.3f})" for label, t in zip(labels, others) if name == "GP-FL-DCE"))
        print(f"pid {os.getpid()} round {r + 1}: " + "; ".join(parts), flush=True)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rev", default="HEAD", help="the git revision whose _sekernel.py is 'old' (default HEAD)")
    parser.add_argument("--processes", type=int, default=3)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--calls", type=int, default=400, help="calls of each module per round")
    parser.add_argument("--evict-mb", type=float, default=0.0, help="MB of other memory read before each call (0: warm caches)")
    parser.add_argument("--dce-blocks", type=int, nargs="*", default=[], metavar="B",
                        help="also time the working tree's GP-FL-DCE span blocked over B training points (every output per block)")
    parser.add_argument("--dce-interleaves", type=int, nargs="*", default=[], metavar="I",
                        help="also time the working tree's GP-FL-DCE span compiled with LLVM's loop interleave fixed at I")
    parser.add_argument("--model", type=Path, default=None,
                        help="time the SE evaluator of this model file (e.g. cache/model-se-*.npz) instead of the synthetic posterior")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if min(args.processes, args.rounds, args.calls) < 1 or args.evict_mb < 0:
        parser.error("--processes, --rounds and --calls must be >= 1, --evict-mb >= 0")
    if args.child:
        one_process(args.rev, args.rounds, args.calls, args.evict_mb, args.dce_blocks, args.dce_interleaves, args.model)
        return 0
    for _ in range(args.processes):
        subprocess.run([sys.executable, __file__, "--child", "--rev", args.rev, "--rounds", str(args.rounds), "--calls", str(args.calls),
                        "--evict-mb", str(args.evict_mb), "--dce-blocks", *map(str, args.dce_blocks),
                        "--dce-interleaves", *map(str, args.dce_interleaves), *(["--model", str(args.model)] if args.model else [])], check=True, env={**os.environ, "GPFL_DRAKE_KERNEL_CACHE": "off"})
    return 0


if __name__ == "__main__":
    sys.exit(main())
