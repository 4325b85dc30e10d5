"""Fixed-window smoother: the product. One jitted pure step per 100 Hz tick.

The window holds N poses (newest last) and their ticks in fixed-shape arrays. Each step
marginalises the oldest pose into a Gaussian prior on the next (Schur complement of the
factors that leave), shifts the window by one, inserts the new tick, warm-starts the new
pose from the previous newest, and runs a fixed number of Levenberg–Marquardt iterations
over the whole window: full relinearisation every tick at a constant cost.

Until N ticks have arrived the leftmost slots are empty: their factors are masked off,
an anchor holds them in place, and the initial prior sits on the oldest filled slot.
"""

from __future__ import annotations

from functools import partial

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from jaxpush._precision import require_float64
from jaxpush.geometry import compose, pose_difference
from jaxpush.measurements import Measurements
from jaxpush.params import Params
from jaxpush.solvers import blocktri
from jaxpush.solvers.baseline import held_tag_poses
from jaxpush.solvers.bordered import BorderedChain, BorderedTerms, last_covariance, prior_terms
from jaxpush.solvers.arguments import as_pose, check_log_arguments
from jaxpush.solvers.chain import ChainTerms, PoseChain
from jaxpush.solvers.health import DIVERGED, NON_FINITE, OK, RELOCALISED, RESET, WAITING, Health, Recovery
from jaxpush.solvers.implicit import solve_implicit
from jaxpush.solvers.lm import FixedIterations, fixed_iterations
from jaxpush.solvers.offset_prior import marginalise_oldest_with_offset, offset_marginal, start_prior
from jaxpush.solvers.pushing_graph import TAG_FACTORS, GraphConstants, build_chain, prepare
from jaxpush.solvers.solution import Solution

INITIAL_DAMPING = 1e-4  # also the largest λ carried to the next tick


# Column layout of the per-slot buffer (N, K): a slot's pose, its tick, whether it is filled,
# its unary normal-equation terms and those of the link into it from the previous slot
# (row 0's link columns are unused). One buffer rather than ~36 arrays: every array
# crossing the jit boundary costs the hardware loop a few microseconds per tick.
# With the camera offset on, each slot also holds its terms' blocks in the offset
# (jaxpush.solvers.bordered.BorderedTerms): E (3, 3), its pose's coupling with the offset,
# C (3, 3) and h (3,), the offset's information and gradient from the slot's rows.
def _slot_fields(num_fingers: int, offset: bool = False):
    F = num_fingers
    return (("pose", (3,)), ("vision_pose", (3,)), ("vision_valid", ()), ("finger_pos", (F, 2)),
            ("finger_force", (F, 2)), ("contact", (F,)), ("filled", ()), ("H", (3, 3)), ("g", (3,)),
            ("cost", ()), ("Haa", (3, 3)), ("Hab", (3, 3)), ("Hbb", (3, 3)), ("ga", (3,)), ("gb", (3,)),
            ("link_cost", ())) + ((("E", (3, 3)), ("C", (3, 3)), ("h", (3,))) if offset else ())


_SCALAR_FIELDS = (("prior_mean", (3,)), ("prior_sqrt_info", (3, 3)), ("count", ()), ("damping", ()),
                  ("waiting", ()))
_CORE_WIDTH = sum(int(np.prod(shape, dtype=int)) for _, shape in _SCALAR_FIELDS)
# the health record (jaxpush.solvers.health) and the relocalisation detector's memory: how
# many consecutive tag frames disagreed with the estimate, and the newest of them
_HEALTH_FIELDS = (("status", ()), ("fresh", ()), ("last_fault", ()), ("rejected", ()), ("in_a_row", ()),
                  ("resets", ()), ("relocalisations", ()), ("masked", ()), ("gated", ()), ("outlying", ()),
                  ("outlier_pose", (3,)))
_HEALTH_WIDTH = sum(int(np.prod(shape, dtype=int)) for _, shape in _HEALTH_FIELDS)
# With the camera offset on (Params.camera_offset_prior), after the health record: the
# offset's correction δ on top of the camera correction, that correction, the joint prior
# on (oldest filled pose, δ) (mean (6,), square-root information (6, 6)) and the square root
# of δ's prior's information (the observability guard's reference). The pose prior fields
# are then unused.
_OFFSET_FIELDS = (("offset", (3,)), ("correction", (3,)), ("joint_mean", (6,)), ("joint_sqrt_info", (6, 6)),
                  ("offset_reference", (3, 3)))
# the observability guard: δ moves only along directions in which the data's information
# is at least this fraction of its prior's (jaxpush.solvers.bordered.observable_projector)
OBSERVABLE_RATIO = 0.25


def _pack(fields, values: dict, rows: int) -> jax.Array:
    """Concatenate ``values[name]`` (rows, *shape) into one float64 buffer (rows, K)."""
    return jnp.concatenate([jnp.reshape(jnp.asarray(values[name], jnp.float64), (rows, -1))
                            for name, _ in fields], axis=1)


def _unpack(fields, buffer) -> dict:
    """The inverse of :func:`_pack`: ``{name: (rows, *shape)}`` views of the buffer's columns."""
    out, col = {}, 0
    for name, shape in fields:
        width = int(np.prod(shape, dtype=int))
        out[name] = jnp.reshape(buffer[:, col:col + width], buffer.shape[:1] + shape)
        col += width
    return out


def _slot_buffer(poses, ticks: Measurements, filled, terms: ChainTerms, border=None) -> jax.Array:
    """The per-slot buffer (N, K) of :class:`WindowState` from its parts (``border``: with
    the camera offset on, the slots' blocks in it ``(E (N, 3, 3), C (N, 3, 3), h (N, 3))``)."""
    N, F = poses.shape[0], ticks.finger_pos.shape[-2]
    link = lambda a: jnp.concatenate([jnp.zeros((1,) + a.shape[1:], a.dtype), a])  # noqa: E731
    E, C, h = (None, None, None) if border is None else border
    return _pack(_slot_fields(F, border is not None), {"E": E, "C": C, "h": h, 
        "pose": poses, "vision_pose": ticks.vision_pose, "vision_valid": ticks.vision_valid,
        "finger_pos": ticks.finger_pos, "finger_force": ticks.finger_force, "contact": ticks.contact,
        "filled": filled, "H": terms.H, "g": terms.g, "cost": terms.cost, "Haa": link(terms.Haa),
        "Hab": link(terms.Hab), "Hbb": link(terms.Hbb), "ga": link(terms.ga), "gb": link(terms.gb),
        "link_cost": link(terms.link_cost)}, N)


def _core_scalars(prior_mean, prior_sqrt_info, count, damping, waiting) -> jax.Array:
    """The leading scalars (the fields of ``_SCALAR_FIELDS``) of :class:`WindowState`."""
    return _pack(_SCALAR_FIELDS, {"prior_mean": prior_mean, "prior_sqrt_info": prior_sqrt_info, "count": count,
                                  "damping": damping, "waiting": waiting}, 1)[0]


