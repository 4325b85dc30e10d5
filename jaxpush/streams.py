"""Sensor-level data: timestamped sample streams, and the tick assembler that turns them into
:class:`jaxpush.Measurements` at the estimator's rate.

A robot does not produce 100 Hz ticks. It produces timestamped messages:

- finger samples ``(t, finger, position (2,), force (2,))``, each finger at its own rate
  (about 250 Hz): :class:`FingerSamples`;
- tag poses ``(t_capture, t_arrival, pose (3,))`` at about 30 Hz, arriving 30–100 ms after
  the frame was captured: :class:`TagSamples`;
- optionally, ground truth ``(t, pose (3,))`` from motion capture: :class:`PoseSamples`.

:class:`Streams` bundles them with what the estimator needs to know about the recording (the
object's shape, the finger radius). Times are seconds on the recording's clock, relative to
``Streams.epoch`` (the clock's value at t = 0, e.g. UNIX seconds; 0 when unknown), so that
float64 keeps sub-microsecond resolution. Poses are (x m, y m, θ rad), forces N, positions m.

**Assembly** (:func:`assemble` for a whole recording, :class:`TickAssembler` message by
message, and :meth:`TickAssembler.tick_at` live, at the caller's tick times; all give the
same ticks, ``tests/test_streams.py``). Ticks run every ``1 / rate_hz`` s from ``t_start``
(default: the latest first sample of any finger or of the truth) to ``t_end`` (default: the
earliest last sample of any of them); ``Run.t`` is zero at the first tick.

- Each finger's position and force at a tick are those of its newest sample (carrying that
  value) at or before the tick (zero-order hold; a sample up to 1 ns after the tick counts
  as at it, for tick grids computed in floating point).
- Tag frames (``tags="capture"``, the default) go on the tick nearest their capture time: the
  smoother then sees each frame where the object was when it was taken, and the camera's
  latency costs nothing. Frames that arrived more than ``max_tag_delay_s`` after capture
  are dropped, in both modes, because a live loop cannot wait for them forever; frames
  outside the ticks are dropped; where two frames fall on one tick the later-captured one is
  kept. ``tags="arrival"`` delivers instead, at each tick, the newest frame that arrived
  since the previous tick (what an estimator without delay compensation sees). Every dropped
  frame is counted in ``run.settings["ticks"]``: nothing is lost silently.
- Contact is left to ``params.contact_threshold`` (``contact`` None) unless
  ``contact_threshold`` is given, which sets it per tick from the held force.
- Ground truth is the truth stream interpolated linearly at the ticks (yaw unwrapped first).
"""

from __future__ import annotations

import collections
import dataclasses
import math
from typing import Any

import numpy as np

from jaxpush._checks import at_least, integer_at_least
from jaxpush.measurements import Measurements
from jaxpush.resample import interpolate_poses, zero_order_hold_index
from jaxpush.run import Run
from jaxpush.shapes import Shape

__all__ = ["FingerSamples", "TagSamples", "PoseSamples", "Streams", "LiveTick", "Tick", "TickAssembler", "TickSettings",
           "assemble", "tag_ticks", "tags_on_ticks"]

HOLD_TOLERANCE_S = 1e-9  # a sample this much after a tick counts as at it (float tick grids)
TAG_PLACEMENTS = ("capture", "arrival")


