# SPDX-License-Identifier: MIT
r"""Latent energy kernels of the L-GP and the linear functionals that observe them.

The L-GP places independent GP priors on

* the kinetic energy :math:`T(q,\dot q)` with the quadratic-form kernel (paper eq. 12),
* the potential energy :math:`V(q) = G(q) + U(q)`: gravitational (squared exponential) plus an
  optional elastic part that is a quadratic form in ``q``,
* the friction torque :math:`\tau_f(\dot q)` (paper eqs. 9-11), a vector-valued GP,
* optional additive scalar GPs on chosen joints' torques (e.g. periodic transmission ripple).

Everything the model observes or predicts is a *linear functional* of these latents: a torque
sample is :math:`\mathcal L T + \nabla V + \tau_f + e`, the mass matrix is
:math:`\partial^2 T/\partial\dot q^2`, the gravity torque is :math:`\nabla V` and so on. A
:class:`Functional` says which operator acts on each latent; :func:`cross_covariance` applies
two functionals to the two arguments of each latent kernel by autodiff; that is the definition
of every covariance in the package. The Euler-Lagrange operator is
:func:`lagrangian_gp.mechanics.euler_lagrange`.

The blocks that the hot paths evaluate D times - the torque-torque covariance
(:func:`torque_cross_block`: every Gram matrix, prediction and observer step), the posterior
mass matrix (:func:`kinetic_data_mass`), the non-inertial blocks (:func:`static_torque_block`,
:func:`potential_torque_block`) and the sparse model's kinetic-energy block
(:func:`kinetic_energy_cross`) - are also written in closed form, used when
``KernelConfig.closed_forms`` (default). Autodiff builds the torque block from fourth
derivatives of the kinetic kernel; the closed form reduces the operator on the data side to a
mass matrix and costs O(n²) with a few fused XLA kernels per batch (measured on the iiwa,
D = 100: the adaptive observer step 565 vs 791 µs pinned). Each function holds its autodiff
definition beside the closed form (``closed_forms=False`` runs it), and the tests check one
against the other to 1e-13 for every kernel configuration.

Hyperparameters are a flat ``dict[str, Array]`` of *constrained* (physical) values; their
bounds, initial values and the unconstrained parametrisation live in :class:`ParamSpec`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import mechanics

__all__ = [
    "KernelConfig",
    "ParamSpec",
    "param_specs",
    "Functional",
    "apply_operators",
    "cross_covariance",
    "torque_functional",
    "static_functional",
    "torque_cross_block",
    "static_torque_block",
    "potential_torque_block",
    "kinetic_energy_cross",
    "kinetic_data_mass",
    "tril_from_vector",
]


@dataclasses.dataclass(frozen=True)
class KernelConfig:
    """Which latent GPs make up the L-GP prior (static structure, not hyperparameters).

    Attributes:
        n_dof: number of joints N.
        kinetic_ard: one SE length scale per joint in Θ(q, q') instead of one shared.
        gravity: include the gravitational-potential GP G(q).
        gravity_constraints: condition on the noise-free virtual observations G(0) = 0 and
            ∇G(0) = 0 (REFERENCES §1.4). They pin the arbitrary constant of the potential and
            say that q = 0 is an equilibrium of the GP residual; switch off when it is not.
        elastic: include the elastic-potential GP U(q) = ½ qᵀ K(q) q (quadratic form in q).
        friction: ``"none"``, ``"diagonal"`` (N independent GPs for the damping coefficients)
            or ``"full"`` (a coupled friction matrix) - paper eq. (11).
        coulomb: add the Coulomb/dry part diag(h) K_d diag(h'), h = arctan(d_s dq).
        coulomb_sharpness: d_s in h(dq) = arctan(d_s dq) [s/rad].
        periodic_joints: 0-based joints that get an additive transmission GP on their torque,
            periodic in q_j with a velocity-dependent amplitude (SE in dq_j).
        closed_forms: evaluate the blocks of the hot paths (torque-torque blocks, the posterior
            mass matrix and non-inertial torque, the sparse model's torque-inducing blocks) by
            their closed forms (default) instead of autodiff. Same numbers (tested to 1e-13
            against autodiff, which defines them); autodiff alone is ~1.5-3x slower.
    """

    n_dof: int
    kinetic_ard: bool = False
    gravity: bool = True
    gravity_constraints: bool = True
    elastic: bool = False
    friction: str = "diagonal"
    coulomb: bool = False
    coulomb_sharpness: float = 100.0
    periodic_joints: tuple[int, ...] = ()
    closed_forms: bool = True

    def __post_init__(self):
        if not isinstance(self.n_dof, int) or self.n_dof < 1:
            raise ValueError(f"n_dof must be a positive integer, got {self.n_dof!r}.")
        if self.friction not in ("none", "diagonal", "full"):
            raise ValueError(
                f"friction must be 'none', 'diagonal' or 'full', got {self.friction!r}."
            )
        if self.coulomb and self.friction == "none":
            raise ValueError("coulomb=True needs friction='diagonal' or 'full'.")
        bad = [j for j in self.periodic_joints if not 0 <= j < self.n_dof]
        if bad:
            raise ValueError(
                f"periodic_joints must be 0-based joint indices in [0, {self.n_dof - 1}], "
                f"got {bad}."
            )
        if self.coulomb_sharpness <= 0:
            raise ValueError(f"coulomb_sharpness must be > 0, got {self.coulomb_sharpness}.")
        if self.gravity_constraints and not (self.gravity or self.elastic):
            object.__setattr__(self, "gravity_constraints", False)

    @property
    def n_virtual(self) -> int:
        """Number of noise-free virtual observations (G(0) and ∇G(0))."""
        return 1 + self.n_dof if self.gravity_constraints else 0

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["periodic_joints"] = list(self.periodic_joints)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "KernelConfig":
        d = dict(d)
        d["periodic_joints"] = tuple(d.get("periodic_joints", ()))
        return cls(**d)


@dataclasses.dataclass(frozen=True)
class ParamSpec:
    r"""One hyperparameter block: shape, initial value and box bounds.

    The optimiser works on an unconstrained ``u``; the physical value is
    ``lo + (hi - lo) * sigmoid(u)`` (``log=False``) or ``exp`` of that in log space
    (``log=True``), so every bound holds by construction.
    """

    name: str
    shape: tuple[int, ...]
    init: float
    lo: float
    hi: float
    log: bool = True

    def to_unconstrained(self, value):
        value = jnp.asarray(value)
        if self.log:
            a, b, v = np.log(self.lo), np.log(self.hi), jnp.log(value)
        else:
            a, b, v = self.lo, self.hi, value
        t = jnp.clip((v - a) / (b - a), 1e-9, 1 - 1e-9)
        return jnp.log(t) - jnp.log1p(-t)

    def to_constrained(self, u):
        t = jax.nn.sigmoid(u)
        if self.log:
            return jnp.exp(np.log(self.lo) + (np.log(self.hi) - np.log(self.lo)) * t)
        return self.lo + (self.hi - self.lo) * t


def param_specs(cfg: KernelConfig) -> tuple[ParamSpec, ...]:
    """The hyperparameter blocks of a kernel configuration, with defaults for a typical arm.

    Initial values follow the paper (hypervariances 1, shared kinetic length scale ≈ π) and the
    bounds follow the authors' two-link set-up (REFERENCES §1.7), widened for heavier arms.
    """
    n = cfg.n_dof
    ntri = n * (n + 1) // 2
    specs = [
        # Θ(q,q') = k_SE(q,q') S, S = L Lᵀ, L lower-triangular, entries ≥ 0 (eq. 12, App. E)
        ParamSpec("kin_chol", (ntri,), 1.0, 0.0, 10.0, log=False),
        ParamSpec("kin_ls", (n if cfg.kinetic_ard else 1,), np.pi, 0.05, 1e3),
    ]
    if cfg.gravity:
        specs += [
            ParamSpec("grav_std", (1,), 10.0, 1e-2, 1e3),
            ParamSpec("grav_ls", (n,), 1.0, 0.05, 20.0),
        ]
    if cfg.elastic:
        specs += [
            ParamSpec("elast_chol", (ntri,), 1.0, 0.0, 10.0, log=False),
            ParamSpec("elast_ls", (1,), np.pi, 0.05, 1e3),
        ]
    if cfg.friction == "diagonal":
        specs += [
            ParamSpec("visc_std", (n,), 1.0, 1e-3, 1e2),
            ParamSpec("visc_ls", (n,), 1.0, 1e-2, 1e3),
        ]
    elif cfg.friction == "full":
        specs += [
            ParamSpec("visc_chol", (ntri,), 1.0, 0.0, 10.0, log=False),
            ParamSpec("visc_ls", (n,), 1.0, 1e-2, 1e3),
        ]
    if cfg.coulomb:
        if cfg.friction == "diagonal":
            specs.append(ParamSpec("coul_std", (n,), 1.0, 1e-3, 1e2))
        else:
            specs.append(ParamSpec("coul_chol", (ntri,), 1.0, 0.0, 10.0, log=False))
        specs.append(ParamSpec("coul_ls", (n,), 1.0, 1e-2, 1e3))
    if cfg.periodic_joints:
        k = len(cfg.periodic_joints)
        specs += [
            ParamSpec("per_std", (k,), 1.0, 1e-3, 1e2),
            ParamSpec("per_period", (k,), 2 * np.pi, 1e-2, 20.0),
            ParamSpec("per_ls", (k,), 1.0, 1e-2, 1e2),
            ParamSpec("per_vel_ls", (k,), 1.0, 1e-2, 1e3),
        ]
    return tuple(specs)


def tril_from_vector(v, n: int):
    """Lower-triangular (n, n) matrix from its n(n+1)/2 row-major entries."""
    rows, cols = np.tril_indices(n)
    return jnp.zeros((n, n), dtype=v.dtype).at[rows, cols].set(v)


def _se(x, x2, ls):
    r = (x - x2) / ls
    return jnp.exp(-0.5 * jnp.sum(r * r))


# ----------------------------------------------------------------------------- latent kernels
def kinetic_kernel(hp, cfg: KernelConfig) -> Callable:
    r"""Eq. (12), consistent form: :math:`k_T = \tfrac14 (\dot q\circ\dot q')^\top\Theta(q,q')(\dot q\circ\dot q')`.

    ``Θ(q,q') = k_SE(q,q')·S`` with ``S = L Lᵀ`` element-wise non-negative, so T is exactly
    quadratic in ``dq`` and ``M = ∂²T/∂dq²`` is a matrix-valued GP in ``q`` alone.
    (The printed eq. (12) ends in ``diag(dq) dq`` - a typo, REFERENCES §10.)
    """
    n = cfg.n_dof
    L = tril_from_vector(hp["kin_chol"], n)  # S = L Lᵀ
    ls = hp["kin_ls"]

    def k(q, dq, q2, dq2):
        u = dq * dq2
        w = L.T @ u  # uᵀ S u = ‖Lᵀu‖²: one matvec in the 4th-order derivative graphs
        return 0.25 * _se(q, q2, ls) * jnp.sum(w * w)

    return k


def potential_kernel(hp, cfg: KernelConfig) -> Callable:
    r"""Kernel of V = G + U: :math:`\rho_g^2 k_{SE}(q,q';P_g)` plus the elastic quadratic form
    :math:`\tfrac14 (q\circ q')^\top\Theta_U(q,q')(q\circ q')`."""
    n = cfg.n_dof
    parts = []
    if cfg.gravity:
        var = hp["grav_std"][0] ** 2
        gls = hp["grav_ls"]
        parts.append(lambda q, q2: var * _se(q, q2, gls))
    if cfg.elastic:
        Le = tril_from_vector(hp["elast_chol"], n)
        Se = Le @ Le.T
        els = hp["elast_ls"]

        def ku(q, q2):
            u = q * q2
            return 0.25 * _se(q, q2, els) * (u @ Se @ u)

        parts.append(ku)

    def k(q, q2):
        return sum(p(q, q2) for p in parts)

    return k


def _matrix_gp(hp, cfg, std_name, chol_name, ls_name, feature):
    """diag(φ(dq)) [S ∘ k_SE(dq, dq')] diag(φ(dq')) with S diagonal or full (eq. 11)."""
    n = cfg.n_dof
    ls = hp[ls_name]
    if cfg.friction == "diagonal":
        var = hp[std_name] ** 2

        def K(dq, dq2):
            r = (dq - dq2) / ls
            kv = var * jnp.exp(-0.5 * r * r)  # one SE per joint
            return jnp.diag(feature(dq) * kv * feature(dq2))

    else:
        L = tril_from_vector(hp[chol_name], n)
        S = L @ L.T

        def K(dq, dq2):
            f1, f2 = feature(dq), feature(dq2)
            return jnp.outer(f1, f2) * S * _se(dq, dq2, ls)

    return K


def friction_kernel(hp, cfg: KernelConfig) -> Callable | None:
    r"""Dissipative covariance (eq. 11): viscous :math:`\mathrm{diag}(\dot q)K_v\mathrm{diag}(\dot q')`
    plus Coulomb :math:`\mathrm{diag}(h)K_d\mathrm{diag}(h')`, :math:`h=\arctan(d_s\dot q)`."""
    if cfg.friction == "none":
        return None
    parts = [_matrix_gp(hp, cfg, "visc_std", "visc_chol", "visc_ls", lambda dq: dq)]
    if cfg.coulomb:
        ds = cfg.coulomb_sharpness
        parts.append(
            _matrix_gp(hp, cfg, "coul_std", "coul_chol", "coul_ls", lambda dq: jnp.arctan(ds * dq))
        )

    def K(dq, dq2):
        return sum(p(dq, dq2) for p in parts)

    return K


def additive_kernel(hp, cfg: KernelConfig) -> Callable | None:
    r"""Additive per-joint transmission GPs: for joint j,
    :math:`\sigma^2\exp(-2\sin^2(\pi(q_j-q_j')/p)/\ell^2)\,k_{SE}(\dot q_j,\dot q_j';\ell_v)`."""
    if not cfg.periodic_joints:
        return None
    idx = np.asarray(cfg.periodic_joints)
    n = cfg.n_dof

    def K(q, dq, q2, dq2):
        s = jnp.sin(jnp.pi * (q[idx] - q2[idx]) / hp["per_period"])
        kp = jnp.exp(-2.0 * s * s / hp["per_ls"] ** 2)
        rv = (dq[idx] - dq2[idx]) / hp["per_vel_ls"]
        kv = jnp.exp(-0.5 * rv * rv)
        d = jnp.zeros((n,), dtype=q.dtype).at[idx].set(hp["per_std"] ** 2 * kp * kv)
        return jnp.diag(d)

    return K


# ----------------------------------------------------------------------------- functionals
class Functional(NamedTuple):
    r"""A linear functional of the latent GPs, evaluated at one point.

    Attributes:
        T: operator on functions ``f(q, dq)`` of the kinetic latent, or ``None``. An operator
            maps a function returning shape ``S`` to an array of shape ``S + (m,)``.
        V: operator on functions ``f(q)`` of the potential latent, or ``None``.
        F: velocity at which the friction latent enters (identity selection), or ``None``.
        E: ``(q, dq)`` at which the additive latents enter, or ``None``.
        size: output dimension m.
    """

    T: Callable | None
    V: Callable | None
    F: jax.Array | None
    E: tuple | None
    size: int


def torque_functional(q, dq, ddq) -> Functional:
    r"""Joint torque at x = (q, dq, ddq): :math:`\mathcal L T + \nabla V + \tau_f + e` (eq. 10)."""
    n = q.shape[-1]
    return Functional(
        T=lambda f: mechanics.euler_lagrange(f)(q, dq, ddq),
        V=lambda f: jax.jacfwd(f)(q),  # 𝓛(−V) = +∂V/∂q
        F=dq,
        E=(q, dq),
        size=n,
    )


def static_functional(q, dq) -> Functional:
    r"""The non-inertial torque :math:`\nabla V + \tau_f + e` at (q, dq): the torque functional
    without its kinetic part (:func:`static_torque_block`)."""
    return Functional(T=None, V=lambda f: jax.jacfwd(f)(q), F=dq, E=(q, dq), size=q.shape[-1])


def mass_functional(q) -> Functional:
    """vec(M(q)) = vec(∂²T/∂dq²), row-major, size N²."""
    n = q.shape[-1]

    def op(f):
        h = jax.hessian(f, argnums=1)(q, jnp.zeros_like(q))  # S + (n, n)
        return h.reshape(h.shape[:-2] + (n * n,))

    return Functional(T=op, V=None, F=None, E=None, size=n * n)


def gravity_functional(q) -> Functional:
    """g(q) = ∂V/∂q."""
    return Functional(T=None, V=lambda f: jax.jacfwd(f)(q), F=None, E=None, size=q.shape[-1])


def friction_functional(dq) -> Functional:
    """τ_f(dq)."""
    return Functional(T=None, V=None, F=dq, E=None, size=dq.shape[-1])


def additive_functional(q, dq) -> Functional:
    """Sum of the additive (transmission) GPs at (q, dq)."""
    return Functional(T=None, V=None, F=None, E=(q, dq), size=q.shape[-1])


def virtual_functional(n: int, dtype) -> Functional:
    """The virtual observations [G(0), ∇G(0)] of the potential latent, size 1 + N."""
    zero = jnp.zeros((n,), dtype=dtype)

    def op(f):
        return jnp.concatenate([f(zero)[..., None], jax.jacfwd(f)(zero)], axis=-1)

    return Functional(T=None, V=op, F=None, E=None, size=1 + n)


def apply_operators(A_op: Callable, B_op: Callable, k: Callable):
    r"""``A_u B_v k(u, v)`` for a scalar kernel ``k(*u, *v)``: shape ``(A.size, B.size)``.

    ``B`` acts on the second argument first, giving a function of ``u`` with shape
    ``(B.size,)``; ``A`` then acts on ``u`` and appends its axis, giving ``(B.size, A.size)``,
    which is transposed. This is eq. (5), :math:`\mathcal T_x K \mathcal T_{x'}^\top`.
    """

    def inner(*u):
        return B_op(lambda *v: k(*u, *v))

    return jnp.swapaxes(A_op(inner), -1, -2)


def cross_covariance(hp, cfg: KernelConfig, A: Functional, B: Functional):
    r"""cov(A[f], B[f]) of two functionals of the latent GPs, shape ``(A.size, B.size)``.

    Sum over the independent latents of :func:`apply_operators` (scalar latents T and V) and
    of the matrix kernels of the vector latents (friction, additive GPs).
    """
    dtype = hp["kin_chol"].dtype
    out = jnp.zeros((A.size, B.size), dtype=dtype)
    if A.T is not None and B.T is not None:
        out = out + apply_operators(A.T, B.T, kinetic_kernel(hp, cfg))
    if A.V is not None and B.V is not None and (cfg.gravity or cfg.elastic):
        out = out + apply_operators(A.V, B.V, potential_kernel(hp, cfg))
    if A.F is not None and B.F is not None:
        Kf = friction_kernel(hp, cfg)
        if Kf is not None:
            out = out + Kf(A.F, B.F)
    if A.E is not None and B.E is not None:
        Ke = additive_kernel(hp, cfg)
        if Ke is not None:
            out = out + Ke(*A.E, *B.E)
    return out


# ----------------------------------------------------------------------------- closed forms
def _batched(f, xb):
    """f(*xb) for one sample, vmapped when xb's arrays carry a leading batch axis."""
    return jax.vmap(f)(*xb) if xb[0].ndim > 1 else f(*xb)


def _as_batch(f, xb):
    """Evaluate the batch-only closed form ``f(xb)`` (each array (B, n), result (B, ...)) for one
    sample or a batch: a single sample goes through as a batch of one."""
    if xb[0].ndim > 1:
        return f(xb)
    return f(tuple(a[None] for a in xb))[0]


def _kinetic_parts(hp, cfg: KernelConfig, q, qd, dqd, ddqd):
    """S, Λ = 1/ℓ², h = k_SE(q, q_d), r = Λ(q − q_d) and b = ddq_d + (r·dq_d) dq_d.

    Features first: ``q`` is (n,), the data ``qd, dqd, ddqd`` are (n, B); h is (1, B), r and b
    are (n, B), Λ is (n, 1)."""
    n = cfg.n_dof
    L = tril_from_vector(hp["kin_chol"], n)
    S = L @ L.T
    ls = hp["kin_ls"][:, None]  # (1, 1) shared or (n, 1) ARD
    z = (q[:, None] - qd) / ls
    h = jnp.exp(-0.5 * jnp.sum(z * z, axis=0, keepdims=True))
    lam = jnp.broadcast_to(1.0 / (ls * ls), (n, 1))
    r = z / ls
    b = ddqd + jnp.sum(r * dqd, axis=0, keepdims=True) * dqd
    return S, lam, h, r, b


def kinetic_data_mass(hp, cfg: KernelConfig, q, X, A):
    r"""The kinetic GP's posterior-mean mass matrix from data-side weights, in closed form.

    For the quadratic-form kernel :math:`k_T = \tfrac14 k_{SE}(q,q')\,u^\top S u`,
    :math:`u = \dot q\circ\dot q'`, the data-side Euler-Lagrange operator at
    :math:`x_d = (q_d, \dot q_d, \ddot q_d)`, contracted with :math:`a_d\in\mathbb R^n`, is a
    quadratic form in the query velocity,
    :math:`a_d^\top\mathcal L_{x_d}k_T(q,\dot q;\cdot) = \tfrac12\dot q^\top M_d(q)\dot q` with

    .. math:: M_d = h_d\,S\circ\big[\tfrac12(a_d b_d^\top + b_d a_d^\top)
              - \tfrac12(a_d\cdot r_d)\,\dot q_d\dot q_d^\top\big],

    :math:`h_d = k_{SE}(q, q_d)`, :math:`r_d = \Lambda(q - q_d)`, :math:`\Lambda = \ell^{-2}`,
    :math:`b_d = \ddot q_d + (r_d\cdot\dot q_d)\dot q_d`. Summed over the data with
    :math:`a = \alpha` it is the GP part of :math:`\hat M(q)` (eq. 13), an O(D n²) sum instead of
    a Hessian of D fourth-order kernel derivatives.

    Args:
        q: query configuration (n,). X: data (q_d, dq_d, ddq_d), each (D, n). A: weights (D, n).

    Returns:
        (n, n), symmetric.
    """
    if not cfg.closed_forms:
        def T_hat(dq):
            FT = Functional(T=lambda f: f(q, dq)[..., None], V=None, F=None, E=None, size=1)
            blocks = jax.vmap(lambda *x: cross_covariance(hp, cfg, FT, torque_functional(*x))[0])(*X)  # (D, n)
            return jnp.sum(blocks * A)

        return jax.hessian(T_hat)(jnp.zeros_like(q))
    qd, dqd, ddqd = (a.T for a in X)
    S, _, h, r, b = _kinetic_parts(hp, cfg, q, qd, dqd, ddqd)
    hab = jnp.einsum("d,id,jd->ij", h[0], A.T, b)
    w = h[0] * jnp.sum(A.T * r, axis=0)
    P = 0.5 * (hab + hab.T) - 0.5 * jnp.einsum("d,id,jd->ij", w, dqd, dqd)
    return S * P


def _kinetic_torque_block(hp, cfg: KernelConfig, xa, xb):
    r"""cov(𝓛_{x_a} T, 𝓛_{x_b} T) in closed form for a batch ``xb`` (each (B, n)): (B, n, n).

    Column k is the query-side operator applied to :math:`\tfrac12\dot q^\top M_k(q)\dot q`
    (:func:`kinetic_data_mass` with :math:`a = e_k`): :math:`M_k\ddot q + \dot M_k\dot q
    - \tfrac12\nabla_q(\dot q^\top M_k\dot q)`, using :math:`\nabla_q h = -h r`,
    :math:`\partial r/\partial q = \Lambda`, :math:`\partial b/\partial q = v(\Lambda v)^\top`
    (v = dq_b, u = dq_a, w = ddq_a). With :math:`w' = w - (r\cdot u)u`,
    :math:`\beta = (\Lambda u\cdot v)v`, :math:`s = S(v\circ u)`, :math:`c = (v\circ u)\cdot s` and
    :math:`\pi = u\circ S(b\circ u) - \tfrac12 c\,r`, the block is

    .. math:: h\Big[\mathrm{diag}\big(\tfrac12 S(b\circ w' + \beta\circ u) + \tfrac14 c\Lambda\big)
              + \tfrac12 S\circ(b w'^\top + \beta u^\top)
              - \tfrac12(v\circ S(v\circ w'))r^\top - \tfrac12(v\circ s)(\Lambda u)^\top
              + \tfrac12 r\pi^\top - \tfrac12(\Lambda v)(u\circ s)^\top\Big]

    It works features first, (n, n, B), so that XLA vectorises along the batch (measured 1.4x
    faster than batch-first for D = 100), with the data-side products as one GEMM with S.
    """
    q, u, w = (a[:, None] for a in xa)  # (n, 1) against the data
    qd, v, ddqd = (a.T for a in xb)  # features first: (n, B)
    S, lam, h, r, b = _kinetic_parts(hp, cfg, xa[0], qd, v, ddqd)
    w1 = w - jnp.sum(r * u, axis=0, keepdims=True) * u
    beta = jnp.sum(lam * u * v, axis=0, keepdims=True) * v
    # the four products with S in one GEMM: b∘w' + β∘u, v∘w', v∘u, b∘u side by side
    P0, P1, s, P3 = jnp.split(S @ jnp.concatenate([b * w1 + beta * u, v * w1, v * u, b * u], axis=1), 4, axis=1)
    c = jnp.sum(v * u * s, axis=0, keepdims=True)
    pi = u * P3 - 0.5 * c * r
    # out[i, k, B]
    outer = 0.5 * (
        -(v * P1)[:, None] * r[None]
        - (v * s)[:, None] * (lam * u)[None]
        + r[:, None] * pi[None]
        - (lam * v)[:, None] * (u * s)[None]
    )
    had = 0.5 * S[:, :, None] * (b[:, None] * w1[None] + beta[:, None] * u[None])
    dvec = 0.5 * P0 + 0.25 * c * lam
    eye = jnp.eye(cfg.n_dof, dtype=q.dtype)[:, :, None]
    out = h[None] * (eye * dvec[None] + had + outer)
    return jnp.moveaxis(out, 2, 0)  # (B, n, n)


def torque_cross_block(hp, cfg: KernelConfig, xa, xb):
    r"""cov(τ(x_a), τ(x_b)) of two torque samples, (n, n): the closed form of
    ``cross_covariance(hp, cfg, torque_functional(*xa), torque_functional(*xb))``. ``xb`` may
    be a batch, each of q, dq, ddq (B, n): the result is then (B, n, n).

    Kinetic part: :func:`_kinetic_torque_block`; the rest: :func:`static_torque_block`.
    """
    if not cfg.closed_forms:
        return _batched(lambda *x: cross_covariance(hp, cfg, torque_functional(*xa), torque_functional(*x)), xb)
    return _as_batch(lambda xb: _kinetic_torque_block(hp, cfg, xa, xb) + static_torque_block(hp, cfg, xa[:2], xb[:2]), xb)


def static_torque_block(hp, cfg: KernelConfig, xa, xb):
    r"""The non-inertial part of :func:`torque_cross_block`: cov(∇V + τ_f + e at (q_a, dq_a),
    τ(x_b)), which is also cov(∇V + τ_f + e, ∇V + τ_f + e) - the kinetic latent does not enter.
    ``xa = (q_a, dq_a)``, ``xb = (q_b, dq_b)`` with optional batch axes on xb.

    Gravitational potential (SE): :math:`\sigma_g^2 k_{SE}\,[\Lambda_g - \Lambda_g z (\Lambda_g z)^\top]`,
    :math:`z = q_a - q_b`. The elastic potential (rarely used) goes through autodiff; friction
    and additive GPs are not differentiated in either form.
    """
    if not cfg.closed_forms:
        return _batched(lambda *x: cross_covariance(hp, cfg, static_functional(*xa), static_functional(*x)), xb)
    out = _batched(lambda *x: _torque_block_rest(hp, cfg, xa, x), xb)  # friction, additive: no derivatives
    if cfg.gravity or cfg.elastic:
        out = out + potential_torque_block(hp, cfg, xa[0], xb[0])
    return out


def potential_torque_block(hp, cfg: KernelConfig, qa, qb):
    r"""cov(∇V(q_a), ∇V(q_b)), (n, n), or (B, n, n) for a batch ``qb`` (B, n): closed form for
    the gravitational SE, :math:`\sigma_g^2 k_{SE}[\Lambda_g - \Lambda_g z(\Lambda_g z)^\top]`,
    z = q_a − q_b; the elastic quadratic form by autodiff."""
    n = cfg.n_dof
    if not cfg.closed_forms or cfg.elastic:
        return _batched(lambda qb1: cross_covariance(hp, cfg, gravity_functional(qa), gravity_functional(qb1)), (qb,))
    if not cfg.gravity:
        return jnp.zeros(qb.shape[:-1] + (n, n), dtype=qa.dtype)

    def se_hessian(qb):  # (B, n)
        lg = (1.0 / hp["grav_ls"] ** 2)[None]  # (1, n)
        lz = lg * (qa[None] - qb)
        kg = hp["grav_std"][0] ** 2 * jnp.exp(-0.5 * jnp.sum(lz * (qa[None] - qb), axis=-1))
        return kg[:, None, None] * (jnp.diag(lg[0])[None] - lz[:, :, None] * lz[:, None, :])

    return _as_batch(lambda xb: se_hessian(xb[0]), (qb,))


def kinetic_energy_cross(hp, cfg: KernelConfig, xa, Zq, Zdq):
    r"""cov(τ(x_a), T(q_z, dq_z)) for M kinetic-energy points, (n, M): the sparse L-GP's
    kinetic inducing block in closed form (:func:`cross_covariance` is the definition).

    As a function of the query, :math:`k_T = \tfrac12\dot q^\top M_z(q)\dot q` with
    :math:`M_z = \tfrac12 h\,S\circ(v v^\top)`, v = dq_z; with :math:`\nabla_q h = -h r`,
    :math:`r = \Lambda(q - q_z)`, the operator gives
    :math:`M_z(\ddot q - (r\cdot\dot q)\dot q) + \tfrac12 r\,(\dot q^\top M_z\dot q)`.
    """
    if not cfg.closed_forms:
        def one(qz, dqz):
            FT = Functional(T=lambda f: f(qz, dqz)[..., None], V=None, F=None, E=None, size=1)
            return cross_covariance(hp, cfg, torque_functional(*xa), FT)[:, 0]

        return jax.vmap(one)(Zq, Zdq).T
    u, w = xa[1][:, None], xa[2][:, None]
    qz, v = Zq.T, Zdq.T  # features first (n, M)
    S, _, h, r, _ = _kinetic_parts(hp, cfg, xa[0], qz, v, jnp.zeros_like(v))
    w1 = w - jnp.sum(r * u, axis=0, keepdims=True) * u
    Sw, Su = jnp.split(S @ jnp.concatenate([v * w1, v * u], axis=1), 2, axis=1)  # (S∘vvᵀ)y = v∘S(v∘y)
    quad = jnp.sum(u * v * Su, axis=0, keepdims=True)  # uᵀ(S∘vvᵀ)u
    return 0.5 * h * (v * Sw + 0.5 * r * quad)


def _torque_block_rest(hp, cfg: KernelConfig, xa, xb):
    """The friction and additive parts of :func:`static_torque_block`."""
    n = cfg.n_dof
    out = jnp.zeros((n, n), dtype=xa[0].dtype)
    Kf = friction_kernel(hp, cfg)
    if Kf is not None:
        out = out + Kf(xa[1], xb[1])
    Ke = additive_kernel(hp, cfg)
    if Ke is not None:
        out = out + Ke(xa[0], xa[1], xb[0], xb[1])
    return out
