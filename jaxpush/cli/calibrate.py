"""``jaxpush calibrate LOGS... --out params.json``: learn the noise models and c from labelled
logs (MIT ``.h5``/``.json`` recordings or the project's ``.mcap`` logs), print a before/after
table on the training and held-out files, and draw the residual figure."""

from __future__ import annotations

import math
import time
from pathlib import Path

from jaxpush.cli._common import check_input_file, check_outputs, int_at_least, replacing

SUFFIXES = (".h5", ".json", ".mcap")


def add_commands(sub) -> None:
    """Add ``calibrate`` to the ``argparse`` sub-parsers ``sub``."""
    from jaxpush.calibration.calibrate import MLE_COSTS
    from jaxpush.calibration.end_to_end import MAX_STEPS

    calibrate = sub.add_parser("calibrate", help="learn the noise models and c from logs with ground truth")
    calibrate.add_argument("logs", nargs="+", help="labelled logs: MIT .h5/.json recordings or .mcap logs")
    calibrate.add_argument("--method", choices=("mle", "e2e"), default="mle",
                           help="mle: maximum likelihood of the residuals at the truth (default); e2e: then "
                                "refined end to end, the batch smoother's error against the truth minimised")
    calibrate.add_argument("--steps", type=int_at_least(1), default=MAX_STEPS,
                           help="e2e: the most BFGS steps (default: %(default)s)")
    calibrate.add_argument("--contact", choices=("paper", "friction"), default=None,
                           help="the contact form fitted and estimated with (default: the paper's; with --method "
                                "e2e and no --motion, the ablation's held-out winner, see docs/findings.md)")
    calibrate.add_argument("--motion", choices=("ellipsoid", "quartic", "residual"), default=None,
                           help="the motion model: the ellipsoid (default; with --method e2e and no --contact, the "
                                "ablation's held-out winner), or a learnt convex quartic or residual MLP model, "
                                "trained on the one-step objective and, with --method e2e, through the smoother "
                                "(residual: needs optax, pip install jaxpush[learn])")
    calibrate.add_argument("--out", required=True, help="the parameter file to write (JSON)")
    calibrate.add_argument("--costs", default=",".join(MLE_COSTS),
                           help="the costs to fit, comma-separated; the others keep the defaults "
                                "(default: %(default)s)")
    calibrate.add_argument("--hold-out", type=int_at_least(0), default=2, metavar="K",
                           help="every K-th file (the 2nd, 2K-th, ...) is held out for testing; 0: fit on all "
                                "(default: %(default)s)")
    calibrate.add_argument("--vision-seed", type=int_at_least(0), default=0,
                           help="seed of the tag synthesised for MIT files (file i uses seed + i)")
    calibrate.add_argument("--camera-seed", type=int_at_least(0), default=0,
                           help="the synthetic camera of MIT files (one for all of them: the camera is learnt)")
    calibrate.add_argument("--window", type=int_at_least(1), default=200, help="window size of the table's "
                                                                               "estimator (default: %(default)s)")
    calibrate.add_argument("--figure", default=None, help="the residual figure (default: OUT with .png)")
    calibrate.set_defaults(check=check, func=_calibrate)


def check(parser, args) -> None:
    """Usage errors before any work: missing or unknown log files, too few files to hold
    some out, an output that cannot be written."""
    for name in args.logs:
        check_input_file(parser, name)
        if Path(name).suffix.lower() not in SUFFIXES:
            parser.error(f"{name}: not a log jaxpush reads (expected {', '.join(SUFFIXES)})")
    from jaxpush.calibration.calibrate import MLE_COSTS

    args.cost_list = tuple(c.strip() for c in args.costs.split(",") if c.strip())
    unknown = [c for c in args.cost_list if c not in MLE_COSTS]
    if unknown or not args.cost_list:
        parser.error(f"--costs: choose from {', '.join(MLE_COSTS)}; got {args.costs!r}")
    if args.hold_out == 1:
        parser.error("--hold-out 1 would hold out every file; use 0 to fit on all, or K >= 2")
    if args.hold_out and len(args.logs) < args.hold_out:
        parser.error(f"--hold-out {args.hold_out}: needs at least {args.hold_out} files to hold one out; "
                     f"got {len(args.logs)} (use --hold-out 0 to fit on all)")
    out = Path(args.out)
    if out.is_dir() or (not out.parent.exists() and str(out.parent) not in ("", ".")):
        parser.error(f"--out {args.out}: not a file in an existing folder")
    if len({Path(name).resolve() for name in args.logs}) < len(args.logs):
        parser.error("a log is given twice; give each log once (held-out files must differ from training ones)")
    check_outputs(parser, {"--out": args.out, "--figure": _figure(args)},
                  {f"log {i + 1}": name for i, name in enumerate(args.logs)})


