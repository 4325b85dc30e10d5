"""``jaxpush demo``: simulate the paper's standard procedure, run every estimator on it, print
the RMSE table and the window step's latency, and draw the scene and error figures."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from jaxpush.cli._common import (add_camera_offset, add_shape, add_surface, describe_offset, int_at_least, load_params,
                                 output_folder_problem, params_for, with_camera_offset)


def add_commands(sub) -> None:
    """Add ``demo`` to the ``argparse`` sub-parsers ``sub``."""
    from jaxpush.costs.motion import MOTION_FORMS

    demo = sub.add_parser("demo", help="simulate the paper's standard procedure, run all estimators, print RMSE "
                                       "and latency, draw figures")
    demo.add_argument("--out", default="jaxpush-demo", help="output folder, created if missing (default: %(default)s)")
    add_shape(demo, default="rect1")
    add_surface(demo)
    demo.add_argument("--seed", type=int_at_least(0), default=0, help="sensor seed, >= 0 (default: %(default)s)")
    demo.add_argument("--window", type=int_at_least(1), default=200, help="window size N, >= 1 (default: %(default)s)")
    demo.add_argument("--iterations", type=int_at_least(1), default=2,
                      help="LM iterations per tick, >= 1 (default: %(default)s)")
    demo.add_argument("--motion-form", default=None, choices=MOTION_FORMS,
                      help="form of the motion residual (default: paper; with --params, the file's)")
    demo.add_argument("--params", default=None, help="parameters saved by Params.save or jaxpush calibrate "
                                                     "(default: Params.default for the shape)")
    add_camera_offset(demo, default_on=True)
    demo.set_defaults(check=check, func=_run)


def check(parser, args) -> None:
    """Usage errors before any work (``parser.error``: one line, exit status 2): a parameter
    file with ``--motion-form``, an unreadable parameter file, or an output folder that cannot
    be created or written (checked last, so that a rejected invocation leaves no folder)."""
    if args.params and args.motion_form:
        parser.error("--motion-form: the parameter file given with --params sets the motion form")
    args.loaded_params = load_params(parser, args.params)
    if args.motion_form is None:
        args.motion_form = "paper" if args.loaded_params is None else args.loaded_params.motion_form
    problem = output_folder_problem(Path(args.out))
    if problem:
        parser.error(problem)


def _snapshot_ticks(contact, count=6):
    """Middle ticks of the ``count`` longest contact runs (in time order), for the scene figure."""
    edges = np.diff(np.concatenate([[0], contact.astype(int), [0]]))
    runs = list(zip(np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]))
    if not runs:
        return np.linspace(0, len(contact) - 1, count).astype(int)
    longest = sorted(runs, key=lambda r: r[1] - r[0], reverse=True)[:count]
    return np.array(sorted((s + e) // 2 for s, e in longest))


def _true_correction() -> str:
    """The correction that undoes the demo camera's simulated extrinsic error E (E⁻¹), in words."""
    import math

    from jaxpush.geometry import relative
    from jaxpush.sim.sensors import camera_error

    # the demo's camera: jaxpush.sim.standard_procedure's camera_seed 0
    x, y, theta = np.asarray(relative(camera_error(0), np.zeros(3)))
    return f"x {x * 1e3:+.2f} mm, y {y * 1e3:+.2f} mm, θ {math.degrees(theta):+.3f} deg"


def _run(args) -> int:
    """Run ``jaxpush demo``."""
    import jax
    from tqdm import tqdm

    import jaxpush
    from jaxpush import plots

    print(f"simulating the standard procedure on {args.shape}/{args.surface} (seed {args.seed})...", flush=True)
    run = jaxpush.sim.standard_procedure(args.shape, args.surface, seed=args.seed)
    meas, truth, shape = run.measurements, run.truth, run.shape
    params = params_for(run, args.loaded_params, motion_form=args.motion_form)
    if args.params:
        print(f"parameters from {args.params}")
    contact = np.asarray(meas.contact_mask(params.contact_threshold)).any(-1)
    print(f"{len(meas)} ticks ({len(meas) / 100:.1f} s at 100 Hz); tag delivered on "
          f"{np.mean(np.asarray(meas.vision_valid)):.0%} of ticks, a finger touching on {np.mean(contact):.0%}")

    est = jaxpush.WindowEstimator(shape, params, size=args.window, iterations=args.iterations)
    state = est.init(jaxpush.vision_baseline(meas, params.camera_correction).poses[0])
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
        "vision baseline": np.asarray(jaxpush.estimate(meas, shape, params, "vision").poses),
        "EKF": np.asarray(jaxpush.estimate(meas, shape, params, "ekf").poses),
        f"window {args.window}": window,
    }
    batch = jaxpush.estimate(meas, shape, params, "batch")
    estimates["batch smoother"] = np.asarray(batch.poses)
    # the simulated camera sees the world off by its extrinsic error: the window that learns
    # that offset from touch while it runs, beside the one that takes the camera as it is
    print("running the window smoother that learns the camera offset...", flush=True)
    learning = jaxpush.estimate(meas, shape, with_camera_offset(params, args.camera_offset), "window",
                                size=args.window, iterations=args.iterations)
    estimates[f"window {args.window} + offset"] = np.asarray(learning.poses)

    print(f"\nTable II ({args.shape}/{args.surface}, seed {args.seed}; paper's iSAM-200: 6.0 mm / 2.3 deg)")
    width = max(len(name) for name in estimates) + 1
    print(f"{'method':<{width}} {'trans. RMSE (mm)':>18} {'rot. RMSE (deg)':>16}")
    rows = {}
    for name, value in estimates.items():
        err = jaxpush.metrics.rmse(value, truth)
        rows[name] = err._asdict()
        print(f"{name:<{width}} {err.trans_rmse_mm:>10.1f} ± {err.trans_std_mm:<5.1f} {err.rot_rmse_deg:>8.1f} ± {err.rot_std_deg:<5.1f}")
    print(f"\nwindow step ({jax.default_backend()}): compile {compile_s:.1f} s, then p50 {np.median(latency_ms):.3f} ms, "
          f"p99 {np.percentile(latency_ms, 99):.3f} ms, max {latency_ms.max():.3f} ms over {len(latency_ms)} ticks "
          f"(budget 10 ms at 100 Hz); batch smoother: {int(batch.iterations)} LM iterations")
    learnt = describe_offset(learning.camera_offset, learning.camera_offset_covariance)
    print(f"camera offset learnt on line by the end: {learnt} (the simulated camera's error undone: "
          f"{_true_correction()})")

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
        "camera_offset_learnt": np.asarray(learning.camera_offset).tolist(),
    }, indent=2))
    print(f"figures and results in {out}/ (scene.png, errors.png, results.json)")
    return 0
