"""Motion cost M (paper eq. 2): Lynch's quasi-static pushing model, ellipsoidal limit surface by default.

Let V = (v_x, v_y, ω) be the displacement of the object's centre of pressure (the
polygon centroid, uniform pressure) from ``x_{t−1}`` to ``x_t``, in the frame of
``x_{t−1}``; F = Σ f_i the total force on the object and m = Σ r_i × f_i its moment about
the centroid, from the fingers in contact at tick t, in the same frame (r_i the sensed
contact points B_i = p_i − r·f̂_i; with the friction contact form, ``contact_form="friction"``
of :mod:`jaxpush.costs.contact`, the boundary points A_i closest to the finger centres). The limit surface makes the twist parallel to
(F_x, F_y, m/c²). Departures from the paper's eq. 2, ``[v_x/ω − c²F_x/m, v_y/ω − c²F_y/m]``:

- it is multiplied through by ω·m, because it divides by zero whenever the object does
  not turn or the push goes through the centre. ``"paper"`` form:
  ``[v_x·m − c²F_x·ω, v_y·m − c²F_y·ω, 0]`` (N·m², last row always 0), what the authors'
  code used;
- ``"safe"`` form: with V' = (v_x, v_y, c·ω) and ĝ = (cF_x, cF_y, m)/‖·‖, the part of V'
  orthogonal to ĝ, ``V' − (ĝ·V')ĝ`` (m). It also constrains the direction of travel of
  pushes through the centre (m → 0), where the paper form only says ω = 0;
- V, F and m are in the frame of x_{t−1} (the paper: the current frame), about the
  centroid (the paper: the object's origin): the pose the force acted on, and the point
  the limit surface is centred at.

Both forms are homogeneous in (F, m): force sign and gain errors cancel.

The limit surface is a motion model (:mod:`jaxpush.costs.motion_models`), a map from the
wrench (F_x, F_y, m) to the twist direction d; the ellipsoid's is d = (F_x, F_y, m/c²).
:func:`model_residual` evaluates both forms for any model, as the ellipsoid's residual
(c = ℓ) for the equivalent wrench (d_x, d_y, ℓ²d_ω), ℓ a characteristic length (m,
``Params.pressure_constant``); :func:`_model_linearized` adds its pose Jacobians by
``jax.jacfwd``. The ellipsoid itself runs the functions below.

:func:`motion_residual` is the reference, from :mod:`jaxpush.geometry` primitives;
:func:`_motion_linearized` the fused kernel the solvers run: the same residual with its
closed-form Jacobians with respect to both poses. Like the contact kernel, it computes the
per-link quantities as scalars (``(N,)`` arrays under ``vmap``) with the fingers unrolled,
which XLA fuses well.
"""

import jax
import jax.numpy as jnp

from jaxpush.costs._safe import computed_once, safe_unit2
from jaxpush.costs.contact import CONTACT_FORMS, _closest_on_edge, contact_points
from jaxpush.costs.motion_models import Push
from jaxpush.geometry import compose, relative, safe_unit, to_object, unrotate, wrap

MOTION_FORMS = ("paper", "safe")  # the two forms of the residual, see the module docstring


def centroid_displacement(previous, current, centroid):
    """V = (v_x, v_y, ω) (3,): the centroid's displacement from ``previous`` to ``current``
    (poses (3,)), in the frame of ``previous`` (m, m, rad); ``centroid`` (2,) object frame."""
    offset = jnp.concatenate([centroid, jnp.zeros(1, centroid.dtype)])
    return relative(compose(previous, offset), compose(current, offset))


