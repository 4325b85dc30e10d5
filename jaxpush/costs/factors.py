"""The pushing factor graph as data: each kind of factor of the paper's eq. 1, declared once.

Eq. 1 estimates the poses X = (x_0 … x_{T−1}) as the minimiser of

    Σ_t ρ_M(‖M(x_{t−1}, x_t)‖) + Σ_i ρ_C(‖C(x_t, z_{t,i})‖) + ρ_V(‖V(x_t, w_t)‖) + ρ_S(‖S(x_{t−1}, x_t)‖)

over the factors present at each tick, each residual whitened by its cost's
:class:`jaxpush.NoiseModel` (``‖·‖`` of ``R r``) and ρ its robust loss (``½s²``, or Huber).
Departures: the paper's ``‖e‖²_Σ`` has no ½ (the minimiser is the same), and a Gaussian
prior on the first pose (the ``initial`` noise model, or in the window smoother the prior
left by marginalisation) makes the problem well posed from the first tick.

:data:`FACTORS` lists the kinds. Each :class:`FactorKind` gives its ``name`` (also its
noise model's, ``params.noise_model(name)``: a :class:`jaxpush.Params` field for the
built-in kinds), the slots it ``connects``
(``"pose"``: x_t alone; ``"link"``: x_{t−1} and x_t, with tick t's data), its ``role``
(``"measurement"``, or ``"process"``: the EKF's prediction instead of an update), whether
it has one factor per finger, and three functions of ``(poses, tick, shape, params)`` with
``poses`` the tuple ``(x_t,)`` or ``(x_{t−1}, x_t)`` (each (3,)) and ``tick`` one tick of
:class:`jaxpush.Measurements` with contact flags filled in:

- ``residual``: the reference residuals (G, 3) (G = 1, or F fingers), from the paper's
  equations in ``jaxpush/costs/``;
- ``linearize``: the fused kernel the solvers run: ``(residuals (G, 3), jacobians)``,
  one (G, 3, 3) Jacobian per pose, the same values as ``residual``;
- ``active``: ``active(residuals, poses, tick, shape, params) -> (G,) bool``, the
  factors present (a tag arrived, a finger touches and passes the gate, ...).

The estimators iterate :func:`kinds`, this list followed by the user factors of the
:class:`jaxpush.Params` at hand: the smoothers' graph (:mod:`jaxpush.solvers.pushing_graph`),
the EKF's update, and :func:`total_cost`, the reference form of eq. 1. Three consumers
iterate the built-in kinds alone: the EKF's prediction (the ``"process"`` kind of this list;
it refuses user kinds of that role), the GTSAM twin (:mod:`jaxpush.peers.gtsam_graph`, which
refuses parameters with user factors: it has NumPy twins of the built-in kinds only) and the
residual statistics of calibration (:mod:`jaxpush.calibration.residuals`; a user factor's
noise model is not fitted).

A user adds a factor without editing jaxpush: build a :class:`FactorKind`, by hand or with
:meth:`FactorKind.from_residual` (Jacobians by ``jax.jacfwd``, present at every tick by
default), and attach it with its noise model, ``params.with_factor(kind, noise_model)``
(:meth:`jaxpush.Params.with_factor`). The factor must touch one pose or two neighbouring
poses (``connects``), so that the normal equations stay block tridiagonal.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from jaxpush.costs.contact import _contact_linearized, contact_residual
from jaxpush.costs.motion import _model_linearized, _motion_linearized, model_residual, motion_residual
from jaxpush.costs.prior import _stationary_linearized, pose_prior_residual, stationary_residual
from jaxpush.costs.vision import _vision_linearized, vision_residual


CONNECTS = ("pose", "link")  # the slots a factor kind connects: x_t alone, or x_{t−1} and x_t
ROLES = ("measurement", "process")


class FactorKind(NamedTuple):
    """One kind of factor of the pushing graph; see the module docstring.

    A NamedTuple of hashable entries (its functions hash by identity), so a tuple of kinds
    can be a static field of :class:`jaxpush.Params`.
    """

    name: str
    connects: str  # "pose" or "link"
    role: str  # "measurement" or "process"
    per_finger: bool
    residual: Callable
    linearize: Callable
    active: Callable

    @classmethod
    def from_residual(cls, name: str, connects: str, residual: Callable, active: Callable | None = None, *,
                      role: str = "measurement", per_finger: bool = False) -> "FactorKind":
        """A kind from its ``residual(poses, tick, shape, params) -> (G, 3)`` alone.

        ``poses`` is ``(x_t,)`` for ``connects="pose"`` or ``(x_{t−1}, x_t)`` for ``"link"``
        (each (3,): m, m, rad), ``tick`` one tick of :class:`jaxpush.Measurements`, ``shape``
        the :class:`jaxpush.Shape` and ``params`` the :class:`jaxpush.Params`; G = 1 factor
        per tick, or one per finger (``per_finger``). ``linearize`` is ``jax.jacfwd`` of
        ``residual`` w.r.t. each pose ((G, 3, 3) each); ``active`` defaults to every factor
        present at every tick (``active(residuals, poses, tick, shape, params) -> (G,) bool``).
        ``residual`` must be a JAX function, differentiable in the poses.
        """
        kind = cls(name, connects, role, per_finger, residual, _Jacobians(residual),
                   _always if active is None else active)
        check_kind(kind, "FactorKind.from_residual")
        return kind


@dataclasses.dataclass(frozen=True)
class _Jacobians:
    """``linearize`` of a residual function: ``(residuals (G, 3), (G, 3, 3) per pose)`` by
    ``jax.jacfwd``; equal (and hashing equal) for the same ``residual``, so that a kind rebuilt
    from the same function leaves ``jit``'s cache valid."""

    residual: Callable

    def __call__(self, poses, tick, shape, params):
        def rows(p):
            r = self.residual(p, tick, shape, params)
            return r, r
        jacobians, r = jax.jacfwd(rows, has_aux=True)(tuple(poses))
        return r, jacobians