class WindowState(eqx.Module):
    """Everything the window smoother carries from tick to tick, in two fixed-shape buffers.

    ``slots`` (N, K) holds, per slot (oldest first), the pose, the tick's measurements, the
    filled flag and the normal-equation terms at the pose (reused by the next tick);
    ``scalars`` (30,) the pose prior on the oldest filled slot (mean (3,), square-root
    information (3, 3)), the number of ticks in the window so far, the LM damping and
    whether the window still waits for its first tag pose, and the health record. Read them through the
    properties: ``poses`` (N, 3), ``ticks`` (N ticks), ``filled`` (N,) bool, ``prior_mean``
    (3,), ``prior_sqrt_info`` (3, 3), ``count`` (), ``damping`` (), ``started`` () bool,
    ``terms`` (:class:`ChainTerms`), ``newest_pose`` (3,), ``newest_covariance`` (3, 3) and
    ``health`` (:class:`jaxpush.solvers.health.Health`: is the newest pose fresh, faults).
    ``num_fingers`` (static) is None until the first tick has fixed it.

    With the camera offset on (``offset``, static: ``Params.camera_offset_prior`` set), the
    buffers also hold the offset, the joint prior on (oldest filled pose, offset) that
    replaces the pose prior, and the border terms (``_OFFSET_FIELDS``); read
    :attr:`camera_offset` (3,), :attr:`camera_offset_covariance` (3, 3) and
    :attr:`camera_offset_information` (3, 3).
    """

    slots: jax.Array
    scalars: jax.Array
    num_fingers: int | None = eqx.field(static=True)
    offset: bool = eqx.field(static=True, default=False)

    @classmethod
    def pack(cls, poses, ticks: Measurements, filled, prior_mean, prior_sqrt_info, count, damping,
             terms: ChainTerms, waiting=False, fingers_open: bool = False, health: dict | None = None,
             offset: dict | None = None, border=None) -> "WindowState":
        """Build the buffers from the parts (shapes as the properties'); ``ticks`` must carry
        ``contact``. ``fingers_open``: the ticks hold no fingers yet and the first tick's
        count is to be taken (``num_fingers`` None). ``health``: the health fields (zero
        counters and status ``waiting``/``ok`` if None). ``offset``: None, or the fields of
        ``_OFFSET_FIELDS`` (the camera offset on), with ``border`` the slots' blocks in it
        (:func:`_slot_buffer`)."""
        F = ticks.finger_pos.shape[-2]
        slots = _slot_buffer(poses, ticks, filled, terms, border)
        if health is None:
            health = {name: jnp.zeros(shape) for name, shape in _HEALTH_FIELDS}
            health["status"] = jnp.where(waiting, WAITING, OK)
            health["fresh"] = ~jnp.asarray(waiting)
        scalars = jnp.concatenate([_core_scalars(prior_mean, prior_sqrt_info, count, damping, waiting),
                                   _pack(_HEALTH_FIELDS, health, 1)[0]]
                                  + ([] if offset is None else [_pack(_OFFSET_FIELDS, offset, 1)[0]]))
        return cls(slots, scalars, None if fingers_open else F, offset is not None)

    def _slots(self) -> dict:
        return _unpack(_slot_fields(self.num_fingers or 0, self.offset), self.slots)

    def _scalars(self) -> dict:
        fields = _SCALAR_FIELDS + _HEALTH_FIELDS + (_OFFSET_FIELDS if self.offset else ())
        return {k: v[0] for k, v in _unpack(fields, self.scalars[None]).items()}

    def _offset_fields(self) -> dict:
        """The fields of ``_OFFSET_FIELDS`` (the camera offset on)."""
        if not self.offset:
            raise ValueError("WindowState: this window does not carry the camera offset (Params.camera_offset_prior "
                             "is None)")
        return {k: v[0] for k, v in _unpack(_OFFSET_FIELDS, self.scalars[None, _CORE_WIDTH + _HEALTH_WIDTH:]).items()}

    @property
    def camera_offset(self) -> jax.Array:
        """(3,) the camera offset learnt so far (m, m, rad), in ``Params.camera_correction``'s
        convention (a tag seen at z is at ``offset ∘ z``): save it as the correction."""
        d = self._offset_fields()
        return compose(d["offset"], d["correction"])

    @property
    def camera_offset_covariance(self) -> jax.Array:
        """(3, 3) the camera offset's marginal covariance at the state (m², m·rad, rad²)."""
        return _offset_covariance(self)

    @property
    def bordered_terms(self) -> BorderedTerms:
        """The normal-equation terms at the state with the camera offset on
        (:class:`jaxpush.solvers.bordered.BorderedTerms`: the joint prior on the oldest
        filled slot; ``system()`` gives the bordered normal equations)."""
        d, slots = self._offset_fields(), self._slots()
        N = self.slots.shape[0]
        slot = jnp.minimum(N - jnp.minimum(self.count, N), N - 1)
        information, gradient, cost = prior_terms(self.poses, d["offset"], d["joint_mean"], d["joint_sqrt_info"], slot)
        return BorderedTerms(self.terms, slots["E"], slots["C"], slots["h"], information, gradient, cost,
                             d["offset_reference"], slot)

    @property
    def camera_offset_information(self) -> jax.Array:
        """(3, 3) the information on the offset's correction δ from the data so far: its Schur
        complement less its prior's information (zero along a direction no contact has
        observed; the observability guard holds δ there)."""
        return _offset_information(self)

    @property
    def health(self) -> Health:
        """The :class:`jaxpush.solvers.health.Health` record after the last step: whether
        :attr:`newest_pose` is fresh, this tick's status, and the fault counters."""
        d = self._scalars()
        return Health.from_counts(*(d[name] for name in ("status", "fresh", "last_fault", "rejected", "in_a_row",
                                                          "resets", "relocalisations", "masked", "gated")))

    @property
    def poses(self) -> jax.Array:
        """Window poses (N, 3), oldest first (m, m, rad)."""
        return self.slots[:, :3]

    @property
    def ticks(self) -> Measurements:
        """The N ticks in the window (empty slots hold zeros), with ``contact`` filled in."""
        d = self._slots()
        return Measurements(d["vision_pose"], d["vision_valid"] > 0.5, d["finger_pos"], d["finger_force"],
                            d["contact"] > 0.5)

    @property
    def filled(self) -> jax.Array:
        """(N,) bool: which slots hold a tick."""
        return self._slots()["filled"] > 0.5

    @property
    def prior_mean(self) -> jax.Array:
        return self._scalars()["prior_mean"]

    @property
    def prior_sqrt_info(self) -> jax.Array:
        return self._scalars()["prior_sqrt_info"]

    @property
    def count(self) -> jax.Array:
        """Ticks taken into the window so far () (int32)."""
        return self._scalars()["count"].astype(jnp.int32)

    @property
    def started(self) -> jax.Array:
        """() bool: the window has its first pose (False while ``init(pose0=None)`` waits for a tag)."""
        return self._scalars()["waiting"] < 0.5

    @property
    def damping(self) -> jax.Array:
        return self._scalars()["damping"]

    @property
    def terms(self) -> ChainTerms:
        """Normal-equation terms at :attr:`poses`."""
        d = self._slots()
        return ChainTerms(d["H"], d["g"], d["cost"], d["Haa"][1:], d["Hab"][1:], d["Hbb"][1:], d["ga"][1:],
                          d["gb"][1:], d["link_cost"][1:])

    @property
    def newest_pose(self) -> jax.Array:
        """The current estimate (3,) (m, m, rad)."""
        return self.slots[-1, :3]

    @property
    def newest_covariance(self) -> jax.Array:
        """Marginal covariance (3, 3) of the newest pose, linearised at the current estimate."""
        return _last_covariance(self)


