"""Running the window smoother live: sensor samples pushed as they come, one estimate per tick.

:class:`LiveEstimator` takes finger samples (:meth:`~LiveEstimator.push_finger`) and tag
frames (:meth:`~LiveEstimator.push_tag`) from any thread, and turns them into one
:class:`jaxpush.Measurements` tick per call of :meth:`~LiveEstimator.tick` (or per period
of its own loop, :meth:`~LiveEstimator.start`), built by the library's tick assembler
(:meth:`jaxpush.streams.TickAssembler.tick_at`): each finger's newest position and force at
or before the tick's time (zero-order hold), and the tag frames that arrived since the last
tick. The window smoother (:class:`jaxpush.WindowEstimator`) steps on it, and the
:class:`Estimate` (time, pose, its covariance, the health record) goes to a callback and a
queue.

**Delay compensation** (``tags="capture"``, the default). A tag frame is stamped with its
capture time and usually arrives later (the camera's latency). A frame whose capture time
belongs to the current tick is that tick's; one that belongs to an earlier tick still in
the window is placed in that tick's slot (:func:`jaxpush.solvers.window.insert_tag`), and
the tick's solve re-optimises the whole window with it, so the present pose is corrected as
if the frame had come on time (to the solver's convergence), which a filter cannot do. A
late frame passes the same 8σ outlier gate as one on time, judged against the estimate at
its capture tick (gated frames are counted in ``tag_frames_late_gated``); the one that
confirms a relocalisation (an object moved by hand, seen only through late frames) goes on
the current tick, which relocalises to it (``tag_frames_late_relocalising``). A
frame captured before the window's oldest tick is dropped and counted. A window still
waiting for its first pose (``pose0=None``) starts from the newest late frame, put on the
current tick (counted in ``tag_frames_started``). ``tags="arrival"``
puts every frame on the first tick after it arrived instead (no compensation).

**Bad input never stops the loop.** A sample with a finger index out of range, values that
are not finite or of the wrong shape, or a timestamp that is not finite, goes backwards on
its stream or lies far ahead of the newest time seen (tick, finger sample or tag capture),
is dropped and counted in
:attr:`LiveEstimator.counts` (also in every estimate's ``health``); the tick goes on with
what it has. Times are seconds on the caller's clock (``time.monotonic`` for the loop).

**Ticks that stop.** A tick more than :data:`STALL_S` after the previous one (the caller
stopped ticking while the object may have moved further than one tick's motion model can
bridge) restarts the window from the next tag frame captured at or after that tick, this
tick's or a late one (frames captured before it count in ``tag_frames_too_old``): the
estimates are stale (``fresh`` false) until then; counted in ``tick_stalls`` and the health
record's ``resets``.
"""

from __future__ import annotations

import dataclasses
import math
import queue
import threading
import time
import warnings

import jax
import numpy as np

from jaxpush.measurements import Measurements
from jaxpush.streams import TickAssembler, TickSettings
from jaxpush.solvers.window import (TAG_GATED, TAG_PLACED, TAG_RELOCALISES, TAG_TOO_OLD, WindowEstimator, WindowState,
                                    host_health, insert_tag)

PLACEMENTS = ("capture", "arrival")
TIMING_KEPT = 200_000  # the loop's per-tick timings kept (33 min at 100 Hz; 4.8 MB, allocated at once)
MAX_AHEAD_S = 1.0  # a sample stamped further than this after the newest tick or sample is dropped (clock jump)
MAX_TICK_GAP_S = 5.0  # a tick further than this after the newest sample is refused (a wild tick time)
STALL_S = 0.25  # a tick further than this after the previous one restarts the window (ticks stopped)
_LATE_COUNTERS = {TAG_PLACED: "tag_frames_late_placed", TAG_TOO_OLD: "tag_frames_too_old",
                  TAG_GATED: "tag_frames_late_gated", TAG_RELOCALISES: "tag_frames_late_relocalising"}
DEADLINE_S = 0.010  # a tick finished later than this after it was due missed its deadline
COUNTERS = ("ticks", "finger_samples", "tag_frames", "truth_samples", "tag_frames_on_time", "tag_frames_late_placed",
            "tag_frames_started", "tag_frames_too_old", "tag_frames_late_gated", "tag_frames_late_relocalising",
            "tag_frames_superseded", "bad_finger_index", "bad_values", "bad_timestamps", "out_of_order", "too_far_ahead",
            "estimates_dropped", "ticks_skipped", "deadlines_missed", "clock_jumps", "ticks_waiting_for_fingers",
            "callback_errors", "tick_stalls")


