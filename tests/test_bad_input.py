"""Bad input across the library: each case gets a named error or a documented, bounded
degradation (never a silent NaN, never a frozen estimate).

The readers and the command line have their own matrix in ``tests/test_bad_input_io.py``.
"""

import dataclasses
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpush
from jaxpush.params import MM
from jaxpush.solvers.health import RELOCALISED, STATUSES, Recovery
from jaxpush.solvers.window import window_step

SIZE = 50  # a small window: the recovery bounds do not depend on its size


def _concat(a, b):
    return jax.tree.map(lambda x, y: jnp.concatenate([x, y]), a, b)


def _with(meas, **fields):
    """``meas`` with some fields replaced (checked by the constructor)."""
    kw = {name: getattr(meas, name) for name in ("vision_pose", "vision_valid", "finger_pos", "finger_force",
                                                 "contact")}
    kw.update(fields)
    return jaxpush.Measurements(**kw)


@pytest.fixture(scope="module")
def log():
    """Two random pushes (1154 ticks, 211 tag frames) and an estimator shared by the tests.
    The contact flags are filled in (as the estimators fill in absent ones), so that the
    logs the tests build with explicit flags go through the same compiled run."""
    run = jaxpush.sim.random_pushes("rect1", "plywood", seed=1, num_pushes=2)
    params = run.default_params()
    run = dataclasses.replace(run, measurements=run.measurements.with_contact(params.contact_threshold))
    est = jaxpush.WindowEstimator(run.shape, params, size=SIZE)
    clean, health = est.run_with_health(run.measurements)
    return run, params, est, np.asarray(clean), health


def _trans_err_mm(poses, truth):
    return np.linalg.norm(np.asarray(poses)[:, :2] - np.asarray(truth)[:, :2], axis=1) / MM


# ----------------------------------------------------------------------------- misuse: errors
def _arrays(T=5, F=2):
    return dict(vision_pose=np.zeros((T, 3)), vision_valid=np.ones(T, bool), finger_pos=np.zeros((T, F, 2)),
                finger_force=np.zeros((T, F, 2)))


MEASUREMENT_CASES = {
    "vision_pose one tick short": ({"vision_pose": np.zeros((4, 3))}, ValueError, "vision_pose has tick axes"),
    "vision_valid one tick short": ({"vision_valid": np.ones(4, bool)}, ValueError, "vision_valid has tick axes"),
    "finger_pos one tick long": ({"finger_pos": np.zeros((6, 2, 2))}, ValueError, "finger_pos has tick axes"),
    "finger_force one tick short": ({"finger_force": np.zeros((4, 2, 2))}, ValueError, "finger_force has tick axes"),
    "contact one tick short": ({"contact": np.ones((4, 2), bool)}, ValueError, "contact has tick axes"),
    "contact as force magnitudes": ({"contact": np.full((5, 2), 0.3)}, ValueError, "contact must be booleans"),
    "vision_valid as floats": ({"vision_valid": np.ones(5)}, ValueError, "vision_valid must be booleans"),
    "contact integers beyond 0/1": ({"contact": np.full((5, 2), 2)}, ValueError, "other than 0 and 1"),
    "vision_pose two columns": ({"vision_pose": np.zeros((5, 2))}, ValueError, r"vision_pose must have shape \(T, 3\)"),
    "finger_pos three columns": ({"finger_pos": np.zeros((5, 2, 3))}, ValueError, "finger_pos must have shape"),
    "NaN in a used tag pose": ({"vision_pose": np.where(np.arange(5)[:, None] == 2, np.nan, np.zeros((5, 3)))},
                               ValueError, "vision_pose has 3 non-finite"),
    "inf finger force": ({"finger_force": np.full((5, 2, 2), np.inf)}, ValueError, "finger_force has 20 non-finite"),
}


@pytest.mark.parametrize("case", MEASUREMENT_CASES)
def test_bad_measurements_name_the_field(case):
    fields, error, message = MEASUREMENT_CASES[case]
    with pytest.raises(error, match=message):
        jaxpush.Measurements(**{**_arrays(), **fields})


