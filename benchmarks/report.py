"""``docs/results.md`` and the README's headline table, generated from the benchmark JSON files.

Every figure on the page is read from ``benchmarks/results/<name>.json`` (and, for the
investigations, ``experiments/results/<name>.json``) and formatted here, so the page cannot
say anything the JSON does not hold. Quick runs (``*_quick.json``) are left out. Each
section names its JSON with the machine, date and run time that JSON records; fields a
JSON does not hold are shown as "not recorded". Figures (PNG) are linked relative to
``docs/``.

The README's headline table is the markdown table between the lines
``<!-- headline:start -->`` and ``<!-- headline:end -->``; :func:`headline_table` generates it.

Usage::

    python benchmarks/report.py                 # write docs/results.md
    python benchmarks/report.py --check         # exit 1 if docs/results.md or the README's
                                                #   headline table differs from the JSON
    python benchmarks/report.py --write-readme  # replace the README's headline table
                                                #   (between the markers) with the generated one
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGE = Path("docs") / "results.md"
README = Path("README.md")
FOLDERS = (Path("benchmarks") / "results", Path("experiments") / "results")
START, END = "<!-- headline:start -->", "<!-- headline:end -->"

# Where the JSON files keep what ran them: top-level keys, the keys of a ``machine`` mapping,
# and (vision, calibration) the throughput part's own record of the CPU or device.
DATE_KEYS = ("date", "timestamp", "created", "recorded", "started", "finished")
SOFTWARE_KEYS = ("backend", "jax", "python", "gtsam")


# ----------------------------------------------------------------------------- loading
def load(root: Path = ROOT) -> dict[str, dict]:
    """The full-run JSON files under ``root``: ``{"benchmarks/results/accuracy.json": data, ...}``,
    sorted by path."""
    found = {}
    for folder in FOLDERS:
        for path in sorted((root / folder).glob("*.json")):
            if not path.stem.endswith("_quick"):
                found[path.relative_to(root).as_posix()] = json.loads(path.read_text())
    return found


# ----------------------------------------------------------------------------- formatting
def fmt(value, digits: int = 3) -> str:
    """A JSON value as the page shows it: numbers to ``digits`` significant figures, trailing
    zeros kept (integers and values of 1000 or more in full, with thousands separators),
    booleans as yes/no, None as a dash."""
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return f"{value:,}"
    if isinstance(value, float):
        if math.isnan(value):
            return "NaN"
        if math.isinf(value):
            return "∞" if value > 0 else "−∞"
        if value == 0:
            return "0"
        text = f"{value:#.{digits}g}"  # '#': keep trailing zeros (6.60, not 6.6)
        if "e+" in text:  # 1000 or more (after rounding): in full
            return f"{value:,.0f}"
        return text if "e" in text else text.rstrip(".")
    return str(value)


def pm(mean, std) -> str:
    return f"{fmt(mean)} ± {fmt(std)}"


def pct(fraction, digits: int = 3) -> str:
    """A fraction as a percentage (the JSON's fraction × 100)."""
    return f"{fmt(100 * fraction, digits)} %"


def table(header: list[str], rows: list[list]) -> str:
    """A markdown table; cells that are not strings go through :func:`fmt`."""
    cells = [[(c if isinstance(c, str) else fmt(c)).replace("|", "\\|") for c in row] for row in rows]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in cells]
    return "\n".join(lines)


def figure(path: str, caption: str) -> str:
    """A link to a PNG under the repository root, relative to ``docs/``."""
    return f"![{caption}](../{path})"


def span(values) -> str:
    """``a–b`` from the smallest to the largest value, or the value when they are all the same."""
    low, high = min(values), max(values)
    return fmt(low) if low == high else f"{fmt(low)}–{fmt(high)}"


# ----------------------------------------------------------------------------- provenance
def provenance(data: dict) -> dict[str, str]:
    """What a JSON records about its run: machine, date, run time and software; "not recorded"
    for what it does not hold."""
    machine = data.get("machine")
    record = dict(machine) if isinstance(machine, dict) else {}
    for key in ("cpus", *SOFTWARE_KEYS, *DATE_KEYS):
        if key in data and not isinstance(data[key], (dict, list)):
            record.setdefault(key, data[key])
    throughput = data.get("throughput") if isinstance(data.get("throughput"), dict) else {}
    parts = []
    if isinstance(machine, str):
        parts.append(machine)
    elif "platform" in record:
        parts.append(str(record["platform"]))
    elif "cpu" in throughput:
        parts.append(str(throughput["cpu"]))
    if "device" in throughput:
        parts.append(f"device {throughput['device']}")
    if "cpus" in record:
        parts.append(f"cpus {record['cpus']}")
    date = next((str(record[k]) for k in DATE_KEYS if k in record), "not recorded")
    runtime = data.get("runtime_s", data.get("elapsed_s"))
    if isinstance(runtime, dict):
        runtime = runtime.get("total")
    software = [f"{k} {record[k]}" for k in SOFTWARE_KEYS if k in record]
    return {"machine": ", ".join(parts) or "not recorded", "date": date,
            "runtime": f"{fmt(runtime)} s" if isinstance(runtime, (int, float)) else "not recorded",
            "software": ", ".join(software) or "not recorded"}


def source_line(name: str, data: dict) -> str:
    p = provenance(data)
    return (f"Source: `{name}` (machine: {p['machine']}; date: {p['date']}; run time: {p['runtime']}; "
            f"software: {p['software']}).")


# ----------------------------------------------------------------------------- sections
def rmse_rows(rows: dict, names=None) -> list[list]:
    """``[name, translation mean ± std (mm), rotation mean ± std (deg), runs]`` per row of an
    ``over_seeds`` result (``trans_mean_mm``, ``trans_std_mm``, ``rot_mean_deg``, ...)."""
    return [[name, pm(r["trans_mean_mm"], r["trans_std_mm"]), pm(r["rot_mean_deg"], r["rot_std_deg"]), r["runs"]]
            for name, r in rows.items() if names is None or name in names]


