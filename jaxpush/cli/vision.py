"""``jaxpush calibrate-camera`` (intrinsics from ChArUco
board views, extrinsics from a tag on the table, to a camera file) and ``jaxpush detect``
(tag poses in camera frames, image files or the frames of video files, to JSON or into an
MCAP log: ``--into LOG.mcap -o OUT.mcap`` writes LOG with its tag stream replaced by the
detections, everything else of it, its masks included, kept, and what made the stream
recorded under ``run.settings["tag_source"]``). OpenCV
(``jaxpush[vision]``) is imported only when one of these commands runs."""

from __future__ import annotations

import json
import math
from pathlib import Path

from jaxpush.cli._common import check_input_file, check_outputs, finite, int_at_least, length, length_at_most, replacing

SMALL_LENGTH = length_at_most(1.0)  # a tag, a board square, a tag plane's height: beyond 1 m it is in mm


def add_commands(sub) -> None:
    """Add the two commands to the ``argparse`` sub-parsers ``sub``."""
    cal = sub.add_parser("calibrate-camera", help="calibrate a camera from ChArUco board views and a tag lying on "
                                                  "the table; write a camera file (JSON)")
    cal.add_argument("images", nargs="+", help="views of the ChArUco board (at least 4, from several directions)")
    cal.add_argument("--table-tag", required=True, help="an image, from the camera in place, of a 36h11 tag lying "
                                                        "flat on the table")
    cal.add_argument("--tag-size", type=SMALL_LENGTH, required=True, help="that tag's black square side (m)")
    cal.add_argument("--tag-pose", type=finite, nargs=3, default=(0.0, 0.0, 0.0), metavar=("X", "Y", "THETA"),
                     help="that tag's planar pose in the world (m, m, rad; default: the origin)")
    cal.add_argument("--tag-id", type=int_at_least(0), default=None, help="that tag's id (when several are seen)")
    cal.add_argument("--board-squares", type=int_at_least(3), nargs=2, default=(7, 5), metavar=("COLUMNS", "ROWS"),
                     help="the board's squares (default: 7 5)")
    cal.add_argument("--square-size", type=SMALL_LENGTH, default=0.030,
                     help="the board's square side (m; default 0.030)")
    cal.add_argument("--marker-size", type=SMALL_LENGTH, default=0.022,
                     help="the board's marker side (m; default 0.022)")
    cal.add_argument("--board-dictionary", default="DICT_5X5_100", help="the board's ArUco dictionary "
                                                                        "(default: %(default)s)")
    cal.add_argument("--out", required=True, help="the camera file to write (JSON)")
    cal.set_defaults(check=check, func=_calibrate)

    det = sub.add_parser("detect", help="detect the object's tag in camera frames; write the tag poses (JSON) or "
                                        "put them into an MCAP log")
    det.add_argument("frames", nargs="+", help="the frames, in capture order: image files, or video files "
                                               "(.avi, .mp4, ...: each gives its frames in order)")
    det.add_argument("--camera", required=True, help="the camera file (jaxpush calibrate-camera)")
    det.add_argument("--tag-size", type=SMALL_LENGTH, required=True, help="the tag's black square side (m)")
    det.add_argument("--tag-height", type=SMALL_LENGTH, required=True,
                     help="the tag plane's height above the table (m)")
    det.add_argument("--tag-id", type=int_at_least(0), default=None, help="the object's tag id (default: every tag; "
                                                                          "with --into, the one tag seen)")
    det.add_argument("--rate-hz", type=length, default=30.0, help="frame rate of image files: image i is captured "
                    "at T0 + i / RATE; a video's frames keep its container's timestamps (default: %(default)s)")
    det.add_argument("--t0", type=finite, default=0.0, help="capture time of the first frame (s, on the log's "
                                                             "clock; default 0)")
    det.add_argument("--latency", type=finite, default=0.0, help="delay from capture to arrival (s; default 0)")
    det.add_argument("--into", default=None, help="an MCAP log whose tag stream the detections replace (needs an "
                                                  ".mcap output)")
    det.add_argument("-o", "--output", required=True, help="the file to write: .json (detections per frame) or "
                                                           ".mcap (with --into)")
    det.set_defaults(check=check, func=_detect)


