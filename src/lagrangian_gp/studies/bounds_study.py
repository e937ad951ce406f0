# SPDX-License-Identifier: MIT
r"""Error-bound reproductions: paper Fig. 1, the Table II constants on the two-link model, and
an empirical coverage study of the three bound forms (beyond the paper)."""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .. import bounds as B
from ..posterior.exact import cross_gram, cross_observations
from .runner import StudyRunner, runner_or_new
from .two_link import TwoLinkConfig, fitted_models

__all__ = ["run_fig1", "run_bounds_two_link", "run_coverage", "sample_posterior"]

LN10 = math.log(10.0)


def run_fig1(small: bool = False, seed: int = 0):
    """β(δ, d) of eq. (16) vs Lederer et al. [38] on the 21-dim unit ball, N = 7 (paper Fig. 1)."""
    import matplotlib.pyplot as plt

    N, dim, c = 7, 21, 1.0
    d_max = 2 * c * math.sqrt(dim)
    ds = np.logspace(-15, math.log10(d_max), 40 if small else 200)
    deltas = [10.0**-x for x in range(1, 11)]
    beta = np.array([[B.beta(dl, B.log_covering_ball(dim, d, c), N) for d in ds] for dl in deltas])
    bl = np.array([[B.lederer_beta(dl, B.log_covering_ball(dim, d, c)) for d in ds] for dl in deltas])
    i15 = 0  # d = 1e-15
    ratio_printed = bl[:, i15] / beta[:, i15]
    ratio_sqrt = np.sqrt(bl[:, i15]) / beta[:, i15]
    metrics = {
        "beta": {
            "beta_value_d1e-15_delta1e-10_1": float(beta[-1, i15]),
            "beta_value_d1e-15_delta1e-1_1": float(beta[0, i15]),
            "covering_log10_d1e-15_1": B.log_covering_ball(dim, 1e-15, c) / LN10,
            # Table II check: with M_d = 10^335 exactly β = 40.2476; the printed 40.32 needs 10^336.26
            "beta_value_tableII_log10M335_1": B.beta(1e-10, 335 * LN10, N),
            "beta_value_tableII_log10M336.26_1": B.beta(1e-10, 336.26 * LN10, N),
        },
        "lederer": {
            "beta_value_d1e-15_delta1e-10_1": float(bl[-1, i15]),
            "sqrtbeta_value_d1e-15_delta1e-10_1": float(math.sqrt(bl[-1, i15])),
        },
        "ratio": {
            # as the paper plots it: [38]'s β = 2 log(M/δ) against our β (the "factor up to 40")
            "printed_max_d1e-15_1": float(ratio_printed.max()),
            "printed_min_d1e-15_1": float(ratio_printed.min()),
            # the meaningful comparison: both multiply σ, i.e. sqrt(β_L) against β
            "sqrt_max_d1e-15_1": float(ratio_sqrt.max()),
            "sqrt_min_d1e-15_1": float(ratio_sqrt.min()),
        },
        "setup": {
            "domain": "unit ball in R^21 (x = (q, dq, ddq) of a 7-joint arm), c = 1",
            "covering": "M_d <= (2 c sqrt(M) / d)^M",
            "N": N,
            "deltas": deltas,
        },
    }
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5), sharex=True)
    cmap = plt.get_cmap("viridis")
    for k, dl in enumerate(deltas):
        col = cmap(k / (len(deltas) - 1))
        axes[0].loglog(ds, beta[k], color=col, label=f"δ=1e-{k + 1}")
        axes[0].loglog(ds, bl[k], "--", color=col)
        axes[1].loglog(ds, beta[k], color=col)
        axes[1].loglog(ds, np.sqrt(bl[k]), "--", color=col)
    axes[0].set_title("as the paper plots it: β(δ,d) (16, solid) vs [38]'s 2 log(M/δ) (dashed)")
    axes[1].set_title("like for like: β(δ,d) (solid) vs sqrt(2 log(M/δ)) (dashed)")
    for ax in axes:
        ax.set_xlabel("discretisation d")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("scaling factor")
    axes[0].legend(fontsize=7, ncol=2)
    fig.tight_layout()
    arrays = {"d": ds, "delta": np.array(deltas), "beta": beta, "beta_lederer": bl}
    return metrics, {"fig1_beta_vs_lederer": fig}, arrays