def object_wrench(pose, finger_pos, finger_force, contact, centroid, finger_radius, points=None):
    """F (2,) (N) and m () (N·m): total force and moment about the centroid on the object, in
    the frame of ``pose``, from the fingers with ``contact`` (F,) True.

    ``finger_pos``, ``finger_force`` (F, 2), world frame: finger centres (m) and the force
    the object exerts on each finger (N), whose opposite acts on the object at ``points``
    (F, 2) (m, object frame), by default the sensed contact points B = p − r·f̂
    (:func:`jaxpush.costs.contact.contact_points`); ``centroid`` (2,) object frame (m).
    """
    on = contact[:, None].astype(finger_force.dtype)
    if points is None:
        points = to_object(pose, finger_pos - finger_radius * safe_unit(finger_force))
    points = points - centroid  # contact points − centroid
    forces = -unrotate(pose[..., None, 2], finger_force) * on  # on the object, object frame
    moment = jnp.sum(points[:, 0] * forces[:, 1] - points[:, 1] * forces[:, 0])
    return jnp.sum(forces, axis=0), moment


def motion_residual(previous, current, finger_pos, finger_force, contact, shape, c, finger_radius, form="paper",
                    contact_form="paper"):
    """M of eq. 2 between x_{t−1} = ``previous`` and x_t = ``current`` (3,): (3,) residual.

    Args:
        finger_pos, finger_force: (F, 2) at tick t, world frame (m, N).
        contact: (F,) bool, the fingers in contact at tick t.
        shape: the object's :class:`jaxpush.Shape` (its centroid is the centre of pressure).
        c: limit-surface pressure constant (m).
        finger_radius: (m).
        form: ``"paper"`` (N·m²) or ``"safe"`` (m), static; see the module docstring.
        contact_form: where the fingers push (static): ``"paper"`` at B, ``"friction"`` at A
            (:func:`jaxpush.costs.contact.contact_points`).
    """
    v_x, v_y, omega = centroid_displacement(previous, current, shape.centroid)
    force, moment = _wrench_at(previous, finger_pos, finger_force, contact, shape, finger_radius, contact_form)
    return _form_residual(v_x, v_y, omega, force, moment, c, form)


def _wrench_at(pose, finger_pos, finger_force, contact, shape, finger_radius, contact_form):
    """:func:`object_wrench` with the contact points of ``contact_form`` (static): B for
    ``"paper"``, A for ``"friction"`` (:func:`jaxpush.costs.contact.contact_points`)."""
    points = None if contact_form == "paper" else contact_points(pose, finger_pos, finger_force, shape,
                                                                  finger_radius, contact_form)
    return object_wrench(pose, finger_pos, finger_force, contact, shape.centroid, finger_radius, points)


def _form_residual(v_x, v_y, omega, force, moment, c, form):
    """The residual (3,) of ``form`` for the displacement (v_x, v_y, ω) (scalars) and the
    wrench ``force`` (2,), ``moment`` () under the ellipsoid of constant ``c`` (m)."""
    if form == "paper":
        return jnp.stack([v_x * moment - c**2 * force[0] * omega, v_y * moment - c**2 * force[1] * omega,
                          jnp.zeros_like(moment)])
    if form == "safe":
        twist = jnp.stack([v_x, v_y, c * omega])  # V'
        g_hat = safe_unit(jnp.stack([c * force[0], c * force[1], moment]))
        return twist - jnp.dot(g_hat, twist) * g_hat
    raise ValueError(f"motion form must be one of {MOTION_FORMS}; got {form!r}")


def model_residual(previous, current, finger_pos, finger_force, contact, shape, model, length, finger_radius,
                   form="paper", contact_form="paper"):
    """M between ``previous`` and ``current`` (3,) under any motion ``model``: (3,) residual.

    ``model(wrench, push)`` maps the wrench ``(F_x, F_y, m/ℓ)`` (3,) (N; frame of
    ``previous``, about the centroid) and the contact geometry (:func:`push_geometry`) to
    the direction d of the twist ``(v_x, v_y, ℓω)`` (:mod:`jaxpush.costs.motion_models`);
    ``length`` ℓ () (m) scales rotation against translation. The residual is the
    ellipsoid's (c = ℓ) for the equivalent wrench (d_x, d_y, ℓ·d_ω): paper form
    ``[ℓ(v_x d_ω − d_x·ℓω), ℓ(v_y d_ω − d_y·ℓω), 0]``, safe form ``V' − (ĝ·V')ĝ`` with
    ``V' = (v_x, v_y, ℓω)``, ``ĝ = d/‖d‖``. Other arguments as :func:`motion_residual`.
    """
    v_x, v_y, omega = centroid_displacement(previous, current, shape.centroid)
    d = model(*model_inputs(previous, finger_pos, finger_force, contact, shape, length, finger_radius, contact_form))
    return _form_residual(v_x, v_y, omega, d[:2], length * d[2], length, form)


