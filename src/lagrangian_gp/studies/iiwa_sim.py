# SPDX-License-Identifier: MIT
r"""A realistic simulated KUKA LBR iiwa 14 R820 (the paper's real-robot data are private).

**True robot.** The shipped ``iiwa14`` URDF (the public parameters of Drake's iiwa14 description) loaded
with pinocchio, plus the effects a rigid-body model misses (values in :class:`IiwaEffects`):

* joint friction, viscous + Coulomb + Stribeck,
  :math:`\tau_{f,j} = d_{v,j}\dot q_j + \big(f_{c,j} + (f_{s,j}-f_{c,j})e^{-(\dot q_j/v_{s,j})^2}\big)
  \tanh(\dot q_j/\epsilon)`;
* transmission torque ripple on joints 2–4 (1-based), periodic in the joint angle with an
  amplitude that grows with speed,
  :math:`\tau_{r,j} = a_j(1 + c_j|\dot q_j|)\sin(N_j q_j + \varphi_j)`;
* a joint-torque sensor with white noise and a constant offset per joint, and encoders with a
  finite resolution (positions are quantised);
* optionally (:meth:`IiwaEffects.with_drive_effects`; off by default) **drive effects that no
  kernel of the package models**: Coulomb friction growing with the transmitted torque,
  f_c,j + μ_j|τ_m,j|; Dahl pre-sliding hysteresis with an internal state per joint,
  τ_h = k_z z, ż = q̇(1 − sign(q̇) z/z_max) (bounded by z_max, dissipative up to its stored
  ½k_z z_max²); a warm-up that lowers viscous and Coulomb friction by a fraction with a time
  constant; and a delay between the logged torque and position. They are documented as a
  development ground: the identification and observer studies run with them through
  ``IiwaConfig(drive_effects=True)``.

The dynamics are :math:`M(q)\ddot q + C(q,\dot q)\dot q + g(q) + \tau_f(\dot q) + \tau_r(q,\dot q)
= \tau_m + \tau_{ext}`.

**Vendor model.** A second parameter set stands in for the manufacturer's model: KUKA's CAD
masses (quoted in Drake's URDF comments; link 1 keeps Drake's value), centres of mass rounded to
1 cm and rotational inertias rounded to one significant digit, no friction.

**Simulation** (:meth:`SimulatedIiwa.simulate`): 1 kHz, a computed-torque controller on the vendor
model (a plain PD loop is unstable at 1 ms on this arm) plus the vendor's friction
feed-forward (80 % of the true viscous and Coulomb coefficients, on the reference velocity),
with perfect state feedback and zero-order hold. The plant step is semi-implicit Euler with the friction taken *implicitly* at the
end-of-step velocity (a few Newton steps on a 7×7 system): the Coulomb/Stribeck slope near zero
velocity makes an explicit 1 ms step unstable on the light wrist joints. So the simulator's
exact identity is

.. math:: \tau_{m,k} + \tau_{ext,k} = \mathrm{rnea}(q_k,\dot q_k,\ddot q_k) + f_m(\dot q_{k+1})
          + f_S(\dot q_k) + \tau_r(q_k,\dot q_k), \qquad \dot q_{k+1} = \dot q_k + T_s\ddot q_k,\;
          q_{k+1} = q_k + T_s\dot q_{k+1},

with the monotone viscous + Coulomb part f_m implicit (a damped Newton solve that always
converges) and the Stribeck excess f_S = τ_f − f_m explicit (its negative slope would make the
implicit equation ill-posed); the tests check this identity (with the drive effects, f_m takes
each step's coefficients, the warm-up scale and the load-dependent Coulomb level on that step's
τ_m, and the pre-sliding torque k_z z_k joins f_S). Logged signals are what the real robot gives: quantised positions, the
measured torque (noise + offset), and velocities/accelerations computed from the positions by
zero-phase filtering and differentiation (:func:`lagrangian_gp.data.differentiate`), never taken
from the simulator.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import time
from collections.abc import Iterator
from concurrent.futures.process import BrokenProcessPool

import numpy as np

from .._config import configure
from ..data.preprocess import differentiate
from ..robots import PinocchioRobot, chain_from_pinocchio, urdf_path
from ..robots.pinocchio_robot import load_pinocchio_model

__all__ = ["IiwaEffects", "Payload", "GRIPPER", "SimulatedIiwa", "simulate_many", "iter_simulate_many", "SimulationStream", "prefetch", "simulations", "prefetch_study_runs", "study_simulations", "n_cores", "result_or_here", "vendor_inertias", "KUKA_CAD_MASSES", "FLANGE_OFFSET"]

FLANGE_OFFSET = 0.045  # the flange frame iiwa_link_ee: z + 0.045 m in link 7's frame


@dataclasses.dataclass(frozen=True)
class Payload:
    """A rigid payload fixed to the flange: mass [kg], COM in the flange frame [m], diagonal
    rotational inertia about its COM [kg m²]."""

    mass: float
    com: tuple
    inertia: tuple

    def to_dict(self) -> dict:
        return {"mass_kg": self.mass, "com_flange_m": list(self.com), "inertia_com_kgm2": list(self.inertia)}


# A Schunk-like parallel gripper (e.g. a WSG/EGP class unit with fingers): 1.2 kg, COM 6 cm
# beyond the flange and slightly off-axis, inertia of a 9 cm × 9 cm × 12 cm box.
GRIPPER = Payload(mass=1.2, com=(0.01, 0.0, 0.06), inertia=(0.0022, 0.0022, 0.0016))

# KUKA CAD masses of links 1..7 (Drake's URDF comments give links 2-7; link 1 keeps Drake's 5.76)
KUKA_CAD_MASSES = (5.76, 3.95, 3.18, 2.74, 1.69, 1.8, 0.31)


@dataclasses.dataclass(frozen=True)
class IiwaEffects:
    """Documented non-rigid-body effects of the simulated iiwa (per joint, SI units).

    Friction values are typical of the iiwa's link-side torque sensing (viscous
    0.1–1 Nm s/rad, Coulomb 0.5–2 Nm); the ripple acts on joints 2–4 (0-based 1–3).
    """

    viscous: tuple = (0.8, 0.8, 0.5, 0.5, 0.3, 0.2, 0.2)  # d_v [Nm s/rad]
    coulomb: tuple = (1.2, 1.2, 0.8, 0.8, 0.5, 0.3, 0.3)  # f_c [Nm]
    stribeck: tuple = (1.8, 1.8, 1.2, 1.2, 0.7, 0.4, 0.4)  # f_s, static friction [Nm]
    stribeck_velocity: float = 0.05  # v_s [rad/s]
    sign_smoothing: float = 0.005  # ε of tanh(q̇/ε) [rad/s]
    ripple_joints: tuple = (1, 2, 3)  # 0-based
    ripple_amplitude: tuple = (0.8, 0.5, 0.5)  # a_j [Nm]
    ripple_speed_gain: tuple = (1.0, 1.0, 1.0)  # c_j [s/rad]
    ripple_frequency: tuple = (6.0, 8.0, 10.0)  # N_j [1/rad]
    ripple_phase: tuple = (0.0, 0.7, 1.9)  # φ_j [rad]
    sensor_noise_std: float = 0.2  # σ of the torque sensor [Nm]
    sensor_offset: tuple = (0.3, -0.4, 0.2, 0.25, -0.1, 0.05, 0.05)  # [Nm]
    encoder_resolution: float = 2 * np.pi / 2**20  # [rad]
    # drive effects no kernel of the package models (all off by default; :meth:`with_drive_effects`)
    load_friction: tuple = (0.0,) * 7  # μ_j: Coulomb friction grows by μ_j |τ_m,j| [Nm/Nm]
    presliding_limit: tuple = (0.0,) * 7  # z_max,j of the Dahl pre-sliding state [rad] (0: none)
    presliding_torque: tuple = (0.0,) * 7  # k_z,j z_max,j, the pre-sliding torque at saturation [Nm]
    thermal_drift: float = 0.0  # fraction by which viscous and Coulomb friction fall as the joints warm
    thermal_time_s: float = 600.0  # τ_T of the warm-up [s]
    thermal_start_s: float = 0.0  # how long the joints have run before the log starts [s]
    torque_delay_s: float = 0.0  # the logged torque lags the logged position by this [s]

    @classmethod
    def with_drive_effects(cls, **overrides) -> IiwaEffects:
        """The documented drive effects switched on (harmonic-drive-like magnitudes): load-dependent
        Coulomb friction (μ = 0.03, larger on the wrist), Dahl pre-sliding hysteresis (0.2 mrad,
        40 % of the Coulomb level), a 25 % friction drop over a 10 min warm-up starting cold, and a
        2 ms torque-to-position delay."""
        fc = np.asarray(cls.coulomb)
        base = dict(load_friction=(0.03, 0.03, 0.03, 0.03, 0.05, 0.05, 0.05), presliding_limit=(2e-4,) * 7,
                    presliding_torque=tuple(0.4 * fc), thermal_drift=0.25, thermal_time_s=600.0, thermal_start_s=0.0,
                    torque_delay_s=0.002)
        return cls(**(base | overrides))

    DRIVE_EFFECTS = ("load_friction", "presliding", "thermal", "delay")
    """The drive effects by name, for :meth:`only`."""

    @classmethod
    def only(cls, effect: str) -> IiwaEffects:
        """:meth:`with_drive_effects` with one of :data:`DRIVE_EFFECTS` on and the others off (to
        measure what each costs a model)."""
        off = {"load_friction": dict(load_friction=(0.0,) * 7), "presliding": dict(presliding_limit=(0.0,) * 7, presliding_torque=(0.0,) * 7),
               "thermal": dict(thermal_drift=0.0), "delay": dict(torque_delay_s=0.0)}
        if effect not in off:
            raise ValueError(f"unknown drive effect {effect!r}; one of {', '.join(cls.DRIVE_EFFECTS)}")
        return cls.with_drive_effects(**{k: v for name, o in off.items() if name != effect for k, v in o.items()})

    @property
    def has_drive_effects(self) -> bool:
        return bool(any(self.load_friction) or any(self.presliding_limit) or self.thermal_drift or self.torque_delay_s)

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(self).items()}

    @functools.cached_property
    def arrays(self) -> dict:
        """The per-joint coefficients as NumPy arrays, converted once (the simulator evaluates
        the effects at every sample), and the ripple's joint selector (3, 7)."""
        a = {k: np.asarray(v) for k, v in dataclasses.asdict(self).items() if isinstance(v, tuple)}
        sel = np.zeros((len(a["ripple_joints"]), 7))
        sel[np.arange(len(a["ripple_joints"])), a["ripple_joints"]] = 1.0
        a["ripple_selector"] = sel
        return a


