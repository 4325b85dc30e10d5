"""jaxpush against GTSAM on identical factor graphs: the same optimum, and latency side by side.

Figures (printed and written to benchmarks/results/gtsam_peer.json):

1. **Same optimum.** On simulated standard-procedure logs (rect1 on plywood), the batch
   Levenberg–Marquardt solution of GTSAM (the graph of ``jaxpush/peers/gtsam_graph.py``)
   and ``jaxpush.smooth``, both from the same initial trajectory: final costs (relative
   difference), largest pose differences (m, rad), and each side's cost evaluated at the
   other side's poses (the two cost functions must be the same function).
2. **Latency and accuracy in one run** on the same 100 Hz stream: ``jaxpush.WindowEstimator``
   (size 200, 2 LM iterations) against GTSAM ``ISAM2``, ``IncrementalFixedLagSmoother`` and
   ``BatchFixedLagSmoother`` (lag 200 ticks), per tick from the call to the estimate in
   hand: p50, p99, max, first call (jaxpush: compile), and RMSE against ground truth; and
   each estimator's RMS distance from the exact filtered MAP (the full-history problem
   solved to convergence at every tick), which tells a better estimate of the same
   posterior from a lucky approximation. jaxpush runs with the hardware-loop set-up of
   :mod:`jaxpush.realtime` (one XLA worker thread, the caller beside it) unless
   ``--default-threads``; GTSAM runs on all CPUs.
   GTSAM's per-tick time includes building that tick's factors (``CustomFactor`` objects
   whose residuals and Jacobians run in Python), as jaxpush's includes preparing its tick.
3. **RMSE over several logs** (``--accuracy-seeds``, default 5): jaxpush's window, ISAM2,
   IncrementalFixedLagSmoother and the exact filtered MAP on streams of 5 standard-procedure
   logs, per log and the mean, so that one log's luck does not decide the RMSE comparison.

Usage: ``python benchmarks/gtsam_peer.py [--quick]`` (full: 2000 ticks of 2 logs for the optimum, a 1500-tick
stream and 5 logs of 1500 ticks for the RMSE, about 13 min; ``--quick``: one 500-tick log, a
400-tick stream and 2 logs of 400 ticks, about 2 min, written to ``gtsam_peer_quick.json`` so
that it never overwrites the full figures).
Needs the ``bench`` extra (``pip install -e ".[bench]"``) for gtsam.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import sys
import time
from pathlib import Path

import gtsam
import jax
import numpy as np

import jaxpush
from jaxpush.peers import gtsam_graph as G
from jaxpush.peers.numpy_factors import LogArrays, Weights
from jaxpush.solvers.batch import initial_trajectory

RESULTS = Path(__file__).parent / "results" / "gtsam_peer.json"


def _wrapped(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def graph_inputs(meas, shape, params):
    """The NumPy view of one log and the parameters, for the GTSAM graph."""
    return LogArrays.from_measurements(meas, shape, params.contact_threshold), Weights.from_params(params)


def optimum_agreement(meas, shape, params) -> dict:
    """jaxpush.smooth vs GTSAM batch LM from the same initial trajectory (and prior mean)."""
    T = len(meas)
    init, prior_mean = initial_trajectory(meas, shape, params)
    start = time.perf_counter()
    ours = jaxpush.smooth(meas, shape, params, max_iterations=500)
    if not bool(ours.converged):
        raise RuntimeError(f"jaxpush.smooth did not converge ({ours.status}); the optimum check needs a minimum")
    ours_poses = np.asarray(jax.block_until_ready(ours.poses))
    ours_s = time.perf_counter() - start

    log, w = graph_inputs(meas, shape, params)
    graph = G.batch_graph(log, w, np.asarray(prior_mean))
    start = time.perf_counter()
    solution = G.batch_lm(graph, G.values_from(init))
    gtsam_s = time.perf_counter() - start
    theirs = G.poses_from(solution, T)

    cost_ours, cost_theirs = float(ours.cost), float(graph.error(solution))
    return {
        "ticks": T, "factors": int(graph.size()),
        "cost_jaxpush": cost_ours, "cost_gtsam": cost_theirs,
        "cost_rel_diff": abs(cost_ours - cost_theirs) / abs(cost_theirs),
        "gtsam_cost_at_jaxpush_poses": float(graph.error(G.values_from(ours_poses))),
        "jaxpush_iterations": int(ours.iterations), "jaxpush_status": ours.status,
        "max_trans_diff_m": float(np.abs(ours_poses[:, :2] - theirs[:, :2]).max()),
        "max_rot_diff_rad": float(np.abs(_wrapped(ours_poses[:, 2] - theirs[:, 2])).max()),
        "jaxpush_s_incl_compile": ours_s, "gtsam_s": gtsam_s,
    }


ALL_CPUS = os.sched_getaffinity(0)  # before use_one_cpu_thread pins this thread


@contextlib.contextmanager
def gtsam_on_all_cpus():
    """Let the calling thread (GTSAM) use every CPU, then give it back jaxpush's CPU set."""
    jaxpush_cpus = os.sched_getaffinity(0)
    os.sched_setaffinity(0, ALL_CPUS)
    try:
        yield
    finally:
        os.sched_setaffinity(0, jaxpush_cpus)


