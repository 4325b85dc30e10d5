"""The camera front end (issue 18): detection accuracy, occlusion, throughput, and the
standard procedure with its tag channel detected in rendered frames.

Five parts, printed and written to ``benchmarks/results/vision.json``:

(a) **Accuracy against the renderer's truth** versus distance and viewing angle: the
    simulator's tag (30 mm, on a 13 mm high object) rendered at 640 x 480 (45° field of
    view, k1 = -0.1, default noise and blur) by a camera ``d`` from the tag centre whose
    axis makes the angle ``a`` with the tag's normal (the camera on the -y side, so world y
    is the foreshortened direction); the tag at a random yaw and ±5 mm about the axis. Per
    cell: the detection rate, the error's mean and σ per axis (x, y mm; θ deg) and the σ
    that the detector's own covariance predicts.
(b) **Partly hidden tags**: the simulator's camera (0.77 m, 40°); a finger (a rod of
    radius 3-12 mm) or the gripper's box (edge aligned with the tag, or at random) placed
    over or beside the tag. A frame is *partly hidden* when the occluder covers part, not
    all, of the black square in the image (exact polygon overlap in the ideal pinhole
    image), *margin only* when it touches only the white margin that the detector also
    needs. Per class: frames, detections, wrong detections (error above the threshold,
    below).
(c) **Throughput** on one core (``cv2.setNumThreads(1)``): frames per second of
    :func:`jaxpush.vision.detect` alone and of render + detect, at 640 x 480 and
    1280 x 720 (target: ≥ 30 frames per second of detection at 640 x 480).
(d) **The standard procedure** (rect1 on plywood, ``--seeds``) with ``vision="images"``
    beside ``vision="model"`` (the parametric tag model), the same physics, fingers and
    camera (camera seed 0: its extrinsic error is 11.3, -4.8 mm, -0.57°, the same in every
    seed; the seeds change the sensor draws and the render noise, not the physics): RMSE of
    the vision baseline, the EKF, the window smoother (200) and the batch smoother, default
    parameters; then again with the camera error undone on the tag poses (what a perfect
    ``Params.camera_correction`` gives), which leaves the channels' own errors.
(e) **Tag residuals at the truth** (``jaxpush.calibration.residual_statistics``, the
    calibration issue's statistics) of the runs of (d) in both modes, beside the parametric
    model's per-frame covariance (``TagSettings``) and the estimator's noise model.

Usage: ``python benchmarks/vision.py [--quick] [--seeds N]`` (``--quick``: fewer cells,
frames and one seed; results with the suffix ``_quick``). Figure: ``vision.png`` (error σ
and detection rate against the viewing angle, one line per distance).
"""

from __future__ import annotations

import math
import os
import platform
import time
from pathlib import Path

import cv2
import jax.numpy as jnp
import numpy as np

from jaxpush import shapes
from jaxpush.calibration import residual_statistics
from jaxpush.evaluation import SimulatedLogs, format_table, over_seeds
from study import result_path, study_arguments, write_result
from jaxpush.geometry import compose, relative
from jaxpush.measurements import Measurements
from jaxpush.sim.images import ImageSettings
from jaxpush.sim.sensors import TagSettings
from jaxpush.vision import Camera, Occluder, detect, render_tag_scene

RESULTS = Path(__file__).parent / "results"
SIM = ImageSettings()  # the simulator's camera and tag
TAG, HEIGHT, TAG_ID = SIM.tag_size, SIM.tag_height, SIM.tag_id
POLY = np.asarray(shapes.get("rect1").vertices)
# a detection further off than this is wrong: 4x the worst position error and 2.5x the
# worst angle error of the same scenes rendered without the occluder (part (b) prints them:
# 0.26 mm, 1.22 deg on the 23 px tag in the quick run), so a wrong one is the occluder's doing, not noise
WRONG_MM, WRONG_DEG = 1.0, 3.0
KINDS = {"vision baseline": ("vision", {}), "EKF": ("ekf", {}), "window 200": ("window", {"size": 200}),
         "batch smoother": ("batch", {})}


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def _error(found, pose) -> np.ndarray | None:
    """(x m, y m, θ rad) error of the first detection, or None."""
    if not found:
        return None
    e = found[0].pose - pose
    e[2] = _wrap(e[2])
    return e


