"""``jaxpush replay``: play a log's sensor streams into a running ``jaxpush serve`` in real time.

Every finger sample is sent at its time, every tag frame at its *arrival* time (stamped with
its capture time), the ground truth (when the log has it) at its time, in that merged order
and as wire messages (:mod:`jaxpush.live.wire`). Times are moved onto the replayer's monotonic
clock and divided by ``speed``: the server sees the log as if a robot were running it now.
"""

from __future__ import annotations

import time

import numpy as np

try:
    import zmq
except ImportError as error:  # an optional dependency
    raise ImportError('jaxpush.live.replay needs pyzmq: pip install "jaxpush[live]" (or pip install pyzmq)') from error

from jaxpush.live import wire
from jaxpush.streams import Streams

LEAD_S = 0.2  # the first message goes this long after the call (the connection settles)
CONNECT_S = 2.0  # how long a server has to accept the connection


def messages(streams: Streams) -> list[tuple[float, bytes]]:
    """``(send time s, wire message)`` for every sample of ``streams``, in send order (log clock)."""
    out = []
    f = streams.fingers
    for t, i, p, force, has_p, has_f in zip(f.t, f.finger, f.position, f.force, f.has_position, f.has_force):
        out.append((t, 0, (wire.FINGERS, t, int(i), p if has_p else None, force if has_f else None)))
    for capture, arrival, pose in zip(streams.tags.t_capture, streams.tags.t_arrival, streams.tags.pose):
        out.append((arrival, 1, (wire.TAG, capture, pose)))
    if streams.truth is not None:
        for t, pose in zip(streams.truth.t, streams.truth.pose):
            out.append((t, 2, (wire.TRUTH, t, pose)))
    out.sort(key=lambda m: (m[0], m[1]))
    return [(float(t), fields) for t, _, fields in out]


def _encode(fields, t0: float, c0: float, speed: float) -> bytes:
    moved = lambda t: c0 + (float(t) - t0) / speed  # noqa: E731
    if fields[0] == wire.FINGERS:
        return wire.finger(moved(fields[1]), fields[2], fields[3], fields[4])
    return wire.pose(fields[0], moved(fields[1]), fields[2])


def replay(streams: Streams, to: str = "tcp://127.0.0.1:5555", *, speed: float = 1.0, clock=time.monotonic,
           limit_s: float | None = None) -> dict:
    """Send ``streams`` to the server at ``to`` in real time (÷ ``speed``); returns counts
    (``sent``, ``late_ms_max``: how far behind schedule a send went). ``limit_s`` stops after
    that many seconds of the log. Blocks until done; the socket flushes before it closes.
    ``ConnectionError`` when no server accepts the connection within :data:`CONNECT_S` s, or
    when it goes away before the last message."""
    if not (speed > 0 and np.isfinite(speed)):
        raise ValueError(f"replay: speed must be a positive number; got {speed!r}")
    plan = messages(streams)
    if not plan:
        return {"sent": 0, "late_ms_max": 0.0}
    t0 = plan[0][0]
    if limit_s is not None:
        plan = [m for m in plan if m[0] - t0 <= limit_s]
    context = zmq.Context()
    socket = context.socket(zmq.PUSH)
    socket.setsockopt(zmq.LINGER, 5000)
    socket.setsockopt(zmq.SNDHWM, 100_000)
    socket.setsockopt(zmq.IMMEDIATE, 1)  # queue only for a connected server: none is an error, not a silent queue
    late, sent = 0.0, 0
    try:
        socket.connect(to)
        if not socket.poll(int(CONNECT_S * 1e3), zmq.POLLOUT):
            raise ConnectionError(f"replay: no server at {to} (none accepted the connection within {CONNECT_S:g} s)")
        c0 = clock() + LEAD_S
        for t, fields in plan:
            due = c0 + (t - t0) / speed
            wait = due - clock()
            if wait > 0:
                time.sleep(wait)
            else:
                late = max(late, -wait)
            try:
                socket.send(_encode(fields, t0, c0, speed), zmq.NOBLOCK)
            except zmq.Again:
                raise ConnectionError(f"replay: the server at {to} went away after {sent} messages") from None
            sent += 1
    finally:
        socket.close()
        context.term()
    return {"sent": len(plan), "late_ms_max": 1e3 * late}
