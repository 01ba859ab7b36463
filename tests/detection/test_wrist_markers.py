"""Automatic M1-M4 labelling on every bundled case with target images, against the simulator's
true marker centres; the model-fit measurement of a marker on a washer's edge; relabelling."""

from __future__ import annotations

import numpy as np
import pytest

from planner3d.detection.marker_fit import fit_marker_shape, measure_marker
from planner3d.detection.spheres import attenuation_image
from planner3d.detection.wrist_markers import label_wrist_markers, relabel_marker
from planner3d.errors import PlannerError
from planner3d.io.case import load_case
from planner3d.paths import assets_dir
from planner3d.workflow.calibrate import expected_radius_px
from planner3d.workflow.case_plan import label_markers_of, marker_candidates_of, refine_picks
from planner3d.workflow.targeting import marker_snap

#: the bundled cases with the arm in view (the real pre-calibrated frames have no arm)
BUNDLED = sorted(
    p.name
    for p in (assets_dir() / "cases").iterdir()
    if (p / "case.json").is_file() and not p.name.endswith("-trainee") and load_case(p).has_arm
)
#: the detector misses a marker lying on a washer's ring in one view of these (the reason for recovery)
MISSED_BY_THE_DETECTOR = ("accuracy-7mm", "phantom2-calyx1", "rep1-run1", "rep2-pos2")
#: A labelled marker centre lies this close to its true silhouette centroid, px.
LABELLED_BOUND_PX = 0.5


@pytest.fixture(scope="module")
def candidates_of():
    """``candidates_of(name)`` -> (case, markers, images, view -> marker candidates), found once per case
    (each candidate is measured by the marker model fit: the costly part, shared by the tests)."""
    found: dict = {}

    def get(name):
        if name not in found:
            case = load_case(assets_dir() / "cases" / name)
            markers = case.load_wrist_markers()
            images = {v.name: case.load_image(v.name, "target") for v in case.views}
            found[name] = (
                case,
                markers,
                images,
                {n: marker_candidates_of(case, image, markers) for n, image in images.items()},
            )
        return found[name]

    return get


@pytest.fixture(scope="module")
def labelled(bundled_calibration, candidates_of):
    """``labelled(name)`` -> (case, markers, candidates, the auto-labelling), once per case."""
    made: dict = {}

    def get(name):
        if name not in made:
            case, markers, images, candidates = candidates_of(name)
            made[name] = (
                case,
                markers,
                candidates,
                label_markers_of(case, bundled_calibration(case).views, images, candidates, markers),
            )
        return made[name]

    return get


@pytest.mark.parametrize("name", BUNDLED)
def test_auto_label_agrees_with_the_true_marker_centres(name, labelled):
    """Every label names the right marker: a recovered marker lies within 1 px of its true centre;
    a labelled candidate is the candidate nearest that marker's true centre (and within 1 px of
    it, unless the detector's own centre is farther off)."""
    case, markers, candidates, labelling = labelled(name)
    for view, found in labelling.found.items():
        truth = case.ground_truth.views[view].marker_centres_px
        for i, marker_id in enumerate(markers.ids):
            px = labelling.pixels[view][marker_id]
            if found[marker_id] is None:
                assert np.linalg.norm(px - truth[i]) < 1.0, (view, marker_id, "recovered")
            else:
                nearest = int(np.argmin(np.linalg.norm(candidates[view] - truth[i], axis=1)))
                assert found[marker_id] == nearest, (view, marker_id)
                np.testing.assert_array_equal(px, candidates[view][nearest])
                assert np.linalg.norm(px - truth[i]) < max(
                    1.0, np.linalg.norm(candidates[view][nearest] - truth[i]) + 1e-9
                )
    assert labelling.rms_mm < 1.0
    recovered = [m for v in labelling.found for m in labelling.recovered(v)]
    assert bool(recovered) == (name in MISSED_BY_THE_DETECTOR)


@pytest.mark.parametrize("name", BUNDLED)
def test_labelled_marker_centres_are_within_half_a_pixel_of_the_truth(name, labelled):
    """Every labelled marker centre, detected or recovered, within ``LABELLED_BOUND_PX`` of its
    true silhouette centroid (the simulator's ``marker_blob_centres_px``), markers on washer
    rings and yoke edges included (the detector's own centroid was up to 3.7 px off, rep1-run3)."""
    case, markers, _, labelling = labelled(name)
    for view, pixels in labelling.pixels.items():
        truth = case.ground_truth.views[view].marker_blob_centres_px
        errors = {m: float(np.linalg.norm(pixels[m] - truth[i])) for i, m in enumerate(markers.ids)}
        assert max(errors.values()) < LABELLED_BOUND_PX, (view, errors)


