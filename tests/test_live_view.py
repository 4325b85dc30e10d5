"""The Foxglove live view (jaxpush.live.view): a real WebSocket client, over a raw socket in
the Foxglove WebSocket protocol the SDK's server speaks (subprotocol ``foxglove.sdk.v1``),
connects to a LiveView on 127.0.0.1, checks the advertised topics and schemas, subscribes and
decodes what :meth:`LiveView.show` published; the rate limit; closing frees the port and
leaves no thread, also when a client stops reading; the ImportError without the SDK."""

import base64
import dataclasses
import hashlib
import importlib
import json
import math
import os
import socket
import struct
import sys
import threading
import time

import foxglove  # noqa: F401  (the test extra has it: no silent skip without it)
import numpy as np
import pytest

import jaxpush
from jaxpush.live import view as LV
from jaxpush.io import display as D
from jaxpush.io import schemas as S

from helpers import check_json_schema

SHAPE = jaxpush.shapes.get("rect1")
RADIUS = 0.0045
_GUID = "258EAFA5-E914-47DA-95CA-C5AB0DC85B11"  # RFC 6455


@dataclasses.dataclass(frozen=True)
class _Estimate:
    """A stand-in for jaxpush.live.Estimate."""

    t: float
    pose: np.ndarray
    covariance: np.ndarray
    health: dict
    measurements: jaxpush.Measurements


def _estimate(k, tag=None):
    """Tick ``k`` (100 Hz): a pose turned past π (unwrapped), two fingers, one of them pushing,
    the tag frame ``tag`` (3,) or none."""
    pose = np.array([0.1 + 1e-3 * k, -0.05 + 7e-4 * k, 3.5 + 0.01 * k])
    cov = np.diag([1e-6, 4e-6, 1e-4]) * (1 + k)
    cov[0, 1] = cov[1, 0] = 3e-7
    m = jaxpush.Measurements(np.zeros(3) if tag is None else tag, tag is not None,
                             [[0.05 + 1e-3 * k, 0.0], [0.0, 0.06]], [[-1.5, 0.25], [0.0, 0.0]])
    return _Estimate(0.01 * k, pose, cov, {"fresh": k % 2 == 0}, m)


class _Client:
    """A minimal WebSocket client (RFC 6455) for the Foxglove WebSocket protocol: text frames
    are JSON control messages, binary frames data (opcode 1: subscription id u32, log time
    u64, payload, little-endian)."""

    def __init__(self, port, subprotocol="foxglove.sdk.v1", timeout=5.0):
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=timeout)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall((f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                           f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                           f"Sec-WebSocket-Protocol: {subprotocol}\r\n\r\n").encode())
        self._buffer = b""
        while b"\r\n\r\n" not in self._buffer:
            self._buffer += self._recv()
        head, self._buffer = self._buffer.split(b"\r\n\r\n", 1)
        status, *lines = head.decode().split("\r\n")
        self.status = status
        self.headers = {k.strip().lower(): v.strip() for k, v in (line.split(":", 1) for line in lines)}
        if status.split()[1] == "101":
            assert self.headers["sec-websocket-accept"] == base64.b64encode(
                hashlib.sha1((key + _GUID).encode()).digest()).decode()
        self.closed = False

    def _recv(self):
        data = self.sock.recv(65536)
        if not data:
            raise EOFError("the server closed the connection")
        return data

    def _read(self, n):
        while len(self._buffer) < n:
            self._buffer += self._recv()
        out, self._buffer = self._buffer[:n], self._buffer[n:]
        return out

    def frame(self):
        """The next data frame ``(opcode, payload)`` (1 text, 2 binary; 8 close), answering pings."""
        while True:
            b0, b1 = self._read(2)
            n = b1 & 0x7F
            if n == 126:
                n, = struct.unpack(">H", self._read(2))
            elif n == 127:
                n, = struct.unpack(">Q", self._read(8))
            assert not b1 & 0x80, "a server must not mask its frames"
            opcode, payload = b0 & 0x0F, self._read(n)
            assert b0 & 0x80, "the server fragmented a frame (this client does not join them)"
            if opcode == 9:
                self._send(0xA, payload)
                continue
            if opcode == 8:
                self.closed = True
            return opcode, payload

    def _send(self, opcode, payload):
        mask, n = os.urandom(4), len(payload)
        length = bytes([0x80 | n]) if n < 126 else bytes([0x80 | 126]) + struct.pack(">H", n)
        masked = bytes(c ^ mask[i % 4] for i, c in enumerate(payload))
        self.sock.sendall(bytes([0x80 | opcode]) + length + mask + masked)

    def send_json(self, message):
        self._send(1, json.dumps(message).encode())

    def json_message(self, op):
        """The next JSON message of ``op``."""
        while True:
            opcode, payload = self.frame()
            assert opcode == 1, f"expected a JSON message {op!r}, got a frame of opcode {opcode}"
            message = json.loads(payload)
            if message["op"] == op:
                return message

    def advertised(self, topics):
        """The channels advertised, by topic, once all of ``topics`` are."""
        channels = {}
        while not topics <= set(channels):
            channels.update((c["topic"], c) for c in self.json_message("advertise")["channels"])
        return channels

    def messages(self, timeout):
        """The data messages ``(subscription id, decoded JSON)`` that come within ``timeout`` s."""
        out, end = [], time.monotonic() + timeout
        while (left := end - time.monotonic()) > 0:
            self.sock.settimeout(left)
            try:
                opcode, payload = self.frame()
            except (TimeoutError, socket.timeout):
                break
            if opcode == 2:
                assert payload[0] == 1, f"binary opcode {payload[0]}: expected message data (1)"
                subscription, _log_time = struct.unpack("<IQ", payload[1:13])
                out.append((subscription, json.loads(payload[13:])))
        self.sock.settimeout(5.0)
        return out

    def close(self):
        self.sock.close()


