# SPDX-License-Identifier: MIT
r"""Closed forms of the kernel blocks that the hot paths evaluate D times.

The torque-torque covariance (:func:`torque_cross_block`: every Gram matrix, prediction and
observer step), the posterior mass matrix (:func:`kinetic_data_mass`), the non-inertial blocks
(:func:`static_torque_block`, :func:`potential_torque_block`) and the sparse model's
kinetic-energy block (:func:`kinetic_energy_cross`). Autodiff builds the torque block from
fourth derivatives of the kinetic kernel; the closed form reduces the operator on the data side
to a mass matrix and costs O(n²) per pair. Each function holds its autodiff definition
(:func:`lagrangian_gp.kernels.functionals.cross_covariance`) beside the closed form, and
``KernelConfig(closed_forms=False)`` runs the definition; the tests check one against the other
for every kernel configuration (``docs/theory.md``, "Closed forms").
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .config import KernelConfig, tril_from_vector
from .functionals import (
    cross_covariance,
    gravity_functional,
    kinetic_energy_functional,
    mass_functional,
    static_functional,
    torque_functional,
)
from .latent import additive_kernel, additive_weighted, friction_kernel, friction_weighted

__all__ = [
    "torque_cross_block",
    "static_torque_block",
    "static_torque_weighted",
    "potential_torque_block",
    "kinetic_energy_cross",
    "kinetic_data_mass",
    "kinetic_data_momentum",
    "kinetic_mass_moment",
    "torque_cross_weighted",
]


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
            FT = kinetic_energy_functional(q, dq)
            blocks = jax.vmap(lambda *x: cross_covariance(hp, cfg, FT, torque_functional(*x))[0])(*X)  # (D, n)
            return jnp.sum(blocks * A)

        return jax.hessian(T_hat)(jnp.zeros_like(q))
    return _data_mass_terms(hp, cfg, q, X, A)[0]


def _data_mass_terms(hp, cfg: KernelConfig, q, X, A):
    """The closed form of :func:`kinetic_data_mass` and the parts :func:`kinetic_data_momentum`
    differentiates: ``(M, S, Λ, h (D,), r, b, Aᵀ, a·r (D,), q̇_d)``, data features first (n, D)."""
    qd, dqd, ddqd = (a.T for a in X)
    S, lam, h, r, b = _kinetic_parts(hp, cfg, q, qd, dqd, ddqd)
    At, h = A.T, h[0]
    ar = jnp.sum(At * r, axis=0)  # a_d · r_d
    hab = jnp.einsum("d,id,jd->ij", h, At, b)
    M = S * (0.5 * (hab + hab.T) - 0.5 * jnp.einsum("d,id,jd->ij", h * ar, dqd, dqd))
    return M, S, lam, h, r, b, At, ar, dqd


def kinetic_data_momentum(hp, cfg: KernelConfig, q, dq, X, A):
    r"""The kinetic GP's posterior-mean momentum terms from data-side weights, in closed form:
    ``(M, ∇_q T, Ṁ q̇)`` at one state, (n, n), (n,), (n,), for T = ½ q̇ᵀM(q)q̇ and M the
    :func:`kinetic_data_mass` sum (what a momentum observer needs: p = M q̇, Cᵀq̇ = ∇_q T,
    C q̇ = Ṁ q̇ − ∇_q T, :func:`lagrangian_gp.mechanics.momentum_terms`).

    With the notation of :func:`kinetic_data_mass` and :math:`Q = S\circ\dot q\dot q^\top`,
    :math:`T = \tfrac12\sum_d h_d\,(a_d^\top Q b_d - \tfrac12(a_d\cdot r_d)\,\dot q_d^\top Q\dot q_d)`.
    Since :math:`\partial h_d/\partial q = -h_d r_d`, :math:`\partial r_d/\partial q = \Lambda` and
    :math:`\partial b_d/\partial q = \dot q_d\dot q_d^\top\Lambda`,

    .. math:: \nabla_q T = \tfrac12\sum_d h_d\big[-(a_d^\top Q b_d - \tfrac12(a_d\cdot r_d)c_d)\,r_d
              + (a_d^\top Q\dot q_d)\,\Lambda\dot q_d - \tfrac12 c_d\,\Lambda a_d\big],
              \quad c_d = \dot q_d^\top Q\dot q_d,

    and the derivative of M along :math:`v = \dot q` is :math:`\dot M = S\circ\dot P` with
    :math:`\dot P = \tfrac12(\dot H + \dot H^\top) - \tfrac12\sum_d\dot w_d\,\dot q_d\dot q_d^\top`,
    :math:`\dot H = \sum_d a_d\big(\dot h_d b_d + h_d(\Lambda v\cdot\dot q_d)\dot q_d\big)^\top`,
    :math:`\dot h_d = -h_d(r_d\cdot v)`, :math:`\dot w_d = \dot h_d(a_d\cdot r_d) + h_d(a_d\cdot\Lambda v)`.
    O(D n²) like the mass matrix, instead of a forward-over-reverse derivative of it. The
    definition (``cfg.closed_forms`` False) is that derivative of :func:`kinetic_data_mass`.
    """
    if not cfg.closed_forms:
        def T_hat(q_, dq_):
            return 0.5 * dq_ @ kinetic_data_mass(hp, cfg, q_, X, A) @ dq_

        (dT_dq, _), (_, Mdot_dq) = jax.jvp(jax.grad(T_hat, argnums=(0, 1)), (q, dq), (dq, jnp.zeros_like(dq)))
        return kinetic_data_mass(hp, cfg, q, X, A), dT_dq, Mdot_dq
    M, S, lam, h, r, b, At, ar, dqd = _data_mass_terms(hp, cfg, q, X, A)
    # ∇_q T
    Q = S * jnp.outer(dq, dq)
    QA, Qu = Q @ At, Q @ dqd  # (n, D)
    e = jnp.sum(QA * b, axis=0)  # a_dᵀ Q b_d
    c = jnp.sum(dqd * Qu, axis=0)  # q̇_dᵀ Q q̇_d
    au = jnp.sum(QA * dqd, axis=0)  # a_dᵀ Q q̇_d
    lv = lam[:, 0] * dq  # Λ v
    dT_dq = 0.5 * (-(r @ (h * (e - 0.5 * ar * c))) + lam[:, 0] * (dqd @ (h * au)) - 0.5 * lam[:, 0] * (At @ (h * c)))
    # Ṁ q̇
    dh = -h * (dq @ r)
    beta = dh[None] * b + (h * (lv @ dqd))[None] * dqd  # (n, D)
    dH = At @ beta.T
    dw = dh * ar + h * (lv @ At)
    dP = 0.5 * (dH + dH.T) - 0.5 * jnp.einsum("d,id,jd->ij", dw, dqd, dqd)
    return M, dT_dq, (S * dP) @ dq


def kinetic_mass_moment(hp, cfg: KernelConfig, q, Z):
    r"""The prior second moment of the kinetic GP's mass matrix against a covariance ``Z``,
    :math:`\mathbb E[M Z M^\top]_{ik} = \sum_{jl}\mathrm{cov}(M_{ij}(q), M_{kl}(q))\,Z_{jl}`, (n, n).

    ``q`` is (n,) or a batch (B, n) (result (B, n, n)). For the kinetic kernel of eq. (12),
    :math:`\mathrm{cov}(M_{ij}(q), M_{kl}(q)) = \tfrac12 S_{ij}(\delta_{ik}\delta_{jl} + \delta_{il}\delta_{jk})`
    (k_SE(q, q) = 1): the moment is :math:`\tfrac12[\mathrm{diag}(S\,\mathrm{diag}Z) + S\circ Z^\top]`,
    the same at every q. The definition is the fourth derivative of the kinetic kernel
    (:func:`~lagrangian_gp.kernels.functionals.mass_functional` on both arguments), which
    ``closed_forms=False`` evaluates.
    """
    n = cfg.n_dof
    if not cfg.closed_forms:
        def one(qd):
            mf = mass_functional(qd)
            c4 = cross_covariance(hp, cfg, mf, mf).reshape(n, n, n, n)
            return jnp.einsum("ijkl,jl->ik", c4, Z)

        return jax.vmap(one)(q) if q.ndim > 1 else one(q)
    L = tril_from_vector(hp["kin_chol"], n)
    S = L @ L.T
    m = 0.5 * (jnp.diag(S @ jnp.diagonal(Z)) + S * Z.T)
    return jnp.broadcast_to(m, q.shape[:-1] + (n, n))


def _kinetic_pair_terms(hp, cfg: KernelConfig, xa, xb, a=None):
    """The terms both kinetic closed forms share (:func:`_kinetic_torque_block`,
    :func:`torque_cross_weighted`), features first against a batch ``xb`` (each (B, n)):
    ``u, v, S, Λ, h, r, b, w', β``, the products of S with b∘w' + β∘u, v∘w', v∘u, b∘u (and with
    w'∘a, u∘a for data-side weights ``a`` (n, B)) from one GEMM, c = (v∘u)·S(v∘u) and
    π = u∘S(b∘u) − ½ c r."""
    u, w = xa[1][:, None], xa[2][:, None]  # (n, 1) against the data
    qd, v, ddqd = (x.T for x in xb)  # features first: (n, B)
    S, lam, h, r, b = _kinetic_parts(hp, cfg, xa[0], qd, v, ddqd)
    w1 = w - jnp.sum(r * u, axis=0, keepdims=True) * u
    beta = jnp.sum(lam * u * v, axis=0, keepdims=True) * v
    cols = [b * w1 + beta * u, v * w1, v * u, b * u] + ([] if a is None else [w1 * a, u * a])
    P = jnp.split(S @ jnp.concatenate(cols, axis=1), len(cols), axis=1)
    c = jnp.sum(v * u * P[2], axis=0, keepdims=True)
    pi = u * P[3] - 0.5 * c * r
    return u, v, S, lam, h, r, b, w1, beta, P, c, pi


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

    It works features first, (n, n, B), so that XLA vectorises along the batch, with the
    data-side products as one GEMM with S.
    """
    u, v, S, lam, h, r, b, w1, beta, (P0, P1, s, P3), c, pi = _kinetic_pair_terms(hp, cfg, xa, xb)
    # out[i, k, B]
    outer = 0.5 * (
        -(v * P1)[:, None] * r[None]
        - (v * s)[:, None] * (lam * u)[None]
        + r[:, None] * pi[None]
        - (lam * v)[:, None] * (u * s)[None]
    )
    had = 0.5 * S[:, :, None] * (b[:, None] * w1[None] + beta[:, None] * u[None])
    dvec = 0.5 * P0 + 0.25 * c * lam
    eye = jnp.eye(cfg.n_dof, dtype=h.dtype)[:, :, None]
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


