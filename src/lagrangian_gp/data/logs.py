# SPDX-License-Identifier: MIT
r"""Robot logs from files: reading, checking and preprocessing (what ``lgp fit/predict/…`` use).

**File formats** (SI units: s, rad, rad/s, rad/s², Nm; N joints, read from the data):

* CSV with a header row: ``t``, ``q1..qN``, optional ``dq1..dqN`` and ``ddq1..ddqN``,
  ``tau1..tauN`` (the measured joint or motor torque the model should explain), optional
  ``tau_ext1..tau_extN`` (an external-torque reference for evaluation) and ``contact`` (an
  integer label: 0 = no contact, k = contact on link k). Other columns are ignored; column order
  is free; names are matched without regard to case or surrounding spaces; the separator may be
  ``,``, ``;`` or a tab; a UTF-8 byte-order mark is ignored.
* NPZ with arrays ``t`` (T,), ``q``, ``tau`` and optional ``dq``, ``ddq``, ``tau_ext`` (T, N)
  and ``contact`` (T,).

**Checks**: every value finite, real and of physical magnitude (≤ :data:`MAX_MAGNITUDE` in SI
units), at least :data:`MIN_SAMPLES` samples, time stamps strictly increasing. Every problem is
reported with the file, the column or array, and the row (1-based line number of a CSV file,
0-based index of an NPZ array), as a :class:`~lagrangian_gp.errors.LogError`.

**Preprocessing** (:func:`load_log`, recorded in :attr:`RobotLog.preprocessing` and saved with
a fitted model). The log keeps every sample as recorded, with its own time stamp; nothing is
invented between samples:

1. **Segments.** A step between time stamps longer than :data:`GAP_FACTOR` times the median
   step is a gap (a dropped connection, two sessions in one file): the log is split into
   segments there, and no filter, derivative or observer runs across a gap.
2. **Derivatives.** Missing q̇ and q̈ are computed per segment from q by a zero-phase
   Butterworth low-pass (order 4, cut-off ``cutoff_hz``, default 20 Hz) and central differences
   (:func:`lagrangian_gp.data.differentiate`); if only q̈ is missing, it is computed from q̇ the
   same way. Both need uniformly spaced samples: a segment whose steps vary by more than 1 % is
   processed on a uniform grid of its median step (linear interpolation of q or q̇ onto it) and
   the derivatives are interpolated back to the recorded time stamps. A segment too short to
   filter is dropped with a warning. Columns present in the file are used as they are, unless
   ``filter_inputs`` asks for every input (q, a logged q̇ or q̈) to be low-passed at the cut-off
   too (:func:`load_log`).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import re
import warnings
import zipfile
from pathlib import Path

import numpy as np

from ..errors import DataError, LogError, OptionError, OutputError
from ..options import DEFAULT_CUTOFF_HZ
from ..records import check_output_path
from .bags import is_bag, read_bag
from .preprocess import UniformGrid, differentiate, filter_segment, lowpass

__all__ = ["RobotLog", "LogSource", "as_source", "read_log", "load_log", "load_logs", "raw_segments", "gap_segments", "lag_rows", "check_gap_factor", "write_log", "MIN_SAMPLES", "GAP_FACTOR", "MAX_MAGNITUDE",
           "LogWarning", "static_joints"]

MIN_SAMPLES = 16
GAP_FACTOR = 5.0
"""A step longer than this many median steps separates two segments."""
MAX_MAGNITUDE = 1e6
"""The largest absolute value accepted in q, dq, ddq, tau, tau_ext (SI units): anything larger
is not a physical joint quantity (e.g. a unit mix-up or a corrupted file)."""
_SIGNALS = ("q", "dq", "ddq", "tau", "tau_ext")
_COLUMN = re.compile(r"^(t|q|dq|ddq|tau|tau_ext|contact)(\d*)$")
_NAMED = re.compile(r"^(tau_ext|tau|ddq|dq|q)_(.+)$", re.IGNORECASE)


class LogWarning(UserWarning):
    """Something in a log the user should know about (a dropped segment, joints that do not move)."""


@dataclasses.dataclass
class RobotLog:
    """One preprocessed log: arrays (T,) and (T, N) in SI units, one row per recorded sample
    (except samples of dropped segments, see :attr:`rows`); ``tau_ext`` and ``contact`` may be
    ``None``.

    Attributes:
        segments: ``(start, stop)`` index ranges of the contiguous segments (split at gaps).
        rows: the 0-based row of each sample in the file (differs from ``arange(T)`` only when a
            segment was dropped).
    """

    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    tau: np.ndarray
    tau_ext: np.ndarray | None
    source: str
    preprocessing: dict
    segments: tuple = ()
    rows: np.ndarray | None = None
    contact: np.ndarray | None = None
    joint_names: tuple | None = None
    """The joints' names in the order of the columns (named columns, ``--joints`` or a bag), or
    ``None`` for numbered columns without names."""
    raw: dict | None = dataclasses.field(default=None, repr=False)
    """The raw signals of a log made from arrays (:meth:`from_arrays`): what a fit preprocesses
    again, as it does a file."""

    @classmethod
    def from_arrays(cls, t, q, tau, dq=None, ddq=None, *, tau_ext=None, contact=None, joint_names=None, name: str = "arrays",
                    cutoff_hz: float = DEFAULT_CUTOFF_HZ, gap_factor: float = GAP_FACTOR) -> RobotLog:
        """A log from arrays of raw signals, checked and preprocessed as a file is
        (:func:`load_log`; missing q̇, q̈ derived at ``cutoff_hz``). ``workflow.fit_logs``
        takes it in place of a path and preprocesses its raw signals with the fit's own rules,
        exactly as for a file. ``name`` stands for the file in messages."""
        arrays = {"t": t, "q": q, "tau": tau}
        arrays |= {k: v for k, v in (("dq", dq), ("ddq", ddq), ("tau_ext", tau_ext), ("contact", contact)) if v is not None}
        if joint_names is not None:
            arrays["joint_names"] = [str(j) for j in joint_names]
        try:
            arrays = {k: (v if k == "joint_names" else np.array(v, dtype=np.float64)) for k, v in arrays.items()}
        except (TypeError, ValueError) as exc:
            raise LogError(f"{name}: the arrays must be numeric ({exc})") from None
        log = load_log(LogSource(str(name), arrays=arrays), cutoff_hz=cutoff_hz, gap_factor=gap_factor)
        return dataclasses.replace(log, raw=arrays)

    def as_source(self) -> LogSource:
        """What reads this log again: its file, or its raw arrays."""
        return LogSource(self.source, arrays=self.raw) if self.raw is not None else LogSource(self.source)

    def __post_init__(self):
        if not self.segments:
            self.segments = ((0, len(self.t)),)
        if self.rows is None:
            self.rows = np.arange(len(self.t))

    @property
    def n_dof(self) -> int:
        return int(self.q.shape[1])

    def __len__(self) -> int:
        return int(len(self.t))

    @property
    def sample_time(self) -> float:
        """Median step [s] over the segments (gaps excluded)."""
        steps = np.concatenate([np.diff(self.t[a:b]) for a, b in self.segments if b - a > 1] or [np.diff(self.t)])
        return float(np.median(steps))

    @property
    def rows_match_file(self) -> bool:
        """Whether the log has exactly one sample per row of its file, in order."""
        return bool(self.preprocessing.get("dropped_samples", 0) == 0)

    def take(self, idx) -> RobotLog:
        """A sub-log of the samples ``idx`` (increasing); a new segment starts wherever the taken
        samples leave one of this log's segments."""
        idx = np.asarray(idx)
        seg_id = np.zeros(len(self), dtype=int)
        for k, (a, b) in enumerate(self.segments):
            seg_id[a:b] = k
        sid = seg_id[idx]
        cuts = [0] + [i for i in range(1, len(idx)) if sid[i] != sid[i - 1]] + [len(idx)]
        segs = tuple((a, b) for a, b in zip(cuts[:-1], cuts[1:]) if b > a)
        pick = lambda a: None if a is None else a[idx]  # noqa: E731
        return RobotLog(self.t[idx], self.q[idx], self.dq[idx], self.ddq[idx], self.tau[idx], pick(self.tau_ext), self.source,
                        self.preprocessing, segs, self.rows[idx], pick(self.contact), self.joint_names)

    def with_torque_lag(self, lag: int) -> RobotLog:
        """The log with the torque of row k + ``lag`` paired with the state (and ``tau_ext``,
        ``contact``, ``t``) of row k inside each segment: the torque that lags the positions by
        ``lag`` samples, aligned. The rows left without a partner (``lag`` at a segment's end,
        or its start for a negative lag) are dropped; a segment of at most |lag| rows goes.

        Raises:
            DataError: if no row is left.
        """
        lag = int(lag)
        if lag == 0:
            return self
        keep, moved, segs = [], [], []
        for a, b in self.segments:
            rows, torque = lag_rows(b - a, lag)
            k = np.arange(b - a)[rows] + a
            if len(k):
                n0 = sum(len(x) for x in keep)
                keep.append(k)
                moved.append(np.arange(b - a)[torque] + a)
                segs.append((n0, n0 + len(k)))
        if not keep:
            raise DataError(f"{self.source}: a torque delay of {lag} samples leaves no row (every segment is shorter)")
        idx, tk = np.concatenate(keep), np.concatenate(moved)
        pick = lambda a: None if a is None else a[idx]  # noqa: E731
        return RobotLog(self.t[idx], self.q[idx], self.dq[idx], self.ddq[idx], self.tau[tk], pick(self.tau_ext), self.source,
                        dict(self.preprocessing, torque_lag_samples=lag), tuple(segs), self.rows[idx], pick(self.contact),
                        self.joint_names)


