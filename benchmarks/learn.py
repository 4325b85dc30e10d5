"""Learning the physics: the ablation of contact forms and motion models fitted through the
smoother (``jaxpush.calibration.fit``), held out, on the real pushes and on simulation.

Rows (each a ``fit`` on the training runs, scored on held-out runs):

- ``defaults``: ``Params.default`` with the polygon's c;
- ``mle``: maximum likelihood (``method="mle"``);
- ``e2e``: the paper's contact and the ellipsoid, refined end to end;
- ``e2e + friction``: the friction contact form;
- ``e2e + friction + quartic``: and the convex quartic limit surface;
- ``e2e + friction + residual``: and the residual MLP model (Adam, held-out early stopping);
- ``one-step residual``: the residual model trained on the one-step objective only (no
  smoother in its training; the noise models refined end to end with it fixed).

Columns: the window (200) and batch smoothers' translation (mm) and rotation (deg) RMSE,
mean over the held-out runs, beside the tag's and the tag corrected by the learnt camera
correction; and the one-step rotation-prediction error (``docs/findings.md`` section 3,
:func:`jaxpush.calibration.one_step.rotation_error`) of each row's motion model at the
held-out Vicon poses, beside the ellipsoid with the polygon's c.

Splits of the MIT hex, ellip1 and ellip3 files (abs), tag synthesised from motion capture
(``--draws`` tag draws): (a) fitted on the even-position files of every shape, tested on
the odd ones; (b) fitted on two shapes, tested on the third. A quarter of the training
files is set aside as the validation runs of the early stopping (every row trains on the
same files). (c) Simulation (rect1/plywood standard procedure), where the ellipsoid is the
truth: no learnt model should be worse than the ellipsoid. (o) The one-step-only fits: each
motion model trained on the one-step objective alone (no smoother, no tag) on the training
files of (a) and of each (b) split, scored on their test files, with either contact form.

Usage: ``python benchmarks/learn.py [--quick] [--draws N] [--steps N] [--splits a,b,c,g,o]
[--held SHAPES] [--files N] [--simulated TRAIN,TEST] [--stem NAME]``; ``g`` is the
gradient-cost section, ``o`` the one-step-only fits, ``--held`` the shapes that (b) holds
out in turn. Writes ``benchmarks/results/learn.json`` and ``learn.png`` (``--stem``:
another name, so that parts can run side by side). ``--quick`` writes ``learn_quick.json``:
split (a) on one file per shape to fit and one to test with the row ``mle`` only, and the
one-step-only fits; no end-to-end fit, whose compile alone takes minutes.
``--combine A.json B.json ...`` merges the parts' results into ``learn.json`` and redraws
the figure.
"""

from __future__ import annotations

import argparse
import datetime
import json
import time
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxpush
import jaxpush.io as jio
from jaxpush.calibration import fit, one_step
from jaxpush.calibration.calibrate import base_params
from jaxpush.calibration.scoring import window_errors
from jaxpush.costs import Residual
from jaxpush.geometry import compose, pose_difference
from study import machine, save_figure, timed_calls, write_result

RESULTS = Path(__file__).parent / "results"
SHAPES = ("hex", "ellip1", "ellip3")
ROWS = {
    "mle": {"method": "mle"},
    "e2e": {"method": "e2e"},
    "e2e + friction": {"method": "e2e", "contact": "friction"},
    "e2e + friction + quartic": {"method": "e2e", "contact": "friction", "motion": "quartic"},
    "e2e + friction + residual": {"method": "e2e", "contact": "friction", "motion": "residual"},
    "one-step residual": {"method": "e2e", "contact": "friction", "motion": "residual",
                          "motion_objective": "one_step"},
}
# --quick: no end-to-end fit (compiling one takes minutes; part g times its gradient); the
# learnt models are fitted in the one-step-only part (o)
QUICK_ROWS = ("mle",)


def tag_errors(runs, correction) -> np.ndarray:
    """(B, 2) per run: the tag's translation (mm) and rotation (deg) RMSE against the truth,
    after ``compose(correction, tag)`` (``correction`` (3,), zeros: the raw tag)."""
    out = []
    for run in runs:
        valid = np.asarray(run.measurements.vision_valid)
        tag = compose(jnp.asarray(correction), jnp.asarray(run.measurements.vision_pose)[valid])
        e = np.asarray(pose_difference(tag, jnp.asarray(run.truth)[valid]))
        out.append([1e3 * np.sqrt(np.mean(np.sum(e[:, :2] ** 2, 1))), np.degrees(np.sqrt(np.mean(e[:, 2] ** 2)))])
    return np.asarray(out)


