"""Distortion models: both directions across the whole circular field, and image undistortion."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner3d.errors import PlannerError
from planner3d.geometry.distortion import (
    IntensifierDistortion,
    ThesisRadial,
    undistort_image,
)
from planner3d.geometry.local_distortion import model_from_dict

CENTRE = (639.5, 511.5)
FIELD_RADIUS_PX = 500.0
# about 24 px of pincushion at the field edge, as the thesis measured (Section 6.1.3)
THESIS_MODEL = ThesisRadial(CENTRE, k1_per_px=-3.0e-5, k2_per_px2=-1.1e-7)
INTENSIFIER_MODEL = IntensifierDistortion(
    (646.0, 503.0), FIELD_RADIUS_PX, (0.045, 0.006, 0.002), (0.02, 0.015), (0.6, -0.4)
)

points_in_field = st.tuples(st.floats(0.0, 1.0), st.floats(0.0, 2 * np.pi)).map(
    lambda p: (
        CENTRE[0] + FIELD_RADIUS_PX * np.sqrt(p[0]) * np.cos(p[1]),
        CENTRE[1] + FIELD_RADIUS_PX * np.sqrt(p[0]) * np.sin(p[1]),
    )
)


@pytest.mark.parametrize("model", [THESIS_MODEL, INTENSIFIER_MODEL], ids=["thesis", "intensifier"])
def test_models_distort_by_about_24_px_at_the_edge(model):
    edge = np.array([[CENTRE[0] + FIELD_RADIUS_PX, CENTRE[1]]])
    shift = np.linalg.norm(model.to_raw(edge) - edge)
    assert 15 < shift < 35


@settings(max_examples=200, deadline=None)
@given(points_in_field)
def test_property_distort_of_undistort_is_identity_thesis(point):
    x = np.array([point])
    np.testing.assert_allclose(THESIS_MODEL.to_raw(THESIS_MODEL.to_corrected(x)), x, atol=1e-6)
    np.testing.assert_allclose(THESIS_MODEL.to_corrected(THESIS_MODEL.to_raw(x)), x, atol=1e-6)


@settings(max_examples=200, deadline=None)
@given(points_in_field)
def test_property_distort_of_undistort_is_identity_intensifier(point):
    x = np.array([point])
    np.testing.assert_allclose(INTENSIFIER_MODEL.to_raw(INTENSIFIER_MODEL.to_corrected(x)), x, atol=1e-6)
    np.testing.assert_allclose(INTENSIFIER_MODEL.to_corrected(INTENSIFIER_MODEL.to_raw(x)), x, atol=1e-6)


def test_thesis_model_is_the_thesis_equation():
    """corrected = c + (1 + k1 r + k2 r^2)(raw - c), Section 3.2.4, evaluated by hand."""
    raw = np.array([[900.0, 300.0]])
    d = raw[0] - CENTRE
    r = np.hypot(*d)
    expected = np.array(CENTRE) + (1 + THESIS_MODEL.k1_per_px * r + THESIS_MODEL.k2_per_px2 * r**2) * d
    np.testing.assert_allclose(THESIS_MODEL.to_corrected(raw)[0], expected, rtol=1e-12)


def test_s_curve_term_rotates_about_the_centre():
    model = IntensifierDistortion(CENTRE, FIELD_RADIUS_PX, s_curve_rad=(0.02, 0.0))
    x = np.array([[CENTRE[0] + 250.0, CENTRE[1]]])
    raw = model.to_raw(x)[0] - CENTRE
    assert np.hypot(*raw) == pytest.approx(250.0)
    assert np.arctan2(raw[1], raw[0]) == pytest.approx(0.02 * 0.5)


@pytest.mark.parametrize("model", [THESIS_MODEL, INTENSIFIER_MODEL], ids=["thesis", "intensifier"])
def test_dict_round_trip(model):
    assert model_from_dict(model.to_dict()) == model


def test_unknown_model_is_refused():
    with pytest.raises(PlannerError, match="unknown distortion model"):
        model_from_dict({"model": "fisheye"})


def test_undistort_image_moves_a_dot_to_its_corrected_position():
    """cv2.remap with our maps: a bright dot at a raw position lands at model.to_corrected of it."""
    image = np.zeros((1024, 1280), np.float32)
    raw = np.array([[1000.0, 800.0]])
    ys, xs = np.mgrid[0:1024, 0:1280]
    image[:] = np.exp(-((xs - raw[0, 0]) ** 2 + (ys - raw[0, 1]) ** 2) / (2 * 3.0**2))
    corrected_image = undistort_image(image, INTENSIFIER_MODEL)
    w = corrected_image / corrected_image.sum()
    centroid = np.array([(w * xs).sum(), (w * ys).sum()])
    expected = INTENSIFIER_MODEL.to_corrected(raw)[0]
    assert np.linalg.norm(expected - raw[0]) > 10  # the dot really moves
    np.testing.assert_allclose(centroid, expected, atol=0.1)
