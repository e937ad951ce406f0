# SPDX-License-Identifier: MIT
r"""Pinocchio as the reference: a NumPy wrapper, URDF loading and the shipped descriptions.

:class:`PinocchioRobot` wraps a pinocchio model (NumPy, not jittable) and serves as the
independent reference (RNEA, CRBA, ABA, Coriolis matrix, joint-torque regressor) and as a fast
simulator. Shipped descriptions (:func:`urdf_path`): ``"iiwa14"`` (KUKA LBR iiwa 14 R820 with
the public parameters of Drake's iiwa14 description) and ``"two_link"`` (equal to
:class:`~lagrangian_gp.robots.analytic.TwoLinkArm` defaults when gravity is ``(0, 0, -10)``).
"""

from __future__ import annotations

import contextlib
import importlib.resources
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["PinocchioRobot", "base_parameter_columns", "urdf_path", "load_pinocchio_model", "urdf_joint_names", "check_serial_revolute", "SHIPPED_URDFS", "REVOLUTE_AXES"]

SHIPPED_URDFS = ("iiwa14", "two_link")

REVOLUTE_AXES = {
    "JointModelRX": (1.0, 0.0, 0.0),
    "JointModelRY": (0.0, 1.0, 0.0),
    "JointModelRZ": (0.0, 0.0, 1.0),
}
_REVOLUTE_TYPES = (*REVOLUTE_AXES, "JointModelRevoluteUnaligned")


def per_joint_array(x, n, name):
    """A per-joint coefficient (None: zeros, scalar: broadcast, (n,)) as a NumPy array."""
    if x is None:
        return np.zeros(n)
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 0:
        x = np.full(n, float(x))
    if x.shape != (n,):
        raise ValueError(f"{name} must be a scalar or have shape ({n},), got {x.shape}")
    return np.array(x)


def check_serial_revolute(model):
    """Raise a ValueError unless ``model`` is a fixed-base serial chain of revolute joints."""
    names = list(model.names)
    joints = [model.joints[i] for i in range(1, model.njoints)]  # joint 0 is the universe
    if model.nq != model.nv:
        offending = [
            f"'{names[i + 1]}' ({j.shortname()}: nq={j.nq}, nv={j.nv})"
            for i, j in enumerate(joints)
            if j.nq != j.nv
        ]
        raise ValueError(
            f"model '{model.name}' has nq={model.nq} != nv={model.nv}; joints with nq != nv: "
            f"{', '.join(offending) or 'none found'}. RigidBodyChain needs a fixed-base chain of "
            "1-DoF revolute joints: load the URDF without a root (floating) joint and give "
            "'continuous' joints type 'revolute' with limits."
        )
    for i, j in enumerate(joints):
        if j.shortname() not in _REVOLUTE_TYPES:
            raise ValueError(
                f"joint '{names[i + 1]}' is of type {j.shortname()} (nq={j.nq}, nv={j.nv}); "
                "RigidBodyChain supports only revolute joints "
                f"({', '.join(_REVOLUTE_TYPES)}). Prismatic, planar, spherical, floating and mimic "
                "joints are not supported: make the joint 'revolute' or 'fixed' in the URDF, or "
                "lock it with pinocchio.buildReducedModel."
            )
    for i in range(1, model.njoints):
        parent = model.parents[i]
        if parent != i - 1:
            children = {}
            for k in range(1, model.njoints):
                children.setdefault(model.parents[k], []).append(names[k])
            branching = {names[p]: c for p, c in children.items() if len(c) > 1}
            raise ValueError(
                f"model '{model.name}' is not a serial chain: joint '{names[i]}' (index {i}) has "
                f"parent '{names[parent]}' (index {parent}), expected '{names[i - 1]}' "
                f"(index {i - 1}). Branches (parent: children): {branching}. RigidBodyChain "
                "supports only serial chains: remove the extra branches from the URDF, make "
                "them 'fixed', or lock them with pinocchio.buildReducedModel."
            )
    if np.any(np.asarray(model.armature) != 0.0):
        raise ValueError(
            f"model '{model.name}' has nonzero armature {np.asarray(model.armature)}; "
            "rotor inertia is not modelled by RigidBodyChain: set model.armature to zero."
        )


