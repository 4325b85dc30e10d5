"""Estimator parameters: one noise model per cost and the pushing model's constants.

Every numeric field is a differentiable leaf, so ``jax.grad`` can calibrate any of them.
Reference values and their sources: ``docs/design.md``, section "Reference values".
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from jaxpush._tracing import is_concrete
from jaxpush.costs.contact import CONTACT_FORMS
from jaxpush.costs.factors import FactorKind, check_kind
from jaxpush.costs.motion import MOTION_FORMS
from jaxpush.costs.motion_models import Ellipsoid
from jaxpush import params_file
from jaxpush.noise import NOISE_FIELDS, RESIDUAL_DIM, NoiseModel

MM = 1e-3
DEG = np.pi / 180.0

# the costs, each with one NoiseModel in Params; all residuals have 3 rows

PAPER_STATIONARY_SIGMAS = (0.114 * MM, 0.128 * MM, 1.29 * DEG)  # per tick, the authors' values
PUSHING_STATIONARY_SIGMAS = (1.0 * MM, 1.12 * MM, 0.5 * DEG)  # per tick, jaxpush's default
VISION_SIGMAS = (4.80 * MM, 2.69 * MM, 2.95 * DEG)  # the authors' AprilTag noise
VISION_CORRELATIONS = {(0, 2): 0.30, (1, 2): 0.21}
# The largest force a fingertip sensor reports, per sample: the ±50 N (Fx, Fy) range of the
# largest calibration of the ATI Nano17, the class of sensor used in pushing experiments
# (the MIT pushes peak at 3-15 N). Beyond it a sample is a sensor fault, not a push.
MAX_FORCE = 50.0
# Pusher-object friction coefficient of the friction contact form: the paper's value for its
# setup (atan 0.25 ≈ 14°; the MIT pushes' forces tilt 9-17° from the normal, docs/findings.md §4)
FRICTION_COEFFICIENT = 0.25


def _scalar(name, value) -> jax.Array:
    a = jnp.asarray(value, dtype=jnp.float64)
    if a.shape != ():
        raise ValueError(f"Params.{name} must be a scalar (shape ()); got shape {a.shape}")
    return a


def _motion_model(model, pressure_constant):
    """``(pressure_constant, motion_model)`` as stored: an :class:`Ellipsoid` becomes its ``c``
    and None; another model must be a callable :class:`equinox.Module`."""
    if model is None:
        return pressure_constant, None
    if isinstance(model, Ellipsoid):
        return model.c, None
    if not (isinstance(model, eqx.Module) and callable(model)):
        raise ValueError(f"Params.motion_model must be None or an equinox.Module called as model(wrench (3,), push) "
                         f"returning a twist direction (3,) (jaxpush/costs/motion_models.py); got {type(model).__name__}")
    return pressure_constant, model


def _user_factors(kinds, models) -> tuple[tuple, dict]:
    """``(user_factors, user_noise_models)`` as stored: a tuple of checked kinds with distinct
    names, none a built-in cost's, and ``{name: model}`` in the kinds' order; ``ValueError``
    naming the factor otherwise (the models' types are checked with the built-in ones')."""
    kinds, models = tuple(kinds), dict(models or {})
    seen = []
    for kind in kinds:
        check_kind(kind, "Params.user_factors")
        if kind.name in NOISE_FIELDS:
            raise ValueError(f"Params: the user factor {kind.name!r} has the name of a built-in cost; the names "
                             f"{NOISE_FIELDS} are taken: give the factor another name")
        if kind.name in seen:
            raise ValueError(f"Params: a user factor named {kind.name!r} is already there; names must be distinct")
        seen.append(kind.name)
    if set(models) != set(seen):
        raise ValueError(f"Params.user_noise_models must have one noise model per user factor, keyed by its name: "
                         f"factors {seen}, noise models {sorted(models)}")
    return kinds, {name: models[name] for name in seen}


class Params(eqx.Module):
    """All parameters of the four costs and the estimators.

    Noise models (:class:`jaxpush.NoiseModel`, 3 × 3 square-root information and a Huber
    threshold each):

    - ``vision``: the tag pose residual (m, m, rad); Huber by default (tags jump).
    - ``contact``: the contact residual (B − A in m, 2 rows; signed distance minus finger
      radius in m, 1 row); with the friction form, the cone row (m), a zero row and the
      signed-distance row (``jaxpush/costs/contact.py``).
    - ``motion``: the motion residual; the paper form has two rows (N·m², third row
      identically zero), the safe form three (m).
    - ``stationary``: the per-tick stationary prior (m, m, rad); also the EKF's process noise.
    - ``initial``: the prior on the first pose (m, m, rad).

    Constants (scalars ``()``):

    - ``pressure_constant``: limit-surface constant ``c = m_max / f_max`` (m), in (0, 1].
    - ``finger_radius`` (m), in [0, 0.1]; ``contact_threshold`` (N), ≥ 0: contact when ``‖f‖ ≥ τ``.
    - ``contact_gate`` (m), > 0: a finger's contact counts only while the finger is near the
      object at the pose being evaluated, so force on a finger far from the object (a false
      contact, a bumped sensor) is ignored instead of dragging the estimate: in the contact
      cost while ``|sd(p) − r| ≤ gate``, in the motion cost while the finger is within
      ``gate`` of the circle that circumscribes the polygon (``inf``: no gate; the gate
      itself has no gradient).
    - ``max_force`` (N), > ``contact_threshold``: the plausibility bound on one force sample.
      A finger whose force is larger (or not finite) at a tick is a sensor fault: the
      estimators mask that finger at that tick (no contact, no motion input) and count it.
    - ``motion_form`` (static): ``"paper"`` or ``"safe"`` (``jaxpush/costs/motion.py``).
    - ``motion_model``: the limit surface, an :class:`equinox.Module` called as
      ``model(wrench (3,), push)`` returning the twist direction (3,), in the units of the
      shape with ℓ = ``pressure_constant`` (``jaxpush/costs/motion_models.py``), its leaves
      differentiable. None (the default) is :class:`Ellipsoid` ``(pressure_constant)``, run
      by the fused closed-form kernel; an ``Ellipsoid`` given here is stored that way (its
      ``c`` becomes ``pressure_constant``, the field None). Any other model
      (:class:`jaxpush.costs.motion_models.Quartic`, ``Residual``, one's own) runs the
      generic path, with ``pressure_constant`` as the length ℓ that scales the shape's
      wrench and twist. :attr:`limit_surface` is the model in use either way.
    - ``contact_form`` (static): ``"paper"`` (eq. 3, the fingers push at B) or ``"friction"``
      (they push at A with the force anywhere in a friction cone; ``jaxpush/costs/contact.py``).
    - ``friction_coefficient`` μ (dimensionless), in [0, 2]: the cone's half-angle is atan μ;
      read by the friction form only.

    The camera (3,):

    - ``camera_correction`` (m, m, rad): a planar rigid transform applied to every tag pose
      before it is used, ``compose(correction, tag)``: it undoes the camera's constant
      extrinsic error, the same for every log recorded with that camera. Zero by default;
      learnt by :func:`jaxpush.calibration.fit`. |x|, |y| ≤ 0.5 m and |θ| ≤ π.
    - ``camera_offset_prior``: None (the default), or a :class:`NoiseModel` (3 × 3, m, m,
      rad) that switches on the estimation of the camera's offset from the data themselves
      (no ground truth): the batch smoother then also solves for a correction δ applied on
      top of ``camera_correction`` to every tag, with the prior ``½‖R·δ‖²`` (quadratic; its
      Huber threshold is not used). The learnt offset ``compose(δ, camera_correction)`` is
      in the convention of ``camera_correction`` (:func:`jaxpush.smooth`'s
      ``camera_offset``).

    User factors (:meth:`with_factor`; both empty by default):

    - ``user_factors`` (static): a tuple of :class:`jaxpush.costs.FactorKind`, factor kinds
      of the user's own, added to the built-in ones of ``jaxpush/costs/factors.py`` by the
      smoothers, the EKF's update and :func:`jaxpush.costs.total_cost`.
    - ``user_noise_models``: ``{name: NoiseModel (3 × 3)}``, one per user factor, each a
      differentiable leaf like the built-in noise models. :meth:`noise_model` finds them.

    The constructor checks every field (concrete values only: inside ``jit``/``grad`` the
    value checks are skipped) and raises ``ValueError`` naming it. ``params.replace(...)``
    gives a checked copy with some fields changed.
    """

    vision: NoiseModel
    contact: NoiseModel
    motion: NoiseModel
    stationary: NoiseModel
    initial: NoiseModel
    pressure_constant: jax.Array
    finger_radius: jax.Array
    contact_threshold: jax.Array
    contact_gate: jax.Array
    max_force: jax.Array
    camera_correction: jax.Array
    friction_coefficient: jax.Array
    camera_offset_prior: NoiseModel | None
    motion_model: eqx.Module | None
    user_noise_models: dict
    motion_form: str = eqx.field(static=True)
    contact_form: str = eqx.field(static=True)
    user_factors: tuple = eqx.field(static=True)

    def __init__(self, *, vision, contact, motion, stationary, initial, pressure_constant, finger_radius,
                 contact_threshold, contact_gate, max_force=MAX_FORCE, camera_correction=(0.0, 0.0, 0.0),
                 motion_form="paper", contact_form="paper", friction_coefficient=FRICTION_COEFFICIENT,
                 motion_model=None, user_factors=(), user_noise_models=None, camera_offset_prior=None):
        self.user_factors, self.user_noise_models = _user_factors(user_factors, user_noise_models)
        models = (vision, contact, motion, stationary, initial, *self.user_noise_models.values())
        for name, model in zip((*NOISE_FIELDS, *self.user_noise_models), models):
            if not isinstance(model, NoiseModel):
                raise ValueError(f"Params.{name} must be a jaxpush.NoiseModel; got {type(model).__name__}")
            if model.sqrt_info.shape != (RESIDUAL_DIM, RESIDUAL_DIM):
                raise ValueError(f"Params.{name}: the noise model must be {RESIDUAL_DIM} x {RESIDUAL_DIM} "
                                 f"(the residual has {RESIDUAL_DIM} rows); got {model.sqrt_info.shape}")
        self.vision, self.contact, self.motion = vision, contact, motion
        self.stationary, self.initial = stationary, initial
        pressure_constant, self.motion_model = _motion_model(motion_model, pressure_constant)
        self.pressure_constant = _scalar("pressure_constant", pressure_constant)
        self.finger_radius = _scalar("finger_radius", finger_radius)
        self.contact_threshold = _scalar("contact_threshold", contact_threshold)
        self.contact_gate = _scalar("contact_gate", contact_gate)
        self.max_force = _scalar("max_force", max_force)
        self.friction_coefficient = _scalar("friction_coefficient", friction_coefficient)
        self.camera_correction = jnp.asarray(camera_correction, dtype=jnp.float64)
        if self.camera_correction.shape != (3,):
            raise ValueError(f"Params.camera_correction must be a planar transform (x, y, theta), shape (3,); "
                             f"got shape {self.camera_correction.shape}")
        if is_concrete(self.camera_correction):
            e = np.asarray(self.camera_correction)
            if not (np.all(np.isfinite(e)) and np.all(np.abs(e[:2]) <= 0.5) and abs(e[2]) <= np.pi):
                raise ValueError(f"Params.camera_correction must be finite with |x|, |y| <= 0.5 (m; a length in "
                                 f"mm?) and |theta| <= pi (rad); got {e.tolist()}")
        if camera_offset_prior is not None and (not isinstance(camera_offset_prior, NoiseModel)
                                                or camera_offset_prior.sqrt_info.shape != (3, 3)):
            raise ValueError(f"Params.camera_offset_prior must be None or a 3 x 3 jaxpush.NoiseModel (m, m, rad); "
                             f"got {camera_offset_prior!r}"[:200])
        self.camera_offset_prior = camera_offset_prior
        if motion_form not in MOTION_FORMS:
            raise ValueError(f"Params.motion_form must be one of {MOTION_FORMS}; got {motion_form!r}")
        self.motion_form = motion_form
        if contact_form not in CONTACT_FORMS:
            raise ValueError(f"Params.contact_form must be one of {CONTACT_FORMS}; got {contact_form!r}")
        self.contact_form = contact_form
        # upper bounds catch lengths given in mm: no fingertip or pushed object is metres wide
        checks = (("pressure_constant", lambda v: 0 < v <= 1.0, "> 0 and <= 1 (m; a length given in mm?)"),
                  ("finger_radius", lambda v: 0 <= v <= 0.1, "finite, >= 0 and <= 0.1 (m; a radius in mm?)"),
                  ("contact_threshold", lambda v: 0 <= v < np.inf, "finite and >= 0 (N)"),
                  ("contact_gate", lambda v: v > 0, "> 0 (m; inf for no gate)"),
                  ("max_force", lambda v: v > 0, "> 0 (N; inf for no bound)"),
                  ("friction_coefficient", lambda v: 0 <= v <= 2.0,
                   "finite, >= 0 and <= 2 (dimensionless; a cone half-angle of at most atan 2 = 63 deg)"))
        for name, ok, rule in checks:
            value = getattr(self, name)
            if is_concrete(value) and not ok(float(value)):
                raise ValueError(f"Params.{name} must be {rule}; got {float(value)}")
        if (is_concrete(self.max_force) and is_concrete(self.contact_threshold)
                and not float(self.max_force) > float(self.contact_threshold)):
            raise ValueError(f"Params.max_force must exceed contact_threshold ({float(self.contact_threshold)} N), "
                             f"or no force could count as contact; got {float(self.max_force)}")

    @property
    def limit_surface(self) -> eqx.Module:
        """The motion model in use: ``motion_model``, or ``Ellipsoid(pressure_constant)``."""
        return Ellipsoid(self.pressure_constant) if self.motion_model is None else self.motion_model

    def replace(self, **fields) -> "Params":
        """A copy with ``fields`` replaced (checked like the constructor)."""
        unknown = set(fields) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise TypeError(f"Params has no field(s) {sorted(unknown)}")
        current = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        return Params(**{**current, **fields})

    def without(self, *costs: str) -> "Params":
        """A copy in which the named costs (``"contact"``, ``"motion"``, ..., or a user
        factor's name) have zero weight.

        For ablations: a zero square-root information removes a cost's every factor from the
        graph (its rows and Jacobians become exactly zero). The constructor refuses a zero
        weight, which is singular, so this copy is built without that check.
        """
        unknown = [c for c in costs if c not in self.costs]
        if unknown:
            raise ValueError(f"Params.without: unknown cost(s) {unknown}; costs are {self.costs}")
        return eqx.tree_at(lambda p: tuple(p.noise_model(c).sqrt_info for c in costs), self,
                           tuple(jnp.zeros_like(self.noise_model(c).sqrt_info) for c in costs))

    @property
    def costs(self) -> tuple[str, ...]:
        """The names of the noise models: ``NOISE_FIELDS``, then the user factors'."""
        return (*NOISE_FIELDS, *self.user_noise_models)

    def noise_model(self, cost: str) -> NoiseModel:
        """The noise model of ``cost``: one of ``NOISE_FIELDS`` or a user factor's name."""
        if cost in NOISE_FIELDS:
            return getattr(self, cost)
        if cost in self.user_noise_models:
            return self.user_noise_models[cost]
        raise ValueError(f"unknown cost {cost!r}; costs are {self.costs}")

    def with_factor(self, kind: FactorKind, noise_model: NoiseModel) -> "Params":
        """A copy with the user factor kind ``kind`` (a :class:`jaxpush.costs.FactorKind`, e.g.
        from :meth:`FactorKind.from_residual <jaxpush.costs.FactorKind.from_residual>`) and its
        ``noise_model`` (a 3 × 3 :class:`jaxpush.NoiseModel`, whitening the kind's residual
        rows) added. ``ValueError`` when the name is a built-in cost's or an added factor's.

        The smoothers (:func:`jaxpush.smooth`, :class:`jaxpush.WindowEstimator`), the EKF's
        update and :func:`jaxpush.costs.total_cost` include it; ``jax.grad`` reaches its noise
        model. The GTSAM twin and :meth:`save` refuse parameters with user factors, and
        calibration fits the built-in noise models only (the user's is kept as given).
        """
        return self.replace(user_factors=(*self.user_factors, kind),
                            user_noise_models={**self.user_noise_models, getattr(kind, "name", None): noise_model})

    def without_user_factors(self) -> "Params":
        """A copy with no user factors: the built-in graph (what :meth:`save` can store)."""
        return self.replace(user_factors=(), user_noise_models={})

    @classmethod
    def default(cls, shape=None, *, motion_form: str = "paper", finger_radius: float = 3.125 * MM,
                contact_threshold: float = 0.4, contact_gate: float = 30 * MM, max_force: float = MAX_FORCE,
                stationary_sigmas=PUSHING_STATIONARY_SIGMAS, contact_form: str = "paper",
                friction_coefficient: float = FRICTION_COEFFICIENT) -> "Params":
        """The authors' reference values (``docs/design.md``), except the stationary prior.

        The paper's stationary prior, σ = (0.114 mm, 0.128 mm, 1.29°) per tick, says the object
        moves about 0.1 mm per tick, but a push at 60 mm/s moves it 0.6 mm per 10 ms tick, and
        with it (or with 0.5 mm) the window smoother lags pushes and, on a one-finger push
        without the tag, lets the object slide along the finger instead of moving with it.
        The default is therefore (1.0 mm, 1.12 mm, 0.5°) per tick, chosen by the parameter
        study in ``experiments/parameter_study.py`` (``docs/findings.md``). Pass
        ``stationary_sigmas=PAPER_STATIONARY_SIGMAS`` (or use :meth:`paper`) for the original.

        ``shape`` (a :class:`jaxpush.Shape`) supplies the pressure constant ``c``; without
        one, the authors' ``c = 0.0383 m`` is used. The safe motion form has no published
        σ; it uses 0.06 mm per tick (10 % of a 0.6 mm step at 60 mm/s and 100 Hz). The
        friction contact form keeps the contact σs (its cone row is in metres, like B − A).
        """
        if motion_form not in MOTION_FORMS:
            raise ValueError(f"Params.motion_form must be one of {MOTION_FORMS}; got {motion_form!r}")
        motion_sigma = 4.47e-6 if motion_form == "paper" else 0.06 * MM
        c = 0.0383 if shape is None else shape.pressure_constant
        return cls(
            vision=NoiseModel.from_sigmas(VISION_SIGMAS, VISION_CORRELATIONS, huber=2.0, name="vision"),
            contact=NoiseModel.from_sigmas([0.707 * MM, 0.707 * MM, 2.0 * MM], name="contact"),
            motion=NoiseModel.from_sigmas([motion_sigma] * 3, name="motion"),
            stationary=NoiseModel.from_sigmas(stationary_sigmas, name="stationary"),
            initial=NoiseModel.from_sigmas([10 * MM, 10 * MM, 0.38], name="initial"),
            pressure_constant=c,
            finger_radius=finger_radius,
            contact_threshold=contact_threshold,
            contact_gate=contact_gate,
            max_force=max_force,
            motion_form=motion_form,
            contact_form=contact_form,
            friction_coefficient=friction_coefficient,
        )

    def save(self, path, **provenance):
        """Write these parameters to ``path`` as JSON with units and ``provenance`` (``method``,
        ``logs``, ``shape``, ``notes``; the date and version are added); exact round trip
        through :meth:`load`. Format: ``jaxpush/params_file.py``. Returns the path."""
        return params_file.save(self, path, **provenance)

    @classmethod
    def load(cls, path, shape=None) -> "Params":
        """Parameters from a file written by :meth:`save` or by a calibration; ``ValueError``
        naming the file and the field when it is not one. A calibration's file holds c per
        shape: pass ``shape`` (a :class:`jaxpush.Shape`, or a built-in shape's name) to get
        that shape's c (or, for a shape it was not fitted on, its shared multiplier times the
        polygon's c)."""
        return cls.from_dict(params_file.read(path), str(path), shape)

    @classmethod
    def from_dict(cls, content: dict, where: str = "parameters", shape=None) -> "Params":
        """Parameters from a parameter file's parsed ``content`` (``jaxpush/params_file.py``),
        for ``shape`` as in :meth:`load`; ``ValueError`` naming ``where`` and the field."""
        if isinstance(shape, str):
            from jaxpush import shapes

            shape = shapes.get(shape)
        fields = params_file.fields(content, where, shape)
        try:
            return cls(**fields)
        except ValueError as e:
            raise ValueError(f"{where}: {e}") from None

    @classmethod
    def paper(cls, shape=None, **kwargs) -> "Params":
        """Exactly the authors' reference values, including their stationary prior."""
        return cls.default(shape, stationary_sigmas=PAPER_STATIONARY_SIGMAS, **kwargs)
