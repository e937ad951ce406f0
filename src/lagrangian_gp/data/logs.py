# SPDX-License-Identifier: MIT
r"""Robot logs from files: reading, checking and preprocessing (what ``lgp fit/predict/…`` use).

**File formats** (SI units: s, rad, rad/s, rad/s², Nm; N joints, read from the data):

* CSV with a header row: ``t``, ``q1..qN``, optional ``dq1..dqN`` and ``ddq1..ddqN``,
  ``tau1..tauN`` (the measured joint or motor torque the model should explain), optional
  ``tau_ext1..tau_extN`` (an external-torque reference for evaluation) and ``contact`` (a
  contact label for evaluating detectors: 0 = none, k = contact on link k). Other columns are
  ignored; column order is free.
* NPZ with arrays ``t`` (T,), ``q``, ``tau`` and optional ``dq``, ``ddq``, ``tau_ext`` (T, N)
  and ``contact`` (T,).

**Preprocessing** (:func:`load_log`, recorded in :attr:`RobotLog.preprocessing` and saved with
a fitted model):

1. time stamps must increase strictly; if they are not uniform (any step more than 1 % off the
   median step) every signal is resampled to the median step by linear interpolation (the
   contact label by holding the previous sample's);
2. missing q̇ and q̈ are computed from q by a zero-phase Butterworth low-pass (order 4,
   cut-off ``cutoff_hz``, default 20 Hz) and central differences
   (:func:`lagrangian_gp.data.differentiate`); if only q̈ is missing, it is computed from q̇ the
   same way. Columns present in the file are used as they are.

Every problem is reported with the file, the column or array, and the row (1-based line
number of a CSV file, 0-based index of an NPZ array).
"""

from __future__ import annotations

import csv
import dataclasses
import re
from pathlib import Path

import numpy as np

from .preprocess import differentiate, lowpass

__all__ = ["RobotLog", "read_log", "load_log", "load_logs", "write_log", "MIN_SAMPLES"]

MIN_SAMPLES = 16
_SIGNALS = ("q", "dq", "ddq", "tau", "tau_ext")
_SCALARS = ("t", "contact")  # one column each, no joint number
_COLUMN = re.compile(r"^(t|q|dq|ddq|tau|tau_ext|contact)(\d*)$")


@dataclasses.dataclass
class RobotLog:
    """One preprocessed log: arrays (T,) and (T, N) in SI units; ``tau_ext`` and ``contact``
    (integer labels (T,): 0 = no contact, k = contact on link k) may be ``None``."""

    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    tau: np.ndarray
    tau_ext: np.ndarray | None
    source: str
    preprocessing: dict
    contact: np.ndarray | None = None

    @property
    def n_dof(self) -> int:
        return int(self.q.shape[1])

    def __len__(self) -> int:
        return int(len(self.t))

    @property
    def sample_time(self) -> float:
        return float(np.median(np.diff(self.t)))

    def take(self, idx) -> RobotLog:
        """A sub-log of the samples ``idx``."""
        te = None if self.tau_ext is None else self.tau_ext[idx]
        c = None if self.contact is None else self.contact[idx]
        return RobotLog(self.t[idx], self.q[idx], self.dq[idx], self.ddq[idx], self.tau[idx], te, self.source, self.preprocessing, c)


def _err(path, msg):
    return ValueError(f"{path}: {msg}")