def friction_torque(dq, fx: IiwaEffects, xp=np):
    """Viscous + Coulomb + Stribeck friction, (…, 7); ``xp`` is ``numpy`` or ``jax.numpy``."""
    dv, fc = xp.asarray(fx.arrays["viscous"]), xp.asarray(fx.arrays["coulomb"])
    return dv * dq + fc * xp.tanh(dq / fx.sign_smoothing) + _stribeck_excess(dq, fx, xp)


def _monotone_friction_slope(v, fx: IiwaEffects, dv=None, fc=None):
    """Viscous + Coulomb part (monotone in q̇): value and slope; ``dv``, ``fc`` the coefficients
    of this step when they differ from ``fx``'s (drive effects)."""
    dv = fx.arrays["viscous"] if dv is None else dv
    fc = fx.arrays["coulomb"] if fc is None else fc
    th = np.tanh(v / fx.sign_smoothing)
    return dv * v + fc * th, dv + fc * (1 - th**2) / fx.sign_smoothing


def _monotone_friction(v, fx: IiwaEffects, dv=None, fc=None):
    """Viscous + Coulomb part (monotone in q̇): value, slope and its potential Ψ (Ψ' = value)."""
    dv = fx.arrays["viscous"] if dv is None else dv
    fc = fx.arrays["coulomb"] if fc is None else fc
    eps = fx.sign_smoothing
    x = np.abs(v / eps)
    logcosh = x + np.log1p(np.exp(-2 * x)) - np.log(2.0)
    return (*_monotone_friction_slope(v, fx, dv, fc), 0.5 * dv * v**2 + fc * eps * logcosh)


