"""A small generator of pushing logs in which every contact sticks.

For sticking contact the quasi-static pusher–slider motion has a closed form (Lynch),
so this generator needs no contact-mode solver: a finger moving with velocity ``u`` at
contact point ``(x_c, y_c)`` (object frame, relative to the centroid) moves the object with

    v_x = ((c² + x_c²) u_x + x_c y_c u_y) / (c² + x_c² + y_c²)
    v_y = (x_c y_c u_x + (c² + y_c²) u_y) / (c² + x_c² + y_c²)
    ω   = (x_c v_y − y_c v_x) / c²

and the wrench on the limit surface is ``f_max · (v_x, v_y, c²ω) / ‖(v_x, v_y, cω)‖``.
Two-finger pushes are placed symmetrically about a symmetry axis through the centroid, so
the object translates with the fingers. Vision is a 30 Hz tag with the reference
covariance, a per-run bias and occlusion during parts of the pushes; fingers report
positions with noise and forces with white noise. Everything is seeded.

It makes realistic test and demo logs for the estimator; the full simulator with
sliding, separation and the paper's standard procedure is a separate piece of work.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from jaxpush.measurements import Measurements
from jaxpush.noise import covariance_from_sigmas
from jaxpush.params import DEG, MM
from jaxpush.sim.physics import GRAVITY, exp_se2, limit_surface_wrench, rot


class SyntheticLog(NamedTuple):
    """A generated log: ``measurements`` at 100 Hz, ground-truth ``truth`` (T, 3), ``t`` (T,) s."""

    measurements: Measurements
    truth: np.ndarray
    t: np.ndarray


def sticking_twist(contact_point, finger_velocity, c):
    """Object twist (v_x, v_y, ω) about the centroid for one sticking finger (Lynch's closed form).

    ``contact_point`` (2,) relative to the centroid and ``finger_velocity`` (2,) in the object
    frame (m, m/s); ``c`` the pressure constant (m). Returns (3,) in m/s and rad/s.
    """
    xc, yc = contact_point
    ux, uy = finger_velocity
    den = c**2 + xc**2 + yc**2
    vx = ((c**2 + xc**2) * ux + xc * yc * uy) / den
    vy = (xc * yc * ux + (c**2 + yc**2) * uy) / den
    return np.array([vx, vy, (xc * vy - yc * vx) / c**2])


def _contact_on_side(shape, angle, offset):
    """Boundary point (2,) and outward normal (2,) reached from direction ``angle`` at ``offset`` (m)."""
    centroid = np.asarray(shape.centroid)
    n = np.array([np.cos(angle), np.sin(angle)])
    t = np.array([-n[1], n[0]])
    far = centroid + 0.3 * n + offset * t
    q = np.asarray(shape.closest_point(far))
    normal = (far - q) / np.linalg.norm(far - q)
    return q, normal


def sticking_pushes(shape, *, num_pushes: int = 4, push_ticks: int = 150, gap_ticks: int = 40,
                    speed: float = 0.06, mass: float = 0.837, table_friction: float = 0.28,
                    finger_radius: float = 3.125 * MM, finger_spacing: float = 30 * MM,
                    vision_bias_mm: float = 5.0, occlusion: float = 0.5, force_noise: float = 0.02,
                    finger_noise_mm: float = 0.1, pose0=(0.0, 0.0, 0.0), seed: int = 0,
                    dt: float = 0.01) -> SyntheticLog:
    """A log of ``num_pushes`` pushes (alternating two-finger and one-finger) with ground truth.

    Each push approaches from 10 mm (no contact), pushes for ``push_ticks`` ticks at
    ``speed`` (m/s) and retreats; the push direction cycles around the object's four
    axis directions. Vision (30 Hz) is lost during the last ``occlusion`` fraction of
    every second push. Two fingers always; in a one-finger push the second finger is held
    20 mm away from the object. Units SI; ``dt`` is the tick (s).
    """
    rng = np.random.default_rng(seed)
    c = float(shape.pressure_constant)
    centroid = np.asarray(shape.centroid)
    f_max = table_friction * mass * GRAVITY
    vision_cov = covariance_from_sigmas([4.80 * MM, 2.69 * MM, 2.95 * DEG], {(0, 2): 0.30, (1, 2): 0.21})
    bias = np.concatenate([rng.normal(0, vision_bias_mm * MM, 2), rng.normal(0, 1.0 * DEG, 1)])

    pose = np.asarray(pose0, dtype=np.float64)
    truth, fingers, forces, occluded = [], [], [], []
    approach = 20
    for k in range(num_pushes):
        angle = np.pi + 0.5 * np.pi * (k % 4)
        two = k % 2 == 0
        offsets = [-finger_spacing / 2, finger_spacing / 2] if two else [rng.uniform(-0.3, 0.3) * finger_spacing, None]
        contacts = [None if o is None else _contact_on_side(shape, angle, o) for o in offsets]
        u = -speed * np.array([np.cos(angle), np.sin(angle)])
        u = rot(0.0 if two else rng.uniform(-0.15, 0.15)) @ u
        phases = [("in", approach), ("push", push_ticks), ("out", approach), ("wait", gap_ticks)]
        for phase, n in phases:
            for i in range(n):
                standoff = {"in": 10 * MM * (1 - i / approach), "push": 0.0,
                            "out": 10 * MM * (i + 1) / approach, "wait": 10 * MM}[phase]
                wrench = np.zeros(3)
                if phase == "push":
                    if two:
                        twist = np.array([u[0], u[1], 0.0])
                    else:
                        twist = sticking_twist(contacts[0][0] - centroid, u, c)
                    wrench = limit_surface_wrench(twist, c, f_max)
                    pose = exp_se2(pose, np.concatenate([twist[:2] - twist[2] * np.array([-centroid[1], centroid[0]]), twist[2:]]) * dt)
                R = rot(pose[2])
                tick_pos, tick_force = [], []
                for j, contact in enumerate(contacts):
                    if contact is None:
                        q, n_out = contacts[0][0], contacts[0][1]
                        tick_pos.append(pose[:2] + R @ (q + (finger_radius + 20 * MM) * n_out + 25 * MM * np.array([-n_out[1], n_out[0]])))
                        tick_force.append(np.zeros(2))
                        continue
                    q, n_out = contact
                    tick_pos.append(pose[:2] + R @ (q + (finger_radius + standoff) * n_out))
                    share = wrench[:2] / (2.0 if two else 1.0)
                    tick_force.append(-(R @ share) if phase == "push" else np.zeros(2))
                truth.append(pose.copy())
                fingers.append(tick_pos)
                forces.append(tick_force)
                occluded.append(phase == "push" and k % 2 == 1 and i >= (1 - occlusion) * n)

    T = len(truth)
    truth = np.array(truth)
    t = np.arange(T) * dt
    frame = np.floor(t * 30.0 + 1e-9)
    vision_valid = np.concatenate([[True], frame[1:] > frame[:-1]]) & ~np.array(occluded)
    vision = truth + bias + rng.multivariate_normal(np.zeros(3), vision_cov, T)
    finger_pos = np.array(fingers) + rng.normal(0, finger_noise_mm * MM, (T, 2, 2))
    finger_force = np.array(forces) + rng.normal(0, force_noise, (T, 2, 2))
    meas = Measurements(vision, vision_valid, finger_pos, finger_force)
    return SyntheticLog(meas, truth, t)
