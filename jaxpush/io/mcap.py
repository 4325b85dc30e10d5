"""MCAP logs (``docs/log-format.md``): :func:`write` a run or its sensor streams, with
estimates, and :func:`read` one back as a :class:`jaxpush.Run`.

A log holds the sensor streams (``/fingers``, ``/tag``, ``/truth``, in the data schemas of
:mod:`jaxpush.io.schemas`), how they were assembled into ticks (metadata ``jaxpush.ticks``)
and any masks applied to the ticks (``jaxpush.masks``), so that :func:`read` gives back the
same run: the ticks are assembled again by :func:`jaxpush.streams.assemble`. Estimates
(``/estimate/<name>``), Foxglove display topics (``/foxglove/...``) and, optionally, camera
frames (:class:`jaxpush.CameraFrames`: ``/camera/image``,
``/camera/calibration``) ride along. MCAP
``log_time`` is when a message arrived (a tag frame's arrival), its ``timestamp`` when it was
captured. Times are integer nanoseconds on the recording clock, so times round-trip to 1 ns.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import warnings
from pathlib import Path

import numpy as np
from mcap.records import Channel, Header, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader
from mcap.writer import CompressionType, Writer

from jaxpush import shapes as _shapes
from jaxpush._json import jsonable
from jaxpush.io import display as D
from jaxpush.io import schemas as S
from jaxpush.io import topics
from jaxpush.camera_frames import CameraFrames
from jaxpush.io.camera_messages import add_camera_messages
from jaxpush.io.health import Fault, HealthSettings, SensorFault, SensorFaultWarning, check_streams
from jaxpush.measurements import Measurements
from jaxpush.run import Run
from jaxpush.streams import FingerSamples, PoseSamples, Streams, TagSamples, TickSettings, assemble

__all__ = ["CameraFrames", "Estimates", "IncompleteLogWarning", "Records", "write", "read", "read_records",
           "add_estimates", "FINGERS", "TAG", "TRUTH"]

FINGERS, TAG, TRUTH = topics.FINGERS, topics.TAG, topics.TRUTH
_INT64_NS_S = 2**63 / 1e9  # s: the times int64 nanoseconds hold
DISPLAY_HZ = 20.0  # rate of the Foxglove scene, frames and poses
ON_FAULT = ("raise", "mask")
_DATA_SCHEMAS = {FINGERS: ("jaxpush.FingerSample",), TAG: ("jaxpush.PlanarPose", "foxglove.PoseInFrame"),
                 TRUTH: ("jaxpush.PlanarPose", "foxglove.PoseInFrame")}


@dataclasses.dataclass(frozen=True)
class Estimates:
    """An estimator's output on a run's ticks: ``poses`` (T, 3), optional ``covariances``
    (T, 3, 3) and ``fresh`` (T,) bool, written to ``/estimate/<name>``."""

    poses: np.ndarray
    covariances: np.ndarray | None = None
    fresh: np.ndarray | None = None
    name: str = "window"


def _ns(seconds, epoch_ns: int) -> np.ndarray:
    return epoch_ns + np.round(np.asarray(seconds, np.float64) * 1e9).astype(np.int64)


def _seconds(ns, epoch_ns: int) -> np.ndarray:
    return (np.asarray(ns, np.int64) - epoch_ns) / 1e9


def _tick_streams(run: Run) -> Streams:
    """Tick-level streams of a run that has none: every tick a finger sample (position and
    force) and, where a tag pose arrived, a frame captured and delivered on that tick."""
    m, T = run.measurements, len(run)
    F = m.num_fingers
    t = np.repeat(run.t, F)
    valid = np.asarray(m.vision_valid)
    fingers = FingerSamples(t, np.tile(np.arange(F), T), np.asarray(m.finger_pos).reshape(-1, 2),
                            np.asarray(m.finger_force).reshape(-1, 2))
    tags = TagSamples(run.t[valid], run.t[valid], np.asarray(m.vision_pose)[valid])
    truth = None if run.truth is None else PoseSamples(run.t, run.truth)
    return Streams(fingers, tags, truth, F, run.shape, run.finger_radius, 0.0, dict(run.settings), run.name)


def _plan(run_or_streams):
    """``(streams, tick settings, t_start, t_end, run)`` for writing: a run's own assembly, or
    the default one of bare streams."""
    if isinstance(run_or_streams, Streams):
        streams = run_or_streams
        t_start, t_end = streams.span()
        return streams, TickSettings(), t_start, t_end, None
    if not isinstance(run_or_streams, Run):
        raise TypeError(f"write: expected a jaxpush.Run or jaxpush.streams.Streams; got {type(run_or_streams).__name__}")
    run = run_or_streams
    ticks = run.settings.get("ticks") if run.streams is not None else None
    if ticks is None:
        rate = 1.0 / float(run.t[1] - run.t[0]) if len(run) > 1 else 100.0
        return _tick_streams(run), TickSettings(rate_hz=rate), float(run.t[0]), float(run.t[-1]), run
    settings = TickSettings(ticks["rate_hz"], ticks["tags"], ticks["max_tag_delay_s"], ticks["contact_threshold"])
    return run.streams, settings, float(ticks["t0"]), float(ticks["t0"] + run.t[-1]), run


def _masks(run: Run | None, assembled: Run) -> dict:
    """What was applied to ``run``'s ticks after assembly: forces zeroed, explicit contact flags."""
    if run is None:
        return {"force_zeroed": [], "contact": None}
    a, m = assembled.measurements, run.measurements
    for name in ("vision_pose", "vision_valid", "finger_pos"):
        if not np.array_equal(np.asarray(getattr(a, name)), np.asarray(getattr(m, name)), equal_nan=True):
            raise ValueError(f"write: the run's {name} differs from what its streams assemble to (a run edited "
                             f"after assembly cannot be written with its streams)")
    force, again = np.asarray(m.finger_force), np.asarray(a.finger_force)
    zeroed = np.all(force == 0.0, axis=-1) & ~np.all(again == 0.0, axis=-1)
    if not np.array_equal(np.where(zeroed[..., None], 0.0, again), force, equal_nan=True):
        raise ValueError("write: the run's finger_force differs from what its streams assemble to, beyond zeroed "
                         "(masked) samples")
    same_contact = (m.contact is None) == (a.contact is None) and (
        m.contact is None or np.array_equal(np.asarray(m.contact), np.asarray(a.contact)))
    return {"force_zeroed": np.argwhere(zeroed).tolist(),
            "contact": None if same_contact else np.asarray(m.contact).astype(int).tolist()}


