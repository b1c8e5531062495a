"""Two, four or eight float64 lanes as one value (an LLVM <W x double>) for the SIMD kernels.

Numba leaves LLVM's SLP vectoriser off, and its loop vectoriser does not take the short loops
over a handful of tangent vectors, so kernels/spectrum.py spells its SIMD out with this type:
:func:`vload` / :func:`vstore` move W consecutive float64 of a 1-D C-contiguous array (W = 1,
2 or 4, chosen at compile time by the type of a :func:`lanes_token`; W = 1 is a plain float64),
and ``+ - * /`` (and unary ``-``) act lane by lane, a float operand being broadcast to all lanes.
The pair loops of kernels/contact.py put one Verlet pair in each lane and use the lane-wise
operations of the second part of this module (sqrt, fabs, comparisons giving a Mask, select,
lane insert and extract).  Each lane is computed by exactly the IEEE operations of the scalar
expression (no fused multiply-add, no reassociation), so results are bitwise those of the
scalar code.
"""
from __future__ import annotations

import operator

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic, models, overload, register_model

class VecType(types.Type):
    """width float64 lanes (width 2, 4 or 8)."""

    def __init__(self, width):
        self.width = width
        super().__init__(name=f"Vec{width}")


_TYPES = {w: VecType(w) for w in (2, 4, 8)}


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


def _typed_load(arr, idx, token, width):
    """Signature and codegen of a load of arr[idx : idx + width] (a float64 for width 1)."""
    _check_array(arr)
    if not isinstance(idx, types.Integer):
        raise TypeError("index must be an integer")
    rtype = types.float64 if width == 1 else _TYPES[width]

    def codegen(context, builder, sig, args):
        ptr = _lane_pointer(context, builder, sig.args[0], args[0], args[1])
        if width == 1:
            return builder.load(ptr, align=8, typ=ir.DoubleType())
        ll = ir.VectorType(ir.DoubleType(), width)
        return builder.load(builder.bitcast(ptr, ll.as_pointer()), align=8, typ=ll)

    return rtype(arr, idx, token), codegen


@intrinsic
def vload(typingctx, arr, idx, token):
    """arr[idx : idx + width] as one value (a float64 for width 1; no bounds check)."""
    return _typed_load(arr, idx, token, _width(token))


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


def _binary(op, kind):
    """The intrinsic applying the LLVM instruction ``op`` lane by lane to two values of one
    width of type ``kind`` (VecType for fadd/fsub/fmul/fdiv, MaskType for and_/or_)."""
    @intrinsic
    def impl(typingctx, a, b):
        if not (isinstance(a, kind) and a == b):
            raise TypeError(f"{op}({kind.__name__}, {kind.__name__}) of one width")

        def codegen(context, builder, sig, args):
            return getattr(builder, op)(args[0], args[1])

        return a(a, b), codegen

    return impl


_vadd = _binary("fadd", VecType)
_vsub = _binary("fsub", VecType)
_vmul = _binary("fmul", VecType)
_vdiv = _binary("fdiv", VecType)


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


# --- lane-wise operations for the pair loops of kernels/contact.py (W = 2, 4 or 8 pairs at once)
#
# There one lane is one Verlet pair: the per-pair inputs are gathered lane by lane
# (:func:`vinsert`), Eq. (1) is evaluated for W pairs with the operations below, and the results
# are taken out lane by lane (:func:`vlane`, :func:`mlane`) to be scattered in pair order.  Every
# operation is the one IEEE operation (or exact bit manipulation) of the scalar code, lane by lane.
# The lane loops ``for l in range(W)`` over a constant W are fully unrolled by LLVM, so lane
# indices end up constants (a variable index would cost a round trip through the stack).

class MaskType(types.Type):
    """width booleans, the result of a lane-wise comparison (an LLVM <W x i1>)."""

    def __init__(self, width):
        self.width = width
        super().__init__(name=f"Mask{width}")


_MASKS = {w: MaskType(w) for w in (2, 4, 8)}


@register_model(MaskType)
class _MaskModel(models.PrimitiveModel):
    def __init__(self, dmm, fe_type):
        super().__init__(dmm, fe_type, ir.VectorType(ir.IntType(1), fe_type.width))


def _exact_width(token):
    if not (isinstance(token, types.UniTuple) and token.count in (2, 4, 8)):
        raise TypeError(f"expected a tuple of 2, 4 or 8 floats, got {token}")
    return token.count


def _i32(k):
    return ir.Constant(ir.IntType(32), k)


