# SPDX-License-Identifier: MIT
r"""Loading and saving fitted models: one codec per model type, at the top of the package.

A model writes itself to a :class:`~lagrangian_gp.records.ModelRecord` (``model.to_record()``,
used by ``model.save``); :func:`load` reads a file's record and rebuilds the model with the
``from_record`` of the class its ``kind`` names (:data:`CODECS`). Models never import this
module. Every file is checked before any array is used: a damaged, foreign or incomplete file
raises :class:`~lagrangian_gp.errors.ModelFileError` naming what is wrong.
"""

from __future__ import annotations

from .baselines.delan import DeLaN
from .baselines.identification import IdentifiedModel
from .baselines.segp import SEGP
from .errors import ModelFileError
from .posterior.exact import LagrangianGP
from .posterior.sparse import SparseLagrangianGP
from .records import ModelRecord, read_record, write_record
from ._config import check_float64

__all__ = ["CODECS", "load", "save", "read_header"]

CODECS = {
    "LagrangianGP": LagrangianGP,
    "SparseLagrangianGP": SparseLagrangianGP,
    "SEGP": SEGP,
    "StandardGP": SEGP,  # the SE-GP's name in files of earlier versions
    "IdentifiedModel": IdentifiedModel,
    "DeLaN": DeLaN,
}
"""Model-file kind -> the class whose ``from_record`` rebuilds it."""


def load(path):
    """Load a model written by ``model.save(path)``: a :class:`~lagrangian_gp.LagrangianGP`, a
    :class:`~lagrangian_gp.SparseLagrangianGP`, an :class:`~lagrangian_gp.baselines.SEGP` or
    an :class:`~lagrangian_gp.baselines.IdentifiedModel`.

    Raises:
        FileNotFoundError, or ModelFileError naming the file and the problem.
    """
    check_float64("lagrangian_gp.load")
    record = read_record(path)
    cls = CODECS.get(record.kind)
    if cls is None:
        raise ModelFileError(f"{record.source}: unknown model kind {record.kind!r}; this version reads {sorted(set(CODECS))}.")
    return cls.from_record(record)


def save(model, path, *, overwrite: bool = False, extra: dict | None = None) -> None:
    """Write ``model`` to ``path`` (same as ``model.save(path, ...)``)."""
    write_record(path, model.to_record(), overwrite=overwrite, extra=extra)


def read_header(path) -> dict:
    """The JSON header of a model file as saved: ``kind``, ``extra`` and the kind's fields."""
    record: ModelRecord = read_record(path)
    return {"kind": record.kind, "extra": record.extra, **record.header}