def _times(where, name, t) -> np.ndarray:
    t = np.asarray(t, np.float64)
    if t.ndim != 1:
        raise ValueError(f"{where}: {name} must have shape (M,); got {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError(f"{where}: {name} holds non-finite timestamps (first at index "
                         f"{int(np.flatnonzero(~np.isfinite(t))[0])})")
    return t


def _values(where, name, a, shape) -> np.ndarray:
    a = np.asarray(a, np.float64)
    if a.shape != shape:
        raise ValueError(f"{where}: {name} must have shape {shape}; got {a.shape}")
    return a


def _increasing(where, name, t, strictly=True):
    steps = np.diff(t)
    bad = np.flatnonzero(steps <= 0 if strictly else steps < 0)
    if bad.size:
        i = int(bad[0]) + 1
        what = "duplicated" if steps[bad[0]] == 0 else "out of order"
        raise ValueError(f"{where}: {name} timestamps must be {'strictly ' if strictly else ''}increasing; sample "
                         f"{i} is {what} ({t[i]!r} after {t[i - 1]!r})")


@dataclasses.dataclass(frozen=True)
class FingerSamples:
    """Finger samples, M of them, any fingers interleaved: ``t`` (M,) s, ``finger`` (M,) int
    (0-based), ``position`` (M, 2) m (finger centre, world frame), ``force`` (M, 2) N (the
    force the object exerts on the finger, world frame).

    Kinematics and force sensors are often separate devices with their own clocks: a sample
    may carry only one of the two (``has_position``/``has_force`` (M,) bool, None: all
    True; the absent value is ignored, conventionally zero). Per finger, the timestamps of
    the samples that carry a position, and of those that carry a force, must be strictly
    increasing. Values may be non-finite (the estimators mask them as sensor faults)."""

    t: np.ndarray
    finger: np.ndarray
    position: np.ndarray
    force: np.ndarray
    has_position: np.ndarray | None = None
    has_force: np.ndarray | None = None

    def __post_init__(self):
        t = _times("FingerSamples", "t", self.t)
        M = len(t)
        finger = np.asarray(self.finger)
        if finger.shape != (M,) or (M and not np.issubdtype(finger.dtype, np.integer)):
            raise ValueError(f"FingerSamples: finger must be ({M},) integers; got {finger.shape} {finger.dtype}")
        if M and finger.min() < 0:
            raise ValueError(f"FingerSamples: finger indices must be >= 0; got {int(finger.min())}")
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "finger", finger.astype(np.int64))
        object.__setattr__(self, "position", _values("FingerSamples", "position", self.position, (M, 2)))
        object.__setattr__(self, "force", _values("FingerSamples", "force", self.force, (M, 2)))
        for name in ("has_position", "has_force"):
            flags = np.ones(M, bool) if getattr(self, name) is None else np.asarray(getattr(self, name))
            if flags.shape != (M,) or flags.dtype != bool:
                raise ValueError(f"FingerSamples: {name} must be ({M},) booleans or None; got {flags.shape} "
                                 f"{flags.dtype}")
            object.__setattr__(self, name, flags)
        empty = np.flatnonzero(~self.has_position & ~self.has_force)
        if empty.size:
            raise ValueError(f"FingerSamples: sample {int(empty[0])} carries neither a position nor a force")
        for i in np.unique(self.finger):
            for field, flags in (("position", self.has_position), ("force", self.has_force)):
                _increasing("FingerSamples", f"finger {i}'s {field}", t[(self.finger == i) & flags])

    def __len__(self):
        return len(self.t)

    def of(self, finger: int, field: str) -> tuple[np.ndarray, np.ndarray]:
        """``(t (M_i,), values (M_i, 2))`` of one finger's ``field`` ("position" or "force"), in time order."""
        keep = (self.finger == finger) & getattr(self, "has_" + field)
        return self.t[keep], getattr(self, field)[keep]


@dataclasses.dataclass(frozen=True)
class TagSamples:
    """Tag frames, K of them: ``t_capture`` (K,) s (strictly increasing), ``t_arrival`` (K,)
    s (when the frame reached the estimator, at or after capture), ``pose`` (K, 3)."""

    t_capture: np.ndarray
    t_arrival: np.ndarray
    pose: np.ndarray

    def __post_init__(self):
        tc = _times("TagSamples", "t_capture", self.t_capture)
        ta = _times("TagSamples", "t_arrival", self.t_arrival)
        if ta.shape != tc.shape:
            raise ValueError(f"TagSamples: t_arrival must have shape {tc.shape}; got {ta.shape}")
        _increasing("TagSamples", "t_capture", tc)
        early = np.flatnonzero(ta < tc)
        if early.size:
            raise ValueError(f"TagSamples: frame {int(early[0])} arrives before it was captured "
                             f"(t_arrival {ta[early[0]]!r} < t_capture {tc[early[0]]!r})")
        object.__setattr__(self, "t_capture", tc)
        object.__setattr__(self, "t_arrival", ta)
        object.__setattr__(self, "pose", _values("TagSamples", "pose", self.pose, (len(tc), 3)))

    def __len__(self):
        return len(self.t_capture)


@dataclasses.dataclass(frozen=True)
class PoseSamples:
    """Poses at times: ``t`` (L,) s (strictly increasing) and ``pose`` (L, 3); used for the
    ground truth (yaw wrapped or not: it is unwrapped before interpolation)."""

    t: np.ndarray
    pose: np.ndarray

    def __post_init__(self):
        t = _times("PoseSamples", "t", self.t)
        _increasing("PoseSamples", "t", t)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "pose", _values("PoseSamples", "pose", self.pose, (len(t), 3)))

    def __len__(self):
        return len(self.t)


