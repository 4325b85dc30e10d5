"""``jaxpush simulate``, ``jaxpush convert`` and ``jaxpush estimate``: write a simulated log,
convert an MIT dataset file, and estimate the poses in a log (MCAP, ``docs/log-format.md``)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from jaxpush.cli._common import (add_camera_offset, add_shape, add_surface, check_input_file, check_output_file,
                                 check_outputs, describe_offset, int_at_least, load_params, params_for, replacing,
                                 with_camera_offset)

ESTIMATORS = ("window", "batch", "ekf")
FIGURE_SUFFIXES = (".png", ".pdf", ".svg", ".jpg")  # what the errors figure may be written as


def add_commands(sub) -> None:
    """Add the three commands to the ``argparse`` sub-parsers ``sub``."""
    simulate = sub.add_parser("simulate", help="write a simulated pushing log with ground truth (MCAP)")
    add_shape(simulate, default="rect1")
    add_surface(simulate)
    simulate.add_argument("--seed", type=int_at_least(0), default=0, help="seed, >= 0 (default: %(default)s)")
    simulate.add_argument("--pushes", type=int_at_least(0), default=0,
                          help="random pushes instead of the standard procedure (0: the paper's 50 s procedure)")
    simulate.add_argument("--camera-seed", type=int_at_least(0), default=0,
                          help="the camera's extrinsic error, shared by the logs of one camera (default: %(default)s)")
    simulate.add_argument("-o", "--output", required=True, help="the .mcap file to write")
    simulate.set_defaults(check=_check_output, func=_simulate)

    convert = sub.add_parser("convert", help="convert an MIT pushing dataset file (.h5 or .json) to MCAP")
    convert.add_argument("file", help="the dataset file")
    convert.add_argument("-o", "--output", required=True, help="the .mcap file to write")
    convert.add_argument("--vision-seed", type=int_at_least(0), default=0, help="seed of the synthesised tag")
    convert.add_argument("--camera-seed", type=int_at_least(0), default=0,
                         help="the synthetic camera's extrinsic error, shared by the files of one session")
    convert.add_argument("--on-fault", choices=("raise", "mask"), default="raise",
                         help="faulty streams: refuse (default) or mask them")
    convert.add_argument("--tags", choices=("arrival", "capture"), default="arrival",
                         help="where the tag frames go on the ticks (default: %(default)s)")
    convert.set_defaults(check=_check_input_and_output, func=_convert)

    estimate = sub.add_parser("estimate", help="estimate the poses in an MCAP log; copy it with the estimates added")
    estimate.add_argument("file", help="the .mcap log")
    estimate.add_argument("-o", "--output", required=True, help="the .mcap file to write (the input plus estimates)")
    estimate.add_argument("--estimator", choices=ESTIMATORS, default="window")
    estimate.add_argument("--window", type=int_at_least(1), default=200, help="window size N (default: %(default)s)")
    estimate.add_argument("--iterations", type=int_at_least(1), default=2, help="LM iterations per tick")
    estimate.add_argument("--params", default=None, help="parameters saved by Params.save or jaxpush calibrate "
                                                         "(default: Params.default for the log's shape)")
    estimate.add_argument("--figure", default=None, help="the errors figure (default: OUTPUT with .png; written "
                                                         "when the log has ground truth)")
    add_camera_offset(estimate)
    estimate.set_defaults(check=_check_estimate, func=_estimate)


def _check_output(parser, args) -> None:
    """One-line usage errors (``parser.error``) before any work: an output file that cannot be written."""
    check_output_file(parser, args.output)


def _check_input_and_output(parser, args) -> None:
    """A missing input file, an output that would overwrite it (by identity: a hard link too)
    or cannot be written."""
    check_input_file(parser, args.file)
    check_outputs(parser, {"-o": args.output}, {"input": args.file})
    check_output_file(parser, args.output)


def _figure_path(args) -> Path:
    """``estimate``'s errors figure: ``--figure``, or the output with ``.png``."""
    return Path(args.figure) if args.figure else Path(args.output).with_suffix(".png")


def _check_estimate(parser, args) -> None:
    """As :func:`_check_input_and_output`, for the figure too, and an unreadable ``--params`` file."""
    check_input_file(parser, args.file)
    if _figure_path(args).suffix.lower() not in FIGURE_SUFFIXES:
        parser.error(f"--figure {args.figure}: give an image file ({', '.join(FIGURE_SUFFIXES)})")
    inputs = {"input": args.file, "--params": args.params}
    check_outputs(parser, {"-o": args.output, "--figure": _figure_path(args)}, inputs)
    check_output_file(parser, args.output)
    args.loaded_params = load_params(parser, args.params)
    offset_in_file = args.loaded_params is not None and args.loaded_params.params.camera_offset_prior is not None
    if args.estimator == "ekf" and (args.camera_offset is not None or offset_in_file):
        parser.error("--estimator ekf: the EKF does not learn the camera offset (--camera-offset, or a parameter "
                     "file's camera_offset_prior); use the window or the batch smoother")