def _lane_index(builder, idx):
    """A lane index as i32 (a constant after the lane loop is unrolled)."""
    return builder.trunc(idx, ir.IntType(32)) if idx.type.width > 32 else idx


@intrinsic
def vsplat(typingctx, x, token):
    """x (a float) in all len(token) lanes, len(token) = 2, 4 or 8."""
    width = _exact_width(token)
    if not isinstance(x, types.Float):
        raise TypeError("vsplat(float, token)")

    def codegen(context, builder, sig, args):
        return _splat(builder, context.cast(builder, args[0], sig.args[0], types.float64), width)

    return _TYPES[width](x, token), codegen


@intrinsic
def vload_lanes(typingctx, arr, idx, token):
    """arr[idx : idx + len(token)] as one Vec of exactly len(token) = 2, 4 or 8 lanes (unlike
    :func:`vload`, whose width is min(len(token), 4)); no bounds check."""
    return _typed_load(arr, idx, token, _exact_width(token))


@intrinsic
def vinsert(typingctx, v, lane, x):
    """v with lane ``lane`` replaced by the float x (insertelement: the bits of x, unchanged)."""
    if not (isinstance(v, VecType) and isinstance(lane, types.Integer)
            and isinstance(x, types.Float)):
        raise TypeError("vinsert(Vec, integer, float)")

    def codegen(context, builder, sig, args):
        xx = context.cast(builder, args[2], sig.args[2], types.float64)
        return builder.insert_element(args[0], xx, _lane_index(builder, args[1]))

    return v(v, lane, x), codegen


@intrinsic
def vlane(typingctx, v, lane):
    """Lane ``lane`` of v as a float64 (extractelement: its bits, unchanged)."""
    if not (isinstance(v, VecType) and isinstance(lane, types.Integer)):
        raise TypeError("vlane(Vec, integer)")

    def codegen(context, builder, sig, args):
        return builder.extract_element(args[0], _lane_index(builder, args[1]))

    return types.float64(v, lane), codegen


@intrinsic
def vpair(typingctx, x, y):
    """The Vec2 (x, y) of two floats, e.g. a force (fx, fy) to add to a flat (2M,) array at 2 i
    with :func:`vload` / :func:`vstore` (adding both lanes at once is the two scalar additions)."""
    return _vector_of("vpair", (x, y))


def _vector_of(name, floats):
    """Signature and codegen of the Vec of len(floats) lanes holding the given floats, lane k
    the k-th (insertelement: the bits of each, unchanged)."""
    if not all(isinstance(x, types.Float) for x in floats):
        raise TypeError(f"{name}({', '.join(['float'] * len(floats))})")

    def codegen(context, builder, sig, args):
        v = ir.Constant(ir.VectorType(ir.DoubleType(), len(args)), ir.Undefined)
        for k, (arg, ty) in enumerate(zip(args, sig.args)):
            v = builder.insert_element(v, context.cast(builder, arg, ty, types.float64), _i32(k))
        return v

    return _TYPES[len(floats)](*floats), codegen


@intrinsic
def vquad(typingctx, a, b, c, d):
    """The Vec4 (a, b, c, d) of four floats, e.g. a disk's (x, y, vx, vy) or (fx, fy, dfx, dfy)
    for a packed record of kernels/contact.py (lane inserts: the bits of each, unchanged)."""
    return _vector_of("vquad", (a, b, c, d))


def _unary_call(name):
    @intrinsic
    def impl(typingctx, a):
        if not isinstance(a, VecType):
            raise TypeError(f"{name}(Vec)")

        def codegen(context, builder, sig, args):
            ll = args[0].type
            fn = cgutils.get_or_insert_function(
                builder.module, ir.FunctionType(ll, [ll]), f"llvm.{name}.v{ll.count}f64")
            return builder.call(fn, [args[0]])

        return a(a), codegen

    return impl


vsqrt = _unary_call("sqrt")
vsqrt.__doc__ = """Lane-wise square root (llvm.sqrt: correctly rounded, as IEEE 754 requires; so
is the scalar math.sqrt, a libm call that LLVM compiles to the same sqrtsd instruction)."""
vabs = _unary_call("fabs")
vabs.__doc__ = """Lane-wise |x| (llvm.fabs: clears the sign bit, what Numba's scalar abs of a float
does)."""


