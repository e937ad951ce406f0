# SPDX-License-Identifier: MIT
r"""Model files: a :class:`ModelRecord` (a JSON header and named arrays) in one ``.npz``.

This module knows the file format, not the models: each model writes itself to a record
(``model.to_record()``) and is rebuilt from one by :mod:`lagrangian_gp.io`, which maps the
record's ``kind`` to the model class. Files never contain pickles and are written atomically.

File layout: an ``.npz`` whose member ``header`` is a JSON object with ``format``
(``"lagrangian_gp.model"``), ``version`` (an integer), ``kind`` (the model class), ``extra`` (the
user's or the CLI's metadata) and the kind's own fields; every other member is an array of the
record. A damaged, truncated or foreign file raises :class:`~lagrangian_gp.errors.ModelFileError`
naming the file and what is wrong.
"""

from __future__ import annotations

import dataclasses
import json
import os
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from ._version import __version__
from .errors import ModelFileError, OutputError

__all__ = ["ModelRecord", "FORMAT", "VERSION", "write_record", "read_record", "check_output_path"]

FORMAT = "lagrangian_gp.model"
VERSION = 2
"""The newest file-format version this release reads. A file records the oldest version that
can read it: 1 unless it holds what version-1 readers would misread (2: a posterior with a noise
model that is not white)."""


@dataclasses.dataclass(frozen=True)
class ModelRecord:
    """A model as data: its ``kind``, a JSON-able ``header`` and named ``arrays``.

    Attributes:
        kind: the model class's name, e.g. ``"LagrangianGP"``.
        header: the kind's JSON-able fields (kernel structure, method, URDF text, ...).
        arrays: ``name -> numpy array`` (hyperparameters, data, posterior arrays, ...).
        extra: metadata stored with the model (see ``save(extra=...)``); empty by default.
        version: the oldest file-format version whose readers understand the record (what
            the file's ``version`` says; :data:`VERSION` at most).
    """

    kind: str
    header: dict
    arrays: dict
    extra: dict = dataclasses.field(default_factory=dict)
    source: str = "the model record"
    """Where the record came from (the file), for error messages."""
    version: int = 1

    def field(self, name: str, types, *, optional: bool = False):
        """The header field ``name``, checked to be an instance of ``types``
        (:class:`~lagrangian_gp.errors.ModelFileError` otherwise)."""
        if name not in self.header:
            if optional:
                return None
            raise ModelFileError(f"{self.source}: the header has no {name!r} (a {self.kind} file needs it); the file is damaged or incomplete.")
        value = self.header[name]
        if optional and value is None:
            return None
        bad_bool = isinstance(value, bool) and bool not in (types if isinstance(types, tuple) else (types,))
        if not isinstance(value, types) or bad_bool:
            want = " or ".join(t.__name__ for t in (types if isinstance(types, tuple) else (types,)))
            raise ModelFileError(f"{self.source}: header field {name!r} must be a {want}, got {type(value).__name__} {value!r:.60}.")
        return value

    def array(self, name: str, *, shape: tuple | None = None, ndim: int | None = None, integer: bool = False):
        """The array ``name`` as float64 (or int), checked: present, numeric, finite, and of
        the given ``shape`` (``None`` entries match any size) or ``ndim``."""
        if name not in self.arrays:
            raise ModelFileError(f"{self.source}: the array {name!r} is missing (a {self.kind} file needs it); the file is damaged or incomplete.")
        a = self.arrays[name]
        if a.dtype.kind not in ("iu" if integer else "fiub"):
            raise ModelFileError(f"{self.source}: array {name!r} must be numeric real, got dtype {a.dtype}.")
        a = a.astype(np.int64 if integer else np.float64)
        if ndim is not None and a.ndim != ndim:
            raise ModelFileError(f"{self.source}: array {name!r} must be {ndim}-dimensional, got shape {a.shape}.")
        if shape is not None and (a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape))):
            want = "(" + ", ".join("any" if s is None else str(s) for s in shape) + ")"
            raise ModelFileError(f"{self.source}: array {name!r} must have shape {want}, got {a.shape}.")
        if not np.all(np.isfinite(a)):
            raise ModelFileError(f"{self.source}: array {name!r} contains NaN or inf; the file is damaged.")
        return a


def check_output_path(path, *, suffix: str | None = None, overwrite: bool = False) -> Path:
    """Check that ``path`` can be written *before* any work is done: its suffix, that its
    directory exists and is writable, that it is not a directory, and that it does not exist
    unless ``overwrite``. Raises :class:`~lagrangian_gp.errors.OutputError` saying what to do."""
    p = Path(path)
    if p.is_dir():
        raise OutputError(f"{p} is a directory; give a file name inside it, e.g. {p / ('out' + (suffix or ''))}.")
    if suffix is not None and p.suffix.lower() != suffix:
        raise OutputError(f"{p}: this file must end in {suffix} (got {p.suffix or 'no suffix'!r}); name it e.g. {p.with_suffix(suffix).name}.")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise OutputError(f"{p}: the directory {parent} does not exist; create it first.")
    if not os.access(parent, os.W_OK):
        raise OutputError(f"{p}: the directory {parent} is not writable; choose another output folder.")
    if p.exists() and not overwrite:
        raise OutputError(f"{p} exists; pass overwrite=True (CLI: --overwrite) to replace it.")
    return p


