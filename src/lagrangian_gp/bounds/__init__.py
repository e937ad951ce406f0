# SPDX-License-Identifier: MIT
r"""Probabilistic model-error bounds for (multi-output) GPs: paper Sec. III, App. A-D.

* :mod:`~lagrangian_gp.bounds.scaling`: β of eqs. (14)/(16) in log space, covering numbers, and
  Lederer et al.'s β_L (NeurIPS 2019) for comparison;
* :mod:`~lagrangian_gp.bounds.forms`: the three bound forms (ellipsoid, λ_max - valid, the
  default - and the paper's printed λ_min form, not valid) and Lemma 2's pieces;
* :mod:`~lagrangian_gp.bounds.model`: Lemma 2's constants of a fitted exact L-GP, bounds along
  trajectories and the derivative bound of App. C.

See ``docs/theory.md``, "Error bounds", for the statements and the corrections to the paper.
"""

from .scaling import log_upper_gamma_regularized as log_upper_gamma_regularized
from .scaling import beta as beta
from .scaling import beta_finite as beta_finite
from .scaling import log_covering_ball as log_covering_ball
from .scaling import log_covering_box as log_covering_box
from .scaling import lederer_beta as lederer_beta
from .scaling import check_probability as check_probability
from .forms import BoundForm as BoundForm
from .forms import bound_radius as bound_radius
from .forms import ellipsoid_statistic as ellipsoid_statistic
from .forms import modulus_of_continuity as modulus_of_continuity
from .forms import lipschitz_posterior_mean as lipschitz_posterior_mean
from .forms import lemma2_bound as lemma2_bound
from .forms import lederer_gamma as lederer_gamma
from .forms import per_dimension_bound as per_dimension_bound
from .model import BoundConstants as BoundConstants
from .model import kernel_lipschitz as kernel_lipschitz
from .model import kernel_max_fro as kernel_max_fro
from .model import inverse_gram_fro as inverse_gram_fro
from .model import torque_lipschitz as torque_lipschitz
from .model import model_bound_constants as model_bound_constants
from .model import trajectory_bound as trajectory_bound
from .model import torque_jacobian_distribution as torque_jacobian_distribution
from .model import derivative_bound as derivative_bound
from .model import derivative_bound_along as derivative_bound_along

__all__ = ["log_upper_gamma_regularized", "beta", "beta_finite", "log_covering_ball", "log_covering_box", "lederer_beta", "check_probability", "BoundForm", "bound_radius", "ellipsoid_statistic", "modulus_of_continuity", "lipschitz_posterior_mean", "lemma2_bound", "lederer_gamma", "per_dimension_bound", "BoundConstants", "kernel_lipschitz", "kernel_max_fro", "inverse_gram_fro", "torque_lipschitz", "model_bound_constants", "trajectory_bound", "torque_jacobian_distribution", "derivative_bound", "derivative_bound_along"]
