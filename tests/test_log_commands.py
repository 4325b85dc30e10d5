"""The command line's log commands (jaxpush simulate / convert / estimate), run in process
through ``jaxpush.cli.main`` (the usage errors also as a real subprocess), and
``jaxpush.io.mcap.add_estimates``."""

import json
import subprocess
import sys

import numpy as np
import pytest
from mcap.reader import make_reader

import jaxpush
from jaxpush import cli, params_file
from jaxpush.io import mcap as M


def _counts(path):
    with open(path, "rb") as stream:
        summary = make_reader(stream).get_summary()
    return {ch.topic: summary.statistics.channel_message_counts[cid] for cid, ch in summary.channels.items()}


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cli")
    path = folder / "push.mcap"
    assert cli.main(["simulate", "--shape", "rect1", "--surface", "plywood", "--seed", "1", "--pushes", "1",
                     "-o", str(path)]) == 0
    return folder, path


def test_simulate_writes_the_simulators_run(simulated):
    _, path = simulated
    run = M.read(path)
    again = jaxpush.sim.random_pushes("rect1", "plywood", seed=1, num_pushes=1)
    np.testing.assert_array_equal(np.asarray(run.measurements.finger_force), np.asarray(again.measurements.finger_force))
    np.testing.assert_array_equal(run.truth, again.truth)


def test_estimate_copies_the_log_and_adds_the_estimates(simulated, capsys):
    folder, path = simulated
    out = folder / "out.mcap"
    assert cli.main(["estimate", str(path), "-o", str(out), "--window", "20"]) == 0
    printed = capsys.readouterr().out
    assert "trans. RMSE (mm)" in printed and "vision only" in printed and (folder / "out.png").stat().st_size > 0
    before, after = _counts(path), _counts(out)
    assert {k: after[k] for k in before} == before  # every input message copied
    run = M.read(path)
    assert after["/estimate/window"] == len(run)
    # the estimates in the copy are the window's own, with a covariance and the health's fresh flag
    poses, health, covariances = jaxpush.WindowEstimator(run.shape, run.default_params(), size=20).run_with_covariance(
        run.measurements)
    with open(out, "rb") as stream:
        messages = [json.loads(m.data) for _, _, m in make_reader(stream).iter_messages(topics=["/estimate/window"])]
    np.testing.assert_allclose([[m["x"], m["y"], m["theta"]] for m in messages], np.asarray(poses), rtol=0, atol=1e-12)
    np.testing.assert_allclose([m["covariance"] for m in messages], np.asarray(covariances).reshape(-1, 9), rtol=1e-9)
    assert [m["fresh"] for m in messages] == np.asarray(health.fresh).tolist()
    # the RMSE printed is the window's against the truth
    err = jaxpush.metrics.rmse(np.asarray(poses), run.truth)
    assert f"{err.trans_rmse_mm:.2f}" in printed
    # and the copy reads back as the same run
    np.testing.assert_array_equal(np.asarray(M.read(out).measurements.vision_pose),
                                  np.asarray(run.measurements.vision_pose))


def test_estimate_with_the_camera_offset_learns_it_and_says_so(simulated, capsys):
    """``--camera-offset``: the estimates are the window's with the offset's prior of the
    default σ (20 mm, 20 mm, 2°), and the offset it learnt is printed."""
    folder, path = simulated
    out = folder / "offset.mcap"
    assert cli.main(["estimate", str(path), "-o", str(out), "--window", "20", "--camera-offset"]) == 0
    printed = capsys.readouterr().out
    run = M.read(path)
    prior = jaxpush.NoiseModel.from_sigmas([0.02, 0.02, np.radians(2.0)])
    solution = jaxpush.WindowEstimator(run.shape, run.default_params().replace(camera_offset_prior=prior),
                                       size=20).run(run.measurements)
    offset = np.asarray(solution.camera_offset)
    assert f"camera offset learnt (window, at the end of the log): x {offset[0] * 1e3:+.2f}" in printed
    with open(out, "rb") as stream:
        messages = [json.loads(m.data) for _, _, m in make_reader(stream).iter_messages(topics=["/estimate/window"])]
    np.testing.assert_allclose([[m["x"], m["y"], m["theta"]] for m in messages], np.asarray(solution.poses), atol=1e-12)


@pytest.mark.slow
def test_the_demo_shows_the_window_that_learns_the_camera_offset_beside_the_plain_one(tmp_path):
    """``jaxpush demo`` as a new user runs it (its own process): the Table II rows, the
    figures and results.json, where the window that learns the simulated camera's offset
    on line is closer to the truth than the one that takes the camera as it is."""
    done = subprocess.run([sys.executable, "-m", "jaxpush.cli", "demo", "--out", str(tmp_path / "demo"), "--window",
                           "50"], capture_output=True, text=True, timeout=1200)
    assert done.returncode == 0, done.stderr
    assert "window 50 + offset" in done.stdout and "camera offset learnt on line by the end" in done.stdout
    results = json.loads((tmp_path / "demo" / "results.json").read_text())
    rmse = results["rmse"]
    assert rmse["window 50 + offset"]["trans_rmse_mm"] < 0.6 * rmse["window 50"]["trans_rmse_mm"]
    assert all((tmp_path / "demo" / name).stat().st_size > 0 for name in ("scene.png", "errors.png"))


