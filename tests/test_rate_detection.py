# SPDX-License-Identifier: MIT
"""Alarms at a chosen rate (`lagrangian_gp.detection.RateThreshold`, `lgp detect --false-alarm-rate`):
the calibrated level holds its stated rate on residuals of a known distribution (within the
sampling distribution of the calibration and the test), refusals without calibration data or
with too little of it, and logs with gaps run segment by segment exactly as the pieces cut by
hand."""

import math

import jax
import numpy as np
import pytest
from scipy import stats
from two_link_logs import exact_motor_torque

from lagrangian_gp import workflow as W
from lagrangian_gp.data.logs import gap_segments, load_log, write_log
from lagrangian_gp.detection import ContactDetector, FixedThreshold, RateThreshold, contact_events, required_windows
from lagrangian_gp.detection.rate import conformal_level, window_maxima
from lagrangian_gp.errors import DataError, OptionError
from lagrangian_gp.observers import MomentumObserver
from lagrangian_gp.robots import TwoLinkArm

TS = 1e-3
# The sampling distribution of a split-conformal level: with n calibration windows and the
# k-th smallest maximum as the level, the probability that a new window exceeds it is
# Beta(n + 1 − k, k) distributed over calibration draws, and the number of m test windows that
# exceed it is beta-binomial(m, n + 1 − k, k). Every check below is at these distributions'
# 0.05 % and 99.95 % points: a correct calibration fails one with probability 1e-3.
LOW, HIGH = 5e-4, 1.0 - 5e-4


def _k(n, p):
    return math.ceil((n + 1) * (1.0 - p) - 1e-9)


