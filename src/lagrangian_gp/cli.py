# SPDX-License-Identifier: MIT
"""The ``lgp`` command line."""

from __future__ import annotations

import argparse
import json
import sys

from . import options as O
from .errors import OptionError

EPILOG_REPRODUCE = """examples:
  lgp reproduce fig4                 # writes results/fig4.json, results/fig4_*.png, results/fig4.npz
  lgp reproduce fig4 fig5 --out out  # both two-link figures, one shared fit
  lgp reproduce --list               # what can be reproduced
"""


def _reproduce(args) -> int:
    from .studies.registry import REGISTRY, run

    if args.list or not args.names:
        for k, (desc, _) in sorted(REGISTRY.items()):
            print(f"{k:8s} {desc}")
        return 0 if args.list else 2
    unknown = [n for n in args.names if n not in REGISTRY]
    if unknown:
        print(f"lgp reproduce: unknown experiment(s) {unknown}; available: {sorted(REGISTRY)}", file=sys.stderr)
        return 2
    from .studies.runner import StudyRunner

    with StudyRunner() as runner:  # the experiments of one call share their fits and runs
        for name in args.names:
            print(f"[lgp] reproducing {name} -> {args.out}/", file=sys.stderr, flush=True)
            metrics = run(name, args.out, small=args.small, seed=args.seed, runner=runner)
            print(json.dumps({k: v for k, v in metrics.items() if k != "setup"}, indent=2, default=str))
            print(f"[lgp] wrote {', '.join(metrics['setup']['files'])} in {args.out}/", file=sys.stderr)
    return 0


EPILOG_FIT = """examples:
  lgp fit log.csv --model lgp --urdf robot.urdf --out arm.npz     # PC-LS prior + L-GP
  lgp fit run1.csv run2.npz --model lgp --samples 60 --out arm.npz  # data-driven L-GP
  lgp fit log.csv --model pcls --urdf robot.urdf --out pcls.npz     # LMI-constrained LS
  lgp fit log.csv --model segp --out segp.npz                       # SE-GP (--model gp works too)
  lgp fit log.csv --model pcls-segp --urdf robot.urdf --out sp.npz  # PC-LS + an SE-GP on its residual
  lgp fit log.csv --model lgp --urdf robot.urdf --sparse 20 --out arm.npz  # sparse L-GP, all samples

log files: CSV with header t, q1..qN, [dq1..dqN], [ddq1..ddqN], tau1..tauN, [tau_ext1..tau_extN]
(SI units), or NPZ with arrays t, q, [dq], [ddq], tau, [tau_ext]. q and dq are low-passed at
the cut-off (--cutoff-hz, auto: chosen from the log; --raw-inputs keeps logged ones) and missing
dq/ddq are computed by filtering and differentiation. lgp: the noise is estimated from the log,
the hyperparameters are fitted by marginal likelihood and checked on held-out time blocks; the
fit report (cut-off, noise, held-out RMS of the prior and the L-GP, whether the GP correction was
kept) is printed to stderr and saved in the model file (extra.fit_report).
"""

EPILOG_PREDICT = """example:
  lgp predict arm.npz val.csv --out pred.csv   # columns t, tau_hat1..N, tau_std1..N, tau_pred_std1..N (models with a covariance)
"""

EPILOG_EVALUATE = """example:
  lgp evaluate arm.npz val.csv --json eval.json   # RMS and SMSE per joint and overall
"""

EPILOG_OBSERVE = """examples:
  lgp observe arm.npz contact.csv --observer pd-mo --gain adaptive --out r.csv --json r.json
  lgp observe pcls.npz contact.csv --observer mo --gain static --k-static 40

output columns: t, r1..rN (external-torque estimate, Nm), bound (Theorem 1 radius with the local
L-GP model-error bound; empty for models without a covariance). Default gains: the paper's Table II
(static 40 I; K1 = K2 = K3 = K_D = 20 I); the sample time comes from the data.
"""


def _out_path(path, overwrite, suffix=None):
    from .records import check_output_path

    return check_output_path(path, suffix=suffix, overwrite=overwrite)


def _write_json(path, obj, overwrite):
    from .records import atomic_write

    p = _out_path(path, overwrite, ".json")
    text = json.dumps(obj, indent=2, allow_nan=False).encode()
    atomic_write(p, lambda fh: fh.write(text))


def _write_csv(path, names, cols, overwrite):
    """Write columns (arrays (T,) or (T, k), or ``None`` for a column of empty cells) as CSV,
    atomically; a non-finite number is refused (no NaN or inf ever reaches a written file)."""
    import io

    import numpy as np

    from .errors import NumericalError
    from .records import atomic_write

    p = _out_path(path, overwrite, ".csv")
    blocks = []
    for c in cols:
        if c is None:
            continue
        c = np.asarray(c, dtype=np.float64)
        blocks.append(c[:, None] if c.ndim == 1 else c)
    block = np.concatenate(blocks, axis=1)
    if not np.all(np.isfinite(block)):
        raise NumericalError(f"refusing to write {p}: the results contain NaN or inf")
    buf = io.StringIO()
    np.savetxt(buf, block, delimiter=",", fmt="%.10g")
    lines = buf.getvalue().splitlines()
    empty = [i for i, c in enumerate(cols) if c is None]
    if empty:  # only trailing empty columns are used (e.g. `bound` without a covariance)
        lines = [line + "," * len(empty) for line in lines]
    data = (",".join(names) + "\n" + "\n".join(lines) + "\n").encode()
    atomic_write(p, lambda fh: fh.write(data))


def _row_columns(log, names, cols):
    """Append the ``input_row`` column (0-based sample of the file) when the log lost samples
    (segments too short to filter), so that the output can still be joined with the input."""
    if log.rows_match_file:
        return names, cols
    import warnings

    from .data.logs import LogWarning

    warnings.warn(f"{log.source}: {log.preprocessing['dropped_samples']} samples were dropped (segments between gaps too "
                  "short to filter): the output has a column input_row with each row's sample in the file", LogWarning)
    return names + ["input_row"], cols + [log.rows]