def _two_link_domain(rng, n_samples):
    q = rng.uniform(-1, 1, (n_samples, 2))
    dq = rng.uniform(-1.5, 1.5, (n_samples, 2))
    ddq = rng.uniform(-4, 4, (n_samples, 2))
    return np.concatenate([q, dq, ddq], axis=1)


TWO_LINK_SIDES = (2.0, 2.0, 3.0, 3.0, 8.0, 8.0)  # q ∈ [−1,1]², dq ∈ [−1.5,1.5]², ddq ∈ [−4,4]²


def two_link_bound_constants(robot, model, *, small: bool = False, seed: int = 0, delta: float = 1e-10, d: float = 1e-15):
    """Lemma 2 constants of the two-link L-GP on the box ``TWO_LINK_SIDES`` (grid cover).

    Shared by ``bounds-two-link`` and ``observer-two-link`` (Δ of Theorems 1-2). Returns
    ``(BoundConstants, domain samples (S, 6))``.
    """
    rng = np.random.default_rng(seed + 7)
    Xd = _two_link_domain(rng, 64 if small else 512)
    sides = list(TWO_LINK_SIDES)
    L_tau = B.torque_lipschitz(robot.torque, Xd, 2)
    consts = B.model_bound_constants(
        model, Xd, delta=delta, d=d, log_M=B.log_covering_box(sides, d), L_f=L_tau, domain=f"box {sides} in R^6 (grid cover)"
    )
    return consts, Xd


def run_bounds_two_link(small: bool = False, seed: int = 0, runner: StudyRunner | None = None):
    """Table II constants and the Lemma 2 bound Δ(x) for the fitted two-link L-GP."""
    runner = runner_or_new(runner)
    import matplotlib.pyplot as plt

    cfg = TwoLinkConfig(seed=seed, small=small)
    robot, model, segp, train, val, test = fitted_models(cfg, runner)
    consts, Xd = two_link_bound_constants(robot, model, small=small, seed=seed)
    delta, d, log_M_box = consts.delta, consts.d, consts.log_M
    q, dq, ddq, tau_true = test
    Delta, mean, cov = B.trajectory_bound(model, q, dq, ddq, consts)
    Delta_printed, _, _ = B.trajectory_bound(model, q, dq, ddq, consts, form="printed")
    err = np.linalg.norm(mean - tau_true, axis=1)
    ell = B.ellipsoid_statistic(tau_true, mean, cov)
    # the standard GP with the per-dimension bound of [30]/[38] (diagonal posterior only)
    sg = segp.torque(q, dq, ddq)
    std = np.sqrt(np.diagonal(np.asarray(sg.cov), axis1=1, axis2=2))
    bl = B.lederer_beta(delta / 2, log_M_box)
    Delta_30 = B.per_dimension_bound(std, bl, 0.0)
    err_se = np.linalg.norm(np.asarray(sg.mean) - tau_true, axis=1)
    ball = B.log_covering_ball(6, d, 1.0)
    metrics = {
        "lgp": {
            "beta_value_domain_1": consts.beta,
            "covering_log10_domain_1": consts.log10_M,
            "lipschitz_torque_max_domain_1": consts.L_f,
            "lipschitz_kernel_max_domain_1": consts.L_K,
            "lipschitz_mean_value_domain_1": consts.L_mu,
            "kyinv_fro_value_train_1": consts.Ky_inv_fro,
            "kernel_fro_max_domain_Nm2": consts.K_max_fro,
            "modulus_value_domain_Nm2": consts.s_d,
            "bound_max_test_Nm": float(Delta.max()),
            "bound_mean_test_Nm": float(Delta.mean()),
            "bound_printed_mean_test_Nm": float(Delta_printed.mean()),
            "error_max_test_Nm": float(err.max()),
            "error_rms_test_Nm": float(np.sqrt(np.mean(err**2))),
            "violation_frac_test_1": float(np.mean(err > Delta)),
            "violation_printed_frac_test_1": float(np.mean(err > Delta_printed)),
            "ellipsoid_violation_frac_test_1": float(np.mean(ell > consts.beta)),
        },
        "segp": {
            "bound30_mean_test_Nm": float(Delta_30.mean()),
            "error_max_test_Nm": float(err_se.max()),
            "violation30_frac_test_1": float(np.mean(err_se > Delta_30)),
        },
        "setup": {
            "delta": delta,
            "d": d,
            "domain": consts.domain,
            "covering": "grid of spacing 2d/sqrt(M) over the box (log_covering_box)",
            "covering_log10_unitball6_1": ball / LN10,
            "beta_value_unitball6_1": B.beta(delta, ball, 2),
            "domain_samples": int(len(Xd)),
            "note": "L_K, L_tau and max ||K||_F are maxima over the domain samples; the 'printed' "
            "rows use lambda_min as printed in the paper and are not a valid bound",
        },
    }
    fig, ax = plt.subplots(figsize=(9, 4))
    idx = np.arange(len(err))
    ax.semilogy(idx, err, "k.", ms=3, label="L-GP error ‖τ − μ‖")
    ax.semilogy(idx, Delta, "b-", lw=0.8, label="Lemma 2, λ_max (valid)")
    ax.semilogy(idx, Delta_printed, "r--", lw=0.8, label="Lemma 2 as printed, λ_min (not valid)")
    ax.semilogy(idx, err_se, "g.", ms=2, label="SE-GP error")
    ax.semilogy(idx, Delta_30, "g-", lw=0.6, label="[30]/[38] per-dimension bound (SE-GP)")
    ax.set_xlabel("held-out sample")
    ax.set_ylabel("Nm")
    ax.set_title(f"two-link: model error vs bounds, δ = {delta:g}, d = {d:g}")
    ax.legend(fontsize=7)
    fig.tight_layout()
    arrays = {"error": err, "bound": Delta, "bound_printed": Delta_printed, "error_segp": err_se, "bound_30": Delta_30}
    return metrics, {"bounds-two-link_errors": fig}, arrays