def test_integer_flags_of_zero_and_one_are_accepted():
    meas = jaxpush.Measurements(**{**_arrays(), "vision_valid": np.array([1, 0, 1, 0, 1])})
    assert meas.vision_valid.dtype == jnp.bool_ and int(meas.vision_valid.sum()) == 3


def _noise(**kw):
    return lambda p: p.replace(vision=jaxpush.NoiseModel.from_sigmas(**kw, name="vision"))


PARAM_CASES = {
    "finger radius negative": (dict(finger_radius=-1e-3), "finger_radius"),
    "finger radius in mm": (dict(finger_radius=3.125), "finger_radius.*radius in mm"),
    "pressure constant zero": (dict(pressure_constant=0.0), "pressure_constant"),
    "pressure constant in mm": (dict(pressure_constant=38.3), "pressure_constant.*in mm"),
    "contact threshold NaN": (dict(contact_threshold=np.nan), "contact_threshold"),
    "contact threshold negative": (dict(contact_threshold=-0.1), "contact_threshold"),
    "contact gate zero": (dict(contact_gate=0.0), "contact_gate"),
    "max force below the contact threshold": (dict(max_force=0.1), "max_force must exceed contact_threshold"),
    "max force zero": (dict(max_force=0.0), "max_force"),
    "threshold not a scalar": (dict(contact_threshold=np.ones(2)), r"contact_threshold must be a scalar"),
    "motion form unknown": (dict(motion_form="fast"), "motion_form"),
}


@pytest.mark.parametrize("case", PARAM_CASES)
def test_bad_params_name_the_field(case):
    fields, message = PARAM_CASES[case]
    with pytest.raises(ValueError, match=message):
        jaxpush.Params.default().replace(**fields)


@pytest.mark.parametrize("sigmas,message", [
    ([4.8e-3, -1e-3, 0.05], "vision"), ([4.8e-3, np.nan, 0.05], "vision"), ([4.8e-3, 0.0, 0.05], "vision")])
def test_bad_sigmas_name_the_cost(sigmas, message):
    with pytest.raises(ValueError, match=message):
        jaxpush.NoiseModel.from_sigmas(sigmas, name="vision")


def test_window_misuse_names_the_argument(log):
    run, params, est, _, _ = log
    meas = run.measurements
    with pytest.raises(ValueError, match="size must be an integer >= 1"):
        jaxpush.WindowEstimator(run.shape, params, size=0)
    with pytest.raises(ValueError, match="iterations must be an integer >= 1"):
        jaxpush.WindowEstimator(run.shape, params, iterations=1.5)
    with pytest.raises(TypeError, match="params must be a jaxpush.Params"):
        jaxpush.WindowEstimator(run.shape, {"vision": 1})
    with pytest.raises(TypeError, match=r"state must be .*None \(call init\(\) first\)"):
        est.step(None, meas[0])
    other = jaxpush.WindowEstimator(run.shape, params, size=SIZE + 1)
    with pytest.raises(ValueError, match=f"window of size {SIZE + 1}, this estimator's size is {SIZE}"):
        est.step(other.init(), meas[0])
    with pytest.raises(ValueError, match=r"state holds 1 finger\(s\) but the tick has 2"):
        est.step(est.init(num_fingers=1), meas[0])
    with pytest.raises(ValueError, match="expects one tick"):
        est.step(est.init(), meas[:3])
    with pytest.raises(ValueError, match=r"pose0 must be a pose of shape \(3,\)"):
        est.init(np.zeros(2))
    with pytest.raises(ValueError, match="pose0 must be finite"):
        est.init(np.array([0.0, np.nan, 0.0]))
    with pytest.raises(ValueError, match=r"pose0 must be a pose of shape \(3,\)"):
        est.run(meas, pose0=np.zeros((1, 3)))
    with pytest.raises(ValueError, match=r"T = 0"):
        est.run(meas[:0])


