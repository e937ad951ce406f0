# SPDX-License-Identifier: MIT
r"""Pre-sliding friction: a joint friction with a history state (Dahl's model).

Near a reversal of the motion a geared drive's friction does not jump with the sign of the
velocity: it builds up over a small displacement after the reversal (pre-sliding), so it
depends on the path since the last reversal, not on the velocity of the instant. Per joint,
with the normalised state h ∈ [−1, 1] (the Dahl state divided by its limit z_max),

.. math:: \frac{dh}{dq} = \frac{1}{z_{\max}}\big(\mathrm{sign}(\dot q) - h\big), \qquad
          \tau_h = F\,h,

solved exactly over a step of displacement Δq (the sign is constant along it):
h ← s + (h − s) e^{−|Δq|/z_max}, s = sign Δq. The state is computed causally from the logged
positions (:func:`presliding_state`) and travels with each sample; a momentum observer carries it
in its state (:meth:`PreslidingFriction.step`). F ≥ 0 is the friction at saturation [Nm], z_max the
pre-sliding displacement [rad].

**Passivity.** With the storage V = ½ F z_max h² ≤ ½ F z_max, the work the term absorbs over any
motion is at least V(end) − V(start) (Dahl's model is dissipative up to what it stores): along
a step the state moves toward s, so F h_k Δq_k (the torque at the end of the step times the
step) is at least the exact work ∫F h dq, which is V_k − V_{k−1} plus F ∫h²|dq| ≥ 0.
(``tests/test_presliding.py`` checks Σ_k F h_k Δq_k ≥ V_N − V_0 on random motions.)
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["PreslidingFriction", "presliding_state", "presliding_step", "PRESLIDING_LIMITS"]

PRESLIDING_LIMITS = (3e-5, 1e-4, 3e-4, 1e-3, 3e-3)
"""The pre-sliding displacements z_max [rad] the identification rule chooses from (half-decade
steps over the range geared robot joints show: a few hundredths to a few tenths of a degree)."""


def presliding_step(h, dq_step, limit):
    """The state after a step of displacement ``dq_step`` (exact for the Dahl law; a zero step
    keeps it): ``s + (h − s) exp(−|Δq|/z_max)``, s = sign Δq. Broadcasts over joints."""
    s = jnp.sign(dq_step)
    return s + (h - s) * jnp.exp(-jnp.abs(dq_step) / limit)


def presliding_state(q, limit, h0=None) -> np.ndarray:
    """The normalised pre-sliding state h (T, n) along a log's positions ``q`` (T, n) [rad],
    computed causally: h_0 = ``h0`` (default 0: the history before the log is unknown) and h_k
    after the step from q_{k−1} to q_k. ``limit``: z_max per joint (n,) or one value [rad]."""
    q = np.asarray(q, dtype=np.float64)
    if q.ndim != 2 or not np.all(np.isfinite(q)):
        raise ValueError(f"presliding_state needs finite positions of shape (T, n), got shape {q.shape}")
    lim = np.broadcast_to(np.asarray(limit, dtype=np.float64), (q.shape[1],))
    if not np.all(lim > 0):
        raise ValueError(f"the pre-sliding limit z_max must be positive per joint, got {lim.tolist()}")
    h = np.zeros(q.shape[1]) if h0 is None else np.asarray(h0, dtype=np.float64)
    hs = _scan_states(jnp.asarray(h), jnp.asarray(np.diff(q, axis=0)), jnp.asarray(lim))
    return np.concatenate([h[None], np.asarray(hs)], axis=0)


@jax.jit
def _scan_states(h0, steps, limit):
    """The states after each step (one compiled program per log shape)."""

    def body(h, d):
        h = presliding_step(h, d, limit)
        return h, h

    return jax.lax.scan(body, h0, steps)[1]


class PreslidingFriction(eqx.Module):
    """The pre-sliding friction term τ_h = F h of every joint (module docstring).

    Fields: ``force`` (n,) F ≥ 0 [Nm], the friction at saturation; ``limit`` (n,) z_max > 0 [rad],
    the displacement over which it builds up after a reversal.
    """

    force: jax.Array
    limit: jax.Array

    def __init__(self, force, limit):
        force = jnp.asarray(force, dtype=jnp.result_type(float))
        limit = jnp.broadcast_to(jnp.asarray(limit, dtype=force.dtype), force.shape)
        f, z = np.asarray(force), np.asarray(limit)
        if force.ndim != 1 or not (np.all(np.isfinite(f)) and np.all(f >= 0) and np.all(np.isfinite(z)) and np.all(z > 0)):
            raise ValueError(f"pre-sliding friction needs forces F >= 0 and limits z_max > 0 per joint, got F = {f.tolist()}, "
                             f"z_max = {z.tolist()}")
        self.force, self.limit = force, limit

    @property
    def n_dof(self) -> int:
        return int(self.force.shape[0])

    def state(self, q, h0=None) -> np.ndarray:
        """The state h (T, n) along a log's positions (:func:`presliding_state`)."""
        return presliding_state(q, np.asarray(self.limit), h0)

    def step(self, h, q_prev, q):
        """The state after the step from ``q_prev`` to ``q`` (traceable: an observer's update)."""
        return presliding_step(h, q - q_prev, self.limit)

    def log_torque(self, q) -> np.ndarray:
        """τ_h (T, n) along a log's positions ``q`` (T, n): the torque at the log's own states
        (:meth:`state`, h = 0 at the first row)."""
        return np.asarray(self.torque(self.state(q)))

    def torque(self, h):
        """τ_h = F h [Nm] at states h (..., n)."""
        h = jnp.asarray(h)
        return jnp.broadcast_to(self.force, h.shape) * h

    def stored_energy(self, h):
        """V = ½ F z_max h² summed over the joints [J]: what the term can give back at most."""
        h = jnp.asarray(h)
        return 0.5 * jnp.sum(jnp.broadcast_to(self.force * self.limit, h.shape) * h**2, axis=-1)

    def to_dict(self) -> dict:
        return {"force_Nm": np.asarray(self.force).tolist(), "limit_rad": np.asarray(self.limit).tolist()}
