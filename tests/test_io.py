"""The MIT pushing dataset reader and its sensor-health checks, on real recordings.

The data live outside the repository, in ``../shared/data`` (see its README) or the folder
named by ``$JAXPUSH_DATA``; a missing folder fails these tests rather than skipping them.
"""

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

import jaxpush
import jaxpush.io as jio
from jaxpush.io import SensorFault, SensorFaultWarning

DATA = jio.mitpush_dir()  # $JAXPUSH_DATA/mit-push/abs, else ../shared/data/mit-push/abs beside the checkout
HEX = "motion_surface=abs_shape=hex_a=0_v=50_i=4.000_s=0.700_t=-0.349.h5"
ELLIP3_WRAP = "motion_surface=abs_shape=ellip3_a=0_v=75_i=0.000_s=0.800_t=0.000.h5"  # yaw crosses +-pi
RECT1 = "motion_surface=abs_shape=rect1_a=0_v=75_i=2.000_s=0.800_t=0.349.h5"


def data_file(name: str) -> Path:
    path = DATA / name.split("shape=")[1].split("_")[0] / name
    if not path.is_file():
        pytest.fail(f"reference recording missing: {path} (the tests read ../shared/data, or the folder "
                    "named by JAXPUSH_DATA; see its README)")
    return path


@pytest.fixture(scope="module")
def hex_run():
    return jio.read_mitpush(data_file(HEX))


@pytest.fixture(scope="module")
def hex_raw():
    return jio.load_mitpush_arrays(data_file(HEX))


def write_h5(path, arrays):
    with h5py.File(path, "w") as f:
        for k, a in arrays.items():
            f[k] = np.asarray(a, np.float64)
    return path


def modified(tmp_path, raw, fmt="h5", **changes):
    """A copy of a recording with some arrays replaced, written into tmp_path under the hex name."""
    arrays = {k: np.array(v) for k, v in raw.items()}
    arrays.update(changes)
    path = tmp_path / HEX.replace(".h5", "." + fmt)
    return write_h5(path, arrays) if fmt == "h5" else jio.write_mitpush_json(arrays, path)


# --------------------------------------------------------------------------- reading
def test_data_folder_present():
    if not DATA.is_dir():
        pytest.fail(f"reference data folder missing: {DATA} (set JAXPUSH_DATA to the folder holding mit-push/)")
    assert len(jio.mitpush_files(DATA)) == 50


def test_reader_shapes_rate_and_settings(hex_run, hex_raw):
    run, m = hex_run, hex_run.measurements
    T = len(run)
    assert T > 100
    assert m.finger_pos.shape == (T, 1, 2) and m.finger_force.shape == (T, 1, 2)
    assert m.vision_pose.shape == (T, 3) and m.vision_valid.shape == (T,)
    assert run.truth.shape == (T, 3) and run.t.shape == (T,)
    assert run.t[0] == 0.0
    np.testing.assert_allclose(np.diff(run.t), 0.01, atol=1e-12)
    assert run.shape.name == "hex"
    assert run.finger_radius == pytest.approx(4.75e-3)
    params = run.default_params()
    assert float(params.finger_radius) == pytest.approx(4.75e-3)
    assert float(params.pressure_constant) == pytest.approx(float(jaxpush.shapes.get("hex").pressure_constant))
    s = run.settings
    assert s["file"].endswith(HEX) and s["vision_seed"] == 0 and s["faults"] == [] and s["health"]["ok"]
    assert s["vision"].startswith("synthesised from motion capture")
    json.dumps(s)  # JSON-serialisable
    # the ticks span the common time range of the three streams
    firsts = [a[0, 0] for a in hex_raw.values()]
    lasts = [a[-1, 0] for a in hex_raw.values()]
    assert s["t0_unix"] == max(firsts)
    assert s["t0_unix"] + run.t[-1] <= min(lasts) < s["t0_unix"] + run.t[-1] + 0.01
    # a 30 Hz synthetic tag: about 30 frames a second (a few dropped)
    rate = float(np.sum(m.vision_valid)) / (run.t[-1] + 0.01)
    assert 24 < rate < 31


