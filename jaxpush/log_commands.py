"""The command line's log commands: ``jaxpush simulate``, ``jaxpush convert`` and
``jaxpush estimate`` (MCAP logs, ``docs/log-format.md``). :mod:`jaxpush.cli` parses the
arguments and calls :func:`add_commands` and :func:`run`."""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

ESTIMATORS = ("window", "batch", "ekf")


def add_commands(sub, int_at_least) -> None:
    """Add the three commands to the ``argparse`` sub-parsers ``sub``."""
    from jaxpush import shapes
    from jaxpush.sim import SURFACES

    simulate = sub.add_parser("simulate", help="write a simulated pushing log with ground truth (MCAP)")
    simulate.add_argument("--shape", default="rect1", help=f"built-in shape: {', '.join(shapes.names())} "
                                                          "(default: %(default)s)")
    simulate.add_argument("--surface", default="plywood", help=f"table surface: {', '.join(sorted(SURFACES))} "
                                                              "(default: %(default)s)")
    simulate.add_argument("--seed", type=int_at_least(0), default=0, help="seed, >= 0 (default: %(default)s)")
    simulate.add_argument("--pushes", type=int_at_least(0), default=0,
                          help="random pushes instead of the standard procedure (0: the paper's 50 s procedure)")
    simulate.add_argument("--camera-seed", type=int_at_least(0), default=0,
                          help="the camera's extrinsic error, shared by the logs of one camera (default: %(default)s)")
    simulate.add_argument("-o", "--output", required=True, help="the .mcap file to write")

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


class ParameterFile(NamedTuple):
    """A ``--params`` file, read and checked: its ``path``, parsed ``content`` and ``params``
    (without a shape: its own ``pressure_constant``)."""

    path: str
    content: dict
    params: object

    @property
    def motion_form(self) -> str:
        return self.params.motion_form

    def for_shape(self, shape):
        """The parameters for ``shape``: a calibration's file holds c per shape."""
        from jaxpush import params_file

        return params_file.from_dict(self.content, self.path, shape)


def load_params(parser, path) -> ParameterFile | None:
    """The parameter file ``path`` (``--params``), or None for None; ``parser.error`` (one
    line) when the file is missing or not a parameter file."""
    from jaxpush import params_file

    if path is None:
        return None
    try:
        content = params_file.read(path)
        return ParameterFile(str(path), content, params_file.from_dict(content, str(path)))
    except (OSError, ValueError) as error:
        parser.error(f"--params: {' '.join(str(error).split())}")


def params_for(run, loaded: ParameterFile | None, **defaults):
    """The parameters of ``loaded`` for the run's shape, or without a file
    ``run.default_params(**defaults)``."""
    return run.default_params(**defaults) if loaded is None else loaded.for_shape(run.shape)


def check(parser, args) -> None:
    """One-line usage errors (``parser.error``) before any work: unknown names, missing input
    files, unreadable parameter files, output files that cannot be written."""
    from jaxpush import shapes
    from jaxpush.sim import SURFACES

    if args.command == "simulate":
        if args.shape not in shapes.names():
            parser.error(f"--shape: unknown shape {args.shape!r}; choose from: {', '.join(shapes.names())}")
        if args.surface not in SURFACES:
            parser.error(f"--surface: unknown surface {args.surface!r}; choose from: {', '.join(sorted(SURFACES))}")
    else:
        source = Path(args.file)
        if not source.is_file():
            parser.error(f"{args.file}: no such file")
        if Path(args.output).resolve() == source.resolve():
            parser.error(f"-o {args.output}: the output would overwrite the input")
        if args.command == "estimate":
            args.loaded_params = load_params(parser, args.params)
    output = Path(args.output)
    if output.is_dir():
        parser.error(f"-o {args.output}: is a folder; give a file name")
    if not output.parent.exists() and str(output.parent) not in ("", "."):
        parser.error(f"-o {args.output}: the folder {str(output.parent)!r} does not exist")
    try:
        existed = output.exists()
        with open(output, "ab"):
            pass
        if not existed:
            output.unlink()
    except OSError as error:
        parser.error(f"-o {args.output}: cannot write the file ({error.strerror or error})")


