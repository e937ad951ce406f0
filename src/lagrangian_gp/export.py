# SPDX-License-Identifier: MIT
"""Identified parameters out of a model file (``lgp export``): the physically consistent
inertials of a PC-LS model (or of an L-GP's PC-LS prior) written into the robot's URDF, which
pinocchio or a controller then loads, and the friction parameters in a YAML file beside it."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from .baselines.identification import COULOMB_SHARPNESS
from .errors import ModelFileError, OptionError
from .records import atomic_write, check_output_path
from .robots.pinocchio_robot import load_pinocchio_model

__all__ = ["EXPORT_FORMATS", "identified_parameters", "export_urdf", "friction_yaml"]

EXPORT_FORMATS = ("urdf",)


def identified_parameters(model, extra: dict) -> dict:
    """``{pi (10n,), viscous, coulomb, offset, sharpness, load_friction (or None), method}`` of a model file: a PC-LS
    model's own, or an L-GP's PC-LS prior (stored with the model when it was fitted). An
    OptionError for a model without physically consistent inertials (LS base parameters, an
    L-GP without a URDF prior, the SE-GP; a ``pcls-segp`` model gives its PC-LS part)."""
    kind = extra.get("model", getattr(model, "kind", type(model).__name__))
    if kind == "pcls":
        lf, pre = getattr(model, "load_friction", None), getattr(model, "presliding", None)
        return {"pi": np.asarray(model.pi), "viscous": np.asarray(model.viscous), "coulomb": np.asarray(model.coulomb),
                "offset": np.asarray(model.offset), "sharpness": _sharpness(), "method": "pc-ls",
                "load_friction": None if lf is None else np.asarray(lf), "presliding": None if pre is None else pre.to_dict()}
    if kind in ("lgp", "pcls-segp") and extra.get("prior_parameters"):
        p = extra["prior_parameters"]
        return {k: np.asarray(p[k], dtype=np.float64) for k in ("pi", "viscous", "coulomb", "offset")} | {
            "sharpness": float(p.get("sharpness", _sharpness())),
            "load_friction": None if p.get("load_friction") is None else np.asarray(p["load_friction"], dtype=np.float64),
            "presliding": p.get("presliding"),
            "method": "pc-ls prior of the L-GP" if kind == "lgp" else "pc-ls part of the pcls-segp model"}
    why = {"ls": "an LS model's parameters are base parameters, not physical inertials: fit --model pcls and export that",
           "lgp": "this L-GP has no PC-LS prior stored (fitted without --urdf, or by an older version): export the pcls model "
                  "fitted on the same logs",
           "segp": "an SE-GP has no physical parameters"}.get(kind, f"a {kind} model has no identified inertials")
    raise OptionError(f"cannot export URDF inertials: {why}.")


def _sharpness() -> float:
    return float(COULOMB_SHARPNESS)


def _movable_children(root, names):
    """URDF child link of each movable joint ``names`` (pinocchio's order), and the links fixed to it."""
    joints = {j.get("name"): j for j in root.findall("joint")}
    fixed_children = {}
    for j in root.findall("joint"):
        if j.get("type") == "fixed":
            fixed_children.setdefault(j.find("parent").get("link"), []).append(j.find("child").get("link"))
    out = []
    for name in names:
        if name not in joints:
            raise ModelFileError(f"the URDF has no joint {name!r}; give the URDF the model was fitted with")
        child = joints[name].find("child").get("link")
        stack, attached = list(fixed_children.get(child, [])), []
        while stack:
            link = stack.pop()
            attached.append(link)
            stack += fixed_children.get(link, [])
        out.append((child, attached))
    return out


def _set_inertial(link, mass, com, inertia):
    for old in link.findall("inertial"):
        link.remove(old)
    el = ET.SubElement(link, "inertial")
    ET.SubElement(el, "origin", xyz=" ".join(f"{x:.17g}" for x in com), rpy="0 0 0")
    ET.SubElement(el, "mass", value=f"{mass:.17g}")
    ET.SubElement(el, "inertia", ixx=f"{inertia[0, 0]:.17g}", ixy=f"{inertia[0, 1]:.17g}", ixz=f"{inertia[0, 2]:.17g}",
                  iyy=f"{inertia[1, 1]:.17g}", iyz=f"{inertia[1, 2]:.17g}", izz=f"{inertia[2, 2]:.17g}")


def export_urdf(params: dict, urdf, out, *, overwrite: bool = False) -> dict:
    """Write ``urdf`` with the identified inertials ``params["pi"]`` (pinocchio's 10 dynamic
    parameters per movable joint, in the joint's frame = its child link's frame) as the child
    links' ``<inertial>`` (mass, COM, inertia about the COM); links fixed to them lose theirs
    (the identified body includes them). Returns what was written."""
    import pinocchio as pin

    out = check_output_path(out, suffix=".urdf", overwrite=overwrite)
    text = Path(urdf).read_text()
    names = [str(n) for n in list(load_pinocchio_model(text).names)[1:]]
    pi = np.asarray(params["pi"], dtype=np.float64).reshape(-1, 10)
    if len(pi) != len(names):
        raise ModelFileError(f"the model has {len(pi)} joints but the URDF {urdf} has {len(names)} movable joints ({names})")
    root = ET.fromstring(text)
    links = {lk.get("name"): lk for lk in root.findall("link")}
    written = []
    for (child, attached), p, name in zip(_movable_children(root, names), pi, names):
        inert = pin.Inertia.FromDynamicParameters(p)
        _set_inertial(links[child], float(inert.mass), np.asarray(inert.lever), np.asarray(inert.inertia))
        for link in attached:
            for old in links[link].findall("inertial"):
                links[link].remove(old)
        written.append({"joint": name, "link": child, "mass_kg": float(inert.mass), "merged_fixed_links": attached})
    data = ET.tostring(root, encoding="unicode")
    atomic_write(out, lambda fh: fh.write(('<?xml version="1.0"?>\n' + data + "\n").encode()))
    return {"urdf": str(out), "links": written}


def friction_yaml(params: dict, joint_names, path, *, overwrite: bool = False) -> str:
    """The friction and offset per joint as YAML: τ_f = viscous·q̇ + coulomb·(2/π)·atan(k·q̇) +
    offset [Nm], k the sharpness [s/rad]."""
    path = check_output_path(path, suffix=".yaml", overwrite=overwrite)
    lf = params.get("load_friction")
    lines = ["# identified joint friction: tau_f = viscous * dq + coulomb * (2/pi) * atan(sharpness * dq) + offset",
             f"# method: {params['method']}", f"sharpness_s_per_rad: {params['sharpness']:.17g}", "joints:"]
    if lf is not None:
        lines.insert(1, "# plus a Coulomb friction growing with the joint torque: load_friction * |tau| * (2/pi) * atan(sharpness * dq)")
    pre = params.get("presliding")
    if pre is not None:
        lines.insert(1, "# plus a pre-sliding friction F * h, h the Dahl state: dh/dq = (sign(dq) - h) / z_max, h = 0 at the start")
    for j, name in enumerate(joint_names):
        lines += [f"  {name}:", f"    viscous_Nms_per_rad: {float(params['viscous'][j]):.17g}",
                  f"    coulomb_Nm: {float(params['coulomb'][j]):.17g}", f"    offset_Nm: {float(params['offset'][j]):.17g}"]
        if lf is not None:
            lines.append(f"    load_friction: {float(lf[j]):.17g}")
        if pre is not None:
            lines += [f"    presliding_force_Nm: {float(pre['force_Nm'][j]):.17g}", f"    presliding_limit_rad: {float(pre['limit_rad'][j]):.17g}"]
    text = "\n".join(lines) + "\n"
    if not all(math.isfinite(float(v)) for k in ("viscous", "coulomb", "offset") for v in params[k]) or (
            lf is not None and not all(math.isfinite(float(v)) for v in lf)):
        raise OptionError("the friction parameters are not finite; refit the model")
    atomic_write(path, lambda fh: fh.write(text.encode()))
    return str(path)
