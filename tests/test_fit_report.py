# SPDX-License-Identifier: MIT
"""`lgp fit`'s data-derived defaults on a simulated two-link log: the fit report (through
`workflow.fit_logs` and the CLI, saved in the model file and printed), the do-no-harm guard on
data from an exactly known parametric model, and one-line errors for bad option values."""

import jax
import numpy as np
import pytest
from tolerances import assert_same_posterior, prior_torque_cov
from two_link_logs import URDF, multisine_motion

import lagrangian_gp as lgp
from lagrangian_gp import workflow as W
from lagrangian_gp.cli import main
from lagrangian_gp.data.logs import write_log
from lagrangian_gp.errors import OptionError

RATE = 200.0
SIGMA_TAU = 0.05
FIT = {"urdf": URDF, "samples": 30, "max_iter": 4}


def _make_log(T, seed):
    """The two-link chain's torque of a multi-sine motion (PC-LS can be exact) plus white sensor
    noise SIGMA_TAU: ``(t, q, dq, noisy tau, exact tau)``."""
    t, q, dq, _, tau, rng = multisine_motion(T, RATE, seed)
    return t, q, dq, tau + SIGMA_TAU * rng.standard_normal(q.shape), tau


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("fitreport")
    t, q, dq, tau, _ = _make_log(8, 0)
    write_log(d / "train.csv", t, q, tau, dq=dq + 1e-3 * np.random.default_rng(2).standard_normal(dq.shape))
    t, q, dq, tau, clean = _make_log(4, 1)
    write_log(d / "val.csv", t, q, tau, dq=dq)
    np.save(d / "val_clean.npy", clean)
    return d


@pytest.fixture(scope="module")
def guarded(logs):
    """The default L-GP (auto cut-off and noise, MLL, shrink guard) and its PC-LS prior."""
    model, extra = W.fit_logs([str(logs / "train.csv")], "lgp", **FIT)
    pc, _ = W.fit_logs([str(logs / "train.csv")], "pcls", urdf=URDF)
    return model, extra, pc


@pytest.fixture(scope="module")
def overfit(logs):
    """An L-GP told a torque noise 100x too small: its correction fits the noise. Unguarded and
    guarded (binary), same hyperparameter fit."""
    kw = dict(FIT, noise_tau=(SIGMA_TAU / 10) ** 2, noise_ddq=1e-6, method="lsq")
    off, _ = W.fit_logs([str(logs / "train.csv")], "lgp", guard="off", **kw)
    on, extra = W.fit_logs([str(logs / "train.csv")], "lgp", guard="binary", **kw)
    return off, on, extra


def _val(logs, extra, model):
    log = W.load_log_for_model(extra, str(logs / "val.csv"), model.n_dof)
    return log, W.predict_log(model, log)[0]


def test_fit_report_fields(guarded):
    model, extra, _ = guarded
    rep = extra["fit_report"]
    c = rep["cutoff"]
    assert c["rule"] == "cv" and c["fc_hz"] == extra["cutoff_hz"] and c["fc_hz"] in c["candidates_hz"]
    assert len(c["cv_rms_Nm"]) == len(c["candidates_hz"]) and 0 < c["band_edge_hz"] <= c["fc_hz"] < 0.4 * RATE
    assert rep["filter_inputs"] is True and extra["filter_inputs"] is True
    nz = rep["noise"]
    assert nz["rule"]["tau"].startswith("estimated") and nz["rule"]["ddq"].startswith("estimated")
    # the torque noise is estimated from the PC-LS residual: the simulated sensor noise
    np.testing.assert_allclose(nz["sigma_tau_Nm"], SIGMA_TAU, rtol=0.25)
    np.testing.assert_allclose(np.diag(np.asarray(model.noise_tau)), np.square(nz["sigma_tau_Nm"]), rtol=1e-12)
    h = rep["hyperparameters"]
    assert h["method"] == "mll" and h["fit_samples"] < rep["samples"] == extra["samples"] == 30
    assert rep["samples_rule"] == "given (--samples)"
    g = rep["guard"]
    assert g["mode"] == "shrink" and 0.0 <= g["lambda"] <= 1.0 and "blocks 2, 4" in g["held_out"]
    ch = g["check"]
    assert ch["samples"] > 0 and ch["rms_prior_Nm"] > 0 and ch["rms_lgp_Nm"] > 0 and 0 <= ch["within_2sigma"] <= 1
    assert ch["rms_shrunk_Nm"] <= min(ch["rms_prior_Nm"], ch["rms_lgp_Nm"]) + 1e-12  # λ* minimises the held-out MSE
    text = W.format_fit_report(rep)
    for key in ("cut-off", "noise", "hyperparameters: mll", "held-out check", "do no harm (shrink)"):
        assert key in text, (key, text)


