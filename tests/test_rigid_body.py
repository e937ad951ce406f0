# SPDX-License-Identifier: MIT
"""RigidBodyChain and ParametricChain: the closed-form dynamics against the autodiff definitions
from the energies, pinocchio and the closed-form two-link arm."""

import functools

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
import pinocchio as pin  # noqa: E402
import pytest  # noqa: E402

from lagrangian_gp import mechanics  # noqa: E402
from lagrangian_gp.robots.analytic import TwoLinkArm  # noqa: E402
from lagrangian_gp.robots.base import AbstractRobot  # noqa: E402
from lagrangian_gp.robots.rigid_body import ParametricChain  # noqa: E402
from lagrangian_gp.robots import (  # noqa: E402
    PinocchioRobot,
    RigidBodyChain,
    chain_from_pinocchio,
    chain_from_urdf,
    urdf_path,
)

N_STATES = 5
FD_STEP = 1e-5  # central finite difference of M along dq
GRAVITY = {"iiwa14": None, "two_link": (0.0, 0.0, -10.0)}
VISCOUS = {"iiwa14": np.linspace(0.2, 0.8, 7), "two_link": np.array([0.3, 0.6])}
COULOMB = {"iiwa14": np.linspace(1.0, 0.4, 7), "two_link": np.array([0.5, 0.2])}


# Compile once per robot shape (single sample: smaller graph than a vmapped one); LLVM
# optimisation level 0 roughly halves the compile time of these small, deeply nested autodiff
# graphs (the arithmetic is unchanged: XLA:CPU does not use fast math).
@functools.partial(jax.jit, compiler_options={"xla_backend_optimization_level": 0})
def _evaluate_one(chain, q, dq, ddq):
    return dict(
        torque=chain.torque(q, dq, ddq),
        M=chain.mass_matrix(q),
        C=chain.coriolis_matrix(q, dq),
        g=chain.gravity(q),
    )


def _evaluate(chain, q, dq, ddq):
    """All chain quantities for a batch of states, plus M(q ± h dq) for a finite-difference Mdot."""
    h = FD_STEP
    rows = []
    for x, v, a in zip(q, dq, ddq):
        row = {k: np.asarray(val) for k, val in _evaluate_one(chain, x, v, a).items()}
        row["M_plus"] = np.asarray(_evaluate_one(chain, x + h * v, v, a)["M"])
        row["M_minus"] = np.asarray(_evaluate_one(chain, x - h * v, v, a)["M"])
        rows.append(row)
    return {k: np.stack([row[k] for row in rows]) for k in rows[0]}


def _assert_rel(actual, desired, rtol=1e-9):
    """Per sample: max |actual - desired| <= rtol * max |desired| (leading axis = sample)."""
    actual, desired = np.asarray(actual), np.asarray(desired)
    assert actual.shape == desired.shape, (actual.shape, desired.shape)
    axes = tuple(range(1, desired.ndim))
    err = np.max(np.abs(actual - desired), axis=axes)
    scale = np.max(np.abs(desired), axis=axes)
    assert np.all(err <= rtol * scale), f"relative errors {err / scale}"


def _states(ref: PinocchioRobot, seed: int):
    rng = np.random.default_rng(seed)
    lo, hi = ref.model.lowerPositionLimit, ref.model.upperPositionLimit
    n = ref.n_dof
    q = rng.uniform(lo, hi, size=(N_STATES, n))
    dq = rng.uniform(-2.0, 2.0, size=(N_STATES, n))
    ddq = rng.uniform(-5.0, 5.0, size=(N_STATES, n))
    return q, dq, ddq


