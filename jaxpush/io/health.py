"""Sensor-health checks for recorded streams, run before any estimation.

A recording holds timestamped streams, each an ``N x 4`` array ``[t, a, b, c]`` (UNIX
seconds in column 0). :func:`check_streams` inspects every stream and returns the list of
:class:`Fault` it finds; :func:`clean_stream` gives the samples a reader may use. The
checks, with their thresholds in :class:`HealthSettings`:

* **non-finite** values (NaN or inf anywhere in a row);
* **timestamps**: *duplicated* (a sample at exactly the time of an earlier one), *out of
  order* (a sample more than ``reorder_tolerance_s`` earlier than one before it) and *gaps*
  (more than ``max_gap_s`` between consecutive usable samples). A sample that is late by at
  most ``reorder_tolerance_s`` is receive-time jitter, not a fault: the Vicon stream of the
  MIT pushing dataset has one to three such samples per file (up to 1.7 ms back, in hex,
  ellip1 and ellip3 files alike, with pose values that continue smoothly in row order). The
  late sample is dropped and the repair is reported as a note, not a fault;
* **force** streams only (``ft_wrench``):

  - *frozen*: consecutive samples bitwise identical (all of fx, fy, tz) while the pusher
    moves. A live strain-gauge sensor never repeats a float64 reading exactly (the hex,
    ellip1 and ellip3 files: no repeated sample at all); the rect1 files repeat 98-99 % of
    their samples, with runs of 0.4-1.0 s. Flagged when more than
    ``frozen_repeat_fraction`` of the samples taken while the pusher moves faster than
    ``moving_speed`` repeat their predecessor, or a run of identical samples lasts longer
    than ``frozen_max_run_s`` while it moves;
  - *quantised*: fewer than ``min_distinct_fraction`` distinct (fx, fy) values among those
    samples, without long repeats (a stream toggling between a few levels);
  - *implausible jumps*: isolated spikes, samples that differ by more than
    ``max_force_jump`` N (vector norm of fx, fy) from both neighbours. The rect1 files carry
    one to three such spikes of up to 42 N on a flat signal; in the good files the largest
    such deviation is 6 N;
  - *saturated*: a channel's extreme value (its maximum or its minimum) held by at least
    ``saturation_min_samples`` samples while the channel otherwise varies, or any value
    beyond ``force_limit`` when one is given. A sensor pinned at its range repeats the
    limit exactly; a live reading reaches its extreme once.

* **usable samples**: a stream with fewer than two usable samples (finite, with strictly
  increasing timestamps: an entirely NaN stream, or one whose timestamps run backwards or
  never advance) has *too few usable samples*;
* **time overlap**: the streams with at least two usable samples must share a time span
  (from the latest first usable sample to the earliest last one); otherwise there is *no
  time overlap* and no tick can be aligned.

Frozen, quantised, jumping or saturated force, out-of-order timestamps and too few usable
samples spoil a whole stream (``Fault.scope == "stream"``). Non-finite samples and gaps
spoil the ticks that would use them (``scope == "ticks"``); duplicated samples are dropped
(``scope == "samples"``). No time overlap spoils the recording as a whole (``scope ==
"recording"``; ``Fault.stream`` names the stream that starts after another one ends).

None of the checks raises on faulty *values* (NaN, inf, reversed or repeated timestamps,
disjoint streams): they are reported as faults. Only a malformed array (not ``N x 4`` with
``N >= 2``, or not numeric) raises ``ValueError`` naming the stream.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

__all__ = ["SensorFault", "SensorFaultWarning", "Fault", "HealthSettings", "check_streams", "clean_stream",
           "FORCE_STREAMS", "STREAMS"]

STREAMS = ("tip_pose", "ft_wrench", "object_pose")
FORCE_STREAMS = ("ft_wrench",)


class SensorFault(ValueError):
    """A recorded stream is faulty; ``faults`` lists the :class:`Fault` found, ``path`` the file.

    The message names the file, then each fault's stream, kind and detail, then ``note``
    (for instance why masking was not possible) when one is given.
    """

    def __init__(self, path, faults, note: str | None = None):
        self.path = None if path is None else str(path)
        self.faults = list(faults)
        self.note = note
        where = self.path if self.path is not None else "<streams>"
        tail = f" ({note})" if note else ""
        super().__init__(f"{where}: " + "; ".join(f.describe() for f in self.faults) + tail)


class SensorFaultWarning(UserWarning):
    """Issued when a faulty stream is masked (``on_fault="mask"``) instead of raising."""


@dataclasses.dataclass(frozen=True)
class HealthSettings:
    """Thresholds of the sensor-health checks (seconds, metres, newtons). See the module docstring."""

    max_gap_s: float = 0.05
    reorder_tolerance_s: float = 0.002
    moving_speed: float = 0.002
    frozen_repeat_fraction: float = 0.2
    frozen_max_run_s: float = 0.1
    min_distinct_fraction: float = 0.5
    max_force_jump: float = 15.0
    saturation_min_samples: int = 3
    force_limit: float | None = None


@dataclasses.dataclass(frozen=True)
class Fault:
    """One fault in one stream.

    - ``stream``: the array's name (``"ft_wrench"``, ...);
    - ``kind``: ``"non-finite"``, ``"duplicated timestamps"``, ``"out-of-order timestamps"``,
      ``"gap"``, ``"too few usable samples"``, ``"no time overlap"``, ``"frozen"``,
      ``"quantised"``, ``"implausible jumps"`` or ``"saturated"``;
    - ``detail``: what was seen, in words and numbers;
    - ``scope``: what it spoils: ``"stream"`` (all of it), ``"ticks"`` (the ticks that would
      use ``samples`` or fall inside ``intervals``), ``"samples"`` (dropped, harmless) or
      ``"recording"`` (the streams cannot be aligned at all);
    - ``samples``: row indices of the offending samples in the stream as stored;
    - ``intervals``: ``(t_from, t_to)`` UNIX-time spans without usable data (gaps).
    """

    stream: str
    kind: str
    detail: str
    scope: str
    samples: tuple[int, ...] = ()
    intervals: tuple[tuple[float, float], ...] = ()

    def describe(self) -> str:
        return f"stream {self.stream!r}: {self.kind}: {self.detail}"

    def to_dict(self) -> dict[str, Any]:
        return {"stream": self.stream, "kind": self.kind, "detail": self.detail, "scope": self.scope,
                "samples": [int(i) for i in self.samples[:50]], "num_samples": len(self.samples),
                "intervals": [[float(a), float(b)] for a, b in self.intervals]}


MIN_USABLE = 2  # samples a stream needs to be held or interpolated at the ticks


def _as_stream(name, array) -> np.ndarray:
    """``array`` as an ``N x 4`` float64 array; ``ValueError`` naming the stream otherwise."""
    try:
        a = np.asarray(array, dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as e:
        raise ValueError(f"stream {name!r} must be an N x 4 numeric array [t, ., ., .]; it cannot be read as "
                         f"float64 ({e})") from e
    if a.ndim != 2 or a.shape[1] != 4 or a.shape[0] < 2:
        raise ValueError(f"stream {name!r} must be an N x 4 array [t, ., ., .] with N >= 2; got shape {a.shape}")
    return a


def clean_stream(array, settings: HealthSettings = HealthSettings()):
    """Split a stream's rows into usable and not.

    Returns ``(keep, info)``: ``keep`` (N,) bool marks the rows with finite values whose
    timestamps strictly increase (in row order, each later than every kept row before it);
    ``info`` holds the row indices dropped as ``non_finite``, ``duplicated`` (same time as a
    kept row), ``jitter`` (at most ``reorder_tolerance_s`` early) and ``out_of_order`` (more).
    """
    a = np.asarray(array, np.float64)
    finite = np.all(np.isfinite(a), axis=1)
    keep = finite.copy()
    dup, jitter, order = [], [], []
    latest = -np.inf
    t = a[:, 0]
    for i in np.flatnonzero(finite):  # a few hundred to a few thousand rows: a loop is fine
        if t[i] > latest:
            latest = t[i]
            continue
        keep[i] = False
        behind = latest - t[i]
        (dup if behind == 0.0 else jitter if behind <= settings.reorder_tolerance_s else order).append(int(i))
    info = {"non_finite": np.flatnonzero(~finite).tolist(), "duplicated": dup, "jitter": jitter,
            "out_of_order": order}
    return keep, info


def _longest_true_run(mask) -> int:
    if not np.any(mask):
        return 0
    padded = np.concatenate([[False], np.asarray(mask, bool), [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    return int(np.max(edges[1::2] - edges[::2]))


def _pusher_speed(tip, t_query, keep) -> np.ndarray | None:
    """Pusher speed (m/s) at ``t_query`` from a central difference over +-50 ms of the tip track."""
    if tip is None or keep is None or np.count_nonzero(keep) < 2:
        return None
    tt, xy = tip[keep, 0], tip[keep, 1:3]
    h = 0.05
    ahead = np.stack([np.interp(t_query + h, tt, xy[:, k]) for k in range(2)], -1)
    behind = np.stack([np.interp(t_query - h, tt, xy[:, k]) for k in range(2)], -1)
    span = np.clip(t_query + h, tt[0], tt[-1]) - np.clip(t_query - h, tt[0], tt[-1])
    return np.linalg.norm(ahead - behind, axis=-1) / np.where(span > 0, span, np.inf)


def _force_faults(name, a, keep, speed, s: HealthSettings) -> list[Fault]:
    faults = []
    rows = np.flatnonzero(keep)
    w = a[rows]
    if len(w) < 3:
        return faults
    period = float(np.median(np.diff(w[:, 0])))
    moving = np.ones(len(w), bool) if speed is None else speed[rows] > s.moving_speed
    if np.count_nonzero(moving) < 25:  # the pusher hardly moves: judge the whole stream
        moving = np.ones(len(w), bool)
    where = "while the pusher moves" if not moving.all() else "over the whole stream"

    repeat = np.concatenate([[False], np.all(w[1:, 1:] == w[:-1, 1:], axis=1)])
    repeat_moving = repeat & moving
    frac = np.count_nonzero(repeat_moving) / max(np.count_nonzero(moving), 1)
    run_s = _longest_true_run(repeat_moving) * period
    distinct = len(np.unique(w[moving][:, 1:3], axis=0))
    distinct_frac = distinct / np.count_nonzero(moving)
    frozen = frac > s.frozen_repeat_fraction or run_s > s.frozen_max_run_s
    if frozen:
        faults.append(Fault(
            name, "frozen",
            f"{100 * frac:.0f}% of {np.count_nonzero(moving)} samples {where} repeat the previous one exactly, "
            f"longest run {run_s:.2f} s, {distinct} distinct (fx, fy) values",
            "stream", tuple(int(i) for i in rows[repeat_moving])))
    elif distinct_frac < s.min_distinct_fraction:
        faults.append(Fault(name, "quantised",
                            f"only {distinct} distinct (fx, fy) values in {np.count_nonzero(moving)} samples {where}",
                            "stream"))

    f = w[:, 1:3]
    jump = np.minimum(np.linalg.norm(f[1:-1] - f[:-2], axis=1), np.linalg.norm(f[1:-1] - f[2:], axis=1))
    spikes = np.flatnonzero(jump > s.max_force_jump) + 1
    if spikes.size:
        faults.append(Fault(
            name, "implausible jumps",
            f"{spikes.size} isolated spike(s) of up to {jump.max():.1f} N (> {s.max_force_jump:g} N from both "
            f"neighbours within {1e3 * period:.0f} ms)", "stream", tuple(int(i) for i in rows[spikes])))

    if not (frozen or distinct_frac < s.min_distinct_fraction):
        for k, channel in enumerate(("fx", "fy", "tz")):
            x = w[:, 1 + k]
            for label, extreme in (("maximum", x.max()), ("minimum", x.min())):
                pinned = np.flatnonzero(x == extreme)
                if pinned.size >= s.saturation_min_samples and np.ptp(x) > 0:
                    faults.append(Fault(name, "saturated",
                                        f"{channel} pinned at its {label} {extreme:.4g} in {pinned.size} samples",
                                        "stream", tuple(int(i) for i in rows[pinned])))
        if s.force_limit is not None:
            over = np.flatnonzero(np.any(np.abs(w[:, 1:3]) >= s.force_limit, axis=1))
            if over.size:
                faults.append(Fault(name, "saturated", f"{over.size} samples at or beyond the {s.force_limit:g} N limit",
                                    "stream", tuple(int(i) for i in rows[over])))
    return faults


def check_streams(streams, settings: HealthSettings | None = None) -> list[Fault]:
    """Faults found in a recording, without raising.

    ``streams`` maps stream names to ``N x 4`` arrays (the MIT pushing dataset's
    ``tip_pose``, ``ft_wrench``, ``object_pose``, as :func:`jaxpush.io.load_mitpush_arrays`
    returns them; other names get the generic checks only). Returns a list of
    :class:`Fault`, empty for a healthy recording. Malformed arrays raise ``ValueError``.
    """
    s = HealthSettings() if settings is None else settings
    arrays = {name: _as_stream(name, a) for name, a in streams.items()}
    faults: list[Fault] = []
    kept = {}
    for name, a in arrays.items():
        keep, info = clean_stream(a, s)
        kept[name] = keep
        if info["non_finite"]:
            faults.append(Fault(name, "non-finite", f"{len(info['non_finite'])} sample(s) with NaN or inf "
                                f"(first at row {info['non_finite'][0]})", "ticks", tuple(info["non_finite"])))
        if info["duplicated"]:
            faults.append(Fault(name, "duplicated timestamps", f"{len(info['duplicated'])} sample(s) repeat an "
                                f"earlier timestamp (first at row {info['duplicated'][0]})", "samples",
                                tuple(info["duplicated"])))
        if info["out_of_order"]:
            i = info["out_of_order"][0]
            back = float(np.max(a[:i, 0][np.isfinite(a[:i, 0])]) - a[i, 0])
            faults.append(Fault(name, "out-of-order timestamps", f"{len(info['out_of_order'])} sample(s) earlier "
                                f"than a previous one by more than {1e3 * s.reorder_tolerance_s:g} ms (first at row "
                                f"{i}, {1e3 * back:.1f} ms back)", "stream", tuple(info["out_of_order"])))
        t = a[keep, 0]
        dt = np.diff(t)
        gaps = np.flatnonzero(dt > s.max_gap_s)
        if gaps.size:
            faults.append(Fault(name, "gap", f"{gaps.size} gap(s) longer than {1e3 * s.max_gap_s:g} ms "
                                f"(longest {1e3 * dt.max():.0f} ms)", "ticks",
                                intervals=tuple((float(t[g]), float(t[g + 1])) for g in gaps)))
        if t.size < MIN_USABLE:
            faults.append(Fault(name, "too few usable samples", f"{t.size} of {len(a)} sample(s) usable (finite, with "
                                f"strictly increasing timestamps); at least {MIN_USABLE} are needed", "stream"))
    spans = {name: (float(a[kept[name], 0][0]), float(a[kept[name], 0][-1]))
             for name, a in arrays.items() if np.count_nonzero(kept[name]) >= MIN_USABLE}
    if len(spans) >= 2 and not min(b for _, b in spans.values()) > max(a for a, _ in spans.values()):
        apart = {n: [m for m in spans if m != n and not (spans[n][0] < spans[m][1] and spans[m][0] < spans[n][1])]
                 for n in spans}
        fewest = min(len(spans) - 1 - len(v) for v in apart.values())  # overlapping partners of the odd one(s)
        listed = ", ".join(f"{n} {a:.3f}..{b:.3f}" for n, (a, b) in spans.items())
        for n in spans:
            if len(spans) - 1 - len(apart[n]) == fewest:
                faults.append(Fault(n, "no time overlap", f"its usable samples ({spans[n][0]:.3f}..{spans[n][1]:.3f} "
                                    f"UNIX s) share no time with {', '.join(map(repr, apart[n]))}, so the streams have "
                                    f"no common span to put ticks on (usable spans: {listed})", "recording"))
    tip = arrays.get("tip_pose")
    for name in FORCE_STREAMS:
        if name in arrays:
            a = arrays[name]
            speed = _pusher_speed(tip, a[:, 0], kept.get("tip_pose"))
            if speed is not None:
                speed = np.where(np.isfinite(speed), speed, 0.0)
            faults.extend(_force_faults(name, a, kept[name], speed, s))
    return faults