def _newest_covariance(state: WindowState):
    if not state.offset:
        D, B, g, _ = state.terms.assemble()
        return blocktri.solve_with_last_covariance(D, B, g)[1]
    D, B, E, C, _, _ = state.bordered_terms.system()
    return last_covariance(D, B, E, C)[0]


def _offset_schur(state: WindowState):
    """(3, 3) the Schur complement of δ, the offset's correction, at the state."""
    D, B, E, C, _, _ = state.bordered_terms.system()
    return last_covariance(D, B, E, C)[1]


@jax.jit
def _offset_covariance(state: WindowState):
    d = state._offset_fields()
    to_offset = jax.jacfwd(lambda delta: compose(delta, d["correction"]))(d["offset"])  # ∂offset/∂δ
    return to_offset @ jnp.linalg.inv(_offset_schur(state)) @ to_offset.T


@jax.jit
def _offset_information(state: WindowState):
    R = state._offset_fields()["offset_reference"]
    return _offset_schur(state) - R.T @ R


_last_covariance = jax.jit(_newest_covariance)


def _chain(poses, ticks, filled, prior_slot, prior_mean, prior_sqrt_info, params, shape) -> PoseChain:
    const = GraphConstants(params, shape, prior_mean, prior_sqrt_info)
    return build_chain(ticks, filled, jnp.arange(poses.shape[0]) == prior_slot, poses, const)


def marginalise_oldest(unary, link, pose1, valid):
    """Gaussian prior (mean (3,), sqrt-information R (3, 3)) on pose 1 that replaces pose 0
    and all factors touching it (Schur complement), from their normal-equation terms: the
    unary terms ``(A0 (3, 3), g0 (3,))`` of pose 0 and the terms ``(Haa, Hab, Hbb, ga, gb)``
    of the link from pose 0 to pose 1 (at its current estimate ``pose1`` (3,)).

    With ``A = A0 + Haa``, the prior information is ``H' = Hbb − Habᵀ A⁻¹ Hab`` and its
    gradient ``g' = gb − Habᵀ A⁻¹ (g0 + ga)``; the quadratic ``g'ᵀδ + ½δᵀH'δ`` equals
    ``½‖R (x1 − μ)‖²`` + const with ``μ = x̄1 − H'⁻¹ g'``, ``RᵀR = H'``.
    Where ``valid`` is False (slot 0 empty) the result is a harmless identity prior, so
    neither the value nor its gradient is ever NaN; callers discard it.
    """
    (Hu, gu), (Haa, Hab, Hbb, ga, gb) = unary, link
    A_inv = blocktri.inv_spd3(Hu + Haa)
    info = Hbb - Hab.T @ A_inv @ Hab
    info = jnp.where(valid, 0.5 * (info + info.T), jnp.eye(3))
    grad = gb - Hab.T @ (A_inv @ (gu + ga))
    mean = pose1 - blocktri.inv_spd3(info) @ grad
    return mean, blocktri.cholesky3(info).T


def _at(tree, indices):
    """``tree``'s leaves at the static ``indices`` of their leading axis (stacked slices, no gather)."""
    return jax.tree.map(lambda a: jnp.stack([a[i] for i in indices]), tree)


def _index(tree, i):
    """``tree``'s leaves at index ``i`` of their leading axis."""
    return jax.tree.map(lambda a: a[i], tree)


def _append(window, new):
    return jax.tree.map(lambda w, x: jnp.concatenate([w, jnp.asarray(x, w.dtype)[None]]), window, new)


class OffsetStart(eqx.Module):
    """Where a window that carries the camera offset starts it: the correction ``delta`` (3,)
    on top of ``correction`` (3,) (``Params.camera_correction``), with square-root
    information ``sqrt_info`` (3, 3) (its prior at first; after a restart, the marginal of
    the window's joint prior), ``reference`` (3, 3) the square root of the offset prior's
    information (the observability guard's), and ``from_tag`` () bool: the start pose is a
    tag pose seen through the camera (see :func:`jaxpush.solvers.offset_prior.start_prior`)."""

    delta: jax.Array
    correction: jax.Array
    sqrt_info: jax.Array
    reference: jax.Array
    from_tag: jax.Array

    @classmethod
    def from_params(cls, params: Params, from_tag) -> "OffsetStart":
        """The offset's prior from ``params`` (δ = 0), or None with the offset off."""
        prior = params.camera_offset_prior
        if prior is None:
            return None
        return cls(jnp.zeros(3), jnp.asarray(params.camera_correction, jnp.float64), prior.sqrt_info,
                   prior.sqrt_info, jnp.asarray(from_tag))

    def fields(self, pose0, pose_sqrt_info, size: int) -> tuple[dict, tuple]:
        """The ``_OFFSET_FIELDS`` of a window of ``size`` empty slots starting at ``pose0``
        (3,) (square-root information ``pose_sqrt_info``), and its slots' zero blocks in the
        offset ``(E, C, h)``."""
        mean, R = start_prior(pose0, pose_sqrt_info, self.delta, self.sqrt_info, self.from_tag)
        return ({"offset": self.delta, "correction": self.correction, "joint_mean": mean, "joint_sqrt_info": R,
                 "offset_reference": self.reference},
                (jnp.zeros((size, 3, 3)), jnp.zeros((size, 3, 3)), jnp.zeros((size, 3))))


def _restart_offset(state: WindowState) -> OffsetStart | None:
    """The offset a restarted window keeps: its correction δ so far, with the information of
    the joint prior's marginal (what the poses that left told; the window's own ticks go)."""
    if not state.offset:
        return None
    d = state._offset_fields()
    _, R = offset_marginal(d["joint_mean"], d["joint_sqrt_info"])
    return OffsetStart(d["offset"], d["correction"], R, d["offset_reference"], jnp.asarray(False))


def empty_state(size: int, num_fingers: int, pose0, initial_sqrt_info, waiting, fingers_open: bool = False,
                health: dict | None = None, offset: OffsetStart | None = None) -> WindowState:
    """A window of ``size`` empty slots for ``num_fingers`` fingers whose initial prior is
    ``pose0`` (3,) with square-root information ``initial_sqrt_info`` (3, 3), or (``waiting``)
    that waits for the first valid tag pose; ``offset``: None, or where the camera offset
    starts (:class:`OffsetStart`). Pure: also built inside the step to restart."""
    N = size
    pose0 = jnp.asarray(pose0, jnp.float64)
    offset_fields, border = (None, None) if offset is None else offset.fields(pose0, initial_sqrt_info, N)
    return WindowState.pack(
        poses=jnp.tile(pose0, (N, 1)), ticks=Measurements.empty(N, num_fingers), filled=jnp.zeros((N,), bool),
        prior_mean=pose0, prior_sqrt_info=initial_sqrt_info, count=0, damping=INITIAL_DAMPING,
        terms=ChainTerms(  # empty slots: only their anchors (J = I, zero residual)
            H=jnp.tile(jnp.eye(3), (N, 1, 1)), g=jnp.zeros((N, 3)), cost=jnp.zeros((N,)),
            Haa=jnp.zeros((N - 1, 3, 3)), Hab=jnp.zeros((N - 1, 3, 3)), Hbb=jnp.zeros((N - 1, 3, 3)),
            ga=jnp.zeros((N - 1, 3)), gb=jnp.zeros((N - 1, 3)), link_cost=jnp.zeros((N - 1,))),
        waiting=waiting, fingers_open=fingers_open, health=health, offset=offset_fields, border=border)


