"""``jaxpush serve``: the live estimator behind two ZeroMQ sockets, for robot processes in
any language.

A :class:`Server` binds a PULL socket for sensor messages and a PUB socket for estimates
(the wire schema, :mod:`jaxpush.live.wire`). One thread receives, decodes and pushes the
messages into a :class:`jaxpush.live.LiveEstimator`; the estimator's own loop ticks at
``rate_hz`` and publishes each estimate (and hands it to the recorder and the live view).

**Clocks.** Messages carry the sender's clock, whatever its origin (0 at boot, UNIX time,
hours ahead of or behind the server). The server maps it onto its own monotonic clock by the
offset (arrival − timestamp): the median over the last :data:`SYNC_SAMPLES` finger messages
the estimator kept (so one wild timestamp does not move it, and a refused message never
does). Nothing ticks before the first finger message (the sender's clock is unknown until
then); the ticks' clock never runs backwards. A sender clock that jumps (by more than
:data:`JUMP_S`, forward or back) is seen in :data:`JUMP_CONFIRM` finger messages in a row
and re-synchronised: the estimator's times move with it (``clock_jumps`` in the health
record) and it goes on. Ticks and estimates are on the sender's clock. Estimates go to the PUB socket, the recorder and the view (no queue).

**Bad messages never stop the loop.** Bytes that are not JSON, an unknown schema version or
topic, malformed fields: refused and counted (``wire_*`` counters); NaN values, a finger
index out of range, timestamps backwards or far ahead: dropped and counted by the
estimator; a flood beyond ``max_messages_per_s`` (a token bucket with a tenth of a second's
burst): received and dropped, counted in ``flood_dropped``. Every counter is in each
estimate's ``health``.
"""

from __future__ import annotations

import collections
import statistics
import sys
import threading
import time

try:
    import zmq
except ImportError as error:  # an optional dependency
    raise ImportError('jaxpush.live.server needs pyzmq: pip install "jaxpush[live]" (or pip install pyzmq)') from error

from jaxpush.live import wire
from jaxpush.live.estimator import LiveEstimator, warm_up
from jaxpush.live.recording import Recorder

SYNC_SAMPLES = 64  # finger messages whose delay sets the clock offset (their median)
JUMP_S = 1.0  # a finger message this far off the clock map (s) may mean the sender's clock jumped
JUMP_CONFIRM = 3  # consecutive such messages, agreeing with each other within JUMP_S, confirm a jump
BATCH = 500  # messages handled per pass before the flood counter is flushed
COUNTERS = (*wire.REASONS, "flood_dropped", "receive_errors", "recording_failed")


class _Bucket:
    """A token bucket: ``rate`` tokens per second, at most ``rate / 10`` held."""

    def __init__(self, rate: float, clock):
        self.rate, self.clock = float(rate), clock
        self.capacity = max(1.0, rate / 10)
        self.tokens, self.last = self.capacity, clock()

    def take(self) -> bool:
        now = self.clock()
        self.tokens = min(self.capacity, self.tokens + (now - self.last) * self.rate)
        self.last = now
        if self.tokens >= 1:
            self.tokens -= 1
            return True
        return False


