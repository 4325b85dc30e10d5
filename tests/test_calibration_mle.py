"""Maximum-likelihood calibration: the closed form, the objective's gradients, recovery of c
on a small simulation, the Calibration's file, residual statistics and bad input."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpush
from jaxpush.calibration import Calibration, fit, residual_statistics
from jaxpush.calibration.calibrate import MLE_COSTS
from jaxpush.calibration.likelihood import FreeAxes, MotionLikelihood, _theta0, fit_noise_model, gaussian_nll
from jaxpush.calibration.residuals import group_by_shape, residuals_by_cost
from helpers import central_difference


def _correlated(n, seed=0):
    rng = np.random.default_rng(seed)
    cov = np.array([[4e-6, 1e-6, 3e-5], [1e-6, 9e-6, -2e-5], [3e-5, -2e-5, 2.5e-3]])
    return rng.multivariate_normal(np.zeros(3), cov, size=n), cov


def test_mle_is_the_sample_second_moment():
    r, _ = _correlated(4000)
    base = jaxpush.NoiseModel.from_sigmas([1e-2, 1e-2, 1e-1], huber=2.0, name="vision")
    one = fit_noise_model(r, base)
    assert one.converged and one.count == 4000
    np.testing.assert_allclose(one.model.covariance, r.T @ r / len(r), rtol=1e-5, atol=1e-12)
    assert float(one.model.huber) == 2.0  # the robust threshold is kept
    assert one.nll_after < one.nll_before
    # the closed form's ℓ is the minimum: no nearby model is more likely
    best = jaxpush.noise.sqrt_information(r.T @ r / len(r))
    assert one.nll_after == pytest.approx(float(gaussian_nll(best, jnp.asarray(r))), abs=1e-9)


def test_an_identically_zero_axis_keeps_the_base_model():
    r, _ = _correlated(500, seed=1)
    r[:, 2] = 0.0  # the paper motion form's third row
    base = jaxpush.NoiseModel.from_sigmas([1.0, 2.0, 3.0], name="motion")
    model = fit_noise_model(r, base).model
    np.testing.assert_allclose(np.asarray(model.covariance)[:2, :2], r[:, :2].T @ r[:, :2] / len(r), rtol=1e-5)
    np.testing.assert_array_equal(np.asarray(model.sqrt_info)[2], [0.0, 0.0, 1 / 3.0])


def test_the_log_cholesky_nll_gradient_matches_finite_differences():
    r, _ = _correlated(300, seed=2)
    axes = FreeAxes.of(r, "vision")
    theta = {"log_diag": jnp.array([0.1, -0.2, 0.3]), "lower": jnp.array([0.2, -0.1, 0.4])}
    grad = jax.grad(lambda t: axes.nll(t, jnp.asarray(r)))(theta)
    for key, i in (("log_diag", 0), ("log_diag", 2), ("lower", 1)):
        def f(v, key=key, i=i):
            return axes.nll({**theta, key: theta[key].at[i].set(v)}, jnp.asarray(r))
        assert float(grad[key][i]) == pytest.approx(central_difference(f, float(theta[key][i]), 1e-6), rel=1e-6)


@pytest.mark.parametrize("residuals, message", [
    (np.zeros((0, 3)), "has no residuals in the data"),
    (np.zeros((40, 3)), "has only zero residuals"),
    (np.ones((5, 3)), "has 5 residuals in the data, too few"),
])
def test_a_cost_without_enough_residuals_is_refused(residuals, message):
    with pytest.raises(ValueError, match=f"'contact' {message}"):
        fit_noise_model(residuals, jaxpush.NoiseModel.from_sigmas([1.0, 1.0, 1.0], name="contact"))


@pytest.fixture(scope="module")
def simulated():
    """Two labelled random-push logs of rect1 and one of ellip2 (true c = 1.15 × the polygon's)."""
    runs = [jaxpush.sim.random_pushes("rect1", "plywood", seed=s, num_pushes=4) for s in (0, 1)]
    runs.append(jaxpush.sim.random_pushes("ellip2", "plywood", seed=2, num_pushes=4))
    return runs


@pytest.fixture(scope="module")
def calibration(simulated):
    return fit(simulated)


def test_motion_likelihood_gradient_in_c_matches_finite_differences(simulated):
    params = simulated[0].default_params()
    likelihood = MotionLikelihood(group_by_shape(simulated, params.contact_threshold), params)
    theta = _theta0(likelihood.axes.free.size)

    def f(log_c):
        return likelihood.nll(theta, [jnp.exp(log_c), jnp.asarray(likelihood.polygon_c[1])])

    x = float(np.log(likelihood.polygon_c[0]))
    assert float(jax.grad(f)(jnp.asarray(x))) == pytest.approx(central_difference(f, x, 1e-5), rel=1e-5)


def test_fit_recovers_the_simulators_pressure_constant(simulated, calibration):
    true_scale = simulated[0].settings["model"]["c_scale"]
    for run in (simulated[0], simulated[2]):
        truth = true_scale * float(run.shape.pressure_constant)
        assert calibration.pressure_constants[run.shape.name] == pytest.approx(truth, rel=0.08)
    assert calibration.pressure_multiplier == pytest.approx(true_scale, rel=0.08)
    assert all(calibration.report[c]["converged"] for c in MLE_COSTS)
    assert all(calibration.report[c]["nll_after"] <= calibration.report[c]["nll_before"] + 1e-12 for c in MLE_COSTS)
    # the stationary model is the second moment of the true per-tick motion while a finger touches
    raw = residuals_by_cost(simulated, simulated[0].default_params(), while_touching=("stationary",))["stationary"]
    np.testing.assert_allclose(calibration.base.stationary.covariance, raw.T @ raw / len(raw), rtol=1e-4)


def test_fit_learns_the_camera_correction(simulated, calibration):
    """The three logs share camera 0: the learnt correction undoes its extrinsic error
    (within the per-run bias, σ 1 mm and 0.1° per run) and the corrected tags centre on the truth."""
    from jaxpush.geometry import compose
    from jaxpush.sim.sensors import camera_error

    E = camera_error(simulated[0].settings["camera_seed"])
    assert np.hypot(*E[:2]) > 5e-3  # a visible error to undo
    left = np.asarray(compose(jnp.asarray(calibration.base.camera_correction), jnp.asarray(E)))
    assert np.hypot(*left[:2]) < 2e-3 and abs(left[2]) < np.radians(0.3)
    corrected = residual_statistics(simulated, calibration.params)["vision"].mean
    raw = residual_statistics(simulated, simulated[0].default_params())["vision"].mean
    assert np.hypot(*corrected[:2]) < 1.5e-3 < np.hypot(*raw[:2])


def test_calibration_params_for_any_shape_and_its_file(tmp_path, calibration):
    rect1, hexagon = jaxpush.shapes.get("rect1"), jaxpush.shapes.get("hex")
    assert float(calibration.params(rect1).pressure_constant) == calibration.pressure_constants["rect1"]
    assert float(calibration.params(hexagon).pressure_constant) == pytest.approx(
        calibration.pressure_multiplier * float(hexagon.pressure_constant), rel=1e-15)
    path = calibration.save(tmp_path / "cal.json")
    back = Calibration.load(path)
    assert back.pressure_constants == calibration.pressure_constants and back.method == "mle"
    assert back.pressure_multiplier == calibration.pressure_multiplier and back.logs == calibration.logs
    for shape in (rect1, hexagon):
        for a, b in zip(jax.tree.leaves(calibration.params(shape)), jax.tree.leaves(jaxpush.Params.load(path, shape))):
            np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="without a calibration's pressure multiplier"):
        Calibration.load(jaxpush.Params.default().save(tmp_path / "plain.json"))


