"""Accuracy of the estimators on the simulated standard procedure: the paper's Tables II–IV.

Every table runs ``jaxpush.sim.standard_procedure`` for several seeds (the physics is
deterministic; the seed draws the sensors: tag bias, noise, dropouts, force biases...) and
reports the mean ± std over runs of the per-run RMSE (translation mm, rotation deg):

- **Table II**: vision baseline, EKF, window sizes 1, 100, 200, 1000 and the batch
  smoother, rect1 on plywood;
- **Table III**: rect1, ellip2, butter on plywood;  **Table IV**: rect1 on abs, delrin,
  plywood, pu.

Then a PASS/MISS line per target (window 200 on rect1/plywood: <= 6.0 mm / 2.3 deg, <= 0.5x
the vision baseline in translation, better than the EKF in both, within 5 % of the batch
smoother in both). The occlusion ablation (the paper's Fig. 8) is ``benchmarks/ablation.py``,
robustness to false contact ``benchmarks/robustness.py``; the investigations behind the
default parameters are in ``experiments/`` (``docs/findings.md``).

All logs are cut to a common length (``--ticks``, default 4950 = 49.5 s; the standard
procedure lasts 49.5-49.9 s depending on the shape, and what is cut is the final dwell) so
that every estimator compiles once per window size and shape.

Usage: ``python benchmarks/accuracy.py [--quick]``; writes ``benchmarks/results/accuracy.json``,
``accuracy_tables.png`` and ``accuracy_errors.png``. ``--quick``: 2 seeds for Table II and 1
for the others, windows 1 and 200 only, no batch smoother on ellip2/butter (under 3 minutes
on a 2-core machine; written with the prefix ``accuracy_quick``).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import jax
import numpy as np

from jaxpush import metrics, plots
from jaxpush.evaluation import SimulatedLogs, format_table, over_seeds

RESULTS = Path(__file__).parent / "results"
TICK = 0.01
TARGET_MM, TARGET_DEG = 6.0, 2.3  # the paper's 200-step iSAM on rect1/plywood
BASIC = {"vision baseline": ("vision", {}), "EKF": ("ekf", {}), "window 200": ("window", {"size": 200})}


def table2(logs, seeds, windows, fig):
    kinds = {"vision baseline": ("vision", {}), "EKF": ("ekf", {})}
    kinds.update({f"window {n}": ("window", {"size": n}) for n in windows})
    kinds["batch smoother"] = ("batch", {})
    rows, kept = over_seeds(logs, kinds, seeds, keep_seeds=seeds)
    print(format_table("\nTable II: rect1 on plywood (mean ± std over runs of per-run RMSE)", rows))
    for name in ("window 200", "batch smoother", "EKF"):
        peaks = []
        for seed in seeds:
            trans = metrics.errors(kept[seed][name], logs.get("rect1", "plywood", seed)[2])[0]
            peaks.append(f"{trans.max():.0f} mm at {np.argmax(trans) * TICK:.1f} s")
        print(f"  peak translation error per seed, {name}: " + "; ".join(peaks))
    run, meas, truth = logs.get("rect1", "plywood", seeds[0])
    show = {k: v for k, v in kept[seeds[0]].items()
            if k in ("vision baseline", "EKF", "window 1", "window 200", "batch smoother")}
    plots.plot_errors(fig("errors"), np.asarray(run.t[: logs.ticks]), truth, show, vision_valid=meas.vision_valid,
                      title=f"rect1 / plywood, seed {seeds[0]}: error over time (grey: no tag seen for > 0.1 s)")
    return rows


def print_grid(title, grid, col):
    print(f"\n{title}")
    for key, rows in grid.items():
        print(format_table(f"  {col} {key}", rows))


def targets(t2):
    w, v, e, b = (t2[k] for k in ("window 200", "vision baseline", "EKF", "batch smoother"))
    wt, wr = w["trans_mean_mm"], w["rot_mean_deg"]
    checks = [
        ("window-200 <= 6.0 mm / 2.3 deg on rect1/plywood", wt <= TARGET_MM and wr <= TARGET_DEG,
         f"{wt:.2f} mm / {wr:.2f} deg"),
        ("window-200 <= 0.5x vision baseline (translation)", wt <= 0.5 * v["trans_mean_mm"],
         f"{wt:.2f} mm vs 0.5 x {v['trans_mean_mm']:.2f} = {0.5 * v['trans_mean_mm']:.2f} mm "
         f"(ratio {wt / v['trans_mean_mm']:.2f})"),
        ("window-200 beats the EKF (translation and rotation)", wt < e["trans_mean_mm"] and wr < e["rot_mean_deg"],
         f"{wt:.2f} vs {e['trans_mean_mm']:.2f} mm, {wr:.2f} vs {e['rot_mean_deg']:.2f} deg"),
        ("window-200 within 5 % of the batch smoother (both)",
         wt <= 1.05 * b["trans_mean_mm"] and wr <= 1.05 * b["rot_mean_deg"],
         f"{wt:.2f} vs {b['trans_mean_mm']:.2f} mm ({wt / b['trans_mean_mm'] - 1:+.0%}), "
         f"{wr:.2f} vs {b['rot_mean_deg']:.2f} deg ({wr / b['rot_mean_deg'] - 1:+.0%})"),
    ]
    print("\nTargets (Table II means)")
    for name, ok, detail in checks:
        print(f"  {'PASS' if ok else 'MISS'}  {name}: {detail}")
    return [{"target": n, "pass": bool(ok), "detail": d} for n, ok, d in checks]


def plot_tables(path, t2, shapes, surfaces):
    plt = plots._pyplot()
    fig, axes = plt.subplots(2, 3, figsize=(14, 7))
    groups = [("Table II: rect1 / plywood", {"": t2}), ("Table III: shapes (plywood)", shapes),
              ("Table IV: surfaces (rect1)", surfaces)]
    colours = {"vision baseline": "tab:green", "EKF": "tab:purple", "window 1": "tab:olive", "window 100": "tab:cyan",
               "window 200": "tab:blue", "window 1000": "tab:brown", "batch smoother": "tab:red"}
    for col, (title, grid) in enumerate(groups):
        keys = list(grid)
        names = [n for n in colours if any(n in grid[k] for k in keys)]
        width = 0.8 / len(names)
        for row, (metric, unit) in enumerate((("trans", "mm"), ("rot", "deg"))):
            ax = axes[row, col]
            for i, name in enumerate(names):
                xs = [j + (i - (len(names) - 1) / 2) * width for j, k in enumerate(keys) if name in grid[k]]
                m = [grid[k][name][f"{metric}_mean_{unit}"] for k in keys if name in grid[k]]
                s = [grid[k][name][f"{metric}_std_{unit}"] for k in keys if name in grid[k]]
                ax.bar(xs, m, width, yerr=s, color=colours[name], label=name, capsize=2)
            if metric == "trans" and col == 0:
                ax.axhline(TARGET_MM, color="k", ls="--", lw=0.8, label="target (6.0 mm / 2.3 deg)")
            if metric == "rot" and col == 0:
                ax.axhline(TARGET_DEG, color="k", ls="--", lw=0.8)
            ax.set_xticks(range(len(keys)))
            ax.set_xticklabels(keys if keys != [""] else ["rect1 / plywood"])
            ax.set_ylabel(f"{'translation' if metric == 'trans' else 'rotation'} RMSE ({unit})")
            if row == 0:
                ax.set_title(title, fontsize=10)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8)
    fig.suptitle("Mean ± std over seeds of per-run RMSE (simulated standard procedure)", fontsize=11)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    fig.savefig(path, dpi=130)
    plt.close(fig)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="reduced set, under 3 minutes")
    parser.add_argument("--seeds", type=int, default=None, help="seeds on rect1/plywood (default 5, quick 2)")
    parser.add_argument("--ticks", type=int, default=4950, help="common log length (default %(default)s)")
    parser.add_argument("--out", default=str(RESULTS), help="output folder (default benchmarks/results)")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    seeds = list(range(args.seeds or (2 if args.quick else 5)))
    other_seeds = seeds[:1] if args.quick else seeds
    windows = [1, 200] if args.quick else [1, 100, 200, 1000]
    logs = SimulatedLogs(args.ticks)
    prefix = "accuracy_quick" if args.quick else "accuracy"  # --quick does not overwrite the full results

    def fig(name):
        return out / f"{prefix}_{name}.png"

    results = {"quick": args.quick, "seeds": seeds, "other_seeds": other_seeds, "ticks": args.ticks,
               "machine": {"backend": jax.default_backend(), "platform": platform.platform(),
                           "python": platform.python_version(), "jax": jax.__version__}}
    t2 = table2(logs, seeds, windows, fig)
    results["table2_rect1_plywood"] = t2
    shapes = {"rect1": {k: t2[k] for k in ("vision baseline", "EKF", "window 200", "batch smoother")}}
    for shape in ("ellip2", "butter"):
        kinds = dict(BASIC) if args.quick else {**BASIC, "batch smoother": ("batch", {})}
        shapes[shape], _ = over_seeds(logs, kinds, other_seeds, shape=shape)
    print_grid("Table III: shapes on plywood", shapes, "shape")
    results["table3_shapes"] = shapes
    surfaces = {}
    for surface in ("abs", "delrin", "plywood", "pu"):
        if surface == "plywood":
            surfaces[surface] = shapes["rect1"]
            continue
        surfaces[surface], _ = over_seeds(logs, {**BASIC, "batch smoother": ("batch", {})}, other_seeds,
                                          surface=surface)
    print_grid("Table IV: surfaces with rect1", surfaces, "surface")
    results["table4_surfaces"] = surfaces
    results["targets"] = targets(t2)
    plot_tables(fig("tables"), t2, shapes, surfaces)
    total = time.perf_counter() - start
    results["runtime_s"] = {"total": total, "simulation": logs.sim_s}
    results["log_lengths_ticks"] = logs.lengths
    (out / f"{prefix}.json").write_text(json.dumps(results, indent=1))
    print(f"\ntotal {total:.0f} s (simulation {logs.sim_s:.0f} s); wrote {out / prefix}.json and {out / prefix}_*.png")


if __name__ == "__main__":
    main()
