# SPDX-License-Identifier: MIT
"""A traced JAX function as an ONNX graph, for the exported observer step (``lgp export --format
onnx``): the function's jaxpr is walked once, every value that does not depend on the inputs is
computed now (constant folding: the posterior's weights, the kernel's scales, the data), calls
are inlined, ``scan`` loops over a fixed length are unrolled, and what is left becomes ONNX
operators in float64. Dead code (what the graph's outputs do not need) is dropped before the
graph is written.

Two substitutions keep the graph in float64 where onnxruntime has no float64 kernel or ONNX no
operator:

* ``atan``: onnxruntime's ``Atan`` is float32 only; it is computed as 4·atan(t) after two
  half-angle reductions (|t| ≤ tan(π/16)) by its odd series to 13 terms (below 1e-17 relative).
* a linear solve (``jnp.linalg.solve``: LU with pivoting, which ONNX has no operator for) is
  Gauss-Jordan elimination without pivoting, unrolled over the n ≤ 7 rows: exact in exact
  arithmetic and stable for the symmetric positive definite matrices the observers solve with
  (M̂, K₂ + Σ_τ); a solve of another matrix must not go through this converter.

Anything else outside the supported set raises :class:`UnsupportedPrimitive` naming it, when
(and only when) the graph's outputs depend on it.
"""

from __future__ import annotations

import numpy as np
from jax.extend.core import DropVar, Literal

__all__ = ["UnsupportedPrimitive", "jaxpr_to_onnx", "OPSET"]

OPSET = 18
"""The ONNX opset the graphs are written in."""

_ATAN_TERMS = 13


class UnsupportedPrimitive(ValueError):
    """A primitive the graph's outputs depend on has no ONNX translation here."""


class _Sym:
    """A value computed by the graph: its ONNX name, shape and dtype."""

    __slots__ = ("name", "shape", "dtype", "reshaped", "sliced")

    def __init__(self, name, shape, dtype):
        self.name, self.shape, self.dtype = name, tuple(shape), np.dtype(dtype)
        self.reshaped = None  # the value this one is a Reshape of
        self.sliced = None  # (value, starts, limits) of a unit-stride Slice that made this one


class _Builder:
    """The nodes and initialisers of the graph being written."""

    def __init__(self):
        from onnx import helper, numpy_helper

        self.helper, self.numpy_helper = helper, numpy_helper
        self.nodes, self.inits, self._n = [], [], 0

    def fresh(self, stem="v"):
        self._n += 1
        return f"{stem}_{self._n}"

    def const(self, value) -> str:
        name = self.fresh("c")
        self.inits.append(self.numpy_helper.from_array(np.asarray(value), name))
        return name

    def name(self, x) -> str:
        return x.name if isinstance(x, _Sym) else self.const(x)

    def node(self, op, inputs, shape, dtype, **attrs) -> _Sym:
        out = self.fresh(op.lower())
        self.nodes.append(self.helper.make_node(op, [self.name(i) for i in inputs], [out], **attrs))
        return _Sym(out, shape, dtype)

    def reshape(self, x, shape) -> _Sym:
        """``x`` with ``shape``, in as few nodes as it takes: none for the same shape, one Reshape
        of the value a Reshape came from, one Gather for a size-1 Slice whose axis is dropped."""
        shape = tuple(int(d) for d in shape)
        if not isinstance(x, _Sym):
            return np.reshape(x, shape)
        if x.reshaped is not None:
            x = x.reshaped
        if x.shape == shape:
            return x
        if x.sliced is not None:
            src, starts, limits = x.sliced
            kept = [d for d, (a, c) in enumerate(zip(starts, limits)) if (a, c) != (0, src.shape[d])]
            if len(kept) == 1 and limits[kept[0]] - starts[kept[0]] == 1:
                ax = kept[0]
                if tuple(src.shape[:ax] + src.shape[ax + 1:]) == shape:
                    return self.node("Gather", [src, np.asarray(starts[ax], np.int64)], shape, x.dtype, axis=ax)
        out = self.node("Reshape", [x, np.asarray(shape, np.int64)], shape, x.dtype)
        out.reshaped = x
        return out

    def multi(self, op, inputs, outs, **attrs) -> list[_Sym]:
        names = [self.fresh(op.lower()) for _ in outs]
        self.nodes.append(self.helper.make_node(op, [self.name(i) for i in inputs], names, **attrs))
        return [_Sym(n, s, d) for n, (s, d) in zip(names, outs)]