def lag_rows(n: int, lag: int) -> tuple[slice, slice]:
    """``(state rows, torque rows)`` of a segment of ``n`` rows whose torque comes ``lag`` rows
    late: row k's state pairs with row k + lag's torque, the rows without a partner left out."""
    a, b = max(0, -lag), max(n - max(0, lag), max(0, -lag))
    return slice(a, b), slice(a + lag, b + lag)


def _err(path, msg):
    return LogError(f"{path}: {msg}")


def _decode(path: Path) -> str:
    raw = path.read_bytes()
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise _err(path, f"is not a UTF-8 text file (byte {exc.start} cannot be decoded); export the log as UTF-8 CSV") from None


def _read_csv(path: Path) -> dict:
    text = _decode(path)
    lines = text.splitlines()
    if not lines or not lines[0].strip():
        raise _err(path, "the file is empty; expected a header row (t, q1..qN, tau1..tauN, ...)")
    first = lines[0]
    delimiter = max((",", ";", "\t"), key=first.count)
    rows = list(csv.reader(io.StringIO(text), delimiter=delimiter))
    header = [h.strip() for h in rows[0]]
    cols: dict[str, dict[int, int]] = {s: {} for s in ("t", "contact") + _SIGNALS}
    named, joint_names = _named_columns(path, header)
    for j, name in enumerate(header):
        m = _COLUMN.match(name.lower())
        if not m:
            if j in named:
                sig, k = named[j]
                if k in cols[sig]:
                    raise _err(path, f"column {name!r} appears twice (columns {cols[sig][k] + 1} and {j + 1})")
                cols[sig][k] = j
            continue
        sig, num = m.group(1), m.group(2)
        if num and joint_names and sig != "t" and sig != "contact":
            raise _err(path, f"column {name!r} is numbered but the log names its joints ({sig}_<joint> columns): use one "
                             "style for all joint columns")
        if sig in ("t", "contact"):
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
        hint = ""
        if len(header) == 1 and any(c in header[0] for c in ",; \t"):
            hint = " (one column only: is the separator ',', ';' or a tab?)"
        raise _err(path, f"missing column(s) {', '.join(want[s] for s in missing)}; the header has {header[:12]}{hint}")
    data = rows[1:]
    while data and not any(c.strip() for c in data[-1]):  # drop trailing blank lines only
        data.pop()
    out = {}
    for sig, idx in cols.items():
        if not idx:
            continue
        nums = sorted(idx)
        if sig not in ("t", "contact") and nums != list(range(1, len(nums) + 1)):
            raise _err(path, f"{sig} columns must be numbered {sig}1..{sig}{len(nums)} without gaps, got {[f'{sig}{k}' for k in nums]}")
        arr = np.empty((len(data), len(nums)))
        for r, row in enumerate(data):
            line = r + 2
            for c, k in enumerate(nums):
                j = idx[k]
                name = sig if sig in ("t", "contact") else f"{sig}{k}"
                if j >= len(row):
                    raise _err(path, f"row {line} has {len(row)} fields, column {name!r} (field {j + 1}) is missing")
                cell = row[j].strip()
                try:
                    arr[r, c] = float(cell)
                except ValueError:
                    raise _err(path, f"row {line}, column {name!r}: {cell!r} is not a number") from None
        out[sig] = arr[:, 0] if sig in ("t", "contact") else arr
    if joint_names:
        out["joint_names"] = joint_names
    return out


