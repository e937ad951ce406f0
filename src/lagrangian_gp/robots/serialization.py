# SPDX-License-Identifier: MIT
"""Robot models as model-file content: a JSON-able spec and named arrays, by dataclass fields.

Used to store a posterior's prior mean. The robot classes that can be stored are
:data:`STORABLE`; their fields are numbers, tuples of numbers or arrays.
"""

from __future__ import annotations

import dataclasses
import inspect

import jax.numpy as jnp
import numpy as np

from ..errors import ModelFileError
from .analytic import Pendulum, TwoLinkArm
from .lumped import LumpedArm
from .pcc import PCCSoftArm
from .presliding import PreslidingFriction
from .rigid_body import ParametricChain, RigidBodyChain

__all__ = ["STORABLE", "robot_to_record", "robot_from_record"]

STORABLE = {c.__name__: c for c in (Pendulum, TwoLinkArm, RigidBodyChain, ParametricChain, PCCSoftArm, LumpedArm)}


def robot_to_record(robot, prefix: str):
    """A robot model -> (JSON-able spec, dict of arrays named ``prefix + field``)."""
    cls = type(robot).__name__
    if cls not in STORABLE:
        raise ValueError(
            f"cannot save a prior of type {cls}: only {sorted(STORABLE)} are "
            "serialisable. Use one of them (e.g. a RigidBodyChain from a URDF) as the prior."
        )
    spec, arrays = {"class": cls, "fields": {}, "array_fields": []}, {}
    for f in dataclasses.fields(robot):
        v = getattr(robot, f.name)
        if v is None:
            spec["fields"][f.name] = None
        elif isinstance(v, PreslidingFriction):  # a friction term with its own arrays
            spec.setdefault("presliding_fields", []).append(f.name)
            arrays[f"{prefix}{f.name}.force"], arrays[f"{prefix}{f.name}.limit"] = np.asarray(v.force), np.asarray(v.limit)
        elif isinstance(v, (int, float, bool, str)):
            spec["fields"][f.name] = v
        elif isinstance(v, tuple) and all(isinstance(x, (int, float)) for x in v):
            spec["fields"][f.name] = list(v)
            spec.setdefault("tuple_fields", []).append(f.name)
        else:
            arrays[f"{prefix}{f.name}"] = np.asarray(v)
            spec["array_fields"].append(f.name)
    return spec, arrays


def robot_from_record(spec: dict, record, prefix: str):
    """Rebuild a robot stored by :func:`robot_to_record` from a
    :class:`~lagrangian_gp.records.ModelRecord` (:class:`~lagrangian_gp.errors.ModelFileError`
    if the spec is malformed or names an unknown class)."""
    cls = STORABLE.get(spec.get("class")) if isinstance(spec, dict) else None
    if cls is None:
        raise ModelFileError(f"{record.source}: the prior's class {spec.get('class') if isinstance(spec, dict) else spec!r} "
                             f"is not one of the storable robots {sorted(STORABLE)}.")
    fields, array_fields = spec.get("fields", {}), spec.get("array_fields", [])
    if not isinstance(fields, dict) or not isinstance(array_fields, list):
        raise ModelFileError(f"{record.source}: the prior's spec is malformed (fields must be an object, array_fields a list).")
    try:
        kw = dict(fields)
        for name in spec.get("tuple_fields", []):
            kw[name] = tuple(kw[name])
        for name in array_fields:
            kw[name] = jnp.asarray(record.array(f"{prefix}{name}"))
        for name in spec.get("presliding_fields", []):
            kw[name] = PreslidingFriction(record.array(f"{prefix}{name}.force", ndim=1), record.array(f"{prefix}{name}.limit", ndim=1))
        # classes with their own __init__ derive some fields (e.g. n_dof from the mass vector)
        accepted = inspect.signature(cls.__init__).parameters
        if not any(p.kind is p.VAR_KEYWORD for p in accepted.values()):
            kw = {k: v for k, v in kw.items() if k in accepted}
        return cls(**kw)
    except ModelFileError:
        raise
    except (TypeError, ValueError, KeyError, AttributeError) as exc:
        raise ModelFileError(f"{record.source}: the stored prior ({cls.__name__}) cannot be rebuilt: {exc}") from None
