"""The pushing graph's residuals and Jacobians written again in NumPy, for the GTSAM twin.

An independent implementation, not a call into jaxpush: each function is the residual of one
factor kind of :data:`jaxpush.costs.factors.FACTORS` (``jaxpush/costs/``) with its Jacobians
with respect to the poses (x, y, θ), so that agreement between jaxpush and the twin checks
both. :data:`TWINS` maps each factor kind's name to the factors it adds at one tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

JROT = np.array([[0.0, -1.0], [1.0, 0.0]])


def wrap(angle: float) -> float:
    """Angle (rad) wrapped to [−π, π), as ``jaxpush.geometry.wrap``."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def _rt(theta: float) -> np.ndarray:
    """World-to-object rotation Rᵀ (2, 2)."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, s], [-s, c]])


def _unit(v: np.ndarray) -> np.ndarray:
    n = math.hypot(v[0], v[1])
    return v / n if n > 0.0 else np.zeros(2)


def local_jacobian(theta: float) -> np.ndarray:
    """M = ∂(x, y, θ)/∂ξ (3, 3) of the Pose2 retraction at ξ = 0."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# --------------------------------------------------------------------------- residuals
# Each returns the unwhitened residual (3,) and its Jacobians w.r.t. (x, y, θ) of the poses.

def pose_difference(pose, target):
    """Vision and pose prior: ``(x − x̄, y − ȳ, wrap(θ − θ̄))`` and ∂/∂pose = I."""
    r = np.array([pose[0] - target[0], pose[1] - target[1], wrap(pose[2] - target[2])])
    return r, np.eye(3)


def stationary(a, b):
    """Pose b in the frame of pose a; Jacobians w.r.t. a and b."""
    rt = _rt(a[2])
    xy = rt @ (b[:2] - a[:2])
    r = np.array([xy[0], xy[1], wrap(b[2] - a[2])])
    ja = np.zeros((3, 3))
    ja[:2, :2] = -rt
    ja[:2, 2] = -JROT @ xy
    ja[2, 2] = -1.0
    jb = np.zeros((3, 3))
    jb[:2, :2] = rt
    jb[2, 2] = 1.0
    return r, ja, jb