def _named_columns(path, header):
    """The columns named per joint (``q_<joint>``, ``dq_``, ``ddq_``, ``tau_``, ``tau_ext_``):
    ``({column: (signal, joint number)}, joint names)``, the joints numbered in the order of the
    ``q_`` columns; every named signal must name the same joints."""
    found: dict[str, list[tuple[int, str]]] = {}
    for j, name in enumerate(header):
        if _COLUMN.match(name.lower()):
            continue
        m = _NAMED.match(name)
        if m:
            found.setdefault(m.group(1).lower(), []).append((j, m.group(2).strip()))
    if not found:
        return {}, None
    if "q" not in found:
        raise _err(path, f"columns {[header[j] for js in found.values() for j, _ in js][:4]} name joints but no q_<joint> "
                         "column does; name the positions q_<joint> too")
    names = [n for _, n in found["q"]]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise _err(path, f"joint(s) {dup} appear twice among the q_<joint> columns")
    number = {n: k + 1 for k, n in enumerate(names)}
    out = {}
    for sig, cols in found.items():
        have = [n for _, n in cols]
        missing, extra = [n for n in names if n not in have], [n for n in have if n not in number]
        if missing or extra:
            raise _err(path, f"the {sig}_<joint> columns name other joints than q_<joint>: "
                             + "; ".join(x for x in (f"missing {missing}" if missing else "", f"not in q: {extra}" if extra else "") if x))
        for j, n in cols:
            out[j] = (sig, number[n])
    return out, names


