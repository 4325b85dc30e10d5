"""The stages of the two readers, each alone on small hand-made numpy inputs:
``jaxpush.io.mitpush.read_mitpush`` (arguments, faults, usable samples, tick span, streams,
vision blocking, fault masks) and ``jaxpush.io.mcap.read`` (recording description, finger
rows, tags, truth, tick plan, masks). The readers end to end: tests/test_io.py,
tests/test_bad_input_io.py and tests/test_mcap.py."""

import json
import re
from pathlib import Path

import numpy as np
import pytest

from jaxpush import shapes
from jaxpush.io import mcap as M
from jaxpush.io import mitpush as MP
from jaxpush.io import schemas as S
from jaxpush.io.health import Fault, HealthSettings, SensorFault, check_streams
from jaxpush.measurements import Measurements
from jaxpush.streams import FingerSamples, PoseSamples, Streams, TagSamples, TickSettings, assemble

T0 = 1.5e9  # UNIX s


def healthy(n=60, period=0.004, seed=0):
    """Three ``n x 4`` streams that pass every check: the pusher moves at 50 mm/s, the force
    varies with noise, each clock is offset by a millisecond."""
    rng = np.random.default_rng(seed)
    t = T0 + np.arange(n) * period
    tip = np.column_stack([t, 0.05 * (t - T0), np.zeros(n), np.zeros(n)])
    ft = np.column_stack([t + 1e-3, 2.0 + 0.05 * rng.standard_normal(n), 0.3 + 0.05 * rng.standard_normal(n),
                          0.01 * rng.standard_normal(n)])
    ob = np.column_stack([t + 2e-3, 0.06 + 0.05 * (t - T0), np.zeros(n), np.zeros(n)])
    return {"tip_pose": tip, "ft_wrench": ft, "object_pose": ob}


def all_kept(raw):
    return {k: np.ones(len(v), bool) for k, v in raw.items()}


# ============================================================================ read_mitpush

def test_check_arguments_names_the_bad_one(tmp_path):
    path = tmp_path / "motion_surface=abs_shape=hex_v=50_i=1.000.json"
    path.write_text("{}")
    with pytest.raises(ValueError, match=re.escape("on_fault must be one of ('raise', 'mask'); got 'skip'")):
        MP._check_arguments(path, 0, "skip", 100.0, None, None, None, "arrival")
    with pytest.raises(ValueError, match="tick_hz must be a positive finite number; got inf"):
        MP._check_arguments(path, 0, "mask", float("inf"), None, None, None, "arrival")
    with pytest.raises(TypeError, match="health must be a jaxpush.io.HealthSettings; got dict"):
        MP._check_arguments(path, 0, "mask", 100.0, None, None, {}, "arrival")
    got, fields, shape, tag, hs = MP._check_arguments(str(path), 0, "mask", 100.0, None, None, None, "arrival")
    assert got == path and fields == {"surface": "abs", "shape": "hex", "v": "50", "i": "1.000"}
    assert shape.name == "hex" and hs == HealthSettings()
    assert MP._check_arguments(path, 0, "mask", 100.0, None, "rect2", None, "arrival")[2].name == "rect2"
    unnamed = tmp_path / "push_v=50.json"
    unnamed.write_text("{}")
    with pytest.raises(ValueError, match=re.escape(f"{unnamed}: no 'shape=<name>' field in the file name")):
        MP._check_arguments(unnamed, 0, "raise", 100.0, None, None, None, "arrival")


def test_check_faults_raises_on_an_out_of_order_timestamp():
    raw = healthy()
    assert check_streams(raw) == [] and MP._check_faults("f.h5", raw, HealthSettings(), "raise") == []
    raw["tip_pose"][30, 0] -= 0.03  # 30 ms back: beyond the 2 ms jitter tolerance
    with pytest.raises(SensorFault, match=re.escape("f.h5: stream 'tip_pose': out-of-order timestamps")):
        MP._check_faults("f.h5", raw, HealthSettings(), "raise")
    # a spoilt tip_pose stream can be masked (touch off), so mask mode returns the fault
    faults = MP._check_faults("f.h5", raw, HealthSettings(), "mask")
    assert [(f.stream, f.kind, f.scope) for f in faults] == [("tip_pose", "out-of-order timestamps", "stream")]


