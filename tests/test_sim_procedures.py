"""Pushing procedures and sensor models (jaxpush.sim.procedures, jaxpush.sim.sensors)."""

import json

import numpy as np
import pytest

import jaxpush
from jaxpush.sim import physics
from jaxpush.sim.procedures import standard_trajectory


@pytest.fixture(scope="module")
def standard():
    return standard_trajectory("rect1", "plywood", seed=0)


def test_standard_procedure_run_layout(standard):
    run, traj = standard
    assert isinstance(run, jaxpush.run.Run)
    T = len(run)
    assert 45.0 < run.t[-1] < 55.0
    np.testing.assert_allclose(np.diff(run.t), 0.01, atol=1e-9)
    assert run.truth.shape == (T, 3) and run.measurements.num_fingers == 2
    assert run.finger_radius == pytest.approx(3.125e-3)
    assert run.name == "standard" and run.shape.name == "rect1"
    s = json.loads(json.dumps(run.settings))  # JSON-serialisable
    assert s["seed"] == 0 and len(s["drawn"]["tag_bias"]) == 3
    assert s["model"]["c_scale"] == pytest.approx(1.15)
    assert s["true_physics"]["pressure_constant"] == pytest.approx(1.15 * float(run.shape.pressure_constant))
    # truth at the ticks is the physics trajectory
    np.testing.assert_allclose(run.truth[-1], traj.pose[-1], atol=1e-12)
    valid = np.asarray(run.measurements.vision_valid)
    assert 0.15 < valid.mean() < 0.3  # 30 Hz frames on 100 Hz ticks, less occlusion and dropouts


def test_standard_procedure_has_every_mode(standard):
    run, traj = standard
    modes = set(np.unique(traj.mode))
    assert modes == {physics.SEPARATE, physics.STICK, physics.SLIDE_LEFT, physics.SLIDE_RIGHT}
    touching = (traj.mode != physics.SEPARATE).sum(axis=1)
    assert np.sum(touching == 2) > 500 and np.sum(touching == 1) > 200  # two- and one-finger contact
    assert np.sum(touching == 0) > 0
    starts = np.sum((touching[1:] > 0) & (touching[:-1] == 0))
    assert starts >= 8  # contact is made and broken every stroke
    assert traj.fallbacks == 0
    assert run.settings["summary"]["occluded_fraction"] > 0.05


def test_fingers_never_penetrate_over_standard_procedure(standard):
    run, traj = standard
    poly = physics.Polygon.from_shape(run.shape)
    down = traj.active[:, 0]  # lifted fingers pass over the object
    assert down.mean() > 0.25
    for i in range(2):
        p_obj = np.stack([physics.to_object(pose, f[None])[0] for pose, f in zip(traj.pose, traj.fingers[:, i])])
        _, sd, _ = poly.query(p_obj)
        assert sd[down].min() >= run.finger_radius - 1e-6
        assert sd[down].min() < run.finger_radius + 1e-4  # and they do touch it
    # spot-check the NumPy helper against the Shape's own signed distance
    k = np.flatnonzero(traj.mode[:, 0])[::200]
    p_obj = np.stack([physics.to_object(traj.pose[j], traj.fingers[j, :1])[0] for j in k])
    assert np.all(np.asarray(run.shape.signed_distance(p_obj)) >= run.finger_radius - 1e-6)


def test_sensed_forces_and_contact_threshold(standard):
    run, traj = standard
    meas = run.measurements
    contact = np.asarray(meas.contact_mask(0.4))
    f_true = traj.force[np.clip(np.searchsorted(traj.t, run.t + 1e-9) - 1, 0, None)]
    true_contact = np.linalg.norm(f_true, axis=-1) > 0
    assert np.mean(contact == true_contact) > 0.97
    assert np.sum(contact[:, 0] & contact[:, 1]) > 100


def test_vision_baseline_is_in_the_papers_range(standard):
    run, _ = standard
    err = jaxpush.metrics.rmse(jaxpush.vision_baseline(run.measurements), run.truth)
    assert 8.0 < err.trans_rmse_mm < 30.0 and 2.0 < err.rot_rmse_deg < 6.0


def test_random_pushes_reproducible_and_seeded():
    a = jaxpush.sim.random_pushes("tri1", "abs", seed=5, num_pushes=2)
    b = jaxpush.sim.random_pushes("tri1", "abs", seed=5, num_pushes=2)
    c = jaxpush.sim.random_pushes("tri1", "abs", seed=6, num_pushes=2)
    for x, y in zip(jax_leaves(a.measurements), jax_leaves(b.measurements)):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(a.truth, b.truth)
    assert a.settings == b.settings
    assert not np.array_equal(np.asarray(a.measurements.finger_force), np.asarray(c.measurements.finger_force))
    assert not np.array_equal(a.truth, c.truth)
    assert np.ptp(a.truth[:, :2], axis=0).max() > 0.01  # the object was pushed
    assert a.settings["num_pushes"] == 2 and a.name == "random"


