# SPDX-License-Identifier: MIT
"""Cold vs warm ``lgp evaluate`` / ``lgp observe``: what JAX's persistent compilation cache saves.

Makes (unless ``--model`` and ``--log`` are given) a saved 7-joint iiwa14 L-GP (rigid-body prior,
D = 100 noisy samples, default hyperparameters) and a ``--samples`` long NPZ log at 1 kHz
(independent joint sinusoids, torques of the same chain plus noise, no external torque), then
runs each command as a fresh subprocess (``python -m lagrangian_gp ...``, wall time around the
whole process) in three settings:

* **cold**: ``LAGRANGIAN_GP_CACHE_DIR`` is a new, empty folder (a first run on a machine);
* **warm**: the same folder again, after the cold run filled it;
* **off**: ``LAGRANGIAN_GP_CACHE_DIR=off`` (no persistent cache: every process compiles).

Each setting is repeated ``--repeats`` times (cold: a new empty folder each time) and the
medians of the wall time and of the CPU time (user + system of the child, all threads; on a
loaded machine it grows less than the wall time) are reported; also the import time of the package alone (``python -c "import
lagrangian_gp"``). Target of issue 21: warm ``lgp evaluate`` of a 10,000-sample log ≤ 5 s.
Usage: python benchmarks/cli_cache.py [--samples 10000] [--repeats 3] [--model M.npz --log L.npz]
"""

from __future__ import annotations

import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _common import iiwa_lgp, parser, sinusoid_log, write_json

COMMANDS = {
    "evaluate": lambda m, lg, d: ["evaluate", m, lg, "--json", str(Path(d) / "e.json"), "--overwrite"],
    "observe": lambda m, lg, d: ["observe", m, lg, "--observer", "mo", "--gain", "static",
                                 "--out", str(Path(d) / "r.csv"), "--overwrite"],
}


def make_files(folder: Path, samples: int, seed: int) -> tuple[str, str]:
    """Write the L-GP model file and the NPZ log; returns their paths."""
    import jax

    from lagrangian_gp.robots import chain_from_urdf, urdf_path

    model, rng = iiwa_lgp(100, seed)
    mpath = folder / "lgp.npz"
    model.save(mpath, overwrite=True)
    chain = chain_from_urdf(urdf_path("iiwa14"), viscous=[0.5] * 7)
    t, q, dq, ddq = sinusoid_log(samples / 1000.0, rng)
    tau = np.asarray(jax.jit(jax.vmap(chain.torque))(q, dq, ddq)) + 0.05 * rng.standard_normal(q.shape)
    lpath = folder / "log.npz"
    np.savez(lpath, t=t, q=q, dq=dq, ddq=ddq, tau=tau)
    return str(mpath), str(lpath)


def child_env(cache) -> dict:
    """The children's environment: ``LAGRANGIAN_GP_CACHE_DIR=cache``, no user-set JAX cache, and
    a relative ``PYTHONPATH`` (e.g. ``src``) made absolute (the children run in another folder)."""
    env = dict(os.environ, LAGRANGIAN_GP_CACHE_DIR=str(cache))
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    if env.get("PYTHONPATH"):
        env["PYTHONPATH"] = os.pathsep.join(str(Path(p).resolve()) for p in env["PYTHONPATH"].split(os.pathsep) if p)
    return env


def run_once(argv, cache, workdir) -> tuple[float, float]:
    """(wall time, CPU time of the process and its threads, user + system) [s] of one
    ``python -m lagrangian_gp argv`` with ``LAGRANGIAN_GP_CACHE_DIR=cache``."""
    env = child_env(cache)
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "lagrangian_gp", *argv], env=env, cwd=workdir, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    if p.returncode != 0:
        raise SystemExit(f"lgp {' '.join(argv)} failed (rc {p.returncode}): {p.stderr.strip()[-2000:]}")
    return wall, cpu


def _cache_size(path: Path) -> tuple[int, int]:
    files = [f for f in path.rglob("*") if f.is_file()]
    return len(files), sum(f.stat().st_size for f in files)


