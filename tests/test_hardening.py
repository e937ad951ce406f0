# SPDX-License-Identifier: MIT
"""Bad input never gets a traceback, a silent NaN or invented data: the cases users met, each
with the project's error type and a message that names the problem."""

import json
import os
import zipfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import TWO_LINK_HP, two_link_data

import lagrangian_gp as lgp
from lagrangian_gp.cli import main
from lagrangian_gp.data.logs import LogWarning, load_log, read_log, write_log
from lagrangian_gp.errors import DataError, LogError, ModelFileError, OptionError, OutputError
from lagrangian_gp.observers import MomentumObserver
from lagrangian_gp.robots import TwoLinkArm


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("models")
    rng = np.random.default_rng(0)
    m = lgp.fit(*two_link_data(rng, 6, sigma_tau=0.05), noise_tau=0.01, noise_ddq=1e-4, hyperparameters=TWO_LINK_HP, optimize=False)
    path = d / "m.npz"
    m.save(path)
    return path, m


def _log(tmp_path, name="log.csv", T=200, dt=1e-3, t=None, q=None):
    t = np.arange(T) * dt if t is None else t
    q = np.stack([np.sin(3 * t), np.cos(2 * t)], axis=1) if q is None else q
    tau = np.asarray(jax.vmap(TwoLinkArm().torque)(jnp.asarray(q), jnp.zeros_like(jnp.asarray(q)), jnp.zeros_like(jnp.asarray(q))))
    write_log(tmp_path / name, t, q, tau)
    return tmp_path / name


def _rewrite(src, dst, header=None, drop=(), arrays=None):
    """A copy of model file ``src`` with its header replaced or arrays dropped / replaced."""
    with np.load(src) as z:
        members = {k: z[k] for k in z.files}
    if header is not None:
        members["header"] = np.array(json.dumps(header))
    for k in drop:
        members.pop(k)
    members.update(arrays or {})
    np.savez(dst, **members)
    return dst


class TestModelFiles:
    def _header(self, path):
        with np.load(path) as z:
            return json.loads(str(z["header"]))

    @pytest.mark.parametrize("change, match", [
        (lambda h: h.pop("version"), "version must be an integer"),
        (lambda h: h.pop("kernel"), "no 'kernel'"),
        (lambda h: h.update(kernel={"n_dof": "two"}), "not a valid kernel configuration"),
        (lambda h: h.update(hyperparameters=["kin_chol"]), "do not match its kernel"),
        (lambda h: h.update(jitter="small"), "jitter' must be"),
        (lambda h: h.update(prior={"class": "os.system"}), "not one of the storable robots"),
    ], ids=["no-version", "no-kernel", "bad-kernel", "bad-hp-list", "bad-jitter", "bad-prior"])
    def test_damaged_headers(self, model_file, tmp_path, change, match):
        h = self._header(model_file[0])
        change(h)
        bad = _rewrite(model_file[0], tmp_path / "bad.npz", header=h)
        with pytest.raises(ModelFileError, match=match):
            lgp.load(bad)

    def test_header_that_is_a_list_missing_array_and_newer_version(self, model_file, tmp_path):
        bad = _rewrite(model_file[0], tmp_path / "list.npz", header=[1, 2, 3])
        with pytest.raises(ModelFileError, match="must be a JSON object"):
            lgp.load(bad)
        bad = _rewrite(model_file[0], tmp_path / "nohp.npz", drop=["hp_kin_ls"])
        with pytest.raises(ModelFileError, match="'hp_kin_ls' is missing"):
            lgp.load(bad)
        bad = _rewrite(model_file[0], tmp_path / "nan.npz", arrays={"q": np.full((6, 2), np.nan)})
        with pytest.raises(ModelFileError, match="NaN or inf"):
            lgp.load(bad)
        h = self._header(model_file[0])
        h.update(version=99, written_by="lagrangian_gp 9.1")
        bad = _rewrite(model_file[0], tmp_path / "new.npz", header=h)
        with pytest.raises(ModelFileError, match="written by lagrangian_gp 9.1.*upgrade"):
            lgp.load(bad)

    def test_bad_crc_and_truncated_files(self, model_file, tmp_path):
        data = bytearray(model_file[0].read_bytes())
        with zipfile.ZipFile(model_file[0]) as zf:
            info = zf.getinfo("q.npy")
        # flip a byte inside the stored member's data: its CRC no longer matches
        off = info.header_offset + 30 + len(info.filename) + len(info.extra) + 100
        data[off] ^= 0xFF
        (tmp_path / "crc.npz").write_bytes(bytes(data))
        with pytest.raises(ModelFileError, match="damaged|truncated|CRC"):
            lgp.load(tmp_path / "crc.npz")
        (tmp_path / "cut.npz").write_bytes(model_file[0].read_bytes()[:500])
        with pytest.raises(ModelFileError):
            lgp.load(tmp_path / "cut.npz")

    def test_a_model_file_never_opens_a_path_it_names(self, tmp_path):
        """An identified model embeds its URDF text; a header naming a path is refused, not read."""
        from lagrangian_gp.baselines import least_squares
        from lagrangian_gp.robots import PinocchioRobot, urdf_path

        rng = np.random.default_rng(1)
        robot = PinocchioRobot.from_urdf(urdf_path("two_link"), gravity=(0, 0, -10))
        q, dq, ddq = (rng.uniform(-1, 1, (60, 2)) for _ in range(3))
        m = least_squares(robot, q, dq, ddq, robot.torque(q, dq, ddq) + 0.3 * dq)
        m.save(tmp_path / "ls.npz")
        with np.load(tmp_path / "ls.npz") as z:
            h = json.loads(str(z["header"]))
        secret = tmp_path / "secret.urdf"
        secret.write_text(Path(urdf_path("two_link")).read_text())
        h["urdf"] = str(secret)
        bad = _rewrite(tmp_path / "ls.npz", tmp_path / "path.npz", header=h)
        with pytest.raises(ModelFileError, match="URDF cannot be parsed|not a valid URDF|expected URDF XML text"):
            lgp.load(bad)

    def test_save_never_touches_a_users_tmp_file_and_an_interrupted_save_keeps_the_old_model(self, model_file, tmp_path, monkeypatch):
        path, m = model_file
        target = tmp_path / "arm.npz"
        m.save(target)
        user = tmp_path / "arm.npz.tmp"
        user.write_text("the user's own file")
        old = target.read_bytes()
        m.save(target, overwrite=True)
        assert user.read_text() == "the user's own file"

        def interrupted(*a, **k):
            raise KeyboardInterrupt

        monkeypatch.setattr(np, "savez", interrupted)
        with pytest.raises(KeyboardInterrupt):
            m.save(target, overwrite=True)
        assert target.read_bytes() == old
        assert sorted(p.name for p in tmp_path.iterdir()) == ["arm.npz", "arm.npz.tmp"]  # no temporary left


