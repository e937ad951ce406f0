# SPDX-License-Identifier: MIT
"""Contact events from per-sample flags, reference events from a log's labels, and the scores
of detections against them."""

from __future__ import annotations

import dataclasses

import numpy as np

from ..errors import DataError

__all__ = ["Events", "merge_runs", "contact_events", "reference_events", "score_events"]


@dataclasses.dataclass(frozen=True)
class Events:
    """Contact events of one log: index arrays into the log (``end`` is the last active sample),
    times [s], the peak residual norm [Nm] and the (isolated or labelled) link per event."""

    start: np.ndarray
    end: np.ndarray
    start_s: np.ndarray
    end_s: np.ndarray
    peak_Nm: np.ndarray
    link: np.ndarray

    def __len__(self) -> int:
        return int(len(self.start))


def _segments(flag):
    f = np.concatenate([[False], np.asarray(flag, dtype=bool), [False]])
    d = np.diff(f.astype(np.int8))
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1


def merge_runs(t, s, e, merge_s: float):
    """The runs ``(s, e)`` (start and end indices) with every run that starts less than
    ``merge_s`` seconds after the start of the alarm it follows joined into that alarm: alarm
    starts are at least ``merge_s`` apart (one alarm per rate window)."""
    if not len(s):
        return s, e
    keep_s, keep_e = [int(s[0])], [int(e[0])]
    for a, b in zip(s[1:], e[1:]):
        if t[a] - t[keep_s[-1]] < merge_s:
            keep_e[-1] = int(b)
        else:
            keep_s.append(int(a))
            keep_e.append(int(b))
    return np.asarray(keep_s, dtype=int), np.asarray(keep_e, dtype=int)


def contact_events(t, contact, link, r, *, r_norm=None, merge_s: float | None = None) -> Events:
    """Events from per-sample detector outputs: each run of ``contact``, its start and end time,
    the peak ‖r‖ in it and the highest isolated link in it. ``r_norm``: ‖r‖ per sample (T,) when
    computed already (then ``r`` is not read). ``merge_s``: a run that starts less than this
    many seconds after the start of the event before it belongs to that event (the rate
    threshold's window: :class:`~lagrangian_gp.detection.RateThreshold`)."""
    t, link = np.asarray(t), np.asarray(link)
    rn = np.linalg.norm(np.asarray(r), axis=-1) if r_norm is None else np.asarray(r_norm)
    s, e = _segments(contact)
    if merge_s is not None:
        s, e = merge_runs(t, s, e, float(merge_s))
    peak = np.array([rn[a : b + 1].max() for a, b in zip(s, e)]) if len(s) else np.zeros(0)
    lk = np.array([link[a : b + 1].max() for a, b in zip(s, e)], dtype=int) if len(s) else np.zeros(0, int)
    return Events(s, e, t[s], t[e], peak, lk)


def reference_events(t, *, contact=None, tau_ext=None, level: float = 0.1) -> Events:
    """The labelled contacts of a log: runs of ``contact`` > 0 (the label is the link, 0 = none),
    or else of ‖τ_ext‖ > ``level`` [Nm] with the highest joint whose |τ_ext_j| exceeds 10⁻⁶ of
    the event's peak as the link (a contact on link k leaves joints > k at zero)."""
    t = np.asarray(t)
    if contact is not None:
        c = np.asarray(contact)
        s, e = _segments(c > 0)
        lk = np.array([c[a : b + 1].max() for a, b in zip(s, e)], dtype=int) if len(s) else np.zeros(0, int)
        peak = np.full(len(s), np.nan)
        if tau_ext is not None:
            te = np.linalg.norm(np.asarray(tau_ext), axis=1)
            peak = np.array([te[a : b + 1].max() for a, b in zip(s, e)]) if len(s) else peak
        return Events(s, e, t[s], t[e], peak, lk)
    if tau_ext is None:
        raise DataError("reference_events needs contact labels or tau_ext.")
    te = np.abs(np.asarray(tau_ext))
    nrm = np.linalg.norm(te, axis=1)
    s, e = _segments(nrm > level)
    peak, lk = np.zeros(len(s)), np.zeros(len(s), dtype=int)
    for i, (a, b) in enumerate(zip(s, e)):
        seg = te[a : b + 1].max(axis=0)
        peak[i] = nrm[a : b + 1].max()
        lk[i] = int(np.flatnonzero(seg > 1e-6 * seg.max())[-1]) + 1
    return Events(s, e, t[s], t[e], peak, lk)


def score_events(t, detected: Events, reference: Events, *, grace_s: float = 0.5) -> dict:
    """Score detections against labelled contacts.

    A reference contact i is **detected** when a detected event overlaps [onset_i, end_i +
    grace]; its delay is the first signalled time in that window minus the onset, its isolation
    is correct when that event's link equals the label. A detected event overlapping no such
    window is a **false alarm**; the rate is per minute of the log outside the windows.

    Returns a dict of summary scores and per-reference arrays ``detected``, ``delay_s``, ``link``.
    """
    t = np.asarray(t)
    T = len(t)
    dt = float(np.median(np.diff(t))) if T > 1 else 0.0
    w_end = np.searchsorted(t, reference.end_s + grace_s, side="right") - 1 if len(reference) else np.zeros(0, int)
    hit = np.zeros(len(reference), dtype=bool)
    delay = np.full(len(reference), np.nan)
    iso = np.zeros(len(reference), dtype=int)
    matched = np.zeros(len(detected), dtype=bool)
    for i in range(len(reference)):
        a, b = reference.start[i], w_end[i]
        ov = np.flatnonzero((detected.start <= b) & (detected.end >= a))
        if len(ov):
            hit[i] = True
            matched[ov] = True
            j = ov[0]
            delay[i] = max(t[detected.start[j]] - t[a], 0.0)
            iso[i] = detected.link[j]
    covered = np.zeros(T, dtype=bool)
    for a, b in zip(reference.start, w_end):
        covered[a : b + 1] = True
    free_min = (np.count_nonzero(~covered) * dt) / 60.0
    n_fa = int(np.count_nonzero(~matched))
    d = delay[hit]
    out = {
        "n_reference": int(len(reference)),
        "n_detected_events": int(len(detected)),
        "n_reference_detected": int(hit.sum()),
        "detection_rate": float(hit.mean()) if len(reference) else float("nan"),
        "false_alarms": n_fa,
        "free_minutes": free_min,
        "false_alarms_per_min": n_fa / free_min if free_min > 0 else float("nan"),
        "delay_median_s": float(np.median(d)) if len(d) else float("nan"),
        "delay_p95_s": float(np.percentile(d, 95)) if len(d) else float("nan"),
        "isolation_accuracy": float(np.mean(iso[hit] == reference.link[hit])) if hit.any() else float("nan"),
        "grace_s": grace_s,
    }
    return out | {"detected": hit, "delay_s": delay, "link": iso}