def _read_csv(path: Path) -> dict:
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        raise _err(path, "the file is empty; expected a header row (t, q1..qN, tau1..tauN, ...)")
    header = [h.strip() for h in rows[0]]
    cols: dict[str, dict[int, int]] = {s: {} for s in _SCALARS + _SIGNALS}
    for j, name in enumerate(header):
        m = _COLUMN.match(name)
        if not m:
            continue
        sig, num = m.group(1), m.group(2)
        if sig in _SCALARS:
            if num:
                continue
            if 0 in cols[sig]:
                raise _err(path, f"column {name!r} appears twice (columns {cols[sig][0] + 1} and {j + 1})")
            cols[sig][0] = j
            continue
        if not num:
            raise _err(path, f"column {name!r} has no joint number; name the joints {sig}1..{sig}N")
        k = int(num)
        if k in cols[sig]:
            raise _err(path, f"column {name!r} appears twice (columns {cols[sig][k] + 1} and {j + 1})")
        cols[sig][k] = j
    missing = [s for s in ("t", "q", "tau") if not cols[s]]
    if missing:
        want = {"t": "t", "q": "q1..qN", "tau": "tau1..tauN"}
        raise _err(path, f"missing column(s) {', '.join(want[s] for s in missing)}; the header has {header}")
    data = rows[1:]
    # drop trailing blank lines only
    while data and not any(c.strip() for c in data[-1]):
        data.pop()
    out = {}
    for sig, idx in cols.items():
        if not idx:
            continue
        nums = sorted(idx)
        if sig not in _SCALARS and nums != list(range(1, len(nums) + 1)):
            raise _err(path, f"{sig} columns must be numbered {sig}1..{sig}{len(nums)} without gaps, got {[f'{sig}{k}' for k in nums]}")
        arr = np.empty((len(data), len(nums)))
        for r, row in enumerate(data):
            line = r + 2
            for c, k in enumerate(nums):
                j = idx[k]
                name = sig if sig in _SCALARS else f"{sig}{k}"
                if j >= len(row):
                    raise _err(path, f"row {line} has {len(row)} fields, column {name!r} (field {j + 1}) is missing")
                cell = row[j].strip()
                try:
                    arr[r, c] = float(cell)
                except ValueError:
                    raise _err(path, f"row {line}, column {name!r}: {cell!r} is not a number") from None
        out[sig] = arr[:, 0] if sig in _SCALARS else arr
    return out


def _read_npz(path: Path) -> dict:
    try:
        z = np.load(path, allow_pickle=False)
    except Exception as exc:  # noqa: BLE001 - any failure means "not a readable npz"
        raise _err(path, f"cannot read as NPZ ({exc})") from None
    missing = [k for k in ("t", "q", "tau") if k not in z.files]
    if missing:
        raise _err(path, f"missing array(s) {missing}; the file has {z.files} (need t (T,), q and tau (T, N))")
    out = {}
    for k in _SCALARS + _SIGNALS:
        if k in z.files:
            try:
                out[k] = np.asarray(z[k], dtype=np.float64)
            except (TypeError, ValueError):
                raise _err(path, f"array {k!r} is not numeric (dtype {z[k].dtype})") from None
    return out


