"""Bad input to the MIT pushing reader and to the command line (issue 14, "never silently wrong").

Every case here is synthetic: a small healthy recording is built in the test (two seconds
of three 250 Hz streams with unsynchronised timestamps, like the dataset's), then spoilt.

- **Stream faults** (:func:`jaxpush.io.read_mitpush` in ``"raise"`` and ``"mask"`` mode):
  an entirely NaN / inf stream, reversed or frozen timestamps, a stream recorded at another
  time. Each gives a :class:`jaxpush.SensorFault` naming the file, the stream and the fault,
  or, where it can be masked, a warning and a record in ``run.settings["faults"]``; never
  an ``IndexError``, ``ZeroDivisionError`` or numpy error.
- **Malformed files** (JSON and HDF5): ``ValueError`` naming the file and, where one is at
  fault, the field; a missing file ``FileNotFoundError`` naming it.
- **Command line**: run as real subprocesses (``python -m jaxpush.cli``), concurrently;
  each bad invocation exits with status 2 and one line on stderr before any simulation.
"""

import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import h5py
import numpy as np
import pytest

import jaxpush
import jaxpush.io as jio
from jaxpush import cli
from jaxpush.costs.motion import MOTION_FORMS
from jaxpush.io import SensorFault, SensorFaultWarning
from jaxpush.sim import SURFACES

STREAMS = ("tip_pose", "ft_wrench", "object_pose")
NAME = "motion_surface=abs_shape=hex_a=0_v=50_i=0.000_s=0.500_t=0.000"  # the dataset's file-name fields


def healthy_streams(seed=0, duration=2.0, period=0.004):
    """Three ``N x 4`` streams that pass every health check: the pusher moves at 50 mm/s, the
    force varies smoothly with noise (no repeats, spikes or pinned extremes), each stream's
    clock is offset by a millisecond and jitters by up to 0.2 ms."""
    rng = np.random.default_rng(seed)
    n = int(duration / period)
    t0 = 1.5e9

    def clock(offset):
        return t0 + offset + np.arange(n) * period + rng.uniform(0.0, 2e-4, n)

    tt, tf, to = clock(0.0), clock(1e-3), clock(2e-3)
    tip = np.column_stack([tt, 0.05 * (tt - t0), 1e-4 * rng.standard_normal(n), np.zeros(n)])
    ft = np.column_stack([tf, 2.0 + 0.5 * np.sin(2 * np.pi * (tf - t0)) + 0.05 * rng.standard_normal(n),
                          0.3 * np.cos(2 * np.pi * (tf - t0)) + 0.05 * rng.standard_normal(n),
                          0.01 * rng.standard_normal(n)])
    ob = np.column_stack([to, 0.06 + 0.05 * (to - t0), 1e-4 * rng.standard_normal(n), 0.1 * np.sin(to - t0)])
    return {"tip_pose": tip, "ft_wrench": ft, "object_pose": ob}


@pytest.fixture(scope="module")
def streams():
    return healthy_streams()


def write_h5(path, arrays):
    with h5py.File(path, "w") as f:
        for k, a in arrays.items():
            f[k] = a
    return path


def write(tmp_path, arrays, fmt, name=NAME):
    path = tmp_path / f"{name}.{fmt}"
    if fmt == "h5":
        return write_h5(path, {k: np.asarray(v, np.float64) for k, v in arrays.items()})
    return jio.write_mitpush_json(arrays, path)


def test_synthetic_recording_is_healthy(tmp_path, streams):
    assert jio.check_streams(streams) == []
    for fmt in ("json", "h5"):
        run = jio.read_mitpush(write(tmp_path, streams, fmt))
        assert len(run) > 150 and run.settings["faults"] == [] and run.settings["health"]["ok"]
        assert run.truth.dtype == np.float64 and np.asarray(run.measurements.finger_force).dtype == np.float64


# --------------------------------------------------------------------------- stream faults
def all_nan(a):
    a[:] = np.nan


def all_inf(a):
    a[:, 1:] = np.inf


def nan_timestamps(a):
    a[:, 0] = np.nan


def reversed_timestamps(a):
    a[:, 0] = a[::-1, 0]


