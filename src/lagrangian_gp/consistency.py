# SPDX-License-Identifier: MIT
r"""Is a fitted model a mechanical system where it will be used?
(``docs/theory.md``, "Positive inertia, checked").

An L-GP's posterior-mean inertia M̂(q) = M₀(q) + ΔM(q) is the prior mean's plus the GP's
correction. The prior mean's is positive definite by construction (a physically consistent
rigid-body model, or the lumped model of :mod:`lagrangian_gp.robots.lumped`); the correction's is
not constrained, and a GP fitted to one trajectory can make M̂ indefinite. This module checks M̂
on the states a model is used on — every ``stride``-th row of the training and validation logs
and ``box`` quasi-random states (a scrambled Sobol set) in the bounding box of the logs' q — and
gives the largest scale s ∈ [0, 1] of the correction with M₀ + s ΔM ⪰ (1 − ``KEEP``)·M₀ at every
checked state: the correction may remove at most the fraction ``KEEP`` of the prior's inertia in
any direction. (M₀ + s ΔM is linear in s, so the largest s is exact: 1 / the largest generalized
eigenvalue of (−ΔM, KEEP·M₀) over the states.)
"""

from __future__ import annotations

import dataclasses
import json
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from scipy.stats import qmc

from .errors import InertiaWarning, OptionError

__all__ = ["CHECK_STRIDE", "BOX_STATES", "KEEP", "INERTIA_MODES", "check_states", "mass_matrix_check", "consistent_scale",
           "make_consistent", "checked_fit"]

CHECK_STRIDE = 100  # every 100th row of each log
BOX_STATES = 1000  # quasi-random states in the logs' bounding box of q
KEEP = 0.9  # the correction may remove at most 90 % of the prior's inertia in any direction


def check_states(sets: dict, *, box: int = BOX_STATES, stride: int = CHECK_STRIDE, seed: int = 0) -> dict:
    """``{name: (S, n) q}``: every ``stride``-th row of each named q array of ``sets`` (the training
    and validation logs) and, under ``"box"``, ``box`` scrambled-Sobol states in the bounding box
    of all of them (seeded: the same states for the same logs)."""
    out = {name: np.asarray(q, dtype=np.float64)[::stride] for name, q in sets.items() if len(q)}
    if not out:
        raise OptionError("check_states needs at least one non-empty set of joint positions")
    allq = np.concatenate([np.asarray(q, dtype=np.float64) for q in sets.values() if len(q)])
    lo, hi = allq.min(axis=0), allq.max(axis=0)
    if box > 0:
        n = allq.shape[1]
        pts = qmc.Sobol(d=n, scramble=True, seed=seed).random_base2(int(np.ceil(np.log2(box))))[:box]
        out["box"] = lo + pts * np.where(hi > lo, hi - lo, 0.0)
    return out


PRIOR_CHUNK = 256  # states per evaluation of the prior's inertia: one compiled program serves every check


@eqx.filter_jit
def _prior_mass_chunk(prior, q):
    return jax.vmap(prior.mass_matrix)(q)


def _prior_mass_matrices(model, q):
    """The prior mean's M₀ at each state (S, n, n), ``None`` without a prior mean; evaluated in
    padded chunks of PRIOR_CHUNK states (one compile per prior, whatever the number of states)."""
    prior = getattr(model, "prior", None)
    if prior is None:
        return None
    q = np.asarray(q, dtype=np.float64)
    S = len(q)
    pad = (-S) % PRIOR_CHUNK
    qp = np.concatenate([q, np.repeat(q[-1:], pad, axis=0)]) if pad else q
    out = [np.asarray(_prior_mass_chunk(prior, jnp.asarray(qp[i : i + PRIOR_CHUNK]))) for i in range(0, S + pad, PRIOR_CHUNK)]
    return np.concatenate(out)[:S]


def _report(M: dict, states: dict) -> dict:
    """The smallest eigenvalue of the inertias ``M`` ({set: (S, n, n)}) over every set, and where."""
    per, best = {}, (np.inf, None, None)
    for name, Ms in M.items():
        ev = np.linalg.eigvalsh(Ms)[:, 0]
        i = int(np.argmin(ev))
        per[name] = float(ev[i])
        if ev[i] < best[0]:
            best = (float(ev[i]), name, i)
    m, name, i = best
    return {"min_eig": m, "positive_definite": bool(m > 0), "sets": per, "states": int(sum(len(q) for q in states.values())),
            "where": {"set": name, "index": i, "q": np.asarray(states[name][i]).tolist()}}


def _largest_scale(M: dict, M0: dict, keep: float) -> float:
    """The largest s ∈ [0, 1] with M₀ + s (M − M₀) ⪰ (1 − keep) M₀ for every state of every set."""
    s = 1.0
    for name, Ms in M.items():
        L = np.linalg.cholesky(keep * M0[name])  # M₀ ≻ 0 by construction of the prior mean
        X = np.linalg.solve(L, -(Ms - M0[name]))
        Y = np.linalg.solve(L, np.swapaxes(X, 1, 2))  # L⁻¹(−ΔM)L⁻ᵀ
        top = np.linalg.eigvalsh(0.5 * (Y + np.swapaxes(Y, 1, 2)))[:, -1]  # s·top ≤ 1 needed
        if np.any(top > 0):
            s = min(s, float(1.0 / top.max()))
    return s