RMSE_HEADER = ["estimator", "translation (mm)", "rotation (deg)", "runs"]


def targets_list(targets) -> str:
    """Targets as a list: ``[{"target", "pass", "detail"}]`` or ``{name: bool | {"value", "met"}}``."""
    lines = []
    if isinstance(targets, list):
        for t in targets:
            lines.append(f"- {'PASS' if t['pass'] else 'MISS'}: {t['target']} ({t['detail']})")
    else:
        for name, t in targets.items():
            if isinstance(t, dict):
                value = t.get("value_ms", t.get("value"))
                lines.append(f"- {'PASS' if t['met'] else 'MISS'}: `{name}` (value {fmt(value)})")
            elif isinstance(t, bool):
                lines.append(f"- {'PASS' if t else 'MISS'}: `{name}`")
            else:
                lines.append(f"- `{name}`: {fmt(t)}")
    return "\n".join(lines)


def accuracy(d: dict) -> list[str]:
    out = [f"Simulated standard procedure, mean ± std over runs of the per-run RMSE; logs cut to "
           f"{fmt(d['ticks'])} ticks; seeds {d['seeds']} (Tables III and IV: {d['other_seeds']}).",
           "**Table II**, rect1 on plywood:", table(RMSE_HEADER, rmse_rows(d["table2_rect1_plywood"]))]
    for title, key, label in (("**Table III**, shapes on plywood:", "table3_shapes", "shape"),
                              ("**Table IV**, rect1 on each surface:", "table4_surfaces", "surface")):
        rows = [[group, *row] for group, results in d[key].items() for row in rmse_rows(results)]
        out += [title, table([label, *RMSE_HEADER], rows)]
    out += ["Targets:", targets_list(d["targets"]),
            figure("benchmarks/results/accuracy_tables.png", "accuracy tables"),
            figure("benchmarks/results/accuracy_errors.png", "error over time")]
    return out


def ablation(d: dict) -> list[str]:
    start, end = d["interval_s"]
    rows = [[name, pm(r["drift_mean"], r["drift_std"]), pm(r["during_trans_mean"], r["during_trans_std"]),
             pm(r["during_rot_mean"], r["during_rot_std"]), pm(r["trans_mean"], r["trans_std"]),
             pm(r["rot_mean"], r["rot_std"])] for name, r in d["rows"].items()]
    return [f"Tag masked from {fmt(start)} s to {fmt(end)} s of the simulated standard procedure (rect1 on "
            f"plywood), seeds {d['seeds']}; mean ± std over seeds.",
            table(["costs / estimator", "drift at end (mm)", "RMSE during (mm)", "RMSE during (deg)",
                   "whole log (mm)", "whole log (deg)"], rows),
            figure("benchmarks/results/ablation.png", "occlusion ablation")]


def latency_window(d: dict) -> str:
    rows = [[w["size"], w["p50_ms"], w["p90_ms"], w["p99_ms"], w["max_ms"], w["compile_s"], w["recompiles"],
             w["in_scan_ms_per_tick"], w["call_floor_p50_ms"], w["ticks"]] for w in d["window"]]
    return table(["N", "p50 (ms)", "p90 (ms)", "p99 (ms)", "max (ms)", "compile (s)", "recompiles",
                  "in scan (ms/tick)", "empty call p50 (ms)", "ticks"], rows)


def latency(files: dict[str, dict]) -> list[str]:
    out = ["Per-tick latency of `WindowEstimator.step` (two fingers, all four costs, 2 LM iterations) from the "
           "Python call to the estimate in hand."]
    for name, d in files.items():
        setup = "one XLA worker thread (`--one-thread`)" if d["one_thread"] else "XLA's default thread pool"
        out += [f"**`{Path(name).name}`**: {setup}; native solver: {fmt(d['native_solver'])}.",
                source_line(name, d), latency_window(d)]
        if "before_after" in d:
            rows = [[b["size"], b["commit"], b["before_p50_ms"], b["after_p50_ms"], pct(b["p50_rise"]),
                     b["before_p99_ms"], b["after_p99_ms"], b["max_pose_difference_m"], b["ticks"]]
                    for b in d["before_after"]]
            out += ["The step at a past commit and today's, stepped alternately in one process (`--before`):",
                    table(["N", "commit", "before p50 (ms)", "after p50 (ms)", "p50 rise", "before p99 (ms)",
                           "after p99 (ms)", "largest pose difference (m)", "ticks"], rows)]
        if "offset" in d:
            rows = [[o["size"], o["off_p50_ms"], o["on_p50_ms"], o["p50_ratio"], o["off_p99_ms"], o["on_p99_ms"],
                     o["p99_ratio"], o["ticks"]] for o in d["offset"]]
            out += ["The step with the camera offset on and off, stepped alternately in one process (`--offset`):",
                    table(["N", "off p50 (ms)", "on p50 (ms)", "p50 ratio", "off p99 (ms)", "on p99 (ms)",
                           "p99 ratio", "ticks"], rows)]
        s, v, g = d["smooth"], d["vmap"], d["gradient"]
        out += [table(["figure", "value"], [
            [f"`smooth`, {fmt(s['ticks'])} ticks: compile / run (s)", f"{fmt(s['compile_s'])} / {fmt(s['run_s'])}"],
            ["`smooth`: iterations, ms per iteration", f"{fmt(s['iterations'])}, {fmt(s['ms_per_iteration'])}"],
            [f"`vmap` over {v['logs']} logs of {fmt(v['ticks_each'])} ticks / Python loop (s)",
             f"{fmt(v['vmap_s'])} / {fmt(v['loop_s'])} (speed-up {fmt(v['speedup'])})"],
            ["gradient through `smooth` / forward (s)",
             f"{fmt(g['grad_s'])} / {fmt(g['forward_s'])} (ratio {fmt(g['grad_over_forward'])}; "
             f"compile {fmt(g['grad_compile_s'])} s)"]]),
            "Targets:", targets_list(d["targets"])]
    return out


