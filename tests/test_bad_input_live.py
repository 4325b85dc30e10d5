"""Bad input on the live path (jaxpush.live.LiveEstimator and the server's receiver): late tag
frames pass the outlier gate as frames on time do; wild clocks, wild tick times and a tick
loop that stalls are refused or marked, never passed off as fresh estimates; a silent
finger is named, a callback or a message that raises is counted and the loop goes on."""

import math
import time

import numpy as np
import pytest

import jaxpush
from jaxpush.live.estimator import LiveEstimator
from helpers import short_log

T, SIZE, DELAY = 90, 20, 3  # ticks, window size, the camera's latency in ticks


@pytest.fixture(scope="module")
def log():
    shape, synthetic = short_log(seed=3, num_pushes=2, push_ticks=30, gap_ticks=15)
    meas = synthetic.measurements[:T]
    params = jaxpush.Params.default(shape)
    pose0 = np.asarray(meas.vision_pose[np.argmax(np.asarray(meas.vision_valid))])
    return shape, params, meas, np.asarray(synthetic.truth[:T]), pose0


def _feed(live, meas, t, k):
    """Push tick k's finger samples and its tag frame (if any), at its time."""
    for f in range(meas.num_fingers):
        live.push_finger(t[k], f, np.asarray(meas.finger_pos[k, f]), np.asarray(meas.finger_force[k, f]))
    if bool(meas.vision_valid[k]):
        live.push_tag(t[k], np.asarray(meas.vision_pose[k]))


def _run_live(shape, params, meas, pose0, tag_poses, valid, delay=DELAY, ticks=T):
    """Feed ``meas``'s fingers on time and the tag frames ``tag_poses`` (T, 3) where
    ``valid``, each ``delay`` ticks after its capture tick; the estimates, tick by tick."""
    live = LiveEstimator(shape, params, num_fingers=meas.num_fingers, size=SIZE, pose0=pose0)
    t = 50.0 + 0.01 * np.arange(ticks)
    out = []
    for k in range(ticks):
        for f in range(meas.num_fingers):
            live.push_finger(t[k], f, np.asarray(meas.finger_pos[k, f]), np.asarray(meas.finger_force[k, f]))
        j = k - delay
        if j >= 0 and valid[j]:
            live.push_tag(t[j], tag_poses[j])
        out.append(live.tick(t[k]))
    return out


@pytest.mark.parametrize("offset", [[0.2, 0.0, 0.0], [0.0, 0.0, 1e12]], ids=["0.2 m off", "theta 1e12"])
@pytest.mark.parametrize("frames", [1, 4])
def test_late_outlier_frames_are_gated_like_dropped_frames(log, offset, frames):
    """One to four wild tag frames in a row, arriving three ticks late, leave the estimate
    exactly as if they had been dropped, and are counted."""
    shape, params, meas, _, pose0 = log
    valid = np.asarray(meas.vision_valid)
    chosen = np.nonzero(valid)[0][8:8 + frames]
    wild = np.asarray(meas.vision_pose).copy()
    wild[chosen] += offset
    gated = _run_live(shape, params, meas, pose0, wild, valid)
    dropped = valid.copy()
    dropped[chosen] = False
    clean = _run_live(shape, params, meas, pose0, np.asarray(meas.vision_pose), dropped)
    np.testing.assert_array_equal(np.stack([e.pose for e in gated]), np.stack([e.pose for e in clean]))
    health = gated[-1].health
    assert health["tag_frames_late_gated"] == frames and health["gated"] == frames
    assert health["relocalisations"] == 0 and health["tag_frames_late_placed"] == clean[-1].health["tag_frames_late_placed"]