@pytest.fixture(scope="module", params=["iiwa14", "two_link"])
def robot(request):
    name = request.param
    kw = dict(viscous=VISCOUS[name], coulomb=COULOMB[name], gravity=GRAVITY[name])
    chain = chain_from_urdf(urdf_path(name), **kw)
    ref = PinocchioRobot.from_urdf(urdf_path(name), **kw)
    q, dq, ddq = _states(ref, seed=len(name))
    out = _evaluate(chain, q, dq, ddq)
    return dict(name=name, chain=chain, ref=ref, q=q, dq=dq, ddq=ddq, out=out)


@functools.partial(jax.jit, compiler_options={"xla_backend_optimization_level": 0})
def _closed_and_autodiff(chain, q, dq, ddq):
    """The chain's closed forms (CRBA, recursive Newton-Euler) and the autodiff definitions of
    the same quantities from its energies (AbstractRobot's methods, mechanics)."""
    closed = dict(M=chain.mass_matrix(q), momentum=chain.momentum_terms(q, dq), g=chain.gravity(q),
                  torque=chain.torque(q, dq, ddq), terms=chain.observer_terms(q, dq))
    M = mechanics.mass_matrix(chain.kinetic_energy)(q)
    momentum = mechanics.momentum_terms(chain.kinetic_energy)(q, dq)
    g = jax.grad(chain.potential_energy)(q)
    rest = g + chain.friction(dq)
    defined = dict(M=M, momentum=momentum, g=g, torque=AbstractRobot.torque(chain, q, dq, ddq),
                   terms=(M, momentum[0], rest - momentum[1], momentum[2] + rest))
    return closed, defined


def test_closed_form_dynamics_equal_the_energy_definitions(robot):
    """M (composite rigid body), p, ∇_qT, Cq̇, g and τ (recursive Newton-Euler) of both chain
    kinds equal the autodiff derivatives of their energies - also for a ParametricChain with
    random, physically meaningless parameters (negative masses allowed) and a torque offset."""
    chain = robot["chain"]
    rng = np.random.default_rng(11)
    n = chain.n_dof
    parametric = ParametricChain(chain.rotation, chain.translation, chain.axis, rng.normal(size=(n, 10)),
                                 chain.gravity_vector, viscous=0.3, coulomb=0.2, torque_offset=rng.normal(size=n))
    for model in (chain, parametric):
        for x, v, a in zip(robot["q"][:3], robot["dq"][:3], robot["ddq"][:3]):
            closed, defined = _closed_and_autodiff(model, x, v, a)
            for c, d in zip(jax.tree.leaves(closed), jax.tree.leaves(defined)):
                c, d = np.asarray(c), np.asarray(d)
                np.testing.assert_allclose(c, d, rtol=0, atol=1e-12 * max(1.0, np.abs(d).max()))


# --- JAX chain vs pinocchio -------------------------------------------------------------------
def test_torque_equals_rnea_plus_friction(robot):
    ref, q, dq, ddq = robot["ref"], robot["q"], robot["dq"], robot["ddq"]
    _assert_rel(robot["out"]["torque"], ref.torque(q, dq, ddq))


def test_mass_matrix_equals_crba(robot):
    _assert_rel(robot["out"]["M"], robot["ref"].mass_matrix(robot["q"]))


def test_gravity_equals_generalized_gravity(robot):
    _assert_rel(robot["out"]["g"], robot["ref"].gravity(robot["q"]))


def test_coriolis_times_dq_equals_pinocchio(robot):
    ref, q, dq = robot["ref"], robot["q"], robot["dq"]
    C_pin = ref.coriolis_matrix(q, dq)
    Cdq = np.einsum("bij,bj->bi", robot["out"]["C"], dq)
    _assert_rel(Cdq, np.einsum("bij,bj->bi", C_pin, dq))
    # C dq is also rnea(q, dq, 0) - g(q)
    _assert_rel(Cdq, ref.torque(q, dq, 0 * dq) - ref.friction(dq) - ref.gravity(q))


def test_pinocchio_coriolis_is_the_christoffel_matrix(robot):
    """Observed with pin 4.1: computeCoriolisMatrix equals the Christoffel form to round-off."""
    _assert_rel(robot["out"]["C"], robot["ref"].coriolis_matrix(robot["q"], robot["dq"]))


