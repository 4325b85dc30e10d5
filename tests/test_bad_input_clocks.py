"""`jaxpush serve` fed by clients that are not jaxpush, on any sender clock.

Each case runs the server as its own process and a client written from `docs/wire.md` alone
as another: a Python program that builds the JSON messages itself (pyzmq, no jaxpush), and
the C++ feed of `docs/guide/live.md` compiled with g++ (where cppzmq is installed; skipped
with the reason otherwise). The client plays a simulated push in real time, stamped on a
clock that starts at 0, at 1000 s, at UNIX time, or hours ahead of the server's, and one
that jumps forward and back mid-run. The test subscribes to the estimates and checks that
they come on the sender's clock, tick by tick, fresh, tracking the object, and that every
tag frame found its tick.
"""

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import jaxpush
from helpers import free_endpoint

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
SECONDS = 4.0  # of the push played
TAG_LATENCY_S = 0.05  # tag frames arrive this long after capture
ESTIMATE_TOPIC = "/estimate/live"

# The client: wire messages built by hand from docs/wire.md, sent at their times on a clock
# that reads BASE at the start and jumps by each (at, by) of JUMPS (s).
CLIENT = r'''
import json, math, sys, time
import zmq

endpoint, base, jumps = sys.argv[1], float(sys.argv[2]), json.loads(sys.argv[3])  # samples on stdin

def stamp(t):
    sec = math.floor(t)
    return {"sec": int(sec), "nsec": min(int((t - sec) * 1e9), 999999999)}

def clock(t):
    return base + t + sum(by for at, by in jumps if t >= at)

push = zmq.Context().socket(zmq.PUSH)
push.connect(endpoint)
start = time.monotonic()
for line in sys.stdin:
    fields = line.split()
    t = float(fields[1])
    time.sleep(max(0.0, start + t - time.monotonic()))
    if fields[0] == "finger":
        finger, px, py, fx, fy = int(fields[2]), *map(float, fields[3:7])
        message = {"version": 1, "topic": "/fingers", "timestamp": stamp(clock(t)), "finger": finger,
                   "position": {"x": px, "y": py}, "force": {"x": fx, "y": fy}}
    else:
        captured, x, y, theta = map(float, fields[2:6])
        message = {"version": 1, "topic": "/tag", "timestamp": stamp(clock(t) - (t - captured)),
                   "frame_id": "world", "x": x, "y": y, "theta": theta}
    push.send(json.dumps(message).encode())
push.close(linger=2000)
'''


@pytest.fixture(scope="module")
def push(tmp_path_factory):
    """A simulated two-finger push as the client's sample lines, and its ground truth."""
    folder = tmp_path_factory.mktemp("clocks")
    run = jaxpush.sim.random_pushes("rect1", "plywood", seed=3, num_pushes=2)
    log = jaxpush.io.mcap.read(jaxpush.io.mcap.write(folder / "push.mcap", run))
    s = log.streams
    lines = []
    f, g = s.fingers, s.tags
    for j in np.nonzero(f.t <= SECONDS)[0]:
        values = " ".join(repr(float(v)) for v in (*f.position[j], *f.force[j]))
        lines.append((float(f.t[j]), f"finger {float(f.t[j])!r} {int(f.finger[j])} {values}"))
    for j in np.nonzero(g.t_capture <= SECONDS - TAG_LATENCY_S)[0]:
        arrival = float(g.t_capture[j]) + TAG_LATENCY_S
        pose = " ".join(repr(float(v)) for v in g.pose[j])
        lines.append((arrival, f"tag {arrival!r} {float(g.t_capture[j])!r} {pose}"))
    lines.sort(key=lambda line: line[0])
    path = folder / "samples.txt"
    path.write_text("".join(text + "\n" for _, text in lines))
    captures = np.array([float(text.split()[2]) for _, text in lines if text.startswith("tag")])
    return {"path": path, "truth": s.truth, "frames": len(captures), "captures": captures, "folder": folder}


