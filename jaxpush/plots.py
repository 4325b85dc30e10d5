"""Figures for logs and estimates (matplotlib is imported only here)."""

from __future__ import annotations

import numpy as np

from jaxpush import metrics


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _contour(shape, pose):
    v = np.asarray(shape.vertices)
    c, s = np.cos(pose[2]), np.sin(pose[2])
    w = v @ np.array([[c, s], [-s, c]]) + pose[:2]
    return np.vstack([w, w[:1]]) * 1e3


def _snapshot(ax, plt, shape, meas, truth, estimates, colours, t, contact_threshold, finger_radius_mm):
    """One panel: contours at tick ``t`` (truth dashed, estimates, latest tag pose), fingers, forces."""
    vision_pose, valid = np.asarray(meas.vision_pose), np.asarray(meas.vision_valid)
    fingers, forces = np.asarray(meas.finger_pos), np.asarray(meas.finger_force)
    ax.plot(*_contour(shape, truth[t]).T, "k--", lw=1.4, label="truth")
    for (name, est), colour in zip(estimates.items(), colours):
        ax.plot(*_contour(shape, np.asarray(est)[t]).T, "-", color=colour, lw=1.1, label=name)
    seen = np.nonzero(valid[: t + 1])[0]
    if len(seen):
        age = t - seen[-1]
        ax.plot(*_contour(shape, vision_pose[seen[-1]]).T, ":", color="tab:green", lw=1.2,
                label=f"last tag pose ({age * 10} ms old)" if age > 5 else "last tag pose")
    for f in range(fingers.shape[1]):
        p = fingers[t, f] * 1e3
        touching = np.linalg.norm(forces[t, f]) >= contact_threshold
        ax.add_patch(plt.Circle(p, finger_radius_mm, color="tab:cyan" if touching else "0.6", zorder=3))
        if touching:
            ax.arrow(p[0], p[1], *(forces[t, f] * 5.0), width=0.5, color="tab:olive", zorder=4)
    centre = truth[t, :2] * 1e3
    half = 1.2e3 * float(np.max(np.linalg.norm(np.asarray(shape.vertices), axis=1))) + 12.0
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_aspect("equal")
    ax.set_title(f"t = {t / 100:.2f} s", fontsize=9)
    ax.tick_params(labelsize=7)


def plot_scene(path, shape, meas, truth, estimates: dict, ticks, contact_threshold=0.4, finger_radius=3.125e-3,
               title=""):
    """The paper's Fig. 1/9 style: snapshot panels at ``ticks`` (object contours of the truth,
    each estimate and the latest tag pose; fingers, cyan when in contact, with the sensed
    force the object exerts on them, 5 mm per N) and an overview of the trajectories (mm).
    Saved to ``path``."""
    plt = _pyplot()
    truth = np.asarray(truth)
    colours = ["tab:red", "tab:blue", "tab:purple", "tab:orange"]
    ticks = list(ticks)
    cols = 3
    rows = int(np.ceil(len(ticks) / cols))
    fig = plt.figure(figsize=(4.0 * cols + 5.5, 3.8 * rows))
    grid = fig.add_gridspec(rows, cols + 2)
    for i, t in enumerate(ticks):
        ax = fig.add_subplot(grid[i // cols, i % cols])
        _snapshot(ax, plt, shape, meas, truth, estimates, colours, int(t), contact_threshold, finger_radius * 1e3)
        if i == 0:
            handles, labels = ax.get_legend_handles_labels()
    overview = fig.add_subplot(grid[:, cols:])
    overview.plot(truth[:, 0] * 1e3, truth[:, 1] * 1e3, "k-", lw=1.2, label="truth")
    for (name, est), colour in zip(estimates.items(), colours):
        est = np.asarray(est)
        overview.plot(est[:, 0] * 1e3, est[:, 1] * 1e3, "-", color=colour, lw=0.8, alpha=0.8, label=name)
    for t in ticks:
        overview.plot(*_contour(shape, truth[int(t)]).T, "k--", lw=0.6, alpha=0.5)
        overview.annotate(f"{int(t) / 100:.1f} s", truth[int(t), :2] * 1e3, fontsize=7, color="0.3")
    overview.set_aspect("equal")
    overview.set_xlabel("x (mm)")
    overview.set_ylabel("y (mm)")
    overview.set_title("centroid trajectories (contours: truth at the snapshots)", fontsize=9)
    overview.legend(fontsize=8, loc="best")
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8, frameon=False)
    fig.suptitle(title or "object contours, fingers (cyan: in contact) and sensed forces (olive, 5 mm/N)")
    fig.tight_layout(rect=(0, 0.04, 1, 0.97))
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_errors(path, t, truth, estimates: dict, vision_valid=None, title=""):
    """Translation (mm) and rotation (deg) error over time for each estimate; shaded where no tag was seen."""
    plt = _pyplot()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    for name, est in estimates.items():
        trans, rot = metrics.errors(est, truth)
        a1.plot(t, trans, lw=0.8, label=name)
        a2.plot(t, rot, lw=0.8, label=name)
    if vision_valid is not None:
        blind = _runs(~np.asarray(_seen_recently(vision_valid)))
        for a in (a1, a2):
            for s, e in blind:
                a.axvspan(t[s], t[min(e, len(t) - 1)], color="0.9", lw=0)
    a1.set_ylabel("translation error (mm)")
    a2.set_ylabel("rotation error (deg)")
    a2.set_xlabel("time (s)")
    a1.legend(fontsize=8, ncol=len(estimates))
    a1.set_title(title or "error over time (grey: no tag seen for > 0.1 s)")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def _seen_recently(valid, ticks=10):
    valid = np.asarray(valid, bool)
    last = np.maximum.accumulate(np.where(valid, np.arange(len(valid)), -10**9))
    return np.arange(len(valid)) - last <= ticks


def _runs(mask):
    """(start, end) index pairs of the runs of True in ``mask``."""
    edges = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    return list(zip(np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]))