def _phases(names):
    """A progress bar over the named phases of a command (the long ones: simulating, estimating),
    on a terminal only (so that an error stays one line when stderr is a file or a pipe)."""
    from tqdm import tqdm

    return tqdm(names, desc="jaxpush", bar_format="{desc}: {n_fmt}/{total_fmt} {bar} [{elapsed}]", leave=False,
                disable=None)


def _summary(run) -> str:
    m = run.measurements
    return (f"{len(run)} ticks ({run.t[-1]:.1f} s), {m.num_fingers} finger(s), tag on "
            f"{np.mean(np.asarray(m.vision_valid)):.0%} of ticks" + ("" if run.truth is None else ", with ground truth"))


def _simulate(args) -> int:
    import jaxpush
    from jaxpush.io import mcap

    print(f"simulating {'the standard procedure' if not args.pushes else f'{args.pushes} random pushes'} on "
          f"{args.shape}/{args.surface} (seed {args.seed})...", flush=True)
    bar = _phases(["simulate", "write"])
    for phase in bar:
        bar.set_description(phase)
        if phase == "simulate" and args.pushes:
            run = jaxpush.sim.random_pushes(args.shape, args.surface, seed=args.seed, num_pushes=args.pushes,
                                            camera_seed=args.camera_seed)
        elif phase == "simulate":
            run = jaxpush.sim.standard_procedure(args.shape, args.surface, seed=args.seed,
                                                 camera_seed=args.camera_seed)
        else:
            with replacing(args.output) as written:
                mcap.write(written, run)
            path = Path(args.output)
    print(f"{_summary(run)}; written to {path} ({path.stat().st_size / 1e6:.2f} MB)")
    return 0


def _convert(args) -> int:
    import jaxpush
    from jaxpush.io import mcap

    run = jaxpush.io.read_mitpush(args.file, vision_seed=args.vision_seed, on_fault=args.on_fault, tags=args.tags,
                                  camera_seed=args.camera_seed)
    with replacing(args.output) as written:
        mcap.write(written, run)
    path = Path(args.output)
    print(f"{run.name}: {_summary(run)}; written to {path} ({path.stat().st_size / 1e6:.2f} MB)")
    return 0


def _run_estimator(args, run, params):
    """``(poses (T, 3), covariances (T, 3, 3), fresh (T,) or None)`` of the chosen estimator."""
    import jaxpush

    options = {"size": args.window, "iterations": args.iterations} if args.estimator == "window" else {}
    solution = jaxpush.estimate(run.measurements, run.shape, params, args.estimator, covariance=True, **options)
    if args.estimator == "batch":
        print(f"batch smoother: {solution.status} after {int(solution.iterations)} LM iterations")
    if solution.camera_offset is not None:
        when = ", at the end of the log" if args.estimator == "window" else ""
        print(f"camera offset learnt ({args.estimator}{when}): "
              f"{describe_offset(solution.camera_offset, solution.camera_offset_covariance)}; "
              "save it as Params.camera_correction")
    fresh = None if solution.health is None else np.asarray(solution.health.fresh)
    return np.asarray(solution.poses), np.asarray(solution.covariances), fresh


def _estimate(args) -> int:
    import jaxpush
    from jaxpush import metrics, plots
    from jaxpush.io import mcap

    bar = _phases(["read", "estimate", "write"])
    for phase in bar:
        bar.set_description(phase)
        if phase == "read":
            run = mcap.read(args.file)
            params, meas = with_camera_offset(params_for(run, args.loaded_params), args.camera_offset), run.measurements
            bar.write(f"{args.file}: {_summary(run)}")
            if args.params:
                bar.write(f"parameters from {args.params}")
        elif phase == "estimate":
            start = time.perf_counter()
            poses, covariances, fresh = _run_estimator(args, run, params)
            bar.write(f"{args.estimator}: {len(run)} ticks in {time.perf_counter() - start:.1f} s (compile included)")
        else:
            estimates = mcap.Estimates(poses, covariances, fresh, name=args.estimator)
            with replacing(args.output) as written:
                mcap.add_estimates(args.file, written, run, estimates)
            path = Path(args.output)
    print(f"written to {path}")
    if run.truth is not None:
        vision = jaxpush.estimate(meas, run.shape, params, "vision").poses
        rows = {"vision only": np.asarray(vision), args.estimator: poses}
        print(f"{'estimator':<14} {'trans. RMSE (mm)':>18} {'rot. RMSE (deg)':>16}")
        for name, p in rows.items():
            err = metrics.rmse(p, run.truth)
            print(f"{name:<14} {err.trans_rmse_mm:>10.2f} ± {err.trans_std_mm:<5.2f} {err.rot_rmse_deg:>8.2f} ± "
                  f"{err.rot_std_deg:<5.2f}")
        figure = _figure_path(args)
        with replacing(figure) as written:
            plots.plot_errors(written, np.asarray(run.t), run.truth, rows, vision_valid=meas.vision_valid,
                              title=f"{run.name or Path(args.file).name}: {args.estimator}")
        print(f"errors figure: {figure}")
    return 0