def _aval(v):
    return tuple(v.aval.shape), np.dtype(v.aval.dtype)


def _shape_of(x):
    return x.shape if isinstance(x, _Sym) else np.shape(x)


def _dtype_of(x):
    return x.dtype if isinstance(x, _Sym) else np.asarray(x).dtype


_BINARY = {"add": "Add", "add_any": "Add", "sub": "Sub", "mul": "Mul", "div": "Div", "max": "Max", "min": "Min", "pow": "Pow",
           "eq": "Equal", "lt": "Less", "le": "LessOrEqual", "gt": "Greater", "ge": "GreaterOrEqual", "and": "And", "or": "Or",
           "xor": "Xor"}
_UNARY = {"neg": "Neg", "exp": "Exp", "sin": "Sin", "cos": "Cos", "tanh": "Tanh", "log": "Log", "sqrt": "Sqrt", "abs": "Abs",
          "sign": "Sign", "not": "Not", "floor": "Floor", "ceil": "Ceil", "stop_gradient": "Identity", "copy": "Identity",
          "copy_p": "Identity", "logistic": "Sigmoid", "optimization_barrier": "Identity"}
_MOVES = ("gather", "dynamic_slice")
_REDUCE = {"reduce_sum": "ReduceSum", "reduce_max": "ReduceMax", "reduce_min": "ReduceMin"}
_CALLS = {"pjit": "jaxpr", "jit": "jaxpr", "closed_call": "call_jaxpr", "core_call": "call_jaxpr", "custom_jvp_call": "call_jaxpr",
          "custom_vjp_call": "call_jaxpr", "custom_vjp_call_jaxpr": "fun_jaxpr", "remat": "jaxpr", "checkpoint": "jaxpr",
          "custom_lin": None}


def _onnx_type(dtype):
    from onnx import helper

    return helper.np_dtype_to_tensor_dtype(np.dtype(dtype))


def _rule_elementwise(b, eqn, ins, shape, dtype):
    p = eqn.primitive.name
    if p in _BINARY:
        return b.node(_BINARY[p], ins, shape, dtype)
    if p == "ne":
        return b.node("Not", [b.node("Equal", ins, shape, dtype)], shape, dtype)
    if p in _UNARY:
        return b.node(_UNARY[p], ins, shape, dtype)
    x = ins[0]
    if p == "integer_pow":
        y = int(eqn.params["y"])
        if y == 2:
            return b.node("Mul", [x, x], shape, dtype)
        out = b.node("Pow", [x, np.asarray(float(abs(y)), dtype=dtype)], shape, dtype)
        return b.node("Reciprocal", [out], shape, dtype) if y < 0 else out
    if p == "square":
        return b.node("Mul", [x, x], shape, dtype)
    if p == "rsqrt":
        return b.node("Reciprocal", [b.node("Sqrt", [x], shape, dtype)], shape, dtype)
    if p == "log1p":
        return b.node("Log", [b.node("Add", [x, np.asarray(1.0, dtype)], shape, dtype)], shape, dtype)
    if p == "is_finite":
        bad = b.node("Or", [b.node("IsInf", [x], shape, np.bool_), b.node("IsNaN", [x], shape, np.bool_)], shape, np.bool_)
        return b.node("Not", [bad], shape, np.bool_)
    if p == "clamp":
        lo, x, hi = ins
        return b.node("Max", [b.node("Min", [x, hi], shape, dtype), lo], shape, dtype)
    if p == "atan":
        return _atan(b, x, shape, dtype)
    return None


