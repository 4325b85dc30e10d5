"""The camera's offset learnt from the data themselves, no ground truth (issue 28).

On the simulated standard procedure (rect1/plywood, default parameters) seen through
cameras 0–4 (each its own extrinsic error, ``jaxpush.sim.sensors.camera_error``), for
several sensor seeds per camera: the window smoother (N = 200, 2 iterations, started at the
first tag) and the batch smoother with the offset off and on (``Params.camera_offset_prior``,
σ 20 mm, 20 mm, 2°), their translation and rotation RMSE against the truth (the window's
also over the procedure's second half), the learnt offset's error against the camera's true
inverse (the window's at the end of the procedure), and that error's NEES under the
reported covariance (3 degrees of freedom: 3 on average when the covariance is right). A
perfect camera (no extrinsic error) checks that switching the offset on costs nothing
there. The sources of the offset's error: camera 0 again with the simulator's constant
per-run sensor errors switched off (the tag's per-run bias, the fingers' position offsets,
force mounting yaws, biases and gains), then also the tag's 50 ms latency. On the MIT files
(hex, ellip1, ellip3, the synthetic tag through camera 3, no labels): the window with the
offset off and on against the tag. A figure of the window's offset error over time with its
±2σ band (camera 0, seed 0).

    python benchmarks/self_calibration.py [--quick] [--seeds N] [--no-mit]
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
MIT_CAMERA = 3  # the synthetic tag's camera on the MIT files
EVERY = 5  # the offset over time is kept at every 5th tick (20 Hz)


def inverse(E) -> np.ndarray:
    """E⁻¹ (3,) of a planar transform: the correction that undoes a camera error E."""
    return np.asarray(jaxpush.geometry.relative(np.asarray(E, np.float64), np.zeros(3)))


def rmse(poses, truth) -> tuple[float, float]:
    err = np.asarray(poses) - truth
    return (float(np.sqrt(np.mean(np.sum(err[:, :2] ** 2, 1)))) / MM,
            float(np.degrees(np.sqrt(np.mean(np.unwrap(err[:, 2]) ** 2)))))


def offset_figures(offset, covariance, correction) -> dict:
    """The learnt offset's error (mm, mm, deg), its σ and NEES against ``correction``."""
    error = np.asarray(offset) - correction
    error[2] = (error[2] + np.pi) % (2 * np.pi) - np.pi
    covariance = np.asarray(covariance)
    return {"offset_error": {"x_mm": error[0] / MM, "y_mm": error[1] / MM, "theta_deg": np.degrees(error[2])},
            "offset_sigma": dict(zip(("x_mm", "y_mm", "theta_deg"), np.sqrt(np.diag(covariance)) / [MM, MM, DEG])),
            "nees": float(error @ np.linalg.solve(covariance, error))}


def window(run, params):
    """The window smoother (N = 200, 2 iterations) over the run, started at the first tag."""
    return jaxpush.estimate(run.measurements, run.shape, params, "window", size=200, iterations=2)


def one_run(run, correction) -> dict:
    """The batch and the window smoother with the offset off and on over one simulated run."""
    params = run.default_params()
    on_params = params.replace(camera_offset_prior=PRIOR)
    off = jaxpush.smooth(run.measurements, run.shape, params)
    start = time.perf_counter()
    on = jaxpush.smooth(run.measurements, run.shape, on_params)
    seconds = time.perf_counter() - start
    half = len(run) // 2
    window_off, window_on = window(run, params), window(run, on_params)
    return {"off": dict(zip(("translation_mm", "rotation_deg"), rmse(off.poses, run.truth))),
            "on": dict(zip(("translation_mm", "rotation_deg"), rmse(on.poses, run.truth))),
            "status": on.status, "seconds": seconds,
            **offset_figures(on.camera_offset, on.camera_offset_covariance, correction),
            "information_eigenvalues": np.linalg.eigvalsh(np.asarray(on.camera_offset_information)).tolist(),
            "window": {
                "off": dict(zip(("translation_mm", "rotation_deg"), rmse(window_off.poses, run.truth))),
                "on": dict(zip(("translation_mm", "rotation_deg"), rmse(window_on.poses, run.truth))),
                "on_second_half": dict(zip(("translation_mm", "rotation_deg"),
                                           rmse(np.asarray(window_on.poses)[half:], run.truth[half:]))),
                "status": window_on.status,
                **offset_figures(window_on.camera_offset, window_on.camera_offset_covariance, correction)}}


