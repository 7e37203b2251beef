"""Raw memory and C calls inside numba kernels: an address (int64) as a typed array view, and
DAQP's two per-step C functions called through their addresses.

The fused step (:mod:`mgddf_pin.step.compiled.fused`) reads the controller's buffers through a table
of addresses (one int64 array) instead of a dozen array arguments: numba's dispatcher checks
each argument's type on every call (~60 ns an array), and the table is one argument. A C
function called through an address (rather than a ``ctypes`` object, whose argument check costs
~1 us a call, or one baked into the code, which cannot be cached on disk) costs one indirect
call. These are unsafe in the C sense: the caller keeps every addressed buffer alive and of the
shape it says (:class:`~mgddf_pin.step.compiled.fused.FusedStep` holds them).
"""

from __future__ import annotations

from llvmlite import ir
from numba import carray, njit, types
from numba.extending import intrinsic


def _pointer_cast(item: types.Type):
    """An intrinsic ``address (int64) -> (item *) address``."""

    @intrinsic
    def cast(typingctx, address):
        sig = types.CPointer(item)(types.int64)

        def codegen(context, builder, signature, args):
            return builder.inttoptr(args[0], context.get_value_type(signature.return_type))

        return sig, codegen

    return cast


_f64_pointer = _pointer_cast(types.float64)
_i32_pointer = _pointer_cast(types.int32)
_i64_pointer = _pointer_cast(types.int64)
_b_pointer = _pointer_cast(types.boolean)  # numpy's one-byte booleans


@njit(cache=True, inline="always")
def b_view(address, size):
    """The ``size`` booleans at ``address`` as a 1-D array (no copy)."""
    return carray(_b_pointer(address), (size,))


@njit(cache=True, inline="always")
def f64_view(address, size):
    """The ``size`` float64 values at ``address`` as a 1-D array (no copy)."""
    return carray(_f64_pointer(address), (size,))


@njit(cache=True, inline="always")
def i32_view(address, size):
    """The ``size`` int32 values at ``address`` as a 1-D array (no copy)."""
    return carray(_i32_pointer(address), (size,))


@intrinsic
def call_i_ipp(typingctx, function, a, b, c):
    """``((int (*)(int, void *, void *)) function)(a, b, c)``: DAQP's ``daqp_update_ldp``."""
    sig = types.int32(types.int64, types.int32, types.int64, types.int64)

    def codegen(context, builder, signature, args):
        i32, p = ir.IntType(32), ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(i32, [i32, p, p])
        fn = builder.inttoptr(args[0], fnty.as_pointer())
        return builder.call(fn, [args[1], builder.inttoptr(args[2], p),
                                 builder.inttoptr(args[3], p)])

    return sig, codegen


@intrinsic
def call_v_pp(typingctx, function, a, b):
    """``((void (*)(void *, void *)) function)(a, b)``: DAQP's ``daqp_solve``."""
    sig = types.void(types.int64, types.int64, types.int64)

    def codegen(context, builder, signature, args):
        p = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.VoidType(), [p, p])
        fn = builder.inttoptr(args[0], fnty.as_pointer())
        builder.call(fn, [builder.inttoptr(args[1], p), builder.inttoptr(args[2], p)])
        return context.get_dummy_value()

    return sig, codegen


@njit(cache=True, inline="always")
def f64_view2(address, rows, cols):
    """The ``rows * cols`` float64 values at ``address`` as a C-ordered (rows, cols) array."""
    return carray(_f64_pointer(address), (rows, cols))


@njit(cache=True, inline="always")
def i64_view(address, size):
    """The ``size`` int64 values at ``address`` as a 1-D array (no copy)."""
    return carray(_i64_pointer(address), (size,))


@njit(cache=True, inline="always")
def i64_view2(address, rows, cols):
    """The ``rows * cols`` int64 values at ``address`` as a C-ordered (rows, cols) array."""
    return carray(_i64_pointer(address), (rows, cols))


@njit(cache=True, inline="always")
def f64_view3(address, a, b, c):
    """The ``a * b * c`` float64 values at ``address`` as a C-ordered (a, b, c) array."""
    return carray(_f64_pointer(address), (a, b, c))