def mass_matrix_check(model, states: dict) -> dict:
    """The smallest eigenvalue of M̂ over each set of ``states`` (:func:`check_states`) and where it
    is: ``{"min_eig", "where": {"set", "index", "q"}, "positive_definite", "sets": {name: min},
    "states": count}``."""
    return _report(_mass_matrices(model, states), states)


def consistent_scale(model, states: dict, keep: float = KEEP) -> float | None:
    """The largest s ∈ [0, 1] with M₀ + s·ΔM ⪰ (1 − keep)·M₀ at every state of ``states``
    (module docstring); ``None`` for a model without a prior mean (no positive definite M₀ to
    fall back to)."""
    if getattr(model, "prior", None) is None:
        return None
    return _largest_scale(_mass_matrices(model, states), {name: _prior_mass_matrices(model, q) for name, q in states.items()}, keep)


def make_consistent(model, states: dict, keep: float = KEEP):
    """``(model, report)``: the model with its correction scaled by :func:`consistent_scale` (when
    below 1) and the check before (``checked``) and after (``after``, from M₀ + s ΔM: the
    correction is linear in the scale, so nothing is evaluated twice). ``report``: ``checked``,
    ``keep``, ``scale``, ``fallback`` (``"prior mean"``, or ``None`` without one), ``after`` when
    scaled, and the final ``min_eig`` / ``positive_definite``."""
    return _made_consistent(model, states, _mass_matrices(model, states), keep)


def _mass_matrices(model, states: dict) -> dict:
    return {name: np.asarray(model.mass_matrix(q)) for name, q in states.items()}


def _made_consistent(model, states: dict, M: dict, keep: float):
    """:func:`make_consistent` given the model's M̂ at the states (``M``, evaluated once)."""
    report = {"checked": _report(M, states), "keep": keep, "scale": 1.0, "fallback": None}
    if getattr(model, "prior", None) is not None:
        M0 = {name: _prior_mass_matrices(model, q) for name, q in states.items()}
        scale = _largest_scale(M, M0, keep)
        report.update(scale=scale, fallback="prior mean")
        if scale < 1.0:
            model = model.shrink(scale)
            report["after"] = _report({k: M0[k] + scale * (M[k] - M0[k]) for k in M}, states)
    final = report.get("after", report["checked"])
    report["min_eig"], report["positive_definite"] = final["min_eig"], final["positive_definite"]
    return model, report


INERTIA_MODES = ("scale", "report")


def checked_fit(model, q, inertia: str = "scale"):
    """The positive-inertia check every fit ends with (``lagrangian_gp.fit``, ``fit_sparse``): M̂
    at the training states (every row of up to 2000, else every k-th, k ≤ ``CHECK_STRIDE``) and
    at :data:`BOX_STATES` states in their bounding box, recorded in ``model.info["mass_matrix"]``
    (the keys of :func:`make_consistent`'s report and ``mode``). ``inertia="scale"`` (default):
    where M̂ is not positive definite, a model with a prior mean falls back toward it
    (:func:`make_consistent`: its correction scaled) and one without says so; an
    :class:`~lagrangian_gp.errors.InertiaWarning` either way. ``"report"``: recorded only
    (``lgp fit``'s pipeline, which scales after its do-no-harm check)."""
    if inertia not in INERTIA_MODES:
        raise OptionError(f"inertia must be one of {', '.join(INERTIA_MODES)}, got {inertia!r}.")
    q = np.asarray(q, dtype=np.float64)
    states = check_states({"training": q}, stride=int(min(CHECK_STRIDE, max(1, len(q) // 1000))))
    M = _mass_matrices(model, states)
    checked = _report(M, states)
    report = {"checked": checked, "keep": KEEP, "scale": 1.0, "fallback": None, "min_eig": checked["min_eig"],
              "positive_definite": checked["positive_definite"]}
    if inertia == "scale" and not checked["positive_definite"]:
        where = checked["where"]
        at = f"{checked['min_eig']:.3g} at {where['set']} state {where['index']} (q = {np.round(where['q'], 3).tolist()})"
        if getattr(model, "prior", None) is None:
            warnings.warn(f"the fitted model's inertia M̂ is not positive definite: smallest eigenvalue {at}; it is not a "
                          "mechanical system there. Give it a positive definite prior mean (a URDF's rigid-body model, or "
                          "lagrangian_gp.robots.fit_lumped on the same data).", InertiaWarning, stacklevel=3)
        else:
            model, report = _made_consistent(model, states, M, KEEP)
            warnings.warn(f"the fitted model's inertia M̂ was not positive definite (smallest eigenvalue {at}): its GP "
                          f"correction is scaled by {report['scale']:.3g} toward the prior mean; smallest eigenvalue now "
                          f"{report['min_eig']:.3g}.", InertiaWarning, stacklevel=3)
    report["mode"] = inertia
    info = dict(model.info, mass_matrix=report)
    return dataclasses.replace(model, meta=json.dumps(info, sort_keys=True))