def _stribeck_excess(v, fx: IiwaEffects, xp=np):
    """The Stribeck part (f_s − f_c)e^{−(q̇/v_s)²}tanh(q̇/ε), taken explicitly in the step."""
    fs, fc = xp.asarray(fx.arrays["stribeck"]), xp.asarray(fx.arrays["coulomb"])
    return (fs - fc) * xp.exp(-((v / fx.stribeck_velocity) ** 2)) * xp.tanh(v / fx.sign_smoothing)


def _implicit_acceleration(M, dq, rhs, Ts, fx, a0, tol=1e-9, max_iter=50, dv=None, fc=None):
    r"""Solve M a + f_m(q̇ + Ts a) = rhs for a, f_m the monotone (viscous + Coulomb) friction.

    It is the stationarity condition of the strictly convex
    Φ(a) = ½aᵀMa + Σ_j Ψ_j(q̇_j + Ts a_j)/Ts − rhsᵀa (Ψ' = f_m), so Newton steps that are
    accepted when the residual shrinks, and otherwise backtracked on Φ, converge from any start,
    however steep the smoothed Coulomb law.
    """

    def phi(a):
        return 0.5 * a @ M @ a + np.sum(_monotone_friction(dq + Ts * a, fx, dv, fc)[2]) / Ts - rhs @ a

    scale = tol * (1.0 + np.abs(rhs).max())
    a = a0.copy()
    f, slope = _monotone_friction_slope(dq + Ts * a, fx, dv, fc)
    g = M @ a + f - rhs
    for _ in range(max_iter):
        gn = np.abs(g).max()
        if gn < scale:
            return a
        step = np.linalg.solve(M + Ts * np.diag(slope), g)
        cand = a - step
        f, slope = _monotone_friction_slope(dq + Ts * cand, fx, dv, fc)
        g_c = M @ cand + f - rhs
        if np.abs(g_c).max() < gn:
            a, g = cand, g_c
            continue
        lam, f0 = 1.0, phi(a)
        while lam > 1e-10:
            lam *= 0.5
            cand = a - lam * step
            if phi(cand) <= f0 - 1e-4 * lam * (g @ step):
                break
        a = cand
        f, slope = _monotone_friction_slope(dq + Ts * a, fx, dv, fc)
        g = M @ a + f - rhs
    if np.abs(g).max() < 1e3 * scale:
        return a
    # a stalled damped Newton run (a very steep smoothed Coulomb law): minimise the same strictly
    # convex Φ by a quasi-Newton method from the best point so far
    from scipy.optimize import minimize

    def grad(a):
        return M @ a + _monotone_friction_slope(dq + Ts * a, fx, dv, fc)[0] - rhs

    res = minimize(phi, a, jac=grad, method="L-BFGS-B", options={"maxiter": 2000, "gtol": scale, "ftol": 0.0})
    if np.abs(grad(res.x)).max() < 1e3 * scale:
        return res.x
    raise FloatingPointError(f"implicit friction step did not converge (residual {np.abs(grad(res.x)).max():.3g} Nm)")


