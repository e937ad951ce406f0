# SPDX-License-Identifier: MIT
"""Baselines the L-GP is compared with: the SE-GP (a black-box GP per joint), parametric
identification (LS and physically consistent LS on the rigid-body regressor) and DeLaN (a
Lagrangian neural network; training needs the ``delan`` extra)."""

from .delan import DeLaN as DeLaN
from .delan import fit_delan as fit_delan
from .identification import IdentifiedModel as IdentifiedModel
from .identification import least_squares as least_squares
from .identification import lmi_least_squares as lmi_least_squares
from .identification import load_friction_check as load_friction_check
from .identification import delay_confirmation as delay_confirmation
from .identification import held_out_rms as held_out_rms
from .identification import presliding_check as presliding_check
from .identification import physically_consistent_least_squares as physically_consistent_least_squares
from .identification import pseudo_inertia as pseudo_inertia
from .identification import pseudo_inertia_expression as pseudo_inertia_expression
from .identification import ripple_periods as ripple_periods
from .identification import stacked_regressor as stacked_regressor
from .segp import SEGP as SEGP
from .segp import condition_segp as condition_segp
from .segp import fit_segp as fit_segp

__all__ = [
    "DeLaN",
    "IdentifiedModel",
    "SEGP",
    "condition_segp",
    "fit_delan",
    "fit_segp",
    "least_squares",
    "lmi_least_squares",
    "load_friction_check",
    "presliding_check",
    "held_out_rms",
    "delay_confirmation",
    "physically_consistent_least_squares",
    "pseudo_inertia",
    "pseudo_inertia_expression",
    "ripple_periods",
    "stacked_regressor",
]
