# SPDX-License-Identifier: MIT
r"""Speed of the L-GP on a 7-DoF arm: Gram assembly, conditioning, hyperparameter objective,
one-sample posterior torque (mean + covariance) and batched throughput, against a NumPy GEMM floor.

Data: D random states of the shipped KUKA iiwa14 URDF (``chain_from_urdf(urdf_path("iiwa14"))``)
drawn within the joint position and velocity limits, torques from ``jax.vmap(chain.torque)`` plus
small Gaussian noise, all seeded. The L-GP is conditioned on its default hyperparameters
(``fit(..., optimize=False)``): hyperparameter values do not change the cost of any step.

Every JAX timing blocks on its result (``jax.block_until_ready``) and uses ``time.perf_counter``;
the first call (trace + compile + one run) is reported apart from the steady state.

The one-sample posterior is what a momentum observer evaluates once per control tick:

    C = cov(τ(x), y)                (7 x N, N = 7 D + 8 observations incl. 8 virtual ones)
    mean = C α,   cov = K(x, x) − (C L⁻ᵀ)(C L⁻ᵀ)ᵀ

so its floor is one (7 x N) @ (N x N) matrix product, timed here with NumPy/BLAS. Targets:
≤ 150 µs, or within 1.5x of the GEMM floor when that floor is itself slower than 150 µs; the
paper reports 722 µs (Matlab, D = 100).

Run from the repository root::

    python benchmarks/posterior_speed.py            # ~2-3 min on 2 cores
    python benchmarks/posterior_speed.py --calls 200 --batch 100   # quicker

Results: a table on stdout and JSON at ``--out`` (default ``benchmarks/results/posterior_speed.json``).
"""

from __future__ import annotations

import argparse
import gc
import importlib
import inspect
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
from _common import portable

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "posterior_speed.json"
TARGET_US = 150.0
TARGET_GEMM_FACTOR = 1.5
PAPER_US = 722.0
PAPER_NOTE = "Matlab implementation, D = 100 (paper)"


# ----------------------------------------------------------------------------- timing helpers
def _block(out):
    import jax

    return jax.block_until_ready(out)


def first_call(fn):
    """Seconds for the first call (trace + compile + run), result blocked on."""
    t0 = time.perf_counter()
    _block(fn())
    return time.perf_counter() - t0


def time_calls(fn, n, *, warmup=10, block=True, max_s=None):
    """Per-call seconds of ``n`` calls after ``warmup`` untimed ones (GC off while timing);
    stops early once ``max_s`` seconds of timed calls have passed (the count is reported)."""
    for _ in range(warmup):
        out = fn()
        if block:
            _block(out)
    ts = np.empty(n)
    gc.collect()
    gc_was = gc.isenabled()
    gc.disable()
    t_end = None if max_s is None else time.perf_counter() + max_s
    done = n
    try:
        for i in range(n):
            t0 = time.perf_counter()
            out = fn()
            if block:
                _block(out)
            ts[i] = time.perf_counter() - t0
            if t_end is not None and t0 > t_end:
                done = i + 1
                break
    finally:
        if gc_was:
            gc.enable()
    return ts[:done]


def interleaved(fns, n, warmup=10):
    """Per-call seconds of ``n`` rounds; each round calls every function in ``fns`` once."""
    for f in fns.values():
        for _ in range(warmup):
            _block(f())
    ts = {k: np.empty(n) for k in fns}
    gc.collect()
    gc.disable()
    try:
        for i in range(n):
            for k, f in fns.items():
                t0 = time.perf_counter()
                _block(f())
                ts[k][i] = time.perf_counter() - t0
    finally:
        gc.enable()
    return ts


