"""MCAP logs (jaxpush.io.mcap): round trips of simulated and MIT runs, the files checked with
the mcap library's own reader against each channel's JSON Schema, and bad files."""

import json
import subprocess
import sys
import math
import re
import warnings

import numpy as np
import pytest
from mcap.reader import make_reader

import jaxpush
from jaxpush.io import mcap as M
from jaxpush.io import schemas as S
from jaxpush.streams import TickAssembler, TickSettings, assemble

from helpers import GOOD_FINGERS as _GOOD_FINGERS, GOOD_TAGS as _GOOD_TAGS, MS as _MS, RECORDING
from helpers import check_json_schema, finger_message as _finger, mcap_log as _log


def _same_run(a, b, truth_atol=0.0):
    assert len(a) == len(b)
    for name in ("vision_pose", "vision_valid", "finger_pos", "finger_force", "contact"):
        x, y = getattr(a.measurements, name), getattr(b.measurements, name)
        assert (x is None) == (y is None), name
        if x is not None:
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=name)
    np.testing.assert_allclose(a.t, b.t, rtol=0, atol=1e-12)  # k / rate against the simulator's arange
    assert (a.truth is None) == (b.truth is None)
    if a.truth is not None:
        np.testing.assert_allclose(a.truth, b.truth, rtol=0, atol=truth_atol)
    assert a.shape.name == b.shape.name and a.finger_radius == b.finger_radius


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    run = jaxpush.sim.random_pushes("rect1", "plywood", seed=0, num_pushes=2)
    estimates = M.Estimates(np.asarray(run.truth) + 1e-3, np.tile(np.diag([1e-6, 4e-6, 1e-4]), (len(run), 1, 1)),
                            np.arange(len(run)) % 7 != 0)
    path = M.write(tmp_path_factory.mktemp("mcap") / "sim.mcap", run, estimates)
    return run, estimates, path


def test_simulated_run_round_trips_identically(simulated):
    run, _, path = simulated
    back = M.read(path)
    _same_run(run, back)
    assert back.settings["procedure_name"] == run.settings["procedure_name"]  # what produced it travels along


def _mit(name, **kwargs):
    files = jaxpush.io.mitpush_files(jaxpush.io.mitpush_dir("abs"), shapes=[name])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jaxpush.io.SensorFaultWarning)
        return jaxpush.io.read_mitpush(files[0], **kwargs)


@pytest.mark.parametrize("name, kwargs", [("hex", {"vision_seed": 2}), ("hex", {"tags": "capture"}),
                                          ("rect1", {"on_fault": "mask"})])  # rect1: a frozen force stream, masked
def test_mit_recording_round_trips_to_read_mitpush(tmp_path, name, kwargs):
    run = _mit(name, **kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jaxpush.io.SensorFaultWarning)  # rect1's frozen force, found again
        back = M.read(M.write(tmp_path / "mit.mcap", run), on_fault=kwargs.get("on_fault", "raise"))
    # times travel as integer nanoseconds: the truth, interpolated between Vicon samples, moves by < 1e-9
    _same_run(run, back, truth_atol=1e-9)
    if name == "rect1":
        assert run.measurements.contact is not None and not np.asarray(back.measurements.contact).any()


def test_bare_streams_round_trip_to_their_assembly(tmp_path):
    streams = _mit("hex").streams
    back = M.read(M.write(tmp_path / "streams.mcap", streams))
    _same_run(assemble(streams, TickSettings()), back, truth_atol=1e-9)


