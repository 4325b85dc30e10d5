"""jaxpush.live.LiveEstimator: tick by tick it equals the window smoother on the same ticks;
late tag frames placed at their capture ticks give the offline answer; bad samples are
counted and dropped; the loop starts and stops cleanly."""

import json
import threading
import time
import warnings

import jax
import numpy as np
import pytest

import jaxpush
from jaxpush.live.estimator import LiveEstimator
from helpers import short_log

T = 60


@pytest.fixture(scope="module")
def log():
    shape, synthetic = short_log(seed=3, num_pushes=1, push_ticks=30, gap_ticks=10)
    meas = synthetic.measurements[:T]
    params = jaxpush.Params.default(shape)
    return shape, params, meas, np.asarray(synthetic.truth[:T])


def _feed(live, meas, t, k, tag_delay=0, tags=None):
    """Push tick k's finger samples (at its time) and, ``tag_delay`` ticks late, its tag frame."""
    for f in range(meas.num_fingers):
        live.push_finger(t[k], f, np.asarray(meas.finger_pos[k, f]), np.asarray(meas.finger_force[k, f]))
    j = k - tag_delay
    if j >= 0 and bool(meas.vision_valid[j]):
        live.push_tag(t[j], np.asarray(meas.vision_pose[j]))


def test_live_ticks_equal_the_window_on_the_same_ticks(log):
    shape, params, meas, _ = log
    pose0 = np.asarray(meas.vision_pose[np.argmax(np.asarray(meas.vision_valid))])
    seen = []
    live = LiveEstimator(shape, params, num_fingers=meas.num_fingers, size=20, pose0=pose0, callback=seen.append)
    t = 100.0 + 0.01 * np.arange(T)  # any clock
    out = []
    for k in range(T):
        _feed(live, meas, t, k)
        out.append(live.tick(t[k]))
    offline, health, covariance = jaxpush.WindowEstimator(shape, params, size=20).run_with_covariance(meas, pose0)
    np.testing.assert_allclose(np.stack([e.pose for e in out]), offline, atol=1e-9, rtol=0)
    np.testing.assert_allclose(np.stack([e.covariance for e in out]), covariance, rtol=1e-9, atol=1e-15)
    assert [e.t for e in out] == list(t) and seen == out and live.estimates.qsize() == T
    assert all(e.health["fresh"] for e in out) and out[-1].health["ticks"] == T
    assert out[-1].health["tag_frames_on_time"] == int(np.asarray(meas.vision_valid).sum())


@pytest.mark.parametrize("delay", [5, 10])
def test_late_frames_at_their_capture_ticks_give_the_offline_answer(log, delay):
    """A window longer than the log (nothing is marginalised) solved to convergence: once the
    last frame is in, the live window is the offline one with every frame on its capture
    tick, to the solver's tolerance; placing the frames on arrival instead is not."""
    shape, params, meas, truth = log
    pose0 = np.asarray(meas.vision_pose[np.argmax(np.asarray(meas.vision_valid))])
    size, iterations = T + 20, 25
    t = 0.01 * np.arange(T)
    # the offline answer: the last tag frames are cut so both have the same frames at the end
    cut = jaxpush.Measurements(meas.vision_pose, np.asarray(meas.vision_valid) & (np.arange(T) < T - delay),
                               meas.finger_pos, meas.finger_force)
    offline = jaxpush.WindowEstimator(shape, params, size=size, iterations=iterations).run(cut, pose0).poses
    final = {}
    for placement in ("capture", "arrival"):
        live = LiveEstimator(shape, params, num_fingers=meas.num_fingers, size=size, iterations=iterations,
                             pose0=pose0, tags=placement)
        for k in range(T):
            _feed(live, meas, t, k, tag_delay=delay)
            estimate = live.tick(t[k])
        final[placement] = estimate.pose
        if placement == "capture":
            counts = estimate.health
            assert counts["tag_frames_late_placed"] == int(np.asarray(cut.vision_valid).sum())
            assert counts["tag_frames_too_old"] == 0
    np.testing.assert_allclose(final["capture"], offline[-1], atol=1e-7)
    assert np.abs(final["arrival"] - offline[-1]).max() > 100 * 1e-7  # the test can tell them apart