def test_guard_returns_the_prior_on_an_exact_parametric_model(logs, guarded):
    """Data from a model inside PC-LS's class: the guarded L-GP predicts what its prior predicts,
    within the noise, on a new motion; the fitted PC-LS is itself within noise of the truth."""
    model, extra, pc = guarded
    log, mu = _val(logs, extra, model)
    prior_mu = W.predict_log(pc, log)[0]
    lam = extra["fit_report"]["guard"]["lambda"]
    dev = np.sqrt(np.mean((mu - prior_mu) ** 2))
    assert dev <= lam * 10 * SIGMA_TAU + 0.2 * SIGMA_TAU, (dev, lam)
    assert dev < 0.5 * SIGMA_TAU
    clean = np.load(logs / "val_clean.npy")
    assert np.sqrt(np.mean((prior_mu - clean) ** 2)) < SIGMA_TAU


def test_guard_drops_an_overfitted_correction(logs, overfit):
    off, on, extra = overfit
    g = extra["fit_report"]["guard"]
    assert g["mode"] == "binary" and g["lambda"] in (0.0, 1.0)
    log, mu_off = _val(logs, extra, off)
    _, mu_on = _val(logs, extra, on)
    prior_mu = np.asarray(jax.vmap(on.prior.torque)(log.q, log.dq, log.ddq))
    if g["lambda"] == 0.0:
        np.testing.assert_allclose(mu_on, prior_mu, atol=1e-9)
        assert "DROPPED" in g["verdict"]
    else:  # kept: the held-out check said the GP was better than its prior there
        assert g["check"]["rms_lgp_Nm"] < g["check"]["rms_prior_Nm"]
    e_on = np.sqrt(np.mean((mu_on - log.tau) ** 2))
    e_prior = np.sqrt(np.mean((prior_mu - log.tau) ** 2))
    assert e_on <= 1.05 * e_prior
    assert np.sqrt(np.mean((mu_off - prior_mu) ** 2)) > np.sqrt(np.mean((mu_on - prior_mu) ** 2))


def test_cli_fit_prints_and_saves_the_report(logs, capsys):
    out = logs / "cli.npz"
    args = ["fit", str(logs / "train.csv"), "--model", "lgp", "--urdf", URDF, "--samples", "30", "--max-iter", "4",
            "--cutoff-hz", "12", "--noise-tau", "0.0025", "--guard", "binary", "--raw-inputs", "--out", str(out)]
    assert main(args) == 0
    err = capsys.readouterr().err
    assert "[lgp] fit report (lgp)" in err and "cut-off: 12 Hz, given" in err and "do no harm (binary)" in err
    kind, _model, extra = W.load_model(out)
    rep = extra["fit_report"]
    assert kind == "lgp" and rep["cutoff"] == {"rule": "given", "fc_hz": 12.0} and extra["cutoff_hz"] == 12.0
    assert rep["filter_inputs"] is False and extra["preprocessing"][0]["dq"] == "from the file"
    assert rep["noise"]["rule"]["tau"] == "given" and rep["noise"]["rule"]["ddq"].startswith("estimated")
    np.testing.assert_allclose(rep["noise"]["sigma_tau_Nm"], 0.05, rtol=1e-12)
    assert rep["guard"]["mode"] == "binary" and rep["guard"]["lambda"] in (0.0, 1.0)
    assert W.format_fit_report(rep).splitlines()[0] in err
    # pcls: no URDF-free default; the report still says which cut-off and why
    out2 = logs / "pcls.npz"
    assert main(["fit", str(logs / "train.csv"), "--model", "pcls", "--urdf", URDF, "--out", str(out2)]) == 0
    assert "cut-off:" in capsys.readouterr().err
    assert W.load_model(out2)[2]["fit_report"]["cutoff"]["rule"] == "cv"