def _mean(e) -> dict:
    return {"translation_mm": float(np.mean(e[:, 0])), "rotation_deg": float(np.mean(e[:, 1]))}


def split_validation(train):
    """``(fit_runs, validation_runs)``: every fourth training run set aside for early stopping."""
    return [r for i, r in enumerate(train) if i % 4 != 3], [r for i, r in enumerate(train) if i % 4 == 3]


def ablation(train, test, steps: int, label: str, rows=ROWS) -> dict:
    """Every row fitted on ``train`` (less the validation quarter) and scored on ``test``."""
    fit_runs, validation = split_validation(train) if len(train) >= 4 else (train, [])
    base = train[0].default_params()
    sets, out = {"defaults": base_params(base)}, {"rows": {}, "fit_s": {}, "one_step": {}}
    test_links = one_step.links_of(test, base_params(base))
    identity = Residual.create()  # the ellipsoid with c = ℓ
    out["one_step"]["ellipsoid, polygon c"] = one_step.rotation_error(identity, test_links)
    corrections = {}
    for name, kwargs in rows.items():
        start = time.perf_counter()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # the held-out comparison is this benchmark's own
                cal = fit(fit_runs, held_out=validation, max_steps=steps, **kwargs)
        except (FloatingPointError, ValueError) as error:  # a row that fails is reported, the others still run
            out.setdefault("errors", {})[name] = f"{type(error).__name__}: {error}"
            print(f"  {label}: {name} FAILED: {error}", flush=True)
            continue
        out["fit_s"][name] = time.perf_counter() - start
        if "e2e" in cal.report:  # the refinement's accepted steps (0: it stopped at its start)
            out.setdefault("e2e_steps", {})[name] = len(cal.report["e2e"]["history"]) - 1
        jax.clear_caches()  # each fit compiles its own programs: free them (a process has a limited number of maps)
        sets[name] = cal.params
        corrections[name] = np.asarray(cal.base.camera_correction)
        model = cal.base.motion_model if cal.base.motion_model is not None else identity
        out["one_step"][name] = one_step.rotation_error(model, one_step.links_of(test, cal.params))
        print(f"  {label}: {name} fitted in {out['fit_s'][name]:.0f} s; one-step rotation error "
              f"{out['one_step'][name]:.1f} deg", flush=True)
    errors = window_errors(test, sets, batch=True)
    out["rows"]["tag"] = _mean(errors["tag"])
    out["rows"]["tag, corrected"] = _mean(tag_errors(test, corrections.get("e2e", corrections[list(corrections)[-1]])))
    for name in sets:
        out["rows"][name] = {"window": _mean(errors[name]), "batch": _mean(errors[f"{name}, batch"])}
    print(f"  {label}: {len(fit_runs)} training, {len(validation)} validation, {len(test)} test runs")
    print(f"    {'':<28} {'window mm':>9} {'deg':>6} {'batch mm':>9} {'deg':>6} {'one-step deg':>12}")
    for name, row in out["rows"].items():
        if "window" in row:
            print(f"    {name:<28} {row['window']['translation_mm']:9.2f} {row['window']['rotation_deg']:6.2f} "
                  f"{row['batch']['translation_mm']:9.2f} {row['batch']['rotation_deg']:6.2f} "
                  f"{out['one_step'].get(name, out['one_step']['ellipsoid, polygon c']):12.1f}")
        else:
            print(f"    {name:<28} {row['translation_mm']:9.2f} {row['rotation_deg']:6.2f}")
    return out


def one_step_models(train, test, contact: str) -> dict:
    """The motion models trained on the one-step objective alone (no smoother, no tag), c the
    polygon's: the one-step rotation-prediction error (deg) and direction loss on the
    ``train`` runs (less the validation quarter, as :func:`ablation`) and the ``test`` runs."""
    from jaxpush.calibration.calibrate import start_model

    fit_runs, validation = split_validation(train) if len(train) >= 4 else (train, [])
    params = base_params(train[0].default_params().replace(contact_form=contact))
    links = {name: one_step.links_of(runs, params) for name, runs in
             (("train", fit_runs), ("validation", validation), ("test", test))}
    out = {}
    for name in ("ellipsoid", "quartic", "residual"):
        model = start_model(name) or Residual.create()  # the ellipsoid with c = ℓ
        steps = 0
        if name != "ellipsoid":
            result = one_step.fit_directions(model, links["train"], validation=links["validation"])
            model, steps = result.model, result.steps
        out[name] = {"steps": steps, **{f"{part}_{key}": value for part in ("train", "test") for key, value in (
            ("rotation_error_deg", one_step.rotation_error(model, links[part])),
            ("direction_loss", float(one_step.direction_loss(model, links[part]))))}}
        print(f"  one-step only, {contact} contact, {name}: rotation error {out[name]['test_rotation_error_deg']:.1f} deg "
              f"held out ({out[name]['train_rotation_error_deg']:.1f} training), {steps} Adam steps", flush=True)
    return out