def _crossing_parity_inside(vertices: np.ndarray, p: np.ndarray) -> bool:
    x0, y0 = vertices[:, 0], vertices[:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    straddle = (y0 > p[1]) != (y1 > p[1])
    dy = np.where(straddle, y1 - y0, 1.0)
    x_cross = x0 + (p[1] - y0) * (x1 - x0) / dy
    return bool(np.sum(straddle & (p[0] < x_cross)) % 2 == 1)


def contact(pose, finger_pos, finger_force, vertices, radius):
    """``[B − A, sd(p) − r]`` in the object frame and ∂/∂pose (3, 3).

    p = Rᵀ(finger − t); B = p − r·unit(Rᵀf); A the closest boundary point (nearest edge,
    lowest index on ties); sd the signed distance (negative inside, by crossing parity).
    """
    rt = _rt(pose[2])
    p = rt @ (np.asarray(finger_pos) - pose[:2])
    b = p - radius * _unit(rt @ np.asarray(finger_force))
    starts = vertices
    edges = np.roll(vertices, -1, axis=0) - vertices
    ee = np.sum(edges * edges, axis=1)
    rel = p - starts
    t_all = np.clip(np.sum(rel * edges, axis=1) / np.where(ee > 0, ee, 1.0), 0.0, 1.0) * (ee > 0)
    d2 = np.sum((rel - t_all[:, None] * edges) ** 2, axis=1)
    i = int(np.argmin(d2))
    e, l2 = edges[i], ee[i]
    t_raw = float((p - starts[i]) @ e / l2) if l2 > 0 else 0.0
    a = starts[i] + min(max(t_raw, 0.0), 1.0) * e * (l2 > 0)
    d = p - a
    dist = math.hypot(d[0], d[1])
    sign = -1.0 if _crossing_parity_inside(vertices, p) else 1.0
    r = np.array([b[0] - a[0], b[1] - a[1], sign * dist - radius])

    D = np.outer(e, e) / l2 if (l2 > 0 and 0.0 < t_raw < 1.0) else np.zeros((2, 2))
    J = np.zeros((3, 3))
    J[:2, :2] = -(np.eye(2) - D) @ rt
    J[:2, 2] = -JROT @ b + D @ (JROT @ p)
    if dist > 1e-12:
        n = sign * d / dist
    else:
        n = np.array([e[1], -e[0]]) / math.sqrt(l2)
    J[2, :2] = -n @ rt
    J[2, 2] = -n @ (JROT @ p)
    return r, J


def gated_contact(pose, finger_pos, finger_force, vertices, radius, gate):
    """:func:`contact`, or zero residual and Jacobian while the finger is farther than ``gate``
    (m) from the boundary (``|sd − r| > gate``, as ``jaxpush.Params.contact_gate``)."""
    r, J = contact(pose, finger_pos, finger_force, vertices, radius)
    if abs(r[2]) > gate:
        return np.zeros(3), np.zeros((3, 3))
    return r, J


def near_circumcircle(pose, finger_pos, vertices, centroid, w) -> np.ndarray:
    """(F,) bool: fingers within ``w.contact_gate`` of the polygon's circumscribed circle at ``pose``."""
    radius = float(np.sqrt(np.max(np.sum((vertices - centroid) ** 2, axis=1))))
    centre = pose[:2] + _rt(pose[2]).T @ centroid
    return np.linalg.norm(np.asarray(finger_pos) - centre, axis=1) <= radius + w.finger_radius + w.contact_gate


def gated_motion(a, b, finger_pos, finger_force, in_contact, centroid, w):
    """:func:`motion` over the fingers that pass the gate; zero when none does."""
    if not np.any(in_contact):
        return np.zeros(3), np.zeros((3, 3)), np.zeros((3, 3))
    return motion(a, b, finger_pos, finger_force, in_contact, centroid, w.pressure_constant, w.finger_radius,
                  w.motion_form)


def motion(a, b, finger_pos, finger_force, in_contact, centroid, c, radius, form):
    """Motion residual between poses a = x_{k−1} and b = x_k, and its Jacobians.

    V = displacement of the centroid from a to b in the frame of a, (v_x, v_y, ω);
    W = (F_x, F_y, m): force and moment about the centroid on the object, frame of a, from
    the fingers in contact (sensed contact points B_i = p_i − r f̂_i fixed in the world).
    ``"paper"``: ``[v_x m − c²F_x ω, v_y m − c²F_y ω, 0]``; ``"safe"``: the part of
    V' = (v_x, v_y, cω) orthogonal to ĝ = unit(cF_x, cF_y, m).
    """
    cen = np.asarray(centroid)
    rt_a = _rt(a[2])
    rot_a, rot_b = rt_a.T, _rt(b[2]).T
    moved = b[:2] + rot_b @ cen - a[:2] - rot_a @ cen
    v_xy = rt_a @ moved
    V = np.array([v_xy[0], v_xy[1], wrap(b[2] - a[2])])
    rel = rt_a @ (rot_b @ cen)  # current centroid offset seen from a
    dV_da = np.zeros((3, 3))
    dV_da[:2, :2] = -rt_a
    dV_da[:2, 2] = -JROT @ (v_xy + cen)
    dV_da[2, 2] = -1.0
    dV_db = np.zeros((3, 3))
    dV_db[:2, :2] = rt_a
    dV_db[:2, 2] = JROT @ rel
    dV_db[2, 2] = 1.0

    F = np.zeros(2)
    m = 0.0
    dW_da = np.zeros((3, 3))
    for pos, force, on in zip(finger_pos, finger_force, in_contact):
        if not on:
            continue
        force = np.asarray(force)
        f_obj = -(rt_a @ force)
        world_b = np.asarray(pos) - radius * _unit(force)
        q = rt_a @ (world_b - a[:2]) - cen
        F += f_obj
        m += q[0] * f_obj[1] - q[1] * f_obj[0]
        # ∂f_obj/∂θ_a = −Jrot f_obj; ∂q/∂t_a = −Rᵀ; ∂q/∂θ_a = −Jrot (q + cen)
        df = -JROT @ f_obj
        dq_dt = -rt_a
        dq_dth = -JROT @ (q + cen)
        dW_da[:2, 2] += df
        dW_da[2, :2] += dq_dt[0] * f_obj[1] - dq_dt[1] * f_obj[0]
        dW_da[2, 2] += dq_dth[0] * f_obj[1] - dq_dth[1] * f_obj[0] + q[0] * df[1] - q[1] * df[0]

    if form == "paper":
        k2 = c * c
        r = np.array([V[0] * m - k2 * F[0] * V[2], V[1] * m - k2 * F[1] * V[2], 0.0])
        dr_dV = np.array([[m, 0.0, -k2 * F[0]], [0.0, m, -k2 * F[1]], [0.0, 0.0, 0.0]])
        dr_dW = np.array([[-k2 * V[2], 0.0, V[0]], [0.0, -k2 * V[2], V[1]], [0.0, 0.0, 0.0]])
    elif form == "safe":
        S = np.diag([1.0, 1.0, c])
        G = np.diag([c, c, 1.0])
        s = S @ V
        g = G @ np.array([F[0], F[1], m])
        gn = float(np.linalg.norm(g))
        h = g / gn if gn > 0 else np.zeros(3)
        along = h @ s
        r = s - along * h
        dr_ds = np.eye(3) - np.outer(h, h)
        dr_dg = (-(along * np.eye(3) + np.outer(h, s) - 2.0 * along * np.outer(h, h)) / gn
                 if gn > 0 else np.zeros((3, 3)))
        dr_dV, dr_dW = dr_ds @ S, dr_dg @ G
    else:
        raise ValueError(f"unknown motion form {form!r}")
    return r, dr_dV @ dV_da + dr_dW @ dW_da, dr_dV @ dV_db




# --------------------------------------------------------------------------- inputs
@dataclass(frozen=True)
class Weights:
    """The parameters of ``jaxpush.Params`` as NumPy: per noise model (``"vision"``,
    ``"contact"``, ..., ``"initial"``) its square-root information (3, 3) and Huber threshold
    (``inf`` = quadratic), and the pushing model's constants."""

    sqrt_info: dict
    huber: dict
    pressure_constant: float
    finger_radius: float
    contact_gate: float
    motion_form: str

    @classmethod
    def from_params(cls, params) -> "Weights":
        from jaxpush.params import NOISE_FIELDS

        if params.user_factors:
            names = ", ".join(repr(kind.name) for kind in params.user_factors)
            raise ValueError(f"the NumPy/GTSAM twin has twins of the built-in factor kinds only; these parameters "
                             f"have user factors ({names}) (use params.without_user_factors())")
        if params.motion_model is not None:
            raise ValueError(f"the NumPy twin implements the ellipsoidal limit surface only; these parameters "
                             f"have motion_model {type(params.motion_model).__name__} (use Params.motion_model=None)")
        if params.contact_form != "paper":
            raise ValueError(f"the NumPy/GTSAM twin has the paper contact form only; got contact_form="
                             f"{params.contact_form!r} (use Params(..., contact_form='paper'))")
        models = {name: params.noise_model(name) for name in NOISE_FIELDS}
        return cls({n: np.asarray(m.sqrt_info, np.float64) for n, m in models.items()},
                   {n: float(m.huber) for n, m in models.items()}, float(params.pressure_constant),
                   float(params.finger_radius), float(params.contact_gate), params.motion_form)


@dataclass(frozen=True)
class LogArrays:
    """A log as NumPy arrays: ``vision_pose`` (T, 3), ``vision_valid`` (T,), ``finger_pos`` and
    ``finger_force`` (T, F, 2), ``contact`` (T, F) bool (already thresholded), and the shape's
    ``vertices`` (V, 2) and ``centroid`` (2,)."""

    vision_pose: np.ndarray
    vision_valid: np.ndarray
    finger_pos: np.ndarray
    finger_force: np.ndarray
    contact: np.ndarray
    vertices: np.ndarray
    centroid: np.ndarray

    @classmethod
    def from_measurements(cls, meas, shape, contact_threshold) -> "LogArrays":
        contact = np.asarray(meas.contact_mask(contact_threshold))
        return cls(np.asarray(meas.vision_pose), np.asarray(meas.vision_valid), np.asarray(meas.finger_pos),
                   np.asarray(meas.finger_force), contact, np.asarray(shape.vertices), np.asarray(shape.centroid))


# --------------------------------------------------------------------------- the factors of one tick
# Each maker returns the factors of its kind that tick k adds, as (keys, residual function):
# ``residual(*poses) -> (r (3,), J per pose (3, 3))``, unwhitened; a factor the mask leaves
# out is not added (the pose-dependent gates return zeros instead, as jaxpush's masks do).

def vision_factors(k, log: LogArrays, w: Weights):
    if not log.vision_valid[k]:
        return []
    tag = log.vision_pose[k].copy()
    return [((k,), lambda x: pose_difference(x, tag))]


def contact_factors(k, log: LogArrays, w: Weights):
    out = []
    for f in np.flatnonzero(log.contact[k]):
        pos, force = log.finger_pos[k, f].copy(), log.finger_force[k, f].copy()
        out.append(((k,), lambda x, p=pos, fo=force: gated_contact(x, p, fo, log.vertices, w.finger_radius,
                                                                    w.contact_gate)))
    return out


def stationary_factors(k, log: LogArrays, w: Weights):
    return [((k - 1, k), stationary)]


def motion_factors(k, log: LogArrays, w: Weights):
    if not log.contact[k].any():
        return []
    pos, force, on = log.finger_pos[k].copy(), log.finger_force[k].copy(), log.contact[k].copy()
    # the motion cost's gate (jaxpush.costs.factors.motion_contact) is evaluated at pose k; a
    # far finger is dropped from the wrench, and with no finger left the factor is zero
    def residual(a, b):
        in_contact = on & near_circumcircle(b, pos, log.vertices, log.centroid, w)
        return gated_motion(a, b, pos, force, in_contact, log.centroid, w)
    return [((k - 1, k), residual)]


TWINS = {"vision": vision_factors, "contact": contact_factors, "stationary": stationary_factors,
         "motion": motion_factors}


def twin(kind_name: str):
    """The factor maker of a factor kind; ``KeyError`` naming the kind when it has no twin."""
    if kind_name not in TWINS:
        raise KeyError(f"the NumPy twin has no factor kind {kind_name!r} (it has {sorted(TWINS)}): add one to "
                       "jaxpush/peers/numpy_factors.py")
    return TWINS[kind_name]
