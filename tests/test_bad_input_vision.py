"""Bad input to the camera front end: detect, Camera files, the ChArUco board, the table-tag
extrinsics, video frames and the detect / calibrate-camera commands. Each case is refused
with a message naming the argument, field or file (or, for a video, handled as documented).
NumPy/OpenCV only: no JAX compiles."""

from __future__ import annotations

import json

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from jaxpush import shapes  # noqa: E402
from jaxpush.cli import main  # noqa: E402
from jaxpush.vision import Camera, CharucoBoard, detect, extrinsics_from_table_tag, render_tag_scene  # noqa: E402
from jaxpush.vision._image import Frame, capture_times, frame_sources  # noqa: E402

TAG, HEIGHT = 0.04, 0.013


@pytest.fixture(scope="module")
def camera():
    return Camera.looking_down(640, 480, 60, 0.5)


@pytest.fixture(scope="module")
def image(camera):
    return render_tag_scene(camera, (0.0, 0.0, 0.3), np.asarray(shapes.get("rect1").vertices), tag_id=3,
                            tag_size=TAG, tag_height=HEIGHT, rng=np.random.default_rng(0))


@pytest.fixture
def files(tmp_path, camera, image):
    """A camera file and one frame (PNG) of the tag, in ``tmp_path``."""
    frame = tmp_path / "frame.png"
    cv2.imwrite(str(frame), image)
    return camera.save(tmp_path / "camera.json"), frame


def _cli(argv, capsys):
    """``(exit status, stderr)`` of the command line ``argv`` (a usage error's exit included)."""
    capsys.readouterr()
    try:
        status = main([str(a) for a in argv])
    except SystemExit as stop:
        status = stop.code
    return status, capsys.readouterr().err


def _one_line_error(err, *parts):
    assert err.startswith("jaxpush: error: ") and err.count("\n") == 1, err
    for part in parts:
        assert part in err, err


def test_a_good_frame_is_detected(camera, image):
    assert [d.id for d in detect(image, camera, tag_size=TAG, tag_height=HEIGHT)] == [3]


# --- detect's arguments --------------------------------------------------------------------

@pytest.mark.parametrize("settings, message", [
    ({"tag_size": 40}, "tag_size must be a finite length > 0 and <= 1.0 (m; a length in mm?); got 40"),
    ({"tag_height": 13}, "tag_height must be a finite length of size <= 1.0 (m; a length in mm?); got 13"),
    ({"tag_size": "0.04"}, "tag_size must be a number (m); got '0.04' (str)"),
    ({"tag_size": True}, "tag_size must be a number (m); got True (bool)"),
    ({"tag_height": None}, "tag_height must be a number (m); got None"),
    ({"tag_id": "3"}, "tag_id must be an integer >= 0"),
    ({"tag_id": -1}, "tag_id must be an integer >= 0"),
    ({"quiet_cells": float("nan")}, "quiet_cells must be >= 0"),
    ({"quiet_cells": "1"}, "quiet_cells must be a number"),
    ({"corner_sigma_px": float("nan")}, "corner_sigma_px must be > 0"),
    ({"tag_height": 0.6}, "tag_height 0.6 m is at or above the camera (0.500 m"),
], ids=["tag_size_mm", "tag_height_mm", "tag_size_string", "tag_size_bool", "tag_height_none", "tag_id_string",
        "tag_id_negative", "quiet_cells_nan", "quiet_cells_string", "corner_sigma_nan", "tag_plane_above_camera"])
def test_detect_refuses_bad_settings_naming_them(camera, image, settings, message):
    kwargs = {"tag_size": TAG, "tag_height": HEIGHT, **settings}
    with pytest.raises(ValueError) as error:
        detect(image, camera, **kwargs)
    assert str(error.value).startswith("detect: ") and message in str(error.value)


def test_detect_refuses_what_is_not_a_camera(image):
    with pytest.raises(ValueError, match="detect: camera must be a jaxpush.vision.Camera; got NoneType"):
        detect(image, None, tag_size=TAG, tag_height=HEIGHT)