def test_window_covariance_is_the_states_newest_covariance(simulated):
    run = M.read(simulated[1])
    meas = run.measurements
    est = jaxpush.WindowEstimator(run.shape, run.default_params(), size=20)
    poses, _, covariances = est.run_with_covariance(meas)  # compiled by the test above (same shapes)
    state = est.init(jaxpush.vision_baseline(meas).poses[0])
    for t in (0, 1, 2):
        state, _ = est.step(state, meas[t])
        np.testing.assert_allclose(np.asarray(covariances[t]), np.asarray(state.newest_covariance), rtol=1e-9,
                                   atol=1e-18)
    assert np.all(np.linalg.eigvalsh(np.asarray(covariances)) > 0)


def test_estimate_with_a_parameter_file_uses_it_and_writes_the_ekf_covariance(simulated, capsys):
    from jaxpush.solvers.ekf import ekf_with_covariance

    folder, path = simulated
    run = M.read(path)
    params = run.default_params().replace(
        contact_threshold=0.8, stationary=jaxpush.NoiseModel.from_sigmas([2e-3, 2e-3, 0.02], name="stationary"))
    # a calibration's file: c per shape (the log's rect1 gets its own), a multiplier for others
    params_file.save(params, folder / "params.json", method="by hand", pressure_constants={"rect1": 0.045},
                             pressure_multiplier=1.3)
    params = params.replace(pressure_constant=0.045)
    out = folder / "ekf.mcap"
    assert cli.main(["estimate", str(path), "-o", str(out), "--estimator", "ekf", "--params",
                     str(folder / "params.json")]) == 0
    assert "parameters from" in capsys.readouterr().out
    poses, covariances = ekf_with_covariance(run.measurements, run.shape, params)
    with open(out, "rb") as stream:
        messages = [json.loads(m.data) for _, _, m in make_reader(stream).iter_messages(topics=["/estimate/ekf"])]
    np.testing.assert_allclose([[m["x"], m["y"], m["theta"]] for m in messages], np.asarray(poses), rtol=0, atol=1e-12)
    np.testing.assert_allclose([m["covariance"] for m in messages], np.asarray(covariances).reshape(-1, 9), rtol=1e-9)
    default = np.asarray(jaxpush.ekf(run.measurements, run.shape, run.default_params()))
    assert np.abs(default - np.asarray(poses)).max() > 1e-4  # the file's parameters made a difference


def test_convert_gives_the_mit_readers_run(tmp_path):
    source = jaxpush.io.mitpush_files(jaxpush.io.mitpush_dir("abs"), shapes=["hex"])[0]
    out = tmp_path / "hex.mcap"
    assert cli.main(["convert", str(source), "-o", str(out), "--vision-seed", "4"]) == 0
    run, back = jaxpush.io.read_mitpush(source, vision_seed=4), M.read(out)
    np.testing.assert_array_equal(np.asarray(run.measurements.finger_force), np.asarray(back.measurements.finger_force))
    np.testing.assert_allclose(run.truth, back.truth, rtol=0, atol=1e-9)


@pytest.mark.parametrize("argv, message", [
    (["simulate", "--shape", "disc", "-o", "x.mcap"], "argument --shape: invalid choice: 'disc' (choose from 'butter', "),
    (["convert", "missing.h5", "-o", "x.mcap"], "missing.h5: no such file"),
    (["estimate", "missing.mcap", "-o", "x.mcap"], "missing.mcap: no such file"),
    (["simulate", "-o", "no/such/folder/x.mcap"], "the folder 'no/such/folder' does not exist"),
    (["demo", "--params", "none.json"], "--params: none.json: no such parameter file"),
    (["demo", "--params", "none.json", "--motion-form", "safe"], "the parameter file given with --params sets"),
])
def test_usage_errors_are_one_line_before_any_work(tmp_path, monkeypatch, capsys, argv, message):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exit_info:
        cli.main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and not list(tmp_path.iterdir())


def test_a_bad_log_is_one_line_from_a_real_process(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file")
    done = subprocess.run([sys.executable, "-m", "jaxpush.cli", "estimate", str(bad), "-o", str(tmp_path / "o.mcap")],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 2
    assert done.stderr.strip().count("\n") == 0 and "not a readable MCAP file" in done.stderr
    assert "Traceback" not in done.stderr and not (tmp_path / "o.mcap").exists()
    done = subprocess.run([sys.executable, "-m", "jaxpush.cli", "simulate", "--surface", "ice", "-o",
                           str(tmp_path / "o.mcap")], capture_output=True, text=True, timeout=300)
    assert done.returncode == 2 and "argument --surface: invalid choice: 'ice'" in done.stderr
    log = tmp_path / "log.mcap"
    log.write_bytes(b"")
    (tmp_path / "p.json").write_text("{")
    done = subprocess.run([sys.executable, "-m", "jaxpush.cli", "estimate", str(log), "-o", str(tmp_path / "o.mcap"),
                           "--params", str(tmp_path / "p.json")], capture_output=True, text=True, timeout=300)
    assert done.returncode == 2 and "--params: " in done.stderr and "p.json: not a JSON parameter file" in done.stderr
