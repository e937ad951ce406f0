# SPDX-License-Identifier: MIT
"""Users' logs through every command (`lgp fit / predict / evaluate / observe`) and the same
numbers from the Python API; malformed files get messages naming the file, column and row."""

import json
import subprocess
import sys

import numpy as np
import pytest
from two_link_logs import URDF, multisine_motion

from lagrangian_gp import workflow as W
from lagrangian_gp.cli import main
from lagrangian_gp.data.logs import load_log, read_log, write_log

RATE = 200.0


def _make_log(T, seed, ext):
    """The two-link chain's motor torque for a multi-sine motion while an external torque step
    acts (``ext``), plus sensor noise: ``(t, q, tau_m, tau_ext)``."""
    t, q, _, _, tau_true, rng = multisine_motion(T, RATE, seed)
    tau_ext = np.where(t[:, None] > T / 2, np.array([1.0, -0.5]), 0.0) if ext else np.zeros_like(q)
    return t, q, tau_true - tau_ext + 0.05 * rng.standard_normal(q.shape), tau_ext


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("logs")
    t, q, tau, _ = _make_log(8, 0, False)
    write_log(d / "train.csv", t, q, tau)
    t, q, tau, te = _make_log(4, 1, True)
    write_log(d / "contact.npz", t, q, tau, tau_ext=te)
    return d


@pytest.fixture(scope="module")
def fitted(logs):
    """One model file of every kind, fitted through the CLI."""
    out = {}
    for kind, extra in (("lgp", ["--urdf", URDF, "--samples", "30", "--max-iter", "4"]), ("pcls", ["--urdf", URDF]),
                        ("ls", ["--urdf", URDF]), ("segp", ["--samples", "30"]), ("pcls-segp", ["--urdf", URDF, "--samples", "30"])):
        path = logs / f"{kind}.npz"
        assert main(["fit", str(logs / "train.csv"), "--model", kind, *extra, "--out", str(path)]) == 0
        out[kind] = path
    return out


