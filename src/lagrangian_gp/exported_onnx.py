# SPDX-License-Identifier: MIT
"""The observer step as an ONNX graph (``lgp export MODEL --format onnx``), for a control loop
that runs onnxruntime (C++, C, Python, ...) instead of Python and JAX; run again from the file
with :func:`load_onnx` (``lgp observe --runtime onnx``).

One graph does one sample, in float64, with the observer's state passed in and out explicitly
(n joints; every input and output is a float64 tensor, documented in the file itself):

* inputs ``t_prev () s, p_prev (n,), r (n,), s (n,)`` (the state), ``t () s, q (n,) rad,
  dq (n,) rad/s, tau_m (n,) Nm`` (the sample) and ``reset ()``: 1 for the first sample of a
  log (the state inputs are then ignored and the observer starts from this sample with r = 0;
  a reset on a sample that is not finite is rejected, ``valid`` 0, and the state inputs are
  passed through: reset again on the next sample), 0 for every other;
* outputs ``next_t_prev, next_p_prev, next_r, next_s`` (the state for the next call) and
  ``r_out (n,) Nm`` (the external-torque estimate), ``valid ()`` (0 for a rejected sample: a
  non-finite value or a time stamp that does not increase; the state is then held).

A contact detector's graph (``--detector``) carries the detector's state as well
(:data:`~lagrangian_gp.exported.DETECTOR_STATE`, each with the prefix ``next_`` on the way out)
and returns the decision (:data:`~lagrangian_gp.exported.DETECTOR_OUTPUTS`).

Everything of the model is a constant of the graph (the posterior's weights and factors are
computed at export; nothing is factorised at run time). How the graph is made, and the two
substitutions that keep it float64 (atan, the observer's linear solves), is in
:mod:`lagrangian_gp.onnx_graph`. The model's ``metadata_props`` hold the manifest (JSON): what
it was made from, the inputs and outputs by name, shape and unit, the package version.

What the exported step cannot do: adapt or refit online (it is the model at export), take
another joint count or a batch (shapes are fixed), or run in float32 without a loss of accuracy.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from .detection import DetectorState
from .errors import ModelFileError, OptionError
from .exported import (DETECTOR_OUTPUTS, DETECTOR_STATE, INPUTS, OUTPUTS, check_exportable_detector, detector_functions,
                       detector_state, observer_state, specs, state_class, step_manifest)
from .observers import AbstractMomentumObserver
from .onnx_graph import OPSET, UnsupportedPrimitive, jaxpr_to_onnx
from .records import atomic_write, check_output_path

__all__ = ["export_observer_onnx", "export_detector_onnx", "OnnxObserver", "load_onnx", "RESET"]

RESET = ("reset", "()", "1: start the observer at this sample (the state inputs are ignored), 0: a step")
MANIFEST_KEY = "lagrangian_gp.manifest"


def _onnx():
    try:
        import onnx
        import onnxruntime
    except ImportError as exc:
        raise OptionError(f"the ONNX export needs onnx and onnxruntime: pip install 'lagrangian_gp[onnx]' ({exc})") from None
    return onnx, onnxruntime


def _reset_sample(observer, t, q, dq, tau_m):
    """``(ok, t, q, dq)`` of a reset: the observer's own hold-and-flag rule (a sample that is not
    finite is rejected and the state held), with the rejected values replaced by zeros."""
    ok, q_, dq_, _ = observer.checked_sample(t, q, dq, tau_m)
    return ok, jnp.where(ok, t, jnp.zeros_like(t)), q_, dq_


def _observer_step(observer):
    k, cls = len(observer_state(observer)), state_class(observer)

    def step(*args):  # the state's k arrays, then t, q, dq, tau_m, reset
        t, q, dq, tau_m, reset = args[k:]
        first = reset > 0.5
        ok, *safe = _reset_sample(observer, t, q, dq, tau_m)
        init = observer.initial_state(*safe)
        held = cls(*args[:k])
        new, out = observer.step(held, t, q, dq, tau_m)
        start = cls(*(jnp.where(ok, a, b) for a, b in zip(init, held)))
        pick = lambda a, b: jnp.where(first, a, b)  # noqa: E731
        return (*(pick(a, b) for a, b in zip(start, new)), pick(start.r, out.r),
                pick(ok.astype(jnp.float64), out.valid.astype(jnp.float64)))

    return step


def _detector_step(detector):
    init, step = detector_functions(detector)
    k = len(detector_state(detector))

    def both(*args):
        state, (t, q, dq, tau_m, reset) = args[:k], args[k:]
        first = reset > 0.5
        ok, *safe = _reset_sample(detector.observer, t, q, dq, tau_m)
        fresh = tuple(jnp.where(ok, a, b) for a, b in zip(init(*safe), state))
        new = step(*state, t, q, dq, tau_m)
        # at a reset: the fresh state (held on a sample that is not finite), r = 0, no contact
        # (the threshold output is the next call's)
        at_start = (*fresh, fresh[2], new[k + 1], 0.0, 0.0, 0.0, ok.astype(jnp.float64))
        return tuple(jnp.where(first, a, b) for a, b in zip(at_start, new))

    return both


def _names(rows):
    return [r[0] for r in rows]


def _write(model, out, manifest):
    """The graph with its manifest to ``out``, after onnxruntime has loaded it (a file it cannot run is never written)."""
    _, ort = _onnx()
    entry = model.metadata_props.add()
    entry.key, entry.value = MANIFEST_KEY, json.dumps(manifest, default=str)
    data = model.SerializeToString()
    try:
        _session(data)
    except _ort_errors(ort) as exc:
        raise OptionError(f"onnxruntime cannot run the exported graph ({type(exc).__name__}: {exc}); export with --format stablehlo") from None
    atomic_write(out, lambda fh: fh.write(data))
    return manifest


def _convert(fun, args, inputs, outputs):
    docs = {name: f"{shape} {unit}" for name, shape, unit in inputs + outputs}
    try:
        return jaxpr_to_onnx(fun, args, _names(inputs), _names(outputs), doc=docs)
    except UnsupportedPrimitive as exc:
        raise OptionError(f"this observer cannot be written as ONNX: it needs {exc}, which the ONNX export has no "
                          "translation for; export it with --format stablehlo") from None


def _onnx_manifest(kind, n, state, inputs, outputs) -> dict:
    """:func:`~lagrangian_gp.exported.step_manifest` of a one-graph ONNX step: the format, the
    state's names (fed back as ``next_*``) and the step's inputs and outputs (no init function)."""
    m = step_manifest(kind, n, state, inputs, outputs)
    return m | {"format": f"ONNX (opset {OPSET})", "state": _names(state), "functions": {"step": m["functions"]["step"]}}


def _next(rows):
    return tuple((f"next_{name}", shape, unit) for name, shape, unit in rows)


def export_observer_onnx(observer: AbstractMomentumObserver, out, *, description: dict, overwrite: bool = False) -> dict:
    """Write ``observer``'s step (module docstring) as an ONNX file ``out``; returns the manifest.
    ``description``: what the step was made from (model file, observer, gain). On a model with
    the pre-sliding friction term the state also holds ``q_prev`` and ``h``
    (:data:`~lagrangian_gp.exported.PRESLIDING_STATE`)."""
    _onnx()
    out = check_output_path(out, suffix=".onnx", overwrite=overwrite)
    n = observer.n_dof
    sc, vec = np.zeros(()), np.zeros(n)
    rows = observer_state(observer)
    inputs = rows + INPUTS[4:] + (RESET,)
    outputs = _next(rows) + OUTPUTS[4:]
    model = _convert(_observer_step(observer), (sc, *([vec] * (len(rows) - 1)), sc + 1e-3, vec, vec, vec, sc), inputs, outputs)
    return _write(model, out, _onnx_manifest("observer", n, rows, inputs, outputs) | description)


def export_detector_onnx(detector, out, *, description: dict, overwrite: bool = False) -> dict:
    """A contact detector's step (observer, threshold, decision) as ONNX, like
    :func:`export_observer_onnx`: the state :data:`~lagrangian_gp.exported.DETECTOR_STATE` in,
    the same with ``next_`` and the decision out; the threshold's levels are constants. A
    threshold that adapts online, or a detector that needs the measured acceleration, is refused."""
    check_exportable_detector(detector)
    _onnx()
    out = check_output_path(out, suffix=".onnx", overwrite=overwrite)
    n = detector.n_dof
    rows = detector_state(detector)
    inputs = rows + INPUTS[4:] + (RESET,)
    outputs = _next(rows) + DETECTOR_OUTPUTS[len(DETECTOR_STATE):]
    args = [np.zeros(s.shape) for s in specs(inputs, n)]
    args[len(rows)] = args[len(rows)] + 1e-3  # t after t_prev
    model = _convert(_detector_step(detector), tuple(args), inputs, outputs)
    return _write(model, out, _onnx_manifest("detector", n, rows, inputs, outputs) | {"detector": detector.describe(), **description})


class OnnxObserver:
    """An exported ONNX observer (or detector) step in an onnxruntime session (one thread, as a
    control loop runs it): ``manifest``, :meth:`step` (one call) and :meth:`run` (a log, one call
    per sample, the first with ``reset = 1``), which returns what
    :meth:`lagrangian_gp.exported.ExportedObserver.run` returns."""

    def __init__(self, manifest: dict, session):
        self.manifest, self.session = manifest, session
        self.n_dof = int(manifest["n_dof"])
        self.state_names = list(manifest["state"])
        self.input_names = [i.name for i in session.get_inputs()]
        self.output_names = [o.name for o in session.get_outputs()]

    @property
    def kind(self) -> str:
        return self.manifest.get("kind", "observer")

    def initial_state(self) -> dict:
        """Zeros of the state inputs (what the first call, with ``reset = 1``, ignores)."""
        shapes = {i.name: i.shape for i in self.session.get_inputs()}
        return {name: np.zeros(shapes[name], dtype=np.float64) for name in self.state_names}

    def step(self, state: dict, t, q, dq, tau_m, reset: bool = False):
        """One sample: ``(next state dict, outputs dict)``."""
        feed = dict(state, t=np.asarray(t, np.float64), q=np.asarray(q, np.float64), dq=np.asarray(dq, np.float64),
                    tau_m=np.asarray(tau_m, np.float64), reset=np.asarray(1.0 if reset else 0.0))
        res = dict(zip(self.output_names, self.session.run(None, feed)))
        return {name: res[f"next_{name}"] for name in self.state_names}, res

    def run(self, t, q, dq, tau_m):
        """Over a log, one call per sample (module docstring of :mod:`lagrangian_gp.exported`)."""
        t, q, dq, tau = (np.asarray(a, dtype=np.float64) for a in (t, q, dq, tau_m))
        state, rows = self.initial_state(), []
        for k in range(len(t)):
            state, res = self.step(state, t[k], q[k], dq[k], tau[k], reset=k == 0)
            rows.append(res)
        col = lambda name: np.stack([np.asarray(r[name]) for r in rows])  # noqa: E731
        valid = col("valid") > 0.5
        if self.kind != "detector":
            return col("r_out"), valid
        th = col("threshold")
        th[0] = th[min(1, len(th) - 1)]  # the first sample's threshold: the one the detector runs with
        return col("r_out"), valid, col("contact") > 0.5, col("link_out").astype(int), th


def _ort_errors(ort):
    S = ort.capi.onnxruntime_pybind11_state
    return tuple(getattr(S, name) for name in ("Fail", "InvalidArgument", "InvalidGraph", "InvalidProtobuf", "NotImplemented",
                                               "RuntimeException") if hasattr(S, name))


def _session(data: bytes, threads: int = 1):
    """An onnxruntime CPU session of the serialized graph, ``threads`` threads, sequential."""
    _, ort = _onnx()
    so = ort.SessionOptions()
    so.intra_op_num_threads = so.inter_op_num_threads = threads
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    return ort.InferenceSession(data, so, providers=["CPUExecutionProvider"])


def load_onnx(path, *, threads: int = 1) -> OnnxObserver:
    """Load an exported ONNX step (``lgp export --format onnx``) into an onnxruntime session
    (``threads`` threads; one, as a control loop runs it, by default)."""
    onnx, ort = _onnx()
    from google.protobuf.message import DecodeError

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no exported step at {path}")
    try:
        model = onnx.load(str(path))
        manifest = json.loads({p.key: p.value for p in model.metadata_props}[MANIFEST_KEY])
        session = _session(model.SerializeToString(), threads)
    except (KeyError, ValueError, DecodeError, *_ort_errors(ort)) as exc:
        raise ModelFileError(f"{path}: not an ONNX observer step written by lgp export ({type(exc).__name__}: {exc})") from None
    return OnnxObserver(manifest, session)