def run(args) -> int:
    """Run the parsed command; data errors (a faulty or unreadable file) print one line and return 2."""
    commands = {"simulate": _simulate, "convert": _convert, "estimate": _estimate}
    return with_one_line_errors(commands[args.command], args)


def with_one_line_errors(command, args) -> int:
    """``command(args)``; a data error (``ValueError``, ``OSError``, ``SensorFault``: a faulty
    or unreadable file) prints one line, ``jaxpush: error: ...``, to stderr and returns 2."""
    import jaxpush

    try:
        return command(args)
    except (ValueError, OSError, jaxpush.SensorFault) as error:
        print(f"jaxpush: error: {' '.join(str(error).split())}", file=sys.stderr)
        return 2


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
            path = mcap.write(args.output, run)
    print(f"{_summary(run)}; written to {path} ({path.stat().st_size / 1e6:.2f} MB)")
    return 0


def _convert(args) -> int:
    import jaxpush
    from jaxpush.io import mcap

    run = jaxpush.io.read_mitpush(args.file, vision_seed=args.vision_seed, on_fault=args.on_fault, tags=args.tags,
                                  camera_seed=args.camera_seed)
    path = mcap.write(args.output, run)
    print(f"{run.name}: {_summary(run)}; written to {path} ({path.stat().st_size / 1e6:.2f} MB)")
    return 0


def _run_estimator(args, run, params):
    """``(poses (T, 3), covariances (T, 3, 3), fresh (T,) or None)`` of the chosen estimator."""
    import jaxpush
    from jaxpush.solvers.batch import smooth_with_covariance
    from jaxpush.solvers.ekf import ekf_with_covariance

    meas = run.measurements
    if args.estimator == "window":
        est = jaxpush.WindowEstimator(run.shape, params, size=args.window, iterations=args.iterations)
        poses, health, covariances = est.run_with_covariance(meas)
        return np.asarray(poses), np.asarray(covariances), np.asarray(health.fresh)
    if args.estimator == "batch":
        result, covariances = smooth_with_covariance(meas, run.shape, params)
        print(f"batch smoother: {result.status} after {int(result.iterations)} LM iterations")
        return np.asarray(result.poses), np.asarray(covariances), None
    poses, covariances = ekf_with_covariance(meas, run.shape, params)
    return np.asarray(poses), np.asarray(covariances), None


def _estimate(args) -> int:
    import jaxpush
    from jaxpush import metrics, plots
    from jaxpush.io import mcap

    bar = _phases(["read", "estimate", "write"])
    for phase in bar:
        bar.set_description(phase)
        if phase == "read":
            run = mcap.read(args.file)
            params, meas = params_for(run, getattr(args, "loaded_params", None)), run.measurements
            bar.write(f"{args.file}: {_summary(run)}")
            if args.params:
                bar.write(f"parameters from {args.params}")
        elif phase == "estimate":
            start = time.perf_counter()
            poses, covariances, fresh = _run_estimator(args, run, params)
            bar.write(f"{args.estimator}: {len(run)} ticks in {time.perf_counter() - start:.1f} s (compile included)")
        else:
            estimates = mcap.Estimates(poses, covariances, fresh, name=args.estimator)
            path = mcap.add_estimates(args.file, args.output, run, estimates)
    print(f"written to {path}")
    if run.truth is not None:
        rows = {"vision only": np.asarray(jaxpush.vision_baseline(meas)), args.estimator: poses}
        print(f"{'estimator':<14} {'trans. RMSE (mm)':>18} {'rot. RMSE (deg)':>16}")
        for name, p in rows.items():
            err = metrics.rmse(p, run.truth)
            print(f"{name:<14} {err.trans_rmse_mm:>10.2f} ± {err.trans_std_mm:<5.2f} {err.rot_rmse_deg:>8.2f} ± "
                  f"{err.rot_std_deg:<5.2f}")
        figure = Path(args.figure) if args.figure else Path(args.output).with_suffix(".png")
        plots.plot_errors(figure, np.asarray(run.t), run.truth, rows, vision_valid=meas.vision_valid,
                          title=f"{run.name or Path(args.file).name}: {args.estimator}")
        print(f"errors figure: {figure}")
    return 0
