"""Params.save / Params.load: an exact round trip with units and provenance, and clear errors."""

import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpush
from jaxpush import params_file


def _leaves_equal(a, b):
    return all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def _random_residual():
    model = jaxpush.costs.Residual.create(width=5, depth=2, base=jaxpush.costs.Quartic.from_ellipsoid(1.3), key=2)
    rng = np.random.default_rng(5)
    return eqx.tree_at(lambda m: m.layers, model,
                       jax.tree.map(lambda a: jnp.asarray(rng.normal(size=a.shape) / 3), model.layers))


@pytest.mark.parametrize("make", [
    lambda: jaxpush.Params.default(),
    lambda: jaxpush.Params.paper(jaxpush.shapes.get("ellip2"), motion_form="safe"),
    lambda: jaxpush.Params.default(contact_form="friction", friction_coefficient=0.1 / 3),
    # awkward values: a full random square-root information, inf thresholds, an inf gate and bound
    lambda: jaxpush.Params.default().replace(
        contact=jaxpush.NoiseModel(np.tril(np.random.default_rng(3).normal(size=(3, 3))) + 5 * np.eye(3), 1.345,
                                   name="contact"),
        contact_gate=np.inf, max_force=np.inf, pressure_constant=1 / 3, contact_threshold=0.1 + 0.2,
        camera_correction=[0.1 / 3, -2e-3, np.pi / 7]),
    # a quartic limit surface with awkward forms
    lambda: jaxpush.Params.default().replace(motion_model=jaxpush.costs.Quartic(
        np.asarray(jaxpush.costs.Quartic.from_ellipsoid(0.8).forms)
        * (1 + np.random.default_rng(4).normal(size=(6, 3))))),
    # a residual model with random MLP weights on a quartic base
    lambda: jaxpush.Params.default().replace(motion_model=_random_residual()),
    # the camera offset switched on by a correlated prior
    lambda: jaxpush.Params.default().replace(camera_offset_prior=jaxpush.NoiseModel.from_sigmas(
        [0.02 / 3, 0.02, 0.035], {(0, 2): 0.3}, name="camera_offset_prior")),
])
def test_round_trip_is_exact(tmp_path, make):
    params = make()
    path = params.save(tmp_path / "p.json", method="mle", logs=["a.h5", "b.mcap"], shape="rect1")
    back = jaxpush.Params.load(path)
    assert type(back) is jaxpush.Params and back.motion_form == params.motion_form
    assert back.contact_form == params.contact_form
    assert jax.tree.structure(back) == jax.tree.structure(params) and _leaves_equal(back, params)
    record = params_file.provenance(path)
    assert record["method"] == "mle" and record["logs"] == ["a.h5", "b.mcap"] and record["shape"] == "rect1"
    assert record["date"].startswith("20") and "jaxpush" in record


def test_the_file_states_units_and_sigmas(tmp_path):
    params = jaxpush.Params.default()
    content = json.loads(params.save(tmp_path / "p.json").read_text())
    assert content["constants"]["pressure_constant"] == {"value": float(params.pressure_constant), "unit": "m"}
    assert content["constants"]["contact_threshold"]["unit"] == "N"
    vision = content["noise_models"]["vision"]
    assert vision["residual_units"] == ["m", "m", "rad"]
    np.testing.assert_allclose(vision["sigmas"], jaxpush.params.VISION_SIGMAS, rtol=1e-12)
    assert content["noise_models"]["motion"]["residual_units"][0] == "N m^2"  # the paper form


def _edited(tmp_path, edit):
    content = params_file.to_dict(jaxpush.Params.default())
    edit(content)
    path = tmp_path / "edited.json"
    path.write_text(json.dumps(content))
    return path


@pytest.mark.parametrize("edit, message", [
    (lambda c: c.update(format="other"), "not a jaxpush parameter file"),
    (lambda c: c.update(version=7), "version 7 is not supported"),
    (lambda c: c["noise_models"].pop("motion"), "noise_models.motion must have"),
    (lambda c: c["noise_models"].update(tag={}), r"unknown field\(s\) \['tag'\]"),
    (lambda c: c["noise_models"]["vision"].update(sqrt_info=[[1, 0], [0, 1]]), "vision.sqrt_info must be 3 x 3"),
    (lambda c: c["noise_models"]["vision"].update(sqrt_info=[[0.0] * 3] * 3), "'vision': sqrt_info is singular"),
    (lambda c: c["noise_models"]["contact"].update(huber="soft"), "contact.huber must be a number"),
    (lambda c: c["constants"]["finger_radius"].update(unit="mm"), "finger_radius must be in m; got 'mm'"),
    (lambda c: c["constants"]["finger_radius"].update(value=3.0), "finger_radius must be finite, >= 0 and <= 0.1"),
    (lambda c: c.update(motion_form="quick"), "motion_form must be one of"),
    (lambda c: c.update(contact_form="sticky"), "contact_form must be one of"),
    (lambda c: c["constants"]["friction_coefficient"].update(value=25.0), "friction_coefficient must be finite"),
    (lambda c: c["constants"]["friction_coefficient"].update(unit="deg"), "friction_coefficient must be in 1"),
    (lambda c: c["camera_correction"].update(value=[0.0, 0.0]), "camera_correction must be"),
    (lambda c: c["camera_correction"].update(value=[5.0, 0.0, 0.0]), r"camera_correction must be finite with \|x\|"),
])
def test_a_bad_file_is_refused_naming_the_file_and_the_field(tmp_path, edit, message):
    path = _edited(tmp_path, edit)
    with pytest.raises(ValueError, match=message) as info:
        jaxpush.Params.load(path)
    assert str(path) in str(info.value)


