"""Limit-surface motion models: the twist direction of a quasi-static push for a wrench.

A motion model is an :class:`equinox.Module` whose call maps the wrench on the object
``w = (F_x, F_y, m)`` (3,) (N, N, N·m; object frame, moment about the centroid) to the
direction ``d`` (3,) of the centroid's twist ``(v_x, v_y, ω)`` it causes: the normal of
the limit surface at ``w``. Its numeric fields are pytree leaves, so ``jax.grad`` of a cost
or of a solution reaches them. The motion cost (:mod:`jaxpush.costs.motion`) uses ``d``
only up to a positive factor, with the characteristic length ℓ =
``Params.pressure_constant`` (m) that makes rotation commensurable with translation:

- ``"paper"`` form: ``[v_x·ℓ²d_ω − ℓ²d_x·ω, v_y·ℓ²d_ω − ℓ²d_y·ω, 0]`` (N·m² when d is in
  N, N, N/m);
- ``"safe"`` form: ``V' − (ĝ·V')ĝ`` with ``V' = (v_x, v_y, ℓω)`` and
  ``ĝ = (ℓd_x, ℓd_y, ℓ²d_ω)/‖·‖`` (m).

Both are the ellipsoid's residuals for the *equivalent wrench* ``(d_x, d_y, ℓ²d_ω)``, the
wrench whose ellipsoidal twist direction (with c = ℓ) is ``d``. A model should be odd and
homogeneous of degree 1 (``d(s·w) = s·d(w)``), so that force sign and gain errors cancel
in both forms, as they do for the ellipsoid; the built-in models are.

- :class:`Ellipsoid`: Lynch's ellipsoidal limit surface, ``d = (F_x, F_y, m/c²)``, the
  default. In :class:`jaxpush.Params` it is not stored as a model: its ``c`` is
  ``Params.pressure_constant`` and the motion cost runs the fused closed-form kernel.
- :class:`Quartic`: a convex homogeneous quartic limit surface ``H(w) = 1`` (after Zhou,
  Bowers & Mason, "A convex polynomial model for planar sliding mechanics", IJRR 2018),
  ``H(w) = Σ_k (a_kᵀw)⁴``: convex for every ``a`` (a sum of convex functions, t ↦ t⁴ of a
  linear form), so convex by construction. Its twist is along ∇H, normalised to degree 1:
  ``d = ∇H/(4√H) = Σ_k (a_kᵀw)³ a_k / √(Σ_k (a_kᵀw)⁴)``. :meth:`Quartic.from_ellipsoid`
  starts it at the ellipsoid exactly, through a spherical 4-design (the icosahedron's six
  axes u_k: ``|x|⁴ = (5/6) Σ_k (u_k·x)⁴``), ``a_k = (5/6)^{1/4} Q^{1/2} u_k`` with
  ``Q = diag(1, 1, 1/c²)``, so ``H = (wᵀQw)²`` and ``d = Qw``.

Any other :class:`equinox.Module` with the same call (``(3,) -> (3,)``, differentiable)
is a model too; models other than the ellipsoid run a generic path: the residual from
the model's direction, its pose Jacobians by ``jax.jacfwd``.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np


class MotionModel(eqx.Module):
    """Base of the built-in motion models: ``model(wrench (3,)) -> twist direction (3,)``."""

    def __call__(self, wrench: jax.Array) -> jax.Array:
        raise NotImplementedError

    def to_parameters(self) -> dict:
        """The model's parameters as JSON-ready lists (the parameter file's ``motion_model``)."""
        raise NotImplementedError


class Ellipsoid(MotionModel):
    """Ellipsoidal limit surface with pressure constant ``c`` () (m): ``d = (F_x, F_y, m/c²)``."""

    c: jax.Array

    def __init__(self, c):
        self.c = jnp.asarray(c, jnp.float64)

    def __call__(self, wrench):
        return jnp.stack([wrench[0], wrench[1], wrench[2] / self.c**2])

    def to_parameters(self) -> dict:
        return {"c": float(self.c)}

    @classmethod
    def from_parameters(cls, parameters: dict) -> "Ellipsoid":
        return cls(parameters["c"])


def _icosahedron_axes() -> np.ndarray:
    """(6, 3) unit vectors along the icosahedron's six vertex axes, a spherical 5-design."""
    phi = (1.0 + np.sqrt(5.0)) / 2.0
    axes = np.array([[0, 1, phi], [0, 1, -phi], [1, phi, 0], [1, -phi, 0], [phi, 0, 1], [-phi, 0, 1]], float)
    return axes / np.linalg.norm(axes, axis=1, keepdims=True)


class Quartic(MotionModel):
    """Convex quartic limit surface ``H(w) = Σ_k (a_kᵀw)⁴ = 1``; see the module docstring.

    ``forms`` (K, 3): the linear forms a_k, each a_kᵀw a force (N): a_k is dimensionless
    in (F_x, F_y) and in 1/m in m, as Q^{1/2} of :meth:`from_ellipsoid`. ``d`` is then in
    (N, N, N/m), as the ellipsoid's. Scaling every a_k by s scales d by s² (the limit
    surface's size is not observable from motion; it scales the residual like a noise model).
    """

    forms: jax.Array

    def __init__(self, forms):
        self.forms = jnp.asarray(forms, jnp.float64)
        if self.forms.ndim != 2 or self.forms.shape[1] != 3:
            raise ValueError(f"Quartic.forms must be (K, 3) linear forms; got shape {self.forms.shape}")

    @classmethod
    def from_ellipsoid(cls, c) -> "Quartic":
        """The quartic equal to :class:`Ellipsoid` ``(c)`` (c in m): ``H = (wᵀQw)²``, ``d = Qw``."""
        root_q = jnp.stack([jnp.ones(()), jnp.ones(()), 1.0 / jnp.asarray(c, jnp.float64)])  # Q^{1/2}
        return cls((5.0 / 6.0) ** 0.25 * jnp.asarray(_icosahedron_axes()) * root_q[None])

    def surface(self, wrench):
        """H(w) = Σ_k (a_kᵀw)⁴ () (N⁴, ≥ 0) for the wrench ``w`` (3,); its level sets have the
        limit surface's shape."""
        return jnp.sum((self.forms @ wrench) ** 4)

    def __call__(self, wrench):
        s = self.forms @ wrench  # (K,)
        h = jnp.sum(s**4)
        ok = h > 0.0  # w = 0 (no contact): d = 0, finite derivatives
        root = jnp.sqrt(jnp.where(ok, h, 1.0))
        return jnp.where(ok, (s**3 @ self.forms) / root, 0.0)

    def to_parameters(self) -> dict:
        return {"forms": [[float(v) for v in row] for row in np.asarray(self.forms)]}

    @classmethod
    def from_parameters(cls, parameters: dict) -> "Quartic":
        return cls(parameters["forms"])


MOTION_MODELS = {"Ellipsoid": Ellipsoid, "Quartic": Quartic}  # the models a parameter file can hold