def ripple_torque(q, dq, fx: IiwaEffects, xp=np):
    """Transmission ripple a_j(1 + c_j|q̇_j|) sin(N_j q_j + φ_j) on the ripple joints, (…, 7)."""
    arr = fx.arrays
    idx = arr["ripple_joints"]
    a, c, N, ph = (xp.asarray(arr[k]) for k in ("ripple_amplitude", "ripple_speed_gain", "ripple_frequency", "ripple_phase"))
    r = a * (1 + c * xp.abs(dq[..., idx])) * xp.sin(N * q[..., idx] + ph)
    return r @ xp.asarray(arr["ripple_selector"])


def _round_sig(x, sig=1):
    x = np.asarray(x, dtype=float)
    out = np.zeros_like(x)
    nz = x != 0
    mag = np.floor(np.log10(np.abs(x[nz])))
    out[nz] = np.round(x[nz] / 10**mag, sig - 1) * 10**mag
    return out


def vendor_inertias(model):
    """The vendor parameter set of a pinocchio iiwa model: CAD masses, rounded COM and inertia."""
    import pinocchio as pin

    vendor = pin.Model(model)
    for i in range(1, vendor.njoints):
        body = vendor.inertias[i]
        c = np.round(np.asarray(body.lever), 2)
        inertia = np.diag(_round_sig(np.diag(np.asarray(body.inertia)), 1))
        vendor.inertias[i] = pin.Inertia(float(KUKA_CAD_MASSES[i - 1]), c, inertia)
    return vendor