def model_inputs(pose, finger_pos, finger_force, contact, shape, length, finger_radius, contact_form="paper"):
    """What a motion model is called with at ``pose`` (3,): the wrench ``(F_x, F_y, m/ℓ)`` (3,)
    (N; ℓ = ``length``, m) of the fingers with ``contact`` (F,) and their
    :func:`push_geometry`. Fingers as in :func:`motion_residual`."""
    force, moment = _wrench_at(pose, finger_pos, finger_force, contact, shape, finger_radius, contact_form)
    push = push_geometry(pose, finger_pos, finger_force, contact, shape, length, finger_radius, contact_form)
    return jnp.concatenate([force, (moment / length)[None]]), push


def push_geometry(pose, finger_pos, finger_force, contact, shape, length, finger_radius, contact_form="paper"):
    """The :class:`jaxpush.costs.motion_models.Push` of the fingers with ``contact`` (F,) at
    ``pose`` (3,): the points of ``contact_form`` (:func:`jaxpush.costs.contact.contact_points`)
    minus the centroid, divided by ``length`` (m); the inward normals from each finger centre
    to its closest boundary point; the forces on the object (N, object frame, 0 out of contact)."""
    on = contact[:, None].astype(finger_force.dtype)
    points = contact_points(pose, finger_pos, finger_force, shape, finger_radius, contact_form)
    centre = to_object(pose, finger_pos)
    normals = safe_unit(shape.closest_point(centre) - centre)
    forces = -unrotate(pose[..., None, 2], finger_force) * on
    return Push((points - shape.centroid) / length, normals, forces, jnp.asarray(length, finger_force.dtype))


def _model_linearized(previous, current, finger_pos, finger_force, contact, shape, model, length,
                      finger_radius, form="paper", contact_form="paper"):
    """:func:`model_residual` and its Jacobians with respect to both poses (3, 3) by ``jax.jacfwd``:
    ``(r, J_prev, J_cur)`` as :func:`_motion_linearized` returns them."""
    def residual(a, b):
        return model_residual(a, b, finger_pos, finger_force, contact, shape, model, length, finger_radius, form,
                              contact_form)

    J_prev, J_cur = jax.jacfwd(residual, argnums=(0, 1))(previous, current)
    return residual(previous, current), J_prev, J_cur


def _wrench(cos, sin, pose, finger_pos, finger_force, contact, centroid, finger_radius):
    """Force (F_x, F_y) (N) and moment m (N·m) on the object about its centroid, frame of ``pose``.

    Scalars; ``cos``, ``sin`` of the pose angle; fingers as in :func:`object_wrench`
    (which computes the same from geometry primitives).
    """
    on = contact.astype(finger_force.dtype)
    force_x = force_y = moment = jnp.zeros((), finger_force.dtype)
    for i in range(finger_pos.shape[0]):  # few fingers: unrolled
        fx, fy = finger_force[i, 0], finger_force[i, 1]
        # force on the object, −Rᵀf, in the object frame (zero for a finger out of contact)
        fo_x, fo_y = -(cos * fx + sin * fy) * on[i], -(cos * fy - sin * fx) * on[i]
        # sensed contact point B = p − r f̂ (world), in the object frame, relative to the centroid
        unit_x, unit_y = safe_unit2(fx, fy)
        b_x = finger_pos[i, 0] - finger_radius * unit_x - pose[0]
        b_y = finger_pos[i, 1] - finger_radius * unit_y - pose[1]
        q_x, q_y = (cos * b_x + sin * b_y) - centroid[0], (cos * b_y - sin * b_x) - centroid[1]
        force_x, force_y, moment = force_x + fo_x, force_y + fo_y, moment + (q_x * fo_y - q_y * fo_x)
    return force_x, force_y, moment