def _os_threads():
    """The process's threads as the OS counts them (the SDK's are not Python threads)."""
    return len(os.listdir("/proc/self/task")) if os.path.isdir("/proc/self/task") else threading.active_count()


def _disconnected(client):
    """The server closes ``client``'s connection (a close frame, or the socket's end) within 5 s."""
    try:
        while client.frame()[0] != 8:
            pass
    except EOFError:
        pass
    return True


def _port_free(port):
    """Nothing listens on 127.0.0.1:``port`` (it binds again, and a connection is refused)."""
    probe = socket.socket()
    probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # a closed connection's TIME_WAIT is no listener
    try:
        probe.bind(("127.0.0.1", port))
    finally:
        probe.close()
    with pytest.raises(ConnectionRefusedError):
        socket.create_connection(("127.0.0.1", port), timeout=2.0).close()
    return True


@pytest.fixture(scope="module")
def warm():
    """JAX's threads started (by building a tick) and the SDK's runtime threads (they live as
    long as the process; by a view opened and closed): threads counted after this belong to
    a view."""
    _estimate(0, tag=np.zeros(3))
    with LV.LiveView(SHAPE, finger_radius=RADIUS, port=0) as view:
        pass
    view.close()  # idempotent


def test_a_client_gets_the_topics_and_decodes_the_shown_pose(warm):
    threads, os_threads = threading.active_count(), _os_threads()
    view = LV.LiveView(SHAPE, finger_radius=RADIUS, port=0, name="jaxpush-test", display_hz=math.inf)
    client = _Client(view.port)
    try:
        assert view.port > 0 and client.status.split()[1] == "101"
        assert client.headers["sec-websocket-protocol"] == "foxglove.sdk.v1"
        assert client.json_message("serverInfo")["name"] == "jaxpush-test"
        channels = client.advertised(set(LV.TOPICS))
        for topic, name in LV.TOPICS.items():
            c = channels[topic]
            assert (c["encoding"], c["schemaName"], c["schemaEncoding"]) == ("json", name, "jsonschema"), topic
            assert json.loads(c["schema"]) == S.SCHEMAS[name], topic
        subscriptions = {1: LV.ESTIMATE, 2: LV.SCENE, 3: LV.POSE, 4: LV.TF}
        client.send_json({"op": "subscribe", "subscriptions": [
            {"id": i, "channelId": channels[topic]["id"]} for i, topic in subscriptions.items()]})

        shown, received = {}, []
        tag = np.array([0.11, -0.04, 3.45])
        for k in range(400):  # until the subscriptions deliver a few ticks (the server takes them in its time)
            e = _estimate(k, tag=tag if k % 3 == 0 else None)
            view.show(e)
            shown[int(round(e.t * 1e9))] = e
            received += client.messages(0.01)
            if sum(s == 1 for s, _ in received) >= 5 and len({s for s, _ in received}) == 4:
                break
        assert view.errors == 0 and view.published == view.shown == len(shown)

        by_topic = {topic: [m for s, m in received if s == i] for i, topic in subscriptions.items()}
        assert len(by_topic[LV.ESTIMATE]) >= 5
        for topic, messages in by_topic.items():
            assert messages, topic
            for m in messages:
                check_json_schema(m, S.SCHEMAS[LV.TOPICS[topic]], topic)
        for m in by_topic[LV.ESTIMATE]:
            e = shown[S.ns(m["timestamp"])]
            assert (m["x"], m["y"], m["theta"]) == tuple(e.pose)  # float64 exactly, θ unwrapped
            assert m["covariance"] == e.covariance.ravel().tolist() and m["fresh"] == e.health["fresh"]
            assert m["frame_id"] == "world"
        for m in by_topic[LV.POSE]:
            e = shown[S.ns(m["timestamp"])]
            assert m["pose"]["position"] == {"x": e.pose[0], "y": e.pose[1], "z": 0.0}
            turn = S.yaw(m["pose"]["orientation"]) - e.pose[2]
            assert math.remainder(turn, 2 * math.pi) == pytest.approx(0, abs=1e-12)  # a quaternion forgets turns
        for m in by_topic[LV.TF]:
            (transform,) = m["transforms"]
            assert (transform["parent_frame_id"], transform["child_frame_id"]) == ("world", LV.OBJECT_FRAME)
        tags = 0
        for m in by_topic[LV.SCENE]:
            k = round(S.ns(m["entities"][0]["timestamp"]) / 1e7)
            e = shown[S.ns(m["entities"][0]["timestamp"])]
            entities = {x["id"]: x for x in m["entities"]}
            assert {"object_live", "fingers"} <= set(entities)
            outline, ellipse = entities["object_live"]["lines"]
            assert outline["pose"]["position"] == {"x": e.pose[0], "y": e.pose[1], "z": 0.0}
            assert len(outline["points"]) == len(np.asarray(SHAPE.vertices)) and len(ellipse["points"]) == 32
            fingers = entities["fingers"]
            assert len(fingers["cylinders"]) == 2 and len(fingers["arrows"]) == 1  # one finger pushes
            assert fingers["arrows"][0]["shaft_length"] == pytest.approx(D.FORCE_ARROW_M_PER_N * math.hypot(1.5, 0.25))
            if k % 3 == 0:  # a tag frame on this tick: the contour at the tag pose
                tags += 1
                assert entities[D.TAG_ID]["lines"][0]["pose"]["position"] == {"x": 0.11, "y": -0.04, "z": 0.0}
        assert tags > 0

        # no tag frame for longer than TAG_HOLD_S: the tag's contour is deleted, once
        late = [_estimate(k) for k in (1000, 1001)]
        for e in late:
            view.show(e)
        scenes = []
        for _ in range(100):
            scenes += [m for s, m in client.messages(0.01) if s == 2]
            if len(scenes) >= 2 and S.ns(scenes[-1]["entities"][0]["timestamp"]) == 10_010_000_000:
                break
        deleted, after = scenes[-2:]
        assert [(d["id"], d["type"]) for d in deleted["deletions"]] == [(D.TAG_ID, 0)]
        assert after["deletions"] == [] and D.TAG_ID not in {x["id"] for x in deleted["entities"] + after["entities"]}
    finally:
        view.close()
    # closing disconnects the client, frees the port and leaves no thread behind
    assert _disconnected(client)
    client.close()
    assert _port_free(view.port)
    view.close()  # idempotent
    view.show(_estimate(0))  # a no-op once closed
    for _ in range(100):  # the SDK's threads wind down
        if threading.active_count() <= threads and _os_threads() <= os_threads:
            break
        time.sleep(0.02)
    assert threading.active_count() <= threads and _os_threads() <= os_threads