class _Log:
    """Messages gathered for writing, sorted by log time at the end."""

    def __init__(self):
        self.messages, self.topics = [], {}

    def add(self, topic, schema, log_ns, message):
        self.topics.setdefault(topic, schema)
        self.messages.append((int(log_ns), topic, S.encode(message)))

    def write(self, writer: Writer):
        """Register the schemas and channels with ``writer`` and add the messages by log time."""
        channels = {}
        for topic, schema in self.topics.items():
            schema_id = writer.register_schema(name=schema, encoding="jsonschema", data=S.schema_bytes(schema))
            channels[topic] = writer.register_channel(topic=topic, message_encoding="json", schema_id=schema_id)
        for sequence, (log_ns, topic, data) in enumerate(sorted(self.messages, key=lambda m: m[0])):
            writer.add_message(channels[topic], log_time=log_ns, data=data, publish_time=log_ns, sequence=sequence)


def _data_messages(log: _Log, streams: Streams, epoch_ns: int):
    f = streams.fingers
    for t_ns, i, p, force, has_p, has_f in zip(_ns(f.t, epoch_ns), f.finger, f.position, f.force, f.has_position,
                                               f.has_force):
        log.add(FINGERS, "jaxpush.FingerSample", t_ns, {"timestamp": S.time(t_ns), "finger": int(i),
                                                        "position": S.xy(p) if has_p else None,
                                                        "force": S.xy(force) if has_f else None})
    tags = streams.tags
    log.topics.setdefault(TAG, "jaxpush.PlanarPose")  # the channel even without a frame: a log of a push unseen
    for capture, arrival, pose in zip(_ns(tags.t_capture, epoch_ns), _ns(tags.t_arrival, epoch_ns), tags.pose):
        log.add(TAG, "jaxpush.PlanarPose", arrival, S.planar_pose(capture, pose))
        if np.all(np.isfinite(pose)):
            log.add(topics.foxglove("tag"), "foxglove.PoseInFrame", arrival, D.pose_in_frame(capture, pose))
    if streams.truth is not None:
        for t_ns, pose in zip(_ns(streams.truth.t, epoch_ns), streams.truth.pose):
            log.add(TRUTH, "jaxpush.PlanarPose", t_ns, S.planar_pose(t_ns, pose))


def _display_ticks(run: Run, epoch_ns: int, t0: float):
    """``(tick index, log ns)`` of the ticks drawn at ``DISPLAY_HZ``."""
    stride = max(1, int(round(1.0 / (DISPLAY_HZ * float(run.t[1] - run.t[0]))))) if len(run) > 1 else 1
    ticks = np.arange(0, len(run), stride)
    return zip(ticks, _ns(t0 + run.t[ticks], epoch_ns))


def _object_display(log: _Log, run: Run, name: str, k: int, t_ns: int, pose, covariance, colour):
    """The object's contour at ``pose`` (and the 2σ ellipse of ``covariance``), its frame and its pose."""
    entity = D.object_entity(run.shape, t_ns, pose, covariance, colour, f"object_{name}")
    if entity is None:
        return
    log.add(topics.foxglove(f"scene/{name}"), "foxglove.SceneUpdate", t_ns, D.scene_update([entity]))
    log.add(topics.foxglove(f"tf/{name}"), "foxglove.FrameTransforms", t_ns, D.frame_transforms(t_ns, pose, f"object_{name}"))
    log.add(topics.foxglove(name), "foxglove.PoseInFrame", t_ns, D.pose_in_frame(t_ns, pose))


def _sensor_display(log: _Log, run: Run, epoch_ns: int, t0: float):
    """Foxglove display of the fingers, their forces and the true object at ``DISPLAY_HZ``."""
    m = run.measurements
    pos, force = np.asarray(m.finger_pos), np.asarray(m.finger_force)
    for k, t_ns in _display_ticks(run, epoch_ns, t0):
        log.add(topics.foxglove("scene/fingers"), "foxglove.SceneUpdate", t_ns,
                D.scene_update([D.fingers_entity(t_ns, pos[k], force[k], run.finger_radius)]))
        if run.truth is not None:
            _object_display(log, run, "truth", k, t_ns, run.truth[k], None, D.GREEN)


def _estimate_display(log: _Log, run: Run, epoch_ns: int, t0: float, e: Estimates):
    """Foxglove display of one estimate (contour, covariance ellipse, frame, pose) at ``DISPLAY_HZ``."""
    for k, t_ns in _display_ticks(run, epoch_ns, t0):
        _object_display(log, run, e.name, k, t_ns, np.asarray(e.poses)[k],
                        None if e.covariances is None else np.asarray(e.covariances)[k], D.BLUE)


def _estimate_messages(log: _Log, run: Run, epoch_ns: int, t0: float, e: Estimates):
    T = len(run)
    poses = np.asarray(e.poses, np.float64)
    if poses.shape != (T, 3):
        raise ValueError(f"write: estimates {e.name!r}: poses must have shape ({T}, 3); got {poses.shape}")
    cov = None if e.covariances is None else np.asarray(e.covariances, np.float64)
    if cov is not None and cov.shape != (T, 3, 3):
        raise ValueError(f"write: estimates {e.name!r}: covariances must have shape ({T}, 3, 3); got {cov.shape}")
    fresh = np.ones(T, bool) if e.fresh is None else np.asarray(e.fresh, bool)
    for k, t_ns in enumerate(_ns(t0 + run.t, epoch_ns)):
        log.add(topics.estimate(e.name), "jaxpush.PlanarEstimate", t_ns,
                S.planar_estimate(t_ns, poses[k], None if cov is None else cov[k], fresh[k]))


def _check_writable(streams: Streams) -> None:
    """``ValueError`` for what a log cannot hold, or :func:`read` would refuse: an epoch that
    is not finite or beyond int64 ns, a shape that is not a simple polygon."""
    if not (math.isfinite(streams.epoch) and abs(streams.epoch) < _INT64_NS_S):
        raise ValueError(f"write: streams.epoch must be finite and within ±{_INT64_NS_S:.3g} s (int64 ns); got "
                         f"{streams.epoch!r}")
    crossing = _shapes.crossing_edges(np.asarray(streams.shape.vertices))
    if crossing is not None:
        raise ValueError(f"write: shape {streams.shape.name!r} is not a simple polygon (edges {crossing[0]} and "
                         f"{crossing[1]} cross)")