def _summary(name, times_s, estimates, truth, first_s) -> dict:
    ms = np.asarray(times_s) * 1e3
    err = jaxpush.metrics.rmse(np.asarray(estimates), truth)
    return {
        "estimator": name, "ticks": int(len(ms)), "first_call_s": first_s,
        "p50_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(ms.max()),
        "trans_rmse_mm": err.trans_rmse_mm, "rot_rmse_deg": err.rot_rmse_deg,
        "estimates": np.asarray(estimates),  # (T, 3), dropped before writing JSON
    }


def filtered_map(meas, shape, params, iterations=8) -> np.ndarray:
    """The exact filtered MAP estimate (T, 3): at every tick, the newest pose of the full-history
    problem solved to convergence (a window as long as the log, never marginalising, with
    enough LM iterations). What every incremental smoother approximates."""
    est = jaxpush.WindowEstimator(shape, params, size=len(meas), iterations=iterations)
    return np.asarray(est.run(meas))


def stream_jaxpush(meas, truth, shape, params, size) -> dict:
    est = jaxpush.WindowEstimator(shape, params, size=size, iterations=2)
    ticks = [meas[t] for t in range(len(meas))]
    state = est.init(jaxpush.vision_baseline(meas).poses[0])
    start = time.perf_counter()
    state, pose = est.step(state, ticks[0])
    first = np.asarray(pose.block_until_ready())
    first_s = time.perf_counter() - start
    estimates, times = [first], []
    for tick in ticks[1:]:
        start = time.perf_counter()
        state, pose = est.step(state, tick)
        pose.block_until_ready()
        times.append(time.perf_counter() - start)
        estimates.append(np.asarray(pose))
    return _summary(f"jaxpush WindowEstimator (N={size})", times, estimates, truth, first_s)


def _make_gtsam(kind: str, lag_s: float):
    if kind in ("ISAM2", "ISAM2-relinearise-all"):
        isam_params = gtsam.ISAM2Params()
        if kind == "ISAM2-relinearise-all":  # every variable relinearised at every update
            isam_params.setRelinearizeThreshold(0.0)
            isam_params.relinearizeSkip = 1
        isam = gtsam.ISAM2(isam_params)

        def update(graph, values, stamps, key):
            isam.update(graph, values)
            return isam.calculateEstimatePose2(key)
        return update
    if kind == "IncrementalFixedLagSmoother":
        smoother = gtsam.IncrementalFixedLagSmoother(lag_s, gtsam.ISAM2Params())
    elif kind == "BatchFixedLagSmoother":
        smoother = gtsam.BatchFixedLagSmoother(lag_s)
    else:
        raise ValueError(kind)

    def update(graph, values, stamps, key):
        smoother.update(graph, values, stamps)
        return smoother.calculateEstimatePose2(key)
    return update


def stream_gtsam(kind, meas, truth, t, shape, params, lag_ticks) -> dict:
    """Feed the log tick by tick: a new Pose2 (initial guess: the last estimate) and its factors."""
    log, w = graph_inputs(meas, shape, params)
    dt = float(np.median(np.diff(t)))
    update = _make_gtsam(kind, lag_s=(lag_ticks - 0.5) * dt)  # keys newer than the lag: the last 200 ticks
    pose0 = np.asarray(jaxpush.vision_baseline(meas).poses[0])
    guess = gtsam.Pose2(*map(float, pose0))
    estimates, times, first_s = [], [], None
    for k in range(len(t)):
        start = time.perf_counter()
        graph = gtsam.NonlinearFactorGraph()
        if k == 0:
            graph.add(G.prior_factor(0, pose0, w))
        for factor in G.tick_factors(k, log, w):
            graph.add(factor)
        values = gtsam.Values()
        values.insert(k, guess)
        guess = update(graph, values, {k: float(t[k])}, k)
        elapsed = time.perf_counter() - start
        if k == 0:
            first_s = elapsed
        else:
            times.append(elapsed)
        estimates.append([guess.x(), guess.y(), guess.theta()])
    name = f"GTSAM {kind} (full history)" if kind.startswith("ISAM2") else f"GTSAM {kind} (lag {lag_ticks})"
    return _summary(name, times, estimates, truth, first_s)