def test_a_folder_is_not_an_image(tmp_path, camera):
    with pytest.raises(ValueError, match=f"{tmp_path}: is a folder, not an image file"):
        detect(tmp_path, camera, tag_size=TAG, tag_height=HEIGHT)


@pytest.mark.parametrize("bad, message", [
    (np.zeros((480, 640), np.float64), "image must be a uint8 array"),
    (np.zeros((480, 640), np.uint16), "got dtype uint16"),
    (np.zeros((480, 640, 5), np.uint8), "got (480, 640, 5)"),
    (np.zeros((0, 0), np.uint8), "the image is 0 x 0 px but the camera was calibrated at 640 x 480 px"),
], ids=["float", "uint16", "five_channels", "empty"])
def test_detect_refuses_images_of_the_wrong_kind(camera, bad, message):
    with pytest.raises(ValueError) as error:
        detect(bad, camera, tag_size=TAG, tag_height=HEIGHT)
    assert message in str(error.value)


# --- the camera ----------------------------------------------------------------------------

def test_a_camera_translation_in_mm_is_refused(camera):
    T = camera.T_world_camera.copy()
    T[:3, 3] *= 1000
    with pytest.raises(ValueError, match=r"Camera.T_world_camera: the camera is 500 m from the world origin, more "
                                         r"than 10.0 m \(m; a translation in mm\?\)"):
        camera.with_pose(T)


def _camera_file(tmp_path, camera, change=None, text=None):
    path = tmp_path / "camera.json"
    if text is None:
        data = camera.to_dict()
        change(data)
        text = json.dumps(data)
    path.write_text(text)
    return path


@pytest.mark.parametrize("change, message", [
    (lambda d: [row.__setitem__(3, row[3] * 1000) for row in d["T_world_camera"][:3]], "a translation in mm?"),
    (lambda d: d["K"][0].__setitem__(2, 1e6), "Camera.K: the principal point (1000000.0, 239.5) px lies far outside "
                                             "the 640 x 480 px image"),
    (lambda d: d["K"][0].__setitem__(0, float("nan")), "Camera.K must be finite"),
    (lambda d: d.pop("width"), "camera file lacks width"),
    (lambda d: d.__setitem__("width", "640"), "Camera.width must be an integer >= 1 (pixels); got '640'"),
    (lambda d: d.__setitem__("distortion", [0, 0, 0, 0]), "Camera.distortion must have shape (5,); got (4,)"),
], ids=["translation_mm", "principal_point_far_off", "nan_focal_length", "missing_width", "width_string",
        "four_distortion_terms"])
def test_bad_camera_files_are_refused_naming_the_file_and_field(tmp_path, camera, change, message):
    path = _camera_file(tmp_path, camera, change)
    with pytest.raises(ValueError) as error:
        Camera.load(path)
    assert str(error.value).startswith(f"{path}: ") and message in str(error.value)


def test_a_deeply_nested_camera_file_is_refused_naming_it(tmp_path, camera):
    path = _camera_file(tmp_path, camera, text="[" * 100_000 + "]" * 100_000)
    with pytest.raises(ValueError, match=f"{path}: not a readable JSON file \\(nested too deeply"):
        Camera.load(path)


# --- calibration: the board and the table tag ------------------------------------------------

def test_a_board_square_in_mm_is_refused():
    with pytest.raises(ValueError, match=r"CharucoBoard.square_size must be a finite length > 0 and <= 1.0 "
                                         r"\(m; a length in mm\?\); got 30"):
        CharucoBoard(square_size=30, marker_size=0.022)


def test_a_table_tag_size_in_mm_is_refused(camera, image):
    with pytest.raises(ValueError, match=r"extrinsics_from_table_tag: tag_size must be a finite length > 0 and "
                                         r"<= 1.0 \(m; a length in mm\?\); got 80"):
        extrinsics_from_table_tag(image, camera.K, camera.distortion, 80)


