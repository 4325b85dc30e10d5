"""Sensor data for the estimator as one struct-of-arrays pytree.

A :class:`Measurements` holds T estimator ticks (100 Hz) for F fingers, with masks for
what is missing, so every array has a fixed shape and jitted code never recompiles.
``meas[t]`` is one tick: the same type with the leading T axis removed.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from jaxpush._tracing import is_concrete


class Measurements(eqx.Module):
    """Vision and touch measurements for T ticks and F fingers (SI units, world frame).

    Fields (``T`` is absent for a single tick):

    - ``vision_pose`` (T, 3): tag pose (x m, y m, theta rad); ignored where not valid.
    - ``vision_valid`` (T,) bool: a tag pose arrived at this tick.
    - ``finger_pos`` (T, F, 2): finger centres (m).
    - ``finger_force`` (T, F, 2): force the object exerts on each finger (N).
    - ``contact`` (T, F) bool or None: contact flags; when None they are derived as
      ``‖finger_force‖ >= params.contact_threshold`` (see :meth:`contact_mask`).

    The constructor converts to float64/bool and raises ``ValueError`` naming the field
    when a shape, dtype or value is wrong (NaN or inf in any used entry).
    """

    vision_pose: jax.Array
    vision_valid: jax.Array
    finger_pos: jax.Array
    finger_force: jax.Array
    contact: jax.Array | None = None

    def __init__(self, vision_pose, vision_valid, finger_pos, finger_force, contact=None):
        self.vision_pose = jnp.asarray(vision_pose, dtype=jnp.float64)
        self.vision_valid = jnp.asarray(vision_valid).astype(bool)
        self.finger_pos = jnp.asarray(finger_pos, dtype=jnp.float64)
        self.finger_force = jnp.asarray(finger_force, dtype=jnp.float64)
        self.contact = None if contact is None else jnp.asarray(contact).astype(bool)
        self._validate()

    def _validate(self):
        vp, vv, fp, ff = self.vision_pose, self.vision_valid, self.finger_pos, self.finger_force
        batch = vp.shape[:-1]
        if vp.ndim < 1 or vp.shape[-1] != 3:
            raise ValueError(f"Measurements.vision_pose must have shape (T, 3); got {vp.shape}")
        if vv.shape != batch:
            raise ValueError(f"Measurements.vision_valid must have shape {batch} (one flag per tick); got {vv.shape}")
        if fp.ndim != len(batch) + 2 or fp.shape[:len(batch)] != batch or fp.shape[-1] != 2:
            raise ValueError(f"Measurements.finger_pos must have shape {batch + ('F', 2)}; got {fp.shape}")
        if ff.shape != fp.shape:
            raise ValueError(f"Measurements.finger_force must have the shape of finger_pos {fp.shape}; got {ff.shape}")
        if self.contact is not None and self.contact.shape != fp.shape[:-1]:
            raise ValueError(f"Measurements.contact must have shape {fp.shape[:-1]}; got {self.contact.shape}")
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
