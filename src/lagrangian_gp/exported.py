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
from .errors import ModelFileError, OptionError
from .observers import AbstractMomentumObserver, ObserverState
from .records import atomic_write, check_output_path

__all__ = ["export_observer_step", "ExportedObserver", "load_exported", "INPUTS", "OUTPUTS"]

INPUTS = (("t_prev", "()", "s"), ("p_prev", "(n,)", "kg m^2/s"), ("r", "(n,)", "Nm"), ("s", "(n,)", "Nm"),
          ("t", "()", "s"), ("q", "(n,)", "rad"), ("dq", "(n,)", "rad/s"), ("tau_m", "(n,)", "Nm"))
OUTPUTS = (("t_prev", "()", "s"), ("p_prev", "(n,)", "kg m^2/s"), ("r", "(n,)", "Nm"), ("s", "(n,)", "Nm"),
           ("r_out", "(n,)", "Nm"), ("valid", "()", "1 accepted, 0 held"))


def _functions(observer: AbstractMomentumObserver):
    def init(t0, q0, dq0):  # the observer's init without its host checks (traced)
        p = observer.model.observer_terms(q0, dq0)[1]
        z = jnp.zeros_like(q0)
        return jnp.asarray(t0, jnp.float64), p, z, z

    def step(t_prev, p_prev, r, s, t, q, dq, tau_m):
        new, out = observer.step(ObserverState(t_prev, p_prev, r, s), t, q, dq, tau_m)
        return new.t_prev, new.p_prev, new.r, new.s, out.r, out.valid.astype(jnp.float64)

    return init, step


def export_observer_step(observer: AbstractMomentumObserver, out, *, description: dict, overwrite: bool = False) -> dict:
    """Export ``observer``'s init and step (module docstring) to the ZIP file ``out``; returns
    the manifest. ``description``: what the step was made from (model file, observer, gain)."""
    out = check_output_path(out, suffix=".stablehlo", overwrite=overwrite)
    n = observer.n_dof
    sc, vec = jax.ShapeDtypeStruct((), jnp.float64), jax.ShapeDtypeStruct((n,), jnp.float64)
    init, step = _functions(observer)
    e_init = jax.export.export(jax.jit(init))(sc, vec, vec)
    e_step = jax.export.export(jax.jit(step))(sc, vec, vec, vec, sc, vec, vec, vec)
    manifest = {"format": "jax.export (StableHLO)", "version": __version__, "n_dof": n, "dtype": "float64",
                "functions": {"init": {"inputs": ["t0 () s", "q0 (n,) rad", "dq0 (n,) rad/s"],
                                       "outputs": [" ".join(x) for x in OUTPUTS[:4]]},
                              "step": {"inputs": [" ".join(x) for x in INPUTS], "outputs": [" ".join(x) for x in OUTPUTS]}},
                **description}
    try:
        blobs = (bytes(e_init.serialize()), bytes(e_step.serialize()))
    except ImportError as exc:  # jax.export's serialization needs flatbuffers
        raise OptionError(f"exporting the observer step needs the flatbuffers package: pip install 'lagrangian_gp[export]' ({exc})") from None
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as z:
        z.writestr("manifest.json", json.dumps(manifest, indent=2))
        z.writestr("init.bin", blobs[0])
        z.writestr("step.bin", blobs[1])
        z.writestr("step.mlir", e_step.mlir_module())
    data = buf.getvalue()
    atomic_write(out, lambda fh: fh.write(data))
    return manifest


class ExportedObserver:
    """An exported observer step loaded from its file: :meth:`run` processes a log with it alone
    (no model object), the first sample through ``init``, the others through ``step``."""

    def __init__(self, manifest: dict, init, step):
        self.manifest, self._init, self._step = manifest, init, step
        self.n_dof = int(manifest["n_dof"])

    def run(self, t, q, dq, tau_m):
        """``(r (T, n), valid (T,))`` over a log, one exported step per sample."""
        t, q, dq, tau = (jnp.asarray(np.asarray(a, dtype=np.float64)) for a in (t, q, dq, tau_m))
        state = self._init.call(t[0], q[0], dq[0])

        def body(st, x):
            out = self._step.call(*st, *x)
            return out[:4], (out[4], out[5])

        _, (r, valid) = jax.lax.scan(body, tuple(state), (t[1:], q[1:], dq[1:], tau[1:]))
        r = jnp.concatenate([jnp.zeros((1, self.n_dof)), r])
        return np.asarray(r), np.concatenate([[True], np.asarray(valid) > 0.5])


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