def _cmp(op):
    @intrinsic
    def impl(typingctx, a, b):
        vec = a if isinstance(a, VecType) else b
        if not (isinstance(vec, VecType) and all(t == vec or isinstance(t, types.Float)
                                                 for t in (a, b))):
            raise TypeError(f"comparison of Vec and Vec or float, got {a}, {b}")

        def codegen(context, builder, sig, args):
            ops = [x if isinstance(t, VecType) else
                   _splat(builder, context.cast(builder, x, t, types.float64), vec.width)
                   for x, t in zip(args, sig.args)]
            return builder.fcmp_ordered(op, ops[0], ops[1])

        return _MASKS[vec.width](a, b), codegen

    return impl


vgt = _cmp(">")
vgt.__doc__ = """Lane-wise a > b (ordered: false where a lane is NaN, as the scalar ``a > b``);
either operand may be a float, broadcast."""
vle = _cmp("<=")
vle.__doc__ = """Lane-wise a <= b (ordered: false where a lane is NaN, as the scalar ``a <= b``)."""
vlt = _cmp("<")
vlt.__doc__ = """Lane-wise a < b (ordered: false where a lane is NaN, as the scalar ``a < b``)."""


@intrinsic
def vselect(typingctx, m, a, b):
    """Lane-wise ``a if m else b`` (the bits of the chosen operand)."""
    if not (isinstance(m, MaskType) and isinstance(a, VecType) and a == b
            and a.width == m.width):
        raise TypeError(f"vselect(Mask, Vec, Vec) of one width, got {m}, {a}, {b}")

    def codegen(context, builder, sig, args):
        return builder.select(args[0], args[1], args[2])

    return a(m, a, b), codegen


def where(cond, a, b):
    """``a if cond else b`` for a bool cond, :func:`vselect` for a Mask (usable in code written
    for both scalars and lanes, e.g. contact.tangent_force)."""
    return a if cond else b


@overload(where, inline="always")
def _ov_where(cond, a, b):
    if isinstance(cond, types.Boolean):
        return lambda cond, a, b: a if cond else b
    if isinstance(cond, MaskType):
        return lambda cond, a, b: vselect(cond, a, b)
    return None


@overload(min)
def _ov_min(a, b):
    """min(Vec, Vec) as Numba's scalar min(a, b) of floats: ``b if b < a else a`` (ordered <),
    lane by lane."""
    if isinstance(a, VecType) and a == b:
        return lambda a, b: vselect(vlt(b, a), b, a)
    return None


@intrinsic
def mlane(typingctx, m, lane):
    """Lane ``lane`` of the mask m as a bool."""
    if not (isinstance(m, MaskType) and isinstance(lane, types.Integer)):
        raise TypeError("mlane(Mask, integer)")

    def codegen(context, builder, sig, args):
        return builder.extract_element(args[0], _lane_index(builder, args[1]))

    return types.boolean(m, lane), codegen


@intrinsic
def mcount(typingctx, m):
    """Number of true lanes of the mask m (int64)."""
    if not isinstance(m, MaskType):
        raise TypeError("mcount(Mask)")

    def codegen(context, builder, sig, args):
        w = sig.args[0].width
        bits = builder.zext(builder.bitcast(args[0], ir.IntType(w)), ir.IntType(64))
        fn = cgutils.get_or_insert_function(
            builder.module, ir.FunctionType(ir.IntType(64), [ir.IntType(64)]), "llvm.ctpop.i64")
        return builder.call(fn, [bits])

    return types.int64(m), codegen


@intrinsic
def many(typingctx, m):
    """Whether any lane of the mask m is true."""
    if not isinstance(m, MaskType):
        raise TypeError("many(Mask)")

    def codegen(context, builder, sig, args):
        w = sig.args[0].width
        bits = builder.bitcast(args[0], ir.IntType(w))
        return builder.icmp_unsigned("!=", bits, ir.Constant(ir.IntType(w), 0))

    return types.boolean(m), codegen


_mand = _binary("and_", MaskType)
_mor = _binary("or_", MaskType)


@intrinsic
def _mnot(typingctx, a):
    def codegen(context, builder, sig, args):
        return builder.not_(args[0])

    return a(a), codegen


@overload(operator.and_)
def _ov_mand(a, b):
    if isinstance(a, MaskType) and a == b:
        return lambda a, b: _mand(a, b)
    return None


@overload(operator.or_)
def _ov_mor(a, b):
    if isinstance(a, MaskType) and a == b:
        return lambda a, b: _mor(a, b)
    return None


@overload(operator.invert)
def _ov_mnot(a):
    if isinstance(a, MaskType):
        return lambda a: _mnot(a)
    return None


@overload(len)
def _ov_len(a):
    """len of a Vec or Mask: its width, a compile-time constant."""
    if isinstance(a, (VecType, MaskType)):
        width = a.width
        return lambda a: width
    return None
