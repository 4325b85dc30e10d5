"""Motion models (jaxpush/costs/motion_models.py): the quartic starts at the ellipsoid and is
convex, the generic path agrees with the ellipsoid's fused kernel, gradients reach a model's
parameters, and one's own model runs in the smoother."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpush
from helpers import central_difference, short_log
from jaxpush.costs.factors import total_cost
from jaxpush.costs.motion import _model_linearized, _motion_linearized
from jaxpush.costs.motion_models import Ellipsoid, Push, Quartic, Residual
from jaxpush.geometry import rotate
from jaxpush.peers.numpy_factors import Weights

RADIUS = 3.125e-3


def _links(rng, n):
    """n random links on tri1 (centroid off the origin) with two fingers, contact patterns varied."""
    prev = np.column_stack([rng.uniform(-0.2, 0.2, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    cur = prev + np.column_stack([rng.normal(0, 2e-3, (n, 2)), rng.normal(0, 0.05, n)])
    points = rng.uniform(-0.09, 0.09, (n, 2, 2))
    fingers = prev[:, None, :2] + np.asarray(rotate(jnp.asarray(prev[:, None, 2]), jnp.asarray(points)))
    forces = rng.normal(0.0, 2.0, (n, 2, 2))
    on = np.array([[True, True], [True, False], [False, True]])[np.arange(n) % 3]
    return tuple(jnp.asarray(a) for a in (prev, cur, fingers, forces, on))


def _fused(links, shape, form, contact_form="paper"):
    c = shape.pressure_constant
    return jax.vmap(lambda a, b, p, f, o: _motion_linearized(a, b, p, f, o, shape.centroid, c, RADIUS, form,
                                                             contact_form, shape.vertices))(*links)


def _generic(links, shape, model, form, contact_form="paper"):
    c = shape.pressure_constant
    return jax.vmap(lambda a, b, p, f, o: _model_linearized(a, b, p, f, o, shape, model, c, RADIUS,
                                                            form, contact_form))(*links)


def _assert_close(got, want, rtol):
    for g, w in zip(got, want):
        g, w = np.asarray(g), np.asarray(w)
        np.testing.assert_allclose(g, w, rtol=rtol, atol=rtol * np.abs(w).max())


@pytest.mark.parametrize("contact_form", ["paper", "friction"])
@pytest.mark.parametrize("form", ["paper", "safe"])
def test_generic_path_with_the_ellipsoid_equals_the_fused_kernel(form, contact_form):
    """Also with the friction contact form, whose moment is taken at the boundary point A."""
    tri = jaxpush.shapes.get("tri1")
    links = _links(np.random.default_rng(0), 30)
    _assert_close(_generic(links, tri, Ellipsoid(tri.pressure_constant), form, contact_form),
                  _fused(links, tri, form, contact_form), 1e-12)


@pytest.mark.parametrize("form", ["paper", "safe"])
def test_quartic_at_init_gives_the_ellipsoids_residuals(form):
    tri = jaxpush.shapes.get("tri1")
    links = _links(np.random.default_rng(1), 30)
    quartic = Quartic.from_ellipsoid()
    got, want = _generic(links, tri, quartic, form), _fused(links, tri, form)
    _assert_close(got, want, 1e-12)
    assert np.abs(np.asarray(want[0])).max() > 0  # not trivially zero


def test_quartic_at_init_is_the_squared_ellipsoid():
    """In the model units (moment over ℓ), the quartic of ratio c/ℓ is the ellipsoid of constant c."""
    c, length = 0.04, 0.05
    quartic = Quartic.from_ellipsoid(c / length)
    w = jnp.asarray(np.random.default_rng(2).normal(size=(50, 3)))
    q = w[:, 0] ** 2 + w[:, 1] ** 2 + w[:, 2] ** 2 * (length / c) ** 2
    np.testing.assert_allclose(jax.vmap(quartic.surface)(w), q**2, rtol=1e-13)
    push = Push(jnp.zeros((1, 2)), jnp.zeros((1, 2)), jnp.zeros((1, 2)), jnp.asarray(length))
    np.testing.assert_allclose(jax.vmap(quartic)(w), jax.vmap(lambda v: Ellipsoid(c)(v, push))(w), rtol=1e-13)


def _min_hessian_eigenvalue(surface, wrenches):
    """The smallest Hessian eigenvalue of ``surface`` over ``wrenches``, relative to the largest."""
    eig = np.linalg.eigvalsh(np.asarray(jax.vmap(jax.hessian(surface))(wrenches)))
    return float((eig[:, 0] / np.abs(eig).max(axis=1)).min())


def test_quartic_is_convex_for_random_parameters():
    rng = np.random.default_rng(3)
    wrenches = jnp.asarray(rng.normal(size=(40, 3)))
    for _ in range(10):
        quartic = Quartic(rng.normal(size=(int(rng.integers(1, 9)), 3)))
        assert _min_hessian_eigenvalue(quartic.surface, wrenches) >= -1e-12
    # the check can fail: a quartic form that is not a sum of fourth powers is not convex
    assert _min_hessian_eigenvalue(lambda w: w[0] ** 4 + w[1] ** 4 - 6 * (w[0] * w[1]) ** 2 + w[2] ** 4,
                                   wrenches) < -0.1


def test_quartic_direction_is_its_gradient_of_degree_one():
    rng = np.random.default_rng(4)
    quartic = Quartic(rng.normal(size=(6, 3)))
    w = jnp.asarray(rng.normal(size=3))
    d, grad = quartic(w), jax.grad(quartic.surface)(w)
    np.testing.assert_allclose(d, grad / (4 * jnp.sqrt(quartic.surface(w))), rtol=1e-12)
    np.testing.assert_allclose(quartic(-2.5 * w), -2.5 * d, rtol=1e-12)
    np.testing.assert_array_equal(quartic(jnp.zeros(3)), 0.0)
    assert np.all(np.isfinite(jax.jacfwd(quartic)(jnp.zeros(3))))


@pytest.fixture(scope="module")
def pushes():
    shape, log = short_log(num_pushes=1, push_ticks=20, gap_ticks=5)
    meas = log.measurements[:30]
    return shape, meas, jnp.asarray(log.truth)[:30]


@pytest.mark.parametrize("form", ["paper", "safe"])
def test_total_cost_gradient_wrt_quartic_matches_central_differences(pushes, form):
    shape, meas, truth = pushes
    params = jaxpush.Params.default(shape, motion_form=form)
    forms = Quartic.from_ellipsoid().forms
    forms = forms * (1.0 + 0.2 * jnp.asarray(np.random.default_rng(5).normal(size=forms.shape)))
    ready = meas.with_contact(params.contact_threshold)
    poses = truth + 1e-4 * jnp.asarray(np.random.default_rng(6).normal(size=truth.shape))

    @jax.jit
    def cost(forms):
        return total_cost(poses, ready, shape, params.replace(motion_model=Quartic(forms)), truth[0])

    grad = np.asarray(jax.grad(cost)(forms))
    assert np.abs(grad).max() > 0
    for index in [(0, 0), (2, 1), (5, 2)]:
        step = 1e-6 * float(jnp.abs(forms[:, index[1]]).max())
        fd = central_difference(lambda v: cost(forms.at[index].set(v)), forms[index], step)
        assert abs(grad[index] - fd) <= 1e-4 * max(abs(fd), 1e-3 * np.abs(grad).max()), (index, grad[index], fd)


class Scaled(eqx.Module):
    """A user's own motion model: twist direction = k ⊙ wrench (the ellipsoid when k = (1, 1, 1))."""

    k: jax.Array

    def __call__(self, wrench, push):
        return self.k * wrench