def test_sensor_alignment_is_zero_order_hold(hex_run, hex_raw):
    """Each tick holds the newest raw sample not after it, at most one sample interval old."""
    t0 = hex_run.settings["t0_unix"]
    m = hex_run.measurements
    for stream, values in (("tip_pose", np.asarray(m.finger_pos[:, 0])), ("ft_wrench", np.asarray(m.finger_force[:, 0]))):
        raw = hex_raw[stream]
        t_raw = raw[:, 0] - t0
        longest = np.max(np.diff(t_raw))
        for k, tk in enumerate(hex_run.t):
            older = np.flatnonzero(t_raw <= tk + 1e-9)
            newest = older[np.argmax(t_raw[older])]
            np.testing.assert_array_equal(values[k], raw[newest, 1:3])
            assert 0.0 <= tk - t_raw[newest] <= longest + 1e-9
            assert tk - t_raw[newest] < 0.01  # the sensors run at 250 Hz


def test_truth_interpolates_vicon(hex_run, hex_raw):
    t0 = hex_run.settings["t0_unix"]
    ob = hex_raw["object_pose"]
    t_raw = ob[:, 0] - t0
    for k in range(0, len(hex_run), 7):
        tk = hex_run.t[k]
        before = np.flatnonzero(t_raw <= tk)[-1]
        after = np.flatnonzero(t_raw >= tk)[0]
        lo = np.minimum(ob[before, 1:3], ob[after, 1:3]) - 1e-9
        hi = np.maximum(ob[before, 1:3], ob[after, 1:3]) + 1e-9
        assert np.all(hex_run.truth[k, :2] >= lo) and np.all(hex_run.truth[k, :2] <= hi)


def finger_in_object_frame(run):
    """The finger centre in the object frame (T, 2) and the polygon's outward normal there, in
    the world frame (T, 2), at the true poses (written out here, independent of the library)."""
    c, s = np.cos(run.truth[:, 2]), np.sin(run.truth[:, 2])
    rel = np.asarray(run.measurements.finger_pos[:, 0]) - run.truth[:, :2]
    local = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]], -1)
    n = np.asarray(run.shape.outward_normal(local))
    return local, np.stack([c * n[:, 0] - s * n[:, 1], s * n[:, 0] + c * n[:, 1]], -1)


def test_units_contact_distance_and_force_sign(hex_run):
    """Metres and newtons: in contact the pusher centre sits about radius + 1 mm from the polygon,
    and the force on the pusher points out of the object (along the outward normal)."""
    run, m = hex_run, hex_run.measurements
    assert 0.1 < np.median(np.abs(run.truth[:, 0])) < 1.0  # metres, not mm
    f = np.asarray(m.finger_force[:, 0])
    on = np.linalg.norm(f, axis=1) > 1.5
    assert on.sum() > 50 and 2.0 < np.linalg.norm(f, axis=1).max() < 20.0
    local, normal_world = finger_in_object_frame(run)
    dist = np.asarray(run.shape.signed_distance(local))[on]
    assert run.finger_radius - 1.5e-3 < np.median(dist) < run.finger_radius + 2.5e-3
    cos = np.sum(f[on] * normal_world[on], axis=1) / np.linalg.norm(f[on], axis=1)
    assert np.median(cos) > 0.9


