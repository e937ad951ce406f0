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
