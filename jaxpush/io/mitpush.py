"""Reader for the MIT pushing dataset (Yu, Bauza, Fazeli & Rodriguez, IROS 2016).

One file is one push: a cylindrical steel pusher (radius 4.75 mm) pushes an object on a
table. The file holds three ``N x 4`` float64 arrays with *unsynchronised* UNIX timestamps
(s) in column 0, each at about 250 Hz:

- ``tip_pose``: pusher centre x, y (m) and yaw (always 0), robot kinematics, world frame;
- ``ft_wrench``: fx, fy (N), tz (N m), the force the object exerts on the pusher, world frame;
- ``object_pose``: Vicon x, y (m) and yaw (rad, wrapping at +-pi) of the object.

Files are HDF5 (``.h5``, read with h5py) or a JSON twin (``.json``: an object with the
same three keys, each a list of ``[t, a, b, c]`` rows; ``NaN``/``null`` allowed). The
object's shape comes from the ``shape=<name>`` field of the file name.

**Alignment** (:func:`read_mitpush`). Estimator ticks run every ``1 / tick_hz`` s over the
span that all three streams cover (from the latest first sample to the earliest last
sample); ``Run.t`` is zero at the first tick and ``settings["t0_unix"]`` is its UNIX time.
The sensors are sampled as an estimator would see them online: ``finger_pos`` and
``finger_force`` at a tick hold the newest sample whose timestamp is at or before the tick
(zero-order hold; the sample is at most one sample interval old). The ground truth
``Run.truth`` linearly interpolates the Vicon pose (yaw unwrapped with ``np.unwrap`` first)
at the tick time, so it carries no hold lag.

**Force sign.** ``ft_wrench`` is used as is for ``finger_force``: in every hex, ellip1 and
ellip3 file the recorded force during contact is within about 10 degrees of the outward
normal of the polygon at the pusher (the median cosine is 0.97-1.0), i.e. it points from
the object toward the pusher, as :class:`jaxpush.Measurements` expects.

**Vision.** The dataset has no camera. A 30 Hz tag channel is synthesised from the Vicon
pose with :func:`jaxpush.sim.sensors.tag_frames` (the camera's extrinsic error, seeded by
``camera_seed`` and shared by every file read with it; the per-run bias, noise, latency,
dropouts and outliers of :class:`jaxpush.sim.sensors.TagSettings`, seeded by ``vision_seed``).

**Health.** Every stream is checked first (:mod:`jaxpush.io.health`). Faults raise
:class:`jaxpush.SensorFault` naming the file, the stream and the fault or, with
``on_fault="mask"``, are masked and reported where they can be (see :func:`read_mitpush`).
A file that cannot be parsed or lacks a well-formed field raises ``ValueError`` naming the
file and the field; a missing file ``FileNotFoundError``.
"""

from __future__ import annotations

import dataclasses
import errno
import json
import math
import os
import re
import warnings
from pathlib import Path

import numpy as np

from jaxpush import shapes as _shapes
from jaxpush._checks import integer_at_least
from jaxpush._json import jsonable
from jaxpush.io.health import (MIN_USABLE, STREAMS, Fault, HealthSettings, SensorFault, SensorFaultWarning,
                               check_streams, clean_stream)
from jaxpush.measurements import Measurements
from jaxpush.run import Run
from jaxpush.sim.sensors import TagSettings, camera_error, tag_frames
from jaxpush.streams import TAG_PLACEMENTS, FingerSamples, PoseSamples, Streams, TickSettings, assemble

__all__ = ["FINGER_RADIUS", "data_dir", "mitpush_dir", "read_mitpush", "load_mitpush_arrays", "write_mitpush_json",
           "parse_name", "mitpush_files"]

FINGER_RADIUS = 4.75e-3  # m, the dataset's cylindrical steel pusher
ON_FAULT = ("raise", "mask")


def data_dir() -> Path:
    """The folder that holds the datasets (``mit-push/`` in it): ``$JAXPUSH_DATA`` when set, else
    ``shared/data`` beside the project's checkout (``../shared/data`` from the repository root)."""
    if "JAXPUSH_DATA" in os.environ:
        return Path(os.environ["JAXPUSH_DATA"])
    return Path(__file__).resolve().parents[3] / "shared" / "data"