def write(path, run_or_streams, estimates: Estimates | list[Estimates] | None = None, *,
          camera_frames: CameraFrames | list[CameraFrames] | None = None) -> Path:
    """Write a log to ``path`` (``.mcap``): the sensor streams of ``run_or_streams`` (a
    :class:`jaxpush.Run`, its ``run.streams`` when it has them, else tick-level streams; or
    bare :class:`jaxpush.streams.Streams`), the assembly settings and masks that give the
    run back, ``estimates`` on the run's ticks, the Foxglove display topics and, given
    ``camera_frames``, each camera's frames and calibration for Foxglove's image panel
    (:mod:`jaxpush.io.camera_messages`; needs OpenCV). Returns the path. Raises ``ValueError``
    for estimates of the wrong shape or bad frames, a shape that is not a simple polygon or
    an epoch that is not finite, ``OSError`` when the file cannot be written."""
    streams, settings, t_start, t_end, run = _plan(run_or_streams)
    _check_writable(streams)
    estimates = [] if estimates is None else [estimates] if isinstance(estimates, Estimates) else list(estimates)
    assembled = assemble(streams, settings, t_start=t_start, t_end=t_end)
    if run is not None and len(assembled) != len(run):
        raise ValueError(f"write: the run has {len(run)} ticks but its streams assemble to {len(assembled)}")
    shown = run if run is not None else assembled
    epoch_ns = int(round(streams.epoch * 1e9))
    log = _Log()
    _data_messages(log, streams, epoch_ns)
    _sensor_display(log, shown, epoch_ns, t_start)
    for e in estimates:
        _estimate_messages(log, shown, epoch_ns, t_start, e)
        _estimate_display(log, shown, epoch_ns, t_start, e)
    cameras = [] if camera_frames is None else [camera_frames] if isinstance(camera_frames, CameraFrames) \
        else list(camera_frames)
    for frames in cameras:
        if not isinstance(frames, CameraFrames):
            raise TypeError(f"write: camera_frames must be CameraFrames; got {type(frames).__name__}")
        add_camera_messages(log.add, frames, epoch_ns)
    described = {k: v for k, v in (run.settings if run is not None else streams.settings).items() if k != "ticks"}
    recording = {"format_version": S.FORMAT_VERSION, "name": streams.name, "shape": streams.shape.name,
                 "shape_vertices": json.dumps(np.asarray(streams.shape.vertices).tolist()),
                 "finger_radius": repr(float(streams.finger_radius)), "num_fingers": str(streams.num_fingers),
                 "epoch_ns": str(epoch_ns), "settings": json.dumps(jsonable(described))}
    ticks = {"rate_hz": repr(float(settings.rate_hz)), "tags": settings.tags,
             "max_tag_delay_s": repr(float(settings.max_tag_delay_s)),
             "contact_threshold": json.dumps(settings.contact_threshold),
             "t_start": repr(float(t_start)), "t_end": repr(float(t_end))}
    masks = {key: json.dumps(value) for key, value in _masks(run, assembled).items()}
    path = Path(path)
    with open(path, "wb") as stream:
        writer = Writer(stream, compression=CompressionType.ZSTD, enable_data_crcs=True)
        writer.start(profile="", library="jaxpush")
        # the metadata first: a copy cut short (a disk filled, a process killed) still says what it is
        writer.add_metadata("jaxpush.recording", recording)
        writer.add_metadata("jaxpush.ticks", ticks)
        writer.add_metadata("jaxpush.masks", masks)
        log.write(writer)
        writer.finish()
    return path


