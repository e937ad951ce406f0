# SPDX-License-Identifier: MIT
"""Figures of a user's own log (``--plot FILE.png`` of ``lgp evaluate``, ``observe`` and
``detect``): one panel per joint, time on the x axis, PNG through matplotlib's Agg backend."""

from __future__ import annotations

import numpy as np

from .records import atomic_write

__all__ = ["plot_evaluation", "plot_observer", "plot_detection"]


def _figure(n_rows: int, title: str):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(n_rows, 1, figsize=(10, 1.6 * n_rows + 1.0), sharex=True, squeeze=False)
    fig.suptitle(title, fontsize=10)
    return fig, axes[:, 0]


def _save(fig, path) -> None:
    import matplotlib.pyplot as plt
    from pathlib import Path

    fig.tight_layout()
    atomic_write(Path(path), lambda fh: fig.savefig(fh, format="png", dpi=110))
    plt.close(fig)


def _segments(log):
    """Index slices of the log's gap-free segments (lines are not drawn across a gap)."""
    return [slice(a, b) for a, b in log.segments]


def plot_evaluation(log, mean, std, path, *, title: str = "") -> None:
    """Measured against predicted torque per joint with the ±2σ band (``std``: the predictive
    standard deviation, or ``None``), and each joint's RMS error in its panel."""
    n = log.n_dof
    fig, axes = _figure(n, title or f"{log.source}: measured and predicted torque")
    names = log.joint_names or [f"joint {j + 1}" for j in range(n)]
    for j, ax in enumerate(axes):
        for s in _segments(log):
            ax.plot(log.t[s], log.tau[s, j], color="k", lw=0.8, label="measured" if s.start == 0 else None)
            ax.plot(log.t[s], mean[s, j], color="C0", lw=0.8, label="predicted" if s.start == 0 else None)
            if std is not None:
                ax.fill_between(log.t[s], mean[s, j] - 2 * std[s, j], mean[s, j] + 2 * std[s, j], color="C0", alpha=0.25,
                                lw=0, label="±2σ" if s.start == 0 else None)
        rms = float(np.sqrt(np.mean((mean[:, j] - log.tau[:, j]) ** 2)))
        ax.set_ylabel(f"{names[j]}\n[Nm]", fontsize=8)
        ax.text(0.01, 0.9, f"RMS {rms:.3g} Nm", transform=ax.transAxes, fontsize=8, va="top")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="upper right", ncol=3)
    axes[-1].set_xlabel("t [s]")
    _save(fig, path)


def plot_observer(log, r, bound, path, *, title: str = "") -> None:
    """The observer's residual r_j (the external-torque estimate) per joint with ±``bound``
    (the estimate-error bound on ‖r − τ_ext‖, when the model has one), and τ_ext when the log
    has it."""
    n = log.n_dof
    fig, axes = _figure(n, title or f"{log.source}: observer residual r (estimate of τ_ext)")
    names = log.joint_names or [f"joint {j + 1}" for j in range(n)]
    for j, ax in enumerate(axes):
        for s in _segments(log):
            first = s.start == 0
            if log.tau_ext is not None:
                ax.plot(log.t[s], log.tau_ext[s, j], color="k", lw=0.8, label="τ_ext (log)" if first else None)
            ax.plot(log.t[s], r[s, j], color="C3", lw=0.8, label="r" if first else None)
            if bound is not None:
                ax.fill_between(log.t[s], r[s, j] - bound[s], r[s, j] + bound[s], color="C3", alpha=0.15, lw=0,
                                label="r ± error bound" if first else None)
        ax.set_ylabel(f"{names[j]}\n[Nm]", fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="upper right", ncol=3)
    axes[-1].set_xlabel("t [s]")
    _save(fig, path)


def plot_detection(log, out, events, path, *, title: str = "") -> None:
    """Contact detection over a log: the largest ratio max_j |r_j|/θ_j against 1 (the
    threshold), then |r_j| with θ_j per joint; the detected events shaded, labelled contacts
    (a ``contact`` column) marked below."""
    n = log.n_dof
    fig, axes = _figure(n + 1, title or f"{log.source}: contact detection")
    names = log.joint_names or [f"joint {j + 1}" for j in range(n)]
    r, th, ratio = (np.asarray(a) for a in (out.r, out.threshold, out.ratio))
    for s in _segments(log):
        axes[0].semilogy(log.t[s], np.maximum(ratio[s], 1e-3), color="C0", lw=0.8, label="max_j |r_j| / θ_j" if s.start == 0 else None)
    axes[0].axhline(1.0, color="C3", lw=1.0, label="threshold")
    axes[0].set_ylabel("ratio", fontsize=8)
    for j in range(n):
        ax = axes[j + 1]
        for s in _segments(log):
            ax.plot(log.t[s], np.abs(r[s, j]), color="C0", lw=0.8, label="|r_j|" if s.start == 0 and j == 0 else None)
            ax.plot(log.t[s], th[s, j], color="C3", lw=0.8, label="θ_j" if s.start == 0 and j == 0 else None)
        ax.set_ylabel(f"{names[j]}\n[Nm]", fontsize=8)
    for ax in axes:
        for a, b in zip(events.start_s, events.end_s):
            ax.axvspan(a, b, color="C1", alpha=0.3, lw=0)
        if log.contact is not None:
            on = log.contact > 0
            ax.fill_between(log.t, 0, 1, where=on, transform=ax.get_xaxis_transform(), color="C2", alpha=0.12, lw=0)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="upper right", ncol=2)
    axes[1].legend(fontsize=7, loc="upper right", ncol=2)
    axes[-1].set_xlabel(f"t [s]   (orange: {len(events)} detected event(s)" + ("; green: labelled contacts)" if log.contact is not None else ")"))
    _save(fig, path)