def test_mdot_minus_2c_is_skew_symmetric(robot):
    out = robot["out"]
    M_dot = (out["M_plus"] - out["M_minus"]) / (2 * FD_STEP)
    np.testing.assert_allclose(M_dot, np.einsum("bijk,bk->bij", _dM_dq(robot), robot["dq"]),
                               atol=1e-7 * np.abs(M_dot).max())
    scale = np.abs(M_dot).max()
    for C in (out["C"], robot["ref"].coriolis_matrix(robot["q"], robot["dq"])):
        S = M_dot - 2 * C
        assert np.abs(S + np.swapaxes(S, 1, 2)).max() <= 1e-7 * scale


def _dM_dq(robot):
    """dM/dq_k from pinocchio (independent of the JAX chain), shape (B, n, n, n)."""
    ref, q = robot["ref"], robot["q"]
    n, h = ref.n_dof, FD_STEP
    E = np.eye(n)
    return np.stack(
        [(ref.mass_matrix(q + h * e) - ref.mass_matrix(q - h * e)) / (2 * h) for e in E],
        axis=-1,
    )


def test_forward_dynamics_and_regressor(robot):
    ref, q, dq, ddq = robot["ref"], robot["q"], robot["dq"], robot["ddq"]
    tau = robot["out"]["torque"]
    _assert_rel(ref.forward_dynamics(q, dq, tau), ddq)
    Y = ref.regressor(q, dq, ddq)
    assert Y.shape == (N_STATES, ref.n_dof, 10 * ref.n_dof)
    _assert_rel(Y @ ref.dynamic_parameters(), tau - ref.friction(dq))


def test_pinocchio_single_sample_and_batch(robot):
    ref, q, dq, ddq = robot["ref"], robot["q"], robot["dq"], robot["ddq"]
    n = ref.n_dof
    assert ref.torque(q[0], dq[0], ddq[0]).shape == (n,)
    assert ref.mass_matrix(q[0]).shape == (n, n)
    np.testing.assert_array_equal(ref.mass_matrix(q)[2], ref.mass_matrix(q[2]))
    np.testing.assert_array_equal(ref.gravity(q)[1], ref.gravity(q[1]))


# --- two-link URDF vs the closed form ----------------------------------------------------------
@jax.jit
def _closed_form(arm, q, dq, ddq):
    return {
        "M": jax.vmap(arm.mass_matrix_closed_form)(q),
        "C": jax.vmap(arm.coriolis_closed_form)(q, dq),
        "g": jax.vmap(arm.gravity_closed_form)(q),
        "torque": jax.vmap(arm.torque_closed_form)(q, dq, ddq),
    }


def test_two_link_urdf_equals_closed_form():
    arm = TwoLinkArm()
    chain = chain_from_urdf(urdf_path("two_link"), viscous=arm.damping, gravity=(0, 0, -arm.g0))
    ref = PinocchioRobot.from_urdf(urdf_path("two_link"), gravity=(0, 0, -arm.g0))
    q, dq, ddq = _states(ref, seed=3)
    out = _evaluate(chain, q, dq, ddq)  # same shapes as the fixture: no recompilation
    closed = _closed_form(arm, q, dq, ddq)
    for key, value in closed.items():
        _assert_rel(out[key], value)
    _assert_rel(ref.mass_matrix(q), closed["M"])
    _assert_rel(ref.gravity(q), closed["g"])
    _assert_rel(np.einsum("bij,bj->bi", ref.coriolis_matrix(q, dq), dq),
                np.einsum("bij,bj->bi", closed["C"], dq))
    # the configuration q = 0 hangs down: g(0) = 0 and V is minimal there
    np.testing.assert_allclose(ref.gravity(np.zeros(2)), 0.0, atol=1e-14)
    V = [pin.computePotentialEnergy(ref.model, ref.data, np.array(x))
         for x in ([0.0, 0.0], [0.1, 0.0], [0.0, -0.1])]
    assert V[0] < V[1] and V[0] < V[2]