def _advance(params: Params, shape, state: WindowState, tick: Measurements, iterations: int, recovery: Recovery):
    """The smoother's tick proper, on a prepared ``tick``: returns the slot buffer (N, K) and
    the leading scalars (the fields of ``_SCALAR_FIELDS``, without the health record) after
    the tick, or as they were if the solution was rejected; whether its cost was finite ();
    whether it diverged (moved a pose further than ``recovery.max_jump_*``) (); and whether
    the tick was taken in ().

    The new tick is appended to the N slots (the new pose warm-started from the newest);
    the oldest of the N + 1 is marginalised into a prior on the next (when it holds a
    tick), and the newest N are optimised.
    """
    N = state.slots.shape[0]
    count0 = state.count
    # a window started without a pose waits for the first tag pose: its ticks until then are
    # not taken in (empty slots), and the first tag starts it (prior mean and warm start)
    waiting0 = ~state.started
    start_now = waiting0 & tick.vision_valid
    taken = ~(waiting0 & ~tick.vision_valid)
    prior_mean0 = jnp.where(start_now, tick.vision_pose, state.prior_mean)
    prior_sqrt_info0 = state.prior_sqrt_info
    poses = _append(state.poses, jnp.where(start_now, tick.vision_pose, state.poses[-1]))
    ticks = _append(state.ticks, tick)
    filled = _append(state.filled, taken)
    extended = _chain(poses, ticks, filled, N - jnp.minimum(count0, N), prior_mean0, prior_sqrt_info0, params, shape)
    # The factor groups this tick evaluates, in one batch of slots and one of links rather
    # than five separate evaluations (each costs as many XLA kernels as the whole window's):
    # the leaving slot 0 and its link (to marginalise); old slot 1, the new first slot (its
    # prior changes), the new slot and the new link (everything else is the last tick's, see
    # _shifted_terms). Residual rows do not involve the pose prior, so all come from the
    # extended chain; the quadratic part (prior, anchor) is added for each chain.
    slots = (0, 1, N) if N > 1 else (0,)
    robust = jax.vmap(extended.robust_unary_terms)(_at(poses, slots), _at(extended.unary_data, slots))
    link_ids = (0, N - 1) if N > 1 else (0,)
    links = jax.vmap(extended.binary_terms)(_at(poses, link_ids), _at(poses, [i + 1 for i in link_ids]),
                                            _at(extended.binary_data, link_ids))
    quadratic0 = extended.quadratic_unary_terms(poses[0], _index(extended.unary_data, 0))
    unary0 = (robust[0][0] + quadratic0[0], robust[1][0] + quadratic0[1])
    link0 = _index(links[:5], 0)  # (Haa, Hab, Hbb, ga, gb); its cost is not needed
    mean, sqrt_info = marginalise_oldest(unary0, link0, poses[1], filled[0])
    prior_mean = jnp.where(filled[0], mean, prior_mean0)
    prior_sqrt_info = jnp.where(filled[0], sqrt_info, prior_sqrt_info0)
    poses, ticks, filled = poses[1:], ticks[1:], filled[1:]
    count = count0 + taken
    chain = _chain(poses, ticks, filled, N - jnp.minimum(count, N), prior_mean, prior_sqrt_info, params, shape)
    if N > 1:
        terms = _shifted_terms(chain, poses, state.terms, _index(robust, 1), _index(robust, 2), _index(links, 1))
    else:
        terms = chain.terms(poses)
    result = solve_implicit(chain, poses, FixedIterations(iterations, state.damping, terms))
    damping = jnp.clip(result.damping, 1e-10, INITIAL_DAMPING)
    # The cost, at the solution, sums every factor of the window including the new prior, so
    # a NaN or inf in the poses, the prior or any residual makes it non-finite (the damping
    # is clipped, always finite). Checked before packing, so that the caller's choice
    # between this state and the old one fuses with the packing.
    finite = jnp.isfinite(result.cost)
    limit = jnp.asarray([recovery.max_jump_m, recovery.max_jump_m, recovery.max_jump_rad])
    diverged = jnp.max(jnp.abs(result.poses - poses) / limit) > 1.0
    ok = finite & ~diverged
    # a rejected tick keeps the state it started from: chosen part by part, so that the
    # choice fuses with packing the buffers (one pass over them)
    pick = lambda new, old: jax.tree.map(lambda a, b: jnp.where(ok, a, b), new, old)  # noqa: E731
    slots = _slot_buffer(pick(result.poses, state.poses), pick(ticks, state.ticks), pick(filled, state.filled),
                         pick(result.terms, state.terms))
    core = _core_scalars(pick(prior_mean, state.prior_mean), pick(prior_sqrt_info, state.prior_sqrt_info),
                         pick(count, state.count), pick(damping, state.damping), pick(~taken, ~state.started))
    return slots, core, finite, diverged, taken