def camera_at(distance: float, angle_deg: float, width: int = SIM.width, height: int = SIM.height) -> Camera:
    """The simulator's lens ``distance`` (m) from the tag centre (0, 0, HEIGHT), its axis
    ``angle_deg`` from the tag's normal, on the -y side."""
    cam = Camera.looking_down(width, height, SIM.fov_deg, distance * math.cos(math.radians(angle_deg)), angle_deg,
                              distortion=SIM.distortion)
    T = cam.T_world_camera.copy()
    T[2, 3] += HEIGHT
    return cam.with_pose(T)


# ----------------------------------------------------------------------------- (a) accuracy
def accuracy(distances, angles, frames: int) -> dict:
    """Per (distance, angle) cell: detection rate, error mean and σ per axis, predicted σ."""
    cells = []
    for d in distances:
        for a in angles:
            cam = camera_at(d, a)
            rng = np.random.default_rng([int(d * 1000), int(a)])
            errors, predicted = [], []
            for _ in range(frames):
                pose = np.array([*rng.uniform(-0.005, 0.005, 2), rng.uniform(-np.pi, np.pi)])
                found = detect(render_tag_scene(cam, pose, POLY, tag_id=TAG_ID, tag_size=TAG, tag_height=HEIGHT,
                                                rng=rng), cam, tag_size=TAG, tag_height=HEIGHT, tag_id=TAG_ID)
                e = _error(found, pose)
                if e is not None:
                    errors.append(e)
                    predicted.append(np.sqrt(np.diag(found[0].covariance)))
            scale = np.array([1e3, 1e3, math.degrees(1)])
            e = np.array(errors).reshape(-1, 3) * scale
            cell = {"distance_m": d, "angle_deg": a, "frames": frames, "detected": len(errors),
                    "rate": len(errors) / frames}
            if len(errors) >= 2:
                cell.update(mean=e.mean(0).tolist(), sigma=e.std(0, ddof=1).tolist(),
                            max_abs=np.abs(e).max(0).tolist(),
                            predicted_sigma=(np.mean(predicted, axis=0) * scale).tolist())
            cells.append(cell)
    return {"units": "mean, sigma, max_abs, predicted_sigma: x mm, y mm (foreshortened), theta deg",
            "tag_size_m": TAG, "tag_height_m": HEIGHT, "camera": f"{SIM.width} x {SIM.height}, {SIM.fov_deg} deg "
            f"field of view, distortion {list(SIM.distortion)}", "cells": cells}


def print_accuracy(result):
    print("(a) detection error against the renderer's truth (30 mm tag, 640 x 480, 45 deg)")
    print(f"  {'dist m':>6} {'angle':>5} {'rate':>5}   {'mean x, y mm, th deg':>22}   {'sigma x, y mm, th deg':>22}"
          f"   {'predicted sigma':>22}")
    for c in result["cells"]:
        if "sigma" not in c:
            print(f"  {c['distance_m']:6.2f} {c['angle_deg']:5.0f} {c['rate']:5.0%}   (too few detections)")
            continue
        f = lambda v: f"{v[0]:6.3f} {v[1]:6.3f} {v[2]:6.3f}"  # noqa: E731
        print(f"  {c['distance_m']:6.2f} {c['angle_deg']:5.0f} {c['rate']:5.0%}   {f(c['mean']):>22}   "
              f"{f(c['sigma']):>22}   {f(c['predicted_sigma']):>22}")


