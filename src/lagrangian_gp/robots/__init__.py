# SPDX-License-Identifier: MIT
"""Robot models: the :class:`AbstractRobot` interface, analytic test robots, a JAX rigid-body
chain built from a URDF, and a pinocchio wrapper (NumPy ground truth)."""

from .analytic import Pendulum as Pendulum
from .analytic import TwoLinkArm as TwoLinkArm
from .base import AbstractRobot as AbstractRobot

__all__ = ["AbstractRobot", "Pendulum", "TwoLinkArm"]