@pytest.mark.parametrize("rate,window_s", [(1.0, 1.0), (6.0, 0.5), (30.0, 0.2)])
def test_conformal_level_holds_the_rate_for_a_known_distribution(rate, window_s):
    """|z| with z ~ N(0, 1) iid per joint: the window maximum's law is known, so the level's true
    exceedance probability is exact and must lie where the conformal sampling law puts it."""
    rng = np.random.default_rng(int(rate * 10))
    win = int(round(window_s / TS))
    p = rate * window_s / 60.0
    n = required_windows(rate, window_s) + 40
    sigma = np.array([0.5, 2.0])  # the per-joint scales the calibration must find
    ratios = [np.abs(rng.standard_normal((n * win // 2, 2))) * sigma for _ in range(2)]  # two segments
    thr = RateThreshold(rate, window_s).calibrate_scores(ratios, TS)
    n_cal = thr.calibration.n_windows
    assert n_cal == 2 * ((n * win // 2) // win) and thr.calibration.segments == 2
    c = np.asarray(thr.joint_scale)
    # the scales equalise the joints: c_j / σ_j agree to the sampling error of a window-maximum median
    assert abs(c[0] / sigma[0] / (c[1] / sigma[1]) - 1.0) < 0.1
    # exact exceedance of the level: 1 − Π_j P(max of win |z| ≤ λ c_j / σ_j)
    inside = np.prod((2.0 * stats.norm.cdf(thr.level * c / sigma) - 1.0) ** win)
    exceed = 1.0 - inside
    k = _k(n_cal, p)
    law = stats.beta(n_cal + 1 - k, k)
    assert law.ppf(LOW) <= exceed <= law.ppf(HIGH), (exceed, p)
    # and the level is the k-th smallest window maximum of the normalised score
    scores = [np.max(a / c, axis=1) for a in ratios]
    assert thr.level == conformal_level(window_maxima(scores, win), p)


def test_evt_level_beyond_the_conformal_reach():
    """The Gumbel fit of the window maxima reaches rates the data cannot measure: its level lies
    within the Gumbel-to-Gaussian-maximum approximation (a factor 2 in the exceedance) of the
    stated probability, where the conformal method refuses."""
    rng = np.random.default_rng(7)
    win, n = 500, 60
    ratios = [np.abs(rng.standard_normal((n * win, 1)))]
    rate, window_s = 0.5, 0.5  # p = 1/240 with 60 windows: beyond the conformal reach (needs 239)
    with pytest.raises(DataError, match="at least 239 windows"):
        RateThreshold(rate, window_s).calibrate_scores(ratios, TS)
    thr = RateThreshold(rate, window_s, "evt").calibrate_scores(ratios, TS)
    c = float(np.asarray(thr.joint_scale)[0])
    exceed = 1.0 - (2.0 * stats.norm.cdf(thr.level * c) - 1.0) ** win
    p = rate * window_s / 60.0
    assert p / 2 < exceed < 2 * p and thr.calibration.gumbel is not None


def _free(T, seed, sigma=0.2):
    """An exact two-link model with white torque noise: the MO's residual is the noise through
    the residual filter, a stationary process."""
    arm = TwoLinkArm()
    t = np.arange(T) * TS
    w, a = np.array([2.0, 3.0]), np.array([0.5, 0.3])
    q, dq = a * np.sin(w * t[:, None]), a * w * np.cos(w * t[:, None])
    tau = exact_motor_torque(arm, q, dq, np.zeros_like(q), TS)
    return arm, t, q, dq, tau + sigma * np.random.default_rng(seed).standard_normal(q.shape)


def test_rate_detector_holds_the_rate_on_other_free_motion():
    """The detector's own residual: calibrated on 100 s of free motion at 6/min with 1 s windows,
    the windows of another 100 s that alarm follow the beta-binomial law of the conformal level,
    and the merged alarms are at most those windows."""
    arm, t, q, dq, tau = _free(200_000, 0)
    obs = MomentumObserver(arm)
    half = len(t) // 2
    det = ContactDetector(obs, RateThreshold(6.0, 1.0, noise=0.04)).calibrate(t[:half], q[:half], dq[:half], tau[:half])
    cal = det.threshold.calibration
    assert cal.n_windows == 99 and cal.required_windows == 9  # 100 s less the 0.17 s start-up
    out = det.run(t[half:], q[half:], dq[half:], tau[half:])
    ratio = np.abs(np.asarray(out.r)) / np.asarray(out.threshold)
    start = int(np.searchsorted(t[half:], t[half] + 0.17))
    m = window_maxima([ratio[start:].max(axis=1)], 1000)
    alarms = int(np.count_nonzero(m > 1.0))
    k = _k(cal.n_windows, 0.1)
    law = stats.betabinom(len(m), cal.n_windows + 1 - k, k)
    assert law.ppf(LOW) <= alarms <= law.ppf(HIGH), alarms
    ev = contact_events(t[half:], out.contact, out.link, out.r, merge_s=1.0)
    assert 0 < len(ev) <= alarms + 1 and np.all(np.diff(ev.start_s) >= 1.0)
    # streaming equals the run for the calibrated threshold
    st = det.init(t[half], q[half], dq[half])
    step = jax.jit(lambda s, *a: det.step(s, *a))
    for i in range(half + 1, half + 200):
        st, o = step(st, t[i], q[i], dq[i], tau[i])
    np.testing.assert_allclose(np.asarray(o.threshold), np.asarray(out.threshold)[199], rtol=1e-12)
    np.testing.assert_allclose(np.asarray(o.r), np.asarray(out.r)[199], rtol=1e-9, atol=1e-12)


def test_rate_options_and_refusals():
    arm, t, q, dq, tau = _free(20_000, 1)
    obs = MomentumObserver(arm)
    for bad in (0.0, -1.0, float("nan"), "x"):
        with pytest.raises(OptionError, match="false-alarm rate"):
            RateThreshold(bad)
    with pytest.raises(OptionError, match="window"):
        RateThreshold(1.0, 0.0)
    with pytest.raises(OptionError, match="every window"):
        RateThreshold(120.0, 1.0)
    with pytest.raises(OptionError, match="method"):
        RateThreshold(1.0, method="quantile")
    det = ContactDetector(obs, RateThreshold(1.0))
    with pytest.raises(OptionError, match="not calibrated"):
        det.run(t, q, dq, tau)
    with pytest.raises(OptionError, match="not calibrated"):
        det.init(t[0], q[0], dq[0])
    # 20 s of free motion cannot set 1/min with 1 s windows: say how much is needed
    with pytest.raises(DataError, match=r"needs at least 59 windows .* has 19.8 s \(19 windows\)"):
        det.calibrate(t, q, dq, tau)
    with pytest.raises(DataError, match="at least 30 windows"):
        ContactDetector(obs, RateThreshold(1.0, method="evt")).calibrate(t, q, dq, tau)
    assert required_windows(1.0, 1.0) == 59 and required_windows(0.1, 1.0) == 599 and required_windows(0.1, 1.0, "evt") == 60


@pytest.fixture(scope="module")
def rate_logs(tmp_path_factory):
    """The exact two-link arm (the workflow takes the model object) with 60 s of free motion, and
    a 12 s log with two contacts and a gap in its time stamps."""
    d = tmp_path_factory.mktemp("rate")
    arm, t, q, dq, tau = _free(60_000, 2)
    write_log(d / "free.csv", t, q, tau, dq=dq, ddq=np.gradient(dq, TS, axis=0))
    arm, t, q, dq, tau = _free(12_000, 3)
    tau_ext = np.zeros_like(q)
    tau_ext[3000:3300], tau_ext[9000:9200] = [4.0, -3.0], [0.0, 5.0]
    label = np.where(np.any(tau_ext != 0, axis=1), np.where(tau_ext[:, 1] != 0, 2, 1), 0)
    tg = t.copy()
    tg[6000:] += 0.5  # two recordings in one file
    write_log(d / "gap.csv", tg, q, tau - tau_ext, dq=dq, ddq=np.gradient(dq, TS, axis=0), contact=label)
    return d, arm


def test_create_detector_safe_by_default(rate_logs):
    d, arm = rate_logs
    free = load_log(d / "free.csv")
    with pytest.raises(OptionError, match="--calibrate FREE_LOG"):
        W.create_detector(arm)
    two = load_log(d / "free.csv")
    three = type(two)(two.t, np.c_[two.q, two.q[:, :1]], np.c_[two.dq, two.dq[:, :1]], np.c_[two.ddq, two.ddq[:, :1]],
                      np.c_[two.tau, two.tau[:, :1]], None, "three.csv", {})
    with pytest.raises(DataError, match="3 joints but the model has 2"):
        W.create_detector(arm, calibration=three)
    with pytest.warns(DeprecationWarning, match="no stated false-alarm rate"):
        W.create_detector(arm, threshold="adaptive", noise=0.04)
    det = W.create_detector(arm, calibration=free, false_alarm_rate=1.0)
    assert isinstance(det.threshold, RateThreshold) and det.threshold.calibrated
    assert det.describe()["threshold"]["calibration"]["free_minutes"] == pytest.approx(59 / 60)
    assert isinstance(W.create_detector(arm, levels=[1.0, 1.0]).threshold, FixedThreshold)  # vendor-style limits


def test_gap_log_runs_per_segment_as_cut_by_hand(rate_logs):
    d, arm = rate_logs
    log = load_log(d / "gap.csv")
    assert len(log.segments) == 2 and len(load_log(d / "gap.csv", gap_factor=1000.0).segments) == 1
    free = load_log(d / "free.csv")
    det = W.create_detector(arm, calibration=free, false_alarm_rate=2.0)
    whole = det.run(log.t, log.q, log.dq, log.tau, log.ddq, segments=log.segments)
    for a, b in log.segments:
        piece = det.run(log.t[a:b], log.q[a:b], log.dq[a:b], log.tau[a:b], log.ddq[a:b])
        for f in ("r", "threshold", "contact", "link", "ratio", "valid"):
            np.testing.assert_array_equal(np.asarray(getattr(whole, f))[a:b], np.asarray(getattr(piece, f)))
    events, _, metrics = W.detect_log(arm, log, calibration=free, false_alarm_rate=2.0)
    assert [s["n_events"] for s in metrics["segments"]] == [1, 1] and metrics["scores"]["detection_rate"] == 1.0
    assert metrics["false_alarm_rate_per_min"] == 2.0 and metrics["calibration"]["windows"] == 59
    seg = W.event_segments(log, events)
    for k, (a, b) in enumerate(log.segments):
        ev_k, _, _ = W.detect_log(arm, log.take(np.arange(a, b)), calibration=free, false_alarm_rate=2.0)
        np.testing.assert_array_equal(ev_k.start_s, events.start_s[seg == k])
    with pytest.raises(OptionError, match="gap factor"):
        gap_segments(log.t, 1.0)


def test_online_recalibration_follows_drift_not_contacts():
    """Noise that grows by half after calibration: the static level alarms far above its rate,
    the recalibrating one returns to it (6/min) once its kept windows are the new motion's; a
    contact (far above the level) leaves the level where it was. Streaming equals the run."""
    arm, t, q, dq, tau = _free(180_000, 0)
    n1 = 60_000
    grow = np.clip((np.arange(len(t)) - n1) / 60_000, 0, 1)[:, None]
    tau = tau + grow * 0.22 * np.random.default_rng(5).standard_normal(tau.shape)
    obs = MomentumObserver(arm)
    cut = slice(0, n1)
    last = {}
    for rec in (False, True):
        det = ContactDetector(obs, RateThreshold(6.0, 1.0, noise=0.04, recalibrate=rec)).calibrate(t[cut], q[cut], dq[cut], tau[cut])
        assert det.threshold.adapts is rec
        out = det.run(t[n1:], q[n1:], dq[n1:], tau[n1:])
        ev = contact_events(t[n1:], out.contact, out.link, out.r, merge_s=1.0)
        last[rec] = int(np.sum(ev.start_s > t[n1] + 60.0))  # the last minute, the drift complete
    hi = stats.poisson.ppf(HIGH, 6.0)
    assert last[True] <= hi < last[False], last
    # a 3 s contact at 10x the threshold on the steady part does not move the level
    det = ContactDetector(obs, RateThreshold(6.0, 1.0, noise=0.04, recalibrate=True)).calibrate(t[cut], q[cut], dq[cut], tau[cut])
    tc = tau[:n1].copy()
    base = float(np.asarray(det.threshold.joint_scale)[0] * det.threshold.level)
    tc[20_000:23_000, 0] -= 10.0 * base * float(det.threshold.spread(np.asarray(obs.gain.K))[0])
    out = det.run(t[:n1], q[:n1], dq[:n1], tc)
    th = np.asarray(out.threshold)[:, 0]
    assert abs(th[-1] / th[0] - 1.0) < 0.25 and np.any(np.asarray(out.contact)[20_000:23_000])
    st = det.init(t[0], q[0], dq[0])
    step = jax.jit(lambda s, *a: det.step(s, *a))
    for i in range(1, 2500):
        st, o = step(st, t[i], q[i], dq[i], tc[i])
    np.testing.assert_allclose(np.asarray(o.threshold), np.asarray(out.threshold)[2499], rtol=1e-12)
    with pytest.raises(OptionError, match="contact_factor"):
        RateThreshold(1.0, recalibrate=True, contact_factor=1.0)