def _read_npz(path: Path) -> dict:
    with open(path, "rb") as fh:  # our handle: closed whatever np.load does
        try:
            z = np.load(fh, allow_pickle=False)
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
            raise _err(path, f"cannot read as NPZ ({type(exc).__name__}: {exc})") from None
        if not isinstance(z, np.lib.npyio.NpzFile):
            raise _err(path, "is a single NumPy array (.npy), not an NPZ archive; save the log with "
                             "np.savez(path, t=..., q=..., tau=...)")
        return _npz_arrays(path, z)


def _npz_arrays(path, z) -> dict:
    with z:
        missing = [k for k in ("t", "q", "tau") if k not in z.files]
        if missing:
            raise _err(path, f"missing array(s) {missing}; the file has {z.files} (need t (T,), q and tau (T, N))")
        out = {}
        if "joint_names" in z.files:
            names = z["joint_names"]
            if names.dtype.kind not in "US" or names.ndim != 1:
                raise _err(path, f"array 'joint_names' must be a 1-D array of strings, got dtype {names.dtype} and shape {names.shape}")
            out["joint_names"] = [str(x) for x in names.tolist()]
        for k in ("t", "contact") + _SIGNALS:
            if k not in z.files:
                continue
            try:
                a = z[k]
            except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
                raise _err(path, f"array {k!r} cannot be read ({type(exc).__name__}: {exc}); the file is damaged") from None
            if a.dtype.kind == "c":
                raise _err(path, f"array {k!r} is complex (dtype {a.dtype}); logs hold real numbers")
            if a.dtype.kind not in "fiub":
                raise _err(path, f"array {k!r} is not numeric (dtype {a.dtype})")
            out[k] = np.asarray(a, dtype=np.float64)
    return out


@dataclasses.dataclass(frozen=True)
class LogSource:
    """A log and how to read it, where a plain path is not enough: ``topic``, the JointState
    topic of a ROS bag (default its only one); ``joints``, the joint names of numbered columns in
    column order; ``joint_order``, the joint names the samples must follow (a URDF's movable
    joints, root to tip): the log's joints are reordered to it by name, a joint it lacks is an
    error, and joints it does not list are dropped. Every function that reads a log takes one in
    place of a path (``os.fspath`` gives the file)."""

    path: str
    topic: str | None = None
    joints: tuple | None = None
    joint_order: tuple | None = None
    arrays: dict | None = dataclasses.field(default=None, compare=False, repr=False)
    """Raw signals in memory (:meth:`RobotLog.from_arrays`) instead of a file; ``path`` names them."""

    def __str__(self) -> str:
        return str(self.path)

    def __fspath__(self) -> str:
        return str(self.path)

    def with_order(self, joint_order) -> LogSource:
        return dataclasses.replace(self, joint_order=None if joint_order is None else tuple(joint_order))


def as_source(path) -> LogSource:
    """``path`` as a :class:`LogSource` (unchanged when it is one; a :class:`RobotLog` made from
    arrays gives its raw arrays)."""
    if isinstance(path, LogSource):
        return path
    if isinstance(path, RobotLog):
        return path.as_source()
    return LogSource(str(path))