def mitpush_dir(surface: str = "abs") -> Path:
    """The MIT pushing dataset's folder for one table ``surface`` (``data_dir() / "mit-push" / surface``)."""
    return data_dir() / "mit-push" / surface


_JSON_TYPES = {dict: "object", list: "array", str: "string", bool: "boolean", int: "number", float: "number",
               type(None): "null"}


def _bad_field(path, key, what) -> ValueError:
    return ValueError(f"{path}: field {key!r} must be an N x 4 numeric array of [t, a, b, c] rows with N >= 2; {what}")


def _check_shape(path, key, a) -> np.ndarray:
    if a.ndim != 2 or a.shape[1] != 4 or a.shape[0] < 2:
        raise _bad_field(path, key, f"got shape {a.shape}")
    return a


def _json_field(path, key, value) -> np.ndarray:
    """One JSON field as an ``N x 4`` float64 array (``null`` -> NaN); ``ValueError`` naming file and field."""
    if not isinstance(value, list):
        raise _bad_field(path, key, f"got a JSON {_JSON_TYPES.get(type(value), type(value).__name__)}")
    for i, row in enumerate(value):
        if not isinstance(row, list):
            raise _bad_field(path, key, f"row {i} is a JSON {_JSON_TYPES.get(type(row), type(row).__name__)}, "
                                        "not an array of 4 numbers")
        if len(row) != 4:
            raise _bad_field(path, key, f"row {i} has {len(row)} entries, not 4")
        for x in row:
            if x is not None and (isinstance(x, bool) or not isinstance(x, (int, float))):
                raise _bad_field(path, key, f"row {i} holds {x!r} (a JSON "
                                            f"{_JSON_TYPES.get(type(x), type(x).__name__)}), not a number or null")
    try:
        a = np.array([[np.nan if x is None else x for x in row] for row in value], dtype=np.float64)
    except OverflowError as e:  # an integer beyond the float64 range
        raise _bad_field(path, key, f"a value is out of the float64 range ({e})") from e
    return _check_shape(path, key, a)


def _load_json(path) -> dict[str, np.ndarray]:
    try:
        data = json.loads(path.read_bytes())
    except (ValueError, RecursionError) as e:  # JSONDecodeError, UnicodeDecodeError: truncated, corrupt, not JSON
        raise ValueError(f"{path}: not a valid JSON file ({e})") from e
    if not isinstance(data, dict):  # a malformed file: ValueError like every other parse error
        raise ValueError(f"{path}: the top level must be a JSON object with the fields "  # noqa: TRY004
                         f"{list(STREAMS)}; got a JSON {_JSON_TYPES.get(type(data), type(data).__name__)}")
    missing = [k for k in STREAMS if k not in data]
    if missing:
        raise ValueError(f"{path}: missing field(s) {missing}; found {sorted(data)} (expected {list(STREAMS)})")
    return {k: _json_field(path, k, data[k]) for k in STREAMS}


def _load_h5(path) -> dict[str, np.ndarray]:
    try:
        import h5py
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError("reading .h5 files needs h5py: pip install 'jaxpush[io]'") from e
    try:
        f = h5py.File(path, "r")
    except OSError as e:  # truncated, corrupt, not HDF5
        raise ValueError(f"{path}: not a readable HDF5 file ({e})") from e
    raw = {}
    with f:
        try:
            found = sorted(f.keys())
            missing = [k for k in STREAMS if k not in f]
        except (OSError, RuntimeError, KeyError) as e:
            raise ValueError(f"{path}: corrupt HDF5 file, its top-level fields cannot be listed ({e})") from e
        if missing:
            raise ValueError(f"{path}: missing field(s) {missing}; found {found} (expected {list(STREAMS)})")
        for k in STREAMS:
            try:
                obj = f[k]
                if not isinstance(obj, h5py.Dataset):
                    raise _bad_field(path, k, f"got an HDF5 {type(obj).__name__}")
                if obj.dtype.kind not in "fiu":
                    raise _bad_field(path, k, f"got an HDF5 dataset of dtype {obj.dtype}")
                raw[k] = np.asarray(obj[()], dtype=np.float64)
            except (OSError, RuntimeError, KeyError, TypeError) as e:  # truncated data, broken links
                raise ValueError(f"{path}: field {k!r} cannot be read ({e})") from e
            _check_shape(path, k, raw[k])
    return raw


