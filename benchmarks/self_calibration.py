"""The camera's offset learnt from the data themselves, no ground truth (issue 28).

On the simulated standard procedure (rect1/plywood, default parameters) seen through
cameras 0–4 (each its own extrinsic error, ``jaxpush.sim.sensors.camera_error``), for
several sensor seeds per camera: the batch smoother with the offset off and on
(``Params.camera_offset_prior``, σ 20 mm, 20 mm, 2°), its translation and rotation RMSE
against the truth, the learnt offset's error against the camera's true inverse, and that
error's NEES under the reported covariance (3 degrees of freedom: 3 on average when the
covariance is right). A perfect camera (no extrinsic error) checks that switching the
offset on costs nothing there. Last, the sources of the offset's error: camera 0 again with
the simulator's constant per-run sensor errors switched off (the tag's per-run bias, the
fingers' position offsets, force mounting yaws, biases and gains), then also the tag's
50 ms latency.

The window smoother and the EKF do not carry the offset yet; this script measures the
batch smoother, the offline route (a whole unlabelled log).

    python benchmarks/self_calibration.py [--quick] [--seeds N]
"""

from __future__ import annotations

import argparse
import datetime
import time
from pathlib import Path

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

import jaxpush  # noqa: E402
from jaxpush.sim.sensors import camera_error  # noqa: E402
from study import machine, save_figure, write_result  # noqa: E402

RESULTS = Path(__file__).parent / "results"
MM, DEG = 1e-3, np.pi / 180
PRIOR = jaxpush.NoiseModel.from_sigmas([20 * MM, 20 * MM, 2 * DEG], name="camera_offset_prior")


def inverse(E) -> np.ndarray:
    """E⁻¹ (3,) of a planar transform: the correction that undoes a camera error E."""
    c, s = np.cos(E[2]), np.sin(E[2])
    return np.array([-(c * E[0] + s * E[1]), s * E[0] - c * E[1], -E[2]])


def rmse(poses, truth) -> tuple[float, float]:
    err = np.asarray(poses) - truth
    return (float(np.sqrt(np.mean(np.sum(err[:, :2] ** 2, 1)))) / MM,
            float(np.degrees(np.sqrt(np.mean(np.unwrap(err[:, 2]) ** 2)))))


def one_run(run, correction) -> dict:
    params = run.default_params()
    off = jaxpush.smooth(run.measurements, run.shape, params)
    start = time.perf_counter()
    on = jaxpush.smooth(run.measurements, run.shape, params.replace(camera_offset_prior=PRIOR))
    seconds = time.perf_counter() - start
    error = np.asarray(on.camera_offset) - correction
    error[2] = (error[2] + np.pi) % (2 * np.pi) - np.pi
    covariance = np.asarray(on.camera_offset_covariance)
    return {"off": dict(zip(("translation_mm", "rotation_deg"), rmse(off.poses, run.truth))),
            "on": dict(zip(("translation_mm", "rotation_deg"), rmse(on.poses, run.truth))),
            "status": on.status, "seconds": seconds,
            "offset_error": {"x_mm": error[0] / MM, "y_mm": error[1] / MM, "theta_deg": np.degrees(error[2])},
            "offset_sigma": dict(zip(("x_mm", "y_mm", "theta_deg"), np.sqrt(np.diag(covariance)) / [MM, MM, DEG])),
            "nees": float(error @ np.linalg.solve(covariance, error)),
            "information_eigenvalues": np.linalg.eigvalsh(np.asarray(on.camera_offset_information)).tolist()}


# the simulator's constant per-run sensor errors, switched off (jaxpush.sim.sensors)
CLEAN = {"tag_bias_sigmas": (0.0, 0.0, 0.0), "position_offset_mm_min": 0.0, "position_offset_mm_max": 0.0,
         "force_yaw_deg_min": 0.0, "force_yaw_deg_max": 0.0, "force_bias_sigma": 0.0, "force_gain_error": 0.0}
SOURCES = {"per-run sensor errors off": CLEAN, "per-run sensor errors and tag latency off": {**CLEAN, "tag_latency_s": 0.0}}


def summary(rows) -> dict:
    on = np.array([[r["on"]["translation_mm"], r["on"]["rotation_deg"]] for r in rows])
    off = np.array([[r["off"]["translation_mm"], r["off"]["rotation_deg"]] for r in rows])
    offset = np.array([[np.hypot(r["offset_error"]["x_mm"], r["offset_error"]["y_mm"]),
                        abs(r["offset_error"]["theta_deg"])] for r in rows])
    return {"batch_off": {"translation_mm": off[:, 0].mean(), "rotation_deg": off[:, 1].mean()},
            "batch_on": {"translation_mm": on[:, 0].mean(), "rotation_deg": on[:, 1].mean()},
            "offset_error_max": {"translation_mm": offset[:, 0].max(), "rotation_deg": offset[:, 1].max()},
            "nees_mean": float(np.mean([r["nees"] for r in rows]))}