class SimulatedIiwa:
    """The simulated iiwa 14: true and vendor models, extra effects and a 1 kHz simulator.

    Args:
        effects: the non-rigid-body effects (:class:`IiwaEffects`; documented defaults).
        kp, kd: computed-torque gains [1/s², 1/s] (per joint scalars).
    """

    n_dof = 7

    def __init__(self, effects: IiwaEffects | None = None, *, kp: float = 2500.0, kd: float = 100.0,
                 payload: Payload | None = None):
        import pinocchio as pin

        self._pin = pin
        self.effects = effects or IiwaEffects()
        self.model = load_pinocchio_model(urdf_path("iiwa14"))
        self.bare_model = pin.Model(self.model)  # without payload
        self.payload = payload
        if payload is not None:
            c = np.asarray(payload.com, dtype=np.float64) + np.array([0.0, 0.0, FLANGE_OFFSET])
            extra = pin.Inertia(float(payload.mass), c, np.diag(np.asarray(payload.inertia, dtype=np.float64)))
            self.model.inertias[self.model.njoints - 1] = self.model.inertias[self.model.njoints - 1] + extra
        self.data = self.model.createData()
        self.vendor_model = vendor_inertias(self.bare_model)  # the vendor knows no payload
        self.vendor_data = self.vendor_model.createData()
        self.kp, self.kd = float(kp), float(kd)
        self.position_limit = np.asarray(self.model.upperPositionLimit)
        self.velocity_limit = np.asarray(self.model.velocityLimit)
        self.effort_limit = np.asarray(self.model.effortLimit)

    def vendor_friction(self, dq):
        """The vendor's friction estimate used as feed-forward: 80 % of the true viscous and
        Coulomb coefficients, sign smoothed over 0.01 rad/s."""
        fx = self.effects
        return 0.8 * (np.asarray(fx.viscous) * dq + np.asarray(fx.coulomb) * np.tanh(dq / 0.01))

    def payload_torque(self, q, dq, ddq):
        """The payload's joint torque rnea_with − rnea_without at states (T, 7): the external
        torque is its negative, τ_ext = −payload_torque (zero without a payload)."""
        pin = self._pin
        q, dq, ddq = (np.atleast_2d(np.asarray(a, dtype=np.float64)) for a in (q, dq, ddq))
        if self.payload is None:
            return np.zeros_like(q)
        d0 = self.bare_model.createData()
        return np.stack(
            [pin.rnea(self.model, self.data, a, b, c) - pin.rnea(self.bare_model, d0, a, b, c) for a, b, c in zip(q, dq, ddq)]
        )

    # --- models ---
    def true_rigid_body(self) -> PinocchioRobot:
        """The true rigid-body part (pinocchio, no friction)."""
        return PinocchioRobot(self.model)

    def vendor(self) -> PinocchioRobot:
        """The vendor model (pinocchio, no friction); its ``urdf`` is the shipped iiwa14
        description (same kinematics), so models identified on it can be saved."""
        from pathlib import Path

        robot = PinocchioRobot(self.vendor_model)
        robot.urdf = Path(urdf_path("iiwa14")).read_text()
        return robot

    def vendor_chain(self):
        """The vendor model as a JAX :class:`RigidBodyChain` (no friction)."""
        return chain_from_pinocchio(self.vendor_model)

    def true_torque_fn(self):
        """The true inverse dynamics (rigid body + friction at q̇ + ripple) as a jittable JAX
        function of one sample (for Lipschitz constants and bounds)."""
        import jax.numpy as jnp

        chain = chain_from_pinocchio(self.model)
        fx = self.effects

        def torque(q, dq, ddq):
            return chain.torque(q, dq, ddq) + friction_torque(dq, fx, jnp) + ripple_torque(q, dq, fx, jnp)

        return torque

    def components(self, q, dq, ddq) -> dict:
        """True torque components at states (T, 7): inertial M q̈, Coriolis C q̇, gravity g,
        friction τ_f(q̇), ripple τ_r and their sum ``total`` (NumPy, pinocchio)."""
        pin, m, d = self._pin, self.model, self.data
        q, dq, ddq = (np.atleast_2d(np.asarray(a, dtype=np.float64)) for a in (q, dq, ddq))
        T = len(q)
        out = {k: np.empty((T, 7)) for k in ("inertial", "coriolis", "gravity")}
        z = np.zeros(7)
        for k in range(T):
            g = pin.computeGeneralizedGravity(m, d, q[k])
            out["gravity"][k] = g
            out["coriolis"][k] = pin.rnea(m, d, q[k], dq[k], z) - g
            out["inertial"][k] = pin.rnea(m, d, q[k], z, ddq[k]) - g
        out["friction"] = friction_torque(dq, self.effects)
        out["ripple"] = ripple_torque(q, dq, self.effects)
        out["total"] = sum(out[k] for k in ("inertial", "coriolis", "gravity", "friction", "ripple"))
        return out

    # --- simulation ---
    def simulate(self, t, q_ref, dq_ref, ddq_ref, *, tau_ext=None, seed: int = 0, cutoff_hz: float = 20.0, progress: bool = False) -> dict:
        """Track a reference with computed torque on the vendor model; log like the real robot.

        Args:
            t: (T,) uniformly spaced time stamps [s] (1 kHz for the paper's set-up).
            q_ref, dq_ref, ddq_ref: (T, 7) reference.
            tau_ext: optional (T, 7) external joint torque acting on the arm [Nm].
            seed: seed of the sensor noise.
            cutoff_hz: cut-off of the zero-phase Butterworth filter used to differentiate q.

        Returns:
            dict of arrays: measured ``t, q, dq, ddq, tau`` (the logged signals) and the
            simulator's own ``q_true, dq_true, ddq_true, dq_next_true, tau_motor`` (applied motor
            torque), ``tau_ext``, plus ``saturation`` (max |τ_m|/effort limit). With drive
            effects (:meth:`IiwaEffects.with_drive_effects`), also ``friction_scale``,
            ``coulomb_effective`` and ``presliding`` (:class:`_DriveState`), and the logged
            ``tau`` lags by ``torque_delay_s``.
        """
        pin, m, d, mv, dv = self._pin, self.model, self.data, self.vendor_model, self.vendor_data
        t = np.asarray(t, dtype=np.float64)
        T = len(t)
        q_ref, dq_ref, ddq_ref = (np.asarray(a, dtype=np.float64) for a in (q_ref, dq_ref, ddq_ref))
        for name, a in (("q_ref", q_ref), ("dq_ref", dq_ref), ("ddq_ref", ddq_ref)):
            if a.shape != (T, 7):
                raise ValueError(f"{name} must have shape ({T}, 7) to match t, got {a.shape}")
        Ts = float(t[1] - t[0])
        if not np.allclose(np.diff(t), Ts, rtol=1e-6, atol=1e-12):
            raise ValueError("t must be uniformly spaced (the simulator runs at a fixed rate)")
        ext = np.zeros((T, 7)) if tau_ext is None else np.asarray(tau_ext, dtype=np.float64)
        fx = self.effects
        q, dq = q_ref[0].copy(), dq_ref[0].copy()
        a_prev = np.zeros(7)
        Q, DQ, DDQ, DQN, TAU = (np.empty((T, 7)) for _ in range(5))
        feed_forward = self.vendor_friction(dq_ref)  # it depends on the reference only
        lower = np.tril_indices(7, -1)
        drive = _DriveState(fx, T, Ts) if fx.has_drive_effects else None
        t0 = time.perf_counter()
        for k in range(T):
            a_cmd = ddq_ref[k] + self.kp * (q_ref[k] - q) + self.kd * (dq_ref[k] - dq)
            tau = pin.rnea(mv, dv, q, dq, a_cmd) + feed_forward[k]
            M = np.array(pin.crba(m, d, q))
            M[lower] = M.T[lower]  # crba fills the upper triangle
            h = pin.nonLinearEffects(m, d, q, dq)
            rhs = tau + ext[k] - h - ripple_torque(q, dq, fx) - _stribeck_excess(dq, fx)
            if drive is None:
                a = _implicit_acceleration(M, dq, rhs, Ts, fx, a_prev)
            else:
                dv_k, fc_k, hyst = drive.before(k, t[k] - t[0], tau)
                a = _implicit_acceleration(M, dq, rhs - hyst, Ts, fx, a_prev, dv=dv_k, fc=fc_k)
            a_prev = a
            Q[k], DQ[k], DDQ[k], TAU[k] = q, dq, a, tau
            dq = dq + Ts * a
            q = q + Ts * dq
            DQN[k] = dq
            if drive is not None:
                drive.after(Ts * dq)
            if not np.all(np.isfinite(q)):
                raise FloatingPointError(f"simulation diverged at t = {t[k]:.3f} s")
            if progress and k and k % 10000 == 0:
                print(f"  [iiwa sim] {t[k]:.0f} s of {t[-1]:.0f} s ({time.perf_counter() - t0:.1f} s)", flush=True)
        rng = np.random.default_rng(seed)
        res = fx.encoder_resolution
        q_meas = np.round(Q / res) * res
        lag = int(round(fx.torque_delay_s / Ts))
        logged = TAU if lag == 0 else np.concatenate([np.repeat(TAU[:1], lag, axis=0), TAU[:-lag]])  # τ lags q by `lag` samples
        tau_meas = logged + np.asarray(fx.sensor_offset) + fx.sensor_noise_std * rng.standard_normal((T, 7))
        dq_f, ddq_f = differentiate(t, q_meas, cutoff_hz=cutoff_hz)
        extra = {} if drive is None else drive.record()
        return extra | {
            "t": t,
            "q": q_meas,
            "dq": dq_f,
            "ddq": ddq_f,
            "tau": tau_meas,
            "q_true": Q,
            "dq_true": DQ,
            "ddq_true": DDQ,
            "dq_next_true": DQN,
            "tau_motor": TAU,
            "tau_ext": ext,
            "saturation": float(np.max(np.abs(TAU) / self.effort_limit)),
        }


