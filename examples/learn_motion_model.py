"""Learn a motion model through the batch smoother: ``jaxpush.smooth`` inside a training loop.

The pipeline, top to bottom:

1. **Data.** Labelled logs from the built-in quasi-static simulator (``jaxpush.sim.random_pushes``)
   whose object has a true pressure constant ``C_SCALE`` times the polygon's uniform-pressure c,
   which is what the estimator assumes: its ellipsoidal limit surface is wrong, so a learnt
   motion model has something to correct. The logs are split into training and held-out logs
   and padded to one length (``jaxpush.evaluation.stack``), so one compiled function serves
   every log; a log whose smoother does not converge with the starting model is named and
   left out (it would give no gradient). ``--data [FOLDER]`` reads real MIT pushing files
   (``jaxpush.io.read_mitpush``) instead.
2. **Model.** ``jaxpush.costs.motion_models.Residual``: a small MLP that corrects the
   ellipsoid's twist direction from the contact geometry; its last layer starts at zero, so
   at step 0 the estimator is exactly the default one. It goes into the parameters with
   ``params.replace(motion_model=model)``.
3. **Loss.** Per log, the mean over its real (unpadded) ticks of ``(‖Δxy‖ / 1 mm)² +
   (Δθ / 1°)²`` between the batch smoother's poses and the truth.
4. **Gradient.** ``jax.grad`` of that loss with respect to the model's arrays
   (``eqx.partition(model, eqx.is_array)``), through the smoother: ``jaxpush.smooth`` is
   differentiable by the implicit function theorem at its solution (no solver iteration is
   unrolled, so the gradient costs about one more linear solve).
5. **Step.** ``optax.adam`` on the mean gradient of the training logs; the held-out loss is
   printed every step, the parameters of the best held-out step (among the steps where every
   smoother converged) kept: early stopping. The curves are plotted to ``OUT/learning_curve.png``.
6. **Deploy.** The best parameters are saved (``params.save``), loaded back
   (``jaxpush.Params.load``: the MLP weights round-trip exactly) and run through the live
   fixed-window smoother (``jaxpush.WindowEstimator``) unchanged.

Run it (from the repository root)::

    python examples/learn_motion_model.py              # 5 training and 2 held-out logs, 15 steps
    python examples/learn_motion_model.py --tiny       # the smallest run, what the test uses
    python examples/learn_motion_model.py --steps 50 --out /tmp/learn

Most of the run time is compiling the smoother and its gradient once (tens of seconds on a
laptop CPU); each step then costs a fraction of a second per log.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

import jaxpush
from jaxpush.costs.motion_models import Residual
from jaxpush.geometry import pose_difference
from jaxpush.params import DEG, MM
from jaxpush.solvers.lm import REASONS

C_SCALE = 2.0  # the simulated object's true c is this times the polygon's uniform-pressure c
SHAPE = "rect1"
BUCKET = 100  # ticks: every log is padded to one multiple of this, so the loss compiles once

# Short strokes (start 70 mm from the centroid, little dwell) keep the logs near 300 ticks a
# push. The camera's constant extrinsic error is turned off: it is what Params.camera_correction
# is for, no motion model can learn it, and it would only add a floor to every loss.
SIM_SETTINGS = dict(c_scale=C_SCALE, start_distance=0.07, dwell_start=0.2, dwell_end=0.2,
                    retreat_distance=0.01, tag_camera_sigmas=(0.0, 0.0, 0.0))

SIZES = {  # logs, pushes per log, the MLP's size, Adam's steps
    "default": dict(train=5, held_out=2, pushes=2, width=16, depth=2, steps=15),
    "tiny": dict(train=2, held_out=1, pushes=1, width=4, depth=1, steps=3),
}
LEARNING_RATE = 1e-2  # Adam's step on the MLP's weights (dimensionless: they act on unit vectors)


# ---------------------------------------------------------------------------- data
def simulated_logs(count: int, pushes: int, first_seed: int) -> list[jaxpush.Run]:
    """``count`` labelled logs of ``pushes`` random pushes each, seeds ``first_seed`` onwards."""
    return [jaxpush.sim.random_pushes(SHAPE, seed=first_seed + i, num_pushes=pushes, **SIM_SETTINGS)
            for i in range(count)]


def mitpush_logs(folder: str, count: int, ticks: int | None = None) -> list[jaxpush.Run]:
    """The first ``count`` MIT pushing files of the hexagon under ``folder`` (one push each,
    about 100 ticks), cut to at most ``ticks`` ticks (None: whole)."""
    files = jaxpush.io.mitpush_files(folder, ("hex",))[:count]
    if len(files) < count:
        raise SystemExit(f"{folder}: {len(files)} hex files, {count} needed")
    runs = [jaxpush.io.read_mitpush(path, vision_seed=i) for i, path in enumerate(files)]
    return [dataclasses.replace(r, measurements=r.measurements[:ticks], truth=r.truth[:ticks], t=r.t[:ticks],
                                streams=None) for r in runs]


def padded(runs, params) -> list[tuple]:
    """Each run as ``(meas, truth (L, 3) m/rad, valid (L,) bool)``, all padded to one length L.
    Padding repeats the last pose as stationary ticks; ``valid`` keeps it out of the loss."""
    batch = jaxpush.evaluation.stack(runs, params.contact_threshold, bucket=BUCKET)
    return [(jax.tree.map(lambda a: a[i], batch.meas), jnp.asarray(batch.truth[i]), jnp.asarray(batch.valid[i]))
            for i in range(len(runs))]


# ---------------------------------------------------------------------------- loss
def pose_loss(poses, truth, valid) -> jax.Array:
    """() mean over the ``valid`` (T,) ticks of ``(‖Δxy‖/1 mm)² + (Δθ/1°)²`` (mm² + deg²)
    between ``poses`` and ``truth`` (T, 3) (m, m, rad); angles are wrapped by pose_difference."""
    error = pose_difference(poses, truth)
    per_tick = jnp.sum((error[:, :2] / MM) ** 2, axis=-1) + (error[:, 2] / DEG) ** 2
    weight = valid.astype(jnp.float64)
    return jnp.sum(weight * per_tick) / jnp.maximum(jnp.sum(weight), 1.0)


def make_loss_and_grad(shape, static):
    """The compiled ``f(arrays, params, meas, truth, valid) -> ((loss, (poses, reason)), grad)``
    of one log: the loss (), the smoothed poses (L, 3), why the smoother stopped (an index into
    ``jaxpush.solvers.lm.REASONS``, 0 for converged) and the gradient (a pytree like ``arrays``).

    ``arrays`` and ``static`` are the two halves of ``eqx.partition(model, eqx.is_array)``:
    the gradient is taken with respect to the arrays only. ``params`` is an argument (not a
    constant baked into the compiled code), so the saved-and-loaded parameters reuse the same
    compilation; it must hold no motion model of its own (``motion_model=None``)."""

    def loss(arrays, params, meas, truth, valid):
        model = eqx.combine(arrays, static)
        result = jaxpush.smooth(meas, shape, params.replace(motion_model=model))
        value = pose_loss(result.poses, truth, valid)
        # A log whose smoother did not converge keeps its loss but gives no gradient: the
        # implicit gradient is only exact at a minimum.
        value = jnp.where(result.converged, value, jax.lax.stop_gradient(value))
        return value, (result.poses, result.reason)

    return jax.jit(jax.value_and_grad(loss, has_aux=True))


def solvable(loss_and_grad, arrays, params, logs, names):
    """The ``logs`` whose smoother converges with the starting model; the others are reported
    and left out: a log the smoother cannot solve gives no gradient, and its loss, which no
    step of the model lowers, would only blur the curves. (This first call compiles.)"""
    kept = []
    for log, name in zip(logs, names):
        (_, (_, reason)), _ = loss_and_grad(arrays, params, *log)
        if int(reason) == 0:
            kept.append(log)
        else:
            print(f"left out {name}: the smoother stops with {REASONS[int(reason)]!r}")
    if not kept:
        raise SystemExit("no log is solvable with the starting parameters")
    return kept


def mean_loss_and_grad(loss_and_grad, arrays, params, logs):
    """``(loss, grad, failed)``: the mean loss () over ``logs``, the mean gradient (a pytree
    like ``arrays``) over the logs whose smoother converged with a finite gradient, and how
    many did not.

    A Python loop over the logs, one call of the compiled single-log function each (vmap over
    the logs also works, since they are padded alike, but compiles far longer on a CPU). A
    step can move the MLP to where a log's smoother stalls, its gradient zero or NaN; one such
    log must not turn every weight into NaN, so its gradient is left out (its loss is not)."""
    losses, grads = [], []
    for meas, truth, valid in logs:
        (value, (_, reason)), g = loss_and_grad(arrays, params, meas, truth, valid)
        losses.append(float(value))
        if int(reason) == 0 and all(bool(jnp.all(jnp.isfinite(leaf))) for leaf in jax.tree.leaves(g)):
            grads.append(g)
    if grads:
        grad = jax.tree.map(lambda *g: sum(g) / len(g), *grads)
    else:
        grad = jax.tree.map(jnp.zeros_like, arrays)
    return float(np.mean(losses)), grad, len(logs) - len(grads)


# ---------------------------------------------------------------------------- training
def train(loss_and_grad, arrays, params, train_logs, held_out_logs, steps: int, learning_rate: float = LEARNING_RATE):
    """Adam on the training logs' mean loss for ``steps`` steps, scoring the held-out logs at
    every step. Returns ``(best arrays, best step, history)``: the arrays at the lowest held-out
    loss among the steps where every log's smoother converged (early stopping: a model under
    which the smoother fails on a log is not one to deploy), and one dict per evaluation
    (``step``, ``train``, ``held_out`` (mm² + deg² per tick), ``grad_norm``, ``failed``: logs,
    training and held-out, whose smoother did not converge, ``seconds`` since the start)."""
    optimiser = optax.adam(learning_rate)
    state = optimiser.init(arrays)
    history, best, best_step, best_loss = [], arrays, 0, np.inf
    start = time.perf_counter()
    for step in range(steps + 1):  # step 0 scores the starting model
        train_loss, grad, failed = mean_loss_and_grad(loss_and_grad, arrays, params, train_logs)
        held_out, _, failed_held_out = mean_loss_and_grad(loss_and_grad, arrays, params, held_out_logs)
        failed += failed_held_out  # (the held-out gradient is computed, and unused)
        grad_norm = float(jnp.sqrt(sum(jnp.sum(g**2) for g in jax.tree.leaves(grad))))
        history.append(dict(step=step, train=train_loss, held_out=held_out, grad_norm=grad_norm, failed=failed,
                            seconds=time.perf_counter() - start))
        print(f"step {step:3d}  train {train_loss:8.2f}  held-out {held_out:8.2f}  |grad| {grad_norm:8.3g}"
              f"  {history[-1]['seconds']:5.1f} s" + (f"  ({failed} log(s) not converged)" if failed else ""),
              flush=True)
        if failed == 0 and held_out < best_loss:
            best, best_step, best_loss = arrays, step, held_out
        if step < steps:
            updates, state = optimiser.update(grad, state, arrays)
            arrays = optax.apply_updates(arrays, updates)
    return best, best_step, history


def plot_curve(history, best: int, path: Path):
    """The training and held-out loss per step, the best held-out step marked, to ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")  # no display needed
    import matplotlib.pyplot as plt

    steps = [h["step"] for h in history]
    held_out = [h["held_out"] for h in history]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(steps, [h["train"] for h in history], "o-", ms=3, label="training logs")
    ax.plot(steps, held_out, "s-", ms=3, label="held-out logs")
    failed = [h["step"] for h in history if h["failed"]]
    if failed:  # the steps where some log's smoother did not converge (not candidates for the best)
        ax.plot(failed, [history[s]["train"] for s in failed], "rx", label="a smoother failed")
    ax.axvline(steps[best], color="grey", ls=":", label=f"best held-out (step {steps[best]})")
    ax.set_xlabel("Adam step")
    ax.set_ylabel("loss (mm² + deg² per tick)")
    ax.xaxis.get_major_locator().set_params(integer=True)
    ax.set_title("Residual motion model learnt through jaxpush.smooth")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


