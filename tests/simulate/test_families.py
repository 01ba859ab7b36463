"""The simulated families (issue 21.1): each varies what it says, against today's simulator."""

from __future__ import annotations

import numpy as np
import pytest

from planner3d.errors import PlannerError
from planner3d.geometry.camera import project
from planner3d.simulate.families import FAMILIES, family_settings
from planner3d.simulate.intensifier import VideoChain, video_chain
from planner3d.simulate.library import GYRO_OFFSET_MM, make_scene
from planner3d.simulate.theatre import draw_session, reposition, stream, targeting


def _local_only(field, ideal: np.ndarray) -> np.ndarray:
    """(M, 2) the field's local displacement at ideal pixels (M, 2), px."""
    return field.local.displacement(ideal)


def test_unknown_family_is_named() -> None:
    with pytest.raises(PlannerError, match="local-long"):
        family_settings("nonesuch")


@pytest.mark.parametrize(
    ("name", "correlation_px", "rms_px"), [("local-short", 50.0, 0.25), ("local-long", 250.0, 0.5)]
)
def test_local_families_have_their_amplitude_and_correlation_length(name, correlation_px, rms_px) -> None:
    """Over many sessions the local field's vector RMS is the family's, and its autocorrelation at
    one correlation length is about exp(-1/2) of that at zero (a squared-exponential field)."""
    rng = np.random.default_rng(0)
    ideal = rng.uniform(140, 1140, (400, 2))
    step = np.array([correlation_px, 0.0])
    power, lagged = [], []
    for seed in range(12):
        session = draw_session(seed, family_settings(name))
        field = session.exposure(session.calibration_poses["0deg"]).field
        d0, d1 = _local_only(field, ideal), _local_only(field, ideal + step)
        power.append(np.mean(np.sum(d0 * d0, axis=1)))
        lagged.append(np.mean(np.sum(d0 * d1, axis=1)))
    assert np.sqrt(np.mean(power)) == pytest.approx(rms_px, rel=0.3)
    assert np.mean(lagged) / np.mean(power) == pytest.approx(np.exp(-0.5), abs=0.2)


def test_local_field_differs_per_view_and_drifts_a_little_by_the_target_images() -> None:
    settings = family_settings("local-mid")
    session = draw_session(3, settings)
    ideal = np.random.default_rng(1).uniform(140, 1140, (300, 2))
    poses = session.calibration_poses
    cal0 = _local_only(session.exposure(poses["0deg"]).field, ideal)
    cal20 = _local_only(session.exposure(poses["20deg"]).field, ideal)
    tgt0 = _local_only(session.exposure(poses["0deg"], (0, 0)).field, ideal)
    rms = lambda d: float(np.sqrt(np.mean(np.sum(d * d, axis=1))))
    assert rms(cal20 - cal0) > 0.1 * rms(cal0)  # the field-following half turns with the C (20 deg here)
    drift = rms(tgt0 - cal0)
    assert 0.3 * settings.local_drift_rms_px < drift < 3 * settings.local_drift_rms_px
    assert np.array_equal(_local_only(session.exposure(poses["0deg"], (0, 0)).field, ideal), tgt0)  # reproducible


def test_off_axis_re_positioning_moves_the_image_more_than_today() -> None:
    """The same rotation errors about an axis 300 mm off the pivot shift the isocentre's image
    further: over 40 draws, the RMS image motion of the isocentre at least 1.5x today's."""
    motions = {}
    for name in ("today", "reposition"):
        session = draw_session(4, family_settings(name))
        pose = session.calibration_poses["20deg"]
        P0 = session.exposure(pose).P
        rng = stream(4, 99)
        iso = np.array([[0.0, 0.0, -100.0]])
        moves = [project(session.exposure(reposition(session, pose, rng)).P, iso) - project(P0, iso) for _ in range(40)]
        motions[name] = float(np.sqrt(np.mean(np.sum(np.concatenate(moves) ** 2, axis=1))))
    assert motions["reposition"] > 1.5 * motions["today"]


def test_twelve_bit_images_scatter_and_text_in_the_field() -> None:
    """A 12-bit chain stores uint16 up to 4095; scatter lowers the contrast of a dark disc; text
    burned into the field changes pixels inside the circle."""
    log_t = np.zeros((200, 240))
    yy, xx = np.ogrid[:200, :240]
    log_t[(xx - 120) ** 2 + (yy - 100) ** 2 < 20**2] = -1.5
    base = VideoChain(field_centre_px=(119.5, 99.5), field_radius_px=95.0, photons_per_px=1e8)
    eight = video_chain(log_t, base, np.random.default_rng(0))
    twelve = video_chain(log_t, VideoChain(**{**base.__dict__, "output_bits": 12}), np.random.default_rng(0))
    assert eight.dtype == np.uint8 and twelve.dtype == np.uint16 and 3000 < twelve.max() <= 4095
    assert np.abs(twelve / 16.0 - eight).max() < 2.0
    scattered = video_chain(log_t, VideoChain(**{**base.__dict__, "scatter_fraction": 0.4}), np.random.default_rng(0))
    contrast = lambda image: float(image[100, 40]) - float(image[100, 120])
    assert 0 < contrast(scattered) < 0.85 * contrast(eight)
    texted = video_chain(
        log_t, VideoChain(**{**base.__dict__, "text_in_field": True}), np.random.default_rng(0), ("X",)
    )
    inside = (xx - 119.5) ** 2 + (yy - 99.5) ** 2 < 90**2
    assert np.any((texted != eight) & inside)


def test_every_family_draws_a_session_and_a_target() -> None:
    for name in FAMILIES:
        session = draw_session(21, family_settings(name))
        scene = make_scene("phantom1", session)
        target = targeting(session, scene, 0, GYRO_OFFSET_MM["phantom1"])
        assert set(target.shots) == {"0deg", "20deg"}