# --- the iiwa description ----------------------------------------------------------------------
def test_iiwa_description_matches_drake_parameters():
    model = pin.buildModelFromUrdf(urdf_path("iiwa14"))
    assert model.nq == model.nv == 7
    assert [model.names[i] for i in range(1, 8)] == [f"iiwa_joint_{i}" for i in range(1, 8)]
    masses = [model.inertias[i].mass for i in range(1, 8)]
    np.testing.assert_allclose(masses, [5.76, 6.35, 3.5, 3.5, 3.5, 1.8, 1.2])
    np.testing.assert_allclose(model.inertias[2].lever, [0.0003, 0.059, 0.042])
    np.testing.assert_allclose(np.diag(model.inertias[5].inertia), [0.01, 0.0087, 0.00449])
    np.testing.assert_allclose(model.effortLimit, [320, 320, 176, 176, 110, 40, 40])
    np.testing.assert_allclose(
        model.upperPositionLimit, np.deg2rad([170, 120, 170, 120, 170, 120, 175]), rtol=1e-10
    )
    np.testing.assert_allclose(model.velocityLimit, np.deg2rad([85, 85, 100, 75, 130, 135, 135]))
    # at q = 0 the arm stands straight up: flange at 0.36 + 0.42 + 0.4 + 0.126 m (KUKA data sheet)
    data = model.createData()
    pin.framesForwardKinematics(model, data, np.zeros(7))
    flange = data.oMf[model.getFrameId("iiwa_link_ee")]
    np.testing.assert_allclose(flange.translation, [0.0, 0.0, 1.306], atol=1e-12)
    np.testing.assert_allclose(flange.rotation, np.eye(3), atol=1e-12)


# --- construction and errors -------------------------------------------------------------------
_LINK = ('<link name="{}"><inertial><origin xyz="0 0 0.1"/><mass value="1"/>'
         '<inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>')


def _urdf(joints):
    """A URDF string; ``joints`` = [(name, type, parent, child)]."""
    links = {"base"} | {j[2] for j in joints} | {j[3] for j in joints}
    body = "".join(_LINK.format(link) for link in sorted(links - {"base"}))
    js = "".join(
        f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
        '<origin xyz="0 0 0.2"/><axis xyz="0 0 1"/>'
        '<limit lower="-1" upper="1" effort="10" velocity="10"/></joint>'
        for name, kind, parent, child in joints
    )
    return f'<robot name="test"><link name="base"/>{body}{js}</robot>'


def test_chain_from_urdf_accepts_xml_string_and_pinocchio_model():
    xml = _urdf([("a", "revolute", "base", "l1"), ("b", "revolute", "l1", "l2")])
    chain = chain_from_urdf(xml)
    assert isinstance(chain, RigidBodyChain) and chain.n_dof == 2
    np.testing.assert_allclose(chain.gravity_vector, [0, 0, -9.81])
    np.testing.assert_allclose(chain.coulomb, 0.0)
    chain2 = chain_from_pinocchio(pin.buildModelFromXML(xml), viscous=0.5)
    np.testing.assert_allclose(chain2.viscous, [0.5, 0.5])


