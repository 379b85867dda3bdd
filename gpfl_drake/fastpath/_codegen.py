"""What the generated SE and GIP modules share: the thread counts a pass may run on, and the
``noinline`` marker that makes one machine-code copy of a span serve every wrapper.

Each pass is a *span* (a loop over a range of training points, generated for the joint count or
joint types) called by two wrappers over the same ``CHUNKS`` fixed chunks, summed in chunk order:
``threads=1`` loops over the chunks on the calling thread, ``threads=2`` hands them to numba's
threads (``prange``). Since both call the same noinline span, they give the same results, bit for
bit.
"""

from __future__ import annotations

#: Fixed number of training-point chunks (summed in order, whatever the threads).
CHUNKS = 2

#: The threads a pass may run on: 1 (the calling thread alone) or 2 (numba's ``prange`` over the chunks).
THREADS = (1, 2)

#: Source of the intrinsic ``noinline()``: called first in a span, it marks that function LLVM
#: ``noinline``, so the serial and the parallel wrapper call one compiled copy of it.
NOINLINE_SOURCE = '''

@intrinsic
def noinline(typingctx):
    """Mark the calling function noinline (one machine-code copy for every caller)."""
    def codegen(context, builder, signature, args):
        builder.function.attributes.add("noinline")
        return context.get_dummy_value()

    return types.none(), codegen
'''


#: Source of the intrinsic ``vectors_512()``: called in a function, it lets LLVM vectorise that
#: function's loops with 512-bit registers where the CPU has AVX-512 (LLVM prefers 256 bits on
#: such CPUs, for the whole process; this is the per-function LLVM attribute
#: ``"prefer-vector-width"="512"``, which llvmlite's attribute list does not name, hence the
#: plain ``set.add``). On CPUs without AVX-512 it changes nothing. Passes use it where it was
#: measured faster (benchmarks/README.md).
VECTORS_512_SOURCE = '''

@intrinsic
def vectors_512(typingctx):
    """Let LLVM use 512-bit vectors in the calling function."""
    def codegen(context, builder, signature, args):
        set.add(builder.function.attributes, '"prefer-vector-width"="512"')
        return context.get_dummy_value()

    return types.none(), codegen
'''


#: Source of the intrinsic ``aligned_stack()``: called in a function, it makes LLVM realign that
#: function's stack to 64 bytes in its prologue (the attribute ``alignstack(64)``). A span that
#: spills 512-bit vectors does so with unaligned moves at offsets from the stack pointer, which the
#: ABI aligns to 16 bytes only: where its spill slots sit across 64-byte lines then depends on the
#: caller's frames. The SE GP-FL span uses it (measured at five caller stack depths, same process:
#: 0.92-0.95 of the unaligned build where that one was at a slow offset, 1.00-1.03 where at a fast
#: one); the GP-FL-DCE spans did not gain from it (benchmarks/README.md).
ALIGNED_STACK_SOURCE = '''

@intrinsic
def aligned_stack(typingctx):
    """Realign the calling function's stack to 64 bytes on entry."""
    def codegen(context, builder, signature, args):
        builder.function.attributes.alignstack = 64
        return context.get_dummy_value()

    return types.none(), codegen
'''


def check_threads(threads) -> int:
    """``threads`` as an int from :data:`THREADS`, else ``ValueError``/``TypeError``."""
    if isinstance(threads, bool) or not isinstance(threads, int):
        raise TypeError(f"threads must be an int, one of {THREADS}; got {threads!r}")
    if threads not in THREADS:
        raise ValueError(f"threads must be one of {THREADS}, got {threads}")
    return threads


def chunked(name: str, span: str, args: str, threads: int, span_args: str | None = None, size_of: str = "U.shape[1]",
            finish: str = "", prologue: str = "") -> str:
    """Source of ``name(args, out)``: ``prologue``, then ``span(span_args, lo, hi, out[i])`` over the
    ``CHUNKS`` fixed chunks of the ``size_of`` training points, the chunk sums added in chunk order
    into ``total = out[CHUNKS]``, then ``finish`` (statements on ``total``). ``threads=2``: the
    chunks are a ``numba.prange``; ``threads=1``: a plain loop.

    ``out`` has ``CHUNKS + 1`` slots, the last for the result: the wrapper allocates nothing for it
    and returns nothing (a returned array is boxed into a new numpy array, ~1 µs of a 1 kHz step;
    the caller reads ``out[CHUNKS]``)."""
    head = "@numba.njit(parallel=True, " if threads == 2 else "@numba.njit("
    loop = "numba.prange" if threads == 2 else "range"
    return f"""

{head}nogil=True, error_model="numpy", cache=CACHE)
def {name}({args}, out):
{prologue}    N = {size_of}
    size = (N + CHUNKS - 1) // CHUNKS
    for i in {loop}(CHUNKS):
        lo = min(i * size, N)
        {span}({span_args or args}, lo, min(lo + size, N), out[i])
    total = out[CHUNKS]
    total[:] = out[0]
    for i in range(1, CHUNKS):
        total += out[i]
{finish}"""
