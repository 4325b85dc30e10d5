"""Tests for jaxpush.solvers.blocktri against dense NumPy linear algebra."""

import jaxpush  # noqa: F401  (float64)

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpush.solvers import blocktri as bt

SIZES = [1, 2, 3, 5, 8, 13, 200]

# Module-level jitted functions: one compile per shape for the whole module.
solve_lc = jax.jit(bt.solve_with_last_covariance)
# both solver paths: the default (the native kernel on this CPU, where it builds) and the
# JAX cyclic reduction used where it does not
SOLVERS = {"default": solve_lc, "cyclic": jax.jit(bt.cyclic_reduction_solve)}
solve = jax.jit(bt.solve)
marginals = jax.jit(bt.marginal_covariances)
matvec = jax.jit(bt.matvec)
vsolve_lc = jax.jit(jax.vmap(bt.solve_with_last_covariance))
vmarginals = jax.jit(jax.vmap(bt.marginal_covariances))
vmatvec = jax.jit(jax.vmap(bt.matvec))


# ---------------------------------------------------------------------------
# Test systems: H = J^T W J (+ small diagonal) from a block-structured J with a
# prior residual on every pose and an odometry residual between neighbours.
# H is assembled densely here, independently of the module under test.
# ---------------------------------------------------------------------------