def check_kind(kind, where: str) -> None:
    """``ValueError`` naming ``where`` unless ``kind`` is a :class:`FactorKind` with a string
    name, ``connects`` in :data:`CONNECTS`, ``role`` in :data:`ROLES` and callable functions."""
    if not isinstance(kind, FactorKind):
        raise ValueError(f"{where}: a factor kind must be a jaxpush.costs.FactorKind (FactorKind.from_residual "
                         f"builds one); got {type(kind).__name__}")
    if not isinstance(kind.name, str) or not kind.name:
        raise ValueError(f"{where}: a factor kind's name must be a non-empty string; got {kind.name!r}")
    if kind.connects not in CONNECTS:
        raise ValueError(f"{where}: factor {kind.name!r}: connects must be one of {CONNECTS}; got {kind.connects!r}")
    if kind.role not in ROLES:
        raise ValueError(f"{where}: factor {kind.name!r}: role must be one of {ROLES}; got {kind.role!r}")
    for field in ("residual", "linearize", "active"):
        if not callable(getattr(kind, field)):
            raise ValueError(f"{where}: factor {kind.name!r}: {field} must be callable; "
                             f"got {type(getattr(kind, field)).__name__}")


# --------------------------------------------------------------------------- vision
def _vision_rows(poses, tick, shape, params):
    return vision_residual(poses[0], tick.vision_pose)[None]


def _vision_linear(poses, tick, shape, params):
    r, J = _vision_linearized(poses[0], tick.vision_pose)
    return r[None], (J[None],)


def _vision_active(residuals, poses, tick, shape, params):
    return tick.vision_valid[None]


# --------------------------------------------------------------------------- contact
_PER_FINGER = (None, 0, 0, None)  # vmap over the fingers of one tick


