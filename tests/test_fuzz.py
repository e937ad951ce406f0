# SPDX-License-Identifier: MIT
"""Property-based tests of everything a user's files reach: generated logs and model files -
random shapes, gaps, NaN/inf/huge values, header noise, truncated and flipped bytes - through
``load_log``, ``lagrangian_gp.load`` and ``cli.main``. Either a correct result or one of the
project's error types; never another exception, never a non-finite number in a written file,
never a changed byte in an existing file.

CI runs a fixed, bounded set of examples (derandomized). To search longer:
``LGP_FUZZ_EXAMPLES=2000 python -m pytest tests/test_fuzz.py -p no:randomly``.
"""

import io
import json
import os
import warnings

import numpy as np
import pytest
from conftest import TWO_LINK_HP, two_link_data
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import lagrangian_gp as lgp
from lagrangian_gp.cli import main
from lagrangian_gp.data.logs import LogWarning, load_log
from lagrangian_gp.errors import LagrangianGPError

EXAMPLES = int(os.environ.get("LGP_FUZZ_EXAMPLES", "30"))
FUZZ = settings(max_examples=EXAMPLES, derandomize=True, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture, HealthCheck.data_too_large])
ALLOWED = (LagrangianGPError, FileNotFoundError)

values = st.one_of(
    st.floats(-3, 3, allow_nan=False),
    st.sampled_from([np.nan, np.inf, -np.inf, 1e300, -1e7, 0.0]),
)


@st.composite
def log_arrays(draw, lengths=st.integers(0, 60)):
    T = draw(lengths)
    n = draw(st.integers(1, 3))
    steps = draw(st.lists(st.sampled_from([1e-3, 1e-3, 1e-3, 1.1e-3, 0.9e-3, 8e-3, 5.0, 86400.0, 0.0, -1e-3]), min_size=T, max_size=T))
    t = np.cumsum(np.asarray(steps, dtype=float)) if T else np.zeros(0)
    clean = draw(st.booleans())
    if clean:
        q = np.sin(np.outer(np.arange(T) / 10.0, np.arange(1, n + 1)))
        tau = np.cos(np.outer(np.arange(T) / 10.0, np.arange(1, n + 1)))
    else:
        q = np.asarray(draw(st.lists(values, min_size=T * n, max_size=T * n)), dtype=float).reshape(T, n)
        tau = np.asarray(draw(st.lists(values, min_size=T * n, max_size=T * n)), dtype=float).reshape(T, n)
    return t, q, tau


def _csv_text(t, q, tau, header_style, sep):
    n = q.shape[1]
    names = ["t"] + [f"q{j + 1}" for j in range(n)] + [f"tau{j + 1}" for j in range(n)]
    if header_style == "upper":
        names = [x.upper() for x in names]
    elif header_style == "spaces":
        names = [f" {x} " for x in names]
    elif header_style == "missing":
        names = names[:-1]
    elif header_style == "duplicate":
        names = names[:2] + names[1:]
    body = "\n".join(sep.join(repr(float(v)) for v in row) for row in np.column_stack([t, q, tau])) if len(t) else ""
    return sep.join(names) + "\n" + body + "\n"


def _check_log(log, T):
    assert 1 <= len(log) <= T
    for a in (log.t, log.q, log.dq, log.ddq, log.tau):
        assert np.all(np.isfinite(a))
    for a, b in log.segments:
        assert np.all(np.diff(log.t[a:b]) > 0)
    assert np.all((log.rows >= 0) & (log.rows < T))


@FUZZ
@given(data=log_arrays(), fmt=st.sampled_from(["csv", "npz"]), header=st.sampled_from(["plain", "upper", "spaces", "missing", "duplicate"]),
       sep=st.sampled_from([",", ";", "\t"]), bom=st.booleans(), cut=st.one_of(st.none(), st.integers(0, 400)))
def test_any_log_file_loads_or_gets_a_project_error(tmp_path_factory, data, fmt, header, sep, bom, cut):
    t, q, tau = data
    d = tmp_path_factory.mktemp("log")
    path = d / f"log.{fmt}"
    if fmt == "csv":
        text = ("\ufeff" if bom else "") + _csv_text(t, q, tau, header, sep)
        raw = text.encode()
    else:
        buf = io.BytesIO()
        np.savez(buf, t=t, q=q, tau=tau)
        raw = buf.getvalue()
    path.write_bytes(raw if cut is None else raw[:cut])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LogWarning)
        try:
            log = load_log(path)
        except ALLOWED:
            return
    _check_log(log, len(t))