def read_log(path) -> dict:
    """Read and check a CSV, NPZ or ROS-bag log (a path or a :class:`LogSource`); returns raw
    arrays ``{t, q, tau[, dq, ddq, tau_ext, contact]}`` and, when the joints are named,
    ``joint_names`` (in the order of the arrays) and ``dropped_joints``; a bag adds
    ``source_info`` (topic, first stamp, time source).

    Raises:
        FileNotFoundError, or LogError naming the file, column/array and row of the problem.
    """
    src = as_source(path)
    path = Path(src.path)
    bag = src.arrays is None and is_bag(path)
    if src.topic is not None and not bag:
        raise OptionError(f"{path}: --topic is for ROS bags (.bag, .db3, .mcap or a bag folder); this is a {path.suffix or 'folder'} log")
    if src.arrays is not None:  # converted by RobotLog.from_arrays; copied so that the checks never touch them
        raw, row = {k: (list(v) if k == "joint_names" else np.array(v)) for k, v in src.arrays.items()}, (
            lambda i: f"sample {i}")  # noqa: E731
    elif bag:
        raw, row = read_bag(path, src.topic), lambda i: f"message {i + 1}"  # noqa: E731
        raw["source_info"] = {k: raw.pop(k) for k in ("topic", "t0_s", "time_source")}
    elif path.is_dir():
        raise _err(path, "is a directory; give a log file (.csv or .npz) or a ROS 2 bag folder (with metadata.yaml)")
    elif not path.is_file():
        raise FileNotFoundError(f"no log file at {path}")
    elif path.suffix.lower() == ".npz":
        raw, row = _read_npz(path), lambda i: f"index {i}"  # noqa: E731
    elif path.suffix.lower() in (".csv", ".txt"):
        raw, row = _read_csv(path), lambda i: f"row {i + 2}"  # noqa: E731
    else:
        raise _err(path, "unknown log format: use a .csv file with a header, an .npz file or a ROS bag (.bag, .db3, .mcap)")
    names = raw.pop("joint_names", None)
    info = raw.pop("source_info", None)
    _check_raw(path, raw, row)
    raw = _ordered(path, raw, _joint_names(path, names, src.joints, raw["q"].shape[1]), src.joint_order)
    if info is not None:
        raw["source_info"] = info
    return raw


def _joint_names(path, names, joints, n):
    """The log's joint names: its own (named columns, a bag), or ``joints`` for numbered columns."""
    if joints is not None:
        joints = [str(j).strip() for j in joints]
        if names is not None:
            raise OptionError(f"{path}: the log names its joints already ({', '.join(names[:4])}...); --joints is for numbered columns")
        if len(joints) != n:
            raise OptionError(f"{path}: --joints names {len(joints)} joints but the log has {n} ({joints[:8]})")
        dup = sorted({j for j in joints if joints.count(j) > 1})
        if dup:
            raise OptionError(f"{path}: --joints lists {dup} twice")
        return joints
    return names


def _ordered(path, raw, names, order):
    """The arrays in the joint order ``order`` (by name), joints outside it dropped."""
    if names is None:
        return raw
    if order is None:
        return raw | {"joint_names": list(names), "dropped_joints": []}
    order = [str(j) for j in order]
    missing = [j for j in order if j not in names]
    if missing:
        raise LogError(f"{path}: joint(s) {missing} of the robot description are not in the log, whose joints are {list(names)}")
    idx = np.array([names.index(j) for j in order])
    out = {k: (a[:, idx] if a.ndim == 2 else a) for k, a in raw.items()}
    return out | {"joint_names": order, "dropped_joints": [j for j in names if j not in order]}


def _check_raw(path, raw, row) -> None:
    """The checks of :func:`read_log` on the raw arrays (shapes, finite, physical, increasing t)."""
    t = raw["t"]
    if t.ndim != 1:
        raise _err(path, f"t must be one-dimensional (T,), got shape {t.shape}")
    T = len(t)
    if raw["q"].ndim != 2:
        raise _err(path, f"q must have shape (T, N), got {raw['q'].shape}")
    N = raw["q"].shape[1]
    if N < 1:
        raise _err(path, "q has no joints (shape (T, 0))")
    for k, a in raw.items():
        if k in ("t", "contact"):
            if a.shape != (T,):
                raise _err(path, f"{k} must have shape ({T},) to match t, got {a.shape}")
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
        limit = 1e12 if k == "t" else MAX_MAGNITUDE
        big = np.abs(a) > limit
        if big.any():
            i = int(np.argwhere(big)[0][0])
            col = k if a.ndim == 1 else f"{k}{int(np.argwhere(big)[0][1]) + 1}"
            raise _err(path, f"{row(i)}, column {col!r}: {a[big][0]:g} is not a physical value (|value| > {limit:g}); "
                             "check the units (SI: s, rad, rad/s, rad/s², Nm) and the file")
    if "contact" in raw:
        c = raw["contact"]
        if np.any(c != np.round(c)) or np.any(c < 0) or np.any(c > N):
            i = int(np.argmax((c != np.round(c)) | (c < 0) | (c > N)))
            raise _err(path, f"{row(i)}, column 'contact': {c[i]:g}; the contact label is 0 (no contact) or a link number 1..{N}")
    if T < MIN_SAMPLES:
        raise _err(path, f"too few samples: {T} (need at least {MIN_SAMPLES})")
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.argmax(dt <= 0))
        raise _err(path, f"time stamps do not increase at {row(i + 1)} (t = {t[i + 1]:g} after {t[i]:g})")


