"""Limit-surface motion models: the twist direction of a quasi-static push for a wrench.

A motion model is an :class:`equinox.Module` called as ``model(wrench, push)``. It sees
the push in the units of the shape, with the characteristic length ℓ =
``Params.pressure_constant`` (m):

- ``wrench`` (3,): ``(F_x, F_y, m/ℓ)`` (N), the force on the object and its moment about
  the centroid divided by ℓ, in the object frame of the pose before the push;
- ``push``: a :class:`Push`, the contact geometry (contact points, boundary normals and
  forces, lengths divided by ℓ) and ℓ itself;

and returns the direction ``d`` (3,) of the centroid's twist ``(v_x, v_y, ℓω)`` it causes
(any positive factor). In these units the ellipsoid with c = ℓ is the identity, so one
model serves every shape: a shape's size enters through ℓ (its c, fitted or the
polygon's). The motion cost (:mod:`jaxpush.costs.motion`) compares ``d`` with the
displacement in the ``"paper"`` or ``"safe"`` form, as the ellipsoid's residual for the
*equivalent wrench* ``(d_x, d_y, ℓ·d_ω)``. A model should be odd and homogeneous of degree
1 in the wrench (``d(s·w) = s·d(w)``), so that force sign and gain errors cancel as they
do for the ellipsoid; the built-in models are.

- :class:`Ellipsoid`: Lynch's ellipsoidal limit surface of constant c (m), ``d = (F_x, F_y,
  (ℓ/c)²·m/ℓ)``, the default. In :class:`jaxpush.Params` it is not stored as a model: its
  ``c`` is ``Params.pressure_constant`` and the motion cost runs the fused closed-form kernel.
- :class:`Quartic`: a convex homogeneous quartic limit surface ``H(w) = 1`` (after Zhou,
  Bowers & Mason, "A convex polynomial model for planar sliding mechanics", IJRR 2018),
  ``H(w) = Σ_k (a_kᵀw)⁴``: convex for every ``a`` (a sum of convex functions, t ↦ t⁴ of a
  linear form), so convex by construction. Its twist is along ∇H, normalised to degree 1:
  ``d = ∇H/(4√H) = Σ_k (a_kᵀw)³ a_k / √(Σ_k (a_kᵀw)⁴)``. :meth:`Quartic.from_ellipsoid`
  starts it at the ellipsoid exactly, through a spherical 4-design (the icosahedron's six
  axes u_k: ``|x|⁴ = (5/6) Σ_k (u_k·x)⁴``), ``a_k = (5/6)^{1/4} Q^{1/2} u_k`` with
  ``Q = diag(1, 1, (ℓ/c)²)``, so ``H = (wᵀQw)²`` and ``d = Qw``.
- :class:`Residual`: a base model whose direction a small MLP corrects from the contact
  geometry (a hybrid of an analytical and a learnt model, after Kloss, Schaal & Bohg,
  "Combining learned and analytical models for predicting action effects from sensory
  data", IJRR 2020); zero correction at initialisation.

Any other :class:`equinox.Module` with the same call (differentiable) is a model too;
models other than the ellipsoid run a generic path: the residual from the model's
direction, its pose Jacobians by ``jax.jacfwd``.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np


class Push(eqx.Module):
    """The contact geometry of one push, in the object frame of the pose before it, lengths
    divided by ``length`` ℓ (m):

    - ``points`` (F, 2): the contact points minus the centroid, divided by ℓ;
    - ``normals`` (F, 2): the inward unit normal of the boundary at each finger (from the
      finger centre to its closest boundary point; 0 for a finger on the boundary);
    - ``forces`` (F, 2): the force each finger exerts on the object (N), 0 out of contact;
    - ``length`` (): ℓ (m).
    """

    points: jax.Array
    normals: jax.Array
    forces: jax.Array
    length: jax.Array


class MotionModel(eqx.Module):
    """Base of the built-in motion models: ``model(wrench (3,), push: Push) -> direction (3,)``."""

    def __call__(self, wrench: jax.Array, push: Push) -> jax.Array:
        raise NotImplementedError

    def to_parameters(self) -> dict:
        """The model's parameters as JSON-ready values (the parameter file's ``motion_model``)."""
        raise NotImplementedError


class Ellipsoid(MotionModel):
    """Ellipsoidal limit surface with pressure constant ``c`` () (m): the twist (v_x, v_y, ω)
    along (F_x, F_y, m/c²), i.e. ``d = (w_x, w_y, (ℓ/c)²·w_ω)`` in the model units."""

    c: jax.Array

    def __init__(self, c):
        self.c = jnp.asarray(c, jnp.float64)

    def __call__(self, wrench, push):
        return jnp.stack([wrench[0], wrench[1], wrench[2] * (push.length / self.c) ** 2])

    def to_parameters(self) -> dict:
        return {"c": float(self.c)}

    @classmethod
    def from_parameters(cls, parameters: dict) -> "Ellipsoid":
        return cls(parameters["c"])


def _icosahedron_axes() -> np.ndarray:
    """(6, 3) unit vectors along the icosahedron's six vertex axes (with their opposites a spherical 5-design; the six axes give the 4-design the quartic needs)."""
    phi = (1.0 + np.sqrt(5.0)) / 2.0
    axes = np.array([[0, 1, phi], [0, 1, -phi], [1, phi, 0], [1, -phi, 0], [phi, 0, 1], [-phi, 0, 1]], float)
    return axes / np.linalg.norm(axes, axis=1, keepdims=True)