def _feed(push, client, stdin=None, fingers=2):
    """Run the server (expecting ``fingers``) and the ``client`` command; returns the estimates
    published (dicts, in order), the server's statistics and what it wrote to stderr."""
    import zmq

    sensors, estimates = free_endpoint(), free_endpoint()
    stats = push["folder"] / f"stats-{time.monotonic_ns()}.json"
    server = subprocess.Popen([sys.executable, "-m", "jaxpush.cli", "serve", "--shape", "rect1", "--fingers", str(fingers),
                               "--window", "50", "--sensors", sensors, "--estimates", estimates, "--duration", "120",
                               "--stats", str(stats)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    received, stop, collector = [], threading.Event(), None
    context = zmq.Context()
    sub = context.socket(zmq.SUB)
    try:
        line = server.stdout.readline()  # "serving: ..." once compiled and bound
        assert line.startswith("serving:"), (line, server.stderr.read() if server.poll() is not None else "")
        sub.setsockopt(zmq.SUBSCRIBE, b"")
        sub.connect(estimates)

        def collect():
            while not stop.is_set():
                if sub.poll(50):
                    received.append(json.loads(sub.recv()))

        collector = threading.Thread(target=collect, daemon=True)
        collector.start()
        time.sleep(0.5)  # the subscription reaches the server
        with open(stdin) if stdin else open(os.devnull) as feed:
            done = subprocess.run(client(sensors), stdin=feed, capture_output=True, text=True, timeout=60)
        assert done.returncode == 0, done.stderr
        time.sleep(0.5)
    finally:
        stop.set()
        if collector is not None:
            collector.join(5)
        sub.close(linger=0)
        context.term()
        server.send_signal(signal.SIGINT)
        try:
            server.wait(60)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait()
    errors = server.stderr.read()
    assert server.returncode == 0, errors
    return received, json.loads(stats.read_text()), errors


def _push_times(stamps, base, jumps):
    """The push's own time (s) of each estimate stamp (on the sender's clock), passing the
    jumps in order where consecutive stamps step by one of them."""
    shift, pending, out = 0.0, list(jumps), []
    for i, stamp in enumerate(stamps):
        if i and pending and abs(stamp - stamps[i - 1] - pending[0][1]) < 0.5:
            shift += pending.pop(0)[1]
        out.append(stamp - base - shift)
    assert not pending, "a jump of the sender's clock is missing from the estimates' stamps"
    return np.asarray(out)


def _check(push, received, base, jumps):
    """The estimates: on the sender's clock, one per tick, fresh once the push is under way,
    near the truth, every tag frame on its tick, the jumps seen."""
    assert len(received) > 0.8 * SECONDS * 100, len(received)
    assert all(m["topic"] == ESTIMATE_TOPIC for m in received)
    stamps = np.array([m["timestamp"]["sec"] + 1e-9 * m["timestamp"]["nsec"] for m in received])
    t = _push_times(stamps, base, jumps)
    assert -0.1 <= t[0] and t[-1] <= SECONDS + 1.0, (stamps[0], stamps[-1], base)
    assert np.all(np.diff(t) > 0) and 0.005 < np.median(np.diff(t)) < 0.02, np.median(np.diff(t))
    later = t > 1.0
    assert later.any() and all(m["fresh"] for m, keep in zip(received, later) if keep)
    truth = push["truth"]
    xy = np.array([[m["x"], m["y"]] for m in received])[later]
    true_xy = np.stack([np.interp(t[later], truth.t, truth.pose[:, k]) for k in range(2)], axis=1)
    error_mm = np.linalg.norm(xy - true_xy, axis=1) * 1e3
    assert np.median(error_mm) < 30.0, np.median(error_mm)
    health = received[-1]["health"]
    # frames captured before the window had its first pose have no slot to go to (too old)
    first_fresh = t[next(i for i, m in enumerate(received) if m["fresh"])]
    before = int(np.sum(push["captures"] < first_fresh))
    assert health["tag_frames_too_old"] <= before and health["clock_jumps"] == len(jumps)
    placed = health["tag_frames_on_time"] + health["tag_frames_late_placed"] + health["tag_frames_started"]
    assert placed >= push["frames"] - before - 3 * len(jumps), (placed, push["frames"], before)
    return health


def _python_client(base, jumps):
    return lambda sensors: [sys.executable, "-c", CLIENT, sensors, repr(base), json.dumps(jumps), "-"]


CASES = {
    "from 0": (0.0, []),
    "from 1000 s": (1000.0, []),
    "UNIX time": (time.time(), []),
    "two hours ahead": (time.monotonic() + 7200.0, []),
    "jumps forward, then back an hour": (5000.0, [(1.5, 5.0), (2.8, -3600.0)]),
}


@pytest.mark.parametrize("case", list(CASES))
def test_a_python_client_on_any_clock(push, case):
    base, jumps = CASES[case]
    received, stats, _ = _feed(push, _python_client(base, jumps), stdin=push["path"])
    health = _check(push, received, base, jumps)
    assert stats["counts"]["ticks"] >= len(received) and health["bad_timestamps"] == 0


def test_the_documented_cpp_feed_on_a_clock_from_zero(push, tmp_path):
    if shutil.which("g++") is None or not Path("/usr/include/zmq.hpp").exists():
        reason = "g++ and cppzmq (Debian: cppzmq-dev, libzmq3-dev) are not installed"
        print(f"skipped: {reason}")
        pytest.skip(reason)
    text = (ROOT / "docs" / "guide" / "live.md").read_text()
    source = re.search(r"^```cpp\n(.*?)^```", text, flags=re.S | re.M).group(1)
    (tmp_path / "feed.cpp").write_text(source)
    built = subprocess.run(["g++", "-O2", "-std=c++17", str(tmp_path / "feed.cpp"), "-lzmq", "-o",
                            str(tmp_path / "feed")], capture_output=True, text=True, timeout=300)
    assert built.returncode == 0, built.stderr
    received, _, _ = _feed(push, lambda sensors: [str(tmp_path / "feed"), sensors, "0"], stdin=push["path"])
    _check(push, received, 0.0, [])


def test_a_server_expecting_more_fingers_than_it_gets_says_which_are_silent(push, tmp_path):
    """Three fingers expected, two sending: no tick can be built, and the server says why."""
    received, stats, errors = _feed(push, _python_client(0.0, []), stdin=push["path"], fingers=3)
    assert received == [] and stats["counts"]["ticks_waiting_for_fingers"] >= 100
    assert "warning: finger(s) 2 of 3 have sent no sample" in errors and "--fingers 2" in errors