# ---------------------------------------------------------------------------- deployment
def window_rmse(window, params, logs):
    """Mean translation (mm) and rotation (deg) RMSE over ``logs`` (their real ticks) of the
    compiled live smoother ``window(meas, params) -> poses (L, 3)``."""
    errors = []
    for meas, truth, valid in logs:
        ticks = int(np.sum(valid))  # padding is at the end
        errors.append(jaxpush.metrics.rmse(np.asarray(window(meas, params))[:ticks], np.asarray(truth)[:ticks]))
    return float(np.mean([e.trans_rmse_mm for e in errors])), float(np.mean([e.rot_rmse_deg for e in errors]))


def main(argv=None) -> dict:
    """Run the pipeline; returns what it printed, as numbers (the test reads them)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tiny", "--quick", action="store_true", help="the smallest run (2 + 1 logs, 3 steps)")
    parser.add_argument("--steps", type=int, help="Adam steps (default 15, tiny 3)")
    parser.add_argument("--lr", type=float, default=LEARNING_RATE, help=f"Adam's learning rate ({LEARNING_RATE})")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "out",
                        help="folder for the curve and the parameter file (default examples/out, git-ignored)")
    parser.add_argument("--data", nargs="?", const=str(jaxpush.io.mitpush_dir("abs")),
                        help="MIT pushing .h5 files (hexagon) from this folder instead of simulated logs; "
                             "alone: jaxpush.io.mitpush_dir('abs'), under $JAXPUSH_DATA")
    parser.add_argument("--ticks", type=int, help="with --data: at most this many ticks of each file")
    parser.add_argument("--window", type=int, default=100, help="the live window's size (ticks)")
    args = parser.parse_args(argv)
    size = SIZES["tiny" if args.tiny else "default"]
    steps = size["steps"] if args.steps is None else args.steps
    args.out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()

    # 1. data: training and held-out logs (different seeds or files), padded to one length
    if args.data:
        runs = mitpush_logs(args.data, size["train"] + size["held_out"], args.ticks)
        train_runs, held_out_runs = runs[:size["train"]], runs[size["train"]:]
    else:
        train_runs = simulated_logs(size["train"], size["pushes"], first_seed=0)
        held_out_runs = simulated_logs(size["held_out"], size["pushes"], first_seed=1000)
    shape = train_runs[0].shape
    params = train_runs[0].default_params()  # the estimator's defaults: c of the polygon, uniform pressure
    logs = padded(train_runs + held_out_runs, params)
    print(f"{len(train_runs)} training and {len(held_out_runs)} held-out logs of {shape.name}, "
          f"padded to {logs[0][1].shape[0]} ticks ({time.perf_counter() - start:.1f} s)")

    # 2. the model, split into what is learnt (arrays) and what is not (its structure)
    model = Residual.create(width=size["width"], depth=size["depth"], key=0)
    arrays, static = eqx.partition(model, eqx.is_array)
    loss_and_grad = make_loss_and_grad(shape, static)
    names = [f"{r.name} (seed {r.settings['seed']})" if "seed" in r.settings else r.name
             for r in train_runs + held_out_runs]
    train_logs = solvable(loss_and_grad, arrays, params, logs[:len(train_runs)], names[:len(train_runs)])
    held_out_logs = solvable(loss_and_grad, arrays, params, logs[len(train_runs):], names[len(train_runs):])
    print(f"compiled and checked in {time.perf_counter() - start:.1f} s")

    # 3.-5. train
    best_arrays, best_step, history = train(loss_and_grad, arrays, params, train_logs, held_out_logs, steps, args.lr)
    print(f"held-out loss {history[0]['held_out']:.2f} at the start, {history[-1]['held_out']:.2f} at the end, "
          f"best {history[best_step]['held_out']:.2f} at step {best_step} (mm² + deg² per tick)")
    curve = plot_curve(history, best_step, args.out / "learning_curve.png")

    # 6. save the best parameters, load them back, check the round trip
    learnt = params.replace(motion_model=eqx.combine(best_arrays, static))
    path = learnt.save(args.out / "learnt_params.json", method="examples/learn_motion_model.py",
                       shape=shape.name, notes=f"Residual motion model, best held-out step {best_step}")
    loaded = jaxpush.Params.load(path)
    same_weights = all(np.array_equal(a, b) for a, b in
                       zip(jax.tree.leaves(learnt.motion_model), jax.tree.leaves(loaded.motion_model)))
    loaded_arrays = eqx.partition(loaded.motion_model, eqx.is_array)[0]
    meas, truth, valid = held_out_logs[0]
    (_, (poses_learnt, _)), _ = loss_and_grad(best_arrays, params, meas, truth, valid)
    (_, (poses_loaded, _)), _ = loss_and_grad(loaded_arrays, loaded.replace(motion_model=None), meas, truth, valid)
    same_poses = bool(np.array_equal(poses_learnt, poses_loaded))
    print(f"saved {path}; loaded back: MLP weights identical {same_weights}, smoothed poses identical {same_poses}")

    # ... and run the loaded parameters live, in the fixed-window smoother, unchanged
    # (params as an argument: one compilation; the starting model is the Residual at step 0,
    # identical to the default ellipsoid but of the same structure as the learnt one)
    window = jax.jit(lambda m, p: jaxpush.WindowEstimator(shape, p, size=args.window).run(m).poses)
    before = window_rmse(window, params.replace(motion_model=model), held_out_logs)
    after = window_rmse(window, loaded, held_out_logs)
    print(f"window smoother ({args.window} ticks) on the held-out logs: {before[0]:.2f} mm / {before[1]:.2f} deg "
          f"with the default model, {after[0]:.2f} mm / {after[1]:.2f} deg with the learnt one")
    seconds = time.perf_counter() - start
    print(f"curve {curve}; {seconds:.0f} s in all")
    return dict(history=history, best_step=best_step, curve=curve, params_path=path, same_weights=same_weights,
                same_poses=same_poses, window_before=before, window_after=after, seconds=seconds)


if __name__ == "__main__":
    main()
