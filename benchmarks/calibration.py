"""Maximum-likelihood calibration (``jaxpush.calibration.fit(runs, method="mle")``): recovery
on simulation, accuracy from it, real logs, and its cost.

1. **Recovery on simulation.** ``--train`` labelled standard-procedure logs of rect1/plywood
   (seeds 0..), one fit: the fitted tag σ and correlations beside the simulator's per-frame
   noise (the per-run part of the bias and the outlier jumps add to the fitted second
   moment); c beside the simulator's true c
   (``ModelSettings.c_scale`` × the polygon's); the learnt camera correction against the
   camera's error (what is left of it after the correction); the contact, motion and
   stationary models.
2. **Accuracy from it.** The window smoother (200) on held-out seeds (1000..) with the
   default and the calibrated parameters (target: ≤ 4.0 mm / 1.5°), and with the calibrated
   ones but the default stationary prior (what that prior's fit costs).
3. **Real logs.** hex, ellip1 and ellip3 of the MIT dataset (abs), tag synthesised from
   motion capture (one camera, seed 0, for every file; a tag seed of its own per file):
   fit on the even-position files of all three shapes together, test on the odd ones,
   for three tag draws (targets on the held-out files: rotation no worse
   than the tag's, translation ≤ 0.6× the tag's). Then a model fitted on two shapes is
   tested on the third, whose c comes from the shared multiplier.
4. **Cost.** The wall time of each fit (target for the real-data fit: under 5 minutes).

Usage: ``python benchmarks/calibration.py [--quick]``; writes
``benchmarks/results/calibration.json`` (``--quick``: fewer logs, ``calibration_quick.json``).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np

import jaxpush
import jaxpush.io as jio
from jaxpush.calibration import fit, residual_statistics
from jaxpush.calibration.scoring import window_errors
from jaxpush.evaluation import write_result
from jaxpush.sim.objects import ModelSettings
from jaxpush.geometry import compose
from jaxpush.sim.sensors import TagSettings, camera_error

RESULTS = Path(__file__).parent / "results"
REAL_SHAPES = ("hex", "ellip1", "ellip3")


def _default_for(base):
    return lambda shape: base.replace(pressure_constant=float(shape.pressure_constant))


def _sets(base, cal, camera_only) -> dict:
    """The parameter sets compared: the default; the calibrated; the calibrated with the
    default stationary prior (how much of the difference is that prior's); only the vision
    model and the camera correction fitted (``camera_only``, the rest default)."""
    return {"default": _default_for(base), "calibrated": cal.params,
            "calibrated, default S": lambda shape: cal.params(shape).replace(stationary=base.stationary),
            "vision + camera only": camera_only.params}


def _table(rows: dict) -> dict:
    """``{label: (B, 2) per-run RMSE}`` → mean ± std (mm, deg), printed."""
    out = {}
    for label, e in rows.items():
        out[label] = {"trans_mean_mm": float(e[:, 0].mean()), "trans_std_mm": float(e[:, 0].std()),
                      "rot_mean_deg": float(e[:, 1].mean()), "rot_std_deg": float(e[:, 1].std()), "runs": len(e)}
        print(f"    {label:<24} {e[:, 0].mean():6.2f} ± {e[:, 0].std():5.2f} mm   "
              f"{e[:, 1].mean():5.2f} ± {e[:, 1].std():4.2f} deg", flush=True)
    return out


def simulation(train: int, test: int) -> dict:
    print(f"simulation: fitting on {train} standard-procedure logs of rect1/plywood", flush=True)
    runs = [jaxpush.sim.standard_procedure("rect1", "plywood", seed=s) for s in range(train)]
    start = time.perf_counter()
    cal = fit(runs)
    fit_s = time.perf_counter() - start
    camera_only = fit(runs, costs=("vision",))
    tag = TagSettings()
    simulated_cov = tag.covariance()
    fitted_cov = np.asarray(cal.base.vision.covariance)
    sd = np.sqrt(np.diag(fitted_cov))
    true_c = ModelSettings().c_scale * float(runs[0].shape.pressure_constant)
    E = camera_error(runs[0].settings["camera_seed"], tag)
    left = np.asarray(compose(jnp.asarray(cal.base.camera_correction), jnp.asarray(E)))  # identity if exact
    print(f"  camera error {np.round(E * [1e3, 1e3, 180 / np.pi], 2)} (mm, mm, deg); left after the correction "
          f"{np.round(left * [1e3, 1e3, 180 / np.pi], 2)}")
    c = cal.pressure_constants["rect1"]
    print(f"  fit in {fit_s:.1f} s; c {c * 1e3:.2f} mm against the simulator's {true_c * 1e3:.2f} mm "
          f"({100 * (c / true_c - 1):+.1f} %); multiplier {cal.pressure_multiplier:.3f} (true "
          f"{ModelSettings().c_scale})")
    print(f"  tag σ fitted {np.round(sd * [1e3, 1e3, 180 / np.pi], 2)} (mm, mm, deg) against per-frame noise "
          f"{np.round(np.array(tag.sigmas) * [1e3, 1e3, 180 / np.pi], 2)} and per-run bias σ "
          f"{np.round(np.array(tag.bias_sigmas) * [1e3, 1e3, 180 / np.pi], 2)}")
    stats = residual_statistics(runs, cal.params)
    base = runs[0].default_params()
    print(f"  window 200 on {test} held-out seeds (1000..):", flush=True)
    held = [jaxpush.sim.standard_procedure("rect1", "plywood", seed=1000 + s) for s in range(test)]
    table = _table(window_errors(held, _sets(base, cal, camera_only)))
    return {"train_logs": train, "test_logs": test, "fit_s": fit_s, "report": cal.report,
            "pressure_constant": {"fitted_m": c, "true_m": true_c, "relative_error": c / true_c - 1,
                                  "multiplier": cal.pressure_multiplier, "true_multiplier": ModelSettings().c_scale},
            "camera": {"error": E.tolist(), "correction": np.asarray(cal.base.camera_correction).tolist(),
                       "left_after_correction": left.tolist(),
                       "left_mm": float(np.hypot(*left[:2]) * 1e3), "left_deg": float(np.degrees(abs(left[2])))},
            "vision": {"fitted_covariance": fitted_cov.tolist(), "fitted_sigmas": sd.tolist(),
                       "fitted_correlation": (fitted_cov / np.outer(sd, sd)).tolist(),
                       "simulated_noise_covariance": simulated_cov.tolist(),
                       "simulated_bias_sigmas": list(tag.bias_sigmas)},
            "models": {cost: {"sigmas": np.sqrt(np.diag(np.asarray(cal.base.noise_model(cost).covariance))).tolist(),
                              "residual_mean": stats[cost].mean.tolist(),
                              "excess_kurtosis": stats[cost].excess_kurtosis.tolist()}
                       for cost in ("vision", "contact", "motion", "stationary")},
            "window200_held_out": table}


def real(draws: int, shapes) -> dict:
    files = {s: jio.mitpush_files(jio.mitpush_dir("abs"), [s]) for s in shapes}
    out = {"draws": {}, "transfer": {}}
    for draw in range(draws):
        train = [jio.read_mitpush(f, vision_seed=1000 * draw + i)
                 for i, f in enumerate(f for s in shapes for f in files[s][0::2])]
        test = [jio.read_mitpush(f, vision_seed=1000 * draw + 500 + i)
                for i, f in enumerate(f for s in shapes for f in files[s][1::2])]
        start = time.perf_counter()
        cal = fit(train)
        fit_s = time.perf_counter() - start
        camera_only = fit(train, costs=("vision",))
        print(f"real, tag draw {draw}: fit on {len(train)} files in {fit_s:.1f} s; c "
              + ", ".join(f"{k} {v * 1e3:.1f} mm" for k, v in cal.pressure_constants.items())
              + f"; multiplier {cal.pressure_multiplier:.3f}", flush=True)
        base = train[0].default_params()
        entry = {"fit_s": fit_s, "train_files": len(train), "test_files": len(test), "report": cal.report,
                 "pressure_constants": cal.pressure_constants, "multiplier": cal.pressure_multiplier, "shapes": {}}
        for shape in shapes:
            group = [r for r in test if r.shape.name == shape]
            print(f"  {shape}, {len(group)} held-out files:")
            entry["shapes"][shape] = _table(window_errors(group, _sets(base, cal, camera_only)))
        out["draws"][draw] = entry
    for held_shape in shapes:
        others = [s for s in shapes if s != held_shape]
        train = [jio.read_mitpush(f, vision_seed=i) for i, f in enumerate(f for s in others for f in files[s][0::2])]
        test = [jio.read_mitpush(f, vision_seed=500 + i) for i, f in enumerate(files[held_shape][1::2])]
        cal = fit(train)
        camera_only = fit(train, costs=("vision",))
        base = train[0].default_params()
        print(f"transfer: fitted on {', '.join(others)}, tested on {held_shape} (c = {cal.pressure_multiplier:.3f} "
              f"x the polygon's):")
        out["transfer"][held_shape] = {"fitted_on": others, "multiplier": cal.pressure_multiplier,
                                       "table": _table(window_errors(test, _sets(base, cal, camera_only)))}
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="4 training and 2 test simulations, one tag draw")
    args = ap.parse_args(argv)
    start = time.perf_counter()
    result = {"quick": args.quick, "method": "mle",
              "note": "MIT tag channel synthesised from motion capture (camera seed 0 for every file); "
                      "end-to-end refinement not built yet"}
    result["simulation"] = simulation(4 if args.quick else 20, 2 if args.quick else 5)
    result["real"] = real(1 if args.quick else 3, REAL_SHAPES)
    path = write_result(RESULTS, "calibration", args.quick, result, start)
    print(f"results in {path}")


if __name__ == "__main__":
    main()
