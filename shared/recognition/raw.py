"""Unowned array views for the recognition kernels (numba intrinsics).

numba reference-counts every array it passes around (an atomic increment and decrement each
time an inlined helper receives one), and its ``reshape``/``view`` go through a runtime helper.
The kernels therefore re-wrap their input buffers once per call as ``numba.carray`` views of raw
pointers: they carry no reference count (the caller keeps the buffers alive for the call) and
cost nothing to build.

Usage (inside numba code)::

    prefix = numba.carray(cast(address(tab, nbits), np.int32), (j, nb + 1, cells + 1))
"""

from __future__ import annotations

from numba.core import types
from numba.core.extending import intrinsic


@intrinsic
def address(typingctx, arr, offset):
    """Pointer to element ``offset`` of the C-contiguous array ``arr`` (no bounds check)."""
    if not isinstance(arr, types.Array) or not isinstance(offset, types.Integer):
        return None
    sig = types.CPointer(arr.dtype)(arr, offset)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, value=args[0])
        return builder.gep(ary.data, [args[1]])

    return sig, codegen


@intrinsic
def cast(typingctx, ptr, dtype):
    """Reinterpret a pointer as pointing to ``dtype`` (e.g. np.int32, np.float64)."""
    if not isinstance(ptr, types.CPointer) or not isinstance(dtype, types.NumberClass):
        return None
    target = dtype.dtype
    sig = types.CPointer(target)(ptr, dtype)

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], context.get_value_type(target).as_pointer())

    return sig, codegen