@dataclasses.dataclass(frozen=True)
class Estimate:
    """One tick's output: ``t`` (s, the caller's clock), ``pose`` (3,) (m, m, rad), its marginal
    ``covariance`` (3, 3) (m², m·rad, rad²), ``health``: the window's health record
    (:class:`jaxpush.solvers.health.Health` fields as Python values; ``fresh`` False while
    the window waits for its first tag and after a rejected tick) with the live counters,
    and ``measurements``: the tick the window stepped on (one tick of
    :class:`jaxpush.Measurements`: the held finger positions (F, 2) m and forces (F, 2) N,
    the tag frame captured on this tick if one came in time; late frames are not in it)."""

    t: float
    pose: np.ndarray
    covariance: np.ndarray
    health: dict
    measurements: Measurements


def _array(value, n: int):
    """``value`` as a finite float64 array of shape (n,), or None."""
    try:
        value = np.asarray(value, np.float64)
    except (TypeError, ValueError):
        return None
    return value if value.shape == (n,) and np.all(np.isfinite(value)) else None


class _Rows:
    """The newest ``capacity`` rows of ``width`` floats, in memory allocated once (a ring), so
    that a loop running for hours keeps its resident memory flat."""

    def __init__(self, capacity: int, width: int):
        self._rows = np.full((capacity, width), np.nan)
        self._count = 0

    def append(self, row):
        self._rows[self._count % len(self._rows)] = row
        self._count += 1

    def __len__(self) -> int:
        return min(self._count, len(self._rows))

    def __array__(self, dtype=None, copy=None):
        """The rows kept, oldest first (len × width)."""
        n, start = len(self), self._count % len(self._rows)
        rows = self._rows[:n] if n < len(self._rows) else np.roll(self._rows, -start, axis=0)
        return rows if dtype is None else rows.astype(dtype)