def test_no_urdf_takes_the_default_cutoff(logs):
    fc, info = W.choose_cutoff([str(logs / "train.csv")])
    assert info["rule"] == "default" and fc == W.DEFAULT_CUTOFF_HZ and "no URDF" in info["note"]


@pytest.mark.parametrize("option,value,words", [
    ("--cutoff-hz", "fast", "'auto' or"), ("--cutoff-hz", "-3", "'auto' or"), ("--cutoff-hz", "nan", "'auto' or"),
    ("--noise-tau", "autox", "'auto' or"), ("--noise-tau", "-1", "'auto' or"), ("--noise-ddq", "inf", "'auto' or"),
    ("--guard", "maybe", "invalid choice"), ("--method", "lbfgs", "invalid choice"), ("--raw-inputs", "yes", "unrecognized"),
])
def test_bad_option_values_are_one_line_usage_errors(logs, capsys, option, value, words):
    with pytest.raises(SystemExit) as e:
        main(["fit", str(logs / "train.csv"), "--model", "lgp", option, value])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "Traceback" not in "\n".join(err) and words in err[-1] and err[-1].startswith("lgp")


def test_cutoff_above_nyquist_is_a_one_line_error(logs, capsys, tmp_path):
    assert main(["fit", str(logs / "train.csv"), "--model", "pcls", "--urdf", URDF, "--cutoff-hz", "150",
                 "--out", str(tmp_path / "m.npz")]) != 0
    lines = [x for x in capsys.readouterr().err.strip().splitlines() if not x.startswith("[lgp fit]")]  # stage progress aside
    assert len(lines) == 1 and "Nyquist" in lines[0] and lines[0].startswith("lgp fit: error:")


@pytest.mark.parametrize("kw,words", [
    ({"cutoff_hz": "fast"}, "--cutoff-hz must be 'auto' or"), ({"cutoff_hz": 0.0}, "--cutoff-hz must be 'auto' or"),
    ({"noise_tau": -1.0}, "--noise-tau must be 'auto' or"), ({"noise_ddq": "lots"}, "--noise-ddq must be 'auto' or"),
    ({"guard": "maybe"}, "--guard must be one of"), ({"method": "adam"}, "--method must be one of"),
    ({"filter_inputs": "yes"}, "filter_inputs must be True or False"),
])
def test_bad_values_through_the_python_api(logs, kw, words):
    with pytest.raises(OptionError, match=words):
        W.fit_logs([str(logs / "train.csv")], "lgp", urdf=URDF, **kw)


def test_shrink_scales_every_posterior_mean_part(two_link_model, tmp_path):
    """posterior.shrink(λ): prior + λ·correction in the torque and the mass matrix (zero prior
    here, so λ times the GP's), the covariance unchanged; λ outside [0, 1] is refused."""
    model, (q, dq, ddq, _) = two_link_model
    half = model.shrink(0.5)
    g, h = model.torque(q[:4], dq[:4], ddq[:4]), half.torque(q[:4], dq[:4], ddq[:4])
    np.testing.assert_allclose(np.asarray(h.mean), 0.5 * np.asarray(g.mean), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.asarray(h.cov), np.asarray(g.cov), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.asarray(half.mass_matrix(q[0])), 0.5 * np.asarray(model.mass_matrix(q[0])), rtol=1e-9)
    np.testing.assert_allclose(np.asarray(model.shrink(0.0).torque(q[:4], dq[:4], ddq[:4]).mean), 0.0, atol=1e-12)
    half.save(tmp_path / "half.npz")  # the file stores the shrunk targets: the loaded model is the shrunk one
    back = lgp.load(tmp_path / "half.npz")
    assert_same_posterior(back.torque(q[:4], dq[:4], ddq[:4]), h, back, prior_cov=prior_torque_cov(back, q[:4], dq[:4], ddq[:4]))
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(ValueError):
            model.shrink(bad)