def jax_leaves(meas):
    return [np.asarray(getattr(meas, f)) for f in ("vision_pose", "vision_valid", "finger_pos", "finger_force")]


def test_sensor_seed_changes_sensors_not_physics():
    a = jaxpush.sim.random_pushes("rect1", seed=0, num_pushes=1, occlusion_enabled=False)
    b = jaxpush.sim.random_pushes("rect1", seed=0, num_pushes=1, force_noise=0.0, occlusion_enabled=False)
    np.testing.assert_array_equal(a.truth, b.truth)
    assert not np.array_equal(np.asarray(a.measurements.finger_force), np.asarray(b.measurements.finger_force))


@pytest.mark.parametrize("kwargs,error", [
    ({"not_a_setting": 1}, TypeError),
    ({"latency_s": 0.05}, TypeError),  # tag settings take the tag_ prefix
    ({"dt": 0.1}, ValueError),
    ({"c_scale": -1.0}, ValueError),
    ({"force_yaw_deg_min": 5.0, "force_yaw_deg_max": 1.0}, ValueError),
    ({"tag_dropout": 2.0}, ValueError),
    ({"speed": 0.0}, ValueError),
    ({"surface": "ice"}, ValueError),
    ({"num_pushes": 0}, ValueError),
])
def test_bad_settings_raise(kwargs, error):
    with pytest.raises(error):
        jaxpush.sim.random_pushes(**{"num_pushes": 1, **kwargs})
    if "num_pushes" not in kwargs:
        with pytest.raises(error):
            jaxpush.sim.standard_procedure(**kwargs)


def test_false_contact_bursts_are_off_by_default_and_seeded():
    run, traj = jaxpush.sim.random_trajectory("rect1", seed=1, num_pushes=1, false_contact_rate_hz=1.0,
                                              false_contact_force=2.0)
    assert run.settings["drawn"]["fingers"]["false_contact_bursts"] > 0
    f_true = traj.force[np.clip(np.searchsorted(traj.t, run.t + 1e-9) - 1, 0, None)]
    ghost = np.asarray(run.measurements.contact_mask(0.4)) & (np.linalg.norm(f_true, axis=-1) == 0)
    assert ghost.sum() > 5
    clean = jaxpush.sim.random_pushes("rect1", seed=1, num_pushes=1)
    assert clean.settings["drawn"]["fingers"]["false_contact_bursts"] == 0


def test_the_tag_bias_belongs_to_the_camera():
    """Runs with one camera seed share its extrinsic error; the tag frames are the truth seen
    through it, plus a per-run bias, noise and rare outliers."""
    from jaxpush.sim.sensors import camera_error, seen_through

    a, b = (jaxpush.sim.random_pushes("rect1", seed=s, num_pushes=1, camera_seed=7) for s in (1, 3))
    other = jaxpush.sim.random_pushes("rect1", seed=1, num_pushes=1, camera_seed=8)
    assert a.settings["drawn"]["camera"] == b.settings["drawn"]["camera"] == camera_error(7).tolist()
    assert other.settings["drawn"]["camera"] != a.settings["drawn"]["camera"]
    assert a.settings["drawn"]["tag_bias"] != b.settings["drawn"]["tag_bias"]
    for run in (a, b):
        valid = np.asarray(run.measurements.vision_valid)
        assert valid.sum() > 100
        seen = seen_through(camera_error(7), run.truth[valid])
        error = np.median(np.asarray(run.measurements.vision_pose)[valid] - seen, axis=0)
        # what is left is the per-run bias (σ 1 mm, 0.1°) and the median of the noise
        assert np.all(np.abs(error[:2]) < 4e-3) and abs(error[2]) < np.radians(1.0)
    # the same seeds and camera give the same run; the camera seed is validated
    again = jaxpush.sim.random_pushes("rect1", seed=1, num_pushes=1, camera_seed=7)
    np.testing.assert_array_equal(np.asarray(again.measurements.vision_pose), np.asarray(a.measurements.vision_pose))
    with pytest.raises(ValueError, match="camera_seed must be an integer >= 0"):
        jaxpush.sim.random_pushes("rect1", seed=1, num_pushes=1, camera_seed=-1)