def _advance_with_offset(params: Params, shape, state: WindowState, tick: Measurements, iterations: int,
                         recovery: Recovery):
    """:func:`_advance` for a window that carries the camera offset: returns its slot buffer
    and leading scalars, the offset's fields (``_OFFSET_FIELDS``, packed), and the same
    three flags.

    The unknowns are the N poses and δ, the offset's correction (a
    :class:`jaxpush.solvers.bordered.BorderedChain`: every tag seen through δ); the joint
    prior on (oldest filled pose, δ) replaces the pose prior; the pose that leaves is folded
    into the joint prior on the next pose and δ
    (:func:`jaxpush.solvers.offset_prior.marginalise_oldest_with_offset`), so δ is never
    marginalised; δ's steps pass the observability guard (``OBSERVABLE_RATIO``). The state's
    terms are at its poses and δ, so, shifted by one, they are the new window's but for the
    new slot and link (the leaving slot's are what marginalisation takes).
    """
    N = state.slots.shape[0]
    count0 = state.count
    waiting0 = ~state.started
    start_now = waiting0 & tick.vision_valid
    taken = ~(waiting0 & ~tick.vision_valid)
    d, old_slots = state._offset_fields(), state._slots()
    delta = d["offset"]
    # the first tag starts the window: its pose seen through δ, and the joint prior from it
    _, offset_sqrt_info = offset_marginal(d["joint_mean"], d["joint_sqrt_info"])
    started_mean, started_sqrt_info = start_prior(tick.vision_pose, params.initial.sqrt_info, delta,
                                                  offset_sqrt_info, True)
    joint_mean = jnp.where(start_now, started_mean, d["joint_mean"])
    joint_sqrt_info = jnp.where(start_now, started_sqrt_info, d["joint_sqrt_info"])
    poses = _append(state.poses, jnp.where(start_now, compose(delta, tick.vision_pose), state.poses[-1]))
    ticks = _append(state.ticks, tick)
    filled = _append(state.filled, taken)
    no_prior = (-1, jnp.zeros(3), jnp.zeros((3, 3)))  # the joint prior stands in for the pose prior
    extended = BorderedChain(_chain(poses, ticks, filled, *no_prior, params, shape), joint_mean, joint_sqrt_info,
                             border_factors=TAG_FACTORS)
    new_slot, new_border = extended.slot_terms(poses[N], _index(extended.chain.unary_data, N), delta)
    new_link = extended.chain.binary_terms(poses[N - 1], poses[N], _index(extended.chain.binary_data, N - 1))
    old = state.terms
    old_border = (old_slots["E"], old_slots["C"], old_slots["h"])
    old_links = (old.Haa, old.Hab, old.Hbb, old.ga, old.gb, old.link_cost)
    # the leaving slot 0 carries the joint prior whenever it holds a tick (the window is full)
    link0 = new_link[:5] if N == 1 else tuple(a[0] for a in old_links[:5])
    mean, sqrt_info = marginalise_oldest_with_offset((old.H[0], old.g[0]), tuple(a[0] for a in old_border), link0,
                                                     (joint_mean, joint_sqrt_info), poses[0], poses[1], delta, filled[0])
    joint_mean = jnp.where(filled[0], mean, joint_mean)
    joint_sqrt_info = jnp.where(filled[0], sqrt_info, joint_sqrt_info)
    poses, ticks, filled = poses[1:], ticks[1:], filled[1:]
    count = count0 + taken
    chain = _chain(poses, ticks, filled, *no_prior, params, shape)
    bordered = BorderedChain(chain, joint_mean, joint_sqrt_info, joint_slot=jnp.minimum(N - jnp.minimum(count, N), N - 1),
                             reference_sqrt_info=d["offset_reference"], min_ratio=OBSERVABLE_RATIO,
                             border_factors=TAG_FACTORS)
    start_terms = None
    if N > 1:
        def shifted(old, new):
            return jnp.concatenate([old[1:], new[None]])

        chain_terms = ChainTerms(*(shifted(o, n) for o, n in zip((old.H, old.g, old.cost) + old_links,
                                                                  tuple(new_slot) + tuple(new_link))))
        start_terms = bordered.with_prior((poses, delta), chain_terms,
                                          *(shifted(o, n) for o, n in zip(old_border, new_border)))
    result = fixed_iterations(bordered, (poses, delta), state.damping, iterations, start_terms)
    new_poses, new_delta = result.poses
    damping = jnp.clip(result.damping, 1e-10, INITIAL_DAMPING)
    finite = jnp.isfinite(result.cost)
    limit = jnp.asarray([recovery.max_jump_m, recovery.max_jump_m, recovery.max_jump_rad])
    diverged = jnp.max(jnp.abs(new_poses - poses) / limit) > 1.0
    ok = finite & ~diverged
    pick = lambda new, old: jax.tree.map(lambda a, b: jnp.where(ok, a, b), new, old)  # noqa: E731
    terms = result.terms
    slots = _slot_buffer(pick(new_poses, state.poses), pick(ticks, state.ticks), pick(filled, state.filled),
                         pick(terms.chain, old), pick((terms.E, terms.C, terms.h), old_border))
    core = _core_scalars(state.prior_mean, state.prior_sqrt_info, pick(count, state.count), pick(damping, state.damping),
                         pick(~taken, ~state.started))
    offset = _pack(_OFFSET_FIELDS, {
        "offset": pick(new_delta, delta), "correction": d["correction"], "joint_mean": pick(joint_mean, d["joint_mean"]),
        "joint_sqrt_info": pick(joint_sqrt_info, d["joint_sqrt_info"]), "offset_reference": d["offset_reference"]},
        1)[0]
    return slots, core, offset, finite, diverged, taken


def _disagreement(reference, frame, valid, started, d: dict, params: Params, recovery: Recovery):
    """Whether tag frame ``frame`` (3,) (``valid`` ()) disagrees with the estimate
    ``reference`` (3,) of its tick, the updated memory of disagreeing frames ``(count (),
    newest (3,))``, and whether it now calls for a relocalisation (see :class:`Recovery`).
    ``d``: the state's scalars (``state._scalars()``); ``started``: the window has a pose."""
    # both whitened norms in one product: the frame against the estimate, and against the
    # newest disagreeing frame (divided by √2: both are noisy)
    differences = jnp.stack([pose_difference(frame, reference),
                             pose_difference(frame, d["outlier_pose"]) / jnp.sqrt(2.0)])
    off, gap = jnp.sqrt(jnp.sum((differences @ params.vision.sqrt_info.T) ** 2, axis=-1))
    disagrees = valid & started & (off > recovery.relocalise_sigma)
    follows = (d["outlying"] > 0) & (gap <= recovery.consistency_sigma)
    count = jnp.where(disagrees, jnp.where(follows, d["outlying"] + 1, 1.0),
                      jnp.where(valid, 0.0, d["outlying"]))
    newest = jnp.where(disagrees, frame, d["outlier_pose"])
    return disagrees, count, newest, count >= recovery.relocalise_frames


@partial(jax.jit, static_argnames=("iterations", "recovery"))
def window_step(params: Params, shape, state: WindowState, tick: Measurements, iterations: int,
                recovery: Recovery = Recovery()):
    """One tick of the window smoother; returns ``(state, newest pose (3,))``. Pure and jitted.

    Sensor faults in the tick are masked and counted. The window restarts empty (waiting
    for a tag pose, this tick's if it has one) when consecutive tag frames call for a
    relocalisation or after ``recovery.reset_after`` rejected ticks in a row. Then the tick
    is taken in (:func:`_advance`) and the result checked: a solution whose cost is not
    finite (it sums every factor, so a NaN anywhere shows in it), or one that moved a pose
    further than ``recovery.max_jump_*``, is rejected, and the state the tick started from
    is kept. ``state.health`` records the
    outcome (:mod:`jaxpush.solvers.health`); the pose returned is stale when not fresh.
    """
    tick, masked = prepare(tick, params)
    d = state._scalars()
    # the gate judges the tag as the estimate sees it: through the learnt offset, when carried
    seen = compose(d["offset"], tick.vision_pose) if state.offset else tick.vision_pose
    disagrees, outlying, outlier_pose, relocalise = _disagreement(state.newest_pose, seen, tick.vision_valid,
                                                                  state.started, d, params, recovery)
    reset = d["in_a_row"] >= recovery.reset_after
    restart = relocalise | reset
    # a disagreeing frame is held out of the vision cost until it is confirmed (relocalise)
    gated = disagrees & ~relocalise
    tick = eqx.tree_at(lambda m: m.vision_valid, tick, tick.vision_valid & ~gated)

    if state.offset != (params.camera_offset_prior is not None):
        raise ValueError("window_step: the state " + ("carries" if state.offset else "does not carry") + " the camera "
                         "offset but params.camera_offset_prior is " + ("None" if state.offset else "set") +
                         ": start the window from these params (WindowEstimator.init)")

    def blank():
        return empty_state(state.slots.shape[0], state.num_fingers or 0, jnp.zeros(3), params.initial.sqrt_info,
                           waiting=True, offset=_restart_offset(state))

    # a branch, not a select: the common tick does not pay for building and choosing a blank window
    start = jax.lax.cond(restart, blank, lambda: state)
    if state.offset:
        slots, core, offset, finite, diverged, taken = _advance_with_offset(params, shape, start, tick, iterations,
                                                                            recovery)
    else:
        (slots, core, finite, diverged, taken), offset = _advance(params, shape, start, tick, iterations, recovery), None
    ok = finite & ~diverged
    started = taken  # a started window takes every tick in
    status = jnp.where(~finite, NON_FINITE, jnp.where(diverged, DIVERGED, jnp.where(
        relocalise, RELOCALISED, jnp.where(reset, RESET, jnp.where(started, OK, WAITING)))))
    fault = (status != OK) & (status != WAITING)
    # the counters of _HEALTH_FIELDS[:9] as one multiply-add, new = old · keep + add (a few
    # kernels instead of one per field): status, fresh, last_fault, rejected, in_a_row,
    # resets, relocalisations, masked, gated
    f64 = lambda *xs: jnp.stack([jnp.asarray(x, jnp.float64) for x in xs])  # noqa: E731
    rejected = ~ok
    keep = f64(0, 0, ~fault, 1, ~(ok | reset), 1, 1, 1, 1)
    add = f64(status, ok & started, jnp.where(fault, status, 0), rejected, rejected, reset, relocalise, masked, gated)
    counters = state.scalars[_CORE_WIDTH:_CORE_WIDTH + 9] * keep + add
    health = jnp.concatenate([counters, f64(jnp.where(relocalise, 0.0, outlying)), outlier_pose])
    new = WindowState(slots, jnp.concatenate([core, health] + ([] if offset is None else [offset])),
                      state.num_fingers, state.offset)
    return new, slots[-1, :3]