def _rot(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def make_system(seed, N, kind="plain"):
    """Random SPD block-tridiagonal ``(D, B, g, H)``.

    ``kind``:
      * ``"plain"``: unit weights, Gaussian Jacobian blocks (+ 1e-3 I);
      * ``"se2"``: pose priors like ``diag(1e10, 1e8, 1e2)`` in rotated frames
        and SE(2) odometry with weights 1e4..1e10 (x, y) and 1..1e2 (theta);
      * ``"mixed"``: Jacobian blocks ``I + 0.3 N(0, 1)`` (coordinates mixed)
        with weights 10^U(0, 10) per residual coordinate -- blocks that no
        diagonal (Jacobi) scaling makes well conditioned.
    For the badly scaled kinds the right-hand side spans ten orders of magnitude.
    """
    rng = np.random.default_rng(seed)
    rows = []  # ({pose: 3x3 Jacobian block}, weights of the 3 residual coordinates)
    for k in range(N):
        if kind == "se2":  # prior in a rotated (x, y) frame
            J = _rot(rng.uniform(-np.pi, np.pi))
            w = np.array([1e10, 1e8, 1e2]) * 10.0 ** rng.uniform(-2, 0)
        elif kind == "mixed":
            J = np.eye(3) + 0.3 * rng.standard_normal((3, 3))
            w = 10.0 ** rng.uniform(0, 10, 3)
        else:
            J = rng.standard_normal((3, 3))
            w = np.ones(3)
        rows.append(({k: J}, w))
    for k in range(N - 1):
        if kind == "se2":  # SE(2) odometry Jacobians (mm-scale steps)
            Rt = _rot(rng.uniform(-np.pi, np.pi)).T
            Jk = -Rt.copy()
            Jk[:2, 2] = -Rt[:2, :2] @ (1e-3 * rng.standard_normal(2))
            Jk1 = Rt
            w = 10.0 ** np.concatenate([rng.uniform(4, 10, 2), rng.uniform(0, 2, 1)])
        elif kind == "mixed":
            Jk = -np.eye(3) + 0.3 * rng.standard_normal((3, 3))
            Jk1 = np.eye(3) + 0.3 * rng.standard_normal((3, 3))
            w = 10.0 ** rng.uniform(0, 10, 3)
        else:
            Jk, Jk1 = rng.standard_normal((3, 3)), rng.standard_normal((3, 3))
            w = np.ones(3)
        rows.append(({k: Jk, k + 1: Jk1}, w))
    J = np.zeros((3 * len(rows), 3 * N))
    W = np.zeros(3 * len(rows))
    for r, (blocks, w) in enumerate(rows):
        for k, Jb in blocks.items():
            J[3 * r : 3 * r + 3, 3 * k : 3 * k + 3] = Jb
        W[3 * r : 3 * r + 3] = w
    H = J.T @ (W[:, None] * J)
    if kind == "plain":
        H += 1e-3 * np.eye(3 * N)
    H = 0.5 * (H + H.T)
    Hb = H.reshape(N, 3, N, 3)
    D = np.stack([Hb[k, :, k, :] for k in range(N)])
    B = np.array([Hb[k, :, k + 1, :] for k in range(N - 1)]).reshape(N - 1, 3, 3)
    g = rng.standard_normal((N, 3))
    if kind != "plain":
        g *= 10.0 ** rng.uniform(0, 10, (N, 3))
    return D, B, g, H


def dense_marginals(H):
    N = H.shape[0] // 3
    Hi = np.linalg.inv(H)
    return np.stack([Hi[3 * k : 3 * k + 3, 3 * k : 3 * k + 3] for k in range(N)])


def rel(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return np.linalg.norm(a - b) / np.linalg.norm(b)


# ---------------------------------------------------------------------------
# Correctness against dense NumPy.
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("N", [1, 2, 5])
def test_to_dense_matches_assembly(N):
    D, B, _, H = make_system(0, N)
    np.testing.assert_array_equal(np.asarray(bt.to_dense(D, B)), H)


@pytest.mark.parametrize("path", SOLVERS)
@pytest.mark.parametrize("N", SIZES)
def test_solve_and_last_covariance(N, path):
    D, B, g, H = make_system(N, N)
    x, cov = SOLVERS[path](D, B, g)
    assert x.shape == (N, 3) and cov.shape == (3, 3)
    assert x.dtype == jnp.float64 and cov.dtype == jnp.float64
    x_ref = np.linalg.solve(H, g.ravel()).reshape(N, 3)
    cov_ref = np.linalg.inv(H)[-3:, -3:]
    assert rel(x, x_ref) < 1e-10
    assert rel(cov, cov_ref) < 1e-10
    np.testing.assert_array_equal(np.asarray(cov), np.asarray(cov).T)
    r = np.asarray(matvec(D, B, x)) - g
    assert np.linalg.norm(r) / np.linalg.norm(g) < 1e-12


@pytest.mark.parametrize("N", SIZES)
def test_marginal_covariances(N):
    D, B, _, H = make_system(100 + N, N)
    S = np.asarray(marginals(D, B))
    assert S.shape == (N, 3, 3)
    ref = dense_marginals(H)
    for k in range(N):
        assert rel(S[k], ref[k]) < 1e-10, k
    np.testing.assert_allclose(S, np.swapaxes(S, 1, 2), rtol=0, atol=0)


@pytest.mark.parametrize("N", SIZES)
def test_matvec(N):
    D, B, _, H = make_system(200 + N, N)
    x = np.random.default_rng(N).standard_normal((N, 3))
    y = np.asarray(matvec(D, B, x))
    np.testing.assert_allclose(y, (H @ x.ravel()).reshape(N, 3), rtol=1e-13, atol=1e-12)


def test_solve_equals_solve_with_last_covariance():
    D, B, g, _ = make_system(7, 2)
    np.testing.assert_array_equal(np.asarray(solve(D, B, g)), np.asarray(solve_lc(D, B, g)[0]))


@pytest.mark.parametrize("path", SOLVERS)
@pytest.mark.parametrize("kind", ["se2", "mixed"])
@pytest.mark.parametrize("N", [13, 200])
def test_badly_scaled(N, kind, path):
    """Information spanning 1..1e10: residual at the level of np.linalg.solve.

    (An explicit adjugate inverse of the 3x3 pivots gave ~1e-7 on "mixed".)
    """
    D, B, g, H = make_system(300 + N, N, kind)
    eig = np.linalg.eigvalsh(D)
    assert eig.max() / eig.min() > 1e5  # the case is really badly scaled
    x, cov = SOLVERS[path](D, B, g)
    x = np.asarray(x).ravel()
    x_ref = np.linalg.solve(H, g.ravel())
    res = np.linalg.norm(H @ x - g.ravel()) / np.linalg.norm(g)
    res_ref = np.linalg.norm(H @ x_ref - g.ravel()) / np.linalg.norm(g)
    assert res < 1e-9
    assert res < 100 * res_ref + 1e-14
    # Marginals: compare entrywise after whitening by the dense reference, so
    # that entries of very different magnitude are judged on their own scale.
    ref = dense_marginals(H)
    S = np.asarray(marginals(D, B))
    for k in range(N):
        s = 1.0 / np.sqrt(np.diag(ref[k]))
        assert np.abs(s[:, None] * (S[k] - ref[k]) * s[None, :]).max() < 1e-7, k
    s = 1.0 / np.sqrt(np.diag(ref[-1]))
    assert np.abs(s[:, None] * (np.asarray(cov) - ref[-1]) * s[None, :]).max() < 1e-7


# ---------------------------------------------------------------------------
# Transformations: vmap, jit, gradients.
# ---------------------------------------------------------------------------


def test_vmap_matches_loop():
    N, nb = 3, 4
    systems = [make_system(400 + i, N) for i in range(nb)]
    D, B, g = (np.stack([s[i] for s in systems]) for i in range(3))
    xb, covb = vsolve_lc(D, B, g)
    Sb = vmarginals(D, B)
    yb = vmatvec(D, B, g)
    for i in range(nb):
        x, cov = solve_lc(D[i], B[i], g[i])
        np.testing.assert_allclose(xb[i], x, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(covb[i], cov, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(Sb[i], marginals(D[i], B[i]), rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(yb[i], matvec(D[i], B[i], g[i]), rtol=1e-13, atol=1e-13)


GRAD_N = 3
_W = np.random.default_rng(1).standard_normal((3, 3))


def _objective(g, D, B):
    """Scalar function of both outputs (nonlinear in x, linear in the covariance)."""
    x = bt.solve(D, B, g)
    cov = bt.solve_with_last_covariance(D, B, g)[1]
    return jnp.sum(jnp.sin(x)) + jnp.sum(_W * cov)


objective = jax.jit(_objective)
objective_grad = jax.jit(jax.grad(_objective, argnums=(0, 1, 2)))
solve_lc_jvp = jax.jit(lambda p, t: jax.jvp(bt.solve_with_last_covariance, p, t))


def _central_fd(f, args, argnum, rel_step=1e-6):
    a = np.asarray(args[argnum], dtype=np.float64)
    out = np.zeros(a.size)
    for i in range(a.size):
        h = rel_step * max(1.0, abs(a.flat[i]))
        e = np.zeros(a.size)
        e[i] = h
        e = e.reshape(a.shape)
        plus, minus = list(args), list(args)
        plus[argnum], minus[argnum] = a + e, a - e
        out[i] = (float(f(*plus)) - float(f(*minus))) / (2 * h)
    return out.reshape(a.shape)


def test_gradients_match_finite_differences():
    D, B, g, _ = make_system(600, GRAD_N)
    args = (g, D, B)
    grads = objective_grad(*args)
    for argnum, name in enumerate(["g", "D", "B"]):
        fd = _central_fd(objective, args, argnum)
        ad = np.asarray(grads[argnum])
        err = np.abs(ad - fd).max() / np.abs(fd).max()
        assert err < 1e-5, (name, err)


def test_forward_mode_matches_finite_differences():
    D, B, g, _ = make_system(700, 2)
    rng = np.random.default_rng(2)
    dD = rng.standard_normal(D.shape)
    dB = rng.standard_normal(B.shape)
    dg = rng.standard_normal(g.shape)
    (x, cov), (dx, dcov) = solve_lc_jvp((D, B, g), (dD, dB, dg))
    h = 1e-6
    xp, cp = solve_lc(D + h * dD, B + h * dB, g + h * dg)
    xm, cm = solve_lc(D - h * dD, B - h * dB, g - h * dg)
    assert rel(dx, (np.asarray(xp) - np.asarray(xm)) / (2 * h)) < 1e-5
    assert rel(dcov, (np.asarray(cp) - np.asarray(cm)) / (2 * h)) < 1e-5


# ---------------------------------------------------------------------------
# 3x3 helpers and argument checks.
# ---------------------------------------------------------------------------


def test_inv3_cholesky3_inv_spd3():
    rng = np.random.default_rng(3)
    A = rng.standard_normal((50, 3, 3)) + 3 * np.eye(3)
    np.testing.assert_allclose(bt.inv3(A), np.linalg.inv(A), rtol=1e-10, atol=1e-12)
    R = np.stack([_rot(t) for t in rng.uniform(-np.pi, np.pi, 50)])
    w = 10.0 ** rng.uniform(0, 10, (50, 3))
    S = R @ (w[:, :, None] * np.swapaxes(R, 1, 2))  # R diag(w) R^T, cond up to 1e10
    L = np.asarray(bt.cholesky3(S))
    np.testing.assert_array_equal(np.triu(L, 1), 0.0)
    LLt = L @ np.swapaxes(L, 1, 2)
    np.testing.assert_allclose(LLt, S, rtol=1e-12, atol=1e-12 * np.abs(S).max())
    Si = np.asarray(bt.inv_spd3(S))
    ref = R @ (1.0 / w[:, :, None] * np.swapaxes(R, 1, 2))
    for k in range(50):
        cond = w[k].max() / w[k].min()
        assert np.abs(Si[k] - ref[k]).max() / np.abs(ref[k]).max() < 1e-15 * cond + 1e-13


def test_bad_shapes_raise():
    D, B, g, _ = make_system(0, 4)
    with pytest.raises(ValueError):
        bt.solve(D, B[:-1], g)
    with pytest.raises(ValueError):
        bt.solve_with_last_covariance(D, B, g[:, :2])
    with pytest.raises(ValueError):
        bt.marginal_covariances(D[:, :2], B)


# ---------------------------------------------------------------------------
# The native CPU kernel (jaxpush.solvers.native) and its fallback.
# ---------------------------------------------------------------------------


def test_native_kernel_builds_where_a_compiler_exists():
    from jaxpush.solvers import native

    if native._compiler() is None:
        assert not native.available() and "compiler" in native.reason()
    else:  # a compiler is there: the kernel must build, register and be the default path
        assert native.available(), native.reason()
        assert "ffi_call" in str(jax.make_jaxpr(bt.solve)(*make_system(0, 4)[:3]))


def test_batched_solves_match_dense_under_vmap():
    """Leading batch axes (vmap, and vmap of vmap) reach the default solver (the native kernel
    where it builds) as one call, and every system's solution and last covariance match a dense
    NumPy solve (not the cyclic reduction, which is the default where no compiler exists)."""
    systems = [[make_system(500 + 3 * i + j, 7) for j in range(3)] for i in range(2)]
    D, B, g = (np.stack([np.stack([s[k] for s in row]) for row in systems]) for k in range(3))
    x, cov = jax.jit(jax.vmap(jax.vmap(bt.solve_with_last_covariance)))(D, B, g)
    for i in range(2):
        for j in range(3):
            H = systems[i][j][3]
            assert rel(x[i, j], np.linalg.solve(H, g[i, j].ravel()).reshape(7, 3)) < 1e-10
            assert rel(cov[i, j], np.linalg.inv(H)[-3:, -3:]) < 1e-10


solve_many = jax.jit(bt.solve_many)


@pytest.mark.parametrize("N", [1, 2, 13, 200])
def test_several_right_hand_sides_on_one_factorisation_match_dense_solves(N):
    """solve_many: four right-hand sides, each H⁻¹g of a dense solve; one native call with a
    (4, N, 3) operand where the kernel builds (one factorisation), and under vmap over systems."""
    D, B, _, H = make_system(40 + N, N)
    G = np.random.default_rng(N).normal(size=(4, N, 3))
    X = solve_many(D, B, G)
    for j in range(4):
        assert rel(X[j], np.linalg.solve(H, G[j].ravel()).reshape(N, 3)) < 1e-10
    from jaxpush.solvers import native
    if native.available():
        assert "jaxpush_blocktri_solve_many" in str(jax.make_jaxpr(bt.solve_many)(D, B, G))
    D2, B2, _, H2 = make_system(90 + N, N)
    Xv = jax.jit(jax.vmap(bt.solve_many, in_axes=(0, 0, None)))(np.stack([D, D2]), np.stack([B, B2]), G)
    assert rel(Xv[1, 2], np.linalg.solve(H2, G[2].ravel()).reshape(N, 3)) < 1e-10
    assert rel(Xv[0], X) < 1e-14


def test_several_right_hand_sides_differentiate_as_the_dense_solve():
    """Reverse and forward mode of solve_many through D, B and G against central differences."""
    D, B, _, _ = make_system(7, 6)
    G = np.random.default_rng(7).normal(size=(3, 6, 3))
    W = np.random.default_rng(8).normal(size=(3, 6, 3))

    def f(s):
        return jnp.sum(W * bt.solve_many(D * (1 + s), B * (1 - s), G * (1 + 2 * s)))

    numeric = (float(f(1e-6)) - float(f(-1e-6))) / 2e-6
    assert abs(float(jax.grad(f)(0.0)) - numeric) < 1e-6 * abs(numeric)
    assert abs(float(jax.jvp(f, (0.0,), (1.0,))[1]) - numeric) < 1e-6 * abs(numeric)


@pytest.mark.parametrize("path", SOLVERS)
def test_indefinite_pivot_gives_nan(path):
    """Not positive definite: NaN (which LM rejects), the same on both paths, never a finite
    wrong answer."""
    D, B, g, _ = make_system(9, 5)
    D = np.array(D)
    D[2] = -D[2]
    x, cov = SOLVERS[path](D, B, g)
    assert np.isnan(np.asarray(x)).any()


def test_fallback_without_native_kernel(tmp_path):
    """JAXPUSH_NATIVE=0: one warning, and the cyclic reduction gives the same solution."""
    import subprocess
    import sys

    D, B, g, H = make_system(11, 6)
    np.savez(tmp_path / "system.npz", D=D, B=B, g=g)
    script = (
        "import warnings, numpy as np, jax, jaxpush\n"
        "from jaxpush.solvers import blocktri as bt\n"
        f"s = np.load({str(tmp_path / 'system.npz')!r})\n"
        "with warnings.catch_warnings(record=True) as w:\n"
        "    warnings.simplefilter('always')\n"
        "    x = bt.solve(s['D'], s['B'], s['g'])\n"
        "    bt.solve(s['D'], s['B'], s['g'])\n"
        "    X = bt.solve_many(s['D'], s['B'], np.stack([s['g'], 2 * s['g']]))\n"
        "assert 'ffi_call' not in str(jax.make_jaxpr(bt.solve)(s['D'], s['B'], s['g']))\n"
        "np.testing.assert_allclose(np.asarray(X[1]), 2 * np.asarray(x), rtol=1e-12)\n"
        "assert sum('unavailable' in str(m.message) for m in w) == 1, [str(m.message) for m in w]\n"
        f"np.save({str(tmp_path / 'x.npy')!r}, np.asarray(x))\n"
    )
    env = dict(__import__("os").environ, JAXPUSH_NATIVE="0")
    subprocess.run([sys.executable, "-c", script], check=True, env=env, timeout=300)
    x = np.load(tmp_path / "x.npy")
    assert rel(x, np.linalg.solve(H, np.asarray(g).ravel()).reshape(6, 3)) < 1e-10