def test_the_display_rate_limit_skips_ticks_cheaply(warm):
    hz = 20.0
    with LV.LiveView(SHAPE, finger_radius=RADIUS, port=0, display_hz=hz) as view:
        client = _Client(view.port)
        channel = client.advertised({LV.ESTIMATE})[LV.ESTIMATE]
        client.send_json({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": channel["id"]}]})
        estimates = [_estimate(k, tag=np.array([0.1, 0.0, 3.5]) if k % 3 == 0 else None) for k in range(50)]
        for k in range(200):  # until the subscription delivers
            view.show(estimates[k % 50])
            if client.messages(0.02):
                break
        else:
            pytest.fail("the subscription never delivered")
        time.sleep(1.5 / hz)  # the next tick is due
        shown, published = view.shown, view.published
        skipped_s, start = [], time.perf_counter()
        while (now := time.perf_counter()) - start < 0.4:  # a loop far faster than the display rate
            before = view.published
            view.show(estimates[view.shown % 50])
            if view.published == before:
                skipped_s.append(time.perf_counter() - now)
        elapsed = time.perf_counter() - start
        calls, sent = view.shown - shown, view.published - published
        assert 1 <= sent <= elapsed * hz + 2 and calls >= 20 * sent, (calls, sent, elapsed)
        assert len(skipped_s) == calls - sent
        assert np.median(skipped_s) < 50e-6, np.median(skipped_s)  # skipped: a clock read and a comparison
        assert len(client.messages(0.5)) == sent  # every published tick reached the subscriber, no more
        assert view.errors == 0
        client.close()


def test_close_is_bounded_when_a_client_stops_reading(warm, caplog, monkeypatch):
    """A client that stops reading (a frozen app) would hold the SDK's stop forever: close()
    returns after CLOSE_TIMEOUT_S, and the stop ends, freeing the port, when the client goes."""
    monkeypatch.setattr(LV, "CLOSE_TIMEOUT_S", 0.5)
    threads = threading.active_count()
    big = jaxpush.shapes.ellipse(0.05, 0.03, n=2000)  # ~200 kB a scene: 40 fill the socket buffers (4 MB)
    ticks = [_estimate(k, tag=np.zeros(3)) for k in range(4)]
    view = LV.LiveView(big, finger_radius=RADIUS, port=0, display_hz=math.inf)
    client = _Client(view.port)
    client.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    channel = client.advertised({LV.SCENE})[LV.SCENE]
    client.send_json({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": channel["id"]}]})
    client.messages(0.2)  # the subscription taken; from here the client reads nothing
    for k in range(40):
        view.show(ticks[k % 4])
    assert view.errors == 0
    start = time.monotonic()
    view.close()
    assert time.monotonic() - start < 0.5 + 1.0 and "does not read" in caplog.text
    client.close()
    for _ in range(250):  # the stop finishes once the client is gone
        if threading.active_count() <= threads:
            break
        time.sleep(0.02)
    assert threading.active_count() <= threads and _port_free(view.port)


def test_show_never_raises(warm, caplog):
    with LV.LiveView(SHAPE, finger_radius=RADIUS, port=0, display_hz=math.inf) as view:
        client = _Client(view.port)
        channels = client.advertised(set(LV.TOPICS))
        client.send_json({"op": "subscribe", "subscriptions": [
            {"id": 1, "channelId": channels[LV.SCENE]["id"]}, {"id": 2, "channelId": channels[LV.ESTIMATE]["id"]}]})
        lost = dataclasses.replace(_estimate(3), pose=np.array([np.nan, 0.0, 0.0]),
                                   covariance=np.full((3, 3), np.inf), health={})
        for k in range(200):  # a lost (non-finite) pose: the fingers drawn, no pose published
            view.show(lost)
            received = client.messages(0.01)
            if received:
                break
        assert {s for s, _ in received} == {1} and view.errors == 0
        assert [x["id"] for x in received[0][1]["entities"]] == ["fingers"]
        view.show(object())  # not an estimate at all: counted and logged, not raised
        assert view.errors == 1 and "could not be shown" in caplog.text
        client.close()


def test_bad_settings_and_a_taken_port_raise(warm):
    with pytest.raises(ValueError, match="display_hz"):
        LV.LiveView(SHAPE, finger_radius=RADIUS, port=0, display_hz=0.0)
    with pytest.raises(ValueError, match="finger_radius"):
        LV.LiveView(SHAPE, finger_radius=math.nan, port=0)
    with LV.LiveView(SHAPE, finger_radius=RADIUS, port=0) as view:
        with pytest.raises(RuntimeError, match="bind"):
            LV.LiveView(SHAPE, finger_radius=RADIUS, port=view.port)


def test_without_the_sdk_the_view_names_its_extra(monkeypatch):
    """(``import jaxpush`` imports no foxglove: tests/test_package.py.)"""
    monkeypatch.setitem(sys.modules, "foxglove", None)  # as if foxglove-sdk were not installed
    monkeypatch.delitem(sys.modules, "jaxpush.live.view")
    with pytest.raises(ImportError, match=r'pip install "jaxpush\[view\]"'):
        importlib.import_module("jaxpush.live.view")
