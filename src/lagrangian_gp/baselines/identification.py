# SPDX-License-Identifier: MIT
r"""Parametric identification baselines on the inverse-dynamics regressor (pinocchio).

The torque model is linear in the parameters,

.. math:: \tau = Y(q,\dot q,\ddot q)\,\pi + \mathrm{diag}(\dot q)\,f_v
          + \mathrm{diag}\big(\tfrac{2}{\pi}\arctan(d_s\dot q)\big)\,f_c + o,

with the per-link inertial parameters π_i = (m, h_x, h_y, h_z, I_xx, I_xy, I_yy, I_xz, I_yz,
I_zz) in pinocchio's order (h = m c; I about the joint-frame origin), viscous and Coulomb
friction f_v, f_c (the smooth Coulomb law of :class:`~lagrangian_gp.robots.RigidBodyChain`) and
a constant torque offset o (the torque sensor's).

* :func:`least_squares`: unconstrained LS on the base parameters (QR with column pivoting gives
  the identifiable combinations; the other inertial columns are set to zero). Predicts torque,
  but its π is in general not a physical rigid body.
* :func:`physically_consistent_least_squares` (Wensing, Kim, Slotine, RA-L 2017): the full π with
  the pseudo-inertia LMIs :math:`J(\pi_i) = [[\tfrac12\mathrm{tr}(I)1 - I, h], [h^\top, m]] \succeq
  \varepsilon 1` per link and f_v, f_c ≥ 0, plus a small pull λ‖π − π_prior‖² toward the prior
  (the full π is not identifiable). Solved with cvxpy + Clarabel on the QR-reduced problem
  (‖Aθ − τ‖² = ‖Rθ − Qᵀτ‖² + const, so the cone program has 13n rows, not n·S); every LMI is
  checked numerically after the solve (:func:`lmi_least_squares`, shared with
  :mod:`lagrangian_gp.payload`). The result converts to a jittable
  :class:`~lagrangian_gp.robots.RigidBodyChain` (:meth:`IdentifiedModel.to_chain`), the L-GP's
  prior mean.
"""

from __future__ import annotations

import equinox as eqx
import numpy as np

from .._checks import as_state_array
from ..data.rules import HELD_OUT_BLOCKS, HELD_OUT_OF, selection_blocks, time_blocks
from ..errors import ModelFileError
from ..protocol import AbstractTorqueModel, Gaussian
from ..records import ModelRecord
from ..robots.pinocchio_robot import PinocchioRobot, base_parameter_columns, check_serial_revolute
from ..robots.presliding import PRESLIDING_LIMITS, PreslidingFriction
from ..robots.rigid_body import ParametricChain, RigidBodyChain, chain_from_pinocchio, with_load_friction

__all__ = [
    "IdentifiedModel",
    "least_squares",
    "physically_consistent_least_squares",
    "lmi_least_squares",
    "pseudo_inertia",
    "pseudo_inertia_expression",
    "stacked_regressor",
    "ripple_periods",
    "COULOMB_SHARPNESS",
    "PARAMETER_NAMES",
    "base_parameter_table",
    "load_friction_columns",
    "load_friction_check",
    "LOAD_FRICTION_MAX",
    "presliding_columns",
    "presliding_check",
    "held_out_rms",
    "delay_confirmation",
]

COULOMB_SHARPNESS = 100.0
"""k [s/rad] of the identified models' smooth Coulomb friction f_c·(2/π)·atan(k q̇)."""
_SHARPNESS = COULOMB_SHARPNESS


def pseudo_inertia(pi_i):
    """4×4 pseudo-inertia J(π_i) of one link (NumPy)."""
    m, hx, hy, hz, ixx, ixy, iyy, ixz, iyz, izz = np.asarray(pi_i, dtype=np.float64)
    I = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    J = np.zeros((4, 4))
    J[:3, :3] = 0.5 * np.trace(I) * np.eye(3) - I
    J[:3, 3] = J[3, :3] = (hx, hy, hz)
    J[3, 3] = m
    return J


def _check_data(q, dq, ddq, tau):
    arrs = [np.asarray(a, dtype=np.float64) for a in (q, dq, ddq, tau)]
    shapes = [a.shape for a in arrs]
    if any(a.ndim != 2 for a in arrs) or len(set(shapes)) != 1:
        raise ValueError(f"q, dq, ddq, tau must all have the same shape (S, n), got {shapes}")
    for name, a in zip(("q", "dq", "ddq", "tau"), arrs):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name} contains NaN or inf: clean the log before identification")
    return arrs