def logs(d: dict) -> list[str]:
    w, r, s, e = d["write"], d["read"], d["size"], d["estimate"]
    return [f"The simulated standard procedure: {fmt(d['log']['ticks'])} ticks ({fmt(d['log']['seconds'])} s), "
            f"{d['log']['fingers']} fingers.",
            table(["figure", "value"], [
                ["write (s, ticks/s)", f"{fmt(w['seconds'])}, {fmt(w['ticks_per_s'])}"],
                ["read (s, ticks/s)", f"{fmt(r['seconds'])}, {fmt(r['ticks_per_s'])}"],
                ["read-back run equals the written one", r["same_run"]],
                ["file size (bytes; bytes per minute)", f"{fmt(s['bytes'])}; {fmt(s['bytes_per_minute'])}"],
                ["bytes per minute with the window's estimates", s["with_estimates_bytes_per_minute"]],
                ["`jaxpush estimate` in a fresh process (s)", e["cli_wall_s"]],
                ["`WindowEstimator.run_with_covariance` with compile / compiled (s)",
                 f"{fmt(e['window_run_cold_s'])} / {fmt(e['window_run_warm_s'])}"],
                ["the format's share: read + add estimates (s)",
                 f"{fmt(e['format_share_s'])} ({fmt(e['read_s'])} + {fmt(e['add_estimates_s'])})"]])]


def live(d: dict) -> list[str]:
    rows = []
    for delay, modes in d["delay"].items():
        for mode, r in modes.items():
            rows.append([delay, mode, r["rmse_mm"], r["rmse_deg"], r["moving_rmse_mm"], r["moving_rmse_deg"],
                         r.get("cpu_ms_median"), r.get("cpu_ms_p99")])
    served = [[name, pct(d[name]["missed_deadline_fraction"]), d[name]["p50_ms"], d[name]["p99_ms"],
               d[name]["max_ms"], d[name]["ticks"], d[name]["sent"], d[name]["received"], d[name]["dropped"]]
              for name in ("idle", "loaded")]
    q, k = d["equivalence"], d["soak"]
    return ["**Delay compensation** (rect1, seed 0, window 200): RMSE of the present pose; `capture`/`arrival`: "
            "live, frames placed at their capture or arrival ticks; `offline_*`: `WindowEstimator.run` with the "
            "frames on those ticks.",
            table(["tag latency", "placement", "RMSE (mm)", "RMSE (deg)", "moving (mm)", "moving (deg)",
                   "CPU median (ms)", "CPU p99 (ms)"], rows),
            "**`jaxpush serve` fed by `jaxpush replay`** in real time (latency from the newest message's arrival to "
            "the estimate published):",
            table(["load", "past deadline", "p50 (ms)", "p99 (ms)", "max (ms)", "ticks", "sent", "received",
                   "dropped"], served),
            "**Equivalence** and **soak**:",
            table(["figure", "value"], [
                ["ticks compared", q["ticks"]],
                ["largest difference against `WindowEstimator.step` (m)", q["max_abs_vs_step_loop"]],
                ["largest difference against `WindowEstimator.run` on the live ticks (m)", q["max_abs_vs_live_ticks"]],
                ["ticks bit-identical to `run` / over 1e-9", f"{fmt(q['ticks_equal_to_run_bitwise'])} / "
                                                             f"{fmt(q['ticks_over_1e-9_vs_run'])}"],
                ["soak: seconds, replays, ticks", f"{fmt(k['seconds'])}, {fmt(k['replays'])}, {fmt(k['ticks'])}"],
                ["soak: resident memory start / end (MB)", f"{fmt(k['rss_mb_start'])} / {fmt(k['rss_mb_end'])}"],
                ["soak: compilations after the first report", k["compiles_after_first_report"]],
                ["soak: queues start / end (frames pending, finger samples held)",
                 f"{k['queues_start']['frames_pending']}, {k['queues_start']['finger_samples_held']} / "
                 f"{k['queues_end']['frames_pending']}, {k['queues_end']['finger_samples_held']}"],
                ["soak: past deadline", pct(k["missed_deadline_fraction"])]]),
            "Targets (as recorded):", targets_list(d["targets"])]


def live_faults(d: dict) -> list[str]:
    """The live fault scenarios of ``benchmarks/live_faults.py``."""
    clocks = [[name, r["published"], pct(r["fresh_after_first_tag"]), r["clock_jumps"], r["tag_frames_placed"],
               r["tag_frames_too_old"], r["rmse_mm"]] for name, r in d["clocks"].items()]
    stalls = [[name, r["tick_stalls"], r["stale_after"], r["to_fresh_ms"], r["first_fresh_error_mm"],
               r["second_after_rmse_mm"], r["unbroken_rmse_mm"]] for name, r in d["stall"].items()]
    late = [[name, r.get("max_difference_from_dropped", "–"), r.get("gated", "–"),
             r.get("relocalisations", "–"), r.get("to_relocalised_ms", "–")] for name, r in d["late_outliers"].items()]
    c = d["crash"]
    return ["**Live: sender clocks** (`jaxpush serve` in process, a sender on its own clock, tag frames 50 ms late; "
            "RMSE of the fresh estimates against the truth at their time):",
            table(["sender clock", "published", "fresh after the first tag", "clock jumps", "frames placed",
                   "too old", "RMSE (mm)"], clocks),
            "**Live: ticks that stall** mid-push while the samples go on (error of the first fresh estimate after "
            "it, and over the second after, against the same ticks of an unbroken run):",
            table(["stall", "stalls counted", "stale after", "to fresh (ms)", "first fresh (mm)",
                   "second after (mm)", "unbroken (mm)"], stalls),
            "**Live: outlier tag frames arriving late** (largest difference of the present pose from the run with "
            "those frames dropped):",
            table(["frames", "max difference (m, rad)", "gated", "relocalisations", "to relocalised (ms)"], late),
            f"**Live: `serve --record` killed with SIGKILL** {fmt(c['sent_s'])} s into a push: "
            f"{fmt(c['recovered_s'])} s recovered, {fmt(c['lost_s'])} s lost (flushed every {fmt(c['flush_s'])} s)."]