class _DriveState:
    """The simulator's drive effects along one run (:class:`IiwaEffects`): the friction
    coefficients of each step (thermal warm-up, load-dependent Coulomb on the step's motor
    torque) and the Dahl pre-sliding state z with its torque k_z z, z advanced exactly for the
    step's Δq: z ← s z_max + (z − s z_max) e^{−|Δq|/z_max}, s = sign Δq (bounded by z_max)."""

    def __init__(self, fx: IiwaEffects, T: int, Ts: float):
        a = fx.arrays
        self.fx, self.a = fx, a
        self.zmax = np.asarray(a["presliding_limit"], dtype=np.float64)
        on = self.zmax > 0
        self.kz = np.where(on, np.asarray(a["presliding_torque"]) / np.where(on, self.zmax, 1.0), 0.0)
        self.z = np.zeros(7)
        self.scale, self.coulomb, self.hyst = np.ones(T), np.empty((T, 7)), np.zeros((T, 7))

    def before(self, k, t_run, tau):
        fx, a = self.fx, self.a
        s = 1.0 - fx.thermal_drift * (1.0 - np.exp(-(fx.thermal_start_s + t_run) / fx.thermal_time_s))
        fc = s * a["coulomb"] + np.asarray(a["load_friction"]) * np.abs(tau)
        self.scale[k], self.coulomb[k], self.hyst[k] = s, fc, self.kz * self.z
        return s * a["viscous"], fc, self.hyst[k]

    def after(self, dq_step):
        on = self.zmax > 0
        sgn = np.sign(dq_step)
        zm = np.where(on, self.zmax, 1.0)
        self.z = np.where(on, sgn * zm + (self.z - sgn * zm) * np.exp(-np.abs(dq_step) / zm), 0.0)

    def record(self) -> dict:
        """Per sample: ``friction_scale`` (T,), the Coulomb level ``coulomb_effective`` and the
        pre-sliding torque ``presliding`` (T, 7) of each step (what the identity of
        :meth:`SimulatedIiwa.simulate` adds with drive effects)."""
        return {"friction_scale": self.scale, "coulomb_effective": self.coulomb, "presliding": self.hyst}