def test_marker_centres_over_the_bundled_library_rms(candidates_of):
    """The planner's marker centres as the recorded clicks take them (``refine_picks``) over every
    bundled case's target images (64 marker images of 16 cases), against the true silhouette
    centroids: RMS under 0.15 px, none over 0.5 px (the sphere detector's centroids alone: RMS
    0.47 px, max 3.7 px; a marker the detector missed stayed at the click, ~0.6 px off)."""
    errors = []
    for name in BUNDLED:
        case, markers, images, candidates = candidates_of(name)
        radius = expected_radius_px(case, float(np.median(markers.diameters_mm)))
        for view in case.views:
            picks = refine_picks(
                images[view.name], case.selections[view.name], markers, candidates[view.name], False, radius
            )
            truth = case.ground_truth.views[view.name].marker_blob_centres_px
            errors += [float(np.linalg.norm(picks.wrist_markers[m] - truth[i])) for i, m in enumerate(markers.ids)]
            assert all(picks.snaps[m].feature == "marker" for m in markers.ids), (name, view.name)
    errors = np.array(errors)
    assert len(errors) == 8 * len(BUNDLED)
    assert np.sqrt(np.mean(errors**2)) < 0.15 and errors.max() < 0.5, (np.sqrt(np.mean(errors**2)), errors.max())


def test_a_marker_click_the_detector_missed_is_measured_where_it_is():
    """rep1-run1's M4 in the 20° target image lies on a washer's ring and the detector misses it:
    the click (0.5 px off the truth) is measured by the model fit to within 0.1 px; without the
    radius range (the old policy) it stays as clicked."""
    case = load_case(assets_dir() / "cases" / "rep1-run1")
    markers = case.load_wrist_markers()
    image = case.load_image("20deg", "target")
    candidates = marker_candidates_of(case, image, markers)
    click = case.selections["20deg"].wrist_markers["M4"]
    truth = case.ground_truth.views["20deg"].marker_blob_centres_px[markers.ids.index("M4")]
    assert np.min(np.linalg.norm(candidates - truth, axis=1)) > 5.0  # missed by the detector
    measured = marker_snap(image, candidates, click, expected_radius_px(case, 3.0))
    assert measured.feature == "marker" and np.linalg.norm(np.array(measured.point_px) - truth) < 0.1
    assert np.linalg.norm(np.asarray(click) - truth) > 0.3
    assert marker_snap(image, candidates, click, None).feature == "none"


@pytest.mark.parametrize("name", ["rep1-run1", "rep2-pos2", "phantom2-calyx1"])
def test_model_fit_measures_markers_on_ring_edges(name):
    """The model fit at every true marker (started 2 px off), with the image's profile from the
    other three, lands within 0.5 px of the true centre, the missed ones on ring edges included."""
    case = load_case(assets_dir() / "cases" / name)
    r_min, r_max = expected_radius_px(case, float(np.median(case.load_wrist_markers().diameters_mm)))
    rng = np.random.default_rng(3)
    for view in case.views:
        attenuation = attenuation_image(case.load_image(view.name, "target"), r_max)
        truth = case.ground_truth.views[view.name].marker_centres_px
        for i in range(len(truth)):
            shape = fit_marker_shape(attenuation, np.delete(truth, i, axis=0), np.sqrt(r_min * r_max))
            start = truth[i] + rng.uniform(-2.0, 2.0, 2)
            fit = measure_marker(attenuation, start, shape, 6.0)
            assert fit is not None and np.linalg.norm(fit.centre_px - truth[i]) < 0.5, (view.name, i)


def test_model_fit_finds_nothing_where_there_is_no_marker():
    case = load_case(assets_dir() / "cases" / "rep1-run1")
    r_min, r_max = expected_radius_px(case, 3.0)
    attenuation = attenuation_image(case.load_image("0deg", "target"), r_max)
    truth = case.ground_truth.views["0deg"].marker_centres_px
    shape = fit_marker_shape(attenuation, truth, np.sqrt(r_min * r_max))
    assert measure_marker(attenuation, np.array([300.0, 300.0]), shape, 6.0) is None  # plain background


def test_relabel_swaps_two_labels_and_back(bundled_calibration, labelled):
    case, markers, candidates, labelling = labelled("rep1-run3")
    views = bundled_calibration(case).views
    view = next(iter(labelling.pixels))
    m1, m2 = labelling.pixels[view]["M1"], labelling.pixels[view]["M2"]
    swapped = relabel_marker(labelling, view, "M1", m2, views, markers, candidate=labelling.found[view]["M2"])
    np.testing.assert_array_equal(swapped.pixels[view]["M1"], m2)
    np.testing.assert_array_equal(swapped.pixels[view]["M2"], m1)
    assert swapped.found[view]["M2"] == labelling.found[view]["M1"]
    assert swapped.rms_mm > 5.0  # M1 and M2 swapped in one view only: nothing fits
    back = relabel_marker(swapped, view, "M2", m2, views, markers, candidate=labelling.found[view]["M2"])
    assert back.rms_mm == pytest.approx(labelling.rms_mm, abs=1e-9)
    with pytest.raises(PlannerError, match="M9"):
        relabel_marker(labelling, view, "M9", m1, views, markers)


def test_too_few_candidates_are_refused_with_what_to_do(bundled_calibration, labelled):
    case, markers, candidates, _ = labelled("rep1-run1")
    views = bundled_calibration(case).views
    few = {n: c[:2] for n, c in candidates.items()}
    with pytest.raises(PlannerError, match=r"only \d marker candidates agree.*click the markers"):
        label_wrist_markers(few, views, markers)
