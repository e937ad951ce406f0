# SPDX-License-Identifier: MIT
r"""Payload identification: mass, centre of mass and inertia of a rigid body at a robot frame.

A rigid payload fixed to frame F adds the joint torque :math:`Y_F(q,\dot q,\ddot q)\,\pi_F`
that a model of the bare arm does not know, so the external torque an observer estimates is

.. math:: \tau_{ext}(t) = -Y_F(q,\dot q,\ddot q)\,\pi_F,\qquad
          \pi_F = (m,\; m c,\; I_{xx}, I_{xy}, I_{yy}, I_{xz}, I_{yz}, I_{zz}),

with c the centre of mass in F and I the rotational inertia about F's origin in F's axes
(pinocchio's order). :func:`payload_regressor` builds Y_F from pinocchio's joint-torque regressor
of F's parent body and the linear map of the ten parameters from F to the joint frame
(:func:`frame_parameter_map`). Identification (``docs/theory.md``, "Payload identification"):

* :func:`identify_payload`: from an observer's residual r. The residual is the observer's
  filtered estimate of τ_ext, so the regressor is filtered by the same recursion
  (:meth:`~lagrangian_gp.observers.AbstractMomentumObserver.linear_response`): r ≈ −(H Y_F) π_F.
  Weighted by the residual's covariance Σ_r when one is given (:func:`residual_covariance`: the
  L-GP's Σ_τ passed through the observer's steady state).
* :func:`identify_payload_from_torques`: the one-shot variant without an observer, from the
  difference of a bare-arm model's prediction and the measured torque, r = τ̂ − τ_m.

Both solve a least-squares problem with the pseudo-inertia LMI J(π_F) ⪰ 0 (mass ≥ 0) by the
same solver as PC-LS (:func:`~lagrangian_gp.baselines.lmi_least_squares`), check the excitation
(the condition number of the payload regressor) and return a :class:`PayloadEstimate` with
standard errors. :func:`naive_payload_mass` is the static estimate a user would try first.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ._checks import check_segments, moved_keywords
from .baselines.identification import lmi_least_squares, pseudo_inertia
from .errors import DataError, OptionError
from .observers.momentum import AbstractMomentumObserver
from .observers.residual_filter import stationary_noise_covariance
from .options import PayloadParameters
from .protocol import AbstractTorqueModel
from .robots.pinocchio_robot import PinocchioRobot

__all__ = [
    "PayloadEstimate",
    "PARAMETER_NAMES",
    "PARAMETER_CHOICES",
    "frame_placement",
    "frame_parameter_map",
    "payload_regressor",
    "payload_parameters",
    "condition_numbers",
    "residual_covariance",
    "observer_noise_covariance",
    "identify_payload",
    "identify_payload_from_torques",
    "naive_payload_mass",
    "pseudo_inertia_min_eig",
]

PARAMETER_NAMES = ("m", "mcx", "mcy", "mcz", "Ixx", "Ixy", "Iyy", "Ixz", "Iyz", "Izz")
PARAMETER_CHOICES = PayloadParameters.values()
MIN_SAMPLES = 20
_SYM = ((0, 0), (0, 1), (1, 1), (0, 2), (1, 2), (2, 2))  # pinocchio's order of the inertia entries


def _robot(robot_or_urdf) -> PinocchioRobot:
    if isinstance(robot_or_urdf, PinocchioRobot):
        robot = robot_or_urdf
    else:
        try:
            robot = PinocchioRobot.from_urdf(robot_or_urdf)
        except (TypeError, RuntimeError) as exc:
            raise DataError(f"cannot load the robot description {str(robot_or_urdf)[:80]!r}: {' '.join(str(exc).split())[:200]}") from None
    if robot.model.nq != robot.model.nv:
        raise DataError(f"model '{robot.model.name}' has nq={robot.model.nq} != nv={robot.model.nv}: payload identification needs a fixed-base chain of 1-DoF joints.")
    return robot


def frame_placement(robot_or_urdf, frame: str):
    """``(joint, R, p)``: F's parent joint (pinocchio index, 1-based) and F's placement in that
    joint's frame (x_joint = R x_F + p).

    Raises:
        OptionError: an unknown frame (the message lists the model's frames) or a frame on the
            fixed base (a payload there exerts no joint torque).
    """
    robot = _robot(robot_or_urdf)
    m = robot.model
    names = [f.name for f in m.frames]
    if not isinstance(frame, str) or frame not in names:
        raise OptionError(f"unknown frame {frame!r}; the model's frames are: {', '.join(names)}.")
    f = m.frames[m.getFrameId(frame)]
    joint = int(f.parentJoint)
    if joint == 0:
        movable = [n for n, fr in zip(names, m.frames) if fr.parentJoint > 0]
        raise OptionError(f"frame {frame!r} is fixed to the base: a payload there exerts no joint torque; choose a frame on a moving link ({', '.join(movable)}).")
    return joint, np.array(f.placement.rotation), np.array(f.placement.translation)


def _sym(v6):
    I = np.empty((3, 3))
    for k, (i, j) in enumerate(_SYM):
        I[i, j] = I[j, i] = v6[k]
    return I


def frame_parameter_map(R, p) -> np.ndarray:
    r"""The (10, 10) matrix T with π_joint = T π_F for a body whose parameters π_F are expressed
    in a frame placed at (R, p) in the joint frame:

    .. math:: m' = m,\quad h' = R h + m p,\quad
              I' = R I R^\top + m(\lVert p\rVert^2 1 - p p^\top) + 2 (p^\top R h) 1 - (R h p^\top + p (R h)^\top),

    I and I' about the frames' origins (the parallel-axis theorem for a moved origin; linear in π)."""
    R, p = np.asarray(R, dtype=np.float64), np.asarray(p, dtype=np.float64)
    T = np.empty((10, 10))
    for k in range(10):
        e = np.zeros(10)
        e[k] = 1.0
        m, h, I = e[0], e[1:4], _sym(e[4:])
        hR = R @ h
        Ij = R @ I @ R.T + m * (p @ p * np.eye(3) - np.outer(p, p)) + 2 * (p @ hR) * np.eye(3) - (np.outer(hR, p) + np.outer(p, hR))
        T[:, k] = np.concatenate([[m], hR + m * p, [Ij[i, j] for i, j in _SYM]])
    return T


def payload_regressor(robot_or_urdf, frame: str, q, dq, ddq) -> np.ndarray:
    """Y_F (S, n, 10): the joint torque of a payload π_F at ``frame`` is Y_F π_F (the torque of the
    robot with the payload minus without it; the external torque an observer sees is −Y_F π_F).

    Raises:
        DataError: shapes that do not match the robot or each other, NaN/inf.
        OptionError: an unknown frame.
    """
    robot = _robot(robot_or_urdf)
    q, dq, ddq = _states(robot, q, dq, ddq)
    joint, R, p = frame_placement(robot, frame)
    T = frame_parameter_map(R, p)
    import pinocchio as pin

    model, data = robot.model, robot.data
    cols = slice(10 * (joint - 1), 10 * joint)
    Y = np.empty(q.shape + (10,))
    for k in range(len(q)):
        Y[k] = np.asarray(pin.computeJointTorqueRegressor(model, data, q[k], dq[k], ddq[k]))[:, cols]
    return Y @ T


def _states(robot, q, dq, ddq=None, **more):
    n = robot.n_dof
    arrs = {"q": q, "dq": dq, **({} if ddq is None else {"ddq": ddq}), **more}
    out = {}
    for name, a in arrs.items():
        try:
            a = np.asarray(a, dtype=np.float64)
        except (TypeError, ValueError):
            raise DataError(f"{name} must be a numeric array, got {type(a).__name__}.") from None
        if a.ndim == 1:
            a = a[None]
        if a.ndim != 2 or a.shape[1] != n:
            raise DataError(f"{name} has shape {a.shape} but the robot '{robot.model.name}' has {n} joints: pass (T, {n}) arrays, one column per joint of the URDF.")
        if not np.all(np.isfinite(a)):
            row = int(np.argwhere(~np.isfinite(a))[0, 0])
            raise DataError(f"{name} contains NaN or inf (first at row {row}); remove or interpolate it first.")
        out[name] = a
    shapes = {k: v.shape for k, v in out.items()}
    if len(set(shapes.values())) != 1:
        raise DataError("the arrays must have equal shapes (T, n): " + ", ".join(f"{k} {s}" for k, s in shapes.items()) + ".")
    return tuple(out.values())


def payload_parameters(mass, com, inertia) -> np.ndarray:
    """π_F (10,) of a body with ``mass`` [kg], ``com`` (3,) in F [m] and ``inertia`` (3, 3) or its
    diagonal (3,) about the COM in F's axes [kg m²] (pinocchio's order, inertia about F's origin)."""
    m = float(mass)
    c = np.asarray(com, dtype=np.float64).reshape(3)
    Ic = np.asarray(inertia, dtype=np.float64)
    Ic = np.diag(Ic) if Ic.shape == (3,) else Ic.reshape(3, 3)
    Io = Ic + m * (c @ c * np.eye(3) - np.outer(c, c))
    return np.concatenate([[m], m * c, [Io[i, j] for i, j in _SYM]])


def _physical(theta):
    """(m, c (3), I_c (6, pinocchio order)) from π_F (JAX, for the delta-method Jacobian)."""
    m, h = theta[0], theta[1:4]
    Io = jnp.array([[theta[4], theta[5], theta[7]], [theta[5], theta[6], theta[8]], [theta[7], theta[8], theta[9]]])
    c = h / m
    Ic = Io - (h @ h * jnp.eye(3) - jnp.outer(h, h)) / m
    return jnp.concatenate([m[None], c, jnp.array([Ic[i, j] for i, j in _SYM])])


_physical_jit = jax.jit(_physical)
_physical_jacobian = jax.jit(jax.jacfwd(_physical))


@dataclasses.dataclass(frozen=True)
class PayloadEstimate:
    """The identified payload at a frame F (SI units; ± values are one standard error).

    Attributes:
        frame: the frame's name.
        mass, mass_se: mass [kg].
        com, com_se: (3,) centre of mass in F [m].
        inertia, inertia_se: (3, 3) rotational inertia about the COM in F's axes [kg m²]; NaN
            when the inertia was not identifiable (see ``identified``).
        parameters: (10,) π_F (pinocchio order: m, m c, inertia about F's origin); the inertia
            entries NaN when not identified.
        covariance: (10, 10) covariance of ``parameters`` (NaN rows where not identified).
        identified: ``("mass", "com", "inertia")`` or ``("mass", "com")``.
        condition_number: of the scaled, weighted payload regressor with all 10 parameters.
        condition_number_mass_com: the same with the 4 mass and first-moment parameters only.
        residual_rms: RMS of the fit's residual r − r̂ over the fitted samples [Nm].
        n_samples: samples fitted; effective_samples: their effective count after the residual's
            autocorrelation (the standard errors use it).
        weighted: whether the fit was weighted by a residual covariance.
        source: what r was: ``"observer:<form>"`` or ``"torques"``.
        lmi_min_eig: smallest eigenvalue of the pseudo-inertia J(π_F) of the solution, scaled to
            kg (``"mass_com"``: the mass); ≥ 0 (physically consistent).
        message: what was identified and why, in one sentence.
    """

    frame: str
    mass: float
    mass_se: float
    com: np.ndarray
    com_se: np.ndarray
    inertia: np.ndarray
    inertia_se: np.ndarray
    parameters: np.ndarray
    covariance: np.ndarray
    identified: tuple
    condition_number: float
    condition_number_mass_com: float
    residual_rms: float
    n_samples: int
    effective_samples: float
    weighted: bool
    source: str
    lmi_min_eig: float
    message: str

    def to_dict(self) -> dict:
        """JSON-ready dict (NaN and inf as None)."""

        def clean(v):
            if isinstance(v, list):
                return [clean(x) for x in v]
            return v if np.isfinite(v) else None

        def js(x):
            return clean(np.asarray(x, dtype=np.float64).tolist())

        return {
            "frame": self.frame,
            "mass_kg": js(self.mass), "mass_se_kg": js(self.mass_se),
            "com_m": js(self.com), "com_se_m": js(self.com_se),
            "inertia_com_kgm2": js(self.inertia), "inertia_se_kgm2": js(self.inertia_se),
            "parameters": js(self.parameters), "parameter_names": list(PARAMETER_NAMES),
            "identified": list(self.identified),
            "condition_number": js(self.condition_number), "condition_number_mass_com": js(self.condition_number_mass_com),
            "residual_rms_Nm": js(self.residual_rms), "n_samples": int(self.n_samples),
            "effective_samples": js(self.effective_samples), "weighted": bool(self.weighted), "source": self.source,
            "lmi_min_eig": js(self.lmi_min_eig), "message": self.message,
        }

    def summary(self) -> str:
        """Mass [kg], COM [m] and inertia [kg m²] with ± one standard error, as text lines."""
        def pm(v, s, fmt):
            return f"{v:{fmt}} ± {s:{fmt}}"

        lines = [
            f"payload at frame {self.frame} (from {self.source}{', weighted by the residual covariance' if self.weighted else ''}):",
            f"  mass     {pm(self.mass, self.mass_se, '.4f')} kg",
            "  COM      [" + ", ".join(pm(v, s, ".4f") for v, s in zip(self.com, self.com_se)) + "] m  (in the frame)",
        ]
        if "inertia" in self.identified:
            rows = ["[" + ", ".join(pm(v, s, ".2e") for v, s in zip(self.inertia[i], self.inertia_se[i])) + "]" for i in range(3)]
            lines.append("  inertia  " + rows[0])
            lines += ["           " + r for r in rows[1:]]
            lines[-1] += " kg m²  (about the COM, frame axes)"
        else:
            lines.append("  inertia  not identified (see below)")
        lines.append(
            f"  condition number {self.condition_number:.3g} (all 10 parameters), {self.condition_number_mass_com:.3g} "
            f"(mass and COM); residual RMS {self.residual_rms:.3g} Nm; {self.n_samples} samples, "
            f"{self.effective_samples:.0f} effective"
        )
        lines.append("  " + self.message)
        return "\n".join(lines)


def _scale(length_scale):
    """D with π = D θ̃, θ̃ = (m, h/ℓ, I/ℓ²): all ten parameters in kg."""
    ell = float(length_scale)
    return np.array([1.0, ell, ell, ell] + [ell**2] * 6)


def condition_numbers(Y, *, length_scale: float = 0.1, Sigma_r=None) -> tuple[float, float]:
    """(κ_all, κ_mass_com): condition numbers of the stacked payload regressor (S, n, 10) with
    the parameters scaled to kg (θ̃ = (m, m c/ℓ, I/ℓ²), ℓ = ``length_scale``, the payload's size)
    and the rows whitened by Σ_r when given, for all 10 parameters and for the 4 of mass and
    first moment. A large κ_all with a small κ_mass_com is slow motion: the inertia acts too
    little to be told apart."""
    A = np.asarray(Y, dtype=np.float64) * _scale(length_scale)
    if Sigma_r is not None:
        A = _whiten(A, Sigma_r)
    return _condition_pair(np.linalg.qr(A.reshape(-1, 10), mode="r"))


def _condition_pair(R):
    """(κ_all, κ_mass_com) from the R factor of the scaled regressor: its singular values are the
    regressor's, and the leading 4 × 4 block is the R factor of the first four columns."""
    def cond(B):
        s = np.linalg.svd(B, compute_uv=False)
        return float(s[0] / s[-1]) if s[-1] > 0 else float("inf")

    return cond(R), cond(R[:4, :4])


def _sigma_array(Sigma_r, T, n):
    S = np.asarray(Sigma_r, dtype=np.float64)
    if S.shape == (n, n):
        S = np.broadcast_to(S, (T, n, n))
    if S.shape != (T, n, n):
        raise DataError(f"Sigma_r must have shape (n, n) = ({n}, {n}) or (T, n, n) = ({T}, {n}, {n}), got {S.shape}.")
    if not np.all(np.isfinite(S)):
        raise DataError("Sigma_r contains NaN or inf.")
    return S


def _whiten(X, Sigma):
    """L_t⁻¹ X_t for Σ_t = L_t L_tᵀ, X (T, n) or (T, n, p)."""
    try:
        L = np.linalg.cholesky(Sigma)
    except np.linalg.LinAlgError:
        raise DataError("Sigma_r is not positive definite at every sample; add the measurement noise to it.") from None
    if X.ndim == 2:
        return np.linalg.solve(L, X[..., None])[..., 0]
    return np.linalg.solve(L, X)


def _integrated_time(e):
    """Integrated autocorrelation time τ_int = 1 + 2 Σ_k ρ(k) [samples] of the residual (S, n),
    the autocorrelation averaged over joints (variance-weighted), Sokal's window: the sum stops at
    the first lag M ≥ 5 τ_int(M)."""
    e = e - e.mean(axis=0)
    S = len(e)
    var = float(np.sum(e**2))
    if S < 4 or var <= 1e-300:
        return 1.0
    nfft = 1 << int(np.ceil(np.log2(2 * S)))
    f = np.fft.rfft(e, nfft, axis=0)
    acov = np.fft.irfft(np.abs(f) ** 2, nfft, axis=0)[:S].sum(axis=1)
    rho = acov / acov[0]
    tau = 1.0
    for M in range(1, S):
        tau += 2.0 * rho[M]
        if M >= 5.0 * tau:
            break
    return float(min(max(tau, 1.0), S))


def identify_payload(
    robot_or_urdf, frame: str, t, q, dq, ddq, r, Sigma_r=None, *, observer=None, gains=None, parameters: str = "auto",
    transient_s: float = 0.0, length_scale: float = 0.1, max_condition: float = 1000.0, eps: float = 1e-9, segments=None,
    **shared,
) -> PayloadEstimate:
    r"""Physically consistent least squares of a payload at ``frame`` from an observer's residual.

    Fits r ≈ −(H Y_F) π_F with J(π_F) ⪰ εI (``docs/theory.md``, "Payload identification"): H is
    the recursion of ``observer`` (:meth:`~lagrangian_gp.observers.AbstractMomentumObserver.linear_response`,
    identity when ``observer`` is None: r is then an unfiltered estimate of τ_ext). Rows are
    whitened by Σ_r when given. Standard errors: σ̂² τ_int (ÃᵀÃ)⁻¹ on the identified parameters
    (Ã the whitened regressor, σ̂² the residual variance) with τ_int the residual's integrated
    autocorrelation time, i.e. the samples counted as S/τ_int independent ones; mapped to mass,
    COM and inertia about the COM by the delta method. The LMI's active constraints are ignored
    by the standard errors.

    Args:
        robot_or_urdf: a :class:`~lagrangian_gp.robots.PinocchioRobot` or a URDF path or text.
        frame: the frame the payload is fixed to (e.g. the flange).
        t: (T,) time stamps [s]; q, dq, ddq: (T, n) the log's joint states.
        r: (T, n) the residual, the estimate of τ_ext [Nm] (``ObserverOutput.r``).
        Sigma_r: (T, n, n) or (n, n) covariance of r's error [Nm²] (:func:`residual_covariance`);
            None: unweighted.
        observer: the :class:`~lagrangian_gp.observers.AbstractMomentumObserver` that produced r.
        gains: (T, n, n) its per-sample gains (``ObserverOutput.gain``); needed for an adaptive gain.
        parameters: ``"auto"``: all 10 when the inertia is excited (κ_all ≤ ``max_condition``,
            :func:`condition_numbers`) and determined (every standard error of the inertia about
            the COM below m ℓ²), else the mass and COM when κ_mass_com ≤ ``max_condition``;
            ``"all"`` or ``"mass_com"``.
        transient_s: samples within this time of the log's start are left out of the fit (the
            regressor is filtered from the first sample).
        length_scale: ℓ [m] of the parameter scaling (the payload's size).
        max_condition: the largest condition number :func:`condition_numbers` accepts.
        eps: margin of the LMI, in kg.
        segments: ``(start, stop)`` index ranges of a log's contiguous pieces (a log with gaps,
            observed piece by piece with the observer restarted at each): the regressor is
            filtered per piece and ``transient_s`` is left out at the start of each; one fit
            over all of them. Default: one piece.

    (``regressor`` and ``filtered_regressor``, for sharing the regressor between fits on one log,
    moved to :func:`lagrangian_gp.internal.identify_payload_shared`; deprecated here.)

    Raises:
        DataError: shapes that do not match the URDF or each other, NaN/inf, a log too short, or
            a motion that cannot separate even the mass and the centre of mass.
        OptionError: an unknown frame (the message lists them) or option.
    """
    moved_keywords("identify_payload", shared, ("regressor", "filtered_regressor"), "lagrangian_gp.internal.identify_payload_shared")
    return identify_payload_shared(robot_or_urdf, frame, t, q, dq, ddq, r, Sigma_r, observer=observer, gains=gains,
                                   parameters=parameters, transient_s=transient_s, length_scale=length_scale,
                                   max_condition=max_condition, eps=eps, segments=segments, **shared)


def identify_payload_shared(
    robot_or_urdf, frame: str, t, q, dq, ddq, r, Sigma_r=None, *, observer=None, gains=None, parameters: str = "auto",
    transient_s: float = 0.0, length_scale: float = 0.1, max_condition: float = 1000.0, eps: float = 1e-9, regressor=None,
    filtered_regressor=None, segments=None,
) -> PayloadEstimate:
    """:func:`identify_payload` with the regressor shared between fits on one log
    (:mod:`lagrangian_gp.internal`): ``regressor``, (T, n, 10) :func:`payload_regressor` of this
    log and frame, when already computed; ``filtered_regressor``, (T, n, 10) the observer's
    response to it, ``observer.linear_response(t, regressor, gains)``, when already computed (it
    depends on the observer's form and gains and on the log, not on the model, so the residuals
    of several models observed with the same gains share it; needs ``observer``)."""
    robot = _robot(robot_or_urdf)
    parameters = PayloadParameters.parse(parameters, "parameters").value
    q, dq, ddq, r = _states(robot, q, dq, ddq, r=r)
    T, n = q.shape
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    if t.shape != (T,):
        raise DataError(f"t has {t.size} time stamps but q has {T} samples.")
    if T < 2 or not np.all(np.diff(t) > 0):
        raise DataError("t must hold strictly increasing time stamps.")
    segs = [(0, T)] if segments is None else check_segments(segments, T)
    keep = np.zeros(T, dtype=bool)
    for a, b in segs:
        keep[a:b] = t[a:b] >= t[a] + float(transient_s)
    if int(keep.sum()) < MIN_SAMPLES:
        raise DataError(
            f"the log is too short: {int(keep.sum())} samples after the first {transient_s:g} s, at least "
            f"{MIN_SAMPLES} are needed (in practice several seconds of motion)."
        )
    frame_placement(robot, frame)  # the frame error before any work
    if filtered_regressor is not None and observer is None:
        raise OptionError("filtered_regressor is an observer's response to the regressor: give the observer too.")
    if filtered_regressor is not None:
        Y = np.asarray(filtered_regressor, dtype=np.float64)
        if Y.shape != (T, n, 10):
            raise DataError(f"filtered_regressor must have shape (T, n, 10) = ({T}, {n}, 10), got {Y.shape}.")
        if not np.all(np.isfinite(Y)):
            raise DataError("filtered_regressor contains NaN or inf.")
    elif regressor is None:
        Y = payload_regressor(robot, frame, q, dq, ddq)
    else:
        Y = np.asarray(regressor, dtype=np.float64)
        if Y.shape != (T, n, 10):
            raise DataError(f"regressor must have shape (T, n, 10) = ({T}, {n}, 10), got {Y.shape}.")
    if observer is not None:
        if not isinstance(observer, AbstractMomentumObserver):
            raise OptionError(f"observer must be a MomentumObserver or PDMomentumObserver, got {type(observer).__name__}.")
        if observer.n_dof != n:
            raise DataError(f"the observer's model has {observer.n_dof} joints but the robot has {n}.")
        if filtered_regressor is None:
            cut = (lambda x, a, b: None if x is None else np.asarray(x)[a:b])  # noqa: E731
            Y = np.concatenate([np.asarray(observer.linear_response(t[a:b], Y[a:b], cut(gains, a, b))) for a, b in segs])
        source = "observer:" + ("pd-mo" if hasattr(observer, "K_D") else "mo")
    else:
        source = "residual"
    A = -Y[keep]
    b = r[keep]
    weighted = Sigma_r is not None
    if weighted:
        Sig = _sigma_array(Sigma_r, T, n)[keep]
        A, b = _whiten(A, Sig), _whiten(b, Sig)
    return _solve(A, b, r[keep], -Y[keep], frame, parameters, length_scale, max_condition, eps, weighted, source)


def _reduced(A, b):
    """``(R, z)`` with ‖Aθ − b‖² = ‖Rθ − z‖² + const (R (p, p) upper triangular): the R factor
    of one QR of [A | b]. Every least-squares quantity of the fit follows from it: the
    minimiser, the LMI problem, AᵀA = RᵀR, the condition numbers (A's singular values are R's),
    and for a leading block of columns the leading blocks of R and z."""
    p = A.shape[1]
    Ra = np.linalg.qr(np.column_stack([A, b]), mode="r")
    return Ra[:p, :p], Ra[:p, p]


def _consistent_lsq(R, z, eps):
    """argmin ‖Rθ − z‖² s.t. J(θ) ⪰ εI (the reduced problem of :func:`_reduced`): the
    unconstrained minimiser when it satisfies the LMI (then it is the constrained one, the
    objective being strictly convex), else the cone program of
    :func:`~lagrangian_gp.baselines.lmi_least_squares`."""
    th = np.linalg.lstsq(R, z, rcond=None)[0]
    if pseudo_inertia_min_eig(th) >= eps:
        return th
    return lmi_least_squares(R, z, [0], eps=eps, label="payload identification")[0]


def _fit(As, bb, S, n, D, mode, eps, reduced):
    """One fit on the scaled, whitened rows: θ = D θ̃ (10,) (NaN where not fitted), its
    covariance (10, 10), τ_int and the physical quantities with their standard errors;
    ``reduced`` is :func:`_reduced` of (As, bb)."""
    R, z = reduced
    cols = np.arange(10 if mode == "all" else 4)
    if mode == "all":
        th_s = _consistent_lsq(R, z, eps)
        lmi_min = pseudo_inertia_min_eig(th_s)
    else:  # mass and first moment: the LMI reduces to m ≥ 0 (a point mass completes any m > 0)
        th4 = np.linalg.lstsq(R[:4, :4], z[:4], rcond=None)[0]
        if th4[0] < 0:
            th4 = lmi_least_squares(R[:4, :4], z[:4], [], nonneg=[0], label="payload identification")[0]
        th_s = np.concatenate([th4, np.full(6, np.nan)])
        lmi_min = float(th4[0])
    # standard errors on the identified subspace, the samples counted by the residual's correlation time
    Ac = As[:, cols]
    res = (bb - Ac @ th_s[cols]).reshape(S, n)
    sigma2 = float(np.sum(res**2) / max(Ac.shape[0] - len(cols), 1))
    tau_int = _integrated_time(res)
    cov_s = np.full((10, 10), np.nan)
    Rc = R[:, cols]
    cov_s[np.ix_(cols, cols)] = sigma2 * tau_int * np.linalg.pinv(Rc.T @ Rc)  # AᵀA = RᵀR
    theta, cov = th_s * D, cov_s * np.outer(D, D)
    m = float(theta[0])
    com = theta[1:4] / m if m > 0 else np.full(3, np.nan)
    inertia = inertia_se = np.full((3, 3), np.nan)
    if m > 0 and mode == "all":  # delta method through (m, c, I_c)
        Jp = np.asarray(_physical_jacobian(jnp.asarray(theta)))
        se = np.sqrt(np.maximum(np.diag(Jp @ cov @ Jp.T), 0.0))
        inertia, inertia_se, com_se = _sym(np.asarray(_physical_jit(jnp.asarray(theta)))[4:]), _sym(se[4:]), se[1:4]
    elif m > 0:
        Jc = np.zeros((3, 4))
        Jc[:, 0] = -theta[1:4] / m**2
        Jc[:, 1:] = np.eye(3) / m
        com_se = np.sqrt(np.maximum(np.diag(Jc @ cov[:4, :4] @ Jc.T), 0.0))
    else:
        com_se = np.full(3, np.inf)
    return dict(cols=cols, theta=theta, cov=cov, tau_int=tau_int, m=m, com=com, com_se=com_se, inertia=inertia,
                inertia_se=inertia_se, mass_se=float(np.sqrt(max(cov[0, 0], 0.0))), lmi_min=lmi_min)


def _solve(A, b, r_raw, A_raw, frame, parameters, length_scale, max_condition, eps, weighted, source):
    S, n = b.shape
    D = _scale(length_scale)
    As = (A * D).reshape(-1, 10)
    bb = b.reshape(-1)
    red = _reduced(As, bb)
    k_all, k_mc = _condition_pair(red[0])  # condition_numbers(A, length_scale=length_scale)
    if parameters == "auto" and k_all > max_condition and k_mc > max_condition:
        raise DataError(
            f"the motion cannot separate the payload's parameters: condition number {k_mc:.3g} of the mass and "
            f"centre-of-mass regressor (all 10: {k_all:.3g}) exceeds {max_condition:g}; move several joints, "
            "through wrist orientations that turn the payload relative to gravity."
        )
    mode = parameters if parameters != "auto" else ("all" if k_all <= max_condition else "mass_com")
    f = _fit(As, bb, S, n, D, mode, eps, red)
    scale_I = f["m"] * length_scale**2  # the inertia of a point mass m at ℓ from the COM
    if mode == "all":
        msg = f"mass, centre of mass and inertia identified (condition number {k_all:.3g}"
        msg += f" > {max_condition:g}: forced by parameters='all', the inertia is poorly determined)" if k_all > max_condition else ")"
        if parameters == "auto" and f["m"] > 0 and np.nanmax(f["inertia_se"]) > scale_I:
            se_I = float(np.nanmax(f["inertia_se"]))
            mode, f = "mass_com", _fit(As, bb, S, n, D, "mass_com", eps, red)
            msg = (f"mass and centre of mass identified, inertia not: it is excited (condition number {k_all:.3g}) but not "
                   f"determined (standard error {se_I:.2g} kg m² > m ℓ² = {scale_I:.2g} kg m²)")
    else:
        why = (f"the motion does not excite the inertia (condition number {k_all:.3g} > {max_condition:g} with all 10 "
               f"parameters, {k_mc:.3g} with mass and COM)") if parameters == "auto" else "parameters='mass_com'"
        msg = f"mass and centre of mass identified, inertia not: {why}"
    m, mass_se = f["m"], f["mass_se"]
    if m <= 0:
        msg += "; the mass is at its bound 0, so the centre of mass is undefined"
    elif m < 2 * mass_se:
        msg += (f"; the mass is not significantly above 0 ({m:.3g} kg < 2 standard errors): the centre of mass and the "
                "inertia are not determined")
    cols = f["cols"]
    fit_raw = (A_raw[..., cols] @ f["theta"][cols]).reshape(r_raw.shape)
    return PayloadEstimate(
        frame=frame, mass=m, mass_se=mass_se, com=f["com"], com_se=np.asarray(f["com_se"]), inertia=f["inertia"],
        inertia_se=f["inertia_se"], parameters=f["theta"], covariance=f["cov"],
        identified=("mass", "com", "inertia") if mode == "all" else ("mass", "com"), condition_number=k_all,
        condition_number_mass_com=k_mc, residual_rms=float(np.sqrt(np.mean((r_raw - fit_raw) ** 2))), n_samples=int(S),
        effective_samples=float(S / f["tau_int"]), weighted=weighted, source=source, lmi_min_eig=f["lmi_min"],
        message=msg + ".",
    )


def observer_noise_covariance(observer, noise_tau, dt: float, *, gains=None, window_s: float = 10.0) -> np.ndarray:
    """Stationary covariance (n, n) of the observer's residual driven by white torque noise of
    covariance ``noise_tau`` (the torque-noise variance Σ_τ,n) per sample, at the sample time ``dt``, with the static gain or the mean of
    ``gains`` (T, n, n): the residual filter's noise response,
    :func:`~lagrangian_gp.observers.residual_filter.stationary_noise_covariance` (the discrete
    Lyapunov equation of the observer's recursion). ``window_s`` is no longer used (the response
    was a truncated impulse-response sum; the Lyapunov solution is its limit)."""
    K = None if gains is None else np.mean(np.asarray(gains, dtype=np.float64), axis=0)
    return stationary_noise_covariance(observer, noise_tau, dt, K)


def residual_covariance(model, q, dq, ddq, *, observer=None, gains=None, t=None, stride: int = 10) -> np.ndarray:
    r"""Covariance Σ_r (T, n, n) of the residual's error for a model with a posterior covariance.

    In steady state an observer passes a slowly varying model error τ̃ with unit gain (e → −τ̃,
    eqs. 27 and 37), so Σ_r(t) = Σ_τ(x_t) + Σ_noise: the model's posterior torque covariance
    (evaluated at every ``stride``-th sample and held in between) plus the measurement noise
    ``model.noise_tau`` passed through the observer (:func:`observer_noise_covariance`), or the
    noise itself without an observer (the torque difference of
    :func:`identify_payload_from_torques`).

    Raises:
        OptionError: a model without a covariance (nothing to weight with).
    """
    if not (isinstance(model, AbstractTorqueModel) and model.has_covariance):
        raise OptionError(f"residual_covariance needs a model with a posterior covariance (an L-GP), got {type(model).__name__}.")
    q, dq, ddq = (np.atleast_2d(np.asarray(a, dtype=np.float64)) for a in (q, dq, ddq))
    T, n = q.shape
    stride = max(int(stride), 1)
    k = np.arange(0, T, stride)
    cov = np.asarray(model.torque(q[k], dq[k], ddq[k]).cov)
    Sig = cov[np.arange(T) // stride]
    noise = getattr(model, "noise", None)  # an L-GP's noise model: its torque part (white)
    noise_tau = np.zeros((n, n)) if noise is None else np.asarray(noise.tau, dtype=np.float64)
    if observer is not None:
        if t is None:
            raise OptionError("residual_covariance: give the time stamps t with an observer (its noise response depends on the sample time).")
        dt = float(np.median(np.diff(np.asarray(t, dtype=np.float64))))
        noise_tau = observer_noise_covariance(observer, noise_tau, dt, gains=gains)
    return Sig + noise_tau


def identify_payload_from_torques(
    robot_or_urdf, frame: str, q, dq, ddq, tau, model, *, t=None, weighted: bool = True, stride: int = 10, **kwargs
) -> PayloadEstimate:
    """The one-shot variant without an observer: r = model.torque_mean(q, dq, ddq) − tau.

    ``model`` is a fitted model of the bare arm (L-GP, PC-LS, any
    :class:`~lagrangian_gp.protocol.AbstractTorqueModel`) and ``tau`` the torques measured with
    the payload; the fit is weighted by Σ_τ + Σ_n (:func:`residual_covariance`) when the model has
    a covariance and ``weighted``. ``kwargs`` as :func:`identify_payload` (``parameters``,
    ``length_scale``, ``max_condition``, ``eps``, ``transient_s``); ``t`` only for ``transient_s``.
    """
    robot = _robot(robot_or_urdf)
    if not isinstance(model, AbstractTorqueModel):
        raise OptionError(f"model must be a fitted model (L-GP, PC-LS, ...), got {type(model).__name__}.")
    q, dq, ddq, tau = _states(robot, q, dq, ddq, tau=tau)
    if model.n_dof != robot.n_dof:
        raise DataError(f"the model has {model.n_dof} joints but the robot has {robot.n_dof}.")
    r = np.asarray(model.torque_mean(q, dq, ddq)) - tau
    Sig = residual_covariance(model, q, dq, ddq, stride=stride) if (weighted and model.has_covariance) else None
    if t is None:
        if kwargs.get("transient_s", 0.0) > 0:
            raise OptionError("identify_payload_from_torques: transient_s needs the time stamps t.")
        t = np.arange(len(q), dtype=np.float64)
    est = identify_payload_shared(robot, frame, t, q, dq, ddq, r, Sig, **kwargs)
    return dataclasses.replace(est, source="torques")


def naive_payload_mass(robot_or_urdf, frame: str, q, dq, r, *, max_speed: float = 0.05) -> float:
    """The static estimate a user would try first: the mass at ``frame``'s origin that explains
    the residual r at rest, m = argmin Σ_t ‖r_t + g_F(q_t) m‖² = −Σ g_Fᵀr / Σ g_Fᵀg_F, with g_F(q)
    the gravity torque of 1 kg at the frame's origin, over the samples with every |q̇_j| below
    ``max_speed`` [rad/s] (the COM is assumed at the frame and the inertia ignored).

    Raises:
        DataError: no sample at rest.
    """
    robot = _robot(robot_or_urdf)
    q, dq, r = _states(robot, q, dq, r=r)
    rest = np.all(np.abs(dq) < max_speed, axis=1)
    if not rest.any():
        raise DataError(f"no sample at rest (every |dq_j| < {max_speed:g} rad/s): the static estimate needs the robot standing still.")
    z = np.zeros_like(q[rest])
    g = payload_regressor(robot, frame, q[rest], z, z)[..., 0]  # (S, n): 1 kg at the frame's origin
    return float(-np.sum(g * r[rest]) / np.sum(g * g))


def pseudo_inertia_min_eig(parameters) -> float:
    """Smallest eigenvalue of the pseudo-inertia J(π_F) (NumPy; ≥ 0 for a physical body)."""
    return float(np.linalg.eigvalsh(pseudo_inertia(parameters)).min())
