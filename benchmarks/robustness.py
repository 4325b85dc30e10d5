"""Robustness: the window smoother under sensor faults, false contact and bad input.

Three parts, each printed and written to ``benchmarks/results/robustness.json``:

1. **Fault scenarios** on the simulated standard procedure (rect1 on plywood): a burst of
   implausible force samples mid-push (2 kN for 0.2 s), a finger-sensor dropout mid-push
   (no data, NaN, for 0.5 s), a 10 s tag occlusion, false-contact bursts between pushes
   (1 N on a finger that touches nothing, five 0.1 s bursts), unusable parameters for
   0.5 s (every solve non-finite, as a NaN reaching the solver would make it), an object
   moved by hand 60 mm and 20° while no finger touches it (the log continues with a
   second procedure from there), and a start 0.5 m off. Per case: the health record (what
   was masked, gated, rejected, reset, relocalised; whether any returned pose is NaN, and
   the longest run of ticks whose pose, marked fresh, did not change while two or more tag
   frames were taken in: frozen), the window's RMSE against the clean run's, and how soon
   after the fault ends its error is back within 20 % of the clean run's (target: 2 s).
2. **False contact**: the window (200), the EKF and the batch smoother on logs with
   false-contact bursts (``false_contact_rate_hz``) with the default contact gate
   (``Params.contact_gate``), without it, with Huber touch costs and with an extra gate at
   the held tag pose; mean ± std over seeds, and a figure of the window's error.
3. **The bad-input matrix**: every ``tests/test_bad_input*.py`` run by pytest in a
   subprocess; the count of cases and any that failed.
4. **Live fault scenarios** (``benchmarks/live_faults.py``): sender clocks (from 0 s, 1000 s,
   UNIX time, an hour ahead or behind, jumps), a stalled tick loop, a recording server
   killed with SIGKILL, and outlier tag frames arriving late; the figures of each.

Usage: ``python benchmarks/robustness.py [--quick]`` (``--quick``: one seed, four
false-contact cases, no batch smoother, results with the suffix ``_quick``). Figures:
``robustness.png`` (false contact) and ``robustness_faults.png`` (the fault scenarios).
"""

from __future__ import annotations

import time
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import jaxpush
from jaxpush import metrics, plots
from jaxpush.evaluation import SimulatedLogs, format_table, over_seeds
import live_faults
from study import result_path, study_arguments, write_result
from jaxpush.params import MM
from jaxpush.solvers.health import STATUSES
from jaxpush.solvers.window import window_step

RESULTS = Path(__file__).parent / "results"
TICK = 0.01
FALSE_CONTACT = {"false_contact_rate_hz": 0.5, "false_contact_duration_s": 0.1, "false_contact_force": 1.0}
GATE_MM = 20.0
ROOT = Path(__file__).resolve().parents[1]

# recovery: the fault is over when, from some delay on, the window's error over every 1 s
# stretch of the next 2 s is within 20 % of the clean run's (plus a floor of 0.5 mm and
# 0.2 degrees, below which the two runs differ by noise alone); target: within 2 s
RECOVERY_RATIO, FLOOR_MM, FLOOR_DEG, TARGET_S = 1.2, 0.5, 0.2, 2.0


# ----------------------------------------------------------------------------- 1. fault scenarios
def _with(meas, **fields):
    kw = {n: getattr(meas, n) for n in ("vision_pose", "vision_valid", "finger_pos", "finger_force", "contact")}
    kw.update(fields)
    return jaxpush.Measurements(**kw)


def _contact_runs(meas, params, min_ticks):
    touching = np.asarray(meas.contact_mask(params.contact_threshold)).any(-1)
    return [(a, b) for a, b in plots._runs(touching) if b - a >= min_ticks]


def _free_stretch(meas, params, ticks, after=300):
    """Start of the first stretch of ``ticks`` ticks after ``after`` in which no finger touches."""
    touching = np.asarray(meas.contact_mask(params.contact_threshold)).any(-1)
    free = [(a, b) for a, b in plots._runs(~touching) if b - max(a, after) >= ticks + 40]
    return max(free[0][0], after) + 20


