# SPDX-License-Identifier: MIT
"""L-GP posteriors: the exact one (:class:`LagrangianGP`) and the sparse one
(:class:`SparseLagrangianGP`), both :class:`AbstractPosterior`, and the prior they condition
(:class:`LagrangianPrior`, with its noise model :class:`AbstractNoise`)."""

from .base import AbstractPosterior as AbstractPosterior
from .base import ClosedFormWeights as ClosedFormWeights
from .exact import LagrangianGP as LagrangianGP
from .exact import condition as condition
from .noise import AbstractNoise as AbstractNoise
from .noise import ConstantNoise as ConstantNoise
from .noise import StateNoise as StateNoise
from .noise import noise_blocks as noise_blocks
from .noise import prior_torque as prior_torque
from .prior import LagrangianPrior as LagrangianPrior
from .sparse import InducingSizes as InducingSizes
from .sparse import SparseLagrangianGP as SparseLagrangianGP
from .sparse import condition_sparse as condition_sparse
from .sparse import select_inducing as select_inducing

__all__ = [
    "AbstractPosterior",
    "AbstractNoise",
    "ConstantNoise",
    "StateNoise",
    "ClosedFormWeights",
    "LagrangianPrior",
    "LagrangianGP",
    "SparseLagrangianGP",
    "InducingSizes",
    "condition",
    "condition_sparse",
    "select_inducing",
    "noise_blocks",
    "prior_torque",
]
