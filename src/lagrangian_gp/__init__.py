# SPDX-License-Identifier: MIT
r"""lagrangian_gp: physically consistent Lagrangian-GP robot models and momentum observers.

Read this first (the layers, bottom to top; ``docs/theory.md`` has the mathematics):

* :mod:`~lagrangian_gp.mechanics`: the one Euler-Lagrange operator used everywhere.
* :mod:`~lagrangian_gp.robots`: robot models - analytic arms, a JAX rigid-body chain from a
  URDF, the PCC soft arm, and a pinocchio wrapper for ground truth.
* :mod:`~lagrangian_gp.kernels`: the latent energy kernels, the functionals that observe them,
  and closed forms of the hot blocks.
* :mod:`~lagrangian_gp.posterior`: :class:`LagrangianGP` (exact, paper eq. 13) and
  :class:`SparseLagrangianGP` (inducing variables, whole logs), both answering ``torque`` (mean +
  covariance), ``mass_matrix``, ``coriolis_matrix``, ``gravity``, ``friction``, energies and
  ``forward_dynamics``.
* :func:`fit` / :func:`fit_sparse` (:mod:`~lagrangian_gp.fitting`): data -> fitted posterior.
* :mod:`~lagrangian_gp.baselines`: the SE-GP and LS / physically consistent LS identification.
* :mod:`~lagrangian_gp.bounds`, :mod:`~lagrangian_gp.observers`: error bounds and momentum
  observers.
* :func:`load` / ``model.save`` (:mod:`~lagrangian_gp.io`); :mod:`~lagrangian_gp.workflow` and
  the ``lgp`` command for logged data.

Every fitted model follows one protocol (:class:`~lagrangian_gp.protocol.AbstractTorqueModel`).
JAX must run in float64: call :func:`configure` once after importing the package (it enables
``jax_enable_x64`` and JAX's persistent compilation cache in ``~/.cache/lagrangian_gp/jax``;
``LAGRANGIAN_GP_CACHE_DIR`` moves it, ``=off`` disables it). Importing changes nothing.
"""

from ._config import configure as configure  # noqa: E402

from . import errors as errors  # noqa: E402
from ._version import __version__ as __version__  # noqa: E402
from .fitting import fit as fit  # noqa: E402
from .fitting import fit_sparse as fit_sparse  # noqa: E402
from .io import load as load  # noqa: E402
from .kernels import KernelConfig as KernelConfig  # noqa: E402
from .posterior import AbstractPosterior as AbstractPosterior  # noqa: E402
from .posterior import ConstantNoise as ConstantNoise  # noqa: E402
from .posterior import LagrangianGP as LagrangianGP  # noqa: E402
from .posterior import LagrangianPrior as LagrangianPrior  # noqa: E402
from .posterior import SparseLagrangianGP as SparseLagrangianGP  # noqa: E402
from .posterior import condition as condition  # noqa: E402
from .protocol import AbstractTorqueModel as AbstractTorqueModel  # noqa: E402
from .protocol import Gaussian as Gaussian  # noqa: E402
from .data.logs import RobotLog as RobotLog  # noqa: E402


def __getattr__(name):
    """``fit_logs``, the CLI's fitting pipeline (:func:`lagrangian_gp.workflow.fit_logs`), loaded
    on first use: the workflow imports every stage of the package."""
    if name == "fit_logs":
        from .workflow import fit_logs

        return fit_logs
    raise AttributeError(f"module 'lagrangian_gp' has no attribute {name!r}")


__all__ = [
    "configure",
    "AbstractPosterior",
    "AbstractTorqueModel",
    "ConstantNoise",
    "Gaussian",
    "KernelConfig",
    "LagrangianGP",
    "LagrangianPrior",
    "RobotLog",
    "SparseLagrangianGP",
    "condition",
    "errors",
    "fit",
    "fit_sparse",
    "fit_logs",
    "load",
]
