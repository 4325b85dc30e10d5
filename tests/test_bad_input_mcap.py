"""Bad input to the MCAP log reader and writer (jaxpush.io.mcap): every bad log is refused
with a ``ValueError`` naming the file and the field (or channel) at fault, or read with a
documented, counted degradation; none is read silently wrong.

The logs are hand-made (``helpers.mcap_log``, or record by record with the ``mcap``
library where the writer cannot make the fault), small (0.4 s of one finger at 250 Hz and
12 tag frames), then spoilt.
"""

import dataclasses
import io
import json
import re

import numpy as np
import pytest
from mcap.data_stream import RecordBuilder
from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, IndexType

import jaxpush
from jaxpush.io import mcap as M
from jaxpush.io import schemas as S

from helpers import GOOD_FINGERS, GOOD_TAGS, MS, RECORDING, finger_message, mcap_log, tag_message

CHANNELS = {"/fingers": GOOD_FINGERS, "/tag": GOOD_TAGS}
TICKS = {"rate_hz": "100.0", "tags": "capture", "max_tag_delay_s": "0.5", "contact_threshold": "null",
         "t_start": "0.0", "t_end": "0.39"}
MASKS = {"force_zeroed": "[]", "contact": "null"}
BOW = [[0.0, 0.0], [0.1, 0.1], [0.1, 0.0], [0.0, 0.1], [-0.05, 0.05]]  # edges 0 and 2 cross


def refused(path, *words, error=ValueError, **read_options):
    """The message of the error ``read`` raises for ``path``; it names the file and each of ``words``."""
    with pytest.raises(error) as info:
        M.read(path, **read_options)
    message = str(info.value)
    assert str(path) in message, message
    for word in words:
        assert re.search(word, message), f"{word!r} not in {message!r}"
    return message


def metadata(recording=None, ticks=None, masks=None):
    """Metadata records: ``jaxpush.recording`` (RECORDING updated by ``recording``; a None
    value drops the field) and, given, ``jaxpush.ticks`` (TICKS updated) and ``jaxpush.masks``."""
    def updated(base, changes):
        record = {**base, **(changes or {})}
        return {k: v for k, v in record.items() if v is not None}

    records = {"jaxpush.recording": updated(RECORDING, recording)}
    if ticks is not None:
        records["jaxpush.ticks"] = updated(TICKS, ticks)
    if masks is not None:
        records["jaxpush.masks"] = updated(MASKS, masks)
    return records


def log(tmp_path, channels=None, recording=None, ticks=None, masks=None, name="bad.mcap", **options):
    return mcap_log(tmp_path / name, CHANNELS if channels is None else channels, metadata(recording, ticks, masks),
                    **options)


def with_messages(topic, edit):
    """The good channels with ``edit(k, message)`` applied to each message of ``topic``."""
    schema, messages = CHANNELS[topic]
    return {**CHANNELS, topic: (schema, [(t, edit(k, m)) for k, (t, m) in enumerate(messages)])}


def raw_log(path, records):
    """A file of exactly ``records`` (no chunks, no summary) between the two MCAP magics."""
    builder = RecordBuilder()
    for record in records:
        record.write(builder)
    path.write_bytes(b"\x89MCAP0\r\n" + builder.end() + b"\x89MCAP0\r\n")
    return path


def raw_records(channels, recording=RECORDING, finger_channel=1):
    """The records of the good log: ``channels`` (id -> topic) on schemas 1 (fingers) and 2
    (tags), the fingers' messages on ``finger_channel``."""
    schemas = [Schema(id=1, name="jaxpush.FingerSample", encoding="jsonschema", data=b"{}"),
               Schema(id=2, name="jaxpush.PlanarPose", encoding="jsonschema", data=b"{}")]
    defined = [Channel(id=i, topic=topic, message_encoding="json", metadata={}, schema_id=1 if topic == "/fingers"
                       else 2) for i, topic in channels]
    tag_channel = [i for i, topic in channels if topic == "/tag"][-1]
    messages = [Message(channel_id=cid, sequence=k, log_time=t, publish_time=t, data=S.encode(m))
                for cid, (_, items) in ((finger_channel, GOOD_FINGERS), (tag_channel, GOOD_TAGS))
                for k, (t, m) in enumerate(items)]
    return ([Header(profile="", library="test")] + schemas + defined + messages +
            [Metadata(name="jaxpush.recording", metadata=recording), DataEnd(data_section_crc=0),
             Footer(summary_start=0, summary_offset_start=0, summary_crc=0)])


