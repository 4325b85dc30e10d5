"""The live estimator: delay compensation, equivalence, ``serve``/``replay`` in real time, a soak.

Figures (printed and written to ``benchmarks/results/live.json``):

- ``delay``: the simulated standard procedure (rect1, seed 0) with the tag frames arriving
  50 and 100 ms after capture (:func:`simulated`), run tick by tick through :class:`jaxpush.live.LiveEstimator`
  (window 200, 2 iterations) with the frames placed at their capture ticks (``capture``,
  delay compensation) and at arrival (``arrival``): RMSE against the truth of the present
  pose (all ticks, and the ticks where the object moves), of the window's pose one latency
  back (``lagged_*``: where the frames sit in capture mode), and the CPU time per tick
  (median, p99) for both; and, as bounds, ``WindowEstimator.run`` offline on the same frames
  placed on their capture ticks (as if there were no latency) and on their arrival ticks.
- ``equivalence``: with no latency, frames on arrival and nothing dropped, the live
  estimates against ``WindowEstimator.step`` tick by tick and ``WindowEstimator.run`` on the
  ticks the live estimator assembled, and on :func:`jaxpush.streams.assemble`'s ticks: the
  largest difference (target ≤ 1e-9).
- ``idle`` and ``loaded``: ``jaxpush serve`` and ``jaxpush replay`` as separate processes,
  the standard procedure (tag latency 50 ms) replayed in real time; ``loaded`` with a CPU-burning process
  beside them. The server's loop reports ``missed_deadline_fraction`` (ticks finished later
  than 10 ms after due; target < 0.1 %), ``p50_ms``/``p99_ms``/``max_ms`` (from the newest
  message's arrival to the estimate published), ``dropped`` (messages refused or dropped by
  the server, plus any sent but never received).
- ``soak``: the server fed the log over and over for ``--soak`` seconds (default 600): its
  resident memory at the start and the end, compilations after the first tick (target 0),
  and the queue lengths at the start and the end (no growth).

Usage: ``python benchmarks/live.py [--quick] [--soak SECONDS] [--only SECTIONS]``
(``--quick``: 10 s of the log in process, 15 s replayed, a 15 s soak, under 3 minutes).
Run it on an otherwise idle machine: ``idle`` means it.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

import jaxpush
from jaxpush.live import replay as _replay, wire
from jaxpush.geometry import relative
from jaxpush.io import mcap
from jaxpush.live.estimator import LiveEstimator, warm_up
from jaxpush.sim import standard_procedure
from jaxpush.streams import TickSettings, assemble

RESULTS = Path(__file__).parent / "results" / "live.json"
RATE_HZ, SIZE = 100.0, 200


def simulated(latency_s: float):
    """The standard procedure (rect1, seed 0) and its sensor streams with the tag frames
    arriving ``latency_s`` after capture: a finger sample per tick, and the simulator's tag
    frames (:func:`jaxpush.sim.sensors.tag_frames`: 30 Hz, its noise, bias, outliers and
    camera error) drawn from the truth with the same seed for every latency, hidden where
    the procedure's own tag was (no frame within two ticks), so the latencies differ in the
    arrival times only."""
    from jaxpush.sim.sensors import TagSettings, tag_frames
    from jaxpush.streams import FingerSamples, PoseSamples, Streams

    run = standard_procedure("rect1", seed=0, tag_latency_s=0.0)
    m, T, F = run.measurements, len(run), run.measurements.num_fingers
    valid = np.asarray(m.vision_valid)
    hidden = ~np.convolve(valid, np.ones(5), mode="same").astype(bool)
    tags, _ = tag_frames(run.t, np.asarray(run.truth), np.random.default_rng(1), TagSettings(latency_s=latency_s),
                         occluded=hidden, camera=run.settings["drawn"]["camera"])
    fingers = FingerSamples(np.repeat(run.t, F), np.tile(np.arange(F), T), np.asarray(m.finger_pos).reshape(-1, 2),
                            np.asarray(m.finger_force).reshape(-1, 2))
    return run, Streams(fingers, tags, PoseSamples(run.t, np.asarray(run.truth)), F, run.shape, run.finger_radius)


def params_of(run):
    """The default parameters with the simulated camera's extrinsic error undone (its bias
    would otherwise hide the latency's effect)."""
    undo = relative(np.asarray(run.settings["drawn"]["camera"], np.float64), np.zeros(3))
    return run.default_params().replace(camera_correction=undo)