def frozen_clock(a):
    a[:, 0] = a[0, 0]  # non-increasing: every sample at the first one's time


def recorded_later(a):
    a[:, 0] += 100.0


def recorded_earlier(a):
    a[:, 0] -= 100.0


TOO_FEW = "too few usable samples"
NO_OVERLAP = "no time overlap"
# (id, stream, spoil, fault kinds the stream must get, mask mode: "masked" or "raises")
STREAM_FAULTS = [
    ("ft_wrench-all-nan", "ft_wrench", all_nan, ["non-finite", TOO_FEW], "masked"),
    ("ft_wrench-all-inf", "ft_wrench", all_inf, ["non-finite", TOO_FEW], "masked"),
    ("ft_wrench-nan-timestamps", "ft_wrench", nan_timestamps, ["non-finite", TOO_FEW], "masked"),
    ("ft_wrench-reversed-timestamps", "ft_wrench", reversed_timestamps, ["out-of-order timestamps", TOO_FEW], "masked"),
    ("ft_wrench-frozen-clock", "ft_wrench", frozen_clock, ["duplicated timestamps", TOO_FEW], "masked"),
    ("ft_wrench-recorded-later", "ft_wrench", recorded_later, [NO_OVERLAP], "raises"),
    ("ft_wrench-recorded-earlier", "ft_wrench", recorded_earlier, [NO_OVERLAP], "raises"),
    ("tip_pose-all-nan", "tip_pose", all_nan, ["non-finite", TOO_FEW], "raises"),
    ("tip_pose-reversed-timestamps", "tip_pose", reversed_timestamps, ["out-of-order timestamps", TOO_FEW], "raises"),
    ("tip_pose-frozen-clock", "tip_pose", frozen_clock, ["duplicated timestamps", TOO_FEW], "raises"),
    ("tip_pose-recorded-later", "tip_pose", recorded_later, [NO_OVERLAP], "raises"),
    ("object_pose-all-nan", "object_pose", all_nan, ["non-finite", TOO_FEW], "raises"),
    ("object_pose-nan-timestamps", "object_pose", nan_timestamps, ["non-finite", TOO_FEW], "raises"),
    ("object_pose-reversed-timestamps", "object_pose", reversed_timestamps, ["out-of-order timestamps", TOO_FEW],
     "raises"),
    ("object_pose-frozen-clock", "object_pose", frozen_clock, ["duplicated timestamps", TOO_FEW], "raises"),
    ("object_pose-recorded-earlier", "object_pose", recorded_earlier, [NO_OVERLAP], "raises"),
]


def spoilt(streams, stream, spoil):
    arrays = {k: v.copy() for k, v in streams.items()}
    spoil(arrays[stream])
    return arrays


@pytest.mark.parametrize("fmt", ["json", "h5"])
@pytest.mark.parametrize("stream, spoil, kinds, in_mask_mode", [c[1:] for c in STREAM_FAULTS],
                         ids=[c[0] for c in STREAM_FAULTS])
def test_stream_fault_raises_naming_file_stream_and_fault(tmp_path, streams, stream, spoil, kinds, in_mask_mode,
                                                          fmt):
    arrays = spoilt(streams, stream, spoil)
    found = {(f.stream, f.kind) for f in jio.check_streams(arrays)}  # reported, not raised
    assert {(stream, k) for k in kinds} <= found
    path = write(tmp_path, arrays, fmt)
    with pytest.raises(SensorFault) as info:
        jio.read_mitpush(path)
    msg = str(info.value)
    assert info.value.path == str(path) and msg.startswith(str(path))
    assert f"stream {stream!r}" in msg
    for kind in kinds:
        assert kind in msg
    assert {(stream, k) for k in kinds} <= {(f.stream, f.kind) for f in info.value.faults}


@pytest.mark.parametrize("stream, spoil, kinds", [c[1:4] for c in STREAM_FAULTS if c[4] == "masked"],
                         ids=[c[0] for c in STREAM_FAULTS if c[4] == "masked"])
