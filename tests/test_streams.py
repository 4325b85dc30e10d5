"""Sensor streams and the tick assembler (jaxpush.streams): the hold and the tag placement
against brute-force loops, the incremental assembler against the whole-recording one, the
MIT reader's streams, and bad streams."""

import math

import numpy as np
import pytest

import jaxpush
from jaxpush.sim.sensors import TagSettings, tag_frames
from jaxpush.streams import (FingerSamples, PoseSamples, Streams, TagSamples, TickAssembler, TickSettings, assemble)

RECT = jaxpush.shapes.get("rect1")


def _random_streams(seed=0, fingers=2, duration=1.2, latency=(0.03, 0.1), truth=True):
    """Two fingers whose position and force come from separate devices at jittered ~250 Hz
    and ~200 Hz clocks, a 30 Hz tag with random latency, and 1 kHz truth with wrapping yaw."""
    rng = np.random.default_rng(seed)
    t, finger, pos, force, has_p, has_f = [], [], [], [], [], []
    for i in range(fingers):
        for rate, is_pos in ((250.0, True), (200.0, False)):
            ts = np.cumsum(rng.uniform(0.5, 1.5, int(duration * rate)) / rate) - rng.uniform(0, 0.01)
            t.append(ts)
            finger.append(np.full(len(ts), i))
            values = rng.normal(size=(len(ts), 2))
            pos.append(values if is_pos else np.zeros_like(values))
            force.append(np.zeros_like(values) if is_pos else values)
            has_p.append(np.full(len(ts), is_pos))
            has_f.append(np.full(len(ts), not is_pos))
    order = np.argsort(np.concatenate(t), kind="stable")
    cat = lambda parts: np.concatenate(parts)[order]  # noqa: E731
    samples = FingerSamples(cat(t), cat(finger), cat(pos), cat(force), cat(has_p), cat(has_f))
    tc = np.arange(-0.05, duration, 1 / 30) + rng.uniform(0, 0.004, len(np.arange(-0.05, duration, 1 / 30)))
    ta = tc + rng.uniform(*latency, len(tc))
    ta[5] = tc[5] + 0.9  # one frame far too late
    tags = TagSamples(tc, ta, rng.normal(size=(len(tc), 3)))
    tt = np.arange(-0.02, duration + 0.02, 0.001)
    yaw = np.angle(np.exp(1j * (3.0 * tt)))  # wraps at ±π
    pose = np.column_stack([np.sin(tt), np.cos(tt), yaw])
    return Streams(samples, tags, PoseSamples(tt, pose) if truth else None, fingers, RECT, 0.005)


def _brute_force(streams, settings, T, t0):
    """The ticks by the definitions in the module docstring, one tick at a time."""
    h = 1 / settings.rate_hz
    ticks = t0 + np.arange(T) * h
    F = streams.num_fingers
    pos, force = np.zeros((T, F, 2)), np.zeros((T, F, 2))
    s = streams.fingers
    for k, tau in enumerate(ticks):
        for i in range(F):
            for field, out in (("position", pos), ("force", force)):
                keep = (s.finger == i) & getattr(s, "has_" + field) & (s.t <= tau + 1e-9)
                out[k, i] = getattr(s, field)[np.flatnonzero(keep)[-1]]
    vision, valid, best = np.zeros((T, 3)), np.zeros(T, bool), np.full(T, -np.inf)
    tags = streams.tags
    for j in range(len(tags)):
        if tags.t_arrival[j] - tags.t_capture[j] > settings.max_tag_delay_s:
            continue
        if settings.tags == "capture":
            k = int(np.argmin(np.abs(ticks - tags.t_capture[j])))
            if abs(ticks[k] - tags.t_capture[j]) > h / 2 + 1e-12:
                continue
            key = tags.t_capture[j]
        else:
            later = np.flatnonzero(ticks >= tags.t_arrival[j])
            if not later.size:
                continue
            k, key = int(later[0]), tags.t_arrival[j]
        if key >= best[k]:
            best[k], vision[k], valid[k] = key, tags.pose[j], True
    return pos, force, vision, valid