def test_an_object_moved_by_hand_and_seen_only_through_late_frames_is_relocalised(log):
    """From tick 40 every frame (all three ticks late) sees the object 8 cm further in x: the
    fifth consistent one relocalises the window, which then follows the frames."""
    shape, params, meas, truth, pose0 = log
    valid = np.asarray(meas.vision_valid)
    moved = np.asarray(meas.vision_pose).copy()
    moved[40:] += [0.08, 0.0, 0.0]
    out = _run_live(shape, params, meas, pose0, moved, valid)
    health = out[-1].health
    assert health["relocalisations"] == 1 and health["tag_frames_late_relocalising"] == 1
    assert health["tag_frames_late_gated"] == 4
    fifth = np.nonzero(valid[40:])[0][4] + 40
    relocalised = next(k for k, e in enumerate(out) if e.health["relocalisations"] == 1)
    assert relocalised == fifth + DELAY  # on the tick the fifth frame arrives
    shifted = truth[-1] + [0.08, 0.0, 0.0]
    assert np.linalg.norm(out[-1].pose[:2] - shifted[:2]) < 0.02


def test_ticks_that_stop_restart_the_window_and_never_pass_off_a_stale_pose(log):
    """The caller stops ticking for 0.65 s while the samples go on, and the object is moved
    8 cm meanwhile (its samples pause 0.5 s): the tick after the stall is not fresh, the
    window restarts from the next tag frame and is then at the object, not 8 cm behind."""
    shape, params, meas, truth, pose0 = log
    live = LiveEstimator(shape, params, num_fingers=meas.num_fingers, size=SIZE, pose0=pose0)
    valid = np.asarray(meas.vision_valid)
    t = 0.01 * np.arange(T) + 0.5 * (np.arange(T) >= 45)
    moved = np.asarray(meas.vision_pose) + [0.08, 0.0, 0.0] * (np.arange(T) >= 45)[:, None]
    out = {}
    for k in range(T):
        for f in range(meas.num_fingers):
            live.push_finger(t[k], f, np.asarray(meas.finger_pos[k, f]), np.asarray(meas.finger_force[k, f]))
        if valid[k]:
            live.push_tag(t[k], moved[k])
        if not 45 <= k < 60:  # no ticks from 0.44 s to 1.10 s
            out[k] = live.tick(t[k])
    assert out[60].health["tick_stalls"] == 1 and out[60].health["resets"] == 1
    first_frame = 60 + int(np.argmax(valid[60:]))
    assert not any(out[k].health["fresh"] for k in range(60, first_frame))
    assert all(out[k].health["fresh"] for k in range(first_frame, T))
    # (within 3 cm, not 8: the fingers' samples, not moved, pull against the moved frames)
    assert np.linalg.norm(out[T - 1].pose[:2] - (truth[-1, :2] + [0.08, 0.0])) < 0.03


def test_a_frame_captured_before_a_stall_does_not_restart_the_window(log):
    """A frame captured before the stall (the object not yet moved 8 cm) that arrives after
    it is too old for the restarted window: the estimates stay stale, not at that frame."""
    shape, params, meas, _, pose0 = log
    live = LiveEstimator(shape, params, num_fingers=meas.num_fingers, size=SIZE, pose0=pose0)
    valid = np.asarray(meas.vision_valid)
    t = 0.01 * np.arange(T) + 0.5 * (np.arange(T) >= 45)
    out = {}
    for k in range(T):
        for f in range(meas.num_fingers):
            live.push_finger(t[k], f, np.asarray(meas.finger_pos[k, f]), np.asarray(meas.finger_force[k, f]))
        if valid[k] and k < 40:
            live.push_tag(t[k], np.asarray(meas.vision_pose[k]))
        if k in (60, 62):  # captured at 0.42 s and 0.43 s, before the stall, arriving after it
            assert live.push_tag(t[k - 18], np.asarray(meas.vision_pose[k - 20]))
        if not 45 <= k < 60:
            out[k] = live.tick(t[k])
    assert out[60].health["tick_stalls"] == 1
    assert not any(out[k].health["fresh"] for k in range(60, T))
    assert out[T - 1].health["tag_frames_started"] == 0
    assert out[62].health["tag_frames_too_old"] - out[59 - 15].health["tag_frames_too_old"] == 2


