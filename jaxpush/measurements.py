"""Sensor data for the estimator as one struct-of-arrays pytree.

A :class:`Measurements` holds T estimator ticks (100 Hz) for F fingers, with masks for
what is missing, so every array has a fixed shape and jitted code never recompiles.
``meas[t]`` is one tick: the same type with the leading T axis removed.
"""

from __future__ import annotations

import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from jaxpush._precision import require_float64
from jaxpush._tracing import is_concrete


def _flags(name, value) -> jax.Array:
    """``value`` as a bool array; raises ``ValueError`` for a float array (magnitudes, not
    flags: casting them would call every nonzero value True) or integers other than 0/1."""
    a = jnp.asarray(value)
    if a.dtype == jnp.bool_:
        return a
    if jnp.issubdtype(a.dtype, jnp.integer):
        if is_concrete(a) and a.size and not bool(np.isin(np.asarray(a), (0, 1)).all()):
            raise ValueError(f"Measurements.{name} must be booleans (or 0/1); got integers other than 0 and 1")
        return a.astype(bool)
    raise ValueError(f"Measurements.{name} must be booleans; got dtype {a.dtype} (pass a comparison such as "
                     f"force > threshold, not magnitudes)")


def _ticks(batch) -> str:
    return "no tick axis" if batch == () else f"tick axes {batch}"


