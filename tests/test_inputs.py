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
    assert np.all(np.isfinite(prepare(meas, jaxpush.Params.default()).vision_pose))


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