def test_samples_during_a_long_stall_are_kept_bounded_and_the_resumed_tick_holds_the_newest(log):
    """No tick for 5 s while finger samples and tag frames go on at 100 Hz and 30 Hz: they
    are kept (the buffers hold about the last second, not 5 s), and the resumed tick holds
    the newest samples and restarts the window from the newest frame."""
    shape, params, meas, _, pose0 = log
    live = LiveEstimator(shape, params, num_fingers=meas.num_fingers, size=SIZE, pose0=pose0)
    position, force = np.asarray(meas.finger_pos[0]), np.asarray(meas.finger_force[0])
    for k in range(10):
        for f in range(meas.num_fingers):
            live.push_finger(0.01 * k, f, position[f], force[f])
        last = live.tick(0.01 * k)
    assert last.health["fresh"]
    stamps = 0.09 + 0.01 * np.arange(1, 501)
    for n, ts in enumerate(stamps):
        for f in range(meas.num_fingers):
            live.push_finger(ts, f, position[f] + [0.0001 * n, 0.0], force[f])
        if n % 3 == 0:
            live.push_tag(ts, pose0 + [0.0001 * n, 0.0, 0.0])
    assert live.counts["too_far_ahead"] == 0 and live.counts["finger_samples"] == 10 * 2 + 500 * 2
    assert live._ticks.samples_held <= 2 * meas.num_fingers * 102 and live._ticks.frames_pending <= 35
    resumed = live.tick(stamps[-1])
    assert resumed.health["tick_stalls"] == 1 and resumed.health["fresh"]  # from the frame on this tick
    np.testing.assert_array_equal(resumed.measurements.finger_pos, position + [0.0001 * 499, 0.0])
    assert abs(resumed.pose[0] - (pose0[0] + 0.0001 * 498)) < 0.002


@pytest.mark.parametrize("wild", [1e12, 1e9, 500.0])
def test_a_wild_first_stamp_is_dropped_at_the_first_tick_and_the_stream_goes_on(log, wild):
    """The first sample of finger 0, and the first tag frame, stamped far ahead of the
    clock everything else uses: the first tick drops them (too_far_ahead) and the streams
    go on from their next samples, instead of refusing every later one as out of order."""
    shape, params, meas, _, pose0 = log
    live = LiveEstimator(shape, params, num_fingers=meas.num_fingers, size=SIZE, pose0=pose0)
    live.push_finger(wild, 0, np.asarray(meas.finger_pos[0, 0]), np.asarray(meas.finger_force[0, 0]))
    live.push_tag(wild, np.asarray(meas.vision_pose[0]))
    t = 0.01 * np.arange(T)
    out = []
    for k in range(T):
        for f in range(meas.num_fingers):
            live.push_finger(t[k], f, np.asarray(meas.finger_pos[k, f]), np.asarray(meas.finger_force[k, f]))
        if bool(meas.vision_valid[k]):
            live.push_tag(t[k], np.asarray(meas.vision_pose[k]))
        out.append(live.tick(t[k]))
    assert live.counts["too_far_ahead"] == 2
    assert out[0] is None and all(e is not None and e.health["fresh"] for e in out[1:])
    # from the second tick on, every sample is kept: the ones refused are those before it
    assert live.counts["out_of_order"] == 1 + int(bool(meas.vision_valid[0]))
    offline = jaxpush.WindowEstimator(shape, params, size=SIZE).run(meas[1:], pose0).poses
    np.testing.assert_allclose(out[-1].pose, offline[-1], atol=0.01)


def test_a_wild_tick_time_is_refused_and_counted_and_the_ticks_go_on(log):
    shape, params, meas, _, _ = log
    live = LiveEstimator(shape, params, num_fingers=meas.num_fingers, size=20, pose0=np.zeros(3))
    t = 0.01 * np.arange(T)
    for k in range(3):
        _feed(live, meas, t, k)
        assert live.tick(t[k]) is not None
    for wild in (math.inf, math.nan, "soon", t[2] + 1e9):  # a tick 1e9 s after the newest sample
        assert live.tick(wild) is None
    assert live.health["bad_timestamps"] == 4
    _feed(live, meas, t, 3)
    e = live.tick(t[3])
    assert e is not None and e.t == t[3] and e.health["ticks"] == 4