def _per_finger(function, poses, tick, shape, params):
    """``function`` (the contact residual or its kernel) over the fingers of one tick, in ``params.contact_form``."""
    def one(pose, finger_pos, finger_force, mu):
        return function(pose, finger_pos, finger_force, shape, params.finger_radius, params.contact_form, mu)
    return jax.vmap(one, _PER_FINGER)(poses[0], tick.finger_pos, tick.finger_force, params.friction_coefficient)


def _contact_rows(poses, tick, shape, params):
    return _per_finger(contact_residual, poses, tick, shape, params)


def _contact_linear(poses, tick, shape, params):
    r, J = _per_finger(_contact_linearized, poses, tick, shape, params)
    return r, (J,)


def _contact_active(residuals, poses, tick, shape, params):
    """Fingers in contact whose centre is within ``params.contact_gate`` of the boundary,
    ``|sd − r| ≤ gate`` (the residual's third row; no gradient through the gate)."""
    return tick.contact & (jnp.abs(jax.lax.stop_gradient(residuals[:, 2])) <= params.contact_gate)


# --------------------------------------------------------------------------- stationary prior
def _stationary_rows(poses, tick, shape, params):
    return stationary_residual(*poses)[None]


def _stationary_linear(poses, tick, shape, params):
    r, J_prev, J_cur = _stationary_linearized(*poses)
    return r[None], (J_prev[None], J_cur[None])


def _always(residuals, poses, tick, shape, params):
    return jnp.ones((residuals.shape[0],), bool)


# --------------------------------------------------------------------------- motion
def motion_contact(pose, tick, shape, params):
    """(F,) bool: the fingers the motion cost counts at ``pose`` (3,): in contact and within
    ``params.contact_gate`` of the circle that circumscribes the polygon about its centroid,
    the cheap version of the contact gate (no gradient)."""
    pose, finger_pos = jax.lax.stop_gradient(pose), jax.lax.stop_gradient(tick.finger_pos)
    vertices = jax.lax.stop_gradient(shape.vertices)
    centroid = jax.lax.stop_gradient(shape.centroid)
    radius = jnp.sqrt(jnp.max(jnp.sum((vertices - centroid) ** 2, axis=-1)))
    cos, sin = jnp.cos(pose[2]), jnp.sin(pose[2])
    centre = pose[:2] + jnp.stack([cos * centroid[0] - sin * centroid[1], sin * centroid[0] + cos * centroid[1]])
    distance = jnp.sqrt(jnp.sum((finger_pos - centre) ** 2, axis=-1))
    return tick.contact & (distance <= radius + params.finger_radius + params.contact_gate)


def _motion_rows(poses, tick, shape, params):
    """The motion residual (1, 3): the ellipsoid's reference function when ``params.motion_model``
    is None (the default), else the model's (:func:`jaxpush.costs.motion.model_residual`)."""
    previous, current = poses
    contact = motion_contact(current, tick, shape, params)
    if params.motion_model is not None:
        return model_residual(previous, current, tick.finger_pos, tick.finger_force, contact, shape,
                              params.motion_model, params.pressure_constant, params.finger_radius,
                              params.motion_form, params.contact_form)[None]
    return motion_residual(previous, current, tick.finger_pos, tick.finger_force, contact, shape,
                           params.pressure_constant, params.finger_radius, params.motion_form,
                           params.contact_form)[None]


def _motion_linear(poses, tick, shape, params):
    """Residual (1, 3) and pose Jacobians: the ellipsoid's fused closed-form kernel by default,
    a model's generic path (Jacobians by ``jax.jacfwd``) when ``params.motion_model`` is set."""
    previous, current = poses
    contact = motion_contact(current, tick, shape, params)
    if params.motion_model is not None:
        r, J_prev, J_cur = _model_linearized(previous, current, tick.finger_pos, tick.finger_force, contact, shape,
                                             params.motion_model, params.pressure_constant, params.finger_radius,
                                             params.motion_form, params.contact_form)
    else:
        r, J_prev, J_cur = _motion_linearized(previous, current, tick.finger_pos, tick.finger_force, contact,
                                              shape.centroid, params.pressure_constant, params.finger_radius,
                                              params.motion_form, params.contact_form, shape.vertices)
    return r[None], (J_prev[None], J_cur[None])


