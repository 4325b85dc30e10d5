"""Why the window smoother stops near 0.6-0.7x the vision baseline on the real pushes.

Five measurements on the hex, ellip1 and ellip3 files of the MIT pushing dataset, with the
tag channel synthesised from motion capture as in ``benchmarks/real.py``:

1. **Where the error goes.** Each run's synthetic tag carries a constant calibration bias
   (``TagSettings.bias_sigmas``, 4.5 mm per axis). Contact pins the object along the contact
   normal; along the tangent only the motion model says anything. Per run: the tag bias and
   the window's mean error over the log, each resolved along the mean contact normal and
   tangent (outward normal of the polygon at the finger, at the true poses, averaged over the
   ticks in contact), and the RMS of the window's error about its own mean.
2. **The same runs without the bias** (``TagSettings(bias_sigmas=(0, 0, 0))``): RMSE of vision,
   window 200 and batch, and the window/vision ratio.
3. **The best parameters for the window.** A grid over the multipliers of ``c``, the motion
   weight and the contact weight (``NoiseModel.scaled``); per grid point the
   window's translation RMSE on the fit half (even files, tag seeds 500+) and on the held-out
   half (odd files, seeds 900+). The point best on
   the fit half is reported with its held-out figures.
4. **How far the sensed force tilts from the surface normal** at the true poses, over the
   ticks in contact: the contact cost's ``B − A`` rows assume the force is along the normal
   (B = p − r·f̂), so pusher–object friction, which tilts it by up to atan(μ), moves B along
   the boundary by about r·sin(tilt), and the estimator turns the object to make up for it.
   Per file: mean signed tilt, mean |tilt| (deg).
5. **The window with the ``B − A`` rows off** (their square-root information zeroed, the
   signed-distance row kept), on the runs of part 1, against the default.

What it found is written up in ``docs/findings.md``.

Usage: ``python experiments/real_floor.py [--quick] [--seeds K]``; writes
``experiments/results/real_floor.json`` and ``real_floor.png`` (``--quick``: hex only, a 2x2x2
grid, written to ``real_floor_quick.json`` / ``real_floor_quick.png``).
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import jaxpush
import jaxpush.io as jio
from jaxpush.evaluation import batch_errors, batched_estimators, estimate_all, load_mitpush_batch, pad, padded_length
from jaxpush.geometry import rotate, to_object
from jaxpush.sim.sensors import TagSettings

DATA = jio.mitpush_dir("abs")
RESULTS = Path(__file__).parent / "results"
SHAPES = ("hex", "ellip1", "ellip3")
KINDS = {"vision": ("vision", {}), "window200": ("window", {"size": 200}), "batch": ("batch", {})}

GRID = {"pressure_constant": (0.5, 0.65, 0.8, 1.0), "motion": (0.05, 0.2, 1.0), "contact": (0.25, 0.5, 1.0)}
QUICK_GRID = {"pressure_constant": (0.65, 1.0), "motion": (0.2, 1.0), "contact": (0.5, 1.0)}


def normals_at_finger(run):
    """Outward normal (T, 2) of the polygon at the finger, world frame, at the true poses."""
    truth = jnp.asarray(run.truth)
    local = jax.vmap(to_object)(truth, run.measurements.finger_pos[:, 0])
    return np.asarray(rotate(truth[:, 2], run.shape.outward_normal(local)))


def contact_frame(normals, contact):
    """Mean of ``normals`` (T, 2) over the ``contact`` ticks (T,) bool, normalised, and the
    tangent (2,) a quarter turn from it."""
    normal = normals[contact].mean(0)
    normal /= np.linalg.norm(normal)
    return normal, np.array([-normal[1], normal[0]])


def error_split(run, params, seed, tag):
    """One run: RMSE of vision, window 200 and batch, and the bias / mean-error split."""
    T = len(run)
    meas = pad(run.measurements.with_contact(params.contact_threshold), padded_length(T))
    poses = estimate_all(meas, run.shape, params, KINDS, T)
    row = {"file": run.name, "shape": run.shape.name, "seed": seed, "ticks": T,
           **{k: jaxpush.metrics.rmse(poses[k], run.truth).trans_rmse_mm for k in ("vision", "window200", "batch")}}
    contact = np.asarray(meas.contact[:T, 0])
    row["contact_fraction"] = float(contact.mean())
    if tag.bias_sigmas == (0.0, 0.0, 0.0) or not contact.any():
        return row
    normals = normals_at_finger(run)
    tilt = force_tilt_deg(normals, run.measurements.finger_force[:, 0], contact)
    row.update(force_tilt_mean_deg=float(tilt.mean()), force_tilt_abs_deg=float(np.abs(tilt).mean()))
    window = jaxpush.WindowEstimator(run.shape, without_b_minus_a(params), size=200, iterations=2)
    no_ba = np.asarray(window.run(meas))[:T]
    e = jaxpush.metrics.rmse(no_ba, run.truth)
    row["window200_no_b_minus_a"] = e.trans_rmse_mm
    row["window200_rot_deg"] = jaxpush.metrics.rmse(poses["window200"], run.truth).rot_rmse_deg
    row["window200_no_b_minus_a_rot_deg"] = e.rot_rmse_deg
    row["vision_rot_deg"] = jaxpush.metrics.rmse(poses["vision"], run.truth).rot_rmse_deg
    normal, tangent = contact_frame(normals, contact)
    bias = 1e3 * np.asarray(run.settings["tag"]["bias"][:2])
    err = 1e3 * (poses["window200"][:, :2] - run.truth[:, :2])
    mean = err.mean(0)
    row.update(bias_tangent_mm=float(bias @ tangent), bias_normal_mm=float(bias @ normal),
               window_mean_tangent_mm=float(mean @ tangent), window_mean_normal_mm=float(mean @ normal),
               window_about_mean_mm=float(np.sqrt(np.mean(np.sum((err - mean) ** 2, 1)))))
    return row


def force_tilt_deg(normals, force, contact):
    """Signed angle (deg) from the outward ``normals`` (T, 2) to the sensed ``force`` on the
    finger (T, 2), at the ``contact`` ticks (T,) bool: zero for a frictionless contact."""
    n, f = normals[contact], np.asarray(force)[contact]
    return np.degrees(np.arctan2(n[:, 0] * f[:, 1] - n[:, 1] * f[:, 0], np.sum(n * f, 1)))


def without_b_minus_a(params):
    """``params`` with the contact cost's two ``B − A`` rows off (signed-distance row kept).

    A singular weight, which ``NoiseModel`` refuses, so it is set past the constructor."""
    return eqx.tree_at(lambda p: p.contact.sqrt_info, params, params.contact.sqrt_info.at[:2].set(0.0))


def rms(rows, key):
    return float(np.sqrt(np.mean([r[key] ** 2 for r in rows])))


def split_summary(rows):
    """Per shape: mean RMSEs and ratio, and (with a bias) the RMS of each split component."""
    out = {}
    for shape in sorted({r["shape"] for r in rows}):
        sel = [r for r in rows if r["shape"] == shape]
        s = {k: float(np.mean([r[k] for r in sel])) for k in ("vision", "window200", "batch")}
        s["runs"] = len(sel)
        s["window_over_vision"] = s["window200"] / s["vision"]
        if "bias_tangent_mm" in sel[0]:
            for k in ("bias_tangent_mm", "bias_normal_mm", "window_mean_tangent_mm", "window_mean_normal_mm",
                      "window_about_mean_mm"):
                s[f"rms_{k}"] = rms(sel, k)
            s["tangent_same_sign"] = float(np.mean([r["bias_tangent_mm"] * r["window_mean_tangent_mm"] > 0
                                                    for r in sel]))
            for k in ("force_tilt_abs_deg", "window200_no_b_minus_a", "window200_rot_deg",
                      "window200_no_b_minus_a_rot_deg", "vision_rot_deg"):
                s[k] = float(np.mean([r[k] for r in sel]))
            s["force_tilt_file_mean_range_deg"] = [float(min(r["force_tilt_mean_deg"] for r in sel)),
                                                   float(max(r["force_tilt_mean_deg"] for r in sel))]
            t = np.array([[r["bias_tangent_mm"], r["window_mean_tangent_mm"]] for r in sel])
            s["tangent_slope"] = float(np.sum(t[:, 0] * t[:, 1]) / np.sum(t[:, 0] ** 2))  # mean error per mm of bias
        out[shape] = s
    return out


def sweep(shape_name, data, grid):
    """Window translation RMSE over the grid on the fit and held-out halves (calibration.py's split)."""
    files = jio.mitpush_files(data, [shape_name])
    fit_runs, fit = load_mitpush_batch(files[0::2], 500)
    test_runs, test = load_mitpush_batch(files[1::2], 900)
    base = fit_runs[0].default_params()
    window = {"window200": batched_estimators(fit_runs[0].shape)["window200"]}
    points = []
    for c, motion, contact in itertools.product(*grid.values()):
        p = base.replace(contact=base.contact.scaled(contact), motion=base.motion.scaled(motion),
                         pressure_constant=base.pressure_constant * c)
        point = {"pressure_constant": c, "motion": motion, "contact": contact}
        for half, runs, meas in (("fit", fit_runs, fit.meas), ("held_out", test_runs, test.meas)):
            e = batch_errors(runs, meas, window, p)
            point[half] = {"window_trans_mm": float(e["window200"][:, 0].mean()),
                           "window_rot_deg": float(e["window200"][:, 1].mean()),
                           "vision_trans_mm": float(e["vision"][:, 0].mean())}
            point[half]["ratio"] = point[half]["window_trans_mm"] / point[half]["vision_trans_mm"]
        points.append(point)
        print(f"  c x{c:<5g} motion x{motion:<5g} contact x{contact:<5g}: window/vision fit "
              f"{point['fit']['ratio']:.2f} ({point['fit']['window_rot_deg']:.1f} deg), held out "
              f"{point['held_out']['ratio']:.2f} ({point['held_out']['window_rot_deg']:.1f} deg)", flush=True)
    default = next(p for p in points if p["pressure_constant"] == p["motion"] == p["contact"] == 1.0)
    best = min(points, key=lambda p: p["fit"]["ratio"])
    return {"fit_files": len(fit_runs), "held_out_files": len(test_runs), "points": points,
            "default": default, "best_on_fit": best}


def plot(rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4.4), sharex=True, sharey=True)
    for ax, part in zip(axes, ("tangent", "normal")):
        for shape, marker in zip(SHAPES, "o^s"):
            sel = [r for r in rows if r["shape"] == shape and "bias_tangent_mm" in r]
            if not sel:
                continue
            ax.plot([r[f"bias_{part}_mm"] for r in sel], [r[f"window_mean_{part}_mm"] for r in sel], marker,
                    ls="none", ms=5, alpha=0.7, label=shape)
        lim = 14
        ax.plot([-lim, lim], [-lim, lim], "k--", lw=0.8, label="error = bias")
        ax.axhline(0, color="0.6", lw=0.6)
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
        ax.set_xlabel(f"tag bias along the contact {part} (mm)")
        ax.set_title(f"along the contact {part}")
    axes[0].set_ylabel("window 200: mean error over the push (mm)")
    axes[0].legend(fontsize=8, loc="upper left")
    fig.suptitle("Real pushes, synthetic tag: the tag's bias passes into the estimate along the tangent only")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="hex only, a 2x2x2 grid (about 2 minutes)")
    ap.add_argument("--seeds", type=int, default=1, help="tag draws per file for parts 1 and 2 (default 1)")
    ap.add_argument("--data", type=Path, default=DATA)
    args = ap.parse_args(argv)
    if not args.data.is_dir():
        raise SystemExit(f"data folder not found: {args.data}")
    shapes = ("hex",) if args.quick else SHAPES
    start = time.perf_counter()
    files = jio.mitpush_files(args.data, shapes)
    split = {}
    for label, tag in (("with_bias", TagSettings()), ("without_bias", TagSettings(bias_sigmas=(0.0, 0.0, 0.0)))):
        rows = []
        for i, path in enumerate(files):
            for rep in range(args.seeds):
                seed = 1000 * rep + i  # the tag draws of real.py
                run = jio.read_mitpush(path, vision_seed=seed, tag_settings=tag)
                rows.append(error_split(run, run.default_params(), seed, tag))
        split[label] = {"summary": split_summary(rows), "runs": rows}
        print(f"\n{label.replace('_', ' ')} (mean RMSE over {len(rows)} runs, mm):")
        for shape, s in split[label]["summary"].items():
            line = (f"  {shape:7s} vision {s['vision']:5.2f}  window {s['window200']:5.2f} "
                    f"(x{s['window_over_vision']:.2f})  batch {s['batch']:5.2f}")
            if "rms_bias_tangent_mm" in s:
                line += (f" | RMS tag bias tangent {s['rms_bias_tangent_mm']:.2f} normal {s['rms_bias_normal_mm']:.2f};"
                         f" window mean error tangent {s['rms_window_mean_tangent_mm']:.2f} normal "
                         f"{s['rms_window_mean_normal_mm']:.2f} (tangent: same sign as the bias in "
                         f"{100 * s['tangent_same_sign']:.0f} %, slope {s['tangent_slope']:.2f});"
                         f" about its mean {s['rms_window_about_mean_mm']:.2f}")
            print(line, flush=True)
            if "force_tilt_abs_deg" in s:
                lo, hi = s["force_tilt_file_mean_range_deg"]
                print(f"          force tilt from the normal: mean |tilt| {s['force_tilt_abs_deg']:.1f} deg, per-file "
                      f"mean {lo:+.1f}..{hi:+.1f} deg; window without the B - A rows {s['window200_no_b_minus_a']:.2f} mm "
                      f"{s['window200_no_b_minus_a_rot_deg']:.2f} deg (default {s['window200']:.2f} mm "
                      f"{s['window200_rot_deg']:.2f} deg, vision {s['vision_rot_deg']:.2f} deg)", flush=True)

    grids = {}
    for shape in shapes:
        print(f"\n{shape}: grid over the multipliers (window 200, translation RMSE / vision's)", flush=True)
        grids[shape] = sweep(shape, args.data, QUICK_GRID if args.quick else GRID)
        b, d = grids[shape]["best_on_fit"], grids[shape]["default"]
        print(f"  default: fit x{d['fit']['ratio']:.2f}, held out x{d['held_out']['ratio']:.2f}; best on the fit "
              f"half (c x{b['pressure_constant']:g}, motion x{b['motion']:g}, contact x{b['contact']:g}): fit "
              f"x{b['fit']['ratio']:.2f}, held out x{b['held_out']['ratio']:.2f}")

    elapsed = time.perf_counter() - start
    print(f"\ntotal {elapsed:.0f} s")
    stem = "real_floor_quick" if args.quick else "real_floor"
    out = {"quick": args.quick, "seeds": args.seeds, "jax": jax.__version__, "elapsed_s": elapsed,
           "vision": "synthesised 30 Hz tag, jaxpush.sim.sensors.TagSettings (bias off in 'without_bias')",
           "params": "run.default_params(); the grid scales its contact and motion models and c",
           "error_split": split, "grid": grids}
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"{stem}.json").write_text(json.dumps(out, indent=1))
    plot(split["with_bias"]["runs"], RESULTS / f"{stem}.png")
    print(f"written {RESULTS / (stem + '.json')} and {stem}.png")


if __name__ == "__main__":
    main()