def _check_file(path) -> Path:
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(errno.ENOENT, f"no such file: {path}", str(path))
    if path.is_dir():
        raise IsADirectoryError(errno.EISDIR, f"a folder, not a recording file: {path}", str(path))
    return path


def load_mitpush_arrays(path) -> dict[str, np.ndarray]:
    """The three raw ``N x 4`` float64 arrays of an HDF5 (``.h5``/``.hdf5``) or JSON (``.json``) file.

    Values are not checked here (NaN, inf and any timestamps are returned as stored; see
    :func:`jaxpush.io.check_streams`); the file's structure is. Raises

    - ``FileNotFoundError`` naming the file when there is none (``IsADirectoryError`` for a folder);
    - ``ValueError`` naming the file for an unknown suffix, a file that cannot be parsed
      (truncated, corrupt, not JSON or not HDF5), a JSON top level that is not an object,
      and, naming the field too, a missing field or a field that is not an ``N x 4`` numeric
      array with ``N >= 2`` (JSON: a list of ``[t, a, b, c]`` rows of numbers or ``null``;
      HDF5: a numeric dataset);
    - ``ImportError`` for an HDF5 file when h5py is not installed.
    """
    path = _check_file(path)
    suffix = path.suffix.lower()
    if suffix in (".h5", ".hdf5"):
        return _load_h5(path)
    if suffix == ".json":
        return _load_json(path)
    raise ValueError(f"{path}: unknown format {suffix!r} (expected .h5, .hdf5 or .json)")


def write_mitpush_json(arrays, path) -> Path:
    """Write the JSON twin of a recording (``arrays``: a mapping of the three streams, or an .h5 path).

    Raises ``ValueError`` naming the stream when one is missing or is not a 2-D numeric array
    with 4 columns (any values, NaN and inf included, are written as they are), and what
    :func:`load_mitpush_arrays` raises when ``arrays`` is a path.
    """
    if isinstance(arrays, (str, Path)):
        arrays = load_mitpush_arrays(arrays)
    missing = [k for k in STREAMS if k not in arrays]
    if missing:
        raise ValueError(f"write_mitpush_json: missing stream(s) {missing}; got {sorted(arrays)}")
    out = {}
    for k in STREAMS:
        try:
            a = np.asarray(arrays[k], np.float64)
        except (TypeError, ValueError, OverflowError) as e:
            raise ValueError(f"write_mitpush_json: stream {k!r} is not a numeric array ({e})") from e
        if a.ndim != 2 or a.shape[1] != 4:
            raise ValueError(f"write_mitpush_json: stream {k!r} must be an N x 4 array; got shape {a.shape}")
        out[k] = a.tolist()
    path = Path(path)
    path.write_text(json.dumps(out))
    return path


def parse_name(path) -> dict[str, str]:
    """The ``key=value`` fields of a dataset file name, e.g. ``{"shape": "hex", "v": "50", ...}``."""
    stem = Path(path).name
    stem = re.sub(r"\.(h5|hdf5|json)$", "", stem, flags=re.IGNORECASE)
    fields = {}
    for part in stem.split("_"):
        if "=" in part:
            key, value = part.split("=", 1)
            fields[key] = value
    return fields


def mitpush_files(root, shapes=None) -> list[Path]:
    """The dataset's ``.h5`` files under ``root`` (e.g. ``shared/data/mit-push/abs``), sorted, optionally of some shapes."""
    files = sorted(Path(root).rglob("*.h5"))
    if shapes is not None:
        files = [f for f in files if parse_name(f).get("shape") in set(shapes)]
    return files


# faults that on_fault="mask" cannot mask, and why
_UNMASKABLE_WHY = {
    "no time overlap": "the streams share no time span to put ticks on",
    "object_pose": "object_pose is the ground truth and the source of the synthesised vision",
    "tip_pose": "tip_pose without usable samples leaves the finger positions unknown",
}