def test_every_command_agrees_with_the_python_api(logs, fitted, capsys):
    data = logs / "contact.npz"
    for kind, path in fitted.items():
        k, model, extra = W.load_model(path)
        assert k == {"pcls-segp": "segp"}.get(kind, kind) and extra["model"] == kind  # the class's kind, the fit's model
        assert extra["n_dof"] == 2 and extra["preprocessing"][0]["dq"].startswith("low-pass")
        log = W.load_log_for_model(extra, data, 2)  # the model's preprocessing (cut-off, input filtering)
        # evaluate
        js = logs / f"eval_{kind}.json"
        assert main(["evaluate", str(path), str(data), "--json", str(js)]) == 0
        got = json.loads(js.read_text())
        ref = W.evaluate_log(model, log)
        np.testing.assert_allclose(got["rms_Nm"], ref["rms_Nm"], rtol=1e-12)
        assert len(got["smse"]) == 2 and got["rms_overall_Nm"] > 0
        # predict
        csv = logs / f"pred_{kind}.csv"
        assert main(["predict", str(path), str(data), "--out", str(csv)]) == 0
        header = csv.read_text().splitlines()[0].split(",")
        P = np.loadtxt(csv, delimiter=",", skiprows=1)
        mean, std = W.predict_log(model, log)
        np.testing.assert_allclose(P[:, 1:3], mean, rtol=1e-8, atol=1e-8)
        err_cols = ["tau_err_std1", "tau_err_std2"] if extra.get("error_model") else []  # a fitted model's error model
        if model.has_covariance:
            assert header == ["t", "tau_hat1", "tau_hat2", "tau_std1", "tau_std2", "tau_pred_std1", "tau_pred_std2", *err_cols]
            np.testing.assert_allclose(P[:, 3:5], std, rtol=1e-8, atol=1e-8)
            # the predictive standard deviation: the posterior's plus the noise, as predictive_torque gives it
            pred = model.predictive_torque(log.q, log.dq, log.ddq)
            want = np.sqrt(np.diagonal(np.asarray(pred.cov), axis1=1, axis2=2))
            np.testing.assert_allclose(P[:, 5:7], want, rtol=1e-8, atol=1e-8)
            assert np.all(P[:, 5:7] > P[:, 3:5])
        else:
            assert header == ["t", "tau_hat1", "tau_hat2", *err_cols]
        if err_cols:  # the error model's σ(x), as error_model_of(extra) gives it
            np.testing.assert_allclose(P[:, -2:], W.error_model_of(extra).std(log.dq, log.ddq, mean), rtol=1e-8)
    capsys.readouterr()
    # observe: against tau_ext, the adaptive L-GP PD-MO and a static classical MO on PC-LS
    for kind, extra in (("lgp", ["--observer", "pd-mo", "--gain", "adaptive"]), ("pcls", ["--observer", "mo"])):
        out, js = logs / f"obs_{kind}.csv", logs / f"obs_{kind}.json"
        assert main(["observe", str(fitted[kind]), str(data), *extra, "--out", str(out), "--json", str(js)]) == 0
        R = np.genfromtxt(out, delimiter=",", skip_header=1)  # an empty bound cell reads as nan here
        assert out.read_text().splitlines()[0] == "t,r1,r2,bound"
        k, model, ex = W.load_model(fitted[kind])
        log = load_log(data, cutoff_hz=ex["cutoff_hz"])
        obs = ["pd-mo", "adaptive"] if kind == "lgp" else ["mo", "static"]
        r, bound, metrics = W.observe_log(model, log, observer=obs[0], gain=obs[1])
        np.testing.assert_allclose(R[:, 1:3], r, atol=1e-8)
        m = json.loads(js.read_text())
        assert m["reference"] == "tau_ext" and abs(m["rms_Nm"] - metrics["rms_Nm"]) < 1e-12
        # the observer finds the external step: late residual near (1, -0.5) Nm
        late = log.t > log.t[-1] - 0.5
        np.testing.assert_allclose(r[late].mean(axis=0), [1.0, -0.5], atol=0.35)
        if kind == "lgp":
            assert np.all(np.isfinite(bound)) and m["within_bound_frac"] > 0.9
            np.testing.assert_allclose(R[:, 3], bound, rtol=1e-8)
        else:
            assert bound is None and "bound_mean" not in m
            assert all(line.endswith(",") for line in out.read_text().splitlines()[1:])  # empty cells, never "nan"
    capsys.readouterr()
    # an SE-GP has no mass matrix; the adaptive gain needs an L-GP: one-line refusals
    assert main(["observe", str(fitted["segp"]), str(data), "--out", str(logs / "x.csv")]) == 1
    assert main(["observe", str(fitted["pcls"]), str(data), "--gain", "adaptive", "--out", str(logs / "x.csv")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "no mass matrix" in err[0] and "posterior covariance" in err[1]


def test_sparse_fit_uses_every_sample(logs, fitted, capsys):
    """`lgp fit --sparse M`: the exact L-GP's hyperparameters, then a sparse L-GP on all 1600
    samples; evaluate and the adaptive observer run on it through the same commands."""
    from lagrangian_gp import SparseLagrangianGP

    path = logs / "sparse.npz"
    args = ["fit", str(logs / "train.csv"), "--model", "lgp", "--urdf", URDF, "--samples", "30", "--max-iter", "4"]
    assert main([*args, "--sparse", "4", "--out", str(path)]) == 0
    kind, model, extra = W.load_model(path)
    assert kind == "lgp" and isinstance(model, SparseLagrangianGP)
    assert extra["sparse"]["n_data"] == 1600 == model.n_data and extra["sparse"]["approximation"] == "vfe"
    _, exact, _ = W.load_model(fitted["lgp"])
    assert {k: np.asarray(v).tolist() for k, v in model.hyperparameters.items()} == {
        k: np.asarray(v).tolist() for k, v in exact.hyperparameters.items()}
    data = logs / "contact.npz"
    js = logs / "eval_sparse.json"
    assert main(["evaluate", str(path), str(data), "--json", str(js)]) == 0
    rms_sparse = json.loads(js.read_text())["rms_overall_Nm"]
    rms_exact = W.evaluate_log(exact, load_log(data, cutoff_hz=extra["cutoff_hz"]))["rms_overall_Nm"]
    assert rms_sparse < 1.5 * rms_exact, (rms_sparse, rms_exact)
    out = logs / "obs_sparse.csv"
    assert main(["observe", str(path), str(data), "--observer", "mo", "--gain", "adaptive", "--out", str(out)]) == 0
    R = np.loadtxt(out, delimiter=",", skiprows=1)
    late = R[:, 0] > R[-1, 0] - 0.5
    np.testing.assert_allclose(R[late, 1:3].mean(axis=0), [1.0, -0.5], atol=0.35)
    assert extra["sparse"]["inducing"] == "4" and extra["sparse"]["inducing_sizes"]["kinetic"] == 4
    capsys.readouterr()
    assert main([*args[:4], "--model", "gp", "--sparse", "4", "--out", str(logs / "y.npz")]) == 1
    assert "--sparse needs --model lgp" in capsys.readouterr().err
    for bad in ("0", "4,4", "20,5,x,5", "20,0,5,5"):  # refused before any log is read or fit started
        assert main([*args, "--sparse", bad, "--out", str(logs / "y.npz")]) == 1
        err = capsys.readouterr().err
        assert "--sparse" in err and "inducing" in err, err
    assert not (logs / "y.npz").exists()


def test_model_file_loads_in_a_fresh_process(logs, fitted):
    data = logs / "contact.npz"
    pred = logs / "pred_lgp.csv"
    if not pred.exists():
        assert main(["predict", str(fitted["lgp"]), str(data), "--out", str(pred)]) == 0
    code = (
        "import sys, numpy as np, lagrangian_gp; lagrangian_gp.configure(); from lagrangian_gp import workflow as W;"
        f"k, m, e = W.load_model({str(fitted['lgp'])!r}); log = W.load_log_for_model(e, {str(data)!r}, 2);"
        "mu, sd = W.predict_log(m, log); np.save(sys.argv[1], mu)"
    )
    outp = logs / "fresh.npy"
    subprocess.run([sys.executable, "-c", code, str(outp)], check=True)
    P = np.loadtxt(pred, delimiter=",", skiprows=1)
    np.testing.assert_allclose(np.load(outp), P[:, 1:3], rtol=1e-8, atol=1e-8)


def test_outputs_are_never_overwritten_unless_asked(logs, fitted, capsys):
    target = logs / "keep.csv"
    target.write_text("user data")
    assert main(["predict", str(fitted["pcls"]), str(logs / "contact.npz"), "--out", str(target)]) == 1
    assert target.read_text() == "user data"
    assert "exists" in capsys.readouterr().err
    assert main(["fit", str(logs / "train.csv"), "--model", "pcls", "--urdf", URDF, "--out", str(fitted["pcls"])]) == 1
    assert main(["predict", str(fitted["pcls"]), str(logs / "contact.npz"), "--out", str(target), "--overwrite"]) == 0
    assert target.read_text().startswith("t,tau_hat1")


def test_fit_refusals(logs, capsys):
    assert main(["fit", str(logs / "train.csv"), "--model", "pcls", "--out", str(logs / "n.npz")]) == 1
    assert "--urdf" in capsys.readouterr().err
    assert main(["fit", str(logs / "train.csv"), "--model", "gp", "--samples", "100000", "--out", str(logs / "n.npz")]) == 1
    assert "exceeds" in capsys.readouterr().err


def _csv(tmp_path, text, name="bad.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    "text, match",
    [
        ("t,q1,q2\n0,1,2\n", "missing column.*tau1..tauN"),
        ("t,q1,q2,tau1\n" + "".join(f"{i},0,0,0\n" for i in range(20)), "unequal joint counts: q has 2 joints but tau has 1"),
        ("t,q1,tau1\n0,0,0\n0.1,abc,0\n", "row 3, column 'q1': 'abc' is not a number"),
        ("t,q1,tau1\n" + "".join(f"{i},0,{'nan' if i == 7 else 0}\n" for i in range(20)), "row 9, column 'tau1'.*NaN"),
        ("t,q1,tau1\n" + "".join(f"{min(i, 5)},0,0\n" for i in range(20)), "time stamps do not increase at row 8"),
        ("t,q1,tau1\n" + "".join(f"{i},0,0\n" for i in range(5)), "too few samples: 5"),
        ("t,q1,q3,tau1,tau2\n0,0,0,0,0\n", "numbered q1..q2 without gaps"),
        ("", "empty"),
    ],
    ids=["missing", "joints", "non-numeric", "nan", "time", "few", "gap", "empty"],
)
def test_malformed_csv_messages(tmp_path, text, match):
    p = _csv(tmp_path, text)
    with pytest.raises(ValueError, match=match) as ei:
        read_log(p)
    assert str(p) in str(ei.value)


def test_malformed_npz_and_cli_one_line(tmp_path, capsys):
    p = tmp_path / "bad.npz"
    np.savez(p, t=np.arange(20.0), q=np.zeros((20, 2)))
    with pytest.raises(ValueError, match="missing array.*tau"):
        read_log(p)
    np.savez(p, t=np.arange(20.0), q=np.zeros((20, 2)), tau=np.zeros((19, 2)))
    with pytest.raises(ValueError, match=r"tau must have shape \(20, N\)"):
        read_log(p)
    assert main(["fit", str(p), "--model", "gp", "--out", str(tmp_path / "m.npz")]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "bad.npz" in err


def test_preprocessing_resamples_and_differentiates(tmp_path):
    rng = np.random.default_rng(0)
    t = np.arange(2000) * 2e-3 + rng.uniform(-4e-4, 4e-4, 2000)  # a logger with ±20 % jitter
    w = 2 * np.pi * 0.5
    write_log(tmp_path / "nu.csv", t, np.sin(w * t)[:, None], np.cos(w * t)[:, None])
    log = load_log(tmp_path / "nu.csv")
    # the log keeps the recorded samples and time stamps; derivatives came from a uniform grid
    assert log.preprocessing["resampled"] and len(log) == 2000 and np.array_equal(log.t, np.sort(t))
    inner = slice(200, -200)  # away from the zero-phase filter's edge transients
    np.testing.assert_allclose(log.dq[inner, 0], w * np.cos(w * log.t[inner]), atol=2e-3)
    np.testing.assert_allclose(log.ddq[inner, 0], -(w**2) * np.sin(w * log.t[inner]), atol=2e-2)
    # given dq and ddq are used as they are
    tt = np.arange(100) * 0.01
    write_log(tmp_path / "full.npz", tt, np.zeros((100, 1)), np.zeros((100, 1)), dq=np.ones((100, 1)), ddq=2 * np.ones((100, 1)))
    lg = load_log(tmp_path / "full.npz")
    assert lg.preprocessing["dq"] == lg.preprocessing["ddq"] == "from the file" and np.all(lg.ddq == 2)


def test_help_has_examples(capsys):
    for cmd in ("fit", "predict", "evaluate", "observe"):
        with pytest.raises(SystemExit) as ei:
            main([cmd, "--help"])
        assert ei.value.code == 0
        assert "example" in capsys.readouterr().out


def test_pcls_segp_is_pcls_plus_an_segp_on_its_residual(logs, fitted, tmp_path, capsys):
    """``--model pcls-segp``: its PC-LS part is the ``pcls`` model of the same logs, its mean is
    that model's torque plus an SE-GP fitted to the residual (on the training samples it sits
    closer to the measured torque than PC-LS alone), its URDF export is the PC-LS part, and it
    needs a URDF."""
    import jax

    from lagrangian_gp.baselines import SEGP
    from lagrangian_gp.export import identified_parameters

    _, sp, sp_extra = W.load_model(fitted["pcls-segp"])
    _, pc, pc_extra = W.load_model(fitted["pcls"])
    assert isinstance(sp, SEGP) and sp.prior is not None
    np.testing.assert_array_equal(identified_parameters(sp, sp_extra)["pi"], np.asarray(pc.pi))  # the same identification
    log = W.load_log_for_model(sp_extra, logs / "train.csv", 2)
    idx = W.training_indices(len(log), 30)
    X = (log.q[idx], log.dq[idx], log.ddq[idx])
    prior = np.asarray(jax.vmap(sp.prior.torque)(*X))
    np.testing.assert_allclose(prior, np.asarray(pc.torque_mean(*X)), rtol=1e-9, atol=1e-9 * np.abs(prior).max())
    rms = lambda e: float(np.sqrt(np.mean(e**2)))  # noqa: E731
    assert rms(np.asarray(sp.torque_mean(*X)) - log.tau[idx]) < rms(prior - log.tau[idx])
    assert main(["fit", str(logs / "train.csv"), "--model", "pcls-segp", "--out", str(tmp_path / "x.npz")]) != 0
    assert "--model pcls-segp identifies a robot's parameters: give its URDF" in capsys.readouterr().err


def test_fit_logs_from_arrays_equals_the_file(tmp_path):
    """The CLI's pipeline in Python: a log made from arrays of raw signals is preprocessed by
    the fit exactly as the same samples in a file (the data-derived cut-off included)."""
    import lagrangian_gp as lgp

    t, q, dq, ddq, tau, rng = multisine_motion(6, 500.0, 3)
    tau = tau + 0.02 * rng.standard_normal(tau.shape)
    write_log(tmp_path / "run.csv", t, q, tau, dq=dq)
    log = lgp.RobotLog.from_arrays(t, q, tau, dq=dq, name="run")
    assert log.raw is not None and log.source == "run" and len(log) == len(t)
    a, ea = lgp.fit_logs([log], "pcls", urdf=URDF)
    b, eb = W.fit_logs([tmp_path / "run.csv"], "pcls", urdf=URDF)
    assert ea["cutoff_hz"] == eb["cutoff_hz"] and ea["sources"] == ["run"]
    np.testing.assert_array_equal(a.pi, b.pi)  # the same samples through the same operations
    with pytest.raises(Exception, match="time stamps do not increase"):
        lgp.RobotLog.from_arrays(t[::-1], q, tau)


def test_the_commands_of_your_robot_md_run(tmp_path, capsys):
    """docs/your-robot.md's six commands, as printed there, on a small two-link log (the L-GP fit
    with fewer samples and iterations to stay small); each must succeed and write its files."""
    import re
    import shlex
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "your-robot.md").read_text()
    block = text.split("## Six commands", 1)[1].split("```bash", 1)[1].split("```", 1)[0]
    commands = [shlex.split(line) for line in block.strip().splitlines() if line.startswith("lgp ")]
    assert len(commands) == 6
    for name, T, seed in (("train.csv", 8, 0), ("val.csv", 4, 1)):
        t, q, dq, ddq, tau, rng = multisine_motion(T, 500.0, seed)
        write_log(tmp_path / name, t, q, tau + 0.02 * rng.standard_normal(tau.shape), dq=dq)
    # a payload needs a spatial arm: the bare iiwa (its URDF parameters as the model) and a log with a 1.2 kg tool
    from lagrangian_gp.baselines import IdentifiedModel
    from lagrangian_gp.data import FourierTrajectory
    from lagrangian_gp.payload import payload_parameters, payload_regressor
    from lagrangian_gp.robots import PinocchioRobot, urdf_path

    iiwa = PinocchioRobot.from_urdf(urdf_path("iiwa14"))
    bare = IdentifiedModel(robot=iiwa, pi=iiwa.dynamic_parameters(), viscous=np.zeros(7), coulomb=np.zeros(7), offset=np.zeros(7),
                           method="pc-ls", n_base=43, lmi_min_eig=np.ones(7), rms_fit=0.0, urdf=iiwa.urdf)
    bare.save(tmp_path / "bare.npz", extra={"model": "pcls", "n_dof": 7, "cutoff_hz": 20.0})
    rng = np.random.default_rng(11)
    traj = FourierTrajectory(rng.uniform(-0.5, 0.5, 7), 1.5 * rng.standard_normal((7, 3)), 1.5 * rng.standard_normal((7, 3)), 3.0)
    t = np.arange(1500) * 1e-3
    q, dq, ddq = traj.evaluate(t)
    tau = bare.torque_mean(q, dq, ddq) + payload_regressor(iiwa, "iiwa_link_ee", q, dq, ddq) @ payload_parameters(
        1.2, (0.01, 0.0, 0.06), (0.0022, 0.0022, 0.0016))
    write_log(tmp_path / "tool.csv", t, q, tau, dq=dq, ddq=ddq)
    spatial = {"robot.urdf": urdf_path("iiwa14"), "tool0": "iiwa_link_ee", "arm.npz": str(tmp_path / "bare.npz")}
    subst = {"robot.urdf": str(URDF), "tool0": "link_tip"}
    for argv in commands:
        sub = spatial if argv[1] == "payload" else subst
        argv = [sub.get(a, a) for a in argv[1:]]
        argv = [a if not re.fullmatch(r"[\w.]+\.(csv|npz|json|png)", a) else str(tmp_path / a) for a in argv]
        if argv[:1] == ["fit"] and "lgp" in argv:
            argv += ["--samples", "24", "--max-iter", "3"]
        assert main(argv) == 0, (argv, capsys.readouterr().err[-800:])
    for f in ("pcls.npz", "arm.npz", "fit.json", "eval.json", "eval.png", "r.csv", "r.png", "events.csv", "detect.json",
              "detect.png", "payload.json"):
        assert (tmp_path / f).exists(), f
    capsys.readouterr()