def _friction_wrench(cos, sin, pose, finger_pos, finger_force, contact, centroid, vertices):
    """As :func:`_wrench` with the fingers pushing at A, the boundary point (of ``vertices``
    (E, 2)) closest to each finger centre: ``(F_x, F_y, m, dm)``, with ``dm`` = ∂m/∂pose
    (3 scalars: N·m/m, N·m/m, N·m/rad).

    Per finger, with q = A − centroid, f_o the force on the object and D = êêᵀ (0 when p
    projects onto a vertex): ∂A/∂pose = D ∂p/∂pose (∂p/∂t = −Rᵀ, ∂p/∂θ = (p_y, −p_x)), and
    ∂f_o/∂θ = (f_o,y, −f_o,x), so ∂m = ∂A × f_o − [0, 0, q·f_o].
    """
    on = contact.astype(finger_force.dtype)
    force_x = force_y = moment = dm_x = dm_y = dm_t = jnp.zeros((), finger_force.dtype)
    for i in range(finger_pos.shape[0]):  # few fingers: unrolled
        fx, fy = finger_force[i, 0], finger_force[i, 1]
        fo_x, fo_y = -(cos * fx + sin * fy) * on[i], -(cos * fy - sin * fx) * on[i]
        rel_x, rel_y = finger_pos[i, 0] - pose[0], finger_pos[i, 1] - pose[1]
        p_x, p_y = cos * rel_x + sin * rel_y, cos * rel_y - sin * rel_x
        a_x, a_y, edge_x, edge_y, length2, t_raw = _closest_on_edge(vertices, p_x, p_y)
        q_x, q_y = a_x - centroid[0], a_y - centroid[1]
        interior = (length2 > 0.0) & (t_raw > 0.0) & (t_raw < 1.0)
        inv = jnp.where(interior, 1.0 / jnp.where(interior, length2, 1.0), 0.0)
        # s = D (f_o,y, −f_o,x): ∂A·u × f_o = u·s for a displacement u of p
        along = (edge_x * fo_y - edge_y * fo_x) * inv
        s_x, s_y = edge_x * along, edge_y * along
        force_x, force_y, moment = force_x + fo_x, force_y + fo_y, moment + (q_x * fo_y - q_y * fo_x)
        dm_x = dm_x + (sin * s_y - cos * s_x)
        dm_y = dm_y - (sin * s_x + cos * s_y)
        dm_t = dm_t + (p_y * s_x - p_x * s_y) - (q_x * fo_x + q_y * fo_y)
    return force_x, force_y, moment, (dm_x, dm_y, dm_t)


def _displacement(cos_a, sin_a, cos_b, sin_b, previous, current, centroid):
    """Centroid displacement (v_x, v_y, ω) from ``previous`` to ``current`` in the frame of ``previous``,
    and R(θ_b − θ_a)·centroid (2 scalars, m), the current centroid offset seen from ``previous``."""
    c_x, c_y = centroid[0], centroid[1]
    rot_b_x, rot_b_y = cos_b * c_x - sin_b * c_y, sin_b * c_x + cos_b * c_y
    rot_a_x, rot_a_y = cos_a * c_x - sin_a * c_y, sin_a * c_x + cos_a * c_y
    moved_x = current[0] + rot_b_x - previous[0] - rot_a_x
    moved_y = current[1] + rot_b_y - previous[1] - rot_a_y
    v_x, v_y = cos_a * moved_x + sin_a * moved_y, cos_a * moved_y - sin_a * moved_x
    rel_x, rel_y = cos_a * rot_b_x + sin_a * rot_b_y, cos_a * rot_b_y - sin_a * rot_b_x
    return v_x, v_y, wrap(current[2] - previous[2]), rel_x, rel_y