def stacked_regressor(robot, q, dq, ddq, *, friction: bool = True, offset: bool = True):
    """A = [Y | diag(q̇) | diag(smooth sign q̇) | I] stacked over samples, (S·n, 10n + 3n)."""
    robot_check(robot)
    q, dq, ddq = (np.atleast_2d(np.asarray(a, dtype=np.float64)) for a in (q, dq, ddq))
    S, n = q.shape
    Y = robot.regressor(q, dq, ddq)
    if Y.ndim == 2:
        Y = Y[None]
    blocks = [Y]
    eye = np.arange(n)
    if friction:
        F = np.zeros((S, n, 2 * n))
        F[:, eye, eye] = dq
        F[:, eye, n + eye] = (2 / np.pi) * np.arctan(_SHARPNESS * dq)
        blocks.append(F)
    if offset:
        blocks.append(np.broadcast_to(np.eye(n), (S, n, n)))
    return np.concatenate(blocks, axis=2).reshape(S * n, -1)


def robot_check(robot):
    """Raise a clear error unless ``robot`` is a PinocchioRobot of a serial revolute chain."""
    if not isinstance(robot, PinocchioRobot):
        raise TypeError(f"identification needs a PinocchioRobot (kinematics + regressor), got {type(robot).__name__}")
    check_serial_revolute(robot.model)