@dataclasses.dataclass(frozen=True)
class Streams:
    """One recording at the sensor level.

    - ``fingers``: :class:`FingerSamples` of ``num_fingers`` fingers (indices 0..F-1, each
      with at least one sample);
    - ``tags``: :class:`TagSamples` (possibly none);
    - ``truth``: :class:`PoseSamples` or None;
    - ``shape``: the object's :class:`jaxpush.Shape`; ``finger_radius`` (m);
    - ``epoch``: the recording clock's value at t = 0 (s; e.g. UNIX time; 0 when unknown);
    - ``settings``: what produced the recording (JSON-serialisable); ``name``: a label.
    """

    fingers: FingerSamples
    tags: TagSamples
    truth: PoseSamples | None
    num_fingers: int
    shape: Shape
    finger_radius: float
    epoch: float = 0.0
    settings: dict[str, Any] = dataclasses.field(default_factory=dict)
    name: str = ""

    def __post_init__(self):
        for name, kind in (("fingers", FingerSamples), ("tags", TagSamples)):
            if not isinstance(getattr(self, name), kind):
                raise TypeError(f"Streams.{name} must be a {kind.__name__}; got {type(getattr(self, name)).__name__}")
        if self.truth is not None and not isinstance(self.truth, PoseSamples):
            raise TypeError(f"Streams.truth must be a PoseSamples or None; got {type(self.truth).__name__}")
        if not isinstance(self.shape, Shape):
            raise TypeError(f"Streams.shape must be a jaxpush.Shape; got {type(self.shape).__name__}")
        F = self.num_fingers
        integer_at_least(F, 1, "Streams.num_fingers")
        present = set(np.unique(self.fingers.finger).tolist())
        if present - set(range(F)):
            raise ValueError(f"Streams: finger index {max(present)} out of range for num_fingers={F}")
        for i in range(F):
            for field in ("position", "force"):
                if not len(self.fingers.of(i, field)[0]):
                    raise ValueError(f"Streams: finger {i} has no {field} sample")
        if not (math.isfinite(self.finger_radius) and self.finger_radius >= 0):
            raise ValueError(f"Streams.finger_radius must be a finite length >= 0 (m); got {self.finger_radius!r}")

    def span(self) -> tuple[float, float]:
        """The default tick span ``(t_start, t_end)``: from the latest first sample of any
        finger's position or force (or of the truth) to the earliest last sample of any of them."""
        firsts, lasts = [], []
        for i in range(self.num_fingers):
            for field in ("position", "force"):
                t = self.fingers.of(i, field)[0]
                firsts.append(t[0])
                lasts.append(t[-1])
        if self.truth is not None and len(self.truth):
            firsts.append(self.truth.t[0])
            lasts.append(self.truth.t[-1])
        return float(max(firsts)), float(min(lasts))


@dataclasses.dataclass(frozen=True)
class TickSettings:
    """How streams become ticks: ``rate_hz`` (ticks per second), ``tags`` ("capture": each
    frame on the tick nearest its capture time; "arrival": on the first tick at or after its
    arrival) and ``max_tag_delay_s`` (frames that arrive later than this after capture are
    dropped). ``contact_threshold`` (N) or None: per-tick contact flags from the held force,
    or left to the estimator's ``params.contact_threshold``."""

    rate_hz: float = 100.0
    tags: str = "capture"
    max_tag_delay_s: float = 0.5
    contact_threshold: float | None = None

    def __post_init__(self):
        if isinstance(self.rate_hz, bool) or not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"TickSettings.rate_hz must be a positive finite number; got {self.rate_hz!r}")
        if self.tags not in TAG_PLACEMENTS:
            raise ValueError(f"TickSettings.tags must be one of {TAG_PLACEMENTS}; got {self.tags!r}")
        at_least(self.max_tag_delay_s, 0, "TickSettings.max_tag_delay_s", unit="s")
        if self.contact_threshold is not None and not (self.contact_threshold >= 0):
            raise ValueError(f"TickSettings.contact_threshold must be >= 0 (N) or None; got "
                             f"{self.contact_threshold!r}")


def _num_ticks(t_start, t_end, rate_hz) -> int:
    if not t_end >= t_start:
        raise ValueError(f"the streams share no time span (ticks from {t_start!r} to {t_end!r} s)")
    return int(math.floor((t_end - t_start) * rate_hz + 1e-9)) + 1


def capture_tick(t_capture, t_first_tick: float, rate_hz: float):
    """The index of the tick nearest each capture time (int64, same shape as ``t_capture``;
    may fall outside the ticks), on ticks every ``1 / rate_hz`` s from ``t_first_tick``."""
    return np.floor((np.asarray(t_capture, np.float64) - t_first_tick) * rate_hz + 0.5).astype(np.int64)


