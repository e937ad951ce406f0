# SPDX-License-Identifier: MIT
r"""The kinetic-energy GP of the L-GP prior (paper eq. 12) and the closed forms of its blocks.

:class:`KineticLatent` holds the kernel's hyperparameters (S = L Lᵀ from ``chol``, the SE length
scale(s) ``ls``), its covariance function (:meth:`~KineticLatent.evaluate`) and the closed forms
of what the posterior evaluates D times per call: the torque-torque block, its contraction with
data-side weights, the posterior-mean mass matrix and momentum terms, the prior second moment of
M and the sparse model's kinetic-energy block. Autodiff of :meth:`~KineticLatent.evaluate`
through the Euler-Lagrange operator defines each of them
(:class:`~lagrangian_gp.kernels.lagrangian.LagrangianKernel` switches between the two;
``docs/theory.md``, "Closed forms").
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp

from .base import AbstractLatent, se
from .config import KernelConfig, scale_from_vector, tril_from_vector

__all__ = ["KineticLatent"]


class KineticLatent(AbstractLatent):
    r"""The kinetic-energy GP (eq. 12, consistent form):
    :math:`k_T = \tfrac14 (\dot q\circ\dot q')^\top\Theta(q,q')(\dot q\circ\dot q')` with
    ``Θ(q,q') = k_SE(q,q')·S``, ``S = L Lᵀ`` from ``chol`` and the SE length scale(s) ``ls``, so
    T is exactly quadratic in ``dq`` and ``M = ∂²T/∂dq²`` is a matrix-valued GP in ``q`` alone.
    (The printed eq. (12) ends in ``diag(dq) dq``: a typo, ``docs/theory.md``, "Corrections".)

    The block methods take the data features last, each (B, n) or (D, n); they are the closed
    forms (O(n²) per pair), never autodiff."""

    cfg: KernelConfig = eqx.field(static=True)
    chol: jax.Array | None = None
    ls: jax.Array | None = None
    NAMES: ClassVar[dict] = {"chol": "kin_chol", "ls": "kin_ls"}

    def evaluate(self, x, x2):
        """k_T at ``x = (q, dq)``, ``x2 = (q', dq')``."""
        (q, dq), (q2, dq2) = x, x2
        L = self.cholesky()
        u = dq * dq2
        w = L.T @ u  # uᵀ S u = ‖Lᵀu‖²: one matvec in the 4th-order derivative graphs
        return 0.25 * se(q, q2, self.ls) * jnp.sum(w * w)

    def cholesky(self):
        """L, (n, n) lower triangular, with S = L Lᵀ."""
        return tril_from_vector(self.chol, self.cfg.n_dof)

    def scale(self):
        """S = L Lᵀ, (n, n): the inertia scale of the kernel (element-wise non-negative)."""
        return scale_from_vector(self.chol, self.cfg.n_dof)

    def _parts(self, q, qd, dqd, ddqd):
        """S, Λ = 1/ℓ², h = k_SE(q, q_d), r = Λ(q − q_d) and b = ddq_d + (r·dq_d) dq_d.

        Features first: ``q`` is (n,), the data ``qd, dqd, ddqd`` are (n, B); h is (1, B), r and b
        are (n, B), Λ is (n, 1)."""
        n = self.cfg.n_dof
        S = self.scale()
        ls = self.ls[:, None]  # (1, 1) shared or (n, 1) ARD
        z = (q[:, None] - qd) / ls
        h = jnp.exp(-0.5 * jnp.sum(z * z, axis=0, keepdims=True))
        lam = jnp.broadcast_to(1.0 / (ls * ls), (n, 1))
        r = z / ls
        b = ddqd + jnp.sum(r * dqd, axis=0, keepdims=True) * dqd
        return S, lam, h, r, b

    def data_mass(self, q, X, A):
        r"""The posterior-mean mass matrix from data-side weights, (n, n), symmetric.

        The data-side Euler-Lagrange operator at :math:`x_d = (q_d, \dot q_d, \ddot q_d)`,
        contracted with :math:`a_d\in\mathbb R^n`, is a quadratic form in the query velocity,
        :math:`a_d^\top\mathcal L_{x_d}k_T(q,\dot q;\cdot) = \tfrac12\dot q^\top M_d(q)\dot q` with

        .. math:: M_d = h_d\,S\circ\big[\tfrac12(a_d b_d^\top + b_d a_d^\top)
                  - \tfrac12(a_d\cdot r_d)\,\dot q_d\dot q_d^\top\big],

        :math:`h_d = k_{SE}(q, q_d)`, :math:`r_d = \Lambda(q - q_d)`, :math:`\Lambda = \ell^{-2}`,
        :math:`b_d = \ddot q_d + (r_d\cdot\dot q_d)\dot q_d`. Summed over the data with
        :math:`a = \alpha` it is the GP part of :math:`\hat M(q)` (eq. 13), an O(D n²) sum instead
        of a Hessian of D fourth-order kernel derivatives.

        Args:
            q: query configuration (n,). X: data (q_d, dq_d, ddq_d), each (D, n). A: weights (D, n).
        """
        return self._data_mass_terms(q, X, A)[0]

    def _data_mass_terms(self, q, X, A):
        """:meth:`data_mass` and the parts :meth:`data_momentum` differentiates:
        ``(M, S, Λ, h (D,), r, b, Aᵀ, a·r (D,), q̇_d)``, data features first (n, D)."""
        qd, dqd, ddqd = (a.T for a in X)
        S, lam, h, r, b = self._parts(q, qd, dqd, ddqd)
        At, h = A.T, h[0]
        ar = jnp.sum(At * r, axis=0)  # a_d · r_d
        hab = jnp.einsum("d,id,jd->ij", h, At, b)
        M = S * (0.5 * (hab + hab.T) - 0.5 * jnp.einsum("d,id,jd->ij", h * ar, dqd, dqd))
        return M, S, lam, h, r, b, At, ar, dqd

    def data_momentum(self, q, dq, X, A):
        r"""The posterior-mean momentum terms from data-side weights: ``(M, ∇_q T, Ṁ q̇)`` at one
        state, (n, n), (n,), (n,), for T = ½ q̇ᵀM(q)q̇ and M the :meth:`data_mass` sum (what a
        momentum observer needs: p = M q̇, Cᵀq̇ = ∇_q T, C q̇ = Ṁ q̇ − ∇_q T,
        :func:`lagrangian_gp.mechanics.momentum_terms`).

        With the notation of :meth:`data_mass` and :math:`Q = S\circ\dot q\dot q^\top`,
        :math:`T = \tfrac12\sum_d h_d\,(a_d^\top Q b_d - \tfrac12(a_d\cdot r_d)\,\dot q_d^\top Q\dot q_d)`.
        Since :math:`\partial h_d/\partial q = -h_d r_d`, :math:`\partial r_d/\partial q = \Lambda`
        and :math:`\partial b_d/\partial q = \dot q_d\dot q_d^\top\Lambda`,

        .. math:: \nabla_q T = \tfrac12\sum_d h_d\big[-(a_d^\top Q b_d - \tfrac12(a_d\cdot r_d)c_d)\,r_d
                  + (a_d^\top Q\dot q_d)\,\Lambda\dot q_d - \tfrac12 c_d\,\Lambda a_d\big],
                  \quad c_d = \dot q_d^\top Q\dot q_d,

        and the derivative of M along :math:`v = \dot q` is :math:`\dot M = S\circ\dot P` with
        :math:`\dot P = \tfrac12(\dot H + \dot H^\top) - \tfrac12\sum_d\dot w_d\,\dot q_d\dot q_d^\top`,
        :math:`\dot H = \sum_d a_d\big(\dot h_d b_d + h_d(\Lambda v\cdot\dot q_d)\dot q_d\big)^\top`,
        :math:`\dot h_d = -h_d(r_d\cdot v)`, :math:`\dot w_d = \dot h_d(a_d\cdot r_d) + h_d(a_d\cdot\Lambda v)`.
        O(D n²) like the mass matrix, instead of a forward-over-reverse derivative of it.
        """
        M, S, lam, h, r, b, At, ar, dqd = self._data_mass_terms(q, X, A)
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

    def mass_moment(self, q, Z):
        r"""The prior second moment of the mass matrix against a covariance ``Z``,
        :math:`\mathbb E[M Z M^\top]_{ik} = \sum_{jl}\mathrm{cov}(M_{ij}(q), M_{kl}(q))\,Z_{jl}`:
        (n, n) for ``q`` (n,), (B, n, n) for a batch (B, n). For the kernel of eq. (12),
        :math:`\mathrm{cov}(M_{ij}(q), M_{kl}(q)) = \tfrac12 S_{ij}(\delta_{ik}\delta_{jl} + \delta_{il}\delta_{jk})`
        (k_SE(q, q) = 1): the moment is :math:`\tfrac12[\mathrm{diag}(S\,\mathrm{diag}Z) + S\circ Z^\top]`,
        the same at every q."""
        n = self.cfg.n_dof
        S = self.scale()
        m = 0.5 * (jnp.diag(S @ jnp.diagonal(Z)) + S * Z.T)
        return jnp.broadcast_to(m, q.shape[:-1] + (n, n))

    def _pair_terms(self, xa, xb, a=None):
        """The terms :meth:`torque_block` and :meth:`torque_weighted` share, features first
        against a batch ``xb`` (each (B, n)): ``u, v, S, Λ, h, r, b, w', β``, the products of S
        with b∘w' + β∘u, v∘w', v∘u, b∘u (and with w'∘a, u∘a for data-side weights ``a`` (n, B))
        from one GEMM, c = (v∘u)·S(v∘u) and π = u∘S(b∘u) − ½ c r."""
        u, w = xa[1][:, None], xa[2][:, None]  # (n, 1) against the data
        qd, v, ddqd = (x.T for x in xb)  # features first: (n, B)
        S, lam, h, r, b = self._parts(xa[0], qd, v, ddqd)
        w1 = w - jnp.sum(r * u, axis=0, keepdims=True) * u
        beta = jnp.sum(lam * u * v, axis=0, keepdims=True) * v
        cols = [b * w1 + beta * u, v * w1, v * u, b * u] + ([] if a is None else [w1 * a, u * a])
        P = jnp.split(S @ jnp.concatenate(cols, axis=1), len(cols), axis=1)
        c = jnp.sum(v * u * P[2], axis=0, keepdims=True)
        pi = u * P[3] - 0.5 * c * r
        return u, v, S, lam, h, r, b, w1, beta, P, c, pi

    def torque_block(self, xa, xb):
        r"""cov(𝓛_{x_a} T, 𝓛_{x_b} T) for a batch ``xb`` (each (B, n)): (B, n, n).

        Column k is the query-side operator applied to :math:`\tfrac12\dot q^\top M_k(q)\dot q`
        (:meth:`data_mass` with :math:`a = e_k`): :math:`M_k\ddot q + \dot M_k\dot q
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
        u, v, S, lam, h, r, b, w1, beta, (P0, P1, s, P3), c, pi = self._pair_terms(xa, xb)
        # out[i, k, B]
        outer = 0.5 * (
            -(v * P1)[:, None] * r[None]
            - (v * s)[:, None] * (lam * u)[None]
            + r[:, None] * pi[None]
            - (lam * v)[:, None] * (u * s)[None]
        )
        had = 0.5 * S[:, :, None] * (b[:, None] * w1[None] + beta[:, None] * u[None])
        dvec = 0.5 * P0 + 0.25 * c * lam
        eye = jnp.eye(self.cfg.n_dof, dtype=h.dtype)[:, :, None]
        out = h[None] * (eye * dvec[None] + had + outer)
        return jnp.moveaxis(out, 2, 0)  # (B, n, n)

    def torque_weighted(self, xa, Xb, A):
        r""":math:`\sum_d \mathrm{cov}(\mathcal L_{x_a}T, \mathcal L_{x_d}T)\,a_d`, (n,): the
        kinetic part of a posterior-mean torque (:math:`a = \alpha`, eq. 13), contracting the
        closed form of :meth:`torque_block` over the data-side joint before any (n, n) product is
        made: O(D n²) in two matrix products with S and O(D n) otherwise. ``Xb`` each (D, n),
        ``A`` (D, n)."""
        a = A.T
        u, v, S, lam, h, r, b, w1, beta, (P0, P1, s, P3, Sw, Su), c, pi = self._pair_terms(xa, Xb, a)
        dot = lambda x, y: jnp.sum(x * y, axis=0, keepdims=True)  # noqa: E731
        dvec = 0.5 * P0 + 0.25 * c * lam
        had = 0.5 * (b * Sw + beta * Su)
        outer = 0.5 * (-(v * P1) * dot(r, a) - (v * s) * dot(lam * u, a) + r * dot(pi, a) - (lam * v) * dot(u * s, a))
        return jnp.sum(h * (dvec * a + had + outer), axis=1)

    def energy_cross(self, xa, Zq, Zdq):
        r"""cov(𝓛_{x_a} T, T(q_z, dq_z)) for M kinetic-energy points, (n, M): the sparse L-GP's
        kinetic inducing block. As a function of the query,
        :math:`k_T = \tfrac12\dot q^\top M_z(q)\dot q` with :math:`M_z = \tfrac12 h\,S\circ(v v^\top)`,
        v = dq_z; with :math:`\nabla_q h = -h r`, :math:`r = \Lambda(q - q_z)`, the operator gives
        :math:`M_z(\ddot q - (r\cdot\dot q)\dot q) + \tfrac12 r\,(\dot q^\top M_z\dot q)`."""
        u, w = xa[1][:, None], xa[2][:, None]
        qz, v = Zq.T, Zdq.T  # features first (n, M)
        S, _, h, r, _ = self._parts(xa[0], qz, v, jnp.zeros_like(v))
        w1 = w - jnp.sum(r * u, axis=0, keepdims=True) * u
        Sw, Su = jnp.split(S @ jnp.concatenate([v * w1, v * u], axis=1), 2, axis=1)  # (S∘vvᵀ)y = v∘S(v∘y)
        quad = jnp.sum(u * v * Su, axis=0, keepdims=True)  # uᵀ(S∘vvᵀ)u
        return 0.5 * h * (v * Sw + 0.5 * r * quad)