def cpu_times():
    """Aggregate CPU jiffies from /proc/stat (Linux), or None."""
    try:
        with open("/proc/stat") as fh:
            vals = [int(v) for v in fh.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    names = ("user", "nice", "system", "idle", "iowait", "irq", "softirq", "steal")
    return dict(zip(names, vals))


def cpu_split(a, b):
    """Fractions of CPU time between two :func:`cpu_times` readings (steal = taken by the VM host)."""
    if a is None or b is None:
        return "unavailable (no /proc/stat)"
    d = {k: b[k] - a[k] for k in a}
    tot = sum(d.values()) or 1
    return {f"{k}_fraction": v / tot for k, v in d.items()}


def stats(ts, unit):
    """median / p10 / p90 / min / mean of per-call seconds in ``unit`` ('us' or 'ms')."""
    f = {"us": 1e6, "ms": 1e3, "s": 1.0}[unit]
    ts = np.asarray(ts) * f
    return {
        f"median_{unit}": float(np.median(ts)),
        f"p10_{unit}": float(np.percentile(ts, 10)),
        f"p90_{unit}": float(np.percentile(ts, 90)),
        f"min_{unit}": float(np.min(ts)),
        f"mean_{unit}": float(np.mean(ts)),
        "runs": int(ts.size),
    }


def cycler(items):
    """A callable that returns the next item of ``items`` on each call (round robin)."""
    state = {"i": 0}

    def nxt():
        it = items[state["i"] % len(items)]
        state["i"] += 1
        return it

    return nxt


# ----------------------------------------------------------------------------- environment
def environment():
    import jax

    env = {
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "jax_version": jax.__version__,
        "jax_backend": jax.default_backend(),
        "jax_devices": [str(d) for d in jax.devices()],
        "jax_enable_x64": bool(jax.config.read("jax_enable_x64")),
        "numpy_version": np.__version__,
        "os_cpu_count": os.cpu_count(),
        "env": {k: os.environ.get(k) for k in (
            "XLA_FLAGS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
            "JAX_PLATFORMS",
        )},
    }
    try:
        import jaxlib

        env["jaxlib_version"] = jaxlib.__version__
    except Exception:  # pragma: no cover
        pass
    try:
        import equinox

        env["equinox_version"] = equinox.__version__
    except Exception:  # pragma: no cover
        pass
    try:
        env["cpu_affinity"] = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not on Linux
        pass
    try:
        import threadpoolctl

        env["threadpoolctl"] = threadpoolctl.threadpool_info()
    except ImportError:
        env["threadpoolctl"] = "not installed (pip install threadpoolctl to record BLAS threads)"
    try:
        cfg = np.show_config(mode="dicts")
        env["numpy_blas"] = cfg.get("Build Dependencies", {}).get("blas", {})
    except Exception as exc:  # numpy < 1.26 has no mode="dicts"
        env["numpy_blas"] = f"unavailable: {exc}"
    return env


# ----------------------------------------------------------------------------- data
def make_data(n_dof, n_data, seed, noise_std, viscous, coulomb):
    """Random iiwa14 states within the joint limits and their torques (chain.torque + noise)."""
    import jax
    import jax.numpy as jnp
    import pinocchio as pin

    from lagrangian_gp.robots import RigidBodyChain, chain_from_urdf, urdf_path

    path = urdf_path("iiwa14")
    chain = chain_from_urdf(path, viscous=viscous, coulomb=coulomb)
    pm = pin.buildModelFromUrdf(path)
    lo, hi = np.asarray(pm.lowerPositionLimit), np.asarray(pm.upperPositionLimit)
    vmax = np.asarray(pm.velocityLimit)
    if n_dof > chain.n_dof:
        raise SystemExit(f"--n-dof {n_dof}: the iiwa14 URDF has only {chain.n_dof} joints.")
    if n_dof < chain.n_dof:  # the proximal sub-chain (distal links dropped)
        k = n_dof
        chain = RigidBodyChain(
            rotation=chain.rotation[:k], translation=chain.translation[:k], axis=chain.axis[:k],
            mass=chain.mass[:k], com=chain.com[:k], inertia=chain.inertia[:k],
            gravity_vector=chain.gravity_vector, viscous=chain.viscous[:k],
            coulomb=chain.coulomb[:k], coulomb_sharpness=chain.coulomb_sharpness,
        )
        lo, hi, vmax = lo[:k], hi[:k], vmax[:k]
    rng = np.random.default_rng(seed)

    def states(m):
        q = rng.uniform(lo, hi, (m, n_dof))
        dq = rng.uniform(-vmax, vmax, (m, n_dof))
        ddq = rng.uniform(-2.0, 2.0, (m, n_dof))  # the URDF has no acceleration limits
        return q, dq, ddq

    q, dq, ddq = states(n_data)
    torque = jax.jit(jax.vmap(chain.torque))
    tau = np.asarray(torque(jnp.asarray(q), jnp.asarray(dq), jnp.asarray(ddq)))
    tau = tau + noise_std * rng.standard_normal(tau.shape)
    return chain, (q, dq, ddq, tau), states


# ----------------------------------------------------------------------------- GEMM floor
_BLAS_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def numpy_gemm(n, N, calls, seed, Li=None, L=None):
    """Median per-call times of the covariance step's products with NumPy/BLAS:
    (n x N) @ (N x N)ᵀ as in ``C @ chol_inv.T``, (N x N) @ (N x n), the trsm alternative and
    BLAS trmm on the triangle of L⁻¹ (the product the covariance step needs, at BLAS speed)."""
    import scipy.linalg

    rng = np.random.default_rng(seed + 2)
    if L is None:
        L = np.tril(rng.standard_normal((N, N))) + N * np.eye(N)
        Li = np.linalg.inv(L)
    Li = np.ascontiguousarray(Li)
    Lf = np.asfortranarray(L)  # LAPACK order: no copy inside solve_triangular
    C = rng.standard_normal((n, N))
    Ct = np.ascontiguousarray(C.T)
    g1 = time_calls(lambda: C @ Li.T, calls, warmup=20, block=False, max_s=8.0)
    g2 = time_calls(lambda: Li @ Ct, calls, warmup=20, block=False, max_s=8.0)
    g3 = time_calls(lambda: scipy.linalg.solve_triangular(Lf, C.T, lower=True, check_finite=False),
                    calls, warmup=20, block=False, max_s=8.0)
    from scipy.linalg.blas import dtrmm

    Lif, Ctf = np.asfortranarray(Li), np.asfortranarray(C.T)
    g4 = time_calls(lambda: dtrmm(1.0, Lif, Ctf, side=0, lower=1), calls, warmup=20, block=False, max_s=8.0)
    return {
        "row_block_at_square": {"shape": f"({n} x {N}) @ ({N} x {N})", **stats(g1, "us")},
        "square_at_col_block": {"shape": f"({N} x {N}) @ ({N} x {n})", **stats(g2, "us")},
        "trsm_alternative": {"shape": f"solve_triangular(L ({N} x {N}), ({N} x {n}))",
                             "note": "LAPACK trsm on the Cholesky factor: same (C L^-T)^T, "
                                     "half the flops of the dense product", **stats(g3, "us")},
        "trmm_triangle": {"shape": f"dtrmm(L^-1 ({N} x {N}) lower, ({N} x {n}))",
                          "note": "BLAS trmm: the product that reads only the triangle of L^-1, "
                                  "the covariance step's own product at BLAS speed", **stats(g4, "us")},
    }


def numpy_gemm_subprocess(n, N, calls, seed, env_overrides):
    """:func:`numpy_gemm` in a fresh Python process (no JAX threads) with ``env_overrides``."""
    import subprocess

    env = dict(os.environ, **env_overrides)
    code = (f"import json, sys; sys.path.insert(0, {str(Path(__file__).resolve().parent)!r}); "
            f"import posterior_speed as b; print(json.dumps(b.numpy_gemm({n}, {N}, {calls}, {seed})))")
    try:
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                             text=True, timeout=120, check=True)
        res = json.loads(out.stdout.strip().splitlines()[-1])
    except Exception as exc:
        return {"error": f"{type(exc).__name__}: {exc}", "env": env_overrides}
    res["env"] = env_overrides
    return res