def tag_ticks(tags: TagSamples, t_ticks, s: TickSettings):
    """The tick index (K,) of each tag frame (-1: dropped) on the ticks at ``t_ticks`` (T,)
    (every ``1 / s.rate_hz`` s), and the counts of what was placed and dropped (see the
    module docstring)."""
    K, T = len(tags), len(t_ticks)
    late = tags.t_arrival - tags.t_capture > s.max_tag_delay_s
    if s.tags == "capture":
        k = capture_tick(tags.t_capture, t_ticks[0], s.rate_hz)
        outside = (k < 0) | (k >= T)
    else:
        # the first tick at or after arrival; a frame is due there if it is the newest to arrive by then
        k = np.searchsorted(t_ticks, tags.t_arrival, side="left") if K else np.zeros(0, np.int64)
        outside = k >= T
        k = np.maximum(k, 0)  # arrived before the first tick: delivered on it if the newest
    usable = ~late & ~outside
    index = np.where(usable, k, -1)
    superseded = 0
    if usable.any():
        # one frame per tick: the later-captured (capture) or the later-arrived (arrival)
        order = np.flatnonzero(usable)
        key = tags.t_capture[order] if s.tags == "capture" else tags.t_arrival[order]
        order = order[np.lexsort((key, index[order]))]
        last_on_tick = np.append(index[order][1:] != index[order][:-1], True)
        index[order[~last_on_tick]] = -1
        superseded = int((~last_on_tick).sum())
    counts = {"tag_frames": K, "tag_frames_placed": int((index >= 0).sum()),
              "tag_frames_too_late": int(late.sum()), "tag_frames_outside_ticks": int((outside & ~late).sum()),
              "tag_frames_superseded": superseded}
    return index, counts


def tags_on_ticks(tags: TagSamples, t_ticks, s: TickSettings):
    """``vision_pose`` (T, 3) (zeros where no frame), ``vision_valid`` (T,) bool and the
    counts of :func:`tag_ticks`: the frames placed on the ticks at ``t_ticks`` (T,)."""
    index, counts = tag_ticks(tags, t_ticks, s)
    vision_pose, vision_valid = np.zeros((len(t_ticks), 3)), np.zeros(len(t_ticks), bool)
    placed = index >= 0
    vision_pose[index[placed]] = tags.pose[placed]
    vision_valid[index[placed]] = True
    return vision_pose, vision_valid, counts


def assemble(streams: Streams, settings: TickSettings = TickSettings(), *, t_start: float | None = None,
             t_end: float | None = None) -> Run:
    """The :class:`jaxpush.Run` of ``streams`` at ticks (see the module docstring).

    ``t_start``/``t_end``: the tick span (s; default :meth:`Streams.span`). Raises
    ``ValueError`` when the span is empty or a finger has no sample at or before the first
    tick. ``run.truth`` is None when the streams carry none; ``run.settings`` holds the
    streams' settings and, under ``"ticks"``, the tick settings, ``t0`` (the first tick's time on
    the recording clock, relative to ``epoch``), ``epoch`` and the tag frame counts."""
    if not isinstance(streams, Streams):
        raise TypeError(f"assemble: streams must be a jaxpush.streams.Streams; got {type(streams).__name__}")
    if not isinstance(settings, TickSettings):
        raise TypeError(f"assemble: settings must be a TickSettings; got {type(settings).__name__}")
    default_start, default_end = streams.span()
    t_start = default_start if t_start is None else float(t_start)
    t_end = default_end if t_end is None else float(t_end)
    T = _num_ticks(t_start, t_end, settings.rate_hz)
    t_run = np.arange(T) / settings.rate_hz
    t_ticks = t_start + t_run
    F = streams.num_fingers
    finger_pos, finger_force = np.zeros((T, F, 2)), np.zeros((T, F, 2))
    for i in range(F):
        for field, out in (("position", finger_pos), ("force", finger_force)):
            t, values = streams.fingers.of(i, field)
            idx = zero_order_hold_index(t_ticks + HOLD_TOLERANCE_S, t)
            if idx[0] < 0:
                raise ValueError(f"assemble: finger {i} has no {field} sample at or before the first tick (t = "
                                 f"{t_start!r} s; its first is at {t[0]!r} s)")
            out[:, i] = values[idx]
    vision_pose, vision_valid, counts = tags_on_ticks(streams.tags, t_ticks, settings)
    contact = None
    if settings.contact_threshold is not None:
        contact = np.linalg.norm(finger_force, axis=-1) >= settings.contact_threshold
    truth = None
    if streams.truth is not None:
        pose = streams.truth.pose.copy()
        pose[:, 2] = np.unwrap(pose[:, 2])
        truth = interpolate_poses(t_ticks, streams.truth.t, pose)
    ticks = {**dataclasses.asdict(settings), "t0": t_start, "epoch": streams.epoch, "num_ticks": T, **counts}
    return Run(measurements=Measurements(vision_pose, vision_valid, finger_pos, finger_force, contact), truth=truth,
               t=t_run, shape=streams.shape, finger_radius=float(streams.finger_radius),
               settings={**streams.settings, "ticks": ticks}, name=streams.name, streams=streams)