def test_residual_statistics(simulated, calibration):
    stats = residual_statistics(simulated, calibration.base)
    assert set(stats) == {"vision", "contact", "stationary", "motion"}
    vision = stats["vision"]
    centred = vision.raw - vision.raw.mean(0)
    np.testing.assert_allclose(vision.covariance, centred.T @ centred / (vision.count - 1), rtol=1e-12)
    np.testing.assert_allclose(np.diag(vision.correlation), 1.0)
    # whitened by the fitted model, the residuals have unit second moment
    w = stats["contact"].whitened
    np.testing.assert_allclose(w.T @ w / len(w), np.eye(3), atol=1e-4)
    normal, observed = stats["contact"].qq(0)
    assert normal.shape == observed.shape == (200,) and np.all(np.diff(observed) >= 0)
    assert normal[0] == pytest.approx(-2.807, abs=1e-3)  # the 0.25 % quantile of N(0, 1)
    assert np.isnan(stats["motion"].skewness[2])  # the paper form's third row is identically zero


def test_costs_not_fitted_keep_the_base(simulated):
    base = simulated[0].default_params()
    only = fit(simulated[:1], costs=("contact",))
    assert set(only.report) == {"contact", "held_out"} and only.report["held_out"] is None
    for cost in ("vision", "motion", "stationary", "initial"):
        np.testing.assert_array_equal(only.base.noise_model(cost).sqrt_info, base.noise_model(cost).sqrt_info)
    np.testing.assert_array_equal(only.base.camera_correction, base.camera_correction)
    assert only.pressure_multiplier == 1.0
    assert only.pressure_constants == {"rect1": float(simulated[0].shape.pressure_constant)}
    with pytest.raises(ValueError, match="costs must be a non-empty subset"):
        fit(simulated[:1], costs=("initial",))


def test_fit_refuses_unlabelled_runs_and_unknown_methods(simulated):
    run = simulated[0]
    unlabelled = jaxpush.Run(run.measurements, None, run.t, run.shape, run.finger_radius, name="blind")
    with pytest.raises(ValueError, match="run 'blind' has no ground truth"):
        fit([unlabelled])
    with pytest.raises(ValueError, match="no runs given"):
        fit([])
    with pytest.raises(ValueError, match="method must be one of"):
        fit([run], method="magic")


def test_stationary_residuals_while_touching_are_the_links_next_to_a_touching_tick(simulated):
    run = simulated[0]
    params = run.default_params()
    every = residuals_by_cost([run], params)["stationary"]
    touched = residuals_by_cost([run], params, while_touching=("stationary",))["stationary"]
    contact = np.asarray(run.measurements.with_contact(params.contact_threshold).contact).any(axis=-1)
    links = contact[1:] | contact[:-1]
    assert 0 < len(touched) == links.sum() < len(every) == len(run) - 1
    np.testing.assert_array_equal(touched, every[links])