# ----------------------------------------------------------------------------- (b) partly hidden
def _quad(camera, pose, half) -> np.ndarray:
    """The image quad (4, 2) float32 (ideal pinhole) of the square of half-side ``half`` about the tag."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    sq = np.array([[-half, half], [half, half], [half, -half], [-half, -half]])
    world = np.c_[sq @ np.array([[c, s], [-s, c]]) + pose[:2], np.full(4, HEIGHT)]
    return camera.project(world, distort=False).astype(np.float32)


def _hull(camera, occluder) -> np.ndarray:
    return cv2.convexHull(camera.project(occluder.vertices(), distort=False).astype(np.float32)).reshape(-1, 2)


def _overlap(a, b) -> float:
    """Area (px²) of the intersection of two convex polygons."""
    area, _ = cv2.intersectConvexConvex(a, b)
    return float(max(area, 0.0))


def _occluder(rng, pose):
    """A random finger or gripper box near the tag at ``pose``."""
    kind = rng.choice(["finger", "box aligned", "box turned"], p=[0.6, 0.2, 0.2])
    direction = rng.uniform(-np.pi, np.pi)
    if kind == "finger":  # mostly over the tag's edge and margin, where a detection could survive
        radius = rng.uniform(0.003, 0.012)
        r = rng.uniform(0.3 * TAG, 0.9 * TAG + radius)
        centre = pose[:2] + r * np.array([math.cos(direction), math.sin(direction)])
        return kind, Occluder.disc(centre, radius, z_high=rng.uniform(0.03, 0.12))
    yaw = pose[2] + (rng.integers(4) * np.pi / 2 if kind == "box aligned" else rng.uniform(-np.pi, np.pi))
    if kind == "box aligned":
        direction = yaw
    size = 0.1
    reach = rng.uniform(-0.8, 0.6) * TAG  # how far the box's near edge comes in past the tag's centre
    centre = pose[:2] + (size / 2 - reach) * np.array([math.cos(direction), math.sin(direction)])
    return kind, Occluder.box(centre, (size, size), yaw, 0.0, rng.uniform(0.02, 0.08))


def partly_hidden(scenes: int) -> dict:
    """Detections and wrong detections per class of occlusion, and the clean frames' worst error."""
    camera = SIM.camera()
    rng = np.random.default_rng(18)
    classes = {k: {"frames": 0, "detected": 0, "wrong": 0, "worst_mm": 0.0, "worst_deg": 0.0, "worst_shift_mm": 0.0,
                   "worst_shift_deg": 0.0} for k in ("partly hidden", "margin only", "fully hidden", "clear")}
    clean_worst = np.zeros(2)
    half_black, half_print = TAG / 2, TAG / 2 * (1 + 2 / 8)  # the black square; with its one-cell margin
    for _ in range(scenes):
        pose = np.array([*rng.uniform(-0.05, 0.05, 2), rng.uniform(-np.pi, np.pi)])
        kind, occ = _occluder(rng, pose)
        hull, black, printed = _hull(camera, occ), _quad(camera, pose, half_black), _quad(camera, pose, half_print)
        covered = _overlap(hull, black) / cv2.contourArea(black)
        if covered > 1 - 1e-6:
            name = "fully hidden"
        elif covered > 0:
            name = "partly hidden"
        elif _overlap(hull, printed) > 0:
            name = "margin only"
        else:
            name = "clear"
        seed = int(rng.integers(2**31))
        render = lambda occluders: render_tag_scene(camera, pose, POLY, tag_id=TAG_ID, tag_size=TAG,  # noqa: E731
                                                    tag_height=HEIGHT, occluders=occluders,
                                                    rng=np.random.default_rng(seed))
        e = _error(detect(render([occ]), camera, tag_size=TAG, tag_height=HEIGHT, tag_id=TAG_ID), pose)
        clean = _error(detect(render([]), camera, tag_size=TAG, tag_height=HEIGHT, tag_id=TAG_ID), pose)
        if clean is not None:
            clean_worst = np.maximum(clean_worst, [np.hypot(*clean[:2]) * 1e3, abs(math.degrees(clean[2]))])
        c = classes[name]
        c["frames"] += 1
        if e is not None:
            mm, deg = float(np.hypot(*e[:2]) * 1e3), abs(math.degrees(e[2]))
            c["detected"] += 1
            c["wrong"] += int(mm > WRONG_MM or deg > WRONG_DEG)
            c["worst_mm"], c["worst_deg"] = max(c["worst_mm"], mm), max(c["worst_deg"], deg)
            if clean is not None:  # what the occluder moved the detection by (same noise, same pose)
                shift = e - clean
                c["worst_shift_mm"] = max(c["worst_shift_mm"], float(np.hypot(*shift[:2]) * 1e3))
                c["worst_shift_deg"] = max(c["worst_shift_deg"], abs(math.degrees(_wrap(shift[2]))))
    for c in classes.values():
        c["detection_rate"] = c["detected"] / c["frames"] if c["frames"] else None
    return {"classes": classes, "wrong_threshold": {"mm": WRONG_MM, "deg": WRONG_DEG},
            "clean_worst": {"mm": float(clean_worst[0]), "deg": float(clean_worst[1])}, "scenes": scenes}