def add_estimates(source, path, run: Run, estimates: Estimates | list[Estimates]) -> Path:
    """Copy the log at ``source`` to ``path``, every schema, channel, message and metadata
    record as it is, and add ``estimates`` on the ticks of ``run`` (the run :func:`read`
    gave for ``source``) with their Foxglove display. Returns the path."""
    estimates = [estimates] if isinstance(estimates, Estimates) else list(estimates)
    ticks = run.settings["ticks"]
    epoch_ns, t0 = int(round(float(ticks["epoch"]) * 1e9)), float(ticks["t0"])
    log = _Log()
    for e in estimates:
        _estimate_messages(log, run, epoch_ns, t0, e)
        _estimate_display(log, run, epoch_ns, t0, e)
    path = Path(path)
    if Path(source).resolve() == path.resolve():
        raise ValueError(f"add_estimates: the output {path} is the input; write to another file")
    records = read_records(source)
    with open(path, "wb") as stream:
        writer = Writer(stream, compression=CompressionType.ZSTD, enable_data_crcs=True)
        writer.start(profile=records.profile, library="jaxpush")
        schemas, channels = {}, {}
        for schema, channel, message in records.messages:
            if channel.id not in channels:
                if schema is not None and schema.id not in schemas:
                    schemas[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
                channels[channel.id] = writer.register_channel(channel.topic, channel.message_encoding,
                                                               schemas.get(schema.id, 0) if schema else 0,
                                                               dict(channel.metadata))
            writer.add_message(channels[channel.id], message.log_time, message.data, message.publish_time,
                               message.sequence)
        log.write(writer)
        for name, metadata in records.metadata.items():
            writer.add_metadata(name, metadata)
        writer.finish()
    return path


# -- reading -------------------------------------------------------------------------------

class IncompleteLogWarning(UserWarning):
    """A log that ends early (its writer stopped before finishing it): read up to its last complete record."""


@dataclasses.dataclass(frozen=True)
class Records:
    """An MCAP file's content: its header's ``profile``, ``metadata`` ({name: dict}),
    ``messages`` ([(schema or None, channel, message)] in file order), ``topics`` (every
    channel's topic and schema name, those without a message too), ``channels`` (every
    channel record by id) and ``complete``: False
    for a file that ends early (a writer killed before it finished: no summary, maybe a
    record cut short), which is then read record by record up to the last whole one."""

    profile: str
    metadata: dict
    messages: list
    complete: bool
    topics: dict = dataclasses.field(default_factory=dict)  # every channel's topic -> its schema name
    channels: dict = dataclasses.field(default_factory=dict)  # every channel record by its id


_MAGIC = b"\x89MCAP0\r\n"  # an MCAP file's first and last 8 bytes


class _Corrupt(ValueError):
    """A file damaged after it was written, or not written as MCAP or jaxpush allow (the message names the file)."""


class _Scan:
    """The records of one MCAP file as they are read, checked as they come: an id's schema or
    channel defined once (the summary's copies equal), each metadata name once, each message
    on a channel defined before it."""

    def __init__(self, path):
        self.path, self.profile = path, ""
        self.schemas, self.channels, self.metadata, self.messages = {}, {}, {}, []

    def corrupt(self, what) -> _Corrupt:
        return _Corrupt(f"{self.path}: corrupt MCAP file: {what}")

    def add(self, record):
        if isinstance(record, Header):
            self.profile = record.profile
        elif isinstance(record, (Schema, Channel)):
            self._define(self.schemas if isinstance(record, Schema) else self.channels, record)
        elif isinstance(record, Metadata):
            if record.name in self.metadata:
                raise _Corrupt(f"{self.path}: two metadata records named {record.name!r} (which one holds?); a "
                               f"jaxpush log has one of each")
            self.metadata[record.name] = dict(record.metadata)
        elif isinstance(record, Message):
            channel = self.channels.get(record.channel_id)
            if channel is None:
                raise self.corrupt(f"a message at log time {record.log_time} ns on channel id {record.channel_id}, "
                                   f"which no channel record defines")
            self.messages.append((self.schemas.get(channel.schema_id), channel, record))

    def _define(self, known: dict, record):
        kind = type(record).__name__.lower()
        if known.setdefault(record.id, record) != record:
            label = (lambda r: repr(r.topic)) if isinstance(record, Channel) else (lambda r: repr(r.name))
            raise self.corrupt(f"{kind} id {record.id} defined twice, differently ({label(known[record.id])} and "
                               f"{label(record)})")

    def records(self, complete: bool) -> Records:
        topics = {c.topic: (self.schemas[c.schema_id].name if c.schema_id in self.schemas else "")
                  for c in self.channels.values()}
        return Records(self.profile, self.metadata, self.messages, complete, topics, dict(self.channels))


def _finished(path) -> bool:
    """Whether the file ends with the MCAP magic: its writer finished it (a file cut short does not)."""
    with open(path, "rb") as stream:
        stream.seek(0, 2)
        if stream.tell() < 2 * len(_MAGIC):
            return False
        stream.seek(-len(_MAGIC), 2)
        return stream.read() == _MAGIC


def read_records(path) -> Records:
    """The :class:`Records` of the MCAP file at ``path``, read record by record from the start
    with the CRCs checked (each chunk's, and the data section's where the writer stored them).
    A file that its writer did not finish (no closing magic) keeps every record written whole
    before it stopped (MCAP writes messages in chunks, each complete once closed). Raises
    ``ValueError`` naming the file for a corrupt file: a CRC that does not match, a record
    that cannot be decoded in a finished file, an id defined twice differently, a metadata
    name twice, a message on an undefined channel. Raises the reader's error when a file
    cut short gives not even one message (not an MCAP file)."""
    scan = _Scan(path)
    with open(path, "rb") as stream:
        try:
            for record in StreamReader(stream, validate_crcs=True).records:
                scan.add(record)
            return scan.records(True)
        except _Corrupt:
            raise
        except CRCValidationError as error:
            raise scan.corrupt(f"{error} (its bytes changed after they were written)") from None
        except Exception as error:  # a record cut short (the end of what a killed writer left) or damaged
            if _finished(path):
                raise scan.corrupt(f"a damaged record ({type(error).__name__}: {error})") from None
            if not scan.messages:
                raise
    return scan.records(False)


class _Reader:
    """Decodes the data channels of one file, collecting faults with the file and channel named."""

    def __init__(self, path: Path):
        self.path = path
        self.faults: list[Fault] = []
        self.complete = True  # False once load() found the file ending early

    def error(self, what) -> ValueError:
        return ValueError(f"{self.path}: {what}")

    def load(self):
        """``(metadata {name: dict}, {topic: (schema name, [(log_ns, message dict)])}, other topics)``;
        ``self.complete`` False for a file that ends early (read up to its last whole record)."""
        try:
            records = read_records(self.path)
        except (FileNotFoundError, IsADirectoryError, PermissionError, _Corrupt):
            raise
        except Exception as error:  # McapError, EndOfFile, struct and decompression errors of a damaged file
            raise self.error(f"not a readable MCAP file: truncated or corrupt ({type(error).__name__}: {error})") \
                from None
        self.complete, metadata = records.complete, records.metadata
        self._one_channel_per_topic(records.channels)
        data, other = {}, {}
        for schema, channel, message in records.messages:
            name = schema.name if schema is not None else ""
            if channel.topic not in _DATA_SCHEMAS:
                other[channel.topic] = other.get(channel.topic, 0) + 1
                continue
            if name not in _DATA_SCHEMAS[channel.topic]:
                raise self.error(f"channel {channel.topic!r} has schema {name!r}; expected one of "
                                 f"{', '.join(_DATA_SCHEMAS[channel.topic])}")
            if channel.message_encoding != "json":
                raise self.error(f"channel {channel.topic!r} uses message encoding "
                                 f"{channel.message_encoding!r}; this reader decodes 'json'")
            try:
                decoded = json.loads(message.data)
            except ValueError as error:
                raise self.error(f"channel {channel.topic!r}: message {message.sequence} at log time "
                                 f"{message.log_time} ns is not valid JSON ({error})") from None
            data.setdefault(channel.topic, (name, []))[1].append((message.log_time, message.sequence, decoded))
        if TAG not in data and records.topics.get(TAG) in _DATA_SCHEMAS[TAG]:
            data[TAG] = (records.topics[TAG], [])  # the channel without a message: no tag frame was seen
        for topic in (FINGERS, TAG):
            if topic not in data and topic == FINGERS and topic in records.topics:
                raise self.error(f"channel {topic!r} holds no messages (not one finger sample)")
            if topic not in data:
                raise self.error(f"missing channel {topic!r} (a jaxpush log needs {FINGERS!r} and {TAG!r}; found "
                                 f"{', '.join(sorted(set(data) | set(other))) or 'no channels'})")
        for _, messages in data.values():  # in arrival order; the file's own order breaks ties
            messages.sort(key=lambda m: (m[0], m[1]))
        return metadata, data, other

    def _one_channel_per_topic(self, channels: dict):
        """``ValueError`` when a data topic has more than one channel (their samples would mix)."""
        for topic in _DATA_SCHEMAS:
            ids = sorted(c.id for c in channels.values() if c.topic == topic)
            if len(ids) > 1:
                raise self.error(f"channel {topic!r} is defined {len(ids)} times (channel ids "
                                 f"{', '.join(map(str, ids))}); a jaxpush log has one channel per data topic")

    def field(self, topic, message, getter):
        try:
            return getter(message)
        except (KeyError, TypeError, ValueError) as error:
            raise self.error(f"channel {topic!r}: malformed message at log time {message[0]} ns: {error!r}") from None


def _planar_pose(schema, m) -> tuple[int, tuple[float, float, float]]:
    """``(timestamp ns, (x m, y m, θ rad))`` of a ``jaxpush.PlanarPose`` or ``foxglove.PoseInFrame``
    message; ``ValueError`` for a ``frame_id`` other than ``world`` (a missing one is taken as
    ``world``) and for a quaternion that is not a rotation about z (:func:`schemas.yaw`)."""
    frame = m.get("frame_id", S.WORLD)
    if frame != S.WORLD:
        raise ValueError(f"frame_id {frame!r}: poses must be in the {S.WORLD!r} frame (the table)")
    if schema == "foxglove.PoseInFrame":
        p = m["pose"]
        return S.ns(m["timestamp"]), (S.float_or_nan(p["position"]["x"]), S.float_or_nan(p["position"]["y"]),
                                      S.yaw(p["orientation"]))
    return S.ns(m["timestamp"]), tuple(S.float_or_nan(m[k]) for k in ("x", "y", "theta"))


def _finger_index(value) -> int:
    """A message's ``finger``: an integer (a JSON number with no fraction; not a bool or a string)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or (isinstance(value, float)
                                                                          and not value.is_integer()):
        raise ValueError(f"field 'finger' must be an integer index; got {value!r}")
    return int(value)


def _ordered(reader: _Reader, stream: str, t_ns: np.ndarray, on_fault: str) -> np.ndarray:
    """Which samples to keep (bool (M,)) of a stream that must be strictly increasing in
    time: duplicated and out-of-order samples are a fault (raised, or dropped and recorded)."""
    keep = np.ones(len(t_ns), bool)
    newest = -np.inf
    duplicated, backwards = [], []
    for i, t in enumerate(t_ns):
        if t == newest:
            duplicated.append(i)
            keep[i] = False
        elif t < newest:
            backwards.append(i)
            keep[i] = False
        else:
            newest = t
    for kind, rows in (("duplicated timestamps", duplicated), ("out-of-order timestamps", backwards)):
        if rows:
            reader.faults.append(Fault(stream, kind, f"{len(rows)} sample(s), first at row {rows[0]} "
                                                     f"({int(t_ns[rows[0]])} ns)", "samples", tuple(rows)))
    if reader.faults and on_fault == "raise":
        raise SensorFault(reader.path, reader.faults)
    return keep


def _finite(reader: _Reader, stream: str, values: np.ndarray, on_fault: str) -> np.ndarray:
    """Which samples to keep (bool (M,)): those with non-finite values are a fault (raised,
    or dropped and recorded; the estimators then hold the sample before)."""
    bad = np.flatnonzero(~np.all(np.isfinite(values), axis=-1))
    if bad.size:
        reader.faults.append(Fault(stream, "non-finite", f"{bad.size} sample(s) with NaN or inf (first at row "
                                                         f"{int(bad[0])})", "samples", tuple(int(i) for i in bad)))
        if on_fault == "raise":
            raise SensorFault(reader.path, reader.faults)
    keep = np.ones(len(values), bool)
    keep[bad] = False
    return keep


_FORCE_KINDS = ("frozen", "quantised", "implausible jumps", "saturated", "gap")


def _force_checks(reader, fingers, t_ns, position, force, keep_p, keep_f, num_fingers, epoch_ns, on_fault,
                  health):
    """The MIT reader's checks of each finger's force stream (:func:`jaxpush.io.check_streams`:
    frozen, quantised, jumping or saturated force, gaps; the pusher's positions tell when it
    moves). Returns the fingers whose whole force stream is spoilt and, per finger, the gaps
    ``(t_from, t_to)`` (s from the epoch); with ``on_fault="raise"`` a fault raises."""
    off, gaps = set(), {}
    for i in range(num_fingers):
        p = np.flatnonzero((fingers == i) & keep_p)
        f = np.flatnonzero((fingers == i) & keep_f)
        if len(f) < 3:
            continue
        as_rows = lambda idx, values: np.column_stack([_seconds(t_ns[idx], epoch_ns), values[idx],  # noqa: E731
                                                       np.zeros(len(idx))])
        streams = {"ft_wrench": as_rows(f, force)}
        if len(p) >= 2:
            streams["tip_pose"] = as_rows(p, position)
        found = [x for x in check_streams(streams, health) if x.stream == "ft_wrench" and x.kind in _FORCE_KINDS]
        for x in found:
            reader.faults.append(dataclasses.replace(x, stream=f"{FINGERS} finger {i} force"))
            if x.scope == "stream":
                off.add(i)
            else:
                gaps.setdefault(i, []).extend(x.intervals)
    if reader.faults and on_fault == "raise":
        raise SensorFault(reader.path, reader.faults)
    return off, gaps


def _ticks_without_force(run: Run, touch_off, gaps) -> np.ndarray:
    """(T, F) bool: the ticks where a finger's force is masked (its stream spoilt, or inside a gap)."""
    T, F = len(run), run.measurements.num_fingers
    off = np.zeros((T, F), bool)
    t = run.settings["ticks"]["t0"] + run.t
    for i in touch_off:
        off[:, i] = True
    for i, spans in gaps.items():
        for a, b in spans:
            off[(t > a) & (t < b), i] = True
    return off


# -- the stages of read ---------------------------------------------------------------------
# read chains them: parse (_Reader.load) -> the recording's description -> per stream:
# decode, check (_ordered, _finite, _force_checks) and keep the usable samples -> Streams ->
# assemble (jaxpush.streams, as the log's metadata says) -> masks on the ticks.


_RECORDING, _TICKS, _MASKS = "jaxpush.recording", "jaxpush.ticks", "jaxpush.masks"  # the metadata records
_REQUIRED = object()


def _meta(reader: _Reader, name: str, record: dict, key: str, parse, default=_REQUIRED):
    """``parse(record[key])``, the field ``key`` of the metadata record ``name``, or
    ``default`` where the field is missing; ``ValueError`` naming the file, the record and
    the field when it is missing without a default or ``parse`` refuses it."""
    if key not in record:
        if default is _REQUIRED:
            raise reader.error(f"metadata {name!r} lacks the field {key!r}")
        return default
    try:
        return parse(record[key])
    except (ValueError, TypeError, KeyError, IndexError) as error:
        text = record[key] if len(record[key]) <= 80 else record[key][:80] + "..."
        raise reader.error(f"metadata {name!r}: field {key!r} = {text!r}: {error}") from None


def _integer(text: str) -> int:
    """A decimal integer within int64 (a count, or ns)."""
    if not re.fullmatch(r"\s*[+-]?\d+\s*", text):
        raise ValueError("not an integer")
    value = int(text)
    if not -2**63 <= value < 2**63:
        raise ValueError("beyond int64")
    return value


def _number(text: str) -> float:
    """A finite float64."""
    try:
        value = float(text)
    except ValueError:
        raise ValueError("not a number") from None
    if not math.isfinite(value):
        raise ValueError("not a finite number")
    return value


def _at_least(parse, low, rule: str):
    """``parse``, refusing (``ValueError(rule)``) a value below ``low``."""
    def parsed(text: str):
        value = parse(text)
        if value < low:
            raise ValueError(rule)
        return value
    return parsed


_count = _at_least(_integer, 1, "must be >= 1")  # a number of fingers
_length = _at_least(_number, 0.0, "a length must be >= 0 (m)")


def _number_or_null(text: str) -> float | None:
    """A JSON number or null."""
    value = json.loads(text)
    if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float))):
        raise ValueError("not a JSON number or null")
    return None if value is None else float(value)