# ----------------------------------------------------------------------------- benchmark
def value_and_grad_objective(cfg, specs, model, X, method="mll"):
    """jit(value_and_grad(objective)) for the public objective of lagrangian_gp.fit, whichever
    name it has (``objective_function(...) -> f(u)`` or ``objective(u, ...)``)."""
    import jax

    fitmod = importlib.import_module("lagrangian_gp.fitting")
    kw = dict(cfg=cfg, specs=specs, prior=model.prior, X=X, tau=model.tau,
              noise_tau=model.noise_tau, noise_ddq=model.noise_ddq, jitter=model.jitter,
              method=method, validation=None)
    if hasattr(fitmod, "objective_function"):
        f = fitmod.objective_function(**kw)
        used = "lagrangian_gp.fitting.objective_function"
    elif hasattr(fitmod, "objective"):
        obj = fitmod.objective
        names = list(inspect.signature(obj).parameters)[1:]
        kw = {k: v for k, v in kw.items() if k in names}

        def f(u):
            return obj(u, **kw)

        used = "lagrangian_gp.fitting.objective"
    else:
        raise AttributeError("lagrangian_gp.fitting has neither objective_function nor objective")
    return jax.jit(jax.value_and_grad(f)), used


def run(args):
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    import lagrangian_gp as lgp
    from lagrangian_gp import kernels as K
    from lagrangian_gp._checks import as_state_array
    from lagrangian_gp.kernels import param_specs
    from lagrangian_gp.optimize import pack
    from lagrangian_gp.posterior.exact import build_system, gram_matrix

    n, D = args.n_dof, args.n_data
    T = {"load_average_start": list(os.getloadavg())}  # timings
    cpu0 = cpu_times()
    t_start = time.perf_counter()

    def log(msg):
        print(f"[{time.perf_counter() - t_start:6.1f}s] {msg}", file=sys.stderr, flush=True)

    # --- data --------------------------------------------------------------------------
    t0 = time.perf_counter()
    chain, (q, dq, ddq, tau), states = make_data(
        n, D, args.seed, args.noise_std, args.viscous, args.coulomb)
    T["data_generation_s"] = time.perf_counter() - t0
    log(f"data: {D} samples, {n} joints")

    # --- conditioning via the public API -------------------------------------------------
    def do_fit():
        return lgp.fit(q, dq, ddq, tau, optimize=False)

    t_first = first_call(do_fit)
    model = do_fit()
    ts = time_calls(do_fit, args.repeats, warmup=0)
    T["conditioning_fit"] = {"first_call_ms": 1e3 * t_first, **stats(ts, "ms")}
    cfg, hp = model.cfg, model.hyperparameters
    X = (model.q, model.dq, model.ddq)
    N = int(model.alpha.shape[0])
    log(f"fit(optimize=False): N = {N} observations")

    # --- Gram matrix --------------------------------------------------------------------
    gram = jax.jit(gram_matrix, static_argnums=1)
    t_first = first_call(lambda: gram(hp, cfg, X))
    G = gram(hp, cfg, X)
    ts = time_calls(lambda: gram(hp, cfg, X), args.gram_runs, warmup=1)
    T["gram_assembly"] = {"shape": list(G.shape), "first_call_ms": 1e3 * t_first,
                          **stats(ts, "ms")}
    log("gram")

    # --- conditioning breakdown: build_system, Cholesky, L^-1 ---------------------------
    build = jax.jit(build_system, static_argnums=1)
    bargs = (hp, cfg, model.prior, X, model.tau, model.noise_tau, model.noise_ddq, model.jitter)
    first_b = first_call(lambda: build(*bargs))
    A, _y = build(*bargs)
    ts_b = time_calls(lambda: build(*bargs), args.repeats, warmup=1)
    chol = jax.jit(jnp.linalg.cholesky)
    first_c = first_call(lambda: chol(A))
    L = chol(A)
    ts_c = time_calls(lambda: chol(A), args.gram_runs, warmup=1)
    linv = jax.jit(lambda L: jax.scipy.linalg.solve_triangular(
        L, jnp.eye(L.shape[0], dtype=L.dtype), lower=True))
    first_i = first_call(lambda: linv(L))
    ts_i = time_calls(lambda: linv(L), args.gram_runs, warmup=1)
    T["conditioning_breakdown"] = {
        "build_system": {"first_call_ms": 1e3 * first_b, **stats(ts_b, "ms")},
        "cholesky": {"first_call_ms": 1e3 * first_c, **stats(ts_c, "ms")},
        "triangular_inverse": {"first_call_ms": 1e3 * first_i, **stats(ts_i, "ms")},
    }
    log("build_system / cholesky")

    # --- hyperparameter objective value + gradient (mll) ---------------------------------
    try:
        specs = tuple(param_specs(cfg))
        vg, used = value_and_grad_objective(cfg, specs, model, X, "mll")
        u0 = pack(hp, specs)
        t_first = first_call(lambda: vg(u0))
        ts = time_calls(lambda: vg(u0), args.repeats, warmup=0)
        T["objective_value_and_grad_mll"] = {"function": used, "n_params": int(u0.shape[0]),
                                             "first_call_ms": 1e3 * t_first, **stats(ts, "ms")}
    except Exception as exc:  # the objective's API is internal and may change
        T["objective_value_and_grad_mll"] = {"error": f"{type(exc).__name__}: {exc}"}
    log("objective value_and_grad")

    # --- one-sample posterior ------------------------------------------------------------
    P = 64  # pool of query states, cycled
    pq, pdq, pddq = states(P)
    np_pool = [(pq[i].copy(), pdq[i].copy(), pddq[i].copy()) for i in range(P)]
    jnp_pool = [tuple(jnp.asarray(a) for a in x) for x in np_pool]
    one, variants = {}, {}

    def bench_one(key, fn, pool, note):
        """Compile and time the first call now; the steady state is timed once all are compiled."""
        nxt = cycler(pool)
        try:
            t_first = first_call(lambda: fn(*nxt()))
            one[key] = {"note": note, "first_call_ms": 1e3 * t_first}
            variants[key] = lambda: fn(*nxt())
        except Exception as exc:  # internal paths may change; the public API must not fail
            if key == "api_torque":
                raise
            one[key] = {"note": note, "error": f"{type(exc).__name__}: {exc}"}

    bench_one("api_torque", lambda a, b, c: model.torque(a, b, c), np_pool,
              "model.torque(q, dq, ddq): NumPy (n,) inputs -> Gaussian(mean (n,), cov (n, n))")
    log("api torque")

    core = eqx.filter_jit(lambda m, a, b, c: m.torque_at(a, b, c))
    bench_one("core_filter_jit", lambda a, b, c: core(model, a, b, c), jnp_pool,
              "eqx.filter_jit(m.torque_at) on jnp inputs: no validation")

    dyn, static = eqx.partition(model, eqx.is_array)

    @jax.jit
    def core_jit(dyn, a, b, c):
        return eqx.combine(dyn, static).torque_at(a, b, c)

    bench_one("core_jax_jit", lambda a, b, c: core_jit(dyn, a, b, c), jnp_pool,
              "jax.jit on the pre-partitioned model: no filter_jit pytree handling")

    mean_only = eqx.filter_jit(lambda m, a, b, c: m.torque_mean_at(a, b, c))
    bench_one("mean_only_filter_jit", lambda a, b, c: mean_only(model, a, b, c), jnp_pool,
              "eqx.filter_jit(m.torque_mean_at): cross block + C @ alpha + prior torque")

    @jax.jit
    def cross_only(dyn, a, b, c):
        return eqx.combine(dyn, static).torque_observation_cross(a, b, c)

    bench_one("cross_block_only", lambda a, b, c: cross_only(dyn, a, b, c), jnp_pool,
              f"jax.jit(m.torque_observation_cross): the ({n} x {N}) cross-covariance block alone")

    chol_inv = getattr(model, "chol_inv", None)
    if chol_inv is not None:
        rngc = np.random.default_rng(args.seed + 1)
        C_pool = [(jnp.asarray(rngc.standard_normal((n, N))),) for _ in range(8)]
        Kxx = jnp.eye(n)

        @jax.jit
        def cov_algebra(dyn, C, Kxx):
            m = eqx.combine(dyn, static)
            B = m.whiten(C)  # the triangle blocks of L^-1 where stored
            cov = Kxx - B @ B.T
            return C @ m.alpha, 0.5 * (cov + cov.T)

        bench_one("cov_algebra_only", lambda C: cov_algebra(dyn, C, Kxx),
                  C_pool, f"jax.jit: C @ alpha, K - (C L^-T)(C L^-T)^T for a given C ({n} x {N})")

    def validate_only(a, b, c):
        arrs = [as_state_array(f"torque: {nm}", x, n) for nm, x in zip(("q", "dq", "ddq"), (a, b, c))]
        return [jnp.asarray(x) for x in arrs]

    @jax.jit
    def prior_only(dyn, a, b, c):
        x = (a, b, c)
        return K.torque_cross_block(eqx.combine(dyn, static).hyperparameters, cfg, x, x)

    bench_one("prior_block_only", lambda a, b, c: prior_only(dyn, a, b, c), jnp_pool,
              f"jax.jit(torque_cross_block(x, x)): the prior ({n} x {n}) block K(x, x) alone")

    bench_one("api_validation_only", validate_only, np_pool,
              "as_state_array x3 + jnp.asarray x3 (the Python work of the API layer)")

    noop = jax.jit(lambda a: a + 1.0)
    bench_one("jax_dispatch_noop", noop, [(x[0],) for x in jnp_pool],
              "jax.jit(lambda a: a + 1) on (n,): JAX per-call dispatch floor")
    log("one-sample variants compiled")
    # Primary: --calls back-to-back calls of each variant after --warmup (hot caches).
    for key, fn in variants.items():
        one[key].update(stats(time_calls(fn, args.calls, warmup=args.warmup), "us"))
    log("one-sample variants timed")
    # Secondary: round robin, call i of every variant in turn, so noise that drifts over seconds
    # (other processes, CPU steal on a VM) affects all variants alike; calls are colder here.
    if args.interleaved_calls > 0:
        for key, ts in interleaved(variants, args.interleaved_calls, warmup=2).items():
            st = stats(ts, "us")
            one[key].update({f"interleaved_{k}": v for k, v in st.items()})
    T["posterior_one_sample"] = one
    log("one-sample variants")

    # --- batched throughput --------------------------------------------------------------
    Bq, Bdq, Bddq = states(args.batch)
    t_first = first_call(lambda: model.torque(Bq, Bdq, Bddq))
    ts = time_calls(lambda: model.torque(Bq, Bdq, Bddq), args.repeats, warmup=0)
    st = stats(ts, "ms")
    T["posterior_batched"] = {
        "batch": args.batch, "first_call_ms": 1e3 * t_first, **st,
        "samples_per_s": args.batch / (st["median_ms"] * 1e-3),
        "us_per_sample": 1e3 * st["median_ms"] / args.batch,
    }
    log("batched")

    # --- NumPy GEMM floor ----------------------------------------------------------------
    Ln = np.asarray(L)  # the Cholesky factor of the actual system (N x N)
    Li = np.asarray(chol_inv) if chol_inv is not None else np.linalg.inv(np.tril(Ln))
    gemm = {"N": N, "in_process": numpy_gemm(n, N, args.gemm_calls, args.seed, Li, Ln)}
    # In a process that also runs JAX, XLA's and OpenBLAS's thread pools compete for the cores;
    # clean subprocesses give the BLAS floor with the default and with one BLAS thread.
    for key, env in (("subprocess_default_threads", {}),
                     ("subprocess_1_thread", {k: "1" for k in _BLAS_THREAD_VARS})):
        gemm[key] = numpy_gemm_subprocess(n, N, args.gemm_calls, args.seed, env)
    best = None
    for where in ("in_process", "subprocess_default_threads", "subprocess_1_thread"):
        for shape in ("row_block_at_square", "square_at_col_block"):
            d = gemm[where].get(shape, {})
            if "median_us" in d and (best is None or d["median_us"] < best[0]):
                best = (d["median_us"], f"{where}/{shape}")
    gemm["floor_us"], gemm["floor_variant"] = best
    T["gemm_floor_numpy"] = gemm
    log("gemm floor")
    T["load_average_end"] = list(os.getloadavg())
    T["cpu_time_split_during_run"] = cpu_split(cpu0, cpu_times())

    # --- ratios ---------------------------------------------------------------------------
    floor = gemm["floor_us"]
    if floor <= TARGET_US:
        target, rule = TARGET_US, f"<= {TARGET_US:g} us (GEMM floor {floor:.0f} us <= {TARGET_US:g} us)"
    else:
        target = TARGET_GEMM_FACTOR * floor
        rule = (f"<= {TARGET_GEMM_FACTOR:g} x GEMM floor = {target:.0f} us "
                f"(floor {floor:.0f} us > {TARGET_US:g} us)")
    api = one["api_torque"]["median_us"]
    ratios = {"target_us": target, "target_rule": rule, "paper_us": PAPER_US,
              "paper_note": PAPER_NOTE}
    for key in ("api_torque", "core_filter_jit", "core_jax_jit"):
        if "median_us" in one.get(key, {}):
            m = one[key]["median_us"]
            ratios[key] = {"median_us": m, "over_gemm_floor": m / floor, "over_target": m / target,
                           "meets_target": bool(m <= target), "over_paper": m / PAPER_US}
    if "median_us" in one.get("core_filter_jit", {}):
        ratios["api_overhead_us"] = api - one["core_filter_jit"]["median_us"]
    ratios["batched_us_per_sample_over_gemm_floor"] = T["posterior_batched"]["us_per_sample"] / floor
    # What this algorithm cannot go below when its steps run one after the other (the product
    # needs C): its cross-covariance block (as compiled here) plus its triangle product at BLAS
    # speed (the fastest trmm measured), with nothing else counted.
    trmm = [gemm[w]["trmm_triangle"]["median_us"] for w in ("in_process", "subprocess_default_threads", "subprocess_1_thread")
            if "median_us" in gemm[w].get("trmm_triangle", {})]
    if trmm and "median_us" in one.get("cross_block_only", {}):
        bound = one["cross_block_only"]["median_us"] + min(trmm)
        ratios["design_bound"] = {"cross_block_us": one["cross_block_only"]["median_us"], "trmm_us": min(trmm),
                                  "sum_us": bound, "over_gemm_floor": bound / floor,
                                  "note": "cross-covariance block + BLAS trmm alone: a lower bound of "
                                          "the one-sample call with this algorithm, its steps in sequence"}

    T["total_benchmark_s"] = time.perf_counter() - t_start
    return {
        "benchmark": "posterior_speed",
        "config": {
            "robot": "iiwa14 (shipped URDF), RigidBodyChain",
            "n_dof": n, "n_data": D, "n_observations": N, "n_virtual": cfg.n_virtual,
            "calls": args.calls, "warmup": args.warmup,
            "interleaved_calls": args.interleaved_calls, "batch": args.batch,
            "repeats": args.repeats, "gram_runs": args.gram_runs, "gemm_calls": args.gemm_calls,
            "seed": args.seed, "noise_std_Nm": args.noise_std, "viscous_Nms_per_rad": args.viscous,
            "coulomb_Nm": args.coulomb, "kernel": cfg.to_dict(), "dtype": str(model.alpha.dtype),
            "hyperparameters": "defaults (fit(optimize=False))",
        },
        "environment": environment(),
        "timings": T,
        "ratios": ratios,
    }