def robustness(d: dict) -> list[str]:
    rows = []
    for case, seeds in d["faults"].items():
        runs = list(seeds.values())
        rows.append([case, fmt(all(r["finite"] for r in runs)), span([r["frozen_ticks"] for r in runs]),
                     span([r["masked"] for r in runs]), span([r["gated"] for r in runs]),
                     span([r["rejected"] for r in runs]), span([r["resets"] for r in runs]),
                     span([r["relocalisations"] for r in runs]), span([r["trans_rmse_mm"] for r in runs]),
                     span([r["clean_trans_rmse_mm"] for r in runs]), span([r["recovered_after_s"] for r in runs])])
    fc, m = d["false_contact"], d["matrix"]
    return [f"**Fault scenarios**, window 200, seeds {d['seeds']}; each cell is the range over seeds.",
            table(["fault", "all finite", "frozen ticks", "masked", "gated", "rejected", "resets",
                   "relocalisations", "RMSE (mm)", "clean RMSE (mm)", "recovered after (s)"], rows),
            f"**False contact**: {', '.join(f'`{k}` {fmt(v)}' for k, v in fc['settings'].items())}; bursts per "
            f"log {fc['bursts_per_log']}.",
            table(["case / estimator", "translation (mm)", "rotation (deg)", "runs"], rmse_rows(fc["rows"])),
            f"**Bad-input matrix**: {fmt(m['passed'])} passed, {len(m['failed'])} failed, {len(m['skipped'])} "
            f"skipped (pytest exit code {m['pytest_exit_code']}).",
            *(live_faults(d["live"]) if "live" in d else []),
            "Targets:", targets_list(d["targets"]),
            figure("benchmarks/results/robustness_faults.png", "fault scenarios"),
            figure("benchmarks/results/robustness.png", "false contact")]


REAL_ESTIMATORS = {"vision": "tag (vision baseline)", "ekf": "EKF", "window200": "window 200", "batch": "batch",
                   "touch_off/ekf": "EKF, touch off", "touch_off/window200": "window 200, touch off",
                   "touch_off/batch": "batch, touch off"}


def real(d: dict) -> list[str]:
    rows = []
    for shape, s in d["summary"].items():
        for key, label in REAL_ESTIMATORS.items():
            r = s[key]
            rows.append([shape, label, pm(r["trans_mm_mean"], r["trans_mm_std"]),
                         pm(r["rot_deg_mean"], r["rot_deg_std"]), f"{s['files']} files, {s['runs']} runs"])
    residuals = []
    for shape, costs in d["residuals_at_truth"].items():
        for cost, r in costs.items():
            w = r["whitened"]
            residuals.append([shape, cost, " ".join(r["units"]), ", ".join(fmt(x) for x in w["mean"]),
                              ", ".join(fmt(x) for x in w["std"]), w["n"]])
    pad = d["padding_check_mm"]
    return [f"MIT pushing dataset, {d['seeds']} synthetic tag draws per file; parameters: {d['params']}; tag: "
            f"{d['vision']}. Mean ± std over runs.",
            table(["shape", "estimator", "translation (mm)", "rotation (deg)", "runs"], rows),
            "Residuals at the ground-truth poses, whitened by the default noise model (1 = as modelled):",
            table(["shape", "cost", "raw units", "whitened mean", "whitened std", "n"], residuals),
            f"Padding check (batch smoother, first file): {fmt(pad['batch_xy_mm'])} mm, "
            f"{fmt(pad['batch_theta_deg'])} deg.",
            figure("benchmarks/results/real_rmse.png", "RMSE per file"),
            figure("benchmarks/results/real_residuals.png", "residuals at the truth")]