def test_the_good_log_reads(tmp_path):
    """The base every case spoils reads back whole (so each refusal below is the spoiling's)."""
    run = M.read(log(tmp_path, ticks={}, masks={}))
    assert len(run) == 40 and run.shape.name == "rect1" and run.settings["samples_outside_ticks"] == 0


# -- the file's bytes ----------------------------------------------------------------------

def test_a_flipped_digit_in_an_uncompressed_chunk_fails_its_crc(tmp_path):
    path = log(tmp_path, compression=CompressionType.NONE)
    data = bytearray(path.read_bytes())
    at = data.index(b'"position":{"x":0.0') + len(b'"position":{"x":0.')
    data[at] = ord("7")  # still valid JSON: 0.0 -> 0.7
    path.write_bytes(bytes(data))
    refused(path, "corrupt MCAP file", "crc validation failed in Chunk")


def test_a_damaged_compressed_chunk_in_a_finished_file_is_corrupt_not_cut_short(tmp_path):
    path = log(tmp_path, chunk_size=2000)
    data = path.read_bytes()
    chunks = [r for r in StreamReader(io.BytesIO(data), emit_chunks=True).records if isinstance(r, Chunk)]
    middle = chunks[len(chunks) // 2]
    at = data.index(middle.data) + len(middle.data) // 2
    path.write_bytes(data[:at] + bytes([data[at] ^ 0x55]) + data[at + 1:])
    refused(path, "corrupt MCAP file")


def test_a_flipped_digit_in_the_metadata_of_a_written_log_fails_the_data_crc(tmp_path):
    run = jaxpush.sim.random_pushes("rect1", "plywood", seed=0, num_pushes=1)
    path = M.write(tmp_path / "written.mcap", run)
    data = path.read_bytes()
    radius = repr(float(run.finger_radius)).encode()
    assert data.count(radius) >= 1 and b"9" not in radius[:3]
    at = data.index(radius) + 2
    path.write_bytes(data[:at] + b"9" + data[at + 1:])
    refused(path, "corrupt MCAP file", "crc validation failed in DataEnd")


def test_a_file_cut_short_is_still_read_and_reported(tmp_path):
    """Handled, as documented: the records written whole, an IncompleteLogWarning, ``file_complete`` False."""
    path = log(tmp_path, chunk_size=2000)
    data = path.read_bytes()
    path.write_bytes(data[:-50])  # cut in its summary: every message whole
    with pytest.warns(M.IncompleteLogWarning, match="ends early"):
        run = M.read(path)
    assert len(run) == 40 and run.settings["file_complete"] is False


def test_a_channel_id_defined_twice_differently_is_refused(tmp_path):
    records = raw_records([(1, "/fingers"), (1, "/tag")])
    refused(raw_log(tmp_path / "reused.mcap", records), "corrupt MCAP file", "channel id 1 defined twice")


def test_a_message_on_an_undefined_channel_is_refused(tmp_path):
    records = raw_records([(1, "/fingers"), (2, "/tag")], finger_channel=7)
    refused(raw_log(tmp_path / "orphan.mcap", records), "corrupt MCAP file", "channel id 7, which no channel record")


def test_metadata_that_is_not_utf8_is_refused(tmp_path):
    path = raw_log(tmp_path / "latin1.mcap", raw_records([(1, "/fingers"), (2, "/tag")],
                                                         recording={**RECORDING, "name": "abc"}))
    path.write_bytes(path.read_bytes().replace(b"abc", b"\xe9t\xe9"))
    refused(path, "corrupt MCAP file", "UnicodeDecodeError")


def test_two_metadata_records_of_one_name_are_refused(tmp_path):
    path = mcap_log(tmp_path / "twice.mcap", CHANNELS, {"jaxpush.recording": [RECORDING, {**RECORDING,
                                                                                          "shape": "rect2"}]})
    refused(path, "two metadata records named 'jaxpush.recording'")


def test_metadata_is_read_without_a_metadata_index(tmp_path):
    path = log(tmp_path, index_types=IndexType.CHUNK | IndexType.MESSAGE)
    assert M.read(path).shape.name == "rect1"


# -- channels and messages -----------------------------------------------------------------

def test_two_channels_on_one_data_topic_are_refused(tmp_path):
    records = raw_records([(1, "/fingers"), (2, "/fingers"), (3, "/tag")])
    refused(raw_log(tmp_path / "two.mcap", records), "channel '/fingers' is defined 2 times", "ids 1, 2")


def test_an_empty_fingers_channel_is_named_as_empty(tmp_path):
    path = log(tmp_path, {"/fingers": ("jaxpush.FingerSample", []), "/tag": GOOD_TAGS})
    refused(path, "channel '/fingers' holds no messages")


@pytest.mark.parametrize("body, words", [(b"", "not valid JSON"), (b"\xff\xfe{", "not valid JSON"),
                                         (b"[1, 2]", "malformed message")], ids=["zero-length", "not-utf8", "a-list"])
def test_a_message_that_is_not_a_json_object_is_refused(tmp_path, body, words):
    fingers = ("jaxpush.FingerSample", GOOD_FINGERS[1] + [(500 * MS, body)])
    refused(log(tmp_path, {"/fingers": fingers, "/tag": GOOD_TAGS}), "channel '/fingers'", words, "500000000 ns")


def test_a_channel_in_another_encoding_is_refused(tmp_path):
    refused(log(tmp_path, encoding="cbor"), "channel '/fingers' uses message encoding 'cbor'")


def test_a_pose_in_frame_that_turns_about_x_is_refused(tmp_path):
    def pose_in_frame(k, m, q):
        return {"timestamp": m["timestamp"], "frame_id": "world",
                "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": q}}

    def tags(q):
        return {"/fingers": GOOD_FINGERS, "/tag": ("foxglove.PoseInFrame", [
            (t, pose_in_frame(k, m, q)) for k, (t, m) in enumerate(GOOD_TAGS[1])])}

    refused(log(tmp_path, tags({"x": 1.0, "y": 0.0, "z": 0.0, "w": 0.0})), "channel '/tag'", "50000000 ns",
            "not a rotation about z")
    refused(log(tmp_path, tags({"x": 0.0, "y": 0.0, "z": 0.0, "w": 0.0}), name="zero.mcap"), "channel '/tag'",
            "not a unit quaternion")
    # a tilt of 1e-4 rad (a level tag seen by a real camera) is a rotation about z within the tolerance
    half = 0.5 * 0.3
    q = {"x": np.sin(5e-5), "y": 0.0, "z": np.sin(half) * np.cos(5e-5), "w": np.cos(half) * np.cos(5e-5)}
    run = M.read(log(tmp_path, tags(q), name="level.mcap"))
    valid = np.asarray(run.measurements.vision_valid)
    np.testing.assert_allclose(np.asarray(run.measurements.vision_pose)[valid, 2], 0.3, rtol=0, atol=1e-8)


