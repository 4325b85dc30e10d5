"""The camera front end (jaxpush.vision): camera model, tag detection and planar pose,
covariance, occlusion, calibration, the camera commands. NumPy/OpenCV only: no JAX compiles.

Tolerances. On 210 rendered 40 mm tags (70 random poses and ids on each of the three
cameras of CAMERAS, default render noise) the detector's pose error was at most 0.38 mm and
0.72° (RMS 0.04-0.09 mm, 0.09-0.20°), and 1.02° in one other draw (a 28 px tag under the
30° tilt). The detection tests allow 1 mm and 2°: 2.6 and 2 times the worst seen, and far
below what a wrong model gives (ignoring the tag's 13 mm height under a 30° tilt moves the
pose 7 mm; a wrong sign or axis of θ errs by tens of degrees at random angles).
"""

from __future__ import annotations

import ast
import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from jaxpush import shapes  # noqa: E402
from jaxpush.vision import (Camera, CharucoBoard, Occluder, RenderSettings, calibrate_intrinsics, detect,  # noqa: E402
                            extrinsics_from_table_tag, render_board, render_tag_scene, to_tag_samples)

TAG, HEIGHT = 0.04, 0.013  # tag side, tag plane height (m)
POLY = np.asarray(shapes.get("rect1").vertices)
POS_TOL, ANGLE_TOL = 1.0e-3, math.radians(2.0)


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def _render(camera, pose, seed=0, **kw):
    return render_tag_scene(camera, pose, POLY, tag_id=kw.pop("tag_id", 17), tag_size=TAG, tag_height=HEIGHT,
                            rng=np.random.default_rng(seed), **kw)


def _rot(axis, a):
    c, s = math.cos(a), math.sin(a)
    i, j = [(1, 2), (0, 2), (0, 1)][axis]
    R = np.eye(3)
    R[i, i] = R[j, j] = c
    R[i, j], R[j, i] = -s, s
    return R


# --- camera ------------------------------------------------------------------------------

def test_project_and_rays_round_trip_through_distortion():
    cam = Camera.looking_down(640, 480, 70, 0.7, 25, yaw_deg=15, distortion=(-0.3, 0.1, 0.001, -0.002, 0.0))
    rng = np.random.default_rng(0)
    points = np.c_[rng.uniform(-0.2, 0.2, (200, 2)), rng.uniform(0.0, 0.1, 200)]
    pixels = cam.project(points)
    assert np.all(np.isfinite(pixels))
    origins, directions = cam.rays(pixels)
    np.testing.assert_allclose(np.linalg.norm(directions, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(origins, np.tile(cam.position, (200, 1)))
    v = points - origins
    off_ray = v - np.sum(v * directions, axis=1, keepdims=True) * directions
    assert np.abs(off_ray).max() < 1e-9  # m: the ray of a point's pixel passes through the point
    # the distortion is applied: the ideal pinhole projection differs by pixels near the edges
    assert np.abs(cam.project(points, distort=False) - pixels).max() > 5
    # behind the camera: no pixel
    assert np.all(np.isnan(cam.project(cam.position[None] + [[0.0, 0.0, 0.1]])))


def test_looking_down_shows_the_table_as_a_map():
    cam = Camera.looking_down(640, 480, 60, 0.5)
    centre, right, up = cam.project(np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0]], float))
    np.testing.assert_allclose(centre, [319.5, 239.5], atol=1e-9)
    assert right[0] > centre[0] + 50 and abs(right[1] - centre[1]) < 1e-9  # +x to the right
    assert up[1] < centre[1] - 50 and abs(up[0] - centre[0]) < 1e-9  # +y up
    tilted = Camera.looking_down(640, 480, 60, 0.5, 30)
    np.testing.assert_allclose(tilted.position, [0.0, -0.5 * math.tan(math.radians(30)), 0.5], atol=1e-12)
    np.testing.assert_allclose(tilted.project(np.zeros((1, 3)))[0], [319.5, 239.5], atol=1e-9)


def test_camera_save_load_round_trip(tmp_path):
    cam = Camera.looking_down(800, 600, 65, 0.9, 12, yaw_deg=-40, target_xy=(0.1, -0.05),
                              distortion=(-0.1, 0.02, 1e-3, 2e-4, 0.003))
    path = cam.save(tmp_path / "camera.json", rms_px=0.12)
    data = json.loads(path.read_text())
    assert data["units"]["K"] == "px" and data["notes"] == {"rms_px": 0.12}
    back = Camera.load(path)
    for name in ("K", "distortion", "T_world_camera"):
        np.testing.assert_array_equal(getattr(back, name), getattr(cam, name))
    assert (back.width, back.height) == (800, 600)


@pytest.mark.parametrize("field,change,message", [
    ("K", lambda K: K.__setitem__((1, 0), 3.0) or K, "Camera.K must be upper-triangular"),
    ("K", lambda K: K.__setitem__((0, 1), 1.0) or K, "no skew"),
    ("K", lambda K: K.__setitem__((1, 1), -500.0) or K, "positive focal lengths"),
    ("K", lambda K: K.__setitem__((0, 2), np.nan) or K, "Camera.K must be finite"),
    ("K", lambda K: K[:2], "Camera.K must have shape (3, 3)"),
    ("distortion", lambda d: d[:4], "Camera.distortion must have shape (5,)"),
    ("distortion", lambda d: np.r_[d[:4], np.inf], "Camera.distortion must be finite"),
    ("T_world_camera", lambda T: np.diag([2.0, 1, 1, 1]), "Camera.T_world_camera must be a rigid transform"),
    ("T_world_camera", lambda T: np.diag([1.0, 1, -1, 1]), "Camera.T_world_camera must be a rigid transform"),
    ("width", lambda w: 0, "Camera.width must be an integer >= 1"),
    ("height", lambda h: 480.5, "Camera.height must be an integer >= 1"),
])
def test_bad_camera_inputs_raise_naming_the_field(field, change, message):
    good = Camera.looking_down(640, 480, 60, 0.5)
    values = {"K": good.K.copy(), "distortion": good.distortion.copy(), "T_world_camera": good.T_world_camera.copy(),
              "width": 640, "height": 480}
    values[field] = change(values[field])
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        Camera(**values)