class Measurements(eqx.Module):
    """Vision and touch measurements for T ticks and F fingers (SI units, world frame).

    Fields (``T`` is absent for a single tick):

    - ``vision_pose`` (T, 3): tag pose (x m, y m, theta rad); ignored where not valid.
    - ``vision_valid`` (T,) bool: a tag pose arrived at this tick.
    - ``finger_pos`` (T, F, 2): finger centres (m).
    - ``finger_force`` (T, F, 2): force the object exerts on each finger (N).
    - ``contact`` (T, F) bool or None: contact flags; when None they are derived as
      ``‖finger_force‖ >= params.contact_threshold`` (see :meth:`contact_mask`).

    The constructor converts to float64 and raises ``ValueError`` naming the field when a
    shape, dtype or value is wrong: flags that are not booleans (or 0/1 integers), a field
    whose tick axis disagrees with the others', NaN or inf in any used entry (checked on
    concrete values; traced ones are masked by the estimators instead, see
    :meth:`without_faults`). It raises ``RuntimeError`` if float64 was turned off.
    """

    vision_pose: jax.Array
    vision_valid: jax.Array
    finger_pos: jax.Array
    finger_force: jax.Array
    contact: jax.Array | None = None

    def __init__(self, vision_pose, vision_valid, finger_pos, finger_force, contact=None):
        require_float64("Measurements")
        self.vision_pose = jnp.asarray(vision_pose, dtype=jnp.float64)
        self.vision_valid = _flags("vision_valid", vision_valid)
        self.finger_pos = jnp.asarray(finger_pos, dtype=jnp.float64)
        self.finger_force = jnp.asarray(finger_force, dtype=jnp.float64)
        self.contact = None if contact is None else _flags("contact", contact)
        self._validate()

    @classmethod
    def checked_tick(cls, vision_pose, vision_valid, finger_pos, finger_force) -> "Measurements":
        """One tick from host values its caller has already checked (finite float64
        ``vision_pose`` (3,), bool ``vision_valid``, ``finger_pos``/``finger_force`` (F, 2)),
        kept as NumPy arrays and not checked again: the live loop builds one per tick, and
        the conversions and checks of the constructor cost about a millisecond there."""
        tick = object.__new__(cls)
        for name, value in (("vision_pose", vision_pose), ("vision_valid", np.bool_(vision_valid)),
                            ("finger_pos", finger_pos), ("finger_force", finger_force), ("contact", None)):
            object.__setattr__(tick, name, value)
        return tick

    def _validate(self):
        vp, vv, fp, ff = self.vision_pose, self.vision_valid, self.finger_pos, self.finger_force
        if vp.ndim < 1 or vp.shape[-1] != 3:
            raise ValueError(f"Measurements.vision_pose must have shape (T, 3); got {vp.shape}")
        if fp.ndim < 2 or fp.shape[-1] != 2:
            raise ValueError(f"Measurements.finger_pos must have shape (T, F, 2); got {fp.shape}")
        # the tick axes must agree; blame the field that disagrees with the others
        batches = {"vision_pose": vp.shape[:-1], "vision_valid": vv.shape, "finger_pos": fp.shape[:-2],
                   "finger_force": ff.shape[:-2] if ff.ndim >= 2 else ff.shape}
        if self.contact is not None:
            batches["contact"] = self.contact.shape[:-1] if self.contact.ndim >= 1 else ()
        values = list(batches.values())
        batch = max(values, key=values.count)
        for name, b in batches.items():
            if b != batch:
                raise ValueError(f"Measurements.{name} has {_ticks(b)} where the other fields have {_ticks(batch)}; "
                                 f"got shape {getattr(self, name).shape}")
        if ff.shape != fp.shape:
            raise ValueError(f"Measurements.finger_force must have the shape of finger_pos {fp.shape}; got {ff.shape}")
        if self.contact is not None and self.contact.shape != fp.shape[:-1]:
            raise ValueError(f"Measurements.contact must have shape {fp.shape[:-1]} (one flag per finger); "
                             f"got {self.contact.shape}")
        checks = [("vision_pose", vp, vv[..., None]), ("finger_pos", fp, None), ("finger_force", ff, None)]
        for name, arr, used in checks:
            if not (is_concrete(arr) and (used is None or is_concrete(used))):
                continue
            a = np.asarray(arr)
            bad = ~np.isfinite(a)
            if used is not None:
                bad &= np.asarray(used)
            if bad.any():
                where = np.argwhere(bad)[0]
                raise ValueError(
                    f"Measurements.{name} has {int(bad.sum())} non-finite entries (first at index "
                    f"{tuple(int(i) for i in where)}); mask missing data instead of passing NaN")

    def require_log(self, where: str) -> int:
        """T, after checking that this is a log of at least one tick (not a single tick, not
        empty); raises ``ValueError`` naming ``where`` otherwise."""
        require_float64(where)
        if self.vision_pose.ndim != 2:
            raise ValueError(f"{where}: meas must be a log of T ticks (vision_pose (T, 3)); got vision_pose of shape "
                             f"{self.vision_pose.shape}" + (" (one tick: use WindowEstimator.step)"
                                                            if self.vision_pose.ndim == 1 else ""))
        if self.vision_pose.shape[0] == 0:
            raise ValueError(f"{where}: meas is empty (T = 0 ticks)")
        return self.vision_pose.shape[0]

    def warn_force_units(self, max_force, contact_threshold, where: str) -> None:
        """Warn (``UserWarning`` naming ``where``) when the forces look off by orders of magnitude:
        their median nonzero magnitude beyond ``max_force`` (N; mN passed as N?), or none of
        them reaching 10 % of ``contact_threshold`` (N; kN passed as N?). Concrete logs only."""
        if not (is_concrete(self.finger_force) and is_concrete(max_force) and is_concrete(contact_threshold)):
            return
        norms = np.linalg.norm(np.asarray(self.finger_force), axis=-1)
        norms = norms[np.isfinite(norms) & (norms > 0)]
        if norms.size == 0:
            return
        median, largest = float(np.median(norms)), float(norms.max())
        if median > float(max_force):
            warnings.warn(f"{where}: the median finger force is {median:.4g} N, beyond the plausible "
                          f"{float(max_force):.4g} N per sample (Params.max_force): are the forces in mN "
                          "passed as N? Samples beyond the bound are masked as sensor faults", stacklevel=3)
        elif largest < 0.1 * float(contact_threshold):
            warnings.warn(f"{where}: the largest finger force is {largest:.3g} N, under 10 % of the contact "
                          f"threshold {float(contact_threshold):.3g} N, so no contact will be seen: are the "
                          "forces in kN passed as N?", stacklevel=3)

    @property
    def num_ticks(self) -> int:
        """T, the number of ticks (raises for a single tick)."""
        if self.vision_pose.ndim < 2:
            raise TypeError("a single tick has no length")
        return self.vision_pose.shape[0]

    @property
    def num_fingers(self) -> int:
        """F, the number of fingers."""
        return self.finger_pos.shape[-2]

    def __len__(self) -> int:
        return self.num_ticks

    def __getitem__(self, index):
        """``meas[t]`` (one tick) or ``meas[a:b]`` (a shorter log)."""
        return jax.tree.map(lambda a: a[index], self)

    def contact_mask(self, threshold) -> jax.Array:
        """Contact flags (..., F): the stored ones, else ``‖finger_force‖ >= threshold`` (N)."""
        if self.contact is not None:
            return self.contact
        return jnp.sum(self.finger_force**2, axis=-1) >= jnp.asarray(threshold) ** 2

    def with_contact(self, threshold) -> "Measurements":
        """The same measurements with ``contact`` filled in (derived from the threshold if absent)."""
        return eqx.tree_at(lambda m: m.contact, self, self.contact_mask(threshold),
                           is_leaf=lambda x: x is None)

    def without_faults(self, max_force) -> tuple["Measurements", jax.Array]:
        """The measurements with sensor faults masked, and how many entries were masked.

        A tag pose that is not finite is marked missing (``vision_valid`` False); a finger
        whose position or force is not finite, or whose force exceeds ``max_force`` (N) in
        norm (a physically implausible sample), is taken out of that tick: no contact, zero
        position and force. Masked values are zeroed, so no NaN can leak through a mask.
        Absent contact flags stay absent (derived later from the zeroed force: call
        :meth:`with_contact` first where a zero threshold must not see contact). Works on concrete and traced values (under ``jit``/``vmap``).

        Returns ``(measurements, masked)``: ``masked`` (T,) (or () for one tick) int32, the
        tag poses plus fingers masked at each tick.
        """
        vision_ok = jnp.all(jnp.isfinite(self.vision_pose), axis=-1)
        finger_ok = (jnp.all(jnp.isfinite(self.finger_pos), axis=-1) & jnp.all(jnp.isfinite(self.finger_force), axis=-1)
                     & (jnp.sum(jnp.where(jnp.isfinite(self.finger_force), self.finger_force, 0.0) ** 2, axis=-1)
                        <= jnp.asarray(max_force) ** 2))
        masked = ((self.vision_valid & ~vision_ok).astype(jnp.int32)
                  + jnp.sum(~finger_ok, axis=-1, dtype=jnp.int32))
        valid = self.vision_valid & vision_ok
        keep = finger_ok[..., None]
        contact = None if self.contact is None else self.contact & finger_ok
        clean = Measurements(jnp.where(valid[..., None], self.vision_pose, 0.0), valid,
                             jnp.where(keep, self.finger_pos, 0.0), jnp.where(keep, self.finger_force, 0.0), contact)
        return clean, masked

    @classmethod
    def empty(cls, num_ticks: int, num_fingers: int) -> "Measurements":
        """All-missing measurements (no vision, no contact) of the given size."""
        return cls(
            vision_pose=jnp.zeros((num_ticks, 3)),
            vision_valid=jnp.zeros((num_ticks,), bool),
            finger_pos=jnp.zeros((num_ticks, num_fingers, 2)),
            finger_force=jnp.zeros((num_ticks, num_fingers, 2)),
            contact=jnp.zeros((num_ticks, num_fingers), bool),
        )