def _unmaskable(f: Fault) -> bool:
    """Whether ``read_mitpush(on_fault="mask")`` must raise for ``f`` anyway."""
    if f.scope == "recording":
        return True
    if f.scope != "stream":
        return False
    return f.stream == "object_pose" or (f.kind == "too few usable samples" and f.stream != "ft_wrench")


def _ticks_after_bad_samples(t_ticks, a, keep, bad_rows):
    """Ticks whose newest sample would be one of ``bad_rows`` (finite timestamp, unusable values)."""
    mask = np.zeros(len(t_ticks), bool)
    tk = a[keep, 0]
    for i in bad_rows:
        ti = a[i, 0]
        if not np.isfinite(ti):
            continue
        j = np.searchsorted(tk, ti, side="right")
        t_next = tk[j] if j < len(tk) else np.inf
        mask |= (t_ticks >= ti) & (t_ticks < t_next)
    return mask


# -- the stages of read_mitpush -------------------------------------------------------------
# Each takes and returns numpy arrays and plain values; read_mitpush chains them:
# arguments -> parse (load_mitpush_arrays) -> faults -> usable samples -> tick span -> sensor
# streams and synthesised vision -> assemble (jaxpush.streams) -> fault masks -> settings.


def _check_arguments(path, vision_seed, on_fault, tick_hz, tag_settings, shape, health, tags):
    """The validated arguments of :func:`read_mitpush`: ``(path, file-name fields, shape,
    tag settings, health settings)``; ``ValueError``/``TypeError`` naming the bad one, and
    what :func:`_check_file` raises for a missing file or a folder."""
    if on_fault not in ON_FAULT:
        raise ValueError(f"on_fault must be one of {ON_FAULT}; got {on_fault!r}")
    if tags not in TAG_PLACEMENTS:
        raise ValueError(f"tags must be one of {TAG_PLACEMENTS}; got {tags!r}")
    if isinstance(tick_hz, bool) or not isinstance(tick_hz, (int, float, np.integer, np.floating)) \
            or not (math.isfinite(tick_hz) and tick_hz > 0):
        raise ValueError(f"tick_hz must be a positive finite number; got {tick_hz!r}")
    integer_at_least(vision_seed, 0, "vision_seed")
    tag = TagSettings() if tag_settings is None else tag_settings
    hs = HealthSettings() if health is None else health
    if not isinstance(tag, TagSettings):
        raise TypeError(f"tag_settings must be a jaxpush.sim.sensors.TagSettings; got {type(tag).__name__}")
    if not isinstance(hs, HealthSettings):
        raise TypeError(f"health must be a jaxpush.io.HealthSettings; got {type(hs).__name__}")
    path = _check_file(path)
    fields = parse_name(path)
    if shape is None:
        if "shape" not in fields:
            raise ValueError(f"{path}: no 'shape=<name>' field in the file name; pass shape=")
        if fields["shape"] not in _shapes.names():
            raise ValueError(f"{path}: unknown shape {fields['shape']!r} in the file name's 'shape' field; known "
                             f"shapes: {', '.join(_shapes.names())} (or pass shape=)")
        shape = fields["shape"]
    shape = _shapes.get(shape) if isinstance(shape, str) else shape
    if not isinstance(shape, _shapes.Shape):
        raise TypeError(f"shape must be a jaxpush.Shape or a built-in shape name; got {type(shape).__name__}")
    return path, fields, shape, tag, hs