@eqx.filter_jit
def _joint_posterior(model, Xs):
    """Joint posterior mean (S n,) and covariance (S n, S n) of the latent torque at the states
    Xs: one compiled program per set size (eagerly, every operation compiles on its own)."""
    hp, cfg = model.hyperparameters, model.cfg
    C = cross_observations(hp, cfg, Xs, (model.q, model.dq, model.ddq))
    Bm = model.whiten(C)  # C L⁻ᵀ
    return C @ model.alpha, cross_gram(hp, cfg, Xs, Xs) - Bm @ Bm.T


def sample_posterior(model, Xs, n_draws, rng):
    """Joint posterior draws of the latent torque at the states Xs = (q, dq, ddq), (draws, S, n)."""
    mean, cov = (np.asarray(a) for a in _joint_posterior(model, tuple(jnp.asarray(a) for a in Xs)))
    cov = 0.5 * (cov + cov.T)
    w, V = np.linalg.eigh(cov)
    Lc = V * np.sqrt(np.maximum(w, 0.0))
    z = rng.standard_normal((n_draws, len(w)))
    S, n = Xs[0].shape
    f = mean[None, :] + z @ Lc.T
    return f.reshape(n_draws, S, n), mean.reshape(S, n), cov


def run_coverage(small: bool = False, seed: int = 0, runner: StudyRunner | None = None):
    """Violation frequency of each bound form against δ on posterior draws of the two-link L-GP."""
    runner = runner_or_new(runner)
    import matplotlib.pyplot as plt

    cfg = TwoLinkConfig(seed=seed, small=small)
    robot, model, *_ = fitted_models(cfg, runner)
    rng = np.random.default_rng(seed + 11)
    n_draws = 2000 if small else 20000
    sizes = (1, 10, 50) if small else (1, 10, 100)
    deltas = (0.3, 0.1, 0.05, 0.01)
    out = {}
    rows = []
    for S in sizes:
        Xs = tuple(np.split(_two_link_domain(rng, S), 3, axis=1))
        f, mean, cov_joint = sample_posterior(model, Xs, n_draws, rng)
        covs = np.stack([cov_joint[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] for i in range(S)])
        err = f - mean[None]
        norms = np.linalg.norm(err, axis=2)
        ell = np.stack([B.ellipsoid_statistic(err[:, i], 0.0 * err[:, i], covs[i]) for i in range(S)], axis=1)
        ev = np.linalg.eigvalsh(covs)
        for dl in deltas:
            b = B.beta_finite(dl, S, 2)
            viol = {
                "ellipsoid": np.any(ell > b, axis=1),
                "lambda_max": np.any(norms > b * np.sqrt(ev[None, :, -1]), axis=1),
                "printed": np.any(norms > b * np.sqrt(ev[None, :, 0]), axis=1),
            }
            for form, v in viol.items():
                p = float(v.mean())
                se = math.sqrt(max(p * (1 - p), 1.0 / n_draws) / n_draws)
                out.setdefault(form, {})[f"violation_frac_S{S}_delta{dl:g}_1"] = p
                out[form][f"violation_se_S{S}_delta{dl:g}_1"] = se
                rows.append((S, dl, form, p, se))
    # Lemma 2 on a compact set: a dense grid along a segment of the domain
    n_grid = 100 if small else 400
    a, b_ = _two_link_domain(rng, 2)
    tgrid = np.linspace(0, 1, n_grid)[:, None]
    Xg = a[None] + tgrid * (b_ - a)[None]
    d = float(np.linalg.norm(b_ - a) / (n_grid - 1)) / 2.0
    f, mean, cov_joint = sample_posterior(model, tuple(np.split(Xg, 3, axis=1)), 2000 if small else 5000, rng)
    covs = np.stack([cov_joint[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] for i in range(n_grid)])
    lam = np.linalg.eigvalsh(covs)[:, -1]
    # Lipschitz constants of the sampled paths and of the mean along the segment (empirical)
    seg = np.linalg.norm(b_ - a) / (n_grid - 1)
    L_f = float(np.max(np.linalg.norm(np.diff(f, axis=1), axis=2)) / seg)
    L_mu = float(np.max(np.linalg.norm(np.diff(mean, axis=0), axis=1)) / seg)
    log_M = math.log(max(1.0, math.ceil(np.linalg.norm(b_ - a) / (2 * d))))
    for dl in deltas:
        bt = B.beta(dl, log_M, 2)
        s_d = float(np.max(np.abs(np.diff(lam)))) if n_grid > 1 else 0.0  # covariance modulus over one cell
        Delta = bt * np.sqrt(lam + s_d) + (L_f + L_mu) * d
        viol = np.any(np.linalg.norm(f - mean[None], axis=2) > Delta[None], axis=1)
        out.setdefault("lemma2", {})[f"violation_frac_segment_delta{dl:g}_1"] = float(viol.mean())
    metrics = {**out, "setup": {"n_draws": n_draws, "set_sizes": list(sizes), "deltas": list(deltas), "segment_grid": n_grid,
                                "note": "finite sets: beta with M = |X| (Lemma 1); 'printed' is the as-printed lambda_min form (not valid)"}}
    fig, axes = plt.subplots(1, len(sizes), figsize=(4 * len(sizes), 3.6), sharey=True)
    for ax, S in zip(np.atleast_1d(axes), sizes):
        for form, mk in (("ellipsoid", "o"), ("lambda_max", "s"), ("printed", "x")):
            ps = [r for r in rows if r[0] == S and r[2] == form]
            ax.errorbar([r[1] for r in ps], [max(r[3], 1e-5) for r in ps], yerr=[2 * r[4] for r in ps], fmt=mk + "-", label=form, capsize=2)
        ax.plot(deltas, deltas, "k:", label="δ")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("δ")
        ax.set_title(f"|X| = {S} points")
    np.atleast_1d(axes)[0].set_ylabel("violation frequency (±2 s.e.)")
    np.atleast_1d(axes)[0].legend(fontsize=7)
    fig.tight_layout()
    return metrics, {"coverage_violations": fig}, {"rows": np.array([(r[0], r[1], r[3], r[4]) for r in rows])}