def check_gap_factor(gap_factor) -> float:
    """The gap rule's factor, checked: a number > 1 (a step longer than this many median steps is a gap)."""
    try:
        f = float(gap_factor)
    except (TypeError, ValueError):
        f = float("nan")
    if not (np.isfinite(f) and f > 1.0):
        raise OptionError(f"the gap factor must be a number > 1 (a step longer than this many median steps splits the log), "
                          f"got {gap_factor!r}.")
    return f


def gap_segments(t, gap_factor: float = GAP_FACTOR) -> list[tuple[int, int]]:
    """``(start, stop)`` of the runs of samples whose steps are at most ``gap_factor`` median
    steps (default :data:`GAP_FACTOR`): the one gap rule of every command."""
    dt = np.diff(t)
    gap = np.flatnonzero(dt > check_gap_factor(gap_factor) * np.median(dt))
    edges = [0] + [int(i) + 1 for i in gap] + [len(t)]
    return list(zip(edges[:-1], edges[1:]))


def _min_filter_samples(order: int) -> int:
    """The fewest samples a zero-phase Butterworth of this order can filter (scipy's padding)."""
    n_sections = (order + 1) // 2
    return max(MIN_SAMPLES, 3 * (2 * n_sections + 1) + 1)


def _derivatives(t, q, dq, cutoff_hz, order):
    """(dq, ddq) of one segment at its own time stamps: missing ones by filtering and
    differentiating on a uniform grid of the median step, interpolated back when the segment's
    steps are not uniform (within 1 %)."""
    g = UniformGrid(t)
    if dq is None:
        dq_g, ddq_g = differentiate(g.grid, g.to_grid(q), cutoff_hz=cutoff_hz, order=order)
        return g.back(dq_g), g.back(ddq_g)
    ddq_g = np.gradient(lowpass(g.to_grid(dq), g.Ts, cutoff_hz, order), g.Ts, axis=0)
    return dq, g.back(ddq_g)


def _provenance(has_dq: bool, has_ddq: bool, filter_inputs: bool) -> dict:
    """Where each model input of a loaded log comes from (the preprocessing record's words)."""
    pre = {"filter_inputs": bool(filter_inputs)}
    if filter_inputs:
        pre["q"] = "low-pass of the file's q"
    if not has_dq:
        pre["dq"] = "low-pass + central differences of q"
        pre["ddq"] = ("low-pass of the file's ddq" if filter_inputs else "from the file") if has_ddq \
            else "low-pass + central differences of q"
    elif filter_inputs:
        pre["dq"] = "low-pass of the file's dq"
        pre["ddq"] = "low-pass of the file's ddq" if has_ddq else "central differences of the filtered dq"
    else:
        pre["dq"] = "from the file"
        pre["ddq"] = "from the file" if has_ddq else "low-pass + central differences of dq"
    return pre


def _kept_segments(segs, keep) -> tuple:
    """The ``(start, stop)`` segments of the samples that ``keep`` keeps (whole segments are kept
    or dropped), as indices into the kept samples."""
    out, pos = [], 0
    for a, b in segs:
        if keep[a]:
            out.append((pos, pos + b - a))
            pos += b - a
    return tuple(out)