def test_check_faults_raises_in_mask_mode_for_the_ground_truth():
    raw = healthy()
    raw["object_pose"][30, 0] -= 0.03
    with pytest.raises(SensorFault, match=re.escape("on_fault='mask' cannot mask this: object_pose is the ground "
                                                    "truth and the source of the synthesised vision")) as info:
        MP._check_faults("f.h5", raw, HealthSettings(), "mask")
    assert [f.stream for f in info.value.faults] == ["object_pose"]


def test_check_faults_returns_maskable_faults_in_mask_mode():
    raw = healthy()
    raw["ft_wrench"][10, 1] = np.nan
    with pytest.raises(SensorFault, match=r"'ft_wrench': non-finite"):
        MP._check_faults("f.h5", raw, HealthSettings(), "raise")
    faults = MP._check_faults("f.h5", raw, HealthSettings(), "mask")
    assert [(f.stream, f.kind, f.samples) for f in faults] == [("ft_wrench", "non-finite", (10,))]


def test_usable_samples_drops_late_and_repeated_rows():
    raw = healthy(n=10)
    raw["object_pose"][5, 0] = raw["object_pose"][4, 0] - 0.0015  # 1.5 ms late: jitter
    raw["ft_wrench"][7, 0] = raw["ft_wrench"][6, 0]  # a repeated timestamp
    raw["tip_pose"][2, 3] = np.inf
    kept, repairs = MP._usable_samples(raw, HealthSettings())
    assert np.flatnonzero(~kept["object_pose"]).tolist() == [5]
    assert np.flatnonzero(~kept["ft_wrench"]).tolist() == [7]
    assert np.flatnonzero(~kept["tip_pose"]).tolist() == [2]
    assert len(repairs) == 1 and repairs[0]["stream"] == "object_pose" and repairs[0]["rows"] == [5]
    assert repairs[0]["max_late_ms"] == pytest.approx(1.5, abs=1e-3)  # UNIX-time float64 resolution


def test_tick_span_is_the_common_span_of_the_usable_streams():
    raw = {"tip_pose": np.array([[1.0, 0, 0, 0], [2.0, 0, 0, 0], [9.0, 0, 0, 0]]),
           "ft_wrench": np.array([[0.5, 0, 0, 0], [3.0, 0, 0, 0], [8.0, 0, 0, 0]]),
           "object_pose": np.array([[1.5, 0, 0, 0], [7.0, 0, 0, 0], [10.0, 0, 0, 0]])}
    kept = all_kept(raw)
    assert MP._tick_span("f", raw, kept) == (1.5, 8.0)
    kept["tip_pose"][0] = False  # the first usable tip sample is now at 2 s
    assert MP._tick_span("f", raw, kept) == (2.0, 8.0)
    kept["ft_wrench"][:] = [False, True, False]  # one usable force sample: it does not bound the ticks
    assert MP._tick_span("f", raw, kept) == (2.0, 9.0)


def test_finger_samples_carry_position_or_force():
    raw = {"tip_pose": np.array([[10.0, 0.1, 0.2, 0], [10.5, 0.3, 0.4, 0], [11.0, 0.5, 0.6, 0]]),
           "ft_wrench": np.array([[10.2, 1.0, 2.0, 9.0], [10.7, 3.0, 4.0, 9.0]])}
    kept = {"tip_pose": np.array([True, False, True]), "ft_wrench": np.array([True, True])}
    f = MP._finger_samples(raw, kept, 10.0)
    np.testing.assert_allclose(f.t, [0.0, 1.0, 0.2, 0.7], rtol=0, atol=1e-12)  # tip samples, then force
    np.testing.assert_array_equal(f.position, [[0.1, 0.2], [0.5, 0.6], [0, 0], [0, 0]])
    np.testing.assert_array_equal(f.force, [[0, 0], [0, 0], [1.0, 2.0], [3.0, 4.0]])
    assert f.has_position.tolist() == [True, True, False, False] and f.has_force.tolist() == [False, False, True, True]
    assert f.finger.tolist() == [0, 0, 0, 0]
    # a force stream without usable samples: one zero force at t0
    kept["ft_wrench"][:] = [False, True]
    f = MP._finger_samples(raw, kept, 10.0)
    assert f.t.tolist()[2:] == [0.0] and f.force[2].tolist() == [0.0, 0.0] and f.has_force.tolist()[2:] == [True]