def test_camera_load_names_the_bad_file(tmp_path):
    bad = tmp_path / "broken.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="broken.json: not a camera file"):
        Camera.load(bad)
    with pytest.raises(ValueError, match="missing.json: no such camera file"):
        Camera.load(tmp_path / "missing.json")


# --- detection ---------------------------------------------------------------------------

CAMERAS = {
    "straight down": Camera.looking_down(640, 480, 60, 0.5),
    "tilted 30": Camera.looking_down(640, 480, 60, 0.6, 30, distortion=(-0.2, 0.05, 0.0, 0.0, 0.0)),
    "tilted 40, turned": Camera.looking_down(1280, 720, 70, 0.7, 40, yaw_deg=-35,
                                             distortion=(-0.25, 0.07, 5e-4, -5e-4, 0.0)),
}


@pytest.mark.parametrize("name", CAMERAS)
def test_rendered_tag_detected_at_its_pose(name):
    cam = CAMERAS[name]
    rng = np.random.default_rng(list(CAMERAS).index(name))
    for k in range(6):
        pose = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.08, 0.08), rng.uniform(-np.pi, np.pi)])
        image = _render(cam, pose, seed=k, tag_id=int(rng.integers(0, 580)))
        found = detect(image, cam, tag_size=TAG, tag_height=HEIGHT)
        assert len(found) == 1, (name, pose)
        d = found[0]
        assert d.corners.shape == (4, 2) and d.pose.shape == (3,) and d.covariance.shape == (3, 3)
        assert np.hypot(*(d.pose[:2] - pose[:2])) < POS_TOL, (name, pose, d.pose)
        assert abs(_wrap(d.pose[2] - pose[2])) < ANGLE_TOL, (name, pose, d.pose)
        assert np.all(np.linalg.eigvalsh(d.covariance) > 0)
    # the tag's height matters (the test would pass a model that ignored it otherwise)
    if name != "straight down":
        wrong = detect(image, cam, tag_size=TAG, tag_height=0.0, max_scale_error=1.0)
        assert np.hypot(*(wrong[0].pose[:2] - pose[:2])) > 3 * POS_TOL


def test_detect_filters_by_id_and_takes_bgr_and_files(tmp_path):
    cam = CAMERAS["tilted 30"]
    image = _render(cam, (0.02, 0.01, 0.3), tag_id=4)
    assert detect(image, cam, tag_size=TAG, tag_height=HEIGHT, tag_id=5) == []
    grey = detect(image, cam, tag_size=TAG, tag_height=HEIGHT, tag_id=4)
    bgr = detect(cv2.cvtColor(image, cv2.COLOR_GRAY2BGR), cam, tag_size=TAG, tag_height=HEIGHT)
    cv2.imwrite(str(tmp_path / "frame.png"), image)
    from_file = detect(tmp_path / "frame.png", cam, tag_size=TAG, tag_height=HEIGHT)
    assert [d.id for d in grey] == [d.id for d in bgr] == [d.id for d in from_file] == [4]
    np.testing.assert_allclose(bgr[0].pose, grey[0].pose)
    np.testing.assert_allclose(from_file[0].pose, grey[0].pose)


def test_tag_half_covered_by_a_finger_gives_no_detection():
    cam = CAMERAS["tilted 30"]
    pose = np.array([0.0, 0.0, 0.4])
    assert len(detect(_render(cam, pose), cam, tag_size=TAG, tag_height=HEIGHT)) == 1
    for centre in ([0.0, 0.0], [0.015, 0.0], [0.0, -0.018]):  # a 12 mm finger over the middle, an edge, a side
        finger = Occluder.disc(centre, 0.012, z_high=0.1)
        image = _render(cam, pose, occluders=[finger])
        assert detect(image, cam, tag_size=TAG, tag_height=HEIGHT) == [], centre
    # a gripper box aligned with the tag, merging with its black border from one side: ArUco
    # still finds a quad there, with the box's corners (1.3 mm off in 3 of 10 frames without
    # the whole-tag check, which drops them)
    cam = Camera.looking_down(640, 480, 60, 0.6, 20)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    for cover in (0.1, 0.3):
        offset = 0.025 - cover * 0.05 + 0.05  # its edge across the fraction `cover` of the printed tag
        box = Occluder.box([c * offset, s * offset], (0.1, 0.1), pose[2], 0.0, 0.05)
        for seed in range(10):
            assert detect(_render(cam, pose, seed=seed, tag_id=5, occluders=[box]), cam, tag_size=TAG,
                          tag_height=HEIGHT) == [], (cover, seed)