def torque_cross_weighted(hp, cfg: KernelConfig, xa, Xb, A):
    r"""The torque cross-covariance contracted with data-side weights,
    :math:`\sum_d \mathrm{cov}(\tau(x_a), \tau(x_d))\,a_d`, shape (n,): the GP part of a
    posterior-mean torque (:math:`a = \alpha`, eq. 13) without forming the (D, n, n) blocks.

    ``Xb`` = (q_d, dq_d, ddq_d), each (D, n); ``A`` (D, n). The kinetic part contracts the
    closed form of :func:`_kinetic_torque_block` over the data-side joint before any (n, n)
    product is made: O(D n²) in two matrix products with S and O(D n) otherwise; the
    gravitational part likewise; friction and additive blocks are contracted as blocks.
    The definition is ``einsum("dik,dk->i", torque_cross_block(...), A)``, which
    ``closed_forms=False`` evaluates.
    """
    if not cfg.closed_forms:
        return jnp.einsum("dik,dk->i", torque_cross_block(hp, cfg, xa, Xb), A)
    a = A.T
    u, v, S, lam, h, r, b, w1, beta, (P0, P1, s, P3, Sw, Su), c, pi = _kinetic_pair_terms(hp, cfg, xa, Xb, a)
    dot = lambda x, y: jnp.sum(x * y, axis=0, keepdims=True)  # noqa: E731
    dvec = 0.5 * P0 + 0.25 * c * lam
    had = 0.5 * (b * Sw + beta * Su)
    outer = 0.5 * (-(v * P1) * dot(r, a) - (v * s) * dot(lam * u, a) + r * dot(pi, a) - (lam * v) * dot(u * s, a))
    out = jnp.sum(h * (dvec * a + had + outer), axis=1)
    return out + static_torque_weighted(hp, cfg, xa[:2], Xb[:2], A)