def vision(d: dict) -> list[str]:
    a, h, t, p = d["accuracy"], d["partly_hidden"], d["throughput"], d["procedure"]
    cells = [[c["distance_m"], c["angle_deg"], f"{c['detected']}/{c['frames']}",
              *(", ".join(fmt(x) for x in c[key]) if key in c else "–" for key in ("mean", "sigma", "predicted_sigma"))]
             for c in a["cells"]]
    hidden = [[name, c["frames"], c["detected"], c["wrong"], c["worst_mm"], c["worst_deg"]]
              for name, c in h["classes"].items()]
    speed = [[size, r["detect_fps"], r["detect_ms"], r["render_detect_fps"], r["frames"]]
             for size, r in t.items() if isinstance(r, dict)]
    res = d["residuals"]
    return [f"**Accuracy against the renderer's truth** ({a['camera']}; tag {fmt(1e3 * a['tag_size_m'])} mm; "
            f"units: {a['units']}):",
            table(["distance (m)", "angle (deg)", "detected", "mean", "σ", "predicted σ"], cells),
            f"**Partly hidden tags** ({fmt(h['scenes'])} scenes; wrong: off by more than "
            f"{fmt(h['wrong_threshold']['mm'])} mm or {fmt(h['wrong_threshold']['deg'])} deg):",
            table(["class", "frames", "detected", "wrong", "worst (mm)", "worst (deg)"], hidden),
            f"**Throughput**, one core (load average {', '.join(fmt(x) for x in t['load_average'])}):",
            table(["frame size", "detect (frames/s)", "detect (ms)", "render + detect (frames/s)", "frames"], speed),
            f"**The standard procedure**, rect1 on plywood, seeds {d['seeds']}, tag from the parametric model or "
            "from rendered images:",
            table(RMSE_HEADER, rmse_rows(p["rows"])),
            "The same with the camera's error undone on the tag poses:",
            table(RMSE_HEADER, rmse_rows(p["camera_corrected"])),
            f"**Tag residuals at the truth** ({res['units']}):",
            table(["tag channel", "count", "mean", "σ"],
                  [[mode, res[mode]["count"], ", ".join(fmt(x) for x in res[mode]["mean"]),
                    ", ".join(fmt(x) for x in res[mode]["sigmas"])] for mode in ("model", "images")]
                  + [["parametric per-frame σ", "", "", ", ".join(fmt(x) for x in res["parametric_per_frame_sigmas"])],
                     ["estimator noise model σ", "", "",
                      ", ".join(fmt(x) for x in res["estimator_noise_model_sigmas"])]]),
            "Targets:", targets_list(d["targets"]),
            figure("benchmarks/results/vision.png", "detection error and rate against the viewing angle")]


CALIBRATION_ROWS = ("tag", "default", "calibrated", "calibrated, default S", "e2e", "default, batch",
                    "calibrated, batch", "e2e, batch")


def t_r(r: dict) -> str:
    return f"{fmt(r['trans_mean_mm'])} mm, {fmt(r['rot_mean_deg'])}°"


def calibration(d: dict) -> list[str]:
    sim, th = d["simulation"], d["throughput"]
    pc, cam = sim["pressure_constant"], sim["camera"]
    held = sim["window200_held_out"]
    real_rows = [[draw, shape, *(t_r(s[k]) for k in CALIBRATION_ROWS)]
                 for draw, r in d["real"]["draws"].items() for shape, s in r["shapes"].items()]
    transfer = [[shape, " + ".join(t["fitted_on"]), *(t_r(t["table"][k]) for k in CALIBRATION_ROWS)]
                for shape, t in d["real"]["transfer"].items()]
    fits = [[draw, r["fit_s"], r["e2e"]["fit_s"], r["train_files"], r["test_files"]]
            for draw, r in d["real"]["draws"].items()]
    return [f"Method: {d['method']}. {d['note']}. \"calibrated\": maximum likelihood (mle); \"default S\": the "
            "default stationary prior kept; \"e2e\": the mle fit refined end to end.",
            f"**Simulation**: {sim['train_logs']} training logs, {sim['test_logs']} held out; mle fit "
            f"{fmt(sim['fit_s'])} s, refinement {fmt(sim['e2e']['fit_s'])} s ({fmt(sim['e2e']['compile_s'])} s "
            f"compiling). Pressure constant {fmt(1e3 * pc['fitted_m'])} mm against the simulator's "
            f"{fmt(1e3 * pc['true_m'])} mm (multiplier {fmt(pc['multiplier'])} against {fmt(pc['true_multiplier'])}); "
            f"camera error left after the correction {fmt(cam['left_mm'])} mm, {fmt(cam['left_deg'])} deg.",
            table(["parameters (held-out simulated logs)", "translation (mm)", "rotation (deg)", "runs"],
                  rmse_rows(held)),
            "**MIT pushes**, held-out files per tag draw (translation, rotation):",
            table(["draw", "shape", *CALIBRATION_ROWS], real_rows),
            table(["draw", "mle fit (s)", "e2e fit (s)", "training files", "test files"], fits),
            "**Fitted on two shapes, tested on the third:**",
            table(["shape", "fitted on", *CALIBRATION_ROWS], transfer),
            f"**Cost**: the vmapped batch smoother on {th['logs']} logs ({fmt(th['log_ticks'])} ticks): forward "
            f"{fmt(th['forward_median_s'])} s (median), {fmt(th['log_ticks_per_s'])} log-ticks/s; implicit gradient "
            f"{fmt(th['gradient_median_s'])} s, {fmt(th['gradient_to_forward'])}× the forward solve.",
            figure("benchmarks/results/calibration_loss.png", "loss curves")]