def atomic_write(path: Path, write) -> None:
    """Call ``write(fileobj)`` on a unique temporary file in ``path``'s directory, then rename it
    to ``path``: a failure or an interruption leaves any existing ``path`` untouched and removes
    the temporary file. OS errors become :class:`~lagrangian_gp.errors.OutputError`."""
    path = Path(path)
    fd, tmp = None, None
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent if str(path.parent) else ".", prefix=f".{path.name}.", suffix=".tmp")
        with os.fdopen(fd, "wb") as fh:
            fd = None
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        tmp = None
    except OSError as exc:
        raise OutputError(f"cannot write {path}: {exc.strerror or exc}.") from None
    finally:
        if fd is not None:
            os.close(fd)
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)


def write_record(path, record: ModelRecord, *, overwrite: bool = False, extra: dict | None = None) -> None:
    """Write ``record`` to ``path`` (``.npz``), atomically; ``extra`` replaces ``record.extra``."""
    path = check_output_path(path, suffix=".npz", overwrite=overwrite)
    header = {"format": FORMAT, "version": int(record.version), "written_by": f"lagrangian_gp {__version__}", "kind": record.kind,
              **record.header, "extra": dict(record.extra if extra is None else extra)}
    try:
        text = json.dumps(header, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"the model's header (or `extra`) is not JSON-able ({exc}); store plain numbers, strings, lists and dicts.") from None
    arrays = {k: np.asarray(v) for k, v in record.arrays.items()}
    for k, v in arrays.items():
        if v.dtype.kind == "O":
            raise ValueError(f"model array {k!r} is not numeric (dtype object); refusing to write a pickle.")
        if v.dtype.kind in "fc" and not np.all(np.isfinite(v)):
            raise ValueError(f"model array {k!r} contains NaN or inf; the model is not usable and was not written.")
    atomic_write(path, lambda fh: np.savez(fh, header=np.array(text), **arrays))


def read_record(path) -> ModelRecord:
    """Read a model file into a :class:`ModelRecord`, checking the container and the header
    (format, version, kind) before any array is used. Raises
    :class:`~lagrangian_gp.errors.ModelFileError` (or ``FileNotFoundError``)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no model file at {path}.")
    if path.is_dir():
        raise ModelFileError(f"{path} is a directory, not a model file.")
    try:
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as z:  # our handle: closed whatever np.load does
            members = list(z.files)
            if "header" not in members:
                raise ModelFileError(f"{path} is not a lagrangian_gp model file (no header; it has {members[:8]}).")
            text = str(z["header"])
            arrays = {k: np.asarray(z[k]) for k in members if k != "header"}
    except ModelFileError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError, zipfile.LargeZipFile) as exc:
        raise ModelFileError(f"{path} is not a readable model file ({type(exc).__name__}: {exc}); it may be truncated or damaged.") from None
    try:
        header = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ModelFileError(f"{path}: the header is not valid JSON ({exc}).") from None
    if not isinstance(header, dict):
        raise ModelFileError(f"{path}: the header must be a JSON object, got a {type(header).__name__}.")
    if header.get("format") != FORMAT:
        raise ModelFileError(f"{path} is not a lagrangian_gp model file (format {header.get('format')!r}).")
    version = header.get("version")
    if not isinstance(version, int) or isinstance(version, bool):
        raise ModelFileError(f"{path}: the header's version must be an integer, got {version!r}.")
    if version > VERSION:
        writer = header.get("written_by") if isinstance(header.get("written_by"), str) else "a newer lagrangian_gp"
        raise ModelFileError(
            f"{path} was written by {writer} (file format version {version}; this is lagrangian_gp {__version__}, which "
            f"reads versions <= {VERSION}); upgrade: pip install -U lagrangian_gp."
        )
    kind = header.get("kind", "LagrangianGP")  # version-1 files of the first release had no kind
    if not isinstance(kind, str):
        raise ModelFileError(f"{path}: the header's kind must be a string, got {kind!r}.")
    extra = header.get("extra") or {}
    if not isinstance(extra, dict):
        raise ModelFileError(f"{path}: the header's extra must be a JSON object, got {type(extra).__name__}.")
    fields = {k: v for k, v in header.items() if k not in ("format", "version", "written_by", "kind", "extra")}
    return ModelRecord(kind=kind, header=fields, arrays=arrays, extra=extra, source=str(path))