def _json_object(text: str) -> dict:
    value = json.loads(text)
    if not isinstance(value, dict):
        raise ValueError("not a JSON object")
    return value


def _format_version(text: str) -> str:
    if text != S.FORMAT_VERSION:
        raise ValueError(f"this reader reads format version {S.FORMAT_VERSION!r} only")
    return text


def _simple_polygon(text: str, name: str) -> _shapes.Shape:
    """The shape of the JSON vertex list ``text`` ((V, 2), m), refused unless a simple polygon."""
    vertices = np.asarray(json.loads(text), np.float64)
    shape = _shapes.polygon(vertices, name)  # a ValueError for too few, non-finite or collinear vertices
    crossing = _shapes.crossing_edges(np.asarray(shape.vertices))
    if crossing is not None:
        raise ValueError(f"not a simple polygon (edges {crossing[0]} and {crossing[1]} cross)")
    return shape


def _recorded_shape(reader: _Reader, recording: dict) -> _shapes.Shape:
    """The shape the log recorded: its ``shape_vertices`` (a warning when the log names a
    built-in shape whose vertices differ: the log's are used), else the built-in shape of
    its name; ``ValueError`` naming the file and the field when neither gives one."""
    if "shape" not in recording:
        raise reader.error(f"no object shape in the metadata ({_RECORDING!r}); pass shape=")
    name = recording["shape"]
    stored = _meta(reader, _RECORDING, recording, "shape_vertices", lambda text: _simple_polygon(text, name), None)
    builtin = _shapes.get(name) if name in _shapes.names() else None
    if stored is None and builtin is None:
        raise reader.error(f"metadata {_RECORDING!r}: field 'shape' = {name!r} is not a built-in shape and the field "
                           f"'shape_vertices' is missing; pass shape=")
    if stored is None or (builtin is not None and _shapes.same_vertices(stored.vertices, builtin.vertices)):
        return builtin
    if builtin is not None:
        warnings.warn(f"{reader.path}: metadata {_RECORDING!r}: the log's shape_vertices of {name!r} "
                      f"({len(stored.vertices)} vertices) differ from the built-in shape {name!r} "
                      f"({len(builtin.vertices)} vertices); reading with the log's vertices", UserWarning, stacklevel=4)
    return stored