def print_partly_hidden(result):
    w = result["clean_worst"]
    print(f"\n(b) occluded tags (the simulator's camera); wrong = off by > {WRONG_MM} mm or > {WRONG_DEG} deg "
          f"(the same scenes without the occluder: worst {w['mm']:.2f} mm, {w['deg']:.2f} deg)")
    print(f"  {'class':<14} {'frames':>6} {'detected':>9} {'wrong':>6} {'worst mm':>9} {'worst deg':>9}"
          f"   {'moved by the occluder: mm, deg':>30}")
    for name, c in result["classes"].items():
        print(f"  {name:<14} {c['frames']:6d} {c['detected']:9d} {c['wrong']:6d} {c['worst_mm']:9.2f} "
              f"{c['worst_deg']:9.2f}   {c['worst_shift_mm']:22.2f} {c['worst_shift_deg']:7.2f}")


# ----------------------------------------------------------------------------- (c) throughput
def throughput(frames: int) -> dict:
    """Frames per second (median per-frame time) of detect alone and of render + detect, one core."""
    cv2.setNumThreads(1)
    out = {}
    for width, height in ((640, 480), (1280, 720)):
        cam = SIM.camera() if (width, height) == (SIM.width, SIM.height) else ImageSettings(width=width,
                                                                                            height=height).camera()
        rng = np.random.default_rng(width)
        render_s, detect_s, seen = [], [], 0
        for _ in range(frames):
            pose = np.array([*rng.uniform(-0.05, 0.05, 2), rng.uniform(-np.pi, np.pi)])
            start = time.perf_counter()
            image = render_tag_scene(cam, pose, POLY, tag_id=TAG_ID, tag_size=TAG, tag_height=HEIGHT, rng=rng)
            middle = time.perf_counter()
            seen += bool(detect(image, cam, tag_size=TAG, tag_height=HEIGHT, tag_id=TAG_ID))
            end = time.perf_counter()
            render_s.append(middle - start)
            detect_s.append(end - middle)
        d, rd = float(np.median(detect_s)), float(np.median(np.add(render_s, detect_s)))
        out[f"{width}x{height}"] = {"detect_ms": 1e3 * d, "detect_fps": 1 / d, "render_detect_ms": 1e3 * rd,
                                    "render_detect_fps": 1 / rd, "frames": frames, "detected": seen}
    out["load_average"] = list(os.getloadavg())
    out["cpu"] = platform.processor() or platform.machine()
    return out


def print_throughput(result):
    print(f"\n(c) throughput, one core (load average {result['load_average'][0]:.1f} while measured)")
    for size in ("640x480", "1280x720"):
        r = result[size]
        print(f"  {size:>9}: detect {r['detect_ms']:5.1f} ms ({r['detect_fps']:5.0f} fps); render + detect "
              f"{r['render_detect_ms']:5.1f} ms ({r['render_detect_fps']:4.0f} fps); tag found in "
              f"{r['detected']}/{r['frames']}")


