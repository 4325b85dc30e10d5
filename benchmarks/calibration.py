"""Calibration (``jaxpush.calibration.fit``): maximum likelihood (``method="mle"``) and its
end-to-end refinement (``method="e2e"``): recovery on simulation, accuracy from them, real
logs, and their cost.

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
   Each fit is also refined end to end (the batch smoother's error on the training logs,
   the held-out loss recorded at every step), and both smoothers are scored with it.
4. **Cost.** The wall time of each fit (target for the real-data fit: under 5 minutes);
   the vmapped batch smoother's throughput (log-ticks per second) and the time of its
   implicit gradient against the forward solve (target: ≤ 2).

Usage: ``python benchmarks/calibration.py [--quick]``; writes
``benchmarks/results/calibration.json`` (``--quick``: fewer logs, ``calibration_quick.json``).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxpush
import jaxpush.io as jio
from jaxpush import plots
from jaxpush.calibration import Calibration, Refinement, fit, residual_statistics
from jaxpush.calibration.calibrate import refined
from jaxpush.calibration.end_to_end import groups_of, mean_loss
from jaxpush.calibration.scoring import window_errors
from study import timed_calls, write_result
from jaxpush.sim.objects import ModelSettings
from jaxpush.geometry import compose
from jaxpush.sim.sensors import TagSettings, camera_error

RESULTS = Path(__file__).parent / "results"
REAL_SHAPES = ("hex", "ellip1", "ellip3")


def _default_for(base):
    return lambda shape: base.replace(pressure_constant=float(shape.pressure_constant))


def _sets(base, cal, camera_only, e2e) -> dict:
    """The parameter sets compared: the default; the maximum-likelihood fit ("calibrated");
    it with the default stationary prior (how much of the difference is that prior's); only
    the vision model and the camera correction fitted (``camera_only``, the rest default);
    the end-to-end refinement of the maximum-likelihood fit (``e2e``)."""
    return {"default": _default_for(base), "calibrated": cal.params,
            "calibrated, default S": lambda shape: cal.params(shape).replace(stationary=base.stationary),
            "vision + camera only": camera_only.params, "e2e": e2e.params}


def _refine(cal, train, test, label):
    """The end-to-end refinement of ``cal`` on ``train``, ``test`` scored at every step; prints the loss curve."""
    start = time.perf_counter()
    e2e = refined(cal, train, held_out=test)
    entry = e2e.report["e2e"]
    curve = ", ".join(f"{e['loss_mm_deg']:.3g}/{e['held_out']:.3g}" for e in entry["history"][:: max(1, len(
        entry["history"]) // 8)])
    print(f"  {label}: e2e refinement in {time.perf_counter() - start:.1f} s ({entry['steps']} BFGS steps, "
          f"{'converged' if entry['converged'] else 'step limit'}, compile {entry['compile_s']:.1f} s); loss "
          f"train/held-out (mm² + deg²) {curve}; c × {entry['pressure_factor']:.3f}", flush=True)
    return e2e, {"fit_s": time.perf_counter() - start, **entry}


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
    held = [jaxpush.sim.standard_procedure("rect1", "plywood", seed=1000 + s) for s in range(test)]
    e2e, e2e_report = _refine(cal, runs, held, "simulation")
    print(f"  window 200 (and batch) on {test} held-out seeds (1000..):", flush=True)
    table = _table(window_errors(held, _sets(base, cal, camera_only, e2e), batch=True))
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
            "e2e": e2e_report, "window200_held_out": table}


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
        e2e, e2e_report = _refine(cal, train, test, f"draw {draw}")
        base = train[0].default_params()
        entry = {"fit_s": fit_s, "train_files": len(train), "test_files": len(test), "report": cal.report,
                 "pressure_constants": cal.pressure_constants, "multiplier": cal.pressure_multiplier,
                 "e2e": e2e_report, "shapes": {}}
        for shape in shapes:
            group = [r for r in test if r.shape.name == shape]
            print(f"  {shape}, {len(group)} held-out files:")
            entry["shapes"][shape] = _table(window_errors(group, _sets(base, cal, camera_only, e2e), batch=True))
        out["draws"][draw] = entry
    for held_shape in shapes:
        others = [s for s in shapes if s != held_shape]
        train = [jio.read_mitpush(f, vision_seed=i) for i, f in enumerate(f for s in others for f in files[s][0::2])]
        test = [jio.read_mitpush(f, vision_seed=500 + i) for i, f in enumerate(files[held_shape][1::2])]
        cal = fit(train)
        camera_only = fit(train, costs=("vision",))
        e2e, e2e_report = _refine(cal, train, test, f"transfer to {held_shape}")
        base = train[0].default_params()
        print(f"transfer: fitted on {', '.join(others)}, tested on {held_shape} (c = {cal.pressure_multiplier:.3f} "
              f"x the polygon's; e2e {e2e.pressure_multiplier:.3f}):")
        out["transfer"][held_shape] = {"fitted_on": others, "multiplier": cal.pressure_multiplier,
                                       "e2e_multiplier": e2e.pressure_multiplier, "e2e": e2e_report,
                                       "table": _table(window_errors(test, _sets(base, cal, camera_only, e2e),
                                                                     batch=True))}
    return out


def throughput(logs: int, repeats: int) -> dict:
    """The vmapped batch smoother over ``logs`` standard-procedure logs (one compile): its
    throughput in log-ticks per second, and the time of the loss with its implicit
    gradient against the loss alone (target: ratio ≤ 2). Medians over ``repeats`` calls."""
    runs = [jaxpush.sim.standard_procedure("rect1", "plywood", seed=s) for s in range(logs)]
    shape = runs[0].shape
    start = Calibration(runs[0].default_params(), {shape.name: float(shape.pressure_constant)}, 1.0, "default")
    groups = groups_of(runs, start, 200)
    theta = Refinement.zeros()
    forward = jax.jit(lambda t: mean_loss(t, start.base, groups)[0])
    gradient = jax.jit(jax.value_and_grad(lambda t: mean_loss(t, start.base, groups)[0]))

    forward_s, forward_all = timed_calls(forward, theta, repeats)
    gradient_s, gradient_all = timed_calls(gradient, theta, repeats)
    ticks = sum(len(r) for r in runs)
    out = {"logs": logs, "log_ticks": ticks, "padded_ticks": int(groups[0].truth.shape[0] * groups[0].truth.shape[1]),
           "device": str(jax.devices()[0]), "forward_median_s": forward_s, "gradient_median_s": gradient_s,
           "forward_s": forward_all, "gradient_s": gradient_all, "log_ticks_per_s": ticks / forward_s,
           "gradient_to_forward": gradient_s / forward_s}
    print(f"throughput ({out['device']}): vmapped batch smoother over {logs} logs, {ticks} log-ticks: "
          f"{forward_s:.3f} s ({ticks / forward_s:,.0f} log-ticks/s); with the implicit gradient {gradient_s:.3f} s, "
          f"ratio {gradient_s / forward_s:.2f} (target ≤ 2)", flush=True)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="4 training and 2 test simulations, one tag draw")
    args = ap.parse_args(argv)
    start = time.perf_counter()
    result = {"quick": args.quick, "method": "mle, then e2e",
              "note": "MIT tag channel synthesised from motion capture (camera seed 0 for every file)"}
    result["throughput"] = throughput(2 if args.quick else 4, 3 if args.quick else 5)
    result["simulation"] = simulation(4 if args.quick else 20, 2 if args.quick else 5)
    result["real"] = real(1 if args.quick else 3, REAL_SHAPES)
    path = write_result(RESULTS, "calibration", args.quick, result, start)
    print(f"results in {path}; loss curves in {loss_figure(result, args.quick)}")


def loss_figure(result: dict, quick: bool) -> Path:
    """The end-to-end refinements' loss curves (training and held-out) in one figure."""
    curves = {"simulation": result["simulation"]["e2e"]["history"]}
    curves.update({f"MIT, tag draw {d}": e["e2e"]["history"] for d, e in result["real"]["draws"].items()})
    curves.update({f"MIT, fit on two, test on {s}": e["e2e"]["history"] for s, e in result["real"]["transfer"].items()})
    return plots.plot_loss_curves(RESULTS / f"calibration_loss{'_quick' if quick else ''}.png", curves,
                                  "end-to-end refinement of the maximum-likelihood fit: batch smoother's error")


if __name__ == "__main__":
    main()
