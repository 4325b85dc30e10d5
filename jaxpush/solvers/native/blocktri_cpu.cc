// Block-tridiagonal SPD solve with 3x3 blocks on the CPU, as an XLA FFI custom call.
//
// The same system as jaxpush/solvers/blocktri.py: H has diagonal blocks D[k] (symmetric,
// lower triangle read) and upper off-diagonal blocks B[k] = H[k, k+1]. Sequential block
// Cholesky (the block Thomas algorithm), in float64:
//
//   S_0 = D_0,   S_k = D_k - G_k^T G_k,   L_k L_k^T = S_k,   G_k = L_{k-1}^{-1} B_{k-1}
//   y_k = L_k^{-1} (g_k - G_k^T y_{k-1})                     (forward)
//   x_k = L_k^{-T} (y_k - G_{k+1} x_{k+1})                   (backward)
//
// and the newest pose's marginal covariance (H^{-1})[N-1, N-1] = S_{N-1}^{-1}. The Schur
// updates are Gram products G^T G, as in the JAX cyclic reduction, so every S_k stays
// exactly symmetric. A pivot that is not positive definite gives NaN (sqrt of a negative
// number), which the Levenberg-Marquardt caller rejects, as it does the JAX path's NaN.
//
// Why native: the JAX cyclic reduction is ~150 tiny XLA kernels per solve, and inside the
// window step (N = 200, 2-core CPU) it costs ~0.1 ms per solve, mostly launch overhead; this
// loop does ~150 flops per block, ~60 ns per block (the sqrt/divide chain is sequential).
//
// Shapes: D (..., N, 3, 3), B (..., N-1, 3, 3), g (..., N, 3) -> x (..., N, 3),
// cov (..., 3, 3); leading (batch) dimensions must agree (vmap broadcasts them). A second
// target solves several right-hand sides on one factorisation: G (..., m, N, 3) ->
// X (..., m, N, 3) (the bordered solve's four, jaxpush/solvers/bordered.py).

#include <cmath>
#include <cstdint>
#include <vector>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

// Lower-triangular Cholesky factor L of a symmetric 3x3 matrix (row-major, lower triangle
// read), stored as 1/l00, l10, 1/l11, l20, l21, 1/l22: the reciprocals of the diagonal
// turn the substitutions' divisions (long latency, on the sequential path) into products.
inline void Cholesky(const double* a, double* l) {
  const double i00 = 1.0 / std::sqrt(a[0]);
  const double l10 = a[3] * i00;
  const double l20 = a[6] * i00;
  const double i11 = 1.0 / std::sqrt(a[4] - l10 * l10);
  const double l21 = (a[7] - l20 * l10) * i11;
  const double i22 = 1.0 / std::sqrt(a[8] - l20 * l20 - l21 * l21);
  l[0] = i00; l[1] = l10; l[2] = i11; l[3] = l20; l[4] = l21; l[5] = i22;
}

// v <- L^{-1} v for a 3-vector.
inline void ForwardSubstitute(const double* l, double* v) {
  v[0] = v[0] * l[0];
  v[1] = (v[1] - l[1] * v[0]) * l[2];
  v[2] = (v[2] - l[3] * v[0] - l[4] * v[1]) * l[5];
}

// v <- L^{-T} v for a 3-vector.
inline void BackSubstitute(const double* l, double* v) {
  v[2] = v[2] * l[5];
  v[1] = (v[1] - l[4] * v[2]) * l[2];
  v[0] = (v[0] - l[1] * v[1] - l[3] * v[2]) * l[0];
}

// The factorisation: per block, L_k (6 entries, see Cholesky) and G_k (9, row-major; G_0
// unused) in work (15 n doubles).
void Factor(const double* D, const double* B, int64_t n, std::vector<double>& work) {
  work.resize(static_cast<size_t>(n) * 15);
  double* Ls = work.data();
  double* Gs = work.data() + 6 * n;
  double s[9];
  for (int64_t k = 0; k < n; ++k) {
    const double* d = D + 9 * k;
    for (int i = 0; i < 9; ++i) s[i] = d[i];
    if (k > 0) {
      const double* lp = Ls + 6 * (k - 1);
      const double* b = B + 9 * (k - 1);
      double* G = Gs + 9 * k;
      for (int j = 0; j < 3; ++j) {  // column j of G = L_{k-1}^{-1} (column j of B)
        double c[3] = {b[j], b[3 + j], b[6 + j]};
        ForwardSubstitute(lp, c);
        G[j] = c[0]; G[3 + j] = c[1]; G[6 + j] = c[2];
      }
      for (int i = 0; i < 3; ++i)
        for (int j = 0; j <= i; ++j)  // s -= G^T G (lower triangle)
          s[3 * i + j] -= G[i] * G[j] + G[3 + i] * G[3 + j] + G[6 + i] * G[6 + j];
    }
    Cholesky(s, Ls + 6 * k);
  }
}