def force_burst(run, meas, params, rng):
    """2 kN on the pushing finger for 0.2 s mid-push: samples no fingertip sensor reads."""
    a, _ = _contact_runs(meas, params, 60)[2]
    start = a + 10
    ff = np.asarray(meas.finger_force).copy()
    finger = int(np.argmax(np.linalg.norm(ff[start], axis=-1)))
    ff[start:start + 20, finger] = [2000.0, 0.0]
    return _with(meas, finger_force=ff), None, (start, start + 20)


def sensor_dropout(run, meas, params, rng):
    """The finger sensors give no data (NaN positions and forces) for 0.5 s mid-push. The
    constructor refuses NaN it can see, so the ticks are built inside ``jit``, as a caller's
    own pipeline would build them, and reach the estimator unchecked."""
    a, _ = _contact_runs(meas, params, 80)[3]
    start = a + 10
    fp, ff = np.asarray(meas.finger_pos).copy(), np.asarray(meas.finger_force).copy()
    fp[start:start + 50], ff[start:start + 50] = np.nan, np.nan
    traced = jax.jit(lambda fp, ff: _with(meas, finger_pos=fp, finger_force=ff))(fp, ff)
    return traced, None, (start, start + 50)


def occlusion(run, meas, params, rng):
    """No tag frame for 10 s, from 0.5 s before the third push."""
    a, _ = _contact_runs(meas, params, 60)[2]
    start = max(a - 50, 0)
    valid = np.asarray(meas.vision_valid).copy()
    valid[start:start + 1000] = False
    return _with(meas, vision_valid=valid), None, (start, start + 1000)


def false_contact(run, meas, params, rng):
    """Five 0.1 s bursts of 1 N in random directions on finger 0 while it touches nothing."""
    start = _free_stretch(meas, params, 210)
    ff = np.asarray(meas.finger_force).copy()
    for k in range(5):
        angle = rng.uniform(-np.pi, np.pi)
        ff[start + 40 * k:start + 40 * k + 10, 0] = [np.cos(angle), np.sin(angle)]
    return _with(meas, finger_force=ff, contact=None), None, (start, start + 170)


def wrong_start(run, meas, params, rng):
    """The window starts 0.5 m from the object."""
    first_tag = int(np.argmax(np.asarray(meas.vision_valid)))
    return meas, np.asarray(run.truth[0]) + [0.5, 0.0, 0.0], (0, first_tag)


def unusable_parameters(run, meas, params, rng):
    """For 0.5 s mid-push every solve is non-finite (a NaN pressure constant)."""
    a, _ = _contact_runs(meas, params, 80)[4]
    return meas, None, (a + 10, a + 60)


SCENARIOS = {
    "implausible force burst mid-push": force_burst,
    "finger sensor dropout mid-push": sensor_dropout,
    "10 s tag occlusion": occlusion,
    "false-contact bursts": false_contact,
    "unusable parameters for 0.5 s": unusable_parameters,
    "wrong start (0.5 m)": wrong_start,
}
KIDNAP = "object moved by hand (60 mm, 20 deg)"


def _stepped(est, meas, pose0, bad_params, fault):
    """The window stepped tick by tick, with ``bad_params`` during ``fault`` (start, end)."""
    state = est.init(pose0, num_fingers=meas.num_fingers)
    poses, healths = [], []
    for t in range(len(meas)):
        p = bad_params if fault[0] <= t < fault[1] else est.params
        state, pose = window_step(p, est.shape, state, meas[t], est.iterations, est.recovery)
        poses.append(pose)
        healths.append(state.health)
    return jnp.stack(poses), jax.tree.map(lambda *a: jnp.stack(a), *healths)


def _recovered_after(err, rot, clean, clean_rot, end):
    """Seconds after ``end`` (tick) from which every 1 s stretch of the next 2 s is within
    RECOVERY_RATIO of the clean run (translation and rotation); None if never."""
    def ok(a):
        b = a + 100
        return (err[a:b].mean() <= RECOVERY_RATIO * clean[a:b].mean() + FLOOR_MM
                and rot[a:b].mean() <= RECOVERY_RATIO * clean_rot[a:b].mean() + FLOOR_DEG)
    for delay in range(0, len(err) - end - 300, 10):
        if all(ok(end + delay + k) for k in range(0, 101, 10)):
            return delay * TICK
    return None