def _recording_description(reader: _Reader, recording: dict, shape, finger_radius):
    """``(shape, finger_radius m, epoch_ns)`` from the ``jaxpush.recording`` metadata, where
    the caller does not pass them; ``ValueError`` naming the file (and the field) when neither
    has them, for a ``format_version`` other than this reader's, and for a field that does
    not parse (see :func:`_recorded_shape`)."""
    _meta(reader, _RECORDING, recording, "format_version", _format_version, None)
    shape = _recorded_shape(reader, recording) if shape is None else shape
    shape = _shapes.get(shape) if isinstance(shape, str) else shape
    if finger_radius is None:
        if "finger_radius" not in recording:
            raise reader.error(f"no finger radius in the metadata ({_RECORDING!r}); pass finger_radius=")
        finger_radius = _meta(reader, _RECORDING, recording, "finger_radius", _length)
    return shape, finger_radius, _meta(reader, _RECORDING, recording, "epoch_ns", _integer, 0)


@dataclasses.dataclass(frozen=True)
class _FingerRows:
    """The ``/fingers`` messages in arrival order (M of them): ``finger`` (M,) int64,
    ``t_ns`` (M,) int64 timestamps, ``position`` and ``force`` (M, 2) (m, N; zeros where a
    message has none), ``has_position``/``has_force`` (M,) bool, and ``num_fingers``."""

    finger: np.ndarray
    t_ns: np.ndarray
    position: np.ndarray
    force: np.ndarray
    has_position: np.ndarray
    has_force: np.ndarray
    num_fingers: int


def _decode_fingers(reader: _Reader, messages, recording: dict) -> _FingerRows:
    """The ``/fingers`` messages (``[(log ns, sequence, message dict)]``) as arrays;
    ``ValueError`` naming the file and channel for a malformed message, no message, or a
    finger index below 0 or beyond the recording's ``num_fingers`` (default: the largest
    index + 1)."""
    rows = [reader.field(FINGERS, m, lambda m: (_finger_index(m[2]["finger"]), S.ns(m[2]["timestamp"]),
                                                 S.from_xy(m[2].get("position")), S.from_xy(m[2].get("force"))))
            for m in messages]
    fingers = np.array([r[0] for r in rows], np.int64)
    if len(rows) == 0:
        raise reader.error(f"channel {FINGERS!r} holds no messages")
    if fingers.min() < 0:
        raise reader.error(f"channel {FINGERS!r}: negative finger index {int(fingers.min())}")
    num_fingers = _meta(reader, _RECORDING, recording, "num_fingers", _count, None)
    if num_fingers is None:
        num_fingers = _fingers_without_a_count(reader, fingers)
    if fingers.max() >= num_fingers:
        raise reader.error(f"channel {FINGERS!r}: finger index {int(fingers.max())} out of range for "
                           f"{num_fingers} finger(s)")
    t_ns = np.array([r[1] for r in rows], np.int64)
    has_p = np.array([r[2] is not None for r in rows])
    has_f = np.array([r[3] is not None for r in rows])
    position = np.array([r[2] if r[2] is not None else (0.0, 0.0) for r in rows], np.float64).reshape(-1, 2)
    force = np.array([r[3] if r[3] is not None else (0.0, 0.0) for r in rows], np.float64).reshape(-1, 2)
    return _FingerRows(fingers, t_ns, position, force, has_p, has_f, num_fingers)


def _fingers_without_a_count(reader: _Reader, fingers: np.ndarray) -> int:
    """The number of fingers of a log without ``num_fingers``: the largest index + 1, each
    index below it seen; ``ValueError`` naming the file and the field otherwise."""
    unseen = np.setdiff1d(np.arange(int(fingers.max()) + 1), fingers)
    if unseen.size:
        raise reader.error(f"channel {FINGERS!r}: finger index {int(fingers.max())} but no sample of finger(s) "
                           f"{', '.join(map(str, unseen[:5].tolist()))}{' ...' if unseen.size > 5 else ''}, and "
                           f"metadata {_RECORDING!r} has no field 'num_fingers' to say how many there are")
    return int(fingers.max()) + 1


def _usable_finger_rows(reader: _Reader, rows: _FingerRows, on_fault: str):
    """``(keep_position, keep_force)``, (M,) bool: the rows whose position (force) a tick may
    use. Each finger's position and force are a stream of their own: a sample is dropped
    when its timestamp repeats or goes back (checked first, for every stream) or its value
    is not finite; each is a fault in ``reader.faults`` and, with ``on_fault="raise"``,
    raises :class:`SensorFault`."""
    keep_p, keep_f = rows.has_position.copy(), rows.has_force.copy()
    fields = ((rows.has_position, rows.position, keep_p, "position"), (rows.has_force, rows.force, keep_f, "force"))
    for i in range(rows.num_fingers):
        for present, _, kept, label in fields:
            idx = np.flatnonzero((rows.finger == i) & present)
            kept[idx] = _ordered(reader, f"{FINGERS} finger {i} {label}", rows.t_ns[idx], on_fault)
    for i in range(rows.num_fingers):
        for _, values, kept, label in fields:
            idx = np.flatnonzero((rows.finger == i) & kept)
            kept[idx] = _finite(reader, f"{FINGERS} finger {i} {label}", values[idx], on_fault)
    return keep_p, keep_f


def _finger_samples(rows: _FingerRows, keep_p, keep_f, epoch_ns: int) -> FingerSamples:
    """The rows with a usable position or force, times in s from the epoch."""
    used = keep_p | keep_f
    return FingerSamples(_seconds(rows.t_ns[used], epoch_ns), rows.finger[used], rows.position[used],
                         rows.force[used], keep_p[used], keep_f[used])