def _live_run(run, streams, placement: str, seconds: float | None, lag: int = 0, pose0=None):
    """Feed ``streams`` in arrival order into a LiveEstimator ticking on the run's tick grid;
    returns (estimates, CPU s per tick, ticks) and, with ``lag`` > 0, also the window's
    pose ``lag`` ticks back at each tick (T, 3) (NaN until the window holds it)."""
    T = len(run) if seconds is None else min(len(run), int(seconds * RATE_HZ))
    live = LiveEstimator(run.shape, params_of(run), num_fingers=streams.num_fingers, size=SIZE, tags=placement,
                         queue_size=0, pose0=pose0)
    warm_up(live)
    events = _replay.messages(streams)
    pushes = {wire.FINGERS: lambda f: live.push_finger(f[1], f[2], f[3], f[4]),
              wire.TAG: lambda f: live.push_tag(f[1], f[2]), wire.TRUTH: lambda f: None}
    estimates, cpu, i = [], [], 0
    lagged = np.full((T, 3), np.nan)
    for k in range(T):
        tau = float(run.t[k])
        while i < len(events) and events[i][0] <= tau:
            pushes[events[i][1][0]](events[i][1])
            i += 1
        start = time.process_time()
        estimates.append(live.tick(tau))
        cpu.append(time.process_time() - start)
        if lag and k >= lag:
            lagged[k - lag] = np.asarray(live.state.poses[-1 - lag])
    if lag:
        return estimates, np.asarray(cpu), T, lagged
    return estimates, np.asarray(cpu), T


MOVING_M_PER_S = 0.005  # ticks where the object moves faster than this are "moving"


def _rmse(estimates, truth):
    """RMSE of the estimates over all ticks and over the ticks where the object moves."""
    return _rmse_of(np.stack([e.pose for e in estimates]), truth)


def _rmse_of(poses, truth):
    truth = truth[: len(poses)]
    err = poses - truth
    speed = np.linalg.norm(np.gradient(truth[:, :2], axis=0), axis=1) * RATE_HZ
    out = {}
    for name, keep in (("", np.ones(len(err), bool)), ("moving_", speed > MOVING_M_PER_S)):
        out[f"{name}rmse_mm"] = float(1e3 * np.sqrt(np.mean(np.sum(err[keep, :2] ** 2, axis=1))))
        out[f"{name}rmse_deg"] = float(np.degrees(np.sqrt(np.mean(err[keep, 2] ** 2))))
    return out


def delay(seconds):
    out = {}
    for latency in (0.05, 0.10):
        run, streams = simulated(latency)
        truth = np.asarray(run.truth)
        row = {}
        for placement in ("capture", "arrival"):
            lag = int(round(latency * RATE_HZ))
            estimates, cpu, T, lagged = _live_run(run, streams, placement, seconds, lag)
            keep = np.isfinite(lagged[:, 0])
            past = {f"lagged_{k}": v for k, v in _rmse_of(lagged[keep], truth[:T][keep]).items()}
            row[placement] = {**_rmse(estimates, truth), **past, "cpu_ms_median": float(1e3 * np.median(cpu)),
                              "cpu_ms_p99": float(1e3 * np.percentile(cpu, 99)), "ticks": T,
                              "tag_frames_late_placed": estimates[-1].health["tag_frames_late_placed"],
                              "tag_frames_too_old": estimates[-1].health["tag_frames_too_old"]}
            r = row[placement]
            print(f"  latency {latency * 1e3:.0f} ms, {placement:8s}: {r['rmse_mm']:.2f} mm {r['rmse_deg']:.2f}° "
                  f"(moving: {r['moving_rmse_mm']:.2f} mm {r['moving_rmse_deg']:.2f}°; {lag} ticks back: "
                  f"{r['lagged_rmse_mm']:.2f} mm {r['lagged_rmse_deg']:.2f}°) "
                  f"CPU/tick median {r['cpu_ms_median']:.2f} ms p99 {r['cpu_ms_p99']:.2f} ms", flush=True)
        # bounds: the same frames known at their capture ticks with no latency, and at arrival
        window = jaxpush.WindowEstimator(run.shape, params_of(run), size=SIZE)
        for tags in ("capture", "arrival"):
            ticks = assemble(streams, TickSettings(tags=tags, max_tag_delay_s=1.0)).measurements[:T]
            row[f"offline_{tags}_ticks"] = _rmse_of(np.asarray(window.run(ticks)), truth)
        r = row["offline_capture_ticks"]
        print(f"  latency {latency * 1e3:.0f} ms, the window offline with the frames at their capture ticks (as if "
              f"no latency): {r['rmse_mm']:.2f} mm {r['rmse_deg']:.2f}° (moving: {r['moving_rmse_mm']:.2f} mm)",
              flush=True)
        out[f"{int(round(latency * 1e3))}ms"] = row
    return out


