# SPDX-License-Identifier: MIT
"""`lgp export --format urdf`: the identified inertials written into the URDF round-trip
through pinocchio (its rigid-body torques equal the model's to rounding), links fixed to a
moving link are merged into it, the friction YAML, and the refusals."""

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from lagrangian_gp.baselines import IdentifiedModel
from lagrangian_gp.cli import main
from lagrangian_gp.robots import PinocchioRobot, urdf_path

# a fixed tool link with its own inertia on the flange: pinocchio merges it into link 7
TOOL = """  <joint name="tool_mount" type="fixed">
    <parent link="iiwa_link_ee"/>
    <child link="tool"/>
    <origin rpy="0.4 -1.1 2.3" xyz="0.03 -0.05 0.12"/>
  </joint>
  <link name="tool"><inertial><origin xyz="0.01 0 0.05" rpy="0 0 0"/><mass value="0.8"/>
    <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.001"/></inertial></link>
</robot>"""


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("export")
    (d / "robot.urdf").write_text(Path(urdf_path("iiwa14")).read_text().replace("</robot>", TOOL))
    robot = PinocchioRobot.from_urdf(str(d / "robot.urdf"))
    n = robot.n_dof
    # "identified" parameters: the URDF's, each link's mass and inertia scaled (still consistent)
    P = np.asarray(robot.dynamic_parameters()).reshape(n, 10) * np.linspace(0.8, 1.3, n)[:, None]
    m = IdentifiedModel(robot=robot, pi=P.reshape(-1), viscous=np.linspace(0.1, 0.7, n), coulomb=np.linspace(0.2, 0.5, n),
                        offset=np.linspace(-0.1, 0.1, n), method="pc-ls", n_base=n * 10, lmi_min_eig=np.ones(n), rms_fit=0.0,
                        urdf=robot.urdf)
    m.save(d / "pcls.npz", extra={"model": "pcls", "n_dof": n, "cutoff_hz": 20.0})
    ls = IdentifiedModel(robot=robot, pi=P.reshape(-1), viscous=np.zeros(n), coulomb=np.zeros(n), offset=np.zeros(n), method="ls",
                         n_base=n * 10, lmi_min_eig=np.ones(n), rms_fit=0.0, urdf=robot.urdf)
    ls.save(d / "ls.npz", extra={"model": "ls", "n_dof": n, "cutoff_hz": 20.0})
    return d, robot, m


def test_exported_urdf_reproduces_the_model_in_pinocchio(files, capsys):
    d, robot, m = files
    assert main(["export", str(d / "pcls.npz"), "--format", "urdf", "--urdf", str(d / "robot.urdf"), "--out", str(d / "id.urdf")]) == 0
    assert "7 links" in capsys.readouterr().err
    model = pin.buildModelFromUrdf(str(d / "id.urdf"))
    data = model.createData()
    rng = np.random.default_rng(0)
    q, dq, ddq = rng.uniform(-2, 2, (3, 50, 7))
    got = np.stack([pin.rnea(model, data, *x) for x in zip(q, dq, ddq)])
    ref = np.einsum("sij,j->si", robot.regressor(q, dq, ddq), m.pi)
    # the same rigid-body sum from parameters written with 17 digits: rounding of 7 links' recursion
    assert np.max(np.abs(got - ref)) <= 1e-12 * np.max(np.abs(ref)) * 7
    np.testing.assert_allclose(np.asarray([model.inertias[i].mass for i in range(1, 8)]), m.pi.reshape(7, 10)[:, 0], rtol=1e-15)
    text = (d / "id.yaml").read_text()
    assert "iiwa_joint_7:" in text and "viscous_Nms_per_rad: 0.69999999999999996" in text and "sharpness_s_per_rad: 100" in text
    # the fixed tool link lost its own inertial (the identified link 7 includes it)
    assert '<link name="tool" />' in (d / "id.urdf").read_text() or '<link name="tool"/>' in (d / "id.urdf").read_text()