def static_torque_weighted(hp, cfg: KernelConfig, xa, Xb, A):
    r""":func:`static_torque_block` contracted with data-side weights,
    :math:`\sum_d \mathrm{cov}(\nabla V + \tau_f + e\,|_{x_a}, \tau(x_d))\,a_d`, (n,): the
    non-inertial GP part of a posterior mean without forming the (D, n, n) blocks.

    ``xa = (q_a, dq_a)``, ``Xb = (q_d, dq_d)`` each (D, n), ``A`` (D, n). Gravitational SE:
    :math:`\sum_d \sigma_g^2 k_{SE,d}[\Lambda_g a_d - \Lambda_g z_d\,(\Lambda_g z_d\cdot a_d)]`;
    friction and additive GPs by :func:`~lagrangian_gp.kernels.latent.friction_weighted` and
    :func:`~lagrangian_gp.kernels.latent.additive_weighted`; the elastic potential as blocks.
    The definition, ``einsum("dik,dk->i", static_torque_block(...), A)``, is what
    ``closed_forms=False`` evaluates.
    """
    if not cfg.closed_forms:
        return jnp.einsum("dik,dk->i", static_torque_block(hp, cfg, xa, Xb), A)
    out = jnp.zeros((cfg.n_dof,), dtype=xa[0].dtype)
    Kf = friction_weighted(hp, cfg)
    if Kf is not None:
        out = out + Kf(xa[1], Xb[1], A)
    Ke = additive_weighted(hp, cfg)
    if Ke is not None:
        out = out + Ke(xa[0], xa[1], Xb[0], Xb[1], A)
    if cfg.gravity and not cfg.elastic:
        lg, lz, kg = _gravity_se_terms(hp, xa[0], Xb[0])
        out = out + jnp.sum(kg[:, None] * (lg * A - lz * jnp.sum(lz * A, axis=-1, keepdims=True)), axis=0)
    elif cfg.elastic:
        out = out + jnp.einsum("dik,dk->i", potential_torque_block(hp, cfg, xa[0], Xb[0]), A)
    return out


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


def _gravity_se_terms(hp, qa, qb):
    """Λ_g = 1/ℓ_g² (1, n), Λ_g z (B, n) and σ_g² k_SE(q_a, q_b) (B,) for z = q_a − q_b, qb (B, n):
    the gravitational SE's parts of :func:`potential_torque_block` and :func:`torque_cross_weighted`."""
    lg = (1.0 / hp["grav_ls"] ** 2)[None]
    z = qa[None] - qb
    lz = lg * z
    return lg, lz, hp["grav_std"][0] ** 2 * jnp.exp(-0.5 * jnp.sum(lz * z, axis=-1))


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
        lg, lz, kg = _gravity_se_terms(hp, qa, qb)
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
            FT = kinetic_energy_functional(qz, dqz)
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

