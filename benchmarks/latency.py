"""Latency of the window smoother and the batch smoother on this machine.

Figures (printed and written to benchmarks/results/latency.json):

- per-tick latency of ``WindowEstimator.step`` (two fingers, all four costs, 2 LM
  iterations), from the Python call to ``block_until_ready``, for several window sizes:
  p50, p90, p99, max; the step's compile time; the number of recompiles during the run;
- ``smooth`` on a long log after compilation, ``vmap`` over a batch of logs against a
  Python loop, and the gradient through ``smooth`` (implicit differentiation) relative to
  the forward solve.

Usage: ``python benchmarks/latency.py [--quick] [--one-thread] [--offset] [--before COMMIT]`` (``--quick``:
fewer sizes and ticks, < 3 min; ``--one-thread``: start XLA's CPU backend with a single worker
thread first, the calling thread beside it, see :mod:`jaxpush.realtime`, and write
``latency_one_thread.json``; ``--before``: also time the step of the package at ``COMMIT``
against today's, below; ``--offset``: also the step with the camera offset on against off,
stepped alternately in this process, target on ≤ 1.3 × off at N = 200).

``--before COMMIT`` (default when given bare: the tree before the health checks of
``docs/design.md`` §7.1) imports that commit's package beside today's (:mod:`past_tree`) and
steps both estimators on the same log, alternately tick by tick in this process, so that
both see the same machine: on a shared VM the same code's p50 moves by tens of percent from
one process to the next, more than the difference measured. It reports both p50 and p99
and the rise of the p50 (target: at most 5 %).

The JSON also records whether the native block-tridiagonal kernel was in use
(``native_solver``; see :mod:`jaxpush.solvers.native`) and the N = 200 targets (p50 ≤ 0.5 ms,
p99 ≤ 1.5 ms; they are met with ``--one-thread``).

Each size also reports the same log run inside one compiled ``scan`` (the step's own work,
no Python call per tick) and the p50 of an empty jitted call with the same arguments.
"""

from __future__ import annotations

import argparse
import os
import json
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxpush
from jaxpush.solvers import native
from jaxpush.solvers.window import window_step_from_leaves

RESULTS = Path(__file__).parent / "results" / "latency.json"


def _timed(f, *args):
    start = time.perf_counter()
    out = jax.block_until_ready(f(*args))
    return out, time.perf_counter() - start


def _log(ticks, seed=0, shape="rect1"):
    """The first ``ticks`` ticks of the simulated standard procedure on plywood (its final
    dwell lengthened so that the log is long enough)."""
    dwell_end = max(1.0, (ticks - 4890) / 100 + 1.0)
    run = jaxpush.sim.standard_procedure(shape, "plywood", seed=seed, dwell_end=dwell_end)
    if len(run) < ticks:
        raise ValueError(f"the standard procedure gave {len(run)} ticks, fewer than {ticks}")
    return run.shape, run.measurements[:ticks]


def window_latency(shape, meas, params, size, iterations=2):
    """Per-tick latency (ms) of the window step over the whole log, and its compile time (s)."""
    est = jaxpush.WindowEstimator(shape, params, size=size, iterations=iterations)
    ticks = [meas[t] for t in range(len(meas))]  # the hardware loop hands over one tick at a time
    state = est.init(meas.vision_pose[0])
    (state, pose), compile_s = _timed(est.step, state, ticks[0])
    cache = window_step_from_leaves._cache_size()
    times = np.empty(len(ticks) - 1)
    for k, tick in enumerate(ticks[1:]):
        start = time.perf_counter()
        state, pose = est.step(state, tick)
        pose.block_until_ready()
        times[k] = time.perf_counter() - start
    ms = times * 1e3
    # the same steps inside one compiled scan (no Python call per tick): the step's own work
    scan = jax.jit(lambda m, p0: est.run(m, p0).poses)
    _timed(scan, meas, meas.vision_pose[0])
    scan_s = min(_timed(scan, meas, meas.vision_pose[0])[1] for _ in range(2))
    # the floor of a per-tick call: a jitted function of the same arguments that does nothing
    floor = jax.jit(lambda p, s, st, t: (st, st.slots[-1, :3] + t.vision_pose))
    floor_ms = []
    for tick in ticks[1:1001]:
        start = time.perf_counter()
        jax.block_until_ready(floor(params, shape, state, tick))
        floor_ms.append((time.perf_counter() - start) * 1e3)
    return {
        "size": size, "iterations": iterations, "ticks": len(ms), "compile_s": compile_s,
        "p50_ms": float(np.median(ms)), "p90_ms": float(np.percentile(ms, 90)),
        "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(ms.max()), "mean_ms": float(ms.mean()),
        "recompiles": int(window_step_from_leaves._cache_size() - cache),
        "finite": bool(np.all(np.isfinite(np.asarray(pose)))),
        "in_scan_ms_per_tick": 1e3 * scan_s / len(meas), "call_floor_p50_ms": float(np.median(floor_ms)),
    }


