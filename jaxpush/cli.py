"""Command line: ``jaxpush demo`` simulates the standard procedure, runs every estimator on it and draws figures;
``jaxpush simulate``, ``convert`` and ``estimate`` write and estimate MCAP logs (:mod:`jaxpush.log_commands`);
``jaxpush calibrate-camera`` and ``detect`` calibrate a camera and find the tag in its frames
(:mod:`jaxpush.vision_commands`)."""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _snapshot_ticks(contact, count=6):
    """Middle ticks of the ``count`` longest contact runs (in time order), for the scene figure."""
    edges = np.diff(np.concatenate([[0], contact.astype(int), [0]]))
    runs = list(zip(np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]))
    if not runs:
        return np.linspace(0, len(contact) - 1, count).astype(int)
    longest = sorted(runs, key=lambda r: r[1] - r[0], reverse=True)[:count]
    return np.array(sorted((s + e) // 2 for s, e in longest))


def _demo(args) -> int:
    import jax
    from tqdm import tqdm

    import jaxpush
    from jaxpush import log_commands, plots

    print(f"simulating the standard procedure on {args.shape}/{args.surface} (seed {args.seed})...", flush=True)
    run = jaxpush.sim.standard_procedure(args.shape, args.surface, seed=args.seed)
    meas, truth, shape = run.measurements, run.truth, run.shape
    params = log_commands.params_for(run, args.loaded_params, motion_form=args.motion_form)
    if args.params:
        print(f"parameters from {args.params}")
    contact = np.asarray(meas.contact_mask(params.contact_threshold)).any(-1)
    print(f"{len(meas)} ticks ({len(meas) / 100:.1f} s at 100 Hz); tag delivered on "
          f"{np.mean(np.asarray(meas.vision_valid)):.0%} of ticks, a finger touching on {np.mean(contact):.0%}")

    est = jaxpush.WindowEstimator(shape, params, size=args.window, iterations=args.iterations)
    state = est.init(jaxpush.vision_baseline(meas, params.camera_correction)[0])
    ticks = [meas[t] for t in range(len(meas))]  # as a hardware loop would hand them over
    start = time.perf_counter()
    state, pose = est.step(state, ticks[0])
    pose.block_until_ready()
    compile_s = time.perf_counter() - start
    window, latency = [np.asarray(pose)], []
    for tick in tqdm(ticks[1:], desc=f"window smoother (N={args.window})", unit="tick", leave=False):
        start = time.perf_counter()
        state, pose = est.step(state, tick)
        pose.block_until_ready()
        latency.append(time.perf_counter() - start)
        window.append(np.asarray(pose))
    window = np.array(window)
    latency_ms = np.array(latency) * 1e3

    print("running the EKF and the batch smoother (first calls compile)...", flush=True)
    estimates = {
        "vision baseline": np.asarray(jaxpush.vision_baseline(meas)),
        "EKF": np.asarray(jaxpush.ekf(meas, shape, params)),
        f"window {args.window}": window,
    }
    batch = jaxpush.smooth(meas, shape, params)
    estimates["batch smoother"] = np.asarray(batch.poses)

    print(f"\nTable II ({args.shape}/{args.surface}, seed {args.seed}; paper's iSAM-200: 6.0 mm / 2.3 deg)")
    print(f"{'method':<18} {'trans. RMSE (mm)':>18} {'rot. RMSE (deg)':>16}")
    rows = {}
    for name, value in estimates.items():
        err = jaxpush.metrics.rmse(value, truth)
        rows[name] = err._asdict()
        print(f"{name:<18} {err.trans_rmse_mm:>10.1f} ± {err.trans_std_mm:<5.1f} {err.rot_rmse_deg:>8.1f} ± {err.rot_std_deg:<5.1f}")
    print(f"\nwindow step ({jax.default_backend()}): compile {compile_s:.1f} s, then p50 {np.median(latency_ms):.3f} ms, "
          f"p99 {np.percentile(latency_ms, 99):.3f} ms, max {latency_ms.max():.3f} ms over {len(latency_ms)} ticks "
          f"(budget 10 ms at 100 Hz); batch smoother: {int(batch.iterations)} LM iterations")

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    plots.plot_scene(out / "scene.png", shape, meas, truth,
                     {f"window {args.window}": window, "EKF": estimates["EKF"]},
                     ticks=_snapshot_ticks(contact), contact_threshold=float(params.contact_threshold),
                     finger_radius=run.finger_radius,
                     title=f"standard procedure, {args.shape} on {args.surface}: truth (dashed), estimates, "
                           f"last tag pose (dotted); fingers cyan in contact, force on them olive (5 mm/N)")
    plots.plot_errors(out / "errors.png", np.asarray(run.t), truth, estimates, vision_valid=meas.vision_valid)
    (out / "results.json").write_text(json.dumps({
        "run": {"shape": args.shape, "surface": args.surface, "seed": args.seed, "ticks": len(meas)},
        "rmse": rows,
        "window_latency_ms": {"p50": float(np.median(latency_ms)), "p99": float(np.percentile(latency_ms, 99)),
                              "max": float(latency_ms.max()), "compile_s": compile_s},
        "batch_iterations": int(batch.iterations),
    }, indent=2))
    print(f"figures and results in {out}/ (scene.png, errors.png, results.json)")
    return 0


class _Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line on stderr, ``jaxpush: error: ...``, exit status 2."""

    def error(self, message):
        self.exit(2, f"jaxpush: error: {' '.join(str(message).split())}\n")


def _int_at_least(low: int):
    """An argparse type: an integer >= ``low`` (a one-line usage error otherwise)."""

    def convert(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer >= {low}; got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be an integer >= {low}; got {value}")
        return value

    convert.__name__ = f"integer >= {low}"
    return convert


def _check_output_folder(out: Path) -> str | None:
    """Create ``out`` if missing and check that a file can be written in it; the problem in words, or None."""
    if out.exists() and not out.is_dir():
        return f"--out {str(out)!r}: exists and is not a folder"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        return f"--out {str(out)!r}: cannot create the output folder ({e.strerror or e})"
    try:
        fd, probe = tempfile.mkstemp(dir=out, prefix=".jaxpush-write-check-")
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        return f"--out {str(out)!r}: the output folder is not writable ({e.strerror or e})"
    return None


def _check_demo_args(parser, args) -> None:
    """Validate ``jaxpush demo``'s arguments, then the output folder (created if missing), before any work.

    Calls ``parser.error`` (exit status 2, one line on stderr) for an unknown shape or surface
    (listing the valid names, from :func:`jaxpush.shapes.names` and :data:`jaxpush.sim.SURFACES`)
    or an output folder that cannot be created or written. The numeric ranges (``--window``,
    ``--iterations`` >= 1, ``--seed`` >= 0) are checked when parsing.
    """
    from jaxpush import log_commands, shapes
    from jaxpush.sim import SURFACES

    if args.shape not in shapes.names():
        parser.error(f"--shape: unknown shape {args.shape!r}; choose from: {', '.join(shapes.names())}")
    if args.surface not in SURFACES:
        parser.error(f"--surface: unknown surface {args.surface!r}; choose from: {', '.join(sorted(SURFACES))}")
    if args.params and args.motion_form:
        parser.error("--motion-form: the parameter file given with --params sets the motion form")
    args.loaded_params = log_commands.load_params(parser, args.params)
    if args.motion_form is None:
        args.motion_form = "paper" if args.loaded_params is None else args.loaded_params.motion_form
    problem = _check_output_folder(Path(args.out))  # last: a rejected invocation leaves no folder behind
    if problem:
        parser.error(problem)


def main(argv=None) -> int:
    """Run the ``jaxpush`` command line (``argv`` defaults to ``sys.argv[1:]``); returns the exit status.

    Usage errors (unknown command or option, an unknown shape or surface, a number out of
    range, an output folder that cannot be created or written) print one line,
    ``jaxpush: error: ...``, to stderr and raise ``SystemExit(2)``, before any simulation or
    estimation starts and without writing output files.
    """
    from jaxpush import calibrate_command, live_commands, log_commands, shapes, vision_commands
    from jaxpush.costs.motion import MOTION_FORMS
    from jaxpush.sim import SURFACES

    parser = _Parser(prog="jaxpush", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="simulate the paper's standard procedure, run all estimators, print RMSE "
                                       "and latency, draw figures")
    demo.add_argument("--out", default="jaxpush-demo", help="output folder, created if missing (default: %(default)s)")
    demo.add_argument("--shape", default="rect1",
                      help=f"built-in shape: {', '.join(shapes.names())} (default: %(default)s)")
    demo.add_argument("--surface", default="plywood",
                      help=f"table surface: {', '.join(sorted(SURFACES))} (default: %(default)s)")
    demo.add_argument("--seed", type=_int_at_least(0), default=0, help="sensor seed, >= 0 (default: %(default)s)")
    demo.add_argument("--window", type=_int_at_least(1), default=200, help="window size N, >= 1 (default: %(default)s)")
    demo.add_argument("--iterations", type=_int_at_least(1), default=2,
                      help="LM iterations per tick, >= 1 (default: %(default)s)")
    demo.add_argument("--motion-form", default=None, choices=MOTION_FORMS,
                      help="form of the motion residual (default: paper; with --params, the file's)")
    demo.add_argument("--params", default=None, help="parameters saved by Params.save or jaxpush calibrate "
                                                     "(default: Params.default for the shape)")
    log_commands.add_commands(sub, _int_at_least)
    calibrate_command.add_command(sub, _int_at_least)
    vision_commands.add_commands(sub, _int_at_least)
    live_commands.add_commands(sub, _int_at_least)
    args = parser.parse_args(argv)
    if args.command == "demo":
        _check_demo_args(demo, args)
        return _demo(args)
    if args.command == "calibrate":
        calibrate_command.check(sub.choices["calibrate"], args)
        return calibrate_command.run(args)
    if args.command in live_commands.COMMANDS:
        live_commands.check(sub.choices[args.command], args)
        return live_commands.run(args)
    if args.command in vision_commands.COMMANDS:
        vision_commands.check(sub.choices[args.command], args)
        return vision_commands.run(args)
    log_commands.check(sub.choices[args.command], args)
    return log_commands.run(args)


if __name__ == "__main__":
    sys.exit(main())