def _tag_samples(reader: _Reader, schema: str, messages, epoch_ns: int, on_fault: str) -> TagSamples:
    """The ``/tag`` frames (log time: arrival; the message's timestamp: capture), in order of
    capture, times in s from the epoch, poses (K, 3) (x m, y m, θ rad). Frames whose capture
    time repeats or goes back, or with non-finite poses, are faults (see :func:`_ordered`,
    :func:`_finite`) and dropped; a frame that arrived before its capture is a
    ``ValueError`` naming the file and the channel."""
    frames = [(m[0],) + reader.field(TAG, m, lambda m: _planar_pose(schema, m[2])) for m in messages]
    capture = np.array([f[1] for f in frames], np.int64)
    order = np.argsort(capture, kind="stable")
    keep = _ordered(reader, TAG, capture[order], on_fault)
    order = order[keep]
    order = order[_finite(reader, TAG, np.array([frames[j][2] for j in order], np.float64).reshape(-1, 3), on_fault)]
    arrival = np.array([f[0] for f in frames], np.int64)
    early = order[arrival[order] < capture[order]]
    if early.size:
        raise reader.error(f"channel {TAG!r}: frame captured at {int(capture[early[0]])} ns arrived earlier, at "
                           f"{int(arrival[early[0]])} ns")
    return TagSamples(_seconds(capture[order], epoch_ns), _seconds(arrival[order], epoch_ns),
                      np.array([frames[j][2] for j in order], np.float64).reshape(-1, 3))


def _truth_samples(reader: _Reader, data: dict, epoch_ns: int, on_fault: str) -> PoseSamples | None:
    """The ``/truth`` poses (times in s from the epoch, poses (M, 3): x m, y m, θ rad) or None
    without that channel; repeated, backward or non-finite samples are faults and dropped."""
    if TRUTH not in data:
        return None
    schema, messages = data[TRUTH]
    poses = [reader.field(TRUTH, m, lambda m: _planar_pose(schema, m[2])) for m in messages]
    t_truth = np.array([p[0] for p in poses], np.int64)
    pose = np.array([p[1] for p in poses], np.float64).reshape(-1, 3)
    keep = _ordered(reader, TRUTH, t_truth, on_fault)
    keep[keep] = _finite(reader, TRUTH, pose[keep], on_fault)
    return PoseSamples(_seconds(t_truth[keep], epoch_ns), pose[keep])


def _tick_plan(reader: _Reader, metadata: dict, ticks: TickSettings | None):
    """``(tick settings, t_start, t_end)`` (s from the epoch, None: the streams' span): the
    caller's ``ticks`` over the default span, else the log's ``jaxpush.ticks``, else
    ``TickSettings()``; ``ValueError`` naming the file and the field of ``jaxpush.ticks``
    that is missing, does not parse or is out of range."""
    if ticks is not None:
        return ticks, None, None
    saved = metadata.get(_TICKS)
    if saved is None:
        return TickSettings(), None, None
    rate, delay, t_start, t_end = (_meta(reader, _TICKS, saved, key, _number) for key in
                                   ("rate_hz", "max_tag_delay_s", "t_start", "t_end"))
    threshold = _meta(reader, _TICKS, saved, "contact_threshold", _number_or_null)
    try:
        settings = TickSettings(rate, _meta(reader, _TICKS, saved, "tags", str), delay, threshold)
    except ValueError as error:
        raise reader.error(f"metadata {_TICKS!r}: {error}") from None
    return settings, t_start, t_end


def _held_spans(rows: _FingerRows, truth: PoseSamples | None, epoch_ns: int) -> list:
    """``[(stream, times s)]``: the stamps of each finger's positions and forces (every
    sample the log holds, faulty or not) and of the truth; the default tick span is their
    common span (:meth:`Streams.span`)."""
    spans = [(f"{FINGERS} finger {i} {label}", _seconds(rows.t_ns[(rows.finger == i) & present], epoch_ns))
             for i in range(rows.num_fingers) for label, present in (("position", rows.has_position),
                                                                      ("force", rows.has_force))]
    return spans + ([] if truth is None or not len(truth.t) else [(TRUTH, truth.t)])


def _check_tick_span(reader, spans: list, ticks: TickSettings, t_start, t_end) -> int:
    """The number of samples stamped more than a tick outside the tick span ``t_start`` to
    ``t_end`` (s; None: the common span of ``spans``, see :func:`_held_spans`), which no
    tick holds. ``ValueError`` when the saved span reaches more than a tick past a stream's
    first or last sample (a damaged or hand-edited ``jaxpush.ticks``: ticks that would hold
    one stale value, or so many that memory runs out); a warning when it leaves out more than
    a tick of what every stream holds."""
    spans = [(name, t) for name, t in spans if len(t)]
    first, last = max(float(t[0]) for _, t in spans), min(float(t[-1]) for _, t in spans)
    slack = 1.0 / ticks.rate_hz + 1e-6
    for name, value, outside in (("t_start", t_start, t_start is not None and t_start < first - slack),
                                 ("t_end", t_end, t_end is not None and t_end > last + slack)):
        if outside:
            raise reader.error(f"metadata {_TICKS!r}: {name} = {value!r} s lies outside the samples' common span "
                               f"({first:.6g} to {last:.6g} s, where every finger stream and the truth have "
                               f"samples); the log's tick span is damaged")
    start, end = first if t_start is None else t_start, last if t_end is None else t_end
    outside = sum(int(np.sum((t < start - slack) | (t > end + slack))) for _, t in spans)
    if start > first + slack or end < last - slack:
        warnings.warn(f"{reader.path}: metadata {_TICKS!r}: the ticks span {start:.6g} to {end:.6g} s, less than "
                      f"the samples' common span ({first:.6g} to {last:.6g} s); {outside} sample(s) lie outside "
                      f"the ticks (run.settings['samples_outside_ticks'])", UserWarning, stacklevel=3)
    return outside


def _saved_masks(reader: _Reader, masks: dict, T: int, F: int):
    """``(force_zeroed [(tick, finger)] below tick T, contact (T, F) bool or None)`` of the
    ``jaxpush.masks`` record of a run of ``T`` ticks and ``F`` fingers (the masks of a file
    cut short cover more ticks than it holds); ``ValueError`` naming the file and the field
    for a mask that does not parse, a finger out of range or flags of another shape."""
    def zeroed(text):
        pairs = json.loads(text)
        if not (isinstance(pairs, list) and all(isinstance(p, list) and len(p) == 2 and all(
                isinstance(v, int) and not isinstance(v, bool) for v in p) for p in pairs)):
            raise ValueError("not a JSON list of [tick, finger] integer pairs")
        bad = [p for p in pairs if p[0] < 0 or not 0 <= p[1] < F]
        if bad:
            raise ValueError(f"[tick, finger] {bad[0]} out of range for ticks >= 0 and {F} finger(s)")
        return [(k, i) for k, i in pairs if k < T]

    def contact(text):
        flags = json.loads(text)
        if flags is None:
            return None
        flags = np.asarray(flags)
        if flags.ndim != 2 or flags.shape[1] != F or len(flags) < T or (reader.complete and len(flags) != T) or \
                not np.isin(flags, (0, 1)).all():
            raise ValueError(f"must be null or ({T}, {F}) flags, 0 or 1; got shape {flags.shape}")
        return flags[:T].astype(bool)

    return (_meta(reader, _MASKS, masks, "force_zeroed", zeroed, []),
            _meta(reader, _MASKS, masks, "contact", contact, None))


