"""``jaxpush.calibration.fit``: learn the noise models and c from labelled logs; the
:class:`Calibration` it returns, and its file."""

from __future__ import annotations

import dataclasses
import time
import warnings
from pathlib import Path

import numpy as np

from jaxpush import params_file
from jaxpush._checks import integer_at_least
from jaxpush.calibration import one_step
from jaxpush.calibration.end_to_end import MAX_STEPS, refine, refine_adam
from jaxpush.calibration.likelihood import fit_motion, fit_noise_model, fit_vision, tag_pairs
from jaxpush.calibration.residuals import BUCKET, check_labelled, group_by_shape, residuals_by_cost
from jaxpush.costs.motion_models import Quartic, Residual
from jaxpush.params import Params

METHODS = ("mle", "e2e")
MLE_COSTS = ("vision", "contact", "stationary", "motion")  # "initial" has one residual per log: kept


@dataclasses.dataclass(frozen=True)
class Calibration:
    """Fitted parameters for every shape.

    - ``base``: :class:`jaxpush.Params` with the fitted noise models (its
      ``pressure_constant`` is the starting set's; use :meth:`params`).
    - ``pressure_constants``: {shape name: c (m)} for the shapes in the data.
    - ``pressure_multiplier``: c = multiplier × ``shape.pressure_constant`` (the polygon's
      uniform-pressure value) for any other shape.
    - ``method``, ``logs`` (the runs' names), ``report`` (per cost: count, ℓ before and
      after in nats per residual, BFGS steps, converged).
    """

    base: Params
    pressure_constants: dict
    pressure_multiplier: float
    method: str
    logs: tuple = ()
    report: dict = dataclasses.field(default_factory=dict)

    def params(self, shape) -> Params:
        """The parameters for ``shape`` (a :class:`jaxpush.Shape`), fitted or not."""
        c = self.pressure_constants.get(shape.name, self.pressure_multiplier * float(shape.pressure_constant))
        return self.base.replace(pressure_constant=c)

    def save(self, path) -> Path:
        """Write the calibration as a parameter file (``jaxpush/params_file.py``) that
        :meth:`load`, ``Params.load(path, shape)`` and the command line's ``--params`` read."""
        path = Path(path)
        path.write_text(params_file.dumps(params_file.to_dict(
            self.base, method=self.method, logs=self.logs, pressure_constants=self.pressure_constants,
            pressure_multiplier=self.pressure_multiplier, report=self.report)))
        return path

    @classmethod
    def load(cls, path) -> "Calibration":
        """A calibration from its file; ``ValueError`` if the file has no per-shape section."""
        content = params_file.read(path)
        base = Params.from_dict(content, str(path))
        constants, multiplier = params_file.shape_section(content, str(path))
        if multiplier is None:
            raise ValueError(f"{path}: a parameter file without a calibration's pressure multiplier; "
                             f"read it with Params.load")
        record = content.get("provenance") or {}
        return cls(base, constants, multiplier, record.get("method") or "", tuple(record.get("logs") or ()),
                   record.get("report") or {})


def default_base(runs) -> Params:
    """``Params.default`` with the runs' finger radius (``ValueError`` if they differ)."""
    radii = sorted({float(r.finger_radius) for r in runs})
    if len(radii) != 1:
        raise ValueError(f"fit: the runs have different finger radii {radii} (m); pass base= explicitly")
    return runs[0].default_params()


def start_model(motion):
    """The motion model a fit starts from: None or ``"ellipsoid"`` (None, the fused ellipsoid),
    ``"quartic"`` (:meth:`Quartic.from_ellipsoid`), ``"residual"`` (:meth:`Residual.create`),
    or a model (an :class:`equinox.Module`) itself."""
    if motion is None or isinstance(motion, str):
        if motion not in MOTION_CHOICES:
            raise ValueError(f"fit: motion must be one of {tuple(MOTION_CHOICES)} or a motion model; got {motion!r}")
        return MOTION_CHOICES[motion]()
    return motion


