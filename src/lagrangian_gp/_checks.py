# SPDX-License-Identifier: MIT
"""Input checks at the API edge: every error says what was wrong, what was received, what to do."""

from __future__ import annotations

import warnings

import numpy as np

from .errors import DataError

__all__ = ["as_state_array", "as_data", "as_noise", "check_segments", "moved_keywords"]


def moved_keywords(who: str, given: dict, moved: tuple[str, ...], replacement: str) -> dict:
    """Keywords that moved out of a public method (``who``) into :mod:`lagrangian_gp.internal`:
    a TypeError for a keyword the method never had, a DeprecationWarning naming ``replacement``
    for the moved ones (they keep working for one release); returns ``given``."""
    unknown = sorted(set(given) - set(moved))
    if unknown:
        raise TypeError(f"{who}() got an unexpected keyword argument {unknown[0]!r}")
    if given:
        warnings.warn(f"{who}({', '.join(f'{k}=' for k in given)}) shares computations between the package's studies; it moved "
                      f"to {replacement} and goes from {who} in the next release.", DeprecationWarning, stacklevel=3)
    return given


def as_state_array(name: str, x, n_dof: int | None, *, allow_batch: bool = True) -> np.ndarray:
    """Check one state argument: shape (n,) or (B, n), finite, real; returns float64 NumPy."""
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array, got {type(x).__name__}: {exc}") from None
    if arr.ndim not in ((1, 2) if allow_batch else (1,)):
        want = "(n_dof,) or (B, n_dof)" if allow_batch else "(n_dof,)"
        raise ValueError(f"{name} must have shape {want}, got shape {arr.shape}.")
    if n_dof is not None and arr.shape[-1] != n_dof:
        raise ValueError(
            f"{name} has {arr.shape[-1]} joints (shape {arr.shape}) but the model has "
            f"n_dof={n_dof}. Pass one column per joint."
        )
    if not np.isfinite(arr).all():
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(
            f"{name} contains NaN or inf (first at index {tuple(int(i) for i in bad)}). "
            "Remove or interpolate the bad samples first."
        )
    return arr


def as_data(q, dq, ddq, tau, *, what: str = "training data"):
    """Check a data set of D samples: four (D, n) arrays with equal shapes, D ≥ 1."""
    arrs = {}
    for name, x in (("q", q), ("dq", dq), ("ddq", ddq), ("tau", tau)):
        a = as_state_array(f"{what}: {name}", x, None)
        if a.ndim == 1:
            a = a[None, :]
        arrs[name] = a
    shapes = {k: v.shape for k, v in arrs.items()}
    if len(set(shapes.values())) != 1:
        raise ValueError(
            f"{what}: q, dq, ddq and tau must all have shape (D, n_dof); got "
            + ", ".join(f"{k}.shape={s}" for k, s in shapes.items())
            + ". Use one row per sample and one column per joint."
        )
    if arrs["q"].shape[0] == 0:
        raise ValueError(f"{what} is empty (D = 0 samples); at least one sample is needed.")
    return arrs["q"], arrs["dq"], arrs["ddq"], arrs["tau"]


def as_noise(name: str, value, n_dof: int) -> np.ndarray:
    """A noise covariance given as a scalar variance, a (n,) diagonal or a full (n, n) matrix."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(n_dof, float(arr))
    if arr.ndim == 1:
        if arr.shape != (n_dof,):
            raise ValueError(
                f"{name} given as a diagonal must have {n_dof} entries, got shape {arr.shape}."
            )
        arr = np.diag(arr)
    if arr.shape != (n_dof, n_dof):
        raise ValueError(
            f"{name} must be a variance (scalar), a diagonal (n_dof,) or a covariance "
            f"(n_dof, n_dof) = ({n_dof}, {n_dof}); got shape {arr.shape}."
        )
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or inf: {arr.tolist()}.")
    if not np.allclose(arr, arr.T):
        raise ValueError(f"{name} must be symmetric, got {arr.tolist()}.")
    eig = np.linalg.eigvalsh(arr)
    if eig.min() < 0:
        raise ValueError(
            f"{name} must be positive semi-definite (a variance is >= 0); its smallest "
            f"eigenvalue is {eig.min():.3g}. Note: the values are variances [unit^2], not "
            "standard deviations."
        )
    return arr


def check_segments(segments, T):
    """``[(start, stop), ...]`` checked against a log of T samples: increasing, non-overlapping,
    non-empty index ranges inside it."""
    try:
        segs = [(int(a), int(b)) for a, b in segments]
    except (TypeError, ValueError):
        raise DataError(f"segments must be (start, stop) index pairs, got {segments!r:.80}.") from None
    prev = 0
    for a, b in segs:
        if not (prev <= a < b <= T):
            raise DataError(f"segments must be increasing, non-overlapping (start, stop) ranges within the log's {T} samples; got {segs[:6]}.")
        prev = b
    if not segs:
        raise DataError("segments is empty: give at least one (start, stop) range.")
    return segs
