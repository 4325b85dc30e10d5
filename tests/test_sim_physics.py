"""The quasi-static pusher–slider simulator (jaxpush.sim.physics)."""

import numpy as np
import pytest

import jaxpush
from jaxpush.sim import physics
from jaxpush.sim.sticking import sticking_twist

R_F = 3.125e-3
MU_P = 0.25
DT = 0.002


def _setup(name="rect1", c_scale=1.15, mu_table=0.28, mass=0.837):
    shape = jaxpush.shapes.get(name)
    poly = physics.Polygon.from_shape(shape)
    c = c_scale * float(shape.pressure_constant)
    return shape, poly, dict(dt=DT, c=c, f_max=mu_table * mass * physics.GRAVITY, mu_pusher=MU_P, radius=R_F)


def _straight_path(start, velocity, duration, dt=DT):
    n = int(round(duration / dt))
    start = np.asarray(start, float)
    return start[None] + (np.arange(n + 1) * dt)[:, None, None] * np.asarray(velocity, float)[None]


def test_polygon_helper_matches_shape_queries():
    for name in ("rect1", "tri1", "ellip2", "butter"):
        shape = jaxpush.shapes.get(name)
        poly = physics.Polygon.from_shape(shape)
        p = np.random.default_rng(0).uniform(-0.12, 0.12, (200, 2))
        q, sd, n = poly.query(p)
        np.testing.assert_allclose(q, np.asarray(shape.closest_point(p)), atol=1e-12)
        np.testing.assert_allclose(sd, np.asarray(shape.signed_distance(p)), atol=1e-12)
        np.testing.assert_allclose(n, np.asarray(shape.outward_normal(p)), atol=1e-9)


def test_symmetric_two_finger_push_translates_without_rotating():
    shape, poly, phys = _setup()
    start = [[-0.045 - R_F - 0.002, 0.02], [-0.045 - R_F - 0.002, -0.02]]
    fingers = _straight_path(start, [[0.06, 0.0]] * 2, 1.0)
    traj = physics.simulate(poly, np.zeros(3), fingers, **phys)
    assert traj.fallbacks == 0
    np.testing.assert_allclose(traj.pose[-1], [0.06 - 0.002, 0.0, 0.0], atol=1e-9)
    touching = traj.mode.all(axis=1)
    assert touching.mean() > 0.9 and np.all(traj.mode[touching] == physics.STICK)
    # each finger carries half of f_max, straight back
    np.testing.assert_allclose(traj.force[touching].sum(1), np.tile([-phys["f_max"], 0.0], (touching.sum(), 1)),
                               atol=1e-9)


@pytest.mark.parametrize("name,contact,u", [
    ("rect1", (-0.045, 0.012), (0.06, 0.0)),
    ("rect1", (-0.045, -0.02), (0.06, -0.006)),
    ("rect1", (0.01, 0.045), (0.004, -0.06)),
    ("tri1", (-0.04505, 0.013), (0.06, 0.003)),  # left edge; the centroid is off the origin
])
def test_single_sticking_finger_matches_lynch_closed_form(name, contact, u):
    shape, poly, phys = _setup(name)
    contact = np.asarray(contact, float)
    q, sd, normal = poly.query((contact - 0.01 * np.asarray(u) / np.linalg.norm(u))[None])
    contact, normal = q[0], normal[0]
    finger = contact + R_F * normal
    pose = np.array([0.01, -0.02, 0.3])
    Rw = physics.rot(pose[2])
    res = physics.step(poly, pose, (pose[:2] + Rw @ finger)[None], (Rw @ np.asarray(u))[None], **phys)
    assert res.mode[0] == physics.STICK
    expected = sticking_twist(contact - poly.centroid, np.asarray(u), phys["c"])
    np.testing.assert_allclose(res.twist, expected, rtol=1e-9, atol=1e-12)
    assert abs(res.twist[1] - expected[1]) < 1e-12  # v_y in particular (docs/design.md, "Simulation")
    # the force lies inside the friction cone and its wrench is on the limit surface
    f_obj = -(Rw.T @ res.force[0])
    fn, ft = -f_obj @ normal, f_obj @ np.array([normal[1], -normal[0]])
    assert fn > 0 and abs(ft) <= MU_P * fn + 1e-12
    r = contact - poly.centroid
    w = np.array([f_obj[0], f_obj[1], r[0] * f_obj[1] - r[1] * f_obj[0]])
    assert physics.limit_surface_value(w, phys["c"], phys["f_max"]) == pytest.approx(1.0, abs=1e-12)