def test_truth_samples_unwrap_the_yaw():
    yaw = np.array([3.1, -3.1, -3.0, 3.0])
    raw = {"object_pose": np.column_stack([100.0 + np.arange(4) * 0.01, np.arange(4) * 1e-3, np.zeros(4), yaw])}
    truth = MP._truth_samples(raw, {"object_pose": np.array([True, True, True, False])}, 100.0)
    assert isinstance(truth, PoseSamples) and len(truth) == 3
    np.testing.assert_allclose(truth.t, [0.0, 0.01, 0.02], rtol=0, atol=1e-12)
    np.testing.assert_allclose(truth.pose[:, 2], [3.1, 2 * np.pi - 3.1, 2 * np.pi - 3.0])
    np.testing.assert_array_equal(truth.pose[:, 0], [0.0, 1e-3, 2e-3])


def test_vision_blocked_over_gaps_and_before_bad_samples():
    t = 50.0 + np.arange(10) * 0.1
    raw = {"object_pose": np.column_stack([t, np.zeros((10, 3))])}
    keep = np.ones(10, bool)
    keep[6] = False
    truth = PoseSamples((t - 50.0)[keep], np.zeros((9, 3)))
    gap = Fault("object_pose", "gap", "", "ticks", intervals=((50.2, 50.4),))
    bad = Fault("object_pose", "non-finite", "", "ticks", samples=(6,))
    other = Fault("ft_wrench", "gap", "", "ticks", intervals=((50.0, 51.0),))
    blocked = MP._vision_blocked([gap, bad, other], raw, truth, 50.0)
    # truth samples at 0.2 and 0.3 s (inside [0.2, 0.4)), and 0.5 s: the last one before the bad row at 0.6 s
    np.testing.assert_array_equal(np.flatnonzero(blocked), [2, 3, 5])
    assert not MP._vision_blocked([other], raw, truth, 50.0).any()


def test_fault_tick_masks_gaps_strictly_and_bad_samples_until_the_next_good():
    t0 = 20.0
    ticks = np.arange(11) * 0.1  # 0 .. 1 s
    rows = t0 + np.array([0.0, 0.25, 0.45, 0.65, 1.0])
    raw = {n: np.column_stack([rows, np.ones((5, 3))]) for n in MP.STREAMS}
    kept = all_kept(raw)
    kept["ft_wrench"][2] = False  # a non-finite force at 0.45 s: ticks 0.5 and 0.6 would hold it
    faults = [Fault("ft_wrench", "non-finite", "", "ticks", samples=(2,)),
              Fault("tip_pose", "gap", "", "ticks", intervals=((t0 + 0.65, t0 + 1.0),)),
              Fault("object_pose", "duplicated timestamps", "", "samples", samples=(1,))]
    tick_mask, stream_masked = MP._fault_tick_masks(faults, raw, kept, ticks, t0)
    assert np.flatnonzero(tick_mask["ft_wrench"]).tolist() == [5, 6]
    assert np.flatnonzero(tick_mask["tip_pose"]).tolist() == [7, 8, 9]  # strictly inside (0.65, 1.0)
    assert not tick_mask["object_pose"].any()
    assert stream_masked == {"tip_pose": False, "ft_wrench": False, "object_pose": False}
    _, stream_masked = MP._fault_tick_masks([Fault("ft_wrench", "frozen", "", "stream")], raw, kept, ticks, t0)
    assert stream_masked["ft_wrench"] and not stream_masked["tip_pose"]


def test_fault_records_say_what_was_masked():
    faults = [Fault("ft_wrench", "frozen", "", "stream"), Fault("ft_wrench", "gap", "", "ticks"),
              Fault("tip_pose", "non-finite", "", "ticks"), Fault("object_pose", "gap", "", "ticks"),
              Fault("object_pose", "duplicated timestamps", "", "samples", samples=(3, 4))]
    tick_mask = {"ft_wrench": np.array([1, 1, 0], bool), "tip_pose": np.array([0, 1, 0], bool),
                 "object_pose": np.array([1, 1, 1], bool)}
    stream_masked = {"ft_wrench": True, "tip_pose": False, "object_pose": False}
    masked = [r["masked"] for r in MP._fault_records(faults, tick_mask, stream_masked)]
    assert masked == ["finger_force zeroed and contact False at every tick (vision and prior only)",
                      "finger_force zeroed and contact False at every tick (the whole stream is masked)",
                      "finger_force zeroed (no contact) at 1 tick(s)",
                      "no tag frames captured over 3 tick(s); truth interpolated across",
                      "2 duplicated sample(s) dropped"]


