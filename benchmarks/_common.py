# SPDX-License-Identifier: MIT
"""Shared set-up of the benchmarks: a 7-joint iiwa14 L-GP and a long sinusoidal trajectory."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

import lagrangian_gp

lagrangian_gp.configure()  # float64 and the compilation cache for every benchmark (and its child processes)


def parser(doc: str, out: str):
    """The benchmarks' argument parser: ``doc`` as its help text and ``--out`` (the JSON file)."""
    import argparse

    ap = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=out, help=f"result JSON (default {out})")
    return ap


ROOT = Path(__file__).resolve().parent.parent


def portable(x):
    """``x`` with every absolute path in it made machine-independent: relative to the repository
    when it lies inside it, otherwise its file name (a result file never names a folder of the
    machine that wrote it)."""
    if isinstance(x, dict):
        return {k: portable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [portable(v) for v in x]
    if isinstance(x, str) and len(x) > 1 and Path(x).is_absolute() and "\n" not in x:
        p = Path(x)
        return str(p.relative_to(ROOT)) if p.is_relative_to(ROOT) else p.name
    return x


def write_json(result: dict, path) -> None:
    """Write a benchmark's result dict as JSON (creating the folder; paths made
    :func:`portable`) and say where."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(portable(result), indent=2))
    print(f"wrote {out}")


def time_reproductions(names) -> tuple[float, dict]:
    """Run registry reproductions ``names`` in order (sharing their in-process caches) into a
    temporary folder; returns (total wall time, {name: wall time}) in seconds and prints them."""
    import tempfile
    import time

    from lagrangian_gp.studies import registry

    stages = {}
    with tempfile.TemporaryDirectory() as out:
        t_all = time.perf_counter()
        for name in names:
            t0 = time.perf_counter()
            registry.run(name, out)
            stages[name] = time.perf_counter() - t0
            print(f"{name}: {stages[name]:.1f} s")
        total = time.perf_counter() - t_all
    print(f"{' + '.join(names)}: {total:.1f} s")
    return total, stages


def iiwa_lgp(D: int = 100, seed: int = 0):
    """An L-GP conditioned (default hyperparameters) on D noisy iiwa14 samples, rigid-body prior."""
    import jax

    import lagrangian_gp as lgp
    from lagrangian_gp.robots import chain_from_urdf, urdf_path

    chain = chain_from_urdf(urdf_path("iiwa14"), viscous=[0.5] * 7)
    rng = np.random.default_rng(seed)
    n = 7
    q = rng.uniform(-1.5, 1.5, (D, n))
    dq = rng.uniform(-1, 1, (D, n))
    ddq = rng.uniform(-2, 2, (D, n))
    tau = np.asarray(jax.vmap(chain.torque)(q, dq, ddq)) + 0.05 * rng.standard_normal((D, n))
    return lgp.fit(q, dq, ddq, tau, prior=chain, optimize=False), rng


def sinusoid_log(seconds: float, rng, n: int = 7, rate_hz: float = 1000.0):
    """t, q, dq, ddq of independent joint sinusoids (0.05-0.3 Hz) sampled at ``rate_hz``."""
    T = int(seconds * rate_hz)
    t = np.arange(T) / rate_hz
    w = 2 * np.pi * rng.uniform(0.05, 0.3, n)
    q = np.sin(w[None] * t[:, None])
    return t, q, w[None] * np.cos(w[None] * t[:, None]), -(w[None] ** 2) * q
