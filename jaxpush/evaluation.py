"""Running the estimators over logs and tabulating their errors (what benchmarks and experiments share).

- :func:`estimate` runs one estimator (``"vision"``, ``"ekf"``, ``"window"``, ``"batch"``) on
  a log; :func:`estimate_all` several, by label;
- :func:`pad`, :func:`padded_length` and :func:`stack` bring logs of different lengths to
  one length, so that jitted estimators compile once per length bucket and ``vmap`` runs
  a batch of them (:func:`batched_estimators`, :func:`batch_errors`); :func:`without_touch`
  switches a log's contact off;
- :class:`SimulatedLogs` caches simulated standard-procedure logs cut to a common length,
  and :func:`over_seeds` runs estimators on them over several seeds;
- :func:`summarise`, :func:`format_row` and :func:`format_table` give the mean ± std of
  per-run RMSEs as the paper's tables report them.

The scripts' own scaffolding (their command line, result paths, JSON files) is
``benchmarks/study.py``.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from jaxpush import metrics
from jaxpush.measurements import Measurements
from jaxpush.estimators import estimate as estimate_poses
from jaxpush.solvers.baseline import vision_baseline
from jaxpush.solvers.batch import smooth
from jaxpush.solvers.ekf import ekf
from jaxpush.solvers.window import WindowEstimator

ESTIMATORS = ("vision", "ekf", "window", "batch")  # the order of the tables
LABELS = {"vision": "vision baseline", "ekf": "EKF", "batch": "batch smoother"}
BUCKET = 200  # ticks: logs are padded to a multiple of this


def label(kind: str, size: int = 200) -> str:
    """The tables' name of an estimator: ``"window 200"``, ``"EKF"``, ..."""
    return LABELS.get(kind, f"window {size}")


def estimate(kind: str, meas: Measurements, shape, params, *, size: int = 200, iterations: int = 2) -> np.ndarray:
    """Poses (T, 3), as NumPy, of one estimator on ``meas`` (:func:`jaxpush.estimate`), each
    started at the first valid tag pose: ``"vision"`` (the held tag pose), ``"ekf"``,
    ``"window"`` (``size`` poses, ``iterations`` LM iterations per tick) or ``"batch"`` (the
    batch smoother)."""
    options = {"size": size, "iterations": iterations} if kind == "window" else {}
    return np.asarray(jax.block_until_ready(estimate_poses(meas, shape, params, kind, **options).poses))


def estimate_all(meas: Measurements, shape, params, kinds: dict, ticks: int | None = None) -> dict:
    """``{label: poses}`` for ``kinds`` = ``{label: (kind, keyword arguments of estimate)}``;
    ``ticks`` keeps the first ticks only (the real ones of a padded log)."""
    return {name: estimate(kind, meas, shape, params, **kw)[:ticks] for name, (kind, kw) in kinds.items()}


def padded_length(ticks: int, bucket: int = BUCKET) -> int:
    """``ticks`` rounded up to a multiple of ``bucket``."""
    return bucket * int(np.ceil(ticks / bucket))


def pad(meas: Measurements, length: int) -> Measurements:
    """``meas`` (T ticks) followed by empty ticks (no tag, no force, fingers held where they
    were) up to ``length`` ticks. Trailing empty ticks leave the filters' estimates of the
    real ticks unchanged (they are causal) and add only a zero-residual prior chain to the
    batch smoother's."""
    n = length - len(meas)
    if n < 0:
        raise ValueError(f"pad: the log has {len(meas)} ticks, more than {length}")
    if n == 0:
        return meas
    zeros = lambda a: jnp.concatenate([a, jnp.zeros((n,) + a.shape[1:], a.dtype)])  # noqa: E731
    held = jnp.concatenate([meas.finger_pos, jnp.repeat(meas.finger_pos[-1:], n, axis=0)])
    return Measurements(zeros(meas.vision_pose), zeros(meas.vision_valid), held, zeros(meas.finger_force),
                        None if meas.contact is None else zeros(meas.contact))


def without_touch(meas: Measurements) -> Measurements:
    """The same log with every contact flag False: no contact and no motion cost."""
    return eqx.tree_at(lambda m: m.contact, meas, jnp.zeros(meas.finger_pos.shape[:-1], bool),
                       is_leaf=lambda x: x is None)


class Batch(NamedTuple):
    """Logs padded to one ``length`` and stacked: ``meas`` (leading axes B, length), ``truth``
    (B, length, 3) (the last true pose held over the padding) and ``valid`` (B, length) bool
    (False on padding)."""

    meas: Measurements
    truth: np.ndarray
    valid: np.ndarray
    length: int


def stack(runs, contact_threshold, bucket: int = BUCKET) -> Batch:
    """:class:`Batch` of ``runs`` (:class:`jaxpush.Run`), contact flags filled in from
    ``contact_threshold`` (N), padded to a multiple of ``bucket`` ticks."""
    length = padded_length(max(len(r) for r in runs), bucket)
    metas = [pad(r.measurements.with_contact(contact_threshold), length) for r in runs]
    truth = np.stack([np.concatenate([r.truth, np.repeat(r.truth[-1:], length - len(r), 0)]) for r in runs])
    valid = np.stack([np.arange(length) < len(r) for r in runs])
    return Batch(jax.tree.map(lambda *a: jnp.stack(a), *metas), truth, valid, length)


def load_mitpush_batch(paths, vision_seed_offset: int = 0):
    """MIT pushing dataset files read with tag seeds ``vision_seed_offset`` + their index, and
    stacked: ``(runs, Batch)`` (contact from the first run's default threshold)."""
    from jaxpush.io import read_mitpush

    runs = [read_mitpush(p, vision_seed=vision_seed_offset + i) for i, p in enumerate(paths)]
    return runs, stack(runs, runs[0].default_params().contact_threshold)