# what :func:`insert_tag` did with a late tag frame
TAG_PLACED, TAG_TOO_OLD, TAG_GATED, TAG_RELOCALISES = range(4)


@partial(jax.jit, static_argnames=("recovery",))
def insert_tag(params: Params, shape, state: WindowState, age, pose, recovery: Recovery = Recovery()):
    """``state`` with a late tag frame ``pose`` (3,) placed in the slot of the tick it was
    captured at, ``age`` () ticks before the newest tick in the window (0: the newest);
    returns ``(state, outcome ())``, one of :data:`TAG_PLACED`, :data:`TAG_TOO_OLD`,
    :data:`TAG_GATED` and :data:`TAG_RELOCALISES`. The next :meth:`WindowEstimator.step`
    re-optimises the whole window with a placed frame, so a frame that arrives late corrects
    the present pose as if it had come on time (to the solver's convergence).

    The frame is corrected by ``params.camera_correction`` as :func:`prepare` corrects the
    ticks, replaces a frame already in that slot, and the slot's normal-equation terms are
    rebuilt at its pose (with the camera offset on, also its blocks in the offset, and the
    gate sees the frame through the learnt offset). It is too old (the state unchanged) when the slot is outside the
    window or empty. A late frame passes the same outlier gate as one on its own tick
    (:func:`window_step`), judged against the estimate at its capture tick: a frame that
    is not finite, or disagrees by more than ``recovery.relocalise_sigma``, is gated (held
    out, counted in ``health.gated``); a disagreeing one joins the relocalisation detector's memory; when
    it is the ``recovery.relocalise_frames``-th consecutive one, the outcome is
    :data:`TAG_RELOCALISES`: the caller puts it on the next tick, whose step relocalises
    the window to it."""
    N = state.slots.shape[0]
    age = jnp.asarray(age)
    j = jnp.clip(N - 1 - age, 0, N - 1)
    pose = jnp.asarray(pose, jnp.float64)
    in_window = (age >= 0) & (age < N) & state.filled[j]
    finite = jnp.all(jnp.isfinite(pose))
    corrected = compose(params.camera_correction, jnp.where(finite, pose, 0.0))
    d = state._scalars()
    seen = compose(d["offset"], corrected) if state.offset else corrected  # as the estimate sees it
    disagrees, outlying, outlier_pose, relocalise = _disagreement(
        state.poses[j], seen, in_window & finite, state.started, d, params, recovery)
    placed = in_window & finite & ~disagrees
    gated = (disagrees & ~relocalise) | (in_window & ~finite)
    # a confirming frame is left for the next tick's step to count again (its memory one short)
    outlying = jnp.where(relocalise, d["outlying"], outlying)
    outlier_pose = jnp.where(relocalise, d["outlier_pose"], outlier_pose)
    ticks = state.ticks
    ticks = eqx.tree_at(lambda m: (m.vision_pose, m.vision_valid), ticks,
                        (ticks.vision_pose.at[j].set(jnp.where(placed, corrected, ticks.vision_pose[j])),
                         ticks.vision_valid.at[j].set(ticks.vision_valid[j] | placed)))
    # only slot j changes: its unary terms are rebuilt from a chain of that one slot (the
    # pose prior included when j is the slot that carries it; with the offset, the joint
    # prior is not in the slots' terms, and the slot's blocks in the offset are rebuilt too)
    prior_slot = N - jnp.minimum(state.count, N)
    prior = (-1, jnp.zeros(3), jnp.zeros((3, 3))) if state.offset else (prior_slot - j, state.prior_mean,
                                                                           state.prior_sqrt_info)
    slot = _chain(state.poses[j][None], jax.tree.map(lambda a: a[j][None], ticks), state.filled[j][None], *prior,
                  params, shape)
    old, border = state.terms, None
    if state.offset:
        (H, g, cost), rebuilt = BorderedChain(slot, jnp.zeros(3), jnp.eye(3), border_factors=TAG_FACTORS).slot_terms(
            state.poses[j], _index(slot.unary_data, 0), d["offset"])
        old_slots = state._slots()
        border = tuple(a.at[j].set(jnp.where(placed, b, a[j])) for a, b in zip(
            (old_slots["E"], old_slots["C"], old_slots["h"]), rebuilt))
    else:
        H, g, cost = slot.unary_terms(state.poses[j], _index(slot.unary_data, 0))
    terms = eqx.tree_at(lambda t: (t.H, t.g, t.cost), old,
                        (old.H.at[j].set(jnp.where(placed, H, old.H[j])), old.g.at[j].set(jnp.where(placed, g, old.g[j])),
                         old.cost.at[j].set(jnp.where(placed, cost, old.cost[j]))))
    slots = _slot_buffer(state.poses, ticks, state.filled, terms, border)
    health = dict(_unpack(_HEALTH_FIELDS, state.scalars[None, _CORE_WIDTH:]))
    health["gated"] = health["gated"] + gated
    health["outlying"], health["outlier_pose"] = outlying[None], outlier_pose[None]
    scalars = jnp.concatenate([state.scalars[:_CORE_WIDTH], _pack(_HEALTH_FIELDS, health, 1)[0],
                               state.scalars[_CORE_WIDTH + _HEALTH_WIDTH:]])
    outcome = jnp.where(placed, TAG_PLACED, jnp.where(~in_window, TAG_TOO_OLD,
                                                      jnp.where(relocalise, TAG_RELOCALISES, TAG_GATED)))
    return WindowState(slots, scalars, state.num_fingers, state.offset), outcome


def host_health(state: WindowState) -> dict:
    """The state's health record (:class:`jaxpush.solvers.health.Health` fields) and
    ``started`` as Python values, from one device-to-host copy of its scalars: what a live
    loop reads every tick (:attr:`WindowState.health` runs a JAX operation per field, which
    costs milliseconds outside ``jit``)."""
    row, values, col = np.asarray(state.scalars), {}, 0
    for name, shape in _SCALAR_FIELDS + _HEALTH_FIELDS:
        width = int(np.prod(shape, dtype=int))
        values[name] = row[col:col + width]
        col += width
    out = {name: int(values[name][0]) for name in ("status", "last_fault", "rejected", "in_a_row", "resets",
                                                   "relocalisations", "masked", "gated")}
    return {"status": out.pop("status"), "fresh": bool(values["fresh"][0] > 0.5), **out,
            "started": bool(values["waiting"][0] < 0.5)}


