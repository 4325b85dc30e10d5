"""Symmetric positive definite block-tridiagonal systems with 3x3 blocks.

These are the Gauss-Newton normal equations of a chain of planar poses
``(x, y, theta)``. A system ``H`` of ``N`` block rows is given by

* ``D`` ``(N, 3, 3)``: diagonal blocks ``H[k, k]`` (symmetric; the solvers and
  :func:`marginal_covariances` use the symmetric part ``(D + D^T) / 2``),
* ``B`` ``(N - 1, 3, 3)``: upper off-diagonal blocks ``B[k] = H[k, k + 1]``, so
  that ``H[k + 1, k] = B[k]^T``,
* ``g`` ``(N, 3)``: a right-hand side.

Every function is pure JAX, works under ``jax.jit`` and ``jax.vmap`` (a leading
batch axis on all inputs), is differentiable with ``jax.grad`` / ``jax.jvp`` /
``jax.vjp``, and never forms the dense ``(3N, 3N)`` matrix (except
:func:`to_dense`, which exists for tests and debugging). ``N >= 1`` is static
(taken from the shapes). The two solvers carry a ``jax.custom_jvp`` rule with
the implicit derivatives of ``H x = g`` (one extra solve in reverse mode), which
is far cheaper to compile and run than differentiating the unrolled reduction.

:func:`solve` / :func:`solve_with_last_covariance` use cyclic (odd-even)
reduction, unrolled at trace time over ``ceil(log2 N)`` levels, with all 3x3
algebra written out as closed-form elementwise operations on length-``n``
vectors (one vector per matrix entry). The 3x3 pivots are factorised with a
closed-form Cholesky ``A = L L^T``; every Schur-complement update is formed as
``G^T G`` with ``G = L^{-1} B`` and right-hand sides are carried in the
whitened form ``L^{-1} g``.

Accuracy (float64, measured against dense NumPy): with information weights
spanning 1 to 1e10 inside rotated 3x3 blocks (``J^T diag(w) J``) the relative
residual ``||Hx - g|| / ||g||`` is ~1e-11, on par with ``np.linalg.solve``. An
explicit adjugate inverse of the pivots (``B^T adj(A) B / det(A)``) was
measured ~1e-7 on the same systems -- blocks like ``R^T diag(1e10, 1e2, 1) R``
cannot be fixed by a diagonal (Jacobi) scaling -- hence the Cholesky form.
"""

from __future__ import annotations

import functools
import warnings

import jax
import jax.numpy as jnp
from jax import lax

from jaxpush.solvers import native

__all__ = [
    "solve",
    "solve_with_last_covariance",
    "marginal_covariances",
    "matvec",
    "to_dense",
    "inv3",
    "cholesky3",
    "inv_spd3",
]


# ---------------------------------------------------------------------------
# Closed-form 3x3 algebra in "component" form.
#
# Internally a batch of 3x3 matrices is a nested tuple ``M[i][j]`` of arrays of
# equal shape and a batch of 3-vectors a tuple ``v[i]``; symmetric matrices
# share their off-diagonal arrays (``M[0][1] is M[1][0]``).
# ---------------------------------------------------------------------------


def _comps(A):
    """``(..., 3, 3)`` array -> nested tuple of ``(...)`` arrays."""
    return tuple(tuple(A[..., i, j] for j in range(3)) for i in range(3))


def _sym(e):
    """Nested symmetric tuple from a dict of lower-triangle entries ``e[i, j]``, ``i >= j``."""
    return tuple(tuple(e[max(i, j), min(i, j)] for j in range(3)) for i in range(3))


def _stack(M):
    """Nested tuple -> ``(..., 3, 3)`` array."""
    return jnp.stack([jnp.stack(row, -1) for row in M], -2)


def _dot3(a, b):
    """``sum_k a[k] * b[k]``, skipping structural zeros (``None``)."""
    acc = None
    for x, y in zip(a, b):
        if x is None or y is None:
            continue
        acc = x * y if acc is None else acc + x * y
    return acc