def test_frames_older_than_the_window_are_dropped_and_counted(log):
    shape, params, meas, _ = log
    live = LiveEstimator(shape, params, num_fingers=meas.num_fingers, size=20, pose0=np.zeros(3))
    t = 0.01 * np.arange(T)
    no_tags = jaxpush.Measurements(meas.vision_pose, np.zeros(T, bool), meas.finger_pos, meas.finger_force)
    for k in range(31):
        _feed(live, no_tags, t, k)
        if k < 30:
            live.tick(t[k])
    assert live.push_tag(t[2], np.asarray(meas.vision_pose[2]))  # captured 28 ticks ago, window of 20
    assert live.push_tag(t[25], np.asarray(meas.vision_pose[25]))  # 5 ticks ago: placed in its slot
    e = live.tick(t[30])
    assert e.health["tag_frames_too_old"] == 1 and e.health["tag_frames_late_placed"] == 1


def test_bad_samples_are_dropped_and_counted_and_the_ticks_go_on(log):
    shape, params, meas, _ = log
    live = LiveEstimator(shape, params, num_fingers=2, size=20, pose0=np.zeros(3))
    assert live.tick(0.0) is None  # no finger has reported yet
    good = dict(position=[0.1, 0.0], force=[0.0, 0.0])
    assert live.push_finger(0.0, 0, **good) and live.push_finger(0.0, 1, **good)
    assert not live.push_finger(0.01, 2, **good)  # no finger 2
    assert not live.push_finger(0.01, True, **good)
    assert not live.push_finger(0.01, 0, position=[np.nan, 0.0])
    assert not live.push_finger(0.01, 0, position=[0.0, 0.0, 0.0])
    assert not live.push_finger(float("inf"), 0, **good)
    assert not live.push_finger("soon", 0, **good)
    assert not live.push_finger(-1.0, 0, **good)  # backwards on finger 0
    assert not live.push_tag(0.0, [np.nan, 0.0, 0.0])
    assert live.push_tag(0.0, [0.1, 0.0, 0.0]) and not live.push_tag(-0.5, [0.1, 0.0, 0.0])  # out of order
    first = live.tick(0.0)
    assert live.tick(0.0) is None  # the same tick time again
    assert not live.push_finger(5.0, 0, **good)  # far ahead of the last tick
    e = live.tick(0.01)
    assert np.all(np.isfinite(e.pose)) and np.all(np.isfinite(first.pose))
    c = e.health
    assert (c["bad_finger_index"], c["bad_values"], c["bad_timestamps"], c["out_of_order"], c["too_far_ahead"]) \
        == (2, 3, 3, 2, 1)
    assert c["ticks"] == 2 and c["finger_samples"] == 2 and c["tag_frames"] == 1
    assert live.health == c  # the same record, between ticks


def test_the_loop_ticks_on_its_own_and_stops_cleanly(log):
    shape, params, meas, _ = log
    threads = threading.active_count()
    live = LiveEstimator(shape, params, num_fingers=meas.num_fingers, size=20, pose0=np.zeros(3), rate_hz=50)
    jaxpush.live.warm_up(live)
    for f in range(meas.num_fingers):
        live.push_finger(time.monotonic(), f, np.asarray(meas.finger_pos[0, f]), np.asarray(meas.finger_force[0, f]))
    with live:
        assert live.running
        time.sleep(0.5)
    assert not live.running and threading.active_count() == threads
    n = live.estimates.qsize()
    assert 10 <= n <= 30, n  # 50 Hz for 0.5 s
    times = [live.estimates.get_nowait().t for _ in range(n)]
    assert np.all(np.diff(times) > 0)
    live.stop()  # stopping twice is harmless


# -- the bridge: a real server on localhost, fed and read over real sockets --------------

def _streams_of(meas, t, delay_ticks=3):
    """Sensor streams of the log's ticks: each finger sampled at each tick's time, each tag
    frame captured on its tick and arriving ``delay_ticks`` later."""
    from jaxpush.streams import FingerSamples, Streams, TagSamples

    T, F = len(t), meas.num_fingers
    valid = np.asarray(meas.vision_valid)
    fingers = FingerSamples(np.repeat(t, F), np.tile(np.arange(F), T),
                            np.asarray(meas.finger_pos).reshape(-1, 2), np.asarray(meas.finger_force).reshape(-1, 2))
    tags = TagSamples(t[valid], t[valid] + 0.01 * delay_ticks, np.asarray(meas.vision_pose)[valid])
    return Streams(fingers, tags, None, F, jaxpush.shapes.get("rect1"), 0.004)