# What fit(method="e2e") and `jaxpush calibrate --method e2e` fit when neither contact= nor
# motion= is given: the combination with the lowest held-out window error in the ablation
# of benchmarks/learn.py (docs/findings.md, section 7). Uncalibrated Params.default keeps the
# paper's models.
E2E_CONTACT = "paper"
E2E_MOTION = "ellipsoid"


def chosen_models(method: str, contact: str | None, motion) -> tuple:
    """``(contact, motion)`` a fit uses: with ``method="e2e"`` and neither given,
    :data:`E2E_CONTACT` and :data:`E2E_MOTION`; otherwise as given (None: the base's
    contact form, the ellipsoid)."""
    if method == "e2e" and contact is None and motion is None:
        return E2E_CONTACT, E2E_MOTION
    return contact, motion


MOTION_CHOICES = {None: lambda: None, "ellipsoid": lambda: None, "quartic": Quartic.from_ellipsoid,
                  "residual": Residual.create}
OBJECTIVES = ("smoother", "one_step")


def fit(runs, method: str = "mle", base: Params | None = None, *, costs=MLE_COSTS, camera: bool = True,
        bucket: int = BUCKET, held_out=(), max_steps: int = MAX_STEPS, callback=None,
        window: int = 200, motion=None, contact: str | None = None,
        motion_objective: str = "smoother") -> Calibration:
    """Learn the noise models and the pressure constant from ``runs`` (labelled
    :class:`jaxpush.Run` s, any mix of shapes and lengths).

    ``method="mle"``: maximum likelihood of each cost's residuals at the true poses
    (:mod:`jaxpush.calibration.likelihood`): the vision model jointly with the camera
    correction (``camera=False``: the base's correction kept), the contact and stationary
    models, and the motion model jointly with c per shape, then the shared multiplier of
    the polygons' c. The stationary model is fitted to the true per-tick motion on the
    links next to a tick where some finger touches (``residuals_by_cost(...,
    while_touching=("stationary",))``): the window needs it to let the object move while
    it is pushed, and logs that mostly rest would otherwise fit it to the resting ticks'
    near-zero motion, holding the pushed object too stiffly (worse rotation than the
    defaults). ``costs``: the costs fitted (a subset of ``MLE_COSTS``); the others
    keep ``base``'s models (without ``"motion"``, c is the polygon's: multiplier 1). The
    ``initial`` model (one residual per log) and every Huber threshold are kept from
    ``base`` (default: :func:`default_base`).

    ``method="e2e"``: the maximum-likelihood fit, then refined end to end
    (:func:`jaxpush.calibration.end_to_end.refine`): each cost's σ per axis, c (one factor
    for every shape) and the camera correction tuned to the batch smoother's error against
    the truth of ``runs``, by BFGS through the smoother's implicit gradients, at most
    ``max_steps`` steps; ``held_out`` runs are scored at every step (the loss curve in
    ``report["e2e"]["history"]``), not fitted; ``callback(entry)`` gets each step's entry.

    ``contact``: the contact form to fit and estimate with (``"paper"``, ``"friction"``;
    None: the base's). ``motion``: the motion model (:func:`start_model`; None: the
    ellipsoid). With ``method="e2e"`` and neither given, they are :data:`E2E_CONTACT` and
    :data:`E2E_MOTION`, the held-out winners of ``benchmarks/learn.py``. A model other than
    the ellipsoid is first trained on the one-step direction objective at the true poses
    (:func:`jaxpush.calibration.one_step.fit_directions`, the held-out runs as its
    validation), with the fitted c of each shape as its ℓ; with ``method="e2e"`` and
    ``motion_objective="smoother"`` (the default) its arrays are then refined end to end
    with the noise models (a :class:`Residual` by Adam,
    :func:`jaxpush.calibration.end_to_end.refine_adam`, with held-out early stopping;
    others by BFGS), with ``"one_step"`` they stay at the one-step fit.
    ``report["motion_model"]`` has the type, the objective and the one-step direction loss
    and rotation error (:mod:`jaxpush.calibration.one_step`) before and after, on the
    training and the held-out runs.

    ``held_out`` runs (any method) are never fitted: the fitted set and ``base`` are scored
    on them with the ``window``-pose window smoother (:func:`held_out_score`), in
    ``report["held_out"]``, and a ``UserWarning`` says when the fitted set is worse than
    ``base`` in translation or rotation. Without held-out runs ``report["held_out"]`` is None.

    ``ValueError`` naming the argument for runs that are not labelled :class:`jaxpush.Run` s
    (one run not in a list, no runs, no or non-finite truth), truth whose positions cannot be
    metres (beyond 10 m, or the touching fingers far from it: given in mm), runs of one shape
    with different finger counts, ``costs`` given as one string, and a ``bucket`` < 1,
    ``max_steps`` < 0 or ``window`` < 1 (or not integers).
    """
    if method not in METHODS:
        raise ValueError(f"fit: method must be one of {METHODS}; got {method!r}")
    if isinstance(costs, str):
        raise ValueError(f"fit: costs must be a sequence of cost names; got the string {costs!r} (pass ({costs!r},))")
    costs = tuple(costs)
    unknown = [c for c in costs if c not in MLE_COSTS]
    if unknown or not costs:
        raise ValueError(f"fit: costs must be a non-empty subset of {MLE_COSTS}; got {costs}")
    integer_at_least(bucket, 1, "fit: bucket", "ticks")
    integer_at_least(max_steps, 0, "fit: max_steps", "BFGS steps")
    integer_at_least(window, 1, "fit: window", "poses")
    held_out = held_out if hasattr(held_out, "measurements") else list(held_out)  # one Run: refused below
    runs = check_labelled(runs, "fit")
    held_out = check_labelled(held_out, "fit: held_out") if len(held_out) else []
    base = default_base(runs) if base is None else base
    if not isinstance(base, Params):
        raise ValueError(f"fit: base must be a jaxpush.Params; got {type(base).__name__}")
    if motion_objective not in OBJECTIVES:
        raise ValueError(f"fit: motion_objective must be one of {OBJECTIVES}; got {motion_objective!r}")
    contact, motion = chosen_models(method, contact, motion)
    model = start_model(motion)
    if contact is not None:
        base = base.replace(contact_form=contact)
    fitted, report = {}, {}
    if "vision" in costs and camera:
        vision = fit_vision(*tag_pairs(runs), base.vision, base.camera_correction)
        fitted["vision"], fitted["camera_correction"] = vision.fit.model, vision.camera_correction
        report["vision"] = {**_report(vision.fit), "camera_correction": vision.camera_correction.tolist()}
    scalar = [c for c in costs if c != "motion" and c not in fitted]
    residuals = residuals_by_cost(runs, base, bucket, while_touching=("stationary",)) if scalar else {}
    for cost in scalar:
        one = fit_noise_model(residuals[cost], base.noise_model(cost))
        fitted[cost] = one.model
        report[cost] = _report(one)
    if "motion" in costs:
        motion = fit_motion(group_by_shape(runs, base.contact_threshold, bucket), base)
        fitted["motion"] = motion.fit.model
        report["motion"] = {**_report(motion.fit), "nll_shared_multiplier": motion.nll_shared,
                            "multiplier_converged": motion.multiplier_converged,
                            "pressure_constant_at_bound": list(motion.at_bound)}
        constants, multiplier = motion.pressure_constants, motion.multiplier
    else:
        constants, multiplier = {r.shape.name: float(r.shape.pressure_constant) for r in runs}, 1.0
    names = tuple(r.name or f"run {i}" for i, r in enumerate(runs))
    calibration = Calibration(base.replace(**fitted), constants, multiplier, "mle", names, report)
    if model is not None:
        calibration = with_motion_model(calibration, model, runs, held_out)
    if method == "e2e":
        frozen = model is not None and motion_objective == "one_step"
        calibration = refined(calibration, runs, held_out=held_out, max_steps=max_steps, callback=callback,
                              freeze_model=frozen)
        if model is not None:
            calibration = _score_model(calibration, runs, held_out, motion_objective)
    return with_held_out(calibration, held_out, base, window=window)