def _motion_terms(previous, current, finger_pos, finger_force, contact, centroid, c, finger_radius, form,
                  contact_form="paper", vertices=None):
    """Residual (3,) of :func:`motion_residual` (fused) and, as nested tuples of scalars, its partial
    derivatives ∂r/∂V (3×3) and ∂r/∂(F_x, F_y, m) (3×3), plus the scalars the pose
    derivatives of V, F and m need: (residual, dr_dv, dr_dw, cos_a, sin_a, v, rel, wrench, dm),
    ``dm`` = ∂m/∂previous (3 scalars) for the friction contact form, None for the paper's."""
    cos_a, sin_a, cos_b, sin_b = computed_once(jnp.cos(previous[2]), jnp.sin(previous[2]),
                                                jnp.cos(current[2]), jnp.sin(current[2]))
    dm = None
    if contact_form == "friction":
        force_x, force_y, moment, dm = _friction_wrench(cos_a, sin_a, previous, finger_pos, finger_force, contact,
                                                        centroid, vertices)
        force_x, force_y, moment, *dm = computed_once(force_x, force_y, moment, *dm)
    elif contact_form == "paper":
        # computed once (see jaxpush.costs._safe.computed_once) rather than again in each of the three outputs' fusions
        force_x, force_y, moment = computed_once(*_wrench(cos_a, sin_a, previous, finger_pos, finger_force, contact,
                                                           centroid, finger_radius))
    else:
        raise ValueError(f"contact form must be one of {CONTACT_FORMS}; got {contact_form!r}")
    v_x, v_y, v_w, rel_x, rel_y = _displacement(cos_a, sin_a, cos_b, sin_b, previous, current, centroid)
    k2 = c**2
    if form == "paper":
        cf_x, cf_y = k2 * force_x, k2 * force_y
        residual = jnp.stack([v_x * moment - cf_x * v_w, v_y * moment - cf_y * v_w, jnp.zeros_like(moment)])
        dr_dv = ((moment, 0.0, -cf_x), (0.0, moment, -cf_y), (0.0, 0.0, 0.0))
        dr_dw = ((-k2 * v_w, 0.0, v_x), (0.0, -k2 * v_w, v_y), (0.0, 0.0, 0.0))
    elif form == "safe":
        s_x, s_y, s_w = v_x, v_y, c * v_w  # V'
        g = (c * force_x, c * force_y, moment)
        g2 = g[0] * g[0] + g[1] * g[1] + g[2] * g[2]
        g_ok = g2 > 0.0  # no finger in contact: ĝ = 0, residual V', finite derivatives
        g_norm = jnp.where(g_ok, jnp.sqrt(jnp.where(g_ok, g2, 1.0)), 0.0)
        g_div = jnp.where(g_ok, g_norm, 1.0)
        h = tuple(gi / g_div for gi in g)  # ĝ
        along = h[0] * s_x + h[1] * s_y + h[2] * s_w  # ĝ·V'
        s = (s_x, s_y, s_w)
        residual = jnp.stack([s[i] - along * h[i] for i in range(3)])
        # ∂r/∂V' = I − ĝĝᵀ; ∂r/∂g = −(1/‖g‖)[(ĝ·V')I + ĝV'ᵀ − 2(ĝ·V')ĝĝᵀ] (0 when g = 0, as ĝ = 0)
        proj = tuple(tuple(float(i == j) - h[i] * h[j] for j in range(3)) for i in range(3))
        inv = 1.0 / g_div
        dr_dg = tuple(tuple(-inv * (along * float(i == j) + h[i] * s[j] - 2.0 * along * h[i] * h[j])
                            for j in range(3)) for i in range(3))
        dr_dv = tuple((row[0], row[1], c * row[2]) for row in proj)  # V' = diag(1, 1, c) V
        dr_dw = tuple((row[0] * c, row[1] * c, row[2]) for row in dr_dg)  # g = diag(c, c, 1) (F, m)
    else:
        raise ValueError(f"motion form must be one of {MOTION_FORMS}; got {form!r}")
    return (residual, dr_dv, dr_dw, cos_a, sin_a, (v_x, v_y, v_w), (rel_x, rel_y), (force_x, force_y, moment), dm)


