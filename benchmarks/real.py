"""Accuracy on real pushes: the MIT pushing dataset (hex, ellip1, ellip3) with a synthesised tag.

For every file (read with :func:`jaxpush.io.read_mitpush`, default parameters from
``run.default_params()``): translation (mm) and rotation (deg) RMSE of the vision baseline,
the EKF, the window smoother (N = 200) and the batch smoother, with all costs and with the
contact and motion costs off (vision + stationary prior only: every contact flag False,
which zeroes both costs exactly). Per shape: mean and standard deviation over files.

Residuals of each cost at the ground-truth poses (the paper's Fig. 7): vision (the
synthetic tag, so only a check), contact and motion at the ticks in contact, stationary
prior at every link; mean and standard deviation per component, raw and whitened by the
default noise model, with a histogram and a normal QQ plot of the whitened residuals.

Also: how the contact threshold fares against the real force noise (contact flagged while
the pusher is clearly off the object, and missed while it touches), for 0.4 N (the
default) and 1.0 N.

Logs are padded with empty ticks (no tag, no force; :func:`jaxpush.evaluation.pad`) to a
multiple of 200 ticks so that the jitted estimators compile once per shape and length
bucket; trailing empty ticks leave the filters' estimates of the real ticks unchanged (they
are causal) and in the batch smoother only add a zero-residual prior chain. The script
measures the batch smoother's change on the first file (``padding_check_mm``).

Usage: ``python benchmarks/real.py [--quick] [--seeds K]``; writes
``benchmarks/results/real.json`` and ``benchmarks/results/real_*.png`` (``--quick``: the same
files under ``benchmarks/results/quick/``, so that it never overwrites the full figures).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxpush
import jaxpush.io as jio
from jaxpush.calibration import residuals_at_truth
from jaxpush.evaluation import estimate_all, pad, padded_length, without_touch

DATA = jio.mitpush_dir("abs")  # $JAXPUSH_DATA, else ../shared/data; or --data
RESULTS = Path(__file__).parent / "results"
SHAPES = ("hex", "ellip1", "ellip3")
KINDS = {"vision": ("vision", {}), "ekf": ("ekf", {}), "window200": ("window", {"size": 200}), "batch": ("batch", {})}
ESTIMATORS = tuple(KINDS)


def object_frame(run):
    c, s = np.cos(run.truth[:, 2]), np.sin(run.truth[:, 2])
    rel = np.asarray(run.measurements.finger_pos[:, 0]) - run.truth[:, :2]
    return np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]], -1)


def whitened_residuals_at_truth(run, params):
    """Raw and whitened residuals of the four costs at the true poses, where each cost is active
    (:func:`jaxpush.calibration.residuals_at_truth`); the paper form's identically zero third
    motion row is dropped."""
    pairs = residuals_at_truth(run, params)
    raw = {k: v[0] for k, v in pairs.items()}
    white = {k: v[1] for k, v in pairs.items()}
    if params.motion_form == "paper":
        raw["motion"], white["motion"] = raw["motion"][:, :2], white["motion"][:, :2]
    return raw, white


def contact_threshold_check(run, thresholds=(0.4, 1.0)):
    """Contact flagged while the pusher centre is > 5 mm beyond touching the polygon, and missed
    while it is within 2.5 mm (the polygon-to-pusher offset varies by about +-1.5 mm between files)."""
    gap = np.asarray(run.shape.signed_distance(object_frame(run))) - run.finger_radius
    force = np.linalg.norm(np.asarray(run.measurements.finger_force[:, 0]), axis=1)
    off, on = gap > 5e-3, gap < 2.5e-3
    out = {"ticks_off": int(off.sum()), "ticks_touching": int(on.sum()),
           "force_off_p99_N": float(np.percentile(force[off], 99)) if off.any() else None}
    for tau in thresholds:
        out[f"false_{tau:g}N"] = int(np.sum(off & (force >= tau)))
        out[f"missed_{tau:g}N"] = int(np.sum(on & (force < tau)))
    return out


def stats(a):
    return {"mean": a.mean(0).tolist(), "std": a.std(0).tolist(), "n": int(len(a))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="2 hex and 1 ellip1 file (< 3 min)")
    ap.add_argument("--seeds", type=int, default=1, help="synthetic tag draws per file (default 1)")
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    if args.quick and args.out == RESULTS:
        args.out = RESULTS / "quick"
    if not args.data.is_dir():
        raise SystemExit(f"data folder not found: {args.data}")
    files = jio.mitpush_files(args.data, SHAPES)
    if args.quick:
        files = [f for f in files if "shape=hex" in f.name][:2] + [f for f in files if "shape=ellip1" in f.name][:1]
    args.out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()

    rows, residuals, thresholds, padding_check = [], {}, [], None
    for i, path in enumerate(files):
        for rep in range(args.seeds):
            seed = 1000 * rep + i  # a different tag (and tag bias) per file
            run = jio.read_mitpush(path, vision_seed=seed)
            params = run.default_params()
            T = len(run)
            # explicit contact flags in both variants: one pytree structure, one compilation
            meas = pad(run.measurements.with_contact(params.contact_threshold), padded_length(T))
            t0 = time.perf_counter()
            full = estimate_all(meas, run.shape, params, KINDS, T)
            off = estimate_all(without_touch(meas), run.shape, params, KINDS, T)
            if padding_check is None:  # trailing empty ticks must not change the batch estimate (filters: causal)
                ref = np.asarray(jaxpush.smooth(run.measurements.with_contact(params.contact_threshold), run.shape,
                                                params).poses)
                padding_check = {"batch_xy_mm": float(1e3 * np.max(np.abs(ref[:, :2] - full["batch"][:, :2]))),
                                 "batch_theta_deg": float(np.degrees(np.max(np.abs(ref[:, 2] - full["batch"][:, 2]))))}
            row = {"file": path.name, "shape": run.shape.name, "seed": seed, "rep": rep, "ticks": T,
                   "seconds": time.perf_counter() - t0}
            for label, est in (("", full), ("touch_off/", off)):
                for k, poses in est.items():
                    if label and k == "vision":
                        continue
                    e = jaxpush.metrics.rmse(poses, run.truth)
                    row[label + k] = {"trans_mm": e.trans_rmse_mm, "rot_deg": e.rot_rmse_deg}
            rows.append(row)
            print(f"[{i + 1}/{len(files)}] {run.name} seed {seed} ({T} ticks, {row['seconds']:.1f} s): "
                  + ", ".join(f"{k} {row[k]['trans_mm']:.1f} mm {row[k]['rot_deg']:.1f} deg" for k in ESTIMATORS),
                  flush=True)
            if rep == 0:
                raw, white = whitened_residuals_at_truth(run, params)
                for cost in raw:
                    r = residuals.setdefault(run.shape.name, {}).setdefault(cost, {"raw": [], "white": []})
                    r["raw"].append(raw[cost])
                    r["white"].append(white[cost])
                thresholds.append({"file": path.name, "shape": run.shape.name, **contact_threshold_check(run)})

    summary = {}
    for shape in SHAPES:
        sel = [r for r in rows if r["shape"] == shape]
        if not sel:
            continue
        summary[shape] = {"files": len({r["file"] for r in sel}), "runs": len(sel)}
        for key in [k for k in sel[0] if isinstance(sel[0][k], dict)]:
            tr = np.array([r[key]["trans_mm"] for r in sel])
            ro = np.array([r[key]["rot_deg"] for r in sel])
            summary[shape][key] = {"trans_mm_mean": tr.mean(), "trans_mm_std": tr.std(),
                                   "rot_deg_mean": ro.mean(), "rot_deg_std": ro.std()}

    residual_stats = {}
    units = {"vision": ("mm", "mm", "deg"), "contact": ("mm", "mm", "mm"), "motion": ("N m^2", "N m^2"),
             "stationary": ("mm", "mm", "deg")}
    scale = {"mm": 1e3, "deg": 180 / np.pi, "N m^2": 1.0}
    for shape, costs in residuals.items():
        residual_stats[shape] = {}
        for cost, r in costs.items():
            raw, white = np.concatenate(r["raw"]), np.concatenate(r["white"])
            s = np.array([scale[u] for u in units[cost]])
            residual_stats[shape][cost] = {"units": units[cost], "raw": stats(raw * s), "whitened": stats(white)}

    print(f"\npadding check (max |difference| of x, y over the real ticks, mm): {padding_check}")
    print("\nper shape, mean ± std over runs of the RMSE (translation mm, rotation deg):")
    keys = list(ESTIMATORS) + [f"touch_off/{k}" for k in ESTIMATORS[1:]]
    print(f"{'':8s}" + "".join(f"{k:>24s}" for k in keys))
    for shape, s in summary.items():
        print(f"{shape:8s}" + "".join(f"{s[k]['trans_mm_mean']:6.1f}±{s[k]['trans_mm_std']:4.1f} "
                                       f"{s[k]['rot_deg_mean']:5.1f}±{s[k]['rot_deg_std']:4.1f}" for k in keys))
    print("\nresiduals at the true poses, whitened std per component (1 = the noise model fits):")
    for shape, costs in residual_stats.items():
        print(f"  {shape:7s} " + "  ".join(f"{c}: " + ", ".join(f"{v:.2f}" for v in d["whitened"]["std"])
                                          for c, d in costs.items()))
    print("\ncontact threshold against the real force (ticks with the pusher > 5 mm off / within 2.5 mm):")
    for shape in SHAPES:
        sel = [t for t in thresholds if t["shape"] == shape]
        if sel:
            tot = {k: sum(t[k] for t in sel) for k in sel[0] if k.startswith(("false", "missed", "ticks"))}
            print(f"  {shape:7s} {tot}")
    elapsed = time.perf_counter() - start
    print(f"\ntotal {elapsed:.0f} s")

    out = {"quick": args.quick, "seeds": args.seeds, "machine": platform.platform(), "jax": jax.__version__,
           "params": "run.default_params() (Params.default with finger radius 4.75 mm, contact threshold 0.4 N)",
           "vision": "synthesised 30 Hz tag, jaxpush.sim.sensors.TagSettings() defaults, vision_seed 1000 * rep + file index",
           "elapsed_s": elapsed, "padding_check_mm": padding_check, "summary": summary, "runs": rows,
           "residuals_at_truth": residual_stats, "contact_threshold": thresholds}
    (args.out / "real.json").write_text(json.dumps(out, indent=1, default=float))
    plot(summary, residuals, args.out)


def plot(summary, residuals, out):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = list(ESTIMATORS) + [f"touch_off/{k}" for k in ESTIMATORS[1:]]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    shapes = list(summary)
    width = 0.8 / len(keys)
    for j, (metric, label) in enumerate((("trans_mm", "translation RMSE (mm)"), ("rot_deg", "rotation RMSE (deg)"))):
        ax = axes[j]
        for i, k in enumerate(keys):
            m = [summary[s][k][f"{metric}_mean"] for s in shapes]
            e = [summary[s][k][f"{metric}_std"] for s in shapes]
            ax.bar(np.arange(len(shapes)) + (i - len(keys) / 2 + 0.5) * width, m, width, yerr=e, capsize=2,
                   label=k.replace("touch_off/", "no touch: "), hatch="//" if "touch_off" in k else None)
        ax.set_xticks(np.arange(len(shapes)), shapes)
        ax.set_ylabel(label)
        ax.set_ylim(bottom=0)  # an error bar longer than its mean would otherwise reach below zero
        ax.grid(axis="y", alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(keys), fontsize=8, frameon=False)
    fig.suptitle("MIT pushing dataset, synthesised 30 Hz tag: mean ± std over pushes")
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    fig.savefig(out / "real_rmse.png", dpi=110)
    plt.close(fig)

    costs = ("vision", "contact", "motion", "stationary")
    fig, axes = plt.subplots(len(costs), 2, figsize=(10, 12))
    for r, cost in enumerate(costs):
        white = np.concatenate([np.concatenate(residuals[s][cost]["white"]) for s in residuals
                                if cost in residuals[s] and sum(len(a) for a in residuals[s][cost]["white"])])
        for c in range(white.shape[1]):
            x = np.sort(white[:, c])
            n = len(x)
            q = np.sqrt(2) * _erfinv(2 * (np.arange(1, n + 1) - 0.5) / n - 1)
            axes[r, 0].plot(q, x, ".", ms=2, label=f"component {c}")
            lo, hi = np.percentile(white[:, c], [0.5, 99.5])
            axes[r, 1].hist(white[:, c], bins=80, range=(lo, hi), histtype="step", density=True, label=f"component {c}")
        lim = max(3.0, float(np.max(np.abs(axes[r, 0].get_ylim()))))
        axes[r, 0].plot([-4, 4], [-4, 4], "k--", lw=0.8)
        axes[r, 0].set_ylim(-lim, lim)
        axes[r, 0].set_title(f"{cost}: whitened residual vs N(0,1) quantiles")
        axes[r, 0].legend(fontsize=7)
        g = np.linspace(-4, 4, 200)
        axes[r, 1].plot(g, np.exp(-g**2 / 2) / np.sqrt(2 * np.pi), "k--", lw=0.8, label="N(0,1)")
        axes[r, 1].set_title(f"{cost}: histogram (n = {len(white)})")
        axes[r, 1].legend(fontsize=7)
    fig.suptitle("Residuals of each cost at the Vicon poses (hex, ellip1, ellip3), default noise models")
    fig.tight_layout()
    fig.savefig(out / "real_residuals.png", dpi=100)
    plt.close(fig)


def _erfinv(y):
    return np.asarray(jax.scipy.special.erfinv(jnp.asarray(y)))


if __name__ == "__main__":
    main()