def with_motion_model(calibration: Calibration, model, runs, held_out=()) -> Calibration:
    """``calibration`` with ``model`` trained on the one-step direction objective over
    ``runs`` (``held_out`` runs as validation), each shape's fitted c as ℓ; its report
    gains ``"motion_model"`` (see :func:`fit`)."""
    train, test = _links(calibration, runs, held_out)
    result = one_step.fit_directions(model, train, validation=test)
    entry = {"type": type(model).__name__, "one_step_steps": result.steps,
             "start": _model_scores(model, train, test)}
    calibration = dataclasses.replace(calibration, base=calibration.base.replace(motion_model=result.model))
    entry["one_step"] = _model_scores(result.model, train, test)
    return dataclasses.replace(calibration, report={**calibration.report, "motion_model": entry})


def _links(calibration: Calibration, runs, held_out) -> tuple[list, list]:
    """The one-step links (:func:`jaxpush.calibration.one_step.links_of`) of ``runs`` and
    ``held_out`` with ``calibration``'s c per shape as ℓ."""
    test = one_step.links_of(held_out, calibration.params) if len(held_out) else []
    return one_step.links_of(runs, calibration.params), test


def _model_scores(model, train, test) -> dict:
    """One-step direction loss and rotation error (deg) of ``model`` on the training and held-out links."""
    out = {"train": {"direction_loss": float(one_step.direction_loss(model, train)),
                     "rotation_error_deg": one_step.rotation_error(model, train)}}
    if test:
        out["held_out"] = {"direction_loss": float(one_step.direction_loss(model, test)),
                           "rotation_error_deg": one_step.rotation_error(model, test)}
    return out


