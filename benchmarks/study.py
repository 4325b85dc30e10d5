"""What the benchmark and experiment scripts share: their command line on simulated
standard-procedure logs, where their results go, and the JSON they write.

A benchmark imports it as ``study`` (``python benchmarks/NAME.py`` puts this folder first
on the module path); an experiment that uses it runs as a module from the repository root,
``python -m experiments.NAME``, and imports ``benchmarks.study``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def study_arguments(doc: str, quick_help: str, argv=None, *, seeds: int = 5, quick_seeds: int = 1):
    """The command line of a study on simulated standard-procedure logs: ``--quick``,
    ``--seeds`` (default ``seeds``, quick ``quick_seeds``) and ``--ticks`` (the common log
    length, 4950). Returns the parsed arguments with ``seed_list`` (the seeds to run)."""
    parser = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help=quick_help)
    parser.add_argument("--seeds", type=int, default=None, help=f"seeds (default {seeds}, quick {quick_seeds})")
    parser.add_argument("--ticks", type=int, default=4950, help="common log length (default %(default)s)")
    args = parser.parse_args(argv)
    args.seed_list = list(range(args.seeds or (quick_seeds if args.quick else seeds)))
    return args


def result_path(folder, stem: str, quick: bool, suffix: str = ".json") -> Path:
    """``folder/stem.suffix``, or ``stem_quick.suffix`` for a ``--quick`` run (so that it never
    overwrites the full results); creates the folder."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    return folder / f"{stem}{'_quick' if quick else ''}{suffix}"


def machine() -> dict:
    """Where and with what a benchmark ran: JAX's backend and version, the platform, Python,
    the CPU count (the results page's source line reads them)."""
    import os
    import platform

    import jax

    return {"backend": jax.default_backend(), "platform": platform.platform(), "python": platform.python_version(),
            "jax": jax.__version__, "cpus": os.cpu_count()}


def save_figure(fig, folder, stem: str, quick: bool, dpi: int = 120) -> Path:
    """Save the matplotlib ``fig`` as ``<stem>.png`` in ``folder`` (``<stem>_quick.png`` for a
    quick run), close it and return the path."""
    import matplotlib.pyplot as plt

    path = Path(folder) / (f"{stem}_quick.png" if quick else f"{stem}.png")
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def write_result(folder, stem: str, quick: bool, result: dict, start: float) -> Path:
    """Write ``result`` with its ``runtime_s`` (since ``start``, ``time.perf_counter()``) as
    JSON to :func:`result_path`; prints and returns the path."""
    result["runtime_s"] = time.perf_counter() - start
    path = result_path(folder, stem, quick)
    path.write_text(json.dumps(result, indent=1))
    print(f"\ntotal {result['runtime_s']:.0f} s; wrote {path}")
    return path


def timed_calls(f, argument, repeats: int) -> tuple[float, list]:
    """``f(argument)`` called once to compile, then ``repeats`` times: the median wall time
    (s) and every call's, each waited for with ``jax.block_until_ready``."""
    import jax

    jax.block_until_ready(f(argument))
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(f(argument))
        times.append(time.perf_counter() - t)
    return float(np.median(times)), times