def learn(d: dict) -> list[str]:
    """The physics ablation (``learn.json``, merged from its parts by ``learn.py --combine``)."""
    parts = "; ".join(f"`{p['file']}`: splits {p['splits']}, {p['draws']} draw(s), {p['steps']} steps, "
                      f"{fmt(p['files_per_shape'])} files per shape" for p in d["parts"])
    cells = [(f"(a) draw {draw}", e) for draw, e in d["real"].get("a", {}).items()]
    cells += [(f"(b) {shape} held out, draw {draw}", e) for shape, ds in d["real"].get("b", {}).items()
              for draw, e in ds.items()]
    if "simulation" in d:
        cells.append(("(c) simulation", d["simulation"]))
    rows = []
    for label, entry in cells:
        for name, row in entry["rows"].items():
            if "window" in row:
                rows.append([label, name, row["window"]["translation_mm"], row["window"]["rotation_deg"],
                             row["batch"]["translation_mm"], row["batch"]["rotation_deg"],
                             entry["one_step"].get(name, entry["one_step"]["ellipsoid, polygon c"]),
                             entry["fit_s"].get(name), entry.get("e2e_steps", {}).get(name)])
            else:
                rows.append([label, name, row["translation_mm"], row["rotation_deg"], "", "", "", "", ""])
    failed = [f"- {label}, {name}: failed ({error})" for label, entry in cells
              for name, error in entry.get("errors", {}).items()]
    one_step = [[split, contact, model, r["test_rotation_error_deg"], r["train_rotation_error_deg"],
                 r["test_direction_loss"], r["steps"]]
                for split, contacts in d.get("one_step_only", {}).items() for contact, models in contacts.items()
                for model, r in models.items()]
    gradient = [[name, c["forward_median_s"], c["gradient_median_s"], c["gradient_to_forward"]]
                for name, c in d.get("gradient_cost", {}).items()]
    return [f"{d['note']}. Parts: {parts}. Held-out mean over runs of each run's RMSE; \"one-step\": the "
            "rotation-prediction error of the row's motion model at the held-out Vicon poses (findings, section 3).",
            table(["split", "row", "window mm", "window deg", "batch mm", "batch deg", "one-step deg", "fit (s)",
                   "e2e steps"], rows),
            *(["Rows that failed:\n" + "\n".join(failed)] if failed else []),
            *(["**Motion models trained on the one-step objective alone** (no smoother, no tag; c the polygon's):",
               table(["split", "contact", "model", "held-out one-step deg", "training one-step deg",
                      "held-out direction loss", "Adam steps"], one_step)] if one_step else []),
            *(["**Gradient cost** of the end-to-end loss:",
               table(["model", "forward (s)", "with the gradient (s)", "ratio"], gradient)] if gradient else []),
            "**Targets:**", targets_list(d["target_checks"]),
            figure("benchmarks/results/learn.png", "held-out window error per row")]


def self_calibration(d: dict) -> list[str]:
    """The camera's offset learnt without labels (``self_calibration.json``)."""
    def row(label, summary, smoother):
        part = summary if smoother == "batch" else summary["window"]
        off, on = (summary["batch_off"], summary["batch_on"]) if smoother == "batch" else (part["off"], part["on"])
        half = part["on_second_half"]["translation_mm"] if smoother == "window" else ""
        return [label, smoother, off["translation_mm"], off["rotation_deg"], on["translation_mm"], on["rotation_deg"],
                half, part["offset_error_max"]["translation_mm"], part["offset_error_max"]["rotation_deg"],
                part["nees_mean"]]

    cells = [(f"cameras {', '.join(d['cameras'])}, {d['seeds']} seeds each", d["summary"])]
    cells += [(f"camera 0, {label}", entry["summary"]) for label, entry in d.get("sources", {}).items()]
    rows = [row(label, summary, smoother) for label, summary in cells for smoother in ("window", "batch")
            if smoother == "batch" or "window" in summary]
    perfect = d.get("perfect_camera")
    mit = d.get("mit")
    mit_rows = [[shape, r["files"], r["tag"]["translation_mm"], r["tag"]["rotation_deg"], r["off"]["translation_mm"],
                 r["off"]["rotation_deg"], r["on"]["translation_mm"], r["on"]["rotation_deg"]]
                for shape, r in (mit or {}).get("shapes", {}).items()]
    return [f"{d['procedure']}, default parameters, no labels; the window (N = 200, from the first tag) and the "
            "batch smoother with the offset off and on "
            f"(prior σ {', '.join(fmt(v) for v in d['prior_sigmas'])} mm, mm, deg). Mean over runs of each run's "
            "RMSE (the window's also over the procedure's second half); the offset's largest error over the runs "
            "(the window's at the end); its NEES (3 on average if its covariance is right).",
            table(["runs", "smoother", "off mm", "off deg", "on mm", "on deg", "on, second half mm",
                   "offset error mm", "offset error deg", "mean NEES"], rows),
            *([f"Perfect camera: the offset on gives {fmt(perfect['window_translation_on_over_off'])}× (window) and "
               f"{fmt(perfect['translation_on_over_off'])}× (batch) the translation RMSE of the offset off."]
              if perfect and "window_translation_on_over_off" in perfect else []),
            *([f"**MIT files**, the synthetic tag through camera {mit['camera']}, no labels: the window with the "
               "offset off and on (mean over the files of each file's RMSE):",
               table(["shape", "files", "tag mm", "tag deg", "window off mm", "window off deg", "window on mm",
                      "window on deg"], mit_rows)] if mit_rows else []),
            *(["**Targets:**", targets_list(d["targets"])] if "targets" in d else []),
            figure("benchmarks/results/self_calibration.png",
                   "the learnt offset's error per run and the window's over time, ±2σ")]


def gtsam_peer(d: dict) -> list[str]:
    optimum = [[o["seed"], o["motion_form"], o["ticks"], o["cost_jaxpush"], o["cost_gtsam"], o["cost_rel_diff"],
                o["max_trans_diff_m"], o["max_rot_diff_rad"], o["jaxpush_status"]] for o in d["optimum"]]
    lat = [[r["estimator"], r["p50_ms"], r["p99_ms"], r["max_ms"], r["first_call_s"], r["trans_rmse_mm"],
            r["rot_rmse_deg"], r["map_gap_mm"], r["map_gap_deg"]] for r in d["latency"]]
    acc = d["accuracy_over_logs"]
    mean = [[name, r["trans_rmse_mm"], r["rot_rmse_deg"]] for name, r in acc["mean"].items()]
    return [f"Scenario: {d['scenario']}; gtsam {d['gtsam']}.",
            "**Same optimum** (batch Levenberg–Marquardt from the same initial trajectory):",
            table(["seed", "motion form", "ticks", "cost (jaxpush)", "cost (GTSAM)", "relative difference",
                   "largest Δ translation (m)", "largest Δ rotation (rad)", "jaxpush status"], optimum),
            "**Streamed tick by tick** (RMSE against the truth; gap: RMS distance from the exact filtered MAP):",
            table(["estimator", "p50 (ms)", "p99 (ms)", "max (ms)", "first call (s)", "RMSE (mm)", "RMSE (deg)",
                   "MAP gap (mm)", "MAP gap (deg)"], lat),
            f"**RMSE over {len(acc['seeds'])} logs** (mean over seeds {acc['seeds']}):",
            table(["estimator", "translation (mm)", "rotation (deg)"], mean),
            "Targets:", targets_list(d["targets"])]


