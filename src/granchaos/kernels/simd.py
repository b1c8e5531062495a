"""Two or four float64 lanes as one value (an LLVM <W x double>) for the k-vector kernels.

Numba leaves LLVM's SLP vectoriser off, and its loop vectoriser does not take the short loops
over a handful of tangent vectors, so kernels/spectrum.py spells its SIMD out with this type:
:func:`vload` / :func:`vstore` move W consecutive float64 of a 1-D C-contiguous array (W = 1,
2 or 4, chosen at compile time by the type of a :func:`lanes_token`; W = 1 is a plain float64),
and ``+ - * /`` (and unary ``-``) act lane by lane, a float operand being broadcast to all lanes.
Each lane is computed by exactly the IEEE operations of the scalar expression (no fused
multiply-add, no reassociation), so results are bitwise those of the scalar code.
"""
from __future__ import annotations

import operator

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic, models, overload, register_model

class VecType(types.Type):
    """width float64 lanes (width 2 or 4)."""

    def __init__(self, width):
        self.width = width
        super().__init__(name=f"Vec{width}")


_TYPES = {w: VecType(w) for w in (2, 4)}


@register_model(VecType)
class _VecModel(models.PrimitiveModel):
    def __init__(self, dmm, fe_type):
        super().__init__(dmm, fe_type, ir.VectorType(ir.DoubleType(), fe_type.width))


def lanes_token(width: int) -> tuple:
    """A tuple of width zeros: passed to :func:`vload` (and through the kernels that call it),
    its length, part of its Numba type, selects the lane width min(width, 4) at compile time
    (the kernels of kernels/spectrum.py also read the number of vectors per row from it)."""
    return (0.0,) * width


def _width(token):
    if not (isinstance(token, types.UniTuple) and token.count in (1, 2, 4, 8, 16)):
        raise TypeError(f"expected a lanes token (a tuple of 1, 2, 4, 8 or 16 floats), got {token}")
    return min(token.count, 4)


def _check_array(arr):
    if not (isinstance(arr, types.Array) and arr.ndim == 1 and arr.dtype == types.float64
            and arr.layout == "C"):
        raise TypeError(f"expected a 1-D C-contiguous float64 array, got {arr}")


def _lane_pointer(context, builder, aryty, ary, idx):
    data = context.make_array(aryty)(context, builder, ary).data
    return cgutils.gep(builder, data, idx, inbounds=True)


@intrinsic
def vload(typingctx, arr, idx, token):
    """arr[idx : idx + width] as one value (a float64 for width 1; no bounds check)."""
    _check_array(arr)
    if not isinstance(idx, types.Integer):
        raise TypeError("index must be an integer")
    width = _width(token)
    rtype = types.float64 if width == 1 else _TYPES[width]

    def codegen(context, builder, sig, args):
        ptr = _lane_pointer(context, builder, sig.args[0], args[0], args[1])
        if width == 1:
            return builder.load(ptr, align=8, typ=ir.DoubleType())
        ll = ir.VectorType(ir.DoubleType(), width)
        return builder.load(builder.bitcast(ptr, ll.as_pointer()), align=8, typ=ll)

    return rtype(arr, idx, token), codegen


@intrinsic
def vstore(typingctx, arr, idx, val):
    """arr[idx : idx + width] = val (width from val's type, 1 for a float; no bounds check)."""
    _check_array(arr)
    if not (isinstance(idx, types.Integer) and (val in _TYPES.values() or val == types.float64)):
        raise TypeError(f"vstore(array, integer, Vec or float64), got {val}")

    def codegen(context, builder, sig, args):
        ptr = _lane_pointer(context, builder, sig.args[0], args[0], args[1])
        ll = args[2].type
        builder.store(args[2], builder.bitcast(ptr, ll.as_pointer()), align=8)
        return context.get_dummy_value()

    return types.none(arr, idx, val), codegen


def _splat(builder, x, width):
    ll = ir.VectorType(ir.DoubleType(), width)
    v = builder.insert_element(ir.Constant(ll, ir.Undefined), x, ir.Constant(ir.IntType(32), 0))
    return builder.shuffle_vector(v, ir.Constant(ll, ir.Undefined),
                                  ir.Constant(ir.VectorType(ir.IntType(32), width),
                                              [0] * width))


@intrinsic
def _vsplat(typingctx, x, like):
    def codegen(context, builder, sig, args):
        xx = context.cast(builder, args[0], sig.args[0], types.float64)
        return _splat(builder, xx, sig.args[1].width)

    return like(x, like), codegen


def _binary(op):
    @intrinsic
    def impl(typingctx, a, b):
        if not (isinstance(a, VecType) and a == b):
            raise TypeError(f"{op}(Vec, Vec) of one width")

        def codegen(context, builder, sig, args):
            return getattr(builder, op)(args[0], args[1])

        return a(a, b), codegen

    return impl


_vadd = _binary("fadd")
_vsub = _binary("fsub")
_vmul = _binary("fmul")
_vdiv = _binary("fdiv")


@intrinsic
def _vneg(typingctx, a):
    def codegen(context, builder, sig, args):
        return builder.fneg(args[0])

    return a(a), codegen


def _overload_binary(operator_fn, vector_fn):
    @overload(operator_fn)
    def _ov(a, b):
        if isinstance(a, VecType) and a == b:
            return lambda a, b: vector_fn(a, b)
        if isinstance(a, VecType) and isinstance(b, types.Float):
            return lambda a, b: vector_fn(a, _vsplat(b, a))
        if isinstance(a, types.Float) and isinstance(b, VecType):
            return lambda a, b: vector_fn(_vsplat(a, b), b)
        return None


_overload_binary(operator.add, _vadd)
_overload_binary(operator.sub, _vsub)
_overload_binary(operator.mul, _vmul)
_overload_binary(operator.truediv, _vdiv)


@overload(operator.neg)
def _ov_neg(a):
    if isinstance(a, VecType):
        return lambda a: _vneg(a)
    return None