def _motion_active(residuals, poses, tick, shape, params):
    return jnp.any(motion_contact(poses[1], tick, shape, params))[None]


# --------------------------------------------------------------------------- the list
FACTORS: tuple[FactorKind, ...] = (
    FactorKind("vision", "pose", "measurement", False, _vision_rows, _vision_linear, _vision_active),
    FactorKind("contact", "pose", "measurement", True, _contact_rows, _contact_linear, _contact_active),
    FactorKind("stationary", "link", "process", False, _stationary_rows, _stationary_linear, _always),
    FactorKind("motion", "link", "measurement", False, _motion_rows, _motion_linear, _motion_active),
)


def kinds(connects: str | None = None, role: str | None = None, params=None) -> tuple[FactorKind, ...]:
    """The factor kinds that connect ``connects`` (``"pose"`` or ``"link"``) and have ``role``
    (``"measurement"`` or ``"process"``); None matches any. :data:`FACTORS` in order, then,
    with ``params`` (a :class:`jaxpush.Params`), its user factors (``params.user_factors``)
    in the order they were added. The tuple is static: known at trace time."""
    every = FACTORS if params is None else (*FACTORS, *params.user_factors)
    return tuple(k for k in every if connects in (None, k.connects) and role in (None, k.role))


def names(params=None) -> tuple[str, ...]:
    """The names of the factor kinds, as :func:`kinds` (each names its noise model,
    ``params.noise_model(name)``)."""
    return tuple(k.name for k in kinds(params=params))


# --------------------------------------------------------------------------- eq. 1, reference form
def evaluate(poses, meas, shape, params, names=None) -> dict:
    """Every factor kind's (:func:`kinds` of ``params``: the built-in ones and ``params``' user
    factors), or the kinds ``names``', reference residuals over a log, at ``poses`` (T, 3).

    ``meas``: T ticks with contact flags filled in (``meas.with_contact(threshold)``).
    Returns ``{name: (residuals, active)}``: for a pose kind residuals (T, G, 3) and active
    (T, G) bool at every tick; for a link kind (T − 1, G, 3) and (T − 1, G), entry t − 1
    between poses t − 1 and t (with tick t's data).
    """
    out = {}
    for kind in kinds(params=params):
        if names is not None and kind.name not in names:
            continue
        if kind.connects == "pose":
            def one(x, tick, kind=kind):
                r = kind.residual((x,), tick, shape, params)
                return r, kind.active(r, (x,), tick, shape, params)
            out[kind.name] = jax.vmap(one)(poses, meas)
        else:
            def one(a, b, tick, kind=kind):
                r = kind.residual((a, b), tick, shape, params)
                return r, kind.active(r, (a, b), tick, shape, params)
            out[kind.name] = jax.vmap(one)(poses[:-1], poses[1:], meas[1:])
    return out


def total_cost(poses, meas, shape, params, prior_mean) -> jax.Array:
    """Eq. 1 (reference form): the robust cost () of the trajectory ``poses`` (T, 3) on ``meas``
    (T ticks, contact flags filled in, masked tag poses finite), over every kind of
    :func:`evaluate` (``params``' user factors included), plus the Gaussian prior
    ``params.initial`` centred at ``prior_mean`` (3,) on the first pose."""
    cost = params.initial.loss(pose_prior_residual(poses[0], prior_mean))
    for name, (residuals, active) in evaluate(poses, meas, shape, params).items():
        cost = cost + jnp.sum(jnp.where(active, params.noise_model(name).loss(residuals), 0.0))
    return cost
