# SPDX-License-Identifier: MIT
"""Typed options: every choice list from one enum, each default named once, the option objects
validated where they are made, and the workflow taking them whole or as keywords."""

import argparse
import ast
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from lagrangian_gp import options as O
from lagrangian_gp import workflow as W
from lagrangian_gp.cli import build_parser
from lagrangian_gp.errors import OptionError
from lagrangian_gp.observers import CovarianceAdaptiveGain, MomentumObserver, PDMomentumObserver, StaticGain

SRC = Path(__file__).resolve().parents[1] / "src" / "lagrangian_gp"


def _actions(command):
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return {a.dest: a for a in sub.choices[command]._actions}


# the CLI's choices and defaults are the enums' and the option objects'
CHOICES = [
    ("fit", "model", O.ModelKind.values() + tuple(O.MODEL_ALIASES)),
    ("fit", "method", O.FitMethod.values()),
    ("fit", "guard", O.Guard.values()),
    ("fit", "approximation", O.Approximation.values()),
    ("fit", "mean", O.MeanKind.values()),
    ("observe", "observer", O.ObserverForm.values()),
    ("observe", "gain", O.GainKind.values()),
    ("observe", "runtime", O.Runtime.values()),
    ("payload", "observer", O.PayloadObserver.values()),
    ("payload", "parameters", ("auto", "all", "mass-com")),
    ("detect", "threshold", O.ThresholdKind.values()),
    ("detect", "rate_method", O.RateMethod.values()),
    ("detect", "acceleration", O.Acceleration.values()),
    ("detect", "observer", O.ObserverForm.values()),
    ("export", "format", O.ExportFormat.values()),
]


@pytest.mark.parametrize("command,dest,values", CHOICES)
def test_cli_choices_are_the_enums(command, dest, values):
    assert tuple(_actions(command)[dest].choices) == tuple(values)


def test_no_choice_tuple_is_written_in_the_cli():
    tree = ast.parse((SRC / "cli.py").read_text())
    literal = [n.lineno for n in ast.walk(tree) if isinstance(n, ast.keyword) and n.arg == "choices"
               and isinstance(n.value, (ast.Tuple, ast.List))]
    assert not literal, f"cli.py lines {literal} list choices by hand"


def test_cli_defaults_are_the_option_objects():
    fo, do, obs, po = O.FitOptions(), O.DetectorOptions(), O.ObserverOptions(), O.PayloadOptions()
    fit = _actions("fit")
    for dest, value in (("samples", fo.samples), ("max_iter", fo.max_iter), ("cutoff_hz", fo.cutoff_hz),
                        ("noise_tau", fo.noise_tau), ("noise_ddq", fo.noise_ddq), ("method", fo.method),
                        ("guard", fo.guard), ("approximation", fo.approximation), ("mean", fo.mean)):
        assert fit[dest].default == value, dest
    for command in ("observe", "detect", "payload", "export"):
        act = _actions(command)
        for dest, value in (("k_static", obs.K), ("k1", obs.K1), ("k2", obs.K2), ("k3", obs.K3), ("kd", obs.K_D), ("gain", obs.gain)):
            assert act[dest].default == value, (command, dest)
    det = _actions("detect")
    for dest, value in (("false_alarm_rate", do.false_alarm_rate), ("window", do.window_s), ("rate_method", do.rate_method),
                        ("kappa", do.kappa), ("floor", do.floor), ("delta", do.delta), ("margin", do.margin),
                        ("debounce", do.debounce), ("release", do.release), ("acceleration", do.observer.acceleration)):
        assert det[dest].default == value, dest
    pay = _actions("payload")
    assert (pay["transient_s"].default, pay["max_condition"].default) == (po.transient_s, po.max_condition)


def test_the_gain_and_cutoff_defaults_are_named_once_in_the_library():
    """Table II's gains (40, 20) and the 20 Hz cut-off reach the library from options.py, not
    from literals in signatures or fields."""
    assert StaticGain().K == O.STATIC_GAIN
    g = CovarianceAdaptiveGain()
    assert (g.K1, g.K2, g.K3) == (O.ADAPTIVE_GAIN,) * 3
    lib = [p for p in SRC.rglob("*.py") if "studies" not in p.parts and p.name != "options.py"]
    bad = []
    for p in lib:
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, ast.arguments):  # a default value of 40.0 or 20.0 in a signature
                bad += [f"{p.name}:{d.lineno}" for d in node.defaults + node.kw_defaults
                        if isinstance(d, ast.Constant) and isinstance(d.value, float) and d.value in (40.0, 20.0)]
            if isinstance(node, ast.AnnAssign) and isinstance(node.value, ast.Constant) and isinstance(node.value.value, float) \
                    and node.value.value in (40.0, 20.0):
                bad.append(f"{p.name}:{node.lineno}")
    assert not bad, bad