class IdentifiedModel(AbstractTorqueModel):
    """An identified parametric torque model (NumPy predictions; see :meth:`to_chain`).

    A parametric model has no predictive covariance: ``torque(...).cov`` is zero
    (``has_covariance`` is False).

    Attributes:
        robot: the :class:`~lagrangian_gp.robots.PinocchioRobot` giving kinematics and regressor.
        pi: (10n,) inertial parameters, pinocchio order; non-identifiable columns are zero for
            ``method="ls"``.
        viscous, coulomb, offset: (n,) friction and torque offset.
        method: ``"ls"`` or ``"pc-ls"``.
        n_base: number of identifiable inertial (base) parameters, rank of Y.
        lmi_min_eig: (n,) smallest eigenvalue of each link's J(π_i) (physically consistent iff > 0).
        rms_fit: RMS torque residual on the identification data [Nm].
        urdf: the URDF text of the kinematics (kept so that saved files are self-contained).
        load_friction: (n,) μ of the Coulomb friction that grows by μ|τ| with the joint torque
            (:func:`~lagrangian_gp.robots.rigid_body.with_load_friction`), or None (none).
        presliding: the pre-sliding friction F h with its history state
            (:class:`~lagrangian_gp.robots.presliding.PreslidingFriction`), or None (none).
            :meth:`torque_mean` adds it at the states ``history`` it is given (a log's
            :func:`~lagrangian_gp.robots.presliding.presliding_state`).
    """

    robot: object = eqx.field(static=True)
    pi: np.ndarray
    viscous: np.ndarray
    coulomb: np.ndarray
    offset: np.ndarray
    method: str = eqx.field(static=True)
    n_base: int = eqx.field(static=True)
    lmi_min_eig: np.ndarray
    rms_fit: float
    urdf: str | None = eqx.field(static=True, default=None)
    load_friction: np.ndarray | None = None
    presliding: PreslidingFriction | None = None

    has_covariance = False

    @property
    def kind(self) -> str:
        return "ls" if self.method == "ls" else "pcls"

    @property
    def n_dof(self) -> int:
        return len(self.viscous)

    def theta(self):
        return np.concatenate([self.pi, self.viscous, self.coulomb, self.offset])

    def torque_mean(self, q, dq, ddq, history=None):
        """Predicted torque [Nm]: (n,) for one sample, (S, n) for a batch. ``history``: the
        pre-sliding states h of the samples (same shape as q), for a model with the pre-sliding
        term (without them the term is left out: one state does not know its history)."""
        arrs = [as_state_array(f"torque: {nm}", a, self.n_dof) for nm, a in zip(("q", "dq", "ddq"), (q, dq, ddq))]
        if len({a.shape for a in arrs}) != 1:
            raise ValueError(f"torque: q, dq, ddq must have equal shapes, got {[a.shape for a in arrs]}.")
        single = arrs[0].ndim == 1
        q2, dq2, ddq2 = (np.atleast_2d(a) for a in arrs)
        A = stacked_regressor(self.robot, q2, dq2, ddq2)
        out = (A @ self.theta()).reshape(q2.shape)
        if self.presliding is not None and history is not None:
            out = out + np.asarray(self.presliding.torque(np.asarray(history, dtype=np.float64).reshape(q2.shape)))
        if self.load_friction is not None:
            out = np.asarray(with_load_friction(out, dq2, np.asarray(self.load_friction), _SHARPNESS))
        return out[0] if single else out

    def torque(self, q, dq, ddq) -> Gaussian:
        """Predicted torque as a :class:`~lagrangian_gp.Gaussian` with zero covariance."""
        mean = self.torque_mean(q, dq, ddq)
        return Gaussian(mean, np.zeros(mean.shape + (mean.shape[-1],)))

    def observer_model(self):
        return self.to_robot()

    @property
    def physically_consistent(self) -> bool:
        return bool(np.all(self.lmi_min_eig > 0))

    def to_robot(self):
        """The model as a jittable :class:`~lagrangian_gp.robots.ParametricChain` (energies linear
        in π): works for any π, so an unconstrained LS model also gives M, C, g for an
        observer; its M(q) is positive definite only if π is physically consistent."""
        kin = chain_from_pinocchio(self.robot.model)
        return ParametricChain(
            rotation=kin.rotation, translation=kin.translation, axis=kin.axis, pi=self.pi.reshape(self.n_dof, 10),
            gravity_vector=kin.gravity_vector, viscous=self.viscous, coulomb=self.coulomb,
            coulomb_sharpness=_SHARPNESS, torque_offset=self.offset, load_friction=self.load_friction, presliding=self.presliding,
        )

    def to_chain(self):
        """The model as a jittable :class:`RigidBodyChain` (same kinematics, friction law and
        offset). Needs a physically consistent π (m > 0, I_c ⪰ 0)."""
        if not self.physically_consistent:
            raise ValueError(
                f"{self.method} parameters are not physically consistent (smallest pseudo-inertia "
                f"eigenvalues {np.round(self.lmi_min_eig, 6).tolist()}): use physically_consistent_least_squares"
            )
        kin = chain_from_pinocchio(self.robot.model)
        n = self.n_dof
        P = self.pi.reshape(n, 10)
        mass = P[:, 0]
        com = P[:, 1:4] / mass[:, None]
        inertia = np.empty((n, 3, 3))
        for i in range(n):
            _, _, _, _, ixx, ixy, iyy, ixz, iyz, izz = P[i]
            I_o = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
            c = com[i]
            inertia[i] = I_o - mass[i] * (np.dot(c, c) * np.eye(3) - np.outer(c, c))  # parallel axis
        return RigidBodyChain(
            rotation=kin.rotation, translation=kin.translation, axis=kin.axis, mass=mass, com=com,
            inertia=inertia, gravity_vector=kin.gravity_vector, viscous=self.viscous, coulomb=self.coulomb,
            coulomb_sharpness=_SHARPNESS, torque_offset=self.offset, load_friction=self.load_friction, presliding=self.presliding,
        )

    def summary(self) -> dict:
        return {
            "method": self.method,
            "n_base_inertial": self.n_base,
            "n_parameters": int(len(self.theta())),
            "physically_consistent": self.physically_consistent,
            "lmi_min_eig_min": float(np.min(self.lmi_min_eig)),
            "rms_fit_Nm": self.rms_fit,
            "viscous": self.viscous.tolist(),
            "coulomb": self.coulomb.tolist(),
            "offset": self.offset.tolist(),
            "load_friction": None if self.load_friction is None else np.asarray(self.load_friction).tolist(),
            "presliding": None if self.presliding is None else self.presliding.to_dict(),
        }

    def to_record(self) -> ModelRecord:
        if not self.urdf:
            raise ValueError("this identified model has no URDF text (IdentifiedModel.urdf); identify it from a URDF to save it.")
        header = {"method": self.method, "n_base": int(self.n_base), "rms_fit": float(self.rms_fit), "urdf": self.urdf}
        arrays = {k: np.asarray(getattr(self, k)) for k in ("pi", "viscous", "coulomb", "offset", "lmi_min_eig")}
        if self.load_friction is not None:  # only then: files without it stay as they were
            arrays["load_friction"] = np.asarray(self.load_friction)
        if self.presliding is not None:
            arrays["presliding_force"], arrays["presliding_limit"] = np.asarray(self.presliding.force), np.asarray(self.presliding.limit)
        return ModelRecord(kind="IdentifiedModel", header=header, arrays=arrays)

    @classmethod
    def from_record(cls, record: ModelRecord) -> "IdentifiedModel":
        """Rebuild from a record; the robot comes from the URDF *text* the file embeds (a path
        named in a file is never opened)."""
        urdf = record.field("urdf", str)
        method = record.field("method", str)
        if method not in ("ls", "pc-ls"):
            raise ModelFileError(f"{record.source}: unknown identification method {method!r}; expected 'ls' or 'pc-ls'.")
        try:
            robot = PinocchioRobot.from_urdf_string(urdf)
        except (ValueError, RuntimeError) as exc:
            raise ModelFileError(f"{record.source}: the embedded URDF cannot be parsed ({' '.join(str(exc).split())[:200]}).") from None
        n = robot.n_dof
        return cls(
            robot=robot, pi=record.array("pi", shape=(10 * n,)), viscous=record.array("viscous", shape=(n,)),
            coulomb=record.array("coulomb", shape=(n,)), offset=record.array("offset", shape=(n,)), method=method,
            n_base=int(record.field("n_base", int)), lmi_min_eig=record.array("lmi_min_eig", shape=(n,)),
            rms_fit=float(record.field("rms_fit", (int, float))), urdf=urdf,
            load_friction=record.array("load_friction", shape=(n,)) if "load_friction" in record.arrays else None,
            presliding=_recorded_presliding(record, n),
        )


