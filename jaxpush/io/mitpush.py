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
pose with :func:`jaxpush.sim.sensors.tag_at_ticks` (bias, noise, latency, dropouts,
outliers of :class:`jaxpush.sim.sensors.TagSettings`), seeded by ``vision_seed``.

**Health.** Every stream is checked first (:mod:`jaxpush.io.health`). Faults raise
:class:`jaxpush.SensorFault` or, with ``on_fault="mask"``, are masked and reported.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import warnings
from pathlib import Path

import numpy as np

from jaxpush import shapes as _shapes
from jaxpush._json import jsonable
from jaxpush.io.health import (STREAMS, Fault, HealthSettings, SensorFault, SensorFaultWarning, check_streams,
                               clean_stream)
from jaxpush.measurements import Measurements
from jaxpush.run import Run
from jaxpush.resample import interpolate_poses, zero_order_hold_index
from jaxpush.sim.sensors import TagSettings, tag_at_ticks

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


def load_mitpush_arrays(path) -> dict[str, np.ndarray]:
    """The three raw ``N x 4`` float64 arrays of an HDF5 (``.h5``/``.hdf5``) or JSON (``.json``) file."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in (".h5", ".hdf5"):
        try:
            import h5py
        except ImportError as e:  # pragma: no cover - depends on the environment
            raise ImportError("reading .h5 files needs h5py: pip install 'jaxpush[io]'") from e
        with h5py.File(path, "r") as f:
            missing = [k for k in STREAMS if k not in f]
            if missing:
                raise ValueError(f"{path}: missing array(s) {missing}; found {sorted(f.keys())}")
            raw = {k: np.asarray(f[k][()], dtype=np.float64) for k in STREAMS}
    elif suffix == ".json":
        data = json.loads(path.read_text())
        missing = [k for k in STREAMS if k not in data]
        if missing:
            raise ValueError(f"{path}: missing array(s) {missing}; found {sorted(data)}")
        raw = {k: np.array(data[k], dtype=np.float64) for k in STREAMS}  # null -> nan
    else:
        raise ValueError(f"{path}: unknown format {suffix!r} (expected .h5, .hdf5 or .json)")
    for k, a in raw.items():
        if a.ndim != 2 or a.shape[1] != 4 or a.shape[0] < 2:
            raise ValueError(f"{path}: array {k!r} must be N x 4 with N >= 2; got shape {a.shape}")
    return raw


def write_mitpush_json(arrays, path) -> Path:
    """Write the JSON twin of a recording (``arrays``: a mapping of the three streams, or an .h5 path)."""
    if isinstance(arrays, (str, Path)):
        arrays = load_mitpush_arrays(arrays)
    path = Path(path)
    path.write_text(json.dumps({k: np.asarray(arrays[k], np.float64).tolist() for k in STREAMS}))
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


def read_mitpush(path, vision_seed: int = 0, on_fault: str = "raise", tick_hz: float = 100.0,
                 tag_settings: TagSettings | None = None, *, shape=None,
                 health: HealthSettings | None = None) -> Run:
    """Read one dataset file (``.h5`` or its ``.json`` twin) into a :class:`jaxpush.run.Run`.

    - ``vision_seed``: seeds the synthesised tag channel (see the module docstring);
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
      * an ``object_pose`` stream with out-of-order timestamps cannot be masked (it is the
        ground truth and the source of vision): it raises even in mask mode.

      Receive-time jitter (a sample at most ``health.reorder_tolerance_s`` late) is not a
      fault: the late sample is dropped and noted in ``settings["health"]["repairs"]``.
    - ``tick_hz``: estimator rate; ``tag_settings``: the synthetic tag (default
      ``TagSettings()``); ``shape``: a :class:`jaxpush.Shape` or name overriding the one in
      the file name; ``health``: thresholds of the checks.

    The run has one finger (``F = 1``) of radius 4.75 mm (``run.finger_radius``); the
    contact flags are left to ``params.contact_threshold`` except where masked.
    """
    if on_fault not in ON_FAULT:
        raise ValueError(f"on_fault must be one of {ON_FAULT}; got {on_fault!r}")
    if not tick_hz > 0:
        raise ValueError(f"tick_hz must be positive; got {tick_hz}")
    path = Path(path)
    fields = parse_name(path)
    if shape is None:
        if "shape" not in fields:
            raise ValueError(f"{path}: no 'shape=<name>' field in the file name; pass shape=")
        shape = fields["shape"]
    shape = _shapes.get(shape) if isinstance(shape, str) else shape
    tag = TagSettings() if tag_settings is None else tag_settings
    hs = HealthSettings() if health is None else health

    raw = load_mitpush_arrays(path)
    faults = check_streams(raw, hs)
    unmaskable = [f for f in faults if f.stream == "object_pose" and f.scope == "stream"]
    if faults and on_fault == "raise":
        raise SensorFault(path, faults)
    if unmaskable:
        raise SensorFault(path, unmaskable)

    kept, repairs = {}, []
    for name in STREAMS:
        keep, info = clean_stream(raw[name], hs)
        kept[name] = keep
        if info["jitter"]:
            a = raw[name]
            back = max(float(np.max(a[:i, 0]) - a[i, 0]) for i in info["jitter"])
            repairs.append({"stream": name, "repair": "dropped late sample(s) (receive-time jitter)",
                            "rows": info["jitter"], "max_late_ms": 1e3 * back})

    t0 = max(float(raw[n][kept[n], 0][0]) for n in STREAMS)
    t1 = min(float(raw[n][kept[n], 0][-1]) for n in STREAMS)
    if not t1 > t0:
        raise SensorFault(path, [Fault("all", "no overlap", "the three streams share no time span", "stream")])
    T = int(math.floor((t1 - t0) * tick_hz + 1e-9)) + 1
    t = np.arange(T) / tick_hz  # relative to t0
    rel = {n: raw[n][:, 0] - t0 for n in STREAMS}

    def held(name):
        keep = kept[name]
        idx = zero_order_hold_index(t, rel[name][keep])
        assert idx.min() >= 0  # every stream starts at or before the first tick
        return raw[name][keep][idx]

    tip, ft = held("tip_pose"), held("ft_wrench")
    finger_pos = tip[:, None, 1:3].copy()
    finger_force = ft[:, None, 1:3].copy()

    # ground truth: the Vicon pose (unwrapped yaw) interpolated at the ticks
    ob_keep = kept["object_pose"]
    t_ob = rel["object_pose"][ob_keep]
    pose_ob = raw["object_pose"][ob_keep, 1:4].copy()
    pose_ob[:, 2] = np.unwrap(pose_ob[:, 2])
    truth = interpolate_poses(t, t_ob, pose_ob)

    # masks
    by_stream = {n: [f for f in faults if f.stream == n] for n in STREAMS}
    stream_masked = {n: any(f.scope == "stream" for f in by_stream[n]) for n in STREAMS}
    tick_mask = {}
    for n in STREAMS:
        m = np.zeros(T, bool)
        for f in by_stream[n]:
            if f.scope != "ticks":
                continue
            for a, b in f.intervals:
                m |= (t > a - t0) & (t < b - t0)
            if f.kind == "non-finite":
                m |= _ticks_after_bad_samples(t, np.column_stack([rel[n], raw[n][:, 1:]]), kept[n], f.samples)
        tick_mask[n] = m
    records = []
    for f in faults:
        d = f.to_dict()
        if f.scope == "stream":
            d["masked"] = ("finger_force zeroed and contact False at every tick (vision and prior only)"
                           if f.stream in ("ft_wrench", "tip_pose") else "not maskable")
        elif f.scope == "samples":
            d["masked"] = f"{len(f.samples)} duplicated sample(s) dropped"
        elif f.stream == "object_pose":
            d["masked"] = (f"no tag frames captured over {int(tick_mask[f.stream].sum())} tick(s); "
                           "truth interpolated across")
        else:
            d["masked"] = f"finger_force zeroed (no contact) at {int(tick_mask[f.stream].sum())} tick(s)"
        records.append(d)

    touch_off = stream_masked["ft_wrench"] or stream_masked["tip_pose"]
    force_off = tick_mask["ft_wrench"] | tick_mask["tip_pose"]
    if touch_off:
        force_off[:] = True
    finger_force[force_off] = 0.0
    contact = np.zeros((T, 1), bool) if touch_off else None

    # synthesised vision: tag frames of the Vicon pose, none captured inside object_pose gaps
    occluded = np.zeros(len(t_ob), bool)
    for f in by_stream["object_pose"]:
        for a, b in f.intervals:
            occluded |= (t_ob >= a - t0) & (t_ob < b - t0)
        if f.kind == "non-finite":
            for i in f.samples:
                if np.isfinite(rel["object_pose"][i]):
                    j = np.searchsorted(t_ob, rel["object_pose"][i], side="right") - 1
                    if j >= 0:
                        occluded[j] = True
    rng = np.random.default_rng(vision_seed)
    vision_pose, vision_valid, tag_info = tag_at_ticks(t, t_ob, pose_ob, rng, tag,
                                                       occluded=occluded if occluded.any() else None)

    meas = Measurements(vision_pose, vision_valid, finger_pos, finger_force, contact)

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
        "vision": (f"synthesised from motion capture: jaxpush.sim.sensors.tag_at_ticks on the Vicon pose, "
                   f"numpy default_rng({vision_seed})"),
        "vision_seed": int(vision_seed),
        "tag": {**dataclasses.asdict(tag), **tag_info},
        "on_fault": on_fault,
        "health": {"checks": dataclasses.asdict(hs), "found": [f.to_dict() for f in faults],
                   "repairs": repairs, "ok": not faults},
        "faults": records,
        "masked_ticks": {"finger_force": int(force_off.sum()), "touch_stream_masked": bool(touch_off),
                         "vision_capture_blocked_samples": int(occluded.sum())},
        "truth_interpolated_ticks": np.flatnonzero(tick_mask["object_pose"]).tolist(),
    }
    name = " ".join([shape.name] + [f"{k}={fields[k]}" for k in ("v", "i", "s", "t") if k in fields])
    return Run(measurements=meas, truth=truth, t=t, shape=shape, finger_radius=FINGER_RADIUS,
               settings=jsonable(settings), name=name)
