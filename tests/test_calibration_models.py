"""Learning the motion model and the contact form in calibration (``fit(..., motion=,
contact=)``): the one-step objective (closed forms), the training through the smoother
(its gradient against central differences, Adam with early stopping), and the learnt
model saved, loaded and run by the smoothers."""

import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpush
from helpers import sticking_runs
from jaxpush.calibration import Calibration, Refinement, fit, one_step
from jaxpush.calibration.end_to_end import groups_of, mean_loss, refine_adam
from jaxpush.costs import Push, Quartic, Residual

BUCKET = 200


@pytest.fixture(scope="module")
def runs():
    return sticking_runs()


def _links(d, twist, runs_of):
    """:class:`one_step.Links` whose wrench is ``d`` itself (N, 3), under the identity model."""
    n = d.shape[0]
    push = Push(jnp.zeros((n, 1, 2)), jnp.zeros((n, 1, 2)), jnp.ones((n, 1, 2)), jnp.full(n, 0.05))
    return one_step.Links(jnp.asarray(d), push, jnp.asarray(twist), jnp.asarray(runs_of), int(max(runs_of)) + 1)


def test_direction_loss_and_rotation_error_closed_forms():
    """Twists along the prediction: loss 0 and no rotation error; a twist turned by a known
    angle in the (v, ℓω) space: sin² of it; the rotation error is that of the summed ω̂."""
    identity = Residual.create()
    rng = np.random.default_rng(0)
    d = rng.normal(size=(6, 3))
    assert float(one_step.direction_loss(identity, [_links(d, 3.0 * d, [0, 0, 0, 1, 1, 1])])) == pytest.approx(
        0.0, abs=1e-14)
    assert one_step.rotation_error(identity, [_links(d, 3.0 * d, [0, 0, 0, 1, 1, 1])]) == pytest.approx(0.0, abs=1e-9)
    # the same translation, the rotation part of the twist changed: known ω̂ − ω per run
    d = np.array([[1.0, 0.0, 0.5], [0.0, 2.0, -1.0]])
    twist = np.array([[0.01, 0.0, 0.0], [0.0, 0.02, 0.0]])  # (v_x, v_y, ℓω): no rotation
    links = [_links(d, twist, [0, 1])]
    # λ = 0.01 and 0.01; ω̂ = λ d_ω / ℓ = 0.1 and −0.2 rad, true 0
    expected = np.degrees(np.sqrt((0.1**2 + 0.2**2) / 2))
    assert one_step.rotation_error(identity, links) == pytest.approx(expected, rel=1e-12)
    cos2 = np.array([1 / 1.25, 4 / 5])  # cos² of the angle between d and the twist
    assert float(one_step.direction_loss(identity, links)) == pytest.approx(np.mean(1 - cos2), rel=1e-12)