def _matmul(a, b):
    """Product of 3×3 matrices given as nested tuples of scalars (Python 0.0 entries are skipped)."""
    def dot(row, col):
        terms = [x * y for x, y in zip(row, col) if not (isinstance(x, float) and x == 0.0)
                 and not (isinstance(y, float) and y == 0.0)]
        return sum(terms[1:], terms[0]) if terms else 0.0
    cols = tuple(zip(*b))
    return tuple(tuple(dot(row, col) for col in cols) for row in a)


def _add(a, b):
    """Sum of two 3×3 nested-tuple matrices."""
    return tuple(tuple(x + y for x, y in zip(ra, rb)) for ra, rb in zip(a, b))


def _as_array(m, like):
    """(3, 3) array from a nested tuple of scalars (Python floats broadcast like ``like``)."""
    return jnp.stack([jnp.stack([jnp.broadcast_to(jnp.asarray(x, like.dtype), like.shape) for x in row])
                      for row in m])


def _motion_linearized(previous, current, finger_pos, finger_force, contact, centroid, c, finger_radius,
                       form="paper", contact_form="paper", vertices=None):
    """:func:`motion_residual` and its closed-form Jacobians with respect to both poses (fused).

    Arguments as :func:`motion_residual`, with the shape's ``centroid`` (2,) (m, object frame)
    instead of the shape: poses ``previous`` = x_{t−1} and ``current`` = x_t (3,) (m, m, rad);
    fingers (F, 2) at tick t (m, N, world frame), ``contact`` (F,), ``c`` (m),
    ``finger_radius`` (m), ``form`` (static); ``contact_form`` (static) ``"friction"`` puts the
    fingers' push at A on the polygon ``vertices`` (E, 2) (m, object frame) rather than at B.

    Returns:
        ``(r, J_prev, J_cur)``: ``r`` (3,) as :func:`motion_residual` (N·m² for ``"paper"``, m for
        ``"safe"``); ``J_prev`` = ∂r/∂previous and ``J_cur`` = ∂r/∂current (3, 3), columns
        (x, y, θ), per m and per rad.

    Chain rule through V, F and m, with a = previous, b = current, Jrot = [[0, −1], [1, 0]]:
    ∂V_xy/∂t_b = R_aᵀ, ∂V_xy/∂θ_b = Jrot R(θ_b − θ_a) cen, ∂V_xy/∂t_a = −R_aᵀ,
    ∂V_xy/∂θ_a = −Jrot (V_xy + cen), ∂ω/∂θ_b = 1 = −∂ω/∂θ_a; only a moves the wrench:
    ∂F/∂t_a = 0, ∂F/∂θ_a = −Jrot F, ∂m/∂t_a = −(R_aᵀe_x × F, R_aᵀe_y × F), ∂m/∂θ_a = cen·F
    (the sensed contact points are fixed in the world; for the friction form ∂m/∂x_a is
    :func:`_friction_wrench`'s, as A moves with the pose). With no finger in contact the
    residual and both Jacobians are finite (the safe form's ĝ is 0 there).
    """
    residual, dr_dv, dr_dw, cos_a, sin_a, v, rel, wrench, dm = _motion_terms(
        previous, current, finger_pos, finger_force, contact, centroid, c, finger_radius, form, contact_form,
        vertices)
    (v_x, v_y, _), (rel_x, rel_y), (force_x, force_y, _) = v, rel, wrench
    c_x, c_y = centroid[0], centroid[1]
    dv_dprev = ((-cos_a, -sin_a, v_y + c_y), (sin_a, -cos_a, -(v_x + c_x)), (0.0, 0.0, -1.0))
    dv_dcur = ((cos_a, sin_a, -rel_y), (-sin_a, cos_a, rel_x), (0.0, 0.0, 1.0))
    dw_dprev = ((0.0, 0.0, force_y), (0.0, 0.0, -force_x),
                (-(cos_a * force_y + sin_a * force_x), cos_a * force_x - sin_a * force_y,
                 c_x * force_x + c_y * force_y) if dm is None else tuple(dm))
    j_prev = _add(_matmul(dr_dv, dv_dprev), _matmul(dr_dw, dw_dprev))
    j_cur = _matmul(dr_dv, dv_dcur)
    return residual, _as_array(j_prev, residual[0]), _as_array(j_cur, residual[0])