@pytest.mark.parametrize("topic", ["/tag", "/truth"])
def test_a_pose_in_another_frame_is_refused(tmp_path, topic):
    channels = with_messages("/tag", lambda k, m: dict(m, frame_id="camera") if topic == "/tag" else m)
    if topic == "/truth":
        channels["/truth"] = ("jaxpush.PlanarPose", [(t, dict(m, frame_id="camera")) for t, m in GOOD_TAGS[1]])
    refused(log(tmp_path, channels), f"channel '{topic}'", "frame_id 'camera'", "'world' frame")


@pytest.mark.parametrize("finger", [1.9, True, "0"], ids=["fraction", "bool", "string"])
def test_a_finger_index_that_is_not_an_integer_is_refused(tmp_path, finger):
    channels = with_messages("/fingers", lambda k, m: dict(m, finger=finger if k == 5 else k % 2))
    refused(log(tmp_path, channels, {"num_fingers": "2"}), "channel '/fingers'", "20000000 ns",
            "field 'finger' must be an integer index")


def test_an_integral_float_finger_index_is_taken():
    """JSON Schema's integers include 1.0: a writer in another language may write the index so."""
    assert M._finger_index(1.0) == 1 and M._finger_index(0) == 0


def test_a_timestamp_nsec_out_of_range_is_refused(tmp_path):
    channels = with_messages("/fingers", lambda k, m: dict(m, timestamp={"sec": 0, "nsec": 2_000_000_000})
                             if k == 99 else m)
    refused(log(tmp_path, channels), "channel '/fingers'", "nsec must be 0 to 999999999")


def test_a_position_as_text_is_refused(tmp_path):
    channels = with_messages("/fingers", lambda k, m: dict(m, position={"x": "0.1", "y": 0.0}))
    refused(log(tmp_path, channels), "channel '/fingers'", "expected a number or null; got '0.1'")


