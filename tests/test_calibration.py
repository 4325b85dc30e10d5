"""jaxpush.calibration: the scales, the tracking loss's gradient and the fit."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpush
from jaxpush.calibration import NoiseScales, fit_noise_scales, tracking_loss
from helpers import short_log

T = 40


@pytest.fixture(scope="module")
def logs():
    shape, _ = short_log(num_pushes=1, push_ticks=25, gap_ticks=5)
    params = jaxpush.Params.default(shape)
    metas, truths = [], []
    for seed in (0, 1):
        log = short_log(seed=seed, num_pushes=1, push_ticks=25, gap_ticks=5)[1]
        metas.append(log.measurements[:T].with_contact(params.contact_threshold))
        truths.append(np.asarray(log.truth[:T]))
    meas = jax.tree.map(lambda *a: jnp.stack(a), *metas)
    valid = np.ones((2, T), bool)
    valid[1, -5:] = False  # the second log's last ticks count as padding
    return shape, params, meas, np.stack(truths), valid


@pytest.fixture(scope="module")
def loss_of_scales(logs):
    shape, params, meas, truth, valid = logs
    first = jax.tree.map(lambda a: a[0], meas)
    return jax.jit(jax.value_and_grad(lambda s, x: tracking_loss(s.apply(params), first, x, valid[0], shape)))


def test_zero_scales_leave_the_parameters_unchanged(logs):
    params = logs[1]
    for a, b in zip(jax.tree.leaves(NoiseScales.zeros().apply(params)), jax.tree.leaves(params)):
        np.testing.assert_array_equal(a, b)


def test_scales_multiply_whole_costs(logs):
    params = logs[1]
    s = NoiseScales({"contact": 0.5, "motion": -1.0, "stationary": 0.25}, 0.1)
    p = s.apply(params)
    np.testing.assert_allclose(p.contact.sqrt_info, params.contact.sqrt_info * np.exp(0.5), rtol=1e-15)
    np.testing.assert_allclose(p.motion.sqrt_info, params.motion.sqrt_info * np.exp(-1.0), rtol=1e-15)
    np.testing.assert_allclose(p.stationary.sqrt_info, params.stationary.sqrt_info * np.exp(0.25), rtol=1e-15)
    np.testing.assert_allclose(p.pressure_constant, params.pressure_constant * np.exp(0.1), rtol=1e-15)
    np.testing.assert_array_equal(p.vision.sqrt_info, params.vision.sqrt_info)
    assert p.contact.huber == params.contact.huber and p.vision.huber == params.vision.huber
    with pytest.raises(ValueError, match="not factor kinds"):
        NoiseScales({"tag": 0.1})
    assert s.as_dict()["motion"] == pytest.approx(np.exp(-1.0))


def test_tracking_loss_gradient_matches_finite_differences(logs, loss_of_scales):
    truth = logs[3][0]
    s0 = NoiseScales({"contact": 0.3, "motion": -0.2, "stationary": 0.1}, 0.05)
    value, grad = loss_of_scales(s0, truth)
    assert np.isfinite(float(value)) and float(value) > 0
    eps = 1e-4
    def at(name, v):
        if name == "pressure_constant":
            return NoiseScales(s0.weights, v)
        return NoiseScales({**s0.weights, name: v}, s0.pressure_constant)

    def value(scales, name):
        return scales.pressure_constant if name == "pressure_constant" else scales.weights[name]

    for name in ("contact", "motion", "stationary", "pressure_constant"):
        x = float(value(s0, name))
        fd = (float(loss_of_scales(at(name, x + eps), truth)[0])
              - float(loss_of_scales(at(name, x - eps), truth)[0])) / (2 * eps)
        np.testing.assert_allclose(float(value(grad, name)), fd, rtol=3e-3, atol=1e-6, err_msg=name)


def test_tracking_loss_ignores_padding(logs):
    shape, params, meas, truth, valid = logs
    moved = truth[0].copy()
    loss = lambda x, v: float(tracking_loss(params, jax.tree.map(lambda a: a[0], meas), x, v, shape))  # noqa: E731
    mask = np.arange(T) < T - 5
    moved[-5:] += 0.05  # 50 mm wrong, but on padded ticks only
    assert loss(moved, mask) == pytest.approx(loss(truth[0], mask), rel=1e-12)
    assert loss(moved, np.ones(T, bool)) > loss(truth[0], np.ones(T, bool)) + 1.0


def test_fit_lowers_the_loss_from_a_bad_start(logs):
    shape, params, meas, truth, valid = logs
    start = NoiseScales({"contact": -2.0, "motion": 0.0, "stationary": 1.5})  # touch nearly ignored, prior too stiff
    scales, history = fit_noise_scales(meas, truth, valid, shape, params, steps=6, learning_rate=0.3, scales=start)
    assert len(history) == 7 and all(np.isfinite(history))
    assert min(history) < 0.8 * history[0]
    assert scales.weights["contact"] > start.weights["contact"]  # it learned to trust contact more


def test_fit_rejects_bad_shapes(logs):
    shape, params, meas, truth, valid = logs
    with pytest.raises(ValueError, match="truth must have shape"):
        fit_noise_scales(meas, truth[0], valid, shape, params, steps=1)

