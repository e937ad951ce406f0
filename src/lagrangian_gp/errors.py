# SPDX-License-Identifier: MIT
"""The errors lagrangian_gp raises on bad input, one type per failure class.

All are ``ValueError`` subclasses, so ``except ValueError`` keeps working; each message says
what was wrong, what was received and what to do. The CLI prints any of them as one line.
"""

from __future__ import annotations

__all__ = ["LagrangianGPError", "DataError", "LogError", "ModelFileError", "OptionError", "OutputError", "NumericalError", "ConfigurationError", "ModelFileWarning", "InertiaWarning"]


class LagrangianGPError(ValueError):
    """Base class of the package's errors."""


class DataError(LagrangianGPError):
    """Arrays given to the Python API that cannot be used: shapes, joint counts, NaN/inf."""


class LogError(LagrangianGPError):
    """A log file that cannot be used: its file, column, row or sample times are named."""


class ModelFileError(LagrangianGPError):
    """A model file that is damaged, foreign, incomplete or written by a newer version."""


class OptionError(LagrangianGPError):
    """An option (a function argument or a CLI option) with a value that cannot be used."""


class OutputError(LagrangianGPError):
    """An output path that cannot be written: wrong suffix, missing or read-only directory, an
    existing file without ``overwrite``, or an OS error while writing."""


class NumericalError(LagrangianGPError):
    """A computation that failed numerically: a Gram matrix that is not positive definite, an
    optimisation that found no valid point, or a result that is not finite."""


class ConfigurationError(LagrangianGPError):
    """JAX is not set up as the package needs: float64 is off (call
    :func:`lagrangian_gp.configure` once, before any JAX array is made)."""


class ModelFileWarning(UserWarning):
    """A model file that loads, but not as written: e.g. a stored factorisation that does not
    match the file's data, which is then recomputed from the data."""


class InertiaWarning(UserWarning):
    """A fitted model whose inertia M̂ is not positive definite at some checked state (it is not a
    mechanical system there), or whose GP correction was scaled toward its prior mean to make it one."""
