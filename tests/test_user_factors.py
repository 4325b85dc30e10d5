"""A user's own factor kinds, declared in this file only (none in jaxpush), through every
estimator: ``FactorKind.from_residual`` + ``Params.with_factor``.

Two toy kinds: ``heading``, a unary "known heading" factor r = (0, 0, wrap(θ − θ0)), and
``turn``, a binary "constant turn" factor r = (0, 0, wrap(θ_t − θ_{t−1} − ω)), both present
at every tick (links: every link).
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpush
from jaxpush.costs import FactorKind
from jaxpush.costs.factors import evaluate, kinds, total_cost
from jaxpush.geometry import wrap
from jaxpush.solvers.batch import _smooth
from jaxpush.solvers.pushing_graph import prepare
from helpers import central_difference, short_log

T = 60
HEADING_SIGMA = 0.02  # rad
TURN_SIGMA = 0.01  # rad per tick
OMEGA = 1e-3  # rad per tick


def _heading_residual(theta0):
    def residual(poses, tick, shape, params):
        return jnp.stack([0.0, 0.0, wrap(poses[0][2] - theta0)])[None]
    return residual


def turn_residual(poses, tick, shape, params):
    previous, current = poses
    return jnp.stack([0.0, 0.0, wrap(current[2] - previous[2] - OMEGA)])[None]


@pytest.fixture(scope="module")
def problem():
    """A 60-tick simulated push, default parameters and the same with both toy factors."""
    shape, log = short_log(num_pushes=1, push_ticks=30, gap_ticks=5)
    meas = log.measurements[:T]
    base = jaxpush.Params.default(shape, motion_form="safe")
    theta0 = float(np.mean(np.asarray(log.truth)[:T, 2])) + 0.05  # a heading the log does not support
    heading = FactorKind.from_residual("heading", "pose", _heading_residual(theta0))
    turn = FactorKind.from_residual("turn", "link", turn_residual)
    params = (base.with_factor(heading, jaxpush.NoiseModel.from_sigmas([1.0, 1.0, HEADING_SIGMA], name="heading"))
              .with_factor(turn, jaxpush.NoiseModel.from_sigmas([1.0, 1.0, TURN_SIGMA], name="turn")))
    pose0 = meas.vision_pose[0]
    return shape, log, meas, base, params, theta0, pose0


@pytest.fixture(scope="module")
def smoothed(problem):
    shape, log, meas, base, params, theta0, pose0 = problem
    return (jaxpush.smooth(meas, shape, base, init=pose0), jaxpush.smooth(meas, shape, params, init=pose0))


def _toy_cost(poses, theta0):
    """Σ ½‖R r‖² of both toy kinds at ``poses`` (T, 3), written out here."""
    heading = np.asarray(wrap(poses[:, 2] - theta0)) / HEADING_SIGMA
    turn = np.asarray(wrap(poses[1:, 2] - poses[:-1, 2] - OMEGA)) / TURN_SIGMA
    return 0.5 * np.sum(heading**2) + 0.5 * np.sum(turn**2)


def test_the_user_kinds_follow_the_built_in_ones(problem):
    *_, base, params, _, _ = problem
    assert [k.name for k in kinds(params=params)] == ["vision", "contact", "stationary", "motion", "heading", "turn"]
    assert [k.name for k in kinds("pose", params=params)] == ["vision", "contact", "heading"]
    assert [k.name for k in kinds("link", "measurement", params=params)] == ["motion", "turn"]
    assert kinds(params=base) == kinds() and base.user_factors == () and base.user_noise_models == {}
    assert params.costs[-2:] == ("heading", "turn")
    np.testing.assert_allclose(params.noise_model("heading").sqrt_info, np.diag([1.0, 1.0, 1 / HEADING_SIGMA]))


def test_from_residual_linearizes_by_jacfwd_and_is_present_at_every_tick(problem):
    *_, params, _, _ = problem
    turn = params.user_factors[1]
    a, b = jnp.array([0.1, 0.2, 0.3]), jnp.array([0.1, 0.25, 0.5])
    r, (J_prev, J_cur) = turn.linearize((a, b), None, None, params)
    np.testing.assert_allclose(r, [[0.0, 0.0, 0.2 - OMEGA]], atol=1e-15)
    np.testing.assert_array_equal(J_prev, -np.diag([0.0, 0.0, 1.0])[None])
    np.testing.assert_array_equal(J_cur, np.diag([0.0, 0.0, 1.0])[None])
    assert turn.active(r, (a, b), None, None, params).tolist() == [True]
    # rebuilt from the same function, the kind is equal (and so is a Params holding it): jit's cache holds
    again = FactorKind.from_residual("turn", "link", turn_residual)
    assert again == turn and hash(again) == hash(turn)


def test_total_cost_adds_the_user_factors_own_sum(problem):
    shape, log, meas, base, params, theta0, pose0 = problem
    ready = prepare(meas, params)[0]
    truth = jnp.asarray(log.truth)[:T]
    with_toys = float(total_cost(truth, ready, shape, params, pose0))
    without = float(total_cost(truth, ready, shape, base, pose0))
    toy = _toy_cost(np.asarray(truth), theta0)
    assert toy > 1.0  # the toy factors are not negligible here
    np.testing.assert_allclose(with_toys, without + toy, rtol=1e-12)
    residuals, active = evaluate(truth, ready, shape, params, names=("heading",))["heading"]
    assert residuals.shape == (T, 1, 3) and bool(jnp.all(active))


def test_smooth_with_a_user_factor_is_the_dense_newton_solution_of_total_cost(problem, smoothed):
    """The batch smoother's optimum is where a dense Newton solve of the reference cost
    (toy factors included, Hessian by jax.hessian) ends, started from the optimum without them."""
    shape, log, meas, base, params, theta0, pose0 = problem
    without, with_toys = smoothed
    assert bool(without.converged) and bool(with_toys.converged)
    ready = prepare(meas, params)[0]

    def cost(x):
        return total_cost(x.reshape(T, 3), ready, shape, params, pose0)

    @jax.jit
    def newton(x):
        return x - jnp.linalg.solve(jax.hessian(cost)(x), jax.grad(cost)(x))

    x = without.poses.reshape(-1)
    for _ in range(30):
        x_next = newton(x)
        if float(jnp.max(jnp.abs(x_next - x))) < 1e-12:
            break
        x = x_next
    dense = x_next.reshape(T, 3)
    np.testing.assert_allclose(with_toys.poses, dense, atol=1e-8)
    # the smoother's cost is the reference cost, toy factors included
    np.testing.assert_allclose(float(with_toys.cost), float(cost(with_toys.poses.reshape(-1))), rtol=1e-10)
    # and the factor pulled the headings toward θ0 (a heading the tags do not support)
    before = float(jnp.mean(jnp.abs(wrap(without.poses[:, 2] - theta0))))
    after = float(jnp.mean(jnp.abs(wrap(with_toys.poses[:, 2] - theta0))))
    assert after < 0.7 * before


def test_the_window_smoother_uses_the_user_factors(problem, smoothed):
    """A window longer than the log equals the batch smoother, toy factors and all."""
    shape, log, meas, base, params, theta0, pose0 = problem
    without, with_toys = smoothed
    est = jaxpush.WindowEstimator(shape, params, size=64, iterations=12)
    state = est.init(pose0)
    for t in range(T):
        state, pose = est.step(state, meas[t])
    np.testing.assert_allclose(state.poses[-T:], with_toys.poses, atol=1e-7)
    assert float(jnp.max(jnp.abs(with_toys.poses - without.poses))) > 1e-2  # so this tells them apart


def test_the_ekf_updates_with_user_measurement_factors_and_refuses_user_process_factors(problem):
    shape, log, meas, base, params, theta0, pose0 = problem
    plain = jaxpush.ekf(meas, shape, base, pose0=pose0).poses
    pulled = jaxpush.ekf(meas, shape, params, pose0=pose0).poses
    assert float(jnp.mean(jnp.abs(wrap(pulled[:, 2] - theta0)))) < 0.7 * float(jnp.mean(jnp.abs(wrap(plain[:, 2] - theta0))))
    process = FactorKind.from_residual("drift", "link", turn_residual, role="process")
    with pytest.raises(ValueError, match=r"ekf: .*'drift'.*role 'process'"):
        jaxpush.ekf(meas, shape, base.with_factor(process, jaxpush.NoiseModel.from_sigmas([1.0, 1.0, 0.1])))


def test_gradient_reaches_the_user_factors_noise_model(problem):
    """jax.grad of a loss of the smoothed poses w.r.t. a scale of the heading factor's
    sqrt_info against central differences of the same compiled function."""
    shape, log, meas, base, params, theta0, pose0 = problem
    weights = jnp.asarray(np.random.default_rng(1).normal(size=(T, 3)))

    def loss(s):
        p = eqx.tree_at(lambda q: q.user_noise_models["heading"].sqrt_info, params,
                        s * params.noise_model("heading").sqrt_info)
        return jnp.sum(weights * jaxpush.smooth(meas, shape, p, init=pose0).poses)

    value_and_grad = jax.jit(jax.value_and_grad(loss))
    g = float(value_and_grad(1.0)[1])
    fd = central_difference(lambda s: value_and_grad(s)[0], 1.0, 1e-3)
    assert abs(g) > 1e-3
    np.testing.assert_allclose(g, fd, rtol=1e-4)
    # the whole gradient tree holds the user noise model
    grads = eqx.filter_grad(lambda p: jnp.sum(weights * jaxpush.smooth(meas, shape, p, init=pose0).poses))(params)
    np.testing.assert_allclose(float(grads.user_noise_models["heading"].sqrt_info[2, 2]) / HEADING_SIGMA, g,
                               rtol=1e-8)


def test_a_user_factor_may_not_take_a_built_in_or_an_added_name(problem):
    *_, base, params, theta0, _ = problem
    noise = jaxpush.NoiseModel.from_sigmas([1.0, 1.0, 0.1])
    for name in ("vision", "motion", "initial"):
        with pytest.raises(ValueError, match=f"user factor '{name}' has the name of a built-in cost"):
            base.with_factor(FactorKind.from_residual(name, "pose", _heading_residual(theta0)), noise)
    with pytest.raises(ValueError, match="'heading' is already there"):
        params.with_factor(FactorKind.from_residual("heading", "pose", _heading_residual(0.0)), noise)
    with pytest.raises(ValueError, match="connects must be one of"):
        FactorKind.from_residual("heading", "slot", _heading_residual(0.0))
    with pytest.raises(ValueError, match="must be a jaxpush.costs.FactorKind"):
        base.with_factor(lambda *a: None, noise)
    with pytest.raises(ValueError, match=r"Params\.fence: the noise model must be 3 x 3"):
        base.with_factor(FactorKind.from_residual("fence", "pose", _heading_residual(0.0)),
                         jaxpush.NoiseModel(jnp.eye(2)))


def test_params_with_user_factors_copy_ablate_and_refuse_to_be_saved(problem, tmp_path):
    *_, base, params, _, _ = problem
    moved = params.replace(finger_radius=2e-3)
    assert moved.user_factors == params.user_factors and float(moved.finger_radius) == 2e-3
    off = params.without("heading")
    np.testing.assert_array_equal(off.noise_model("heading").sqrt_info, np.zeros((3, 3)))
    np.testing.assert_array_equal(off.noise_model("turn").sqrt_info, params.noise_model("turn").sqrt_info)
    with pytest.raises(ValueError, match="unknown cost"):
        params.without("fence")
    with pytest.raises(ValueError, match=r"user factors \('heading', 'turn'\) cannot be saved"):
        params.save(tmp_path / "params.json")
    assert params.without_user_factors() == base
    assert jaxpush.Params.load(base.save(tmp_path / "base.json")).user_factors == ()


def test_the_gtsam_twin_refuses_user_factors(problem):
    pytest.importorskip("gtsam")
    from jaxpush.peers import gtsam_graph  # noqa: F401  (the twin the Weights feed)
    from jaxpush.peers.numpy_factors import Weights

    *_, base, params, _, _ = problem
    Weights.from_params(base)
    with pytest.raises(ValueError, match=r"twins of the built-in factor kinds only.*'heading', 'turn'"):
        Weights.from_params(params)


def test_no_user_factor_is_the_default_path_bit_for_bit(problem, smoothed):
    """Parameters whose user factors were taken away are the defaults: the same tree, the
    same compiled smoother (no new trace) and identical poses."""
    shape, log, meas, base, params, theta0, pose0 = problem
    without, _ = smoothed
    stripped = params.without_user_factors()
    assert jax.tree_util.tree_structure(stripped) == jax.tree_util.tree_structure(base)
    compiled = _smooth._cache_size()
    again = jaxpush.smooth(meas, shape, stripped, init=pose0)
    assert _smooth._cache_size() == compiled
    np.testing.assert_array_equal(again.poses, without.poses)