def equivalence(seconds):
    """The live estimates against ``WindowEstimator`` offline on the same ticks. Frames go on
    arrival here: in capture mode a frame captured just after a tick (nearer to it than to
    the next) arrives after it and is placed back in its slot, which offline ticks cannot
    show. Both start from the true first pose."""
    run, streams = simulated(0.0)
    pose0 = np.asarray(run.truth[0])
    estimates, _, T = _live_run(run, streams, "arrival", seconds, pose0=pose0)
    live = np.stack([e.pose for e in estimates])
    stepped = jaxpush.Measurements(*(np.stack([np.asarray(getattr(e.measurements, f)) for e in estimates])
                                     for f in ("vision_pose", "vision_valid", "finger_pos", "finger_force")))
    window = jaxpush.WindowEstimator(run.shape, params_of(run), size=SIZE)
    offline = np.asarray(window.run(stepped, pose0))
    state, looped = window.init(pose0, num_fingers=stepped.num_fingers), []
    for k in range(T):  # the same ticks through WindowEstimator.step, one call per tick
        state, pose = window.step(state, jax.tree_util.tree_map(lambda a: a[k], stepped))
        looped.append(np.asarray(pose))
    looped = np.stack(looped)
    assembled = assemble(streams, TickSettings(tags="arrival")).measurements[:T]
    on_assembled = np.asarray(window.run(assembled, pose0))
    dropped = sum(estimates[-1].health[k] for k in ("bad_values", "bad_timestamps", "out_of_order",
                                                    "too_far_ahead", "tag_frames_too_old"))
    out = {"ticks": T, "dropped": int(dropped), "max_abs_vs_step_loop": float(np.abs(live - looped).max()),
           "max_abs_vs_live_ticks": float(np.abs(live - offline).max()),
           "max_abs_vs_assembled_ticks": float(np.abs(live - on_assembled).max()),
           "ticks_equal_to_run_bitwise": int(np.argmax(np.abs(live - offline).max(1) > 0)) or T,
           "ticks_over_1e-9_vs_run": int((np.abs(live - offline).max(1) > 1e-9).sum())}
    print(f"  live vs WindowEstimator.step tick by tick: {out['max_abs_vs_step_loop']:.1e}; "
          f"vs WindowEstimator.run: {out['max_abs_vs_live_ticks']:.1e} on its ticks, "
          f"{out['max_abs_vs_assembled_ticks']:.1e} on assemble()'s; {dropped} dropped", flush=True)
    return out


def _jaxpush(*args):
    return [sys.executable, "-m", "jaxpush.cli", *args]


def _start_server(folder: Path, name: str, extra=()):
    stats = folder / f"{name}.json"
    server = subprocess.Popen(_jaxpush("serve", "--shape", "rect1", "--sensors", "tcp://127.0.0.1:0",
                                       "--estimates", "tcp://127.0.0.1:0", "--stats", str(stats), "--duration",
                                       "1500", *extra), stdout=subprocess.PIPE, text=True)
    line = server.stdout.readline()
    if not line.startswith("serving"):
        server.kill()
        raise RuntimeError(f"jaxpush serve did not start: {line!r}")
    endpoint = line.split("sensors on ")[1].split(",")[0]
    return server, endpoint, stats


def _stop(server) -> str:
    server.send_signal(signal.SIGINT)
    rest, _ = server.communicate(timeout=60)
    return rest


def served(log: Path, folder: Path, name: str, seconds: float, burn: bool):
    burner = subprocess.Popen([sys.executable, "-c", "import time\nend = time.time() + 900\nwhile time.time() < end: "
                                                     "pass"]) if burn else None
    try:
        server, endpoint, stats_path = _start_server(folder, name)
        sent = subprocess.run(_jaxpush("replay", str(log), "--to", endpoint, "--seconds", str(seconds)),
                              capture_output=True, text=True, timeout=seconds + 120)
        time.sleep(0.5)
        _stop(server)
    finally:
        if burner is not None:
            burner.kill()
            burner.wait()
    stats = json.loads(stats_path.read_text())
    n_sent = int(sent.stdout.split("sent ")[1].split()[0])
    c = stats["counts"]
    refused = sum(c[k] for k in ("wire_garbage", "wire_unknown_version", "wire_unknown_topic", "wire_bad_fields",
                                 "flood_dropped", "bad_finger_index", "bad_values", "bad_timestamps", "out_of_order",
                                 "too_far_ahead", "tag_frames_too_old"))
    out = {k: stats[k] for k in ("missed_deadline_fraction", "p50_ms", "p99_ms", "max_ms", "late_p99_ms",
                                 "late_max_ms", "ticks")}
    out.update(dropped=int(refused + n_sent - stats["received"]), sent=n_sent, received=stats["received"],
               ticks_skipped=c["ticks_skipped"], estimates=c["ticks"])
    print(f"  {name}: {out['missed_deadline_fraction']:.3%} past the deadline over {out['ticks']} ticks, latency "
          f"p50 {out['p50_ms']:.2f} ms p99 {out['p99_ms']:.2f} ms max {out['max_ms']:.2f} ms, "
          f"{out['dropped']} dropped of {n_sent}", flush=True)
    return out