@pytest.fixture(scope="module")
def served(log, tmp_path_factory):
    """A recorded server session fed the log in real time by another thread, with bad
    messages mixed in; its published estimates as a subscriber got them."""
    import zmq
    from jaxpush.live import replay, wire
    from jaxpush.live.server import Server

    shape, params, meas, _ = log
    path = tmp_path_factory.mktemp("live") / "session.mcap"
    threads = threading.active_count()
    from jaxpush.live.view import LiveView

    view = LiveView(shape, finger_radius=0.004, port=0)
    server = Server(shape, params, finger_radius=0.004, num_fingers=meas.num_fingers, size=20,
                    sensors="tcp://127.0.0.1:0", estimates="tcp://127.0.0.1:0", record=path, view=view).start()
    context = zmq.Context()
    sub = context.socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.connect(server.estimates_endpoint)
    got, done = [], threading.Event()

    def read():
        while not done.is_set() or sub.poll(0):
            if sub.poll(20):
                got.append(json.loads(sub.recv()))

    reader = threading.Thread(target=read)
    reader.start()
    time.sleep(0.2)  # the subscriber joins before the first estimate
    bad = [b"\xff\x00garbage", json.dumps({"version": 99, "topic": "/fingers"}).encode(),
           json.dumps({"version": 1, "topic": "/elsewhere"}).encode(),
           json.dumps({"version": 1, "topic": "/fingers", "finger": 0}).encode(),  # no timestamp
           wire.finger(1.0, 7, [0.1, 0.0], [0.0, 0.0]),  # no finger 7
           wire.pose(wire.TAG, 1.0, [np.nan, 0.0, 0.0]),
           # a number too large for a float (400 digits)
           b'{"version": 1, "topic": "/tag", "timestamp": {"sec": 1, "nsec": 0}, "frame_id": "world", "x": 1'
           + b"0" * 400 + b', "y": 0.0, "theta": 0.0}',
           b"\xfe" * 2_000_000]  # 2 MB of garbage: refused, and recorded as its first bytes and its length
    push = context.socket(zmq.PUSH)
    push.connect(server.sensors_endpoint)
    for data in bad:
        push.send(data)
    t = 0.01 * np.arange(T)
    sent = replay.replay(_streams_of(meas, t), server.sensors_endpoint)
    time.sleep(0.1)
    server.stop()
    done.set()
    reader.join(5)
    for socket in (push, sub):
        socket.close(linger=0)
    context.term()
    return server, path, got, sent, threads


def test_the_bridge_publishes_what_it_records_and_closes_everything(served):
    import base64

    from jaxpush.io import mcap
    from jaxpush.live import recording

    server, path, got, sent, threads = served
    assert threading.active_count() == threads  # receiver, loop, reader and view threads ended
    assert server.view.shown == len(got) and server.view._closed  # the live view saw every estimate
    estimates, recorded = recording.rerun(path)
    assert len(recorded) > 20 and len(got) == len(recorded)
    for message, again in zip(got, recorded):  # what the subscriber got is what was recorded
        assert (message["x"], message["y"], message["theta"]) == (again["x"], again["y"], again["theta"])
        assert message["covariance"] == again["covariance"] and message["health"] == again["health"]
    assert recording.same(estimates, recorded)  # the recording, re-run offline, bit for bit
    assert np.all(np.isfinite([[m["x"], m["y"], m["theta"]] for m in got]))
    last = got[-1]["health"]
    assert (last["wire_garbage"], last["wire_unknown_version"], last["wire_unknown_topic"],
            last["wire_bad_fields"], last["bad_finger_index"], last["bad_values"]) == (2, 1, 1, 2, 1, 1)
    assert last["finger_samples"] == T * 2 and server.received == sent["sent"] + 8
    counted = [json.loads(m.data) for _, c, m in mcap.read_records(path).messages if c.topic == "/live/counted"]
    assert max(len(base64.b64decode(m["data"])) for m in counted) == recording.KEPT_BYTES
    assert sorted(m["length"] for m in counted)[-1] == 2_000_000 and path.stat().st_size < 1_000_000
    assert last["receive_errors"] == 0
    assert last["tag_frames_late_placed"] > 0 and last["fresh"]