@dataclasses.dataclass(frozen=True)
class Tick:
    """One assembled tick: ``t`` (s, relative to the first tick, as ``Run.t``), its
    ``measurements`` (one tick of :class:`jaxpush.Measurements`) and ``truth`` ((3,) or None)."""

    t: float
    measurements: Measurements
    truth: np.ndarray | None


@dataclasses.dataclass(frozen=True)
class LiveTick:
    """A tick built at the caller's time (:meth:`TickAssembler.tick_at`): ``measurements``
    (one tick of :class:`jaxpush.Measurements`: the held finger positions and forces, the tag
    frame captured on this tick if one came in time), ``late``, the frames captured on an
    earlier tick still in the window as ``(ticks back from the newest earlier tick (0 =
    the previous tick), pose (3,))`` in arrival order, and ``counts`` of this tick's frames:
    ``tag_frames_on_time``, ``tag_frames_superseded`` (replaced on their tick by a later
    capture) and ``tag_frames_too_old`` (captured before the window's oldest tick)."""

    measurements: Measurements
    late: list
    counts: dict


class _Held:
    """One finger field's samples, oldest first, pruned to what the next ticks can still hold."""

    def __init__(self):
        self.t, self.values = [], []

    def push(self, t, value):
        if self.t and not t > self.t[-1]:
            what = "duplicated" if t == self.t[-1] else "out of order"
            raise ValueError(f"timestamp {t!r} is {what} (after {self.t[-1]!r})")
        self.t.append(t)
        self.values.append(value)

    def at(self, tau):
        """The newest value at or before ``tau`` (+ the hold tolerance), dropping older ones."""
        while len(self.t) > 1 and self.t[1] <= tau + HOLD_TOLERANCE_S:
            del self.t[0], self.values[0]
        return self.values[0] if self.t and self.t[0] <= tau + HOLD_TOLERANCE_S else None


