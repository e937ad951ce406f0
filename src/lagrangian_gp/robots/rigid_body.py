# SPDX-License-Identifier: MIT
r"""Serial rigid-body chains in JAX, defined by their energies.

:class:`RigidBodyChain` is a fixed-base serial chain of revolute joints written in JAX. It only
implements forward kinematics and the two energies,

.. math:: T(q,\dot q) = \sum_i \tfrac12 m_i \lVert v_{c,i}\rVert^2
                        + \tfrac12 \omega_{b,i}^\top I_{c,i}\,\omega_{b,i}, \qquad
          V(q) = -\sum_i m_i\, g^\top p_{c,i}(q),

with the COM velocity :math:`v_{c,i}` and the body-frame angular velocity
:math:`\omega_{b,i} = \mathrm{vee}(R_i^\top \dot R_i)` obtained by one ``jax.jvp`` of the link
poses along :math:`\dot q`. These energies are the definition: ``C`` (Christoffel form) comes
from :class:`~lagrangian_gp.robots.base.AbstractRobot` by autodiff, and the quantities an
observer or a fit evaluates at every sample - ``M`` (composite-rigid-body algorithm), the
momentum terms ``(p, ∇_qT, Cq̇)``, ``g`` and the inverse dynamics (recursive Newton-Euler
algorithm in world-frame spatial vectors, e.g. R. Featherstone, *Rigid Body Dynamics
Algorithms*, Springer 2008, ch. 5-6) - are computed in closed form and tested equal to the
autodiff derivatives of the energies (``tests/test_rigid_body.py``).
:class:`ParametricChain` is the same chain with energies linear in the inertial parameters.
Both use the friction law of :class:`~lagrangian_gp.robots.pinocchio_robot.PinocchioRobot`,

.. math:: \tau_f(\dot q) = d_v \dot q + d_c \tfrac{2}{\pi}\arctan(d_s \dot q).
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import mechanics
from .base import AbstractRobot
from .pinocchio_robot import REVOLUTE_AXES, check_serial_revolute, load_pinocchio_model, per_joint_array
from .presliding import PreslidingFriction

__all__ = ["AbstractSerialChain", "RigidBodyChain", "ParametricChain", "chain_from_pinocchio", "chain_from_urdf", "with_load_friction"]



def _float_array(x):
    """``x`` as a JAX array of the default float type (float64 under x64)."""
    return jnp.asarray(x, dtype=jnp.result_type(float))


# Levi-Civita symbol: skew(a)[i, k] = sum_j eps_ijk a_j, so (a x b)_i = sum_jk eps_ijk a_j b_k.
_EPS = np.zeros((3, 3, 3))
_EPS[0, 1, 2] = _EPS[1, 2, 0] = _EPS[2, 0, 1] = 1.0
_EPS[0, 2, 1] = _EPS[2, 1, 0] = _EPS[1, 0, 2] = -1.0


def _skew(a):
    """Cross-product matrix of the last axis of ``a``: ``skew(a) @ b = a × b``."""
    return jnp.einsum("ijk,...j->...ik", _EPS, a)


def _vee(W):
    """Inverse of :func:`_skew` applied to the skew part of ``W`` (last two axes)."""
    return 0.25 * jnp.einsum("ijk,...ik->...j", _EPS, W - W.swapaxes(-1, -2))


def _body_angular_velocity(R, dR):
    """ω_b = vee(Rᵀ Ṙ) of every link, ``(..., n, 3)``, for rotations ``R`` (n, 3, 3) and their
    derivatives ``dR`` (..., n, 3, 3) - one tangent, or a leading axis of them."""
    return _vee(jnp.einsum("nji,...njk->...nik", R, dR))


def _link_poses(rotation, translation, axis, q):
    """World rotation ``(n, 3, 3)`` and origin ``(n, 3)`` of every link frame of a serial chain."""
    K = _skew(axis)  # (n, 3, 3)
    KK = K @ K

    def step(carry, x):
        R_parent, p_parent = carry
        R_pl, t_pl, K_i, KK_i, q_i = x
        # Rodrigues: Rot(a, q) = I + sin q K + (1 - cos q) K^2 for a unit axis a.
        R_joint = jnp.eye(3, dtype=K_i.dtype) + jnp.sin(q_i) * K_i + (1.0 - jnp.cos(q_i)) * KK_i
        R = R_parent @ R_pl @ R_joint
        p = p_parent + R_parent @ t_pl
        return (R, p), (R, p)

    init = (jnp.eye(3, dtype=rotation.dtype), jnp.zeros(3, dtype=translation.dtype))
    _, (R, p) = jax.lax.scan(step, init, (rotation, translation, K, KK, q))
    return R, p


def _smooth_sign(dq, sharpness):
    """σ(q̇) = (2/π) arctan(d_s q̇): the smooth sign of the Coulomb laws."""
    return (2.0 / np.pi) * jnp.arctan(sharpness * dq)


def _friction_law(dq, viscous, coulomb, sharpness):
    return viscous * dq + coulomb * _smooth_sign(dq, sharpness)


def with_load_friction(a, dq, load_friction, sharpness):
    r"""The joint torque τ of ``τ = a + μ|τ| σ(q̇)``, σ(q̇) = (2/π) arctan(d_s q̇) the smooth sign:
    Coulomb friction that grows with the transmitted torque (harmonic drives), μ ∈ [0, 1).
    Solved in closed form, :math:`\tau = a / (1 - \mu\,\sigma(\dot q)\,\mathrm{sign}\,a)` (τ and
    a share their sign because |μσ| < 1); with μ = 0 it is ``a`` exactly. The friction part
    μ|τ|σ(q̇) dissipates: its power μ|τ|σ(q̇)q̇ ≥ 0."""
    s = _smooth_sign(dq, sharpness)
    mu = jnp.broadcast_to(jnp.asarray(load_friction, dtype=s.dtype), jnp.shape(s))  # (n,) against a batch (..., n)
    return a / (1.0 - mu * s * jnp.sign(a))


def _concrete(x):
    """``x`` as a NumPy array, or None inside a trace (where its value is not known)."""
    try:
        return np.asarray(x)
    except jax.errors.TracerArrayConversionError:
        return None


def _known_zero(x) -> bool:
    """``x`` is concrete and all zero."""
    v = _concrete(x)
    return v is not None and not np.any(v)


def _check_load_friction(mu, n: int):
    """``mu`` as a per-joint array (zeros for None), checked to lie in [0, 1) where concrete
    (built inside a trace, it was checked where it was concrete)."""
    mu = _per_joint(mu, n, "load_friction")
    m = _concrete(mu)
    if m is None:
        return mu
    if not (np.all(np.isfinite(m)) and np.all(m >= 0) and np.all(m < 1)):
        raise ValueError(f"load_friction must lie in [0, 1) per joint (a friction share of the torque), got {m.tolist()}")
    return mu


# --- spatial (6-vector) algebra, world frame, (angular, linear) order, at the world origin ---
def _twist_cross(a, b):
    """ad_a b = a × b of twists (..., 6): (ω_a × ω_b, ω_a × v_b + v_a × ω_b)."""
    wa, va, wb, vb = a[..., :3], a[..., 3:], b[..., :3], b[..., 3:]
    return jnp.concatenate([jnp.cross(wa, wb), jnp.cross(wa, vb) + jnp.cross(va, wb)], -1)


def _wrench_cross(a, f):
    """−ad_aᵀ f = a ×* f of a twist a and a wrench f (..., 6): (ω × n + v × f, ω × f)."""
    wa, va, n, fl = a[..., :3], a[..., 3:], f[..., :3], f[..., 3:]
    return jnp.concatenate([jnp.cross(wa, n) + jnp.cross(va, fl), jnp.cross(wa, fl)], -1)


def _inertia_times(m, h, I, V):
    """𝕀 V of spatial inertias (m, first moment h, rotational inertia I, all about the world
    origin) and twists V: (I ω + h × v, m v − h × ω), so that T = ½ Vᵀ𝕀V."""
    w, v = V[..., :3], V[..., 3:]
    return jnp.concatenate([jnp.einsum("...ij,...j->...i", I, w) + jnp.cross(h, v), m[..., None] * v - jnp.cross(h, w)], -1)


def _reverse_cumsum(x):
    """Σ_{i ≥ k} x_i along the leading (link) axis."""
    return jnp.flip(jnp.cumsum(jnp.flip(x, 0), 0), 0)


class AbstractSerialChain(AbstractRobot):
    """What the serial revolute chains share: kinematics (see :class:`RigidBodyChain`), the smooth
    viscous + Coulomb friction law and a constant torque offset. Subclasses add the inertial
    parameters and the two energies."""

    rotation: jax.Array
    translation: jax.Array
    axis: jax.Array
    gravity_vector: jax.Array
    viscous: jax.Array
    coulomb: jax.Array
    coulomb_sharpness: float
    torque_offset: jax.Array
    load_friction: jax.Array
    presliding: PreslidingFriction | None
    n_dof: int = eqx.field(static=True)

    def _init_chain(self, n, rotation, translation, axis, gravity_vector, viscous, coulomb, coulomb_sharpness, torque_offset,
                    load_friction=None, presliding=None):
        """Set and check the shared fields (call from a subclass ``__init__``)."""
        self.n_dof = int(n)
        self.rotation = _float_array(rotation)
        self.translation = _float_array(translation)
        axis = _float_array(axis)
        self.axis = axis / jnp.linalg.norm(axis, axis=-1, keepdims=True)
        self.gravity_vector = _float_array(gravity_vector)
        self.viscous = _per_joint(viscous, n, "viscous")
        self.coulomb = _per_joint(coulomb, n, "coulomb")
        self.coulomb_sharpness = coulomb_sharpness
        self.torque_offset = _per_joint(torque_offset, n, "torque_offset")
        self.load_friction = _check_load_friction(load_friction, n)
        if presliding is not None and not (isinstance(presliding, PreslidingFriction) and presliding.n_dof == n):
            raise ValueError(f"presliding must be a PreslidingFriction of {n} joints, got {presliding!r}")
        self.presliding = presliding
        for name, shape in {"rotation": (n, 3, 3), "translation": (n, 3), "axis": (n, 3), "gravity_vector": (3,)}.items():
            if getattr(self, name).shape != shape:
                raise ValueError(f"{name} must have shape {shape}, got {getattr(self, name).shape}")

    def link_poses(self, q):
        """World rotation ``(n, 3, 3)`` and origin ``(n, 3)`` [m] of every link frame."""
        return _link_poses(self.rotation, self.translation, self.axis, q)

    def friction(self, dq):
        return _friction_law(dq, self.viscous, self.coulomb, self.coulomb_sharpness)

    def load_friction_torque(self, dq, tau):
        """μ|τ|σ(q̇), the part of the friction that grows with the joint torque τ (:func:`with_load_friction`),
        or None when μ is known to be zero (nothing to add, no work in a traced step)."""
        if _known_zero(self.load_friction):
            return None
        s = _smooth_sign(dq, self.coulomb_sharpness)
        return jnp.broadcast_to(self.load_friction, jnp.shape(s)) * jnp.abs(tau) * s

    # --- closed-form dynamics (spatial vector algebra) ---
    @abc.abstractmethod
    def _body_inertias(self):
        """Per link: mass ``(n,)``, first moment ``h = m c`` ``(n, 3)`` and rotational inertia
        about the link-frame origin ``(n, 3, 3)``, in the link frame."""

    def _spatial_state(self, q):
        r"""Joint twists and link inertias in the world frame at the world origin.

        Joint ``j`` turns about the world axis :math:`z_j = R_j a_j` through the frame origin
        :math:`o_j`: twist :math:`S_j = (z_j,\; o_j \times z_j)`. The inertia of link ``i`` about
        the world origin: mass :math:`m`, first moment :math:`h_0 = R h + m o` and
        :math:`I_0 = R I_o R^\top - [Rh]_\times[o]_\times - [o]_\times[Rh]_\times - m[o]_\times^2`
        (the parallel-axis shift written with the first moment, so any π is allowed).
        """
        R, o = self.link_poses(q)
        z = jnp.einsum("nij,nj->ni", R, self.axis)
        S = jnp.concatenate([z, jnp.cross(o, z)], -1)
        m, hb, Ib = self._body_inertias()
        hw = jnp.einsum("nij,nj->ni", R, hb)
        So, Sh = _skew(o), _skew(hw)
        I0 = jnp.einsum("nij,njk,nlk->nil", R, Ib, R) - Sh @ So - So @ Sh - m[:, None, None] * (So @ So)
        return S, m, hw + m[:, None] * o, I0

    def mass_matrix(self, q):
        r"""M(q) by the composite-rigid-body algorithm: :math:`M_{jk} = S_j^\top \mathbb{I}^c_k S_k`
        for :math:`j \le k`, with the composite inertia :math:`\mathbb{I}^c_k = \sum_{i \ge k}
        \mathbb{I}_i` of the links that joint ``k`` moves. Equals the Hessian of
        :meth:`kinetic_energy` in ``dq`` (tests)."""
        S, m, h, I = self._spatial_state(q)
        Y = _inertia_times(_reverse_cumsum(m), _reverse_cumsum(h), _reverse_cumsum(I), S)  # 𝕀ᶜ_k S_k
        MM = S @ Y.T  # MM[j, k] = S_jᵀ 𝕀ᶜ_k S_k, M_jk for j <= k
        j = jnp.arange(self.n_dof)
        return jnp.where(j[:, None] <= j[None, :], MM, MM.T)

    def _recursive_terms(self, q, dq, ddq=None):
        r"""One pass of the recursive Newton-Euler algorithm in world coordinates.

        Link twists :math:`V_i = \sum_{j \le i} S_j\dot q_j`, accelerations
        :math:`A_i = \sum_{j \le i} S_j \ddot q_j + (V_j \times S_j)\dot q_j`, momenta
        :math:`h_i = \mathbb{I}_i V_i`, wrenches :math:`f_i = \mathbb{I}_i A_i + V_i \times^* h_i`
        and their sums over the links each joint moves, :math:`H_k = \sum_{i \ge k} h_i`,
        :math:`F_k = \sum_{i \ge k} f_i`. Returns ``(p, ∇_q T, C q̇ + M q̈, g)`` with
        :math:`p_k = S_k^\top H_k`, :math:`\partial T/\partial q_k = H_k^\top (V_k \times S_k)`
        (the derivative of the moved links' twists and inertias along joint ``k``),
        :math:`(C\dot q + M\ddot q)_k = S_k^\top F_k` and the gravity torque
        :math:`g_k = -S_k^\top \sum_{i \ge k} (h_{0,i} \times g_0,\; m_i g_0) + \text{offset}_k`.
        """
        S, m, h0, I0 = self._spatial_state(q)
        V = jnp.cumsum(S * dq[:, None], axis=0)
        Sdot = _twist_cross(V, S)  # Ṡ_k = V_k × S_k (V_{k-1} × S_k: S_k × S_k = 0)
        acc = Sdot * dq[:, None] if ddq is None else Sdot * dq[:, None] + S * ddq[:, None]
        A = jnp.cumsum(acc, axis=0)
        hm = _inertia_times(m, h0, I0, V)
        H = _reverse_cumsum(hm)
        F = _reverse_cumsum(_inertia_times(m, h0, I0, A) + _wrench_cross(V, hm))
        g0 = jnp.broadcast_to(self.gravity_vector, h0.shape)
        Wg = _reverse_cumsum(jnp.concatenate([jnp.cross(h0, g0), m[:, None] * g0], -1))
        p = jnp.sum(S * H, -1)
        dT_dq = jnp.sum(Sdot * H, -1)
        return p, dT_dq, jnp.sum(S * F, -1), self.torque_offset - jnp.sum(S * Wg, -1)

    def momentum_terms(self, q, dq):
        """``(p, ∇_q T, C q̇)`` in closed form (:meth:`_recursive_terms`); equal to
        :func:`lagrangian_gp.mechanics.momentum_terms` of :meth:`kinetic_energy` (tests)."""
        p, dT_dq, c, _ = self._recursive_terms(q, dq)
        return p, dT_dq, c

    def observer_terms(self, q, dq):
        """(M, p, η, n) of a momentum-observer update (:func:`lagrangian_gp.mechanics.observer_terms`),
        from :meth:`mass_matrix` and one :meth:`_recursive_terms` pass."""
        p, dT_dq, c, g = self._recursive_terms(q, dq)
        return mechanics.assemble_observer_terms(self.mass_matrix(q), p, dT_dq, c, g + self.friction(dq))

    def gravity(self, q):
        """g(q) = ∂V/∂q [Nm] in closed form (the gravity wrenches of the moved links)."""
        return self._recursive_terms(q, jnp.zeros_like(q))[3]

    def torque(self, q, dq, ddq):
        """Inverse dynamics τ = M q̈ + C q̇ + g + τ_f [Nm] by the recursive Newton-Euler algorithm
        (:meth:`_recursive_terms`); equal to the Euler-Lagrange form of
        :class:`~lagrangian_gp.robots.base.AbstractRobot` (tests). With ``load_friction`` μ the
        Coulomb friction grows by μ|τ| (:func:`with_load_friction`; μ = 0, the default, changes
        nothing)."""
        _, _, c, g = self._recursive_terms(q, dq, ddq)
        a = c + g + self.friction(dq)
        return a if _known_zero(self.load_friction) else with_load_friction(a, dq, self.load_friction, self.coulomb_sharpness)


class RigidBodyChain(AbstractSerialChain):
    r"""Fixed-base serial chain of ``n`` revolute joints, single sample (vmap to batch).

    Link ``i`` (0-based, ``i = 0..n-1``) is the body moved by joint ``i``; its frame is the joint
    frame. With the base frame fixed at the world origin,

    .. math:: {}^0T_i = {}^0T_{i-1}\;\big(R^{\mathrm{pl}}_i,\, t^{\mathrm{pl}}_i\big)\;
              \mathrm{Rot}(a_i, q_i).

    Fields (SI units):
        rotation: ``(n, 3, 3)`` rotation of joint frame ``i`` in the frame of link ``i-1`` (or
            of the base), at ``q_i = 0``.
        translation: ``(n, 3)`` origin of joint frame ``i`` in the frame of link ``i-1`` [m].
        axis: ``(n, 3)`` unit joint axis in joint frame ``i``.
        mass: ``(n,)`` link masses [kg].
        com: ``(n, 3)`` centre of mass in the link frame [m].
        inertia: ``(n, 3, 3)`` rotational inertia about the COM, in the link frame [kg m^2].
        gravity_vector: ``(3,)`` gravitational acceleration in the world frame [m/s^2].
        viscous: ``(n,)`` viscous friction [Nm s/rad].
        coulomb: ``(n,)`` Coulomb friction [Nm].
        coulomb_sharpness: ``d_s`` of the smooth sign ``(2/π) arctan(d_s q̇)`` [s/rad].
        torque_offset: ``(n,)`` constant joint torque [Nm] (e.g. a torque-sensor offset found by
            identification), modelled as the linear potential ``offsetᵀq`` so that it enters
            ``g(q)`` and the model stays Lagrangian; default zero.
        load_friction: ``(n,)`` μ ∈ [0, 1): Coulomb friction that grows by μ|τ| with the joint
            torque (:func:`with_load_friction`; dissipative); default zero. It enters
            :meth:`torque`, and the momentum observers at the measured torque
            (:func:`lagrangian_gp.observers.momentum.load_friction_torque`); the observer terms
            themselves take no torque input.
        presliding: a :class:`~lagrangian_gp.robots.presliding.PreslidingFriction` (a friction
            with a history state), or None (default). It is not part of :meth:`torque` (one
            state does not know its history): whoever has the log adds ``presliding.torque(h)``
            at the log's states h (:func:`lagrangian_gp.robots.presliding.presliding_state`);
            the momentum observers carry h in their state.
        n_dof: number of joints (static).

    The gravity vector is a field named ``gravity_vector`` because :meth:`gravity` is the
    generalized gravity torque ``g(q)`` of :class:`AbstractRobot`.
    """

    mass: jax.Array
    com: jax.Array
    inertia: jax.Array

    def __init__(
        self,
        rotation,
        translation,
        axis,
        mass,
        com,
        inertia,
        gravity_vector=(0.0, 0.0, -9.81),
        viscous=None,
        coulomb=None,
        coulomb_sharpness: float = 100.0,
        torque_offset=None,
        load_friction=None,
        presliding=None,
    ):
        mass = _float_array(mass)
        if mass.ndim != 1:
            raise ValueError(f"mass must have shape (n,), got {mass.shape}")
        n = mass.shape[0]
        self._init_chain(n, rotation, translation, axis, gravity_vector, viscous, coulomb, coulomb_sharpness, torque_offset,
                         load_friction, presliding)
        self.mass = mass
        self.com = _float_array(com)
        self.inertia = _float_array(inertia)
        for name, shape in {"com": (n, 3), "inertia": (n, 3, 3)}.items():
            if getattr(self, name).shape != shape:
                raise ValueError(f"{name} must have shape {shape}, got {getattr(self, name).shape}")

    # --- kinematics ---
    def com_positions(self, q):
        """World positions of the link centres of mass, ``(n, 3)`` [m]."""
        return self._rotations_and_coms(q)[1]

    def _rotations_and_coms(self, q):
        R, p = self.link_poses(q)
        return R, p + jnp.einsum("nij,nj->ni", R, self.com)

    # --- energies and friction ---
    def kinetic_energy(self, q, dq):
        (R, _), (dR, v_c) = jax.jvp(self._rotations_and_coms, (q,), (dq,))
        omega = _body_angular_velocity(R, dR)
        translational = 0.5 * jnp.sum(self.mass * jnp.sum(v_c**2, axis=-1))
        rotational = 0.5 * jnp.einsum("ni,nij,nj->", omega, self.inertia, omega)
        return translational + rotational

    def _body_inertias(self):
        """(m, m c, I_c − m [c]ₓ²): the COM inertia moved to the link-frame origin."""
        Sc = _skew(self.com)
        return self.mass, self.mass[:, None] * self.com, self.inertia - self.mass[:, None, None] * (Sc @ Sc)

    def potential_energy(self, q):
        c = self.com_positions(q)
        return -jnp.sum(self.mass * (c @ self.gravity_vector)) + self.torque_offset @ q


class ParametricChain(AbstractSerialChain):
    r"""A serial revolute chain whose energies are *linear* in the inertial parameters.

    Per link, π_i = (m, h_x, h_y, h_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz) in pinocchio's order
    (h = m c, I about the link-frame origin, link frame), with the frame origin's body-frame
    velocity v and angular velocity ω:

    .. math:: T_i = \tfrac12 m\lVert v\rVert^2 + v^\top(\omega\times h) + \tfrac12\omega^\top I\omega,
              \qquad V_i = -g^\top(m\,p_i + R_i h).

    Unlike :class:`RigidBodyChain` (COM form, needs m > 0) it takes *any* π, e.g. the base
    parameters of an unconstrained least-squares fit, so every identified parametric model
    gives M(q), C(q, q̇), g(q) for a momentum observer. M(q) is positive definite only for a
    physically consistent π. Fields: ``rotation``, ``translation``, ``axis`` (kinematics as in
    :class:`RigidBodyChain`), ``pi`` (n, 10), ``gravity_vector``, ``viscous``, ``coulomb``,
    ``coulomb_sharpness``, ``torque_offset``.
    """

    pi: jax.Array

    def __init__(self, rotation, translation, axis, pi, gravity_vector=(0.0, 0.0, -9.81), viscous=None,
                 coulomb=None, coulomb_sharpness: float = 100.0, torque_offset=None, load_friction=None, presliding=None):
        pi = _float_array(pi)
        if pi.ndim != 2 or pi.shape[1] != 10:
            raise ValueError(f"pi must have shape (n, 10) (pinocchio's per-link order), got {pi.shape}")
        self._init_chain(pi.shape[0], rotation, translation, axis, gravity_vector, viscous, coulomb, coulomb_sharpness, torque_offset,
                         load_friction, presliding)
        self.pi = pi

    def _inertia_about_origin(self):
        ixx, ixy, iyy, ixz, iyz, izz = (self.pi[:, k] for k in range(4, 10))
        return jnp.stack(
            [jnp.stack([ixx, ixy, ixz], -1), jnp.stack([ixy, iyy, iyz], -1), jnp.stack([ixz, iyz, izz], -1)], -2
        )

    def kinetic_energy(self, q, dq):
        (R, _), (dR, dp) = jax.jvp(self.link_poses, (q,), (dq,))
        omega = _body_angular_velocity(R, dR)
        v = jnp.einsum("nji,...nj->...ni", R, dp)  # origin velocity in the link frame
        m, h = self.pi[:, 0], self.pi[:, 1:4]
        I = self._inertia_about_origin()
        return jnp.sum(
            0.5 * m * jnp.sum(v * v, -1) + jnp.sum(v * jnp.cross(omega, h), -1) + 0.5 * jnp.einsum("ni,nij,nj->n", omega, I, omega)
        )

    def _body_inertias(self):
        return self.pi[:, 0], self.pi[:, 1:4], self._inertia_about_origin()

    def potential_energy(self, q):
        R, p = self.link_poses(q)
        m, h = self.pi[:, 0], self.pi[:, 1:4]
        pos = m[:, None] * p + jnp.einsum("nij,nj->ni", R, h)  # m × COM position
        return -jnp.sum(pos @ self.gravity_vector) + self.torque_offset @ q


def _per_joint(x, n, name):
    if x is None:
        return jnp.zeros(n, dtype=jnp.result_type(float))
    x = _float_array(x)
    if x.ndim == 0:
        x = jnp.full((n,), x)
    if x.shape != (n,):
        raise ValueError(f"{name} must be a scalar or have shape ({n},), got {x.shape}")
    return x



def chain_from_pinocchio(
    model, *, viscous=None, coulomb=None, gravity=None, coulomb_sharpness: float = 100.0
) -> RigidBodyChain:
    """A :class:`RigidBodyChain` with the kinematics and inertias of a pinocchio ``model``.

    Args:
        model: ``pinocchio.Model`` of a fixed-base serial chain of revolute joints (the inertia
            of bodies attached by fixed joints is already merged into their parent joint's body
            by pinocchio; bodies fixed to the universe do not enter the dynamics).
        viscous, coulomb: friction coefficients, scalar or ``(n,)``; default zero.
        gravity: ``(3,)`` world gravity [m/s^2]; default ``model.gravity.linear``.
        coulomb_sharpness: ``d_s`` of the smooth Coulomb law.

    Raises:
        ValueError: if the model is not a fixed-base serial chain of revolute joints.
    """
    check_serial_revolute(model)
    n = model.nv
    rot, trans, axes, mass, com, inertia = [], [], [], [], [], []
    for i in range(1, model.njoints):
        joint = model.joints[i]
        kind = joint.shortname()
        axis = REVOLUTE_AXES[kind] if kind in REVOLUTE_AXES else np.asarray(joint.extract().axis)
        placement = model.jointPlacements[i]
        body = model.inertias[i]
        rot.append(np.asarray(placement.rotation))
        trans.append(np.asarray(placement.translation))
        axes.append(np.asarray(axis, dtype=np.float64))
        mass.append(float(body.mass))
        com.append(np.asarray(body.lever))
        inertia.append(np.asarray(body.inertia))
    if gravity is None:
        gravity = np.asarray(model.gravity.linear)
    return RigidBodyChain(
        rotation=np.stack(rot),
        translation=np.stack(trans),
        axis=np.stack(axes),
        mass=np.asarray(mass),
        com=np.stack(com),
        inertia=np.stack(inertia),
        gravity_vector=np.asarray(gravity, dtype=np.float64),
        viscous=per_joint_array(viscous, n, "viscous"),
        coulomb=per_joint_array(coulomb, n, "coulomb"),
        coulomb_sharpness=coulomb_sharpness,
    )


def chain_from_urdf(
    path_or_xml_string, *, viscous=None, coulomb=None, gravity=None,
    coulomb_sharpness: float = 100.0,
) -> RigidBodyChain:
    """A :class:`RigidBodyChain` from a URDF file path or XML string (parsed by pinocchio).

    ``gravity`` defaults to pinocchio's ``(0, 0, -9.81)`` m/s^2 (URDF has no gravity); the
    shipped ``"two_link"`` arm needs ``gravity=(0, 0, -10)`` to equal ``TwoLinkArm()``.
    """
    model = load_pinocchio_model(path_or_xml_string)
    return chain_from_pinocchio(
        model, viscous=viscous, coulomb=coulomb, gravity=gravity,
        coulomb_sharpness=coulomb_sharpness,
    )