@pytest.mark.parametrize("call", ["smooth", "ekf", "vision_baseline"])
def test_log_estimators_reject_misuse(log, call):
    run, params, _, _, _ = log
    fn = {"smooth": lambda m, **k: jaxpush.smooth(m, run.shape, params, **k),
          "ekf": lambda m, **k: jaxpush.ekf(m, run.shape, params, **k),
          "vision_baseline": lambda m, **k: jaxpush.vision_baseline(m)}[call]
    meas = run.measurements
    with pytest.raises(ValueError, match=rf"{call}: meas is empty \(T = 0"):
        fn(meas[:0])
    with pytest.raises(ValueError, match=rf"{call}: meas must be a log of T ticks.*one tick"):
        fn(meas[0])
    with pytest.raises(ValueError, match="no valid tag pose"):
        fn(_with(meas[:20], vision_valid=np.zeros(20, bool)))
    if call != "vision_baseline":
        with pytest.raises(TypeError, match=f"{call}: params must be a jaxpush.Params"):
            {"smooth": jaxpush.smooth, "ekf": jaxpush.ekf}[call](meas, run.shape, "defaults")
        name = "init" if call == "smooth" else "pose0"
        with pytest.raises(ValueError, match=rf"{name} must .*shape \(3,\)"):
            fn(meas, **{name: np.zeros(4)})


def test_float64_turned_off_after_import_raises(log):
    run, params, est, _, _ = log
    tick, state = run.measurements[0], est.init()
    jax.config.update("jax_enable_x64", False)
    try:
        with pytest.raises(RuntimeError, match="float64 mode is off"):
            jaxpush.Measurements(**_arrays())
        with pytest.raises(RuntimeError, match="WindowEstimator.step: JAX's float64 mode is off"):
            est.step(state, tick)
        with pytest.raises(RuntimeError, match="WindowEstimator.init: JAX's float64 mode is off"):
            est.init()
        with pytest.raises(RuntimeError, match="smooth: JAX's float64 mode is off"):
            jaxpush.smooth(run.measurements, run.shape, params)
    finally:
        jax.config.update("jax_enable_x64", True)


# ----------------------------------------------------------------------------- faults: masked and counted
def _explicitly_masked(meas, params, tag_bad, finger_bad):
    """The log with the faulty entries taken out by hand, as the estimators should."""
    contact = np.asarray(meas.contact_mask(params.contact_threshold)) & ~finger_bad
    keep = ~finger_bad[..., None]
    return jaxpush.Measurements(np.where(tag_bad[:, None], 0.0, meas.vision_pose), np.asarray(meas.vision_valid) & ~tag_bad,
                                np.where(keep, meas.finger_pos, 0.0), np.where(keep, meas.finger_force, 0.0), contact)