def load_log(path, *, cutoff_hz: float = DEFAULT_CUTOFF_HZ, filter_order: int = 4, filter_inputs: bool = False,
             gap_factor: float = GAP_FACTOR) -> RobotLog:
    """Read, check and preprocess one log file (see the module docstring).

    ``filter_inputs=True`` low-passes *every* model input at ``cutoff_hz``, per segment: q and
    a logged q̇ (and a logged q̈) are filtered, a missing q̈ is the central difference of the
    filtered q̇ (:func:`~lagrangian_gp.data.preprocess.filter_segment`); the torque stays as
    recorded. This is the preprocessing of the data-derived cut-off (``docs/theory.md``,
    "Preprocessing and noise rules"). The default filters only what it derives. ``gap_factor``:
    a step longer than this many median steps splits the log (:func:`gap_segments`).

    Raises:
        LogError for a malformed file; OptionError for a cut-off the log cannot carry (not
        below its Nyquist frequency).
    """
    if not (isinstance(cutoff_hz, (int, float)) and np.isfinite(cutoff_hz) and cutoff_hz > 0):
        raise OptionError(f"the cut-off frequency must be a positive number of Hz, got {cutoff_hz!r}")
    raw = read_log(path)
    t = raw["t"]
    segs = gap_segments(t, gap_factor)
    step = np.concatenate([np.diff(t[a:b]) for a, b in segs if b - a > 1] or [np.diff(t)])
    Ts = float(np.median(step))
    nyquist = 0.5 / Ts
    pre = {"cutoff_hz": float(cutoff_hz), "filter_order": int(filter_order), "sample_time_s": Ts,
           "segments": len(segs), "gap_factor": float(gap_factor)}
    need_filter = filter_inputs or "dq" not in raw or "ddq" not in raw
    if need_filter and not cutoff_hz < nyquist:
        raise OptionError(f"{path}: the cut-off {cutoff_hz:g} Hz is not below the log's Nyquist frequency {nyquist:g} Hz "
                          f"(median sample time {Ts:g} s); use --cutoff-hz below {nyquist:g}")
    if len(segs) > 1:
        pre["gaps"] = [{"after_t_s": float(t[a - 1]), "length_s": float(t[a] - t[a - 1])} for a, _ in segs[1:]]
    keep = np.ones(len(t), dtype=bool)
    dq = raw.get("dq")
    ddq = raw.get("ddq")
    q_out = raw["q"].copy() if filter_inputs else raw["q"]
    dq_out = np.empty_like(raw["q"]) if dq is None else (dq.copy() if filter_inputs else dq)
    ddq_out = np.empty_like(raw["q"]) if ddq is None else (ddq.copy() if filter_inputs else ddq)
    dropped = []
    if need_filter:
        shortest = _min_filter_samples(filter_order)
        for a, b in segs:
            # uneven stamps are filtered on a uniform grid of the median step, which may hold fewer points
            if b - a < shortest or (b - a > 1 and len(UniformGrid(t[a:b]).grid) < shortest):
                keep[a:b] = False
                dropped.append((a, b))
                continue
            if filter_inputs:
                q_out[a:b], dq_out[a:b], d2 = filter_segment(t[a:b], raw["q"][a:b], None if dq is None else dq[a:b],
                                                            cutoff_hz, filter_order)
                ddq_out[a:b] = d2 if ddq is None else UniformGrid(t[a:b]).lowpass(ddq[a:b], cutoff_hz, filter_order)
                continue
            d1, d2 = _derivatives(t[a:b], raw["q"][a:b], None if dq is None else dq[a:b], cutoff_hz, filter_order)
            if dq is None:
                dq_out[a:b] = d1
            if ddq is None:
                ddq_out[a:b] = d2
    pre["resampled"] = False
    if need_filter and any(np.max(np.abs(np.diff(t[a:b]) - np.median(np.diff(t[a:b])))) > 0.01 * np.median(np.diff(t[a:b]))
                           for a, b in segs if b - a >= 2 and keep[a]):
        pre["resampled"] = ("non-uniform time stamps: derivatives computed on a uniform grid of each segment's median "
                            "step and interpolated back to the recorded time stamps")
    pre.update(_provenance(dq is not None, ddq is not None, filter_inputs))
    if raw.get("joint_names") is not None:
        pre["joints"] = {"names": list(raw["joint_names"]), "dropped": list(raw.get("dropped_joints", []))}
    if raw.get("source_info") is not None:
        pre["bag"] = dict(raw["source_info"])
    pre["dropped_samples"] = int(np.sum(~keep))
    if dropped:
        spans = ", ".join(f"t = {t[a]:g}-{t[b - 1]:g} s ({b - a} samples)" for a, b in dropped[:5])
        warnings.warn(f"{path}: {len(dropped)} segment(s) too short to filter were dropped: {spans}"
                      f"{' ...' if len(dropped) > 5 else ''}", LogWarning, stacklevel=2)
    idx = np.flatnonzero(keep)
    if len(idx) < MIN_SAMPLES:
        why = ("the log is cut into short pieces by gaps" if len(segs) > 1 else
               f"its {len(t)} uneven time stamps give {len(UniformGrid(t).grid)} points on a uniform grid of the median "
               f"step, fewer than the {shortest} a zero-phase low-pass needs")
        raise _err(path, f"only {len(idx)} samples remain after dropping segments too short to filter "
                         f"(need at least {MIN_SAMPLES}): {why}; record a longer log, or log dq and ddq so that nothing "
                         "needs filtering")
    kept_segs = _kept_segments(segs, keep)
    pick = lambda a: None if a is None else a[idx]  # noqa: E731
    contact = raw.get("contact")
    names = raw.get("joint_names")
    log = RobotLog(t[idx], q_out[idx], dq_out[idx], ddq_out[idx], raw["tau"][idx], pick(raw.get("tau_ext")), str(path), pre,
                   kept_segs, idx, None if contact is None else contact[idx].astype(int), None if names is None else tuple(names))
    for name in ("dq", "ddq"):
        a = getattr(log, name)
        if not np.all(np.isfinite(a)) or np.any(np.abs(a) > MAX_MAGNITUDE):
            raise _err(path, f"the derived {name} is not finite or not physical (|value| > {MAX_MAGNITUDE:g}); check q and its units")
    return log