def pack_leaves(tree) -> tuple[jax.Array, object, tuple]:
    """``tree``'s float64 leaves in one flat buffer, with the tree definition and the leaves'
    shapes (both static) that :func:`unpack_leaves` needs to rebuild it."""
    leaves, structure = jax.tree_util.tree_flatten(tree)
    buffer = jnp.concatenate([jnp.ravel(jnp.asarray(leaf, jnp.float64)) for leaf in leaves])
    return buffer, structure, tuple(tuple(np.shape(leaf)) for leaf in leaves)


def unpack_leaves(buffer, structure, shapes):
    """The inverse of :func:`pack_leaves`."""
    leaves, col = [], 0
    for shape in shapes:
        width = int(np.prod(shape, dtype=int))
        leaves.append(jnp.reshape(buffer[col:col + width], shape))
        col += width
    return jax.tree_util.tree_unflatten(structure, leaves)


@partial(jax.jit, static_argnames=("structure", "shapes", "iterations", "recovery", "covariance"))
def window_step_from_leaves(buffer, structure, shapes, state: WindowState, tick: Measurements, iterations: int,
                            recovery: Recovery = Recovery(), covariance: bool = False):
    """:func:`window_step` with ``(params, shape)`` given as one buffer of their leaves
    (:func:`pack_leaves`), what :meth:`WindowEstimator.step` calls: one array crossing the
    jit boundary instead of sixteen, and no flattening of the nested parameter modules, on
    every tick. With ``covariance``, also the newest pose's marginal covariance (3, 3) after
    the step, from the same program (no second call that assembles the terms again)."""
    params, shape = unpack_leaves(buffer, structure, shapes)
    state, pose = window_step(params, shape, state, tick, iterations, recovery)
    return (state, pose, _newest_covariance(state)) if covariance else (state, pose)


def _shifted_terms(chain: PoseChain, poses, previous: ChainTerms, first_robust, newest_robust, newest_link):
    """``chain.terms(poses)`` (N ≥ 2 slots) from the previous tick's terms, shifted by one:
    every slot but the first (whose prior may have changed) and the newest, and every link
    but the newest, are unchanged by the shift. The caller supplies the robust unary terms
    ``(H, g, cost)`` of the first and the newest slot and the newest link's terms; this adds
    the quadratic part (prior, anchor) of those two slots."""
    first_q = chain.quadratic_unary_terms(poses[0], _index(chain.unary_data, 0))
    newest_q = chain.quadratic_unary_terms(poses[-1], _index(chain.unary_data, -1))
    first = [r + q for r, q in zip(first_robust, first_q)]
    newest = [r + q for r, q in zip(newest_robust, newest_q)]

    def shifted(old, new):
        return jnp.concatenate([old[1:], new[None]])

    H, g, c = (shifted(o, n).at[0].set(f) for o, n, f in zip((previous.H, previous.g, previous.cost), newest, first))
    links = (previous.Haa, previous.Hab, previous.Hbb, previous.ga, previous.gb, previous.link_cost)
    return ChainTerms(H, g, c, *(shifted(o, n) for o, n in zip(links, newest_link)))