def test_the_recording_is_a_log_the_offline_estimators_read(served):
    from jaxpush.io import mcap

    server, path, got, sent, _ = served
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing in it is faulty: no sample masked
        run = mcap.read(path, on_fault="mask")
    assert run.measurements.num_fingers == 2 and len(run) > 40 and len(run.streams.fingers) == 2 * T
    assert len(run.streams.tags) == server.estimator.counts["tag_frames"]  # the NaN frame is masked


def test_a_flood_is_dropped_and_counted_while_the_loop_keeps_ticking(log):
    import zmq
    from jaxpush.live import wire
    from jaxpush.live.server import Server

    shape, params, meas, _ = log
    with Server(shape, params, finger_radius=0.004, num_fingers=2, size=20, sensors="tcp://127.0.0.1:0",
                estimates="tcp://127.0.0.1:0", max_messages_per_s=500, pose0=np.zeros(3)) as server:
        context = zmq.Context()
        push = context.socket(zmq.PUSH)
        push.connect(server.sensors_endpoint)
        now = server.sender_clock()
        for k in range(3000):  # 3000 messages at once: 6 s of the limit
            push.send(wire.finger(now + 1e-5 * k, k % 2, [0.1, 0.0], [0.0, 0.0]))
        time.sleep(0.6)
        push.close(linger=0)
        context.term()
        counts = dict(server.estimator.counts)
    assert counts["flood_dropped"] > 2000 and counts["finger_samples"] + counts["flood_dropped"] == 3000
    assert counts["ticks"] >= 30  # about 60 at 100 Hz in 0.6 s; it kept ticking


def test_the_step_with_its_covariance_is_the_step_and_the_state_s_covariance(log):
    """The live loop's one call per tick: the same state and pose as ``step``, bit for bit,
    and the covariance that ``state.newest_covariance`` gives (to rounding)."""
    shape, params, meas, _ = log
    window = jaxpush.WindowEstimator(shape, params, size=20)
    state = window.init(np.asarray(meas.vision_pose[np.argmax(np.asarray(meas.vision_valid))]))
    for k in range(25):
        stepped, pose = window.step(state, meas[k])
        state, pose_c, covariance = window.step_with_covariance(state, meas[k])
        np.testing.assert_array_equal(pose_c, pose)
        for a, b in zip(jax.tree.leaves(state), jax.tree.leaves(stepped)):
            np.testing.assert_array_equal(a, b)
        np.testing.assert_allclose(covariance, state.newest_covariance, rtol=1e-12, atol=1e-18)


def test_insert_tag_rebuilds_the_slot_it_changes_as_the_whole_window_would(log):
    """The one-slot rebuild equals the slot's terms in a chain of the whole window, for the
    slot carrying the prior and for one that does not; every other slot is untouched."""
    from jaxpush.solvers import window as W

    shape, params, meas, _ = log
    window = jaxpush.WindowEstimator(shape, params, size=20)
    state = window.init(np.asarray(meas.vision_pose[np.argmax(np.asarray(meas.vision_valid))]))
    for k in range(30):  # a full window: its prior sits on slot 0
        state, _ = window.step(state, meas[k])
    N = 20
    for age in (N - 1, 3):  # slot 0 (the prior's) and slot 16
        new, outcome = W.insert_tag(params, shape, state, age, np.asarray(state.poses[N - 1 - age]) + 0.001)
        assert int(outcome) == W.TAG_PLACED
        j = N - 1 - age
        chain = W._chain(new.poses, new.ticks, new.filled, N - min(int(state.count), N), new.prior_mean,
                         new.prior_sqrt_info, params, shape)
        H, g, cost = chain.unary_terms(new.poses[j], W._index(chain.unary_data, j))
        np.testing.assert_allclose(new.terms.H[j], H, rtol=1e-13, atol=1e-9)
        np.testing.assert_allclose(new.terms.g[j], g, rtol=1e-13, atol=1e-12)
        np.testing.assert_allclose(new.terms.cost[j], cost, rtol=1e-13)
        others = np.arange(N) != j
        np.testing.assert_array_equal(np.asarray(new.terms.H)[others], np.asarray(state.terms.H)[others])
        assert not np.array_equal(np.asarray(new.terms.g[j]), np.asarray(state.terms.g[j]))
