"""Noise models: what a cost's residual is divided by, as one object.

A :class:`NoiseModel` pairs a square-root information matrix ``R`` (``RᵀR = Σ⁻¹``, so
``R r`` is the whitened residual, unit covariance) with a robust loss: a Huber threshold on
the whitened residual norm ``s = ‖R r‖``, in units of σ (``inf``: the plain quadratic
``½s²``). Each cost of the pushing graph has one, held by :class:`jaxpush.Params`.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from jaxpush._tracing import is_concrete

NOISE_FIELDS = ("vision", "contact", "motion", "stationary", "initial")  # the noise models of Params, one per cost
RESIDUAL_DIM = 3  # rows of every cost's residual, and so of each noise model's square-root information


def sqrt_information(covariance) -> jax.Array:
    """Lower-triangular square-root information ``R = L⁻¹`` (``RᵀR = Σ⁻¹``, ``Σ = LLᵀ``) of a covariance (n, n)."""
    cov = jnp.asarray(covariance, dtype=jnp.float64)
    chol = jnp.linalg.cholesky(cov)  # Σ = L Lᵀ  =>  Σ⁻¹ = L⁻ᵀ L⁻¹, so R = L⁻¹
    return jax.scipy.linalg.solve_triangular(chol, jnp.eye(cov.shape[0]), lower=True)


def covariance_from_sigmas(sigmas, correlations=None) -> np.ndarray:
    """Covariance (n, n) from standard deviations (n,) and correlations ``{(i, j): rho}``."""
    s = np.asarray(sigmas, dtype=np.float64)
    corr = np.eye(len(s))
    for (i, j), rho in (correlations or {}).items():
        corr[i, j] = corr[j, i] = rho
    return corr * np.outer(s, s)


def huber_loss(squared_norm, threshold):
    """Huber loss ρ(s) of a whitened residual with ``s² = squared_norm``: ``s²/2`` for ``s ≤ k``,
    ``k·s − k²/2`` beyond, for threshold ``k`` (σ units; broadcasts).

    Written on ``s²`` so that it and its gradient are finite at ``s = 0``; ``k = inf`` is
    the plain quadratic ``s²/2``.
    """
    inside = squared_norm <= threshold**2
    s = jnp.sqrt(jnp.where(inside, 1.0, squared_norm))
    k = jnp.where(inside, 1.0, threshold)
    return jnp.where(inside, 0.5 * squared_norm, k * s - 0.5 * k**2)


def huber_sqrt_weight(squared_norm, threshold):
    """Square root of the IRLS weight ``ρ'(s)/s = min(1, k/s)``; scales residual and Jacobian rows."""
    inside = squared_norm <= threshold**2
    s = jnp.sqrt(jnp.where(inside, 1.0, squared_norm))
    return jnp.where(inside, 1.0, jnp.sqrt(jnp.where(inside, 1.0, threshold) / s))


