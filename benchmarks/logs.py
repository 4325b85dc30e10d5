"""Throughput and size of the MCAP log format, and what the format adds to ``jaxpush estimate``.

On the simulated standard procedure (rect1 on plywood, seed 0, about 50 s):

- ``write`` and ``read`` throughput (ticks per second; median of ``--repeats``), and the
  file's size in bytes per minute of log, without and with the window's estimates;
- ``jaxpush estimate`` as a user runs it (a fresh process: import, read, compile, estimate,
  write, figure), against ``WindowEstimator.run_with_covariance`` on the same ticks in this
  process (compile included, and again compiled), and the format's own share: reading the
  log plus writing the copy with the estimates.

Usage: ``python benchmarks/logs.py [--repeats 3]``; writes ``benchmarks/results/logs.json``.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import jaxpush
from jaxpush.io import mcap

RESULTS = Path(__file__).parent / "results" / "logs.json"


def _median_time(f, repeats):
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        out = f()
        times.append(time.perf_counter() - start)
    return float(np.median(times)), out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    run = jaxpush.sim.standard_procedure("rect1", "plywood", seed=0)
    T, minutes = len(run), float(run.t[-1]) / 60
    folder = Path(tempfile.mkdtemp(prefix="jaxpush-logs-"))
    plain, with_estimates, copied = folder / "push.mcap", folder / "estimated.mcap", folder / "copy.mcap"

    write_s, _ = _median_time(lambda: mcap.write(plain, run), args.repeats)
    read_s, back = _median_time(lambda: mcap.read(plain), args.repeats)
    same = all(np.array_equal(np.asarray(getattr(back.measurements, f)), np.asarray(getattr(run.measurements, f)))
               for f in ("vision_pose", "vision_valid", "finger_pos", "finger_force"))

    est = jaxpush.WindowEstimator(run.shape, run.default_params())
    start = time.perf_counter()
    poses, health, covariances = est.run_with_covariance(back.measurements)
    np.asarray(poses)
    cold_s = time.perf_counter() - start
    warm_s, _ = _median_time(lambda: np.asarray(est.run_with_covariance(back.measurements)[0]), args.repeats)
    estimates = mcap.Estimates(np.asarray(poses), np.asarray(covariances), np.asarray(health.fresh))
    mcap.write(with_estimates, run, estimates)
    add_s, _ = _median_time(lambda: mcap.add_estimates(plain, copied, back, estimates), args.repeats)

    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "jaxpush.cli", "estimate", str(plain), "-o",
                           str(folder / "cli.mcap")], capture_output=True, text=True, timeout=900)
    cli_s = time.perf_counter() - start
    if done.returncode != 0:
        raise RuntimeError(f"jaxpush estimate failed: {done.stderr}")

    out = {
        "machine": platform.platform(), "log": {"ticks": T, "seconds": float(run.t[-1]), "fingers": 2},
        "write": {"seconds": write_s, "ticks_per_s": T / write_s},
        "read": {"seconds": read_s, "ticks_per_s": T / read_s, "same_run": bool(same)},
        "size": {"bytes": plain.stat().st_size, "bytes_per_minute": plain.stat().st_size / minutes,
                 "with_estimates_bytes_per_minute": with_estimates.stat().st_size / minutes},
        "estimate": {"cli_wall_s": cli_s, "window_run_cold_s": cold_s, "window_run_warm_s": warm_s,
                     "format_share_s": read_s + add_s, "read_s": read_s, "add_estimates_s": add_s},
    }
    w, r, z, e = out["write"], out["read"], out["size"], out["estimate"]
    print(f"simulated standard procedure: {T} ticks, {run.t[-1]:.1f} s, 2 fingers")
    print(f"write: {w['seconds']:.2f} s ({w['ticks_per_s']:.0f} ticks/s); read: {r['seconds']:.2f} s "
          f"({r['ticks_per_s']:.0f} ticks/s), same run: {r['same_run']}")
    print(f"size: {z['bytes_per_minute'] / 1e6:.2f} MB per minute of log ({z['with_estimates_bytes_per_minute'] / 1e6:.2f}"
          f" MB with the window's estimates)")
    print(f"jaxpush estimate (fresh process): {e['cli_wall_s']:.1f} s; WindowEstimator.run_with_covariance here: "
          f"{e['window_run_cold_s']:.1f} s with compile, {e['window_run_warm_s']:.2f} s compiled; the format's share "
          f"(read + copy with estimates): {e['format_share_s']:.2f} s")
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(out, indent=2))
    print(f"written to {RESULTS}")
    for path in folder.iterdir():
        path.unlink()
    folder.rmdir()


if __name__ == "__main__":
    main()
