# SPDX-License-Identifier: MIT
"""Robot models: the :class:`AbstractRobot` interface, analytic test robots, a JAX rigid-body
chain built from a URDF, and a pinocchio wrapper (NumPy ground truth)."""

from .analytic import Pendulum as Pendulum
from .analytic import TwoLinkArm as TwoLinkArm
from .base import AbstractRobot as AbstractRobot
from .rigid_body import ParametricChain as ParametricChain
from .rigid_body import PinocchioRobot as PinocchioRobot
from .rigid_body import RigidBodyChain as RigidBodyChain
from .rigid_body import chain_from_pinocchio as chain_from_pinocchio
from .rigid_body import chain_from_urdf as chain_from_urdf
from .rigid_body import urdf_path as urdf_path

__all__ = [
    "AbstractRobot",
    "ParametricChain",
    "Pendulum",
    "PinocchioRobot",
    "RigidBodyChain",
    "TwoLinkArm",
    "chain_from_pinocchio",
    "chain_from_urdf",
    "urdf_path",
]
