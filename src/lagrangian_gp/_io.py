# SPDX-License-Identifier: MIT
"""Saving and loading fitted models as ``.npz`` (arrays) + a JSON header; never pickle.

On load the model is re-conditioned from the stored data and hyperparameters, which is
deterministic: the loaded model's predictions equal the saved model's.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import os
from pathlib import Path

import jax.numpy as jnp
import numpy as np

FORMAT = "lagrangian_gp.model"
VERSION = 1

__all__ = ["save_model", "save_standard_gp", "save_identified", "load", "read_header", "robot_to_arrays", "robot_from_arrays"]


def _robot_classes() -> dict:
    from .robots.analytic import Pendulum, TwoLinkArm
    from .robots.rigid_body import ParametricChain, RigidBodyChain

    return {c.__name__: c for c in (Pendulum, TwoLinkArm, RigidBodyChain, ParametricChain)}


def robot_to_arrays(robot, prefix: str):
    """A robot model -> (JSON-able spec, dict of arrays) by its dataclass fields."""
    cls = type(robot).__name__
    if cls not in _robot_classes():
        raise ValueError(
            f"cannot save a prior of type {cls}: only {sorted(_robot_classes())} are "
            "serialisable. Use one of them (e.g. a RigidBodyChain from a URDF) as the prior."
        )
    spec, arrays = {"class": cls, "fields": {}, "array_fields": []}, {}
    for f in dataclasses.fields(robot):
        v = getattr(robot, f.name)
        if isinstance(v, (int, float, bool, str)):
            spec["fields"][f.name] = v
        elif isinstance(v, tuple) and all(isinstance(x, (int, float)) for x in v):
            spec["fields"][f.name] = list(v)
            spec.setdefault("tuple_fields", []).append(f.name)
        else:
            arrays[f"{prefix}{f.name}"] = np.asarray(v)
            spec["array_fields"].append(f.name)
    return spec, arrays


def robot_from_arrays(spec: dict, arrays, prefix: str):
    cls = _robot_classes()[spec["class"]]
    kw = dict(spec["fields"])
    for name in spec.get("tuple_fields", []):
        kw[name] = tuple(kw[name])
    for name in spec["array_fields"]:
        kw[name] = jnp.asarray(arrays[f"{prefix}{name}"])
    # classes with their own __init__ derive some fields (e.g. n_dof from the mass vector)
    accepted = inspect.signature(cls.__init__).parameters
    if not any(p.kind is p.VAR_KEYWORD for p in accepted.values()):
        kw = {k: v for k, v in kw.items() if k in accepted}
    return cls(**kw)


def _check_target(path, overwrite):
    path = Path(path)
    if path.suffix != ".npz":
        raise ValueError(f"model files end in .npz, got {str(path)!r}.")
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True (CLI: --overwrite) to replace it.")
    return path


def _write(path, header, arrays):
    """Write atomically (temporary file + rename): an interrupted save never destroys a file."""
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, header=np.array(json.dumps(header)), **{k: np.asarray(v) for k, v in arrays.items()})
    os.replace(tmp, path)


def save_standard_gp(model, path, *, overwrite: bool = False, extra: dict | None = None) -> None:
    """Write a fitted :class:`~lagrangian_gp.segp.StandardGP` (all its arrays) to ``path``."""
    path = _check_target(path, overwrite)
    header = {"format": FORMAT, "version": VERSION, "kind": "StandardGP", "prior": None, "extra": extra or {}}
    arrays = {k: getattr(model, k) for k in ("X", "alpha", "chol_inv", "signal_std", "length_scales", "noise_std")}
    if model.prior is not None:
        spec, parr = robot_to_arrays(model.prior, "prior_")
        header["prior"] = spec
        arrays.update(parr)
    _write(path, header, arrays)


def save_identified(model, path, *, overwrite: bool = False, extra: dict | None = None) -> None:
    """Write an :class:`~lagrangian_gp.identification.IdentifiedModel` (parameters + its URDF)."""
    path = _check_target(path, overwrite)
    if not model.urdf:
        raise ValueError("this identified model has no URDF text (IdentifiedModel.urdf); identify it from a URDF to save it.")
    header = {
        "format": FORMAT, "version": VERSION, "kind": "IdentifiedModel", "method": model.method,
        "n_base": model.n_base, "rms_fit": model.rms_fit, "urdf": model.urdf, "extra": extra or {},
    }
    arrays = {k: getattr(model, k) for k in ("pi", "viscous", "coulomb", "offset", "lmi_min_eig")}
    _write(path, header, arrays)


def save_model(model, path, *, overwrite: bool = False, extra: dict | None = None) -> None:
    """Write ``model`` to ``path`` (``.npz``). Refuses to overwrite unless ``overwrite=True``.

    ``extra``: a JSON-able dict stored with the model (the CLI keeps the model kind and the
    preprocessing of the training logs there); :func:`read_header` returns it.
    """
    path = _check_target(path, overwrite)
    header = {
        "format": FORMAT,
        "version": VERSION,
        "kind": type(model).__name__,
        "kernel": model.cfg.to_dict(),
        "jitter": model.jitter,
        "hyperparameters": sorted(model.hyperparameters),
        "meta": model.info,
        "prior": None,
        "extra": extra or {},
    }
    arrays = {
        "q": model.q,
        "dq": model.dq,
        "ddq": model.ddq,
        "tau": model.tau,
        "noise_tau": model.noise_tau,
        "noise_ddq": model.noise_ddq,
    }
    arrays = {k: np.asarray(v) for k, v in arrays.items()}
    for k, v in model.hyperparameters.items():
        arrays[f"hp_{k}"] = np.asarray(v)
    if model.prior is not None:
        spec, parr = robot_to_arrays(model.prior, "prior_")
        header["prior"] = spec
        arrays.update(parr)
    if header["kind"] == "SparseLagrangianGP":
        # the posterior arrays are stored too: re-conditioning on a whole log costs seconds
        header["approximation"] = model.approximation
        header["inducing_blocks"] = list(model.inducing)
        arrays.update({f"inducing_{k}": np.asarray(v) for k, v in model.inducing.items()})
        arrays.update(alpha=np.asarray(model.alpha), chol_inv=np.asarray(model.chol_inv))
    _write(path, header, arrays)


def read_header(path) -> dict:
    """The JSON header of a model file (``kind``, ``extra``, …), checked."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no model file at {path}.")
    try:
        z = np.load(path, allow_pickle=False)
        header = json.loads(str(z["header"]))
    except Exception as exc:  # noqa: BLE001 - any failure means "not our file"
        raise ValueError(f"{path} is not a lagrangian_gp model file ({exc}).") from None
    if header.get("format") != FORMAT:
        raise ValueError(f"{path} is not a lagrangian_gp model file (format {header.get('format')!r}).")
    if header["version"] > VERSION:
        raise ValueError(
            f"{path} was written by a newer lagrangian_gp (file version {header['version']}, "
            f"this one reads <= {VERSION}); upgrade the package."
        )
    return header


