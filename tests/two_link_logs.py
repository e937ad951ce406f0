# SPDX-License-Identifier: MIT
"""Logs of the shipped two-link URDF (with viscous friction) that tests make themselves."""

import jax
import numpy as np

from lagrangian_gp.robots import chain_from_urdf, urdf_path

URDF = urdf_path("two_link")


def multisine_motion(T, rate, seed):
    """``(t, q, dq, ddq, tau)``: a multi-sine per joint (3 frequencies, random phases, so q, q̇, q̈
    are not collinear) at ``rate`` Hz for ``T`` s, and the exact torque of the two-link chain
    with viscous friction [0.5, 0.3] Nm s/rad (inside PC-LS's model class)."""
    robot = chain_from_urdf(URDF, viscous=[0.5, 0.3])
    rng = np.random.default_rng(seed)
    t = np.arange(int(T * rate)) / rate
    w = 2 * np.pi * np.array([[0.2, 0.55, 1.1], [0.3, 0.7, 1.3]])
    a = np.array([[0.5, 0.25, 0.1], [0.5, 0.25, 0.1]])
    ph = rng.uniform(0, 2 * np.pi, w.shape)
    arg = w[None] * t[:, None, None] + ph[None]
    q = np.sum(a * np.sin(arg), -1)
    dq = np.sum(a * w * np.cos(arg), -1)
    ddq = -np.sum(a * w**2 * np.sin(arg), -1)
    return t, q, dq, ddq, np.asarray(jax.vmap(robot.torque)(q, dq, ddq)), rng


def exact_motor_torque(robot, q, dq, tau_ext, Ts):
    """The motor torque for which p_k − p_{k−1} = Ts(τ_m,k + τ_ext,k − η_k) exactly (p = M q̇,
    η = g + friction − Cᵀq̇): a momentum observer's residual is then r_k = r_{k−1} + Ts K
    (τ_ext,k − r_{k−1}), with nothing of the model's error in it."""
    M = np.asarray(jax.vmap(robot.mass_matrix)(q))
    C = np.asarray(jax.vmap(robot.coriolis_matrix)(q, dq))
    rest = np.asarray(jax.vmap(robot.gravity)(q)) + np.asarray(jax.vmap(robot.friction)(dq))
    p = np.einsum("tij,tj->ti", M, dq)
    eta = rest - np.einsum("tji,tj->ti", C, dq)
    tau_m = np.zeros_like(q)
    tau_m[1:] = (p[1:] - p[:-1]) / Ts + eta[1:] - tau_ext[1:]
    return tau_m

