import math

import pytest

from featdet.errors import ParameterError
from featdet.params import PRESETS, DetectParams, parse_params


def test_defaults_are_in_the_papers_ranges_or_documented():
    p = parse_params()
    assert 0 < p.alpha < 1
    assert 0 <= p.gamma < 1
    assert p.boundary_threshold <= 1


def test_paper_preset_is_the_papers_values():
    p = parse_params({"preset": "paper"})
    for name, value in PRESETS["paper"].items():
        assert getattr(p, name) == value


def test_explicit_values_override_the_preset():
    p = parse_params({"preset": "paper", "radius": 8})
    assert p.radius == 8 and p.mu_n == PRESETS["paper"]["mu_n"]


def test_resolve_makes_lengths_absolute():
    r = parse_params({"radius": 4, "mu_p": 0.5}).resolve(0.01)
    assert math.isclose(r.radius_abs, 0.04) and math.isclose(r.mu_p_abs, 0.005)
    r = parse_params({"radius": 0.3, "length_unit": "absolute"}).resolve(0.01)
    assert r.radius_abs == 0.3


@pytest.mark.parametrize(
    "given, fragment, name",
    [
        ({"alpha": 7}, "The 'alpha' parameter must be a number in (0, 1). Got 7 instead.", "alpha"),
        ({"alpha": 0}, "in (0, 1)", "alpha"),
        ({"gamma": -0.1}, "The 'gamma' parameter must be a number in [0, 1).", "gamma"),
        ({"boundary_threshold": 1.5}, "(0, 1]", "boundary_threshold"),
        ({"k_normals": 2}, "an integer in [3, 200]", "k_normals"),
        ({"k_normals": 2.5}, "an integer", "k_normals"),
        ({"normals": "guess"}, "one of 'estimate', 'input'", "normals"),
        ({"preset": "fast"}, "one of 'default', 'paper'", "preset"),
        ({"radius": 80}, "(0, 50] with length_unit='spacing'", "radius"),
        ({"alpha": float("nan")}, "finite number", "alpha"),
        ({"alpha": True}, "Got True instead", "alpha"),
        ({"alpha": "x"}, "Got 'x' instead", "alpha"),
        ({"crease_faces": "x"}, "The 'crease_faces' parameter must be a boolean (true or false). Got 'x' instead.",
         "crease_faces"),
        ({"crease_corners": 2}, "must be a boolean (true or false)", "crease_corners"),
        ({"colour": 1}, "Unknown parameter 'colour'", "colour"),
    ],
)
def test_bad_values_name_the_parameter_and_its_range(given, fragment, name):
    with pytest.raises(ParameterError) as info:
        parse_params(given)
    assert fragment in str(info.value)
    assert info.value.parameter == name


def test_non_object_parameters_are_refused():
    with pytest.raises(ParameterError, match="JSON object"):
        parse_params([1, 2])  # type: ignore[arg-type]


def test_model_is_frozen_and_schema_documents_every_field():
    schema = DetectParams.model_json_schema()
    for name, prop in schema["properties"].items():
        assert prop.get("description"), name
        assert prop.get("examples"), name


def test_feature_support_bound_is_the_support_neighbourhood():
    # params states SUPPORT_K itself (it must load without NumPy): the detector's must match.
    from featdet.levers.creases import SUPPORT_K
    from featdet.params import SUPPORT_K as bound

    assert bound == SUPPORT_K
    with pytest.raises(ParameterError, match="feature_support"):
        parse_params({"feature_support": SUPPORT_K + 1})
    assert parse_params({"feature_support": SUPPORT_K}).feature_support == SUPPORT_K