def test_force_tangential_part_is_friction_against_the_slip():
    """The sensed force's component along the object's surface is friction, so it opposes the
    pusher's sliding along the surface (relative to the object's contact point, from the Vicon
    twist). A mirrored or rotated force mapping in the reader would break this; the normal-sign
    test above cannot see it. On a push that slides throughout (yaw crosses ±π there, so the
    twist also relies on the unwrapping)."""
    run = jio.read_mitpush(data_file(ELLIP3_WRAP))
    m = run.measurements
    p, f, pose = np.asarray(m.finger_pos[:, 0]), np.asarray(m.finger_force[:, 0]), run.truth
    _, n = finger_in_object_frame(run)
    tangent = np.stack([-n[:, 1], n[:, 0]], -1)
    dt = np.gradient(run.t)
    r = p - run.finger_radius * n - pose[:, :2]  # contact point relative to the object origin
    omega = np.gradient(pose[:, 2]) / dt
    v_contact = np.gradient(pose[:, :2], axis=0) / dt[:, None] + omega[:, None] * np.stack([-r[:, 1], r[:, 0]], -1)
    slip = np.sum((np.gradient(p, axis=0) / dt[:, None] - v_contact) * tangent, axis=1)  # m/s
    friction = np.sum(f * tangent, axis=1)
    sliding = (np.linalg.norm(f, axis=1) > 1.0) & (np.abs(slip) > 5e-3)
    assert sliding.sum() > 40
    opposes = np.mean(np.sign(friction[sliding]) == -np.sign(slip[sliding]))
    assert opposes > 0.9
    # friction coefficient in a plausible range for steel on stainless steel
    assert 0.1 < np.median(np.abs(friction[sliding]) / np.sum(f[sliding] * n[sliding], axis=1)) < 0.4


def test_yaw_unwrapped():
    path = data_file(ELLIP3_WRAP)
    raw = jio.load_mitpush_arrays(path)
    assert np.max(np.abs(np.diff(raw["object_pose"][:, 3]))) > 6.0  # the raw yaw wraps
    run = jio.read_mitpush(path)
    yaw = run.truth[:, 2]
    assert np.max(np.abs(np.diff(yaw))) < 0.05
    assert np.ptp(yaw) < 1.0  # it did not jump by 2 pi
    # still the same angle as the recording
    t0 = run.settings["t0_unix"]
    near = np.interp(run.t, raw["object_pose"][:, 0] - t0, np.unwrap(raw["object_pose"][:, 3]))
    np.testing.assert_allclose(np.angle(np.exp(1j * (yaw - near))), 0.0, atol=1e-9)


def test_json_twin_gives_identical_run(tmp_path, hex_run):
    path = jio.write_mitpush_json(data_file(HEX), tmp_path / HEX.replace(".h5", ".json"))
    twin = jio.read_mitpush(path)
    assert twin.settings["format"] == "json"
    np.testing.assert_array_equal(twin.t, hex_run.t)
    np.testing.assert_array_equal(twin.truth, hex_run.truth)
    for field in ("vision_pose", "vision_valid", "finger_pos", "finger_force"):
        np.testing.assert_array_equal(getattr(twin.measurements, field), getattr(hex_run.measurements, field))
    strip = lambda s: {k: v for k, v in s.items() if k not in ("file", "format")}  # noqa: E731
    assert strip(twin.settings) == strip(hex_run.settings)


# --------------------------------------------------------------------------- health on real data
def test_rect1_frozen_force_raises():
    path = data_file(RECT1)
    with pytest.raises(SensorFault) as info:
        jio.read_mitpush(path)
    msg = str(info.value)
    assert RECT1 in msg and "ft_wrench" in msg and "frozen" in msg
    assert isinstance(info.value, ValueError) and jaxpush.SensorFault is SensorFault
    assert info.value.faults[0].stream == "ft_wrench"


def test_every_rect1_file_flagged_and_every_other_passes():
    files = jio.mitpush_files(DATA)
    assert len(files) == 50
    for f in files:
        faults = jio.check_streams(jio.load_mitpush_arrays(f))
        if jio.parse_name(f)["shape"] == "rect1":
            assert any(x.stream == "ft_wrench" and x.kind == "frozen" for x in faults), f.name
        else:
            assert faults == [], (f.name, [x.describe() for x in faults])