@pytest.mark.parametrize("make,word", [
    (lambda: O.ObserverOptions(observer="kalman"), "observer must be one of mo, pd-mo"),
    (lambda: O.ObserverOptions(gain="fast"), "gain must be one of static, adaptive"),
    (lambda: O.ObserverOptions(K=0.0), "K must be a positive"),
    (lambda: O.ObserverOptions(K1=[1.0, float("nan")]), "K1 must be positive finite"),
    (lambda: O.ObserverOptions(acceleration="guess"), "acceleration must be one of"),
    (lambda: O.DetectorOptions(threshold="magic"), "threshold must be one of rate, fixed, adaptive, bound"),
    (lambda: O.DetectorOptions(false_alarm_rate=60.0, window_s=1.0), "allows an alarm in every window"),
    (lambda: O.DetectorOptions(release=1.5), "release must be a fraction"),
    (lambda: O.DetectorOptions(debounce=1.5), "debounce must be an integer"),
    (lambda: O.DetectorOptions(delta=1.0), "delta must be a probability"),
    (lambda: O.DetectorOptions(levels=[1.0, -1.0]), "levels must be positive"),
    (lambda: O.DetectorOptions(observer="mo"), "observer must be an ObserverOptions"),
    (lambda: O.PayloadOptions(parameters="inertia"), "parameters must be one of auto, all, mass_com"),
    (lambda: O.PayloadOptions(stride=0), "stride must be an integer >= 1"),
    (lambda: O.FitOptions(kind="nn"), "--model must be one of lgp, segp, ls, pcls"),
    (lambda: O.FitOptions(samples=1), "--samples must be 'auto' or an integer >= 2"),
    (lambda: O.FitOptions(samples="many"), "--samples must be 'auto' or an integer >= 2"),
    (lambda: O.FitOptions(samples=True), "--samples must be 'auto' or an integer >= 2, got True"),
    (lambda: O.FitOptions(noise_tau=-1.0), "--noise-tau must be 'auto' or a finite number >= 0"),
    (lambda: O.FitOptions(cutoff_hz="fast"), "--cutoff-hz must be 'auto' or a positive"),
    (lambda: O.FitOptions(kind="segp", sparse=20), "--sparse needs --model lgp"),
    (lambda: O.FitOptions(sparse="20,5"), "--sparse: inducing sizes must be M"),
    (lambda: O.FitOptions(filter_inputs="yes"), "filter_inputs must be True or False"),
    (lambda: O.FitOptions(periodic_joints=(0,)), "--periodic-joints must be an integer >= 1"),
])
def test_option_objects_refuse_bad_values_where_made(make, word):
    with pytest.raises(OptionError, match=word.replace("(", r"\(").replace(")", r"\)")):
        make()


def test_option_objects_are_frozen_and_normalised():
    o = O.ObserverOptions(observer="pd-mo", gain="adaptive", K1=[10, 20])
    assert o.observer is O.ObserverForm.PD_MO and o.gain == "adaptive" and o.K1 == (10.0, 20.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        o.K = 1.0
    assert O.FitOptions(kind="gp").kind is O.ModelKind.SEGP  # the alias
    assert O.DetectorOptions().threshold is O.ThresholdKind.RATE
    assert O.DetectorOptions(levels=[5, 4]).threshold is O.ThresholdKind.FIXED  # levels given: fixed by default
    p = O.PayloadOptions(observer="pd-mo", parameters="mass-com")
    assert p.gains.observer is O.ObserverForm.PD_MO and p.parameters is O.PayloadParameters.MASS_COM


def test_workflow_takes_the_objects_or_their_keywords(two_link_model):
    model = two_link_model[0]
    a = W.create_observer(model, O.ObserverOptions(observer="pd-mo", gain="static", K=30.0, K_D=10.0))
    b = W.create_observer(model, observer="pd-mo", K=30.0, K_D=10.0)
    assert isinstance(a, PDMomentumObserver) and isinstance(b, PDMomentumObserver)
    np.testing.assert_array_equal(np.asarray(a.gain.K), np.asarray(b.gain.K))
    np.testing.assert_array_equal(np.asarray(a.K_D), np.asarray(b.K_D))
    assert isinstance(W.create_observer(model), MomentumObserver)
    K = np.array([[30.0, 1.0], [1.0, 20.0]])  # a matrix gain, as StaticGain takes it
    np.testing.assert_array_equal(np.asarray(W.create_observer(model, K=K).gain.K), K)
    with pytest.raises(OptionError, match="would be ignored"):
        W.create_observer(model, O.ObserverOptions(), K=3.0)
    with pytest.raises(OptionError, match="must be a ObserverOptions"):
        W.create_observer(model, {"K": 3.0})
    opts = W.detector_options(threshold="fixed", levels=[2.0, 2.0], K=30.0)
    assert opts.observer.K == 30.0 and opts.observer.acceleration is O.Acceleration.MEASURED
    det = W.create_detector(model, opts)
    assert det.threshold.describe() == W.create_detector(model, threshold="fixed", levels=[2.0, 2.0], K=30.0).threshold.describe()
    with pytest.raises(OptionError, match="fit_logs: options= sets every fit option"):
        W.fit_logs(["x.csv"], samples=30, options=O.FitOptions())
    with pytest.raises(OptionError, match="needs the model kind"):
        W.fit_logs(["x.csv"])