def _recorded_presliding(record: ModelRecord, n: int):
    """The pre-sliding term of a model file (None in files without it)."""
    if "presliding_force" not in record.arrays:
        return None
    try:
        return PreslidingFriction(record.array("presliding_force", shape=(n,)), record.array("presliding_limit", shape=(n,)))
    except ValueError as exc:
        raise ModelFileError(f"{record.source}: {exc}") from None


def _prepare(robot, q, dq, ddq, tau, tol):
    q, dq, ddq, tau = _check_data(q, dq, ddq, tau)
    A = stacked_regressor(robot, q, dq, ddq)
    S, n = q.shape
    p_in = 10 * n
    if A.shape[0] < A.shape[1]:
        raise ValueError(
            f"too few samples: {S} samples x {n} joints give {A.shape[0]} equations for {A.shape[1]} "
            f"parameters; use at least {int(np.ceil(A.shape[1] / n))} samples (far more in practice)"
        )
    base = base_parameter_columns(A[:, :p_in], tol)
    n_base = int(len(base))
    extra = np.arange(p_in, A.shape[1])
    Ab = A[:, np.concatenate([base, extra])]
    Abn = Ab / np.maximum(np.linalg.norm(Ab, axis=0), 1e-300)
    sv = np.linalg.svd(Abn, compute_uv=False)
    if sv[-1] < tol * sv[0]:
        # which friction/offset columns are the culprits: joints that hardly move
        still = [j + 1 for j in range(n) if np.ptp(dq[:, j]) < 1e-6]
        raise ValueError(
            "the regressor is rank-deficient on this data (condition number "
            f"{sv[0] / max(sv[-1], 1e-300):.3g}): the trajectory does not excite all base, friction "
            f"and offset parameters{'; joints not moving: ' + str(still) if still else ''}. "
            "Use a richer excitation (e.g. design_excitation) or fewer friction terms."
        )
    return A, tau.reshape(-1), base, n_base, p_in, n


def least_squares(robot, q, dq, ddq, tau, *, tol: float = 1e-8) -> IdentifiedModel:
    """Unconstrained least squares on the base parameters plus friction and offset.

    Raises:
        ValueError: too few samples, a rank-deficient regressor, non-finite data, or a model
            that is not a serial chain of revolute joints.
    """
    A, b, base, n_base, p_in, n = _prepare(robot, q, dq, ddq, tau, tol)
    cols = np.concatenate([base, np.arange(p_in, A.shape[1])])
    sol, *_ = np.linalg.lstsq(A[:, cols], b, rcond=None)
    theta = np.zeros(A.shape[1])
    theta[cols] = sol
    pi = theta[:p_in]
    return IdentifiedModel(
        robot=robot, pi=pi, viscous=theta[p_in : p_in + n], coulomb=theta[p_in + n : p_in + 2 * n],
        offset=theta[p_in + 2 * n :], method="ls", n_base=n_base,
        lmi_min_eig=np.array([np.linalg.eigvalsh(pseudo_inertia(pi[10 * i : 10 * i + 10])).min() for i in range(n)]),
        rms_fit=float(np.sqrt(np.mean((A @ theta - b) ** 2))), urdf=getattr(robot, "urdf", None),
    )


def pseudo_inertia_expression(pi_i):
    """The 4×4 pseudo-inertia J(π_i) of a cvxpy affine 10-vector π_i (pinocchio order), as a
    symmetric cvxpy expression: [[½tr(I)1 − I, h], [hᵀ, m]] (:func:`pseudo_inertia` in NumPy)."""
    import cvxpy as cp

    m, hx, hy, hz, ixx, ixy, iyy, ixz, iyz, izz = (pi_i[k] for k in range(10))
    tr = 0.5 * (ixx + iyy + izz)
    J = cp.bmat(
        [
            [tr - ixx, -ixy, -ixz, hx],
            [-ixy, tr - iyy, -iyz, hy],
            [-ixz, -iyz, tr - izz, hz],
            [hx, hy, hz, m],
        ]
    )
    return 0.5 * (J + J.T)