def test_not_json_or_missing(tmp_path):
    (tmp_path / "p.json").write_text("{\"format\": ")
    with pytest.raises(ValueError, match="p.json: not a JSON parameter file"):
        jaxpush.Params.load(tmp_path / "p.json")
    with pytest.raises(FileNotFoundError, match="q.json: no such parameter file"):
        jaxpush.Params.load(tmp_path / "q.json")


def test_hand_edited_sigmas_that_disagree_with_the_information_are_refused(tmp_path):
    path = jaxpush.Params.default().save(tmp_path / "p.json")
    content = json.loads(path.read_text())
    content["noise_models"]["vision"]["sigmas"][0] *= 2  # "a looser tag", edited where a person reads
    path.write_text(json.dumps(content))
    with pytest.raises(ValueError, match=r"p.json: noise_models.vision.sigmas .* disagree with its sqrt_info"):
        jaxpush.Params.load(path)
    del content["noise_models"]["vision"]["sigmas"]  # without them, sqrt_info alone is the model
    path.write_text(json.dumps(content))
    assert jaxpush.Params.load(path).vision == jaxpush.Params.default().vision


def test_a_shape_may_be_named_when_loading(tmp_path):
    path = jaxpush.Params.default().save(tmp_path / "p.json")
    by_name = jaxpush.Params.load(path, "hex")
    assert by_name == jaxpush.Params.load(path, jaxpush.shapes.get("hex"))


def test_motion_model_entry(tmp_path):
    params = jaxpush.Params.default()
    content = json.loads(params.save(tmp_path / "p.json").read_text())
    assert content["motion_model"] == {"type": "Ellipsoid", "parameters": {}}
    del content["motion_model"]  # a file without the entry: the ellipsoid
    back = jaxpush.Params.from_dict(content)
    assert back.motion_model is None and _leaves_equal(back, params)
    quartic = params.replace(motion_model=jaxpush.costs.Quartic.from_ellipsoid(0.8))
    content = json.loads(quartic.save(tmp_path / "q.json").read_text())
    assert content["motion_model"]["type"] == "Quartic" and len(content["motion_model"]["parameters"]["forms"]) == 6
    for entry, match in (({"type": "Spline"}, "motion_model must be"),
                         ({"type": "Quartic", "parameters": {}}, "motion_model Quartic parameters"),
                         ({"type": "Quartic", "parameters": {"forms": [1.0, 2.0]}}, "motion_model Quartic parameters"),
                         ({"type": "Ellipsoid", "parameters": {"c": 0.1}}, "Ellipsoid has no parameters")):
        with pytest.raises(ValueError, match=match):
            jaxpush.Params.from_dict({**content, "motion_model": entry}, "f.json")
def test_a_file_without_the_contact_form_loads_as_the_paper_form(tmp_path):
    """A file may lack contact_form and friction_coefficient: the paper form is read."""
    content = params_file.to_dict(jaxpush.Params.default(contact_form="friction", friction_coefficient=0.7))
    del content["contact_form"], content["constants"]["friction_coefficient"]
    path = tmp_path / "old.json"
    path.write_text(json.dumps(content))
    back = jaxpush.Params.load(path)
    assert back.contact_form == "paper"
    assert float(back.friction_coefficient) == jaxpush.params.FRICTION_COEFFICIENT


def test_the_file_states_the_friction_forms_units(tmp_path):
    params = jaxpush.Params.default(contact_form="friction")
    content = json.loads(params.save(tmp_path / "p.json").read_text())
    assert content["contact_form"] == "friction"
    assert content["constants"]["friction_coefficient"] == {"value": 0.25, "unit": "1"}
    assert content["noise_models"]["contact"]["residual_units"] == ["m", "(always 0)", "m"]


@pytest.mark.parametrize("fields, message", [
    (dict(contact_form="cone"), "contact_form must be one of"),
    (dict(friction_coefficient=-0.1), "friction_coefficient must be finite, >= 0 and <= 2"),
    (dict(friction_coefficient=np.nan), "friction_coefficient must be finite"),
    (dict(friction_coefficient=[0.2, 0.3]), "friction_coefficient must be a scalar"),
])
def test_bad_friction_fields_raise(fields, message):
    with pytest.raises(ValueError, match=message):
        jaxpush.Params.default(**fields)
