"""Bad input to the calibration fit and the parameter-file loader: each case is refused with
a ``ValueError`` naming the argument, run, field or file. The fit's checks run before any
JAX compile, so these tests compile nothing."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

import jaxpush
from jaxpush import params_file
from jaxpush.calibration import fit
from helpers import sticking_runs


@pytest.fixture(scope="module")
def runs():
    """Two labelled two-finger rect1 runs (180 and 150 ticks)."""
    return sticking_runs()[:2]


def _one_finger(run):
    m = run.measurements
    return dataclasses.replace(run, name="one finger", measurements=jaxpush.Measurements(
        m.vision_pose, m.vision_valid, m.finger_pos[:, :1], m.finger_force[:, :1]))


# --- fit ------------------------------------------------------------------------------------

def test_runs_of_one_shape_with_different_finger_counts_are_refused_naming_them(runs):
    with pytest.raises(ValueError, match=r"fit: the rect1 runs differ in finger count \('one finger' 1, "
                                         r"'sticking 1' 2\)"):
        fit([_one_finger(runs[0]), runs[1]])


def test_truth_in_mm_is_refused_naming_the_run(runs):
    mm = dataclasses.replace(runs[0], truth=np.asarray(runs[0].truth) * [1000.0, 1000.0, 1.0])
    with pytest.raises(ValueError, match=r"fit: runs\[1\] \('sticking 0'\).truth: its positions reach 27.06 m from "
                                         r"the origin, more than 10.0 m; .* positions in mm\?"):
        fit([runs[1], mm])


def test_truth_scaled_within_the_table_is_caught_by_the_touching_fingers(runs):
    cm = dataclasses.replace(runs[0], truth=np.asarray(runs[0].truth) * [100.0, 100.0, 1.0])  # 2.7 m: on a table
    with pytest.raises(ValueError, match=r"runs\[0\] \('sticking 0'\).truth: the fingers touch the object a median "
                                         r".* m from its true position, but the object reaches only"):
        fit([cm])


def test_truth_in_metres_passes_the_unit_check(runs):
    from jaxpush.calibration.residuals import truth_unit_problem

    assert [truth_unit_problem(r) for r in runs] == [None, None]


@pytest.mark.parametrize("call, message", [
    (lambda runs: fit([]), "fit: no runs given"),
    (lambda runs: fit(runs[0]), r"fit: runs must be a list of jaxpush.Run s; got one Run \(pass \[run\]\)"),
    (lambda runs: fit([1]), r"fit: runs\[0\] is not a jaxpush.Run; got int"),
    (lambda runs: fit([dataclasses.replace(runs[0], truth=None)]), "run 'sticking 0' has no ground truth"),
    (lambda runs: fit([dataclasses.replace(runs[0], truth=np.full((len(runs[0]), 3), np.nan))]),
     "run 'sticking 0' has non-finite ground-truth poses"),
    (lambda runs: fit(runs, costs="vision"), r"fit: costs must be a sequence of cost names; got the string 'vision'"),
    (lambda runs: fit(runs, costs=("vision", "friction")), "fit: costs must be a non-empty subset"),
    (lambda runs: fit(runs, method="map"), "fit: method must be one of"),
    (lambda runs: fit(runs, bucket=0), r"fit: bucket must be an integer >= 1 \(ticks\); got 0"),
    (lambda runs: fit(runs, bucket="10"), r"fit: bucket must be an integer >= 1 \(ticks\); got '10'"),
    (lambda runs: fit(runs, max_steps=-1, method="e2e"), r"fit: max_steps must be an integer >= 0"),
    (lambda runs: fit(runs, held_out=[dataclasses.replace(runs[1], truth=None)]),
     r"fit: held_out: run 'sticking 1' has no ground truth"),
    (lambda runs: fit(runs, held_out=[runs[1]], window=0), r"fit: window must be an integer >= 1 \(poses\); got 0"),
    (lambda runs: fit(runs, method="e2e", held_out=runs[1]), r"fit: held_out: runs must be a list"),
    (lambda runs: fit(runs, base="params"), r"fit: base must be a jaxpush.Params; got str"),
], ids=["no_runs", "one_run_not_in_a_list", "not_a_run", "no_truth", "nan_truth", "costs_string", "unknown_cost",
        "unknown_method", "bucket_zero", "bucket_string", "max_steps_negative", "held_out_unlabelled_with_mle",
        "window_zero",
        "held_out_one_run", "base_not_params"])
def test_fit_refuses_bad_arguments_naming_them(runs, call, message):
    with pytest.raises(ValueError, match=message):
        call(runs)


# --- parameter files ----------------------------------------------------------------------

@pytest.fixture(scope="module")
def content():
    return params_file.to_dict(jaxpush.Params.default())


def _file(tmp_path, content, change=None, text=None):
    path = tmp_path / "params.json"
    if text is None:
        data = json.loads(json.dumps(content))
        change(data)
        text = json.dumps(data)
    path.write_text(text)
    return path


@pytest.mark.parametrize("text", ["[" * 100_000 + "]" * 100_000, '{"a": ' * 100_000 + "1" + "}" * 100_000],
                         ids=["arrays", "objects"])
def test_a_parameter_file_nested_deep_is_refused_naming_it(tmp_path, content, text):
    path = _file(tmp_path, content, text=text)
    with pytest.raises(ValueError, match=f"{path}: not a readable JSON file \\(nested too deeply"):
        jaxpush.Params.load(path)


def _sigmas_off(data):
    data["noise_models"]["contact"]["sigmas"][0] = -0.000707


@pytest.mark.parametrize("change, message", [
    (lambda d: d.__setitem__("constants", []), "'constants' must be a JSON object {name: entry}; got list"),
    (lambda d: d.__setitem__("noise_models", [1]), "'noise_models' must be a JSON object {name: entry}; got list"),
    (lambda d: d["constants"]["contact_threshold"].__setitem__("value", 10 ** 400),
     "constants.contact_threshold.value must be a number within the float range; got an integer of 401 digits"),
    (lambda d: d.__setitem__("shapes", {"pressure_constants": {"rect1": "nan"}, "pressure_multiplier": 1.0}),
     "shapes.pressure_constants.rect1 must be > 0 and <= 1 (m; a length given in mm?); got nan"),
    (lambda d: d.__setitem__("shapes", {"pressure_constants": {"rect1": 43.1}, "pressure_multiplier": 1.0}),
     "shapes.pressure_constants.rect1 must be > 0 and <= 1 (m; a length given in mm?); got 43.1"),
    (lambda d: d["noise_models"]["vision"]["sqrt_info"][0].__setitem__(0, "nan"),
     "NoiseModel 'vision': sqrt_info has non-finite entries"),
    (_sigmas_off, "noise_models.contact.sigmas [-0.000707"),
    (lambda d: d["noise_models"]["vision"].__setitem__("huber", -1), "NoiseModel 'vision': huber must be > 0"),
    (lambda d: d["noise_models"]["vision"].__setitem__("huber", True), "noise_models.vision.huber must be a number"),
    (lambda d: d["constants"]["finger_radius"].__setitem__("value", 3.125), "a radius in mm?"),
    (lambda d: d["constants"]["finger_radius"].__setitem__("value", "abc"),
     "constants.finger_radius.value must be a number (or 'inf'); got 'abc'"),
    (lambda d: d.__setitem__("motion_form", ["paper"]), "Params.motion_form must be one of"),
], ids=["constants_list", "noise_models_list", "huge_integer", "pressure_constant_nan", "pressure_constant_mm",
        "sqrt_info_nan", "negative_sigma", "huber_negative", "huber_bool", "finger_radius_mm", "value_string",
        "motion_form_list"])
def test_bad_parameter_files_are_refused_naming_the_file_and_field(tmp_path, content, change, message):
    path = _file(tmp_path, content, change)
    with pytest.raises(ValueError) as error:
        jaxpush.Params.load(path)
    assert str(error.value).startswith(f"{path}: ") and message in str(error.value)


def test_a_folder_is_not_a_parameter_file(tmp_path):
    with pytest.raises(ValueError, match=f"{tmp_path}: is a folder, not a parameter file"):
        jaxpush.Params.load(tmp_path)
