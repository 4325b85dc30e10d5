"""Parameter study: the window smoother (and the batch smoother) under other settings.

Why the default stationary prior is (1.0 mm, 1.12 mm, 0.5°) per tick rather than the
paper's (0.114 mm, 0.128 mm, 1.29°), and what the other missed targets of Table II
(``benchmarks/accuracy.py``) come from: on the simulated standard procedure (rect1 on
plywood, 5 seeds), the window 200 and the batch smoother with other stationary-prior
sigmas, the true pressure constant, the motion cost's σ × 10, either touch cost off, three
LM iterations per tick, and the simulator without its tag bias. What it found is written
up in ``docs/findings.md``.

Usage: ``python -m experiments.parameter_study [--quick]`` (from the repository root); writes
``experiments/results/parameter_study.json`` and ``parameter_study.png`` (``--quick``: one
seed, three variants, with the suffix ``_quick``).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

import jaxpush
from jaxpush import plots
from jaxpush.evaluation import SimulatedLogs, format_table, over_seeds
from benchmarks.study import result_path, study_arguments, write_result
from jaxpush.params import DEG, MM, PAPER_STATIONARY_SIGMAS

RESULTS = Path(__file__).parent / "results"
DEFAULT = "default (stationary 1.0 mm, 0.5 deg)"
PREVIOUS = "stationary 0.5 mm, 1.29 deg (the previous default)"


def stationary(sigma_mm, deg=1.29):
    """``params_of(run)`` with the stationary prior σ = (sigma_mm, sigma_mm · 0.128/0.114, deg)."""
    ratio = PAPER_STATIONARY_SIGMAS[1] / PAPER_STATIONARY_SIGMAS[0]

    def params_of(run):
        model = jaxpush.NoiseModel.from_sigmas((sigma_mm * MM, sigma_mm * ratio * MM, deg * DEG), name="stationary")
        return run.default_params().replace(stationary=model)
    return params_of


def scaled(cost, factor):
    """``params_of(run)`` with ``cost``'s square-root information times ``factor`` (0: off)."""
    def params_of(run):
        p = run.default_params()
        return p.without(cost) if factor == 0 else p.replace(**{cost: p.noise_model(cost).scaled(factor)})
    return params_of


def true_c(run):
    p = run.default_params()
    return p.replace(pressure_constant=p.pressure_constant * 1.15)


NO_BIAS = {"tag_bias_sigmas": (0.0, 0.0, 0.0)}
# (name, params_of, window keyword arguments, simulator settings)
VARIANTS = [
    (DEFAULT, None, {}, {}),
    ("stationary 0.114 mm (paper)", stationary(0.114), {}, {}),
    (PREVIOUS, stationary(0.5), {}, {}),
    ("stationary 1.0 mm, 1.29 deg", stationary(1.0), {}, {}),
    ("stationary 2.0 mm, 1.29 deg", stationary(2.0), {}, {}),
    ("stationary 2.0 mm, 0.5 deg", stationary(2.0, 0.5), {}, {}),
    ("true c (x1.15)", true_c, {}, {}),
    ("motion sigma x10", scaled("motion", 0.1), {}, {}),
    ("motion cost off", scaled("motion", 0.0), {}, {}),
    ("contact cost off", scaled("contact", 0.0), {}, {}),
    ("3 LM iterations", None, {"iterations": 3}, {}),
    ("sim: no tag bias, default params", None, {}, NO_BIAS),
    ("sim: no tag bias, stationary 0.5 mm, 1.29 deg", stationary(0.5), {}, NO_BIAS),
]
QUICK = (DEFAULT, PREVIOUS, "sim: no tag bias, default params")


def study(logs, seeds, quick):
    variants = [v for v in VARIANTS if v[0] in QUICK] if quick else VARIANTS
    out, kept = {}, {}
    for name, params_of, kw, sim in variants:
        kinds = {"window 200": ("window", {"size": 200, **kw})}
        if "iterations" not in kw:
            kinds["batch smoother"] = ("batch", {})
        if sim:
            kinds = {"vision baseline": ("vision", {}), "EKF": ("ekf", {}), **kinds}
        rows, k = over_seeds(logs, kinds, seeds, params_of=params_of, keep_seeds=seeds[:1], **sim)
        for est, s in rows.items():
            out[f"{name} / {est}"] = s
        if not sim:
            kept.update({f"{est}, {name}": v for est, v in k[seeds[0]].items()})
    print(format_table("\nParameter study (rect1 / plywood)", out, "setting / estimator"))
    return out, kept


def main(argv=None):
    args = study_arguments(__doc__, "one seed, three variants", argv)
    start, seeds, logs = time.perf_counter(), args.seed_list, SimulatedLogs(args.ticks)
    rows, kept = study(logs, seeds, args.quick)
    run, meas, truth = logs.get("rect1", "plywood", seeds[0])
    show = {k.replace(DEFAULT, "default"): kept[k] for k in (f"batch smoother, {DEFAULT}", f"window 200, {DEFAULT}",
                                                             f"window 200, {PREVIOUS}") if k in kept}
    plots.plot_errors(result_path(RESULTS, "parameter_study", args.quick, ".png"), np.asarray(run.t[: logs.ticks]),
                      truth, show,
                      vision_valid=meas.vision_valid,
                      title=f"rect1 / plywood, seed {seeds[0]}: window 200 with the default and the previous 0.5 mm "
                            "stationary prior (grey: no tag for > 0.1 s)")
    write_result(RESULTS, "parameter_study", args.quick, {"seeds": seeds, "ticks": args.ticks, "rows": rows}, start)


if __name__ == "__main__":
    main()
