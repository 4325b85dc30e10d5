"""End-to-end calibration (``jaxpush.calibration.end_to_end``, ``fit(method="e2e")``, ``jaxpush
calibrate --method e2e``): the refinement lowers the batch smoother's error and gives a
calibration; the command writes the refined fit; the gradient BFGS gets equals finite
differences; padding is masked out of each log's loss; the unknowns. The tests share
their compiles (one shape, one padded length, two logs per group), so they run in this order."""

import dataclasses

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpush
from jaxpush import cli
from jaxpush.cli import calibrate as calibrate_command
from jaxpush.calibration import Calibration, Refinement, fit
from jaxpush.calibration.calibrate import E2E_CONTACT, E2E_MOTION
from jaxpush.calibration.end_to_end import (CAMERA_UNITS, SCALE_RANGE, _init, _step, groups_of, mean_loss,
                                            per_log_losses, refine)
from jaxpush.calibration.residuals import residuals_by_cost
from jaxpush.io import mcap
from helpers import sticking_runs

BUCKET = 200  # ticks: evaluation.BUCKET, as the command line pads; the logs (150-180 ticks) pad to 200


@pytest.fixture(scope="module")
def runs():
    """Four labelled rect1 logs of different lengths (180, 150, 160, 170 ticks)."""
    return sticking_runs()


@pytest.fixture(scope="module")
def start(runs):
    """The starting calibration: the default parameters (c the polygon's)."""
    shape = runs[0].shape
    return Calibration(runs[0].default_params(), {shape.name: float(shape.pressure_constant)}, 1.0, "mle")


def _theta(seed=0, size=0.2):
    rng = np.random.default_rng(seed)
    return Refinement({c: jnp.asarray(rng.normal(0, size, 3)) for c in ("vision", "contact", "motion", "stationary")},
                      jnp.asarray(rng.normal(0, size)), jnp.asarray(rng.normal(0, 1.0, 3)))


def test_refinement_lowers_the_training_loss_and_is_a_calibration(runs, tmp_path):
    seen = []
    cal = fit(runs[:2], method="e2e", costs=("vision",), held_out=runs[2:], max_steps=4, callback=seen.append)
    history = cal.report["e2e"]["history"]
    assert seen == history and history[0]["step"] == 0 and history[0]["loss"] == pytest.approx(1.0)
    assert all(e["held_out"] is not None and np.isfinite(e["held_out"]) for e in history)
    assert history[-1]["loss"] < 0.9 * history[0]["loss"]
    assert [e["loss"] for e in history] == sorted((e["loss"] for e in history), reverse=True)  # accepted steps
    # the refined parameters give the final loss the history records
    theta_loss = float(mean_loss(Refinement.zeros(), cal.base,
                                 groups_of(runs[:2], cal, BUCKET))[0])
    assert theta_loss == pytest.approx(history[-1]["loss_mm_deg"], rel=1e-6)
    factor = cal.report["e2e"]["pressure_factor"]
    start = cal.report["e2e"]["start_pressure_constants"]  # the maximum-likelihood fit's
    assert cal.method == "e2e" and cal.pressure_constants["rect1"] == pytest.approx(start["rect1"] * factor)
    assert cal.report["vision"]["count"] > 0 and "camera_correction" in cal.report["vision"]  # mle's report kept
    # no contact= or motion=: the ablation's winning combination
    assert cal.base.contact_form == E2E_CONTACT
    assert (cal.base.motion_model is None) == (E2E_MOTION == "ellipsoid")
    loaded = Calibration.load(cal.save(tmp_path / "e2e.json"))
    assert loaded.method == "e2e" and loaded.pressure_constants == cal.pressure_constants
    np.testing.assert_array_equal(loaded.params(runs[0].shape).stationary.sqrt_info,
                                  cal.params(runs[0].shape).stationary.sqrt_info)


def test_calibrate_command_writes_the_refined_fit_of_the_training_files(runs, tmp_path, capsys):
    # the logs of the test above as MCAP files, two to fit and two held out: the fits'
    # compiles (same shapes and padded lengths) are shared with it, the tables' between the
    # two halves. (One sticking log alone is not enough: its stationary residuals are nearly
    # degenerate and their likelihood's BFGS stops at its step limit, reported as not converged.)
    files = [str(mcap.write(tmp_path / f"push{i}.mcap", run)) for i, run in enumerate(runs)]
    out = tmp_path / "params.json"
    assert cli.main(["calibrate", *files, "--hold-out", "2", "--out", str(out), "--window", "20",
                     "--method", "e2e", "--steps", "2", "--costs", "vision"]) == 0
    printed = capsys.readouterr().out
    assert "fitting on 2 log(s) (rect1)" in printed and "2 held out" in printed
    assert "step   0: loss" in printed and "held out" in printed.split("step   0: loss")[1].split("\n")[0]
    for row in ("window 20, mle", "window 20, e2e", "batch, e2e"):
        assert f"held out   {row}" in printed
    assert (tmp_path / "params.png").stat().st_size > 0
    # the file is the refinement of the maximum-likelihood fit of the training files' vision
    # model: that model is the second moment of the tags' residuals (closed form, with the
    # camera correction that fit learnt), the stationary prior the default's, each axis's σ
    # then divided by the refinement's axis multiplier
    train = [calibrate_command.read_log(f, 0) for f in files[0::2]]
    saved = Calibration.load(out)
    e2e = saved.report["e2e"]
    assert saved.method == "e2e" and saved.logs == tuple(r.name for r in train) and len(e2e["history"]) >= 1
    assert saved.base.contact_form == E2E_CONTACT  # no --contact or --motion: the ablation's winners
    camera_mle = np.asarray(saved.base.camera_correction) - np.asarray(e2e["camera_change"])
    default = train[0].default_params()
    raw = residuals_by_cost(train, default.replace(camera_correction=camera_mle))["vision"]
    for cost, before in (("vision", raw.T @ raw / len(raw)), ("stationary", np.asarray(default.stationary.covariance))):
        scale = 1 / np.asarray(e2e["axis_multipliers"][cost])
        np.testing.assert_allclose(saved.base.noise_model(cost).covariance, scale[:, None] * before * scale[None, :],
                                   rtol=1e-4)
    rect = jaxpush.shapes.get("rect1")
    assert float(jaxpush.Params.load(out, rect).pressure_constant) == saved.pressure_constants["rect1"]