def _mask_ticks(run: Run, zeroed, contact, touch_off, gaps):
    """``(measurements, number of (tick, finger) forces masked)``: ``run``'s measurements (T
    ticks, F fingers) with the log's masks applied again (:func:`_saved_masks`: ``zeroed``
    ``[(tick, finger)]``, ``contact`` (T, F) flags or None) and the force faults found while
    reading: the force (N) zeroed and contact False at the ticks of
    :func:`_ticks_without_force`. Unchanged measurements where nothing is masked."""
    m = run.measurements
    ticks_off = _ticks_without_force(run, touch_off, gaps)
    if zeroed or contact is not None or ticks_off.any():
        force = np.asarray(m.finger_force).copy()
        for k, i in zeroed:
            force[k, i] = 0.0
        force[ticks_off] = 0.0
        flags = m.contact if contact is None else contact
        if flags is not None:
            flags = np.asarray(flags) & ~ticks_off
        m = Measurements(m.vision_pose, m.vision_valid, m.finger_pos, force, flags)
    return m, len(zeroed) + int(ticks_off.sum())


def read(path, on_fault: str = "raise", *, shape=None, finger_radius: float | None = None,
         ticks: TickSettings | None = None, health: HealthSettings | None = None) -> Run:
    """The :class:`jaxpush.Run` of an MCAP log (``run.truth`` when it has a ``/truth`` channel).

    The ticks are assembled as the log's metadata says (``ticks`` overrides it; a log without
    it gets ``TickSettings()``) and its masks are applied again, so a log written by
    :func:`write` gives back the run it was written from. ``shape`` (a :class:`jaxpush.Shape`
    or name) and ``finger_radius`` (m) are needed where the log's metadata lacks them;
    ``health`` holds the thresholds of the force checks (:class:`jaxpush.io.HealthSettings`,
    sized for ~250 Hz force sensors: a gap is 50 ms without a sample).

    Sensor faults raise :class:`jaxpush.SensorFault` naming the file, the stream (e.g.
    ``/fingers finger 0 force``) and the fault; with ``on_fault="mask"`` they are masked, a
    :class:`SensorFaultWarning` is issued and ``run.settings["faults"]`` lists them:

    - duplicated or out-of-order timestamps in a stream (per finger and field for
      ``/fingers``, by capture time for ``/tag``): the samples are dropped;
    - non-finite values: the samples are dropped (the tick holds the sample before);
    - a finger's force stream frozen, quantised, jumping or saturated (the MIT reader's
      checks, :mod:`jaxpush.io.health`): that finger's force is zeroed at every tick (no
      contact); a gap in it: zeroed at the ticks inside the gap.

    Raises ``FileNotFoundError`` for a missing file and ``ValueError`` naming the file (and
    the channel, or the metadata record and field) for a corrupt file (CRCs are checked),
    a missing or doubled channel, an unknown schema or encoding, a malformed message (a
    ``frame_id`` other than ``world``, a quaternion that is not a rotation about z, a finger
    index that is not an integer), missing or unparsable metadata (a ``format_version``
    other than this reader's, a shape that is not a simple polygon, masks or tick settings
    out of range, a tick span past the samples), or streams that cannot make ticks (a finger
    without any usable sample, no common time span). A log naming a built-in shape with
    other vertices is read with its own vertices, with a warning; a tick span narrower than
    the samples' is read with a warning, ``run.settings["samples_outside_ticks"]`` counting
    the samples outside it.
    """
    if on_fault not in ON_FAULT:
        raise ValueError(f"on_fault must be one of {ON_FAULT}; got {on_fault!r}")
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(2, f"no such file: {path}", str(path))
    reader = _Reader(path)
    metadata, data, other = reader.load()
    recording = metadata.get(_RECORDING, {})
    shape, finger_radius, epoch_ns = _recording_description(reader, recording, shape, finger_radius)

    rows = _decode_fingers(reader, data[FINGERS][1], recording)
    keep_p, keep_f = _usable_finger_rows(reader, rows, on_fault)
    touch_off, gaps = _force_checks(reader, rows.finger, rows.t_ns, rows.position, rows.force, keep_p, keep_f,
                                    rows.num_fingers, epoch_ns, on_fault, health)
    samples = _finger_samples(rows, keep_p, keep_f, epoch_ns)
    tags = _tag_samples(reader, data[TAG][0], data[TAG][1], epoch_ns, on_fault)
    truth = _truth_samples(reader, data, epoch_ns, on_fault)

    settings = _meta(reader, _RECORDING, recording, "settings", _json_object, {})
    try:
        streams = Streams(samples, tags, truth, rows.num_fingers, shape, float(finger_radius), epoch_ns / 1e9,
                          settings, recording.get("name", path.stem))
    except ValueError as error:
        raise reader.error(error) from None
    ticks, t_start, t_end = _tick_plan(reader, metadata, ticks)
    if not reader.complete:
        t_end = None  # the ticks the samples it holds span, not those it was written for
    outside = _check_tick_span(reader, _held_spans(rows, truth, epoch_ns), ticks, t_start, t_end)
    try:
        run = assemble(streams, ticks, t_start=t_start, t_end=t_end)
    except ValueError as error:
        raise reader.error(error) from None
    zeroed, contact = _saved_masks(reader, metadata.get(_MASKS, {}), len(run), rows.num_fingers)
    m, masked = _mask_ticks(run, zeroed, contact, touch_off, gaps)

    faults = [f.to_dict() for f in reader.faults]
    if faults:
        warnings.warn(f"{path}: masked faulty data: " + "; ".join(f.describe() + " -> dropped" for f in reader.faults),
                      SensorFaultWarning, stacklevel=2)
    if not reader.complete:
        warnings.warn(f"{path}: the file ends early (its writer stopped before finishing it): read what it holds "
                      f"whole, {len(run)} ticks ({float(run.t[-1]):.2f} s)", IncompleteLogWarning, stacklevel=2)
    run_settings = {**run.settings, "file": str(path), "format": "mcap", "on_fault": on_fault, "faults": faults,
                    "masked_ticks": {"finger_force": masked, "touch_stream_masked": sorted(touch_off)},
                    "other_channels": other, "file_complete": reader.complete, "samples_outside_ticks": outside}
    return dataclasses.replace(run, measurements=m, settings=jsonable(run_settings))