def _figure(args) -> Path:
    """The residual figure: ``--figure``, or ``--out`` with ``.png``."""
    return Path(args.figure) if args.figure else Path(args.out).with_suffix(".png")


def split(paths, every: int):
    """``(train, held_out)``: with ``every`` = K ≥ 2, the files at positions K−1, 2K−1, ...
    are held out; 0 holds none out."""
    if not every:
        return list(paths), []
    held = set(range(every - 1, len(paths), every))
    return [p for i, p in enumerate(paths) if i not in held], [p for i, p in enumerate(paths) if i in held]


def read_log(path, vision_seed: int, camera_seed: int = 0):
    """A :class:`jaxpush.Run` from an MIT recording (its tag synthesised with these seeds) or
    an MCAP log."""
    from jaxpush import io

    path = Path(path)
    if path.suffix.lower() == ".mcap":
        from jaxpush.io import mcap

        return mcap.read(path)
    return io.read_mitpush(path, vision_seed=vision_seed, camera_seed=camera_seed)


def _calibrate(args) -> int:
    from tqdm import tqdm

    from jaxpush import calibration, plots
    from jaxpush.calibration.scoring import window_errors

    train_paths, test_paths = split(args.logs, args.hold_out)
    runs = {}
    for i, path in enumerate(tqdm(args.logs, desc="reading", unit="log", leave=False, disable=None)):
        runs[path] = read_log(path, args.vision_seed + i, args.camera_seed)
        if runs[path].truth is None:
            raise ValueError(f"{path}: has no ground truth; calibration needs labelled logs")
    train, test = [runs[p] for p in train_paths], [runs[p] for p in test_paths]
    base = calibration.calibrate.default_base(train)
    shapes = sorted({r.shape.name for r in train})
    print(f"fitting on {len(train)} log(s) ({', '.join(shapes)}), {sum(len(r) for r in train)} ticks; "
          f"{len(test)} held out")
    start = time.perf_counter()
    contact, motion = calibration.calibrate.chosen_models(args.method, args.contact, args.motion)
    fitted = calibration.fit(train, method="mle", costs=args.cost_list, contact=contact)
    print(f"mle fit in {time.perf_counter() - start:.1f} s")
    _print_fit(fitted)
    model = calibration.calibrate.start_model(motion)  # None: the ellipsoid
    if model is not None:
        start = time.perf_counter()
        fitted = calibration.calibrate.with_motion_model(fitted, model, train, test)
        _print_motion_model(fitted.report["motion_model"], time.perf_counter() - start)
    sets = {"default": calibration.calibrate.base_params(base), "mle": fitted.params}
    history = None
    if args.method == "e2e":
        start = time.perf_counter()
        print(f"\nend-to-end refinement (batch smoother, at most {args.steps} BFGS steps):")
        fitted = calibration.calibrate.refined(fitted, train, held_out=test, max_steps=args.steps,
                                               callback=_print_step)
        entry = fitted.report["e2e"]
        print(f"e2e refinement in {time.perf_counter() - start:.1f} s ({entry['steps']} steps, "
              f"{'converged' if entry['converged'] else 'step limit reached'})")
        _print_refinement(fitted)
        sets["e2e"] = fitted.params
        history = entry["history"]
    fitted = _scored(fitted, test, base, args.window)
    with replacing(args.out) as written:
        fitted.save(written)
    path = Path(args.out)
    print(f"parameters written to {path}")

    label = f"window {args.window}"
    print(f"\n{'files':<10} {'estimator':<24} {'trans. RMSE (mm)':>17} {'rot. RMSE (deg)':>16}")
    for name, group in (("training", train), ("held out", test)):
        if not group:
            continue
        errors = window_errors(group, sets, size=args.window, batch=args.method == "e2e")
        rows = {"tag": errors["tag"], **{f"{label}, {s}": errors[s] for s in sets}}
        if args.method == "e2e":
            rows.update({f"batch, {s}": errors[f"{s}, batch"] for s in sets})
        for row, e in rows.items():
            print(f"{name:<10} {row:<24} {e[:, 0].mean():>9.2f} ± {e[:, 0].std():<5.2f} "
                  f"{e[:, 1].mean():>8.2f} ± {e[:, 1].std():<5.2f}")
    figure = _figure(args)
    statistics = calibration.residual_statistics(train, fitted.params)
    with replacing(figure) as written:
        plots.plot_residuals(written, statistics, title=f"whitened residuals at the truth, {len(train)} training "
                                                        f"logs ({args.method} fit)", history=history)
    print(f"\nfigure (residuals{', loss curve' if history else ''}): {figure}")
    _print_held_out(fitted.report["held_out"], args.method, args.window)
    return 0


