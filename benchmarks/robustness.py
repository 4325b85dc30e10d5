"""Robustness to false contact: bursts of force on a finger that touches nothing.

On the simulated standard procedure (rect1 on plywood) with false-contact bursts on
(``false_contact_rate_hz``: a constant 1 N in a random direction for about 0.1 s while the
finger is off the object), the window smoother (200), the EKF and the batch smoother with
the default parameters (which gate contact at the estimate, ``Params.contact_gate``)
against: no gate, finite Huber thresholds on the contact (and motion) cost, and an extra
gate at the held tag pose applied before the estimator; and the clean log for reference.
Mean ± std over seeds of the per-run RMSE; a figure of the window's error over time.

Usage: ``python benchmarks/robustness.py [--quick]``; writes
``benchmarks/results/robustness.json`` and ``robustness.png`` (``--quick``: one seed, four
cases, no batch smoother, written with the suffix ``_quick``).
"""

from __future__ import annotations

import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np

import jaxpush
from jaxpush import metrics, plots
from jaxpush.evaluation import SimulatedLogs, format_table, over_seeds, result_path, study_arguments, write_result
from jaxpush.params import MM

RESULTS = Path(__file__).parent / "results"
TICK = 0.01
FALSE_CONTACT = {"false_contact_rate_hz": 0.5, "false_contact_duration_s": 0.1, "false_contact_force": 1.0}
GATE_MM = 20.0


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
    held = jaxpush.vision_baseline(meas)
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
    args = study_arguments(__doc__, "one seed, four cases (under 3 minutes)", argv)
    start, seeds, logs = time.perf_counter(), args.seed_list, SimulatedLogs(args.ticks)
    result, kept = robustness(logs, seeds, args.quick)
    _, meas, truth = logs.get("rect1", "plywood", seeds[0], **FALSE_CONTACT)
    plot(result_path(RESULTS, "robustness", args.quick, ".png"), meas, logs.get("rect1", "plywood", seeds[0])[1],
         truth, kept, seeds[0])
    write_result(RESULTS, "robustness", args.quick, {**result, "seeds": seeds, "ticks": args.ticks}, start)


if __name__ == "__main__":
    main()