def split_files(per_shape: int | None, held_out=SHAPES) -> dict:
    """``{"a": (train, test), held shape: (train, test), ...}``: the file paths of split (a)
    (even- and odd-position files of every shape) and of each (b) split (the other shapes'
    files, the held shape's), at most ``per_shape`` files per shape."""
    files = {s: jio.mitpush_files(jio.mitpush_dir("abs"), [s])[:per_shape] for s in SHAPES}
    out = {"a": ([f for s in SHAPES for f in files[s][0::2]], [f for s in SHAPES for f in files[s][1::2]])}
    for held in held_out:
        out[held] = ([f for s in SHAPES if s != held for f in files[s]], files[held])
    return out


def one_step_section(per_shape: int | None, held_out=SHAPES) -> dict:
    """:func:`one_step_models` on split (a) and on each (b) split, both contact forms."""
    out = {}
    for split, (train, test) in split_files(per_shape, held_out).items():
        train, test = [jio.read_mitpush(f) for f in train], [jio.read_mitpush(f) for f in test]
        out[split if split == "a" else f"b {split}"] = {
            contact: one_step_models(train, test, contact) for contact in ("paper", "friction")}
    return out


def real(draws: int, steps: int, splits: str, per_shape: int | None, held_out=SHAPES, rows=ROWS) -> dict:
    chosen = {name: files for name, files in split_files(per_shape, held_out).items()
              if (name == "a" and "a" in splits) or (name != "a" and "b" in splits)}
    out = {"a": {}, "b": {}}
    for draw in range(draws):
        for name, (train, test) in chosen.items():  # tag seeds: 1000·draw + i (training), + 500 (test)
            train = [jio.read_mitpush(f, vision_seed=1000 * draw + i) for i, f in enumerate(train)]
            test = [jio.read_mitpush(f, vision_seed=1000 * draw + 500 + i) for i, f in enumerate(test)]
            if name == "a":
                out["a"][draw] = ablation(train, test, steps, f"(a) draw {draw}", rows)
            else:
                out["b"].setdefault(name, {})[draw] = ablation(train, test, steps, f"(b) {name}, draw {draw}", rows)
    return out


def simulation(train: int, test: int, steps: int) -> dict:
    runs = [jaxpush.sim.standard_procedure("rect1", "plywood", seed=s) for s in range(train)]
    held = [jaxpush.sim.standard_procedure("rect1", "plywood", seed=1000 + s) for s in range(test)]
    rows = {"e2e": ROWS["e2e"], "e2e + quartic": {"method": "e2e", "motion": "quartic"},
            "e2e + residual": {"method": "e2e", "motion": "residual"}}  # the simulator's contact is the paper's
    return ablation(runs, held, steps, "(c) simulation", rows)


def gradient_cost(logs: int, repeats: int) -> dict:
    """The end-to-end loss's gradient time against its forward time (target: ≤ 2), per motion
    model, on ``logs`` simulated rect1 logs (one vmapped group); medians of ``repeats`` calls."""
    from jaxpush.calibration import Calibration, Refinement
    from jaxpush.calibration.end_to_end import groups_of, mean_loss
    from jaxpush.costs import Quartic

    runs = [jaxpush.sim.standard_procedure("rect1", "plywood", seed=s) for s in range(logs)]
    shape = runs[0].shape
    out = {}
    for name, model in (("ellipsoid", None), ("quartic", Quartic.from_ellipsoid()),
                        ("residual", Residual.create())):
        base = runs[0].default_params().replace(motion_model=model)
        start = Calibration(base, {shape.name: float(shape.pressure_constant)}, 1.0, "default")
        groups = groups_of(runs, start, 200)
        theta = Refinement.zeros(model=model)
        forward = jax.jit(lambda t: mean_loss(t, base, groups)[0])
        gradient = jax.jit(jax.value_and_grad(lambda t: mean_loss(t, base, groups)[0]))
        f, g = timed_calls(forward, theta, repeats)[0], timed_calls(gradient, theta, repeats)[0]
        out[name] = {"forward_median_s": f, "gradient_median_s": g, "gradient_to_forward": g / f}
        print(f"  gradient cost, {name}: forward {f:.3f} s, with the gradient {g:.3f} s ({g / f:.2f}x)", flush=True)
    return out