class TestLogs:
    def test_a_gap_is_a_segment_boundary_not_invented_samples(self, tmp_path):
        t = np.concatenate([np.arange(1000) * 1e-3, 6.0 + np.arange(1000) * 1e-3])  # 2 s of data around a 5 s gap
        log = load_log(_log(tmp_path, t=t, q=np.stack([np.sin(3 * t), np.cos(2 * t)], axis=1)))
        assert len(log) == 2000 and log.segments == ((0, 1000), (1000, 2000))
        assert log.preprocessing["gaps"] == [{"after_t_s": 0.999, "length_s": pytest.approx(5.001)}]
        inner = np.r_[200:800, 1200:1800]  # away from the zero-phase filter's edge transients
        np.testing.assert_allclose(log.dq[inner, 0], 3 * np.cos(3 * t[inner]), atol=1e-3)
        t2 = np.concatenate([np.arange(500) * 1e-3, 86400.0 + np.arange(500) * 1e-3])  # two sessions a day apart
        log2 = load_log(_log(tmp_path, "day.csv", t=t2, q=np.stack([np.sin(3 * t2), np.cos(2 * t2)], axis=1)))
        assert len(log2) == 1000 and len(log2.segments) == 2

    def test_short_segments_are_dropped_with_a_warning(self, tmp_path):
        t = np.concatenate([np.arange(300) * 1e-3, 1.0 + np.arange(5) * 1e-3, 2.0 + np.arange(300) * 1e-3])
        with pytest.warns(LogWarning, match="too short to filter were dropped"):
            log = load_log(_log(tmp_path, t=t, q=np.stack([np.sin(t), np.cos(t)], axis=1)))
        assert len(log) == 600 and not log.rows_match_file and log.rows[300] == 305

    @pytest.mark.parametrize("value, match", [(1e300, "not a physical value"), (np.inf, "NaN or inf")])
    def test_huge_and_infinite_values(self, tmp_path, value, match):
        t = np.arange(50) * 1e-3
        q = np.zeros((50, 2))
        q[7, 1] = value
        p = tmp_path / "big.npz"
        np.savez(p, t=t, q=q, tau=np.zeros((50, 2)))
        with pytest.raises(LogError, match=f"index 7, column 'q2'.*{match}"):
            read_log(p)

    def test_complex_npy_and_directory_logs(self, tmp_path):
        np.savez(tmp_path / "c.npz", t=np.arange(20.0), q=np.zeros((20, 1)) + 1j, tau=np.zeros((20, 1)))
        with pytest.raises(LogError, match="complex"):
            read_log(tmp_path / "c.npz")
        np.save(tmp_path / "a.npy", np.zeros((20, 3)))
        os.replace(tmp_path / "a.npy", tmp_path / "a.npz")
        with pytest.raises(LogError, match="single NumPy array"):
            read_log(tmp_path / "a.npz")
        with pytest.raises(LogError, match="is a directory"):
            read_log(tmp_path)

    @pytest.mark.parametrize("text", [
        "\ufefft,q1,tau1\n" + "".join(f"{i / 1000},{np.sin(i / 100)},0\n" for i in range(40)),
        "T; Q1; TAU1\n" + "".join(f"{i / 1000};{np.sin(i / 100)};0\n" for i in range(40)),
        "t\tq1\ttau1\n" + "".join(f"{i / 1000}\t{np.sin(i / 100)}\t0\n" for i in range(40)),
    ], ids=["bom", "semicolon-upper", "tab"])
    def test_common_csv_dialects_are_read(self, tmp_path, text):
        p = tmp_path / "d.csv"
        p.write_text(text, encoding="utf-8")
        raw = read_log(p)
        assert raw["q"].shape == (40, 1) and raw["t"][1] == 0.001

    def test_one_column_header_says_why(self, tmp_path):
        p = tmp_path / "s.csv"
        p.write_text("t q1 tau1\n" + "".join(f"{i} 0 0\n" for i in range(20)))
        with pytest.raises(LogError, match="separator"):
            read_log(p)