def test_samples_auto_follows_the_joint_count_and_the_information_limit(tmp_path):
    """`--samples auto` (the default): the L-GP's Gram matrix holds at most GRAM_ENTRIES torque
    observations (100 samples of a 7-joint arm, 350 of a 2-joint one), never more samples than
    the log's information limit 2·f_c·T or its rows; GPs without a mean robot (the SE-GP kinds,
    the zero-mean L-GP) keep 100. The fit report
    says how many and by which rule (a number given: the guarded fit above)."""
    from lagrangian_gp.options import GRAM_ENTRIES, SEGP_SAMPLES

    big = 10**6
    assert W.auto_samples("lgp", 7, big, big) == GRAM_ENTRIES // 7 == 100
    assert W.auto_samples("lgp", 2, big, big) == 350 and W.auto_samples("lgp", 6, big, big) == 116
    assert W.auto_samples("lgp", 2, 80, big) == 80 and W.auto_samples("lgp", 2, big, 50) == 50
    assert W.auto_samples("segp", 2, big, big) == W.auto_samples("pcls-segp", 7, big, big) == SEGP_SAMPLES
    assert W.auto_samples("lgp", 2, 0, big) == 2  # never fewer than two
    assert W.auto_samples("lgp", 2, big, big, mean_robot=False) == SEGP_SAMPLES  # a zero-mean L-GP: as the SE-GP
    t, q, dq, tau, _ = _make_log(1.5, 3)  # a short log: its information limit decides
    write_log(tmp_path / "short.csv", t, q, tau, dq=dq)
    _, extra = W.fit_logs([str(tmp_path / "short.csv")], "lgp", urdf=URDF, max_iter=2)
    rep = extra["fit_report"]
    limit = rep["samples_information_limit"]
    assert limit == int(np.ceil(2 * rep["cutoff"]["fc_hz"] * (t[-1] - t[0]))) < 350
    assert rep["samples"] == extra["samples"] == limit and rep["samples_rule"].startswith("auto")
    assert "auto" in W.format_fit_report(rep)


def test_the_load_friction_rule_through_lgp_fit(tmp_path, guarded):
    """`lgp fit --model pcls --urdf`: on a log whose joint friction grows with the torque
    (μ|τ|σ(q̇), μ = 0.08 / 0.05) the held-out rule keeps the term, the model carries μ and
    predicts new motion far better than PC-LS without it; on the chain's own torques (no such
    friction: the guarded fit's log) it is left out; the fit report and its text say which."""
    import equinox as eqx
    import jax.numpy as jnp

    from lagrangian_gp.baselines import physically_consistent_least_squares
    from lagrangian_gp.robots import chain_from_urdf

    _, extra, _ = guarded
    rep = extra["fit_report"]["load_friction"]  # the L-GP's PC-LS prior, on the plain two-link log
    assert rep["kept"] is False and len(rep["held_out_rms_Nm"]["with"]) == 2 and "prior_parameters" in extra
    assert "load_friction" not in extra["prior_parameters"]
    truth = eqx.tree_at(lambda c: c.load_friction, chain_from_urdf(URDF, viscous=[0.5, 0.3], coulomb=[1.0, 0.6]),
                        jnp.array([0.08, 0.05]))
    t, q, dq, ddq, _, rng = multisine_motion(8, RATE, 5)
    tau = np.asarray(jax.vmap(truth.torque)(q, dq, ddq)) + SIGMA_TAU * rng.standard_normal(q.shape)
    write_log(tmp_path / "drive.csv", t, q, tau, dq=dq, ddq=ddq)
    model, ex = W.fit_logs([str(tmp_path / "drive.csv")], "pcls", urdf=URDF, filter_inputs=False)
    rep = ex["fit_report"]["load_friction"]
    assert rep["kept"] and model.load_friction is not None
    np.testing.assert_allclose(model.load_friction, [0.08, 0.05], atol=0.01)
    assert "load-dependent friction mu|tau|sign(dq): kept" in W.format_fit_report(ex["fit_report"])
    t2, q2, dq2, ddq2, _, _ = multisine_motion(4, RATE, 6)
    tau2 = np.asarray(jax.vmap(truth.torque)(q2, dq2, ddq2))
    plain = physically_consistent_least_squares(model.robot, q, dq, ddq, tau)
    rms = lambda m: float(np.sqrt(np.mean((m.torque_mean(q2, dq2, ddq2) - tau2) ** 2)))  # noqa: E731
    assert rms(model) < 0.3 * rms(plain)


