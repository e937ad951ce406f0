# SPDX-License-Identifier: MIT
"""The observer step outside Python: one momentum-observer step of a fitted model, exported as
StableHLO through ``jax.export`` (``lgp export MODEL --format stablehlo``), with its state passed
explicitly, and run again from the file (``lgp observe --runtime stablehlo``).

The file is a ZIP archive: ``init.bin`` and ``step.bin`` (``jax.export`` serializations, which
``jax.export.deserialize`` loads and XLA-based runtimes compile), ``step.mlir`` (the step's
StableHLO text, for tools that compile MLIR), and ``manifest.json`` (the inputs and outputs by
name, shape and unit, the model and observer it was made from, the package version). Everything
of the model is a constant of the program: the posterior's weights and Cholesky factors are
computed before export, nothing is factorised at run time.

Functions (float64; n joints):

* ``init(t0, q0, dq0) -> (t_prev, p_prev, r, s)``: the observer's state at the first sample.
* ``step(t_prev, p_prev, r, s, t, q, dq, tau_m) -> (t_prev, p_prev, r, s, r_out, valid)``: one
  sample; ``r_out`` is the external-torque estimate [Nm], ``valid`` 0 for a rejected (held)
  sample. The first four outputs are the next step's state.

What the exported step cannot do: adapt or refit online (it is the model at export), take
another joint count or a batch (shapes are fixed), or run in float32 without a loss of accuracy.
"""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ._version import __version__
from .detection import DetectorState
from .errors import ModelFileError, OptionError
from .observers import AbstractMomentumObserver, ObserverState, PreslidingObserverState, presliding_friction
from .records import atomic_write, check_output_path

__all__ = ["export_observer_step", "export_detector_step", "ExportedObserver", "load_exported", "INPUTS", "OUTPUTS",
           "DETECTOR_STATE", "DETECTOR_OUTPUTS", "PRESLIDING_STATE", "observer_state", "detector_state"]

INPUTS = (("t_prev", "()", "s"), ("p_prev", "(n,)", "kg m^2/s"), ("r", "(n,)", "Nm"), ("s", "(n,)", "Nm"),
          ("t", "()", "s"), ("q", "(n,)", "rad"), ("dq", "(n,)", "rad/s"), ("tau_m", "(n,)", "Nm"))
OUTPUTS = (("t_prev", "()", "s"), ("p_prev", "(n,)", "kg m^2/s"), ("r", "(n,)", "Nm"), ("s", "(n,)", "Nm"),
           ("r_out", "(n,)", "Nm"), ("valid", "()", "1 accepted, 0 held"))


PRESLIDING_STATE = (("q_prev", "(n,)", "rad"), ("h", "(n,)", "the pre-sliding state, in [-1, 1]"))
"""The state an observer on a model with the pre-sliding friction term carries beside :data:`OUTPUTS`' first four."""


def observer_state(observer) -> tuple:
    """The rows (name, shape, unit) of an observer's state: t_prev, p_prev, r, s, and for a model
    with the pre-sliding friction term q_prev and h (:class:`~lagrangian_gp.observers.PreslidingObserverState`)."""
    return OUTPUTS[:4] + (PRESLIDING_STATE if presliding_friction(observer.model) is not None else ())


def state_class(observer):
    """The observer's state type: :class:`~lagrangian_gp.observers.ObserverState` or, with the
    pre-sliding friction term, :class:`~lagrangian_gp.observers.PreslidingObserverState`."""
    return ObserverState if presliding_friction(observer.model) is None else PreslidingObserverState


def _functions(observer: AbstractMomentumObserver):
    k, cls = len(observer_state(observer)), state_class(observer)

    def init(t0, q0, dq0):
        return tuple(observer.initial_state(t0, q0, dq0))

    def step(*args):  # the state's k arrays, then t, q, dq, tau_m
        new, out = observer.step(cls(*args[:k]), *args[k:])
        return (*new, out.r, out.valid.astype(jnp.float64))

    return init, step


DETECTOR_STATE = (("t_prev", "()", "s"), ("p_prev", "(n,)", "kg m^2/s"), ("r", "(n,)", "Nm"), ("s", "(n,)", "Nm"),
                  ("threshold_state", "()", "the threshold's own state"), ("count", "(n,)", "consecutive significant samples"),
                  ("active", "()", "1 while a contact is signalled"), ("link", "()", "isolated link, 0 = none"))