def targets(result: dict) -> dict:
    """The issue's held-out targets, per cell: window rotation / tag rotation, window
    translation / tag translation ((a)) or / corrected tag translation ((b))."""
    out = {}
    for split, cells in (("a", result["real"].get("a", {}).items()),
                         ("b", [(f"{s} {d}", v) for s, ds in result["real"].get("b", {}).items() for d, v in ds.items()])):
        for cell, entry in cells:
            rows = entry["rows"]
            tag, corrected = rows["tag"], rows["tag, corrected"]
            reference = tag if split == "a" else corrected
            out[f"{split} {cell}"] = {name: {
                "rotation_ratio": row["window"]["rotation_deg"] / tag["rotation_deg"],
                "translation_ratio": row["window"]["translation_mm"] / reference["translation_mm"]}
                for name, row in rows.items() if "window" in row}
    return out


LIMITS = {"a": (0.7, 0.25), "b": (0.85, 0.6)}  # window / tag: rotation, translation (b: / the corrected tag)


def target_checks(result: dict) -> list[dict]:
    """The issue's targets as ``[{"target", "pass", "detail"}]``: per fitted row, its worst
    held-out cell of (a) and of (b) against :data:`LIMITS`; per motion model, the one-step
    rotation error against half the ellipsoid's (polygon c) in every cell; on simulation,
    every learnt model within 5 % of the ellipsoid's e2e row; the gradient cost ≤ 2×."""
    checks, ratios = [], result["targets"]
    for split, (rotation, translation) in LIMITS.items():
        cells = {cell: rows for cell, rows in ratios.items() if cell.startswith(f"{split} ")}
        names = sorted({name for rows in cells.values() for name in rows}, key=["defaults", *ROWS].index)
        for name in names:
            found = [rows[name] for rows in cells.values() if name in rows]
            worst_r, worst_t = max(r["rotation_ratio"] for r in found), max(r["translation_ratio"] for r in found)
            checks.append({"target": f"({split}) {name}: window rotation <= {rotation} x the tag's, translation <= "
                                     f"{translation} x the {'tag' if split == 'a' else 'corrected tag'}'s, every cell",
                           "pass": bool(worst_r <= rotation and worst_t <= translation and len(found) == len(cells)),
                           "detail": f"worst cell {worst_r:.3f}, {worst_t:.3f}; {len(found)} of {len(cells)} cells"})
    one_step_cells = [e["one_step"] for e in result["real"].get("a", {}).values()]
    one_step_cells += [e["one_step"] for ds in result["real"].get("b", {}).values() for e in ds.values()]
    for name in ("e2e + friction + quartic", "e2e + friction + residual", "one-step residual"):
        found = [c[name] / c["ellipsoid, polygon c"] for c in one_step_cells if name in c]
        if found:
            checks.append({"target": f"{name}: one-step rotation error <= 0.5 x the ellipsoid's (polygon c)",
                           "pass": bool(max(found) <= 0.5), "detail": f"worst ratio {max(found):.2f}"})
    simulation = result.get("simulation", {}).get("rows", {})
    if "e2e" in simulation:
        reference = simulation["e2e"]["window"]
        for name, row in simulation.items():
            if name.startswith("e2e + "):
                worst = max(row["window"][k] / reference[k] for k in ("translation_mm", "rotation_deg"))
                checks.append({"target": f"simulation, {name}: window within 5 % of the ellipsoid's e2e",
                               "pass": bool(worst <= 1.05), "detail": f"worst ratio {worst:.3f}"})
    for name, cost in result.get("gradient_cost", {}).items():
        checks.append({"target": f"gradient cost, {name}: <= 2 x the forward time", "pass":
                       bool(cost["gradient_to_forward"] <= 2.0), "detail": f"{cost['gradient_to_forward']:.2f} x"})
    return checks