def _fit(args) -> int:
    from . import workflow as W

    _out_path(args.out, args.overwrite, ".npz")  # fail before the (long) fit, not after
    if args.json:
        _out_path(args.json, args.overwrite, ".json")
    model, extra = W.fit_logs(
        [_src(args, p) for p in args.data], args.model, urdf=args.urdf, samples=args.samples, cutoff_hz=args.cutoff_hz,
        filter_inputs=not args.raw_inputs, periodic_joints=args.periodic_joints, coulomb=not args.no_coulomb,
        noise_tau=args.noise_tau, noise_ddq=args.noise_ddq, max_iter=args.max_iter, method=args.method, guard=args.guard,
        sparse=args.sparse, approximation=args.approximation, progress=True, mean=args.mean, noise_model=args.noise_model,
        presliding=args.presliding, torque_delay=args.torque_delay, validate=[_src(args, p) for p in args.validate],
        gap_factor=args.gap_factor,
    )
    W.save_fitted(model, extra, args.out, overwrite=args.overwrite)
    print(W.format_fit_report(extra["fit_report"]), file=sys.stderr)
    if args.json:
        _write_json(args.json, _json_safe(W.model_info(model, extra, args.out)), args.overwrite)
    print(f"[lgp] fitted a {args.model} model on {', '.join(args.data)}; wrote {args.out}", file=sys.stderr)
    return 0


def _predict(args) -> int:
    from . import workflow as W

    _out_path(args.out, args.overwrite, ".csv")
    kind, model, extra = W.load_model(args.model)
    log = W.load_log_for_model(extra, _src(args, args.data), model.n_dof, cutoff_hz=args.cutoff_hz, gap_factor=args.gap_factor)
    pred = W.predict_columns(model, log, W.error_model_of(extra))
    n = log.n_dof
    names = ["t"] + [f"tau_hat{j + 1}" for j in range(n)]
    cols = [log.t, pred["mean"]]
    for key, col in (("std", "tau_std"), ("pred_std", "tau_pred_std"), ("err_std", "tau_err_std")):
        if pred[key] is not None:
            names += [f"{col}{j + 1}" for j in range(n)]
            cols.append(pred[key])
    names, cols = _row_columns(log, names, cols)
    _write_csv(args.out, names, cols, args.overwrite)
    print(f"[lgp] predicted {len(log)} samples with a {kind} model; wrote {args.out}", file=sys.stderr)
    return 0


def _evaluate(args) -> int:
    from . import workflow as W

    if args.json:
        _out_path(args.json, args.overwrite, ".json")
    if args.plot:
        _out_path(args.plot, args.overwrite, ".png")
    kind, model, extra = W.load_model(args.model)
    log = W.load_log_for_model(extra, _src(args, args.data), model.n_dof, cutoff_hz=args.cutoff_hz, gap_factor=args.gap_factor)
    em = W.error_model_of(extra)
    res = _json_safe({"model": kind, "model_file": args.model, "data": args.data, **W.evaluate_log(model, log, em)})
    print(json.dumps(res, indent=2))
    if args.json:
        _write_json(args.json, res, args.overwrite)
    if args.plot:
        from .plots import plot_evaluation

        pred = W.predict_columns(model, log, em)
        plot_evaluation(log, pred["mean"], pred["err_std"] if pred["err_std"] is not None else pred["pred_std"], args.plot)
        print(f"[lgp] wrote {args.plot}", file=sys.stderr)
    return 0


def _observe(args) -> int:
    from . import workflow as W

    _out_path(args.out, args.overwrite, ".csv")
    if args.json:
        _out_path(args.json, args.overwrite, ".json")
    if args.plot:
        _out_path(args.plot, args.overwrite, ".png")
    kind, model, extra = W.load_model(args.model)
    # an observer runs on the signals as logged (causal), not on zero-phase filtered inputs
    log = W.load_log_for_model(extra, _src(args, args.data), model.n_dof, cutoff_hz=args.cutoff_hz, filter_inputs=False,
                               gap_factor=args.gap_factor)
    r, bound, metrics = W.observe_log(model, log, _observer_options(args), delta=args.delta, runtime=args.runtime)
    n = log.n_dof
    names, cols = _row_columns(log, ["t"] + [f"r{j + 1}" for j in range(n)], [log.t, r])
    # `bound` is always the last column; empty cells for a model without a covariance
    _write_csv(args.out, names + ["bound"], cols + [bound], args.overwrite)
    res = {"model_file": args.model, "data": args.data, **metrics}
    print(json.dumps(res, indent=2))
    if args.json:
        _write_json(args.json, res, args.overwrite)
    if args.plot:
        from .plots import plot_observer

        plot_observer(log, r, bound, args.plot)
    print(f"[lgp] observed {len(log)} samples; wrote {args.out}" + (f" and {args.plot}" if args.plot else ""), file=sys.stderr)
    return 0


EPILOG_PAYLOAD = """examples:
  lgp payload arm.npz tool.csv --urdf robot.urdf --frame iiwa_link_ee --json payload.json
  lgp payload arm.npz tool.csv --urdf robot.urdf --frame iiwa_link_ee --observer pd-mo --gain adaptive
  lgp payload pcls.npz tool.csv --urdf robot.urdf --frame iiwa_link_ee --observer none   # torques, no observer

MODEL: a model of the bare arm (lgp, pcls, ls); LOG: a log recorded with the payload. Prints the
mass [kg], the centre of mass in the frame [m] and the inertia about it [kg m^2], each with ± one
standard error; --parameters mass-com skips the inertia (auto does when the motion is too slow).
"""


def _payload(args) -> int:
    from . import workflow as W

    if args.json:
        _out_path(args.json, args.overwrite, ".json")
    kind, model, extra = W.load_model(args.model)
    # observers run on the signals as logged (causal); the torque difference (--observer none) on the model's inputs
    log = W.load_log_for_model(extra, _src(args, args.data), model.n_dof, cutoff_hz=args.cutoff_hz,
                                 filter_inputs=None if args.observer == "none" else False, gap_factor=args.gap_factor)
    opts = O.PayloadOptions(observer=args.observer, gains=_observer_options(args, "mo"), parameters=args.parameters,
                            weighted=not args.unweighted, transient_s=args.transient_s, max_condition=args.max_condition)
    est, each = W.payload_log(model, log, args.urdf, args.frame, opts, per_segment=True)
    print(est.summary(), flush=True)
    if len(each) > 1:
        print(f"per segment ({len(each)} gap-free segments, each fitted on its own):")
        for k, e in enumerate(each):
            print(f"  segment {k}: " + (f"mass {e.mass:.4g} kg ± {e.mass_se:.2g}" if not isinstance(e, str) else e))
    if args.json:
        res = {"model": kind, "model_file": args.model, "data": args.data, "urdf": args.urdf, "observer": args.observer,
               "gain": args.gain, **est.to_dict()}
        if len(each) > 1:
            res["segments"] = [{"error": e} if isinstance(e, str) else e.to_dict() for e in each]
        _write_json(args.json, res, args.overwrite)
        print(f"[lgp] wrote {args.json}", file=sys.stderr)
    return 0


