# SPDX-License-Identifier: MIT
"""Robot models: the :class:`AbstractRobot` interface, analytic test robots, JAX rigid-body
chains built from a URDF, the PCC soft arm, and a pinocchio wrapper (NumPy ground truth)."""

from .analytic import Pendulum as Pendulum
from .analytic import TwoLinkArm as TwoLinkArm
from .base import AbstractRobot as AbstractRobot
from .lumped import LumpedArm as LumpedArm
from .lumped import fit_lumped as fit_lumped
from .pcc import PCCSoftArm as PCCSoftArm
from .pinocchio_robot import SHIPPED_URDFS as SHIPPED_URDFS
from .pinocchio_robot import PinocchioRobot as PinocchioRobot
from .pinocchio_robot import urdf_path as urdf_path
from .rigid_body import AbstractSerialChain as AbstractSerialChain
from .rigid_body import ParametricChain as ParametricChain
from .rigid_body import RigidBodyChain as RigidBodyChain
from .rigid_body import chain_from_pinocchio as chain_from_pinocchio
from .rigid_body import chain_from_urdf as chain_from_urdf

__all__ = [
    "LumpedArm",
    "fit_lumped",
    "AbstractRobot",
    "AbstractSerialChain",
    "ParametricChain",
    "PCCSoftArm",
    "Pendulum",
    "PinocchioRobot",
    "RigidBodyChain",
    "SHIPPED_URDFS",
    "TwoLinkArm",
    "chain_from_pinocchio",
    "chain_from_urdf",
    "urdf_path",
]
