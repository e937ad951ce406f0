# SPDX-License-Identifier: MIT
r"""lagrangian_gp: physically consistent Lagrangian-GP robot models and momentum observers.

Read this first:

* :func:`fit` turns joint data ``(q, dq, ddq, tau)`` of shape (D, n_dof) into a
  :class:`LagrangianGP`, the posterior of paper eq. (13), whose methods give
  ``torque`` (mean + covariance), ``mass_matrix``, ``coriolis_matrix``, ``gravity``,
  ``friction``, energies and ``forward_dynamics``; :func:`load` / ``model.save``.
* :func:`fit_sparse` learns a :class:`SparseLagrangianGP` (same interface) from every sample
  of a long log, through inducing variables of the latent energies (:mod:`lagrangian_gp.sparse`).
* :mod:`lagrangian_gp.mechanics` holds the one Euler-Lagrange operator used everywhere.
* :mod:`lagrangian_gp.kernels` holds the latent energy kernels and the functionals.
* :mod:`lagrangian_gp.robots` holds analytic robots, a JAX rigid-body chain from URDF and a
  pinocchio wrapper for ground truth.

JAX runs in float64: importing this package enables ``jax_enable_x64``.
"""

import jax as _jax

_jax.config.update("jax_enable_x64", True)

from ._io import load as load  # noqa: E402
from ._model import Gaussian as Gaussian  # noqa: E402
from ._model import LagrangianGP as LagrangianGP  # noqa: E402
from ._model import condition as condition  # noqa: E402
from .fit import fit as fit  # noqa: E402
from .kernels import KernelConfig as KernelConfig  # noqa: E402
from .sparse import SparseLagrangianGP as SparseLagrangianGP  # noqa: E402
from .sparse import fit_sparse as fit_sparse  # noqa: E402

__version__ = "0.1.0"

__all__ = ["Gaussian", "KernelConfig", "LagrangianGP", "SparseLagrangianGP", "condition", "fit", "fit_sparse", "load"]
