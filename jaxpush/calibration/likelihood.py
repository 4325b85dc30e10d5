"""Maximum-likelihood noise models and pressure constant from residuals at ground truth.

For a cost with residuals r_i (d,) at the labelled poses and square-root information R, the
Gaussian negative log-likelihood per residual is

    ℓ(R) = ½ mean_i ‖R r_i‖² − log |det R| + (d/2) log 2π,

minimised at RᵀR = S⁻¹ with S = mean_i r_i r_iᵀ (the second moment: the costs have zero
mean). R is parametrised by its log-Cholesky form, lower triangular with a positive
diagonal ``exp(log_diag)``, on residuals divided by their RMS per axis (so that the
unknowns are of order one whatever the units), and minimised with optimistix's BFGS.

Axes whose residuals are identically zero (the paper motion form's third row) are not
fitted: their row and column of R keep the base model's values. The Huber thresholds, in σ
units, are kept from the base model (not refitted).

The motion residual depends on the pressure constant c, so the motion model is fitted
jointly with c: one c per shape (:func:`fit_motion`), then, with that model held, one
multiplier of each polygon's uniform-pressure value shared by all shapes
(``c = multiplier × shape.pressure_constant``), for shapes not in the data.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from jaxpush.calibration.residuals import evaluate_batch, present
from jaxpush.costs import factors
from jaxpush.geometry import compose, pose_difference
from jaxpush.noise import NoiseModel, sqrt_information

BFGS_TOLERANCE = 1e-6  # on the steps of the log-parameters (max norm): far below the statistical error; tighter can stall on round-off
# c is searched within a factor C_RANGE of the polygon's uniform-pressure value, through
# log c = log c_polygon + log(C_RANGE)·tanh(u): on short logs with little rotation the paper
# form's likelihood can keep rising as c → 0 (its residual shrinks with c), which is no estimate
C_RANGE = 4.0
GRADIENT_TOLERANCE = 1e-5  # nats per residual per log-unit: with curvatures of 1-30, a step below 1e-5
MAX_STEPS = 200


def _lower(theta: dict, k: int) -> jax.Array:
    """The lower-triangular (k, k) factor with diagonal ``exp(theta["log_diag"])`` (k,) and
    strictly lower entries ``theta["lower"]`` (k(k−1)/2,), row by row."""
    rows, cols = np.tril_indices(k, -1)
    return jnp.diag(jnp.exp(theta["log_diag"])).at[rows, cols].set(theta["lower"])


def _theta0(k: int) -> dict:
    return {"log_diag": jnp.zeros(k), "lower": jnp.zeros(k * (k - 1) // 2)}


def gaussian_nll(sqrt_info, residuals, weight=None) -> jax.Array:
    """ℓ(R) () of ``residuals`` (n, d) under square-root information ``sqrt_info`` (d, d):
    the mean over the residuals (``weight`` (n,) 0/1 selects some) of the Gaussian negative
    log-likelihood, nats per residual."""
    d = residuals.shape[-1]
    w = jnp.ones(residuals.shape[:-1]) if weight is None else jnp.asarray(weight, jnp.float64)
    quad = jnp.sum(w * jnp.sum((residuals @ sqrt_info.T) ** 2, -1)) / jnp.maximum(jnp.sum(w), 1.0)
    return 0.5 * quad - jnp.linalg.slogdet(sqrt_info)[1] + 0.5 * d * jnp.log(2 * jnp.pi)


def moment(z, weight=None) -> jax.Array:
    """The second moment (k, k) of ``z`` (n, k), mean over the rows (``weight`` (n,) 0/1 selects some)."""
    w = jnp.ones(z.shape[:-1]) if weight is None else jnp.asarray(weight, jnp.float64)
    return jnp.einsum("n,ni,nj->ij", w, z, z) / jnp.maximum(jnp.sum(w), 1.0)


def nll_of_moment(theta: dict, second_moment) -> jax.Array:
    """ℓ () of residuals with second moment ``second_moment`` (k, k) under the square-root
    information ``_lower(theta, k)``: ½ tr(L S Lᵀ) − log det L + (k/2) log 2π, which depends on
    the data through S only."""
    k = second_moment.shape[-1]
    L = _lower(theta, k)
    return 0.5 * jnp.sum((L @ second_moment) * L) - jnp.sum(theta["log_diag"]) + 0.5 * k * jnp.log(2 * jnp.pi)


class FreeAxes(NamedTuple):
    """The axes of a residual that are fitted (``free``: not identically zero) and the
    fixed per-axis scale (RMS) they are divided by."""

    free: np.ndarray  # (k,) int
    scale: np.ndarray  # (k,)

    @classmethod
    def of(cls, residuals, cost: str) -> "FreeAxes":
        r = np.asarray(residuals, np.float64)
        if r.ndim != 2 or r.shape[0] == 0:
            raise ValueError(f"calibration: the cost {cost!r} has no residuals in the data (no factor present "
                             f"at the true poses); leave it out of the costs to fit")
        rms = np.sqrt(np.mean(r**2, axis=0))
        free = np.flatnonzero(rms > 0)
        if free.size == 0:
            raise ValueError(f"calibration: the cost {cost!r} has only zero residuals in the data")
        if r.shape[0] <= 2 * free.size:
            raise ValueError(f"calibration: the cost {cost!r} has {r.shape[0]} residuals in the data, too few to "
                             f"fit a {free.size} x {free.size} covariance")
        return cls(free, rms[free])

    def sqrt_info(self, theta: dict, base: jax.Array) -> jax.Array:
        """The full (d, d) square-root information: ``base`` with the free block replaced by
        ``L(theta) diag(1/scale)``."""
        k, idx = self.free.size, jnp.asarray(self.free)
        block = _lower(theta, k) / jnp.asarray(self.scale)[None, :]
        R = base.at[idx, :].set(0.0).at[:, idx].set(0.0)
        return R.at[idx[:, None], idx[None, :]].set(block)

    def marginal_nll(self, sqrt_info, residuals, weight=None) -> float:
        """ℓ of the free axes of ``residuals`` (n, d) under the marginal of the model
        ``sqrt_info`` (d, d) on them: the figure that fitting lowers."""
        cov = np.linalg.inv(np.asarray(sqrt_info).T @ np.asarray(sqrt_info))[np.ix_(self.free, self.free)]
        return float(gaussian_nll(sqrt_information(cov), jnp.asarray(residuals)[..., self.free], weight))

    def normalised_moment(self, residuals, weight=None) -> jax.Array:
        """The second moment (k, k) of the free axes of ``residuals`` (n, d), each divided by its scale."""
        return moment(residuals[..., self.free] / self.scale, weight)

    def nll(self, theta: dict, residuals, weight=None) -> jax.Array:
        """ℓ of the free axes of ``residuals`` (n, d) under ``theta``."""
        return nll_of_moment(theta, self.normalised_moment(residuals, weight)) + np.sum(np.log(self.scale))


class NoiseFit(NamedTuple):
    """One cost's fit: the fitted ``model``, the number of residuals, ℓ under the base and
    the fitted model (nats per residual, over the fitted axes), the BFGS steps and whether
    it converged."""

    model: NoiseModel
    count: int
    nll_before: float
    nll_after: float
    steps: int
    converged: bool


def _minimise(objective, y0, args=None):
    """optimistix BFGS on ``objective(y, args) -> ()`` from ``y0``: ``(y, steps, converged)``.

    Converged: BFGS stopped on its step tolerance, or, where round-off in ℓ (a mean of
    thousands of terms) keeps its line search from taking the last tiny step, the gradient
    at the result is below ``GRADIENT_TOLERANCE`` (nats per residual per unit of the
    log-parameters) in every component."""
    solver = optx.BFGS(rtol=BFGS_TOLERANCE, atol=BFGS_TOLERANCE)
    solution = optx.minimise(objective, solver, y0, args, max_steps=MAX_STEPS, throw=False)
    gradient = jax.grad(objective)(solution.value, args)
    largest = max((float(jnp.max(jnp.abs(g))) for g in jax.tree.leaves(gradient) if g.size), default=0.0)  # one free axis: no correlations
    converged = bool(solution.result == optx.RESULTS.successful) or largest < GRADIENT_TOLERANCE
    return solution.value, int(solution.stats["num_steps"]), converged


def fit_noise_model(residuals, base: NoiseModel) -> NoiseFit:
    """The maximum-likelihood model of ``residuals`` (n, d) (axes identically zero kept from
    ``base``; ``base``'s Huber threshold kept)."""
    r = jnp.asarray(residuals, jnp.float64)
    axes = FreeAxes.of(residuals, base.name)
    # ℓ depends on the data through the second moment only: one compile per dimension k
    theta, steps, converged = _minimise(nll_of_moment, _theta0(axes.free.size), axes.normalised_moment(r))
    model = NoiseModel(axes.sqrt_info(theta, base.sqrt_info), base.huber, name=base.name)
    return NoiseFit(model, int(r.shape[0]), axes.marginal_nll(base.sqrt_info, r), axes.marginal_nll(model.sqrt_info, r),
                    steps, converged)


# --------------------------------------------------------------------------- vision and the camera
def tag_pairs(runs) -> tuple[np.ndarray, np.ndarray]:
    """``(truth (n, 3), tags (n, 3))``: every valid, finite tag pose of ``runs`` as recorded
    (before any camera correction) and the true pose at its tick."""
    truth, tags = [], []
    for run in runs:
        pose, valid = np.asarray(run.measurements.vision_pose), np.asarray(run.measurements.vision_valid)
        valid = valid & np.all(np.isfinite(pose), axis=-1)
        truth.append(np.asarray(run.truth)[valid])
        tags.append(pose[valid])
    return np.concatenate(truth), np.concatenate(tags)


class VisionFit(NamedTuple):
    """The vision model fitted jointly with the ``camera_correction`` (3,) (m, m, rad)."""

    fit: NoiseFit
    camera_correction: np.ndarray


def fit_vision(truth, tags, base: NoiseModel, camera0=(0.0, 0.0, 0.0)) -> VisionFit:
    """Maximum likelihood of the tag residuals ``wrap(truth − correction ∘ tag)`` (``truth``,
    ``tags`` (n, 3)) in the vision model and the camera correction (a planar rigid transform
    of the tag poses, ``Params.camera_correction``), from ``base`` and ``camera0``."""
    truth, tags = jnp.asarray(truth, jnp.float64), jnp.asarray(tags, jnp.float64)

    def residuals(camera):
        return pose_difference(truth, compose(camera, tags))

    start = np.asarray(residuals(jnp.asarray(camera0, jnp.float64)))
    axes = FreeAxes.of(start, base.name)

    def objective(y, data):
        return axes.nll(y["theta"], residuals(y["camera"]))

    y0 = {"theta": _theta0(axes.free.size), "camera": jnp.asarray(camera0, jnp.float64)}
    y, steps, converged = _minimise(objective, y0)
    model = NoiseModel(axes.sqrt_info(y["theta"], base.sqrt_info), base.huber, name=base.name)
    fit = NoiseFit(model, int(truth.shape[0]), axes.marginal_nll(base.sqrt_info, start),
                   axes.marginal_nll(model.sqrt_info, residuals(y["camera"])), steps, converged)
    return VisionFit(fit, np.asarray(y["camera"]))


# --------------------------------------------------------------------------- motion and c
_MOTION = next(k for k in factors.FACTORS if k.name == "motion")


def _with_c(params, c):
    return eqx.tree_at(lambda p: p.pressure_constant, params, jnp.asarray(c, jnp.float64))


def _motion_residuals(truth, meas, shape, params, c):
    """Motion residuals (B, L−1, 3) at ``truth`` (B, L, 3) over ``meas`` (B, L ticks) with
    pressure constant ``c``."""
    return evaluate_batch(truth, meas, shape, _with_c(params, c), ("motion",))["motion"][0][:, :, 0]


def _motion_weights(group, params):
    """(B, L−1) 1.0 where the motion factor is present at the truth (it does not depend on c)."""
    b = group.batch
    active = evaluate_batch(jnp.asarray(b.truth), b.meas, group.shape, params, ("motion",))["motion"][1]
    return jnp.asarray(present(_MOTION, active, b.valid)[:, :, 0], jnp.float64)


class MotionFit(NamedTuple):
    """The motion model fitted with one ``pressure_constants`` (m) per shape name, the shared
    ``multiplier`` of the polygons' uniform-pressure value, and as :class:`NoiseFit` the
    motion model's fit (at the per-shape c; ``nll_before`` at the base model and the
    polygons' c) and ℓ with the shared multiplier; ``at_bound``: the shape names (and
    ``"multiplier"``) whose c ended within 1 % of the search range's end (``C_RANGE``), where
    the logs do not determine it."""

    fit: NoiseFit
    pressure_constants: dict
    multiplier: float
    nll_shared: float
    multiplier_converged: bool
    at_bound: tuple = ()


def bounded_multiplier(u) -> jax.Array:
    """The factor on the polygon's c (in [1/C_RANGE, C_RANGE]) of the unconstrained ``u``."""
    return jnp.exp(np.log(C_RANGE) * jnp.tanh(u))


class MotionLikelihood:
    """ℓ of the motion residuals at the truth of ``groups`` (shape groups,
    :func:`jaxpush.calibration.residuals.group_by_shape`) as a function of the motion
    model's log-Cholesky ``theta`` and one c per group: :meth:`nll`. The factors present
    (which do not depend on c) and the axes' scales are fixed at ``params``."""

    def __init__(self, groups, params):
        self.params, self.shapes = params, [g.shape for g in groups]
        self.polygon_c = [float(shape.pressure_constant) for shape in self.shapes]
        self.data = [(jnp.asarray(g.batch.truth), g.batch.meas, _motion_weights(g, params)) for g in groups]
        self.count = int(sum(float(jnp.sum(w)) for _, _, w in self.data))
        start = [_motion_residuals(x, m, shape, params, c)
                 for (x, m, _), shape, c in zip(self.data, self.shapes, self.polygon_c)]
        self.residuals = np.concatenate([np.asarray(r)[np.asarray(w) > 0] for r, (_, _, w) in zip(start, self.data)])
        self.axes = FreeAxes.of(self.residuals, "motion")

    def nll(self, theta, cs, data=None):
        """ℓ () pooled over the groups, with pressure constants ``cs`` (one per group, m);
        ``data`` is :attr:`data` (an argument, so that the optimiser does not bake it in)."""
        total = 0.0
        for (truth, meas, w), shape, c in zip(self.data if data is None else data, self.shapes, cs):
            r = _motion_residuals(truth, meas, shape, self.params, c)
            total = total + jnp.sum(w) * self.axes.nll(theta, r.reshape(-1, 3), w.reshape(-1))
        return total / self.count


def fit_motion(groups, params) -> MotionFit:
    """Maximum likelihood of the motion residuals over ``groups``
    (:func:`jaxpush.calibration.residuals.group_by_shape`) in the motion model and one c per
    shape, from ``params`` (the base model and the polygons' c as the starting point), then
    the shared multiplier of the polygons' c with that model held."""
    likelihood = MotionLikelihood(groups, params)
    base, axes = params.motion, likelihood.axes

    def per_shape(y, data):
        return likelihood.nll(y["theta"], [bounded_multiplier(u) * c for u, c in zip(y["u"], likelihood.polygon_c)],
                              data)

    y0 = {"theta": _theta0(axes.free.size), "u": [jnp.asarray(0.0) for _ in likelihood.polygon_c]}
    y, steps, converged = _minimise(per_shape, y0, likelihood.data)
    model = NoiseModel(axes.sqrt_info(y["theta"], base.sqrt_info), base.huber, name="motion")
    fit = NoiseFit(model, likelihood.count, axes.marginal_nll(base.sqrt_info, likelihood.residuals),
                   float(per_shape(y, likelihood.data)), steps, converged)

    def shared(u, data):
        return likelihood.nll(y["theta"], [bounded_multiplier(u) * c for c in likelihood.polygon_c], data)

    u, _, s_converged = _minimise(shared, jnp.asarray(0.0), likelihood.data)
    constants = {shape.name: float(bounded_multiplier(v)) * c
                 for shape, v, c in zip(likelihood.shapes, y["u"], likelihood.polygon_c)}
    edge = lambda v: abs(float(jnp.tanh(v))) > 1 - 1e-2  # noqa: E731
    at_bound = tuple(shape.name for shape, v in zip(likelihood.shapes, y["u"]) if edge(v))
    return MotionFit(fit, constants, float(bounded_multiplier(u)), float(shared(u, likelihood.data)), s_converged,
                     at_bound + (("multiplier",) if edge(u) else ()))
