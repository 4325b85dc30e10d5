"""``jaxpush serve`` and ``jaxpush replay``: the live estimator behind ZeroMQ sockets, and a
log played into it in real time (``docs/wire.md``)."""

from __future__ import annotations

import json
import signal
import sys
import threading
from pathlib import Path

from jaxpush.cli._common import (add_camera_offset, add_shape, check_input_file, check_outputs, describe_offset,
                                 int_at_least, load_params, positive, replacing, with_camera_offset)

SENSORS, ESTIMATES = "tcp://127.0.0.1:5555", "tcp://127.0.0.1:5556"


def add_commands(sub) -> None:
    """Add the two commands to the ``argparse`` sub-parsers ``sub``."""
    serve = sub.add_parser("serve", help="run the live estimator: sensor messages in on ZeroMQ, estimates out "
                                         "(docs/wire.md); Ctrl-C stops it")
    add_shape(serve, required=True)
    serve.add_argument("--finger-radius", type=positive, default=None,
                       help="m (default: the parameter file's, else Params.default's)")
    serve.add_argument("--fingers", type=int_at_least(1), default=2, help="fingers reported (default: %(default)s)")
    serve.add_argument("--params", default=None, help="parameters saved by Params.save or jaxpush calibrate")
    serve.add_argument("--window", type=int_at_least(1), default=200, help="window size N (default: %(default)s)")
    serve.add_argument("--iterations", type=int_at_least(1), default=2, help="LM iterations per tick")
    serve.add_argument("--rate", type=positive, default=100.0, help="ticks per second (default: %(default)s)")
    serve.add_argument("--tags", choices=("capture", "arrival"), default="capture",
                       help="late tag frames in their capture slot (default) or on arrival")
    serve.add_argument("--sensors", default=SENSORS, help="endpoint to bind for sensor messages (PULL; default: "
                                                          "%(default)s)")
    serve.add_argument("--estimates", default=ESTIMATES, help="endpoint to bind for estimates (PUB; default: "
                                                              "%(default)s)")
    serve.add_argument("--record", default=None, help="record the session to this .mcap file")
    serve.add_argument("--view", type=int_at_least(0), default=None, metavar="PORT",
                       help="publish a Foxglove live view on ws://127.0.0.1:PORT (needs jaxpush[view])")
    serve.add_argument("--duration", type=positive, default=None, help="stop after this many seconds")
    serve.add_argument("--stats", default=None, help="write the loop's timing and counters to this JSON file on exit")
    serve.add_argument("--report-every", type=positive, default=None, metavar="S",
                       help="print a 'report: {json}' line (memory, compilations, queue lengths) every S seconds")
    add_camera_offset(serve)
    serve.add_argument("--save-params", default=None, metavar="FILE",
                       help="on stop, write the parameters served with, the camera offset learnt as their "
                            "camera_correction (with --camera-offset or a file's camera_offset_prior), to FILE "
                            "for the next run's --params")
    serve.add_argument("--all-cpus", action="store_true",
                       help="leave XLA its thread pool (default: one CPU thread beside the loop)")
    serve.set_defaults(check=_check_serve, func=_serve)

    replay = sub.add_parser("replay", help="play a log's sensor streams into a running jaxpush serve in real time")
    replay.add_argument("file", help="the .mcap log")
    replay.add_argument("--to", default=SENSORS, help="the server's sensor endpoint (default: %(default)s)")
    replay.add_argument("--speed", type=positive, default=1.0, help="playback speed (default: %(default)s)")
    replay.add_argument("--seconds", type=positive, default=None, help="play only this much of the log")
    replay.set_defaults(check=lambda parser, args: check_input_file(parser, args.file),
                        func=_replay)


def _check_serve(parser, args) -> None:
    """One-line usage errors before any work: outputs that are inputs, a folder to write the
    recording or the statistics in that does not exist, an unreadable parameter file. The
    one-thread CPU set-up comes before the parameters: reading them is a JAX computation,
    after which it cannot be made."""
    for name in ("record", "stats"):
        path = getattr(args, name)
        if path is not None and not Path(path).resolve().parent.is_dir():
            parser.error(f"--{name} {path}: the folder does not exist")
    if args.save_params is not None and not Path(args.save_params).resolve().parent.is_dir():
        parser.error(f"--save-params {args.save_params}: the folder does not exist")
    check_outputs(parser, {"--record": args.record, "--stats": args.stats, "--save-params": args.save_params},
                  {"--params": args.params})
    if not args.all_cpus:
        from jaxpush.realtime import use_one_cpu_thread

        use_one_cpu_thread()
    args.loaded_params = load_params(parser, args.params)