class TestCommandLine:
    def test_options_are_checked_before_any_work(self, tmp_path, capsys):
        log = _log(tmp_path)
        for args, match in [
            (["--max-iter", "-1"], "--max-iter: must be an integer >= 1"),
            (["--periodic-joints", "a,b"], "--periodic-joints: must be comma-separated"),
            (["--samples", "1"], "--samples: must be 'auto' or an integer >= 2"),
            (["--noise-tau", "nan"], "--noise-tau: must be 'auto' or a number >= 0"),
        ]:
            with pytest.raises(SystemExit) as ei:
                main(["fit", str(log), "--model", "lgp", *args, "--out", str(tmp_path / "m.npz")])
            assert ei.value.code == 2
            err = capsys.readouterr().err.strip()
            assert len(err.splitlines()) == 1 and match in err, err

    @pytest.mark.parametrize("out, match", [("x.model", "must end in .npz"), ("nodir/x.npz", "does not exist"), (".", "is a directory")])
    def test_output_paths_fail_before_the_fit(self, tmp_path, capsys, out, match, monkeypatch):
        monkeypatch.chdir(tmp_path)
        log = _log(tmp_path)
        assert main(["fit", str(log), "--model", "lgp", "--out", out]) == 1
        err = capsys.readouterr().err
        assert match in err and len(err.strip().splitlines()) == 1 and "iter" not in err  # no fitting happened

    def test_cutoff_above_nyquist_and_the_predict_override(self, tmp_path, model_file, capsys):
        log = _log(tmp_path)
        assert main(["fit", str(log), "--model", "segp", "--cutoff-hz", "900", "--out", str(tmp_path / "m.npz")]) == 1
        assert "not below the log's Nyquist frequency 500" in capsys.readouterr().err
        path, _ = model_file
        out = tmp_path / "p.csv"
        assert main(["predict", str(path), str(log), "--cutoff-hz", "10", "--out", str(out)]) == 0
        assert main(["predict", str(path), str(log), "--cutoff-hz", "600", "--out", str(tmp_path / "q.csv")]) == 1
        assert "Nyquist" in capsys.readouterr().err

    def test_output_rows_match_the_input_samples(self, tmp_path, model_file):
        """A log with dropped rows and jittered time stamps: one output row per input row, with
        the input's own time stamps (not a resampled grid)."""
        rng = np.random.default_rng(3)
        t = np.sort(rng.choice(np.arange(3000) * 1e-3, 2700, replace=False)) + rng.uniform(0, 2e-4, 2700)
        log = _log(tmp_path, t=t, q=np.stack([np.sin(3 * t), np.cos(2 * t)], axis=1))
        for cmd in (["predict"], ["observe"]):
            out = tmp_path / f"{cmd[0]}.csv"
            assert main([*cmd, str(model_file[0]), str(log), "--out", str(out)]) == 0
            P = np.loadtxt(out, delimiter=",", skiprows=1)
            assert P.shape[0] == 2700
            np.testing.assert_allclose(P[:, 0], t, rtol=0, atol=1e-9)

    def test_a_robot_that_never_moves_gets_a_warning_naming_the_joints(self, tmp_path, capsys):
        t = np.arange(300) * 1e-3
        q = np.stack([np.sin(3 * t), np.zeros_like(t)], axis=1)
        log = _log(tmp_path, t=t, q=q)
        assert main(["fit", str(log), "--model", "segp", "--samples", "20", "--out", str(tmp_path / "m.npz")]) == 0
        err = capsys.readouterr().err
        assert "warning: joint(s) [2] do not move" in err

    def test_observe_without_a_covariance_writes_no_nan(self, tmp_path, capsys):
        from lagrangian_gp.baselines import least_squares
        from lagrangian_gp.robots import PinocchioRobot, urdf_path

        rng = np.random.default_rng(4)
        robot = PinocchioRobot.from_urdf(urdf_path("two_link"), gravity=(0, 0, -10))
        q, dq, ddq = (rng.uniform(-1, 1, (60, 2)) for _ in range(3))
        least_squares(robot, q, dq, ddq, robot.torque(q, dq, ddq)).save(tmp_path / "ls.npz", extra={"cutoff_hz": 20.0})
        log = _log(tmp_path)
        assert main(["observe", str(tmp_path / "ls.npz"), str(log), "--out", str(tmp_path / "r.csv")]) == 0
        text = (tmp_path / "r.csv").read_text()
        assert "nan" not in text.lower() and text.splitlines()[0] == "t,r1,r2,bound" and text.splitlines()[1].endswith(",")