# the simulator's constant per-run sensor errors, switched off (jaxpush.sim.sensors)
CLEAN = {"tag_bias_sigmas": (0.0, 0.0, 0.0), "position_offset_mm_min": 0.0, "position_offset_mm_max": 0.0,
         "force_yaw_deg_min": 0.0, "force_yaw_deg_max": 0.0, "force_bias_sigma": 0.0, "force_gain_error": 0.0}
SOURCES = {"per-run sensor errors off": CLEAN, "per-run sensor errors and tag latency off": {**CLEAN, "tag_latency_s": 0.0}}


def _offset_summary(rows) -> dict:
    offset = np.array([[np.hypot(r["offset_error"]["x_mm"], r["offset_error"]["y_mm"]),
                        abs(r["offset_error"]["theta_deg"])] for r in rows])
    return {"offset_error_max": {"translation_mm": offset[:, 0].max(), "rotation_deg": offset[:, 1].max()},
            "nees_mean": float(np.mean([r["nees"] for r in rows]))}


def _mean(rows, *keys) -> dict:
    def at(r):
        for k in keys:
            r = r[k]
        return r
    return {name: float(np.mean([at(r)[name] for r in rows])) for name in ("translation_mm", "rotation_deg")}


def summary(rows) -> dict:
    """Means over the runs of each smoother's RMSE, the offset's largest error and mean NEES:
    the batch smoother's at the top level, the window's under ``window``."""
    windows = [r["window"] for r in rows]
    return {"batch_off": _mean(rows, "off"), "batch_on": _mean(rows, "on"), **_offset_summary(rows),
            "window": {"off": _mean(windows, "off"), "on": _mean(windows, "on"),
                       "on_second_half": _mean(windows, "on_second_half"), **_offset_summary(windows)}}


def _target(name, passed, detail) -> dict:
    return {"target": name, "pass": bool(passed), "detail": detail}


def targets(result: dict) -> list[dict]:
    """The issue's targets: ``[{"target", "pass", "detail"}]``."""
    runs = [r for rows in result["cameras"].values() for r in rows]
    out = []
    worst = max(r["window"]["on"]["translation_mm"] for r in runs), max(r["window"]["on"]["rotation_deg"] for r in runs)
    out.append(_target("window with the offset <= 4.0 mm / 1.5 deg over the procedure, every run",
                       worst[0] <= 4.0 and worst[1] <= 1.5, f"worst {worst[0]:.2f} mm, {worst[1]:.2f} deg"))
    half = max(r["window"]["on_second_half"]["translation_mm"] for r in runs)
    out.append(_target("window with the offset <= 3.0 mm over the second half, every run", half <= 3.0,
                       f"worst {half:.2f} mm"))
    for name, part in (("window", result["summary"]["window"]), ("batch", result["summary"])):
        worst = part["offset_error_max"]
        out.append(_target(f"{name}: offset within 2 mm / 0.2 deg of the truth by the end, every run",
                           worst["translation_mm"] <= 2.0 and worst["rotation_deg"] <= 0.2,
                           f"worst {worst['translation_mm']:.2f} mm, {worst['rotation_deg']:.2f} deg"))
        nees = part["nees_mean"]
        out.append(_target(f"{name}: the offset's NEES averages within [1.5, 6] (3 degrees of freedom)",
                           1.5 <= nees <= 6.0, f"{nees:.2f}"))
    worst_on = max(r["on"]["translation_mm"] for r in runs)
    out.append(_target("batch smoother with the offset <= 3.0 mm in every run", worst_on <= 3.0,
                       f"worst {worst_on:.2f} mm"))
    if "perfect_camera" in result:
        for name, key in (("window", "window_translation_on_over_off"), ("batch", "translation_on_over_off")):
            ratio = result["perfect_camera"][key]
            out.append(_target(f"perfect camera, {name}: the offset on at most 3 % worse than off", ratio <= 1.03,
                               f"{ratio:.3f} x"))
    if "mit" in result:
        for shape, row in result["mit"]["shapes"].items():
            ratio = row["on"]["translation_mm"] / row["tag"]["translation_mm"]
            out.append(_target(f"MIT {shape}, camera {MIT_CAMERA}: window translation with the offset <= 0.4 x the "
                               "tag's", ratio <= 0.4, f"{ratio:.2f} x"))
            out.append(_target(f"MIT {shape}: window rotation with the offset no worse than without",
                               row["on"]["rotation_deg"] <= row["off"]["rotation_deg"],
                               f"{row['on']['rotation_deg']:.2f} against {row['off']['rotation_deg']:.2f} deg"))
    return out