@pytest.mark.parametrize("flag, value", [("--tag-size", "80"), ("--square-size", "30"), ("--marker-size", "22")])
def test_calibrate_camera_refuses_lengths_in_mm(tmp_path, files, capsys, flag, value):
    _, frame = files
    argv = ["calibrate-camera", frame, "--table-tag", frame, "--tag-size", "0.08", "--out", tmp_path / "c.json"]
    status, err = _cli([*argv, flag, value], capsys)  # given twice, the last counts
    assert status == 2
    _one_line_error(err, f"argument {flag}: must be a length > 0 and <= 1.0 in metres (a length in mm?); "
                         f"got '{value}'")
    assert not (tmp_path / "c.json").exists()


def test_calibrate_camera_refuses_a_folder_of_views(tmp_path, files, capsys):
    _, frame = files
    (tmp_path / "views").mkdir()
    status, err = _cli(["calibrate-camera", tmp_path / "views", "--table-tag", frame, "--tag-size", "0.08",
                        "--out", tmp_path / "c.json"], capsys)
    assert status == 2
    _one_line_error(err, f"{tmp_path / 'views'}: is a folder; give the files in it")


# --- the detect command -------------------------------------------------------------------

@pytest.mark.parametrize("flag, value", [("--tag-size", "40"), ("--tag-height", "13")])
def test_detect_command_refuses_lengths_in_mm(tmp_path, files, capsys, flag, value):
    camera_file, frame = files
    argv = ["detect", frame, "--camera", camera_file, "--tag-size", TAG, "--tag-height", HEIGHT,
            "-o", tmp_path / "tags.json"]
    argv[argv.index(flag) + 1] = value
    status, err = _cli(argv, capsys)
    assert status == 2
    _one_line_error(err, f"argument {flag}: must be a length > 0 and <= 1.0 in metres (a length in mm?)")


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    from jaxpush.io import mcap
    from jaxpush.sim import random_pushes

    return mcap.write(tmp_path_factory.mktemp("log") / "log.mcap", random_pushes("rect1", seed=3, num_pushes=1))


@pytest.mark.parametrize("flag, value", [("--t0", "1e12"), ("--t0", "-5"), ("--latency", "1e12")])
def test_detect_into_refuses_times_the_log_cannot_hold(tmp_path, files, log, capsys, flag, value):
    camera_file, frame = files
    status, err = _cli(["detect", frame, "--camera", camera_file, "--tag-size", TAG, "--tag-height", HEIGHT,
                        flag, value, "--into", log, "-o", tmp_path / "out.mcap"], capsys)
    assert status == 2
    _one_line_error(err, f"{flag}: that puts the first frame at {float(value)!r} s on the log's clock",
                    "holds times from 0 to")
    assert not (tmp_path / "out.mcap").exists()


def test_detect_into_refuses_frames_outside_the_log(tmp_path, files, log, capsys):
    camera_file, frame = files
    status, err = _cli(["detect", frame, "--camera", camera_file, "--tag-size", TAG, "--tag-height", HEIGHT,
                        "--t0", "5000", "--into", log, "-o", tmp_path / "out.mcap"], capsys)
    assert status == 2
    _one_line_error(err, "--t0: the frames are captured at 5000-5000 s on the log's clock, outside its ticks")


def test_detect_command_refuses_a_deeply_nested_camera_file(tmp_path, files, capsys):
    _, frame = files
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100_000 + "]" * 100_000)
    status, err = _cli(["detect", frame, "--camera", deep, "--tag-size", TAG, "--tag-height", HEIGHT,
                        "-o", tmp_path / "tags.json"], capsys)
    assert status == 2
    _one_line_error(err, f"{deep}: not a readable JSON file (nested too deeply")


def test_detect_command_refuses_a_folder_of_frames(tmp_path, files, capsys):
    camera_file, _ = files
    (tmp_path / "frames").mkdir()
    status, err = _cli(["detect", tmp_path / "frames", "--camera", camera_file, "--tag-size", TAG,
                        "--tag-height", HEIGHT, "-o", tmp_path / "tags.json"], capsys)
    assert status == 2
    _one_line_error(err, f"{tmp_path / 'frames'}: is a folder; give the files in it")


# --- video timestamps -----------------------------------------------------------------------