def _score_model(calibration: Calibration, runs, held_out, objective: str) -> Calibration:
    """The report's ``"motion_model"`` with the final model's one-step scores and the objective."""
    train, test = _links(calibration, runs, held_out)
    entry = {**calibration.report["motion_model"], "objective": objective,
             "final": _model_scores(calibration.base.motion_model, train, test)}
    return dataclasses.replace(calibration, report={**calibration.report, "motion_model": entry})


def base_params(base: Params):
    """``shape -> Params``: ``base`` with the shape's polygon pressure constant (what an
    uncalibrated run uses), for scoring ``base`` beside a calibration."""
    return lambda shape: base.replace(pressure_constant=float(shape.pressure_constant))


def held_out_score(calibration: Calibration, held_out, base: Params, *, window: int = 200) -> dict | None:
    """The fitted set (``calibration.params``) against ``base`` (:func:`base_params`) on
    labelled ``held_out`` runs, by the ``window``-pose window smoother
    (:func:`jaxpush.calibration.scoring.window_errors`), or None without runs.

    Returns ``{"fitted": {"window": {"translation_mm": ..., "rotation_deg": ...}},
    "base": {same}, "worse": [...], "logs": n}``: the mean over the runs of each run's
    translation RMSE (mm) and rotation RMSE (deg); ``"worse"`` lists ``"translation"``
    and/or ``"rotation"`` where the fitted set's mean is above the base's."""
    if not len(held_out):
        return None
    from jaxpush.calibration.scoring import window_errors

    errors = window_errors(held_out, {"fitted": calibration.params, "base": base_params(base)}, size=window)
    means = {k: np.asarray(errors[k]).mean(axis=0) for k in ("fitted", "base")}
    score = {k: {"window": {"translation_mm": float(m[0]), "rotation_deg": float(m[1])}} for k, m in means.items()}
    worse = [axis for axis, i in (("translation", 0), ("rotation", 1)) if means["fitted"][i] > means["base"][i]]
    return {**score, "worse": worse, "logs": len(held_out)}