def soak(log: Path, folder: Path, seconds: float, every: float):
    server, endpoint, stats_path = _start_server(folder, "soak", ("--report-every", str(every)))
    reports = []
    end = time.monotonic() + seconds
    replays = 0
    try:
        while time.monotonic() < end:
            left = end - time.monotonic()
            subprocess.run(_jaxpush("replay", str(log), "--to", endpoint, "--seconds", str(max(1.0, min(left, 45)))),
                           capture_output=True, timeout=left + 120)
            replays += 1
    finally:
        rest = _stop(server)
    for line in rest.splitlines():
        if line.startswith("report: "):
            reports.append(json.loads(line[len("report: "):]))
    stats = json.loads(stats_path.read_text())
    first, last = reports[0], reports[-1]
    out = {"seconds": seconds, "replays": replays, "reports": reports,
           "rss_mb_start": first["rss_mb"], "rss_mb_end": last["rss_mb"],
           "compiles_after_first_report": last["compiles"] - first["compiles"],
           "queues_start": {k: first[k] for k in ("frames_pending", "finger_samples_held")},
           "queues_end": {k: last[k] for k in ("frames_pending", "finger_samples_held")},
           "missed_deadline_fraction": stats["missed_deadline_fraction"], "ticks": stats["ticks"]}
    print(f"  soak {seconds:.0f} s ({replays} replays): RSS {out['rss_mb_start']:.0f} -> {out['rss_mb_end']:.0f} MiB, "
          f"{out['compiles_after_first_report']} compilations after the first report, queues "
          f"{out['queues_start']} -> {out['queues_end']}, {out['missed_deadline_fraction']:.3%} past the deadline",
          flush=True)
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="10 s of the log in process, 15 s replayed, a 15 s soak")
    parser.add_argument("--soak", type=float, default=None, help="soak seconds (default 600; --quick: 15)")
    parser.add_argument("--only", default=None, help="comma-separated sections to run (delay, equivalence, served, "
                                                         "soak); the others are kept from the JSON file")
    args = parser.parse_args()
    seconds = 10.0 if args.quick else None
    soak_s = args.soak if args.soak is not None else (15.0 if args.quick else 600.0)
    path = RESULTS.with_name("live_quick.json") if args.quick else RESULTS
    sections = {"delay", "equivalence", "served", "soak"} if args.only is None else set(args.only.split(","))
    results = json.loads(path.read_text()) if args.only is not None and path.exists() else {}
    results.update(quick=args.quick, machine={"cpus": os.cpu_count()})
    if "delay" in sections:
        print("delay compensation (in process, tick by tick):", flush=True)
        results["delay"] = delay(seconds)
    if "equivalence" in sections:
        print("equivalence:", flush=True)
        results["equivalence"] = equivalence(seconds)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        log = folder / "push.mcap"
        mcap.write(log, simulated(0.05)[1])  # frames arriving 50 ms after capture
        replay_s = 15.0 if args.quick else 50.0
        if "served" in sections:
            print("serve + replay, separate processes:", flush=True)
            results["idle"] = served(log, folder, "idle", replay_s, burn=False)
            results["loaded"] = served(log, folder, "loaded", replay_s, burn=True)
        if "soak" in sections:
            print("soak:", flush=True)
            results["soak"] = soak(log, folder, soak_s, every=min(30.0, soak_s / 3))
    results["targets"] = {"missed_deadline_fraction_below": 0.001, "equivalence_max_abs": 1e-9,
                          "compiles_after_first_report": 0}
    path.parent.mkdir(exist_ok=True)
    path.write_text(json.dumps(results, indent=1))
    print(f"written to {path}")


if __name__ == "__main__":
    main()