def main():
    ap = parser(__doc__, "benchmarks/results/cli_cache.json")
    ap.add_argument("--samples", type=int, default=10_000, help="log length at 1 kHz (default 10000)")
    ap.add_argument("--repeats", type=int, default=3, help="runs per command and setting (default 3)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--model", help="an existing model file (default: make one)")
    ap.add_argument("--log", help="an existing log (default: make one)")
    ap.add_argument("--commands", default="evaluate,observe", help="comma-separated subset of evaluate,observe")
    args = ap.parse_args()
    if args.samples < 100 or args.repeats < 1:
        ap.error("--samples must be >= 100 and --repeats >= 1")
    commands = [c for c in args.commands.split(",") if c]
    unknown = [c for c in commands if c not in COMMANDS]
    if unknown:
        ap.error(f"unknown command(s) {unknown}; choose from {sorted(COMMANDS)}")
    if (args.model is None) != (args.log is None):
        ap.error("give both --model and --log, or neither")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if args.model is None:
            print(f"making the model file and a {args.samples}-sample log ...", flush=True)
            mpath, lpath = make_files(tmp, args.samples, args.seed)
        else:
            mpath, lpath = str(Path(args.model).resolve()), str(Path(args.log).resolve())
        env_import = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-c", "import lagrangian_gp"], check=True,
                           env=child_env("off"), cwd=tmp)
            env_import.append(time.perf_counter() - t0)
        print(f"import lagrangian_gp: median {statistics.median(env_import):.2f} s", flush=True)
        res = {"import_s": env_import, "import_median_s": statistics.median(env_import)}
        load0 = os.getloadavg()[0]
        for name in commands:
            cold, warm, off, cpu, size = [], [], [], {"cold": [], "warm": [], "off": []}, None
            for r in range(args.repeats):
                cache = tmp / f"cache_{name}_{r}"
                argv = COMMANDS[name](mpath, lpath, tmp)
                for setting, walls, where in (("cold", cold, cache), ("warm", warm, cache), ("off", off, "off")):
                    w, c = run_once(argv, where, tmp)
                    walls.append(w)
                    cpu[setting].append(c)
                    if setting == "cold":
                        size = _cache_size(cache)
                print(f"lgp {name} [{r + 1}/{args.repeats}]: wall (CPU) cold {cold[-1]:.2f} ({cpu['cold'][-1]:.1f}) s, "
                      f"warm {warm[-1]:.2f} ({cpu['warm'][-1]:.1f}) s, off {off[-1]:.2f} ({cpu['off'][-1]:.1f}) s", flush=True)
            med = {k: statistics.median(v) for k, v in (("cold", cold), ("warm", warm), ("off", off))}
            res[name] = {
                "cold_s": cold, "warm_s": warm, "off_s": off,
                "cold_median_s": med["cold"], "warm_median_s": med["warm"], "off_median_s": med["off"],
                "cold_over_warm": med["cold"] / med["warm"], "off_over_warm": med["off"] / med["warm"],
                "cache_files": size[0], "cache_bytes": size[1],
                **{f"{k}_cpu_s": v for k, v in cpu.items()},
                **{f"{k}_cpu_median_s": statistics.median(v) for k, v in cpu.items()},
            }
            print(f"lgp {name}: median cold {med['cold']:.2f} s, warm {med['warm']:.2f} s, off {med['off']:.2f} s "
                  f"(cold/warm {med['cold'] / med['warm']:.1f}x; cache {size[0]} files, {size[1] / 1e6:.1f} MB)", flush=True)
    import jax

    res["setup"] = {
        "samples": args.samples, "repeats": args.repeats, "model": args.model or "iiwa14 L-GP, D = 100, default hyperparameters",
        "log": args.log or f"{args.samples} samples at 1 kHz, sinusoids", "python": sys.version.split()[0],
        "jax": jax.__version__, "platform": platform.platform(), "cpu_count": os.cpu_count(),
        "cpu_affinity": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "loadavg_1min_start": load0, "loadavg_1min_end": os.getloadavg()[0],
        "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
    }
    if "evaluate" in res:
        res["target_warm_evaluate_s"] = 5.0
        res["warm_evaluate_meets_target"] = res["evaluate"]["warm_median_s"] <= 5.0
    write_json(res, args.out)


if __name__ == "__main__":
    main()