@contextlib.contextmanager
def _captured_stderr(sink: list):
    """Redirect the process's stderr (file descriptor 2, where pinocchio's URDF parser prints
    its C++ diagnostics) into ``sink`` for the duration."""
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            sink.append(tmp.read().decode(errors="replace"))


def urdf_joint_names(path_or_xml) -> list[str]:
    """The names of a URDF's movable joints, root to tip (the order of q in every model built
    from it; fixed joints are not among them)."""
    return [str(n) for n in list(load_pinocchio_model(path_or_xml).names)[1:]]


def load_pinocchio_model(path_or_xml):
    """A ``pinocchio.Model`` from a URDF file path or a URDF XML string (text starting with ``<``).

    Raises:
        FileNotFoundError, or ValueError with the parser's first diagnostic for an invalid URDF.
    """
    import pinocchio as pin

    text = isinstance(path_or_xml, str) and path_or_xml.lstrip().startswith("<")
    if not text:
        path = Path(os.fspath(path_or_xml))
        if not path.is_file():
            raise FileNotFoundError(
                f"URDF file not found: {path} (pass a path, a URDF XML string, or urdf_path(name) "
                f"with name in {SHIPPED_URDFS})"
            )
    diagnostics: list = []
    try:
        with _captured_stderr(diagnostics):
            return pin.buildModelFromXML(path_or_xml) if text else pin.buildModelFromUrdf(str(path))
    except (ValueError, RuntimeError) as exc:
        detail = " ".join(line.strip() for line in "".join(diagnostics).splitlines() if line.strip().startswith("Error"))
        where = "the URDF text" if text else str(path)
        raise ValueError(f"{where} is not a valid URDF ({' '.join(str(exc).split())}{'; ' + detail[:300] if detail else ''})") from None


def urdf_path(name: str) -> str:
    """Path of a URDF shipped with the package: ``"iiwa14"`` or ``"two_link"``."""
    if name not in SHIPPED_URDFS:
        raise ValueError(
            f"unknown robot description {name!r}; available: {', '.join(SHIPPED_URDFS)}"
        )
    resource = importlib.resources.files(__package__) / "urdf" / f"{name}.urdf"
    path = Path(str(resource))
    if not path.is_file():  # pragma: no cover - broken installation
        raise FileNotFoundError(f"shipped URDF {name!r} missing at {path}")
    return str(path)


def _batched_np(fn, *args):
    """Apply a single-sample NumPy function to ``(n,)`` or ``(B, n)`` inputs."""
    args = [np.asarray(a, dtype=np.float64) for a in args]
    if args[0].ndim == 1:
        return fn(*args)
    if any(a.ndim != 2 or a.shape[0] != args[0].shape[0] for a in args):
        raise ValueError(f"inputs must all be (n,) or (B, n), got {[a.shape for a in args]}")
    return np.stack([fn(*row) for row in zip(*args)])