def _col(M, j):
    return (M[0][j], M[1][j], M[2][j])


def _mv(A, v):
    """``A @ v``."""
    return tuple(_dot3(A[i], v) for i in range(3))


def _mtv(A, v):
    """``A^T @ v``."""
    return tuple(_dot3(_col(A, i), v) for i in range(3))


def _mm(A, B):
    """``A @ B``."""
    return tuple(tuple(_dot3(A[i], _col(B, j)) for j in range(3)) for i in range(3))


def _mtm(A, B):
    """``A^T @ B``."""
    return tuple(tuple(_dot3(_col(A, i), _col(B, j)) for j in range(3)) for i in range(3))


def _mtm_sym(A, B):
    """``A^T @ B`` known to be symmetric: lower triangle computed, mirrored exactly."""
    return _sym({(i, j): _dot3(_col(A, i), _col(B, j)) for i in range(3) for j in range(i + 1)})


def _chol_inv_c(A):
    """``L^{-1}`` of the lower Cholesky factor of symmetric positive definite ``A``.

    Closed form on components (lower triangle of ``A`` read); three ``rsqrt``,
    no divisions. Entries above the diagonal are ``None`` (structural zeros).
    """
    r0 = lax.rsqrt(A[0][0])
    l10 = A[1][0] * r0
    l20 = A[2][0] * r0
    r1 = lax.rsqrt(A[1][1] - l10 * l10)
    l21 = (A[2][1] - l20 * l10) * r1
    r2 = lax.rsqrt(A[2][2] - l20 * l20 - l21 * l21)
    m10 = -l10 * r0 * r1
    m21 = -l21 * r1 * r2
    m20 = (l21 * l10 * r1 - l20) * r0 * r2
    return ((r0, None, None), (m10, r1, None), (m20, m21, r2))


def _chol_c(A):
    """Lower Cholesky factor of symmetric positive definite ``A`` (components)."""
    l00 = jnp.sqrt(A[0][0])
    l10 = A[1][0] / l00
    l20 = A[2][0] / l00
    l11 = jnp.sqrt(A[1][1] - l10 * l10)
    l21 = (A[2][1] - l20 * l10) / l11
    l22 = jnp.sqrt(A[2][2] - l20 * l20 - l21 * l21)
    return ((l00, None, None), (l10, l11, None), (l20, l21, l22))


def _zfill(M):
    """Replace structural zeros (``None``) by zero arrays."""
    ref = next(x for row in M for x in row if x is not None)
    return tuple(tuple(jnp.zeros_like(ref) if x is None else x for x in row) for row in M)


# ---------------------------------------------------------------------------
# Public 3x3 helpers (batched over leading axes).
# ---------------------------------------------------------------------------


def inv3(A):
    """Closed-form (adjugate / determinant) inverse of invertible 3x3 matrices.

    ``A``: ``(..., 3, 3)`` -> ``(..., 3, 3)``. Works for any (non-symmetric)
    matrix; for exactly symmetric input the result is exactly symmetric. For
    symmetric positive definite, badly conditioned blocks prefer
    :func:`inv_spd3`.
    """
    a = _comps(A)
    c00 = a[1][1] * a[2][2] - a[1][2] * a[2][1]
    c01 = a[1][2] * a[2][0] - a[1][0] * a[2][2]
    c02 = a[1][0] * a[2][1] - a[1][1] * a[2][0]
    c10 = a[0][2] * a[2][1] - a[0][1] * a[2][2]
    c11 = a[0][0] * a[2][2] - a[0][2] * a[2][0]
    c12 = a[0][1] * a[2][0] - a[0][0] * a[2][1]
    c20 = a[0][1] * a[1][2] - a[0][2] * a[1][1]
    c21 = a[0][2] * a[1][0] - a[0][0] * a[1][2]
    c22 = a[0][0] * a[1][1] - a[0][1] * a[1][0]
    rdet = 1.0 / (a[0][0] * c00 + a[0][1] * c01 + a[0][2] * c02)
    adj = ((c00, c10, c20), (c01, c11, c21), (c02, c12, c22))  # cofactor^T
    return _stack(tuple(tuple(x * rdet for x in row) for row in adj))


