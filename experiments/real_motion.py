"""How well does the limit-surface pushing model predict the real pushes' rotation?

The motion cost (``jaxpush.costs.motion``) takes the object's twist to be parallel to
(F_x, F_y, m/c²): force F and moment m about the polygon centroid from the sensed force at
the sensed contact point, c the pressure constant of a uniform pressure distribution over
the polygon (``Shape.pressure_constant``). At the Vicon poses of every hex, ellip1 and
ellip3 file, over the ticks in contact where the object moves (> 0.1 mm per tick), this
script compares the rotation the model predicts with the true one:

- the displacement along the force, λ = V·F/|F|², gives the predicted rotation per tick
  ω̂ = λ·m/c²; per file the sum of ω̂ against the sum of the true ω (deg);
- the pressure constant that would fit the file best, c_fit, from ω = (λm)/c² by least
  squares (None where the fit needs 1/c² < 0: the predicted turn has the wrong sign);
- the force line's distance from the centroid, |m|/|F| (median, mm), and the fraction of
  ticks where the sign of m matches the sign of the true ω.

No estimator runs. The tag channel plays no part; default parameters.

What it found is written up in ``docs/findings.md``.

Usage: ``python experiments/real_motion.py``; writes ``experiments/results/real_motion.json``
and ``real_motion.png``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxpush.io as jio
from jaxpush.costs.motion import centroid_displacement, object_wrench

DATA = jio.mitpush_dir("abs")
RESULTS = Path(__file__).parent / "results"
SHAPES = ("hex", "ellip1", "ellip3")

MOVING = 1e-4  # m per tick


@jax.jit
def _wrench_and_twist(truth, finger_pos, finger_force, contact, centroid, finger_radius):
    """Per link t − 1 → t at the true poses (T, 3): the wrench on the object (force (T−1, 2),
    moment (T−1,)) in the frame of pose t − 1 from tick t's fingers, and the centroid's
    displacement (T−1, 3)."""
    force, moment = jax.vmap(object_wrench, (0, 0, 0, 0, None, None))(
        truth[:-1], finger_pos[1:], finger_force[1:], contact, centroid, finger_radius)
    return force, moment, jax.vmap(centroid_displacement, (0, 0, None))(truth[:-1], truth[1:], centroid)


def rotation_check(run):
    """One file: predicted and true rotation over the moving contact ticks, c_fit, moment arm."""
    params = run.default_params()
    truth = jnp.asarray(run.truth)
    meas = run.measurements
    contact = np.asarray(meas.contact_mask(params.contact_threshold))[1:, :1]
    force, moment, twist = _wrench_and_twist(truth, meas.finger_pos[:, :1], meas.finger_force[:, :1],
                                             jnp.asarray(contact), run.shape.centroid, params.finger_radius)
    twist = np.asarray(twist)
    force, moment = np.asarray(force), np.asarray(moment)
    sel = contact[:, 0] & (np.linalg.norm(twist[:, :2], axis=1) > MOVING)
    if not sel.any():
        return None
    f2 = np.sum(force[sel] ** 2, axis=1)
    lam = np.sum(twist[sel, :2] * force[sel], axis=1) / f2
    a = lam * moment[sel]  # omega = a / c^2
    w = twist[sel, 2]
    c = float(params.pressure_constant)
    inv_c2 = float(np.sum(a * w) / np.sum(a * a))
    return {"file": run.name, "shape": run.shape.name, "ticks": int(sel.sum()),
            "true_rotation_deg": float(np.degrees(w.sum())),
            "predicted_rotation_deg": float(np.degrees(np.sum(a) / c**2)),
            "c_model_mm": 1e3 * c, "c_fit_mm": 1e3 / np.sqrt(inv_c2) if inv_c2 > 0 else None,
            "moment_arm_median_mm": float(1e3 * np.median(np.abs(moment[sel]) / np.sqrt(f2))),
            "moment_sign_agrees": float(np.mean(np.sign(moment[sel]) == np.sign(w)))}


def summarise(rows):
    out = {}
    for shape in SHAPES:
        sel = [r for r in rows if r["shape"] == shape]
        if not sel:
            continue
        err = np.array([r["predicted_rotation_deg"] - r["true_rotation_deg"] for r in sel])
        fits = [r["c_fit_mm"] for r in sel if r["c_fit_mm"] is not None]
        out[shape] = {"files": len(sel), "c_model_mm": sel[0]["c_model_mm"],
                      "mean_abs_true_rotation_deg": float(np.mean([abs(r["true_rotation_deg"]) for r in sel])),
                      "rms_rotation_error_deg": float(np.sqrt(np.mean(err**2))),
                      "c_fit_median_mm": float(np.median(fits)) if fits else None,
                      "files_wrong_sign_fit": sum(r["c_fit_mm"] is None for r in sel),
                      "moment_sign_agrees": float(np.mean([r["moment_sign_agrees"] for r in sel]))}
    return out


def plot(rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.6, 5.2))
    for shape, marker in zip(SHAPES, "o^s"):
        sel = [r for r in rows if r["shape"] == shape]
        ax.plot([r["true_rotation_deg"] for r in sel], [r["predicted_rotation_deg"] for r in sel], marker,
                ls="none", ms=6, alpha=0.75, label=shape)
    lim = 1.1 * max(max(abs(r["true_rotation_deg"]), abs(r["predicted_rotation_deg"])) for r in rows)
    ax.plot([-lim, lim], [-lim, lim], "k--", lw=0.8, label="predicted = true")
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.set_xlabel("true rotation over the push (deg)")
    ax.set_ylabel("limit-surface prediction at the Vicon poses (deg)")
    ax.legend(fontsize=8)
    ax.set_title("Real pushes: rotation predicted by the motion model (default c)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--quick", action="store_true", help="accepted for uniformity; the full run takes seconds")
    args = ap.parse_args(argv)
    if not args.data.is_dir():
        raise SystemExit(f"data folder not found: {args.data}")
    start = time.perf_counter()
    rows = []
    for path in jio.mitpush_files(args.data, SHAPES):
        row = rotation_check(jio.read_mitpush(path))
        if row is not None:
            rows.append(row)
            fit = "wrong sign" if row["c_fit_mm"] is None else f"{row['c_fit_mm']:.1f} mm"
            print(f"{row['file']}: rotation true {row['true_rotation_deg']:+6.1f} deg, predicted "
                  f"{row['predicted_rotation_deg']:+6.1f}; c model {row['c_model_mm']:.1f} mm, fit {fit}; force line "
                  f"{row['moment_arm_median_mm']:.1f} mm from the centroid; sign of m right on "
                  f"{100 * row['moment_sign_agrees']:.0f} % of ticks", flush=True)
    summary = summarise(rows)
    print("\nper shape:")
    for shape, s in summary.items():
        c_fit = "none" if s["c_fit_median_mm"] is None else f"{s['c_fit_median_mm']:.1f} mm"
        print(f"  {shape:7s} mean |true rotation| {s['mean_abs_true_rotation_deg']:.1f} deg, RMS prediction error "
              f"{s['rms_rotation_error_deg']:.1f} deg; c model {s['c_model_mm']:.1f} mm, median fit {c_fit} "
              f"({s['files_wrong_sign_fit']} files with the wrong sign); sign of m right on "
              f"{100 * s['moment_sign_agrees']:.0f} % of ticks")
    elapsed = time.perf_counter() - start
    out = {"jax": jax.__version__, "elapsed_s": elapsed, "moving_threshold_m_per_tick": MOVING,
           "params": "run.default_params() (c = Shape.pressure_constant, uniform pressure)",
           "summary": summary, "files": rows}
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "real_motion.json").write_text(json.dumps(out, indent=1))
    plot(rows, RESULTS / "real_motion.png")
    print(f"total {elapsed:.0f} s; written {RESULTS / 'real_motion.json'} and real_motion.png")


if __name__ == "__main__":
    main()