def _check_faults(path, raw, hs: HealthSettings, on_fault: str) -> list[Fault]:
    """The faults :func:`jaxpush.io.check_streams` finds in ``raw`` (the three ``N x 4``
    streams, UNIX s in column 0), when ``on_fault`` lets the read go on with them.

    Raises :class:`SensorFault` naming ``path`` for any fault with ``on_fault="raise"``, and
    with ``"mask"`` for the faults that cannot be masked (:func:`_unmaskable`), listed with
    the other faults of their streams and a note saying why."""
    faults = check_streams(raw, hs)
    if faults and on_fault == "raise":
        raise SensorFault(path, faults)
    unmaskable = [f for f in faults if _unmaskable(f)]
    if unmaskable:
        spoilt = {f.stream for f in unmaskable}
        context = [f for f in faults if f.stream in spoilt and f not in unmaskable]
        raise SensorFault(path, unmaskable + context, note="on_fault='mask' cannot mask this: " + "; ".join(
            sorted({_UNMASKABLE_WHY[f.kind if f.kind in _UNMASKABLE_WHY else f.stream] for f in unmaskable})))
    return faults


def _usable_samples(raw, hs: HealthSettings):
    """``(kept, repairs)``: per stream the rows a tick may use (``kept[name]``: (N,) bool, see
    :func:`jaxpush.io.clean_stream`), and one repair note per stream whose late samples
    (receive-time jitter, at most ``hs.reorder_tolerance_s`` back) were dropped, with the
    rows and how late the latest one was (``max_late_ms``, ms)."""
    kept, repairs = {}, []
    for name in STREAMS:
        keep, info = clean_stream(raw[name], hs)
        kept[name] = keep
        if info["jitter"]:
            a = raw[name]
            back = max(float(np.nanmax(a[:i, 0]) - a[i, 0]) for i in info["jitter"])
            repairs.append({"stream": name, "repair": "dropped late sample(s) (receive-time jitter)",
                            "rows": info["jitter"], "max_late_ms": 1e3 * back})
    return kept, repairs


def _tick_span(path, raw, kept) -> tuple[float, float]:
    """``(t0, t1)``, UNIX s: the span the ticks cover, from the latest first usable sample to
    the earliest last one of the streams with at least ``MIN_USABLE`` usable samples (a
    masked ``ft_wrench`` without them does not bound the ticks)."""
    usable = [n for n in STREAMS if np.count_nonzero(kept[n]) >= MIN_USABLE]
    t0 = max(float(raw[n][kept[n], 0][0]) for n in usable)
    t1 = min(float(raw[n][kept[n], 0][-1]) for n in usable)
    if not t1 > t0:  # pragma: no cover - check_streams reports it first ("no time overlap")
        raise SensorFault(path, [Fault("all", "no time overlap", "the streams share no time span", "recording")])
    return t0, t1


def _finger_samples(raw, kept, t0: float) -> FingerSamples:
    """The one finger's samples (times s relative to ``t0``): the pusher's position (m, from
    ``tip_pose``) and the force (N, from ``ft_wrench``) come from separate devices, so each
    sample carries one of the two. A force stream with fewer than ``MIN_USABLE`` usable rows
    (masked: no touch) gives one zero force sample at ``t0`` so that every tick holds one."""
    tip, ft = (raw[n][kept[n]] for n in ("tip_pose", "ft_wrench"))
    if np.count_nonzero(kept["ft_wrench"]) < MIN_USABLE:
        ft = np.zeros((1, 4))
        ft[0, 0] = t0
    n_tip, n_ft = len(tip), len(ft)
    return FingerSamples(t=np.concatenate([tip[:, 0], ft[:, 0]]) - t0, finger=np.zeros(n_tip + n_ft, np.int64),
                         position=np.concatenate([tip[:, 1:3], np.zeros((n_ft, 2))]),
                         force=np.concatenate([np.zeros((n_tip, 2)), ft[:, 1:3]]),
                         has_position=np.arange(n_tip + n_ft) < n_tip, has_force=np.arange(n_tip + n_ft) >= n_tip)


def _truth_samples(raw, kept, t0: float) -> PoseSamples:
    """The Vicon ground truth's usable rows: times (M,) s relative to ``t0``, poses (M, 3)
    (x m, y m, yaw rad unwrapped with ``np.unwrap``)."""
    keep = kept["object_pose"]
    pose = raw["object_pose"][keep, 1:4].copy()
    pose[:, 2] = np.unwrap(pose[:, 2])
    return PoseSamples((raw["object_pose"][:, 0] - t0)[keep], pose)