def accuracy_over_logs(seeds, ticks, lag) -> dict:
    """RMSE (mm, deg) on ``ticks``-tick streams of several standard-procedure logs: jaxpush's
    window, ISAM2, IncrementalFixedLagSmoother and the exact filtered MAP (BatchFixedLagSmoother,
    at ~0.1 s a tick, only in the one timed stream). Per seed and the mean over seeds."""
    names = ("jaxpush", "ISAM2", "IncrementalFixedLagSmoother", "filtered_map")
    per_seed = []
    for seed in seeds:
        run = jaxpush.sim.standard_procedure("rect1", "plywood", seed=seed)
        params = run.default_params()
        T = min(len(run), ticks)
        meas, truth, t = run.measurements[:T], run.truth[:T], run.t[:T]
        est = jaxpush.WindowEstimator(run.shape, params, size=lag, iterations=2)
        poses = {"jaxpush": np.asarray(est.run(meas)),
                 "filtered_map": filtered_map(meas, run.shape, params)}
        with gtsam_on_all_cpus():
            for kind in ("ISAM2", "IncrementalFixedLagSmoother"):
                poses[kind] = stream_gtsam(kind, meas, truth, t, run.shape, params, lag)["estimates"]
        row = {"seed": seed, "ticks": T}
        for name in names:
            e = jaxpush.metrics.rmse(poses[name], truth)
            row[name] = {"trans_rmse_mm": e.trans_rmse_mm, "rot_rmse_deg": e.rot_rmse_deg}
        per_seed.append(row)
        print(f"  seed {seed}: " + ", ".join(f"{n} {row[n]['trans_rmse_mm']:.3f} mm {row[n]['rot_rmse_deg']:.3f} deg"
                                            for n in names), flush=True)
    mean = {n: {k: float(np.mean([r[n][k] for r in per_seed])) for k in ("trans_rmse_mm", "rot_rmse_deg")}
            for n in names}
    print("  mean: " + ", ".join(f"{n} {mean[n]['trans_rmse_mm']:.3f} mm {mean[n]['rot_rmse_deg']:.3f} deg"
                                 for n in names))
    return {"seeds": list(seeds), "per_seed": per_seed, "mean": mean}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="shorter logs (< 3 min)")
    parser.add_argument("--seeds", type=int, default=None, help="logs for the optimum check (default 2, quick 1)")
    parser.add_argument("--default-threads", action="store_true",
                        help="leave XLA's CPU thread pool as it is (default: jaxpush.realtime.use_one_cpu_thread, "
                             "the set-up for a hardware loop; GTSAM runs on all CPUs either way)")
    parser.add_argument("--accuracy-seeds", type=int, default=None,
                        help="logs of the RMSE comparison over several streams (default 5, quick 2)")
    parser.add_argument("--isam2-relinearise-all", action="store_true",
                        help="also stream ISAM2 relinearising every variable at every update (~150 ms a tick)")
    args = parser.parse_args(argv)
    if not args.default_threads:
        jaxpush.realtime.use_one_cpu_thread()
    seeds = args.seeds or (1 if args.quick else 2)
    optimum_ticks = 500 if args.quick else 2000
    # BatchFixedLagSmoother re-solves its window to convergence every tick (~0.2 s each in
    # Python), so the stream is a 15 s stretch of the procedure (4 s when quick)
    stream_ticks = 400 if args.quick else 1500
    lag = 200

    results = {"machine": platform.processor() or platform.machine(), "backend": jax.default_backend(),
               "gtsam": gtsam.__version__ if hasattr(gtsam, "__version__") else "4.3", "quick": args.quick,
               "scenario": "jaxpush.sim.standard_procedure rect1/plywood", "optimum": [], "latency": []}
    print("1. same optimum: jaxpush.smooth vs GTSAM batch LM, identical graphs, same initial trajectory")
    for seed in range(seeds):
        run = jaxpush.sim.standard_procedure("rect1", "plywood", seed=seed)
        for form in ("paper", "safe"):
            params = run.default_params(motion_form=form)
            meas = run.measurements[:optimum_ticks]
            row = {"seed": seed, "motion_form": form, **optimum_agreement(meas, run.shape, params)}
            results["optimum"].append(row)
            print(f"  seed {seed} {form:5s}: T={row['ticks']} factors={row['factors']} cost {row['cost_jaxpush']:.9g} "
                  f"vs {row['cost_gtsam']:.9g} (rel {row['cost_rel_diff']:.1e}); max |Δpose| "
                  f"{row['max_trans_diff_m']:.1e} m, {row['max_rot_diff_rad']:.1e} rad; "
                  f"GTSAM LM {row['gtsam_s']:.1f} s")

    run = jaxpush.sim.standard_procedure("rect1", "plywood", seed=0)
    params = run.default_params()
    T = min(len(run), stream_ticks)
    meas, truth, t = run.measurements[:T], run.truth[:T], run.t[:T]
    print(f"\n2. latency and accuracy on one {T}-tick stream (100 Hz), per tick")
    rows = [stream_jaxpush(meas, truth, run.shape, params, lag)]
    kinds = ["ISAM2", "IncrementalFixedLagSmoother", "BatchFixedLagSmoother"]
    kinds += ["ISAM2-relinearise-all"] if args.isam2_relinearise_all else []
    with gtsam_on_all_cpus():
        for kind in kinds:
            rows.append(stream_gtsam(kind, meas, truth, t, run.shape, params, lag))
    reference = filtered_map(meas, run.shape, params)
    ref_err = jaxpush.metrics.rmse(reference, truth)
    results["filtered_map"] = {"trans_rmse_mm": ref_err.trans_rmse_mm, "rot_rmse_deg": ref_err.rot_rmse_deg}
    for r in rows:  # RMS distance from the filtered MAP, as an RMSE against it
        gap = jaxpush.metrics.rmse(r.pop("estimates"), reference)
        r["map_gap_mm"], r["map_gap_deg"] = gap.trans_rmse_mm, gap.rot_rmse_deg
    print(f"  {'estimator':<42} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8} {'first s':>8} {'mm':>6} {'deg':>6} "
          f"{'MAP gap mm':>10} {'deg':>6}")
    for r in rows:
        print(f"  {r['estimator']:<42} {r['p50_ms']:8.3f} {r['p99_ms']:8.3f} {r['max_ms']:8.2f} "
              f"{r['first_call_s']:8.2f} {r['trans_rmse_mm']:6.2f} {r['rot_rmse_deg']:6.2f} "
              f"{r['map_gap_mm']:10.4f} {r['map_gap_deg']:6.4f}")
    print(f"  {'exact filtered MAP (full history, converged)':<42} {'':>35} {ref_err.trans_rmse_mm:6.2f} "
          f"{ref_err.rot_rmse_deg:6.2f}")
    ours = rows[0]
    ratios = {r["estimator"]: {"p50": r["p50_ms"] / ours["p50_ms"], "p99": r["p99_ms"] / ours["p99_ms"],
                               "max": r["max_ms"] / ours["max_ms"]} for r in rows[1:]}
    for name, ratio in ratios.items():
        print(f"  {name}: p50 ×{ratio['p50']:.1f}, p99 ×{ratio['p99']:.1f}, max ×{ratio['max']:.1f} of jaxpush's")
    results["latency"] = rows
    results["ratios_vs_jaxpush"] = ratios
    accuracy_seeds = range(args.accuracy_seeds or (2 if args.quick else 5))
    print(f"\n3. RMSE on {len(accuracy_seeds)} logs ({stream_ticks}-tick streams, seeds {list(accuracy_seeds)}; "
          "seed 0 is the stream above)")
    results["accuracy_over_logs"] = accuracy_over_logs(accuracy_seeds, stream_ticks, lag)
    mean = results["accuracy_over_logs"]["mean"]
    worst = max(results["optimum"], key=lambda r: r["cost_rel_diff"])
    results["targets"] = {
        "same_optimum": all(r["cost_rel_diff"] <= 1e-6 and r["max_trans_diff_m"] <= 1e-6
                            and r["max_rot_diff_rad"] <= 1e-6 for r in results["optimum"]),
        "p99_10x_below_batch_fixed_lag": ratios[rows[3]["estimator"]]["p99"] >= 10.0,
        "no_spike_above_2ms": ours["max_ms"] <= 2.0,
        "rmse_no_worse_than_any_gtsam": all(ours["trans_rmse_mm"] <= r["trans_rmse_mm"] + 1e-9
                                            and ours["rot_rmse_deg"] <= r["rot_rmse_deg"] + 1e-9 for r in rows[1:]),
        "mean_rmse_over_logs_no_worse_than_isam2_and_ifls": all(
            mean["jaxpush"][k] <= mean[n][k] for n in ("ISAM2", "IncrementalFixedLagSmoother")
            for k in ("trans_rmse_mm", "rot_rmse_deg")),
        # the incremental peers, which like jaxpush take about a millisecond a tick (the batch
        # fixed-lag smoother converges every tick, at 30-300 times the cost)
        "closer_to_the_filtered_map_than_isam2_and_ifls": all(
            ours["map_gap_mm"] <= r["map_gap_mm"] for r in rows[1:3]),
    }
    print(f"\n  worst optimum agreement: rel cost {worst['cost_rel_diff']:.1e}; targets: {results['targets']}")
    path = RESULTS.with_name("gtsam_peer_quick.json") if args.quick else RESULTS
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(results, indent=2))
    print(f"written {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