def experiments(files: dict[str, dict]) -> list[str]:
    out = []
    for stem, title in (("parameter_study", "Parameter study"), ("motion_forms", "Motion-cost forms")):
        name = f"experiments/results/{stem}.json"
        if name in files:
            d = files[name]
            out += [f"### {title}", source_line(name, d),
                    f"Simulated standard procedure (rect1 on plywood), seeds {d['seeds']}, {fmt(d['ticks'])} ticks.",
                    table(["variant / estimator", "translation (mm)", "rotation (deg)", "runs"], rmse_rows(d["rows"]))]
            if stem == "parameter_study":
                out.append(figure("experiments/results/parameter_study.png", "parameter study"))
    name = "experiments/results/real_motion.json"
    if name in files:
        d = files[name]
        rows = [[shape, s["files"], s["c_model_mm"], s["c_fit_median_mm"], s["mean_abs_true_rotation_deg"],
                 s["rms_rotation_error_deg"], s["files_wrong_sign_fit"], pct(s["moment_sign_agrees"])]
                for shape, s in d["summary"].items()]
        out += ["### The limit surface on the real pushes", source_line(name, d),
                table(["shape", "files", "c model (mm)", "c fit, median (mm)", "mean absolute rotation (deg)",
                       "RMS rotation error (deg)", "files with wrong-sign fit", "moment sign agrees"], rows),
                figure("experiments/results/real_motion.png", "predicted against true rotation")]
    name = "experiments/results/real_floor.json"
    if name in files:
        d = files[name]
        rows = [[split, shape, s["vision"], s["window200"], s["batch"], s["window_over_vision"], s["runs"]]
                for split, part in d["error_split"].items() for shape, s in part["summary"].items()]
        out += ["### The window's floor on the real pushes", source_line(name, d),
                "Translation RMSE (mm) with the synthetic tag's bias and without it:",
                table(["tag", "shape", "vision", "window 200", "batch", "window / vision", "runs"], rows),
                figure("experiments/results/real_floor.png", "error along the contact normal and tangent")]
    name = "experiments/results/real_bias.json"
    if name in files:
        d = files[name]
        rows = [[params, shape, s["files"], s["rms_true_bias_mm"], s["rmse_no_offset_mm"], s["rmse_data_only_mm"],
                 s["rmse_with_prior_mm"], s["rmse_true_bias_removed_mm"]]
                for params, part in d["summary"].items() for shape, s in part.items()]
        out += ["### Estimating the tag offset on the real pushes", source_line(name, d),
                "Batch smoother translation RMSE (mm) with no offset, the offset estimated from the data alone, "
                f"with the bias prior (σ {fmt(d['bias_prior_sigma_mm'])} mm), and the true bias removed:",
                table(["parameters", "shape", "files", "RMS true bias (mm)", "no offset", "estimated (data)",
                       "estimated (prior)", "true bias removed"], rows),
                figure("experiments/results/real_bias.png", "profile cost of a tag offset")]
    return out


def single(section):
    """A section of one JSON as a section of the files it reads (the first of them)."""
    def of_files(files: dict[str, dict]) -> list[str]:
        (name, data), = files.items()
        return [source_line(name, data), *section(data)]
    return of_files


# (title, command, the JSON files it reads, the function that writes its blocks)
SECTIONS = (
    ("Accuracy", "python benchmarks/accuracy.py", ("accuracy",), single(accuracy)),
    ("Latency", "python benchmarks/latency.py [--one-thread] [--offset] [--before]", ("latency", "latency_one_thread"),
     latency),
    ("Occlusion ablation", "python benchmarks/ablation.py", ("ablation",), single(ablation)),
    ("Robustness", "python benchmarks/robustness.py", ("robustness",), single(robustness)),
    ("MIT pushes", "python benchmarks/real.py [--seeds K]", ("real",), single(real)),
    ("Calibration", "python benchmarks/calibration.py", ("calibration",), single(calibration)),
    ("Learning the physics", "python benchmarks/learn.py --splits a|b|c|g|o --stem PART, then --combine "
     "results/learn_a.json results/learn_b.json results/learn_c.json results/learn_g.json results/learn_sim.json "
     "(docs/findings.md, section 7)",
     ("learn",), single(learn)),
    ("Camera offset without labels", "python benchmarks/self_calibration.py", ("self_calibration",),
     single(self_calibration)),
    ("Camera front end", "python benchmarks/vision.py", ("vision",), single(vision)),
    ("Live", "python benchmarks/live.py", ("live",), single(live)),
    ("MCAP logs", "python benchmarks/logs.py", ("logs",), single(logs)),
    ("GTSAM peer", "python benchmarks/gtsam_peer.py", ("gtsam_peer",), single(gtsam_peer)),
)


