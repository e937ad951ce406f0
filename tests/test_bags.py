# SPDX-License-Identifier: MIT
"""ROS bags and named joints: bags written here (ROS 1, ROS 2 sqlite3 and mcap, as folders and
as bare storage files) with the joints in a shuffled order and an extra finger joint read as
the CSV in the URDF's order; named CSV columns in any order; ``--joints`` for numbered
columns; every error case; ``lgp convert``."""

import json
import shutil
from pathlib import Path

import jax
import numpy as np
import pytest

pytest.importorskip("rosbags")
from rosbags.rosbag1 import Writer as Writer1  # noqa: E402
from rosbags.rosbag2 import StoragePlugin  # noqa: E402
from rosbags.rosbag2 import Writer as Writer2  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from lagrangian_gp.cli import main  # noqa: E402
from lagrangian_gp.data.logs import LogSource, load_log, read_log, write_log  # noqa: E402
from lagrangian_gp.errors import LogError, OptionError  # noqa: E402
from lagrangian_gp.robots import chain_from_urdf, urdf_path  # noqa: E402

URDF = urdf_path("two_link")
JS = "sensor_msgs/msg/JointState"
ORDER = ["panda_finger_joint1", "joint_2", "joint_1"]  # as a driver may publish them: not the URDF's order


def _motion(T=1500, rate=500.0):
    """The two-link URDF arm (viscous friction) on a multi-sine, and a finger joint that moves."""
    robot = chain_from_urdf(URDF, viscous=[0.5, 0.3])
    t = np.arange(T) / rate
    w = 2 * np.pi * np.array([[0.3, 0.8], [0.45, 1.1]])
    q = np.sum(0.5 * np.sin(w[None] * t[:, None, None] + np.array([[0.3, 1.0], [2.0, 0.5]])), -1)
    dq = np.sum(0.5 * w * np.cos(w[None] * t[:, None, None] + np.array([[0.3, 1.0], [2.0, 0.5]])), -1)
    ddq = -np.sum(0.5 * w**2 * np.sin(w[None] * t[:, None, None] + np.array([[0.3, 1.0], [2.0, 0.5]])), -1)
    tau = np.asarray(jax.vmap(robot.torque)(q, dq, ddq)) + 0.02 * np.random.default_rng(0).standard_normal(q.shape)
    finger = np.c_[0.02 + 0.01 * np.sin(t), 0.01 * np.cos(t), np.zeros_like(t)]  # (q, dq, effort)
    return t, q, dq, tau, finger