def _one_finger(T):
    force = np.arange(1.0, 2 * T + 1).reshape(T, 1, 2)
    return Measurements(np.zeros((T, 3)), np.ones(T, bool), np.zeros((T, 1, 2)), force)


def test_mask_touch_zeros_the_masked_ticks_or_all_of_them():
    meas = _one_finger(4)
    tick_mask = {"ft_wrench": np.array([0, 1, 0, 0], bool), "tip_pose": np.array([0, 0, 0, 1], bool),
                 "object_pose": np.array([1, 1, 1, 1], bool)}  # object_pose does not touch the force
    none = {n: False for n in MP.STREAMS}
    out, force_off, touch_off = MP._mask_touch(meas, tick_mask, none)
    assert force_off.tolist() == [False, True, False, True] and touch_off is False and out.contact is None
    np.testing.assert_array_equal(np.asarray(out.finger_force)[:, 0], [[1, 2], [0, 0], [5, 6], [0, 0]])
    np.testing.assert_array_equal(np.asarray(meas.finger_force)[1, 0], [3, 4])  # the input is left as it was
    out, force_off, touch_off = MP._mask_touch(meas, tick_mask, dict(none, tip_pose=True))
    assert force_off.all() and touch_off is True and not np.asarray(out.finger_force).any()
    assert np.asarray(out.contact).shape == (4, 1) and not np.asarray(out.contact).any()


def test_run_name():
    fields = {"surface": "abs", "shape": "hex", "v": "50", "s": "0.7", "t": "-0.349"}
    assert MP._run_name(shapes.get("hex"), fields) == "hex v=50 s=0.7 t=-0.349"


# ============================================================================ mcap.read

def _reader(name="log.mcap"):
    return M._Reader(Path(name))


def _finger_message(log_ns, finger, t_ns, position=(0.0, 0.0), force=(1.0, 0.0), seq=0):
    return (log_ns, seq, {"timestamp": S.time(t_ns), "finger": finger,
                          "position": None if position is None else S.xy(position),
                          "force": None if force is None else S.xy(force)})


def test_recording_description_from_metadata_or_the_caller():
    r = _reader()
    shape, radius, epoch = M._recording_description(r, {"shape": "hex", "finger_radius": "0.004", "epoch_ns": "7"},
                                                    None, None)
    assert (shape.name, radius, epoch) == ("hex", 0.004, 7)
    square = [[0.0, 0.0], [0.02, 0.0], [0.02, 0.02], [0.0, 0.02]]
    shape, radius, epoch = M._recording_description(
        r, {"shape": "square", "shape_vertices": json.dumps(square)}, None, 0.01)
    assert shape.name == "square" and np.allclose(np.asarray(shape.vertices), square) and epoch == 0
    with pytest.raises(ValueError, match=re.escape("log.mcap: no object shape in the metadata")):
        M._recording_description(r, {}, None, None)
    with pytest.raises(ValueError, match=re.escape("log.mcap: no finger radius in the metadata")):
        M._recording_description(r, {}, "rect1", None)


def test_decode_fingers_gives_arrays_and_rejects_bad_indices():
    r = _reader()
    rows = M._decode_fingers(r, [_finger_message(0, 0, 5, (0.1, 0.2), None),
                                 _finger_message(1, 1, 6, None, (3.0, 4.0))], {})
    assert rows.num_fingers == 2 and rows.finger.tolist() == [0, 1] and rows.t_ns.tolist() == [5, 6]
    np.testing.assert_array_equal(rows.position, [[0.1, 0.2], [0.0, 0.0]])
    np.testing.assert_array_equal(rows.force, [[0.0, 0.0], [3.0, 4.0]])
    assert rows.has_position.tolist() == [True, False] and rows.has_force.tolist() == [False, True]
    with pytest.raises(ValueError, match=re.escape("log.mcap: channel '/fingers': finger index 1 out of range for 1")):
        M._decode_fingers(r, [_finger_message(0, 1, 5)], {"num_fingers": "1"})
    with pytest.raises(ValueError, match="negative finger index -2"):
        M._decode_fingers(r, [_finger_message(0, -2, 5)], {})
    with pytest.raises(ValueError, match="channel '/fingers' holds no messages"):
        M._decode_fingers(r, [], {})
    with pytest.raises(ValueError, match="channel '/fingers': malformed message at log time 3 ns"):
        M._decode_fingers(r, [(3, 0, {"finger": 0})], {})