// x = H^{-1} g from the factorisation: forward, then backward substitution.
void Substitute(const std::vector<double>& work, const double* g, int64_t n, double* x) {
  const double* Ls = work.data();
  const double* Gs = work.data() + 6 * n;
  for (int64_t k = 0; k < n; ++k) {
    double* y = x + 3 * k;
    y[0] = g[3 * k]; y[1] = g[3 * k + 1]; y[2] = g[3 * k + 2];
    if (k > 0) {
      const double* G = Gs + 9 * k;
      const double* yp = x + 3 * (k - 1);
      for (int i = 0; i < 3; ++i) y[i] -= G[i] * yp[0] + G[3 + i] * yp[1] + G[6 + i] * yp[2];
    }
    ForwardSubstitute(Ls + 6 * k, y);
  }
  for (int64_t k = n - 1; k >= 0; --k) {
    double* xk = x + 3 * k;
    if (k < n - 1) {
      const double* G = Gs + 9 * (k + 1);
      const double* xn = x + 3 * (k + 1);
      for (int i = 0; i < 3; ++i) xk[i] -= G[3 * i] * xn[0] + G[3 * i + 1] * xn[1] + G[3 * i + 2] * xn[2];
    }
    BackSubstitute(Ls + 6 * k, xk);
  }
}

// The last block's covariance S_{N-1}^{-1} = L^{-T} L^{-1}, from the columns of L^{-1}.
void LastCovariance(const std::vector<double>& work, int64_t n, double* cov) {
  const double* l = work.data() + 6 * (n - 1);
  double m[9];  // row-major L^{-1}
  for (int j = 0; j < 3; ++j) {
    double e[3] = {0.0, 0.0, 0.0};
    e[j] = 1.0;
    ForwardSubstitute(l, e);
    m[j] = e[0]; m[3 + j] = e[1]; m[6 + j] = e[2];
  }
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j <= i; ++j)
      cov[3 * i + j] = cov[3 * j + i] = m[i] * m[j] + m[3 + i] * m[3 + j] + m[6 + i] * m[6 + j];
}

// D's shape (..., N, 3, 3): the number of systems (its leading dimensions) and N, or an error.
ffi::Error Systems(const ffi::Buffer<ffi::F64>& D, int64_t* batch, int64_t* n) {
  auto dims = D.dimensions();
  if (dims.size() < 3 || dims[dims.size() - 1] != 3 || dims[dims.size() - 2] != 3)
    return ffi::Error::InvalidArgument("blocktri_solve: D must have shape (..., N, 3, 3)");
  *n = dims[dims.size() - 3];
  if (*n < 1) return ffi::Error::InvalidArgument("blocktri_solve: N must be at least 1");
  *batch = 1;
  for (size_t i = 0; i + 3 < dims.size(); ++i) *batch *= dims[i];
  return ffi::Error::Success();
}

ffi::Error SolveImpl(ffi::Buffer<ffi::F64> D, ffi::Buffer<ffi::F64> B, ffi::Buffer<ffi::F64> g,
                     ffi::ResultBuffer<ffi::F64> x, ffi::ResultBuffer<ffi::F64> cov) {
  int64_t batch, n;
  ffi::Error shape = Systems(D, &batch, &n);
  if (shape.failure()) return shape;
  if (g.element_count() != static_cast<size_t>(batch * n * 3) ||
      B.element_count() != static_cast<size_t>(batch * (n - 1) * 9))
    return ffi::Error::InvalidArgument("blocktri_solve: B or g does not match D's shape");
  std::vector<double> work;
  for (int64_t i = 0; i < batch; ++i) {
    Factor(D.typed_data() + i * n * 9, B.typed_data() + i * (n - 1) * 9, n, work);
    Substitute(work, g.typed_data() + i * n * 3, n, x->typed_data() + i * n * 3);
    LastCovariance(work, n, cov->typed_data() + i * 9);
  }
  return ffi::Error::Success();
}

// Several right-hand sides on one factorisation: G (..., m, N, 3) -> X (..., m, N, 3).
ffi::Error SolveManyImpl(ffi::Buffer<ffi::F64> D, ffi::Buffer<ffi::F64> B, ffi::Buffer<ffi::F64> G,
                         ffi::ResultBuffer<ffi::F64> X) {
  int64_t batch, n;
  ffi::Error shape = Systems(D, &batch, &n);
  if (shape.failure()) return shape;
  const int64_t per_system = static_cast<int64_t>(G.element_count()) / batch;
  if (B.element_count() != static_cast<size_t>(batch * (n - 1) * 9) || per_system % (n * 3) != 0 ||
      G.element_count() != static_cast<size_t>(batch * per_system))
    return ffi::Error::InvalidArgument("blocktri_solve_many: B or G does not match D's shape");
  const int64_t m = per_system / (n * 3);
  std::vector<double> work;
  for (int64_t i = 0; i < batch; ++i) {
    Factor(D.typed_data() + i * n * 9, B.typed_data() + i * (n - 1) * 9, n, work);
    for (int64_t j = 0; j < m; ++j)
      Substitute(work, G.typed_data() + (i * m + j) * n * 3, n, X->typed_data() + (i * m + j) * n * 3);
  }
  return ffi::Error::Success();
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(JaxpushBlocktriSolve, SolveImpl,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::Buffer<ffi::F64>>()
                                  .Arg<ffi::Buffer<ffi::F64>>()
                                  .Arg<ffi::Buffer<ffi::F64>>()
                                  .Ret<ffi::Buffer<ffi::F64>>()
                                  .Ret<ffi::Buffer<ffi::F64>>());

XLA_FFI_DEFINE_HANDLER_SYMBOL(JaxpushBlocktriSolveMany, SolveManyImpl,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::Buffer<ffi::F64>>()
                                  .Arg<ffi::Buffer<ffi::F64>>()
                                  .Arg<ffi::Buffer<ffi::F64>>()
                                  .Ret<ffi::Buffer<ffi::F64>>());