def test_own_motion_model_runs_in_the_smoother(pushes):
    shape, meas, _ = pushes
    params = jaxpush.Params.default(shape)
    c = float(shape.pressure_constant)
    own = params.replace(motion_model=Scaled(jnp.array([1.0, 1.0, 1.0])))
    want = jaxpush.smooth(meas, shape, params, init=meas.vision_pose[0]).poses
    got = jaxpush.smooth(meas, shape, own, init=meas.vision_pose[0]).poses
    np.testing.assert_allclose(got, want, atol=1e-7)
    other = jaxpush.smooth(meas, shape, params.replace(motion_model=Scaled(jnp.array([1.0, 1.0, 30.0]))),
                           init=meas.vision_pose[0]).poses
    assert float(jnp.abs(other - want).max()) > 1e-6  # the model is used


def test_ellipsoid_is_stored_as_the_pressure_constant():
    params = jaxpush.Params.default().replace(motion_model=Ellipsoid(0.05))
    assert params.motion_model is None and float(params.pressure_constant) == 0.05
    assert isinstance(params.limit_surface, Ellipsoid) and float(params.limit_surface.c) == 0.05
    with pytest.raises(ValueError, match="motion_model must be None or an equinox.Module"):
        jaxpush.Params.default().replace(motion_model=lambda w: w)


def test_own_models_are_refused_by_the_file_and_the_numpy_twin(tmp_path):
    params = jaxpush.Params.default().replace(motion_model=Scaled(jnp.ones(3)))
    with pytest.raises(ValueError, match="cannot save a motion model of type Scaled"):
        params.save(tmp_path / "p.json")
    with pytest.raises(ValueError, match="NumPy twin implements the ellipsoidal limit surface only"):
        Weights.from_params(params.replace(motion_model=Quartic.from_ellipsoid(0.8)))