# ----------------------------------------------------------------------------- several runs
PARALLEL_MIN_STEPS = 200_000  # below this, worker start-up (a fresh interpreter each) costs more than it saves
_WORKER_SIMS: dict = {}  # in a worker process: the simulators built so far, by their parameters


def _params(sim: SimulatedIiwa) -> tuple:
    """What a worker rebuilds a simulator from."""
    return (sim.effects, sim.kp, sim.kd, sim.payload)


def _simulate_job(job):
    params, args, kwargs = job
    key = repr(params)
    if key not in _WORKER_SIMS:
        effects, kp, kd, payload = params
        _WORKER_SIMS[key] = SimulatedIiwa(effects, kp=kp, kd=kd, payload=payload)
    return _WORKER_SIMS[key].simulate(*args, **kwargs)


def n_cores() -> int:
    """The cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def _sims_for(sim, jobs) -> list:
    """One simulator per job: ``sim`` for all, or a list of them."""
    sims = list(sim) if isinstance(sim, (list, tuple)) else [sim] * len(jobs)
    if len(sims) != len(jobs):
        raise ValueError(f"{len(sims)} simulators for {len(jobs)} jobs.")
    return sims


def simulate_many(sim, jobs, *, workers: int | None = None) -> list[dict]:
    """``[sim.simulate(*args, **kwargs) for args, kwargs in jobs]``, the runs spread over worker
    processes (one per core, at most ``workers``) when they total at least ``PARALLEL_MIN_STEPS``
    samples. ``sim`` is one :class:`SimulatedIiwa` or a list of them, one per job. Each run is
    deterministic (its noise has its own seed), so the logs are the same either way; the workers
    rebuild the simulators from their parameters (``spawn``: safe beside JAX's threads in this
    process)."""
    jobs = [(tuple(a), dict(k)) for a, k in jobs]
    sims = _sims_for(sim, jobs)
    n = min(n_cores(), len(jobs), workers or n_cores())
    if n < 2 or sum(len(a[0]) for a, _ in jobs) < PARALLEL_MIN_STEPS:
        return [s.simulate(*a, **k) for s, (a, k) in zip(sims, jobs)]
    return list(_in_workers(_start_pool(n), sims, jobs, own_pool=True))


def iter_simulate_many(sim, jobs, *, workers: int | None = None) -> Iterator[dict]:
    """The logs of :func:`simulate_many` as an iterator, in the order of ``jobs``, for a caller
    that works on each log as it arrives: the worker processes start and every run is submitted
    when this is called, and by default there is one worker fewer than cores (the caller's
    process keeps one; at most ``workers``). With one core, or below ``PARALLEL_MIN_STEPS``
    samples, each run is simulated here when the iterator reaches it. The logs are the same
    either way."""
    jobs = [(tuple(a), dict(k)) for a, k in jobs]
    sims = _sims_for(sim, jobs)
    n = min(n_cores() - 1, len(jobs), workers or n_cores() - 1)
    if n < 1 or sum(len(a[0]) for a, _ in jobs) < PARALLEL_MIN_STEPS:
        return (s.simulate(*a, **k) for s, (a, k) in zip(sims, jobs))
    return _in_workers(_start_pool(n), sims, jobs, own_pool=True)


def _start_pool(n):
    """A pool of ``n`` spawned workers, or the OSError that prevents one."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    try:
        return ProcessPoolExecutor(n, mp_context=mp.get_context("spawn"), initializer=configure)  # float64 in every worker
    except OSError as exc:
        return exc


def _in_workers(pool, sims, jobs, *, own_pool: bool):
    """Submit every job to ``pool`` now; iterate over the logs in job order. Without worker
    processes (``pool`` is the OSError: a sandbox without ``/dev/shm``), or when they fail, the
    runs not delivered yet are simulated in this process. ``own_pool``: shut the pool down at
    the end (else it is a :class:`SimulationStream`'s)."""
    futures = _submit(pool, sims, jobs)
    if not isinstance(futures, list):
        return _here(sims, jobs, futures)
    return _collect(pool if own_pool else None, futures, sims, jobs)


def _submit(pool, sims, jobs):
    """The futures of the runs submitted to ``pool``, or the exception that prevented it."""
    if isinstance(pool, OSError):
        return pool
    try:
        return [pool.submit(_simulate_job, (_params(s), a, k)) for s, (a, k) in zip(sims, jobs)]
    except (OSError, RuntimeError) as exc:  # RuntimeError: a pool already shut down
        return exc


def _here(sims, jobs, exc):
    print(f"  [iiwa sim] worker processes unavailable ({type(exc).__name__}: {exc}); simulating the {len(jobs)} runs here", flush=True)
    for s, (a, k) in zip(sims, jobs):
        yield s.simulate(*a, **k)