def test_the_presliding_rule_through_lgp_fit(tmp_path, guarded):
    """`lgp fit --urdf` with a friction that builds up over 3 mrad after each reversal (F h, the
    Dahl state of the logged positions, F = 1.0 / 0.6 Nm beside a Coulomb level of 0.4 / 0.2): the rule keeps the term for PC-LS and the L-GP's
    prior, the fit report says so, and predictions on a new log (which compute h from its own
    positions) are far better than with the term off (``presliding="off"``); on the plain
    two-link log it is left out. The L-GP's observer and detector carry the state, in Python and
    in the exported steps."""
    import equinox as eqx

    from lagrangian_gp.robots import chain_from_urdf
    from lagrangian_gp.robots.presliding import PreslidingFriction, presliding_state

    _, extra, _ = guarded
    assert extra["fit_report"]["presliding"]["kept"] is False and "presliding" not in extra["prior_parameters"]
    term = PreslidingFriction([1.0, 0.6], 3e-3)
    truth = chain_from_urdf(URDF, viscous=[0.5, 0.3], coulomb=[0.4, 0.2])

    def log(path, T, seed):
        t, q, dq, ddq, _, rng = multisine_motion(T, RATE, seed)
        clean = np.asarray(jax.vmap(truth.torque)(q, dq, ddq)) + np.asarray(term.torque(presliding_state(q, 3e-3)))
        write_log(path, t, q, clean + SIGMA_TAU * rng.standard_normal(q.shape), dq=dq, ddq=ddq)
        return clean

    log(tmp_path / "train.csv", 8, 5)
    clean = log(tmp_path / "new.csv", 4, 6)
    pc, ex = W.fit_logs([str(tmp_path / "train.csv")], "pcls", urdf=URDF, filter_inputs=False)
    rep = ex["fit_report"]["presliding"]
    assert rep["kept"] and pc.presliding is not None and "pre-sliding friction F h (history state): kept" in W.format_fit_report(ex["fit_report"])
    np.testing.assert_allclose(np.asarray(pc.presliding.force), [1.0, 0.6], atol=0.1)
    off, _ = W.fit_logs([str(tmp_path / "train.csv")], "pcls", urdf=URDF, filter_inputs=False, presliding="off")
    assert off.presliding is None
    from lagrangian_gp.export import friction_yaml, identified_parameters

    from pathlib import Path

    text = Path(friction_yaml(identified_parameters(pc, ex), ["a", "b"], tmp_path / "friction.yaml")).read_text()
    assert f"presliding_force_Nm: {float(pc.presliding.force[1]):.17g}" in text and "presliding_limit_rad: " in text
    new = W.load_log_for_model(ex, str(tmp_path / "new.csv"), 2)
    rms = lambda m: float(np.sqrt(np.mean((W.predict_log(m, new)[0] - clean) ** 2)))  # noqa: E731
    assert rms(pc) < SIGMA_TAU and rms(off) > 3 * rms(pc)
    assert W.evaluate_log(pc, new)["rms_overall_Nm"] < 1.5 * SIGMA_TAU  # the measured torque: the noise and little else

    lgp, lex = W.fit_logs([str(tmp_path / "train.csv")], "lgp", urdf=URDF, filter_inputs=False, samples=30, max_iter=4)
    assert lex["fit_report"]["presliding"]["kept"] and "presliding" in lex["prior_parameters"]
    assert lgp.prior.presliding is not None and rms(lgp) < 2 * SIGMA_TAU
    W.save_fitted(lgp, lex, tmp_path / "lgp.npz")
    _, back, _ = W.load_model(tmp_path / "lgp.npz")
    assert eqx.tree_equal(back.prior.presliding, lgp.prior.presliding)
    r, _, metrics = W.observe_log(back, new)
    stripped = eqx.tree_at(lambda m: m.prior.presliding, back, None)  # the same model, its observer without the history
    _, _, without = W.observe_log(stripped, new)
    # free motion: the residual is the model's error on new motion; without the term it keeps F h
    assert np.all(np.isfinite(r)) and metrics["rms_Nm"] < 0.5 * without["rms_Nm"]
    r_x, _, mx = W.observe_log(back, new, runtime="stablehlo")  # the exported step carries the state too
    assert mx["exported_vs_jax_max_abs_Nm"] < 1e-9 and np.allclose(r_x, r, rtol=0, atol=1e-9)
    from lagrangian_gp.exported import export_detector_step, load_exported
    from lagrangian_gp.options import DetectorOptions, ObserverOptions

    det = W.create_detector(back, DetectorOptions(levels=(0.3, 0.3), observer=ObserverOptions(acceleration="estimate")),
                            sample_time=new.sample_time)
    export_detector_step(det, tmp_path / "det.stablehlo", description={})
    out = det.run(new.t, new.q, new.dq, new.tau)
    r_d, valid, contact, _, _ = load_exported(tmp_path / "det.stablehlo").run(new.t, new.q, new.dq, new.tau)
    assert np.all(valid) and np.allclose(r_d, np.asarray(out.r), rtol=0, atol=1e-9)
    assert np.array_equal(contact, np.asarray(out.contact))