def offset_over_time(run, correction) -> dict:
    """The window's offset error (mm, mm, deg) and its σ after every tick of ``run``."""
    params = run.default_params().replace(camera_offset_prior=PRIOR)
    est = jaxpush.WindowEstimator(run.shape, params, size=200, iterations=2)

    @jax.jit
    def track(state, meas):
        def body(state, tick):
            state, _ = jaxpush.solvers.window.window_step(params, run.shape, state, tick, 2)
            return state, (state.camera_offset, state.camera_offset_covariance)

        return jax.lax.scan(body, state, meas)[1]

    offsets, covariances = track(est.init(num_fingers=run.measurements.num_fingers), run.measurements)
    error = np.asarray(offsets) - correction
    sigma = np.sqrt(np.diagonal(np.asarray(covariances), axis1=1, axis2=2))
    scale = np.array([1 / MM, 1 / MM, 1 / DEG])
    every = slice(None, None, EVERY)  # the JSON keeps every EVERY-th tick (the figure needs no more)
    return {"t": np.asarray(run.t)[every].tolist(), "error": (error * scale)[every].tolist(),
            "sigma": (sigma * scale)[every].tolist()}


def mit(quick: bool) -> dict:
    """The window with the offset off and on over the MIT files, the tag through camera 3."""
    import jaxpush.io as jio

    files = jio.mitpush_files(jio.mitpush_dir("abs"), ("hex", "ellip1", "ellip3"))
    if quick:
        files = [f for shape in ("hex", "ellip1", "ellip3") for f in files if f"shape={shape}" in f.name][::7]
    from jaxpush.evaluation import pad, padded_length

    rows = []
    for i, path in enumerate(files):
        run = jio.read_mitpush(path, vision_seed=0, camera_seed=MIT_CAMERA)
        params = run.default_params()
        T = len(run)
        # padded to a multiple of 1,000 ticks (empty ticks after the log: the window is
        # causal), so that the window compiles once per length bucket
        meas = pad(run.measurements.with_contact(params.contact_threshold), padded_length(T, 1000))

        def window_rmse(p):
            poses = jaxpush.estimate(meas, run.shape, p, "window", size=200, iterations=2).poses
            return dict(zip(("translation_mm", "rotation_deg"), rmse(np.asarray(poses)[:T], run.truth)))

        tag = jaxpush.estimate(run.measurements, run.shape, params, "vision").poses
        row = {"file": run.name, "shape": run.shape.name, "ticks": T,
               "tag": dict(zip(("translation_mm", "rotation_deg"), rmse(tag, run.truth))),
               "off": window_rmse(params), "on": window_rmse(params.replace(camera_offset_prior=PRIOR))}
        rows.append(row)
        print(f"[{i + 1}/{len(files)}] {run.name}: tag {row['tag']['translation_mm']:.2f} mm, window "
              f"{row['off']['translation_mm']:.2f} mm {row['off']['rotation_deg']:.2f} deg -> with the offset "
              f"{row['on']['translation_mm']:.2f} mm {row['on']['rotation_deg']:.2f} deg", flush=True)
    shapes = {}
    for shape in ("hex", "ellip1", "ellip3"):
        mine = [r for r in rows if r["shape"] == shape]
        if mine:
            shapes[shape] = {"files": len(mine), **{k: _mean(mine, k) for k in ("tag", "off", "on")}}
    return {"camera": MIT_CAMERA, "files": rows, "shapes": shapes}