class LiveEstimator:
    """The window smoother fed sample by sample (module docstring).

    Args:
        shape, params: the object's :class:`jaxpush.Shape` and the :class:`jaxpush.Params`.
        num_fingers: fingers reported (indices 0..num_fingers−1).
        size, iterations: the window (:class:`jaxpush.WindowEstimator`).
        rate_hz: ticks per second of :meth:`start`'s loop.
        tags: ``"capture"`` (delay compensation) or ``"arrival"``.
        pose0: the initial pose (3,), or None to wait for the first tag frame.
        callback: called with every :class:`Estimate` (from the ticking thread).
        queue_size: the :attr:`estimates` queue's bound; when full, the oldest is dropped
            (counted in ``estimates_dropped``); 0: no queue (:attr:`estimates` is None).
        clock: the loop's clock (s); it may return None while the time is not known yet (a
            server before the sender's first message), and the loop does not tick then.
        journal: None, or an object whose ``finger``, ``tag`` and ``truth`` methods are called
            with each push's arguments and ``dropped`` (None: kept, else the counter it went
            to), ``counted`` with :meth:`count`'s, ``shifted`` with :meth:`shift_clock`'s and
            ``tick`` with each tick's time, in the order they are handled (under the estimator's lock): what
            :class:`jaxpush.live.recording.Recorder` writes, so that a session can be re-run.
        extra_counters: names of counters the caller increments with :meth:`count` (e.g.
            refused wire messages); they are in every estimate's ``health``.
    """

    def __init__(self, shape, params, *, num_fingers: int = 2, size: int = 200, iterations: int = 2,
                 rate_hz: float = 100.0, tags: str = "capture", pose0=None, callback=None, queue_size: int = 1000,
                 clock=time.monotonic, journal=None, extra_counters=()):
        if tags not in PLACEMENTS:
            raise ValueError(f"LiveEstimator: tags must be one of {PLACEMENTS}; got {tags!r}")
        if not (isinstance(num_fingers, int) and num_fingers >= 1):
            raise ValueError(f"LiveEstimator: num_fingers must be an integer >= 1; got {num_fingers!r}")
        if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"LiveEstimator: rate_hz must be a positive number; got {rate_hz!r}")
        self.window = WindowEstimator(shape, params, size=size, iterations=iterations)
        self.num_fingers, self.rate_hz, self.placement = num_fingers, float(rate_hz), tags
        self.callback, self.clock = callback, clock
        self.estimates: queue.Queue | None = queue.Queue(maxsize=queue_size) if queue_size else None
        self.counts = {name: 0 for name in (*COUNTERS, *extra_counters)}
        self.journal = journal
        self.timing = _Rows(TIMING_KEPT, 3)  # the loop's ticks: (due, finished, latest arrival)
        self._latest_arrival = math.nan  # the clock when the last sample was kept
        self._state = self.window.init(pose0, num_fingers=num_fingers)
        self._started = pose0 is not None  # the window has its first pose
        self._health = {}  # the window's health record after the last tick
        # the ticks: held finger values and tag frames on their capture tick (no frame is too
        # late to place while its tick is in the window, so no arrival limit)
        self._ticks = TickAssembler(num_fingers, TickSettings(self.rate_hz, tags, max_tag_delay_s=math.inf),
                                    window=size)
        self._last_finger_t = [None] * num_fingers  # each finger's newest kept sample time
        self._last_tag_capture = -math.inf
        self.last_callback_error = None  # the callback's last exception, in words
        self._lock = threading.Lock()
        self._thread = None
        self._stop = threading.Event()

    # -- input (any thread) -------------------------------------------------------------

    def push_finger(self, t: float, finger: int, position=None, force=None) -> bool:
        """A finger sample at ``t`` (s): ``position`` (2,) m and ``force`` (2,) N (world frame;
        either may be None to keep that field's last value). Returns whether it was kept."""
        with self._lock:
            why = self._finger(t, finger, position, force)
            return self._handled("finger", why, "finger_samples", t, finger, position, force)

    def push_tag(self, t_capture: float, pose) -> bool:
        """A tag frame (pose (3,) m, m, rad) captured at ``t_capture`` (s), arriving now.
        Returns whether it was kept (frames of a stream come in capture order)."""
        with self._lock:
            why = self._tag(t_capture, pose)
            return self._handled("tag", why, "tag_frames", t_capture, pose)

    def push_truth(self, t: float, pose) -> bool:
        """A ground-truth pose (3,) at ``t`` (s), e.g. from motion capture: not used by the
        estimate, only checked, counted and passed to the journal (for recording)."""
        with self._lock:
            why = "bad_values" if _array(pose, 3) is None else self._time(t)[1]
            return self._handled("truth", why, "truth_samples", t, pose)

    def count(self, counter: str, data: bytes | None = None, n: int = 1) -> None:
        """Add ``n`` to ``counter`` (one of :data:`COUNTERS` or ``extra_counters``), e.g. for
        messages refused upstream (their bytes, ``data``, go to the journal)."""
        if counter not in self.counts:
            raise ValueError(f"LiveEstimator.count: no counter {counter!r}; the counters are {sorted(self.counts)} "
                             "(name new ones in extra_counters)")
        with self._lock:
            if self.journal is not None:
                self.journal.counted(counter, data, n)
            self.counts[counter] += n

    def shift_clock(self, delta: float, move_clock=None) -> None:
        """The caller's clock jumped by ``delta`` (s; later ticks and samples are stamped
        ``delta`` later than before for the same moment): every time held moves with it, so
        the window goes on without a gap or a freeze. Counted in ``clock_jumps``.
        ``move_clock``, if given, is called under the same lock, so that the loop's clock
        (:attr:`clock`) moves with the times: no tick sees one without the other."""
        delta = float(delta)
        if not math.isfinite(delta):
            raise ValueError(f"LiveEstimator.shift_clock: delta must be finite; got {delta!r}")
        with self._lock:
            if self.journal is not None:
                self.journal.shifted(delta)
            self._ticks.shift_times(delta)
            self._last_finger_t = [None if t is None else t + delta for t in self._last_finger_t]
            self._last_tag_capture += delta
            self.counts["clock_jumps"] += 1
            if move_clock is not None:
                move_clock()

    def _handled(self, kind, why, kept_counter, *args) -> bool:
        """Count a push (kept, or dropped for ``why``) and tell the journal."""
        if self.journal is not None:
            getattr(self.journal, kind)(*args, dropped=why)
        self.counts[why or kept_counter] += 1
        if why is None and kind != "truth":
            self._latest_arrival = time.monotonic()
        return why is None

    def _finger(self, t, finger, position, force) -> str | None:
        """Keep a finger sample; None, or the counter it is dropped to."""
        if isinstance(finger, bool) or not isinstance(finger, (int, np.integer)) or \
                not 0 <= finger < self.num_fingers:
            return "bad_finger_index"
        values = [None if v is None else _array(v, 2) for v in (position, force)]
        if any(v is None and raw is not None for v, raw in zip(values, (position, force))):
            return "bad_values"
        t, why = self._time(t)
        if why:
            return why
        last = self._last_finger_t[finger]
        if last is not None and t <= last:
            return "out_of_order"
        if last is None and (values[0] is None or values[1] is None):  # the first sample must carry both
            return "bad_values"
        self._last_finger_t[finger] = t
        if values[0] is not None or values[1] is not None:  # (a sample of neither keeps both held)
            self._ticks.push_finger(t, int(finger), position=values[0], force=values[1])
        last_tick = self._ticks.last_tick_time
        if last_tick is not None and t > last_tick + MAX_AHEAD_S:
            # the ticks stall while samples come: keep what a tick a second back could still
            # use, so the buffers stay bounded (the frames forgotten were too old for the window)
            self.counts["tag_frames_too_old"] += self._ticks.forget_before(t - MAX_AHEAD_S)
        return None

    def _tag(self, t_capture, pose) -> str | None:
        pose = _array(pose, 3)
        if pose is None:
            return "bad_values"
        t, why = self._time(t_capture)
        if why:
            return why
        if t <= self._last_tag_capture:
            return "out_of_order"
        self._last_tag_capture = t
        self._ticks.push_tag(t, t, pose)
        return None

    def _time(self, t):
        """``(t as a float, None)``, or ``(None, the counter)`` for a time that is not finite or
        lies more than :data:`MAX_AHEAD_S` after the newest tick or kept sample (a stream that
        goes on while the ticks stall is kept). Text and booleans are not times (``"0.02"``,
        ``True``: a caller's bug, not a stamp)."""
        try:
            t = math.nan if isinstance(t, (bool, str, bytes)) else float(t)
        except (TypeError, ValueError):
            t = math.nan
        if not math.isfinite(t):
            return None, "bad_timestamps"
        newest = max((s for s in (self._ticks.last_tick_time, self._newest_finger_t()) if s is not None), default=None)
        newest = self._last_tag_capture if newest is None else max(newest, self._last_tag_capture)
        if newest is not None and newest > -math.inf and t > newest + MAX_AHEAD_S:
            return None, "too_far_ahead"
        return t, None

    def _newest_finger_t(self) -> float | None:
        """The newest finger sample time (s) of any finger, or None before any sample."""
        return max((t for t in self._last_finger_t if t is not None), default=None)

    # -- ticking -----------------------------------------------------------------------

    def tick(self, now: float) -> Estimate | None:
        """Run one tick at ``now`` (s): build it from the samples so far, place late tag
        frames, step the window; returns the :class:`Estimate` (also given to the callback
        and the queue), or None before every finger has reported."""
        with self._lock:
            estimate = self._tick(now)
        if estimate is not None:
            self._publish(estimate)
        return estimate

    def _tick(self, now: float) -> Estimate | None:
        """:meth:`tick`'s work, under the lock; the estimate is published by the caller."""
        if self.journal is not None:
            self.journal.tick(now)
        last = self._ticks.last_tick_time
        newest = self._newest_finger_t()
        try:
            now = float(now)
        except (TypeError, ValueError):
            now = math.nan
        if (not math.isfinite(now) or (last is not None and not now > last)
                or (newest is not None and now > newest + MAX_TICK_GAP_S)):
            self.counts["bad_timestamps"] += 1
            return None
        if newest is not None and newest > now + MAX_AHEAD_S or self._last_tag_capture > now + MAX_AHEAD_S:
            self._drop_ahead_of(now + MAX_AHEAD_S)
        built = self._ticks.tick_at(now)
        if built is not None and last is not None and now - last > STALL_S and self._started:
            # the object moved unseen by the motion model: start again from the next tag frame
            self._state, self._started = self.window.restart(self._state), False
            self.counts["tick_stalls"] += 1
            # frames captured before the stall are of a pose the restarted window no longer holds
            self._ticks.restart_window()
            self.counts["tag_frames_too_old"] += len(built.late)
            built.late.clear()
        if built is None:  # some finger has not reported yet (silent_fingers says which)
            self.counts["ticks_waiting_for_fingers"] += newest is not None
            return None
        for name, n in built.counts.items():
            self.counts[name] += n
        tick, late, state = built.measurements, built.late, self._state
        if late and not bool(tick.vision_valid) and not self._started:
            # a window waiting for its first pose starts from the newest late frame, on this tick
            tick = Measurements.checked_tick(late.pop()[1], True, tick.finger_pos, tick.finger_force)
            self.counts["tag_frames_started"] += 1
        for age, pose in late:
            state, outcome = insert_tag(self.window.params, self.window.shape, state, age, pose, self.window.recovery)
            outcome = int(outcome)
            if outcome == TAG_RELOCALISES and not bool(tick.vision_valid):
                # the frame that confirms a relocalisation goes on this tick, whose step relocalises to it
                tick = Measurements.checked_tick(pose, True, tick.finger_pos, tick.finger_force)
            self.counts[_LATE_COUNTERS[outcome]] += 1
        state, pose, covariance = self.window.step_with_covariance(state, tick)
        self._state = state
        self.counts["ticks"] += 1
        health = host_health(state)
        self._started = health.pop("started")
        self._health = health
        estimate = Estimate(float(now), np.asarray(pose), np.asarray(covariance), {**health, **self.counts}, tick)
        return estimate

    def _drop_ahead_of(self, limit: float) -> None:
        """Drop, as :meth:`_time` would have with this tick in place, the samples kept before
        it that lie after ``limit`` (s): a stream's first samples stamped on a wild clock
        (judged before the first tick only against each other) would otherwise hold every later
        sample of it out of order."""
        self.counts["too_far_ahead"] += self._ticks.drop_after(limit)
        self._last_finger_t = [self._ticks.newest_finger_time(f) if t is not None and t > limit else t
                               for f, t in enumerate(self._last_finger_t)]
        if self._last_tag_capture > limit:
            newest = self._ticks.newest_frame_capture
            self._last_tag_capture = -math.inf if newest is None else newest

    def _publish(self, estimate: Estimate):
        if self.callback is not None:
            try:
                self.callback(estimate)
            except Exception as error:  # the caller's code: counted and kept, the loop goes on
                with self._lock:
                    self.counts["callback_errors"] += 1
                    first = self.last_callback_error is None
                    self.last_callback_error = f"{type(error).__name__}: {error}"
                if first:
                    warnings.warn(f"LiveEstimator: the callback raised {self.last_callback_error}; the loop goes on "
                                  "(counted in callback_errors, the last in last_callback_error)", RuntimeWarning,
                                  stacklevel=2)
        if self.estimates is None:
            return
        try:
            self.estimates.put_nowait(estimate)
        except queue.Full:
            try:
                self.estimates.get_nowait()
            except queue.Empty:
                pass
            self.counts["estimates_dropped"] += 1
            self.estimates.put_nowait(estimate)

    # -- the loop ----------------------------------------------------------------------

    def start(self) -> "LiveEstimator":
        """Tick every ``1 / rate_hz`` s (of ``time.monotonic``; each tick at :attr:`clock`'s
        time) in a thread of its own until :meth:`stop`.
        A tick that finishes more than :data:`DEADLINE_S` after it was due is counted in
        ``deadlines_missed``; when the loop falls a whole period behind, the ticks missed are
        counted in ``ticks_skipped`` and the schedule moves on (ticks are never bunched to
        catch up). Each tick's (due, finished, arrival of the newest sample, NaN when none came
        since the tick before) times are kept in
        :attr:`timing` (:func:`timing_summary`), on ``time.monotonic``."""
        if self._thread is not None:
            raise RuntimeError("LiveEstimator.start: already running")
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, name="jaxpush-live", daemon=True)
        self._thread.start()
        return self

    def _loop(self):
        period = 1.0 / self.rate_hz
        due, last_arrival = time.monotonic(), math.nan
        while not self._stop.is_set():
            wait = due - time.monotonic()
            if wait > 0 and self._stop.wait(wait):
                break
            arrival = self._latest_arrival if self._latest_arrival != last_arrival else math.nan
            last_arrival = self._latest_arrival
            with self._lock:  # the clock read and the tick together: a clock shift comes before or after both
                now = self.clock()
                estimate = None if now is None else self._tick(now)
            if estimate is not None:
                self._publish(estimate)
            finished = time.monotonic()
            if finished > due + DEADLINE_S:
                self.count("deadlines_missed")
            self.timing.append((due, finished, arrival))
            due += period
            behind = int((finished - due) // period)
            if behind > 0:  # whole periods late: skip those ticks, never bunch them to catch up
                self.count("ticks_skipped", n=behind)
                due += behind * period

    def stop(self, timeout: float = 5.0):
        """Stop the loop and wait for its thread (``RuntimeError`` if it does not end in ``timeout`` s)."""
        if self._thread is None:
            return
        self._stop.set()
        self._thread.join(timeout)
        if self._thread.is_alive():
            raise RuntimeError(f"LiveEstimator.stop: the loop did not end within {timeout} s")
        self._thread = None

    def __enter__(self) -> "LiveEstimator":
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    @property
    def health(self) -> dict:
        """The counters, with the window's health record after the last tick (as in every
        estimate's ``health``)."""
        with self._lock:
            return {**self._health, **self.counts}

    @property
    def silent_fingers(self) -> list[int]:
        """The fingers that have not sent a sample with both a position and a force yet: while
        any has, no tick can be built (``ticks_waiting_for_fingers`` counts the ticks that
        waited after another finger had reported, e.g. a ``num_fingers`` larger than the
        sender's)."""
        with self._lock:
            return [i for i, t in enumerate(self._last_finger_t) if t is None]

    @property
    def state(self) -> WindowState:
        """The window's state after the last tick (its poses, prior and health)."""
        with self._lock:
            return self._state

    def report(self) -> dict:
        """What a soak watches, read together under the lock: ``ticks``, and the lengths of
        everything that queues: ``frames_pending`` (tag frames waiting for their tick),
        ``finger_samples_held`` and ``timing_rows`` (per-tick timings kept)."""
        with self._lock:
            return {"ticks": self.counts["ticks"], "frames_pending": self._ticks.frames_pending,
                    "finger_samples_held": self._ticks.samples_held, "timing_rows": len(self.timing)}

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()


def timing_summary(timing) -> dict:
    """The loop's tick times (:attr:`LiveEstimator.timing`) summed up: ``ticks``,
    ``missed_deadline_fraction`` (finished later than :data:`DEADLINE_S` after due),
    ``p50_ms``/``p99_ms``/``max_ms`` of the latency from the newest sample's arrival to the
    estimate (over the ticks that had a new sample), and ``late_p99_ms``/``late_max_ms``: how long after due the ticks finished."""
    rows = np.asarray(timing, np.float64).reshape(-1, 3)
    due, finished, arrival = rows.T
    latency = (finished - arrival)[np.isfinite(arrival)] * 1e3
    late = (finished - due) * 1e3
    q = (lambda a, p: float(np.percentile(a, p)) if a.size else math.nan)
    return {"ticks": int(len(rows)), "missed_deadline_fraction": float(np.mean(late > DEADLINE_S * 1e3))
            if len(rows) else math.nan, "p50_ms": q(latency, 50), "p99_ms": q(latency, 99),
            "max_ms": float(latency.max()) if latency.size else math.nan, "late_p99_ms": q(late, 99),
            "late_max_ms": float(late.max()) if late.size else math.nan}


def warm_up(estimator: LiveEstimator) -> None:
    """Compile the step (with its covariance) and the late-frame placement before the first
    real tick (on a copy of the state: the estimator is unchanged)."""
    state = estimator.state
    F = estimator.num_fingers
    tick = Measurements(np.zeros(3), False, np.zeros((F, 2)), np.zeros((F, 2)))
    stepped, _, covariance = estimator.window.step_with_covariance(state, tick)
    jax.block_until_ready((covariance, insert_tag(estimator.window.params, estimator.window.shape, stepped, 0,
                                                  np.zeros(3), estimator.window.recovery)))