class WindowEstimator:
    """Fixed-window Levenberg–Marquardt smoother (``docs/design.md``, "Estimators").

    ``est = WindowEstimator(shape, params, size=200, iterations=2)``;
    ``state = est.init(pose0)``; ``state, pose = est.step(state, meas[t])`` once per tick;
    ``est.run(meas)`` scans the same step over a log and returns a :class:`jaxpush.Solution`
    (``.poses`` (T, 3), ``.health``). The number of
    fingers comes from the first tick (or ``init(..., num_fingers=F)``). Differentiable
    w.r.t. ``params`` and measurements (implicit function theorem at each window solution)
    and ``vmap``-able.

    ``pose0=None`` starts at the first valid tag pose: in :meth:`run`, the log's first one
    (and the ticks before it are estimated from the prior there, as :func:`jaxpush.smooth`
    and :func:`jaxpush.ekf` do); from :meth:`init`, live, the window waits for it: ticks
    before it are not taken in, ``state.started`` is False and the pose returned is a
    placeholder (zeros) until then.

    **Health.** The step never freezes and never passes a stale pose off as fresh: it masks
    sensor faults, rejects a broken solve (keeping the last good state), restarts after
    ``recovery.reset_after`` rejected ticks in a row, and relocalises to consecutive tag
    frames that agree with each other but not with the estimate. ``state.health`` says
    whether the pose just returned is ``fresh`` and counts the faults
    (:mod:`jaxpush.solvers.health`; ``recovery`` holds the thresholds, a :class:`Recovery`).

    The pose that leaves is marginalised at its current estimate together with the link to
    its successor. For ``size=1`` that link is the new tick's, so its stationary and motion
    factors are linearised once, at the warm start, and never again: a one-step filter that
    tracks pushes worse than ``size >= 2`` (see ``benchmarks/accuracy.py``, Table II).

    A plain class, not an ``equinox.Module``: a bound method of a Module is rebuilt as a
    pytree on every attribute access, a cost the per-tick call need not pay. The
    state it returns is a pytree (:class:`WindowState`).
    """

    __slots__ = ("_shape", "_params", "size", "iterations", "recovery", "_packed")

    def __init__(self, shape, params: Params, *, size: int = 200, iterations: int = 2,
                 recovery: Recovery = Recovery()):
        require_float64("WindowEstimator")
        for name, value in (("size", size), ("iterations", iterations)):
            if not (isinstance(value, (int, np.integer)) and not isinstance(value, bool) and value >= 1):
                raise ValueError(f"WindowEstimator: {name} must be an integer >= 1; got {value!r}")
        if not isinstance(params, Params):
            raise TypeError(f"WindowEstimator: params must be a jaxpush.Params; got {type(params).__name__}")
        if not isinstance(recovery, Recovery):
            raise TypeError(f"WindowEstimator: recovery must be a jaxpush.solvers.health.Recovery; got "
                            f"{type(recovery).__name__}")
        self._shape, self._params = shape, params
        self.size, self.iterations, self.recovery = int(size), int(iterations), recovery
        self._packed = pack_leaves((params, shape))

    @property
    def shape(self):
        """The object's :class:`jaxpush.Shape` (fixed: build a new estimator to change it)."""
        return self._shape

    @property
    def params(self) -> Params:
        """The :class:`jaxpush.Params` (fixed: build a new estimator to change them)."""
        return self._params

    def __repr__(self):
        return (f"WindowEstimator(shape={getattr(self.shape, 'name', self.shape)!r}, size={self.size}, "
                f"iterations={self.iterations})")

    def init(self, pose0=None, *, num_fingers: int | None = None) -> WindowState:
        """Empty window whose initial prior is ``pose0`` (3,) with ``params.initial``; with
        ``pose0=None`` it waits for the first valid tag pose. ``num_fingers`` None: taken from
        the first tick. With ``params.camera_offset_prior`` set the window also carries the
        camera offset, from its prior (``pose0`` is then in the robot's frame, independent of
        the camera; a window that waits starts from the first tag seen through the offset)."""
        return self._init(pose0, num_fingers, from_tag=False)

    def _init(self, pose0, num_fingers, from_tag: bool) -> WindowState:
        """:meth:`init`; ``from_tag``: ``pose0`` is a tag pose (it moves with the offset)."""
        require_float64("WindowEstimator.init")
        waiting = pose0 is None
        pose0 = jnp.zeros(3) if waiting else as_pose(pose0, "pose0", "WindowEstimator.init")
        if num_fingers is not None and not (isinstance(num_fingers, (int, np.integer)) and num_fingers >= 0):
            raise ValueError(f"WindowEstimator.init: num_fingers must be an integer >= 0; got {num_fingers!r}")
        return empty_state(self.size, 0 if num_fingers is None else int(num_fingers), pose0,
                           self.params.initial.sqrt_info, waiting, fingers_open=num_fingers is None,
                           offset=OffsetStart.from_params(self.params, from_tag and not waiting))

    def restart(self, state: WindowState) -> WindowState:
        """``state``'s window emptied, waiting for the next valid tag pose, with its health
        record kept (status ``reset``, counted in ``resets``, the pose not fresh): for a caller
        whose ticks stopped for longer than the motion model can bridge."""
        if not isinstance(state, WindowState):
            raise TypeError(f"WindowEstimator.restart: state must be a WindowState; got {type(state).__name__}")
        health = {name: value[0] for name, value in _unpack(_HEALTH_FIELDS, state.scalars[None, _CORE_WIDTH:]).items()}
        health.update(status=RESET, fresh=0.0, last_fault=RESET, resets=health["resets"] + 1, outlying=0.0)
        return empty_state(self.size, state.num_fingers or 0, jnp.zeros(3), self.params.initial.sqrt_info,
                           waiting=True, fingers_open=state.num_fingers is None, health=health,
                           offset=_restart_offset(state))

    def _with_fingers(self, state: WindowState, fingers: int) -> WindowState:
        """``state`` with its finger count fixed to ``fingers`` if still open; raises on a mismatch."""
        if state.num_fingers is not None:
            raise ValueError(f"WindowEstimator.step: the state holds {state.num_fingers} finger(s) but the tick "
                             f"has {fingers} (finger_pos {fingers} x 2): use one estimator state per finger count")
        # only init leaves the count open, so the window is still empty: start it again with
        # the same pose (or still waiting for one) and the fingers of this tick
        pose0 = state.prior_mean if bool(state.started) else None
        return self.init(pose0, num_fingers=fingers)

    def _check_step(self, state, tick):
        """Clear errors for misuse of :meth:`step` (cheap: shapes and types only)."""
        if not isinstance(state, WindowState):
            raise TypeError("WindowEstimator.step: state must be the WindowState from init() or a previous step; got "
                            + ("None (call init() first)" if state is None else type(state).__name__))
        if state.slots.shape[0] != self.size:
            raise ValueError(f"WindowEstimator.step: the state is from a window of size {state.slots.shape[0]}, this "
                             f"estimator's size is {self.size}")
        if not isinstance(tick, Measurements):
            raise TypeError(f"WindowEstimator.step: tick must be a jaxpush.Measurements tick; got {type(tick).__name__}")
        if tick.finger_pos.ndim != 2:
            raise ValueError(f"WindowEstimator.step expects one tick (finger_pos of shape (F, 2)); got "
                             f"{tick.finger_pos.shape}")
        if not jax.config.jax_enable_x64:  # (a Measurements tick is float64 whenever it is on)
            require_float64("WindowEstimator.step")
        if state.offset != (self.params.camera_offset_prior is not None):
            raise ValueError("WindowEstimator.step: the state " + ("carries" if state.offset else "does not carry")
                             + " the camera offset but this estimator's params.camera_offset_prior is "
                             + ("None" if state.offset else "set") + ": start it with this estimator's init()")

    def step(self, state: WindowState, tick: Measurements):
        """Consume one tick; returns ``(state, newest pose (3,))``. Read ``state.health.fresh``
        before acting on the pose (False while waiting and after a rejected tick)."""
        return self._step(state, tick, covariance=False)

    def step_with_covariance(self, state: WindowState, tick: Measurements):
        """:meth:`step`, also returning the newest pose's marginal covariance (3, 3) after it
        (:attr:`WindowState.newest_covariance`), computed in the same compiled call: what a
        live loop publishes every tick. Returns ``(state, pose (3,), covariance (3, 3))``."""
        return self._step(state, tick, covariance=True)

    def _step(self, state, tick, covariance: bool):
        self._check_step(state, tick)
        if state.num_fingers != tick.finger_pos.shape[0]:
            state = self._with_fingers(state, tick.finger_pos.shape[0])
        buffer, structure, shapes = self._packed
        return window_step_from_leaves(buffer, structure, shapes, state, tick, self.iterations, self.recovery,
                                       covariance)

    def run(self, meas: Measurements, pose0=None, *, covariance: bool = False) -> Solution:
        """The window over a log, as a :class:`jaxpush.Solution` (``estimator="window"``):
        ``poses`` (T, 3), one per tick of ``meas``, starting from ``pose0`` (3,) (None: the
        log's first valid tag pose); ``health``, the record after every tick (fields (T,));
        with ``covariance``, ``covariances`` (T, 3, 3), the marginal of each tick's newest
        pose (:attr:`WindowState.newest_covariance`; one more block-tridiagonal solve per
        tick); ``converged``, whether every pose is finite. With ``params.camera_offset_prior``
        set, also the offset learnt by the end of the log (``camera_offset``,
        ``camera_offset_covariance``, ``camera_offset_information``, as
        :attr:`WindowState.camera_offset` gives them) and after every tick
        (``camera_offset_track`` (T, 3))."""
        state, (poses, health, *rest) = self._run(meas, pose0, covariance=covariance)
        covariances = rest.pop(0) if covariance else None
        offset = {}
        if state.offset:
            offset = {"camera_offset": state.camera_offset, "camera_offset_covariance": state.camera_offset_covariance,
                      "camera_offset_information": state.camera_offset_information, "camera_offset_track": rest[0]}
        return Solution(poses, covariances, health, converged=jnp.all(jnp.isfinite(poses)), estimator="window",
                        **offset)

    def run_with_health(self, meas: Measurements, pose0=None) -> tuple[jax.Array, Health]:
        """``(poses (T, 3), health)``: :meth:`run`'s poses and health record as a pair."""
        return tuple(self._run(meas, pose0, covariance=False)[1][:2])

    def run_with_covariance(self, meas: Measurements, pose0=None) -> tuple[jax.Array, Health, jax.Array]:
        """``(poses (T, 3), health, covariances (T, 3, 3))``: :meth:`run` with
        ``covariance=True`` as a triple."""
        return tuple(self._run(meas, pose0, covariance=True)[1][:3])

    def _run(self, meas, pose0, covariance):
        check_log_arguments("WindowEstimator.run", meas, self.params)
        from_tag = pose0 is None
        pose0 = held_tag_poses(meas, self.params.camera_correction)[0] if from_tag else as_pose(pose0, "pose0", "WindowEstimator.run")
        state = self._init(pose0, meas.num_fingers, from_tag)
        return _run(self.params, self.shape, state, meas, self.iterations, self.recovery, covariance)


@partial(jax.jit, static_argnames=("iterations", "recovery", "covariance"))
def _run(params, shape, state, meas, iterations, recovery, covariance=False):
    def body(state, tick):
        state, pose = window_step(params, shape, state, tick, iterations, recovery)
        out = (pose, state.health) + ((_newest_covariance(state),) if covariance else ())
        return state, out + ((state.camera_offset,) if state.offset else ())

    return jax.lax.scan(body, state, meas)