def test_stream_fault_masked_is_reported(tmp_path, streams, stream, spoil, kinds):
    """A force stream without usable samples: vision and the prior only, over the other streams' span."""
    path = write(tmp_path, spoilt(streams, stream, spoil), "json")
    with pytest.warns(SensorFaultWarning) as record:
        run = jio.read_mitpush(path, on_fault="mask")
    text = " ".join(str(w.message) for w in record if issubclass(w.category, SensorFaultWarning))
    assert str(path) in text and stream in text and all(k in text for k in kinds)
    recorded = {(f["stream"], f["kind"]) for f in run.settings["faults"]}
    assert {(stream, k) for k in kinds} <= recorded
    assert all(f["masked"] for f in run.settings["faults"])
    assert run.settings["masked_ticks"]["touch_stream_masked"] and not run.settings["health"]["ok"]
    json.dumps(run.settings)
    m = run.measurements
    assert len(run) > 150  # the ticks cover the span of the two good streams
    assert not np.any(m.finger_force) and m.contact is not None and not np.any(m.contact)
    for field in ("vision_pose", "finger_pos", "finger_force"):
        assert np.all(np.isfinite(getattr(m, field)))
    assert np.all(np.isfinite(run.truth)) and np.any(m.vision_valid)


@pytest.mark.parametrize("stream, spoil, kinds", [c[1:4] for c in STREAM_FAULTS if c[4] == "raises"],
                         ids=[c[0] for c in STREAM_FAULTS if c[4] == "raises"])
def test_stream_fault_that_cannot_be_masked_raises_in_mask_mode(tmp_path, streams, stream, spoil, kinds):
    path = write(tmp_path, spoilt(streams, stream, spoil), "json")
    with pytest.raises(SensorFault, match="cannot mask") as info:
        jio.read_mitpush(path, on_fault="mask")
    msg = str(info.value)
    assert msg.startswith(str(path)) and f"stream {stream!r}" in msg and all(k in msg for k in kinds)


def test_every_stream_nan_raises_in_both_modes(tmp_path, streams):
    arrays = {k: np.full_like(v, np.nan) for k, v in streams.items()}
    path = write(tmp_path, arrays, "json")
    for mode in ("raise", "mask"):
        with pytest.raises(SensorFault) as info:
            jio.read_mitpush(path, on_fault=mode)
        assert all(f"stream {s!r}: {TOO_FEW}" in str(info.value) for s in ("tip_pose", "object_pose"))


# --------------------------------------------------------------------------- malformed files
def json_text(streams, **changes):
    data = {k: np.asarray(v).tolist() for k, v in streams.items()}
    data.update(changes)
    for k in [k for k, v in data.items() if v is None]:
        del data[k]
    return json.dumps(data)


def rows(streams, key):
    return np.asarray(streams[key]).tolist()


def h5_with(path, streams, key, value):
    with h5py.File(path, "w") as f:
        for k, a in streams.items():
            if k != key:
                f[k] = a
        if callable(value):
            value(f, key)
        elif value is not None:
            f[key] = value


def truncated_h5(path, streams):
    write_h5(path, streams)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