def check(parser, args) -> None:
    """One-line usage errors (``parser.error``) before any work: missing input files, an
    output that cannot be written, inconsistent options."""
    inputs = list(args.images if args.command == "calibrate-camera" else args.frames)
    inputs += [args.table_tag] if args.command == "calibrate-camera" else [args.camera]
    if args.command == "detect" and args.into:
        inputs.append(args.into)
    for name in inputs:
        check_input_file(parser, name)
    output = Path(args.out if args.command == "calibrate-camera" else args.output)
    if args.command == "detect":
        if output.suffix not in (".json", ".mcap"):
            parser.error(f"-o {output}: give a .json or .mcap file")
        if (output.suffix == ".mcap") != bool(args.into):
            parser.error("-o: an .mcap output needs --into LOG.mcap (the log whose tag stream is replaced), and "
                         "--into an .mcap output")

        if args.latency < 0:
            parser.error(f"--latency: must be >= 0; got {args.latency!r}")
    if output.is_dir():
        parser.error(f"{output}: is a folder; give a file name")
    if args.command == "calibrate-camera":
        sources = {**{f"image {i + 1}": name for i, name in enumerate(args.images)}, "--table-tag": args.table_tag}
        check_outputs(parser, {"--out": args.out}, sources)
    else:
        sources = {**{f"frame {i + 1}": name for i, name in enumerate(args.frames)}, "--camera": args.camera,
                   "--into": args.into}
        check_outputs(parser, {"-o": args.output}, sources)
    if not output.parent.exists() and str(output.parent) not in ("", "."):
        parser.error(f"{output}: the folder {str(output.parent)!r} does not exist")


def _calibrate(args) -> int:
    from jaxpush.vision import Camera, CharucoBoard, calibrate_intrinsics, extrinsics_from_table_tag

    board = CharucoBoard(tuple(args.board_squares), args.square_size, args.marker_size, args.board_dictionary)
    result = calibrate_intrinsics(args.images, board)
    for reason in result.skipped.values():
        print(f"skipped {reason}")
    K = result.K
    print(f"intrinsics from {len(result.used)} views: fx {K[0, 0]:.1f} px, fy {K[1, 1]:.1f} px, principal point "
          f"({K[0, 2]:.1f}, {K[1, 2]:.1f}) px, distortion {', '.join(f'{d:.4g}' for d in result.distortion)}; "
          f"RMS reprojection error {result.rms_px:.3f} px")
    T = extrinsics_from_table_tag(args.table_tag, K, result.distortion, args.tag_size, args.tag_pose,
                                  tag_id=args.tag_id)
    camera = Camera(K, result.distortion, T, result.width, result.height)
    x, y, z = camera.position
    tilt = math.degrees(math.acos(max(-1.0, min(1.0, -T[2, 2]))))
    print(f"camera at ({x:.3f}, {y:.3f}, {z:.3f}) m, its axis {tilt:.1f} deg from straight down")
    with replacing(args.out) as written:
        camera.save(written, rms_px=result.rms_px, views=[str(args.images[i]) for i in result.used],
                    per_view_rms_px=list(result.per_view_rms_px), table_tag=str(args.table_tag),
                    table_tag_size_m=args.tag_size, table_tag_pose=list(args.tag_pose),
                    board=dict(squares=list(board.squares), square_size_m=board.square_size,
                               marker_size_m=board.marker_size, dictionary=board.dictionary))
    print(f"written to {args.out}")
    return 0


def _detect(args) -> int:
    from jaxpush.vision import Camera, detect
    from jaxpush.vision._image import capture_times, frame_sources

    camera = Camera.load(args.camera)
    run = _log_for(args) if args.into else None
    detected, videos = [], []
    for frame in frame_sources(args.frames, videos):
        try:
            found = detect(frame.image, camera, tag_size=args.tag_size, tag_height=args.tag_height, tag_id=args.tag_id)
        except ValueError as error:
            raise ValueError(str(error) if str(error).startswith(frame.name) else f"{frame.name}: {error}") from None
        detected.append((frame, found))
    times, untimed = capture_times([f for f, _ in detected], args.t0, args.rate_hz, {v.path: v.fps for v in videos})
    frames = [(float(t), frame.name, found) for t, (frame, found) in zip(times, detected)]
    for video in videos:
        if video.listed > video.decoded:
            print(f"{video.path}: {video.decoded} of the {video.listed} frames its container lists were decoded; "
                  f"the frames keep the container's timestamps")
    for video in untimed:
        print(f"{video}: its container's timestamps do not increase; its frames are stamped by their index instead")
    seen = sum(bool(d) for _, _, d in frames)
    print(f"{len(frames)} frames, a tag in {seen}")
    if args.into:
        path = _into_log(args, frames, run)
    else:
        path = Path(args.output)
        text = (json.dumps({
            "format": "jaxpush.tag_detections", "camera": str(args.camera),
            "units": {"t_capture": "s", "corners": "px", "pose": "m, m, rad (world; theta: the tag's x axis)",
                      "covariance": "of (x, y, theta): m^2, m rad, rad^2"},
            "tag_size_m": args.tag_size, "tag_height_m": args.tag_height, "rate_hz": args.rate_hz,
            "frames": [{"file": str(name), "t_capture": t, "t_arrival": t + args.latency,
                        "detections": [{"id": d.id, "corners": d.corners.tolist(), "pose": d.pose.tolist(),
                                        "covariance": d.covariance.tolist(), "residual_m": d.residual}
                                       for d in dets]} for t, name, dets in frames]}, indent=1) + "\n")
        with replacing(path) as written:
            written.write_text(text)
    print(f"written to {path}")
    return 0