# ----------------------------------------------------------------------------- the page
def generate_page(files: dict[str, dict]) -> str:
    """The text of ``docs/results.md`` from :func:`load`'s files."""
    out = ["# Results", "",
           "Generated by `python benchmarks/report.py` from the JSON files in `benchmarks/results/` and "
           "`experiments/results/`; do not edit it by hand (`python benchmarks/report.py --check` fails when it "
           "differs from them, and `tests/test_report.py` runs that check). Each section names the JSON it reads "
           "and what that JSON records of its run; \"not recorded\" marks what a JSON does not hold. The script "
           "that writes each JSON, and how long it takes, is listed in `benchmarks/README.md` and "
           "`experiments/README.md`.", "",
           "## Headline", "", headline_table(files), ""]
    for title, command, stems, section in SECTIONS:
        reads = {f"benchmarks/results/{stem}.json": files[f"benchmarks/results/{stem}.json"] for stem in stems
                 if f"benchmarks/results/{stem}.json" in files}
        if reads:
            out += [f"## {title}", "", f"Command: `{command}`.", ""]
            for block in section(reads):
                out += [block, ""]
    blocks = experiments(files)
    if blocks:
        out += ["## Experiments", "", "Investigations in `experiments/`; `docs/findings.md` discusses them.", ""]
        for block in blocks:
            out += [block, ""]
    return "\n".join(out).rstrip("\n") + "\n"


def headline_table(files: dict[str, dict]) -> str:
    """The README's headline table: the simulated standard procedure's RMSE, the window step's
    latency and the MIT pushes, each row naming its JSON."""
    rows = []
    acc = files["benchmarks/results/accuracy.json"]
    t2 = acc["table2_rect1_plywood"]
    for name in ("vision baseline", "EKF", "window 200", "batch smoother"):
        r = t2[name]
        rows.append([f"simulated standard procedure, {name} ({r['runs']} seeds)",
                     f"{pm(r['trans_mean_mm'], r['trans_std_mm'])} mm, {pm(r['rot_mean_deg'], r['rot_std_deg'])}°",
                     "`accuracy.json`"])
    selfcal = files.get("benchmarks/results/self_calibration.json")
    if selfcal and "window" in selfcal["summary"]:
        w = selfcal["summary"]["window"]
        runs = sum(len(rows) for rows in selfcal["cameras"].values())
        rows.append([f"simulated standard procedure, window 200 learning the camera offset, no labels ({runs} runs, "
                     f"cameras {', '.join(selfcal['cameras'])})",
                     f"{fmt(w['on']['translation_mm'])} mm, {fmt(w['on']['rotation_deg'])}° (without it "
                     f"{fmt(w['off']['translation_mm'])} mm, {fmt(w['off']['rotation_deg'])}°)",
                     "`self_calibration.json`"])
    for stem, setup in (("latency_one_thread", "one XLA thread"), ("latency", "default threads")):
        d = files.get(f"benchmarks/results/{stem}.json")
        if d:
            w = next(w for w in d["window"] if w["size"] == 200)
            rows.append([f"window step N = 200, {setup}", f"p50 {fmt(w['p50_ms'])} ms, p99 {fmt(w['p99_ms'])} ms",
                         f"`{stem}.json`"])
    real_summary = files["benchmarks/results/real.json"]["summary"]
    for shape, s in real_summary.items():
        window, tag = s["window200"]["trans_mm_mean"], s["vision"]["trans_mm_mean"]
        rows.append([f"MIT {shape} ({s['files']} files), window 200 against the tag",
                     f"{fmt(window)} mm against {fmt(tag)} mm, {fmt(s['window200']['rot_deg_mean'])}° against "
                     f"{fmt(s['vision']['rot_deg_mean'])}°", "`real.json`"])
    return table(["result", "figure", "source (`benchmarks/results/`)"], rows)


# ----------------------------------------------------------------------------- the README's table
def readme_table(text: str) -> str | None:
    """The text between the headline markers (without surrounding blank lines), or None without markers."""
    if START not in text or END not in text or text.index(START) > text.index(END):
        return None
    return text[text.index(START) + len(START):text.index(END)].strip("\n")


def replace_readme_table(text: str, new: str) -> str:
    if readme_table(text) is None:
        raise ValueError(f"README.md has no {START} ... {END} markers")
    return text[:text.index(START) + len(START)] + "\n" + new + "\n" + text[text.index(END):]


def check(root: Path = ROOT) -> list[str]:
    """What differs from the generated text: a list of messages, empty when all agree."""
    files = load(root)
    problems = []
    page = root / PAGE
    if not page.exists():
        problems.append(f"{PAGE} does not exist; run `python benchmarks/report.py` to write it")
    elif page.read_text() != generate_page(files):
        problems.append(f"{PAGE} differs from what the JSON files give; run `python benchmarks/report.py` "
                        "and commit it")
    readme = root / README
    table_text = readme_table(readme.read_text()) if readme.exists() else None
    if table_text is None:
        problems.append(f"{README} has no headline table between {START} and {END}; add the markers "
                        "around the table that `python benchmarks/report.py --print-headline` prints")
    elif table_text != headline_table(files):
        problems.append(f"{README}'s headline table differs from what the JSON files give; run "
                        "`python benchmarks/report.py --write-readme`")
    return problems


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--check", action="store_true",
                       help="exit 1 if docs/results.md or README.md's headline table differs from the JSON")
    group.add_argument("--write-readme", action="store_true",
                       help="replace README.md's headline table between the markers with the generated one")
    group.add_argument("--print-headline", action="store_true", help="print the headline table")
    args = parser.parse_args(argv)
    if args.check:
        problems = check(ROOT)
        for problem in problems:
            print(f"report.py --check: {problem}", file=sys.stderr)
        if not problems:
            print(f"{PAGE} and the README's headline table agree with the JSON files")
        return 1 if problems else 0
    files = load(ROOT)
    if args.print_headline:
        print(START + "\n" + headline_table(files) + "\n" + END)
        return 0
    if args.write_readme:
        readme = ROOT / README
        try:
            readme.write_text(replace_readme_table(readme.read_text(), headline_table(files)))
        except ValueError as error:
            print(f"report.py --write-readme: {error}", file=sys.stderr)
            return 1
        print(f"wrote the headline table into {README}")
        return 0
    (ROOT / PAGE).write_text(generate_page(files))
    print(f"wrote {PAGE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