DETECTOR_OUTPUTS = DETECTOR_STATE + (("r_out", "(n,)", "Nm"), ("threshold", "(n,)", "Nm"), ("contact", "()", "1 = contact"),
                                     ("link_out", "()", "isolated link"), ("ratio", "()", "max_j |r_j|/theta_j"),
                                     ("valid", "()", "1 accepted, 0 held"))


def detector_state(detector) -> tuple:
    """The rows (name, shape, unit) of a detector's exported state: its observer's
    (:func:`observer_state`), then the threshold's and the decision's (:data:`DETECTOR_STATE`)."""
    return observer_state(detector.observer) + DETECTOR_STATE[4:]


def specs(rows, n: int) -> list:
    """``jax.ShapeDtypeStruct`` of each row (a scalar or an (n,) float64 array)."""
    return [jax.ShapeDtypeStruct(() if shape == "()" else (n,), jnp.float64) for _, shape, _ in rows]


def detector_functions(detector):
    """A contact detector's init and step with its whole state as float64 arrays (counts, flags
    and the link as numbers: a loop outside Python passes doubles only), in the order of
    :func:`detector_state`."""
    f64 = lambda a: jnp.asarray(a).astype(jnp.float64)  # noqa: E731
    m, cls = len(observer_state(detector.observer)), state_class(detector.observer)

    def flat(st):
        return (*st.observer, f64(st.threshold), f64(st.count), f64(st.active), f64(st.link))

    def init(t0, q0, dq0):
        return flat(detector.initial_state(t0, q0, dq0))

    def step(*args):  # the observer's m state arrays, the decision's 4, then t, q, dq, tau_m
        thr, count, active, link = args[m:m + 4]
        st = DetectorState(cls(*args[:m]), thr, count.astype(jnp.int32), active > 0.5, link.astype(jnp.int32))
        new, out = detector.step(st, *args[m + 4:])
        return (*flat(new), out.r, out.threshold, f64(out.contact), f64(out.link), out.ratio, f64(out.valid))

    return init, step


def check_exportable_detector(detector) -> None:
    """An OptionError for a detector no exported step can carry: a threshold that adapts online
    (the exported step cannot learn), or one that needs the measured acceleration (no q̈ input)."""
    if detector.threshold.adapts:
        raise OptionError("the exported step cannot adapt online: export a detector without online recalibration "
                          "(recalibrate=False / no --recalibrate).")
    if detector.measured_acceleration:
        raise OptionError("the exported detector step takes no measured acceleration: build it with "
                          "measured_acceleration=False (lgp: --acceleration estimate).")


def export_detector_step(detector, out, *, description: dict, overwrite: bool = False) -> dict:
    """Export a contact detector's init and step (its observer, threshold and decision) like
    :func:`export_observer_step`: the state and outputs of :data:`DETECTOR_STATE` and
    :data:`DETECTOR_OUTPUTS`, the threshold's levels as constants. A threshold that adapts as it
    runs (online recalibration) is refused: the exported step cannot learn."""
    check_exportable_detector(detector)
    check_output_path(out, suffix=".stablehlo", overwrite=overwrite)  # before the (long) export, not after
    n = detector.n_dof
    init, step = detector_functions(detector)
    rows = detector_state(detector)
    e_init = jax.export.export(jax.jit(init))(*specs(INPUTS[4:7], n))
    e_step = jax.export.export(jax.jit(step))(*specs(rows + INPUTS[4:], n))
    manifest = step_manifest("detector", n, rows, rows + INPUTS[4:], rows + DETECTOR_OUTPUTS[len(DETECTOR_STATE):]) | {
        "detector": detector.describe(), **description}
    return _write(out, manifest, e_init, e_step, overwrite)


def step_manifest(kind, n, state, step_inputs, step_outputs) -> dict:
    """What an exported file holds: its functions' inputs and outputs by name, shape and unit."""
    names = lambda rows: [" ".join(x) for x in rows]  # noqa: E731
    return {"format": "jax.export (StableHLO)", "kind": kind, "version": __version__, "n_dof": n, "dtype": "float64",
            "functions": {"init": {"inputs": ["t0 () s", "q0 (n,) rad", "dq0 (n,) rad/s"], "outputs": names(state)},
                          "step": {"inputs": names(step_inputs), "outputs": names(step_outputs)}}}


