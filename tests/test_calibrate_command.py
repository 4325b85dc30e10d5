"""``jaxpush calibrate``: the file it writes is the fit of its training logs, its table and
figure, and its usage errors."""

import numpy as np
import pytest

import jaxpush
from jaxpush import calibrate_command, cli
from jaxpush.calibration import Calibration
from jaxpush.calibration.residuals import residuals_by_cost


def test_calibrate_writes_the_fit_of_the_training_files(tmp_path, capsys):
    # one file to fit, one held out: both tables' windows share one compile (same batch and length)
    files = [str(f) for f in jaxpush.io.mitpush_files(jaxpush.io.mitpush_dir("abs"), shapes=["hex"])[:2]]
    out = tmp_path / "params.json"
    assert cli.main(["calibrate", *files, "--hold-out", "2", "--out", str(out), "--window", "20"]) == 0
    printed = capsys.readouterr().out
    assert "fitting on 1 log(s) (hex)" in printed and "1 held out" in printed
    assert "held out   window 20, calibrated" in printed and (tmp_path / "params.png").stat().st_size > 0
    # the file is the fit of the first file (the second is held out), with its tag seed:
    # its vision and stationary models are the second moments of their residuals (closed form),
    # the tags' with the camera correction it learnt
    train = [calibrate_command.read_log(files[0], 0)]
    saved = Calibration.load(out)
    raw = residuals_by_cost(train, train[0].default_params().replace(camera_correction=saved.base.camera_correction))
    assert saved.logs == tuple(r.name for r in train)
    for cost in ("vision", "stationary"):
        np.testing.assert_allclose(saved.base.noise_model(cost).covariance, raw[cost].T @ raw[cost] / len(raw[cost]),
                                   rtol=1e-4)
    hexagon = jaxpush.shapes.get("hex")
    assert float(jaxpush.Params.load(out, hexagon).pressure_constant) == saved.pressure_constants["hex"]


def test_split_holds_out_every_kth_file():
    assert calibrate_command.split(list("abcdefg"), 3) == (list("abdeg"), list("cf"))
    assert calibrate_command.split(list("abc"), 0) == (list("abc"), [])


@pytest.mark.parametrize("argv, message", [
    (["calibrate", "missing.h5", "--out", "p.json"], "missing.h5: no such file"),
    (["calibrate", "log.txt", "--out", "p.json"], "log.txt: not a log jaxpush reads"),
    (["calibrate", "log.mcap", "--hold-out", "1", "--out", "p.json"], "--hold-out 1 would hold out every file"),
    (["calibrate", "log.mcap", "--out", "p.json"], "--hold-out 2: needs at least 2 files"),
    (["calibrate", "log.mcap", "--hold-out", "0", "--out", "no/where/p.json"], "not a file in an existing folder"),
])
def test_usage_errors(tmp_path, monkeypatch, capsys, argv, message):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "log.txt").write_text("")
    (tmp_path / "log.mcap").write_bytes(b"")
    with pytest.raises(SystemExit) as info:
        cli.main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
