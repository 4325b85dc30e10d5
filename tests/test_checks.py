"""jaxpush._checks: the values each check accepts (and what it returns) and the exact message
of each rejection."""

import math
import re

import numpy as np
import pytest

from jaxpush._checks import above, at_least, integer_at_least


def raises_exactly(message):
    return pytest.raises(ValueError, match=f"^{re.escape(message)}$")


@pytest.mark.parametrize("value", [1, 7, np.int64(3), np.int32(1), np.uint8(200)])
def test_integer_at_least_returns_a_python_int(value):
    out = integer_at_least(value, 1, "X.n")
    assert out == value and type(out) is int


def test_integer_at_least_takes_the_bound_itself_and_any_bound():
    assert integer_at_least(0, 0, "seed") == 0
    assert integer_at_least(-2, -3, "offset") == -2


@pytest.mark.parametrize("value, shown", [
    (True, "True"), (False, "False"), (np.bool_(True), "np.True_"), (2.0, "2.0"), (480.5, "480.5"),
    (np.float64(2.0), "np.float64(2.0)"), (math.nan, "nan"), (math.inf, "inf"), ("3", "'3'"), (None, "None"),
    (0, "0"), (-1, "-1"), (np.int64(0), "np.int64(0)"),
])
def test_integer_at_least_rejects_with_the_exact_message(value, shown):
    with raises_exactly(f"TickAssembler: num_fingers must be an integer >= 1; got {shown}"):
        integer_at_least(value, 1, "TickAssembler: num_fingers")


def test_integer_at_least_names_the_unit():
    with raises_exactly("Camera.width must be an integer >= 1 (pixels); got 0"):
        integer_at_least(0, 1, "Camera.width", "pixels")
    with raises_exactly("camera_seed must be an integer >= 0; got -1"):
        integer_at_least(-1, 0, "camera_seed")


@pytest.mark.parametrize("value", [0, 0.0, 2.5, np.float64(0.3), np.int64(4), math.inf, True])
def test_at_least_returns_the_value_unchanged(value):
    assert at_least(value, 0, "blur_px") is value


@pytest.mark.parametrize("value, shown", [(-0.1, "-0.1"), (-1, "-1"), (math.nan, "nan"), (-math.inf, "-inf"),
                                          (np.float64(-2.0), "np.float64(-2.0)")])
def test_at_least_rejects_with_the_exact_message(value, shown):
    with raises_exactly(f"RenderSettings.blur_px must be >= 0; got {shown}"):
        at_least(value, 0, "RenderSettings.blur_px")
    with raises_exactly(f"TickSettings.max_tag_delay_s must be >= 0 (s); got {shown}"):
        at_least(value, 0, "TickSettings.max_tag_delay_s", unit="s")


def test_at_least_finite_rejects_inf_with_the_same_message():
    assert at_least(0.0, 0, "h", finite=True) == 0.0
    with raises_exactly("render_tag_scene: tag_height must be >= 0 (m); got inf"):
        at_least(math.inf, 0, "render_tag_scene: tag_height", unit="m", finite=True)
    with raises_exactly("render_tag_scene: tag_height must be >= 0 (m); got nan"):
        at_least(math.nan, 0, "render_tag_scene: tag_height", unit="m", finite=True)


@pytest.mark.parametrize("value", [1e-9, 3, np.float64(0.5), np.int64(2), math.inf])
def test_above_returns_the_value_unchanged(value):
    assert above(value, 0, "radius") is value


@pytest.mark.parametrize("value, shown", [(0, "0"), (0.0, "0.0"), (-1.5, "-1.5"), (math.nan, "nan"),
                                          (False, "False"), (np.float64(0.0), "np.float64(0.0)")])
def test_above_rejects_with_the_exact_message(value, shown):
    with raises_exactly(f"Occluder.disc: radius must be > 0 (m); got {shown}"):
        above(value, 0, "Occluder.disc: radius", unit="m")


def test_above_finite_rejects_inf_with_the_same_message():
    assert above(10.0, 0, "rate", finite=True) == 10.0
    with raises_exactly("log_frames: rate_hz must be > 0; got inf"):
        above(math.inf, 0, "log_frames: rate_hz", finite=True)
    with raises_exactly("log_frames: rate_hz must be > 0; got -inf"):
        above(-math.inf, 0, "log_frames: rate_hz", finite=True)


def test_a_value_that_is_not_a_number_raises_the_comparisons_type_error():
    for check in (above, at_least):
        with pytest.raises(TypeError):
            check("1", 0, "x")
        with pytest.raises(TypeError):
            check(None, 0, "x", finite=True)
