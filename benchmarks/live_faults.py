"""Live-path fault scenarios for ``benchmarks/robustness.py``: sender clocks, a stalled tick
loop, a killed recording server, and outlier tag frames that arrive late.

All on the simulated standard procedure of ``benchmarks/live.py`` (rect1, seed 0, tag
frames 50 ms late), each returning a dict of figures:

- :func:`clock_scenarios`: a :class:`jaxpush.live.server.Server` in this process (real
  sockets on 127.0.0.1) fed in real time by a sender whose clock starts at 0 s, at 1000 s,
  at UNIX time, an hour ahead of or behind the server's, or jumps +5 s and −1 h mid-run:
  estimates published, the fraction of those after the first tag frame that are fresh,
  clock jumps counted, tag frames too old to place, and the translation RMSE of the fresh
  estimates against the truth at their time on the sender's clock.
- :func:`stall_scenarios`: a :class:`jaxpush.live.LiveEstimator` whose ticks stop for 0.1,
  0.5 and 2 s mid-push while the samples go on: stalls counted, estimates stale after it,
  the time from the resumed tick to the first fresh estimate, and the error of the first
  fresh estimate and over the second after it, against the same ticks of an unbroken run.
- :func:`crash_scenario`: ``jaxpush serve --record`` killed with SIGKILL while the push is
  being sent to it: the seconds of samples :func:`jaxpush.io.mcap.read` recovers from the
  partial file, and the seconds lost (target: at most ``recording.FLUSH_S``, plus the
  messages in flight).
- :func:`late_outlier_scenarios`: one and four consecutive tag frames 0.2 m off, or with
  θ = 1e12, all arriving late: the largest difference of the present pose from the run
  with those frames dropped (target: 0), frames gated; and an object moved 8 cm by hand,
  seen only through late frames: the time from the first moved frame to the relocalisation.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import tempfile
import threading
import time
import warnings
from pathlib import Path

import numpy as np
import zmq

from jaxpush.io import mcap
from jaxpush.live import recording, replay as _replay, wire
from jaxpush.live.estimator import LiveEstimator, warm_up
from jaxpush.live.server import Server
from live import RATE_HZ, SIZE, params_of, simulated

LATENCY_S = 0.05
HOUR = 3600.0


def _sender(endpoint: str, plan, base: float, jumps, seconds: float):
    """Send ``plan`` (:func:`jaxpush.live.replay.messages`) in real time for ``seconds`` s of
    the log, stamped ``base + t + the jumps (at, by) passed``: the sender's clock. Stops
    early when the server goes away (nothing is queued for a server that is not there)."""
    context = zmq.Context()
    push = context.socket(zmq.PUSH)
    push.setsockopt(zmq.IMMEDIATE, 1)
    push.connect(endpoint)
    t0, start = plan[0][0], time.monotonic() + 0.2
    try:
        for t, fields in plan:
            if t - t0 > seconds:
                break
            time.sleep(max(0.0, start + (t - t0) - time.monotonic()))
            stamp = lambda s: base + (s - t0) + sum(by for at, by in jumps if t - t0 >= at)  # noqa: E731
            message = (wire.finger(stamp(fields[1]), fields[2], fields[3], fields[4]) if fields[0] == wire.FINGERS
                       else wire.pose(fields[0], stamp(fields[1]), fields[2]))
            try:
                push.send(message, zmq.NOBLOCK)
            except zmq.Again:  # the server is gone
                break
    finally:
        push.close(linger=1000)  # (a server that is gone holds nothing: IMMEDIATE)
        context.term()


def _collect(endpoint: str, stop: threading.Event, out: list):
    context = zmq.Context()
    sub = context.socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.setsockopt(zmq.RCVTIMEO, 100)
    sub.connect(endpoint)
    try:
        while not stop.is_set():
            try:
                out.append(json.loads(sub.recv()))
            except zmq.Again:
                pass
    finally:
        sub.close(linger=0)
        context.term()


CLOCKS = {  # name: (the sender's clock at the start, as a function of the server's; jumps (at s, by s))
    "from 0 s": (lambda now: 0.0, ()),
    "from 1000 s": (lambda now: 1000.0, ()),
    "UNIX time": (lambda now: time.time(), ()),
    "1 h ahead": (lambda now: now + HOUR, ()),
    "1 h behind": (lambda now: now - HOUR, ()),
    "jumps +5 s, then -1 h": (lambda now: 0.0, ((3.0, 5.0), (6.0, -HOUR))),
}


def _log_times(stamps, jumps):
    """Sender-clock times less its start (s) back on the log's clock, the jumps undone: a
    stamp belongs to the stretch between two jumps whose span, moved by the jumps before it,
    holds it (the stretches do not overlap for jumps longer than the stretches)."""
    edges = [0.0, *(at for at, _ in jumps), np.inf]
    shifts = np.cumsum([0.0, *(by for _, by in jumps)])
    out = np.full(len(stamps), np.nan)
    for start, end, shift in zip(edges[:-1], edges[1:], shifts):
        inside = (stamps - shift >= start - 0.5) & (stamps - shift < end + 0.5) & np.isnan(out)
        out[inside] = stamps[inside] - shift
    return out


def clock_scenarios(seconds: float) -> dict:
    run, streams = simulated(LATENCY_S)
    plan = _replay.messages(streams)
    truth, t_log = np.asarray(run.truth), np.asarray(run.t)
    out = {}
    for name, (start_of, jumps) in CLOCKS.items():
        jumps = tuple((at * seconds / 8.0, by) for at, by in jumps)  # the same share of a shorter run
        server = Server(run.shape, params_of(run), finger_radius=run.finger_radius, num_fingers=streams.num_fingers,
                        size=SIZE, sensors="tcp://127.0.0.1:0", estimates="tcp://127.0.0.1:0").start()
        received, stop = [], threading.Event()
        collector = threading.Thread(target=_collect, args=(server.estimates_endpoint, stop, received))
        collector.start()
        try:
            time.sleep(0.3)
            base = start_of(time.monotonic())
            _sender(server.sensors_endpoint, plan, base, jumps, seconds)
            time.sleep(0.3)
            counts = dict(server.estimator.counts)
        finally:
            stop.set()
            collector.join(10)
            server.stop()
        t = np.array([m["timestamp"]["sec"] + 1e-9 * m["timestamp"]["nsec"] for m in received])
        fresh = np.array([bool(m["fresh"]) for m in received])
        poses = np.array([[m["x"], m["y"]] for m in received], np.float64).reshape(-1, 2)
        log_t = _log_times(t - base, jumps) + t_log[0]
        first_tag = float(streams.tags.t_arrival[0] - t_log[0])
        after = (log_t - t_log[0]) > first_tag + 0.1
        keep = fresh & after & (log_t <= t_log[-1])
        nearest = np.clip(np.searchsorted(t_log, log_t[keep]), 0, len(t_log) - 1)
        err = 1e3 * np.linalg.norm(poses[keep] - truth[nearest, :2], axis=1)
        out[name] = {"published": int(len(received)), "fresh_after_first_tag": float(fresh[after].mean())
                     if after.any() else 0.0, "clock_jumps": counts["clock_jumps"],
                     "tag_frames_too_old": counts["tag_frames_too_old"],
                     "tag_frames_placed": counts["tag_frames_on_time"] + counts["tag_frames_late_placed"],
                     "tag_frames": counts["tag_frames"], "rmse_mm": float(np.sqrt(np.mean(err ** 2)))
                     if err.size else float("nan")}
    return out


def _events(streams, tag_poses=None):
    """The streams' pushes in arrival order: ``(time, kind, args)``; ``tag_poses`` (K, 3)
    replaces the frames' poses (K frames), None for a frame to drop."""
    events = [(t, "finger", (t, int(i), p, f)) for t, i, p, f in
              zip(streams.fingers.t, streams.fingers.finger, streams.fingers.position, streams.fingers.force)]
    poses = streams.tags.pose if tag_poses is None else tag_poses
    events += [(arrival, "tag", (capture, pose)) for capture, arrival, pose in
               zip(streams.tags.t_capture, streams.tags.t_arrival, poses) if pose is not None]
    events.sort(key=lambda e: (e[0], e[1] == "tag"))
    return events


