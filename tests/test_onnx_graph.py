# SPDX-License-Identifier: MIT
"""The jaxpr-to-ONNX converter behind `lgp export --format onnx`: each translation against the
JAX function it comes from, run in onnxruntime in float64."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from tolerances import rel_max, rounding

pytest.importorskip("onnxruntime")

from lagrangian_gp.onnx_graph import UnsupportedPrimitive, jaxpr_to_onnx  # noqa: E402


def _run(fun, *args):
    """``fun`` converted at ``args`` and run in onnxruntime on them: (onnx outputs, jax outputs)."""
    import onnxruntime as ort

    def as_tuple(*a):
        out = fun(*a)
        return out if isinstance(out, tuple) else (out,)

    names = [f"x{i}" for i in range(len(args))]
    outs = jax.jit(as_tuple)(*args)
    model = jaxpr_to_onnx(as_tuple, args, names, [f"y{i}" for i in range(len(outs))])
    sess = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    got = sess.run(None, {n: np.asarray(a) for n, a in zip(names, args)})
    return got, [np.asarray(o) for o in outs], model


def test_atan_in_float64_over_every_range():
    """onnxruntime's Atan is float32 only: the converter's float64 atan (two half-angle
    reductions and a 13-term series) equals numpy's to a few ulp on 0, ±1, tiny, huge and
    non-finite arguments."""
    x = np.concatenate([np.array([0.0, 1.0, -1.0, 1e-300, -1e-12, 1e300, -np.inf, np.inf, np.nan]), np.linspace(-30, 30, 2001),
                        np.geomspace(1e-8, 1e8, 301)])
    (got,), (ref,), _ = _run(jnp.arctan, x)
    fin = np.isfinite(x)
    # reductions and the series: about 20 roundings of values of atan's order (condition ≤ 1 in relative terms)
    assert np.max(np.abs(got[fin] - ref[fin]) / np.maximum(np.abs(ref[fin]), 1e-300)) <= rounding(32)
    np.testing.assert_array_equal(got[~fin & ~np.isnan(x)], ref[~fin & ~np.isnan(x)])
    assert np.isnan(got[np.isnan(x)]).all()


def test_a_solve_with_a_positive_definite_matrix_is_unrolled_elimination():
    """jnp.linalg.solve (LU with pivoting: no ONNX operator) becomes Gauss-Jordan elimination
    without pivoting: on a 7×7 symmetric positive definite matrix of condition ~1e3 it agrees
    with LAPACK's solve within the forward error of either (n³ operations, κ)."""
    rng = np.random.default_rng(0)
    Q, _ = np.linalg.qr(rng.standard_normal((7, 7)))
    A = Q @ np.diag(np.geomspace(1.0, 1e3, 7)) @ Q.T
    b = rng.standard_normal(7)
    (got,), (ref,), _ = _run(lambda A, b: jnp.linalg.solve(A, b) * 2.0, A, b)
    assert rel_max(got, ref) <= rounding(7**3, 1e3)


def test_scans_are_unrolled_gathers_at_constant_indices_become_one_gather_and_constants_fold():
    """A fixed-length scan (the chain's recursion) is unrolled; indexing at constant positions is
    one Gather; everything that does not depend on the inputs is computed at conversion."""
    W = np.arange(12.0).reshape(3, 4)
    idx = np.array([3, 0, 2])

    def f(x):
        def body(c, w):
            return jnp.sin(c) + w @ x, c * 2.0
        c, ys = jax.lax.scan(body, jnp.zeros(()), jnp.asarray(W) * 0.5)
        return c + jnp.sum(ys), x[idx] * jnp.exp(jnp.asarray(W)[0, 0] + 1.0), jnp.cumsum(x[::-1])

    x = np.array([0.3, -1.2, 2.0, 0.7])
    got, ref, model = _run(f, x)
    for g, r in zip(got, ref):
        assert rel_max(g, r) <= rounding(16)
    ops = {nd.op_type for nd in model.graph.node}
    assert "Exp" not in ops and "Scan" not in ops and "Loop" not in ops  # folded / unrolled


def test_an_unsupported_primitive_is_named_only_when_the_outputs_need_it():
    """A primitive without a translation is an error naming it when an output depends on it; the
    same primitive in dead code (an output the graph does not return) is dropped."""
    def needed(x):
        return (jnp.sort(x) * 2.0,)

    def dead(x):
        _ = jnp.sort(x)
        return (x * 2.0,)

    x = np.array([3.0, 1.0, 2.0])
    with pytest.raises(UnsupportedPrimitive, match="sort"):
        jaxpr_to_onnx(needed, (x,), ["x"], ["y"])
    model = jaxpr_to_onnx(dead, (x,), ["x"], ["y"])
    assert not any("sort" in nd.op_type.lower() for nd in model.graph.node)


def test_select_cond_and_boolean_logic_in_onnxruntime():
    """where/select on floats, integers and booleans (onnxruntime has no boolean Where), lax.cond
    with a traced predicate (both branches evaluated, one selected), comparisons and isfinite."""
    def f(x, k):
        flag = jnp.all(jnp.isfinite(x)) & (k > 0.5)
        y = jax.lax.cond(k > 0.5, lambda v: v * 3.0, lambda v: v - 1.0, x)
        count = jnp.where(x > 0, jnp.arange(3, dtype=jnp.int32), jnp.int32(7))
        b = jnp.where(k > 0.5, x > 1.0, x < 0.0)
        return y, count.astype(jnp.float64), flag.astype(jnp.float64), b.astype(jnp.float64)

    for k in (0.0, 1.0):
        got, ref, _ = _run(f, np.array([0.5, -2.0, 3.0]), np.asarray(k))
        for g, r in zip(got, ref):
            np.testing.assert_array_equal(g, r)