def _frozen_ticks(poses, health, meas):
    """The longest run of ticks whose pose, marked fresh, stayed bitwise the same while two
    or more tag frames were taken into the vision cost (not gated): a frozen estimate. One
    unchanged tick is LM rejecting both of its steps, and without new information an
    unchanged pose is the right answer; neither counts."""
    poses = np.asarray(poses)
    gated_now = np.diff(np.asarray(health.gated), prepend=0) > 0
    used_tag = np.asarray(meas.vision_valid) & ~gated_now
    same = np.concatenate([[False], np.all(poses[1:] == poses[:-1], axis=1)]) & np.asarray(health.fresh)
    runs = [(a, b) for a, b in plots._runs(same) if used_tag[a:b].sum() >= 2]
    return max((int(b - a + 1) for a, b in runs), default=0)


def _outcome(poses, health, truth, clean, fault, meas, offset=0):
    """One scenario's figures: health counters, RMSE against the clean run's, recovery."""
    poses, truth = np.asarray(poses), np.asarray(truth)
    err, rot = metrics.errors(poses[offset:], truth[offset:])
    c_err, c_rot = metrics.errors(clean, truth[offset:])
    fresh = np.asarray(health.fresh)
    frozen = _frozen_ticks(poses, health, meas)
    end = fault[1] - offset
    recovered = _recovered_after(err, rot, c_err, c_rot, end)
    last = jax.tree.map(lambda a: int(np.asarray(a)[-1]), health)
    statuses = np.asarray(health.status)
    return {
        "fault_ticks": [int(fault[0]), int(fault[1])],
        "finite": bool(np.isfinite(poses).all()), "frozen_ticks": frozen,
        "fresh_fraction": float(fresh.mean()), "masked": last.masked, "gated": last.gated,
        "rejected": last.rejected, "resets": last.resets, "relocalisations": last.relocalisations,
        "statuses": {STATUSES[k]: int((statuses == k).sum()) for k in np.unique(statuses)},
        "trans_rmse_mm": float(np.sqrt(np.mean(err**2))), "clean_trans_rmse_mm": float(np.sqrt(np.mean(c_err**2))),
        "rot_rmse_deg": float(np.sqrt(np.mean(rot**2))), "clean_rot_rmse_deg": float(np.sqrt(np.mean(c_rot**2))),
        "recovered_after_s": recovered, "recovered_within_target": recovered is not None and recovered <= TARGET_S,
        "error_mm": err, "clean_error_mm": c_err,
    }


def _kidnap(logs, seed, est, params):
    """The standard procedure, then (no finger touching) the object is put down elsewhere and
    a second procedure starts from there; the clean reference is that second log alone."""
    run, meas, truth = logs.get("rect1", "plywood", seed)
    moved = jaxpush.sim.random_pushes("rect1", "plywood", seed=seed + 100, num_pushes=3,
                                      pose0=tuple(np.asarray(truth[-1]) + [0.06, 0.0, np.radians(20.0)]))
    joined = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), meas, moved.measurements)
    T0 = len(meas)
    poses, health = est.run_with_health(joined)
    clean = np.asarray(est.run(moved.measurements))
    first_tag = T0 + int(np.argmax(np.asarray(moved.measurements.vision_valid)))
    out = _outcome(poses[T0:], jax.tree.map(lambda a: a[T0:], health), moved.truth, clean,
                   (T0, first_tag), moved.measurements)
    out["fault_ticks"] = [0, first_tag - T0]  # in the second log's ticks
    out["recovered_after_s"] = _recovered_after(*metrics.errors(np.asarray(poses)[T0:], moved.truth),
                                                *metrics.errors(clean, moved.truth), first_tag - T0)
    out["recovered_within_target"] = out["recovered_after_s"] is not None and out["recovered_after_s"] <= TARGET_S
    out["relocalisations"] = int(np.asarray(health.relocalisations)[-1])
    return out