def test_a_finger_that_never_reports_is_named_and_the_waiting_ticks_counted(log):
    shape, params, meas, _, _ = log
    live = LiveEstimator(shape, params, num_fingers=meas.num_fingers + 1, size=20, pose0=np.zeros(3))
    t = 0.01 * np.arange(T)
    for k in range(5):
        _feed(live, meas, t, k)  # the log's fingers only
        assert live.tick(t[k]) is None
    assert live.silent_fingers == [meas.num_fingers]
    assert live.health["ticks_waiting_for_fingers"] == 5


def test_a_callback_that_raises_is_counted_and_the_loop_goes_on(log):
    shape, params, meas, _, _ = log
    calls = []

    def callback(estimate):
        calls.append(estimate)
        raise ValueError("the caller's bug")

    live = LiveEstimator(shape, params, num_fingers=meas.num_fingers, size=20, pose0=np.zeros(3), callback=callback)
    t = 0.01 * np.arange(T)
    with pytest.warns(RuntimeWarning, match="the callback raised ValueError: the caller's bug"):
        for k in range(3):
            _feed(live, meas, t, k)
            assert live.tick(t[k]) is not None
    assert len(calls) == 3 and live.health["callback_errors"] == 3
    assert live.last_callback_error == "ValueError: the caller's bug" and live.estimates.qsize() == 3


def test_a_message_no_check_foresaw_is_counted_and_the_receiver_goes_on(log, capfd):
    """Whatever handling a message raises, the receiver thread counts it, says so on stderr
    and keeps receiving: a dead receiver would leave the loop publishing stale estimates."""
    import zmq
    from jaxpush.live import wire
    from jaxpush.live.server import Server

    shape, params, meas, _, _ = log
    server = Server(shape, params, finger_radius=0.004, num_fingers=meas.num_fingers, size=20,
                    sensors="tcp://127.0.0.1:0", estimates="tcp://127.0.0.1:0")
    handled, broken = [], b"a message that breaks the handler"
    plain = server.handle

    def handle(data):
        if data == broken:
            raise RuntimeError("unforeseen")
        handled.append(data)
        plain(data)

    server.handle = handle
    server.start()
    context = zmq.Context()
    push = context.socket(zmq.PUSH)
    push.connect(server.sensors_endpoint)
    try:
        push.send(broken)
        for k in range(5):
            push.send(wire.finger(1.0 + 0.01 * k, 0, [0.1, 0.0], [0.0, 0.0]))
        deadline = time.monotonic() + 10
        while len(handled) < 5 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        server.stop()
        push.close(linger=0)
        context.term()
    assert len(handled) == 5 and server.estimator.counts["receive_errors"] == 1
    assert "RuntimeError: unforeseen" in capfd.readouterr().err


@pytest.mark.parametrize("stamp", ["0.02", True, b"0.02", None, [0.02]])
def test_a_stamp_that_is_not_a_number_is_dropped_and_counted(log, stamp):
    shape, params, meas, _, pose0 = log
    live = LiveEstimator(shape, params, num_fingers=meas.num_fingers, size=SIZE, pose0=pose0)
    assert not live.push_finger(stamp, 0, [0.1, 0.0], [0.0, 0.0])
    assert not live.push_tag(stamp, [0.0, 0.0, 0.0])
    assert live.counts["bad_timestamps"] == 2 and live.counts["finger_samples"] == 0


def test_an_unknown_counter_is_named(log):
    shape, params, meas, _, pose0 = log
    live = LiveEstimator(shape, params, num_fingers=meas.num_fingers, size=SIZE, pose0=pose0)
    with pytest.raises(ValueError, match="no counter 'wire_typo'.*extra_counters"):
        live.count("wire_typo")