BEFORE_HEALTH_CHECKS = "7a15adc"  # the last commit before the window's health checks


def before_after(commit, size, ticks=3000, iterations=2):
    """Per-tick latency (ms) of ``WindowEstimator.step`` at ``commit`` ("before") and in this
    tree ("after"), the two stepped alternately on the same simulated log (which of the two
    goes first alternates too), ``size`` slots, ``ticks`` ticks each."""
    from past_tree import import_past

    past = import_past(commit)

    def loop(package):
        run = package.sim.standard_procedure("rect1", "plywood", seed=0)
        est = package.WindowEstimator(run.shape, package.Params.default(run.shape), size=size, iterations=iterations)
        log = [run.measurements[t] for t in range(min(ticks, len(run)))]
        state, pose = est.step(est.init(run.measurements.vision_pose[0]), log[0])  # compile
        return est.step, state, log

    steps = {"before": loop(past), "after": loop(jaxpush)}
    states = {key: state for key, (_, state, _) in steps.items()}
    times = {"before": [], "after": []}
    for t in range(1, len(steps["after"][2])):
        for key in (("before", "after") if t % 2 else ("after", "before")):
            step, _, log = steps[key]
            start = time.perf_counter()
            states[key], pose = step(states[key], log[t])
            pose.block_until_ready()
            times[key].append(time.perf_counter() - start)
    before, after = (np.asarray(times[key]) * 1e3 for key in ("before", "after"))
    return {"commit": commit, "size": size, "ticks": len(after),
            "before_p50_ms": float(np.median(before)), "after_p50_ms": float(np.median(after)),
            "before_p99_ms": float(np.percentile(before, 99)), "after_p99_ms": float(np.percentile(after, 99)),
            "p50_rise": float(np.median(after) / np.median(before) - 1.0),
            "max_pose_difference_m": float(np.max(np.abs(np.asarray(states["after"].poses)
                                                       - np.asarray(states["before"].poses))))}


OFFSET_PRIOR_SIGMAS = (0.02, 0.02, np.radians(2.0))  # m, m, rad: benchmarks/self_calibration.py's prior


def offset_ratio(shape, meas, params, size, iterations=2):
    """Per-tick latency (ms) of ``WindowEstimator.step`` with the camera offset on
    (``Params.camera_offset_prior``) and off, the two stepped alternately on the same log
    (which goes first alternates too), ``size`` slots: the p50 and p99 of each and their
    ratios (target: on ≤ 1.3 × off at N = 200)."""
    prior = jaxpush.NoiseModel.from_sigmas(OFFSET_PRIOR_SIGMAS, name="camera_offset_prior")
    estimators = {"off": jaxpush.WindowEstimator(shape, params, size=size, iterations=iterations),
                  "on": jaxpush.WindowEstimator(shape, params.replace(camera_offset_prior=prior), size=size,
                                                iterations=iterations)}
    ticks = [meas[t] for t in range(len(meas))]
    states = {key: est.step(est.init(meas.vision_pose[0]), ticks[0])[0] for key, est in estimators.items()}
    times = {"off": [], "on": []}
    for t in range(1, len(ticks)):
        for key in (("off", "on") if t % 2 else ("on", "off")):
            start = time.perf_counter()
            states[key], pose = estimators[key].step(states[key], ticks[t])
            pose.block_until_ready()
            times[key].append(time.perf_counter() - start)
    off, on = (np.asarray(times[key]) * 1e3 for key in ("off", "on"))
    return {"size": size, "ticks": len(on), "off_p50_ms": float(np.median(off)), "on_p50_ms": float(np.median(on)),
            "off_p99_ms": float(np.percentile(off, 99)), "on_p99_ms": float(np.percentile(on, 99)),
            "p50_ratio": float(np.median(on) / np.median(off)),
            "p99_ratio": float(np.percentile(on, 99) / np.percentile(off, 99))}