def _loss_curve(fig, row, history) -> None:
    """:func:`loss_curve` on one axes spanning the figure's last ``row`` of axes."""
    grid = row[0].get_gridspec()
    for ax in row:
        ax.remove()
    ax = fig.add_subplot(grid[-1, :])
    loss_curve(ax, history, "end-to-end refinement: loss curve")


def loss_curve(ax, history, title: str = "") -> None:
    """An end-to-end refinement's loss (its report's ``"history"``): the training and, where
    recorded, the held-out loss (mm² + deg² per tick) against the BFGS step, log scale."""
    steps = [e["step"] for e in history]
    ax.plot(steps, [e["loss_mm_deg"] for e in history], "o-", ms=3, label="training logs")
    if history and history[0].get("held_out") is not None:
        ax.plot(steps, [e["held_out"] for e in history], "s--", ms=3, label="held-out logs")
    ax.set_yscale("log")
    ax.set_xlabel("BFGS step", fontsize=8)
    ax.set_ylabel("batch smoother error\n(mm² + deg² per tick)", fontsize=8)
    if title:
        ax.set_title(title, fontsize=9)
    ax.tick_params(labelsize=7)
    ax.legend(fontsize=7)


def _saved(fig, path, title: str = ""):
    """Title ``fig`` (if ``title``), lay it out, write it to ``path`` at 110 dpi and close it."""
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    _pyplot().close(fig)
    return path


def plot_loss_curves(path, curves: dict, title: str = ""):
    """One :func:`loss_curve` per entry of ``curves`` (``{label: history}``), side by side."""
    plt = _pyplot()
    n = len(curves)
    cols = min(n, 4)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.4 * cols, 2.8 * rows), squeeze=False)
    for ax, (label, history) in zip(axes.flat, curves.items()):
        loss_curve(ax, history, label)
    for ax in list(axes.flat)[n:]:
        ax.set_axis_off()
    return _saved(fig, path, title)


def plot_residuals(path, statistics: dict, title: str = "", axis_names=("x", "y", "θ"), history=None):
    """The paper's Fig. 7 for every cost: per axis, the QQ plot of the whitened residuals
    against N(0, 1) (on the diagonal when the noise model fits) above their histogram with
    the standard normal density. ``statistics``: ``{cost: ResidualStatistics}``
    (:func:`jaxpush.calibration.residual_statistics`); axes identically zero are left blank.
    ``history``: an end-to-end refinement's loss curve (its report's ``"history"``), drawn
    in a last row: the training and held-out loss against the BFGS step."""
    plt = _pyplot()
    costs = list(statistics)
    rows = 2 * len(costs) + (history is not None)
    fig, axes = plt.subplots(rows, 3, figsize=(10, 3.0 * len(costs) + 0.6 + 2.6 * (history is not None)),
                             squeeze=False)
    grid = np.linspace(-4, 4, 200)
    for row, cost in enumerate(costs):
        s = statistics[cost]
        for k in range(3):
            qq, hist = axes[2 * row, k], axes[2 * row + 1, k]
            values = s.whitened[:, k]
            if not np.any(values):
                qq.set_axis_off()
                hist.set_axis_off()
                continue
            normal, observed = s.qq(k)
            qq.plot(normal, observed, ".", ms=2.5, color="tab:blue")
            qq.plot([-3, 3], [-3, 3], "k-", lw=0.8)
            qq.set_title(f"{cost} {axis_names[k]}: n={s.count}, JB={s.jarque_bera[k]:.3g}", fontsize=8)
            qq.set_xlabel("N(0, 1) quantile", fontsize=7)
            qq.set_ylabel("whitened residual", fontsize=7)
            hist.hist(np.clip(values, -4, 4), bins=60, range=(-4, 4), density=True, color="tab:blue", alpha=0.6)
            hist.plot(grid, np.exp(-0.5 * grid**2) / np.sqrt(2 * np.pi), "k-", lw=0.8)
            hist.set_xlabel("whitened residual (clipped to ±4)", fontsize=7)
            for ax in (qq, hist):
                ax.tick_params(labelsize=7)
    if history is not None:
        _loss_curve(fig, axes[-1], history)
    return _saved(fig, path, title)