# ----------------------------------------------------------------------------- (d), (e) the procedure
def camera_corrected(run, meas, params) -> Measurements:
    """``meas`` with the run's camera error (``run.settings["drawn"]["camera"]``) undone on its
    tag poses (E⁻¹ ∘ tag, yaw kept unwrapped)."""
    undo = relative(jnp.asarray(run.settings["drawn"]["camera"], jnp.float64), jnp.zeros(3))
    pose = jnp.where(meas.vision_valid[:, None], compose(undo, meas.vision_pose), meas.vision_pose)
    return Measurements(pose, meas.vision_valid, meas.finger_pos, meas.finger_force, meas.contact)


def procedure(logs: SimulatedLogs, seeds) -> dict:
    rows, corrected, drawn = {}, {}, {}
    for vision in ("model", "images"):
        start = time.perf_counter()
        found, _ = over_seeds(logs, KINDS, seeds, vision=vision)
        rows.update({f"{name} ({vision})": s for name, s in found.items()})
        found, _ = over_seeds(logs, KINDS, seeds, transform=camera_corrected, vision=vision)
        corrected.update({f"{name} ({vision})": s for name, s in found.items()})
        runs = [logs.get("rect1", "plywood", seed, vision=vision)[0] for seed in seeds]
        drawn[vision] = {"frames_delivered": [r.settings["drawn"]["tag"]["frames_delivered"] for r in runs],
                         "frames_captured": [r.settings["drawn"]["tag"]["frames_captured"] for r in runs],
                         "seconds": time.perf_counter() - start}
    return {"rows": rows, "camera_corrected": corrected, "tag_frames": drawn}


def residuals(logs: SimulatedLogs, seeds) -> dict:
    out = {}
    scale = np.array([1e3, 1e3, math.degrees(1)])
    for vision in ("model", "images"):
        runs = [logs.get("rect1", "plywood", seed, vision=vision)[0] for seed in seeds]
        stats = residual_statistics(runs, runs[0].default_params())["vision"]
        out[vision] = {"count": stats.count, "mean": (stats.mean * scale).tolist(),
                       "sigmas": (stats.sigmas * scale).tolist(), "correlation": stats.correlation.tolist(),
                       "excess_kurtosis": stats.excess_kurtosis.tolist()}
    model = TagSettings().covariance()
    params = logs.get("rect1", "plywood", seeds[0])[0].default_params()
    R = np.asarray(params.vision.sqrt_info)
    estimator = np.linalg.inv(R.T @ R)
    out["parametric_per_frame_sigmas"] = (np.sqrt(np.diag(model)) * scale).tolist()
    out["estimator_noise_model_sigmas"] = (np.sqrt(np.diag(estimator)) * scale).tolist()
    out["units"] = "x mm, y mm, theta deg; residual = tag pose on its tick - truth at the tick (latency, camera error)"
    return out


def print_residuals(result):
    print("\n(e) tag residuals at the truth (residual_statistics(...)['vision']), x mm, y mm, theta deg")
    f = lambda v: f"{v[0]:6.2f} {v[1]:6.2f} {v[2]:6.2f}"  # noqa: E731
    for vision in ("model", "images"):
        r = result[vision]
        print(f"  {vision:<7} n {r['count']:5d}   mean {f(r['mean'])}   sigma {f(r['sigmas'])}")
    print(f"  the parametric model's per-frame sigma  {f(result['parametric_per_frame_sigmas'])}")
    print(f"  the estimator's noise model sigma       {f(result['estimator_noise_model_sigmas'])}")