def _ticked(run, streams, ticks, tag_poses=None, skip=range(0)):
    """A LiveEstimator on the run's tick grid fed ``streams`` in arrival order, not ticking
    on the ticks in ``skip``; its estimates by tick index."""
    live = LiveEstimator(run.shape, params_of(run), num_fingers=streams.num_fingers, size=SIZE, queue_size=0,
                         pose0=np.asarray(run.truth[0]))
    warm_up(live)
    events, i, out = _events(streams, tag_poses), 0, {}
    for k in range(ticks):
        tau = float(run.t[k])
        while i < len(events) and events[i][0] <= tau:
            getattr(live, f"push_{events[i][1]}")(*events[i][2])
            i += 1
        if k not in skip:
            out[k] = live.tick(tau)
    return out, live


def stall_scenarios(seconds: float) -> dict:
    run, streams = simulated(LATENCY_S)
    ticks = int(seconds * RATE_HZ)
    clean, _ = _ticked(run, streams, ticks)
    truth, out = np.asarray(run.truth), {}
    k0 = ticks // 3
    for stall_s in (0.1, 0.5, 2.0):
        k1 = k0 + int(round(stall_s * RATE_HZ))
        estimates, live = _ticked(run, streams, ticks, skip=range(k0, k1))
        stale = [k for k in range(k1, ticks) if not estimates[k].health["fresh"]]
        first_fresh = next(k for k in range(k1, ticks) if estimates[k].health["fresh"])
        err = lambda ks, e: 1e3 * np.array([np.linalg.norm(e[k].pose[:2] - truth[k, :2]) for k in ks])  # noqa: E731
        second = range(first_fresh, min(first_fresh + int(RATE_HZ), ticks))
        out[f"{stall_s:g} s"] = {"tick_stalls": live.counts["tick_stalls"], "stale_after": len(stale),
                                 "to_fresh_ms": 1e3 * (first_fresh - k1) / RATE_HZ,
                                 "first_fresh_error_mm": float(err([first_fresh], estimates)[0]),
                                 "second_after_rmse_mm": float(np.sqrt(np.mean(err(second, estimates) ** 2))),
                                 "unbroken_rmse_mm": float(np.sqrt(np.mean(err(second, clean) ** 2))),
                                 "too_far_ahead": live.counts["too_far_ahead"]}
    return out