EPILOG_DETECT = """examples:
  lgp detect arm.npz run.csv --calibrate free.csv --false-alarm-rate 1 --out events.csv --json detect.json
  lgp detect arm.npz run.csv --calibrate-first 60 --false-alarm-rate 0.5 --out events.csv  # first minute is free motion
  lgp detect pcls.npz run.csv --levels 5,5,4,3,2,2,1 --out events.csv          # fixed vendor-style limits [Nm]
  lgp detect arm.npz run.csv --threshold bound --delta 0.01 --observer pd-mo --gain adaptive --out events.csv
  lgp detect pcls.npz run.csv --threshold fixed --calibrate free.csv --margin 1.2 --out events.csv

By default the threshold is calibrated on contact-free motion (--calibrate or --calibrate-first) so
that free motion raises --false-alarm-rate alarms per minute; without calibration data the command
refuses, unless fixed --levels or the certified --threshold bound are given. A log with gaps is run
segment by segment (the observer restarted after each gap; --gap-factor says what a gap is).

output: one row per detected contact: start_s, end_s, peak_residual_Nm (largest |r| in it), link (the
isolated link: the highest joint whose residual was significant; contact on link k excites joints <= k),
segment (0-based, of the log's gap-free segments).
With a 'contact' label column (0 = none, k = link) or tau_ext columns in the log, the JSON (and the
printed metrics) score the detections: detection rate, false alarms per minute, delay, isolation.
"""


def _json_safe(x):
    """NaN and inf (a score without events) as null: the JSON files are strict."""
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, float) and not (x == x and abs(x) != float("inf")):
        return None
    return x


def _detect(args) -> int:
    from . import workflow as W

    for p, suffix in ((args.out, ".csv"), (args.json, ".json"), (args.plot, ".png"), (args.trace, ".csv")):
        if p:
            _out_path(p, args.overwrite, suffix)
    _, model, extra = W.load_model(args.model)
    # an observer runs on the signals as logged (causal), not on zero-phase filtered inputs
    log = W.load_log_for_model(extra, _src(args, args.data), model.n_dof, cutoff_hz=args.cutoff_hz, filter_inputs=False,
                               gap_factor=args.gap_factor)
    cal = W.load_log_for_model(extra, _src(args, args.calibrate), model.n_dof, cutoff_hz=args.cutoff_hz, filter_inputs=False,
                               gap_factor=args.gap_factor) if args.calibrate else None
    opts = O.DetectorOptions(
        threshold=args.threshold, levels=args.levels, kappa=args.kappa, floor=args.floor, noise=args.noise, delta=args.delta,
        margin=args.margin, debounce=args.debounce, release=args.release, false_alarm_rate=args.false_alarm_rate,
        window_s=args.window, rate_method=args.rate_method, recalibrate=args.recalibrate, observer=_observer_options(args))
    events, out, metrics = W.detect_log(model, log, opts, calibration=cal, calibrate_first_s=args.calibrate_first,
                                        grace_s=args.grace, reference_level=args.reference_level)
    if args.calibrate_first is not None:  # the samples scored: after the calibration seconds
        log = W.split_calibration(log, args.calibrate_first)[1]
    _write_csv(args.out, ["start_s", "end_s", "peak_residual_Nm", "link", "segment"],
               [events.start_s, events.end_s, events.peak_Nm, events.link, W.event_segments(log, events)], args.overwrite)
    res = _json_safe({"model_file": args.model, "data": args.data, "calibration_log": args.calibrate, **metrics})
    print(json.dumps(res, indent=2))
    if args.json:
        _write_json(args.json, res, args.overwrite)
    _detect_files(args, W, log, out, events, metrics)
    print(f"[lgp] {len(events)} contact event(s) in {len(log)} samples; wrote {args.out}", file=sys.stderr)
    return 0


def _detect_files(args, W, log, out, events, metrics) -> None:
    """``lgp detect``'s --trace CSV and --plot PNG, of the scored samples."""
    import numpy as np

    if args.trace:
        n = log.n_dof
        seg = np.zeros(len(log), dtype=int)
        for k, (a, b) in enumerate(log.segments):
            seg[a:b] = k
        _write_csv(args.trace, ["t"] + [f"r{j + 1}" for j in range(n)] + [f"threshold{j + 1}" for j in range(n)]
                   + ["ratio", "contact", "link", "valid", "segment"],
                   [log.t, np.asarray(out.r), np.nan_to_num(np.asarray(out.threshold), posinf=0.0), np.asarray(out.ratio),
                    np.asarray(out.contact).astype(int), np.asarray(out.link), np.asarray(out.valid).astype(int), seg], args.overwrite)
    if args.plot:
        from .plots import plot_detection

        plot_detection(log, out, events, args.plot, title=f"{log.source}: contact detection ({metrics['n_events']} events)")


EPILOG_DEMO = """examples:
  lgp demo                 # full study, payload and contact detection included (about 3 min on 2 cores), report in demo/
  lgp demo --quick         # reduced sizes (under a minute)
  lgp demo --out my_demo   # another folder

writes DIR/report.md (tables + figures), DIR/demo.json, DIR/results/*.{json,png,npz} and the
fitted models DIR/models/{lgp,pcls,ls,segp}.npz; a rerun replaces only these files.
"""


def _demo(args) -> int:
    from .studies.demo import run_demo
    from .studies.runner import StudyRunner

    with StudyRunner() as runner:
        run_demo(args.out, quick=args.quick, seed=args.seed, runner=runner)
    return 0


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (``lgp fit: error: argument --max-iter: ...``), exit status 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())} (see {self.prog} --help)\n")


def _rule(rule, what, *args):
    """An argparse type from one of :mod:`lagrangian_gp.options`' rules (the same rule the option
    objects apply): ``rule(name, text, *args)``, its error as argparse's."""

    def parse(text):
        try:
            return rule("it", text, *args)
        except OptionError:
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}") from None

    parse.__name__ = what
    return parse