def _messages(ts, t, q, dq, tau, finger, t0_ns=1_700_000_000_000_000_000, zero_stamps=False):
    """JointState messages in the ORDER of names (finger first), header stamps t0 + t."""
    JointState, Header, Time = (ts.types[k] for k in (JS, "std_msgs/msg/Header", "builtin_interfaces/msg/Time"))
    ros1 = "seq" in Header.__dataclass_fields__
    for k in range(len(t)):
        stamp = 0 if zero_stamps else t0_ns + int(round(t[k] * 1e9))
        hdr = dict(stamp=Time(sec=stamp // 1_000_000_000, nanosec=stamp % 1_000_000_000), frame_id="")
        if ros1:
            hdr["seq"] = k
        vals = {"joint_1": (q[k, 0], dq[k, 0], tau[k, 0]), "joint_2": (q[k, 1], dq[k, 1], tau[k, 1]),
                "panda_finger_joint1": tuple(finger[k])}
        pos, vel, eff = (np.array([vals[n][i] for n in ORDER]) for i in range(3))
        rec = t0_ns + 10_000_000 + int(round(t[k] * 1e9))
        yield rec, JointState(header=Header(**hdr), name=list(ORDER), position=pos, velocity=vel, effort=eff)


def write_bags(d: Path, t, q, dq, tau, finger, **kw):
    """The same messages as a ROS 1 bag and ROS 2 bags (sqlite3, mcap); returns their paths."""
    ts2, ts1 = get_typestore(Stores.ROS2_HUMBLE), get_typestore(Stores.ROS1_NOETIC)
    out = {}
    for name, plugin in (("db3", StoragePlugin.SQLITE3), ("mcap", StoragePlugin.MCAP)):
        p = d / f"run_{name}"
        shutil.rmtree(p, ignore_errors=True)
        with Writer2(p, version=9, storage_plugin=plugin) as w:
            c = w.add_connection("/joint_states", JS, typestore=ts2)
            c2 = w.add_connection("/rosout_like", "std_msgs/msg/String", typestore=ts2)
            for stamp, m in _messages(ts2, t, q, dq, tau, finger, **kw):
                w.write(c, stamp, ts2.serialize_cdr(m, JS))
            w.write(c2, stamp, ts2.serialize_cdr(ts2.types["std_msgs/msg/String"](data="x"), "std_msgs/msg/String"))
        out[name] = p
        bare = d / f"bare_{name}.{name}"  # the storage file alone, without its metadata.yaml
        shutil.copy(next(p.glob(f"*.{name}")), bare)
        out[f"bare_{name}"] = bare
    p = d / "run.bag"
    p.unlink(missing_ok=True)
    with Writer1(p) as w:
        c = w.add_connection("/joint_states", JS, typestore=ts1)
        for stamp, m in _messages(ts1, t, q, dq, tau, finger, **kw):
            w.write(c, stamp, ts1.serialize_ros1(m, JS))
    out["bag"] = p
    return out


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("bags")
    t, q, dq, tau, finger = _motion()
    write_log(d / "urdf_order.csv", t, q, tau, dq=dq)
    return d, (t, q, dq, tau, finger), write_bags(d, t, q, dq, tau, finger)


def test_every_bag_format_reads_as_the_csv_in_urdf_order(logs):
    d, (t, q, dq, tau, _), bags = logs
    for name, p in bags.items():
        raw = read_log(LogSource(str(p), joint_order=("joint_1", "joint_2")))
        assert raw["joint_names"] == ["joint_1", "joint_2"] and raw["dropped_joints"] == ["panda_finger_joint1"], name
        np.testing.assert_allclose(raw["t"], t, rtol=4 * np.finfo(float).eps)  # integer nanoseconds from the first stamp
        np.testing.assert_array_equal(raw["q"], q)
        np.testing.assert_array_equal(raw["dq"], dq)
        np.testing.assert_array_equal(raw["tau"], tau)
        assert raw["source_info"]["time_source"] == "header" and raw["source_info"]["topic"] == "/joint_states"
    # without an order the bag's own (the first message's) order is kept
    assert read_log(bags["bag"])["joint_names"] == ORDER


def test_fitting_a_bag_equals_fitting_the_csv(logs, tmp_path, capsys):
    d, _, bags = logs
    assert main(["fit", str(d / "urdf_order.csv"), "--model", "pcls", "--urdf", URDF, "--out", str(tmp_path / "csv.npz")]) == 0
    assert main(["fit", str(bags["mcap"]), "--topic", "/joint_states", "--model", "pcls", "--urdf", URDF,
                 "--out", str(tmp_path / "bag.npz")]) == 0
    err = capsys.readouterr().err
    assert "joints dropped from" in err and "panda_finger_joint1" in err
    import lagrangian_gp as lgp

    a, b = lgp.load(tmp_path / "csv.npz"), lgp.load(tmp_path / "bag.npz")
    x = read_log(d / "urdf_order.csv")
    np.testing.assert_allclose(b.torque_mean(x["q"], x["dq"], x["dq"]), a.torque_mean(x["q"], x["dq"], x["dq"]), rtol=1e-9, atol=1e-9)
    # the model knows its joints: a log with them in another order is reordered by name when used
    assert main(["evaluate", str(tmp_path / "bag.npz"), str(bags["bag"]), "--json", str(tmp_path / "e1.json")]) == 0
    assert main(["evaluate", str(tmp_path / "bag.npz"), str(d / "urdf_order.csv"), "--json", str(tmp_path / "e2.json")]) == 0
    e1, e2 = (json.loads((tmp_path / f).read_text()) for f in ("e1.json", "e2.json"))
    assert e1["rms_overall_Nm"] == pytest.approx(e2["rms_overall_Nm"], rel=1e-9)
    capsys.readouterr()


def test_named_columns_in_any_order_and_joints_for_numbered(logs, tmp_path):
    d, (t, q, dq, tau, _), _ = logs
    base = load_log(d / "urdf_order.csv")
    # named columns, shuffled and interleaved
    cols = {"t": t, "tau_joint_2": tau[:, 1], "q_joint_2": q[:, 1], "dq_joint_1": dq[:, 0], "q_joint_1": q[:, 0],
            "tau_joint_1": tau[:, 0], "dq_joint_2": dq[:, 1]}
    np.savetxt(tmp_path / "named.csv", np.column_stack(list(cols.values())), delimiter=",", header=",".join(cols), comments="")
    named = load_log(LogSource(str(tmp_path / "named.csv"), joint_order=("joint_1", "joint_2")))
    assert named.joint_names == ("joint_1", "joint_2")
    for k in ("q", "dq", "ddq", "tau"):
        np.testing.assert_array_equal(getattr(named, k), getattr(base, k))
    # numbered columns in another order, named by --joints
    write_log(tmp_path / "swapped.csv", t, q[:, ::-1], tau[:, ::-1], dq=dq[:, ::-1])
    sw = load_log(LogSource(str(tmp_path / "swapped.csv"), joints=("joint_2", "joint_1"), joint_order=("joint_1", "joint_2")))
    for k in ("q", "dq", "ddq", "tau"):
        np.testing.assert_array_equal(getattr(sw, k), getattr(base, k))
    # write_log with names round-trips (CSV and NPZ)
    for suffix in (".csv", ".npz"):
        write_log(tmp_path / f"rt{suffix}", t, q, tau, dq=dq, joint_names=["joint_1", "joint_2"])
        r = read_log(tmp_path / f"rt{suffix}")
        assert r["joint_names"] == ["joint_1", "joint_2"] and np.array_equal(r["q"], q)


def _errors_bags(d, t, q, dq, tau, finger):
    ts2 = get_typestore(Stores.ROS2_HUMBLE)
    JointState = ts2.types[JS]
    out = {}
    # two JointState topics; a topic without effort; repeated stamps; no JointState at all
    for name, kind in (("two", "two"), ("noeffort", "noeffort"), ("repeat", "repeat"), ("none", "none")):
        p = d / f"err_{name}"
        shutil.rmtree(p, ignore_errors=True)
        with Writer2(p, version=9, storage_plugin=StoragePlugin.MCAP) as w:
            if kind == "none":
                c = w.add_connection("/chatter", "std_msgs/msg/String", typestore=ts2)
                w.write(c, 1, ts2.serialize_cdr(ts2.types["std_msgs/msg/String"](data="x"), "std_msgs/msg/String"))
                out[name] = p
                continue
            c = w.add_connection("/joint_states", JS, typestore=ts2)
            c2 = w.add_connection("/other/joint_states", JS, typestore=ts2) if kind == "two" else None
            msgs = list(_messages(ts2, t[:40], q, dq, tau, finger))
            for k, (stamp, m) in enumerate(msgs):
                if kind == "noeffort":
                    m = JointState(header=m.header, name=m.name, position=m.position, velocity=m.velocity, effort=np.zeros(0))
                if kind == "repeat" and k == 20:  # message 21 carries the stamp of message 20
                    m = JointState(header=msgs[19][1].header, name=m.name, position=m.position, velocity=m.velocity, effort=m.effort)
                w.write(c, stamp, ts2.serialize_cdr(m, JS))
                if c2 is not None:
                    w.write(c2, stamp, ts2.serialize_cdr(m, JS))
        out[name] = p
    return out


def test_bag_and_joint_errors(logs, tmp_path, capsys):
    d, (t, q, dq, tau, finger), bags = logs
    e = _errors_bags(tmp_path, t, q, dq, tau, finger)
    with pytest.raises(OptionError, match=r"2 JointState topics \(/joint_states, /other/joint_states\); pick one with --topic"):
        read_log(e["two"])
    assert read_log(LogSource(str(e["two"]), topic="/other/joint_states"))["q"].shape == (40, 3)
    with pytest.raises(LogError, match=r"no topic '/js' in the bag; its topics: /joint_states \(sensor_msgs/msg/JointState\)"):
        read_log(LogSource(str(bags["mcap"]), topic="/js"))
    with pytest.raises(LogError, match="carries std_msgs/msg/String, not sensor_msgs/JointState"):
        read_log(LogSource(str(bags["mcap"]), topic="/rosout_like"))
    with pytest.raises(LogError, match="no sensor_msgs/JointState topic in the bag; its topics: /chatter"):
        read_log(e["none"])
    with pytest.raises(LogError, match="effort field"):
        read_log(e["noeffort"])
    with pytest.raises(LogError, match=r"header stamp of message 21 repeats"):
        read_log(e["repeat"])
    with pytest.raises(LogError, match=r"joint\(s\) \['joint_3'\] of the robot description are not in the log"):
        read_log(LogSource(str(bags["bag"]), joint_order=("joint_1", "joint_3")))
    with pytest.raises(OptionError, match="--topic is for ROS bags"):
        read_log(LogSource(str(d / "urdf_order.csv"), topic="/joint_states"))
    with pytest.raises(OptionError, match=r"--joints lists \['a'\] twice"):
        read_log(LogSource(str(d / "urdf_order.csv"), joints=("a", "a")))
    with pytest.raises(OptionError, match="--joints names 3 joints but the log has 2"):
        read_log(LogSource(str(d / "urdf_order.csv"), joints=("a", "b", "c")))
    with pytest.raises(OptionError, match="names its joints already"):
        read_log(LogSource(str(bags["bag"]), joints=("a", "b", "c")))
    bad = tmp_path / "twice.csv"
    bad.write_text("t,q_a,q_a,tau_a\n" + "".join(f"{k * 0.01},0,0,0\n" for k in range(20)))
    with pytest.raises(LogError, match=r"joint\(s\) \['a'\] appear twice"):
        read_log(bad)
    bad.write_text("t,q_a,q_b,tau_a,tau_c\n" + "".join(f"{k * 0.01},0,0,0,0\n" for k in range(20)))
    with pytest.raises(LogError, match=r"missing \['b'\]; not in q: \['c'\]"):
        read_log(bad)
    # a driver that leaves the header stamps at zero: the bag's record time is the time
    (tmp_path / "zero").mkdir()
    z = write_bags(tmp_path / "zero", t[:100], q, dq, tau, finger, zero_stamps=True)
    rz = read_log(z["bag"])
    assert rz["source_info"]["time_source"] == "record" and np.allclose(rz["t"], t[:100], rtol=4 * np.finfo(float).eps)
    # through the CLI: one line each
    for argv, match in (
        (["convert", str(e["two"]), "--out", str(tmp_path / "x.csv")], "pick one with --topic"),
        (["convert", str(bags["mcap"]), "--topic", "/js", "--out", str(tmp_path / "x.csv")], "no topic '/js'"),
        (["convert", str(bags["mcap"]), "--out", str(tmp_path / "x.txt")], ".csv or .npz"),
    ):
        assert main(argv) == 1
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and match in err, (argv, err)


def test_lgp_convert_writes_named_columns(logs, tmp_path, capsys):
    d, (t, q, dq, tau, _), bags = logs
    assert main(["convert", str(bags["bare_db3"]), "--urdf", URDF, "--out", str(tmp_path / "run.csv")]) == 0
    err = capsys.readouterr().err
    assert "1500 samples, 2 joints (joint_1, joint_2)" in err and "dropped joint(s) not in the URDF: panda_finger_joint1" in err
    header = (tmp_path / "run.csv").read_text().splitlines()[0]
    assert header == "t,q_joint_1,q_joint_2,dq_joint_1,dq_joint_2,tau_joint_1,tau_joint_2"
    r = read_log(tmp_path / "run.csv")
    np.testing.assert_allclose(r["q"], q, rtol=1e-15)
    assert main(["convert", str(bags["bag"]), "--out", str(tmp_path / "run.csv")]) == 1  # never overwritten
    assert "exists" in capsys.readouterr().err