def raw_segments(path, *, filter_order: int = 4, gap_factor: float = GAP_FACTOR) -> list[tuple]:
    """The log's segments as recorded, ``[(t, q, dq or None, tau), ...]`` (``dq`` ``None`` when
    the file has none): split at gaps as :func:`load_log` does, with the same segments too short
    to filter left out, so that they pair with the loaded log's :attr:`RobotLog.segments`. What
    the data-derived rules (:mod:`lagrangian_gp.data.rules`) start from."""
    raw = read_log(path)
    t = raw["t"]
    shortest = _min_filter_samples(filter_order)
    dq = raw.get("dq")
    return [(t[a:b], raw["q"][a:b], None if dq is None else dq[a:b], raw["tau"][a:b])
            for a, b in gap_segments(t, gap_factor) if b - a >= shortest]


def load_logs(paths, **kwargs) -> list[RobotLog]:
    """:func:`load_log` for several files, which must have the same number of joints."""
    logs = [load_log(p, **kwargs) for p in paths]
    ns = {lg.n_dof for lg in logs}
    if len(ns) > 1:
        raise LogError(f"the logs have different joint counts: {[(lg.source, lg.n_dof) for lg in logs]}")
    return logs


def static_joints(q, dq, *, position_tol: float = 1e-3, velocity_tol: float = 1e-3) -> list[int]:
    """1-based joints that do not move in the data: range of q below ``position_tol`` [rad] and
    largest |q̇| below ``velocity_tol`` [rad/s]. A model cannot learn how such a joint's torque
    depends on its motion."""
    q, dq = np.asarray(q), np.asarray(dq)
    return [j + 1 for j in range(q.shape[1]) if np.ptp(q[:, j]) < position_tol and np.max(np.abs(dq[:, j])) < velocity_tol]


def write_log(path, t, q, tau, *, dq=None, ddq=None, tau_ext=None, contact=None, overwrite: bool = False,
              joint_names=None) -> None:
    """Write a log as CSV (header ``t, q1.., [dq1..], [ddq1..], tau1.., [tau_ext1..], [contact]``)
    or NPZ; ``contact`` is the (T,) integer label (0 = no contact, k = contact on link k).
    ``joint_names``: columns named per joint instead (``q_<joint>``, …; an NPZ array
    ``joint_names``)."""
    path = Path(path)
    check_output_path(path, overwrite=overwrite)
    if path.suffix.lower() not in (".csv", ".npz"):
        raise OutputError(f"{path}: a log file ends in .csv or .npz, got {path.suffix or 'no suffix'!r}")
    sig = {"q": q, "dq": dq, "ddq": ddq, "tau": tau, "tau_ext": tau_ext}
    sig = {k: np.asarray(v, dtype=np.float64) for k, v in sig.items() if v is not None}
    t = np.asarray(t, dtype=np.float64)
    extra = {} if contact is None else {"contact": np.asarray(contact, dtype=np.float64)}
    if joint_names is not None:
        joint_names = [str(j) for j in joint_names]
        if len(joint_names) != sig["q"].shape[1] or len(set(joint_names)) != len(joint_names) or any(
                not j or "," in j for j in joint_names):
            raise OutputError(f"{path}: joint_names must be {sig['q'].shape[1]} distinct names without commas, got {joint_names}")
    if path.suffix.lower() == ".npz":
        names_arr = {} if joint_names is None else {"joint_names": np.asarray(joint_names)}
        np.savez(path, t=t, **sig, **extra, **names_arr)
        return
    names, cols = ["t"], [t[:, None]]
    for k, a in sig.items():
        names += [f"{k}{j + 1}" if joint_names is None else f"{k}_{joint_names[j]}" for j in range(a.shape[1])]
        cols.append(a)
    if contact is not None:
        names.append("contact")
        cols.append(extra["contact"][:, None])
    np.savetxt(path, np.concatenate(cols, axis=1), delimiter=",", header=",".join(names), comments="", fmt="%.17g")