def cholesky3(A):
    """Closed-form lower Cholesky factor ``L`` (``A = L L^T``) of SPD 3x3 matrices.

    ``A``: ``(..., 3, 3)`` (only the lower triangle is read) -> lower-triangular
    ``(..., 3, 3)``.
    """
    return _stack(_zfill(_chol_c(_comps(A))))


def inv_spd3(A):
    """Closed-form inverse ``L^{-T} L^{-1}`` of symmetric positive definite 3x3 matrices.

    ``A``: ``(..., 3, 3)`` (only the lower triangle is read) -> exactly
    symmetric ``(..., 3, 3)``. Accurate on badly scaled blocks (e.g.
    ``R^T diag(1e10, 1e8, 1e2) R``).
    """
    Li = _chol_inv_c(_comps(A))
    return _stack(_mtm_sym(Li, Li))


def symmetric_eigen3(A, sweeps: int = 4):
    """Eigenvalues (3,) and orthonormal eigenvectors (3, 3) (columns, same order) of a
    symmetric 3x3 matrix ``A``, by cyclic Jacobi rotations: ``sweeps`` passes over the three
    off-diagonal entries, each rotation zeroing one (quadratic convergence: four sweeps
    reach rounding). Elementwise operations only: no LAPACK call inside a compiled step."""
    V = jnp.eye(3, dtype=A.dtype)
    for _ in range(sweeps):
        for p, q in ((0, 1), (0, 2), (1, 2)):
            theta = 0.5 * jnp.arctan2(2 * A[p, q], A[q, q] - A[p, p])
            c, s = jnp.cos(theta), jnp.sin(theta)
            J = jnp.eye(3, dtype=A.dtype).at[p, p].set(c).at[q, q].set(c).at[p, q].set(s).at[q, p].set(-s)
            A = J.T @ A @ J
            V = V @ J
    return jnp.diagonal(A), V


# ---------------------------------------------------------------------------
# Cyclic reduction.
#
# Performance notes (XLA:CPU, the hot path). XLA:CPU runs one kernel per
# fusion and never merges fusions, so a small solve costs roughly in proportion
# to the number of fusions rather than to its arithmetic. The layout below was
# chosen by measurement (benchmarks/latency.py times the step that uses it):
#   * the per-level state is two (3, 3, n) stacks of stacks: ``DV`` (the six
#     lower-triangle entries of the symmetric diagonal block, then the three
#     rhs entries) and ``BB`` (the nine entries of the upper coupling). Flat
#     (18, n) / (6, n) stacks or tuples of (3, n) rows measured slower
#     (XLA:CPU does not fuse concatenates of more than 8 operands, and flat
#     outputs let it materialise many more intermediates);
#   * the pivot factors ``L^{-1}`` (with the three ``rsqrt``, the only
#     expensive ops) are computed once per level into their own array ``LI``;
#   * right neighbours are shifted in with ``pad`` (zero fill), not ``roll``.
# ---------------------------------------------------------------------------

_SYM_IDX = ((0, 0), (1, 0), (1, 1), (2, 0), (2, 1), (2, 2))


def _stack33(rows):
    """Nine ``(n,)`` arrays (row-major) -> ``(3, 3, n)`` via stacks of three."""
    return jnp.stack([jnp.stack(rows[3 * i : 3 * i + 3], 0) for i in range(3)], 0)


def _pack_dv(d, v):
    return _stack33([d[i][j] for i, j in _SYM_IDX] + list(v))