def test_traced_nan_and_implausible_force_are_masked_like_missing_data(log):
    """NaN built inside the caller's jit (where the constructor cannot look) and force
    samples beyond Params.max_force: masked, counted, and the estimates equal those on the
    log with the same entries removed by hand, for the window, the batch smoother and the EKF."""
    run, params, est, clean, _ = log
    meas = run.measurements
    vp, ff = np.asarray(meas.vision_pose).copy(), np.asarray(meas.finger_force).copy()
    valid = np.asarray(meas.vision_valid)
    tag_bad = np.zeros(len(meas), bool)
    tag_bad[np.nonzero(valid)[0][40:43]] = True
    vp[tag_bad] = np.nan
    finger_bad = np.zeros(ff.shape[:2], bool)
    pushing = np.nonzero(np.linalg.norm(ff, axis=-1) > 1.0)
    finger_bad[pushing[0][10:14], pushing[1][10:14]] = True  # implausible spikes while pushing
    ff[finger_bad] = [2e3, 0.0]  # 2 kN: no fingertip sensor reads that
    finger_bad[pushing[0][30], pushing[1][30]] = True
    ff[pushing[0][30], pushing[1][30]] = np.nan
    contact = meas.contact_mask(params.contact_threshold)  # explicit, as by hand: one compile serves both logs
    traced = jax.jit(lambda vp, ff: jaxpush.Measurements(vp, meas.vision_valid, meas.finger_pos, ff, contact))(vp, ff)
    by_hand = _explicitly_masked(meas, params, tag_bad, finger_bad)
    expected_count = int(tag_bad.sum() + finger_bad.sum())

    poses, health = est.run_with_health(traced)
    np.testing.assert_allclose(poses, est.run(by_hand), rtol=0, atol=1e-9)
    assert int(health.masked[-1]) == expected_count and int(health.rejected[-1]) == 0
    assert np.isfinite(np.asarray(poses)).all() and bool(health.fresh[-1])

    # inside the caller's jit, where the entry checks cannot see values; the log masked by hand
    # goes through the same compiled function
    smooth = jax.jit(lambda m: jaxpush.smooth(m, run.shape, params))
    result = smooth(traced)
    assert result.status == "converged" and int(result.masked) == expected_count
    np.testing.assert_allclose(result.poses, smooth(by_hand).poses, rtol=0, atol=1e-7)
    ekf = jax.jit(lambda m: jaxpush.ekf(m, run.shape, params, pose0=run.truth[0]).poses)
    np.testing.assert_allclose(ekf(traced), ekf(by_hand), rtol=0, atol=1e-9)
    baseline = jax.jit(jaxpush.vision_baseline)
    np.testing.assert_array_equal(baseline(traced), baseline(by_hand))


@pytest.mark.parametrize("scale,unit", [(1e3, "mN passed as N"), (1e-3, "kN passed as N")])
def test_forces_off_by_orders_of_magnitude_warn_with_the_likely_unit(log, scale, unit):
    run, params, _, _, _ = log
    meas = run.measurements
    wrong = _with(meas, finger_force=np.asarray(meas.finger_force) * scale, contact=None)
    with pytest.warns(UserWarning, match=f"ekf: .*{unit}"):
        jaxpush.ekf(wrong, run.shape, params)
    with pytest.warns(UserWarning, match=f"check: .*{unit}"):
        wrong.warn_force_units(params.max_force, params.contact_threshold, "check")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the right units: no warning
        meas.warn_force_units(params.max_force, params.contact_threshold, "check")


# ----------------------------------------------------------------------------- the window never freezes
def test_window_with_unusable_parameters_never_freezes_and_recovers(log):
    """Parameters that make every solve non-finite (as a traced NaN would): each tick is
    rejected, the last good pose is returned marked stale, the window resets every
    Recovery.reset_after ticks, and with usable parameters again it restarts at the next tag
    frame and is back on track within a second."""
    run, params, est, clean, _ = log
    meas, truth = run.measurements, run.truth
    # NaN of the same dtype (not weakly typed): the bad and the good parameters share one compile
    bad = eqx.tree_at(lambda p: p.pressure_constant, params, jnp.full_like(params.pressure_constant, np.nan))
    recovery = Recovery()
    state, poses, fresh, statuses = est.init(meas.vision_pose[np.argmax(np.asarray(meas.vision_valid))],
                                             num_fingers=meas.num_fingers), [], [], []
    fault = range(300, 360)
    for t in range(len(meas)):
        p = bad if t in fault else params
        state, pose = window_step(p, run.shape, state, meas[t], est.iterations, recovery)
        poses.append(np.asarray(pose))
        fresh.append(bool(state.health.fresh))
        statuses.append(int(state.health.status))
    poses, fresh, statuses = np.array(poses), np.array(fresh), np.array(statuses)
    assert np.isfinite(poses).all()
    assert not fresh[fault.start:fault.stop].any() and fresh[fault.start - 1]
    assert {STATUSES[s] for s in statuses[fault.start:fault.stop]} == {"rejected: non-finite solution"}
    np.testing.assert_array_equal(poses[fault.start], poses[fault.start - 1])  # the last good pose, stale
    h = state.health
    assert int(h.rejected) == len(fault)
    # a reset after every reset_after rejected ticks in a row, the last on the first good tick
    assert int(h.resets) == len(fault) // recovery.reset_after
    assert STATUSES[statuses[fault.stop]] == "reset" and STATUSES[int(h.last_fault)] == "reset"
    first_tag_after = fault.stop + np.argmax(np.asarray(meas.vision_valid)[fault.stop:])
    assert fresh[first_tag_after:].all() and not fresh[fault.stop:first_tag_after].any()
    err, err_clean = _trans_err_mm(poses, truth), _trans_err_mm(clean, truth)
    back = slice(first_tag_after + 100, first_tag_after + 300)
    assert err[back].mean() <= 1.2 * err_clean[back].mean() + 1.0