# (id, suffix, writer(path, streams), field named in the message or None)
MALFORMED = [
    ("json-truncated", "json", lambda p, s: p.write_text(json_text(s)[:5000]), None),
    ("json-empty", "json", lambda p, s: p.write_text(""), None),
    ("json-csv-text", "json", lambda p, s: p.write_text("t,x,y,yaw\n0,1,2,3\n"), None),
    ("json-binary", "json", lambda p, s: p.write_bytes(bytes(range(256)) * 8), None),
    ("json-top-level-array", "json", lambda p, s: p.write_text(json.dumps(rows(s, "tip_pose"))), None),
    ("json-top-level-number", "json", lambda p, s: p.write_text("42"), None),
    ("json-top-level-null", "json", lambda p, s: p.write_text("null"), None),
    ("json-missing-field", "json", lambda p, s: p.write_text(json_text(s, ft_wrench=None)), "ft_wrench"),
    ("json-field-string", "json", lambda p, s: p.write_text(json_text(s, ft_wrench="oops")), "ft_wrench"),
    ("json-field-object", "json", lambda p, s: p.write_text(json_text(s, object_pose={"t": [0.0]})), "object_pose"),
    ("json-field-flat-list", "json", lambda p, s: p.write_text(json_text(s, tip_pose=[0.0, 1.0, 2.0, 3.0] * 10)),
     "tip_pose"),
    ("json-field-three-columns", "json",
     lambda p, s: p.write_text(json_text(s, ft_wrench=[r[:3] for r in rows(s, "ft_wrench")])), "ft_wrench"),
    ("json-field-ragged-rows", "json",
     lambda p, s: p.write_text(json_text(s, ft_wrench=rows(s, "ft_wrench")[:10] + [[1.0, 2.0]])), "ft_wrench"),
    ("json-field-text-number", "json",
     lambda p, s: p.write_text(json_text(s, tip_pose=rows(s, "tip_pose")[:5] + [["1.5e9", 0.0, 0.0, 0.0]])),
     "tip_pose"),
    ("json-field-boolean", "json",
     lambda p, s: p.write_text(json_text(s, tip_pose=rows(s, "tip_pose")[:5] + [[1.5e9, True, 0.0, 0.0]])),
     "tip_pose"),
    ("json-field-huge-integer", "json",
     lambda p, s: p.write_text(json_text(s, object_pose=rows(s, "object_pose")[:5] + [[10 ** 400, 0, 0, 0]])),
     "object_pose"),
    ("json-field-one-row", "json", lambda p, s: p.write_text(json_text(s, object_pose=rows(s, "object_pose")[:1])),
     "object_pose"),
    ("json-field-empty", "json", lambda p, s: p.write_text(json_text(s, ft_wrench=[])), "ft_wrench"),
    ("h5-truncated", "h5", truncated_h5, None),
    ("h5-empty", "h5", lambda p, s: p.write_bytes(b""), None),
    ("h5-garbage", "h5", lambda p, s: p.write_bytes(bytes(range(256)) * 8), None),
    ("h5-holding-json", "h5", lambda p, s: p.write_text(json_text(s)), None),
    ("h5-missing-field", "h5", lambda p, s: h5_with(p, s, "object_pose", None), "object_pose"),
    ("h5-field-group", "h5", lambda p, s: h5_with(p, s, "ft_wrench", lambda f, k: f.create_group(k)), "ft_wrench"),
    ("h5-field-strings", "h5", lambda p, s: h5_with(p, s, "ft_wrench", np.array([[b"a"] * 4] * 10)), "ft_wrench"),
    ("h5-field-complex", "h5", lambda p, s: h5_with(p, s, "tip_pose", s["tip_pose"] * (1 + 1j)), "tip_pose"),
    ("h5-field-three-columns", "h5", lambda p, s: h5_with(p, s, "tip_pose", s["tip_pose"][:, :3]), "tip_pose"),
    ("h5-field-one-dimensional", "h5", lambda p, s: h5_with(p, s, "tip_pose", s["tip_pose"][:, 0]), "tip_pose"),
    ("h5-field-scalar", "h5", lambda p, s: h5_with(p, s, "object_pose", 1.0), "object_pose"),
    ("unknown-suffix", "csv", lambda p, s: p.write_text("t,x,y,yaw\n"), None),
]


@pytest.mark.parametrize("suffix, make, field", [c[1:] for c in MALFORMED], ids=[c[0] for c in MALFORMED])
def test_malformed_file_raises_value_error_naming_file_and_field(tmp_path, streams, suffix, make, field):
    path = tmp_path / f"{NAME}.{suffix}"
    make(path, streams)
    calls = {"load_mitpush_arrays": lambda: jio.load_mitpush_arrays(path),
             "read_mitpush": lambda: jio.read_mitpush(path),
             "read_mitpush(mask)": lambda: jio.read_mitpush(path, on_fault="mask")}
    for call in calls.values():
        with pytest.raises(ValueError) as info:
            call()
        assert type(info.value) is ValueError  # a parse error, not a SensorFault nor a bare JSONDecodeError
        msg = str(info.value)
        assert msg.startswith(str(path)), msg
        if field is not None:
            assert f"field {field!r}" in msg or f"'{field}'" in msg, msg