def test_the_implicit_gradient_of_the_loss_matches_finite_differences(runs, start):
    """The gradient BFGS gets (the refinement's compiled step, evaluated once at θ) against
    central differences of the loss, for all 16 unknowns."""
    groups = groups_of(runs[:2], start, BUCKET)
    theta = _theta(2)
    unit = (jnp.ones(()), jnp.ones(()), start.base, groups)  # no preconditioning, loss not rescaled
    _, state, _ = _step(theta, _init(theta, unit), unit)
    value, grad = float(state.f_info.f), state.f_info.grad
    loss = lambda t: mean_loss(t, start.base, groups)[0]  # noqa: E731
    assert value == pytest.approx(float(loss(theta)), rel=1e-8) and value > 0  # to the smoother's tolerance
    flat, unravel = jax.flatten_util.ravel_pytree(theta)
    g = np.asarray(jax.flatten_util.ravel_pytree(grad)[0])
    eps = 1e-3  # log units: the loss is smooth on this scale; smaller steps meet the smoother's tolerance (1e-10)
    checked = 0
    for i in range(flat.size):
        step = jnp.zeros_like(flat).at[i].set(eps)
        fd = (float(loss(unravel(flat + step))) - float(loss(unravel(flat - step)))) / (2 * eps)
        assert g[i] == pytest.approx(fd, rel=1e-3, abs=1e-5 * value), f"unknown {i}"
        checked += abs(fd) > 1e-3 * value
    assert checked >= 10  # most unknowns move the loss: the comparison is not of zeros


def test_padding_is_left_out_of_each_logs_loss(runs, start):
    """Each log's loss in the padded group equals its loss alone, unpadded."""
    theta = _theta(1)
    group = groups_of(runs[:2], start, BUCKET)
    assert len(group) == 1 and group[0].truth.shape[1] == 200 and not np.asarray(group[0].valid[1]).all()
    padded, converged = per_log_losses(theta, start.base, group[0])
    assert np.asarray(converged).all()
    alone, _ = per_log_losses(theta, start.base, groups_of(runs[1:2], start, len(runs[1]))[0])
    # equal to the smoother's convergence: the two solves stop at slightly different iterates
    np.testing.assert_allclose(padded[1], alone[0], rtol=1e-7)
    assert abs(float(padded[1]) - float(padded[0])) > 1e-3 * float(padded[0])  # the two logs differ


def test_the_unknowns_scale_axes_and_move_c_and_the_camera(start):
    base = start.base
    for a, b in zip(jax.tree.leaves(Refinement.zeros().apply(base, base.pressure_constant)), jax.tree.leaves(base)):
        np.testing.assert_array_equal(a, b)
    theta = _theta()
    p = theta.apply(base, 0.05)
    bound = np.log(SCALE_RANGE)
    for cost, u in theta.scales.items():
        s = bound * np.tanh(np.asarray(u) / bound)
        m = np.exp(s)  # each axis's σ divided by m, the correlations kept
        expected = np.asarray(base.noise_model(cost).covariance) / np.outer(m, m)
        np.testing.assert_allclose(p.noise_model(cost).covariance, expected, rtol=1e-10,
                                   atol=1e-12 * np.abs(expected).max())
        assert p.noise_model(cost).huber == base.noise_model(cost).huber
    np.testing.assert_allclose(p.pressure_constant, 0.05 * np.exp(bound * np.tanh(float(theta.pressure) / bound)))
    np.testing.assert_allclose(p.camera_correction, np.asarray(theta.camera) * CAMERA_UNITS)
    huge = Refinement({"motion": jnp.full(3, 1e3)}, jnp.asarray(-1e3), jnp.zeros(3))
    np.testing.assert_allclose(huge.axis_scales()["motion"], SCALE_RANGE, rtol=1e-12)  # bounded
    np.testing.assert_allclose(huge.pressure_multiplier(), 1 / SCALE_RANGE, rtol=1e-12)


def test_refine_refuses_unlabelled_runs(runs, start):
    unlabelled = dataclasses.replace(runs[0], truth=None)
    with pytest.raises(ValueError, match="refine: run .* has no ground truth"):
        refine([unlabelled], start)
    with pytest.raises(ValueError, match="refine: no runs given"):
        refine([], start)
