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


def lgp_cli(*args):
    """Run ``lgp`` as a user would (a fresh process); RuntimeError with its last words if it fails."""
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "lagrangian_gp", *map(str, args)], capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"lgp {' '.join(map(str, args[:2]))} failed: {r.stderr.strip()[-500:]}")
    return r


def franka_arguments(doc: str, passes: bool = True):
    """The arguments of the Franka benchmarks: the data folder, --out, --passes, --seed, --refit."""
    import argparse

    ap = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("data_dir", help="folder with franka_excitation.csv and panda_arm.urdf")
    ap.add_argument("--out", default="benchmarks/results", help="result folder (default benchmarks/results)")
    if passes:
        ap.add_argument("--passes", type=int, default=20, help="semi-synthetic copies of the validation segment (default 20)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--refit", action="store_true", help="refit the models even if the work folder has them")
    return ap


def franka_split_and_fit(data_dir, out, refit: bool = False) -> tuple:
    """The real Panda log split at t = 10 s into ``train.csv`` and ``val.csv`` under
    ``OUT/detection_real/`` and the PC-LS and L-GP models fitted on the first through the CLI
    (kept between runs unless ``refit``). Returns ``(work folder, urdf, {kind: fit seconds})``."""
    import time

    from lagrangian_gp.data.logs import read_log, write_log

    data, work = Path(data_dir), Path(out) / "detection_real"
    work.mkdir(parents=True, exist_ok=True)
    urdf = data / "panda_arm.urdf"
    raw = read_log(data / "franka_excitation.csv")
    for name, sel in (("train", raw["t"] < 10.0), ("val", raw["t"] >= 10.0)):
        write_log(work / f"{name}.csv", raw["t"][sel], raw["q"][sel], raw["tau"][sel], dq=raw["dq"][sel], overwrite=True)
    fit_s = {}
    for kind in ("pcls", "lgp"):
        path = work / f"{kind}.npz"
        if refit or not path.exists():
            print(f"fitting {kind} ...", flush=True)
            t0 = time.perf_counter()
            lgp_cli("fit", work / "train.csv", "--model", kind, "--urdf", urdf, "--out", path, "--overwrite")
            fit_s[kind] = time.perf_counter() - t0
    return work, urdf, fit_s


def finite_json(x, nonfinite=None):
    """``x`` with NumPy scalars as Python numbers and NaN/inf replaced by ``nonfinite`` (``None``
    for strict JSON; ``str`` writes them as ``"inf"``/``"nan"``), dict keys as strings."""
    if isinstance(x, dict):
        return {str(k): finite_json(v, nonfinite) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [finite_json(v, nonfinite) for v in x]
    if isinstance(x, (float, np.floating)):
        if np.isfinite(x):
            return float(x)
        return str(float(x)) if nonfinite is str else nonfinite
    if isinstance(x, (np.integer, np.bool_)):
        return x.item()
    return x

