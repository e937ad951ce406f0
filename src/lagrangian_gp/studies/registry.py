# SPDX-License-Identifier: MIT
"""The single list of reproducible experiments and the writer of their result files.

Result convention (all reproductions): ``DIR/NAME.json`` nested by subject (fixed names:
models ``lgp``, ``pcls``, ``ls``, ``segp``, ``vendor``, ``true``; observers ``nominal_mo``,
``param_mo``, ``lgp_mo_static``, ``lgp_mo_adaptive``, ``lgp_pdmo_static``,
``lgp_pdmo_adaptive``), then keys ``<quantity>_<statistic>_<split>_<unit>``; PNG figures
``DIR/NAME_*.png``; arrays in ``DIR/NAME.npz``. A run replaces its own earlier files.
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path

import numpy as np

from ..errors import OptionError
from . import (
    bounds_study,
    detection,
    efficiency,
    iiwa_identification,
    iiwa_observers,
    observer_two_link,
    payload,
    soft_robot,
    two_link,
)
from .common import release_compiled_programs, return_freed_memory
from .runner import StudyRunner, runner_or_new


def _two_link(fn):
    return lambda small, seed, runner: fn(two_link.TwoLinkConfig(seed=seed, small=small), runner)


def _alone(fn):
    """An experiment that shares nothing with the others (no runner)."""
    return lambda small, seed, runner: fn(small, seed)


# name -> (description, run(small, seed, runner) -> (metrics, figures, arrays)); the runner
# (a StudyRunner) carries what experiments of one call share (fitted models, simulated runs)
REGISTRY = {
    "fig1": ("error-bound scale beta(delta, d) of eq. (16) vs Lederer et al. [38]", _alone(bounds_study.run_fig1)),
    "fig4": ("two-link arm: eigenvalues of the L-GP mass matrix vs the true M", _two_link(two_link.run_fig4)),
    "fig5": ("two-link arm: gravity estimate and passive unforced learned dynamics", _two_link(two_link.run_fig5)),
    "bounds-two-link": ("Lemma 2 constants (Table II style) and bounds for the two-link L-GP", bounds_study.run_bounds_two_link),
    "coverage": ("empirical violation frequency of each bound form on posterior draws", bounds_study.run_coverage),
    "observer-two-link": ("momentum observers on the two-link arm: STD/RMS under free, step, sine", observer_two_link.run_observer_two_link),
    "fig9": ("simulated iiwa: regression errors of vendor, LS, PC-LS, SE-GP, L-GP and the error bounds", iiwa_identification.run_fig9),
    "fig10": ("simulated iiwa: the L-GP's inertial, Coriolis, gravity, friction, transmission torques vs truth", iiwa_identification.run_fig10),
    "table2": ("simulated iiwa: Table II bound constants and observer radii/rates, printed vs valid", iiwa_identification.run_table2),
    "table1": ("simulated iiwa: six disturbance observers, free and with a gripper (STD/RMS)", iiwa_observers.run_table1),
    "fig6": ("soft robot: rod shape (L-GP vs FEM) and eigenvalues of the L-GP mass matrix", soft_robot.run_fig6),
    "fig7": ("soft robot: bending angles re-simulated by L-GP and LS vs FEM", soft_robot.run_fig7),
    "fig8": ("soft robot: validation step responses for other amplitudes", soft_robot.run_fig8),
    "fig11": ("simulated iiwa: gripper disturbance estimates of joints 4-7 with bands and bounds", iiwa_observers.run_fig11),
    "payload": ("simulated iiwa: payload mass, COM and inertia identified from the observers' residuals", payload.run_payload),
    "fig12": ("simulated iiwa: accuracy and timings of LS, SE-GP, L-GP over data sizes, and the sparse L-GP", efficiency.run_fig12),
    "detection": ("simulated iiwa: contact detection with fixed, uncertainty-adaptive and certified thresholds", detection.run_detection),
}


def jsonable(x):
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        x = float(x)
        return x if math.isfinite(x) else str(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    return x


RELEASE_GB_DEFAULT = 2.0


def release_limit_gb() -> float:
    """The resident memory [GB] above which a reproduction starts by dropping JAX's compiled
    programs: ``LAGRANGIAN_GP_RELEASE_GB`` when set (a positive number), else 2."""
    value = os.environ.get("LAGRANGIAN_GP_RELEASE_GB")
    if value is None or value == "":
        return RELEASE_GB_DEFAULT
    try:
        gb = float(value)
    except ValueError:
        gb = float("nan")
    if not (gb > 0 and gb < float("inf")):
        raise OptionError(f"LAGRANGIAN_GP_RELEASE_GB must be a positive number of GB, got {value!r}; unset it for the default {RELEASE_GB_DEFAULT:g}.")
    return gb


def run(name: str, out_dir, *, small: bool = False, seed: int = 0, runner: StudyRunner | None = None) -> dict:
    """Run one experiment and write its files; returns the metrics dict. ``runner``: what it
    shares with the other experiments of the same call (:class:`~lagrangian_gp.studies.runner.StudyRunner`;
    ``lgp reproduce fig4 fig5`` fits the two-link models once); a new one when not given."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if name not in REGISTRY:
        raise ValueError(f"unknown experiment {name!r}; available: {', '.join(sorted(REGISTRY))}.")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for old in [out / f"{name}.{ext}" for ext in ("json", "npz", "md")] + list(out.glob(f"{name}_*.png")):
        old.unlink(missing_ok=True)
    t0 = time.perf_counter()
    release_compiled_programs(max_resident_gb=release_limit_gb())  # below the kernel's mapping limit, JAX's caches under the limit
    return_freed_memory()  # and its resident memory near what it uses (glibc keeps freed heap)
    metrics, figures, arrays = REGISTRY[name][1](small, seed, runner_or_new(runner))
    metrics.setdefault("setup", {})["runtime_s"] = round(time.perf_counter() - t0, 2)
    metrics["setup"]["small"] = small
    files = []
    for fname, fig in figures.items():
        p = out / f"{name}_{fname.removeprefix(name + '_')}.png"
        fig.savefig(p, dpi=120)
        plt.close(fig)
        files.append(p.name)
    if arrays:
        np.savez(out / f"{name}.npz", **{k: np.asarray(v) for k, v in arrays.items()})
        files.append(f"{name}.npz")
    if isinstance(metrics["setup"].get("markdown"), str):  # a table: also as Markdown
        (out / f"{name}.md").write_text(metrics["setup"]["markdown"])
        files.append(f"{name}.md")
    metrics["setup"]["files"] = files + [f"{name}.json"]
    (out / f"{name}.json").write_text(json.dumps(jsonable(metrics), indent=2, sort_keys=True))
    return metrics