class DroppingCapture:
    """A stand-in for ``cv2.VideoCapture`` over ``frames`` whose container timestamps (ms) are
    ``stamps_ms``: a frame the decoder dropped is simply absent (its timestamp skipped)."""

    def __init__(self, frames, stamps_ms, listed, fps=30.0):
        self.frames, self.stamps, self.listed, self.fps, self.at = frames, stamps_ms, listed, fps, -1

    def isOpened(self):
        return True

    def read(self):
        self.at += 1
        return (True, self.frames[self.at]) if self.at < len(self.frames) else (False, None)

    def get(self, what):
        return {cv2.CAP_PROP_POS_MSEC: self.stamps[min(self.at, len(self.stamps) - 1)],
                cv2.CAP_PROP_FRAME_COUNT: self.listed, cv2.CAP_PROP_FPS: self.fps}[what]

    def release(self):
        pass


def test_a_dropped_video_frame_leaves_a_gap_not_a_shift(tmp_path, image):
    video = tmp_path / "v.avi"
    video.write_bytes(b"stand-in")
    bgr = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    stamps = [0.0, 1000 / 30, 3000 / 30, 4000 / 30]  # frame 2 of 5 dropped by the decoder
    summaries = []
    frames = list(frame_sources([video], summaries, lambda path: DroppingCapture([bgr] * 4, stamps, 5)))
    assert [f.name for f in frames] == [f"{video}#{i}" for i in range(4)]
    times, untimed = capture_times(frames, 2.0, 30.0, {str(video): 30.0})
    np.testing.assert_allclose(times, 2.0 + np.array([0, 1, 3, 4]) / 30, atol=1e-12)
    assert untimed == [] and summaries[0].decoded == 4 and summaries[0].listed == 5
    # an image after the video follows its last frame by one frame interval
    times, _ = capture_times([*frames, Frame("after.png", "after.png")], 2.0, 30.0, {str(video): 30.0})
    assert times[-1] == pytest.approx(2.0 + 5 / 30)


def test_video_timestamps_that_do_not_increase_fall_back_to_the_frame_index(tmp_path):
    frames = [Frame(f"v.avi#{i}", None, "v.avi", 0.0) for i in range(3)]  # a backend that reports 0 throughout
    times, untimed = capture_times(frames, 1.0, 10.0, {"v.avi": 25.0})
    np.testing.assert_allclose(times, 1.0 + np.arange(3) / 25)
    assert untimed == ["v.avi"]


def test_detect_command_stamps_video_frames_by_the_container(tmp_path, files, image, capsys, monkeypatch):
    camera_file, _ = files
    video = tmp_path / "v.avi"
    video.write_bytes(b"stand-in")
    bgr = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    stamps = [0.0, 1000 / 30, 3000 / 30]
    monkeypatch.setattr(cv2, "VideoCapture", lambda path: DroppingCapture([bgr] * 3, stamps, 4))
    out = tmp_path / "tags.json"
    capsys.readouterr()
    assert main(["detect", str(video), "--camera", str(camera_file), "--tag-size", str(TAG), "--tag-height",
                 str(HEIGHT), "--t0", "1.0", "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "3 frames, a tag in 3" in printed
    assert f"{video}: 3 of the 4 frames its container lists were decoded" in printed
    assert [f["t_capture"] for f in json.loads(out.read_text())["frames"]] == pytest.approx(
        [1.0, 1.0 + 1 / 30, 1.0 + 3 / 30])


def test_a_written_video_gives_its_container_timestamps(tmp_path, image):
    video = tmp_path / "v.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (640, 480))
    assert writer.isOpened()
    for _ in range(4):
        writer.write(cv2.cvtColor(image, cv2.COLOR_GRAY2BGR))
    writer.release()
    summaries = []
    frames = list(frame_sources([video], summaries))
    np.testing.assert_allclose([f.t_video for f in frames], np.arange(4) / 25, atol=1e-6)
    times, untimed = capture_times(frames, 0.5, 30.0, {s.path: s.fps for s in summaries})
    np.testing.assert_allclose(times, 0.5 + np.arange(4) / 25, atol=1e-6)
    assert untimed == []