def _print_motion_model(entry: dict, seconds: float) -> None:
    """The one-step fit of the motion model: its direction loss and rotation error before and after."""
    print(f"\n{entry['type']} motion model, one-step fit in {seconds:.1f} s ({entry['one_step_steps']} Adam steps):")
    for split in ("train", "held_out"):
        if split in entry["start"]:
            before, after = entry["start"][split], entry["one_step"][split]
            print(f"  {split.replace('_', ' '):<9} direction loss (mean sin²) {before['direction_loss']:.4f} → "
                  f"{after['direction_loss']:.4f}; rotation-prediction error {before['rotation_error_deg']:.1f}° → "
                  f"{after['rotation_error_deg']:.1f}°")


def _scored(fitted, test, base, window: int):
    """``fitted`` with its held-out comparison against ``base`` in the report (the fit's
    warning silenced: :func:`_print_held_out` prints it)."""
    import warnings

    from jaxpush.calibration.calibrate import with_held_out

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return with_held_out(fitted, test, base, window=window)


def _print_held_out(score, method: str, window: int) -> None:
    """The held-out comparison of the fitted set against the defaults, and a WORSE line."""
    from jaxpush.calibration.calibrate import worse_message

    if score is None:
        print("\nno held-out files: the fit is not compared with the defaults (use --hold-out K)")
        return
    print(f"\nheld out ({score['logs']} log(s)), window {window}, mean RMSE:")
    for name, label in (("fitted", method), ("base", "default")):
        entry = score[name]["window"]
        print(f"  {label:<8} translation {entry['translation_mm']:.2f} mm, rotation {entry['rotation_deg']:.2f}°")
    if score["worse"]:
        print(f"warning: the {method} fit is WORSE than the base in {' and '.join(score['worse'])} on the "
              f"held-out logs ({worse_message(score)}); the defaults may track better")
    else:
        print(f"the {method} fit is no worse than the base in translation and rotation on the held-out logs")


def _print_step(entry) -> None:
    held = "" if entry["held_out"] is None else f", held out {entry['held_out']:.3g}"
    print(f"  step {entry['step']:>3}: loss {entry['loss_mm_deg']:.4g} mm² + deg² per tick{held}"
          + (f" ({entry['not_converged']} log(s) without a gradient)" if entry["not_converged"] else ""), flush=True)


def _print_refinement(fitted) -> None:
    entry = fitted.report["e2e"]
    for cost, sigmas in entry["sigmas"].items():
        factors = "  ".join(f"{1 / m:.3g}" for m in entry["axis_multipliers"][cost])
        print(f"  {cost:<11} σ {'  '.join(f'{s:.3g}' for s in sigmas):>36}   (× {factors} of the mle σ)")
    camera = entry["camera_change"]
    print(f"  c × {entry['pressure_factor']:.3f}; camera correction moved by x {camera[0] * 1e3:+.2f} mm, "
          f"y {camera[1] * 1e3:+.2f} mm, θ {math.degrees(camera[2]):+.3f}°")


def _print_fit(fitted) -> None:
    from jaxpush.calibration.calibrate import MLE_COSTS

    print(f"{'cost':<11} {'residuals':>9} {'σ (fitted)':>36} {'ℓ before → after (nats)':>26}")
    for cost, entry in fitted.report.items():
        if cost not in MLE_COSTS:
            continue
        sigmas = "  ".join(f"{s:.3g}" for s in entry["sigmas"])
        print(f"{cost:<11} {entry['count']:>9} {sigmas:>36} {entry['nll_before']:>12.2f} → {entry['nll_after']:.2f}"
              + ("" if entry["converged"] else "  (not converged)"))
    constants = ", ".join(f"{k} {v * 1e3:.2f} mm" for k, v in fitted.pressure_constants.items())
    print(f"pressure constant c: {constants}; shared multiplier of the polygon's c: {fitted.pressure_multiplier:.3f}")
    camera = fitted.base.camera_correction
    print(f"camera correction: x {camera[0] * 1e3:+.2f} mm, y {camera[1] * 1e3:+.2f} mm, "
          f"θ {math.degrees(float(camera[2])):+.3f}°")
    bound = fitted.report.get("motion", {}).get("pressure_constant_at_bound")
    if bound:
        print(f"warning: c of {', '.join(bound)} is at the end of its search range: these logs do not determine "
              f"it (too little rotation or too few pushes); use more logs or set it in the parameter file")
