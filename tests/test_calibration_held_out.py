"""Held-out scoring of a calibration against its base: ``report["held_out"]`` equals the
window smoother's scores computed apart, and the warning appears exactly when the fitted
set is worse."""

import warnings

import numpy as np
import pytest

import jaxpush
from jaxpush.calibration import Calibration, fit
from jaxpush.calibration.calibrate import base_params, with_held_out
from jaxpush.calibration.scoring import window_errors
from helpers import sticking_runs

WINDOW = 20


@pytest.fixture(scope="module")
def runs():
    """Four labelled rect1 runs: two to fit, two held out."""
    return sticking_runs()


@pytest.fixture(scope="module")
def sets(runs):
    """``(good, bad)``: the defaults as a calibration, and Params whose stationary prior is
    1000 times too stiff (the window then barely follows the pushes)."""
    default = runs[0].default_params()
    good = Calibration(default, {}, 1.0, "mle")
    stiff = jaxpush.NoiseModel.from_sigmas(1e-3 * np.sqrt(np.diag(np.asarray(default.stationary.covariance))),
                                           name="stationary")
    return good, default.replace(stationary=stiff)


def _means(runs, params_of):
    return np.asarray(window_errors(runs, {"x": params_of}, size=WINDOW)["x"]).mean(axis=0)


def test_fit_scores_the_fitted_set_and_the_base_on_the_held_out_runs(runs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        cal = fit(runs[:2], costs=("vision", "stationary"), held_out=runs[2:], window=WINDOW)
    score = cal.report["held_out"]
    assert score["logs"] == 2 and set(score) == {"fitted", "base", "worse", "logs"}
    fitted, base = _means(runs[2:], cal.params), _means(runs[2:], base_params(runs[0].default_params()))
    assert [score["fitted"]["window"]["translation_mm"], score["fitted"]["window"]["rotation_deg"]] == \
        pytest.approx(fitted.tolist(), rel=1e-9)
    assert [score["base"]["window"]["translation_mm"], score["base"]["window"]["rotation_deg"]] == \
        pytest.approx(base.tolist(), rel=1e-9)
    assert score["worse"] == [axis for axis, i in (("translation", 0), ("rotation", 1)) if fitted[i] > base[i]]


def test_a_fitted_set_worse_than_the_base_is_warned_about(runs, sets):
    good, bad = sets
    worse = Calibration(bad, {}, 1.0, "mle")
    with pytest.warns(UserWarning, match=r"worse than the base on 2 held-out log\(s\).*rotation [0-9.]+ deg against"):
        scored = with_held_out(worse, runs[2:], good.base, window=WINDOW)
    assert "rotation" in scored.report["held_out"]["worse"]


def test_a_fitted_set_better_than_the_base_is_not_warned_about(runs, sets):
    good, bad = sets
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        scored = with_held_out(good, runs[2:], bad, window=WINDOW)
    score = scored.report["held_out"]
    assert score["worse"] == []
    assert score["fitted"]["window"]["rotation_deg"] < score["base"]["window"]["rotation_deg"]


def test_without_held_out_runs_there_is_no_score(runs, sets):
    assert with_held_out(sets[0], [], sets[1]).report["held_out"] is None


def test_calibrate_command_prints_the_held_out_comparison_it_saves(runs, tmp_path, capsys):
    from jaxpush import cli
    from jaxpush.io import mcap

    files = [str(mcap.write(tmp_path / f"push{i}.mcap", run)) for i, run in enumerate(runs)]
    out = tmp_path / "params.json"
    assert cli.main(["calibrate", *files, "--hold-out", "2", "--out", str(out), "--window", str(WINDOW),
                     "--costs", "vision,stationary"]) == 0
    printed = capsys.readouterr().out
    score = Calibration.load(out).report["held_out"]
    assert score["logs"] == 2 and f"held out (2 log(s)), window {WINDOW}, mean RMSE:" in printed
    for name, label in (("fitted", "mle"), ("base", "default")):
        entry = score[name]["window"]
        assert f"{label:<8} translation {entry['translation_mm']:.2f} mm, rotation {entry['rotation_deg']:.2f}°" \
            in printed
    assert ("WORSE than the base" in printed) == bool(score["worse"])