def test_tag_out_of_the_frame_gives_no_detection():
    cam = CAMERAS["straight down"]
    # the view spans x in about ±0.144 m at the tag plane; the tag's centre 5 mm inside the edge
    half_view = 0.5 * (cam.width / 2) / cam.K[0, 0] * (0.5 - HEIGHT) / 0.5
    inside = np.array([half_view - 0.04, 0.0, 0.0])
    assert len(detect(_render(cam, inside), cam, tag_size=TAG, tag_height=HEIGHT)) == 1
    for x in (half_view - 0.005, half_view + 0.01, 0.6):
        assert detect(_render(cam, (x, 0.0, 0.0)), cam, tag_size=TAG, tag_height=HEIGHT) == [], x


def test_corrupt_or_missing_image_file_names_the_file(tmp_path):
    cam = CAMERAS["straight down"]
    corrupt = tmp_path / "frame_0007.png"
    corrupt.write_bytes(b"\x89PNG\r\n\x1a\n this is not really a png")
    with pytest.raises(ValueError, match="frame_0007.png: not a readable image"):
        detect(corrupt, cam, tag_size=TAG, tag_height=HEIGHT)
    empty = tmp_path / "empty.jpg"
    empty.write_bytes(b"")
    with pytest.raises(ValueError, match="empty.jpg: not a readable image"):
        detect(str(empty), cam, tag_size=TAG, tag_height=HEIGHT)
    with pytest.raises(ValueError, match="nothing.png: no such image file"):
        detect(tmp_path / "nothing.png", cam, tag_size=TAG, tag_height=HEIGHT)
    with pytest.raises(ValueError, match="the camera was calibrated at 640 x 480"):
        detect(np.zeros((100, 100), np.uint8), cam, tag_size=TAG, tag_height=HEIGHT)
    with pytest.raises(ValueError, match="uint8"):
        detect(np.zeros((480, 640)), cam, tag_size=TAG, tag_height=HEIGHT)


@pytest.mark.parametrize("name", ["tilted 30", "tilted 40, turned"])
def test_covariance_matches_the_scatter_over_noise_draws(name):
    """Over render noise and a small pose jitter (the tag's sub-pixel placement changes frame
    to frame), the error's RMS per axis is within a factor 2 of the predicted sigma."""
    cam = CAMERAS[name]
    errors, sigmas = [], []
    for seed in range(24):
        rng = np.random.default_rng(100 + seed)
        pose = np.array([0.03, -0.02, 0.4]) + rng.uniform(-1, 1, 3) * [0.005, 0.005, 0.1]
        d = detect(_render(cam, pose, seed=100 + seed), cam, tag_size=TAG, tag_height=HEIGHT)[0]
        e = d.pose - pose
        e[2] = _wrap(e[2])
        errors.append(e)
        sigmas.append(np.sqrt(np.diag(d.covariance)))
    ratio = np.sqrt(np.mean(np.square(errors), axis=0)) / np.mean(sigmas, axis=0)
    assert np.all((ratio > 0.5) & (ratio < 2.0)), ratio


def test_covariance_grows_with_the_viewing_angle():
    pose = np.array([0.0, 0.0, 0.0])
    sd = []
    for tilt in (0, 60):
        cam = Camera.looking_down(640, 480, 60, 0.6 * math.cos(math.radians(tilt)), tilt)  # 0.6 m from the tag
        sd.append(np.sqrt(np.diag(detect(_render(cam, pose), cam, tag_size=TAG, tag_height=HEIGHT)[0].covariance)))
    assert sd[1][1] > 1.7 * sd[0][1]  # along the foreshortened direction (world y)
    assert abs(sd[1][0] / sd[0][0] - 1) < 0.2  # across it, about the same


def test_detections_become_tag_samples():
    cam = CAMERAS["straight down"]
    frames = []
    for i, x in enumerate((0.0, 0.6, 0.02)):  # the middle frame misses the tag
        frames.append((0.5 + i / 30, detect(_render(cam, (x, 0.0, 0.1)), cam, tag_size=TAG, tag_height=HEIGHT)))
    samples = to_tag_samples(frames, tag_id=17, latency_s=0.04)
    np.testing.assert_allclose(samples.t_capture, [0.5, 0.5 + 2 / 30])
    np.testing.assert_allclose(samples.t_arrival - samples.t_capture, 0.04)
    assert np.abs(samples.pose[:, 0] - [0.0, 0.02]).max() < POS_TOL


# --- calibration -------------------------------------------------------------------------

TRUE_K = np.array([[610.0, 0.0, 323.5], [0.0, 610.0, 236.0], [0.0, 0.0, 1.0]])
TRUE_DIST = np.array([-0.22, 0.08, 5e-4, -3e-4, 0.0])
BOARD = CharucoBoard()


def _board_views(camera, spins, seed=0, mirrored=False):
    """Views of the board (printed mirror-wise with ``mirrored``), turned in its plane by each
    of ``spins`` (rad) and tilted at random."""
    rng = np.random.default_rng(seed)
    W, H = BOARD.size_m
    images = []
    for spin in spins:
        R = _rot(0, rng.uniform(-0.6, 0.6)) @ _rot(1, rng.uniform(-0.6, 0.6)) @ _rot(2, spin + rng.uniform(-0.2, 0.2))
        centre = np.array([rng.uniform(-0.07, 0.07), rng.uniform(-0.05, 0.05), rng.uniform(0.35, 0.5)])
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, centre - R @ [W / 2, H / 2, 0.0]
        images.append(render_board(camera, BOARD, T, rng=rng, mirrored=mirrored))
    return images