def test_every_channel_decodes_against_its_schema_with_the_mcap_reader(simulated):
    run, estimates, path = simulated
    expected = {"/fingers": "jaxpush.FingerSample", "/tag": "jaxpush.PlanarPose", "/truth": "jaxpush.PlanarPose",
                "/estimate/window": "jaxpush.PlanarEstimate", "/foxglove/tag": "foxglove.PoseInFrame",
                "/foxglove/truth": "foxglove.PoseInFrame", "/foxglove/window": "foxglove.PoseInFrame",
                "/foxglove/scene/fingers": "foxglove.SceneUpdate", "/foxglove/scene/truth": "foxglove.SceneUpdate",
                "/foxglove/scene/window": "foxglove.SceneUpdate", "/foxglove/tf/truth": "foxglove.FrameTransforms",
                "/foxglove/tf/window": "foxglove.FrameTransforms"}
    seen = {}
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        for schema, channel, message in reader.iter_messages():
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            seen[channel.topic] = seen.get(channel.topic, 0) + 1
            if seen[channel.topic] <= 3:
                check_json_schema(json.loads(message.data), json.loads(schema.data), channel.topic)
        names = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert names == expected
    assert seen["/fingers"] == len(run) * 2 and seen["/estimate/window"] == len(run)
    assert seen["/tag"] == int(np.asarray(run.measurements.vision_valid).sum())
    assert set(metadata) == {"jaxpush.recording", "jaxpush.ticks", "jaxpush.masks"}
    # log time is arrival, the timestamp capture; a tag frame's yaw as a quaternion about z
    with open(path, "rb") as stream:
        for _, channel, message in make_reader(stream).iter_messages(topics=["/foxglove/tag"]):
            decoded = json.loads(message.data)
            assert S.ns(decoded["timestamp"]) <= message.log_time
            q = decoded["pose"]["orientation"]
            assert q["x"] == q["y"] == 0.0 and q["z"] ** 2 + q["w"] ** 2 == pytest.approx(1.0)
            break


def test_estimates_are_read_back_from_the_log(simulated):
    run, estimates, path = simulated
    with open(path, "rb") as stream:
        messages = [json.loads(m.data) for _, _, m in make_reader(stream).iter_messages(topics=["/estimate/window"])]
    np.testing.assert_array_equal([[m["x"], m["y"], m["theta"]] for m in messages], estimates.poses)
    np.testing.assert_array_equal([m["covariance"] for m in messages], estimates.covariances.reshape(len(run), 9))
    np.testing.assert_array_equal([m["fresh"] for m in messages], estimates.fresh)


# -- bad files -----------------------------------------------------------------------------

def test_a_hand_made_log_reads_with_default_ticks(tmp_path):
    run = M.read(_log(tmp_path / "ok.mcap", {"/fingers": _GOOD_FINGERS, "/tag": _GOOD_TAGS}))
    assert len(run) == 40 and run.truth is None and run.settings["ticks"]["tags"] == "capture"
    assert int(np.asarray(run.measurements.vision_valid).sum()) == 12


