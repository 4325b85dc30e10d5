"""Parameters on disk: :class:`jaxpush.Params` as a JSON file, with units and provenance.

The file (format ``jaxpush.params``, version 1)::

    {"format": "jaxpush.params", "version": 1,
     "noise_models": {"vision": {"sqrt_info": [[...], [...], [...]], "huber": 2.0,
                                 "residual_units": ["m", "m", "rad"],
                                 "sigmas": [...]}, ...},
     "constants": {"pressure_constant": {"value": 0.0383, "unit": "m"}, ...},
     "camera_correction": {"value": [0.0, 0.0, 0.0], "unit": ["m", "m", "rad"]},
     "motion_form": "paper", "contact_form": "paper",
     "motion_model": {"type": "Ellipsoid", "parameters": {}},
     "camera_offset_prior": null,
     "provenance": {"method": ..., "logs": [...], "shape": ..., "date": ..., "jaxpush": ...},
     "shapes": {"pressure_constants": {"rect1": 0.0431, ...}, "pressure_multiplier": 1.13}}

The optional ``shapes`` section (written by a calibration, :mod:`jaxpush.calibration`) makes
the file serve every shape: loaded ``for_shape``, a shape it names gets its fitted c, any
other ``pressure_multiplier`` × its polygon's uniform-pressure c; without a shape, or
without the section, c is ``constants.pressure_constant``.

``contact_form`` and ``constants.friction_coefficient`` are optional on reading: a file
without them loads as the paper's contact form
with the default μ.

``sqrt_info`` and the constants are what is read back; floats are written with Python's
shortest round-tripping repr, so ``Params.load`` gives back exactly the saved values
(``inf`` is the string ``"inf"``). ``sigmas`` (the square roots of the covariance's
diagonal, in the residual's units) are written for people; a file whose sigmas disagree
with its ``sqrt_info`` (a hand edit of one of them) is refused.

``camera_offset_prior`` is null (the estimators take the camera correction as given) or
a noise model entry like those above (m, m, rad): the prior that switches on the
estimation of the camera's offset (:class:`jaxpush.Params`); a file without it loads
with null.

``motion_model`` names the limit surface (:mod:`jaxpush.costs.motion_models`) by its type
and holds its parameters: ``{"type": "Ellipsoid", "parameters": {}}`` is the default (its
c is the pressure constant above, so a ``shapes`` section applies to it), ``{"type":
"Quartic", "parameters": {"forms": [[a_x, a_y, a_ω], ...]}}`` a quartic. A file without it
(written before models existed) loads as the ellipsoid. Only the built-in models are
written; saving parameters with one's own model is refused.
"""

from __future__ import annotations

import datetime
import json
import math
from importlib import metadata
from pathlib import Path

import numpy as np

from jaxpush._json import jsonable, loads
from jaxpush.costs.motion_models import MOTION_MODELS, model_entry, model_from_entry
from jaxpush.noise import NOISE_FIELDS, RESIDUAL_DIM, NoiseModel

FORMAT, VERSION = "jaxpush.params", 1

RESIDUAL_UNITS = {
    "vision": ("m", "m", "rad"),
    "contact": {"paper": ("m", "m", "m"), "friction": ("m", "(always 0)", "m")},
    "motion": {"paper": ("N m^2", "N m^2", "(always 0)"), "safe": ("m", "m", "m")},
    "stationary": ("m", "m", "rad"),
    "initial": ("m", "m", "rad"),
}
CAMERA_UNITS = ("m", "m", "rad")
CONSTANT_UNITS = {"pressure_constant": "m", "finger_radius": "m", "contact_threshold": "N",
                  "contact_gate": "m", "max_force": "N", "friction_coefficient": "1"}
OPTIONAL_CONSTANTS = {"friction_coefficient"}  # may be absent: the default is used


def _number(x: float):
    x = float(x)
    return x if math.isfinite(x) else str(x)


