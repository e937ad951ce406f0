# SPDX-License-Identifier: MIT
r"""The static structure of an L-GP prior (:class:`KernelConfig`) and its hyperparameters.

Hyperparameters are a flat ``dict[str, Array]`` of *constrained* (physical) values; each block's
shape, initial value, box bounds and unconstrained parametrisation is a :class:`ParamSpec`
(``docs/theory.md``, "Hyperparameters").
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["KernelConfig", "ParamSpec", "param_specs", "tril_from_vector", "scale_from_vector"]


@dataclasses.dataclass(frozen=True)
class KernelConfig:
    """Which latent GPs make up the L-GP prior (static structure, not hyperparameters).

    Attributes:
        n_dof: number of joints N.
        kinetic_ard: one SE length scale per joint in Θ(q, q') instead of one shared.
        gravity: include the gravitational-potential GP G(q).
        gravity_constraints: condition on the noise-free virtual observations G(0) = 0 and
            ∇G(0) = 0 (``docs/theory.md``, "Potential"). They pin the arbitrary constant of the potential and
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
            their closed forms (default) instead of autodiff. Same numbers (tested against
            autodiff, which defines them); autodiff alone is slower (``docs/benchmarks.md``).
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
    bounds follow the authors' two-link set-up (Evangelisti & Hirche's published two-link
    example), widened for heavier arms.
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


def scale_from_vector(v, n: int):
    """S = L Lᵀ, (n, n), with L :func:`tril_from_vector` of ``v``: a kernel's positive
    semi-definite scale matrix from its Cholesky block."""
    L = tril_from_vector(v, n)
    return L @ L.T


