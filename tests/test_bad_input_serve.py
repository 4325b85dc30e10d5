"""`jaxpush serve --record` as its own process, ended by SIGKILL, SIGINT and SIGTERM: a killed
server's recording keeps everything up to its last flush (at most a second lost), readable by
`jaxpush.io.mcap.read`, `jaxpush estimate` and `rerun`; a server told to stop finishes it."""

import json
import os
import signal
import stat
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest

import jaxpush
from helpers import free_endpoint
from jaxpush.io import mcap as M
from jaxpush.live import recording

pytestmark = pytest.mark.slow

FEED_S = 5.0  # of a simulated push played in real time before the server is stopped


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    folder = tmp_path_factory.mktemp("crash")
    run = jaxpush.sim.random_pushes("rect1", "plywood", seed=3, num_pushes=2)
    return M.write(folder / "push.mcap", run)


def _serve_and_stop(log, path, stop_signal, extra=()):
    """Serve with ``--record path`` (and the arguments ``extra``), replay FEED_S s of ``log``
    into it, then send ``stop_signal``; returns the seconds of the push played and the
    server's exit status."""
    sensors, estimates = free_endpoint(), free_endpoint()
    server = subprocess.Popen([sys.executable, "-m", "jaxpush.cli", "serve", "--shape", "rect1", "--window", "50",
                               "--sensors", sensors, "--estimates", estimates, "--record", str(path), *extra],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = server.stdout.readline()
        assert line.startswith("serving:"), (line, server.stderr.read() if server.poll() is not None else "")
        start = time.monotonic()
        replay = subprocess.run([sys.executable, "-m", "jaxpush.cli", "replay", str(log), "--to", sensors,
                                 "--seconds", str(FEED_S)], capture_output=True, text=True, timeout=120)
        assert replay.returncode == 0, replay.stderr
        played = time.monotonic() - start
        time.sleep(0.3)  # the last messages reach the server and its loop ticks them
        server.send_signal(stop_signal)
        server.wait(60)
    finally:
        if server.poll() is None:
            server.kill()
            server.wait()
    return played, server.returncode


def test_a_killed_server_leaves_a_recording_readable_up_to_its_last_flush(log, tmp_path):
    """The session goes to ``<path>.<random>.partial`` until it is finished: killed, the server
    leaves the old file at ``path`` whole and the session readable in the partial file."""
    target = tmp_path / "killed.mcap"
    target.write_bytes(b"an earlier session")
    played, code = _serve_and_stop(log, target, signal.SIGKILL)
    assert code == -signal.SIGKILL and target.read_bytes() == b"an earlier session"
    (path,) = tmp_path.glob("killed.mcap.*.partial")
    records = M.read_records(path)
    assert not records.complete  # no summary: the writer never finished
    with pytest.warns(M.IncompleteLogWarning, match="ends early"):
        run = M.read(path)
    # every second the open chunk is closed and flushed: at most FLUSH_S (and the 0.3 s after
    # the feed) is lost
    assert run.t[-1] >= FEED_S - recording.FLUSH_S - 0.5, (run.t[-1], played)
    estimates, recorded = recording.rerun(path)
    assert len(recorded) >= 100 * (FEED_S - recording.FLUSH_S - 0.5)
    assert recording.same(estimates[:len(recorded)], recorded)  # what it holds re-runs bit for bit
    out = tmp_path / "estimated.mcap"
    done = subprocess.run([sys.executable, "-m", "jaxpush.cli", "estimate", str(path), "-o", str(out), "--window",
                           "50"], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", M.IncompleteLogWarning)
        assert len(M.read(out)) == len(run)


@pytest.mark.parametrize("stop_signal", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_server_told_to_stop_finishes_its_recording(log, tmp_path, stop_signal):
    path = tmp_path / "stopped.mcap"
    path.write_bytes(b"an earlier session, replaced once the new one is complete")
    _, code = _serve_and_stop(log, path, stop_signal)
    assert code == 0 and not list(tmp_path.glob("*.partial"))
    assert M.read_records(path).complete
    with warnings.catch_warnings():
        warnings.simplefilter("error", M.IncompleteLogWarning)
        run = M.read(path)
    assert run.t[-1] >= FEED_S - 0.5
    estimates, recorded = recording.rerun(path)
    assert recording.same(estimates, recorded) and len(recorded) >= 100 * (FEED_S - 0.5)


def test_a_server_that_learns_the_camera_offset_saves_it_for_the_next_run(log, tmp_path):
    """``--camera-offset --save-params``: stopped, the server writes its parameters with the
    offset it learnt from the pushes as their camera correction (closer to the correction
    that undoes the simulated camera than none), and the offset's prior, so that the next
    ``serve --params`` starts from it."""
    from jaxpush.geometry import relative
    from jaxpush.sim.sensors import camera_error

    saved = tmp_path / "learnt.json"
    _, code = _serve_and_stop(log, tmp_path / "s.mcap", signal.SIGINT, ["--camera-offset", "--save-params", str(saved)])
    assert code == 0
    params = jaxpush.Params.load(saved, "rect1")
    truth = np.asarray(relative(camera_error(0), np.zeros(3)))  # the log's camera (camera_seed 0)
    learnt = np.asarray(params.camera_correction)
    assert np.linalg.norm(learnt[:2] - truth[:2]) < 0.7 * np.linalg.norm(truth[:2])
    assert params.camera_offset_prior is not None
    np.testing.assert_allclose(np.asarray(params.camera_offset_prior.sqrt_info),
                               np.diag([1 / 0.02, 1 / 0.02, 1 / np.radians(2.0)]), rtol=1e-12)


def test_serve_runs_with_a_calibrated_parameter_file(tmp_path):
    """The one-thread CPU set-up happens before the parameter file is read (a JAX computation)."""
    params = tmp_path / "params.json"
    jaxpush.Params.default(jaxpush.shapes.get("rect1")).replace(contact_threshold=0.4).save(params)
    done = subprocess.run([sys.executable, "-m", "jaxpush.cli", "serve", "--shape", "rect1", "--params", str(params),
                           "--duration", "0.5", "--sensors", free_endpoint(), "--estimates", free_endpoint()],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("serving:") and "Traceback" not in done.stderr


def test_replay_to_no_server_is_a_one_line_error(log):
    done = subprocess.run([sys.executable, "-m", "jaxpush.cli", "replay", str(log), "--to", free_endpoint()],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 2 and done.stderr.count("\n") == 1, done.stderr
    assert "replay: no server at tcp://127.0.0.1:" in done.stderr and "sent" not in done.stdout


# the server with files limited to 64 KiB: then writes fail (EFBIG; Python ignores SIGXFSZ),
# as on a full disk
LIMITED = ("import resource, runpy, sys; resource.setrlimit(resource.RLIMIT_FSIZE, (65536, 65536)); "
           "sys.argv = ['jaxpush', *sys.argv[1:]]; runpy.run_module('jaxpush.cli', run_name='__main__')")


def test_a_recording_that_cannot_be_written_is_reported_at_once_and_the_estimates_go_on(log, tmp_path):
    """Writes fail after 64 KiB (as on a full disk): the server says so on stderr while it
    runs, marks it in the health record of the estimates it goes on publishing, keeps what
    was flushed readable in the partial file and exits 1 naming the failure."""
    import zmq

    sensors, estimates = free_endpoint(), free_endpoint()
    path = tmp_path / "full.mcap"
    server = subprocess.Popen([sys.executable, "-c", LIMITED, "serve", "--shape", "rect1", "--window", "50",
                               "--sensors", sensors, "--estimates", estimates, "--record", str(path)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    context = zmq.Context()
    sub = context.socket(zmq.SUB)
    try:
        assert server.stdout.readline().startswith("serving:")
        sub.setsockopt(zmq.SUBSCRIBE, b"")
        sub.setsockopt(zmq.RCVTIMEO, 5000)
        sub.connect(estimates)
        replay = subprocess.run([sys.executable, "-m", "jaxpush.cli", "replay", str(log), "--to", sensors,
                                 "--seconds", str(FEED_S)], capture_output=True, text=True, timeout=120)
        assert replay.returncode == 0, replay.stderr
        time.sleep(0.5)
        sub.setsockopt(zmq.RCVTIMEO, 300)
        newest = None
        for _ in range(5000):  # the queue drained (bounded): the newest estimate published
            try:
                newest = sub.recv()
            except zmq.Again:
                break
        assert json.loads(newest.decode())["health"]["recording_failed"] == 1
        server.send_signal(signal.SIGINT)
        out, err = server.communicate(timeout=60)
    finally:
        sub.close(linger=0)
        context.term()
        if server.poll() is None:
            server.kill()
            server.wait()
    assert server.returncode == 1
    assert "recording stopped" in err and "File too large" in err and "not recorded to" in err
    assert not path.exists()
    (partial,) = tmp_path.glob("full.mcap.*.partial")
    assert 0 < partial.stat().st_size <= 64 * 1024
    assert not M.read_records(partial).complete
    with pytest.warns(M.IncompleteLogWarning, match="ends early"):
        assert M.read(partial).t[-1] > 0.5


def test_serve_refuses_to_record_to_a_pipe(tmp_path):
    """A device or a pipe is refused (the recording replaces its path by a rename: run as
    root, ``--record /dev/full`` would put a file in the device's place)."""
    pipe = tmp_path / "pipe"
    os.mkfifo(pipe)
    done = subprocess.run([sys.executable, "-m", "jaxpush.cli", "serve", "--shape", "rect1", "--record", str(pipe),
                           "--duration", "0.1"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and f"--record {pipe}: is not a regular file" in done.stderr
    assert stat.S_ISFIFO(os.stat(pipe).st_mode)
