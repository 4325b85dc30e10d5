"""The paper's Fig. 8 ablation: a 10 s tag occlusion, and which touch cost keeps the estimate.

On the simulated standard procedure (rect1 on plywood), the tag is masked (``vision_valid``
False) for 10 s from 0.5 s before the third push. The window smoother (200) and the batch
smoother run with both touch costs, with motion only and with contact only (the other's
weight zeroed by ``Params.without``), and with neither (vision and the stationary prior).
Per variant: the drift (translation error at the end of the occlusion), the RMSE during
it, and the whole log's RMSE, mean ± std over seeds; a figure of the error over time.

Usage: ``python benchmarks/ablation.py [--quick]``; writes ``benchmarks/results/ablation.json``
and ``ablation.png`` (``--quick``: one seed, window only, no "neither" variant, written with
the suffix ``_quick``).
"""

from __future__ import annotations

import time
from pathlib import Path

import equinox as eqx
import numpy as np

from jaxpush import metrics, plots
from jaxpush.evaluation import SimulatedLogs, estimate
from study import result_path, study_arguments, write_result
from jaxpush.solvers.baseline import vision_baseline

RESULTS = Path(__file__).parent / "results"
TICK = 0.01
OCCLUSION_S = 10.0
VARIANTS = {
    "contact + motion": lambda p: p,
    "motion only": lambda p: p.without("contact"),
    "contact only": lambda p: p.without("motion"),
    "neither (vision + prior)": lambda p: p.without("contact", "motion"),
}


def occlusion_interval(meas):
    """Ticks [start, end) of the imposed occlusion: from 0.5 s before the third push (the
    third stretch of measured contact longer than 0.2 s) for OCCLUSION_S seconds."""
    touching = np.asarray(meas.contact_mask(0.4)).any(1)
    edges = np.diff(np.concatenate([[0], touching.astype(int), [0]]))
    starts, ends = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]
    pushes = [s for s, e in zip(starts, ends) if e - s > 20]
    start = max(0, pushes[2] - 50)
    return start, min(len(touching), start + int(round(OCCLUSION_S / TICK)))


def ablation(logs, seeds, batch):
    variants = dict(VARIANTS) if batch else {k: v for k, v in VARIANTS.items() if k != "neither (vision + prior)"}
    kinds = ("window", "batch") if batch else ("window",)
    per = {(v, k): {"drift": [], "during_trans": [], "during_rot": [], "trans": [], "rot": []}
           for v in variants for k in kinds}
    curves, interval = {}, None
    for seed in seeds:
        run, meas, truth = logs.get("rect1", "plywood", seed)
        s, e = occlusion_interval(meas)
        interval = interval or (s, e)
        occluded = eqx.tree_at(lambda m: m.vision_valid, meas, meas.vision_valid.at[s:e].set(False))
        base = run.default_params()
        for vname, f in variants.items():
            params = f(base)
            for kind in kinds:
                trans, rot = metrics.errors(estimate(kind, occluded, run.shape, params), truth)
                d = per[(vname, kind)]
                d["drift"].append(float(trans[e - 1]))
                d["during_trans"].append(float(np.sqrt(np.mean(trans[s:e] ** 2))))
                d["during_rot"].append(float(np.sqrt(np.mean(rot[s:e] ** 2))))
                d["trans"].append(float(np.sqrt(np.mean(trans**2))))
                d["rot"].append(float(np.sqrt(np.mean(rot**2))))
                if seed == seeds[0]:
                    curves[(vname, kind)] = (trans, rot)
        if seed == seeds[0]:
            curves[("vision baseline", "-")] = metrics.errors(np.asarray(vision_baseline(occluded)), truth)
    out = {}
    print(f"\nFig. 8 ablation: tag masked for {OCCLUSION_S:.0f} s, ticks {interval[0]}-{interval[1]} "
          f"({interval[0] * TICK:.1f}-{interval[1] * TICK:.1f} s, pushes (c) and (d)), rect1 / plywood")
    print(f"  {'costs':<26} {'estimator':<10} {'drift at end (mm)':>18} {'RMSE during (mm)':>17} "
          f"{'RMSE during (deg)':>18} {'whole-log RMSE':>17}")
    for (vname, kind), d in per.items():
        a = {k: np.asarray(v) for k, v in d.items()}
        row = {k + "_mean": float(v.mean()) for k, v in a.items()} | {k + "_std": float(v.std()) for k, v in a.items()}
        row["per_run"] = d
        out[f"{vname} / {kind}"] = row
        print(f"  {vname:<26} {kind:<10} {a['drift'].mean():8.1f} ± {a['drift'].std():5.1f}    "
              f"{a['during_trans'].mean():7.1f} ± {a['during_trans'].std():4.1f}   "
              f"{a['during_rot'].mean():7.2f} ± {a['during_rot'].std():4.2f}    "
              f"{a['trans'].mean():5.1f} / {a['rot'].mean():4.2f}")
    return {"interval_ticks": [int(i) for i in interval], "interval_s": [interval[0] * TICK, interval[1] * TICK],
            "rows": out}, curves, interval


def plot(path, curves, interval, seed):
    plt = plots._pyplot()
    s, e = interval
    lo, hi = max(0, s - 300), min(len(next(iter(curves.values()))[0]), e + 500)
    t = np.arange(lo, hi) * TICK
    fig, axes = plt.subplots(2, 1, figsize=(10, 6.5), sharex=True)
    styles = {"contact + motion": "tab:blue", "motion only": "tab:orange", "contact only": "tab:green",
              "neither (vision + prior)": "tab:gray", "vision baseline": "k"}
    for (vname, kind), (trans, rot) in curves.items():
        if kind == "batch":
            continue
        ls = ":" if vname == "vision baseline" else "-"
        lab = vname if vname == "vision baseline" else f"{vname} (window 200)"
        axes[0].plot(t, trans[lo:hi], ls, color=styles[vname], lw=1.1, label=lab)
        axes[1].plot(t, rot[lo:hi], ls, color=styles[vname], lw=1.1, label=lab)
    for a in axes:
        a.axvspan(s * TICK, e * TICK, color="0.9", lw=0, zorder=0)
    axes[0].set_ylabel("translation error (mm)")
    axes[1].set_ylabel("rotation error (deg)")
    axes[1].set_xlabel("time (s)")
    axes[0].set_ylim(0, None)
    axes[1].set_ylim(0, None)
    axes[0].legend(fontsize=8, ncol=2)
    axes[0].set_title(f"Ablation (rect1 / plywood, seed {seed}): tag masked {s * TICK:.1f}-{e * TICK:.1f} s (grey)")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def main(argv=None):
    args = study_arguments(__doc__, "one seed, window only (under 3 minutes)", argv)
    start, seeds = time.perf_counter(), args.seed_list
    result, curves, interval = ablation(SimulatedLogs(args.ticks), seeds, batch=not args.quick)
    plot(result_path(RESULTS, "ablation", args.quick, ".png"), curves, interval, seeds[0])
    write_result(RESULTS, "ablation", args.quick, {**result, "seeds": seeds, "ticks": args.ticks}, start)


if __name__ == "__main__":
    main()