def combine(paths) -> dict:
    """One result from the parts' JSON files: their real splits, simulation and gradient cost
    merged, the targets recomputed, the run times summed."""
    result = {"parts": [], "real": {"a": {}, "b": {}}, "runtime_s": 0.0}
    for path in paths:
        path = Path(path) if Path(path).exists() else Path(__file__).parent / path  # results/... from the root too
        part = json.loads(path.read_text())
        result["parts"].append({"file": Path(path).name, **{key: part.get(key) for key in (
            "splits", "draws", "steps", "files_per_shape", "runtime_s")}})
        result.setdefault("note", part.get("note"))
        result.setdefault("machine", part.get("machine"))
        result["real"]["a"].update(part.get("real", {}).get("a", {}))
        for shape, draws in part.get("real", {}).get("b", {}).items():
            result["real"]["b"].setdefault(shape, {}).update(draws)
        for key in ("simulation", "gradient_cost", "one_step_only"):
            if key in part:
                result[key] = part[key]
        result["runtime_s"] += part.get("runtime_s", 0.0)
    result["machine"] = result["machine"] or machine()  # parts that did not record it ran here
    result["date"] = datetime.date.today().isoformat()
    result["targets"] = targets(result)
    result["target_checks"] = target_checks(result)
    return result


def figure(result: dict, quick: bool) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cells = [(f"(a) {d}", v) for d, v in result["real"].get("a", {}).items()]
    cells += [(f"(b) {s} {d}", v) for s, ds in result["real"].get("b", {}).items() for d, v in ds.items()]
    names = [n for n in cells[0][1]["rows"] if "window" in cells[0][1]["rows"][n]] if cells else []
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, key, unit in ((axes[0], "rotation_deg", "deg"), (axes[1], "translation_mm", "mm")):
        width = 0.8 / max(len(cells), 1)
        for i, (label, entry) in enumerate(cells):
            values = [entry["rows"].get(n, {}).get("window", {}).get(key, np.nan) for n in names]  # nan: row failed
            ax.bar(np.arange(len(names)) + i * width, values, width, label=label)
            ax.axhline(entry["rows"]["tag"][key], color=f"C{i}", ls="--", lw=0.8)
        ax.set_xticks(np.arange(len(names)) + 0.4 - width / 2, names, rotation=35, ha="right", fontsize=8)
        ax.set_ylabel(f"window 200, held-out RMSE ({unit})")
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_title("rotation (dashed: the tag)", fontsize=10)
    axes[1].set_title("translation (dashed: the tag)", fontsize=10)
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, RESULTS, "learn", quick, dpi=110)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true",
                    help="(a) and (o) only: one file per shape to fit and one to test, the row mle")
    ap.add_argument("--draws", type=int, default=3, help="tag draws of the real splits")
    ap.add_argument("--steps", type=int, default=20, help="end-to-end steps per fit")
    ap.add_argument("--splits", default="a,b,c,g,o",
                    help="which of (a), (b), (c), the gradient cost (g) and the one-step-only fits (o) to run")
    ap.add_argument("--held", default=",".join(SHAPES), help="the shapes (b) holds out, one at a time")
    ap.add_argument("--files", type=int, default=None, help="at most this many files per shape (default: all)")
    ap.add_argument("--simulated", default="8,4", metavar="TRAIN,TEST",
                    help="(c): simulated standard procedures to fit on and to test on (default: %(default)s)")
    ap.add_argument("--stem", default="learn", help="the result file's name (parts run side by side)")
    ap.add_argument("--combine", nargs="+", metavar="JSON", help="merge these parts into learn.json and exit")
    args = ap.parse_args(argv)
    start = time.perf_counter()
    if args.combine:
        result = combine(args.combine)
        path = RESULTS / "learn.json"
        path.write_text(json.dumps(result, indent=1))
        print(f"wrote {path}; figure {figure(result, False)}")
        return
    draws, steps = (1, 1) if args.quick else (args.draws, args.steps)
    splits = "a,o" if args.quick else args.splits
    held_out = () if args.quick else tuple(args.held.split(","))
    files = 2 if args.quick else args.files
    result = {"quick": args.quick, "draws": draws, "steps": steps, "splits": splits, "files_per_shape": files,
              "note": "MIT tag channel synthesised from motion capture", "machine": machine(),
              "date": datetime.date.today().isoformat()}
    if "g" in splits:
        result["gradient_cost"] = gradient_cost(4, 5)
    rows = {name: ROWS[name] for name in QUICK_ROWS} if args.quick else ROWS
    result["real"] = real(draws, steps, splits, files, held_out, rows)
    if "o" in splits:
        result["one_step_only"] = one_step_section(files, held_out)
    if "c" in splits:
        result["simulation"] = simulation(*(int(n) for n in args.simulated.split(",")), steps)
    result["targets"] = targets(result)
    result["target_checks"] = target_checks(result)
    path = write_result(RESULTS, args.stem, args.quick, result, start)
    print(f"results in {path}; figure {figure(result, args.quick)}")


if __name__ == "__main__":
    main()