def figure(result: dict, quick: bool) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(11, 6.4))
    labels = ("x (mm)", "y (mm)", "θ (deg)")
    keys = ("x_mm", "y_mm", "theta_deg")
    over_time = result.get("over_time")
    for k, (key, label) in enumerate(zip(keys, labels)):
        ax = fig.add_subplot(2, 3, k + 1)
        for i, (camera, rows) in enumerate(result["cameras"].items()):
            for j, row in enumerate(rows):
                for m, (source, marker) in enumerate(((row["window"], "o"), (row, "s"))):
                    position = i + 0.1 * (j - (len(rows) - 1) / 2) + 0.04 * (m - 0.5)
                    ax.errorbar(position, source["offset_error"][key], yerr=2 * source["offset_sigma"][key],
                                fmt=marker, ms=3, color=f"C{m}", capsize=2,
                                label=("window, end" if m == 0 else "batch") if (i, j, k) == (0, 0, 0) else None)
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_xticks(range(len(result["cameras"])), [f"camera {c}" for c in result["cameras"]], fontsize=7)
        ax.set_title(f"learnt offset − truth, {label}, ±2σ", fontsize=9)
        if k == 0:
            ax.legend(fontsize=7)
        if over_time is not None:
            ax = fig.add_subplot(2, 3, k + 4)
            t, error, sigma = (np.asarray(over_time[name]) for name in ("t", "error", "sigma"))
            ax.fill_between(t, error[:, k] - 2 * sigma[:, k], error[:, k] + 2 * sigma[:, k], color="C0", alpha=0.25,
                            lw=0, label="±2σ")
            ax.plot(t, error[:, k], color="C0", lw=1, label="window's offset − truth")
            ax.axhline(0.0, color="k", lw=0.6)
            ax.set_xlabel("time (s)", fontsize=8)
            ax.set_title(f"camera 0, seed 0: {label} over the procedure", fontsize=9)
            limit = 1.2 * max(np.abs(error[:, k]).max(), 2 * sigma[len(t) // 10:, k].max())
            ax.set_ylim(-limit, limit)
            if k == 0:
                ax.legend(fontsize=7)
    fig.suptitle("Camera offset learnt without labels, simulated standard procedure", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, RESULTS, "self_calibration", quick)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="cameras 0 and 1, one seed each, no perfect camera, a few "
                                                         "MIT files")
    ap.add_argument("--seeds", type=int, default=5, help="sensor seeds per camera")
    ap.add_argument("--no-mit", action="store_true", help="skip the MIT files")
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
            r, w = rows[-1], rows[-1]["window"]
            print(f"camera {camera} seed {seed}: window {w['off']['translation_mm']:.2f} mm "
                  f"{w['off']['rotation_deg']:.2f} deg -> with the offset {w['on']['translation_mm']:.2f} mm "
                  f"{w['on']['rotation_deg']:.2f} deg (second half {w['on_second_half']['translation_mm']:.2f} mm), "
                  f"offset error {w['offset_error']['x_mm']:.2f} mm {w['offset_error']['y_mm']:.2f} mm "
                  f"{w['offset_error']['theta_deg']:.2f} deg, NEES {w['nees']:.1f}; batch "
                  f"{r['off']['translation_mm']:.2f} -> {r['on']['translation_mm']:.2f} mm, offset error "
                  f"{r['offset_error']['x_mm']:.2f} mm {r['offset_error']['y_mm']:.2f} mm "
                  f"{r['offset_error']['theta_deg']:.2f} deg, NEES {r['nees']:.1f}", flush=True)
        result["cameras"][camera] = rows
    result["summary"] = summary([r for rows in result["cameras"].values() for r in rows])
    result["over_time"] = offset_over_time(jaxpush.sim.standard_procedure("rect1", "plywood", seed=0, camera_seed=0),
                                           inverse(camera_error(0)))
    if not args.quick:
        perfect = []
        for seed in range(seeds):
            run = jaxpush.sim.standard_procedure("rect1", "plywood", seed=seed, tag_camera_sigmas=(0.0, 0.0, 0.0))
            perfect.append(one_run(run, np.zeros(3)))
        ratio = lambda *keys: (_mean(perfect, *keys, "on")["translation_mm"]  # noqa: E731
                               / _mean(perfect, *keys, "off")["translation_mm"])
        result["perfect_camera"] = {"runs": perfect, "translation_on_over_off": ratio(),
                                    "window_translation_on_over_off": ratio("window")}
        print(f"perfect camera: the offset on over off, window {ratio('window'):.3f} x, batch {ratio():.3f} x")
        result["sources"] = {}
        for label, settings in SOURCES.items():
            correction = inverse(camera_error(0))
            rows = [one_run(jaxpush.sim.standard_procedure("rect1", "plywood", seed=seed, camera_seed=0, **settings),
                            correction) for seed in range(seeds)]
            result["sources"][label] = {"runs": rows, "summary": summary(rows)}
            t = result["sources"][label]["summary"]
            print(f"camera 0, {label}: largest offset error, window {t['window']['offset_error_max']['translation_mm']:.2f}"
                  f" mm {t['window']['offset_error_max']['rotation_deg']:.2f} deg (NEES {t['window']['nees_mean']:.2f}),"
                  f" batch {t['offset_error_max']['translation_mm']:.2f} mm {t['offset_error_max']['rotation_deg']:.2f}"
                  f" deg (NEES {t['nees_mean']:.2f})")
    if not args.no_mit:
        result["mit"] = mit(args.quick)
    result["targets"] = targets(result)
    for t in result["targets"]:
        print(f"{'PASS' if t['pass'] else 'MISS'}: {t['target']} ({t['detail']})")
    s, w = result["summary"], result["summary"]["window"]
    print(f"\nwindow: {w['off']['translation_mm']:.2f} mm / {w['off']['rotation_deg']:.2f} deg without the offset, "
          f"{w['on']['translation_mm']:.2f} mm / {w['on']['rotation_deg']:.2f} deg with it (second half "
          f"{w['on_second_half']['translation_mm']:.2f} mm); largest offset error at the end "
          f"{w['offset_error_max']['translation_mm']:.2f} mm, {w['offset_error_max']['rotation_deg']:.2f} deg; mean "
          f"NEES {w['nees_mean']:.2f}")
    print(f"batch: {s['batch_off']['translation_mm']:.2f} mm / {s['batch_off']['rotation_deg']:.2f} deg without the "
          f"offset, {s['batch_on']['translation_mm']:.2f} mm / {s['batch_on']['rotation_deg']:.2f} deg with it; "
          f"largest offset error {s['offset_error_max']['translation_mm']:.2f} mm, "
          f"{s['offset_error_max']['rotation_deg']:.2f} deg; mean NEES {s['nees_mean']:.2f} (3 if consistent)")
    write_result(RESULTS, "self_calibration", args.quick, result, start)
    print(f"figure {figure(result, args.quick)}")


if __name__ == "__main__":
    main()