def targets(result: dict) -> list[dict]:
    """The issue's targets for the batch smoother: ``[{"target", "pass", "detail"}]``."""
    runs = [r for rows in result["cameras"].values() for r in rows]
    worst_on = max(r["on"]["translation_mm"] for r in runs)
    worst = result["summary"]["offset_error_max"]
    nees = result["summary"]["nees_mean"]
    out = [{"target": "batch smoother with the offset <= 3.0 mm in every run", "pass": bool(worst_on <= 3.0),
            "detail": f"worst {worst_on:.2f} mm"},
           {"target": "offset within 2 mm / 0.2 deg of the truth in every run",
            "pass": bool(worst["translation_mm"] <= 2.0 and worst["rotation_deg"] <= 0.2),
            "detail": f"worst {worst['translation_mm']:.2f} mm, {worst['rotation_deg']:.2f} deg"},
           {"target": "the offset's NEES averages within [1.5, 6] (3 degrees of freedom)",
            "pass": bool(1.5 <= nees <= 6.0), "detail": f"{nees:.2f}"}]
    if "perfect_camera" in result:
        ratio = result["perfect_camera"]["translation_on_over_off"]
        out.append({"target": "perfect camera: the offset on at most 3 % worse than off", "pass": bool(ratio <= 1.03),
                    "detail": f"{ratio:.3f} x"})
    return out


def figure(result: dict, quick: bool) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(11, 3.4))
    labels = ("x (mm)", "y (mm)", "θ (deg)")
    for k, (key, label) in enumerate(zip(("x_mm", "y_mm", "theta_deg"), labels)):
        ax = axes[k]
        for i, (camera, rows) in enumerate(result["cameras"].items()):
            for j, row in enumerate(rows):
                position = i + 0.12 * (j - (len(rows) - 1) / 2)
                ax.errorbar(position, row["offset_error"][key], yerr=2 * row["offset_sigma"][key], fmt="o", ms=3,
                            color=f"C{i}", capsize=2)
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_xticks(range(len(result["cameras"])), [f"camera {c}" for c in result["cameras"]], fontsize=7)
        ax.set_title(f"learnt offset − truth, {label}, ±2σ", fontsize=9)
    fig.suptitle("Batch smoother with the camera offset, simulated standard procedure, no labels", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, RESULTS, "self_calibration", quick)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="cameras 0 and 1, one seed each, no perfect camera")
    ap.add_argument("--seeds", type=int, default=5, help="sensor seeds per camera")
    args = ap.parse_args(argv)
    start = time.perf_counter()
    cameras, seeds = ((0, 1), 1) if args.quick else ((0, 1, 2, 3, 4), args.seeds)
    result = {"quick": args.quick, "seeds": seeds, "prior_sigmas": [20.0, 20.0, 2.0],
              "procedure": "standard, rect1/plywood", "machine": machine(),
              "date": datetime.date.today().isoformat(), "cameras": {}}
    for camera in cameras:
        correction = inverse(camera_error(camera))
        rows = []
        for seed in range(seeds):
            run = jaxpush.sim.standard_procedure("rect1", "plywood", seed=seed, camera_seed=camera)
            rows.append(one_run(run, correction))
            r = rows[-1]
            print(f"camera {camera} seed {seed}: batch {r['off']['translation_mm']:.2f} mm {r['off']['rotation_deg']:.2f} deg"
                  f" -> with the offset {r['on']['translation_mm']:.2f} mm {r['on']['rotation_deg']:.2f} deg; offset "
                  f"error {r['offset_error']['x_mm']:.2f} mm {r['offset_error']['y_mm']:.2f} mm "
                  f"{r['offset_error']['theta_deg']:.2f} deg, NEES {r['nees']:.1f}", flush=True)
        result["cameras"][camera] = rows
    result["summary"] = summary([r for rows in result["cameras"].values() for r in rows])
    if not args.quick:
        perfect = []
        for seed in range(seeds):
            run = jaxpush.sim.standard_procedure("rect1", "plywood", seed=seed, tag_camera_sigmas=(0.0, 0.0, 0.0))
            perfect.append(one_run(run, np.zeros(3)))
        on = np.mean([r["on"]["translation_mm"] for r in perfect])
        off = np.mean([r["off"]["translation_mm"] for r in perfect])
        result["perfect_camera"] = {"runs": perfect, "translation_on_over_off": on / off}
        print(f"perfect camera: batch {off:.2f} mm without the offset, {on:.2f} mm with it ({on / off:.3f}x)")
        result["sources"] = {}
        for label, settings in SOURCES.items():
            correction = inverse(camera_error(0))
            rows = [one_run(jaxpush.sim.standard_procedure("rect1", "plywood", seed=seed, camera_seed=0, **settings),
                            correction) for seed in range(seeds)]
            result["sources"][label] = {"runs": rows, "summary": summary(rows)}
            t = result["sources"][label]["summary"]
            print(f"camera 0, {label}: largest offset error {t['offset_error_max']['translation_mm']:.2f} mm, "
                  f"{t['offset_error_max']['rotation_deg']:.2f} deg; mean NEES {t['nees_mean']:.2f}")
    result["targets"] = targets(result)
    for t in result["targets"]:
        print(f"{'PASS' if t['pass'] else 'MISS'}: {t['target']} ({t['detail']})")
    s = result["summary"]
    print(f"\nbatch: {s['batch_off']['translation_mm']:.2f} mm / {s['batch_off']['rotation_deg']:.2f} deg without the "
          f"offset, {s['batch_on']['translation_mm']:.2f} mm / {s['batch_on']['rotation_deg']:.2f} deg with it; "
          f"largest offset error {s['offset_error_max']['translation_mm']:.2f} mm, "
          f"{s['offset_error_max']['rotation_deg']:.2f} deg; mean NEES {s['nees_mean']:.2f} (3 if consistent)")
    write_result(RESULTS, "self_calibration", args.quick, result, start)
    print(f"figure {figure(result, args.quick)}")


if __name__ == "__main__":
    main()