def read_log(path) -> dict:
    """Read and check a CSV or NPZ log; returns raw arrays ``{t, q, tau[, dq, ddq, tau_ext, contact]}``.

    Raises:
        FileNotFoundError, or ValueError naming the file, column/array and row of the problem.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no log file at {path}")
    if path.suffix.lower() == ".npz":
        raw, row = _read_npz(path), lambda i: f"index {i}"  # noqa: E731
    elif path.suffix.lower() in (".csv", ".txt"):
        raw, row = _read_csv(path), lambda i: f"row {i + 2}"  # noqa: E731
    else:
        raise _err(path, "unknown log format: use a .csv file with a header or an .npz file")
    t = raw["t"]
    if t.ndim != 1:
        raise _err(path, f"t must be one-dimensional (T,), got shape {t.shape}")
    T = len(t)
    N = raw["q"].shape[1] if raw["q"].ndim == 2 else None
    for k, a in raw.items():
        if k == "t":
            continue
        if k == "contact":
            if a.shape != (T,):
                raise _err(path, f"contact must have shape ({T},) to match t, got {a.shape}")
            continue
        if a.ndim != 2 or a.shape[0] != T:
            raise _err(path, f"{k} must have shape ({T}, N) to match t, got {a.shape}")
        if a.shape[1] != N:
            raise _err(path, f"unequal joint counts: q has {N} joints but {k} has {a.shape[1]}")
    for k, a in raw.items():
        bad = ~np.isfinite(a)
        if bad.any():
            i = int(np.argwhere(bad)[0][0])
            col = k if a.ndim == 1 else f"{k}{int(np.argwhere(bad)[0][1]) + 1}"
            raise _err(path, f"{row(i)}, column {col!r}: {a[bad][0]} (NaN or inf); remove or interpolate that sample")
    if "contact" in raw:
        c = raw["contact"]
        bad = (c != np.round(c)) | (c < 0) | (c > (N or 0))
        if bad.any():
            i = int(np.argmax(bad))
            raise _err(path, f"{row(i)}, column 'contact': {c[i]:g} is not a link label (an integer 0..{N}: 0 = no contact, k = link k)")
        raw["contact"] = c.astype(np.int64)
    if T < MIN_SAMPLES:
        raise _err(path, f"too few samples: {T} (need at least {MIN_SAMPLES})")
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.argmax(dt <= 0))
        raise _err(path, f"time stamps do not increase at {row(i + 1)} (t = {t[i + 1]:g} after {t[i]:g})")
    return raw


def load_log(path, *, cutoff_hz: float = 20.0, filter_order: int = 4) -> RobotLog:
    """Read, check and preprocess one log file (see the module docstring)."""
    raw = read_log(path)
    t = raw["t"]
    dt = np.diff(t)
    Ts = float(np.median(dt))
    pre = {"cutoff_hz": float(cutoff_hz), "filter_order": int(filter_order), "sample_time_s": Ts}
    if np.max(np.abs(dt - Ts)) > 0.01 * Ts:
        tn = t[0] + Ts * np.arange(int(np.floor((t[-1] - t[0]) / Ts + 1e-9)) + 1)
        hold = np.clip(np.searchsorted(t, tn, side="right") - 1, 0, len(t) - 1)  # previous sample
        raw = {k: (tn if k == "t" else a[hold] if k == "contact" else np.stack([np.interp(tn, t, a[:, j]) for j in range(a.shape[1])], axis=1))
               for k, a in raw.items()}
        pre["resampled"] = f"non-uniform time stamps (steps {dt.min():g}-{dt.max():g} s) resampled to {Ts:g} s by linear interpolation"
        t = tn
    else:
        pre["resampled"] = False
    if "dq" not in raw:
        dq, ddq = differentiate(t, raw["q"], cutoff_hz=cutoff_hz, order=filter_order)
        if "ddq" in raw:
            ddq = raw["ddq"]
        pre["dq"] = "low-pass + central differences of q"
        pre["ddq"] = "from the file" if "ddq" in raw else "low-pass + central differences of q"
    else:
        dq = raw["dq"]
        pre["dq"] = "from the file"
        if "ddq" in raw:
            ddq = raw["ddq"]
            pre["ddq"] = "from the file"
        else:
            ddq = np.gradient(lowpass(dq, Ts, cutoff_hz, filter_order), Ts, axis=0)
            pre["ddq"] = "low-pass + central differences of dq"
    return RobotLog(t, raw["q"], dq, ddq, raw["tau"], raw.get("tau_ext"), str(path), pre, raw.get("contact"))


def load_logs(paths, **kwargs) -> list[RobotLog]:
    """:func:`load_log` for several files, which must have the same number of joints."""
    logs = [load_log(p, **kwargs) for p in paths]
    ns = {lg.n_dof for lg in logs}
    if len(ns) > 1:
        raise ValueError(f"the logs have different joint counts: {[(lg.source, lg.n_dof) for lg in logs]}")
    return logs


def write_log(path, t, q, tau, *, dq=None, ddq=None, tau_ext=None, contact=None, overwrite: bool = False) -> None:
    """Write a log as CSV (header ``t, q1.., [dq1..], [ddq1..], tau1.., [tau_ext1..], [contact]``)
    or NPZ."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True (CLI: --overwrite) to replace it")
    sig = {"q": q, "dq": dq, "ddq": ddq, "tau": tau, "tau_ext": tau_ext}
    sig = {k: np.asarray(v, dtype=np.float64) for k, v in sig.items() if v is not None}
    t = np.asarray(t, dtype=np.float64)
    extra = {} if contact is None else {"contact": np.asarray(contact, dtype=np.float64)}
    if path.suffix.lower() == ".npz":
        np.savez(path, t=t, **sig, **extra)
        return
    names, cols = ["t"], [t[:, None]]
    for k, a in sig.items():
        names += [f"{k}{j + 1}" for j in range(a.shape[1])]
        cols.append(a)
    if contact is not None:
        names.append("contact")
        cols.append(extra["contact"][:, None])
    np.savetxt(path, np.concatenate(cols, axis=1), delimiter=",", header=",".join(names), comments="", fmt="%.17g")