class TickAssembler:
    """The ticks of :func:`assemble`, built message by message (live, or replaying a log in
    arrival order): push samples as they arrive, collect the ticks that are final with
    :meth:`ready`, and the rest with :meth:`finish` at the end. Given the same samples, the
    ticks equal ``assemble(streams, settings)`` (its default span; pass ``t_start`` to fix
    the first tick instead).

    A tick is final once every finger's position and force has a sample after it (and the
    truth, with ``truth=True``, a sample at or after it) and no tag frame can still arrive
    for it: with ``tags="capture"``, once a message has arrived more than half a tick plus
    ``max_tag_delay_s`` after it; with ``"arrival"``, once one has arrived after it. So
    capture placement delays the ticks by ``max_tag_delay_s``. Messages of each stream must
    come in time order (tags by arrival); times are seconds on the recording's clock.

    **Live** (:meth:`tick_at`, what :class:`jaxpush.live.LiveEstimator` runs on): ticks at the
    caller's times instead of a fixed grid, each built at once from what has come so far,
    with the same zero-order hold; a frame captured on an earlier tick among the last
    ``window`` is handed back as late (the window smoother puts it in that tick's slot)
    rather than waited for.
    """

    def __init__(self, num_fingers: int, settings: TickSettings = TickSettings(), *, truth: bool = False,
                 t_start: float | None = None, window: int = 1):
        num_fingers = integer_at_least(num_fingers, 1, "TickAssembler: num_fingers")
        if not isinstance(settings, TickSettings):
            raise TypeError(f"TickAssembler: settings must be a TickSettings; got {type(settings).__name__}")
        window = integer_at_least(window, 1, "TickAssembler: window")
        self.num_fingers, self.settings, self._t_start = num_fingers, settings, t_start
        self._live_times = collections.deque(maxlen=window)  # tick_at's ticks in the window, oldest first
        self._fields = {(i, f): _Held() for i in range(num_fingers) for f in ("position", "force")}
        self._truth = _Held() if truth else None
        self._truth_raw = None  # the last raw yaw and the running unwrap correction
        self._firsts = {}
        self._clock = -math.inf  # the latest arrival time seen
        self._frames = []  # tag frames not yet placed: (t_capture, t_arrival, pose)
        self._placed = {}  # tick index -> (key, pose, frames that fell on it)
        self._next = 0  # the next tick to emit
        self.counts = {"tag_frames": 0, "tag_frames_placed": 0, "tag_frames_too_late": 0,
                       "tag_frames_outside_ticks": 0, "tag_frames_superseded": 0}

    # -- input ---------------------------------------------------------------------------

    def push_finger(self, t: float, finger: int, position=None, force=None):
        """A finger sample at ``t`` (s) carrying a ``position`` (2,) m and/or a ``force`` (2,) N."""
        if not (isinstance(finger, (int, np.integer)) and 0 <= finger < self.num_fingers):
            raise ValueError(f"TickAssembler.push_finger: finger index {finger!r} out of range for "
                             f"{self.num_fingers} finger(s)")
        if position is None and force is None:
            raise ValueError("TickAssembler.push_finger: the sample carries neither a position nor a force")
        t = self._time("push_finger", t)
        for field, value in (("position", position), ("force", force)):
            if value is not None:
                value = np.asarray(value, np.float64)
                if value.shape != (2,):
                    raise ValueError(f"TickAssembler.push_finger: {field} must have shape (2,); got {value.shape}")
                self._push(self._fields[finger, field], (finger, field), t, value, f"finger {finger}'s {field}")
        self._clock = max(self._clock, t)

    def push_tag(self, t_capture: float, t_arrival: float, pose):
        """A tag frame captured at ``t_capture`` that arrived at ``t_arrival`` (s), ``pose`` (3,)."""
        t_capture, t_arrival = self._time("push_tag", t_capture), self._time("push_tag", t_arrival)
        if t_arrival < t_capture:
            raise ValueError(f"TickAssembler.push_tag: the frame arrives ({t_arrival!r}) before it was captured "
                             f"({t_capture!r})")
        pose = np.asarray(pose, np.float64)
        if pose.shape != (3,):
            raise ValueError(f"TickAssembler.push_tag: pose must have shape (3,); got {pose.shape}")
        self.counts["tag_frames"] += 1
        if t_arrival - t_capture > self.settings.max_tag_delay_s:
            self.counts["tag_frames_too_late"] += 1
        else:
            self._frames.append((t_capture, t_arrival, pose))
        self._clock = max(self._clock, t_arrival)

    def push_truth(self, t: float, pose):
        """A ground-truth pose (3,) at ``t`` (s) (only with ``truth=True``)."""
        if self._truth is None:
            raise ValueError("TickAssembler.push_truth: this assembler was built without truth=True")
        pose = np.asarray(pose, np.float64).copy()
        if pose.shape != (3,):
            raise ValueError(f"TickAssembler.push_truth: pose must have shape (3,); got {pose.shape}")
        raw = pose[2]
        if self._truth_raw is not None:  # unwrap the yaw as np.unwrap does, one sample at a time
            last, correction = self._truth_raw
            step = raw - last
            wrapped = (step + math.pi) % (2 * math.pi) - math.pi
            if wrapped == -math.pi and step > 0:
                wrapped = math.pi
            if abs(step) >= math.pi:
                correction += wrapped - step
            pose[2] = raw + correction
            self._truth_raw = (raw, correction)
        else:
            self._truth_raw = (raw, 0.0)
        self._push(self._truth, "truth", self._time("push_truth", t), pose, "the truth")

    def _time(self, where, t) -> float:
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"TickAssembler.{where}: timestamp {t!r} is not finite")
        return t

    def _push(self, held, key, t, value, name):
        try:
            held.push(t, value)
        except ValueError as error:
            raise ValueError(f"TickAssembler: {name}: {error}") from None
        self._firsts.setdefault(key, t)

    # -- output --------------------------------------------------------------------------

    @property
    def t_start(self) -> float | None:
        """The first tick's time (s), once known."""
        if self._t_start is None and len(self._firsts) == len(self._fields) + (self._truth is not None):
            self._t_start = max(self._firsts.values())
        return self._t_start

    def _tick_time(self, k) -> float:
        return self.t_start + k / self.settings.rate_hz

    def _final(self, k) -> bool:
        tau = self._tick_time(k)
        if any(not held.t or held.t[-1] <= tau + HOLD_TOLERANCE_S for held in self._fields.values()):
            return False
        if self._truth is not None and self._truth.t[-1] < tau:
            return False
        s = self.settings
        if s.tags == "capture":
            return self._clock > tau + 0.5 / s.rate_hz + s.max_tag_delay_s
        return self._clock > tau

    def _place_frames(self, num_ticks=None):
        """Assign buffered frames to ticks (all of them at the end, ``num_ticks`` known)."""
        s, keep = self.settings, []
        for frame in self._frames:
            t_capture, t_arrival, pose = frame
            if s.tags == "capture":
                k = int(capture_tick(t_capture, self.t_start, s.rate_hz))
                key = t_capture
                due = num_ticks is not None or self._clock > self._tick_time(k) + 0.5 / s.rate_hz + s.max_tag_delay_s
            else:
                k = self._arrival_tick(t_arrival)
                key = t_arrival
                due = num_ticks is not None or self._clock > self._tick_time(k)
            if not due:
                keep.append(frame)
                continue
            if k < self._next or k < 0 or (num_ticks is not None and k >= num_ticks):
                self.counts["tag_frames_outside_ticks"] += 1
                continue
            old = self._placed.get(k)
            if old is not None:
                self.counts["tag_frames_superseded"] += 1
                if old[0] > key:
                    self._placed[k] = (*old[:2], old[2] + 1)
                    continue
            self._placed[k] = (key, pose, 1 if old is None else old[2] + 1)
        self._frames = keep
        if num_ticks is not None:  # frames placed past the last tick are outside it after all
            for k in [k for k in self._placed if k >= num_ticks]:
                n = self._placed.pop(k)[2]
                self.counts["tag_frames_outside_ticks"] += n
                self.counts["tag_frames_superseded"] -= n - 1

    def _arrival_tick(self, t_arrival) -> int:
        """The first tick at or after ``t_arrival`` (0 for frames before the first tick)."""
        k = max(0, int(math.ceil((t_arrival - self.t_start) * self.settings.rate_hz)) - 1)
        while self._tick_time(k) < t_arrival:
            k += 1
        return k

    def _emit(self, k) -> Tick:
        tau, s = self._tick_time(k), self.settings
        pos = np.stack([self._fields[i, "position"].at(tau) for i in range(self.num_fingers)])
        force = np.stack([self._fields[i, "force"].at(tau) for i in range(self.num_fingers)])
        placed = self._placed.pop(k, None)
        contact = None if s.contact_threshold is None else np.linalg.norm(force, axis=-1) >= s.contact_threshold
        truth = None
        if self._truth is not None:
            self._truth.at(tau)
            t, values = self._truth.t[:2], np.stack(self._truth.values[:2])
            truth = np.array([np.interp(tau, t, values[:, j]) for j in range(3)])
        if placed is not None:
            self.counts["tag_frames_placed"] += 1
        tick = Measurements(np.zeros(3) if placed is None else placed[1], placed is not None, pos, force, contact)
        return Tick(k / s.rate_hz, tick, truth)

    def tick_at(self, now: float) -> LiveTick | None:
        """Live: the tick at ``now`` (s, after the previous one), or None while some finger
        field has no sample at or before it. Finger values are held as in :meth:`ready`; each
        buffered frame captured by half a period after ``now`` goes on the tick nearest its
        capture time among the last ``window`` ticks and this one (with ``tags="arrival"``,
        on this tick): this tick's is in the measurements (the latest captured wins), an
        earlier tick's is returned in ``late``, one before them all is counted too old;
        frames captured later wait for their tick."""
        held = [(self._fields[i, "position"].at(now), self._fields[i, "force"].at(now))
                for i in range(self.num_fingers)]
        if any(position is None or force is None for position, force in held):
            return None
        if self._live_times and not now > self._live_times[-1]:
            raise ValueError(f"TickAssembler.tick_at: tick time {now!r} is not after the last one "
                             f"({self._live_times[-1]!r})")
        counts = {"tag_frames_on_time": 0, "tag_frames_superseded": 0, "tag_frames_too_old": 0}
        pose, valid, late, pending = np.zeros(3), False, [], []
        half = 0.5 / self.settings.rate_hz
        for frame in self._frames:
            t_capture, _, frame_pose = frame
            if t_capture > now + half:  # captured after this tick: a later one's
                pending.append(frame)
                continue
            age = self._ticks_back(t_capture, now)
            if self.settings.tags == "arrival" or age == 0:
                counts["tag_frames_superseded"] += valid
                pose, valid = frame_pose, True
                counts["tag_frames_on_time"] += 1
            elif age is None:
                counts["tag_frames_too_old"] += 1
            else:
                late.append((age - 1, frame_pose))
        self._frames = pending
        self._live_times.append(now)
        tick = Measurements.checked_tick(pose, valid, np.stack([p for p, _ in held]), np.stack([f for _, f in held]))
        return LiveTick(tick, late, counts)

    def _ticks_back(self, t_capture: float, now: float) -> int | None:
        """How many ticks before the one at ``now`` ``t_capture`` was captured: 0 for it, k for
        the k-th newest of the window's earlier ticks, None if before the oldest of them."""
        times = list(self._live_times) + [now]
        nearest = int(np.argmin(np.abs(np.asarray(times) - t_capture)))
        if nearest == 0 and len(times) > 1 and t_capture < times[0] - 0.5 * (times[1] - times[0]):
            return None
        return len(times) - 1 - nearest

    def shift_times(self, delta: float) -> None:
        """Add ``delta`` (s) to every time held (samples, buffered frames, the live ticks): the
        same moments on a clock ``delta`` ahead, for a sender whose clock jumped."""
        for held in self._fields.values():
            held.t = [t + delta for t in held.t]
        self._frames = [(t_capture + delta, t_arrival + delta, pose) for t_capture, t_arrival, pose in self._frames]
        self._live_times = collections.deque((t + delta for t in self._live_times), maxlen=self._live_times.maxlen)
        self._clock += delta

    def drop_after(self, t: float) -> int:
        """Live: drop every finger sample and buffered tag frame stamped after ``t`` (s), e.g.
        ones stamped on a wild clock before the first tick; returns how many samples (a
        finger's position and force at one time count as one) and frames were dropped."""
        samples = set()
        for (finger, _), held in self._fields.items():
            keep = sum(ts <= t for ts in held.t)
            samples.update((finger, ts) for ts in held.t[keep:])
            del held.t[keep:], held.values[keep:]
        frames = [frame for frame in self._frames if frame[0] <= t]
        dropped = len(samples) + len(self._frames) - len(frames)
        self._frames = frames
        return dropped

    def forget_before(self, t: float) -> int:
        """Live: forget the finger samples that no tick at or after ``t`` (s) can hold (each
        field keeps its newest sample at or before ``t``) and the buffered tag frames captured
        before ``t``; returns how many frames were forgotten."""
        for held in self._fields.values():
            held.at(t)
        frames = [frame for frame in self._frames if frame[0] >= t]
        forgotten = len(self._frames) - len(frames)
        self._frames = frames
        return forgotten

    def restart_window(self) -> None:
        """Live: forget every tick but the newest, so that frames captured before it count as
        too old (a window restarted at that tick holds no earlier pose)."""
        self._live_times = collections.deque(list(self._live_times)[-1:], maxlen=self._live_times.maxlen)

    def newest_finger_time(self, finger: int) -> float | None:
        """The newest sample time (s) held for ``finger`` (either field), or None."""
        times = [held.t[-1] for (i, _), held in self._fields.items() if i == finger and held.t]
        return max(times, default=None)

    @property
    def newest_frame_capture(self) -> float | None:
        """The newest capture time (s) of the tag frames buffered, or None."""
        return max((frame[0] for frame in self._frames), default=None)

    @property
    def last_tick_time(self) -> float | None:
        """The time of :meth:`tick_at`'s newest tick (s), or None before the first."""
        return self._live_times[-1] if self._live_times else None

    @property
    def frames_pending(self) -> int:
        """Tag frames buffered, not yet on a tick."""
        return len(self._frames)

    @property
    def samples_held(self) -> int:
        """Finger field samples held for the ticks to come."""
        return sum(len(held.t) for held in self._fields.values())

    def ready(self) -> list[Tick]:
        """The ticks that became final since the last call, in order."""
        if self.t_start is None:
            return []
        self._place_frames()
        out = []
        while self._final(self._next):
            out.append(self._emit(self._next))
            self._next += 1
        return out

    def finish(self) -> list[Tick]:
        """The remaining ticks, up to the earliest last sample of any finger field (or the
        truth); call once, after the last message."""
        if self.t_start is None:
            raise ValueError("TickAssembler.finish: some finger field (or the truth) never had a sample")
        out = self.ready()
        lasts = [held.t[-1] for held in self._fields.values()]
        if self._truth is not None:
            lasts.append(self._truth.t[-1])
        T = _num_ticks(self.t_start, min(lasts), self.settings.rate_hz)
        self._place_frames(num_ticks=T)
        while self._next < T:
            out.append(self._emit(self._next))
            self._next += 1
        return out