def _collect(pool, futures, sims, jobs):
    """The workers' logs in job order; an own pool is shut down when the iterator ends or is
    dropped (and the runs not taken are cancelled). A broken pool (a worker killed) leaves the
    remaining runs to this process."""
    done = 0
    try:
        for f in futures:
            try:
                log = f.result()
            except (OSError, BrokenProcessPool) as exc:
                yield from _here(sims[done:], jobs[done:], exc)
                return
            done += 1
            yield log
    finally:
        for f in futures[done:]:
            f.cancel()
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)


class SimulationStream:
    """Worker processes (one fewer than cores) that simulate runs submitted ahead of the code that
    uses them: :meth:`add` submits a named group of runs now, :meth:`take` returns their logs in
    order as they arrive. ``lgp demo`` opens one after its first stage, so that the later
    stages' runs are simulated while the stages before them work. The logs equal
    ``sim.simulate``'s."""

    def __init__(self, workers: int | None = None):
        self.workers = max(1, min(n_cores() - 1, workers or n_cores() - 1))
        self._pool = None
        self._groups: dict = {}
        self._futures: list = []  # everything submitted, for idle()

    def add(self, key: str, sim, jobs) -> None:
        """Submit the runs ``jobs`` (``(args, kwargs)`` of ``sim.simulate``; ``sim`` one simulator
        or one per job) under ``key``."""
        jobs = [(tuple(a), dict(k)) for a, k in jobs]
        sims = _sims_for(sim, jobs)
        futures = _submit(self._started_pool(), sims, jobs)
        if isinstance(futures, list):
            self._futures += futures
            self._groups[key] = _collect(None, futures, sims, jobs)
        else:
            self._groups[key] = _here(sims, jobs, futures)

    def _started_pool(self):
        """The worker pool, started on first use (or the OSError that prevented it)."""
        if self._pool is None:
            self._pool = _start_pool(self.workers)
        return self._pool

    def idle(self) -> bool:
        """Whether the workers exist and have finished everything submitted so far."""
        self._futures = [f for f in self._futures if not f.done()]
        return self._pool is not None and not isinstance(self._pool, OSError) and not self._futures

    def __contains__(self, key) -> bool:
        return key in self._groups

    def submit(self, fn, *args):
        """Other picklable work for the workers (queued after the runs submitted before it): a
        ``concurrent.futures.Future``, or ``None`` without worker processes (take its result
        with :func:`result_or_here`)."""
        pool = self._started_pool()
        if isinstance(pool, OSError):
            return None
        try:
            f = pool.submit(fn, *args)
        except (OSError, RuntimeError):
            return None
        self._futures.append(f)
        return f

    def take(self, key: str) -> Iterator[dict]:
        """The logs of the runs added under ``key``, in order (each waits for its run)."""
        return self._groups.pop(key)

    def close(self) -> None:
        """Cancel the runs not taken and stop the workers."""
        while self._groups:
            self._groups.popitem()[1].close()
        if self._pool is not None and not isinstance(self._pool, OSError):
            self._pool.shutdown(wait=True, cancel_futures=True)
        self._pool = None


def prefetch(stream: SimulationStream | None, key: str, sim, jobs) -> None:
    """Submit runs to ``stream`` under ``key`` for a later :func:`simulations` (nothing without a
    stream)."""
    if stream is not None and key not in stream:
        stream.add(key, sim, jobs)


def simulations(key: str, sim, jobs, *, stream: SimulationStream | None = None, all_cores: bool = False) -> Iterator[dict]:
    """The logs of ``jobs`` in order: with a ``stream``, those prefetched under ``key`` (or
    submitted to it now); else :func:`iter_simulate_many` (worker processes for large groups,
    else here), or with ``all_cores`` (a caller that waits for every log) :func:`simulate_many`
    on every core."""
    if stream is not None:
        prefetch(stream, key, sim, jobs)
        return stream.take(key)
    return iter(simulate_many(sim, jobs)) if all_cores else iter_simulate_many(sim, jobs)


def result_or_here(future, fn, *args):
    """``future.result()`` of work given to a :meth:`SimulationStream.submit` as ``fn(*args)``;
    ``fn(*args)`` in this process when the worker failed (or there was no worker: ``future``
    ``None``)."""
    if future is not None:
        try:
            return future.result()
        except (OSError, BrokenProcessPool):
            pass
    return fn(*args)


def _study_key(name: str, st) -> str:
    return f"{name} {st.cfg!r}"


def prefetch_study_runs(stream: SimulationStream | None, name: str, st, sim, jobs) -> None:
    """:func:`prefetch` of a study's runs, keyed by ``name`` and the configuration of ``st`` (an
    :func:`~lagrangian_gp.studies.iiwa_identification.iiwa_study`), as :func:`study_simulations`
    takes them."""
    prefetch(stream, _study_key(name, st), sim, jobs)


def study_simulations(name: str, st, sim, jobs, *, stream: SimulationStream | None = None) -> Iterator[dict]:
    """:func:`simulations` of a study's runs (those of :func:`prefetch_study_runs` when prefetched)."""
    return simulations(_study_key(name, st), sim, jobs, stream=stream)
