# SPDX-License-Identifier: MIT
"""Data stage: excitation trajectories and the signal processing of logged robot data."""

from .excitation import FourierTrajectory as FourierTrajectory
from .excitation import design_excitation as design_excitation
from .preprocess import differentiate as differentiate

__all__ = ["FourierTrajectory", "design_excitation", "differentiate"]