def _atan(b, x, shape, dtype):
    """float64 atan(x): |x| > 1 through π/2 − atan(1/|x|), two half-angle reductions
    t ← t/(1 + √(1 + t²)) (|t| ≤ tan(π/16)), the odd series, the sign restored."""
    f = lambda v: np.asarray(v, dtype=dtype)  # noqa: E731
    a = b.node("Abs", [x], shape, dtype)
    big = b.node("Greater", [a, f(1.0)], shape, np.bool_)
    safe = b.node("Where", [big, a, f(1.0)], shape, dtype)
    t = b.node("Where", [big, b.node("Reciprocal", [safe], shape, dtype), a], shape, dtype)
    for _ in range(2):
        root = b.node("Sqrt", [b.node("Add", [b.node("Mul", [t, t], shape, dtype), f(1.0)], shape, dtype)], shape, dtype)
        t = b.node("Div", [t, b.node("Add", [root, f(1.0)], shape, dtype)], shape, dtype)
    t2 = b.node("Mul", [t, t], shape, dtype)
    acc = f((-1.0) ** (_ATAN_TERMS - 1) / (2 * _ATAN_TERMS - 1))
    for k in range(_ATAN_TERMS - 2, -1, -1):  # Horner in t²: Σ (−1)^k t^(2k+1)/(2k+1)
        acc = b.node("Add", [b.node("Mul", [acc, t2], shape, dtype), f((-1.0) ** k / (2 * k + 1))], shape, dtype)
    small = b.node("Mul", [b.node("Mul", [acc, t], shape, dtype), f(4.0)], shape, dtype)
    full = b.node("Where", [big, b.node("Sub", [f(np.pi / 2), small], shape, dtype), small], shape, dtype)
    return b.node("Mul", [full, b.node("Sign", [x], shape, dtype)], shape, dtype)


def _where(b, cond, a, c, shape, dtype):
    """``a`` where ``cond`` else ``c``; for booleans by logic (onnxruntime has no boolean Where)."""
    if np.dtype(dtype) != np.bool_:
        return b.node("Where", [cond, a, c], shape, dtype)
    keep = b.node("And", [cond, a], shape, dtype)
    other = b.node("And", [b.node("Not", [cond], _shape_of(cond), dtype), c], shape, dtype)
    return b.node("Or", [keep, other], shape, dtype)


def _rule_shape(b, eqn, ins, shape, dtype):
    p, prm, x = eqn.primitive.name, eqn.params, ins[0]
    if p in ("reshape", "squeeze", "expand_dims"):
        return b.reshape(x, shape)
    if p == "broadcast_in_dim":
        mid = [1] * len(shape)
        for i, d in enumerate(prm["broadcast_dimensions"]):
            mid[d] = _shape_of(x)[i]
        y = b.reshape(x, mid)
        return y if tuple(mid) == tuple(shape) else b.node("Expand", [y, np.asarray(shape, np.int64)], shape, dtype)
    if p == "transpose":
        return b.node("Transpose", [x], shape, dtype, perm=list(prm["permutation"]))
    if p == "concatenate":
        return b.node("Concat", ins, shape, dtype, axis=int(prm["dimension"]))
    if p == "slice":
        st = prm["strides"] or (1,) * len(prm["start_indices"])
        starts, limits = tuple(prm["start_indices"]), tuple(prm["limit_indices"])
        axes = [d for d in range(len(st)) if (starts[d], limits[d], st[d]) != (0, x.shape[d], 1)]
        if not axes:
            return x
        out = b.node("Slice", [x, np.asarray([starts[d] for d in axes], np.int64), np.asarray([limits[d] for d in axes], np.int64),
                               np.asarray(axes, np.int64), np.asarray([st[d] for d in axes], np.int64)], shape, dtype)
        if all(v == 1 for v in st):
            out.sliced = (x, starts, limits)
        return out
    if p == "rev":
        dims = list(prm["dimensions"])
        big = np.iinfo(np.int64).min
        return b.node("Slice", [x, np.full(len(dims), -1, np.int64), np.full(len(dims), big, np.int64), np.asarray(dims, np.int64),
                                np.full(len(dims), -1, np.int64)], shape, dtype)
    if p == "convert_element_type":
        return b.node("Cast", [x], shape, dtype, to=_onnx_type(dtype))
    if p == "select_n":
        pred, cases = ins[0], ins[1:]
        if len(cases) == 2 and _dtype_of(pred) == np.bool_:
            return _where(b, pred, cases[1], cases[0], shape, dtype)
        out = cases[0]
        for i, c in enumerate(cases[1:], 1):
            hit = b.node("Equal", [pred, np.asarray(i, dtype=_dtype_of(pred))], _shape_of(pred), np.bool_)
            out = _where(b, hit, c, out, shape, dtype)
        return out
    if p in _REDUCE:
        return b.node(_REDUCE[p], [x, np.asarray(prm["axes"], np.int64)], shape, dtype, keepdims=0)
    if p in ("reduce_and", "reduce_or"):
        xi = b.node("Cast", [x], _shape_of(x), np.int32, to=_onnx_type(np.int32))
        red = b.node("ReduceMin" if p == "reduce_and" else "ReduceMax", [xi, np.asarray(prm["axes"], np.int64)], shape, np.int32, keepdims=0)
        return b.node("Cast", [red], shape, np.bool_, to=_onnx_type(np.bool_))
    if p == "cumsum":
        return b.node("CumSum", [x, np.asarray(prm["axis"], np.int64)], shape, dtype, reverse=int(bool(prm["reverse"])))
    if p == "pad":
        cfg = prm["padding_config"]
        if any(c[2] for c in cfg):
            raise UnsupportedPrimitive("pad with interior padding")
        pads = np.asarray([c[0] for c in cfg] + [c[1] for c in cfg], np.int64)
        return b.node("Pad", [x, pads, np.asarray(ins[1], dtype=dtype)], shape, dtype, mode="constant")
    if p == "dot_general":
        return _dot_general(b, eqn, ins, shape, dtype)
    return None