def test_finger_99_without_num_fingers_names_the_missing_field(tmp_path):
    fingers = ("jaxpush.FingerSample", GOOD_FINGERS[1] + [(400 * MS, finger_message(400 * MS, finger=99))])
    refused(log(tmp_path, {"/fingers": fingers, "/tag": GOOD_TAGS}, {"num_fingers": None}), "finger index 99",
            "no field 'num_fingers'")


# -- metadata --------------------------------------------------------------------------------

METADATA_CASES = [
    # (id, recording changes, ticks changes (None: no record), masks changes (None: no record), field, words)
    ("format-version-99", {"format_version": "99"}, None, None, "format_version", "reads format version '1' only"),
    ("num-fingers-text", {"num_fingers": "one"}, None, None, "num_fingers", "not an integer"),
    ("num-fingers-zero", {"num_fingers": "0"}, None, None, "num_fingers", ">= 1"),
    ("finger-radius-text", {"finger_radius": "five mm"}, None, None, "finger_radius", "not a number"),
    ("finger-radius-nan", {"finger_radius": "nan"}, None, None, "finger_radius", "not a finite number"),
    ("finger-radius-negative", {"finger_radius": "-0.005"}, None, None, "finger_radius", ">= 0"),
    ("epoch-float", {"epoch_ns": "1e9"}, None, None, "epoch_ns", "not an integer"),
    ("epoch-huge", {"epoch_ns": str(10**30)}, None, None, "epoch_ns", "beyond int64"),
    ("settings-not-json", {"settings": "{oops"}, None, None, "settings", "Expecting property name"),
    ("settings-a-list", {"settings": "[1]"}, None, None, "settings", "not a JSON object"),
    ("vertices-not-json", {"shape": "mine", "shape_vertices": "[[0, 0],"}, None, None, "shape_vertices",
     "Expecting value"),
    ("vertices-ragged", {"shape": "mine", "shape_vertices": "[[0, 0], [1], [1, 1]]"}, None, None, "shape_vertices",
     ""),
    ("two-vertices", {"shape": "mine", "shape_vertices": "[[0, 0], [1, 0]]"}, None, None, "shape_vertices",
     "V >= 3"),
    ("self-intersecting", {"shape": "bow", "shape_vertices": json.dumps(BOW)}, None, None, "shape_vertices",
     "not a simple polygon .edges 0 and 2 cross."),
    ("unknown-shape-no-vertices", {"shape": "blob"}, None, None, "shape", "not a built-in shape"),
    ("rate-text", None, {"rate_hz": "fast"}, None, "rate_hz", "not a number"),
    ("rate-inf", None, {"rate_hz": "inf"}, None, "rate_hz", "not a finite number"),
    ("rate-zero", None, {"rate_hz": "0"}, None, "rate_hz", "positive"),
    ("tags-sideways", None, {"tags": "sideways"}, None, "tags", "one of"),
    ("delay-negative", None, {"max_tag_delay_s": "-1"}, None, "max_tag_delay_s", ">= 0"),
    ("threshold-not-json", None, {"contact_threshold": "{"}, None, "contact_threshold", "Expecting"),
    ("threshold-text", None, {"contact_threshold": '"high"'}, None, "contact_threshold", "not a JSON number"),
    ("t-start-nan", None, {"t_start": "nan"}, None, "t_start", "not a finite number"),
    ("t-end-missing", None, {"t_end": None}, None, "t_end", ""),
    ("mask-finger-out-of-range", None, {}, {"force_zeroed": "[[3, 5]]"}, "force_zeroed", "out of range"),
    ("mask-tick-negative", None, {}, {"force_zeroed": "[[-1, 0]]"}, "force_zeroed", "out of range"),
    ("mask-not-json", None, {}, {"force_zeroed": "[["}, "force_zeroed", "Expecting value"),
    ("mask-not-pairs", None, {}, {"force_zeroed": "[[1, 0, 0]]"}, "force_zeroed", "integer pairs"),
    ("contact-wrong-shape", None, {}, {"contact": "[[1, 0]]"}, "contact", r"\(40, 1\) flags"),
    ("contact-wrong-width", None, {}, {"contact": json.dumps([[1, 0]] * 40)}, "contact", r"\(40, 1\) flags"),
    ("contact-not-flags", None, {}, {"contact": json.dumps([[3]] * 40)}, "contact", "0 or 1"),
]


