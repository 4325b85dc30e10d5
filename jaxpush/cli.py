"""Command line: ``jaxpush demo`` simulates the standard procedure, runs every estimator on it and draws figures."""

from __future__ import annotations

import argparse
import json
import sys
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
    from jaxpush import plots

    print(f"simulating the standard procedure on {args.shape}/{args.surface} (seed {args.seed})...", flush=True)
    run = jaxpush.sim.standard_procedure(args.shape, args.surface, seed=args.seed)
    meas, truth, shape = run.measurements, run.truth, run.shape
    params = run.default_params(motion_form=args.motion_form)
    contact = np.asarray(meas.contact_mask(params.contact_threshold)).any(-1)
    print(f"{len(meas)} ticks ({len(meas) / 100:.1f} s at 100 Hz); tag delivered on "
          f"{np.mean(np.asarray(meas.vision_valid)):.0%} of ticks, a finger touching on {np.mean(contact):.0%}")

    est = jaxpush.WindowEstimator(shape, params, size=args.window, iterations=args.iterations)
    state = est.init(jaxpush.vision_baseline(meas)[0])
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


def main(argv=None) -> int:
    from jaxpush.costs.motion import MOTION_FORMS

    parser = argparse.ArgumentParser(prog="jaxpush", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="simulate the paper's standard procedure, run all estimators, print RMSE "
                                       "and latency, draw figures")
    demo.add_argument("--out", default="jaxpush-demo", help="output folder (default: %(default)s)")
    demo.add_argument("--shape", default="rect1", help="built-in shape (default: %(default)s)")
    demo.add_argument("--surface", default="plywood", help="table surface: abs, delrin, plywood, pu (default: %(default)s)")
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--window", type=int, default=200, help="window size N (default: %(default)s)")
    demo.add_argument("--iterations", type=int, default=2, help="LM iterations per tick (default: %(default)s)")
    demo.add_argument("--motion-form", default="paper", choices=MOTION_FORMS)
    args = parser.parse_args(argv)
    if args.command == "demo":
        return _demo(args)
    return 2


if __name__ == "__main__":
    sys.exit(main())