def test_board_views_turned_and_tilted_calibrate_to_the_known_intrinsics():
    camera = Camera(TRUE_K, TRUE_DIST, np.eye(4), 640, 480)
    spins = [0.0, np.pi / 2, np.pi, -np.pi / 2] * 3  # the board seen turned a quarter, a half, three quarters
    result = calibrate_intrinsics(_board_views(camera, spins), BOARD)
    assert result.used == tuple(range(len(spins))) and result.rms_px < 0.3
    K = result.K
    assert abs(K[0, 0] / TRUE_K[0, 0] - 1) < 0.01 and abs(K[1, 1] / TRUE_K[1, 1] - 1) < 0.01, K
    assert np.hypot(K[0, 2] - TRUE_K[0, 2], K[1, 2] - TRUE_K[1, 2]) < 3.0, K
    # the lens: the calibrated model maps pixels like the true one across the image
    u, v = np.meshgrid(np.linspace(20, 620, 7), np.linspace(20, 460, 5))
    pixels = np.c_[u.ravel(), v.ravel()]
    fitted = Camera(K, result.distortion, np.eye(4), 640, 480)
    rays_true, rays_fit = camera.rays(pixels)[1], fitted.rays(pixels)[1]
    assert np.degrees(np.arccos(np.clip(np.sum(rays_true * rays_fit, axis=1), -1, 1))).max() < 0.5
    # only half-turned views: still the same intrinsics
    half = calibrate_intrinsics(_board_views(camera, [np.pi] * 6, seed=3), BOARD)
    assert abs(half.K[0, 0] / TRUE_K[0, 0] - 1) < 0.01 and np.hypot(*(half.K[:2, 2] - TRUE_K[:2, 2])) < 3.0


def test_a_mirrored_board_calibrates_to_the_known_intrinsics():
    camera = Camera(TRUE_K, TRUE_DIST, np.eye(4), 640, 480)
    result = calibrate_intrinsics(_board_views(camera, [0.0, np.pi / 2, np.pi, -np.pi / 2] * 2, seed=4,
                                               mirrored=True), BOARD)
    assert len(result.used) == 8 and result.rms_px < 0.3
    assert abs(result.K[0, 0] / TRUE_K[0, 0] - 1) < 0.01 and np.hypot(*(result.K[:2, 2] - TRUE_K[:2, 2])) < 3.0
    # a webcam's mirror mode: the images are flipped, so they calibrate the mirrored camera
    flipped = [cv2.flip(v, 1) for v in _board_views(camera, [0.0, np.pi / 2, np.pi, -np.pi / 2] * 2, seed=5)]
    mirror_mode = calibrate_intrinsics(flipped, BOARD)
    assert abs(mirror_mode.K[0, 0] / TRUE_K[0, 0] - 1) < 0.01
    assert abs(mirror_mode.K[0, 2] - (639 - TRUE_K[0, 2])) < 3.0 and abs(mirror_mode.K[1, 2] - TRUE_K[1, 2]) < 3.0


def test_calibration_reports_views_without_the_board(tmp_path):
    camera = Camera(TRUE_K, TRUE_DIST, np.eye(4), 640, 480)
    views = _board_views(camera, [0.0, np.pi / 2, np.pi, -np.pi / 2], seed=1)
    blank = np.full((480, 640), 120, np.uint8)
    result = calibrate_intrinsics(views + [blank], BOARD)
    assert result.used == (0, 1, 2, 3) and "image 4: fewer than" in result.skipped[4]
    with pytest.raises(ValueError, match="found in 0 view"):
        calibrate_intrinsics([blank] * 4, BOARD)
    corrupt = tmp_path / "view_03.jpg"
    corrupt.write_bytes(b"\xff\xd8 broken")
    with pytest.raises(ValueError, match="view_03.jpg: not a readable image"):
        calibrate_intrinsics(views[:3] + [corrupt], BOARD)


def _table_tag_image(camera, tag_pose, tag_size=0.08, seed=0):
    """A tag lying on the table (a sheet of paper at z = 0 round it)."""
    sheet = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * tag_size
    return render_tag_scene(camera, tag_pose, sheet, tag_id=0, tag_size=tag_size, tag_height=0.0,
                            rng=np.random.default_rng(seed))


def test_extrinsics_from_a_tag_on_the_table():
    truth = Camera.looking_down(640, 480, 60, 0.7, 25, yaw_deg=10, distortion=tuple(TRUE_DIST))
    tag_pose = (0.02, 0.03, 0.6)
    T = extrinsics_from_table_tag(_table_tag_image(truth, tag_pose), truth.K, truth.distortion, 0.08, tag_pose)
    R_err = T[:3, :3].T @ truth.T_world_camera[:3, :3]
    assert math.degrees(math.acos(np.clip((np.trace(R_err) - 1) / 2, -1, 1))) < 0.5
    assert np.linalg.norm(T[:3, 3] - truth.position) < 0.01
    # the object's tag, near the calibration tag, seen through the calibrated camera
    calibrated = truth.with_pose(T)
    pose = np.array([0.05, 0.0, -0.7])
    d = detect(_render(truth, pose), calibrated, tag_size=TAG, tag_height=HEIGHT)[0]
    assert np.hypot(*(d.pose[:2] - pose[:2])) < 3e-3 and abs(_wrap(d.pose[2] - pose[2])) < math.radians(1.0)
    with pytest.raises(ValueError, match="no whole 36h11 tag"):
        extrinsics_from_table_tag(np.full((480, 640), 90, np.uint8), truth.K, truth.distortion, 0.08)