@pytest.mark.parametrize("recording, ticks, masks, field, words", [c[1:] for c in METADATA_CASES],
                         ids=[c[0] for c in METADATA_CASES])
def test_a_bad_metadata_field_is_refused_naming_the_file_and_the_field(tmp_path, recording, ticks, masks, field,
                                                                       words):
    record = "jaxpush.masks" if masks is not None else "jaxpush.ticks" if ticks is not None else "jaxpush.recording"
    message = refused(log(tmp_path, recording=recording, ticks=ticks, masks=masks), re.escape(f"metadata {record!r}"),
                      words)
    assert f"'{field}'" in message or f".{field} " in message, message


def test_a_built_in_shape_name_with_other_vertices_reads_the_logs_vertices_and_warns(tmp_path):
    square = [[0.0, 0.0], [0.03, 0.0], [0.03, 0.03], [0.0, 0.03]]
    path = log(tmp_path, recording={"shape_vertices": json.dumps(square)})
    with pytest.warns(UserWarning, match=r"shape_vertices of 'rect1' \(4 vertices\) differ from the built-in shape "
                                         r"'rect1'") as caught:
        run = M.read(path)
    assert str(path) in str(caught[0].message)
    np.testing.assert_array_equal(np.asarray(run.shape.vertices), square)
    assert run.shape.name == "rect1"
    # the built-in's own vertices: the built-in, without a word
    same = log(tmp_path, recording={"shape_vertices": json.dumps(np.asarray(jaxpush.shapes.get("rect1").vertices)
                                                                 .tolist())}, name="same.mcap")
    assert M.read(same).shape is jaxpush.shapes.get("rect1")


# -- the tick span -------------------------------------------------------------------------

def test_ticks_after_every_finger_sample_are_refused(tmp_path):
    """Fingers end at 0.396 s, tag frames run on to 1 s, the saved ticks from 0.5 s: every tick
    would hold the last finger sample (one constant position)."""
    tags = ("jaxpush.PlanarPose", [(k * 33 * MS + 50 * MS, tag_message(k * 33 * MS)) for k in range(31)])
    path = log(tmp_path, {"/fingers": GOOD_FINGERS, "/tag": tags}, ticks={"t_start": "0.5", "t_end": "0.99"})
    refused(path, "metadata 'jaxpush.ticks'", "t_end = 0.99 s lies outside the samples' common span")


def test_a_tick_span_narrower_than_the_samples_is_read_counted_and_warned(tmp_path):
    path = log(tmp_path, ticks={"t_start": "0.3"})
    with pytest.warns(UserWarning, match=r"ticks span 0.3 to 0.39 s, less than the samples' common span") as caught:
        run = M.read(path)
    assert str(path) in str(caught[0].message)
    assert len(run) == 10
    # 74 finger samples (positions and forces counted apart) stamped before 0.29 s: 2 x 73, none after 0.4 s
    assert run.settings["samples_outside_ticks"] == 2 * 73


# -- the writer ----------------------------------------------------------------------------

def test_the_writer_refuses_a_self_intersecting_shape(tmp_path):
    run = jaxpush.sim.random_pushes("rect1", "plywood", seed=0, num_pushes=1)
    with pytest.raises(ValueError, match=r"write: shape 'bow' is not a simple polygon \(edges 0 and 2 cross\)"):
        M.write(tmp_path / "bow.mcap", dataclasses.replace(run, shape=jaxpush.shapes.polygon(BOW, "bow")))
    assert not (tmp_path / "bow.mcap").exists()


def test_the_writer_refuses_a_non_finite_epoch(tmp_path):
    streams = M.read(log(tmp_path)).streams
    with pytest.raises(ValueError, match=r"write: streams.epoch must be finite .* got nan"):
        M.write(tmp_path / "nan.mcap", dataclasses.replace(streams, epoch=float("nan")))
    assert not (tmp_path / "nan.mcap").exists()


def test_crossing_edges_finds_crossings_and_touches_and_passes_every_built_in_shape():
    assert jaxpush.shapes.crossing_edges(BOW) == (0, 2)
    assert jaxpush.shapes.crossing_edges([[0, 0], [1, 0], [1, 1], [0.5, 0], [0, 1]]) == (0, 2)  # a vertex on an edge
    assert all(jaxpush.shapes.crossing_edges(np.asarray(jaxpush.shapes.get(n).vertices)) is None
               for n in jaxpush.shapes.names())