class NoiseModel(eqx.Module):
    """Gaussian noise of a residual of dimension d, with an optional Huber loss.

    Fields (both differentiable leaves):

    - ``sqrt_info`` (d, d): square-root information ``R``; whitens a residual as ``R r``.
    - ``huber`` (): Huber threshold on ``‖R r‖`` in σ units; ``inf`` is quadratic.

    and ``name`` (static), the cost it belongs to, used in error messages.

    Construction checks concrete values (inside ``jit``, ``vmap`` or ``grad`` the checks
    are skipped): ``sqrt_info`` square, finite and non-singular (``RᵀR`` positive
    definite), ``huber`` a scalar > 0 (``inf`` allowed). Anything else raises
    ``ValueError`` naming the cost and the field. Use :meth:`from_sigmas` or
    :meth:`from_covariance` to build one from standard deviations or a covariance.
    """

    sqrt_info: jax.Array
    huber: jax.Array
    name: str = eqx.field(static=True)

    def __init__(self, sqrt_info, huber=jnp.inf, *, name: str = "noise model"):
        self.sqrt_info = jnp.asarray(sqrt_info, dtype=jnp.float64)
        self.huber = jnp.asarray(huber, dtype=jnp.float64)
        self.name = str(name)
        self._validate()

    def _validate(self):
        R, k, where = self.sqrt_info, self.huber, f"NoiseModel {self.name!r}"
        if R.ndim != 2 or R.shape[0] != R.shape[1] or R.shape[0] == 0:
            raise ValueError(f"{where}: sqrt_info must be a square (d, d) matrix; got shape {R.shape}")
        if k.shape != ():
            raise ValueError(f"{where}: huber must be a scalar (shape ()); got shape {k.shape}")
        if is_concrete(R):
            a = np.asarray(R)
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{where}: sqrt_info has non-finite entries")
            s = np.linalg.svd(a, compute_uv=False)
            if not s.min() > 1e-15 * s.max():
                raise ValueError(f"{where}: sqrt_info is singular (its information RᵀR is not positive "
                                 f"definite; singular values {s.tolist()}); to switch a cost off, use "
                                 f"Params.without({self.name!r})")
        if is_concrete(k) and not float(k) > 0.0:
            raise ValueError(f"{where}: huber must be > 0 (inf for a quadratic cost); got {float(k)}")

    @classmethod
    def from_sigmas(cls, sigmas, correlations=None, *, huber=jnp.inf, name: str = "noise model") -> "NoiseModel":
        """From standard deviations ``sigmas`` (d,) and optional correlations ``{(i, j): rho}``.

        Independent components give ``R = diag(1/σ)``; correlated ones the lower-triangular
        ``L⁻¹`` of the covariance's Cholesky factor (as :meth:`from_covariance`).
        """
        sigmas = np.asarray(sigmas, dtype=np.float64)
        if sigmas.ndim != 1 or sigmas.size == 0 or not np.all(sigmas > 0) or not np.all(np.isfinite(sigmas)):
            raise ValueError(f"NoiseModel {name!r}: sigmas must be a vector of finite values > 0; got {sigmas}")
        if not correlations:
            return cls(jnp.diag(1.0 / jnp.asarray(sigmas)), huber, name=name)
        return cls.from_covariance(covariance_from_sigmas(sigmas, correlations), huber=huber, name=name)

    @classmethod
    def from_covariance(cls, covariance, *, huber=jnp.inf, name: str = "noise model") -> "NoiseModel":
        """From a covariance (d, d) (symmetric positive definite), ``R = L⁻¹`` with ``Σ = LLᵀ``."""
        cov = np.asarray(covariance, dtype=np.float64)
        if cov.ndim != 2 or cov.shape[0] != cov.shape[1]:
            raise ValueError(f"NoiseModel {name!r}: covariance must be square (d, d); got shape {cov.shape}")
        if not np.all(np.isfinite(cov)) or np.abs(cov - cov.T).max() > 1e-12 * np.abs(cov).max():
            raise ValueError(f"NoiseModel {name!r}: covariance must be finite and symmetric")
        if not np.all(np.linalg.eigvalsh(cov) > 0):
            raise ValueError(f"NoiseModel {name!r}: covariance must be positive definite")
        return cls(sqrt_information(0.5 * (cov + cov.T)), huber, name=name)

    @property
    def dim(self) -> int:
        """d, the residual's dimension."""
        return self.sqrt_info.shape[-1]

    @property
    def information(self) -> jax.Array:
        """``RᵀR`` (d, d), the inverse covariance."""
        return self.sqrt_info.T @ self.sqrt_info

    @property
    def covariance(self) -> jax.Array:
        """``(RᵀR)⁻¹`` (d, d), in the residual's units squared (symmetrised)."""
        cov = jnp.linalg.inv(self.information)
        return 0.5 * (cov + cov.T)

    @property
    def sigmas(self) -> jax.Array:
        """Standard deviations (d,): the square roots of the covariance's diagonal."""
        return jnp.sqrt(jnp.diagonal(self.covariance))

    def whiten(self, residual) -> jax.Array:
        """``R r`` for residuals (..., d)."""
        return jnp.einsum("ij,...j->...i", self.sqrt_info, residual)

    def loss(self, residual) -> jax.Array:
        """Robust cost (...) of residuals (..., d): ``ρ(‖R r‖)`` (½‖R r‖² when quadratic)."""
        return huber_loss(jnp.sum(self.whiten(residual) ** 2, axis=-1), self.huber)

    def scaled(self, factor) -> "NoiseModel":
        """The same model with ``R`` times ``factor`` (> 0): every σ divided by ``factor``."""
        return NoiseModel(self.sqrt_info * factor, self.huber, name=self.name)

    def with_huber(self, huber) -> "NoiseModel":
        """The same ``R`` with Huber threshold ``huber`` (σ units; ``inf``: quadratic)."""
        return NoiseModel(self.sqrt_info, huber, name=self.name)