class Server:
    """The live estimator served on ZeroMQ (module docstring).

    Args:
        shape, params: the object's :class:`jaxpush.Shape` and :class:`jaxpush.Params`.
        finger_radius: m (written to the recording).
        num_fingers, size, iterations, rate_hz, tags, pose0: the :class:`LiveEstimator`'s.
        sensors, estimates: the endpoints to bind (``tcp://127.0.0.1:0`` picks a free port;
            :attr:`sensors_endpoint` and :attr:`estimates_endpoint` tell which).
        record: an ``.mcap`` path to record the session to (:mod:`jaxpush.live.recording`), or None.
        view: a :class:`jaxpush.live.view.LiveView` (or anything with ``show`` and ``close``)
            given every estimate, or None.
        max_messages_per_s: the flood limit.
    """

    def __init__(self, shape, params, *, finger_radius: float, num_fingers: int = 2, size: int = 200,
                 iterations: int = 2, rate_hz: float = 100.0, tags: str = "capture", pose0=None,
                 sensors: str = "tcp://127.0.0.1:5555", estimates: str = "tcp://127.0.0.1:5556", record=None,
                 view=None, max_messages_per_s: float = 20_000.0):
        if not (max_messages_per_s > 0):
            raise ValueError(f"Server: max_messages_per_s must be > 0; got {max_messages_per_s!r}")
        self._offset = 0.0  # server monotonic − sender clock (s), 0 before the first finger message
        self._delays = collections.deque(maxlen=SYNC_SAMPLES)  # empty until a finger message is kept
        self._jump = []  # delays of the consecutive finger messages off the clock map
        self._last_clock = -float("inf")
        self.recorder = None if record is None else Recorder(
            record, shape=shape, params=params, finger_radius=finger_radius, num_fingers=num_fingers, size=size,
            iterations=iterations, rate_hz=rate_hz, tags=tags, pose0=pose0, clock=self.sender_clock,
            extra_counters=COUNTERS)
        self.view = view
        self.estimator = LiveEstimator(shape, params, num_fingers=num_fingers, size=size, iterations=iterations,
                                       rate_hz=rate_hz, tags=tags, pose0=pose0, callback=self._publish,
                                       queue_size=0, clock=self._tick_clock, journal=self.recorder,
                                       extra_counters=COUNTERS)
        self._endpoints = (sensors, estimates)
        self._bucket = _Bucket(max_messages_per_s, time.monotonic)
        self._context = self._pull = self._pub = self._thread = None
        self._stop = threading.Event()
        self.received = 0

    # -- clocks ---------------------------------------------------------------------------

    def sender_clock(self) -> float:
        """Now on the sender's clock (s); the server's monotonic clock before the first finger
        message."""
        return time.monotonic() - self._offset

    def _tick_clock(self) -> float | None:
        """:meth:`sender_clock` for the ticks, or None before the first finger message (the
        sender's clock is not known: no tick, nothing published). Increasing even while the
        offset grows (then ticks are 1 µs apart until the clock catches up, a tick or two)."""
        if not self._delays:
            return None
        self._last_clock = max(self.sender_clock(), self._last_clock + 1e-6)
        return self._last_clock

    def _resync(self, arrival: float, stamp: float):
        self._delays.append(arrival - stamp)
        self._offset = statistics.median(self._delays)

    def _watch_clock(self, arrival: float, stamp: float):
        """A finger message's delay against the clock map: :data:`JUMP_CONFIRM` in a row more
        than :data:`JUMP_S` off it, and agreeing with each other, are a jump of the sender's
        clock (forward or back): the estimator's times and the map move by it together, and
        the messages from then on are kept again."""
        if not self._delays:  # nothing to be off yet
            return
        delay = arrival - stamp
        if abs(delay - self._offset) <= JUMP_S:
            self._jump.clear()
            return
        if self._jump and abs(delay - self._jump[-1]) > JUMP_S:
            self._jump.clear()
        self._jump.append(delay)
        if len(self._jump) < JUMP_CONFIRM:
            return
        new = statistics.median(self._jump)
        jump = self._offset - new  # how far the sender's clock moved forward

        def move_clock():
            self._delays.clear()
            self._delays.extend(self._jump)
            self._offset = new
            self._last_clock += jump

        self.estimator.shift_clock(jump, move_clock)
        self._jump = []

    # -- life -----------------------------------------------------------------------------

    def start(self) -> "Server":
        """Bind the sockets, compile the estimator (a few seconds) and start both threads."""
        if self._thread is not None:
            raise RuntimeError("Server.start: already running")
        self._context = zmq.Context()
        try:
            self._pull = self._context.socket(zmq.PULL)
            self._pub = self._context.socket(zmq.PUB)
            for socket, endpoint in ((self._pull, self._endpoints[0]), (self._pub, self._endpoints[1])):
                socket.setsockopt(zmq.LINGER, 0)
                socket.bind(endpoint.replace(":0", ":*") if endpoint.endswith(":0") else endpoint)
        except zmq.ZMQError as error:
            self._close_sockets()
            raise OSError(f"Server.start: cannot bind {endpoint}: {error}") from None
        warm_up(self.estimator)
        self._stop.clear()
        self._thread = threading.Thread(target=self._receive, name="jaxpush-serve-receive", daemon=True)
        self._thread.start()
        self.estimator.start()
        return self

    def stop(self, timeout: float = 5.0):
        """Stop the loop and the receiver, close the sockets, finish the recording, close the
        view (idempotent)."""
        self.estimator.stop(timeout)
        if self._thread is not None:
            self._stop.set()
            self._thread.join(timeout)
            if self._thread.is_alive():
                raise RuntimeError(f"Server.stop: the receiver did not end within {timeout} s")
            self._thread = None
        self._close_sockets()
        if self.recorder is not None:
            self.recorder.close()
        if self.view is not None:
            self.view.close()

    def _close_sockets(self):
        for socket in (self._pull, self._pub):
            if socket is not None:
                socket.close(linger=0)
        self._pull = self._pub = None
        if self._context is not None:
            self._context.term()
            self._context = None

    def __enter__(self) -> "Server":
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    @property
    def sensors_endpoint(self) -> str:
        return self._pull.getsockopt_string(zmq.LAST_ENDPOINT)

    @property
    def estimates_endpoint(self) -> str:
        return self._pub.getsockopt_string(zmq.LAST_ENDPOINT)

    def report(self) -> dict:
        """What a soak watches: resident memory (MiB), XLA compilations so far, ticks, and the
        lengths of everything that queues (tag frames waiting for their tick, finger samples
        held, per-tick timings kept)."""
        from jaxpush.realtime import compile_count, resident_mb

        queues = self.estimator.report()
        return {"rss_mb": resident_mb(), "compiles": compile_count(), "ticks": queues.pop("ticks"),
                "received": self.received, **queues}

    # -- the receiver thread --------------------------------------------------------------

    def _receive(self):
        poller = zmq.Poller()
        poller.register(self._pull, zmq.POLLIN)
        while not self._stop.is_set():
            if not poller.poll(50):
                continue
            flood = 0
            for _ in range(BATCH):
                try:
                    data = self._pull.recv(zmq.NOBLOCK)
                except zmq.Again:
                    break
                self.received += 1
                if not self._bucket.take():
                    flood += 1
                    continue
                try:
                    self.handle(data)
                except Exception as error:  # a message no check foresaw: counted, loudly, and the receiver goes on
                    self.estimator.count("receive_errors", data)
                    print(f"jaxpush serve: a message could not be handled ({type(error).__name__}: {error}); "
                          "it was counted in receive_errors and the receiver goes on", file=sys.stderr, flush=True)
            if flood:
                self.estimator.count("flood_dropped", n=flood)

    def handle(self, data: bytes) -> None:
        """Decode one message and push it into the estimator (or count why not)."""
        arrival = time.monotonic()
        try:
            m = wire.decode(data)
        except wire.WireError as error:
            self.estimator.count(error.reason, data)
            return
        if m.topic == wire.FINGERS:
            self._watch_clock(arrival, m.t)
            if self.estimator.push_finger(m.t, m.finger, m.position, m.force):
                self._resync(arrival, m.t)
        elif m.topic == wire.TAG:
            self.estimator.push_tag(m.t, m.pose)
        else:
            self.estimator.push_truth(m.t, m.pose)

    # -- output (the estimator's thread) --------------------------------------------------

    def _publish(self, estimate):
        self._pub.send(wire.estimate(estimate.t, estimate.pose, estimate.covariance,
                                     estimate.health.get("fresh", True), estimate.health))
        if self.recorder is not None:
            self.recorder.published(estimate)
            if self.recorder.error is not None and not estimate.health["recording_failed"]:
                self.estimator.count("recording_failed")  # in every later estimate's health record
        if self.view is not None:
            self.view.show(estimate)