class TestObserverStreams:
    def test_bad_first_samples_and_shapes(self):
        obs = MomentumObserver(TwoLinkArm())
        t = np.arange(10) * 1e-3
        q = np.zeros((10, 2))
        t_bad = t.copy()
        t_bad[0] = np.nan
        with pytest.raises(DataError, match="t contains NaN"):
            obs.run(t_bad, q, q, q)
        with pytest.raises(DataError, match="t0 must be a finite"):
            obs.init(np.nan, q[0], q[0])
        st = obs.init(0.0, q[0], q[0])
        with pytest.raises(DataError, match=r"q must have shape \(2,\)"):
            obs.step(st, 1e-3, np.zeros(3), q[0], q[0])
        with pytest.raises(OptionError, match="robot model or a fitted model"):
            MomentumObserver("a model")


def test_every_error_type_is_a_value_error():
    for cls in (DataError, LogError, ModelFileError, OptionError, OutputError, lgp.errors.NumericalError):
        assert issubclass(cls, lgp.errors.LagrangianGPError) and issubclass(cls, ValueError)


def test_the_cli_turns_any_exception_into_one_line(tmp_path, capsys, monkeypatch):
    from lagrangian_gp import workflow

    def boom(*a, **k):
        raise RuntimeError("something\nunexpected")

    monkeypatch.setattr(workflow, "load_model", boom)
    assert main(["evaluate", "m.npz", "log.csv"]) == 1
    err = capsys.readouterr().err
    assert err.strip() == "lgp evaluate: error: something unexpected"
    with pytest.raises(RuntimeError):
        main(["--debug", "evaluate", "m.npz", "log.csv"])


def test_three_inputs_that_used_to_slip_through(tmp_path, capsys):
    """A 16-row log with uneven stamps (too few points on the uniform grid a low-pass needs), a
    constant measured torque (SMSE undefined, not 1e28) and --samples taking every row."""
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.uniform(0.5e-3, 1.5e-3, 16))
    q = np.sin(t[:, None] * [1.0, 2.0])
    write_log(tmp_path / "uneven16.csv", t, q, 3 * q)
    with pytest.raises(LogError, match=r"uneven time stamps give \d+ points on a uniform grid"):
        with pytest.warns(LogWarning, match="too short to filter"):
            load_log(tmp_path / "uneven16.csv")
    t = np.arange(200) * 1e-3
    q = np.sin(t[:, None] * [1.0, 2.0])
    write_log(tmp_path / "const.csv", t, q, np.full_like(q, 2.5), dq=np.cos(t[:, None] * [1.0, 2.0]) * [1.0, 2.0], ddq=np.zeros_like(q))
    write_log(tmp_path / "n16.csv", t[:16], q[:16], 3 * q[:16], dq=np.ones((16, 2)), ddq=np.zeros((16, 2)))
    assert main(["fit", str(tmp_path / "n16.csv"), "--model", "segp", "--samples", "16", "--out", str(tmp_path / "m.npz")]) == 0
    assert "takes every one of the logs' 16 rows" in capsys.readouterr().err
    assert main(["evaluate", str(tmp_path / "m.npz"), str(tmp_path / "const.csv"), "--json", str(tmp_path / "e.json")]) == 0
    assert "is constant" in capsys.readouterr().err
    res = json.loads((tmp_path / "e.json").read_text())
    assert res["smse"] == [None, None] and res["smse_overall"] is None and res["rms_overall_Nm"] > 0