class Quartic(MotionModel):
    """Convex quartic limit surface ``H(w) = Σ_k (a_kᵀw)⁴ = 1``; see the module docstring.

    ``forms`` (K, 3): the linear forms a_k, dimensionless (the wrench is in the model units,
    N). Scaling every a_k by s scales d by s² (the limit surface's size is not observable
    from motion; it scales the residual like a noise model).
    """

    forms: jax.Array

    def __init__(self, forms):
        self.forms = jnp.asarray(forms, jnp.float64)
        if self.forms.ndim != 2 or self.forms.shape[1] != 3:
            raise ValueError(f"Quartic.forms must be (K, 3) linear forms; got shape {self.forms.shape}")

    @classmethod
    def from_ellipsoid(cls, ratio=1.0) -> "Quartic":
        """The quartic equal to the ellipsoid of constant c = ``ratio``·ℓ: ``H = (wᵀQw)²``,
        ``d = Qw``, ``Q = diag(1, 1, 1/ratio²)``; ``ratio`` 1 (the default) is the
        ellipsoid with the shape's own c."""
        root_q = jnp.stack([jnp.ones(()), jnp.ones(()), 1.0 / jnp.asarray(ratio, jnp.float64)])  # Q^{1/2}
        return cls((5.0 / 6.0) ** 0.25 * jnp.asarray(_icosahedron_axes()) * root_q[None])

    def surface(self, wrench):
        """H(w) = Σ_k (a_kᵀw)⁴ () (N⁴, ≥ 0) for the wrench ``w`` (3,); its level sets have the
        limit surface's shape."""
        return jnp.sum((self.forms @ wrench) ** 4)

    def __call__(self, wrench, push=None):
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


FEATURES = 7  # the MLP's inputs, see Residual.features


def _unit(v):
    """v / ‖v‖ (3,), 0 for v = 0 (finite derivatives)."""
    n2 = jnp.sum(v * v)
    ok = n2 > 0.0
    return jnp.where(ok, v / jnp.sqrt(jnp.where(ok, n2, 1.0)), 0.0)


