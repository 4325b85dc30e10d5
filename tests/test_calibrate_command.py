"""``jaxpush calibrate``: the file it writes is the fit of its training logs, its table and
figure, and its usage errors."""

import numpy as np
import pytest

import jaxpush
from jaxpush import calibrate_command, cli
from jaxpush.calibration import Calibration
from jaxpush.calibration.residuals import residuals_by_cost


def test_calibrate_writes_the_fit_of_the_training_files(tmp_path, capsys):
    # one file to fit, one held out: both tables' estimators share one compile (same batch and length)
    files = [str(f) for f in jaxpush.io.mitpush_files(jaxpush.io.mitpush_dir("abs"), shapes=["hex"])[:2]]
    out = tmp_path / "params.json"
    assert cli.main(["calibrate", *files, "--hold-out", "2", "--out", str(out), "--window", "20",
                     "--method", "e2e", "--steps", "2"]) == 0
    printed = capsys.readouterr().out
    assert "fitting on 1 log(s) (hex)" in printed and "1 held out" in printed
    assert "step   0: loss" in printed and "held out" in printed.split("step   0: loss")[1].split("\n")[0]
    for row in ("window 20, mle", "window 20, e2e", "batch, e2e"):
        assert f"held out   {row}" in printed
    assert (tmp_path / "params.png").stat().st_size > 0
    # the file is the refinement of the maximum-likelihood fit of the first file (the second
    # is held out), with its tag seed: the vision and stationary models are the second
    # moments of their residuals (closed form; the tags' with the camera correction that
    # fit learnt), each axis's σ then divided by the refinement's axis multiplier
    train = [calibrate_command.read_log(files[0], 0)]
    saved = Calibration.load(out)
    e2e = saved.report["e2e"]
    assert saved.method == "e2e" and saved.logs == tuple(r.name for r in train) and len(e2e["history"]) >= 1
    camera_mle = np.asarray(saved.base.camera_correction) - np.asarray(e2e["camera_change"])
    raw = residuals_by_cost(train, train[0].default_params().replace(camera_correction=camera_mle))
    for cost in ("vision", "stationary"):
        scale = 1 / np.asarray(e2e["axis_multipliers"][cost])
        mle = raw[cost].T @ raw[cost] / len(raw[cost])
        np.testing.assert_allclose(saved.base.noise_model(cost).covariance, scale[:, None] * mle * scale[None, :],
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
