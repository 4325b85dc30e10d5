"""Calibrate the touch noise models and the pressure constant on real pushes, per shape.

For each shape of the MIT pushing dataset (hex, ellip1, ellip3), the files are split in
two: even positions in the sorted list fit :class:`jaxpush.calibration.NoiseScales`
(multipliers of the contact, motion and stationary weights and of ``c``) by gradient
descent on the batch smoother's error against motion capture
(:func:`jaxpush.calibration.fit_noise_scales`; gradients by implicit differentiation),
and the odd positions test them: RMSE of the vision baseline, the window smoother (200)
and the batch smoother with the default and the calibrated parameters. The tag channel is
synthesised from the ground truth (as in ``benchmarks/real.py``) with a different seed
for fitting and testing, so the fit cannot learn a tag draw.

Usage: ``python benchmarks/calibration_scales.py [--quick] [--steps K]``; writes
``benchmarks/results/calibration_scales.json`` (``--quick``: hex only, 15 steps, written to
``calibration_scales_quick.json``).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path


import jaxpush.io as jio
from jaxpush.calibration import fit_noise_scales
from jaxpush.evaluation import batch_errors, batched_estimators, load_mitpush_batch

DATA = jio.mitpush_dir("abs")
RESULTS = Path(__file__).parent / "results"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="hex only, 15 steps")
    ap.add_argument("--steps", type=int, default=None, help="Adam steps (default 40, quick 15)")
    ap.add_argument("--data", type=Path, default=DATA)
    args = ap.parse_args(argv)
    steps = args.steps or (15 if args.quick else 40)
    shapes = ("hex",) if args.quick else ("hex", "ellip1", "ellip3")
    results = {"quick": args.quick, "steps": steps, "fitted": "batch smoother",
               "note": "tag channel synthesised from motion capture",
               "shapes": {}}
    for shape_name in shapes:
        files = jio.mitpush_files(args.data, [shape_name])
        train, test = files[0::2], files[1::2]
        start = time.perf_counter()
        runs, batch = load_mitpush_batch(train, 500)
        shape, params = runs[0].shape, runs[0].default_params()
        print(f"{shape_name}: fitting on {len(train)} files (padded to {batch.length} ticks), testing on "
              f"{len(test)}", flush=True)
        scales, history = fit_noise_scales(
            batch.meas, batch.truth, batch.valid, shape, params, steps=steps,
            callback=lambda k, v, s, skipped: print(
                f"  step {k:3d}: loss {v:9.3f}  " + " ".join(f"{n} x{m:.3g}" for n, m in s.as_dict().items())
                + (f"  ({skipped} logs left out: smoother not converged or gradient not finite)" if skipped else ""),
                flush=True))
        fit_s = time.perf_counter() - start
        test_runs, test_batch = load_mitpush_batch(test, 900)
        rows, estimators = {}, batched_estimators(shape)
        for label, p in (("default", params), ("calibrated", scales.apply(params))):
            errors = batch_errors(test_runs, test_batch.meas, estimators, p)
            rows[label] = {k: {"trans_mm": float(v[:, 0].mean()), "trans_std": float(v[:, 0].std()),
                               "rot_deg": float(v[:, 1].mean()), "rot_std": float(v[:, 1].std())}
                           for k, v in errors.items()}
        results["shapes"][shape_name] = {"train_files": [f.name for f in train], "test_files": [f.name for f in test],
                                         "multipliers": scales.as_dict(), "loss_history": history,
                                         "fit_s": fit_s, "test": rows}
        d, c = rows["default"], rows["calibrated"]
        print(f"  test ({len(test)} files): vision {d['vision']['trans_mm']:.2f} mm {d['vision']['rot_deg']:.2f} deg")
        for k in ("window200", "batch"):
            print(f"    {k:9s} default {d[k]['trans_mm']:.2f} mm {d[k]['rot_deg']:.2f} deg -> calibrated "
                  f"{c[k]['trans_mm']:.2f} mm {c[k]['rot_deg']:.2f} deg "
                  f"(x{c[k]['trans_mm'] / d['vision']['trans_mm']:.2f} of vision)", flush=True)
    path = RESULTS / ("calibration_scales_quick.json" if args.quick else "calibration_scales.json")
    path.write_text(json.dumps(results, indent=2))
    print(f"written {path}")


if __name__ == "__main__":
    main()