def test_mask_mode_masks_force_and_warns():
    with pytest.warns(SensorFaultWarning, match="ft_wrench"):
        run = jio.read_mitpush(data_file(RECT1), on_fault="mask")
    m = run.measurements
    assert m.contact is not None and not np.any(m.contact)
    assert not np.any(m.finger_force)
    assert not np.any(m.contact_mask(0.0))
    faults = run.settings["faults"]
    assert faults and faults[0]["stream"] == "ft_wrench" and "contact False" in faults[0]["masked"]
    assert run.settings["health"]["found"] and not run.settings["health"]["ok"]


# --------------------------------------------------------------------------- synthetic faults
def test_nan_in_force_raises_and_masks_its_ticks(tmp_path, hex_raw):
    ft = hex_raw["ft_wrench"].copy()
    ft[100:103, 1] = np.nan
    path = modified(tmp_path, hex_raw, fmt="json", ft_wrench=ft)
    with pytest.raises(SensorFault, match=r"ft_wrench.*non-finite"):
        jio.read_mitpush(path)
    assert [f.kind for f in jio.check_streams(jio.load_mitpush_arrays(path))] == ["non-finite"]
    with pytest.warns(SensorFaultWarning):
        run = jio.read_mitpush(path, on_fault="mask")
    m = run.measurements
    assert np.all(np.isfinite(m.finger_force)) and np.all(np.isfinite(run.truth))
    t_bad = ft[100, 0] - run.settings["t0_unix"], ft[103, 0] - run.settings["t0_unix"]
    inside = (run.t >= t_bad[0]) & (run.t < t_bad[1])
    assert inside.any() and not np.any(m.finger_force[inside])
    assert np.any(m.finger_force[~inside])  # the rest is kept
    assert m.contact is None


def test_out_of_order_timestamps_raise(tmp_path, hex_raw):
    tip = hex_raw["tip_pose"].copy()
    tip[150, 0] -= 0.03
    path = modified(tmp_path, hex_raw, tip_pose=tip)
    with pytest.raises(SensorFault, match=r"tip_pose.*out-of-order"):
        jio.read_mitpush(path)


def test_small_timestamp_jitter_is_repaired_not_a_fault(tmp_path, hex_raw):
    ob = hex_raw["object_pose"].copy()
    ob[150, 0] = ob[149, 0] - 0.001
    path = modified(tmp_path, hex_raw, object_pose=ob)
    assert jio.check_streams(jio.load_mitpush_arrays(path)) == []
    run = jio.read_mitpush(path)
    assert 150 in run.settings["health"]["repairs"][0]["rows"]  # (row 280 is late in the recording itself)


def test_duplicated_timestamps_raise(tmp_path, hex_raw):
    ft = hex_raw["ft_wrench"]
    ft = np.concatenate([ft[:120], ft[119:120], ft[120:]])
    path = modified(tmp_path, hex_raw, ft_wrench=ft)
    with pytest.raises(SensorFault, match=r"ft_wrench.*duplicated timestamps"):
        jio.read_mitpush(path)


def test_saturated_force_raises(tmp_path, hex_raw):
    ft = hex_raw["ft_wrench"].copy()
    ft[:, 1] = np.minimum(ft[:, 1], np.percentile(ft[:, 1], 80))  # fx pinned at a limit
    path = modified(tmp_path, hex_raw, ft_wrench=ft)
    faults = jio.check_streams(jio.load_mitpush_arrays(path))
    assert [(f.stream, f.kind) for f in faults] == [("ft_wrench", "saturated")]
    with pytest.raises(SensorFault, match=r"ft_wrench.*saturated"):
        jio.read_mitpush(path)


def test_frozen_force_detected_on_a_good_file(tmp_path, hex_raw):
    ft = hex_raw["ft_wrench"].copy()
    ft[100:200, 1:] = ft[100, 1:]  # stuck for 0.4 s while the pusher moves
    path = modified(tmp_path, hex_raw, ft_wrench=ft)
    with pytest.raises(SensorFault, match=r"ft_wrench.*frozen"):
        jio.read_mitpush(path)