def fault_scenarios(logs, seeds):
    """Every scenario on every seed: ``{scenario: {seed: outcome}}``."""
    results = {name: {} for name in [*SCENARIOS, KIDNAP]}
    for seed in seeds:
        run, meas, truth = logs.get("rect1", "plywood", seed)
        params = run.default_params()
        est = jaxpush.WindowEstimator(run.shape, params, size=200)
        clean = np.asarray(est.run(meas))
        rng = np.random.default_rng(seed)
        for name, make in SCENARIOS.items():
            faulty, pose0, fault = make(run, meas, params, rng)
            if make is unusable_parameters:
                bad = eqx.tree_at(lambda p: p.pressure_constant, params, jnp.asarray(np.nan))
                poses, health = _stepped(est, faulty, jaxpush.vision_baseline(meas).poses[0], bad, fault)
            else:
                poses, health = est.run_with_health(faulty, pose0)
            results[name][seed] = _outcome(poses, health, truth, clean, fault, faulty)
        results[KIDNAP][seed] = _kidnap(logs, seed, est, params)
        print(f"  seed {seed}: {len(results)} scenarios done", flush=True)
    return results


def print_faults(results):
    print("\nFault scenarios (rect1 / plywood, window 200): outcome and the window's RMSE against the clean run's")
    print(f"{'scenario':38s} {'finite':>6s} {'frozen':>6s} {'masked':>6s} {'gated':>5s} {'rej.':>4s} {'resets':>6s} "
          f"{'reloc.':>6s} {'trans mm (clean)':>17s} {'rot deg (clean)':>16s} {'back within':>11s}")
    for name, per_seed in results.items():
        rows = list(per_seed.values())
        mean = lambda key: np.mean([r[key] for r in rows])  # noqa: E731
        back = [r["recovered_after_s"] for r in rows]
        back_s = "never" if any(b is None for b in back) else f"{max(back):.1f} s"
        print(f"{name:38s} {str(all(r['finite'] for r in rows)):>6s} {max(r['frozen_ticks'] for r in rows):6d} "
              f"{mean('masked'):6.0f} {mean('gated'):5.0f} {mean('rejected'):4.0f} {mean('resets'):6.0f} "
              f"{mean('relocalisations'):6.1f} {mean('trans_rmse_mm'):7.1f} ({mean('clean_trans_rmse_mm'):5.1f})   "
              f"{mean('rot_rmse_deg'):6.2f} ({mean('clean_rot_rmse_deg'):5.2f}) {back_s:>11s}")