@pytest.mark.parametrize("name, words", [
    ("motion_surface=abs_shape=blob_v=50", ["'blob'", "'shape'", *jaxpush.shapes.names()]),
    ("motion_surface=abs_v=50", ["shape=<name>"]),
], ids=["unknown-shape", "no-shape-field"])
def test_bad_file_name_raises_value_error_naming_file_and_field(tmp_path, streams, name, words):
    path = write(tmp_path, streams, "json", name=name)
    with pytest.raises(ValueError) as info:
        jio.read_mitpush(path)
    msg = str(info.value)
    assert msg.startswith(str(path)) and all(w in msg for w in words), msg


@pytest.mark.parametrize("suffix", ["json", "h5", "csv"])
def test_missing_file_raises_file_not_found_naming_it(tmp_path, suffix):
    path = tmp_path / "nowhere" / f"{NAME}.{suffix}"
    for call in (jio.load_mitpush_arrays, jio.read_mitpush):
        with pytest.raises(FileNotFoundError) as info:
            call(path)
        assert str(path) in str(info.value) and info.value.filename == str(path)
    folder = tmp_path / f"{NAME}.{suffix}"
    folder.mkdir()
    with pytest.raises(IsADirectoryError, match="folder"):
        jio.read_mitpush(folder)


@pytest.mark.parametrize("arrays, words", [
    (lambda s: {k: v for k, v in s.items() if k != "ft_wrench"}, ["missing", "ft_wrench"]),
    (lambda s: {**s, "tip_pose": s["tip_pose"][:, :3]}, ["'tip_pose'", "N x 4"]),
    (lambda s: {**s, "object_pose": [["a", "b", "c", "d"]]}, ["'object_pose'", "numeric"]),
], ids=["missing-stream", "three-columns", "not-numeric"])
def test_writer_rejects_what_the_format_cannot_hold(tmp_path, streams, arrays, words):
    path = tmp_path / f"{NAME}.json"
    with pytest.raises(ValueError) as info:
        jio.write_mitpush_json(arrays(streams), path)
    assert all(w in str(info.value) for w in words) and not path.exists()


@pytest.mark.parametrize("kwargs, words", [
    ({"on_fault": "ignore"}, ["on_fault", "'ignore'"]),
    ({"tick_hz": 0.0}, ["tick_hz"]), ({"tick_hz": float("inf")}, ["tick_hz"]), ({"tick_hz": float("nan")}, ["tick_hz"]),
    ({"vision_seed": -1}, ["vision_seed", "-1"]), ({"vision_seed": 1.5}, ["vision_seed"]),
], ids=["on_fault", "tick_hz-zero", "tick_hz-inf", "tick_hz-nan", "vision_seed-negative", "vision_seed-float"])
def test_reader_bad_arguments_raise_value_error(tmp_path, streams, kwargs, words):
    path = write(tmp_path, streams, "json")
    with pytest.raises(ValueError) as info:
        jio.read_mitpush(path, **kwargs)
    assert all(w in str(info.value) for w in words)


# --------------------------------------------------------------------------- command line
# (id, arguments ({tmp}: the case's own folder), words the error line must contain); every case
# also runs with --out inside {tmp} (unless it names --out itself) to check nothing is written
CLI_CASES = [
    ("shape-unknown", ["demo", "--shape", "blob"], ["--shape", "'blob'", *jaxpush.shapes.names()]),
    ("surface-unknown", ["demo", "--surface", "ice"], ["--surface", "'ice'", *SURFACES]),
    ("window-zero", ["demo", "--window", "0"], ["--window", ">= 1", "0"]),
    ("window-negative", ["demo", "--window", "-5"], ["--window", ">= 1", "-5"]),
    ("window-not-an-integer", ["demo", "--window", "ten"], ["--window", "'ten'"]),
    ("iterations-zero", ["demo", "--iterations", "0"], ["--iterations", ">= 1"]),
    ("seed-negative", ["demo", "--seed", "-1"], ["--seed", ">= 0", "-1"]),
    ("seed-not-an-integer", ["demo", "--seed", "1.5"], ["--seed", "'1.5'"]),
    ("motion-form-unknown", ["demo", "--motion-form", "exact"], ["--motion-form", "'exact'", *MOTION_FORMS]),
    ("option-unknown", ["demo", "--speed", "3"], ["--speed"]),
    ("command-unknown", ["fly"], ["'fly'", "demo"]),
    ("command-missing", [], ["command"]),
    ("out-is-a-file", ["demo", "--out", "{tmp}/taken"], ["--out", "{tmp}/taken", "not a folder"]),
    ("out-cannot-be-created", ["demo", "--out", "{tmp}/taken/figures"], ["--out", "{tmp}/taken/figures", "cannot create"]),
    ("serve-shape-unknown", ["serve", "--shape", "blob"], ["--shape", "'blob'", *jaxpush.shapes.names()]),
    ("serve-rate-zero", ["serve", "--shape", "rect1", "--rate", "0"], ["--rate", "'0'"]),
    ("serve-record-nowhere", ["serve", "--shape", "rect1", "--record", "{tmp}/no/such/s.mcap"], ["--record",
                                                                                                "does not exist"]),
    ("replay-no-file", ["replay", "{tmp}/none.mcap"], ["{tmp}/none.mcap", "no such file"]),
]


