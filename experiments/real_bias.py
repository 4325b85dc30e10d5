"""Can touch reveal the synthetic tag's bias on the real pushes? The profile cost of a tag offset.

``experiments/real_floor.py`` shows that the window's error along the contact tangent follows
the synthetic tag's constant calibration bias (``TagSettings.bias_sigmas``, 4.5 mm per
axis), and that without that bias the window reaches 0.49x vision on hex. The obvious
remedy is to estimate the bias: add a constant offset ``b`` (x, y) to the tag model and
solve for it with the poses. This script measures whether the real logs determine it.

For every hex and ellip3 file (``benchmarks/real.py``'s first tag draw of each file), over a grid
of offsets ``b`` (x, y in mm, yaw 0) the batch smoother runs on the tag poses minus ``b``
(EKF initial guess; default parameters, and the same with a quadratic tag cost). Its final
cost is the profile cost ``J(b)``, the pose-optimal cost for that offset. The joint
estimate of poses and offset is the grid point minimising ``J(b)`` (data alone) or
``J(b) + ½|b|²/σ²`` (with the bias prior the tag model draws from, σ = 4.5 mm). Per file:
the true bias, both estimates, and the batch smoother's translation RMSE with no offset,
with the estimated offset removed and with the true bias removed (an oracle). If touch
determined the bias, the estimate would land near the truth and its RMSE near the oracle's.

What it found is written up in ``docs/findings.md``.

Usage: ``python experiments/real_bias.py [--quick]``; writes ``experiments/results/real_bias.json``
and ``real_bias.png`` (``--quick``: 3 hex files, a 5 x 5 grid, ``real_bias_quick.*``).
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
from jaxpush.evaluation import pad, padded_length
from jaxpush.params import MM
from jaxpush.sim.sensors import TagSettings

DATA = jio.mitpush_dir("abs")
RESULTS = Path(__file__).parent / "results"
REAL_SHAPES = ("hex", "ellip1", "ellip3")  # benchmarks/real.py's files, whose index seeds the tag
SHAPES = ("hex", "ellip3")
HALF_WIDTH_MM = 15.0
VARIANTS = {
    "default": lambda p: p,
    # Huber on the tag discounts tag poses far from the touch estimate, which by itself pulls
    # the profile cost's minimum outwards; the quadratic variant rules that out.
    "quadratic_vision": lambda p: p.replace(vision=p.vision.with_huber(jnp.inf)),
}


@jax.jit
def _profile(offset, meas, shape, params):
    """Batch smoother on the tag poses minus ``offset`` (3,): (final cost (), poses (T, 3))."""
    shifted = eqx.tree_at(lambda m: m.vision_pose, meas, meas.vision_pose - offset)
    result = jaxpush.smooth(shifted, shape, params)
    return result.cost, result.poses


def profile_grid(run, params, grid_mm):
    """Profile cost J (G, G) and batch translation RMSE (G, G) over offsets (x = grid_mm[i], y = grid_mm[j])."""
    T = len(run)
    meas = pad(run.measurements.with_contact(params.contact_threshold), padded_length(T))
    G = len(grid_mm)
    cost, rmse = np.zeros((G, G)), np.zeros((G, G))
    for i, j in itertools.product(range(G), range(G)):
        c, poses = _profile(jnp.array([grid_mm[i] * MM, grid_mm[j] * MM, 0.0]), meas, run.shape, params)
        cost[i, j] = float(c)
        rmse[i, j] = jaxpush.metrics.rmse(np.asarray(poses)[:T], run.truth).trans_rmse_mm
    true_bias = np.asarray(run.settings["tag"]["bias"])
    _, oracle = _profile(jnp.array([true_bias[0], true_bias[1], 0.0]), meas, run.shape, params)
    return cost, rmse, jaxpush.metrics.rmse(np.asarray(oracle)[:T], run.truth).trans_rmse_mm


def analyse(run, params, grid_mm, bias_sigma_mm):
    cost, rmse, oracle_mm = profile_grid(run, params, grid_mm)
    gx, gy = np.meshgrid(grid_mm, grid_mm, indexing="ij")
    with_prior = cost + 0.5 * (gx**2 + gy**2) / bias_sigma_mm**2
    centre = len(grid_mm) // 2
    true_bias_mm = 1e3 * np.asarray(run.settings["tag"]["bias"][:2])
    row = {"file": run.name, "shape": run.shape.name, "true_bias_mm": true_bias_mm.tolist(),
           "rmse_no_offset_mm": float(rmse[centre, centre]), "rmse_true_bias_removed_mm": oracle_mm,
           "rmse_best_grid_point_mm": float(rmse.min())}
    for label, J in (("data_only", cost), ("with_prior", with_prior)):
        i, j = np.unravel_index(np.argmin(J), J.shape)
        row[f"estimate_{label}_mm"] = [float(grid_mm[i]), float(grid_mm[j])]
        row[f"rmse_{label}_mm"] = float(rmse[i, j])
        row[f"estimate_{label}_error_mm"] = float(np.hypot(grid_mm[i] - row["true_bias_mm"][0],
                                                           grid_mm[j] - row["true_bias_mm"][1]))
    return row, cost


def summarise(rows):
    out = {}
    for shape in sorted({r["shape"] for r in rows}):
        sel = [r for r in rows if r["shape"] == shape]
        s = {"files": len(sel), "rms_true_bias_mm": float(np.sqrt(np.mean([np.sum(np.square(r["true_bias_mm"]))
                                                                           for r in sel])))}
        for k in ("rmse_no_offset_mm", "rmse_true_bias_removed_mm", "rmse_data_only_mm", "rmse_with_prior_mm"):
            s[k] = float(np.mean([r[k] for r in sel]))
        for k in ("estimate_data_only_error_mm", "estimate_with_prior_error_mm"):
            s[f"rms_{k}"] = float(np.sqrt(np.mean([r[k] ** 2 for r in sel])))
        out[shape] = s
    return out


def plot(examples, grid_mm, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(examples), figsize=(4.6 * len(examples), 4.4), squeeze=False)
    for ax, (row, cost) in zip(axes[0], examples):
        excess = cost - cost.min()
        im = ax.contourf(grid_mm, grid_mm, excess.T, levels=20, cmap="viridis")
        fig.colorbar(im, ax=ax, label="J(b) − min J")
        ax.plot(*row["true_bias_mm"], "r*", ms=14, label="true tag bias")
        ax.plot(*row["estimate_data_only_mm"], "wo", ms=8, mfc="none", mew=2, label="argmin J")
        ax.set_xlabel("offset b_x (mm)")
        ax.set_ylabel("offset b_y (mm)")
        ax.set_title(row["file"][:38], fontsize=8)
        ax.set_aspect("equal")
    axes[0][0].legend(fontsize=8, loc="lower left")
    fig.suptitle("Profile cost of a constant tag offset (batch smoother, real pushes): its minimum is not at the bias")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="3 hex files, a 5 x 5 grid")
    ap.add_argument("--data", type=Path, default=DATA)
    args = ap.parse_args(argv)
    if not args.data.is_dir():
        raise SystemExit(f"data folder not found: {args.data}")
    # (index in real.py's file list, which seeds its first tag draw; path) of the files to run
    files = [(i, f) for i, f in enumerate(jio.mitpush_files(args.data, REAL_SHAPES))
             if any(f"shape={shape}_" in f.name for shape in (("hex",) if args.quick else SHAPES))]
    files = files[:3] if args.quick else files
    grid_mm = np.linspace(-HALF_WIDTH_MM, HALF_WIDTH_MM, 5 if args.quick else 11)
    bias_sigma_mm = TagSettings().bias_sigmas[0] / MM
    start = time.perf_counter()
    rows, examples = {v: [] for v in VARIANTS}, []
    for i, path in files:
        run = jio.read_mitpush(path, vision_seed=i)
        for variant, change in VARIANTS.items():
            row, cost = analyse(run, change(run.default_params()), grid_mm, bias_sigma_mm)
            rows[variant].append(row)
            if variant == "default" and len(examples) < 3 and run.shape.name == "hex":
                examples.append((row, cost))
            print(f"{run.name} [{variant}]: true bias ({row['true_bias_mm'][0]:+5.1f}, {row['true_bias_mm'][1]:+5.1f})"
                  f" mm; argmin J ({row['estimate_data_only_mm'][0]:+5.1f}, {row['estimate_data_only_mm'][1]:+5.1f}),"
                  f" with prior ({row['estimate_with_prior_mm'][0]:+5.1f}, {row['estimate_with_prior_mm'][1]:+5.1f})"
                  f" | batch RMSE {row['rmse_no_offset_mm']:.2f} mm, offset removed {row['rmse_with_prior_mm']:.2f},"
                  f" true bias removed {row['rmse_true_bias_removed_mm']:.2f}", flush=True)
    summary = {variant: summarise(r) for variant, r in rows.items()}
    print("\nper shape (mm):")
    for variant, by_shape in summary.items():
        for shape, s in by_shape.items():
            print(f"  {shape:7s} [{variant}] RMS |bias| {s['rms_true_bias_mm']:.2f}; RMS |estimate − bias| data only "
                  f"{s['rms_estimate_data_only_error_mm']:.2f}, with prior {s['rms_estimate_with_prior_error_mm']:.2f}"
                  f" | batch RMSE: no offset {s['rmse_no_offset_mm']:.2f}, estimated offset removed (data only / "
                  f"prior) {s['rmse_data_only_mm']:.2f} / {s['rmse_with_prior_mm']:.2f}, true bias removed "
                  f"{s['rmse_true_bias_removed_mm']:.2f}")
    elapsed = time.perf_counter() - start
    print(f"total {elapsed:.0f} s")
    stem = "real_bias_quick" if args.quick else "real_bias"
    out = {"quick": args.quick, "jax": jax.__version__, "elapsed_s": elapsed, "grid_mm": grid_mm.tolist(),
           "bias_prior_sigma_mm": bias_sigma_mm,
           "vision": "synthesised 30 Hz tag, jaxpush.sim.sensors.TagSettings() defaults, "
                     "vision_seed = the file's index in real.py (its first draw)",
           "params": "run.default_params() ('default') and the same with a quadratic vision cost ('quadratic_vision'); "
                     "batch smoother, EKF initial guess per offset",
           "summary": summary, "files": rows}
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"{stem}.json").write_text(json.dumps(out, indent=1))
    plot(examples, grid_mm, RESULTS / f"{stem}.png")
    print(f"written {RESULTS / (stem + '.json')} and {stem}.png")


if __name__ == "__main__":
    main()