def _finite(x):
    return x == x and abs(x) != float("inf")


def _gap_rule(name, text):
    from .data.logs import check_gap_factor

    return check_gap_factor(O.positive(name, text))


_POS_INT = _rule(O.integer_at_least, "an integer >= 1", 1)
_NONNEG_INT = _rule(O.integer_at_least, "an integer >= 0", 0)
_SAMPLES = _rule(lambda n, v: O.auto_or(n, v, O.training_samples), "'auto' or an integer >= 2")
_POS_FLOAT = _rule(O.positive, "a positive number")
_NONNEG_FLOAT = _rule(O.nonnegative, "a number >= 0")
_PROBABILITY = _rule(O.probability, "a probability in (0, 1)")
_GAP_FACTOR = _rule(_gap_rule, "a number > 1")
_CUTOFF = _rule(lambda n, v: O.auto_or(n, v, O.positive), "'auto' or a positive number")
_NOISE = _rule(lambda n, v: O.auto_or(n, v, O.nonnegative), "'auto' or a number >= 0")


def _joint_list(text):
    """``2,3,4`` -> (2, 3, 4): 1-based joint numbers (checked against the log's joints later)."""
    parts = [p.strip() for p in text.split(",") if p.strip()]
    try:
        joints = tuple(int(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be comma-separated 1-based joint numbers such as 2,3,4, got {text!r}") from None
    if any(j < 1 for j in joints) or len(set(joints)) != len(joints):
        raise argparse.ArgumentTypeError(f"must be distinct 1-based joint numbers (>= 1), got {text!r}")
    return joints


def _float_list(text):
    """``5,5,4`` -> [5.0, 5.0, 4.0]: positive numbers (one per joint, checked against the model later)."""
    try:
        vals = [float(p) for p in text.split(",") if p.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be comma-separated numbers such as 5,5,4,3,2,2,1, got {text!r}") from None
    if not vals or not all(_finite(v) and v > 0 for v in vals):
        raise argparse.ArgumentTypeError(f"must be positive finite numbers, got {text!r}")
    return vals


def _model_and_log(parser, model_help="model file from lgp fit"):
    """The arguments every command on a fitted model and a log shares."""
    parser.add_argument("model", help=model_help)
    parser.add_argument("data", help="log file (.csv, .npz, or a ROS bag: .bag, .db3, .mcap or a bag folder)")
    parser.add_argument("--cutoff-hz", type=_POS_FLOAT, help="low-pass cut-off for derived dq/ddq (default: the model's)")
    _log_options(parser)
    parser.add_argument("--overwrite", action="store_true", help="replace existing output files")


def _src(args, path):
    """A log path with the command's --topic and --joints (a plain path when neither is given)."""
    if path is None or (args.topic is None and args.joints is None):
        return path
    from .data.logs import LogSource

    return LogSource(str(path), topic=args.topic, joints=None if args.joints is None else tuple(args.joints))


def _log_options(parser):
    """How a command reads its logs: the gap rule, a bag's topic, the names of numbered joint columns."""
    _gap_option(parser)
    parser.add_argument("--topic", help="ROS bag: the sensor_msgs/JointState topic (default: the bag's only one)")
    parser.add_argument("--joints", type=_name_list, metavar="NAME,NAME,...",
                        help="the robot-description joint names of numbered columns (q1..qN), in column order")


def _name_list(text):
    names = [x.strip() for x in text.split(",")]
    if not names or not all(names):
        raise argparse.ArgumentTypeError(f"must be comma-separated joint names such as joint1,joint2, got {text!r}")
    return names


def _gap_option(parser):
    """The one gap rule every command that reads a log takes."""
    from .data.logs import GAP_FACTOR

    parser.add_argument("--gap-factor", type=_GAP_FACTOR, default=GAP_FACTOR,
                        help=f"a time step longer than this many median steps splits a log into segments, each "
                             f"processed on its own (default {GAP_FACTOR:g})")


def _observer_form(parser, what="classical/L-GP MO or PD-MO"):
    d = O.ObserverOptions()
    parser.add_argument("--observer", choices=O.ObserverForm.values(), default=d.observer.value, help=f"{what} (default {d.observer})")


def _observer_gains(parser):
    """The observer-gain options every command that runs an observer shares (Table II defaults)."""
    d = O.ObserverOptions()
    parser.add_argument("--gain", choices=O.GainKind.values(), default=d.gain.value,
                        help="static or covariance-adaptive (adaptive needs an lgp model)")
    parser.add_argument("--k-static", type=_POS_FLOAT, default=d.K, help=f"static gain K_O / K_P [1/s] (default {d.K:g})")
    parser.add_argument("--k1", type=_POS_FLOAT, default=d.K1, help=f"adaptive gain K1 (default {d.K1:g})")
    parser.add_argument("--k2", type=_POS_FLOAT, default=d.K2, help=f"adaptive gain K2 [Nm^2] (default {d.K2:g})")
    parser.add_argument("--k3", type=_POS_FLOAT, default=d.K3, help=f"adaptive gain K3 (default {d.K3:g})")
    parser.add_argument("--kd", type=_POS_FLOAT, default=d.K_D, help=f"PD-MO derivative gain K_D (default {d.K_D:g})")


def _observer_options(args, form=None) -> "O.ObserverOptions":
    """The observer options of a command's arguments (``_observer_gains``, ``--observer``)."""
    return O.ObserverOptions(observer=form or args.observer, gain=args.gain, K=args.k_static, K1=args.k1, K2=args.k2, K3=args.k3,
                             K_D=args.kd, **({"acceleration": args.acceleration} if hasattr(args, "acceleration") else {}))


def _add_reproduce(sub):
    r = sub.add_parser(
        "reproduce",
        help="reproduce a figure or table of the paper",
        epilog=EPILOG_REPRODUCE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    r.add_argument("names", nargs="*", help="experiment names (see --list)")
    r.add_argument("--out", default="results", help="output folder (default: results)")
    r.add_argument("--small", action="store_true", help="reduced problem size (CI smoke run)")
    r.add_argument("--seed", type=_NONNEG_INT, default=0, help="random seed (default 0)")
    r.add_argument("--list", action="store_true", help="list the experiments")
    r.set_defaults(func=_reproduce)


def _add_demo(sub):
    raw = argparse.RawDescriptionHelpFormatter
    d = sub.add_parser("demo", help="the main job: the simulated-iiwa study end to end, as a report", epilog=EPILOG_DEMO, formatter_class=raw)
    d.add_argument("--quick", action="store_true", help="reduced problem sizes (under a minute on 2 cores)")
    d.add_argument("--out", default="demo", help="report folder (default demo)")
    d.add_argument("--seed", type=_NONNEG_INT, default=0, help="random seed (default 0)")
    d.set_defaults(func=_demo)


def _add_fit(sub):
    raw = argparse.RawDescriptionHelpFormatter
    f = sub.add_parser("fit", help="fit a model to logged robot data", epilog=EPILOG_FIT, formatter_class=raw)
    fo = O.FitOptions()
    f.add_argument("data", nargs="+", help="log files (.csv, .npz, or ROS bags: .bag, .db3, .mcap or a bag folder)")
    f.add_argument("--model", required=True, choices=O.ModelKind.values() + tuple(O.MODEL_ALIASES), help="model kind (gp = segp)")
    f.add_argument("--urdf", help="robot description: needed for ls/pcls/pcls-segp; gives lgp its PC-LS prior mean")
    f.add_argument("--samples", type=_SAMPLES, default=fo.samples,
                   help=f"training samples D for lgp/segp, equidistant (default {fo.samples}: for lgp {O.GRAM_ENTRIES} // joints, "
                        f"at most 2 x cut-off x duration; for segp and lgp --mean none {O.SEGP_SAMPLES})")
    f.add_argument("--out", default="model.npz", help="model file to write (default model.npz)")
    f.add_argument("--cutoff-hz", type=_CUTOFF, default=fo.cutoff_hz,
                   help=f"low-pass cut-off [Hz] of q, dq, ddq: auto (default; blocked CV of the URDF's regressor, "
                        f"{O.DEFAULT_CUTOFF_HZ:g} Hz without a URDF) or a number")
    f.add_argument("--raw-inputs", action="store_true",
                   help="keep a logged q and dq as recorded (filter only what is derived; version 0.2's preprocessing)")
    f.add_argument("--periodic-joints", type=_joint_list, default=(), help="lgp: 1-based joints with a transmission GP, e.g. 2,3,4")
    f.add_argument("--no-coulomb", action="store_true", help="lgp: no Coulomb-friction GP")
    f.add_argument("--noise-tau", type=_NOISE, default=fo.noise_tau,
                   help="lgp: torque-noise variance [Nm^2]: auto (default; estimated per joint from the log) or a number")
    f.add_argument("--noise-ddq", type=_NOISE, default=fo.noise_ddq,
                   help="lgp: acceleration-noise variance [rad^2/s^4]: auto (default) or a number")
    f.add_argument("--method", choices=O.FitMethod.values(), default=fo.method.value,
                   help="lgp hyperparameters: marginal likelihood (default) or held-out torque least squares (the paper's)")
    f.add_argument("--guard", choices=O.Guard.values(), default=fo.guard.value,
                   help="lgp do-no-harm check on held-out time blocks: shrink the GP correction by the best scale in [0, 1] "
                        "(default), keep it or drop it (binary), or no check (off)")
    f.add_argument("--sparse", metavar="M|K,P,F,A",
                   help="lgp: then a sparse L-GP on ALL samples, with M inducing inputs per block or K,P,F,A "
                        "(kinetic, potential, friction, additive), e.g. 20 or 20,5,5,5")
    f.add_argument("--json", metavar="FILE.json", help="also write what the model is (as lgp info --json) to this file")
    _log_options(f)
    f.add_argument("--approximation", choices=O.Approximation.values(), default=fo.approximation.value,
                   help=f"sparse L-GP approximation (default {fo.approximation})")
    f.add_argument("--validate", action="append", default=[], metavar="LOG",
                   help="lgp: a log of other motion for the do-no-harm check and the new-motion estimate (repeatable); "
                        "then the hyperparameters use every training sample")
    f.add_argument("--mean", choices=O.MeanKind.values(), default=fo.mean.value,
                   help="lgp without --urdf: its parametric mean, auto (default; a lumped model fitted first: constant "
                        "inertia, trigonometric potential, friction) or none (zero)")
    f.add_argument("--noise-model", choices=O.NoiseModel.values(), default=fo.noise_model.value,
                   help="lgp: the torque noise, constant (default; white noise of --noise-tau) or state (that floor plus a "
                        "variance growing with each joint's speed, acceleration and prior torque, learned with the "
                        "hyperparameters: a predictive band that widens where the model is wrong)")
    f.add_argument("--presliding", choices=O.Presliding.values(), default=fo.presliding.value,
                   help="with --urdf: the pre-sliding friction term (friction that builds up over a small displacement "
                        "after each reversal, a state computed from the logged positions), auto (default; added where "
                        "held-out blocks say it helps) or off")
    f.add_argument("--torque-delay", default=str(fo.torque_delay), metavar="SECONDS|auto",
                   help="the delay of the logged torque behind the logged positions, in seconds (default 0: none), or auto "
                        "(with --urdf a held-out rule over lags up to 20 ms, confirmed by PC-LS with the friction terms, "
                        "used only where it helps; its verdict is in the fit report); every log the model is used on is "
                        "aligned by it")
    f.add_argument("--max-iter", type=_POS_INT, default=fo.max_iter, help=f"L-BFGS iterations (default {fo.max_iter})")
    f.add_argument("--overwrite", action="store_true", help="replace an existing model file")
    f.set_defaults(func=_fit)


def _add_model_commands(sub):
    """predict, evaluate and observe: a fitted model on a log."""
    raw = argparse.RawDescriptionHelpFormatter
    pr = sub.add_parser("predict", help="predict joint torques on a log", epilog=EPILOG_PREDICT, formatter_class=raw)
    _model_and_log(pr)
    pr.add_argument("--out", default="predict.csv", help="CSV to write (default predict.csv)")
    pr.set_defaults(func=_predict)

    ev = sub.add_parser("evaluate", help="RMS and SMSE of a model on a log", epilog=EPILOG_EVALUATE, formatter_class=raw)
    _model_and_log(ev)
    ev.add_argument("--json", help="also write the result to this JSON file")
    ev.add_argument("--plot", metavar="FILE.png", help="also draw measured vs predicted torque per joint (±2 sigma, RMS) to this PNG")
    ev.set_defaults(func=_evaluate)

    ob = sub.add_parser("observe", help="estimate external torques with a momentum observer", epilog=EPILOG_OBSERVE, formatter_class=raw)
    _model_and_log(ob, "model file from lgp fit (lgp, ls or pcls)")
    _observer_form(ob)
    _observer_gains(ob)
    ob.add_argument("--delta", type=_PROBABILITY, default=0.01, help="violation probability of the bound column (default 0.01)")
    ob.add_argument("--out", default="observe.csv", help="CSV to write (default observe.csv)")
    ob.add_argument("--json", help="also write the metrics to this JSON file")
    ob.add_argument("--runtime", choices=O.Runtime.values(), default=O.Runtime.JAX.value,
                    help="run the observer in JAX (default) or through its exported step (lgp export --format stablehlo, "
                         "or onnx: the graph in onnxruntime), to check the export on this log: the JSON says how far the two are apart")
    ob.add_argument("--plot", metavar="FILE.png", help="also draw r per joint with its error bound (and tau_ext when logged) to this PNG")
    ob.set_defaults(func=_observe)


def _add_payload(sub):
    raw = argparse.RawDescriptionHelpFormatter
    pl = sub.add_parser("payload", help="identify a payload's mass, centre of mass and inertia from a log", epilog=EPILOG_PAYLOAD,
                        formatter_class=raw)
    _model_and_log(pl, "model file of the bare arm (lgp, pcls or ls)")
    pl.add_argument("--urdf", required=True, help="the robot's URDF (kinematics and frames)")
    pl.add_argument("--frame", required=True, help="the frame the payload is fixed to, e.g. the flange")
    po = O.PayloadOptions()
    pl.add_argument("--observer", choices=O.PayloadObserver.values(), default=po.observer.value,
                    help="observer whose residual is fitted, or none: model torque minus measured torque (default mo)")
    _observer_gains(pl)
    pl.add_argument("--parameters", choices=tuple(v.replace("_", "-") for v in O.PayloadParameters.values()), default=po.parameters.value,
                    help="what to identify: auto (the inertia only when the motion excites it), all, mass-com")
    pl.add_argument("--unweighted", action="store_true", help="do not weight by the model's covariance")
    pl.add_argument("--transient-s", type=_NONNEG_FLOAT, default=po.transient_s,
                    help=f"seconds at the log's start left out of the fit (default {po.transient_s:g})")
    pl.add_argument("--max-condition", type=_POS_FLOAT, default=po.max_condition,
                    help=f"largest accepted condition number (default {po.max_condition:g})")
    pl.add_argument("--json", help="also write the estimate to this JSON file")
    pl.set_defaults(func=_payload)


def _rate_options(parser):
    """The rate threshold's options (lgp detect, and lgp export --detector)."""
    d = O.DetectorOptions()
    parser.add_argument("--false-alarm-rate", type=_POS_FLOAT, default=d.false_alarm_rate, metavar="R",
                        help=f"rate: false alarms per minute of contact-free motion the threshold is calibrated to (default {d.false_alarm_rate:g})")
    parser.add_argument("--window", type=_POS_FLOAT, default=d.window_s, metavar="S",
                        help="rate: window [s] of the calibration's maxima; alarms starting within it of the previous one are "
                             f"one alarm (default {d.window_s:g})")
    parser.add_argument("--rate-method", choices=O.RateMethod.values(), default=d.rate_method.value,
                        help="rate: split-conformal quantile of the window maxima (default) or a Gumbel fit to them (rates "
                             "beyond what the calibration data can measure, up to 10x)")


def _add_detect(sub):
    raw = argparse.RawDescriptionHelpFormatter
    de = sub.add_parser("detect", help="detect contacts and collisions from a momentum observer's residual", epilog=EPILOG_DETECT,
                        formatter_class=raw)
    _model_and_log(de, "model file from lgp fit (lgp, ls or pcls)")
    d = O.DetectorOptions()
    de.add_argument("--threshold", choices=O.ThresholdKind.values(),
                    help="rate (default: calibrated on contact-free motion to --false-alarm-rate), fixed (--levels, the default "
                         "when given, or --calibrate), adaptive (kappa sqrt(Sigma_tau + noise) + floor; uncalibrated is "
                         "deprecated) or bound (certified, Theorem 1 / Lemma 1)")
    _rate_options(de)
    de.add_argument("--recalibrate", action="store_true",
                    help="rate: follow slow drift online: every window of the log (except those far above the level: "
                         "contacts) replaces the oldest calibration window, and the level is recomputed")
    de.add_argument("--calibrate-first", type=_POS_FLOAT, metavar="S",
                    help="the log's first S seconds are contact-free motion to calibrate on; only the rest is scored")
    de.add_argument("--levels", type=_float_list, help="fixed thresholds per joint [Nm], e.g. 5,5,4,3,2,2,1")
    de.add_argument("--kappa", type=_POS_FLOAT, default=d.kappa, help=f"adaptive: standard deviations kappa (default {d.kappa:g})")
    de.add_argument("--floor", type=_NONNEG_FLOAT, default=d.floor,
                    help=f"adaptive / bound: added to every joint's threshold [Nm] (default {d.floor:g})")
    de.add_argument("--noise", type=_NONNEG_FLOAT, help="torque-noise variance [Nm^2] (default: the L-GP's noise_tau; needed for adaptive on ls/pcls)")
    de.add_argument("--delta", type=_PROBABILITY, default=d.delta, help=f"bound: violation probability (default {d.delta:g})")
    de.add_argument("--calibrate", metavar="FREE_LOG", help="a contact-free log to calibrate on (the rate threshold's level; "
                                                              "fixed levels or per-joint scales)")
    de.add_argument("--margin", type=_POS_FLOAT, default=d.margin,
                    help=f"calibration margin over the largest free-motion level (default {d.margin:g})")
    de.add_argument("--debounce", type=_POS_INT, default=d.debounce,
                    help=f"consecutive significant samples before a contact (default {d.debounce})")
    de.add_argument("--release", type=_POS_FLOAT, default=d.release,
                    help=f"a contact ends below release x threshold (hysteresis; default {d.release:g})")
    de.add_argument("--acceleration", choices=O.Acceleration.values(), default=d.observer.acceleration.value,
                    help="Sigma_tau (adaptive gain and threshold) at the log's ddq (default) or at the observer's own "
                         "estimate, which lags at a contact's onset (what an online detector without ddq has)")
    _observer_form(de)
    _observer_gains(de)
    de.add_argument("--grace", type=_NONNEG_FLOAT, default=0.5, help="scores: a detection up to this long after a contact's end counts [s] (default 0.5)")
    de.add_argument("--reference-level", type=_NONNEG_FLOAT, default=0.1,
                    help="scores from tau_ext columns: contact where |tau_ext| exceeds this [Nm] (default 0.1)")
    de.add_argument("--out", default="events.csv", help="events CSV to write (default events.csv)")
    de.add_argument("--json", help="also write the metrics to this JSON file")
    de.add_argument("--plot", metavar="FILE.png", help="also draw the residual against its threshold with the events shaded to this PNG")
    de.add_argument("--trace", metavar="FILE.csv",
                    help="also write the per-sample residual, threshold, ratio and contact flag: t, r1..rN, threshold1..N, "
                         "ratio, contact, link, valid, segment")
    de.set_defaults(func=_detect)


EPILOG_CONVERT = """examples:
  lgp convert run.mcap --topic /joint_states --out run.csv            # a ROS 2 bag (or its folder, a .db3, a ROS 1 .bag)
  lgp convert run.bag --urdf panda.urdf --out run.csv                   # joints in the URDF's order, fingers dropped
  lgp convert export.csv --joints shoulder_pan_joint,shoulder_lift_joint,elbow_joint,wrist_1_joint,wrist_2_joint,wrist_3_joint --out named.csv

writes the log's samples as recorded (header stamps as t, effort as tau) with columns named per joint
(q_<joint>, dq_<joint>, tau_<joint>) when the joints have names; .csv or .npz by the output's suffix.
"""


def _convert(args) -> int:
    from pathlib import Path

    from .data.logs import LogSource, read_log, write_log
    from .errors import OutputError

    if Path(args.out).suffix.lower() not in (".csv", ".npz"):
        raise OutputError(f"{args.out}: a log file ends in .csv or .npz, got {Path(args.out).suffix or 'no suffix'!r}")
    _out_path(args.out, args.overwrite)
    order = None
    if args.urdf:
        from .robots.pinocchio_robot import urdf_joint_names

        order = tuple(urdf_joint_names(args.urdf))
    src = LogSource(str(args.data), topic=args.topic, joints=None if args.joints is None else tuple(args.joints), joint_order=order)
    raw = read_log(src)
    write_log(args.out, raw["t"], raw["q"], raw["tau"], dq=raw.get("dq"), ddq=raw.get("ddq"), tau_ext=raw.get("tau_ext"),
              contact=raw.get("contact"), overwrite=args.overwrite, joint_names=raw.get("joint_names"))
    info = raw.get("source_info") or {}
    names = raw.get("joint_names")
    dropped = raw.get("dropped_joints") or []
    print(f"[lgp] {len(raw['t'])} samples, {raw['q'].shape[1]} joints"
          + (f" ({', '.join(names)})" if names else "") + f", {raw['t'][-1] - raw['t'][0]:.3f} s"
          + (f" from topic {info['topic']} ({info['time_source']} stamps)" if info else "")
          + (f"; dropped joint(s) not in the URDF: {', '.join(dropped)}" if dropped else "") + f"; wrote {args.out}", file=sys.stderr)
    return 0


def _info(args) -> int:
    from . import workflow as W

    if args.json:
        _out_path(args.json, args.overwrite, ".json")
    _, model, extra = W.load_model(args.model)
    res = _json_safe(W.model_info(model, extra, args.model))
    print(json.dumps(res, indent=2))
    if args.json:
        _write_json(args.json, res, args.overwrite)
    return 0


def _add_info(sub):
    i = sub.add_parser("info", help="what a model file holds: kind, joints, data, noise, checks, parameters")
    i.add_argument("model", help="model file from lgp fit")
    i.add_argument("--json", help="also write it to this JSON file")
    i.add_argument("--overwrite", action="store_true", help="replace an existing JSON file")
    i.set_defaults(func=_info)


def _add_convert(sub):
    c = sub.add_parser("convert", help="convert a ROS bag (or any log) to a CSV or NPZ log", epilog=EPILOG_CONVERT,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    c.add_argument("data", help="ROS bag (.bag, .db3, .mcap or a bag folder) or log (.csv, .npz)")
    c.add_argument("--out", required=True, help="log file to write (.csv or .npz)")
    c.add_argument("--urdf", help="order the joints as the URDF's movable joints (by name) and drop the others")
    c.add_argument("--topic", help="ROS bag: the sensor_msgs/JointState topic (default: the bag's only one)")
    c.add_argument("--joints", type=_name_list, metavar="NAME,NAME,...", help="names of numbered columns, in column order")
    c.add_argument("--overwrite", action="store_true", help="replace an existing output file")
    c.set_defaults(func=_convert)


EPILOG_EXPORT = """examples:
  lgp export pcls.npz --format urdf --urdf robot.urdf --out identified.urdf   # + identified.yaml (friction)
  lgp export arm.npz --format urdf --urdf robot.urdf --out identified.urdf    # an L-GP: its PC-LS prior
  lgp export arm.npz --format onnx --observer mo --gain static --out step.onnx  # one observer step for onnxruntime
  lgp observe arm.npz run.csv --runtime onnx --json check.json               # the exported step on your own log

--format urdf writes the URDF with every moving link's <inertial> replaced by the identified, physically
consistent mass, centre of mass and inertia (links fixed to it lose theirs: the identified body
includes them), which pinocchio and controllers load as any URDF, and the friction and torque
offset per joint in a YAML file beside it. --format onnx / stablehlo write one observer (or,
with --detector, contact-detector) step with its state passed in and out: the model is a
constant of the file; it cannot adapt or refit online.
"""


def _export(args) -> int:
    from pathlib import Path

    from . import workflow as W
    from .export import export_urdf, friction_yaml, identified_parameters
    from .records import check_output_path

    if args.format in ("stablehlo", "onnx"):
        return _export_step(args)
    if args.urdf is None:
        from .errors import OptionError

        raise OptionError("--format urdf needs the robot's URDF to write the parameters into: --urdf FILE")
    yaml = args.friction or str(Path(args.out).with_suffix(".yaml"))
    check_output_path(args.out, suffix=".urdf", overwrite=args.overwrite)
    check_output_path(yaml, suffix=".yaml", overwrite=args.overwrite)
    _, model, extra = W.load_model(args.model)
    params = identified_parameters(model, extra)
    res = export_urdf(params, args.urdf, args.out, overwrite=args.overwrite)
    friction_yaml(params, [lk["joint"] for lk in res["links"]], yaml, overwrite=args.overwrite)
    total = sum(lk["mass_kg"] for lk in res["links"])
    print(f"[lgp] wrote {args.out} ({len(res['links'])} links, {total:.4g} kg in all; {params['method']}) and {yaml}", file=sys.stderr)
    return 0


def _export_step(args) -> int:
    from . import workflow as W
    from .exported import export_detector_step, export_observer_step
    from .exported_onnx import export_detector_onnx, export_observer_onnx
    from .records import check_output_path

    onnx = args.format == "onnx"
    check_output_path(args.out, suffix=f".{args.format}", overwrite=args.overwrite)
    export_detector_step = export_detector_onnx if onnx else export_detector_step
    export_observer_step = export_observer_onnx if onnx else export_observer_step
    what = "float64 ONNX (one graph; its inputs and outputs are documented in the file)" if onnx else \
        "float64 StableHLO (init and step; manifest.json lists the inputs and outputs)"
    kind, model, extra = W.load_model(args.model)
    if args.detector:
        import dataclasses

        cal = W.load_log_for_model(extra, args.calibrate, model.n_dof, filter_inputs=False) if args.calibrate else None
        opts = O.DetectorOptions(levels=args.levels, false_alarm_rate=args.false_alarm_rate, window_s=args.window,
                                 rate_method=args.rate_method, debounce=args.debounce, release=args.release,
                                 observer=dataclasses.replace(_observer_options(args), acceleration=O.Acceleration.ESTIMATE))
        det = W.create_detector(model, opts, calibration=cal, sample_time=cal.sample_time if cal is not None else 1e-3)
        man = export_detector_step(det, args.out, overwrite=args.overwrite, description={
            "model_file": str(args.model), "model": kind, "joint_names": extra.get("joint_names"), "calibration_log": args.calibrate})
        print(f"[lgp] wrote {args.out}: the contact detector's step ({man['detector']['threshold']['kind']} threshold) of the "
              f"{kind} model, {man['n_dof']} joints, {what}", file=sys.stderr)
        return 0
    obs = W.create_observer(model, _observer_options(args))
    man = export_observer_step(obs, args.out, overwrite=args.overwrite, description={
        "model_file": str(args.model), "model": kind, "joint_names": extra.get("joint_names"), "observer": args.observer,
        "gain": args.gain, "gains": {"K": args.k_static, "K1": args.k1, "K2": args.k2, "K3": args.k3, "K_D": args.kd}})
    print(f"[lgp] wrote {args.out}: the {args.observer} step ({args.gain} gain) of the {kind} model, {man['n_dof']} joints, "
          f"{what}", file=sys.stderr)
    return 0


def _add_export(sub):
    e = sub.add_parser("export", help="write a model's identified parameters out (a URDF with the identified inertials)",
                       epilog=EPILOG_EXPORT, formatter_class=argparse.RawDescriptionHelpFormatter)
    e.add_argument("model", help="model file from lgp fit (pcls, or lgp with a URDF prior)")
    e.add_argument("--format", required=True, choices=O.ExportFormat.values(),
                   help="what to write: urdf (the inertials; friction in a YAML beside it), stablehlo (one observer step, "
                        "jax.export, for a loop outside Python) or onnx (one observer step as an ONNX graph, for onnxruntime)")
    e.add_argument("--urdf", help="the URDF the model was fitted with (its kinematics and names are kept)")
    e.add_argument("--out", required=True, help="the file to write (.urdf, .stablehlo or .onnx)")
    e.add_argument("--friction", metavar="FILE.yaml", help="the friction YAML (default: --out with .yaml)")
    _observer_form(e, "stablehlo, onnx: the observer form")
    _observer_gains(e)
    e.add_argument("--detector", action="store_true",
                   help="stablehlo, onnx: export the contact detector's step (observer, threshold, decision): it also returns the "
                        "alarm flag; its threshold is calibrated now, on --calibrate FREE_LOG, or fixed by --levels")
    e.add_argument("--calibrate", metavar="FREE_LOG", help="--detector: contact-free log the rate threshold is calibrated on")
    e.add_argument("--levels", type=_float_list, help="--detector: fixed thresholds per joint [Nm] instead")
    _rate_options(e)
    e.add_argument("--debounce", type=_POS_INT, default=1, help="--detector: consecutive significant samples (default 1)")
    e.add_argument("--release", type=_POS_FLOAT, default=1.0, help="--detector: release fraction of the threshold (default 1)")
    e.add_argument("--overwrite", action="store_true", help="replace existing output files")
    e.set_defaults(func=_export)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="lgp",
        description="Physically consistent Lagrangian-GP robot models and momentum observers.",
    )
    p.add_argument("--debug", action="store_true", help="show the full traceback of an error")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for add in (_add_reproduce, _add_demo, _add_fit, _add_model_commands, _add_payload, _add_detect, _add_convert, _add_export, _add_info):
        add(sub)
    return p


def main(argv=None) -> int:
    """Run the ``lgp`` command line; returns the exit status. Any error becomes one line on
    stderr and exit status 1 (``--debug`` shows the traceback instead)."""
    import warnings

    args = build_parser().parse_args(argv)
    from ._config import configure

    configure()  # float64 and the compilation cache, for every command

    def one_line(message, category, *_args, **_kw):
        print(f"lgp {args.command}: warning: {' '.join(str(message).split())}", file=sys.stderr)

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("default")
            warnings.showwarning = one_line
            return args.func(args)
    except Exception as exc:  # noqa: BLE001 - the CLI's one boundary: every error becomes one line
        if args.debug:
            raise
        msg = " ".join(str(exc).split()) or type(exc).__name__  # one line
        if isinstance(exc, OSError) and exc.filename and str(exc.filename) not in msg:
            msg = f"{exc.filename}: {msg}"
        print(f"lgp {args.command}: error: {msg}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