# Two joints (so that _evaluate's compiled two-link graph is reused): an RX joint and an unaligned
# negative axis, rotated joint origins, rotated COM frames with products of inertia, and a body on
# a fixed joint that pinocchio merges into the last link.
_GENERAL_CHAIN = """<robot name="general"><link name="base"/>
<joint name="a" type="revolute"><parent link="base"/><child link="l1"/>
  <origin xyz="0.1 0.0 0.3" rpy="0.1 0.2 0.3"/><axis xyz="1 0 0"/>
  <limit lower="-3" upper="3" effort="10" velocity="10"/></joint>
<link name="l1"><inertial><origin xyz="0.05 -0.02 0.1" rpy="0.3 -0.2 0.1"/><mass value="2"/>
  <inertia ixx="0.03" iyy="0.04" izz="0.02" ixy="0.002" ixz="-0.001" iyz="0.003"/></inertial></link>
<joint name="b" type="revolute"><parent link="l1"/><child link="l2"/>
  <origin xyz="0 0.1 0.4" rpy="-0.5 0.0 1.0"/><axis xyz="0.6 0 -0.8"/>
  <limit lower="-3" upper="3" effort="10" velocity="10"/></joint>
<link name="l2"><inertial><origin xyz="0.1 0.1 0.2"/><mass value="1.5"/>
  <inertia ixx="0.02" iyy="0.03" izz="0.025" ixy="0" ixz="0.001" iyz="0"/></inertial></link>
<joint name="tool" type="fixed"><parent link="l2"/><child link="l3"/>
  <origin xyz="0 0 0.1" rpy="0.4 0 0"/></joint>
<link name="l3"><inertial><origin xyz="0.02 0 0.03"/><mass value="0.5"/>
  <inertia ixx="0.001" iyy="0.002" izz="0.0015" ixy="0" ixz="0" iyz="0"/></inertial></link>
</robot>"""


def test_general_axes_and_frames_equal_pinocchio():
    model = pin.buildModelFromXML(_GENERAL_CHAIN)
    kinds = [model.joints[i].shortname() for i in range(1, model.njoints)]
    assert kinds == ["JointModelRX", "JointModelRevoluteUnaligned"]
    kw = dict(viscous=[0.1, 0.2], coulomb=[0.3, 0.4])
    chain, ref = chain_from_pinocchio(model, **kw), PinocchioRobot(model, **kw)
    q, dq, ddq = _states(ref, seed=11)
    out = _evaluate(chain, q, dq, ddq)
    _assert_rel(out["torque"], ref.torque(q, dq, ddq))
    _assert_rel(out["M"], ref.mass_matrix(q))
    _assert_rel(out["C"], ref.coriolis_matrix(q, dq))
    _assert_rel(out["g"], ref.gravity(q))
    assert _evaluate_one._cache_size() <= 2  # one compilation per robot shape (7 and 2 joints)


@pytest.mark.parametrize(
    "joints, match",
    [
        ([("a", "revolute", "base", "l1"), ("slide", "prismatic", "l1", "l2")],
         r"joint 'slide' is of type JointModelP"),
        ([("a", "revolute", "base", "l1"), ("free", "floating", "l1", "l2")],
         r"nq=8 != nv=7.*'free' \(JointModelFreeFlyer"),
        ([("a", "revolute", "base", "l1"), ("wheel", "continuous", "l1", "l2")],
         r"'wheel' \(JointModelRUBZ"),
        ([("a", "revolute", "base", "l1"), ("b", "revolute", "l1", "l2"),
          ("c", "revolute", "l1", "l3")],
         r"not a serial chain: joint 'c' .* has parent 'a'.*expected 'b'"),
    ],
    ids=["prismatic", "floating", "continuous", "branching"],
)
def test_unsupported_models_raise(joints, match):
    with pytest.raises(ValueError, match=match):
        chain_from_urdf(_urdf(joints))


def test_floating_base_model_raises():
    model = pin.buildModelFromUrdf(urdf_path("two_link"), pin.JointModelFreeFlyer())
    with pytest.raises(ValueError, match="nq=9 != nv=8"):
        chain_from_pinocchio(model)


def test_urdf_path_unknown_name():
    with pytest.raises(ValueError, match="available: iiwa14, two_link"):
        urdf_path("ur5")
    with pytest.raises(FileNotFoundError):
        chain_from_urdf("/nonexistent/robot.urdf")