# ----------------------------------------------------------------------------- figure
def plot(path, result):
    """The figure of part (a)'s ``result`` (also from a written JSON: ``plot(path, json["accuracy"])``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cells = result["cells"]
    distances = sorted({c["distance_m"] for c in cells})
    fig, axes = plt.subplots(1, 4, figsize=(17, 4))
    titles = ("x error (across the view), mm", "y error (foreshortened), mm", "θ error, deg", "detection rate")
    colours = plt.cm.viridis(np.linspace(0, 0.9, len(distances)))
    for d, colour in zip(distances, colours):
        row = [c for c in cells if c["distance_m"] == d]
        angles = [c["angle_deg"] for c in row]
        for k in range(3):
            ok = [c for c in row if "sigma" in c]
            axes[k].plot([c["angle_deg"] for c in ok], [c["sigma"][k] for c in ok], "o-", color=colour,
                         label=f"σ, {d:.1f} m")
            axes[k].plot([c["angle_deg"] for c in ok], [abs(c["mean"][k]) for c in ok], "x", color=colour,
                         alpha=0.6)
            axes[k].plot([c["angle_deg"] for c in ok], [c["predicted_sigma"][k] for c in ok], "--", color=colour,
                         alpha=0.5)
        axes[3].plot(angles, [c["rate"] for c in row], "o-", color=colour, label=f"{d:.1f} m")
    for ax, title in zip(axes, titles):
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("viewing angle from the tag's normal (deg)")
        ax.grid(alpha=0.3, which="both")
        if ax is not axes[3]:
            ax.set_yscale("log")
    axes[0].legend(fontsize=8, title="solid: σ; ×: |mean|;\ndashed: σ the detector predicts", title_fontsize=8)
    axes[3].legend(fontsize=8, title="distance")
    axes[3].set_ylim(-0.05, 1.05)
    fig.suptitle(f"Tag detection error against the renderer's truth ({TAG * 1e3:.0f} mm tag, "
                 f"{SIM.width} x {SIM.height}, {SIM.fov_deg:.0f}° field of view)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(f"figure: {path}")


def main(argv=None):
    args = study_arguments(__doc__, "fewer cells and frames, one seed (about 2 minutes)", argv, seeds=3,
                           quick_seeds=1)
    start = time.perf_counter()
    cv2.setNumThreads(1)
    if args.quick:
        distances, angles, frames, scenes, fps_frames = (0.4, 0.8), (0, 30, 60), 10, 120, 20
    else:
        distances, angles, frames, scenes, fps_frames = (0.4, 0.6, 0.8, 1.0), (0, 15, 30, 45, 60, 70), 24, 400, 60
    result = {"seeds": args.seed_list, "ticks": args.ticks, "quick": args.quick}
    result["accuracy"] = accuracy(distances, angles, frames)
    print_accuracy(result["accuracy"])
    plot(result_path(RESULTS, "vision", args.quick, ".png"), result["accuracy"])
    result["partly_hidden"] = partly_hidden(scenes)
    print_partly_hidden(result["partly_hidden"])
    result["throughput"] = throughput(fps_frames)
    print_throughput(result["throughput"])
    print(f"\n(d) the standard procedure, rect1/plywood, seeds {args.seed_list}, {args.ticks} ticks...", flush=True)
    logs = SimulatedLogs(args.ticks)
    result["procedure"] = procedure(logs, args.seed_list)
    print(format_table("  RMSE, default parameters (tag channel: model = parametric, images = rendered frames)",
                       result["procedure"]["rows"]))
    print(format_table("  RMSE, the camera error undone on the tag poses", result["procedure"]["camera_corrected"]))
    for vision, d in result["procedure"]["tag_frames"].items():
        print(f"  {vision}: tag frames delivered {d['frames_delivered']} of {d['frames_captured']} "
              f"({d['seconds']:.0f} s, simulation and estimators)")
    result["residuals"] = residuals(logs, args.seed_list)
    print_residuals(result["residuals"])
    hidden = result["partly_hidden"]["classes"]
    result["targets"] = {
        "detect_fps_640x480_at_least_30": result["throughput"]["640x480"]["detect_fps"] >= 30,
        "no_wrong_pose_partly_hidden": hidden["partly hidden"]["wrong"] + hidden["margin only"]["wrong"] == 0,
    }
    print("targets: " + ", ".join(f"{k} {'PASS' if v else 'MISS'}" for k, v in result["targets"].items()))
    write_result(RESULTS, "vision", args.quick, result, start)


if __name__ == "__main__":
    main()
