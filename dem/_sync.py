"""Atomic integers and a spinning barrier for compiled code (numba has neither).

:func:`dem._kernels.run_parallel` keeps its threads inside one parallel region for a
whole run of steps and meets at :func:`barrier` twice per step: a barrier costs ~0.25 us
here, a fork/join of numba's OpenMP layer ~1.4 us. A barrier needs every thread alive
at once; :func:`rendezvous` checks that before any state is touched and lets the
caller fall back to one thread if the threads do not all turn up.

The counters live in an int64 array ``SYNC`` of :data:`NSYNC` slots, each slot on its
own 64-byte line: ``SYNC[ARRIVED]`` threads at the barrier, ``SYNC[GENERATION]``
barriers completed, ``SYNC[PRESENT]`` threads that joined (negative once abandoned).
"""

from __future__ import annotations

import platform

from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic


ARRIVED = 0
GENERATION = 8
PRESENT = 16
NSYNC = 24

_X86 = platform.machine().lower() in ("x86_64", "amd64", "i386", "i686", "x86")


def _item_pointer(context, builder, aryty, ary, idx):
    arr = context.make_array(aryty)(context, builder, ary)
    return cgutils.get_item_pointer(context, builder, aryty, arr, [idx])


@intrinsic
def atomic_add(typingctx, arr, idx, val):
    """``arr[idx] += val`` atomically (sequentially consistent); returns the old value."""
    sig = types.int64(arr, types.intp, types.int64)

    def codegen(context, builder, signature, args):
        ptr = _item_pointer(context, builder, signature.args[0], args[0], args[1])
        return builder.atomic_rmw("add", ptr, args[2], "seq_cst")

    return sig, codegen


@intrinsic
def atomic_cas(typingctx, arr, idx, expected, new):
    """Set ``arr[idx] = new`` if it equals ``expected`` (atomically); returns the old value."""
    sig = types.int64(arr, types.intp, types.int64, types.int64)

    def codegen(context, builder, signature, args):
        ptr = _item_pointer(context, builder, signature.args[0], args[0], args[1])
        pair = builder.cmpxchg(ptr, args[2], args[3], "seq_cst", "seq_cst")
        return builder.extract_value(pair, 0)

    return sig, codegen


@intrinsic
def atomic_load(typingctx, arr, idx):
    """``arr[idx]`` with acquire ordering (never hoisted out of a spin loop)."""
    sig = types.int64(arr, types.intp)

    def codegen(context, builder, signature, args):
        ptr = _item_pointer(context, builder, signature.args[0], args[0], args[1])
        return builder.load_atomic(ptr, "acquire", 8)

    return sig, codegen


@intrinsic
def cpu_relax(typingctx):
    """The x86 ``pause`` hint inside a spin loop (nothing on other CPUs)."""
    sig = types.void()

    def codegen(context, builder, signature, args):
        if _X86:
            fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.VoidType(), []),
                                                "llvm.x86.sse2.pause")
            builder.call(fn, [])
        return context.get_dummy_value()

    return sig, codegen


@njit(cache=True)
def barrier(SYNC, T):
    """Wait until all T threads have called it (sense by generation count)."""
    gen = atomic_load(SYNC, GENERATION)
    if atomic_add(SYNC, ARRIVED, 1) == T - 1:
        # last to arrive: reset the count, then release the others
        atomic_cas(SYNC, ARRIVED, T, 0)
        atomic_add(SYNC, GENERATION, 1)
        return
    while atomic_load(SYNC, GENERATION) == gen:
        cpu_relax()


@njit(cache=True)
def rendezvous(SYNC, T, max_spins):
    """True once all T threads are present; False (for all) if they did not all come in time.

    A thread that waited ``max_spins`` spins (:data:`dem.config.RENDEZVOUS_SPINS`)
    abandons the meeting by swapping the count for a negative number, so that a late
    thread sees the abandon instead of entering a barrier alone.
    """
    n = atomic_add(SYNC, PRESENT, 1) + 1
    if n <= 0:
        return False
    spins = 0
    while True:
        c = atomic_load(SYNC, PRESENT)
        if c < 0:
            return False
        if c >= T:
            return True
        spins += 1
        if spins > max_spins:
            if atomic_cas(SYNC, PRESENT, c, -(1 << 40)) == c:
                return False
        cpu_relax()