def load(path):
    """Load a model written by ``model.save(path)``: a :class:`~lagrangian_gp.LagrangianGP`, a
    :class:`~lagrangian_gp.segp.StandardGP` or an :class:`~lagrangian_gp.identification.IdentifiedModel`."""
    from ._model import condition
    from .kernels import KernelConfig

    header = read_header(path)
    z = np.load(path, allow_pickle=False)
    kind = header.get("kind", "LagrangianGP")
    if kind == "StandardGP":
        from .segp import StandardGP

        prior = None if header["prior"] is None else robot_from_arrays(header["prior"], z, "prior_")
        return StandardGP(**{k: jnp.asarray(z[k]) for k in ("X", "alpha", "chol_inv", "signal_std", "length_scales", "noise_std")}, prior=prior)
    if kind == "IdentifiedModel":
        from .identification import IdentifiedModel
        from .robots.rigid_body import PinocchioRobot

        return IdentifiedModel(
            robot=PinocchioRobot.from_urdf(header["urdf"]), **{k: np.asarray(z[k]) for k in ("pi", "viscous", "coulomb", "offset", "lmi_min_eig")},
            method=header["method"], n_base=int(header["n_base"]), rms_fit=float(header["rms_fit"]), urdf=header["urdf"],
        )
    cfg = KernelConfig.from_dict(header["kernel"])
    hp = {k: jnp.asarray(z[f"hp_{k}"]) for k in header["hyperparameters"]}
    prior = None if header["prior"] is None else robot_from_arrays(header["prior"], z, "prior_")
    X = tuple(jnp.asarray(z[k]) for k in ("q", "dq", "ddq"))
    if kind == "SparseLagrangianGP":
        from .sparse import SparseLagrangianGP

        return SparseLagrangianGP(
            cfg=cfg, hyperparameters=hp, prior=prior, q=X[0], dq=X[1], ddq=X[2], tau=jnp.asarray(z["tau"]),
            noise_tau=jnp.asarray(z["noise_tau"]), noise_ddq=jnp.asarray(z["noise_ddq"]), jitter=header["jitter"],
            alpha=jnp.asarray(z["alpha"]), chol_inv=jnp.asarray(z["chol_inv"]), meta=json.dumps(header["meta"], sort_keys=True),
            inducing={k: jnp.asarray(z[f"inducing_{k}"]) for k in header["inducing_blocks"]},
            approximation=header["approximation"],
        )
    return condition(
        hp,
        cfg,
        X,
        jnp.asarray(z["tau"]),
        prior=prior,
        noise_tau=jnp.asarray(z["noise_tau"]),
        noise_ddq=jnp.asarray(z["noise_ddq"]),
        jitter=header["jitter"],
        meta=header["meta"],
    )