@pytest.mark.parametrize("channels, message", [
    ({"/fingers": _GOOD_FINGERS}, "missing channel '/tag'"),
    ({"/fingers": _GOOD_FINGERS, "/tag": ("acme.TagPose", _GOOD_TAGS[1])}, "channel '/tag' has schema 'acme.TagPose'"),
    ({"/fingers": ("jaxpush.FingerSample", [(0, b"{not json")]), "/tag": _GOOD_TAGS}, "channel '/fingers'.*not valid JSON"),
    ({"/fingers": ("jaxpush.FingerSample", [(0, {"finger": 0})]), "/tag": _GOOD_TAGS},
     "channel '/fingers': malformed message"),
    ({"/fingers": ("jaxpush.FingerSample", [(0, dict(_finger(0), finger=3))]), "/tag": _GOOD_TAGS},
     "finger index 3 out of range"),
    ({"/fingers": ("jaxpush.FingerSample", [(k * _MS, dict(_finger(k * _MS), force=None)) for k in range(9)]),
      "/tag": _GOOD_TAGS}, "finger 0 has no force sample"),
])
def test_bad_channels_name_the_file_and_the_channel(tmp_path, channels, message):
    path = _log(tmp_path / "bad.mcap", channels)
    with pytest.raises(ValueError, match=message) as info:
        M.read(path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize("kind, rows", [("out-of-order timestamps", [0, 8, 4, 12]),
                                         ("duplicated timestamps", [0, 4, 4, 8])])
def test_bad_timestamps_raise_or_are_dropped_and_reported(tmp_path, kind, rows):
    # the messages arrive in order, but the sensor's own clock runs backwards or repeats
    fingers = [(k * _MS, _finger(ms * _MS, x=float(k))) for k, ms in enumerate(rows)]
    fingers += [(k * 4 * _MS, _finger(k * 4 * _MS)) for k in range(4, 100)]
    path = _log(tmp_path / "clock.mcap", {"/fingers": ("jaxpush.FingerSample", fingers), "/tag": _GOOD_TAGS})
    with pytest.raises(jaxpush.SensorFault, match=re.escape(f"{path}: stream '/fingers finger 0 position': {kind}")):
        M.read(path)
    with pytest.warns(jaxpush.io.SensorFaultWarning, match=kind):
        run = M.read(path, on_fault="mask")
    faults = [f for f in run.settings["faults"] if f["kind"] == kind]
    assert len(faults) == 2 and all(f["samples"] == [2] for f in faults)  # position and force, row 2 dropped


def test_non_finite_values_raise_or_are_dropped_and_reported(tmp_path):
    fingers = [(k * 4 * _MS, _finger(k * 4 * _MS, force=(math.nan, 0.0) if k == 7 else None)) for k in range(100)]
    tags = [(t, dict(m, x=None) if i == 3 else m) for i, (t, m) in enumerate(_GOOD_TAGS[1])]
    path = _log(tmp_path / "nan.mcap", {"/fingers": ("jaxpush.FingerSample", fingers), "/tag": ("jaxpush.PlanarPose", tags)})
    with pytest.raises(jaxpush.SensorFault, match=re.escape(f"{path}: stream '/fingers finger 0 force': non-finite")):
        M.read(path)
    with pytest.warns(jaxpush.io.SensorFaultWarning, match="non-finite"):
        run = M.read(path, on_fault="mask")
    assert {(f["stream"], f["samples"][0]) for f in run.settings["faults"]} == {("/fingers finger 0 force", 7),
                                                                               ("/tag", 3)}
    # tick 3 (30 ms) would hold sample 7 (28 ms); it holds sample 6 (24 ms) instead
    held = _finger(6 * 4 * _MS)["force"]
    np.testing.assert_array_equal(np.asarray(run.measurements.finger_force)[3, 0], [held["x"], held["y"]])
    assert np.isfinite(np.asarray(run.measurements.vision_pose)).all()
    assert int(np.asarray(run.measurements.vision_valid).sum()) == len(tags) - 1


def test_a_frozen_force_sensor_is_found_as_in_the_mit_reader(tmp_path):
    # the pusher moves but the force reading repeats bitwise from 0.1 s on: a frozen sensor
    fingers = [(k * 4 * _MS, _finger(k * 4 * _MS, x=0.001 * k, force=(0.3, 0.0) if k >= 25 else None))
               for k in range(100)]
    path = _log(tmp_path / "frozen.mcap", {"/fingers": ("jaxpush.FingerSample", fingers), "/tag": _GOOD_TAGS})
    with pytest.raises(jaxpush.SensorFault, match=re.escape(f"{path}: stream '/fingers finger 0 force': frozen")):
        M.read(path)
    with pytest.warns(jaxpush.io.SensorFaultWarning, match="frozen"):
        run = M.read(path, on_fault="mask")
    assert not np.asarray(run.measurements.finger_force).any()  # the finger's force masked at every tick
    assert run.settings["masked_ticks"]["touch_stream_masked"] == [0]


def test_a_file_cut_short_gives_what_it_holds_whole_and_says_so(tmp_path, simulated):
    """A writer killed mid-file leaves no summary and a record cut short: the reader scans the
    records written whole (the first half of the chunks here), warns, and marks the run."""
    full = M.read(simulated[2])
    data = simulated[2].read_bytes()
    path = tmp_path / "truncated.mcap"
    path.write_bytes(data[: len(data) // 2])
    with pytest.warns(M.IncompleteLogWarning, match="ends early"):
        run = M.read(path)
    assert 0 < len(run) < len(full) and run.settings["file_complete"] is False and full.settings["file_complete"]
    n = len(run) // 2  # the ticks well inside what was kept
    np.testing.assert_array_equal(np.asarray(run.measurements.finger_pos[:n]), np.asarray(full.measurements.finger_pos[:n]))
    np.testing.assert_array_equal(run.truth[:n], full.truth[:n])
    records = M.read_records(path)
    assert not records.complete and len(records.messages) < len(M.read_records(simulated[2]).messages)


def test_truncated_and_corrupt_files_are_named(tmp_path, simulated):
    data = simulated[2].read_bytes()
    for name, body in (("cut-in-its-header.mcap", data[:40]), ("garbage.mcap", b"\x89MCAP0\r\n" + bytes(1000)),
                       ("empty.mcap", b"")):
        path = tmp_path / name
        path.write_bytes(body)
        with pytest.raises(ValueError, match=re.escape(f"{path}: not a readable MCAP file")):
            M.read(path)
    with pytest.raises(FileNotFoundError):
        M.read(tmp_path / "missing.mcap")


def test_a_log_without_metadata_asks_for_the_shape(tmp_path):
    path = _log(tmp_path / "foreign.mcap", {"/fingers": _GOOD_FINGERS, "/tag": _GOOD_TAGS}, metadata={})
    with pytest.raises(ValueError, match="no object shape.*pass shape="):
        M.read(path)
    with pytest.raises(ValueError, match="no finger radius.*pass finger_radius="):
        M.read(path, shape="rect1")
    run = M.read(path, shape="rect1", finger_radius=0.005)
    assert run.measurements.num_fingers == 1 and len(run) == 40


def test_replaying_a_log_message_by_message_gives_the_ticks_read_gives(simulated):
    """The messages of a log in arrival (log time) order, fed to the incremental assembler
    as a live loop would receive them, give the ticks of read (which assembles the whole
    recording at once)."""
    run, _, path = simulated
    back = M.read(path)
    ticks = back.settings["ticks"]
    settings = TickSettings(ticks["rate_hz"], ticks["tags"], ticks["max_tag_delay_s"], ticks["contact_threshold"])
    assembler = TickAssembler(run.measurements.num_fingers, settings, t_start=ticks["t0"])
    out = []
    with open(path, "rb") as stream:
        for _, channel, message in make_reader(stream).iter_messages(topics=["/fingers", "/tag"]):
            m = json.loads(message.data)
            if channel.topic == "/fingers":
                assembler.push_finger(S.ns(m["timestamp"]) / 1e9, m["finger"], S.from_xy(m["position"]),
                                      S.from_xy(m["force"]))
            else:
                assembler.push_tag(S.ns(m["timestamp"]) / 1e9, message.log_time / 1e9, (m["x"], m["y"], m["theta"]))
            out += assembler.ready()
    out += assembler.finish()
    assert len(out) == len(back)
    for name in ("vision_pose", "vision_valid", "finger_pos", "finger_force"):
        np.testing.assert_array_equal(np.stack([np.asarray(getattr(t.measurements, name)) for t in out]),
                                      np.asarray(getattr(back.measurements, name)), err_msg=name)


def test_a_log_of_a_push_the_camera_never_saw_reads_back(tmp_path):
    """jaxpush writes a log without tag frames (none was seen); it reads back with none, and
    estimating it says what is missing in one line."""
    run = jaxpush.sim.random_pushes("rect1", "plywood", seed=0, num_pushes=1)
    assert not np.asarray(run.measurements.vision_valid).any()
    back = M.read(M.write(tmp_path / "blind.mcap", run))
    assert len(back.streams.tags) == 0 and not np.asarray(back.measurements.vision_valid).any()
    np.testing.assert_array_equal(np.asarray(back.measurements.finger_pos), np.asarray(run.measurements.finger_pos))
    done = subprocess.run([sys.executable, "-m", "jaxpush.cli", "estimate", str(tmp_path / "blind.mcap"), "-o",
                           str(tmp_path / "out.mcap")], capture_output=True, text=True, timeout=300)
    assert done.returncode == 2 and done.stderr.count("\n") == 1 and "no valid tag pose" in done.stderr


def test_a_tick_span_beyond_the_samples_is_refused_before_it_is_allocated(tmp_path):
    ticks = {"rate_hz": "100.0", "tags": "capture", "max_tag_delay_s": "0.5", "contact_threshold": "null",
             "t_start": "0.0", "t_end": "1e7"}
    path = _log(tmp_path / "long.mcap", {"/fingers": _GOOD_FINGERS, "/tag": _GOOD_TAGS},
                {"jaxpush.recording": RECORDING, "jaxpush.ticks": ticks})
    with pytest.raises(ValueError, match=r"long.mcap: metadata 'jaxpush.ticks': t_end = 10000000.0 s lies outside"):
        M.read(path)
