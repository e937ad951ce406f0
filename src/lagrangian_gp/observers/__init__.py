# SPDX-License-Identifier: MIT
"""Momentum observers of external torques: the MO and PD-MO on robot models or L-GP posteriors,
their gains (static or covariance-adaptive), the convergence theory and real-time pinning.

* :class:`MomentumObserver`, :class:`PDMomentumObserver` and :func:`run_together` (several
  adaptive observers on one model in one scan) (:mod:`~lagrangian_gp.observers.momentum`);
* :class:`StaticGain`, :class:`CovarianceAdaptiveGain` (:mod:`~lagrangian_gp.observers.gains`);
* :mod:`~lagrangian_gp.observers.theory`: Lemma 3, Theorems 1-2 and their corrections;
* :func:`pin_to_cpu` (:mod:`~lagrangian_gp.observers.realtime`).
"""

from .gains import AbstractGain as AbstractGain
from .gains import CovarianceAdaptiveGain as CovarianceAdaptiveGain
from .gains import StaticGain as StaticGain
from .gains import adaptive_gain as adaptive_gain
from .gains import check_gain as check_gain
from .momentum import AbstractMomentumObserver as AbstractMomentumObserver
from .momentum import MomentumObserver as MomentumObserver
from .momentum import ObserverOutput as ObserverOutput
from .momentum import ObserverState as ObserverState
from .momentum import PDMomentumObserver as PDMomentumObserver
from .momentum import PreslidingObserverState as PreslidingObserverState
from .momentum import presliding_friction as presliding_friction
from .momentum import run_together as run_together
from .realtime import pin_to_cpu as pin_to_cpu

__all__ = [
    "AbstractGain",
    "AbstractMomentumObserver",
    "CovarianceAdaptiveGain",
    "MomentumObserver",
    "ObserverOutput",
    "ObserverState",
    "PDMomentumObserver",
    "PreslidingObserverState",
    "presliding_friction",
    "StaticGain",
    "adaptive_gain",
    "check_gain",
    "pin_to_cpu",
    "run_together",
]