def worse_message(score: dict) -> str:
    """``"translation 1.20 mm against 1.00 mm; rotation ..."``: the axes in ``score["worse"]``
    (a :func:`held_out_score` result), fitted against base."""
    fitted, base = score["fitted"]["window"], score["base"]["window"]
    keys = {"translation": ("translation_mm", "mm"), "rotation": ("rotation_deg", "deg")}
    return "; ".join(f"{axis} {fitted[keys[axis][0]]:.2f} {keys[axis][1]} against {base[keys[axis][0]]:.2f} "
                     f"{keys[axis][1]}" for axis in score["worse"])


def with_held_out(calibration: Calibration, held_out, base: Params, *, window: int = 200) -> Calibration:
    """``calibration`` with ``report["held_out"]`` = :func:`held_out_score`, warning
    (``UserWarning``) when the fitted set is worse than ``base`` on the held-out runs."""
    score = held_out_score(calibration, held_out, base, window=window)
    if score is not None and score["worse"]:
        warnings.warn(f"fit: the fitted parameters are worse than the base on {score['logs']} held-out log(s) "
                      f"(window {window}, mean RMSE): {worse_message(score)}", UserWarning, stacklevel=3)
    return dataclasses.replace(calibration, report={**calibration.report, "held_out": score})


def refined(calibration: Calibration, runs, *, held_out=(), max_steps: int = MAX_STEPS, callback=None,
            freeze_model: bool = False) -> Calibration:
    """``calibration`` refined end to end on ``runs`` (:func:`jaxpush.calibration.end_to_end.refine`),
    as a :class:`Calibration` with method ``"e2e"``; its report gains an ``"e2e"`` entry: the
    loss history, the BFGS steps, the axis multipliers of each cost (σ divided by them), c's factor, the camera's
    change, each refined cost's σ and the time taken (the other entries stay the
    maximum-likelihood fit's)."""
    start = time.perf_counter()
    model = calibration.base.motion_model
    learn = model is not None and not freeze_model
    if learn and isinstance(model, Residual):
        result = refine_adam(runs, calibration, held_out=held_out, max_steps=max_steps, callback=callback)
    else:
        result = refine(runs, calibration, held_out=held_out, max_steps=max_steps, callback=callback,
                        learn_model=learn)
    theta = result.theta
    factor = float(theta.pressure_multiplier())
    base = theta.apply(calibration.base, calibration.base.pressure_constant).replace(
        pressure_constant=calibration.base.pressure_constant)
    report = {**calibration.report, "e2e": {
        "history": result.history, "steps": result.steps, "converged": result.converged,
        "optimiser": "adam" if learn and isinstance(model, Residual) else "bfgs",
        "compile_s": result.compile_s, "fit_s": time.perf_counter() - start,
        "axis_multipliers": {c: np.asarray(v).tolist() for c, v in theta.axis_scales().items()},
        "pressure_factor": factor,
        "camera_change": (np.asarray(base.camera_correction) - np.asarray(calibration.base.camera_correction)).tolist(),
        "held_out_logs": len(held_out), "start_pressure_constants": dict(calibration.pressure_constants),
        "sigmas": {c: np.sqrt(np.diag(np.asarray(base.noise_model(c).covariance))).tolist() for c in theta.scales}}}
    return Calibration(base, {k: v * factor for k, v in calibration.pressure_constants.items()},
                       calibration.pressure_multiplier * factor, "e2e", calibration.logs, report)


def _report(one) -> dict:
    return {"count": one.count, "nll_before": one.nll_before, "nll_after": one.nll_after, "steps": one.steps,
            "converged": one.converged, "sigmas": np.sqrt(np.diag(np.asarray(one.model.covariance))).tolist()}