@pytest.fixture(scope="module")
def model_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("models")
    rng = np.random.default_rng(0)
    data = two_link_data(rng, 6, sigma_tau=0.05)
    lgp.fit(*data, noise_tau=0.01, noise_ddq=1e-4, hyperparameters=TWO_LINK_HP, optimize=False).save(d / "lgp.npz")
    from lagrangian_gp.baselines import fit_segp

    fit_segp(*data, max_iter=3).save(d / "segp.npz")
    return {p.stem: p.read_bytes() for p in d.iterdir()}


json_values = st.recursive(st.one_of(st.none(), st.booleans(), st.integers(-5, 5), st.floats(-1e3, 1e3), st.text(max_size=5)),
                           lambda c: st.one_of(st.lists(c, max_size=3), st.dictionaries(st.text(max_size=4), c, max_size=3)),
                           max_leaves=6)


def _mutate(raw: bytes, kind, pos, byte, key_index, value, array_choice):
    if kind == "truncate":
        return raw[: pos % max(1, len(raw))]
    if kind == "flip":
        b = bytearray(raw)
        b[pos % len(b)] ^= byte or 1
        return bytes(b)
    with np.load(io.BytesIO(raw)) as z:
        members = {k: z[k] for k in z.files}
    if kind == "header":
        h = json.loads(str(members["header"]))
        keys = sorted(h)
        k = keys[key_index % len(keys)]
        if value is None:
            h.pop(k)
        else:
            h[k] = value
        members["header"] = np.array(json.dumps(h))
    else:
        names = sorted(k for k in members if k != "header")
        k = names[key_index % len(names)]
        members[k] = array_choice(members[k])
    buf = io.BytesIO()
    np.savez(buf, **members)
    return buf.getvalue()


ARRAY_CHANGES = [
    lambda a: np.full_like(a, np.nan, dtype=float),
    lambda a: a * 1e300,
    lambda a: -np.abs(a) - 1.0,
    lambda a: a.reshape(-1)[:-1] if a.size > 1 else np.zeros((0,)),
    lambda a: np.zeros(a.shape + (2,)),
    lambda a: a.astype(complex),
    lambda a: np.array(["text"] * max(1, a.size)),
]


@FUZZ
@given(which=st.sampled_from(["lgp", "segp"]), kind=st.sampled_from(["truncate", "flip", "header", "array"]),
       pos=st.integers(0, 10**6), byte=st.integers(0, 255), key_index=st.integers(0, 50), value=st.one_of(st.none(), json_values),
       change=st.integers(0, len(ARRAY_CHANGES) - 1))
def test_any_damaged_model_file_loads_or_gets_a_project_error(tmp_path_factory, model_files, which, kind, pos, byte, key_index, value, change):
    raw = _mutate(model_files[which], kind, pos, byte, key_index, value, ARRAY_CHANGES[change])
    path = tmp_path_factory.mktemp("m") / "m.npz"
    path.write_bytes(raw)
    try:
        with warnings.catch_warnings():  # a damaged stored factorisation is recomputed, with this warning
            warnings.simplefilter("ignore", lgp.errors.ModelFileWarning)
            m = lgp.load(path)
    except ALLOWED:
        return
    try:
        g = m.torque(np.zeros(2), np.zeros(2), np.zeros(2))
    except ALLOWED:
        return
    # every array of a loaded model was checked (finite, in bounds, a positive-definite Gram matrix): it predicts numbers
    assert np.all(np.isfinite(np.asarray(g.mean))) and np.all(np.isfinite(np.asarray(g.cov)))


@FUZZ
@given(data=log_arrays(lengths=st.sampled_from([24, 48])), command=st.sampled_from(["predict", "evaluate", "observe"]),
       existing=st.booleans())
def test_the_cli_never_raises_never_writes_nan_and_never_replaces_a_file(tmp_path_factory, model_files, data, command, existing):
    t, q, tau = data
    if q.shape[1] != 2:
        q, tau = np.resize(q, (len(t), 2)), np.resize(tau, (len(t), 2))
    d = tmp_path_factory.mktemp("cli")
    (d / "m.npz").write_bytes(model_files["lgp"])
    np.savez(d / "log.npz", t=t, q=q, tau=tau)
    out = d / ("out.json" if command == "evaluate" else "out.csv")
    if existing:
        out.write_text("the user's file")
    args = [command, str(d / "m.npz"), str(d / "log.npz")] + (["--json", str(out)] if command == "evaluate" else ["--out", str(out)])
    code = main(args)
    assert code in (0, 1)
    if existing:
        assert out.read_text() == "the user's file"
    elif code == 0:
        text = out.read_text().lower()
        assert "nan" not in text and "inf" not in text
    assert sorted(p.name for p in d.iterdir()) <= sorted(["m.npz", "log.npz", out.name])  # no temporary left behind