def test_smooth_gradient_wrt_quartic_matches_central_differences(pushes):
    """Implicit gradients of the smoother's poses reach the quartic's forms (rtol 2e-3, as
    tests/test_gradients.py: the solution is converged to the solver's tolerance only)."""
    shape, meas, _ = pushes
    params = jaxpush.Params.default(shape, motion_form="safe")
    forms = Quartic.from_ellipsoid().forms
    forms = forms * (1.0 + 0.2 * jnp.asarray(np.random.default_rng(7).normal(size=forms.shape)))
    weights = jnp.asarray(np.random.default_rng(8).normal(size=(meas.vision_valid.shape[0], 3)))

    @jax.jit
    def loss(forms):
        p = params.replace(motion_model=Quartic(forms))
        return jnp.sum(weights * jaxpush.smooth(meas, shape, p, init=meas.vision_pose[0]).poses)

    grad = np.asarray(jax.grad(loss)(forms))
    assert np.abs(grad).max() > 0
    for index in [(0, 1), (4, 2)]:
        eps = 1e-3 * float(jnp.abs(forms[:, index[1]]).max())
        fd = central_difference(lambda v: loss(forms.at[index].set(v)), forms[index], eps)
        np.testing.assert_allclose(grad[index], fd, rtol=2e-3, atol=1e-3 * np.abs(grad).max(), err_msg=str(index))


def _random_mlp(model, seed, scale=0.3):
    """``model`` with its MLP's arrays drawn at random (so its correction is not zero)."""
    rng = np.random.default_rng(seed)
    layers = jax.tree.map(lambda a: jnp.asarray(scale * rng.normal(size=a.shape)), model.layers)
    return eqx.tree_at(lambda m: m.layers, model, layers)


@pytest.mark.parametrize("form", ["paper", "safe"])
def test_residual_model_at_init_gives_the_ellipsoids_residuals(form):
    tri = jaxpush.shapes.get("tri1")
    links = _links(np.random.default_rng(9), 30)
    _assert_close(_generic(links, tri, Residual.create(), form), _fused(links, tri, form), 1e-12)
    moved = _generic(links, tri, _random_mlp(Residual.create(), 10), form)
    assert np.abs(np.asarray(moved[0]) - np.asarray(_fused(links, tri, form)[0])).max() > 1e-3 * np.abs(
        np.asarray(moved[0])).max()  # the correction is used once the MLP is not zero


def test_residual_model_is_odd_and_of_degree_one():
    rng = np.random.default_rng(11)
    model = _random_mlp(Residual.create(width=8, base=Quartic(rng.normal(size=(6, 3)))), 12)
    push = Push(jnp.asarray(rng.normal(size=(2, 2))), jnp.asarray(rng.normal(size=(2, 2))),
                jnp.asarray(rng.normal(size=(2, 2))), jnp.asarray(0.04))
    w = jnp.asarray(rng.normal(size=3))
    d = model(w, push)
    np.testing.assert_allclose(model(2.5 * w, push), 2.5 * d, rtol=1e-12)
    flipped = Push(push.points, push.normals, -push.forces, push.length)  # every force reversed
    np.testing.assert_allclose(model(-w, flipped), -d, rtol=1e-12)
    assert np.all(np.isfinite(jax.jacfwd(model)(jnp.zeros(3), push)))


def test_push_geometry_normals_point_inward_from_the_finger():
    """A finger at distance r outside a square's edge: its normal is the edge's inward normal,
    its friction-form contact point the foot on the edge, scaled by 1/ℓ about the centroid."""
    from jaxpush.costs.motion import push_geometry

    square = jaxpush.Shape([[-0.05, -0.05], [0.05, -0.05], [0.05, 0.05], [-0.05, 0.05]], "sq")
    pose = jnp.asarray([0.1, 0.2, 0.3])
    local = jnp.asarray([[0.01, -0.05 - RADIUS]])  # below the bottom edge
    finger = pose[:2] + rotate(pose[2], local)
    force = rotate(pose[2], jnp.asarray([[0.0, -1.5]]))  # the object pushes the finger down
    push = push_geometry(pose, finger, force, jnp.asarray([True]), square, 0.04, RADIUS, "friction")
    np.testing.assert_allclose(push.normals, [[0.0, 1.0]], atol=1e-12)
    np.testing.assert_allclose(push.points, [[0.01 / 0.04, -0.05 / 0.04]], atol=1e-12)
    np.testing.assert_allclose(push.forces, [[0.0, 1.5]], atol=1e-12)


def test_smooth_gradient_reaches_the_residual_models_weights(pushes):
    """∂(loss of the smoothed poses)/∂(last-layer weights) matches central differences (the
    last layer's bias cancels in the odd correction: its gradient is zero)."""
    shape, meas, _ = pushes
    params = jaxpush.Params.default(shape, motion_form="safe")
    model = _random_mlp(Residual.create(width=6), 13, scale=0.2)
    weights = jnp.asarray(np.random.default_rng(14).normal(size=(meas.vision_valid.shape[0], 3)))

    @jax.jit
    def loss(last):
        m = eqx.tree_at(lambda m: m.layers[-1][0], model, last)
        return jnp.sum(weights * jaxpush.smooth(meas, shape, params.replace(motion_model=m),
                                                init=meas.vision_pose[0]).poses)

    last = model.layers[-1][0]
    grad = np.asarray(jax.grad(loss)(last))
    assert np.abs(grad).max() > 0
    for index in [(0, 1), (1, 3), (2, 5)]:
        fd = central_difference(lambda v: loss(last.at[index].set(v)), last[index], 1e-3)
        np.testing.assert_allclose(grad[index], fd, rtol=2e-3, atol=1e-3 * np.abs(grad).max(), err_msg=str(index))