def late_outlier_scenarios(seconds: float) -> dict:
    run, streams = simulated(LATENCY_S)
    ticks = int(seconds * RATE_HZ)
    K = len(streams.tags.pose)
    chosen0 = int(np.searchsorted(streams.tags.t_capture, run.t[ticks // 2]))
    out = {}
    for label, offset in (("0.2 m off", [0.2, 0.0, 0.0]), ("theta 1e12", [0.0, 0.0, 1e12])):
        for frames in (1, 4):
            chosen = range(chosen0, chosen0 + frames)
            wild = [p + offset if j in chosen else p for j, p in enumerate(np.asarray(streams.tags.pose))]
            dropped = [None if j in chosen else p for j, p in enumerate(np.asarray(streams.tags.pose))]
            gated, live = _ticked(run, streams, ticks, wild)
            reference, _ = _ticked(run, streams, ticks, dropped)
            diff = max(float(np.max(np.abs(gated[k].pose - reference[k].pose))) for k in gated)
            out[f"{frames} frame(s) {label}"] = {"max_difference_from_dropped": diff,
                                                 "gated": live.counts["tag_frames_late_gated"]}
    moved = [p + [0.08, 0.0, 0.0] if j >= chosen0 else p for j, p in enumerate(np.asarray(streams.tags.pose[:K]))]
    estimates, live = _ticked(run, streams, ticks, moved)
    relocalised = next((k for k in sorted(estimates) if estimates[k].health["relocalisations"] >= 1), None)
    first = float(streams.tags.t_capture[chosen0])
    out["moved 8 cm by hand, seen late"] = {
        "relocalisations": estimates[ticks - 1].health["relocalisations"],
        "to_relocalised_ms": None if relocalised is None else 1e3 * (float(run.t[relocalised]) - first)}
    return out


def crash_scenario(seconds: float) -> dict:
    """Kill ``jaxpush serve --record`` with SIGKILL while the push is being sent, ``seconds``
    s into it; the seconds of samples the partial file gives back."""
    run, streams = simulated(LATENCY_S)
    plan = _replay.messages(streams)
    with tempfile.TemporaryDirectory() as tmp:
        target = Path(tmp) / "killed.mcap"
        server = subprocess.Popen([sys.executable, "-m", "jaxpush.cli", "serve", "--shape", "rect1", "--sensors",
                                   "tcp://127.0.0.1:0", "--estimates", "tcp://127.0.0.1:0", "--record", str(target)],
                                  stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        sender = None
        try:
            endpoint = server.stdout.readline().split("sensors on ")[1].split(",")[0]
            sender = threading.Thread(target=_sender, args=(endpoint, plan, 0.0, (), seconds + 5.0))
            start = time.monotonic() + 0.2  # when _sender sends its first message
            sender.start()
            time.sleep(max(0.0, start + seconds - time.monotonic()))
            server.send_signal(signal.SIGKILL)
            sent = time.monotonic() - start
            server.wait(30)
        finally:
            if server.poll() is None:
                server.kill()
                server.wait()
            server.stdout.close()
            if sender is not None:
                sender.join(30)  # the sender stops by itself within its time limit
        (partial,) = Path(tmp).glob("killed.mcap.*.partial")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", mcap.IncompleteLogWarning)
            recovered = mcap.read(partial)
        span = float(recovered.t[-1] - recovered.t[0])
    return {"sent_s": sent, "recovered_s": span, "lost_s": sent - span, "flush_s": recording.FLUSH_S,
            "ticks_recovered": len(recovered)}


def run_all(quick: bool) -> dict:
    """Every scenario (shorter with ``quick``), printed as it finishes."""
    seconds = 4.0 if quick else 8.0
    out = {}
    for name, scenario, arg in (("clocks", clock_scenarios, seconds), ("stall", stall_scenarios, seconds),
                                ("late_outliers", late_outlier_scenarios, seconds),
                                ("crash", crash_scenario, seconds)):
        out[name] = scenario(arg)
        print(f"\nlive, {name}:")
        rows = out[name] if name != "crash" else {"SIGKILL": out[name]}
        for case, figures in rows.items():
            print(f"  {case:32s} " + ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                                               for k, v in figures.items()), flush=True)
    return out