def _vision_blocked(faults, raw, truth: PoseSamples, t0: float) -> np.ndarray:
    """(M,) bool over the truth samples: no tag frame is captured there because the Vicon
    stream has a gap (samples from a gap's start, inclusive, to its end, exclusive) or a
    non-finite sample (the truth sample at or before that sample's timestamp)."""
    t_all = raw["object_pose"][:, 0] - t0
    blocked = np.zeros(len(truth.t), bool)
    for f in faults:
        if f.stream != "object_pose":
            continue
        for a, b in f.intervals:
            blocked |= (truth.t >= a - t0) & (truth.t < b - t0)
        if f.kind == "non-finite":
            for i in f.samples:
                if np.isfinite(t_all[i]):
                    j = np.searchsorted(truth.t, t_all[i], side="right") - 1
                    if j >= 0:
                        blocked[j] = True
    return blocked


def _run_name(shape, fields) -> str:
    """The run's label: the shape's name and the file name's speed, side, position and angle."""
    return " ".join([shape.name] + [f"{k}={fields[k]}" for k in ("v", "i", "s", "t") if k in fields])


def _fault_tick_masks(faults, raw, kept, t, t0: float):
    """``(tick_mask, stream_masked)`` of the faults on the ticks ``t`` (T,) (s relative to
    ``t0``, UNIX s): ``tick_mask[name]`` (T,) bool marks the ticks that would use a stream's
    unusable data (strictly inside a gap; from a non-finite sample's timestamp, inclusive,
    to the next usable sample, exclusive); ``stream_masked[name]`` whether a fault spoils
    the stream as a whole."""
    by_stream = {n: [f for f in faults if f.stream == n] for n in STREAMS}
    stream_masked = {n: any(f.scope == "stream" for f in by_stream[n]) for n in STREAMS}
    tick_mask = {}
    for n in STREAMS:
        m = np.zeros(len(t), bool)
        for f in by_stream[n]:
            if f.scope != "ticks":
                continue
            for a, b in f.intervals:
                m |= (t > a - t0) & (t < b - t0)
            if f.kind == "non-finite":
                m |= _ticks_after_bad_samples(t, np.column_stack([raw[n][:, 0] - t0, raw[n][:, 1:]]), kept[n],
                                              f.samples)
        tick_mask[n] = m
    return tick_mask, stream_masked


def _fault_records(faults, tick_mask, stream_masked) -> list[dict]:
    """Each fault as :meth:`Fault.to_dict` with ``"masked"``: what masking did about it (in
    words, with the number of ticks masked where it masks ticks)."""
    records = []
    for f in faults:
        d = f.to_dict()
        if f.scope == "stream":
            d["masked"] = ("finger_force zeroed and contact False at every tick (vision and prior only)"
                           if f.stream in ("ft_wrench", "tip_pose") else "not maskable")
        elif f.scope == "samples":
            d["masked"] = f"{len(f.samples)} duplicated sample(s) dropped"
        elif f.stream in ("ft_wrench", "tip_pose") and stream_masked[f.stream]:
            d["masked"] = "finger_force zeroed and contact False at every tick (the whole stream is masked)"
        elif f.stream == "object_pose":
            d["masked"] = (f"no tag frames captured over {int(tick_mask[f.stream].sum())} tick(s); "
                           "truth interpolated across")
        else:
            d["masked"] = f"finger_force zeroed (no contact) at {int(tick_mask[f.stream].sum())} tick(s)"
        records.append(d)
    return records


def _mask_touch(meas: Measurements, tick_mask, stream_masked):
    """``(measurements, force_off, touch_off)``: ``meas`` (T ticks, one finger) with the
    finger force (N) zeroed at the ticks ``force_off`` (T,) bool where ``ft_wrench`` or
    ``tip_pose`` is unusable; when either is spoilt as a whole (``touch_off``) at every tick,
    with ``contact`` (T, 1) False, else ``contact`` None (left to the estimator)."""
    touch_off = stream_masked["ft_wrench"] or stream_masked["tip_pose"]
    force_off = tick_mask["ft_wrench"] | tick_mask["tip_pose"]
    if touch_off:
        force_off[:] = True
    contact = np.zeros((len(force_off), 1), bool) if touch_off else None
    finger_force = np.asarray(meas.finger_force).copy()
    finger_force[force_off] = 0.0
    return Measurements(meas.vision_pose, meas.vision_valid, meas.finger_pos, finger_force, contact), force_off, \
        bool(touch_off)