# --- renderer ----------------------------------------------------------------------------

def test_render_is_reproducible_and_draws_its_parts():
    cam = CAMERAS["tilted 30"]
    a, b = _render(cam, (0.0, 0.0, 0.2), seed=5), _render(cam, (0.0, 0.0, 0.2), seed=5)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, _render(cam, (0.0, 0.0, 0.2), seed=6))
    assert a.shape == (480, 640) and a.dtype == np.uint8
    clean = _render(cam, (0.0, 0.0, 0.2), settings=RenderSettings.clean())
    def pixel(x, y, z):  # the pixel of a point given in the object frame (rotated 0.2 rad)
        c, s = math.cos(0.2), math.sin(0.2)
        u, v = np.round(cam.project(np.array([[c * x - s * y, s * x + c * y, z]]))[0]).astype(int)
        return clean[v, u]

    s, cell = RenderSettings(), TAG / 8
    assert pixel(0.035, 0.0, HEIGHT) == s.face_grey and pixel(0.12, 0.0, 0.0) == s.table_grey
    for along in np.linspace(-3.5, 3.5, 8) * cell:  # the black border cells, the white quiet zone round them
        for x, y in ((along, 3.5 * cell), (along, -3.5 * cell), (3.5 * cell, along), (-3.5 * cell, along)):
            assert pixel(x, y, HEIGHT) == round(s.tag_black)
            out = 4.5 / 3.5  # from the middle of a border cell to the middle of the quiet zone beyond it
            qx, qy = (x * out if abs(x) >= abs(y) else x), (y * out if abs(y) >= abs(x) else y)
            assert pixel(qx, qy, HEIGHT) == round(s.tag_white)
    table = np.round(cam.project(np.array([[0.12, 0.0, 0.0]]))[0]).astype(int)
    finger = Occluder.disc((0.12, 0.0), 0.006, z_high=0.08)
    with_finger = _render(cam, (0.0, 0.0, 0.2), settings=RenderSettings.clean(), occluders=[finger])
    assert with_finger[table[1], table[0]] == s.occluder_grey
    with pytest.raises(ValueError, match="pass rng"):
        render_tag_scene(cam, (0, 0, 0), POLY, tag_id=1, tag_size=TAG, tag_height=HEIGHT)


# --- layering, command line --------------------------------------------------------------