class Residual(MotionModel):
    """``d = d₀ + ‖d₀‖·g(ŵ, geometry)``: the base model's direction d₀ (``base``; None is the
    ellipsoid with c = ℓ, the identity) corrected by an MLP ``g`` (3,) of the contact
    geometry, odd in the wrench direction ŵ (``g = (mlp(ŵ, γ) − mlp(−ŵ, γ))/2``), so the
    model stays odd and homogeneous of degree 1 in the wrench.

    The geometry γ (:meth:`features`): the force-weighted mean contact point and mean
    boundary normal (2 + 2, object frame, points divided by ℓ). ``layers``: the MLP's
    ``(weight (out, in), bias (out,))`` pairs, tanh between them, from :data:`FEATURES`
    inputs to 3 outputs (arrays only, so a :class:`jaxpush.Params` holding the model passes
    through ``jax.jit``); :meth:`create` makes one whose last layer is zero (no correction).
    The last layer's bias cancels in the odd correction (kept so every layer has one)."""

    layers: tuple
    base: eqx.Module | None = None

    @classmethod
    def create(cls, width: int = 16, depth: int = 2, base=None, key=0) -> "Residual":
        """A residual model with ``depth`` hidden tanh layers of ``width`` units, the hidden
        weights drawn as LeCun-normal from ``key`` (an int seed or a ``jax.random`` key), the
        last layer zero (so ``d = d₀``)."""
        key = jax.random.PRNGKey(key) if isinstance(key, int) else key
        sizes = [FEATURES] + [int(width)] * int(depth)
        layers = []
        for fan_in, fan_out, k in zip(sizes[:-1], sizes[1:], jax.random.split(key, max(len(sizes) - 1, 1))):
            weight = jax.random.normal(k, (fan_out, fan_in), jnp.float64) / np.sqrt(fan_in)
            layers.append((weight, jnp.zeros(fan_out, jnp.float64)))
        layers.append((jnp.zeros((3, sizes[-1]), jnp.float64), jnp.zeros(3, jnp.float64)))
        return cls(tuple(layers), base)

    def mlp(self, u) -> jax.Array:
        """The MLP (3,) at the features ``u`` (7,)."""
        for weight, bias in self.layers[:-1]:
            u = jnp.tanh(weight @ u + bias)
        weight, bias = self.layers[-1]
        return weight @ u + bias

    @staticmethod
    def features(wrench, push) -> jax.Array:
        """(7,) ``[ŵ (3), mean point (2), mean normal (2)]``: the unit wrench and the contact
        points and normals of :class:`Push` averaged with the force magnitudes as weights."""
        weights = jnp.sqrt(jnp.sum(push.forces**2, axis=-1) + 1e-300)  # (F,) N; the floor keeps ∂√ finite at 0
        total = jnp.maximum(jnp.sum(weights), 1e-12)
        point = weights @ push.points / total
        normal = weights @ push.normals / total
        return jnp.concatenate([_unit(wrench), point, normal])

    def correction(self, wrench, push) -> jax.Array:
        """g (3,), odd in the wrench direction."""
        u = self.features(wrench, push)
        return 0.5 * (self.mlp(u) - self.mlp(u.at[:3].multiply(-1.0)))

    def __call__(self, wrench, push):
        d0 = wrench if self.base is None else self.base(wrench, push)
        n2 = jnp.sum(d0 * d0)
        size = jnp.where(n2 > 0.0, jnp.sqrt(jnp.where(n2 > 0.0, n2, 1.0)), 0.0)  # ‖d₀‖, finite derivatives at 0
        return d0 + size * self.correction(wrench, push)

    def to_parameters(self) -> dict:
        return {"layers": [[np.asarray(w).tolist(), np.asarray(b).tolist()] for w, b in self.layers],
                "base": None if self.base is None else model_entry(self.base)}

    @classmethod
    def from_parameters(cls, parameters: dict) -> "Residual":
        layers, fan_in = [], FEATURES
        for weight, bias in parameters["layers"]:
            weight, bias = jnp.asarray(weight, jnp.float64), jnp.asarray(bias, jnp.float64)
            if weight.ndim != 2 or weight.shape[1] != fan_in or bias.shape != weight.shape[:1]:
                raise ValueError(f"Residual: a layer of weight {weight.shape} and bias {bias.shape} after "
                                 f"{fan_in} inputs")
            layers.append((weight, bias))
            fan_in = weight.shape[0]
        if fan_in != 3:
            raise ValueError(f"Residual: the last layer has {fan_in} outputs, not 3")
        base = parameters.get("base")
        return cls(tuple(layers), None if base is None else model_from_entry(base))


MOTION_MODELS = {"Ellipsoid": Ellipsoid, "Quartic": Quartic, "Residual": Residual}  # what a parameter file can hold


def model_entry(model) -> dict:
    """``{"type": name, "parameters": {...}}`` of a built-in model (``ValueError`` for another)."""
    name = type(model).__name__
    if MOTION_MODELS.get(name) is not type(model):
        raise ValueError(f"cannot save a motion model of type {name}: a parameter file holds one of "
                         f"{sorted(MOTION_MODELS)}")
    return {"type": name, "parameters": model.to_parameters()}


def model_from_entry(entry: dict):
    """The model of a :func:`model_entry` (``ValueError``/``KeyError``/``TypeError`` when malformed)."""
    if not isinstance(entry, dict) or entry.get("type") not in MOTION_MODELS:
        raise ValueError(f"a motion model must be {{\"type\": one of {sorted(MOTION_MODELS)}, "
                         f"\"parameters\": {{...}}}}; got {str(entry)[:80]}")
    return MOTION_MODELS[entry["type"]].from_parameters(entry.get("parameters", {}))