class PinocchioRobot:
    r"""NumPy wrapper of a pinocchio model/data pair (not jittable), single sample or batch.

    Every method takes ``(n,)`` arrays (one sample) or ``(B, n)`` arrays (a batch, looped in
    Python) and returns NumPy arrays. Friction follows the same law as :class:`RigidBodyChain`,
    ``viscous * dq + coulomb * (2/π) arctan(coulomb_sharpness * dq)``; it enters :meth:`torque`
    and :meth:`forward_dynamics` only (not :meth:`regressor`).
    """

    def __init__(self, model, *, viscous=None, coulomb=None, coulomb_sharpness: float = 100.0,
                 gravity=None):
        import pinocchio as pin

        self._pin = pin
        self.model = pin.Model(model)  # a copy: setting gravity must not touch the caller's model
        if gravity is not None:
            self.model.gravity.linear = np.asarray(gravity, dtype=np.float64)
        self.data = self.model.createData()
        self.viscous = per_joint_array(viscous, self.model.nv, "viscous")
        self.coulomb = per_joint_array(coulomb, self.model.nv, "coulomb")
        self.coulomb_sharpness = float(coulomb_sharpness)
        self.urdf = None  # the URDF text, when built by from_urdf

    @classmethod
    def from_urdf(cls, path_or_xml, **kwargs) -> PinocchioRobot:
        """Load a fixed-base model from a URDF path or XML string; ``kwargs`` as ``__init__``.
        The URDF text is kept as :attr:`urdf` (so identified models can be saved)."""
        robot = cls(load_pinocchio_model(path_or_xml), **kwargs)
        if isinstance(path_or_xml, str) and path_or_xml.lstrip().startswith("<"):
            robot.urdf = path_or_xml
        else:
            robot.urdf = Path(os.fspath(path_or_xml)).read_text()
        return robot

    @classmethod
    def from_urdf_string(cls, xml: str, **kwargs) -> PinocchioRobot:
        """Build from URDF XML *text* only, never from a path (what model files use: a file's
        content must not make the loader open another file)."""
        if not isinstance(xml, str) or not xml.lstrip().startswith("<"):
            raise ValueError(f"expected URDF XML text starting with '<', got {str(xml)[:40]!r}.")
        return cls.from_urdf(xml, **kwargs)

    @property
    def n_dof(self) -> int:
        return int(self.model.nv)

    def friction(self, dq):
        dq = np.asarray(dq, dtype=np.float64)
        smooth_sign = (2.0 / np.pi) * np.arctan(self.coulomb_sharpness * dq)
        return self.viscous * dq + self.coulomb * smooth_sign

    def mass_matrix(self, q):
        def f(q):
            M = self._pin.crba(self.model, self.data, q)
            U = np.triu(M)
            return U + np.triu(M, 1).T

        return _batched_np(f, q)

    def coriolis_matrix(self, q, dq):
        return _batched_np(
            lambda q, dq: np.array(self._pin.computeCoriolisMatrix(self.model, self.data, q, dq)),
            q, dq,
        )

    def gravity(self, q):
        return _batched_np(
            lambda q: np.array(self._pin.computeGeneralizedGravity(self.model, self.data, q)), q
        )

    def torque(self, q, dq, ddq):
        return _batched_np(
            lambda q, dq, ddq: np.array(self._pin.rnea(self.model, self.data, q, dq, ddq))
            + self.friction(dq),
            q, dq, ddq,
        )

    def forward_dynamics(self, q, dq, tau):
        return _batched_np(
            lambda q, dq, tau: np.array(
                self._pin.aba(self.model, self.data, q, dq, tau - self.friction(dq))
            ),
            q, dq, tau,
        )

    def regressor(self, q, dq, ddq):
        """Joint-torque regressor ``Y``, ``(n, 10 n)`` (or ``(B, n, 10 n)``): ``Y π = rnea``."""
        return _batched_np(
            lambda q, dq, ddq: np.array(
                self._pin.computeJointTorqueRegressor(self.model, self.data, q, dq, ddq)
            ),
            q, dq, ddq,
        )

    def dynamic_parameters(self):
        """Stacked inertial parameters ``π`` ``(10 n,)`` in pinocchio's order
        ``(m, m c, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz)`` per body, inertia about the joint frame
        origin, matching :meth:`regressor`."""
        return np.concatenate(
            [
                np.asarray(self.model.inertias[i].toDynamicParameters())
                for i in range(1, self.model.njoints)
            ]
        )


def base_parameter_columns(Y, tol: float = 1e-8):
    """Indices of a maximal set of independent columns of a stacked regressor ``Y`` (S·n, p).

    Columns that vanish (norm ≤ 1e-10 of the largest: parameters that never act, such as the
    first link's inertia about axes other than its joint axis) are dropped first; the rest are
    normalised and ranked by QR with column pivoting. Their number is the number of base
    (identifiable) parameters: 43 for the iiwa 14.
    """
    from scipy.linalg import qr

    nrm = np.linalg.norm(Y, axis=0)
    live = np.flatnonzero(nrm > 1e-10 * nrm.max())
    _, R, piv = qr(Y[:, live] / nrm[live], mode="economic", pivoting=True)
    d = np.abs(np.diag(R))
    return np.sort(live[piv[: int(np.sum(d > tol * d[0]))]])