def test_costs_and_solvers_never_import_vision():
    package = Path(__file__).resolve().parents[1] / "jaxpush"
    files = sorted((package / "costs").rglob("*.py")) + sorted((package / "solvers").rglob("*.py"))
    assert len(files) >= 10
    for f in files:
        for node in ast.walk(ast.parse(f.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            assert not any(n.startswith(("jaxpush.vision", "cv2")) for n in names), f


def test_calibrate_camera_and_detect_commands(tmp_path, capsys):
    from jaxpush.cli import main

    truth = Camera(TRUE_K, TRUE_DIST, Camera.looking_down(640, 480, 60, 0.6, 20).T_world_camera, 640, 480)
    views = []
    for i, image in enumerate(_board_views(truth.with_pose(np.eye(4)), [0.0, np.pi / 2, np.pi, -np.pi / 2] * 2)):
        views.append(tmp_path / f"board_{i}.png")
        cv2.imwrite(str(views[-1]), image)
    cv2.imwrite(str(tmp_path / "table.png"), _table_tag_image(truth, (0.0, 0.0, 0.0)))
    out = tmp_path / "camera.json"
    assert main(["calibrate-camera", *map(str, views), "--table-tag", str(tmp_path / "table.png"),
                 "--tag-size", "0.08", "--out", str(out)]) == 0
    camera = Camera.load(out)
    assert abs(camera.K[0, 0] / TRUE_K[0, 0] - 1) < 0.01 and np.linalg.norm(camera.position - truth.position) < 0.01
    assert json.loads(out.read_text())["notes"]["rms_px"] < 0.3

    frames = []
    for i, x in enumerate((0.0, 0.01, 0.02)):
        frames.append(tmp_path / f"frame_{i}.png")
        cv2.imwrite(str(frames[-1]), _render(truth, (x, 0.0, 0.3), seed=i))
    tags_json = tmp_path / "tags.json"
    assert main(["detect", *map(str, frames), "--camera", str(out), "--tag-size", str(TAG), "--tag-height",
                 str(HEIGHT), "--rate-hz", "30", "-o", str(tags_json)]) == 0
    data = json.loads(tags_json.read_text())
    assert [f["t_capture"] for f in data["frames"]] == pytest.approx([0.0, 1 / 30, 2 / 30])
    poses = np.array([f["detections"][0]["pose"] for f in data["frames"]])
    assert np.abs(poses[:, 0] - [0.0, 0.01, 0.02]).max() < 3e-3

    corrupt = tmp_path / "frame_bad.png"
    corrupt.write_bytes(b"garbage")
    capsys.readouterr()
    assert main(["detect", str(corrupt), "--camera", str(out), "--tag-size", str(TAG), "--tag-height",
                 str(HEIGHT), "-o", str(tags_json)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("jaxpush: error: ") and "frame_bad.png: not a readable image" in err and "\n" not in err
    with pytest.raises(SystemExit) as stop:
        main(["detect", str(tmp_path / "absent.png"), "--camera", str(out), "--tag-size", "0.04",
              "--tag-height", "0.01", "-o", str(tags_json)])
    assert stop.value.code == 2 and "absent.png: no such file" in capsys.readouterr().err


# --- detect into a log, video frames -----------------------------------------------------

def _logged_run(tmp_path):
    """A short simulated log written to MCAP, with finger 0's force masked (zeroed) on ticks
    100-149, and the run read back from it."""
    from jaxpush.io import mcap
    from jaxpush.measurements import Measurements
    from jaxpush.sim import random_pushes

    plain = mcap.read(mcap.write(tmp_path / "plain.mcap", random_pushes("rect1", seed=3, num_pushes=1)))
    m = plain.measurements
    force = np.asarray(m.finger_force).copy()
    force[100:150, 0] = 0.0
    masked = dataclasses.replace(plain, measurements=Measurements(m.vision_pose, m.vision_valid, m.finger_pos, force))
    path = mcap.write(tmp_path / "log.mcap", masked)
    source = mcap.read(path)
    assert np.all(np.asarray(source.measurements.finger_force)[100:150, 0] == 0.0)
    return path, source


def _frames_of(run, camera, times, hide=()):
    """Frames (grey uint8) of the run's true poses at ``times`` (s, the log's clock), a finger
    over the tag in the frames whose index is in ``hide``; and the true poses (N, 3)."""
    from jaxpush.resample import interpolate_poses

    t0 = run.settings["ticks"]["t0"]
    poses = interpolate_poses(np.asarray(times) - t0, run.t, run.truth)
    frames = []
    for i, pose in enumerate(poses):
        fingers = [Occluder.disc(pose[:2], 0.012, z_high=0.1)] if i in hide else []
        frames.append(render_tag_scene(camera, pose, run.shape, tag_id=3, tag_size=TAG, tag_height=HEIGHT,
                                       occluders=fingers, rng=np.random.default_rng(i)))
    return frames, poses


def _check_tag_stream(out_path, source, times, poses, seen, latency):
    """The log at ``out_path`` holds ``source``'s fingers and truth and, as its tag stream, the
    frames ``seen`` (indices into ``times``/``poses``) captured at ``times`` and arriving
    ``latency`` s later, at their poses (within the detection tolerance)."""
    from mcap.reader import make_reader

    from jaxpush.io import mcap

    out = mcap.read(out_path)
    tags = out.streams.tags
    assert len(tags) == len(seen)
    np.testing.assert_allclose(tags.t_capture, np.asarray(times)[seen], atol=1e-9)
    np.testing.assert_allclose(tags.t_arrival - tags.t_capture, latency, atol=1e-9)
    assert np.hypot(*(tags.pose[:, :2] - poses[seen, :2]).T).max() < POS_TOL
    assert np.abs(_wrap(tags.pose[:, 2] - poses[seen, 2])).max() < ANGLE_TOL
    # the ticks: one frame on the tick nearest each capture, the rest of the log as it was
    assert int(np.sum(np.asarray(out.measurements.vision_valid))) == len(seen)
    for name in ("finger_pos", "finger_force"):
        np.testing.assert_array_equal(np.asarray(getattr(out.measurements, name)),
                                      np.asarray(getattr(source.measurements, name)))
    np.testing.assert_array_equal(out.truth, source.truth)
    assert out.settings["tag_source"]["frames"] == len(times)
    # what the file holds, read with the mcap library itself: /tag log time = arrival, timestamp = capture
    with open(out_path, "rb") as stream:
        messages = [(m.log_time, json.loads(m.data)) for _, c, m in make_reader(stream).iter_messages()
                    if c.topic == "/tag"]
    assert len(messages) == len(seen)
    capture_ns = [m["timestamp"]["sec"] * 10**9 + m["timestamp"]["nsec"] for _, m in messages]
    np.testing.assert_allclose(capture_ns, np.round(np.asarray(times)[seen] * 1e9), atol=1)
    np.testing.assert_allclose([t for t, _ in messages], np.asarray(capture_ns) + round(latency * 1e9), atol=1)
    np.testing.assert_allclose([[m["x"], m["y"], m["theta"]] for _, m in messages], tags.pose)


def test_detect_into_a_log_replaces_its_tag_stream(tmp_path, capsys):
    from jaxpush.cli import main

    log, source = _logged_run(tmp_path)
    camera = Camera.looking_down(640, 480, 60, 0.5, 15, distortion=(-0.1, 0.02, 0.0, 0.0, 0.0))
    camera_file = camera.save(tmp_path / "camera.json")
    t0, rate = 0.5, 30.0
    times = t0 + np.arange(12) / rate
    frames, poses = _frames_of(source, camera, times, hide={4, 9})
    names = []
    for i, image in enumerate(frames):
        names.append(tmp_path / f"frame_{i:02d}.png")
        cv2.imwrite(str(names[-1]), image)
    out = tmp_path / "tags.mcap"
    assert main(["detect", *map(str, names), "--camera", str(camera_file), "--tag-size", str(TAG), "--tag-height",
                 str(HEIGHT), "--tag-id", "3", "--rate-hz", "30", "--t0", str(t0), "--latency", "0.04",
                 "--into", str(log), "-o", str(out)]) == 0
    assert "12 frames, a tag in 10" in capsys.readouterr().out
    seen = [i for i in range(12) if i not in (4, 9)]
    _check_tag_stream(out, source, times, poses, seen, 0.04)


def test_detect_reads_the_frames_of_a_video(tmp_path, capsys):
    from jaxpush.cli import main

    log, source = _logged_run(tmp_path)
    camera = Camera.looking_down(640, 480, 60, 0.5)
    camera_file = camera.save(tmp_path / "camera.json")
    times = 1.0 + np.arange(8) / 30.0
    frames, poses = _frames_of(source, camera, times, hide={2})
    video = tmp_path / "frames.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (640, 480))
    assert writer.isOpened()
    for image in frames:
        writer.write(cv2.cvtColor(image, cv2.COLOR_GRAY2BGR))
    writer.release()
    out = tmp_path / "tags.mcap"
    assert main(["detect", str(video), "--camera", str(camera_file), "--tag-size", str(TAG), "--tag-height",
                 str(HEIGHT), "--t0", "1.0", "--into", str(log), "-o", str(out)]) == 0
    _check_tag_stream(out, source, times, poses, [0, 1, 3, 4, 5, 6, 7], 0.0)
    # the JSON output names each frame by the video and its index
    as_json = tmp_path / "tags.json"
    assert main(["detect", str(video), "--camera", str(camera_file), "--tag-size", str(TAG), "--tag-height",
                 str(HEIGHT), "-o", str(as_json)]) == 0
    data = json.loads(as_json.read_text())
    assert [f["file"] for f in data["frames"]] == [f"{video}#{i}" for i in range(8)]
    assert [bool(f["detections"]) for f in data["frames"]] == [i != 2 for i in range(8)]
    broken = tmp_path / "broken.mp4"
    broken.write_bytes(b"not a video at all")
    capsys.readouterr()
    assert main(["detect", str(broken), "--camera", str(camera_file), "--tag-size", str(TAG), "--tag-height",
                 str(HEIGHT), "-o", str(as_json)]) == 2
    assert "broken.mp4: not a readable video" in capsys.readouterr().err


# --- the simulator's tag channel from rendered frames --------------------------------------

def test_simulated_tag_channel_from_rendered_frames():
    """vision="images": each delivered tag pose is the true pose at its frame's capture, seen
    through the camera's extrinsic error, within the detection tolerance; the frames the
    gripper hides (by the parametric occlusion model, an independent geometry) are missing."""
    from jaxpush.resample import interpolate_poses
    from jaxpush.sim import random_trajectory
    from jaxpush.sim.sensors import camera_error, occluded_by_gripper, seen_through

    run, traj = random_trajectory("rect1", seed=4, num_pushes=1, camera_seed=7, vision="images")
    assert run.settings["vision"] == "images" and run.settings["image"]["tag_size"] == 0.03
    drawn = run.settings["drawn"]["tag"]
    E = camera_error(7)
    assert drawn["source"] == "images" and drawn["camera"] == E.tolist()
    rate, latency = run.settings["tag"]["rate_hz"], run.settings["tag"]["latency_s"]
    captures = np.arange(traj.t[0], traj.t[-1], 1 / rate)
    assert drawn["frames_captured"] == len(captures)
    # which frame each valid tick delivers: the one that arrived since the tick before
    valid = np.flatnonzero(np.asarray(run.measurements.vision_valid))
    j = np.floor((run.t[valid] - latency - traj.t[0]) * rate + 1e-9).astype(int)
    assert np.all(captures[j] + latency > run.t[valid] - 0.01 - 1e-9)  # (a tick late where float sums land past one)
    assert len(np.unique(j)) == len(j) == drawn["frames_delivered"]
    assert 0 <= drawn["frames_detected"] - len(j) <= latency * rate + 1  # the last ones arrive after the log
    truth = interpolate_poses(captures[j], traj.t, traj.pose)
    got = np.asarray(run.measurements.vision_pose)[valid]
    expected = seen_through(E, truth)
    assert np.hypot(*(got[:, :2] - expected[:, :2]).T).max() < POS_TOL
    assert np.abs(_wrap(got[:, 2] - expected[:, 2])).max() < ANGLE_TOL
    # the camera error is in the images: without it the poses are off by its 7.8 mm
    assert np.hypot(*(got[:, :2] - truth[:, :2]).T).min() > 5e-3
    # lost behind the gripper: the frames the occlusion model calls hidden are missing
    at = np.clip(np.searchsorted(traj.t, captures, side="right") - 1, 0, None)
    hidden = occluded_by_gripper(interpolate_poses(captures, traj.t, traj.pose)[:, :2], traj.fingers[at],
                                 ~traj.active[at].any(axis=1))
    assert 10 < hidden.sum() < len(captures) - 10
    detected = np.zeros(len(captures), bool)
    detected[j] = True
    assert np.mean(detected[hidden]) < 0.1 and np.mean(detected[~hidden]) > 0.85


def test_simulator_vision_settings_are_checked():
    from jaxpush.sim import random_pushes, setting_names

    assert "image_width" in setting_names()
    with pytest.raises(ValueError, match="vision must be one of 'model', 'images'"):
        random_pushes("rect1", num_pushes=1, vision="camera")
    with pytest.raises(TypeError, match="needs vision='images'"):
        random_pushes("rect1", num_pushes=1, image_width=1280)
    with pytest.raises(ValueError, match="image_tag_size must be a length > 0"):
        random_pushes("rect1", num_pushes=1, vision="images", image_tag_size=0.0)


# --- camera frames in the log, for Foxglove ------------------------------------------------

def test_camera_frames_written_into_the_log_for_foxglove(tmp_path):
    import base64

    from mcap.reader import make_reader

    from jaxpush.io import CameraFrames, mcap
    from jaxpush.sim import random_trajectory
    from jaxpush.sim.images import log_frames
    from jaxpush.sim.sensors import camera_error, seen_through

    run, traj = random_trajectory("rect1", seed=4, num_pushes=1, camera_seed=7)
    camera = CAMERAS["tilted 30"]
    t = np.array([0.5, 1.0, 1.5])
    images = [_render(camera, pose, seed=i) for i, pose in enumerate(run.truth[[50, 100, 150]])]
    simulated = dataclasses.replace(log_frames(run, traj, rate_hz=2.0, seed=1), topic="/sim_camera",
                                    frame_id="sim_camera")
    path = mcap.write(tmp_path / "frames.mcap", run,
                      camera_frames=[CameraFrames(camera, t, iter(images), format="png"), simulated])
    with open(path, "rb") as stream:
        messages = [(s.name, json.loads(s.data), s.encoding, c.topic, c.message_encoding, m.log_time,
                     json.loads(m.data)) for s, c, m in make_reader(stream).iter_messages()]
    by_topic = {}
    for name, schema, encoding, topic, message_encoding, log_time, data in messages:
        assert encoding == "jsonschema" and message_encoding == "json"
        if "/camera" in topic:  # every field the schema requires, and no other
            assert schema["title"] == name and set(data) == set(schema["required"]) == set(schema["properties"])
        by_topic.setdefault(topic, (name, []))[1].append((log_time, data))
    assert by_topic["/camera/image"][0] == "foxglove.CompressedImage"
    assert by_topic["/camera/calibration"][0] == "foxglove.CameraCalibration"
    frames = by_topic["/camera/image"][1]
    assert [log_time for log_time, _ in frames] == [int(x * 1e9) for x in t]
    for (log_time, m), image in zip(frames, images):  # PNG: the very image comes back
        assert m["format"] == "png" and m["frame_id"] == "camera"
        assert m["timestamp"]["sec"] * 10**9 + m["timestamp"]["nsec"] == log_time
        back = cv2.imdecode(np.frombuffer(base64.b64decode(m["data"]), np.uint8), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(back, image)
    _, calibration = by_topic["/camera/calibration"][1][0]
    assert calibration["distortion_model"] == "plumb_bob" and np.shape(calibration["P"]) == (12,)
    # the camera as the log's calibration and transform (world -> camera, OpenCV axes) give it back
    logged = _logged_camera(by_topic, "camera")
    for name in ("K", "distortion"):
        np.testing.assert_array_equal(getattr(logged, name), getattr(camera, name))
    np.testing.assert_allclose(logged.T_world_camera, camera.T_world_camera, atol=1e-12)
    assert (logged.width, logged.height) == (640, 480)
    # the simulated run's view: JPEG frames at 2 Hz, the tag found in them through the camera as believed
    sim = by_topic["/sim_camera/image"][1]
    assert len(sim) == len(np.arange(traj.t[0], traj.t[-1], 0.5)) and sim[0][1]["format"] == "jpeg"
    image = cv2.imdecode(np.frombuffer(base64.b64decode(sim[0][1]["data"]), np.uint8), cv2.IMREAD_GRAYSCALE)
    found = detect(image, _logged_camera(by_topic, "sim_camera"), tag_size=0.03, tag_height=0.013, tag_id=0)
    assert image.shape == (480, 640) and len(found) == 1
    expected = seen_through(camera_error(7), run.truth[0])  # the run's first pose, through the camera's error
    assert np.hypot(*(found[0].pose[:2] - expected[:2])) < POS_TOL
    # jaxpush's reader ignores the display topics; the run is as it was
    back = mcap.read(path)
    assert back.settings["other_channels"]["/camera/image"] == 3
    np.testing.assert_array_equal(np.asarray(back.measurements.vision_pose), np.asarray(run.measurements.vision_pose))
    with pytest.raises(ValueError, match="2 images for 3 capture times"):
        mcap.write(tmp_path / "bad.mcap", run, camera_frames=CameraFrames(camera, t, images[:2]))
    with pytest.raises(ValueError, match="uint8 array of the camera's size"):
        mcap.write(tmp_path / "bad.mcap", run, camera_frames=CameraFrames(camera, t[:1], [images[0][:100]]))


def _rotation(q) -> np.ndarray:
    """The rotation matrix (3, 3) of a unit quaternion ``{"x", "y", "z", "w"}``."""
    x, y, z, w = q["x"], q["y"], q["z"], q["w"]
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _logged_camera(by_topic, frame_id):
    """The camera of ``frame_id`` as the log's calibration and transform describe it."""
    _, c = by_topic[f"/{frame_id}/calibration"][1][0]
    _, tf = by_topic[f"/foxglove/tf/{frame_id}"][1][0]
    p = tf["transforms"][0]["translation"]
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = _rotation(tf["transforms"][0]["rotation"]), (p["x"], p["y"], p["z"])
    return Camera(np.reshape(c["K"], (3, 3)), c["D"], T, c["width"], c["height"])


def test_rotation_quaternion_round_trips():
    from jaxpush.io.schemas import rotation_quaternion

    rng = np.random.default_rng(0)
    rotations = [_rot(0, np.pi), _rot(1, np.pi), _rot(2, np.pi), np.diag([1.0, -1.0, -1.0]), np.eye(3)]
    rotations += [_rot(0, a) @ _rot(1, b) @ _rot(2, c) for a, b, c in rng.uniform(-np.pi, np.pi, (50, 3))]
    for R in rotations:
        q = rotation_quaternion(R)
        assert q["w"] >= 0 and abs(sum(v * v for v in q.values()) - 1) < 1e-12
        np.testing.assert_allclose(_rotation(q), R, atol=1e-12)
