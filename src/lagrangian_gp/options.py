# SPDX-License-Identifier: MIT
"""The options of the commands, typed once.

Every closed set of option values is one :class:`Choice` enum (its members compare equal to their
strings, so ``observer="pd-mo"`` and ``ObserverForm.PD_MO`` are the same option); every default
(the observer gains of the paper's Table II, the cut-off without a URDF, the noise rule, the
detector's rate) is named once here; the option objects (:class:`ObserverOptions`,
:class:`DetectorOptions`, :class:`PayloadOptions`, :class:`FitOptions`) are frozen and validated
where they are made, so that what reaches the library is known to be usable. The CLI parses its
arguments with the same rules (``lgp ... --help`` lists the same choices), and the workflow
functions (:func:`~lagrangian_gp.workflow.create_observer`, ``create_detector``, ``detect_log``,
``payload_log``, ``fit_logs``) make these objects from their keywords or take them whole.

This module imports nothing of the package but its errors: every layer may use it.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from typing import Any

import numpy as np

from .errors import OptionError

__all__ = [
    "Choice",
    "ModelKind",
    "MODEL_ALIASES",
    "FitMethod",
    "Guard",
    "Approximation",
    "MeanKind",
    "NoiseModel",
    "Presliding",
    "ObserverForm",
    "PayloadObserver",
    "GainKind",
    "Acceleration",
    "Runtime",
    "PayloadParameters",
    "RateMethod",
    "ThresholdKind",
    "ExportFormat",
    "GRAM_ENTRIES",
    "SEGP_SAMPLES",
    "training_samples",
    "STATIC_GAIN",
    "ADAPTIVE_GAIN",
    "DERIVATIVE_GAIN",
    "DEFAULT_CUTOFF_HZ",
    "AUTO",
    "ObserverOptions",
    "DetectorOptions",
    "PayloadOptions",
    "FitOptions",
    "positive",
    "nonnegative",
    "probability",
    "integer_at_least",
    "auto_or",
    "rate_window",
    "inducing_spec",
    "release_fraction",
]


class Choice(enum.StrEnum):
    """A closed set of option values (members are their strings)."""

    @classmethod
    def values(cls) -> tuple[str, ...]:
        """The values, in their documented order (the CLI's ``choices``)."""
        return tuple(m.value for m in cls)

    @classmethod
    def parse(cls, value, name: str):
        """``value`` as a member; an OptionError naming ``name`` and the choices otherwise."""
        try:
            return cls(value)
        except ValueError:
            raise OptionError(f"{name} must be one of {', '.join(cls.values())}, got {value!r}.") from None


MODEL_ALIASES = {"gp": "segp"}
"""Other names of a model kind (``--model gp`` is the SE-GP)."""


class ModelKind(Choice):
    LGP = "lgp"
    SEGP = "segp"
    LS = "ls"
    PCLS = "pcls"
    PCLS_SEGP = "pcls-segp"

    @classmethod
    def _missing_(cls, value):
        return cls.__members__.get(MODEL_ALIASES.get(value, "").upper()) if isinstance(value, str) else None


class FitMethod(Choice):
    MLL = "mll"
    LSQ = "lsq"


class Guard(Choice):
    SHRINK = "shrink"
    BINARY = "binary"
    OFF = "off"


class Approximation(Choice):
    VFE = "vfe"
    FITC = "fitc"


class NoiseModel(Choice):
    CONSTANT = "constant"
    STATE = "state"


class MeanKind(Choice):
    AUTO = "auto"
    NONE = "none"


class Presliding(Choice):
    """Whether ``lgp fit --urdf`` may add the pre-sliding friction (a history state): ``auto``
    (its held-out rule decides) or ``off``."""

    AUTO = "auto"
    OFF = "off"


class ObserverForm(Choice):
    MO = "mo"
    PD_MO = "pd-mo"


class PayloadObserver(Choice):
    MO = "mo"
    PD_MO = "pd-mo"
    NONE = "none"


class GainKind(Choice):
    STATIC = "static"
    ADAPTIVE = "adaptive"


class Acceleration(Choice):
    ESTIMATE = "estimate"
    MEASURED = "measured"


class Runtime(Choice):
    JAX = "jax"
    STABLEHLO = "stablehlo"
    ONNX = "onnx"


class PayloadParameters(Choice):
    AUTO = "auto"
    ALL = "all"
    MASS_COM = "mass_com"


class RateMethod(Choice):
    CONFORMAL = "conformal"
    EVT = "evt"


class ThresholdKind(Choice):
    RATE = "rate"
    FIXED = "fixed"
    ADAPTIVE = "adaptive"
    BOUND = "bound"


class ExportFormat(Choice):
    URDF = "urdf"
    STABLEHLO = "stablehlo"
    ONNX = "onnx"


STATIC_GAIN = 40.0
"""The static observer gain K_O (MO) / K_P (PD-MO) [1/s]: the paper's Table II, 40 I."""
ADAPTIVE_GAIN = 20.0
"""The covariance-adaptive gain's K₁ = K₂ = K₃ (Table II, 20 I; K₂ in Nm²)."""
DERIVATIVE_GAIN = 20.0
"""The PD-MO's derivative gain K_D (Table II, 20 I)."""
DEFAULT_CUTOFF_HZ = 20.0
"""The low-pass cut-off of ``--cutoff-hz auto`` without a URDF (and of logs read for a model file without one)."""
AUTO = "auto"
"""A noise variance or cut-off estimated from the data (``--noise-tau auto``, ``--cutoff-hz auto``)."""


# ---- the scalar rules every option object and the CLI's parser share ----

def _number(name, value, integer=False):
    if isinstance(value, bool):
        raise OptionError(f"{name} must be a number, got {value!r}.")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise OptionError(f"{name} must be a number, got {value!r}.") from None
    if integer and (not math.isfinite(x) or x != int(x)):
        raise OptionError(f"{name} must be an integer, got {value!r}.")
    return int(x) if integer else x


def positive(name: str, value) -> float:
    """A finite number > 0."""
    x = _number(name, value)
    if not (math.isfinite(x) and x > 0):
        raise OptionError(f"{name} must be a positive finite number, got {value!r}.")
    return x


def nonnegative(name: str, value) -> float:
    """A finite number >= 0."""
    x = _number(name, value)
    if not (math.isfinite(x) and x >= 0):
        raise OptionError(f"{name} must be a finite number >= 0, got {value!r}.")
    return x


def probability(name: str, value) -> float:
    """A number in (0, 1)."""
    x = _number(name, value)
    if not 0 < x < 1:
        raise OptionError(f"{name} must be a probability in (0, 1), got {value!r}.")
    return x


def integer_at_least(name: str, value, low: int) -> int:
    """An integer >= ``low``."""
    x = _number(name, value, integer=True)
    if x < low:
        raise OptionError(f"{name} must be an integer >= {low}, got {value!r}.")
    return x


def auto_or(name: str, value, rule):
    """``"auto"``, or ``value`` through ``rule(name, value)``."""
    if isinstance(value, str) and value.strip().lower() == AUTO:
        return AUTO
    try:
        return rule(name, value)
    except OptionError:
        raise OptionError(f"{name} must be 'auto' or {_RULE_WHAT.get(rule, 'a number')}, got {value!r}.") from None


def training_samples(name: str, value) -> int:
    """A number of training samples: an integer >= 2."""
    return integer_at_least(name, value, 2)


_RULE_WHAT = {positive: "a positive finite number", nonnegative: "a finite number >= 0", training_samples: "an integer >= 2"}

GRAM_ENTRIES = 700
"""``--samples auto`` for the L-GP: D·n ≤ this many torque observations (the exact posterior's
Gram matrix is (D·n)², its cost (D·n)³): 100 samples of a 7-joint arm, 350 of a 2-joint one."""

SEGP_SAMPLES = 100
"""``--samples auto`` for a GP without a mechanical mean (segp, pcls-segp, the zero-mean L-GP): 100 samples."""


def rate_window(rate_per_min, window_s):
    """A false-alarm rate R [alarms/min] and its window [s]: ``(R, window_s, p)`` with the
    per-window probability p = R·window/60 < 1."""
    R, w = positive("the false-alarm rate (alarms per minute)", rate_per_min), positive("the rate window [s]", window_s)
    p = R * w / 60.0
    if not p < 1.0:
        raise OptionError(f"a rate of {R:g}/min with windows of {w:g} s allows an alarm in every window (R·window/60 = {p:.3g} ≥ 1): "
                          f"choose a rate below {60.0 / w:g}/min or a shorter window.")
    return R, w, p


def release_fraction(release) -> float:
    """The decision's release level: a fraction of the threshold in (0, 1]."""
    try:
        x = _number("release", release)
    except OptionError:
        x = math.nan
    if not 0 < x <= 1:
        raise OptionError(f"release must be a fraction of the threshold in (0, 1], got {release!r}.")
    return x


def inducing_spec(spec) -> tuple[int, ...]:
    """Sparse inducing sizes as given: ``M`` (inputs per block: an int or ``"20"``) or ``"K,P,F,A"``
    (kinetic, potential, friction, additive inputs, each >= 1): the integers, one or four."""
    text = str(spec).strip()
    try:
        vals = None if isinstance(spec, bool) else [int(p) for p in text.split(",")]
    except ValueError:
        vals = None
    if vals is None or len(vals) not in (1, 4):
        raise OptionError(f"inducing sizes must be M (inputs per block, e.g. 20) or K,P,F,A (kinetic, potential, "
                          f"friction, additive inputs, e.g. 20,5,5,5), got {spec!r}.")
    if min(vals) < 1:
        raise OptionError(f"every block needs >= 1 inducing input, got {text!r}.")
    return tuple(vals)


def _gain(name, value):
    """A gain: a positive number, one positive number per joint, or a matrix (n, n) (kept as
    tuples; whether a matrix is symmetric positive definite is the gain's own check when the
    observer is made, where n is known)."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return positive(name, value)
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise OptionError(f"{name} must be a positive number, one per joint or an (n, n) matrix, got {value!r:.60}.") from None
    if a.ndim == 0:
        return positive(name, float(a))
    if a.ndim > 2 or a.size == 0 or not np.all(np.isfinite(a)) or (a.ndim == 1 and np.any(a <= 0)):
        raise OptionError(f"{name} must be positive finite numbers (one per joint) or a finite (n, n) matrix, got {value!r:.60}.")
    return tuple(a.tolist()) if a.ndim == 1 else tuple(tuple(row) for row in a.tolist())


def _set(obj, **values):
    for k, v in values.items():
        object.__setattr__(obj, k, v)


@dataclasses.dataclass(frozen=True)
class ObserverOptions:
    """A momentum observer: its form (``"mo"``: :class:`~lagrangian_gp.observers.MomentumObserver`,
    ``"pd-mo"``: :class:`~lagrangian_gp.observers.PDMomentumObserver`), its gain (``"static"``: K;
    ``"adaptive"``: K₁, K₂, K₃ of the covariance-adaptive gain, with Σ_τ at the observer's
    acceleration ``"estimate"`` or the ``"measured"`` q̈) and the PD-MO's K_D. Gains are positive
    numbers or one per joint; the defaults are the paper's Table II."""

    observer: ObserverForm = ObserverForm.MO
    gain: GainKind = GainKind.STATIC
    K: Any = STATIC_GAIN
    K1: Any = ADAPTIVE_GAIN
    K2: Any = ADAPTIVE_GAIN
    K3: Any = ADAPTIVE_GAIN
    K_D: Any = DERIVATIVE_GAIN
    acceleration: Acceleration = Acceleration.ESTIMATE

    def __post_init__(self):
        _set(self, observer=ObserverForm.parse(self.observer, "observer"), gain=GainKind.parse(self.gain, "gain"),
             acceleration=Acceleration.parse(self.acceleration, "acceleration"),
             **{k: _gain(k, getattr(self, k)) for k in ("K", "K1", "K2", "K3", "K_D")})


@dataclasses.dataclass(frozen=True)
class DetectorOptions:
    """A contact detector (``lgp detect``; :func:`~lagrangian_gp.workflow.create_detector`):
    ``threshold`` (``None``: ``"fixed"`` when ``levels`` are given, else ``"rate"``), the rate
    threshold's ``false_alarm_rate`` [1/min], ``window_s``, ``rate_method`` and ``recalibrate``,
    the fixed ``levels`` [Nm], the adaptive ``kappa`` and ``floor``, the torque-noise variance
    ``noise`` (``None``: the model's), the bound's ``delta``, the calibration ``margin``, and
    the decision's ``debounce`` (samples) and ``release`` (fraction of the threshold). ``observer``:
    the observer it runs on (its acceleration source is also where Σ_τ of the threshold is taken;
    the detector's default is the measured q̈)."""

    threshold: ThresholdKind | None = None
    false_alarm_rate: float = 1.0
    window_s: float = 1.0
    rate_method: RateMethod = RateMethod.CONFORMAL
    recalibrate: bool = False
    levels: tuple | None = None
    kappa: float = 5.0
    floor: float = 0.0
    noise: Any = None
    delta: float = 0.01
    margin: float = 1.2
    debounce: int = 1
    release: float = 1.0
    observer: ObserverOptions = ObserverOptions(acceleration=Acceleration.MEASURED)

    def __post_init__(self):
        threshold = self.threshold
        if threshold is None:
            threshold = ThresholdKind.FIXED if self.levels is not None else ThresholdKind.RATE
        if not isinstance(self.observer, ObserverOptions):
            raise OptionError(f"observer must be an ObserverOptions, got {type(self.observer).__name__}.")
        if not isinstance(self.recalibrate, bool):
            raise OptionError(f"recalibrate must be True or False, got {self.recalibrate!r}.")
        release = release_fraction(self.release)
        rate, window, _ = rate_window(self.false_alarm_rate, self.window_s)
        _set(self, threshold=ThresholdKind.parse(threshold, "threshold"), rate_method=RateMethod.parse(self.rate_method, "rate_method"),
             false_alarm_rate=rate, window_s=window, release=release,
             levels=None if self.levels is None else _gain("levels", self.levels),
             kappa=positive("kappa", self.kappa), floor=nonnegative("floor", self.floor), delta=probability("delta", self.delta),
             margin=positive("margin", self.margin), debounce=integer_at_least("debounce", self.debounce, 1),
             noise=self.noise if self.noise is None or not isinstance(self.noise, (int, float)) else nonnegative("noise", self.noise))


@dataclasses.dataclass(frozen=True)
class PayloadOptions:
    """Payload identification from a log (``lgp payload``;
    :func:`~lagrangian_gp.workflow.payload_log`): the ``observer`` whose residual is fitted (or
    ``"none"``: the model torque minus the measured torque) with its ``gains`` (an
    :class:`ObserverOptions` whose form is set to ``observer``'s), the ``parameters``
    identified, whether the fit is ``weighted`` by the model's covariance (Σ_τ at every
    ``stride``-th sample), the ``transient_s`` left out at the start of every segment and the
    largest accepted condition number."""

    observer: PayloadObserver = PayloadObserver.MO
    gains: ObserverOptions = ObserverOptions()
    parameters: PayloadParameters = PayloadParameters.AUTO
    weighted: bool = True
    transient_s: float = 0.5
    stride: int = 10
    max_condition: float = 1000.0

    def __post_init__(self):
        if not isinstance(self.gains, ObserverOptions):
            raise OptionError(f"gains must be an ObserverOptions, got {type(self.gains).__name__}.")
        if not isinstance(self.weighted, bool):
            raise OptionError(f"weighted must be True or False, got {self.weighted!r}.")
        observer = PayloadObserver.parse(self.observer, "observer")
        if observer != PayloadObserver.NONE:  # the observer form is this object's
            _set(self, gains=dataclasses.replace(self.gains, observer=observer.value))
        _set(self, observer=observer,
             parameters=PayloadParameters.parse(str(self.parameters).replace("-", "_"), "parameters"),
             transient_s=nonnegative("transient_s", self.transient_s), stride=integer_at_least("stride", self.stride, 1),
             max_condition=positive("max_condition", self.max_condition))


@dataclasses.dataclass(frozen=True)
class FitOptions:
    """How ``lgp fit`` (:func:`~lagrangian_gp.workflow.fit_logs`) makes a model: its ``kind``,
    the ``samples`` D it is conditioned on (``"auto"``: :func:`~lagrangian_gp.workflow.auto_samples`), the low-pass ``cutoff_hz`` (``"auto"`` or Hz) and
    whether logged inputs are filtered, the L-GP's periodic joints (1-based), Coulomb GP, noise
    variances (``"auto"`` or a number), hyperparameter ``method``, ``max_iter``, do-no-harm
    ``guard``, ``sparse`` inducing sizes (``None``, ``M`` or ``"K,P,F,A"``) and ``approximation``,
    without a URDF its ``mean``, the L-GP's ``noise_model`` (white, or growing with the
    motion and learned with the hyperparameters), with a URDF whether the ``presliding``
    friction term may be added (``"auto"``: its held-out rule decides; ``"off"``), and the
    ``torque_delay`` [s] of the logged torque behind the positions (a number, default 0: none;
    ``"auto"``: its held-out rule with a URDF, opt-in)."""

    kind: ModelKind = ModelKind.LGP
    samples: Any = AUTO
    cutoff_hz: Any = AUTO
    filter_inputs: bool = True
    periodic_joints: tuple = ()
    coulomb: bool = True
    noise_tau: Any = AUTO
    noise_ddq: Any = AUTO
    max_iter: int = 50
    method: FitMethod = FitMethod.MLL
    guard: Guard = Guard.SHRINK
    sparse: Any = None
    approximation: Approximation = Approximation.VFE
    mean: MeanKind = MeanKind.AUTO
    noise_model: NoiseModel = NoiseModel.CONSTANT
    presliding: Presliding = Presliding.AUTO
    torque_delay: Any = 0.0

    def __post_init__(self):
        for name in ("filter_inputs", "coulomb"):
            if not isinstance(getattr(self, name), bool):
                raise OptionError(f"{name} must be True or False, got {getattr(self, name)!r}.")
        kind = ModelKind.parse(self.kind, "--model")
        if self.sparse is not None and kind != ModelKind.LGP:
            raise OptionError(f"--sparse needs --model lgp (got --model {kind})")
        if self.sparse is not None:
            try:
                inducing_spec(self.sparse)
            except OptionError as exc:
                raise OptionError(f"--sparse: {exc}") from None
        try:
            joints = tuple(integer_at_least("--periodic-joints", j, 1) for j in self.periodic_joints)
        except TypeError:
            raise OptionError(f"--periodic-joints must be 1-based joint numbers, got {self.periodic_joints!r}") from None
        _set(self, kind=kind, samples=auto_or("--samples", self.samples, training_samples),
             max_iter=integer_at_least("--max-iter", self.max_iter, 1), periodic_joints=joints,
             cutoff_hz=auto_or("--cutoff-hz", self.cutoff_hz, positive),
             noise_tau=auto_or("--noise-tau", self.noise_tau, nonnegative),
             noise_ddq=auto_or("--noise-ddq", self.noise_ddq, nonnegative),
             method=FitMethod.parse(self.method, "--method"), guard=Guard.parse(self.guard, "--guard"),
             approximation=Approximation.parse(self.approximation, "--approximation"), mean=MeanKind.parse(self.mean, "--mean"),
             noise_model=NoiseModel.parse(self.noise_model, "--noise-model"), presliding=Presliding.parse(self.presliding, "--presliding"),
             torque_delay=auto_or("--torque-delay", self.torque_delay, nonnegative))
        if self.noise_model == NoiseModel.STATE and self.kind != ModelKind.LGP:
            raise OptionError(f"--noise-model state needs --model lgp (got --model {self.kind})")