@pytest.mark.parametrize("placement", ["capture", "arrival"])
def test_assemble_matches_the_definitions_tick_by_tick(placement):
    streams = _random_streams()
    settings = TickSettings(tags=placement)
    run = assemble(streams, settings)
    t0 = run.settings["ticks"]["t0"]
    assert t0 == pytest.approx(streams.span()[0])
    pos, force, vision, valid = _brute_force(streams, settings, len(run), t0)
    m = run.measurements
    np.testing.assert_array_equal(np.asarray(m.finger_pos), pos)
    np.testing.assert_array_equal(np.asarray(m.finger_force), force)
    np.testing.assert_array_equal(np.asarray(m.vision_valid), valid)
    np.testing.assert_array_equal(np.asarray(m.vision_pose), vision)
    counts = run.settings["ticks"]
    assert counts["tag_frames_too_late"] == 1  # the 0.9 s frame
    assert (counts["tag_frames_placed"] + counts["tag_frames_too_late"] + counts["tag_frames_outside_ticks"]
            + counts["tag_frames_superseded"]) == counts["tag_frames"] == len(streams.tags)
    assert counts["tag_frames_placed"] == int(valid.sum())
    # truth: interpolated at the ticks with the yaw unwrapped (the true yaw is 3 t)
    np.testing.assert_allclose(run.truth[:, 2], 3.0 * (t0 + run.t), atol=1e-5)
    assert run.streams is streams


def test_capture_placement_puts_each_frame_where_the_object_was():
    # a tag of the truth with 80 ms latency: placed by capture, the frame on tick k is the
    # pose at tick k (up to half a tick of motion); placed by arrival it lags 80 ms plus up
    # to one tick (it waits for the first tick after it arrives)
    tt = np.linspace(0, 2, 2001)
    pose = np.column_stack([0.1 * tt, np.zeros_like(tt), np.zeros_like(tt)])  # 0.1 m/s
    settings = TagSettings(sigmas=(0, 0, 0), bias_sigmas=(0, 0, 0), latency_s=0.08, dropout=0, outlier_rate=0)
    frames, _ = tag_frames(tt, pose, np.random.default_rng(0), settings)
    fingers = FingerSamples(tt, np.zeros(len(tt), int), np.zeros((len(tt), 2)), np.zeros((len(tt), 2)))
    streams = Streams(fingers, frames, PoseSamples(tt, pose), 1, RECT, 0.005)
    for placement, (least, most) in (("capture", (-0.005, 0.005)), ("arrival", (0.08, 0.09))):
        run = assemble(streams, TickSettings(tags=placement))
        valid = np.asarray(run.measurements.vision_valid)
        lag = (run.truth[valid, 0] - np.asarray(run.measurements.vision_pose)[valid, 0]) / 0.1  # s
        # every frame is placed, but by arrival those that arrive after the last tick
        assert valid.sum() == (len(frames) if placement == "capture" else np.sum(frames.t_arrival <= 2.0))
        assert least - 1e-9 <= lag.min() and lag.max() <= most + 1e-9, placement


@pytest.mark.parametrize("placement", ["capture", "arrival"])
@pytest.mark.parametrize("seed", [0, 1])
def test_incremental_assembler_equals_the_whole_recording(placement, seed):
    streams = _random_streams(seed)
    settings = TickSettings(tags=placement, contact_threshold=0.5)
    whole = assemble(streams, settings)
    # every message in arrival order (fingers and truth arrive when sampled)
    s, tags, truth = streams.fingers, streams.tags, streams.truth
    messages = ([(s.t[j], 0, j) for j in range(len(s))] + [(tags.t_arrival[j], 1, j) for j in range(len(tags))]
                + [(truth.t[j], 2, j) for j in range(len(truth))])
    messages.sort(key=lambda m: (m[0], m[1]))
    assembler = TickAssembler(streams.num_fingers, settings, truth=True)
    ticks, waited = [], []
    for _, kind, j in messages:
        if kind == 0:
            assembler.push_finger(s.t[j], int(s.finger[j]), s.position[j] if s.has_position[j] else None,
                                  s.force[j] if s.has_force[j] else None)
        elif kind == 1:
            assembler.push_tag(tags.t_capture[j], tags.t_arrival[j], tags.pose[j])
        else:
            assembler.push_truth(truth.t[j], truth.pose[j])
        new = assembler.ready()
        ticks += new
        waited += [assembler._clock - (assembler.t_start + tick.t) for tick in new]
    ticks += assembler.finish()
    assert len(ticks) == len(whole)
    m = whole.measurements
    for name in ("vision_pose", "vision_valid", "finger_pos", "finger_force", "contact"):
        np.testing.assert_array_equal(np.stack([np.asarray(getattr(tick.measurements, name)) for tick in ticks]),
                                      np.asarray(getattr(m, name)), err_msg=name)
    np.testing.assert_array_equal([tick.t for tick in ticks], whole.t)
    np.testing.assert_allclose(np.stack([tick.truth for tick in ticks]), whole.truth, rtol=0, atol=1e-12)
    counts = {k: v for k, v in whole.settings["ticks"].items() if k.startswith("tag_frames")}
    assert assembler.counts == counts
    # ticks come out as soon as they are final (within a sample interval of the rule), not
    # all at the end (the first ones wait for every stream's first sample)
    wait = 0.005 + settings.max_tag_delay_s if placement == "capture" else 0.0
    assert len(waited) > 0.5 * len(ticks) and np.median(waited) <= wait + 0.01


