"""Measurements and Params: validation, derived contact, reference values."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpush
from jaxpush.params import DEG, MM


def _arrays(T=5, F=2):
    return dict(vision_pose=np.zeros((T, 3)), vision_valid=np.ones(T, bool),
                finger_pos=np.zeros((T, F, 2)), finger_force=np.zeros((T, F, 2)))


@pytest.mark.parametrize("field,value,message", [
    ("vision_pose", np.zeros((5, 2)), "vision_pose"),
    ("vision_valid", np.ones(4, bool), "vision_valid"),
    ("finger_pos", np.zeros((5, 2)), "finger_pos"),
    ("finger_force", np.zeros((5, 3, 2)), "finger_force"),
    ("contact", np.ones((5, 3), bool), "contact"),
])
def test_wrong_shapes_name_the_field(field, value, message):
    kwargs = _arrays()
    kwargs[field] = value
    with pytest.raises(ValueError, match=message):
        jaxpush.Measurements(**kwargs)


@pytest.mark.parametrize("field", ["vision_pose", "finger_pos", "finger_force"])
def test_nan_is_rejected(field):
    kwargs = _arrays()
    kwargs[field] = kwargs[field].copy()
    kwargs[field][2, ...] = np.nan
    with pytest.raises(ValueError, match=field):
        jaxpush.Measurements(**kwargs)


def test_nan_in_masked_vision_is_allowed_and_never_reaches_the_graph():
    kwargs = _arrays()
    kwargs["vision_pose"][2] = np.nan
    kwargs["vision_valid"][2] = False
    meas = jaxpush.Measurements(**kwargs)
    from jaxpush.solvers.pushing_graph import prepare
    assert np.all(np.isfinite(prepare(meas, jaxpush.Params.default())[0].vision_pose))


def test_contact_derived_from_threshold_and_indexing():
    kwargs = _arrays()
    kwargs["finger_force"][1, 0] = [0.3, 0.3]  # 0.42 N
    kwargs["finger_force"][3, 1] = [0.1, 0.2]  # 0.22 N
    meas = jaxpush.Measurements(**kwargs)
    contact = np.asarray(meas.contact_mask(0.4))
    assert contact.sum() == 1 and contact[1, 0]
    tick = meas[1]
    assert tick.finger_pos.shape == (2, 2) and tick.vision_pose.shape == (3,)
    assert len(meas[1:4]) == 3
    explicit = jaxpush.Measurements(**kwargs, contact=np.ones((5, 2), bool))
    assert np.asarray(explicit.contact_mask(0.4)).all()


def test_measurements_pass_through_jit():
    meas = jaxpush.Measurements(**_arrays())
    out = jax.jit(lambda m: m[2].vision_pose + 1.0)(meas)
    np.testing.assert_allclose(out, 1.0)


def test_default_params_reference_values():
    p = jaxpush.Params.default(jaxpush.shapes.get("rect1"))
    cov = np.asarray(p.vision.covariance)
    sig = np.sqrt(np.diag(cov))
    np.testing.assert_allclose(sig, [4.80 * MM, 2.69 * MM, 2.95 * DEG], rtol=1e-10)
    np.testing.assert_allclose(cov[0, 2] / (sig[0] * sig[2]), 0.30, rtol=1e-10)
    np.testing.assert_allclose(cov[1, 2] / (sig[1] * sig[2]), 0.21, rtol=1e-10)
    np.testing.assert_allclose(1 / np.diag(np.asarray(p.stationary.sqrt_info)), [1.0 * MM, 1.12 * MM, 0.5 * DEG])
    np.testing.assert_allclose(p.contact_gate, 30 * MM)
    paper = jaxpush.Params.paper(jaxpush.shapes.get("rect1"))
    np.testing.assert_allclose(1 / np.diag(np.asarray(paper.stationary.sqrt_info)), [0.114 * MM, 0.128 * MM, 1.29 * DEG])
    np.testing.assert_allclose(1 / np.diag(np.asarray(paper.motion.sqrt_info))[:2], 4.47e-6)
    np.testing.assert_allclose(1 / np.diag(np.asarray(paper.initial.sqrt_info)), [10 * MM, 10 * MM, 0.38])
    np.testing.assert_allclose(1 / np.diag(np.asarray(paper.contact.sqrt_info))[:2], 0.707 * MM)
    assert float(p.vision.huber) == 2.0 and all(np.isinf(float(getattr(p, c).huber))
                                                for c in ("contact", "motion", "stationary", "initial"))
    np.testing.assert_allclose(float(p.pressure_constant), 0.3826 * 0.09, rtol=1e-3)
    assert p.vision.sqrt_info.dtype == jnp.float64


def test_params_are_differentiable_leaves():
    p = jaxpush.Params.default()
    g = jax.grad(lambda q: q.pressure_constant**2 + jnp.sum(q.vision.sqrt_info))(p)
    np.testing.assert_allclose(g.pressure_constant, 2 * 0.0383)
    np.testing.assert_allclose(g.vision.sqrt_info, 1.0)


def test_bad_motion_form_raises():
    with pytest.raises(ValueError, match="motion_form"):
        jaxpush.Params.default(motion_form="ratio")
    with pytest.raises(ValueError, match="motion form must be one of"):
        jaxpush.costs.motion_residual(jnp.zeros(3), jnp.zeros(3), jnp.zeros((1, 2)), jnp.zeros((1, 2)),
                                      jnp.ones(1, bool), jaxpush.shapes.get("rect1"), 0.03, 0.0, "ratio")


# --------------------------------------------------------------------------- noise models
def test_noise_model_constructors_agree_and_round_trip():
    sig = [4.80 * MM, 2.69 * MM, 2.95 * DEG]
    corr = {(0, 2): 0.30, (1, 2): 0.21}
    model = jaxpush.NoiseModel.from_sigmas(sig, corr, huber=2.0, name="vision")
    cov = np.asarray(model.covariance)
    np.testing.assert_allclose(np.sqrt(np.diag(cov)), sig, rtol=1e-12)
    np.testing.assert_allclose(cov[0, 2] / (sig[0] * sig[2]), 0.30, rtol=1e-12)
    again = jaxpush.NoiseModel.from_covariance(cov, huber=2.0, name="vision")
    np.testing.assert_allclose(again.sqrt_info, model.sqrt_info, rtol=1e-10, atol=1e-10 * float(
        np.abs(model.sqrt_info).max()))
    r = np.array([1e-3, -2e-3, 0.01])
    s2 = float(r @ np.linalg.solve(cov, r))  # squared Mahalanobis norm
    np.testing.assert_allclose(float(np.sum(np.asarray(model.whiten(r)) ** 2)), s2, rtol=1e-10)
    k = 2.0
    expected = 0.5 * s2 if s2 <= k * k else k * np.sqrt(s2) - 0.5 * k * k
    np.testing.assert_allclose(float(model.loss(r)), expected, rtol=1e-10)
    np.testing.assert_allclose(model.scaled(2.0).sigmas, np.asarray(model.sigmas) / 2.0, rtol=1e-12)


@pytest.mark.parametrize("make,message", [
    (lambda: jaxpush.NoiseModel(np.eye(3)[:2], name="vision"), r"'vision'.*sqrt_info.*square"),
    (lambda: jaxpush.NoiseModel(np.full((3, 3), np.nan), name="contact"), r"'contact'.*sqrt_info.*non-finite"),
    (lambda: jaxpush.NoiseModel(np.diag([1.0, 1.0, 0.0]), name="motion"), r"'motion'.*sqrt_info.*singular"),
    (lambda: jaxpush.NoiseModel(np.eye(3), huber=0.0, name="vision"), r"'vision'.*huber.*> 0"),
    (lambda: jaxpush.NoiseModel(np.eye(3), huber=np.nan, name="vision"), r"'vision'.*huber"),
    (lambda: jaxpush.NoiseModel(np.eye(3), huber=[1.0, 2.0], name="vision"), r"'vision'.*huber.*scalar"),
    (lambda: jaxpush.NoiseModel.from_sigmas([1.0, -1.0, 1.0], name="stationary"), r"'stationary'.*sigmas"),
    (lambda: jaxpush.NoiseModel.from_covariance(-np.eye(3), name="initial"), r"'initial'.*positive definite"),
])
def test_bad_noise_models_name_the_cost_and_the_field(make, message):
    with pytest.raises(ValueError, match=message):
        make()


@pytest.mark.parametrize("field,value,message", [
    ("pressure_constant", 0.0, "pressure_constant must be > 0"),
    ("pressure_constant", np.array([0.03, 0.03]), "pressure_constant must be a scalar"),
    ("finger_radius", -1e-3, "finger_radius must be finite, >= 0"),
    ("contact_threshold", np.nan, "contact_threshold must be finite and >= 0"),
    ("contact_gate", 0.0, "contact_gate must be > 0"),
    ("motion_form", "ratio", "motion_form must be one of"),
    ("vision", np.eye(3), "vision must be a jaxpush.NoiseModel"),
])
def test_bad_params_name_the_field(field, value, message):
    with pytest.raises(ValueError, match=message):
        jaxpush.Params.default().replace(**{field: value})
    with pytest.raises(ValueError, match="must be 3 x 3"):
        jaxpush.Params.default().replace(contact=jaxpush.NoiseModel(np.eye(2), name="contact"))
    with pytest.raises(TypeError, match="no field"):
        jaxpush.Params.default().replace(vision_sqrt_info=np.eye(3))


def test_without_switches_costs_off_exactly():
    p = jaxpush.Params.default().without("contact", "motion")
    np.testing.assert_array_equal(p.contact.sqrt_info, 0.0)
    np.testing.assert_array_equal(p.motion.sqrt_info, 0.0)
    np.testing.assert_array_equal(p.vision.sqrt_info, jaxpush.Params.default().vision.sqrt_info)
    with pytest.raises(ValueError, match="unknown cost"):
        jaxpush.Params.default().without("tag")
