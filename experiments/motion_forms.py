"""The motion cost's two forms: the paper's (multiplied through) against the safe form.

On the simulated standard procedure (rect1 on plywood), the window smoother (200) and the
batch smoother with ``motion_form="paper"`` (the default) and ``"safe"``
(``jaxpush/costs/motion.py``), mean ± std over seeds of the per-run RMSE. What it found is
written up in ``docs/findings.md``.

Usage: ``python -m experiments.motion_forms [--quick]`` (from the repository root); writes
``experiments/results/motion_forms.json`` (``--quick``: one seed, window only, with the
suffix ``_quick``).
"""

from __future__ import annotations

import time
from pathlib import Path

from jaxpush.evaluation import SimulatedLogs, format_table, over_seeds
from benchmarks.study import study_arguments, write_result

RESULTS = Path(__file__).parent / "results"


def motion_forms(logs, seeds, batch):
    kinds = {"window 200": ("window", {"size": 200})}
    if batch:
        kinds["batch smoother"] = ("batch", {})
    out = {}
    for form in ("paper", "safe"):
        rows, _ = over_seeds(logs, kinds, seeds, params_of=lambda run, form=form: run.default_params(motion_form=form))
        for name, s in rows.items():
            out[f"{name}, {form} form"] = s
    print(format_table("\nMotion form (rect1 / plywood)", out, "estimator, motion form"))
    return out


def main(argv=None):
    args = study_arguments(__doc__, "one seed, window only", argv)
    start, seeds = time.perf_counter(), args.seed_list
    rows = motion_forms(SimulatedLogs(args.ticks), seeds, batch=not args.quick)
    write_result(RESULTS, "motion_forms", args.quick, {"seeds": seeds, "ticks": args.ticks, "rows": rows}, start)


if __name__ == "__main__":
    main()