def _dot_general(b, eqn, ins, shape, dtype):
    (lc, rc), (lb, rb) = eqn.params["dimension_numbers"]
    lhs, rhs = ins
    letters = iter("abcdefghijklmnopqrstuvwxyz")
    ls, rs = [None] * len(_shape_of(lhs)), [None] * len(_shape_of(rhs))
    for i, j in zip(lb, rb):
        ls[i] = rs[j] = next(letters)
    for i, j in zip(lc, rc):
        ls[i] = rs[j] = next(letters)
    for k in range(len(ls)):
        ls[k] = ls[k] or next(letters)
    for k in range(len(rs)):
        rs[k] = rs[k] or next(letters)
    out = [ls[i] for i in lb] + [c for i, c in enumerate(ls) if i not in lb and i not in lc] + [
        c for i, c in enumerate(rs) if i not in rb and i not in rc]
    if not lb and len(lc) == 1 and len(ls) <= 2 and len(rs) <= 2 and lc[0] == len(ls) - 1 and rc[0] == 0:
        return b.node("MatMul", [lhs, rhs], shape, dtype)  # (..., k) @ (k, ...)
    return b.node("Einsum", [lhs, rhs], shape, dtype, equation=f"{''.join(ls)},{''.join(rs)}->{''.join(out)}")


def _solve(b, a, rhs, shape, dtype):
    """x = A⁻¹ B by Gauss-Jordan elimination without pivoting, unrolled over A's n rows
    (module docstring: for symmetric positive definite A)."""
    n = _shape_of(a)[0]
    vec = len(_shape_of(rhs)) == 1
    B = b.reshape(rhs, (n, 1)) if vec else rhs
    m = _shape_of(B)[1]
    aug = b.node("Concat", [a, B], (n, n + m), dtype, axis=1)
    for k in range(n):
        row = b.node("Slice", [aug, np.asarray([k], np.int64), np.asarray([k + 1], np.int64), np.asarray([0], np.int64)], (1, n + m), dtype)
        piv = b.node("Slice", [row, np.asarray([k], np.int64), np.asarray([k + 1], np.int64), np.asarray([1], np.int64)], (1, 1), dtype)
        row = b.node("Div", [row, piv], (1, n + m), dtype)
        col = b.node("Slice", [aug, np.asarray([k], np.int64), np.asarray([k + 1], np.int64), np.asarray([1], np.int64)], (n, 1), dtype)
        e_k = np.zeros((n, 1), dtype)
        e_k[k] = 1.0
        col = b.node("Sub", [col, e_k], (n, 1), dtype)
        aug = b.node("Sub", [aug, b.node("Mul", [col, row], (n, n + m), dtype)], (n, n + m), dtype)
    x = b.node("Slice", [aug, np.asarray([n], np.int64), np.asarray([n + m], np.int64), np.asarray([1], np.int64)], (n, m), dtype)
    return b.reshape(x, shape)