def test_usable_finger_rows_drop_out_of_order_and_non_finite_samples():
    # finger 0: times 0, 8, 4, 12 ms (row 2 goes back); finger 1: a NaN force in row 4
    messages = [_finger_message(k, 0, ms * 1_000_000, (0.0, 0.0), (1.0 + k, 0.0)) for k, ms in enumerate([0, 8, 4, 12])]
    messages += [_finger_message(4, 1, 0, (0.0, 0.0), (np.nan, 0.0)), _finger_message(5, 1, 4_000_000)]
    rows = M._decode_fingers(_reader(), messages, {})
    with pytest.raises(SensorFault, match=re.escape("log.mcap: stream '/fingers finger 0 position': out-of-order "
                                                    "timestamps: 1 sample(s), first at row 2 (4000000 ns)")):
        M._usable_finger_rows(_reader(), rows, "raise")
    r = _reader()
    keep_p, keep_f = M._usable_finger_rows(r, rows, "mask")
    assert keep_p.tolist() == [True, True, False, True, True, True]
    assert keep_f.tolist() == [True, True, False, True, False, True]
    assert [(f.stream, f.kind, f.samples) for f in r.faults] == [
        ("/fingers finger 0 position", "out-of-order timestamps", (2,)),
        ("/fingers finger 0 force", "out-of-order timestamps", (2,)),
        ("/fingers finger 1 force", "non-finite", (0,))]  # rows within the finger's own stream
    samples = M._finger_samples(rows, keep_p, keep_f, 1_000_000)
    assert isinstance(samples, FingerSamples) and len(samples) == 5
    np.testing.assert_array_equal(samples.t, [-0.001, 0.007, 0.011, -0.001, 0.003])
    assert samples.has_force.tolist() == [True, True, True, False, True]


def test_tag_samples_in_capture_order_with_faults_dropped():
    def frame(arrival, capture, x=0.0):
        return (arrival, 0, {"timestamp": S.time(capture), "frame_id": "world", "x": x, "y": 0.0, "theta": 0.0})

    messages = [frame(60, 20, 2.0), frame(50, 10, 1.0), frame(70, 20, 9.0), frame(80, 30, None)]
    with pytest.raises(SensorFault, match=re.escape("log.mcap: stream '/tag': duplicated timestamps")):
        M._tag_samples(_reader(), "jaxpush.PlanarPose", messages, 0, "raise")
    r = _reader()
    tags = M._tag_samples(r, "jaxpush.PlanarPose", messages, 10, "mask")
    assert isinstance(tags, TagSamples)
    np.testing.assert_array_equal(tags.t_capture, [0.0, 1e-8])
    np.testing.assert_array_equal(tags.t_arrival, [4e-8, 5e-8])
    np.testing.assert_array_equal(tags.pose[:, 0], [1.0, 2.0])  # the first of the two frames at 20 ns is kept
    assert [f.kind for f in r.faults] == ["duplicated timestamps", "non-finite"]
    with pytest.raises(ValueError, match=re.escape("channel '/tag': frame captured at 40 ns arrived earlier, at 30")):
        M._tag_samples(_reader(), "jaxpush.PlanarPose", [frame(30, 40)], 0, "mask")


def test_truth_samples_none_without_the_channel_and_non_finite_dropped():
    assert M._truth_samples(_reader(), {}, 0, "raise") is None
    poses = [(k, 0, {"timestamp": S.time(k * 10), "frame_id": "world", "x": 0.1 * k, "y": 0.0,
                     "theta": None if k == 1 else 0.0}) for k in range(3)]
    r = _reader()
    truth = M._truth_samples(r, {M.TRUTH: ("jaxpush.PlanarPose", poses)}, 0, "mask")
    np.testing.assert_array_equal(truth.t, [0.0, 2e-8])
    np.testing.assert_array_equal(truth.pose[:, 0], [0.0, 0.2])
    assert [(f.stream, f.kind, f.samples) for f in r.faults] == [("/truth", "non-finite", (1,))]