def plot_faults(path, results, seed):
    plt = plots._pyplot()
    fig, axes = plt.subplots(len(results), 1, figsize=(10, 2.0 * len(results)), sharex=False)
    for ax, (name, per_seed) in zip(axes, results.items()):
        r = per_seed[seed]
        t = np.arange(len(r["error_mm"])) * TICK
        ax.plot(t, r["clean_error_mm"], color="0.5", lw=0.8, label="clean run")
        ax.plot(t, r["error_mm"], color="tab:blue", lw=0.9, label="with the fault")
        a, b = r["fault_ticks"]
        ax.axvspan(a * TICK, max(b, a + 1) * TICK, color="tab:orange", alpha=0.3, lw=0)
        ax.set_ylim(0, max(40.0, 1.2 * float(np.percentile(r["clean_error_mm"], 99))))
        ax.set_title(name, fontsize=9, loc="left")
        ax.set_ylabel("mm", fontsize=8)
    axes[0].legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(f"Window smoother's translation error under faults (orange), rect1 / plywood, seed {seed}",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ----------------------------------------------------------------------------- 3. the bad-input matrix
def bad_input_matrix():
    """Run the bad-input tests in a subprocess; counts and the failures."""
    with tempfile.TemporaryDirectory() as folder:
        report = Path(folder) / "matrix.xml"
        files = sorted(str(p.relative_to(ROOT)) for p in (ROOT / "tests").glob("test_bad_input*.py"))
        proc = subprocess.run([sys.executable, "-m", "pytest", *files, "-q", f"--junitxml={report}"], cwd=ROOT,
                              capture_output=True, text=True, check=False)
        cases = ET.parse(report).getroot().iter("testcase") if report.exists() else []
        outcome = {"passed": 0, "failed": [], "skipped": []}
        for case in cases:
            label = f"{case.get('classname')}::{case.get('name')}"
            if case.find("failure") is not None or case.find("error") is not None:
                outcome["failed"].append(label)
            elif case.find("skipped") is not None:
                outcome["skipped"].append(label)
            else:
                outcome["passed"] += 1
    outcome["pytest_exit_code"] = proc.returncode
    print(f"\nBad-input matrix (tests/test_bad_input*.py): {outcome['passed']} cases "
          f"passed, {len(outcome['failed'])} failed, {len(outcome['skipped'])} skipped (pytest exit {proc.returncode})")
    for label in outcome["failed"]:
        print(f"  FAILED {label}")
    return outcome


# ----------------------------------------------------------------------------- 2. false contact


def huber(contact, motion=np.inf):
    """``params_of(run)``: the default parameters with Huber thresholds (σ units) on the contact
    and motion costs."""
    def params_of(run):
        p = run.default_params()
        return p.replace(contact=p.contact.with_huber(contact), motion=p.motion.with_huber(motion))
    return params_of


def no_gate(run):
    return run.default_params().replace(contact_gate=jnp.inf)


def gate_contacts(run, meas, params):
    """Contact flags (threshold as usual) kept only where the finger centre lies within GATE_MM
    of the object's outline at the held tag pose (the vision baseline): a gate a real-time
    system can apply before the estimator, since it uses past measurements only."""
    held = jaxpush.vision_baseline(meas).poses
    local = jaxpush.geometry.to_object(held, meas.finger_pos)
    near = run.shape.signed_distance(local) - params.finger_radius <= GATE_MM * MM
    contact = meas.contact_mask(params.contact_threshold) & near
    return jaxpush.Measurements(meas.vision_pose, meas.vision_valid, meas.finger_pos, meas.finger_force, contact)


def robustness(logs, seeds, quick):
    rare = dict(FALSE_CONTACT, false_contact_rate_hz=0.1)
    cases = [("clean log, default", {}, None, None), ("bursts, default", FALSE_CONTACT, None, None),
             ("clean log, no contact gate", {}, no_gate, None),
             ("bursts, no contact gate", FALSE_CONTACT, no_gate, None),
             ("bursts, contact Huber 3.0", FALSE_CONTACT, huber(3.0), None),
             ("bursts, contact Huber 2.0", FALSE_CONTACT, huber(2.0), None),
             ("bursts, contact Huber 1.0", FALSE_CONTACT, huber(1.0), None),
             ("bursts, contact+motion Huber 2.0", FALSE_CONTACT, huber(2.0, 2.0), None),
             (f"bursts, also gate {GATE_MM:.0f} mm at held tag pose", FALSE_CONTACT, None, gate_contacts),
             ("clean log, contact Huber 2.0", {}, huber(2.0), None),
             (f"clean log, also gate {GATE_MM:.0f} mm at held tag pose", {}, None, gate_contacts),
             ("rare bursts (0.1 Hz), default", rare, None, None),
             ("rare bursts (0.1 Hz), no contact gate", rare, no_gate, None),
             ("rare bursts (0.1 Hz), contact Huber 2.0", rare, huber(2.0), None)]
    kinds = {"window 200": ("window", {"size": 200}), "EKF": ("ekf", {})}
    if quick:
        cases = [c for c in cases if c[0] in ("clean log, default", "bursts, default", "bursts, contact Huber 2.0",
                                              "bursts, no contact gate")]
    else:
        kinds["batch smoother"] = ("batch", {})
    out, kept = {}, {}
    for name, sim, params_of, transform in cases:
        rows, k = over_seeds(logs, kinds, seeds, params_of=params_of, keep_seeds=seeds[:1], transform=transform,
                             **sim)
        for est, s in rows.items():
            out[f"{name} / {est}"] = s
        kept[name] = k[seeds[0]]["window 200"]
    bursts = [logs.get("rect1", "plywood", s, **FALSE_CONTACT)[0].settings["drawn"]["fingers"]["false_contact_bursts"]
              for s in seeds]
    print(format_table(f"\nRobustness: false-contact bursts {FALSE_CONTACT} ({np.mean(bursts):.0f} bursts per log "
                       "on average), rect1 / plywood", out, "case / estimator"))
    return {"settings": FALSE_CONTACT, "bursts_per_log": bursts, "rows": out}, kept


def plot(path, meas, clean, truth, kept, seed):
    """Error over time with bursts; ``clean`` is the same seed's log without bursts (the bursts
    are the sensor model's last draws, so every other draw is the same)."""
    plt = plots._pyplot()
    t = np.arange(len(truth)) * TICK
    fig, axes = plt.subplots(2, 1, figsize=(10, 6.5), sharex=True)
    colours = {"clean log, default": "0.5", "bursts, no contact gate": "tab:red", "bursts, default": "tab:blue",
               "bursts, contact Huber 2.0": "tab:green"}
    for name, colour in colours.items():
        trans, rot = metrics.errors(kept[name], truth)
        axes[0].plot(t, trans, color=colour, lw=0.9, label=f"window 200: {name}")
        axes[1].plot(t, rot, color=colour, lw=0.9, label=f"window 200: {name}")
    # mark false contact: measured contact while the finger is far from the object
    force = np.linalg.norm(np.asarray(meas.finger_force), axis=-1) >= 0.4
    true_touch = np.linalg.norm(np.asarray(clean.finger_force), axis=-1) >= 0.4
    false = (force & ~true_touch).any(1)
    for a in axes:
        for s, e in plots._runs(false):
            a.axvspan(t[s], t[min(e, len(t) - 1)], color="tab:orange", alpha=0.3, lw=0)
    axes[0].set_ylabel("translation error (mm)")
    axes[1].set_ylabel("rotation error (deg)")
    axes[1].set_xlabel("time (s)")
    axes[0].legend(fontsize=8)
    axes[0].set_title(f"False-contact bursts (orange), rect1 / plywood, seed {seed}")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def main(argv=None):
    args = study_arguments(__doc__, "one seed, four false-contact cases (under 5 minutes)", argv)
    start, seeds, logs = time.perf_counter(), args.seed_list, SimulatedLogs(args.ticks)
    print("fault scenarios...", flush=True)
    faults = fault_scenarios(logs, seeds)
    print_faults(faults)
    plot_faults(result_path(RESULTS, "robustness_faults", args.quick, ".png"), faults, seeds[0])
    result, kept = robustness(logs, seeds, args.quick)
    _, meas, truth = logs.get("rect1", "plywood", seeds[0], **FALSE_CONTACT)
    plot(result_path(RESULTS, "robustness", args.quick, ".png"), meas, logs.get("rect1", "plywood", seeds[0])[1],
         truth, kept, seeds[0])
    print("live fault scenarios...", flush=True)
    live = live_faults.run_all(args.quick)
    matrix = bad_input_matrix()
    summary = {name: {str(seed): {k: v for k, v in r.items() if k not in ("error_mm", "clean_error_mm")}
                      for seed, r in per_seed.items()} for name, per_seed in faults.items()}
    targets = {
        "no_nan": all(r["finite"] for p in faults.values() for r in p.values()),
        "no_frozen_fresh_estimate": all(r["frozen_ticks"] == 0 for p in faults.values() for r in p.values()),
        "recovered_within_2s_of_each_fault": all(r["recovered_within_target"] for p in faults.values()
                                                 for r in p.values()),
        "bad_input_matrix_passes": matrix["pytest_exit_code"] == 0 and not matrix["failed"],
        "live_any_clock_fresh": all(r["fresh_after_first_tag"] > 0.95 for r in live["clocks"].values()),
        "live_late_outliers_gated": all(r["max_difference_from_dropped"] == 0.0 for name, r in
                                        live["late_outliers"].items() if "max_difference_from_dropped" in r),
        "live_crash_loses_at_most_flush_s": live["crash"]["lost_s"] <= live["crash"]["flush_s"] + 0.5,
    }
    print("targets: " + ", ".join(f"{k} {'PASS' if v else 'MISS'}" for k, v in targets.items()))
    write_result(RESULTS, "robustness", args.quick, {"faults": summary, "false_contact": result, "matrix": matrix,
                                                      "live": live,
                                                      "targets": targets, "seeds": seeds, "ticks": args.ticks}, start)


if __name__ == "__main__":
    main()