def _unpack_dv(DV):
    rows = [DV[k // 3, k % 3] for k in range(9)]
    d = _sym({ij: rows[k] for k, ij in enumerate(_SYM_IDX)})
    return d, tuple(rows[6:])


def _pack_b(b):
    return _stack33([b[i][j] for i in range(3) for j in range(3)])


def _unpack_b(BB):
    return tuple(tuple(BB[i, j] for j in range(3)) for i in range(3))


def _shift_next(x):
    """Entry ``m`` <- entry ``m + 1`` along the last axis, zero at the end."""
    pad = [(0, 0)] * (x.ndim - 1) + [(0, 1)]
    return jnp.pad(x[..., 1:], pad)


def _shift_prev(x):
    """Entry ``m`` <- entry ``m - 1`` along the last axis, zero at the start."""
    pad = [(0, 0)] * (x.ndim - 1) + [(1, 0)]
    return jnp.pad(x[..., :-1], pad)


def _even(x):
    return x[..., 0::2]


def _odd(x):
    return x[..., 1::2]


def _tril6(M):
    """Lower-triangular nested tuple (``None`` above the diagonal) -> its six entries."""
    return [M[i][j] for i, j in _SYM_IDX]


def _untril6(X):
    e = {ij: X[k // 3, k % 3] for k, ij in enumerate(_SYM_IDX)}
    return tuple(tuple(e.get((i, j)) for j in range(3)) for i in range(3))


def _pivot_factors(DV):
    """``L^{-1}`` of the even diagonal blocks ``A = L L^T`` of a level, ``(2, 3, n/2)``.

    Rows are the six lower-triangle entries of ``L^{-1}`` (see :func:`_chol_inv_c`).
    """
    Li = _chol_inv_c(_unpack_dv(_even(DV))[0])
    rows = _tril6(Li)
    return jnp.stack([jnp.stack(rows[0:3], 0), jnp.stack(rows[3:6], 0)], 0)


def _reduce_level(DV, BB, LI):
    """Eliminate the even blocks of a level; return ``(DV', BB')`` of the odd blocks.

    With ``A_m = L_m L_m^T`` the even pivots (``LI`` holds ``L_m^{-1}``),
    ``GR_m = L_m^{-1} B_{2m}``, ``GL_m = L_{m+1}^{-1} B_{2m+1}^T``,
    ``h_m = L_m^{-1} g_{2m}``:

        D'_m = D_{2m+1} - GR_m^T GR_m - GL_m^T GL_m
        g'_m = g_{2m+1} - GR_m^T h_m - GL_m^T h_{m+1}
        B'_m = -GL_m^T GR_{m+1}

    The right neighbour of the last odd block does not exist: shifting in
    zeros for ``L_{m+1}^{-1}`` makes its terms (and the last ``B'``, which
    couples to nothing) exactly zero. The Gram form keeps the reduced blocks
    exactly symmetric and the updates positive semidefinite.
    """
    do, vo = _unpack_dv(_odd(DV))
    ve = _unpack_dv(_even(DV))[1]
    vn = _unpack_dv(_shift_next(_even(DV)))[1]
    be = _unpack_b(_even(BB))
    bn = _unpack_b(_shift_next(_even(BB)))
    bo_t = _transpose(_unpack_b(_odd(BB)))
    li = _untril6(LI)
    ln = _untril6(_shift_next(LI))

    GR = _mm(li, be)  # L_m^{-1} B_{2m}
    GL = _mm(ln, bo_t)  # L_{m+1}^{-1} B_{2m+1}^T
    GRn = _mm(ln, bn)  # L_{m+1}^{-1} B_{2m+2}
    sl = _mtm_sym(GR, GR)
    sr = _mtm_sym(GL, GL)
    d = _sym({(i, j): do[i][j] - sl[i][j] - sr[i][j] for i, j in _SYM_IDX})
    gl = _mtv(GR, _mv(li, ve))
    gr = _mtv(GL, _mv(ln, vn))
    v = tuple(vo[i] - gl[i] - gr[i] for i in range(3))
    DV_new = _pack_dv(d, v)
    BB_new = _pack_b(_neg(_mtm(GL, GRn)))
    return DV_new, BB_new


def _neg(A):
    return tuple(tuple(-x for x in row) for row in A)


def _transpose(A):
    return tuple(tuple(A[j][i] for j in range(3)) for i in range(3))


def _back_substitute(DV, BB, LI, x_odd, with_rhs=True):
    """``x`` of all blocks from a level's state, pivot factors and ``x`` of its odd blocks.

    ``x_{2m} = L_m^{-T} (L_m^{-1} g_{2m} - GR_m x_{2m+1} - L_m^{-1} B_{2m-1}^T x_{2m-1})``.
    ``x_odd`` is ``(3, n/2)`` or ``(3, c, n/2)`` (``c`` right-hand sides); with
    ``with_rhs=False`` the right-hand side is taken as zero (used for the last
    block column of ``H^{-1}``, whose reduced right-hand side is zero on every
    eliminated block).
    """
    be = _unpack_b(_even(BB))
    bp = _unpack_b(_shift_prev(_odd(BB)))  # B_{2m-1}
    xo = tuple(x_odd[i] for i in range(3))
    xp = tuple(_shift_prev(x_odd[i]) for i in range(3))
    li = _untril6(LI)
    GR = _mm(li, be)
    GP = _mm(li, _transpose(bp))
    r = [-_dot3(GR[i], xo) - _dot3(GP[i], xp) for i in range(3)]
    if with_rhs:
        he = _mv(li, _unpack_dv(_even(DV))[1])
        r = [he[i] + r[i] for i in range(3)]
    xe = jnp.stack(_mtv(li, r), 0)
    return jnp.stack([xe, x_odd], -1).reshape(x_odd.shape[:-1] + (-1,))


def _cyclic_reduction(D, B, g, last_column=False):
    """Cyclic-reduction core of :func:`solve_with_last_covariance`.

    ``D`` must be exactly symmetric and all inputs of one float dtype.
    Returns ``(x, cov_last)``, plus ``Z`` ``(N, 3, 3)`` -- the last block column
    of ``H^{-1}``, ``Z[k] = (H^{-1})[k, N-1]`` -- if ``last_column``.

    The system is padded in front with ``P`` identity blocks (zero coupling,
    zero right-hand side) to ``M = 2^L`` blocks; the padded system is
    ``blockdiag(I, H)`` so the real solution is unchanged. ``B`` gets one
    zero block appended (coupling of the last block to nothing).

    Each level eliminates the even local indices (see :func:`_reduce_level`).
    The last block (index ``M - 1``) is odd at every level and survives to the
    final ``1x1`` level, whose inverse -- the inverse of the Schur complement of
    everything else -- is the ``(N-1, N-1)`` block of ``H^{-1}``. The back
    substitution recomputes the cheap per-level products from the saved level
    states and pivot factors.
    """
    N = D.shape[0]
    dtype = D.dtype
    levels = (N - 1).bit_length()  # ceil(log2 N)
    M = 1 << levels
    P = M - N
    if P:
        D = jnp.concatenate([jnp.broadcast_to(jnp.eye(3, dtype=dtype), (P, 3, 3)), D], 0)
        g = jnp.concatenate([jnp.zeros((P, 3), dtype), g], 0)
    B = jnp.concatenate([jnp.zeros((P, 3, 3), dtype), B, jnp.zeros((1, 3, 3), dtype)], 0)

    DV = _pack_dv(_comps(D), tuple(g[:, i] for i in range(3)))  # (3, 3, M)
    BB = jnp.transpose(B, (1, 2, 0))  # (3, 3, M)
    saved = []
    for _ in range(levels):
        LI = _pivot_factors(DV)
        saved.append((DV, BB, LI))
        DV, BB = _reduce_level(DV, BB, LI)

    d, v = _unpack_dv(DV)  # entries (1,)
    li = _chol_inv_c(d)
    cov = _mtm_sym(li, li)  # L^{-T} L^{-1}
    x = jnp.stack(_mv(cov, v), 0)  # (3, 1)
    cov3 = jnp.stack([jnp.stack(row, 0) for row in cov], 0)  # (3, 3, 1)
    Z = cov3
    for DV_l, BB_l, LI_l in reversed(saved):
        x = _back_substitute(DV_l, BB_l, LI_l, x)
        if last_column:
            Z = _back_substitute(DV_l, BB_l, LI_l, Z, with_rhs=False)

    out = (x.T[P:], cov3[:, :, 0])
    if last_column:
        out += (jnp.transpose(Z, (2, 0, 1))[P:],)
    return out


def _solve_primal(D, B, g):
    """``(x, cov_last)`` by the native CPU kernel where it is available (see
    :mod:`jaxpush.solvers.native`; the JAX cyclic reduction on other platforms), else by
    the cyclic reduction."""
    if D.dtype == jnp.float64 and native.available():
        return lax.platform_dependent(D, B, g, cpu=native.solve_with_last_covariance,
                                      default=lambda D, B, g: _cyclic_reduction(D, B, g))
    _warn_no_native()
    return _cyclic_reduction(D, B, g)


@functools.cache
def _warn_no_native():
    if native.reason() is not None:
        warnings.warn(f"jaxpush: the native block-tridiagonal solver is unavailable ({native.reason()}); "
                      "using the JAX cyclic reduction (same results, slower per window step)",
                      RuntimeWarning, stacklevel=3)


@jax.custom_jvp
def _solve_lc(D, B, g):
    return _solve_primal(D, B, g)


@_solve_lc.defjvp
def _solve_lc_jvp(primals, tangents):
    """Implicit derivatives: ``dx = H^{-1} (dg - dH x)``, ``dC = -Z^T dH Z``.

    ``Z`` is the last block column of ``H^{-1}`` (so ``C = Z[N-1]``). The
    tangent solve is a ``lax.custom_linear_solve`` with the same
    cyclic-reduction solver (``H`` symmetric, so it is its own transpose);
    reverse mode therefore costs one extra solve instead of differentiating
    through the unrolled reduction (faster to run and to compile, see
    ``docs/design.md``).
    """
    D, B, g = primals
    dD, dB, dg = tangents
    x, cov, Z = _cyclic_reduction(D, B, g, last_column=True)
    rhs = dg - matvec(dD, dB, x)
    dx = lax.custom_linear_solve(
        lambda u: matvec(D, B, u),
        rhs,
        lambda _, b: _solve_primal(D, B, b)[0],
        symmetric=True,
    )
    dC = -jnp.einsum("kia,kib->ab", Z, _matmat(dD, dB, Z))
    dC = 0.5 * (dC + dC.T)
    return (x, cov), (dx, dC)


def _prepare(D, B, g=None):
    N = D.shape[0]
    if D.shape != (N, 3, 3) or B.shape != (N - 1, 3, 3) or (g is not None and g.shape != (N, 3)):
        shapes = (D.shape, B.shape) + (() if g is None else (g.shape,))
        raise ValueError(f"expected D (N,3,3), B (N-1,3,3), g (N,3); got {shapes}")
    dtype = jnp.result_type(float, D, B, *(() if g is None else (g,)))
    D = D.astype(dtype)
    D = 0.5 * (D + jnp.swapaxes(D, -1, -2))
    out = (D, B.astype(dtype))
    return out if g is None else out + (g.astype(dtype),)


def solve_with_last_covariance(D, B, g):
    """Solve ``H x = g`` and return the newest pose's marginal covariance.

    Args:
      D: ``(N, 3, 3)`` symmetric diagonal blocks (symmetric part used).
      B: ``(N - 1, 3, 3)`` upper off-diagonal blocks, ``B[k] = H[k, k+1]``.
      g: ``(N, 3)`` right-hand side.

    Returns:
      ``(x, cov_last)``: ``x`` ``(N, 3)`` with ``H x = g`` and ``cov_last``
      ``(3, 3)``, the ``(N-1, N-1)`` block of ``H^{-1}``.

    On the CPU, the native sequential block Cholesky of :mod:`jaxpush.solvers.native`
    where it is available, else cyclic reduction, ``O(N)`` work in ``ceil(log2 N)``
    unrolled levels. Derivatives (forward and reverse) use the implicit-function rules
    ``dx = H^{-1}(dg - dH x)`` and ``dC = -Z^T dH Z``.
    """
    return _solve_lc(*_prepare(D, B, g))


def cyclic_reduction_solve(D, B, g):
    """:func:`solve_with_last_covariance` by the JAX cyclic reduction always, never the native
    kernel (for comparisons and tests; not differentiable by the implicit rules)."""
    return _cyclic_reduction(*_prepare(D, B, g))


def solve(D, B, g):
    """Solve ``H x = g``.

    Args:
      D: ``(N, 3, 3)`` symmetric diagonal blocks (symmetric part used).
      B: ``(N - 1, 3, 3)`` upper off-diagonal blocks, ``B[k] = H[k, k+1]``.
      g: ``(N, 3)`` right-hand side.

    Returns:
      ``x`` ``(N, 3)``. Same computation as :func:`solve_with_last_covariance`
      (the covariance is a by-product of the elimination order).
    """
    return solve_with_last_covariance(D, B, g)[0]


def _solve_many_primal(D, B, G):
    if D.dtype == jnp.float64 and native.available():
        return lax.platform_dependent(D, B, G, cpu=native.solve_many,
                                      default=lambda D, B, G: jax.vmap(lambda g: _cyclic_reduction(D, B, g)[0])(G))
    _warn_no_native()
    return jax.vmap(lambda g: _cyclic_reduction(D, B, g)[0])(G)


@jax.custom_jvp
def _solve_many(D, B, G):
    return _solve_many_primal(D, B, G)


@_solve_many.defjvp
def _solve_many_jvp(primals, tangents):
    """``dX[j] = H^{-1} (dG[j] − dH X[j])``: :func:`solve`'s rule for each right-hand side
    (a ``lax.custom_linear_solve``, so that reverse mode transposes it)."""
    D, B, G = primals
    dD, dB, dG = tangents
    X = _solve_many(D, B, G)
    rhs = dG - jax.vmap(lambda x: matvec(dD, dB, x))(X)
    dX = jax.vmap(lambda r: lax.custom_linear_solve(lambda u: matvec(D, B, u), r,
                                                    lambda _, b: _solve_primal(D, B, b)[0], symmetric=True))(rhs)
    return X, dX


def solve_many(D, B, G):
    """Solve ``H X[j] = G[j]`` for m right-hand sides on one factorisation of H.

    Args:
      D, B: H's blocks as :func:`solve` takes them.
      G: ``(m, N, 3)`` the right-hand sides.

    Returns:
      ``X`` ``(m, N, 3)``. On the CPU the native kernel factors H once and substitutes m
      times; the JAX cyclic reduction, under ``vmap`` over the right-hand sides, computes
      what depends on H alone once.
    """
    D, B = _prepare(D, B)
    if G.ndim != 3 or G.shape[1:] != (D.shape[0], 3):
        raise ValueError(f"solve_many: expected G (m, {D.shape[0]}, 3); got {G.shape}")
    return _solve_many(D, B, G.astype(D.dtype))


# ---------------------------------------------------------------------------
# Marginal covariances, matvec, dense.
# ---------------------------------------------------------------------------


def marginal_covariances(D, B):
    """All diagonal blocks of ``H^{-1}`` in ``O(N)``.

    Args:
      D: ``(N, 3, 3)`` symmetric diagonal blocks (symmetric part used).
      B: ``(N - 1, 3, 3)`` upper off-diagonal blocks.

    Returns:
      ``(N, 3, 3)``: ``Sigma[k] = (H^{-1})[k, k]``.

    Forward Schur complements (``lax.scan``) ``S_0 = D_0``,
    ``S_k = D_k - B_{k-1}^T S_{k-1}^{-1} B_{k-1}``, then backwards
    ``Sigma_{N-1} = S_{N-1}^{-1}``,
    ``Sigma_k = S_k^{-1} + F_k Sigma_{k+1} F_k^T`` with ``F_k = S_k^{-1} B_k``.
    """
    D, B = _prepare(D, B)

    def fwd(S_prev, xs):
        D_k, B_prev = xs
        li = _chol_inv_c(_comps(S_prev))  # S_{k-1} = L L^T
        G = _mm(li, _comps(B_prev))  # L^{-1} B_{k-1}
        Sinv = _mtm_sym(li, li)  # S_{k-1}^{-1}
        F = _mtm(li, G)  # S_{k-1}^{-1} B_{k-1}
        S_k = D_k - _stack(_mtm_sym(G, G))  # D_k - B^T S^{-1} B (exactly symmetric)
        return S_k, (_stack(Sinv), _stack(F))

    S_last, (Sinv, F) = lax.scan(fwd, D[0], (D[1:], B))
    Sigma_last = inv_spd3(S_last)

    def bwd(Sigma_next, xs):
        Sinv_k, F_k = xs
        U = F_k @ Sigma_next @ F_k.T
        Sigma_k = Sinv_k + 0.5 * (U + U.T)
        return Sigma_k, Sigma_k

    _, Sigmas = lax.scan(bwd, Sigma_last, (Sinv, F), reverse=True)
    return jnp.concatenate([Sigmas, Sigma_last[None]], 0)


def _matmat(D, B, X):
    """``H @ X`` for ``X`` ``(N, 3, c)``."""
    Y = jnp.einsum("kij,kjc->kic", D, X)
    if X.shape[0] > 1:
        up = jnp.einsum("kij,kjc->kic", B, X[1:])  # B[k] X[k+1], rows 0..N-2
        lo = jnp.einsum("kji,kjc->kic", B, X[:-1])  # B[k]^T X[k], rows 1..N-1
        zero = jnp.zeros_like(X[:1])
        Y = Y + jnp.concatenate([up, zero], 0) + jnp.concatenate([zero, lo], 0)
    return Y


def matvec(D, B, x):
    """``H @ x`` without forming ``H``.

    Args:
      D: ``(N, 3, 3)`` diagonal blocks (used as given).
      B: ``(N - 1, 3, 3)`` upper off-diagonal blocks.
      x: ``(N, 3)``.

    Returns:
      ``(N, 3)``: ``y[k] = B[k-1]^T x[k-1] + D[k] x[k] + B[k] x[k+1]``.
    """
    return _matmat(D, B, x[..., None])[..., 0]


def to_dense(D, B):
    """Dense ``(3N, 3N)`` matrix ``H``. FOR TESTS AND DEBUGGING ONLY.

    Args:
      D: ``(N, 3, 3)`` diagonal blocks.
      B: ``(N - 1, 3, 3)`` upper off-diagonal blocks.

    Returns:
      ``(3N, 3N)`` array.
    """
    N = D.shape[0]
    dtype = jnp.result_type(D, B)
    H = jnp.zeros((N, 3, N, 3), dtype)
    k = jnp.arange(N)
    H = H.at[k, :, k, :].set(D)
    if N > 1:
        H = H.at[k[:-1], :, k[1:], :].set(B)
        H = H.at[k[1:], :, k[:-1], :].set(jnp.swapaxes(B, -1, -2))
    return H.reshape(3 * N, 3 * N)