def _run_cli(case, root: Path):
    name, args, words = case
    tmp = root / name
    tmp.mkdir()
    (tmp / "taken").write_text("a file where a folder is asked for\n")
    args = [a.replace("{tmp}", str(tmp)) for a in args]
    if args[:1] == ["demo"] and "--out" not in args:
        args += ["--out", str(tmp / "out")]
    before = sorted(p.relative_to(tmp) for p in tmp.rglob("*"))
    proc = subprocess.run([sys.executable, "-m", "jaxpush.cli", *args], cwd=tmp, capture_output=True, text=True,
                          timeout=120, check=False)
    after = sorted(p.relative_to(tmp) for p in tmp.rglob("*"))
    return {"proc": proc, "before": before, "after": after, "words": [w.replace("{tmp}", str(tmp)) for w in words]}


@pytest.fixture(scope="module")
def cli_results(tmp_path_factory):
    """Every bad invocation, run as a subprocess, a few at a time (each one only imports jaxpush)."""
    root = tmp_path_factory.mktemp("cli")
    with ThreadPoolExecutor(max_workers=max(2, min(4, os.cpu_count() or 2))) as pool:
        results = pool.map(lambda c: (c[0], _run_cli(c, root)), CLI_CASES)
        return dict(results)


@pytest.mark.parametrize("case", [c[0] for c in CLI_CASES])
def test_cli_bad_invocation_is_one_line_exit_2_and_writes_nothing(cli_results, case):
    r = cli_results[case]
    proc = r["proc"]
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("jaxpush: error: ") and "Traceback" not in proc.stderr
    for word in r["words"]:
        assert word in lines[0], (word, lines[0])
    assert proc.stdout == ""  # failed before the demo printed (or simulated) anything
    assert r["after"] == r["before"]  # no output folder, no files


def test_cli_valid_arguments_create_the_output_folder_then_run_the_demo(tmp_path, monkeypatch):
    """In process, with the demo itself stubbed out: valid arguments pass, the folder is made, left empty."""
    seen = []
    monkeypatch.setattr(cli.demo, "_run", lambda args: seen.append(args) or 0)
    out = tmp_path / "new" / "deeper"
    argv = ["demo", "--out", str(out), "--shape", "hex", "--surface", "abs", "--seed", "0", "--window", "1",
            "--iterations", "1", "--motion-form", "safe"]
    assert cli.main(argv) == 0
    assert out.is_dir() and list(out.iterdir()) == []
    a = seen[0]
    assert (a.shape, a.surface, a.seed, a.window, a.iterations, a.motion_form) == ("hex", "abs", 0, 1, 1, "safe")
    monkeypatch.chdir(tmp_path)
    assert cli.main(["demo"]) == 0  # the defaults are valid
    d = seen[1]
    assert (d.out, d.shape, d.surface, d.seed, d.window, d.iterations, d.motion_form) == (
        "jaxpush-demo", "rect1", "plywood", 0, 200, 2, "paper")
    assert (tmp_path / "jaxpush-demo").is_dir()


def test_cli_usage_error_in_process_is_system_exit_2(capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(["demo", "--surface", "ice"])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("jaxpush: error: argument --surface: invalid choice: 'ice'") and "plywood" in err