def test_export_refusals(files, tmp_path, capsys):
    d, _, _ = files
    base = ["--format", "urdf", "--urdf", str(d / "robot.urdf")]
    cases = [
        (["export", str(d / "ls.npz"), *base, "--out", str(tmp_path / "a.urdf")], "base parameters"),
        (["export", str(d / "pcls.npz"), "--format", "urdf", "--out", str(tmp_path / "a.urdf")], "--urdf FILE"),
        (["export", str(d / "pcls.npz"), "--format", "urdf", "--urdf", urdf_path("two_link"), "--out", str(tmp_path / "a.urdf")],
         "movable joints"),
        (["export", str(d / "pcls.npz"), *base, "--out", str(tmp_path / "a.xml")], ".urdf"),
    ]
    for argv, match in cases:
        assert main(argv) == 1, argv
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and match in err, (argv, err)
    assert not (tmp_path / "a.urdf").exists()
    (tmp_path / "b.urdf").write_text("mine")
    assert main(["export", str(d / "pcls.npz"), *base, "--out", str(tmp_path / "b.urdf")]) == 1
    assert "exists" in capsys.readouterr().err and (tmp_path / "b.urdf").read_text() == "mine"
    with pytest.raises(SystemExit):  # an unknown format: argparse's usage error
        main(["export", str(d / "pcls.npz"), "--format", "tflite", "--out", str(tmp_path / "c.urdf")])
    capsys.readouterr()


def test_an_lgp_exports_its_pcls_prior(files):
    from lagrangian_gp.errors import OptionError
    from lagrangian_gp.export import identified_parameters

    _, _, m = files
    extra = {"model": "lgp", "prior_parameters": {"pi": m.pi.tolist(), "viscous": m.viscous.tolist(), "coulomb": m.coulomb.tolist(),
                                                 "offset": m.offset.tolist(), "sharpness": 100.0}}
    p = identified_parameters(None, extra)
    np.testing.assert_array_equal(p["pi"], m.pi)
    assert p["method"] == "pc-ls prior of the L-GP"
    with pytest.raises(OptionError, match="no PC-LS prior stored"):
        identified_parameters(None, {"model": "lgp"})


def test_base_parameters_reproduce_the_model_and_info_keys(files, tmp_path, capsys):
    """The base parameters β = π_b + K π_d with the friction and offset predict the model's
    torque exactly (the regressor's dependent columns are combinations of the base ones); their
    standard errors shrink as 1/√samples; `lgp info` has the contract keys."""
    import json

    from lagrangian_gp import workflow as W
    from lagrangian_gp.baselines.identification import base_parameter_table, stacked_regressor
    from lagrangian_gp.robots.pinocchio_robot import base_parameter_columns

    d, robot, m = files
    rng = np.random.default_rng(1)
    S = 400
    q, dq, ddq = rng.uniform(-2, 2, (3, S, 7))
    tau = m.torque_mean(q, dq, ddq) + 0.05 * rng.standard_normal((S, 7))
    rows = base_parameter_table(m, q, dq, ddq, tau)
    A = stacked_regressor(robot, q, dq, ddq)
    base = base_parameter_columns(A[:, :70])
    values = np.array([r["value"] for r in rows])
    pred = A[:, np.concatenate([base, np.arange(70, A.shape[1])])] @ values
    ref = m.torque_mean(q, dq, ddq).reshape(-1)
    assert len(rows) == len(base) + 21 and np.max(np.abs(pred - ref)) <= 1e-9 * np.max(np.abs(ref))
    se = np.array([r["std_error"] for r in rows])
    assert np.all(np.isfinite(se)) and np.all(se > 0)
    idx = rng.choice(S, S // 4, replace=False)
    se4 = np.array([r["std_error"] for r in base_parameter_table(m, q[idx], dq[idx], ddq[idx], tau[idx])])
    assert 1.4 < np.median(se4 / se) < 2.9  # ≈ 2 = √4, the samples' spread aside
    assert main(["info", str(d / "pcls.npz"), "--json", str(tmp_path / "i.json")]) == 0
    info = json.loads((tmp_path / "i.json").read_text())
    assert tuple(info) == W.INFO_KEYS and info["kind"] == "pcls" and info["n_dof"] == 7
    capsys.readouterr()