class _Converter:
    def __init__(self):
        self.b = _Builder()
        self.unsupported = {}

    @staticmethod
    def read(env, v):
        return np.asarray(v.val) if isinstance(v, Literal) else env[v]

    def emit(self, jaxpr, consts, args):
        """The outputs of ``jaxpr`` (a core.Jaxpr) on ``consts`` and ``args`` (arrays or _Sym)."""
        env = dict(zip(jaxpr.constvars, consts))
        env.update(zip(jaxpr.invars, args))
        for eqn in jaxpr.eqns:
            ins = [self.read(env, v) for v in eqn.invars]
            outs = self.equation(eqn, ins)
            for v, o in zip(eqn.outvars, outs):
                if not isinstance(v, DropVar):
                    env[v] = o
        return [self.read(env, v) for v in jaxpr.outvars]

    def equation(self, eqn, ins):
        p = eqn.primitive.name
        if p in _CALLS:
            sub = eqn.params.get(_CALLS[p]) if _CALLS[p] else None
            if sub is None:
                return self.placeholder(eqn)
            if p in ("pjit", "jit") and eqn.params.get("name") == "solve" and any(isinstance(x, _Sym) for x in ins):
                shape, dtype = _aval(eqn.outvars[0])
                return [_solve(self.b, ins[0], ins[1], shape, dtype)]
            jx, consts = (sub.jaxpr, sub.consts) if hasattr(sub, "consts") else (sub, ())
            return self.emit(jx, [np.asarray(c) for c in consts], ins)
        if p == "scan":
            return self.scan(eqn, ins)
        if p == "cond":
            return self.cond(eqn, ins)
        if not any(isinstance(x, _Sym) for x in ins):  # constant folding
            res = eqn.primitive.bind(*ins, **eqn.params)
            return [np.asarray(r) for r in res] if eqn.primitive.multiple_results else [np.asarray(res)]
        return self.lower(eqn, ins)

    def lower(self, eqn, ins):
        p = eqn.primitive.name
        if p in _MOVES and not any(isinstance(x, _Sym) for x in ins[1:]):
            return [self.moved(eqn, ins)]
        if p == "split":
            x, axis = ins[0], int(eqn.params["axis"])
            return self.b.multi("Split", [x, np.asarray(eqn.params["sizes"], np.int64)], [_aval(v) for v in eqn.outvars], axis=axis)
        shape, dtype = _aval(eqn.outvars[0])
        for rule in (_rule_elementwise, _rule_shape):
            out = rule(self.b, eqn, ins, shape, dtype)
            if out is not None:
                return [out]
        return self.placeholder(eqn)

    def moved(self, eqn, ins):
        """A gather or slice at constant indices: the primitive applied to the operand's flat
        positions gives, per output element, where it comes from; one ONNX Gather does the rest."""
        x = ins[0]
        pos = np.arange(int(np.prod(x.shape)), dtype=np.float64).reshape(x.shape)
        src = np.asarray(eqn.primitive.bind(pos, *ins[1:], **eqn.params))
        if not np.all(np.isfinite(src)):
            raise UnsupportedPrimitive(f"{eqn.primitive.name} with indices outside the operand")
        shape, dtype = _aval(eqn.outvars[0])
        flat = self.b.node("Reshape", [x, np.asarray([-1], np.int64)], (pos.size,), dtype)
        return self.b.node("Gather", [flat, src.astype(np.int64)], shape, dtype, axis=0)

    def placeholder(self, eqn):
        """An operator ONNX has not: a node of an unknown type, an error if the outputs need it."""
        outs = self.b.multi(f"Unsupported_{eqn.primitive.name}", [], [_aval(v) for v in eqn.outvars])
        self.unsupported[outs[0].name] = eqn.primitive.name
        return outs

    def scan(self, eqn, ins):
        prm = eqn.params
        nc, nk, length = prm["num_consts"], prm["num_carry"], int(prm["length"])
        consts, carry, xs = ins[:nc], list(ins[nc:nc + nk]), ins[nc + nk:]
        body = prm["jaxpr"]
        ys_steps = []
        for i in (range(length - 1, -1, -1) if prm["reverse"] else range(length)):
            x_i = [self.index(x, i) for x in xs]
            outs = self.emit(body.jaxpr, [np.asarray(c) for c in body.consts], [*consts, *carry, *x_i])
            carry, ys = outs[:nk], outs[nk:]
            ys_steps.append(ys)
        if prm["reverse"]:
            ys_steps.reverse()
        stacked = [self.stack([s[j] for s in ys_steps], v) for j, v in enumerate(eqn.outvars[nk:])]
        return [*carry, *stacked]

    def index(self, x, i):
        if not isinstance(x, _Sym):
            return np.asarray(x)[i]
        return self.b.node("Gather", [x, np.asarray(i, np.int64)], x.shape[1:], x.dtype, axis=0)

    def stack(self, items, v):
        shape, dtype = _aval(v)
        if not any(isinstance(x, _Sym) for x in items):
            return np.stack([np.asarray(x) for x in items]).astype(dtype)
        parts = [self.b.reshape(x, (1, *shape[1:])) for x in items]
        return self.b.node("Concat", parts, shape, dtype, axis=0)

    def cond(self, eqn, ins):
        """Every branch evaluated (they are pure), the taken one selected."""
        index, ops = ins[0], ins[1:]
        branches = [self.emit(br.jaxpr, [np.asarray(c) for c in br.consts], ops) for br in eqn.params["branches"]]
        if not isinstance(index, _Sym):
            return branches[int(np.clip(index, 0, len(branches) - 1))]
        outs = []
        for j, v in enumerate(eqn.outvars):
            shape, dtype = _aval(v)
            out = branches[0][j]
            for k in range(1, len(branches)):
                hit = self.b.node("Equal", [index, np.asarray(k, dtype=index.dtype)], index.shape, np.bool_)
                out = _where(self.b, hit, branches[k][j], out, shape, dtype)
            outs.append(out)
        return outs