def test_gap_raises_and_mask_mode_masks_its_ticks(tmp_path, hex_raw):
    ft = hex_raw["ft_wrench"]
    t = ft[:, 0] - ft[0, 0]
    ft = ft[(t < 0.5) | (t > 0.7)]
    path = modified(tmp_path, hex_raw, ft_wrench=ft)
    with pytest.raises(SensorFault, match=r"ft_wrench.*gap"):
        jio.read_mitpush(path)
    with pytest.warns(SensorFaultWarning, match="gap"):
        run = jio.read_mitpush(path, on_fault="mask")
    rel = ft[:, 0] - run.settings["t0_unix"]
    j = np.flatnonzero(np.diff(rel) > 0.05)[0]
    in_gap = (run.t > rel[j]) & (run.t < rel[j + 1])
    assert in_gap.sum() >= 18
    assert not np.any(run.measurements.finger_force[in_gap])
    assert run.settings["masked_ticks"]["finger_force"] == in_gap.sum()


def test_object_pose_gap_blocks_vision(tmp_path, hex_raw):
    ob = hex_raw["object_pose"]
    t = ob[:, 0] - ob[0, 0]
    ob = ob[(t < 0.6) | (t > 0.9)]
    path = modified(tmp_path, hex_raw, object_pose=ob)
    with pytest.warns(SensorFaultWarning, match="object_pose"):
        run = jio.read_mitpush(path, on_fault="mask")
    rel = ob[:, 0] - run.settings["t0_unix"]
    j = np.flatnonzero(np.diff(rel) > 0.05)[0]
    lat = run.settings["tag"]["latency_s"]
    blind = (run.t > rel[j] + lat + 0.034) & (run.t < rel[j + 1] + lat)
    assert blind.sum() > 15 and not np.any(run.measurements.vision_valid[blind])
    assert len(run.settings["truth_interpolated_ticks"]) > 15


def test_bad_arguments(tmp_path, hex_raw):
    with pytest.raises(ValueError, match="on_fault"):
        jio.read_mitpush(data_file(HEX), on_fault="ignore")
    path = tmp_path / "motion_surface=abs_shape=hex.json"
    path.write_text(json.dumps({"tip_pose": [[0, 1, 2, 3]], "ft_wrench": [], "object_pose": []}))
    with pytest.raises(ValueError, match="N x 4"):
        jio.read_mitpush(path)


# --------------------------------------------------------------------------- end to end
def test_smoother_beats_vision_on_a_real_push(hex_run):
    params = hex_run.default_params()
    m = hex_run.measurements
    est = jaxpush.smooth(m, hex_run.shape, params).poses
    fused = jaxpush.metrics.rmse(est, hex_run.truth)
    vision = jaxpush.metrics.rmse(jaxpush.vision_baseline(m), hex_run.truth)
    assert np.all(np.isfinite(np.asarray(est)))
    assert fused.trans_rmse_mm < 0.8 * vision.trans_rmse_mm, (fused, vision)


def test_window_runs_a_one_finger_log_without_a_finger_count_or_pose0(hex_run):
    """A one-finger recording through ``WindowEstimator(shape, params).run(meas)``: the finger
    count comes from the log, the start from its first valid tag pose."""
    params = hex_run.default_params()
    m = hex_run.measurements
    assert m.num_fingers == 1
    poses = np.asarray(jaxpush.WindowEstimator(hex_run.shape, params).run(m))
    assert poses.shape == (len(m), 3) and np.all(np.isfinite(poses))
    window = jaxpush.metrics.rmse(poses, hex_run.truth)
    vision = jaxpush.metrics.rmse(jaxpush.vision_baseline(m), hex_run.truth)
    assert window.trans_rmse_mm < 0.8 * vision.trans_rmse_mm, (window, vision)