@pytest.mark.parametrize("seed", [0, 1])
def test_live_ticks_equal_the_whole_recording_when_frames_come_on_time(seed):
    """tick_at on the recording's own tick grid, each message pushed by its tick (tag frames
    by their capture tick), gives the ticks of assemble: one zero-order hold, one placement."""
    streams = _random_streams(seed, truth=False)
    settings = TickSettings(tags="capture", max_tag_delay_s=math.inf)
    whole = assemble(streams, settings)
    grid = whole.settings["ticks"]["t0"] + np.asarray(whole.t)
    half = 0.5 / settings.rate_hz
    s, tags = streams.fingers, streams.tags
    order = np.argsort(tags.t_capture, kind="stable")
    frames = [j for j in order if tags.t_capture[j] >= grid[0] - half]  # earlier ones are outside the ticks
    live = TickAssembler(streams.num_fingers, settings, window=len(grid))
    i = f = 0
    ticks = []
    for now in grid:
        while i < len(s) and s.t[i] <= now:
            live.push_finger(s.t[i], int(s.finger[i]), s.position[i] if s.has_position[i] else None,
                             s.force[i] if s.has_force[i] else None)
            i += 1
        while f < len(frames) and tags.t_capture[frames[f]] <= now + half:
            j = frames[f]
            live.push_tag(tags.t_capture[j], tags.t_capture[j], tags.pose[j])
            f += 1
        tick = live.tick_at(now)
        assert tick is not None and tick.late == []
        ticks.append(tick.measurements)
    m = whole.measurements
    for name in ("vision_pose", "vision_valid", "finger_pos", "finger_force"):
        np.testing.assert_array_equal(np.stack([np.asarray(getattr(t, name)) for t in ticks]),
                                      np.asarray(getattr(m, name)), err_msg=name)


def test_live_ticks_hand_back_late_frames_with_their_tick_and_count_the_rest():
    live = TickAssembler(1, TickSettings(tags="capture", max_tag_delay_s=math.inf), window=3)
    assert live.tick_at(0.0) is None  # no finger sample yet
    live.push_finger(0.0, 0, position=[0.0, 0.0], force=[1.0, 0.0])
    for k in range(5):
        tick = live.tick_at(0.01 * k)
        assert not bool(tick.measurements.vision_valid) and tick.late == []
    with pytest.raises(ValueError, match="not after the last one"):
        live.tick_at(0.04)
    live.push_tag(0.030, 0.05, [1.0, 2.0, 3.0])  # captured two ticks before this one (0.05)
    live.push_tag(0.041, 0.05, [1.5, 2.0, 3.0])  # on the previous tick
    live.push_tag(0.011, 0.05, [4.0, 5.0, 6.0])  # four ticks before: the window holds ticks 0.02-0.04 only
    live.push_tag(0.0502, 0.0502, [7.0, 8.0, 9.0])  # this tick's
    live.push_tag(0.0504, 0.0504, [7.5, 8.0, 9.0])  # this tick's too, captured later: it wins
    live.push_tag(0.056, 0.056, [0.0, 0.0, 0.0])  # nearer the next tick: waits for it
    tick = live.tick_at(0.05)
    np.testing.assert_array_equal(tick.measurements.vision_pose, [7.5, 8.0, 9.0])
    assert [(back, list(pose)) for back, pose in tick.late] == [(1, [1.0, 2.0, 3.0]), (0, [1.5, 2.0, 3.0])]
    assert tick.counts == {"tag_frames_on_time": 2, "tag_frames_superseded": 1, "tag_frames_too_old": 1}
    assert live.frames_pending == 1 and live.last_tick_time == 0.05
    assert bool(live.tick_at(0.06).measurements.vision_valid)