def lmi_least_squares(A, b, bodies, *, eps: float = 1e-6, nonneg=(), prior=None, regularization: float = 0.0,
                      label: str = "physically consistent LS", upper=()):
    """Least squares under pseudo-inertia LMIs: the solver behind PC-LS and payload identification.

    Minimises ‖Aθ − b‖² + λ‖θ[:len(prior)] − prior‖² subject to J(θ[10i : 10i + 10]) ⪰ εI for
    every body start ``i`` in ``bodies`` (:func:`pseudo_inertia`) and θ[``nonneg``] ≥ 0. The
    cone program is solved on the QR-reduced problem (‖Aθ − b‖² = ‖Rθ − Qᵀb‖² + const, so it has
    as many rows as θ has entries), scaled by 1/‖R‖₂, with cvxpy + Clarabel; every LMI is
    re-checked numerically after the solve and the ``nonneg`` entries are clipped at 0 (solver
    round-off).

    Args:
        A: (rows, p) design matrix; b: (rows,) targets.
        bodies: start indices of the 10-parameter blocks that must be physically consistent.
        eps: margin ε of the LMIs (in the units of J).
        nonneg: indices of θ constrained to be non-negative.
        prior, regularization: the pull λ‖θ[:len(prior)] − prior‖² (none when ``prior`` is None).
        label: the problem's name in error messages.
        upper: ``(indices, bound)`` pairs: θ[indices] ≤ bound.

    Returns:
        ``(theta (p,), lmi_min_eig (len(bodies),), rss)``: the solution, the smallest eigenvalue
        of each J and the residual sum of squares ‖Aθ − b‖².

    Raises:
        RuntimeError: if the solver fails or returns a solution that violates an LMI by more
            than 1e-7.
    """
    import cvxpy as cp

    A = np.asarray(A, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    Q, R = np.linalg.qr(A)
    z = Q.T @ b
    rss0 = max(float(b @ b - z @ z), 0.0)  # residual outside range(A)
    s = 1.0 / max(np.linalg.norm(R, 2), 1e-300)  # scale rows so the cone program is well conditioned
    theta = cp.Variable(A.shape[1])
    nonneg = np.asarray(nonneg, dtype=int)
    cons = [theta[nonneg] >= 0] if nonneg.size else []
    cons += [pseudo_inertia_expression(theta[i : i + 10]) >> eps * np.eye(4) for i in bodies]
    cons += [theta[np.asarray(idx, dtype=int)] <= bound for idx, bound in upper]
    obj = cp.sum_squares(s * (R @ theta - z))
    if prior is not None:
        prior = np.asarray(prior, dtype=np.float64)
        obj = obj + regularization * s**2 * cp.sum_squares(theta[: len(prior)] - prior)
    prob = cp.Problem(cp.Minimize(obj), cons)
    try:
        prob.solve(solver=cp.CLARABEL)
    except cp.SolverError as exc:  # pragma: no cover - solver failure
        raise RuntimeError(f"Clarabel failed on the {label} problem: {exc}") from exc
    if prob.status not in ("optimal", "optimal_inaccurate") or theta.value is None:
        raise RuntimeError(f"{label}: solver status {prob.status!r}")
    th = np.asarray(theta.value, dtype=np.float64).copy()
    lmi = np.array([np.linalg.eigvalsh(pseudo_inertia(th[i : i + 10])).min() for i in bodies])
    if np.any(lmi < eps - 1e-7):
        raise RuntimeError(f"{label} violates an LMI after the solve: min eigenvalues {lmi}")
    if nonneg.size:
        th[nonneg] = np.maximum(th[nonneg], 0.0)
    for idx, bound in upper:
        th[np.asarray(idx, dtype=int)] = np.minimum(th[np.asarray(idx, dtype=int)], bound)
    return th, lmi, float(np.sum((R @ th - z) ** 2) + rss0)


LOAD_FRICTION_MAX = 0.5
"""The largest load-friction share μ PC-LS may identify (the closed form needs μ < 1)."""


def load_friction_columns(dq, tau):
    """The regressor block of the load-dependent Coulomb friction μ|τ|σ(q̇): diag(|τ_j| σ(q̇_j))
    per sample, stacked, (S·n, n), with the measured torque τ (σ the smooth sign)."""
    dq, tau = (np.atleast_2d(np.asarray(a, dtype=np.float64)) for a in (dq, tau))
    S, n = dq.shape
    L = np.zeros((S, n, n))
    L[:, np.arange(n), np.arange(n)] = np.abs(tau) * (2 / np.pi) * np.arctan(_SHARPNESS * dq)
    return L.reshape(S * n, n)


def presliding_columns(history):
    """The regressor block of the pre-sliding friction F h: diag(h_j) per sample, stacked,
    (S·n, n), with the samples' pre-sliding states h (S, n)."""
    h = np.atleast_2d(np.asarray(history, dtype=np.float64))
    S, n = h.shape
    L = np.zeros((S, n, n))
    L[:, np.arange(n), np.arange(n)] = h
    return L.reshape(S * n, n)


def physically_consistent_least_squares(
    robot, q, dq, ddq, tau, *, prior_pi=None, regularization: float = 1e-2, eps: float = 1e-6, tol: float = 1e-8,
    load_friction: bool = False, presliding_limit=None, history=None,
) -> IdentifiedModel:
    """Least squares with the pseudo-inertia LMIs J(π_i) ⪰ εI and f_v, f_c ≥ 0 (cvxpy + Clarabel,
    :func:`lmi_least_squares`).

    Args:
        robot: :class:`~lagrangian_gp.robots.PinocchioRobot` giving kinematics and regressor.
        prior_pi: (10n,) parameters the non-identifiable directions are pulled toward (default:
            ``robot.dynamic_parameters()``, e.g. the vendor model).
        regularization: λ of λ‖π − π_prior‖² [Nm² per parameter unit²].
        eps: margin ε of the LMIs.
        load_friction: also identify a Coulomb friction that grows with the joint torque,
            μ_j|τ_j|σ(q̇_j) with 0 ≤ μ_j ≤ LOAD_FRICTION_MAX (harmonic drives; its column uses the
            measured τ, :func:`load_friction_columns`); the model then predicts τ in closed form
            (:func:`~lagrangian_gp.robots.rigid_body.with_load_friction`).
        presliding_limit, history: also identify a pre-sliding friction F_j h_j with F_j ≥ 0
            (:class:`~lagrangian_gp.robots.presliding.PreslidingFriction`): z_max per joint (or
            one value) [rad], and the samples' states h (S, n), computed from the logs' positions
            with that z_max (:func:`~lagrangian_gp.robots.presliding.presliding_state`).

    Raises:
        ValueError: as :func:`least_squares`, or ``history`` without ``presliding_limit`` (or of
            another shape than q); RuntimeError if the solver fails or returns a solution that
            violates an LMI by more than 1e-7.
    """
    A, b, _, n_base, p_in, n = _prepare(robot, q, dq, ddq, tau, tol)
    if (presliding_limit is None) != (history is None):
        raise ValueError("the pre-sliding term needs both presliding_limit (z_max) and history (the samples' states h)")
    if history is not None and np.shape(history) != np.shape(q):
        raise ValueError(f"history must have the shape of q {np.shape(q)} (one state per sample and joint), got {np.shape(history)}")
    prior = robot.dynamic_parameters() if prior_pi is None else np.asarray(prior_pi, dtype=np.float64)
    if prior.shape != (p_in,):
        raise ValueError(f"prior_pi must have shape ({p_in},), got {prior.shape}")
    p = A.shape[1]
    nonneg = np.arange(p_in, p_in + 2 * n)
    upper = ()
    if load_friction:
        A = np.concatenate([A, load_friction_columns(dq, tau)], axis=1)
        nonneg, upper = np.concatenate([nonneg, np.arange(p, p + n)]), ((np.arange(p, p + n), LOAD_FRICTION_MAX),)
    k = A.shape[1]
    if history is not None:
        A = np.concatenate([A, presliding_columns(history)], axis=1)
        nonneg = np.concatenate([nonneg, np.arange(k, k + n)])
    th, lmi, rss = lmi_least_squares(A, b, range(0, p_in, 10), eps=eps, nonneg=nonneg, prior=prior, regularization=regularization,
                                     upper=upper)
    pi_v = th[:p_in]
    return IdentifiedModel(
        robot=robot, pi=pi_v, viscous=th[p_in : p_in + n], coulomb=th[p_in + n : p_in + 2 * n],
        offset=th[p_in + 2 * n : p_in + 3 * n], method="pc-ls", n_base=n_base, lmi_min_eig=lmi,
        rms_fit=float(np.sqrt(rss / len(b))), urdf=getattr(robot, "urdf", None),
        load_friction=th[p:k] if load_friction else None,
        presliding=None if history is None else PreslidingFriction(th[k:], presliding_limit),
    )


def load_friction_check(robot, q, dq, ddq, tau, *, blocks: int = HELD_OUT_OF, held=HELD_OUT_BLOCKS) -> dict:
    """Whether PC-LS should carry the load-dependent Coulomb friction μ|τ|σ(q̇): both models
    identified outside blocks ``held`` (0-based; default 2 and 4) of ``blocks`` contiguous time
    blocks of the samples and compared on those blocks; kept when it lowers the torque RMS on
    *each* held-out block by more than the relative sampling error of an RMS over that block's
    N torque values, 1/√(2N) (a gain the noise alone could give is not one). Returns ``{kept,
    mu (of the fit outside the blocks), held_out_rms_Nm: {without, with} (per block),
    needed_gain (per block), rule}``."""
    q, dq, ddq, tau = _check_data(q, dq, ddq, tau)
    spans = time_blocks(len(q), blocks, held)
    out = ~selection_blocks(len(q), blocks, held)
    fit = [physically_consistent_least_squares(robot, q[out], dq[out], ddq[out], tau[out], load_friction=lf) for lf in (False, True)]
    rms = {name: [float(np.sqrt(np.mean((m.torque_mean(q[a:b], dq[a:b], ddq[a:b]) - tau[a:b]) ** 2))) for a, b in spans]
           for name, m in zip(("without", "with"), fit)}
    need = [1.0 / np.sqrt(2.0 * (b - a) * q.shape[1]) for a, b in spans]
    mu = np.asarray(fit[1].load_friction)
    kept = bool(np.any(mu > 0) and all(w < o * (1 - g) for w, o, g in zip(rms["with"], rms["without"], need)))
    where = ", ".join(str(k + 1) for k in held)
    return {"kept": kept, "mu": mu.tolist(), "held_out_rms_Nm": rms, "needed_gain": need,
            "rule": f"PC-LS with and without mu|tau|sign(dq), fitted outside blocks {where} of {blocks}; kept if lower on each "
                    "by more than 1/sqrt(2N)"}


def held_out_rms(robot, q, dq, ddq, *taus, blocks: int = HELD_OUT_OF, held=HELD_OUT_BLOCKS, load_friction: bool = False,
                 presliding_limit=None, history=None) -> tuple:
    """For each torque of ``taus`` (each (S, n), paired with the same states): PC-LS (with the
    load-dependent and the pre-sliding friction as given) fitted outside blocks ``held`` of
    ``blocks`` contiguous time blocks, and its torque RMS on each held-out block (a list per
    torque). What the torque-delay rule confirms a lag with."""
    spans = time_blocks(len(q), blocks, held)
    out = ~selection_blocks(len(q), blocks, held)
    h = None if history is None else np.asarray(history, dtype=np.float64)
    res = []
    for y in taus:
        m = physically_consistent_least_squares(robot, q[out], dq[out], ddq[out], y[out], load_friction=load_friction,
                                                presliding_limit=presliding_limit, history=None if h is None else h[out])
        res.append([float(np.sqrt(np.mean((m.torque_mean(q[a:b], dq[a:b], ddq[a:b], None if h is None else h[a:b]) - y[a:b]) ** 2)))
                    for a, b in spans])
    return tuple(res)


def delay_confirmation(robot, q, dq, ddq, tau_0, tau_lag, states=None) -> tuple:
    """The held-out RMS ``(with the lag, without, terms)`` of PC-LS with the friction terms its
    rules keep at no delay (:func:`load_friction_check`, and :func:`presliding_check` when
    ``states``, z_max -> the samples' pre-sliding states, is given): the confirmation of a
    torque delay by the model that will be used, so that a shift does not pass for a delay
    where it only stands in for hysteretic friction. ``terms``: what the model carried."""
    lf = load_friction_check(robot, q, dq, ddq, tau_0)["kept"]
    z = None
    if states is not None:
        pre = presliding_check(robot, q, dq, ddq, tau_0, states, load_friction=lf)
        z = pre["limit_rad"] if pre["kept"] else None
    with_, without = held_out_rms(robot, q, dq, ddq, tau_lag, tau_0, load_friction=lf, presliding_limit=z,
                                  history=None if z is None else states(z))
    return with_, without, {"load_friction": lf, "presliding_limit_rad": z}


def presliding_check(robot, q, dq, ddq, tau, states, *, load_friction: bool = False, limits=PRESLIDING_LIMITS,
                     blocks: int = HELD_OUT_OF, held=HELD_OUT_BLOCKS) -> dict:
    """Whether PC-LS should carry the pre-sliding friction F h, and with which z_max: PC-LS
    without it and with it for each candidate z_max of ``limits``, all identified outside blocks
    ``held`` of ``blocks`` contiguous time blocks of the samples; the candidate with the lowest
    mean held-out RMS is kept when it lowers the RMS on *each* held-out block by more than
    1/√(2N) (the rule of :func:`load_friction_check`). ``states(z_max)``: the samples' states h
    (S, n) for a z_max (computed from the logs' positions). ``load_friction``: both with the
    load-dependent friction (when its own rule kept it). Returns ``{kept, limit_rad, force_Nm
    (of the fit outside the blocks), held_out_rms_Nm: {without, with: {z_max: per block}},
    needed_gain, rule}``."""
    q, dq, ddq, tau = _check_data(q, dq, ddq, tau)
    spans = time_blocks(len(q), blocks, held)
    out = ~selection_blocks(len(q), blocks, held)
    need = [1.0 / np.sqrt(2.0 * (b - a) * q.shape[1]) for a, b in spans]

    def held_rms(model, h):
        return [float(np.sqrt(np.mean((model.torque_mean(q[a:b], dq[a:b], ddq[a:b], None if h is None else h[a:b]) - tau[a:b]) ** 2)))
                for a, b in spans]

    base = physically_consistent_least_squares(robot, q[out], dq[out], ddq[out], tau[out], load_friction=load_friction)
    without, fits, rms = held_rms(base, None), {}, {}
    for z in limits:
        h = np.asarray(states(z), dtype=np.float64)
        fits[z] = physically_consistent_least_squares(robot, q[out], dq[out], ddq[out], tau[out], load_friction=load_friction,
                                                      presliding_limit=z, history=h[out])
        rms[z] = held_rms(fits[z], h)
    best = min(limits, key=lambda z: float(np.mean(rms[z])))
    force = np.asarray(fits[best].presliding.force)
    kept = bool(np.any(force > 0) and all(w < o * (1 - g) for w, o, g in zip(rms[best], without, need)))
    where = ", ".join(str(k + 1) for k in held)
    return {"kept": kept, "limit_rad": float(best), "force_Nm": force.tolist(),
            "held_out_rms_Nm": {"without": without, "with": {f"{z:g}": rms[z] for z in limits}}, "needed_gain": need,
            "rule": f"PC-LS with and without F h (pre-sliding state h, z_max from {', '.join(f'{z:g}' for z in limits)} rad), "
                    f"fitted outside blocks {where} of {blocks}; the best z_max kept if lower on each by more than 1/sqrt(2N)"}


PARAMETER_NAMES = ("m", "mx", "my", "mz", "Ixx", "Ixy", "Iyy", "Ixz", "Iyz", "Izz")
"""Pinocchio's 10 dynamic parameters of a link (mass, first moment, inertia about the joint frame)."""


def base_parameter_table(model: IdentifiedModel, q, dq, ddq, tau, *, joint_names=None, tol: float = 1e-8, history=None) -> list[dict]:
    r"""The identified model's **base parameters** with standard errors, on its identification data.

    The regressor's inertial columns split into independent (base) columns A_b and the rest,
    A_d ≈ A_b K (least squares); the torque depends on π only through β = π_b + K π_d. With the
    residual variance σ̂² = ‖Aθ − τ‖²/(m − p) and A_bf = [A_b | friction, offset], Cov(β) =
    σ̂² (A_bfᵀ A_bf)⁻¹: the standard errors of white residuals (a time series' correlated
    residuals make them optimistic). Rows: ``{name, value, std_error, expression}``, the friction
    and offset parameters after the base ones (and the load-dependent friction μ when the model
    has it: its columns join A_bf; so do the pre-sliding forces F when the samples' states
    ``history`` are given)."""
    q, dq, ddq, tau = _check_data(q, dq, ddq, tau)
    A = stacked_regressor(model.robot, q, dq, ddq)
    theta = model.theta()
    kinds = ("viscous", "coulomb", "offset")
    if model.load_friction is not None:
        A = np.concatenate([A, load_friction_columns(dq, tau)], axis=1)
        theta, kinds = np.concatenate([theta, np.asarray(model.load_friction)]), kinds + ("load_friction",)
    if model.presliding is not None and history is not None:
        A = np.concatenate([A, presliding_columns(history)], axis=1)
        theta, kinds = np.concatenate([theta, np.asarray(model.presliding.force)]), kinds + ("presliding_force",)
    S, n = q.shape
    p_in = 10 * n
    base = base_parameter_columns(A[:, :p_in], tol)
    dep = np.setdiff1d(np.arange(p_in), base)
    K = np.linalg.lstsq(A[:, base], A[:, dep], rcond=None)[0] if len(dep) else np.zeros((len(base), 0))
    beta = theta[base] + K @ theta[dep]
    Abf = A[:, np.concatenate([base, np.arange(p_in, A.shape[1])])]
    r = A @ theta - tau.reshape(-1)
    dof = max(Abf.shape[0] - Abf.shape[1], 1)
    cov = float(r @ r) / dof * np.linalg.pinv(Abf.T @ Abf)
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    joints = list(joint_names) if joint_names is not None else [f"joint{j + 1}" for j in range(n)]
    label = lambda c: f"{joints[c // 10]}.{PARAMETER_NAMES[c % 10]}"  # noqa: E731
    rows = []
    for i, c in enumerate(base):
        terms = [f"{K[i, k]:+.4g}*{label(d)}" for k, d in enumerate(dep) if abs(K[i, k]) > 1e-9]
        rows.append({"name": label(c), "value": float(beta[i]), "std_error": float(se[i]),
                     "expression": label(c) + (" " + " ".join(terms) if terms else "")})
    for k, kind in enumerate(kinds):
        for j in range(n):
            i = len(base) + k * n + j
            rows.append({"name": f"{joints[j]}.{kind}", "value": float(theta[p_in + k * n + j]), "std_error": float(se[i]),
                         "expression": f"{joints[j]}.{kind}"})
    return rows


def ripple_periods(q, residual, joints, *, min_period: float = 0.2, max_period: float = 5.0):
    """Dominant period [rad] of each joint's torque residual as a function of its angle
    (Lomb-Scargle periodogram over periods in [min_period, max_period])."""
    from scipy.signal import lombscargle

    f = np.linspace(1.0 / max_period, 1.0 / min_period, 4000)
    out = []
    for j in joints:
        r = residual[:, j] - residual[:, j].mean()
        P = lombscargle(q[:, j], r, 2 * np.pi * f)
        out.append(1.0 / f[int(np.argmax(P))])
    return np.asarray(out)