# ----------------------------------------------------------------------------- report
def _row(name, d, unit, first=True):
    if "error" in d:
        return f"  {name:<44} {'-':>12} {'unavailable: ' + d['error'][:60]}"
    f = f"{d['first_call_ms']:10.1f} ms" if first and "first_call_ms" in d else " " * 13
    il = d.get(f"interleaved_median_{unit}")
    il = f" {il:12.1f}" if il is not None else ""
    return (f"  {name:<44} {f}  {d[f'median_{unit}']:11.1f} {d[f'p10_{unit}']:10.1f} "
            f"{d[f'p90_{unit}']:10.1f}  {unit:<3} (n={d['runs']}){il}")


def print_table(res):
    c, T, R, E = res["config"], res["timings"], res["ratios"], res["environment"]
    print(f"\nL-GP posterior speed: iiwa14, N_dof = {c['n_dof']}, D = {c['n_data']}, "
          f"N = {c['n_observations']} observations, {c['dtype']}")
    print(f"jax {E['jax_version']} on {E['jax_devices']}, os.cpu_count() = {E['os_cpu_count']}, "
          f"XLA_FLAGS={E['env']['XLA_FLAGS']!r}, OMP_NUM_THREADS={E['env']['OMP_NUM_THREADS']!r}")
    hdr = f"  {'':<44} {'first call':>13}  {'median':>11} {'p10':>10} {'p90':>10}"
    print("\nTraining side")
    print(hdr)
    g = T["gram_assembly"]
    print(_row(f"gram_matrix {g['shape'][0]}x{g['shape'][1]} (jit)", g, "ms"))
    print(_row("fit(optimize=False) (build+chol)", T["conditioning_fit"], "ms"))
    b = T["conditioning_breakdown"]
    print(_row("  build_system (jit)", b["build_system"], "ms"))
    print(_row("  cholesky (jit)", b["cholesky"], "ms"))
    print(_row("  L^-1 triangular solve (jit)", b["triangular_inverse"], "ms"))
    print(_row("objective mll value+grad (jit)", T["objective_value_and_grad_mll"], "ms"))
    print(f"\nOne-sample posterior torque (mean + {c['n_dof']}x{c['n_dof']} cov), "
          f"{c['calls']} back-to-back calls per row")
    print(hdr + f"{'':>16}{'interleaved':>12}")
    labels = {
        "api_torque": "model.torque (public API, NumPy)",
        "core_filter_jit": "filter_jit(_torque1), jnp in",
        "core_jax_jit": "jax.jit(_torque1), partitioned",
        "mean_only_filter_jit": "mean only: filter_jit(_torque_mean1)",
        "prior_block_only": f"prior block K(x,x) ({c['n_dof']}x{c['n_dof']}) only",
        "cross_block_only": f"cross block C ({c['n_dof']}x{c['n_observations']}) only",
        "cov_algebra_only": "C@alpha, K - BB^T given C (XLA)",
        "api_validation_only": "API validation + asarray only",
        "jax_dispatch_noop": "jax.jit no-op dispatch floor",
    }
    for k, lab in labels.items():
        if k in T["posterior_one_sample"]:
            print(_row(lab, T["posterior_one_sample"][k], "us"))
    bt = T["posterior_batched"]
    print(f"\nBatched model.torque, B = {bt['batch']}: first call {bt['first_call_ms']:.0f} ms, "
          f"median {bt['median_ms']:.1f} ms (n={bt['runs']}) -> {bt['samples_per_s']:,.0f} samples/s, "
          f"{bt['us_per_sample']:.1f} us/sample")
    gm = T["gemm_floor_numpy"]
    print(f"\nNumPy GEMM floor (N = {gm['N']})")
    print(f"  {'':<44} {'':>13}  {'median':>11} {'p10':>10} {'p90':>10}")
    for where, lab in (("in_process", "in this process (after JAX)"),
                       ("subprocess_default_threads", "fresh process, default BLAS threads"),
                       ("subprocess_1_thread", "fresh process, 1 BLAS thread")):
        print(f"  {lab}")
        if "error" in gm[where]:
            print(f"    unavailable: {gm[where]['error'][:80]}")
            continue
        for k in ("row_block_at_square", "square_at_col_block", "trsm_alternative", "trmm_triangle"):
            print(_row("  " + gm[where][k]["shape"], gm[where][k], "us", first=False))
    print(f"  floor = {gm['floor_us']:.1f} us ({gm['floor_variant']})")
    la, lb = T["load_average_start"], T["load_average_end"]
    print(f"  1-min load average: {la[0]:.2f} at start, {lb[0]:.2f} at end "
          f"(> {E['os_cpu_count']}: other processes compete for the cores)")
    cs = T["cpu_time_split_during_run"]
    if isinstance(cs, dict):
        print(f"  CPU time during the run: {100 * cs['idle_fraction']:.0f}% idle, "
              f"{100 * cs['steal_fraction']:.0f}% stolen by the VM host")
    print(f"\nTarget: {R['target_rule']}; paper: {R['paper_us']:g} us ({R['paper_note']})")
    for k in ("api_torque", "core_filter_jit", "core_jax_jit"):
        if k in R:
            r = R[k]
            print(f"  {labels[k]:<44} {r['median_us']:9.1f} us = {r['over_gemm_floor']:5.2f}x floor, "
                  f"{r['over_target']:5.2f}x target ({'MEETS' if r['meets_target'] else 'MISSES'}), "
                  f"{r['over_paper']:5.2f}x paper")
    if "api_overhead_us" in R:
        print(f"  API layer overhead (api - filter_jit core): {R['api_overhead_us']:.1f} us")
    if "design_bound" in R:
        d = R["design_bound"]
        print(f"  lower bound of this algorithm: cross block {d['cross_block_us']:.1f} us + BLAS trmm "
              f"{d['trmm_us']:.1f} us = {d['sum_us']:.1f} us = {d['over_gemm_floor']:.2f}x floor")
    print(f"\nTotal benchmark time {T['total_benchmark_s']:.1f} s")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--n-dof", type=int, default=7, help="joints (<= 7: proximal iiwa14 sub-chain)")
    p.add_argument("--n-data", type=int, default=100, help="training samples D")
    p.add_argument("--calls", type=int, default=1000, help="timed one-sample calls per variant")
    p.add_argument("--batch", type=int, default=1000, help="batch size B of the batched query")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help="JSON output path")
    p.add_argument("--warmup", type=int, default=50, help="untimed calls before one-sample timing")
    p.add_argument("--interleaved-calls", type=int, default=300,
                   help="round-robin rounds over the one-sample variants (0: skip)")
    p.add_argument("--repeats", type=int, default=3,
                   help="timed runs of the slow steps (fit, build_system, objective, batch)")
    p.add_argument("--gram-runs", type=int, default=20, help="timed Gram/Cholesky runs")
    p.add_argument("--gemm-calls", type=int, default=1000, help="timed NumPy GEMM calls")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--noise-std", type=float, default=0.05, help="torque noise std [Nm]")
    p.add_argument("--viscous", type=float, default=0.5, help="viscous friction [Nm s/rad]")
    p.add_argument("--coulomb", type=float, default=0.2, help="Coulomb friction [Nm]")
    args = p.parse_args(argv)
    if args.n_dof < 1 or args.n_data < 1 or args.calls < 1 or args.batch < 1:
        p.error("--n-dof, --n-data, --calls and --batch must be >= 1")
    if args.gram_runs < 20 or args.gemm_calls < 1000:
        p.error("--gram-runs must be >= 20 and --gemm-calls >= 1000")

    import lagrangian_gp  # noqa: F401  (enables float64 before any JAX array is made)

    res = run(args)
    print_table(res)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(portable(res), indent=2, default=str) + "\n")
    print(f"JSON written to {args.out}")


if __name__ == "__main__":
    main()