def test_wrong_start_is_corrected_within_a_second_of_tag_frames(log):
    run, params, est, clean, _ = log
    tags = np.nonzero(np.asarray(run.measurements.vision_valid))[0]
    pose0 = np.asarray(run.truth[0]) + np.array([0.5, 0.0, 0.0])  # half a metre off
    poses, health = est.run_with_health(run.measurements, pose0)
    err, err_clean = _trans_err_mm(poses, run.truth), _trans_err_mm(clean, run.truth)
    one_second = tags[0] + 100
    assert int(health.relocalisations[-1]) == 1
    relocalised = int(np.argmax(np.asarray(health.status) == RELOCALISED))
    assert relocalised <= one_second and relocalised == tags[Recovery().relocalise_frames - 1]
    assert err[one_second:].max() < 30.0
    assert err[one_second:].mean() <= 1.2 * err_clean[one_second:].mean()


@pytest.mark.parametrize("frames", [1, 2, 3, 4])
def test_a_few_outlier_frames_are_gated_like_missing_frames(log, frames):
    """One to relocalise_frames - 1 wild tag frames in a row have exactly the effect of
    dropped frames (they are gated out), and are counted."""
    run, params, est, clean, _ = log
    meas = run.measurements
    tags = np.nonzero(np.asarray(meas.vision_valid))[0][60:60 + frames]
    vp = np.asarray(meas.vision_pose).copy()
    vp[tags] += [0.1, -0.05, 0.8]
    poses, health = est.run_with_health(_with(meas, vision_pose=vp))
    dropped = np.asarray(meas.vision_valid).copy()
    dropped[tags] = False
    np.testing.assert_allclose(poses, est.run(_with(meas, vision_valid=dropped)), rtol=0, atol=1e-9)
    assert int(health.gated[-1]) == frames and int(health.relocalisations[-1]) == 0


def test_object_moved_by_hand_is_followed_within_a_second(log):
    """The object is picked up while no finger touches it and put down 10 cm and 30 degrees
    away: consistent tag frames relocalise the window within a second of the first one."""
    run, params, est, _, _ = log
    other = jaxpush.sim.random_pushes("rect1", "plywood", seed=2, num_pushes=2,
                                      pose0=tuple(np.asarray(run.truth[-1]) + [0.1, 0.0, 0.5]))
    T0 = len(run.measurements)
    # its first T0 of 1225 ticks, flags filled in as in the fixture: the run of it alone is the fixture's compile
    other_meas, other_truth = other.measurements.with_contact(params.contact_threshold)[:T0], other.truth[:T0]
    meas, truth = _concat(run.measurements, other_meas), np.concatenate([run.truth, other_truth])
    assert not np.asarray(meas.contact_mask(params.contact_threshold))[T0 - 50:T0 + 50].any()  # nothing touches
    poses, health = est.run_with_health(meas)
    first_tag = T0 + int(np.argmax(np.asarray(meas.vision_valid)[T0:]))
    err = _trans_err_mm(poses, truth)
    assert err[first_tag - 1] > 50.0  # the jump, not yet seen
    assert int(health.relocalisations[first_tag + 100]) == 1
    assert err[first_tag + 100:first_tag + 300].max() < 25.0
    clean_other = _trans_err_mm(est.run(other_meas), other_truth)
    k = first_tag - T0
    assert err[first_tag + 100:].mean() <= 1.2 * clean_other[k + 100:].mean() + 1.0