def test_tick_plan_prefers_the_caller_then_the_log():
    saved = {"jaxpush.ticks": {"rate_hz": "50.0", "tags": "arrival", "max_tag_delay_s": "0.25",
                               "contact_threshold": "0.5", "t_start": "1.5", "t_end": "3.0"}}
    assert M._tick_plan(_reader(), saved, None) == (TickSettings(50.0, "arrival", 0.25, 0.5), 1.5, 3.0)
    mine = TickSettings(rate_hz=10.0)
    assert M._tick_plan(_reader(), saved, mine) == (mine, None, None)
    assert M._tick_plan(_reader(), {}, None) == (TickSettings(), None, None)


def _two_finger_run():
    """A run of 6 ticks at 10 Hz from t = 1 s; two fingers, each with a force sample per tick."""
    t = 1.0 + np.arange(6) * 0.1
    fingers = FingerSamples(np.repeat(t, 2), np.tile([0, 1], 6), np.zeros((12, 2)), np.ones((12, 2)))
    streams = Streams(fingers, TagSamples(np.zeros(0), np.zeros(0), np.zeros((0, 3))), None, 2, shapes.get("rect1"),
                      0.005)
    return assemble(streams, TickSettings(rate_hz=10.0, contact_threshold=0.5), t_start=1.0, t_end=1.5)


def _masks(masks, T=6, F=2):
    return M._saved_masks(_reader(), masks, T, F)


def test_saved_masks_parse_the_log_masks_or_name_the_field():
    assert _masks({}) == ([], None)
    assert _masks({"force_zeroed": "[[0, 1], [9, 0]]"})[0] == [(0, 1)]  # tick 9: beyond a file cut short
    np.testing.assert_array_equal(_masks({"contact": json.dumps([[1, 0]] * 6)})[1], np.array([[1, 0]] * 6, bool))
    for field, text in (("force_zeroed", "[[0, 2]]"), ("force_zeroed", "[[-1, 0]]"), ("force_zeroed", "[[0.5, 0]]"),
                        ("contact", "[[1, 0]]"), ("contact", json.dumps([[2, 0]] * 6)), ("contact", "[")):
        with pytest.raises(ValueError, match=re.escape(f"log.mcap: metadata 'jaxpush.masks': field {field!r}")):
            _masks({field: text})


def test_mask_ticks_reapplies_the_log_masks_and_the_force_faults():
    run = _two_finger_run()
    assert np.asarray(run.measurements.contact).all()
    m, masked = M._mask_ticks(run, *_masks({}), set(), {})
    assert m is run.measurements and masked == 0
    m, masked = M._mask_ticks(run, *_masks({"force_zeroed": "[[0, 1], [4, 0]]"}), set(), {})
    zero = np.all(np.asarray(m.finger_force) == 0.0, axis=-1)
    assert np.argwhere(zero).tolist() == [[0, 1], [4, 0]] and masked == 2 and np.asarray(m.contact).all()
    # the log zeroed finger 1 at tick 0; finger 0's force has a gap from 1.15 to 1.35 s; finger 1 is spoilt
    m, masked = M._mask_ticks(run, *_masks({"force_zeroed": "[[0, 1]]"}), {1}, {0: [(1.15, 1.35)]})
    off = np.zeros((6, 2), bool)
    off[[2, 3], 0] = True
    off[:, 1] = True
    np.testing.assert_array_equal(np.all(np.asarray(m.finger_force) == 0.0, axis=-1), off)
    np.testing.assert_array_equal(np.asarray(m.contact), ~off)
    assert masked == 1 + 8
    # explicit contact flags from the log replace the assembled ones
    flags = [[1, 0]] * 6
    m, _ = M._mask_ticks(run, *_masks({"contact": json.dumps(flags)}), set(), {})
    np.testing.assert_array_equal(np.asarray(m.contact), np.array(flags, bool))
    assert np.asarray(m.finger_force).all()
