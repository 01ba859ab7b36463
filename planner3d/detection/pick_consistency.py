"""Do the picks belong to these target images? (issue 11 item 4)

Picks are made on one pair of target images; replayed on another (views swapped, an image
replaced) they still triangulate to something, and nothing else in the plan says so. Evidence
from the images themselves:

- most snaps fail (no marker blob within 5 px of a marker click, no feature under entry/target);
- the wrist markers found in an image do not sit where that view's marker picks are;
- a view's marker picks fit the other view's image better than their own;
- the target images' own wrist markers (``wrist_markers.label_wrist_markers``, no picks needed;
  all four or any three) fit the calibrated views exchanged better than as recorded: the target images are swapped,
  the same test as the calibration images' (``workflow.calibrate.check_not_swapped``).
"""

from __future__ import annotations

import itertools

import numpy as np
import numpy.typing as npt

from planner3d.detection.snap import SnapResult
from planner3d.detection.wrist_markers import SNAP_RADIUS_PX, label_wrist_markers
from planner3d.errors import PlannerError
from planner3d.geometry.calibration import ViewCalibration
from planner3d.geometry.markers import MarkerSet

Array = npt.NDArray[np.float64]

MISMATCH = "the picks do not match these images (swapped views?)"
#: A labelling of the exchanged images must beat the recorded one by this much, mm.
SWAP_MARGIN_MM = 0.5


def clicks_without_marker(clicks_px: dict[str, npt.ArrayLike], candidates_px: Array) -> int:
    """How many marker clicks have no marker candidate within the snap radius (thesis 6.2)."""
    if len(candidates_px) == 0:
        return len(clicks_px)
    return sum(
        int(np.min(np.linalg.norm(candidates_px - np.asarray(click, dtype=np.float64), axis=1)) > SNAP_RADIUS_PX)
        for click in clicks_px.values()
    )


def pick_image_problems(
    marker_clicks: dict[str, dict[str, npt.ArrayLike]],
    candidates: dict[str, Array],
    snaps: dict[str, dict[str, SnapResult]],
    views: dict[str, ViewCalibration],
    markers: MarkerSet,
    swapped: list[str] | None = None,
) -> list[str]:
    """Reasons the picks do not belong to these target images (module docstring).

    Args:
        marker_clicks: view name -> marker id -> (2,) the marker clicks as recorded, raw px.
        candidates: view name -> (K, 2) the marker blobs found in that view's target image.
        snaps: view name -> pick name -> its snap (``Picks.snaps``).
        views: the calibrated views (two, the same names).
        markers: the wrist-marker file.
        swapped: ``swapped_target_images(candidates, views, markers)`` when the caller kept it (it
            needs no picks: the viewer computes it once for its images), else computed here.
    """
    problems = []
    results = [s for view in snaps.values() for s in view.values()]
    failed = sum(s.feature == "none" for s in results)
    if results and failed > len(results) / 2:
        problems.append(f"{failed} of {len(results)} picks found no image feature under them: {MISMATCH}")
    names = list(views)
    for name, other in zip(names, names[::-1]):
        own = clicks_without_marker(marker_clicks[name], candidates[name])
        theirs = clicks_without_marker(marker_clicks[name], candidates[other])
        count = len(marker_clicks[name])
        if own >= 2:
            problems.append(
                f"view {name}: {own} of {count} wrist-marker picks have no marker "
                f"within {SNAP_RADIUS_PX:g} px in its image: {MISMATCH}"
            )
        if theirs < own:
            problems.append(
                f"view {name}: its marker picks fit the {other} image better "
                f"({count - theirs} of {count} on a marker) than its own ({count - own}): {MISMATCH}"
            )
    return problems + (swapped_target_images(candidates, views, markers) if swapped is None else list(swapped))


def labelling_rms(
    candidates: dict[str, Array], views: dict[str, ViewCalibration], markers: MarkerSet, good_enough_mm: float = -np.inf
) -> float:
    """The best rigid-fit RMS (mm) of the markers found in both images, all of them or any three
    (one is often hidden behind the yoke in one view); inf when none fit. The search stops at the
    first labelling with an RMS of at most ``good_enough_mm`` (its RMS is returned)."""
    best = float("inf")
    for keep in [list(range(len(markers)))] + [
        list(k) for k in itertools.combinations(range(len(markers)), len(markers) - 1)
    ]:
        ids, groups = tuple(markers.ids[k] for k in keep), tuple(markers.groups[k] for k in keep)
        subset = MarkerSet(ids, markers.centres_mm[keep], markers.diameters_mm[keep], groups, markers.source)
        try:
            best = min(best, label_wrist_markers(candidates, views, subset).rms_mm)
        except PlannerError:
            continue
        if best <= good_enough_mm:
            break
    return best


def swapped_target_images(
    candidates: dict[str, Array], views: dict[str, ViewCalibration], markers: MarkerSet
) -> list[str]:
    """A reason when the wrist markers of the two target images fit the views exchanged, not as recorded.

    The exchanged labelling is tried first: when it fails (the usual case) the recorded one is not
    needed, and the recorded one's search stops as soon as it is within the margin of the exchanged.
    """
    a, b = list(views)
    exchanged = labelling_rms({a: candidates[b], b: candidates[a]}, views, markers)
    if not np.isfinite(exchanged):
        return []
    recorded = labelling_rms(candidates, views, markers, good_enough_mm=exchanged + SWAP_MARGIN_MM)
    if exchanged + SWAP_MARGIN_MM < recorded:
        as_recorded = f"{recorded:.2f} mm" if np.isfinite(recorded) else "no fit"
        return [
            f"the target images of views {a} and {b} look swapped: "
            "their wrist markers fit the marker file with the views exchanged "
            f"(RMS {exchanged:.2f} mm), not as recorded ({as_recorded}): {MISMATCH}"
        ]
    return []