def test_the_torque_delay_rule_through_lgp_fit(tmp_path, logs, guarded):
    """A log whose torque column lags its positions by 2 rows (10 ms at 200 Hz): `lgp fit --urdf
    --torque-delay auto` finds the lag on held-out blocks, aligns the logs by it (and every log
    the model file is used on), and predicts the logged torque of a new log with the same delay
    far better than with the default (no delay); on the plain two-link log the rule keeps none.
    The aligned log pairs the state of row k with the torque of row k + 2 inside each segment."""
    _, extra, _ = guarded
    assert extra["torque_delay_s"] == 0.0 and extra["fit_report"]["torque_delay"]["rule"] == "given"  # the default
    _, plain = W.fit_logs([str(logs / "train.csv")], "pcls", urdf=URDF, torque_delay="auto")
    assert plain["fit_report"]["torque_delay"]["kept"] is False and plain["torque_delay_s"] == 0.0

    def log(path, T, seed):
        t, q, dq, ddq, tau, rng = multisine_motion(T, RATE, seed)
        late = np.concatenate([np.repeat(tau[:1], 2, axis=0), tau[:-2]])  # row k logs the torque of row k - 2
        write_log(path, t, q, late + SIGMA_TAU * rng.standard_normal(q.shape), dq=dq, ddq=ddq)

    log(tmp_path / "train.csv", 8, 7)
    log(tmp_path / "new.csv", 4, 8)
    pc, ex = W.fit_logs([str(tmp_path / "train.csv")], "pcls", urdf=URDF, filter_inputs=False, torque_delay="auto")
    rep = ex["fit_report"]["torque_delay"]
    assert rep["kept"] and rep["lag_samples"] == 2 and ex["torque_delay_s"] == pytest.approx(2 / RATE)
    assert "torque delay: 10 ms (2 samples" in W.format_fit_report(ex["fit_report"])
    assert W.model_info(pc, ex)["torque_delay_s"] == pytest.approx(2 / RATE)
    new = W.load_log_for_model(ex, str(tmp_path / "new.csv"), 2)
    assert len(new) == 4 * RATE - 2 and new.preprocessing["torque_lag_samples"] == 2
    raw = W.load_log_for_model(dict(ex, torque_delay_s=0.0), str(tmp_path / "new.csv"), 2)
    np.testing.assert_array_equal(new.tau, raw.tau[2:])
    np.testing.assert_array_equal(new.q, raw.q[:-2])
    off, ex0 = W.fit_logs([str(tmp_path / "train.csv")], "pcls", urdf=URDF, filter_inputs=False)
    assert ex0["torque_delay_s"] == 0.0 and ex0["fit_report"]["torque_delay"]["rule"] == "given"
    assert W.evaluate_log(pc, new)["rms_overall_Nm"] < 1.5 * SIGMA_TAU < 0.5 * W.evaluate_log(off, raw)["rms_overall_Nm"]
    with pytest.raises(OptionError, match="--torque-delay must be 'auto' or"):
        W.fit_logs([str(tmp_path / "train.csv")], "pcls", urdf=URDF, torque_delay=-1)