@pytest.fixture(scope="module")
def quartic_fit(runs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # the held-out comparison: tested in test_calibration_held_out
        return fit(runs[:2], method="e2e", held_out=runs[2:], max_steps=3, motion="quartic", bucket=BUCKET)


def test_fit_learns_a_quartic_and_the_file_keeps_it(quartic_fit, runs, tmp_path):
    cal = quartic_fit
    assert isinstance(cal.base.motion_model, Quartic) and cal.method == "e2e"
    entry = cal.report["motion_model"]
    assert entry["type"] == "Quartic" and entry["objective"] == "smoother"
    # the one-step fit lowered its own objective on the training runs from the ellipsoid's
    assert entry["one_step"]["train"]["direction_loss"] < entry["start"]["train"]["direction_loss"]
    assert not np.allclose(np.asarray(cal.base.motion_model.forms), np.asarray(Quartic.from_ellipsoid().forms))
    back = Calibration.load(cal.save(tmp_path / "q.json"))
    shape = runs[0].shape
    meas = runs[2].measurements
    want = jaxpush.smooth(meas, shape, cal.params(shape)).poses
    got = jaxpush.smooth(meas, shape, back.params(shape)).poses
    np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    assert cal.report["held_out"]["logs"] == 2


def test_the_loss_gradient_wrt_the_models_arrays_matches_central_differences(runs):
    """Relative 1e-4 on the quartic's forms (the unknowns added for a motion model), away
    from the ellipsoid, every log's smoother converged."""
    shape = runs[0].shape
    base = runs[0].default_params().replace(motion_model=Quartic.from_ellipsoid())
    start = Calibration(base, {shape.name: float(shape.pressure_constant)}, 1.0, "mle")
    groups = groups_of(runs[:2], start, BUCKET)
    theta = Refinement.zeros(model=base.motion_model)
    theta = jax.tree.map(lambda v: v + 0.02 * jnp.asarray(np.random.default_rng(1).normal(size=v.shape)), theta)
    loss = jax.jit(lambda t: mean_loss(t, base, groups))
    assert int(loss(theta)[1]) == 0
    forms = np.asarray(jax.grad(lambda t: mean_loss(t, base, groups)[0])(theta).model.forms)
    assert np.abs(forms).max() > 0
    eps = 1e-3  # the loss is smooth on this scale; its curvature makes 1e-2 too coarse
    for index in [(0, 0), (2, 1), (4, 2), (5, 0)]:
        def at(v):
            return float(loss(Refinement(theta.scales, theta.pressure, theta.camera,
                                         Quartic(theta.model.forms.at[index].set(v))))[0])

        x = float(theta.model.forms[index])
        fd = (at(x + eps) - at(x - eps)) / (2 * eps)
        assert forms[index] == pytest.approx(fd, rel=1e-4, abs=1e-6 * np.abs(forms).max()), index


def test_adam_refinement_of_a_residual_model_lowers_the_loss_and_stops_early(runs):
    """With a residual model on the friction form: the training loss falls, the result is
    the step with the lowest held-out loss, and a patience of 1 stops at the first step
    that does not improve it."""
    cal = fit(runs[:2], contact="friction", bucket=BUCKET)
    cal = Calibration(cal.base.replace(motion_model=Residual.create(width=4)), cal.pressure_constants,
                      cal.pressure_multiplier, "mle")
    result = refine_adam(runs[:2], cal, held_out=runs[2:], max_steps=6, patience=1, bucket=BUCKET)
    history = result.history
    assert history[1]["loss_mm_deg"] < history[0]["loss_mm_deg"]
    scores = [e["held_out"] for e in history]
    best = int(np.argmin(scores))
    groups = groups_of(runs[2:], cal, BUCKET)
    assert float(mean_loss(result.theta, cal.base, groups)[0]) == pytest.approx(scores[best], rel=1e-9)
    if result.converged:  # stopped by patience: the last step did not improve on the best
        assert scores[-1] >= scores[best] and len(history) <= 7
    assert result.theta.model is not None
    assert any(float(jnp.abs(w).max()) > 0 for w, _ in result.theta.model.layers[-1:])


def test_calibrate_command_learns_a_quartic_on_the_friction_form(runs, tmp_path, capsys):
    """``jaxpush calibrate --contact friction --motion quartic`` (mle): the file holds the
    friction form and the one-step-fitted quartic, and the command prints its scores."""
    from jaxpush import cli
    from jaxpush.io import mcap

    files = [str(mcap.write(tmp_path / f"push{i}.mcap", run)) for i, run in enumerate(runs)]
    out = tmp_path / "params.json"
    assert cli.main(["calibrate", *files, "--hold-out", "2", "--out", str(out), "--window", "20",
                     "--contact", "friction", "--motion", "quartic"]) == 0
    printed = capsys.readouterr().out
    assert "Quartic motion model, one-step fit" in printed and "held out  direction loss" in printed
    saved = Calibration.load(out)
    assert saved.base.contact_form == "friction" and isinstance(saved.base.motion_model, Quartic)
    entry = saved.report["motion_model"]
    assert entry["one_step"]["train"]["direction_loss"] <= entry["start"]["train"]["direction_loss"]
    loaded = jaxpush.Params.load(out, runs[0].shape)
    np.testing.assert_array_equal(np.asarray(loaded.motion_model.forms), np.asarray(saved.base.motion_model.forms))


def test_adam_refinement_stops_at_the_best_step_when_the_smoother_fails(runs, monkeypatch):
    """A step after which the loss is not finite ends the refinement at the best step before
    it, with a warning; a non-finite loss at the start is an error. The smoother's loss is
    replaced by (u − 1)² of the pressure unknown u, not finite from the ``fail_at``-th call."""
    import jaxpush.calibration.end_to_end as e2e

    seen, fail_at = [], [3]

    def loss_and_gradient(theta, base, groups):
        seen.append(theta)
        u = theta.pressure
        value = jnp.where(len(seen) > fail_at[0], jnp.nan, (u - 1.0) ** 2)
        grad = jax.tree.map(jnp.zeros_like, theta)
        return (value, 0), eqx.tree_at(lambda t: t.pressure, grad, 2.0 * (u - 1.0))

    monkeypatch.setattr(e2e, "_loss_and_gradient", loss_and_gradient)
    monkeypatch.setattr(e2e, "groups_of", lambda *a, **k: None)
    cal = Calibration(runs[0].default_params(), {}, 1.0, "default")
    with pytest.warns(UserWarning, match="keeping the best step"):
        result = refine_adam(runs[:2], cal, max_steps=10)
    losses = [e["loss_mm_deg"] for e in result.history]
    assert len(losses) == fail_at[0] and np.all(np.diff(losses) < 0)  # every step before the failure improved
    assert float(result.theta.pressure) == float(seen[fail_at[0] - 1].pressure) > 0.0
    seen.clear()
    fail_at[0] = 0
    with pytest.raises(FloatingPointError, match="at step 0"):
        refine_adam(runs[:2], cal, max_steps=10)