def batch_figures(shape, params, ticks, batch, repeats=3):
    """``smooth`` after compile on a log of ``ticks``; vmap over ``batch`` logs vs a loop; gradient cost."""
    _, meas = _log(ticks)
    smooth = jax.jit(lambda m, p: jaxpush.smooth(m, shape, p))
    result, compile_s = _timed(smooth, meas, params)
    run_s = min(_timed(smooth, meas, params)[1] for _ in range(repeats))

    logs = [_log(ticks // 4, seed=s)[1] for s in range(batch)]
    stacked = jax.tree.map(lambda *a: jnp.stack(a), *logs)
    batched = jax.jit(jax.vmap(lambda m: jaxpush.smooth(m, shape, params).poses))
    _timed(batched, stacked)
    vmap_s = min(_timed(batched, stacked)[1] for _ in range(repeats))
    single = jax.jit(lambda m: jaxpush.smooth(m, shape, params).poses)
    _timed(single, logs[0])

    def loop():
        return [single(m) for m in logs]

    loop_s = min(_timed(loop)[1] for _ in range(repeats))

    weights = jnp.asarray(np.random.default_rng(0).normal(size=(ticks, 3)))
    loss = jax.jit(lambda p: jnp.sum(weights * jaxpush.smooth(meas, shape, p).poses))
    grad = jax.jit(jax.grad(lambda p: jnp.sum(weights * jaxpush.smooth(meas, shape, p).poses)))
    _timed(loss, params)
    forward_s = min(_timed(loss, params)[1] for _ in range(repeats))
    _, grad_compile_s = _timed(grad, params)
    grad_s = min(_timed(grad, params)[1] for _ in range(repeats))
    return {
        "smooth": {"ticks": ticks, "compile_s": compile_s, "run_s": run_s, "iterations": int(result.iterations),
                   "ms_per_iteration": 1e3 * run_s / max(int(result.iterations), 1)},
        "vmap": {"logs": batch, "ticks_each": ticks // 4, "vmap_s": vmap_s, "loop_s": loop_s,
                 "speedup": loop_s / vmap_s},
        "gradient": {"ticks": ticks, "forward_s": forward_s, "grad_s": grad_s, "grad_compile_s": grad_compile_s,
                     "grad_over_forward": grad_s / forward_s,
                     "backward_only_s": grad_s - forward_s},
    }


def _targets(windows, before_after=(), offset=()):
    """The issues' per-step targets at N = 200: ``{name: (value, met)}`` (ms, or the p50's rise)."""
    row = next((r for r in windows if r["size"] == 200), None)
    targets = {} if row is None else {"N200_p50_at_most_0.5ms": (row["p50_ms"], row["p50_ms"] <= 0.5),
                                      "N200_p99_at_most_1.5ms": (row["p99_ms"], row["p99_ms"] <= 1.5)}
    for r in before_after:
        targets[f"N{r['size']}_p50_rise_at_most_5pct"] = (r["p50_rise"], r["p50_rise"] <= 0.05)
    for r in offset:
        if r["size"] == 200:
            targets["N200_offset_on_p50_at_most_1.3x_off"] = (r["p50_ratio"], r["p50_ratio"] <= 1.3)
    return targets


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="fewer sizes and ticks (under 3 minutes)")
    parser.add_argument("--out", default=None, help="default: results/latency.json (latency_one_thread.json)")
    parser.add_argument("--one-thread", action="store_true",
                        help="give XLA's CPU backend one worker thread first, the caller on its CPU "
                             "(jaxpush.realtime.use_one_cpu_thread)")
    parser.add_argument("--sizes", type=int, nargs="+", default=None, help="window sizes (default: 50 100 200 400 "
                        "1000; --quick: 50 200)")
    parser.add_argument("--window-only", action="store_true", help="skip the batch smoother's figures")
    parser.add_argument("--offset", action="store_true", help="also time the step with the camera offset on "
                        "against off, alternately in this process")
    parser.add_argument("--before", nargs="?", const=BEFORE_HEALTH_CHECKS, default=None, metavar="COMMIT",
                        help="also time the step at COMMIT against today's, alternately in this process (default "
                             f"COMMIT: {BEFORE_HEALTH_CHECKS}, before the health checks; needs git history)")
    args = parser.parse_args(argv)
    if args.one_thread:
        worker = jaxpush.realtime.use_one_cpu_thread()
        print(f"XLA CPU backend started with one worker thread (on CPU {worker})")
    name = "latency" + ("_one_thread" if args.one_thread else "") + ("_quick" if args.quick else "")
    args.out = args.out or str(RESULTS.with_name(name + ".json"))
    sizes = args.sizes or ([50, 200] if args.quick else [50, 100, 200, 400, 1000])
    ticks = 1500 if args.quick else 5200
    shape, meas = _log(ticks)
    params = jaxpush.Params.default(shape)
    print(f"window step: simulated standard procedure, rect1, 2 fingers, all four costs, {len(meas)} ticks at 100 Hz "
          f"({jax.default_backend()}, {platform.processor() or platform.machine()})")
    windows = []
    for size in sizes:
        row = window_latency(shape, meas, params, size)
        windows.append(row)
        print(f"  N={size:5d}: p50 {row['p50_ms']:.3f} ms  p90 {row['p90_ms']:.3f}  p99 {row['p99_ms']:.3f}  "
              f"max {row['max_ms']:.3f}  compile {row['compile_s']:.1f} s  recompiles {row['recompiles']}  "
              f"(in one scan {row['in_scan_ms_per_tick']:.3f} ms/tick; empty call {row['call_floor_p50_ms']:.3f} ms)")
    base = next((r for r in windows if r["size"] == 50), None)
    for r in windows:
        r["p50_over_N50"] = r["p50_ms"] / base["p50_ms"] if base else None
    batch = {} if args.window_only else batch_figures(shape, params, 1000 if args.quick else 5000,
                                                      8 if args.quick else 32)
    out = {"quick": args.quick, "one_thread": args.one_thread, "machine": platform.platform(),
           "cpus": len(os.sched_getaffinity(0)), "jax": jax.__version__,
           "native_solver": native.available(), "window": windows, **batch}
    if not args.window_only:
        _print_batch(batch)
    if args.before:
        for size in sizes:
            row = before_after(args.before, size)
            out.setdefault("before_after", []).append(row)
            print(f"  N={size:5d}, step at {row['commit']} vs now, alternately, {row['ticks']} ticks: p50 "
                  f"{row['before_p50_ms']:.3f} -> {row['after_p50_ms']:.3f} ms ({100 * row['p50_rise']:+.1f} %), "
                  f"p99 {row['before_p99_ms']:.3f} -> {row['after_p99_ms']:.3f} ms")
    if args.offset:
        for size in sizes:
            row = offset_ratio(shape, meas, params, size)
            out.setdefault("offset", []).append(row)
            print(f"  N={size:5d}, step with the camera offset on vs off, alternately, {row['ticks']} ticks: p50 "
                  f"{row['off_p50_ms']:.3f} -> {row['on_p50_ms']:.3f} ms (x{row['p50_ratio']:.2f}), p99 "
                  f"{row['off_p99_ms']:.3f} -> {row['on_p99_ms']:.3f} ms (x{row['p99_ratio']:.2f})")
    targets = _targets(windows, out.get("before_after", []), out.get("offset", []))
    for name, (value, ok) in targets.items():
        unit = "" if "rise" in name or name.endswith("x_off") else " ms"
        print(f"target {name}: {'PASS' if ok else 'MISS'} ({value:.3f}{unit})")
    out["targets"] = {name: {"value": value, "met": ok} for name, (value, ok) in targets.items()}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2))
    print(f"written to {args.out}")


def _print_batch(batch):
    s, v, g = batch["smooth"], batch["vmap"], batch["gradient"]
    print(f"smooth, T={s['ticks']}: {s['run_s'] * 1e3:.0f} ms after a {s['compile_s']:.1f} s compile "
          f"({s['iterations']} LM iterations, {s['ms_per_iteration']:.1f} ms each)")
    print(f"vmap over {v['logs']} logs of {v['ticks_each']} ticks: {v['vmap_s'] * 1e3:.0f} ms vs Python loop "
          f"{v['loop_s'] * 1e3:.0f} ms (x{v['speedup']:.2f})")
    print(f"gradient through smooth (implicit), T={g['ticks']}: {g['grad_s'] * 1e3:.0f} ms = "
          f"{g['grad_over_forward']:.2f} x the forward solve ({g['forward_s'] * 1e3:.0f} ms)")


if __name__ == "__main__":
    main()