def test_mit_streams_reassemble_to_the_run(mit_file=None):
    files = jaxpush.io.mitpush_files(jaxpush.io.mitpush_dir("abs"), shapes=["hex"])
    run = jaxpush.io.read_mitpush(files[0], vision_seed=3)
    streams = run.streams
    # the pusher's positions and the force samples are separate finger samples
    assert streams.fingers.has_position.sum() + streams.fingers.has_force.sum() == len(streams.fingers)
    assert streams.fingers.has_position.any() and streams.fingers.has_force.any()
    again = assemble(streams, TickSettings(tags="arrival"), t_start=0.0, t_end=run.t[-1])
    for name in ("vision_pose", "vision_valid", "finger_pos", "finger_force"):
        np.testing.assert_array_equal(np.asarray(getattr(again.measurements, name)),
                                      np.asarray(getattr(run.measurements, name)))
    np.testing.assert_array_equal(again.truth, run.truth)
    # placed by capture instead, the same frames sit on the ticks of their capture times
    capture = jaxpush.io.read_mitpush(files[0], vision_seed=3, tags="capture")
    frames = capture.streams.tags
    k = np.floor(frames.t_capture * 100 + 0.5).astype(int)
    inside = (k >= 0) & (k < len(capture))
    np.testing.assert_array_equal(np.flatnonzero(np.asarray(capture.measurements.vision_valid)), k[inside])
    np.testing.assert_array_equal(np.asarray(capture.measurements.vision_pose)[k[inside]], frames.pose[inside])


@pytest.mark.parametrize("build, message", [
    (lambda: FingerSamples([0.0, 0.0], [0, 0], np.zeros((2, 2)), np.zeros((2, 2))), "finger 0's position.*duplicated"),
    (lambda: FingerSamples([0.1, 0.0], [0, 0], np.zeros((2, 2)), np.zeros((2, 2))), "out of order"),
    (lambda: FingerSamples([0.0, np.nan], [0, 0], np.zeros((2, 2)), np.zeros((2, 2))), "non-finite timestamps"),
    (lambda: FingerSamples([0.0], [0.0], np.zeros((1, 2)), np.zeros((1, 2))), "finger must be"),
    (lambda: FingerSamples([0.0], [0], np.zeros((1, 3)), np.zeros((1, 2))), "position must have shape"),
    (lambda: FingerSamples([0.0], [0], np.zeros((1, 2)), np.zeros((1, 2)), np.zeros(1, bool), np.zeros(1, bool)),
     "neither a position nor a force"),
    (lambda: TagSamples([0.0, 0.1], [0.05, 0.05], np.zeros((2, 3))), "arrives before it was captured"),
    (lambda: TagSamples([0.1, 0.0], [0.2, 0.2], np.zeros((2, 3))), "t_capture timestamps"),
    (lambda: PoseSamples([0.0, 0.0], np.zeros((2, 3))), "duplicated"),
    (lambda: Streams(FingerSamples([0.0], [1], np.zeros((1, 2)), np.zeros((1, 2))), TagSamples([], [], np.zeros((0, 3))),
                     None, 1, RECT, 0.005), "finger index 1 out of range"),
    (lambda: Streams(FingerSamples([0.0], [0], np.zeros((1, 2)), np.zeros((1, 2))), TagSamples([], [], np.zeros((0, 3))),
                     None, 2, RECT, 0.005), "finger 1 has no position sample"),
    (lambda: assemble(Streams(FingerSamples([0.0, 1.0], [0, 1], np.zeros((2, 2)), np.zeros((2, 2))),
                              TagSamples([], [], np.zeros((0, 3))), None, 2, RECT, 0.005)), "share no time span"),
    (lambda: TickSettings(tags="late"), "tags must be one of"),
    (lambda: TickSettings(rate_hz=0.0), "rate_hz"),
])
def test_bad_streams_are_refused_with_the_field_named(build, message):
    with pytest.raises(ValueError, match=message):
        build()


def test_incremental_assembler_refuses_bad_messages():
    assembler = TickAssembler(1)
    assembler.push_finger(0.0, 0, position=[0, 0], force=[0, 0])
    with pytest.raises(ValueError, match="finger 0's force: timestamp 0.0 is duplicated"):
        assembler.push_finger(0.0, 0, force=[1, 0])
    with pytest.raises(ValueError, match="finger index 3 out of range"):
        assembler.push_finger(0.1, 3, force=[1, 0])
    with pytest.raises(ValueError, match="not finite"):
        assembler.push_tag(math.nan, 0.2, [0, 0, 0])
    with pytest.raises(ValueError, match="pose must have shape"):
        assembler.push_tag(0.1, 0.2, [0, 0])
    with pytest.raises(ValueError, match="without truth=True"):
        assembler.push_truth(0.1, [0, 0, 0])
    with pytest.raises(ValueError, match="never had a sample"):
        TickAssembler(2).finish()