def _write(out, manifest, e_init, e_step, overwrite):
    out = check_output_path(out, suffix=".stablehlo", overwrite=overwrite)
    try:
        blobs = (bytes(e_init.serialize()), bytes(e_step.serialize()))
    except ImportError as exc:  # jax.export's serialization needs flatbuffers
        raise OptionError(f"exporting the observer step needs the flatbuffers package: pip install 'lagrangian_gp[export]' ({exc})") from None
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as z:
        z.writestr("manifest.json", json.dumps(manifest, indent=2, default=str))
        z.writestr("init.bin", blobs[0])
        z.writestr("step.bin", blobs[1])
        z.writestr("step.mlir", e_step.mlir_module())
    data = buf.getvalue()
    atomic_write(out, lambda fh: fh.write(data))
    return manifest


def export_observer_step(observer: AbstractMomentumObserver, out, *, description: dict, overwrite: bool = False) -> dict:
    """Export ``observer``'s init and step (module docstring) to the ZIP file ``out``; returns
    the manifest. ``description``: what the step was made from (model file, observer, gain). On
    a model with the pre-sliding friction term the state also holds ``q_prev`` and ``h``
    (:data:`PRESLIDING_STATE`), in and out after ``s``."""
    check_output_path(out, suffix=".stablehlo", overwrite=overwrite)
    n = observer.n_dof
    sc, vec = jax.ShapeDtypeStruct((), jnp.float64), jax.ShapeDtypeStruct((n,), jnp.float64)
    init, step = _functions(observer)
    rows = observer_state(observer)
    e_init = jax.export.export(jax.jit(init))(sc, vec, vec)
    e_step = jax.export.export(jax.jit(step))(sc, *([vec] * (len(rows) - 1)), sc, vec, vec, vec)
    manifest = step_manifest("observer", n, rows, rows + INPUTS[4:], rows + OUTPUTS[4:]) | description
    return _write(out, manifest, e_init, e_step, overwrite)


class ExportedObserver:
    """An exported observer (or detector) step loaded from its file: ``manifest``, and ``init`` and
    ``step``, the ``jax.export.Exported`` functions (``.call(*arrays)``); :meth:`run` processes a
    log with them alone (no model object), the first sample through ``init``, the others through
    ``step``."""

    def __init__(self, manifest: dict, init, step):
        self.manifest, self.init, self.step = manifest, init, step
        self.n_dof = int(manifest["n_dof"])

    @property
    def kind(self) -> str:
        return self.manifest.get("kind", "observer")

    def run(self, t, q, dq, tau_m):
        """Over a log, one exported step per sample: ``(r (T, n), valid (T,))`` for an observer;
        for a detector ``(r, valid, contact (T,), link (T,), threshold (T, n))``."""
        t, q, dq, tau = (jnp.asarray(np.asarray(a, dtype=np.float64)) for a in (t, q, dq, tau_m))
        state = tuple(self.init.call(t[0], q[0], dq[0]))
        k = len(state)

        def body(st, x):
            out = self.step.call(*st, *x)
            return tuple(out[:k]), tuple(out[k:])

        _, outs = jax.lax.scan(body, state, (t[1:], q[1:], dq[1:], tau[1:]))
        r = np.asarray(jnp.concatenate([jnp.zeros((1, self.n_dof)), outs[0]]))
        if self.kind != "detector":
            return r, np.concatenate([[True], np.asarray(outs[1]) > 0.5])
        th, contact, link, _, valid = (np.asarray(o) for o in outs[1:])
        return (r, np.concatenate([[True], valid > 0.5]), np.concatenate([[False], contact > 0.5]),
                np.concatenate([[0], link.astype(int)]), np.concatenate([th[:1], th]))


def load_exported(path) -> ExportedObserver:
    """Load an exported observer step (``lgp export --format stablehlo``)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no exported step at {path}")
    try:
        with zipfile.ZipFile(path) as z:
            manifest = json.loads(z.read("manifest.json"))
            init = jax.export.deserialize(bytearray(z.read("init.bin")))
            step = jax.export.deserialize(bytearray(z.read("step.bin")))
    except (zipfile.BadZipFile, KeyError, ValueError) as exc:
        raise ModelFileError(f"{path}: not an exported observer step ({type(exc).__name__}: {exc})") from None
    return ExportedObserver(manifest, init, step)