def _read_number(text_or_number, where: str) -> float:
    if isinstance(text_or_number, bool) or not isinstance(text_or_number, (int, float, str)):
        raise ValueError(f"{where} must be a number; got {text_or_number!r}")
    try:
        return float(text_or_number)
    except ValueError:
        raise ValueError(f"{where} must be a number (or 'inf'); got {text_or_number!r}") from None
    except OverflowError:
        raise ValueError(f"{where} must be a number within the float range; got an integer of "
                         f"{len(str(abs(text_or_number)))} digits") from None


def _units(cost: str, params):
    units = RESIDUAL_UNITS[cost]
    if isinstance(units, dict):
        units = units[params.motion_form if cost == "motion" else params.contact_form]
    return list(units)


def to_dict(params, *, method: str | None = None, logs=(), shape: str | None = None,
            notes: str | None = None, pressure_constants: dict | None = None,
            pressure_multiplier: float | None = None, report: dict | None = None) -> dict:
    """The file's content (a JSON-serialisable dict) for concrete ``params`` (a
    :class:`jaxpush.Params`); with
    ``pressure_constants`` ({shape name: c (m)}) and ``pressure_multiplier`` the ``shapes``
    section, and ``report`` (JSON-serialisable) under ``provenance.report``. ``ValueError`` for
    parameters with user factors (:meth:`jaxpush.Params.with_factor`): their functions are
    code, which a parameter file cannot hold."""
    if params.user_factors:
        names = [kind.name for kind in params.user_factors]
        raise ValueError(f"parameters with user factors ({', '.join(map(repr, names))}) cannot be saved: a factor's "
                         f"functions are code, not data. Save params.without_user_factors() and add the factors "
                         f"again with Params.with_factor after loading")
    models = {cost: _noise_entry(params.noise_model(cost), _units(cost, params)) for cost in NOISE_FIELDS}
    try:
        version = metadata.version("jaxpush")
    except metadata.PackageNotFoundError:  # running from a source tree that is not installed
        version = "unknown"
    provenance = {"method": method, "logs": [str(x) for x in logs], "shape": shape,
                  "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                  "jaxpush": version}
    if notes is not None:
        provenance["notes"] = str(notes)
    if report is not None:
        provenance["report"] = report
    content = {"format": FORMAT, "version": VERSION, "noise_models": models,
               "constants": {name: {"value": _number(getattr(params, name)), "unit": unit}
                             for name, unit in CONSTANT_UNITS.items()},
               "camera_correction": {"value": [_number(v) for v in np.asarray(params.camera_correction)],
                                     "unit": list(CAMERA_UNITS)},
               "motion_form": params.motion_form, "contact_form": params.contact_form,
               "motion_model": _model_entry(params.motion_model),
               "camera_offset_prior": None if params.camera_offset_prior is None
               else _noise_entry(params.camera_offset_prior, list(CAMERA_UNITS)),
               "provenance": provenance}
    if pressure_constants is not None or pressure_multiplier is not None:
        content["shapes"] = {"pressure_constants": {str(k): _number(v) for k, v in (pressure_constants or {}).items()},
                             "pressure_multiplier": None if pressure_multiplier is None else _number(pressure_multiplier)}
    return content


def shape_section(content: dict, where: str = "parameters") -> tuple[dict, float | None]:
    """``(pressure_constants {shape name: c (m)}, pressure_multiplier or None)`` of the file's
    ``shapes`` section (empty and None without one)."""
    section = content.get("shapes")
    if section is None:
        return {}, None
    if not isinstance(section, dict) or not isinstance(section.get("pressure_constants", {}), dict):
        raise ValueError(f"{where}: 'shapes' must hold 'pressure_constants' {{shape name: c}}")
    constants = {str(k): _read_number(v, f"{where}: shapes.pressure_constants.{k}")
                 for k, v in section.get("pressure_constants", {}).items()}
    for name, c in constants.items():
        if not 0 < c <= 1:
            raise ValueError(f"{where}: shapes.pressure_constants.{name} must be > 0 and <= 1 (m; a length given in "
                             f"mm?); got {c}")
    multiplier = section.get("pressure_multiplier")
    if multiplier is not None:
        multiplier = _read_number(multiplier, f"{where}: shapes.pressure_multiplier")
        if not 0 < multiplier < np.inf:
            raise ValueError(f"{where}: shapes.pressure_multiplier must be finite and > 0; got {multiplier}")
    return constants, multiplier


def fields(content: dict, where: str = "parameters", shape=None) -> dict:
    """The keyword arguments of :class:`jaxpush.Params` that the file's content holds (for
    ``shape``, a :class:`jaxpush.Shape`, if the file has a ``shapes`` section):
    ``Params.from_dict`` builds the parameters from them. ``ValueError`` naming ``where`` and
    the field."""
    if not isinstance(content, dict) or content.get("format") != FORMAT:
        raise ValueError(f"{where}: not a jaxpush parameter file (no \"format\": \"{FORMAT}\")")
    if content.get("version") != VERSION:
        raise ValueError(f"{where}: parameter file version {content.get('version')!r} is not supported "
                         f"(this jaxpush reads version {VERSION})")
    for key in ("noise_models", "constants", "motion_form"):
        if key not in content:
            raise ValueError(f"{where}: missing {key!r}")
    for key in ("noise_models", "constants"):
        if not isinstance(content[key], dict):
            raise ValueError(f"{where}: {key!r} must be a JSON object {{name: entry}}; got "
                             f"{type(content[key]).__name__} {str(content[key])[:60]}")
    models, constants = content["noise_models"], content["constants"]
    unknown = (set(models) - set(NOISE_FIELDS)) | (set(constants) - set(CONSTANT_UNITS))
    if unknown:
        raise ValueError(f"{where}: unknown field(s) {sorted(unknown)}")
    fields = {}
    for cost in NOISE_FIELDS:
        fields[cost] = _read_noise(models.get(cost), cost, f"{where}: noise_models.{cost}")
    prior = content.get("camera_offset_prior")  # optional: None (absent) keeps the offset off
    if prior is not None:
        fields["camera_offset_prior"] = _read_noise(prior, "camera_offset_prior", f"{where}: camera_offset_prior")
    for name in CONSTANT_UNITS:
        if name in OPTIONAL_CONSTANTS and name not in constants:
            continue
        entry = constants.get(name)
        if not isinstance(entry, dict) or "value" not in entry:
            raise ValueError(f"{where}: constants.{name} must have a 'value'")
        if entry.get("unit", CONSTANT_UNITS[name]) != CONSTANT_UNITS[name]:
            raise ValueError(f"{where}: constants.{name} must be in {CONSTANT_UNITS[name]}; got {entry['unit']!r}")
        fields[name] = _read_number(entry["value"], f"{where}: constants.{name}.value")
    camera = content.get("camera_correction", {"value": [0.0, 0.0, 0.0]})  # absent in files before it existed
    if (not isinstance(camera, dict) or not isinstance(camera.get("value"), list) or len(camera["value"]) != 3
            or camera.get("unit", list(CAMERA_UNITS)) != list(CAMERA_UNITS)):
        raise ValueError(f"{where}: camera_correction must be {{\"value\": [x, y, theta], \"unit\": "
                         f"{list(CAMERA_UNITS)}}}")
    fields["camera_correction"] = [_read_number(v, f"{where}: camera_correction.value") for v in camera["value"]]
    constants, multiplier = shape_section(content, where)
    if shape is not None and shape.name in constants:
        fields["pressure_constant"] = constants[shape.name]
    elif shape is not None and multiplier is not None:
        fields["pressure_constant"] = multiplier * float(shape.pressure_constant)
    return {**fields, "motion_form": content["motion_form"], "contact_form": content.get("contact_form", "paper"),
            "motion_model": _read_model(content, where)}


def _noise_entry(model, units) -> dict:
    """The file's entry of one :class:`NoiseModel` (``units``: its residual's units)."""
    return {"sqrt_info": [[_number(v) for v in row] for row in np.asarray(model.sqrt_info)],
            "huber": _number(model.huber), "residual_units": units,
            "sigmas": [_number(math.sqrt(max(float(v), 0.0))) for v in np.diag(np.asarray(model.covariance))]}


def _read_noise(entry, name: str, where: str) -> NoiseModel:
    """The :class:`NoiseModel` of a file's entry (``ValueError`` naming ``where``)."""
    if not isinstance(entry, dict) or "sqrt_info" not in entry or "huber" not in entry:
        raise ValueError(f"{where} must have 'sqrt_info' and 'huber'")
    rows = entry["sqrt_info"]
    if (not isinstance(rows, list) or len(rows) != RESIDUAL_DIM
            or any(not isinstance(r, list) or len(r) != RESIDUAL_DIM for r in rows)):
        raise ValueError(f"{where}.sqrt_info must be {RESIDUAL_DIM} x {RESIDUAL_DIM}")
    sqrt_info = [[_read_number(v, f"{where}.sqrt_info") for v in r] for r in rows]
    huber = _read_number(entry["huber"], f"{where}.huber")
    try:
        model = NoiseModel(np.asarray(sqrt_info), huber, name=name)
    except ValueError as e:
        raise ValueError(f"{where}: {e}") from None
    _check_sigmas(entry.get("sigmas"), model, where)
    return model


def _model_entry(model) -> dict:
    """The file's ``motion_model`` entry for ``Params.motion_model`` (None: the ellipsoid)."""
    if model is None:
        return {"type": "Ellipsoid", "parameters": {}}
    return model_entry(model)


def _read_model(content: dict, where: str):
    """``Params.motion_model`` from the file's ``motion_model`` entry (absent: the ellipsoid, None)."""
    entry = content.get("motion_model", {"type": "Ellipsoid", "parameters": {}})
    if not isinstance(entry, dict) or entry.get("type") not in MOTION_MODELS:
        raise ValueError(f"{where}: motion_model must be {{\"type\": one of {sorted(MOTION_MODELS)}, "
                         f"\"parameters\": {{...}}}}; got {str(entry)[:80]}")
    parameters = entry.get("parameters", {})
    if entry["type"] == "Ellipsoid":
        if parameters:
            raise ValueError(f"{where}: motion_model Ellipsoid has no parameters (its c is "
                             f"constants.pressure_constant); got {sorted(parameters)}")
        return None
    try:
        return model_from_entry(entry)
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{where}: motion_model {entry['type']} parameters {str(parameters)[:80]}: {e}") from None


def _check_sigmas(sigmas, model: NoiseModel, where: str) -> None:
    """``ValueError`` when a file's ``sigmas`` (written for people) disagree with its square-root
    information (what is read): a hand edit of the sigmas would otherwise be ignored."""
    if sigmas is None:
        return
    implied = np.sqrt(np.maximum(np.diag(np.asarray(model.covariance)), 0.0))
    if (not isinstance(sigmas, list) or len(sigmas) != len(implied)
            or not np.allclose([_read_number(v, f"{where}.sigmas") for v in sigmas], implied, rtol=1e-9, atol=0.0)):
        raise ValueError(f"{where}.sigmas {sigmas!r} disagree with its sqrt_info, which implies "
                         f"{[float(f'{v:.6g}') for v in implied]}: edit sqrt_info (or remove sigmas), "
                         f"or write the file with Params.save")


def dumps(content: dict) -> str:
    """The file's text for ``content`` (from :func:`to_dict`)."""
    return json.dumps(jsonable(content), indent=1) + "\n"


def save(params, path, **provenance) -> Path:
    """Write ``params`` (a :class:`jaxpush.Params`) to ``path`` (JSON); ``provenance``: ``method``, ``logs``, ``shape``,
    ``notes`` (see :func:`to_dict`). Returns the path."""
    path = Path(path)
    path.write_text(dumps(to_dict(params, **provenance)))
    return path


def read(path) -> dict:
    """The parsed file at ``path``; ``ValueError`` naming the file if it is not JSON."""
    path = Path(path)
    try:
        return loads(path.read_text(), str(path))
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no such parameter file") from None
    except IsADirectoryError:
        raise ValueError(f"{path}: is a folder, not a parameter file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: not a JSON parameter file ({e})") from None


def provenance(path) -> dict:
    """The ``provenance`` record of the file at ``path`` (method, logs, shape, date, version)."""
    return dict(read(path).get("provenance") or {})