def _serve(args) -> int:
    from jaxpush import Params, shapes
    from jaxpush.live.estimator import timing_summary
    from jaxpush.live.server import Server

    shape = shapes.get(args.shape)
    params = Params.default(shape) if args.loaded_params is None else args.loaded_params.for_shape(shape)
    if args.finger_radius is not None:
        params = params.replace(finger_radius=args.finger_radius)
    params = with_camera_offset(params, args.camera_offset)
    view = None
    if args.view is not None:
        from jaxpush.live.view import LiveView

        view = LiveView(shape, finger_radius=float(params.finger_radius), port=args.view)
    server = Server(shape, params, finger_radius=float(params.finger_radius), num_fingers=args.fingers,
                    size=args.window, iterations=args.iterations, rate_hz=args.rate, tags=args.tags,
                    sensors=args.sensors, estimates=args.estimates, record=args.record, view=view)
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    from jaxpush.realtime import compile_count

    compile_count()  # count compilations from here on
    server.start()
    print(f"serving: sensors on {server.sensors_endpoint}, estimates on {server.estimates_endpoint}"
          + (f", view on ws://127.0.0.1:{view.port}" if view is not None else "")
          + ("" if server.recorder is None else
             f", recording to {server.recorder.partial} (renamed {args.record} when the server stops)"), flush=True)
    try:
        _wait(stop, server, args.duration, args.report_every)
    finally:
        server.stop()
    stats = {**timing_summary(server.estimator.timing), **server.report(), "counts": server.estimator.counts}
    print(f"stopped: {stats['ticks']} ticks, {stats['missed_deadline_fraction']:.2%} past their deadline, "
          f"latency p50 {stats['p50_ms']:.2f} ms, p99 {stats['p99_ms']:.2f} ms; {server.received} messages",
          flush=True)
    if args.stats is not None:
        with replacing(args.stats) as written:
            written.write_text(json.dumps(stats, indent=1))
    _save_params(args, server.estimator, params)
    if server.recorder is not None and server.recorder.error is not None:
        print(f"jaxpush serve: not recorded to {args.record}: {server.recorder.error}", file=sys.stderr)
        return 1
    if args.record is not None:
        print(f"recorded: {args.record}")
    return 0


def _save_params(args, estimator, params) -> None:
    """``--save-params``: the parameters served with, the offset learnt as the camera correction."""
    if args.save_params is None:
        return
    state = estimator.state
    if state.offset:
        offset = state.camera_offset
        params = params.replace(camera_correction=offset)
        print(f"camera offset learnt: {describe_offset(offset, state.camera_offset_covariance)}", flush=True)
    with replacing(args.save_params) as written:
        params.save(written, method="jaxpush serve", notes="camera_correction: the offset learnt on line"
                    if state.offset else "the parameters served with")
    print(f"parameters saved: {args.save_params}", flush=True)


def _wait(stop: threading.Event, server, duration, every):
    """Until ``stop`` is set or ``duration`` s have passed, printing a report every ``every`` s
    and, once, a warning when some fingers stay silent while others report (no tick can be
    built: the sender has fewer fingers than ``--fingers``)."""
    import sys
    import time

    end = None if duration is None else time.monotonic() + duration
    next_report = None if every is None else time.monotonic() + every
    warned = False
    while not stop.is_set():
        now = time.monotonic()
        if end is not None and now >= end:
            return
        step = min(x for x in (None if end is None else end - now, None if next_report is None else next_report - now,
                               1.0) if x is not None)
        if stop.wait(max(step, 0.0)):
            return
        if not warned and server.estimator.counts["ticks_waiting_for_fingers"] >= 100:
            silent = server.estimator.silent_fingers
            print(f"jaxpush serve: warning: finger(s) {', '.join(map(str, silent))} of {server.estimator.num_fingers} "
                  f"have sent no sample with a position and a force, so no tick is built; if the robot has "
                  f"{server.estimator.num_fingers - len(silent)}, start with --fingers "
                  f"{server.estimator.num_fingers - len(silent)}", file=sys.stderr, flush=True)
            warned = True
        if next_report is not None and time.monotonic() >= next_report:
            print(f"report: {json.dumps(server.report())}", flush=True)
            next_report += every


def _replay(args) -> int:
    from jaxpush.io import mcap
    from jaxpush.live.replay import replay

    run = mcap.read(args.file, on_fault="mask")
    print(f"replaying {args.file} into {args.to} at {args.speed}x", flush=True)
    counts = replay(run.streams, args.to, speed=args.speed, limit_s=args.seconds)
    print(f"sent {counts['sent']} messages; at most {counts['late_ms_max']:.1f} ms behind schedule")
    return 0


__all__ = ["add_commands"]