def read_mitpush(path, vision_seed: int = 0, on_fault: str = "raise", tick_hz: float = 100.0,
                 tag_settings: TagSettings | None = None, *, shape=None,
                 health: HealthSettings | None = None, tags: str = "arrival", camera_seed: int = 0) -> Run:
    """Read one dataset file (``.h5`` or its ``.json`` twin) into a :class:`jaxpush.run.Run`.

    - ``vision_seed``: seeds the synthesised tag channel of this run (see the module
      docstring); ``camera_seed``: the synthetic camera's extrinsic error
      (:func:`jaxpush.sim.sensors.camera_error`), shared by every file read with it, as
      the files of one recording session share a camera;
    - ``on_fault``: ``"raise"`` raises :class:`jaxpush.SensorFault` (naming the file, the
      stream and the fault) when :func:`jaxpush.io.check_streams` finds anything;
      ``"mask"`` masks the faulty data instead, warns (:class:`SensorFaultWarning`) and
      lists every fault with what was masked in ``run.settings["faults"]``:

      * a spoilt force stream (frozen, quantised, jumping, saturated, out of order):
        ``finger_force`` zeroed and ``contact`` False at every tick, so the estimator runs
        on vision and the prior alone; likewise a spoilt ``tip_pose`` stream;
      * non-finite samples or gaps in ``ft_wrench`` or ``tip_pose``: force zeroed (hence no
        contact) at the ticks that would use them: from a non-finite sample's timestamp to
        the next good sample, and strictly inside a gap (between its two good samples);
      * non-finite samples or gaps in ``object_pose``: no tag frames are captured there
        (vision invalid); the ground truth is interpolated across and the ticks listed in
        ``settings["truth_interpolated_ticks"]``;
      * duplicated samples are dropped (the first one is kept);
      * an ``ft_wrench`` stream with too few usable samples (entirely NaN, timestamps that
        run backwards or never advance): masked like a spoilt force stream, and left out of
        the span the ticks cover;
      * these cannot be masked and raise :class:`jaxpush.SensorFault` even in mask mode
        (the message says why): any stream-wide fault of ``object_pose`` (it is the ground
        truth and the source of vision: out-of-order timestamps, too few usable samples), a
        ``tip_pose`` stream with too few usable samples (no finger position to hold), and
        streams that share no time span (``"no time overlap"``).

      Receive-time jitter (a sample at most ``health.reorder_tolerance_s`` late) is not a
      fault: the late sample is dropped and noted in ``settings["health"]["repairs"]``.
    - ``tick_hz``: estimator rate; ``tag_settings``: the synthetic tag (default
      ``TagSettings()``); ``shape``: a :class:`jaxpush.Shape` or name overriding the one in
      the file name; ``health``: thresholds of the checks; ``tags``: where the synthesised
      frames go, ``"arrival"`` (the default: at the first tick after each frame arrives,
      ``tag_settings.latency_s`` after capture, as an estimator without delay compensation
      sees them; the figures in the README use it) or ``"capture"`` (on the tick of the
      capture time; see :mod:`jaxpush.streams`).

    The ticks are assembled from the sensor streams by :func:`jaxpush.streams.assemble`
    (``run.streams`` holds them: the pusher's positions and the force samples as separate
    finger samples, the synthesised tag frames and the Vicon poses, times relative to
    ``t0_unix``); the masks above are then applied to the ticks.

    The run has one finger (``F = 1``) of radius 4.75 mm (``run.finger_radius``); the
    contact flags are left to ``params.contact_threshold`` except where masked.

    Raises ``FileNotFoundError`` naming a missing file (``IsADirectoryError`` for a folder);
    ``ValueError`` naming the file (and the field) for a file that cannot be parsed or is
    malformed (see :func:`load_mitpush_arrays`), for a file name without a known
    ``shape=<name>`` field when ``shape`` is not given, and for bad arguments (``on_fault``,
    ``tick_hz``, ``vision_seed``); ``TypeError`` for a ``shape``, ``tag_settings`` or
    ``health`` of the wrong type; :class:`jaxpush.SensorFault` (a ``ValueError``) naming
    the file, the stream and the fault as described above. Faulty values never surface as
    ``IndexError``, ``ZeroDivisionError`` or a numpy error.
    """
    path, fields, shape, tag, hs = _check_arguments(path, vision_seed, on_fault, tick_hz, tag_settings, shape, health,
                                                    tags)
    raw = load_mitpush_arrays(path)
    faults = _check_faults(path, raw, hs, on_fault)
    kept, repairs = _usable_samples(raw, hs)
    t0, t1 = _tick_span(path, raw, kept)
    truth = _truth_samples(raw, kept, t0)
    blocked = _vision_blocked(faults, raw, truth, t0)
    frames, tag_info = tag_frames(truth.t, truth.pose, np.random.default_rng(vision_seed), tag,
                                  occluded=blocked if blocked.any() else None, camera=camera_error(camera_seed, tag))
    name = _run_name(shape, fields)
    streams = Streams(fingers=_finger_samples(raw, kept, t0), tags=frames, truth=truth, num_fingers=1, shape=shape,
                      finger_radius=FINGER_RADIUS, epoch=t0, name=name)
    assembled = assemble(streams, TickSettings(rate_hz=tick_hz, tags=tags), t_start=0.0, t_end=t1 - t0)
    t = assembled.t
    tick_mask, stream_masked = _fault_tick_masks(faults, raw, kept, t, t0)
    records = _fault_records(faults, tick_mask, stream_masked)
    meas, force_off, touch_off = _mask_touch(assembled.measurements, tick_mask, stream_masked)
    tag_info["frames_delivered"] = int(np.asarray(meas.vision_valid).sum())

    summary = "; ".join(f"{f.stream}: {f.kind} -> {r['masked']}" for f, r in zip(faults, records))
    if faults:
        warnings.warn(f"{path}: masked faulty data: {summary}", SensorFaultWarning, stacklevel=2)

    settings = {
        "source": "MIT pushing dataset (Yu, Bauza, Fazeli & Rodriguez, IROS 2016)",
        "file": str(path),
        "format": "json" if path.suffix.lower() == ".json" else "h5",
        "fields": fields,
        "shape": shape.name,
        "finger_radius": FINGER_RADIUS,
        "tick_hz": float(tick_hz),
        "t0_unix": t0,
        "duration_s": float(t[-1]),
        "samples": {n: int(len(raw[n])) for n in STREAMS},
        "alignment": ("ticks every 1/tick_hz s over the span all three streams cover, t = 0 at the first tick "
                      "(t0_unix); finger_pos and finger_force: zero-order hold of the newest sample at or before "
                      "each tick; truth: linear interpolation of the Vicon pose (yaw unwrapped) at each tick"),
        "force_convention": "ft_wrench used as is: force the object exerts on the pusher, world frame",
        "vision": (f"synthesised from motion capture: jaxpush.sim.sensors.tag_frames on the Vicon pose, "
                   f"numpy default_rng({vision_seed}), placed on the ticks by {tags!r} time (jaxpush.streams)"),
        "ticks": assembled.settings["ticks"],
        "vision_seed": int(vision_seed),
        "camera_seed": int(camera_seed),
        "tag": {**dataclasses.asdict(tag), **tag_info},
        "on_fault": on_fault,
        "health": {"checks": dataclasses.asdict(hs), "found": [f.to_dict() for f in faults],
                   "repairs": repairs, "ok": not faults},
        "faults": records,
        "masked_ticks": {"finger_force": int(force_off.sum()), "touch_stream_masked": touch_off,
                         "vision_capture_blocked_samples": int(blocked.sum())},
        "truth_interpolated_ticks": np.flatnonzero(tick_mask["object_pose"]).tolist(),
    }
    return Run(measurements=meas, truth=assembled.truth, t=t, shape=shape, finger_radius=FINGER_RADIUS,
               settings=jsonable(settings), name=name, streams=streams)