def _prune(nodes, inits, outputs):
    """The nodes and initialisers the outputs need (dead code dropped)."""
    need, keep = set(outputs), []
    for nd in reversed(nodes):
        if any(o in need for o in nd.output):
            keep.append(nd)
            need.update(nd.input)
    keep.reverse()
    return keep, [t for t in inits if t.name in need]


def jaxpr_to_onnx(fun, example_args, input_names, output_names, *, doc: dict | None = None, graph_name="step"):
    """``fun`` (jittable, arrays in and a tuple of arrays out) traced at ``example_args`` and
    written as an ONNX ``ModelProto`` with the inputs and outputs named ``input_names`` and
    ``output_names`` (``doc``: a doc string per name).

    Raises:
        UnsupportedPrimitive: an operation the outputs depend on has no translation.
    """
    import jax
    from onnx import checker, helper

    closed = jax.make_jaxpr(fun)(*example_args)
    conv = _Converter()
    ins = [_Sym(n, np.shape(a), np.asarray(a).dtype) for n, a in zip(input_names, example_args)]
    outs = conv.emit(closed.jaxpr, [np.asarray(c) for c in closed.consts], ins)
    b, doc = conv.b, doc or {}
    final = []
    for name, o in zip(output_names, outs):
        shape, dtype = _shape_of(o), _dtype_of(o)
        b.nodes.append(helper.make_node("Identity", [b.name(o)], [name]))
        final.append(helper.make_tensor_value_info(name, _onnx_type(dtype), list(shape), doc_string=doc.get(name, "")))
    nodes, inits = _prune(b.nodes, b.inits, list(output_names))
    missing = sorted({conv.unsupported[o] for nd in nodes for o in nd.output if o in conv.unsupported})
    if missing:
        raise UnsupportedPrimitive(", ".join(missing))
    inputs = [helper.make_tensor_value_info(s.name, _onnx_type(s.dtype), list(s.shape), doc_string=doc.get(s.name, "")) for s in ins]
    graph = helper.make_graph(nodes, graph_name, inputs, final, initializer=inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="lagrangian_gp")
    model.ir_version = min(model.ir_version, 10)
    checker.check_model(model)
    return model