def batched_estimators(shape, *, size: int = 200, iterations: int = 2) -> dict:
    """Jitted ``(stacked logs, params) -> poses (B, L, 3)`` of the window smoother (``size``)
    and the batch smoother over a :class:`Batch`'s logs, by label (``"window200"``,
    ``"batch"``); ``params`` is an argument, so one compilation serves every parameter set."""
    def window(m, p):
        return WindowEstimator(shape, p, size=size, iterations=iterations).run(m).poses

    return {f"window{size}": jax.jit(jax.vmap(window, in_axes=(0, None))),
            "batch": jax.jit(jax.vmap(lambda m, p: smooth(m, shape, p).poses, in_axes=(0, None)))}


def batch_errors(runs, stacked: Measurements, estimators: dict, params) -> dict:
    """Per-run RMSE (translation mm, rotation deg) on ``runs``' real ticks of the vision
    baseline and of ``estimators`` (as :func:`batched_estimators` returns) on the stacked,
    padded logs: ``{label: (B, 2) array}``."""
    poses = {"vision": jax.vmap(lambda m: vision_baseline(m).poses)(stacked),
             **{name: f(stacked, params) for name, f in estimators.items()}}
    out = {}
    for name, est in poses.items():
        errs = [metrics.rmse(np.asarray(est[i])[:len(r)], r.truth) for i, r in enumerate(runs)]
        out[name] = np.array([[e.trans_rmse_mm, e.rot_rmse_deg] for e in errs])
    return out


class SimulatedLogs:
    """Simulated standard-procedure logs (:func:`jaxpush.sim.standard_procedure`), cut to
    ``ticks`` so that every estimator compiles once per length, cached by shape, surface,
    seed and settings. ``get(...)`` returns ``(run, measurements, truth (ticks, 3))``;
    ``sim_s`` is the time spent simulating."""

    def __init__(self, ticks: int):
        self.ticks, self.cache, self.sim_s, self.lengths = ticks, {}, 0.0, {}

    def get(self, shape="rect1", surface="plywood", seed=0, **settings):
        from jaxpush.sim import standard_procedure

        key = (shape, surface, seed, tuple(sorted(settings.items())))
        if key not in self.cache:
            start = time.perf_counter()
            run = standard_procedure(shape, surface, seed, **settings)
            self.sim_s += time.perf_counter() - start
            self.lengths[f"{shape}/{surface}"] = len(run)
            if len(run) < self.ticks:
                raise ValueError(f"{shape}/{surface} seed {seed}: the log has {len(run)} ticks, fewer than "
                                 f"{self.ticks}")
            self.cache[key] = (run, run.measurements[: self.ticks], np.asarray(run.truth[: self.ticks]))
        return self.cache[key]


def over_seeds(logs: SimulatedLogs, kinds: dict, seeds, *, params_of=None, transform=None, keep_seeds=(),
               shape="rect1", surface="plywood", **settings):
    """Each estimator's :func:`summarise` row over ``seeds`` of one simulated setting.

    ``kinds``: ``{label: (kind, keyword arguments of estimate)}``; ``params_of(run)`` gives the
    parameters (default ``run.default_params()``); ``transform(run, meas, params)`` edits the
    measurements first; ``settings`` go to the simulator. Returns ``(rows, kept)``: rows by
    label, and ``kept[seed][label]`` the estimates (T, 3) of the seeds in ``keep_seeds``.
    """
    per = {name: [] for name in kinds}
    kept = {}
    for seed in seeds:
        run, meas, truth = logs.get(shape, surface, seed, **settings)
        params = run.default_params() if params_of is None else params_of(run)
        if transform is not None:
            meas = transform(run, meas, params)
        for name, poses in estimate_all(meas, run.shape, params, kinds).items():
            per[name].append(metrics.rmse(poses, truth))
            if seed in keep_seeds:
                kept.setdefault(seed, {})[name] = poses
    return {name: summarise(e) for name, e in per.items()}, kept


def summarise(errors) -> dict:
    """Mean and standard deviation over runs of per-run RMSEs, from a list of
    :class:`jaxpush.metrics.PoseError` (translation mm, rotation deg)."""
    t = np.array([e.trans_rmse_mm for e in errors])
    r = np.array([e.rot_rmse_deg for e in errors])
    return {"trans_mean_mm": float(t.mean()), "trans_std_mm": float(t.std()), "rot_mean_deg": float(r.mean()),
            "rot_std_deg": float(r.std()), "trans_per_run_mm": t.tolist(), "rot_per_run_deg": r.tolist(),
            "runs": len(t)}


def errors(estimates: dict, truth) -> dict:
    """``{name: PoseError}`` of each estimate (T, 3) against ``truth`` (T, 3)."""
    return {name: metrics.rmse(poses, truth) for name, poses in estimates.items()}


def format_row(s: dict) -> str:
    """``"  6.1 ±  1.2    2.31 ± 0.40"``: a :func:`summarise` row (mm, deg)."""
    return f"{s['trans_mean_mm']:6.1f} ± {s['trans_std_mm']:4.1f}   {s['rot_mean_deg']:5.2f} ± {s['rot_std_deg']:4.2f}"


def format_table(title: str, rows: dict, key_name: str = "estimator") -> str:
    """A table of :func:`summarise` rows by name, as printed by the benchmarks."""
    width = max(34, *(len(n) for n in rows))
    lines = [title, f"  {key_name:<{width}} {'trans RMSE (mm)':>15} {'rot RMSE (deg)':>16}   runs"]
    lines += [f"  {name:<{width}} {format_row(s)}   {s['runs']}" for name, s in rows.items()]
    return "\n".join(lines)