def _log_for(args):
    """The log ``args.into`` as a :class:`jaxpush.Run`; ``ValueError`` naming ``--t0`` or
    ``--latency`` when the first frame's capture or arrival is a time the log cannot hold."""
    from jaxpush.io import mcap

    run = mcap.read(args.into)
    epoch = float(run.streams.epoch) if run.streams is not None else 0.0
    for flag, t in (("--t0", args.t0), ("--latency", args.t0 + args.latency)):
        _check_log_time(flag, t, epoch, args.into)
    return run


def _check_log_time(flag: str, t: float, epoch: float, log) -> None:
    """``ValueError`` naming ``flag`` unless ``t`` (s on the log's clock) is a time the log
    ``log`` (clock at ``epoch`` s at t = 0) can hold: integer nanoseconds from 0 to 2^63."""
    if not 0 <= (epoch + t) * 1e9 < 2.0 ** 63:
        raise ValueError(f"{flag}: that puts the first frame at {t!r} s on the log's clock, {epoch + t!r} s after the "
                         f"clock's zero; {log} holds times from 0 to {2.0 ** 63 / 1e9:.4g} s (its epoch is "
                         f"{epoch!r} s)")


def _check_overlap(frames, run) -> None:
    """``ValueError`` naming ``--t0`` when no frame's capture time (s, the log's clock) lies
    within the log's ticks: the tag stream would deliver nothing."""
    t_start = float(run.settings["ticks"]["t0"])
    t_end = t_start + float(run.t[-1])
    times = [t for t, _, _ in frames]
    if times and (max(times) < t_start or min(times) > t_end):
        raise ValueError(f"--t0: the frames are captured at {min(times):.6g}-{max(times):.6g} s on the log's "
                         f"clock, outside its ticks ({t_start:.6g}-{t_end:.6g} s): none would reach the log")


def _into_log(args, frames, run) -> Path:
    """Write the log ``args.into`` (read as ``run``) with its tag stream replaced by the
    detections to ``args.output``."""
    import dataclasses

    import numpy as np

    from jaxpush.io import mcap
    from jaxpush.measurements import Measurements
    from jaxpush.streams import TickSettings, assemble
    from jaxpush.vision import to_tag_samples

    ids = sorted({d.id for _, _, dets in frames for d in dets})
    tag_id = args.tag_id
    if tag_id is None:
        if len(ids) > 1:
            raise ValueError(f"the frames show several tags ({', '.join(map(str, ids))}); pass --tag-id")
        tag_id = ids[0] if ids else 0
    _check_overlap(frames, run)
    tags = to_tag_samples([(t, dets) for t, _, dets in frames], tag_id, args.latency)
    ticks = run.settings["ticks"]
    settings = TickSettings(ticks["rate_hz"], ticks["tags"], ticks["max_tag_delay_s"], ticks["contact_threshold"])
    source = {"by": "jaxpush detect", "camera": str(args.camera), "tag_id": int(tag_id), "frames": len(frames),
              "frames_with_tag": len(tags), "first_frame": str(frames[0][1]) if frames else None,
              "t0_s": args.t0, "rate_hz": args.rate_hz, "latency_s": args.latency, "tag_size_m": args.tag_size,
              "tag_height_m": args.tag_height, "replaced_in": str(args.into)}
    streams = dataclasses.replace(run.streams, tags=tags, settings={**run.streams.settings, "tag_source": source})
    again = assemble(streams, settings, t_start=ticks["t0"], t_end=ticks["t0"] + float(run.t[-1]))
    # keep what the input log masked on its ticks (zeroed forces, contact flags): only the tag changes
    m, kept = again.measurements, run.measurements
    again = dataclasses.replace(again, measurements=Measurements(m.vision_pose, m.vision_valid, kept.finger_pos,
                                                                 kept.finger_force, kept.contact))
    print(f"{args.into}: its tag stream replaced by {len(tags)} frames of tag {tag_id} "
          f"(delivered on {np.mean(np.asarray(again.measurements.vision_valid)):.0%} of its ticks)")
    with replacing(args.output) as written:
        mcap.write(written, again)
    return Path(args.output)
