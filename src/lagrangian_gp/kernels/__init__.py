# SPDX-License-Identifier: MIT
r"""Kernels of the L-GP: the latent GPs' covariance functions, the functionals that observe them,
and closed forms of the blocks on the hot paths.

* :mod:`~lagrangian_gp.kernels.config`: :class:`KernelConfig` (which latents make up the prior)
  and the hyperparameter blocks (:class:`ParamSpec`, :func:`param_specs`).
* :mod:`~lagrangian_gp.kernels.kinetic` and :mod:`~lagrangian_gp.kernels.latent`: the latent
  GPs as modules (kinetic energy eq. 12, potential, friction eqs. 9-11, additive transmission
  GPs): their hyperparameters are fields, :meth:`evaluate` is the covariance function and the
  closed forms of the blocks evaluated D times per call are their other methods.
* :mod:`~lagrangian_gp.kernels.functionals`: :class:`Functional` and :func:`cross_covariance`,
  the definition of every covariance (autodiff through the Euler-Lagrange operator).
* :mod:`~lagrangian_gp.kernels.lagrangian`: :class:`LagrangianKernel`, the latents of one prior
  and every block of what they make observable, closed form or definition
  (``KernelConfig(closed_forms=False)``), each checked against the definition.
* :mod:`~lagrangian_gp.kernels.closed_forms`: the same blocks as functions of a flat
  hyperparameter dict ``hp`` (constrained values) and the static ``cfg``.

Everything is a pure function of a pytree and a static structure, differentiable in the
hyperparameters.
"""

from .closed_forms import kinetic_data_mass as kinetic_data_mass
from .closed_forms import kinetic_data_momentum as kinetic_data_momentum
from .closed_forms import kinetic_energy_cross as kinetic_energy_cross
from .closed_forms import kinetic_mass_moment as kinetic_mass_moment
from .closed_forms import potential_torque_block as potential_torque_block
from .closed_forms import static_torque_block as static_torque_block
from .closed_forms import static_torque_weighted as static_torque_weighted
from .closed_forms import torque_cross_block as torque_cross_block
from .closed_forms import torque_cross_weighted as torque_cross_weighted
from .config import KernelConfig as KernelConfig
from .config import ParamSpec as ParamSpec
from .config import param_specs as param_specs
from .config import tril_from_vector as tril_from_vector
from .functionals import Functional as Functional
from .functionals import additive_functional as additive_functional
from .functionals import apply_operators as apply_operators
from .functionals import cross_covariance as cross_covariance
from .functionals import friction_functional as friction_functional
from .functionals import gravity_functional as gravity_functional
from .functionals import kinetic_energy_functional as kinetic_energy_functional
from .functionals import mass_functional as mass_functional
from .functionals import potential_energy_functional as potential_energy_functional
from .functionals import static_functional as static_functional
from .functionals import torque_functional as torque_functional
from .functionals import virtual_functional as virtual_functional
from .functionals import virtual_torque_cross as virtual_torque_cross
from .functionals import latent_covariance as latent_covariance
from .lagrangian import LagrangianKernel as LagrangianKernel
from .latent import AbstractLatent as AbstractLatent
from .latent import AdditiveLatent as AdditiveLatent
from .latent import FrictionLatent as FrictionLatent
from .latent import KineticLatent as KineticLatent
from .latent import PotentialLatent as PotentialLatent
from .latent import additive_kernel as additive_kernel
from .latent import additive_weighted as additive_weighted
from .latent import friction_weighted as friction_weighted
from .latent import latents_of as latents_of
from .latent import friction_kernel as friction_kernel
from .latent import kinetic_kernel as kinetic_kernel
from .latent import potential_kernel as potential_kernel

from . import closed_forms as _closed_forms  # noqa: E402
from . import config as _config  # noqa: E402
from . import functionals as _functionals  # noqa: E402
from . import lagrangian as _lagrangian  # noqa: E402
from . import latent as _latent  # noqa: E402

__all__ = [*_config.__all__, *_latent.__all__, *_functionals.__all__, *_lagrangian.__all__, *_closed_forms.__all__]