def test_push_outside_motion_cone_slides_on_cone_edge():
    shape, poly, phys = _setup()
    finger = np.array([[-0.045 - R_F, 0.0]])
    for uy, expected in ((0.05, physics.SLIDE_LEFT), (-0.05, physics.SLIDE_RIGHT)):
        # pushing at ~40 deg from the normal through the centre: far outside the motion cone
        res = physics.step(poly, np.zeros(3), finger, np.array([[0.06, uy]]), **phys)
        f_obj = -res.force[0]
        assert res.mode[0] != physics.STICK
        assert abs(f_obj[1]) == pytest.approx(MU_P * f_obj[0], rel=1e-9)  # on the cone edge
        assert np.sign(f_obj[1]) == np.sign(uy)  # friction drags the object along the slip
        # slide_left = the finger slips to the left of its push direction (-n = +x): +y
        assert res.mode[0] == (physics.SLIDE_LEFT if uy > 0 else physics.SLIDE_RIGHT) == expected
        # the object point under the finger moves slower along y than the finger: it slips
        v_pt = res.twist[:2] + res.twist[2] * np.array([0.0, -0.045])
        assert abs(v_pt[1]) < abs(uy) - 1e-3


def test_wrench_on_limit_surface_and_dissipative_over_random_pushes():
    run, traj = jaxpush.sim.random_trajectory("tri2", "pu", seed=3, num_pushes=3)
    shape = run.shape
    poly = physics.Polygon.from_shape(shape)
    c = run.settings["true_physics"]["pressure_constant"]
    f_max = run.settings["true_physics"]["f_max"]
    moving = np.flatnonzero(traj.mode.any(axis=1))
    assert len(moving) > 300
    assert traj.fallbacks == 0
    for k in moving:
        pose_prev = traj.pose[k - 1]
        R = physics.rot(pose_prev[2])
        w = np.zeros(3)
        for i in np.flatnonzero(traj.mode[k]):
            f = R.T @ (-traj.force[k, i])  # on the object, object frame
            r = R.T @ (traj.contact_point[k, i] - pose_prev[:2]) - poly.centroid
            w += [f[0], f[1], r[0] * f[1] - r[1] * f[0]]
        assert physics.limit_surface_value(w, c, f_max) == pytest.approx(1.0, abs=1e-9)
        assert w @ traj.twist[k] >= 0.0
        # twist along the gradient of H: parallel to (f_x, f_y, m / c^2)
        g = np.array([w[0], w[1], w[2] / c**2])
        cos = g @ traj.twist[k] / (np.linalg.norm(g) * np.linalg.norm(traj.twist[k]))
        assert cos == pytest.approx(1.0, abs=1e-9)


def _offset_push(dt):
    shape, poly, phys = _setup()
    phys["dt"] = dt
    fingers = _straight_path([[-0.045 - R_F - 0.001, 0.02]], [[0.06, 0.01]], 1.2, dt)
    return physics.simulate(poly, np.zeros(3), fingers, **phys)


def test_halving_dt_changes_final_pose_little():
    coarse, fine = _offset_push(0.002), _offset_push(0.001)
    assert coarse.fallbacks == 0 and fine.fallbacks == 0
    assert abs(coarse.pose[-1, 2]) > np.radians(10)  # it turned a lot
    d_xy = np.linalg.norm(coarse.pose[-1, :2] - fine.pose[-1, :2])
    d_th = abs(coarse.pose[-1, 2] - fine.pose[-1, 2])
    # measured: 0.008 mm and 0.006 deg (2 ms -> 1 ms) after a 70 mm push that turns 38 deg
    assert d_xy < 0.05e-3
    assert d_th < np.radians(0.05)
    assert {physics.STICK, physics.SLIDE_LEFT} <= set(np.unique(coarse.mode))
