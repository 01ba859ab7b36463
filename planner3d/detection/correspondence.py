"""Which blob is which sphere: detections matched to the object file (replaces thesis 6.1.2).

The thesis sorted centres by a row rule tied to its own object's layout. Here any object file
works, and the case's nominal C-arm pose is only a hint:

1. Pose search: the object's projection through the nominal camera, perturbed by small
   rotations (and the eight flips / quarter turns a C-arm display can apply), is slid over the
   detections; a vote over all blob-sphere offsets finds the shift, and the hypothesis that
   lines up the most spheres within a coarse gate wins.
2. Re-assignment until stable: Hungarian assignment with a gate, a DLT camera fitted to the
   matched pairs, re-projection, a tighter gate; then the thesis's distortion loop so the last
   assignment is made within a few pixels even at the rim of the field.

Spheres left without a blob are reported missing; blobs left without a sphere are spurious.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import scipy.optimize

from planner3d.errors import DegenerateConfigurationError, PlannerError
from planner3d.geometry.calibration import ViewCalibration, calibrate_view
from planner3d.geometry.camera import dlt_camera, project
from planner3d.geometry.transforms import matrix_from_euler

Array = npt.NDArray[np.float64]

#: Tilts of the nominal pose tried in the search, degrees (covers a 5 degree pose error).
SEARCH_TILTS_DEG = (-6.0, -3.0, 0.0, 3.0, 6.0)
#: When the nominal pose lines up this fraction of the spheres, the display is taken as not flipped.
EASY_FRACTION = 0.8
#: Coarse tilts tried for each display orientation, degrees.
COARSE_TILTS_DEG = (-5.0, 0.0, 5.0)
#: In-plane detector rolls tried, degrees.
SEARCH_ROLLS_DEG = (-4.0, 0.0, 4.0)
VOTE_BIN_PX = 8.0
SEARCH_RANGE_PX = 320.0
COARSE_GATE_PX = 14.0
GATES_PX = (12.0, 6.0, 4.0)
FINAL_GATE_PX = 3.0


@dataclass(frozen=True, eq=False)
class SphereMatch:
    """The assignment of one view's detections to the object's spheres.

    Attributes:
        detection_of_sphere: shape (M,), index into the detections for each sphere, -1 if missing.
        residual_px: RMS distance of the matched detections from the fitted projection, px.
        orientation: the display transform found ("identity", "flip_x", "rot90", ...).
        spurious: indices of detections matched to no sphere.
        calibration: the view's calibration (intensifier model) on the matched spheres, which the
            final assignment was made with; None when not computed.
    """

    detection_of_sphere: npt.NDArray[np.int64]
    residual_px: float
    orientation: str
    spurious: npt.NDArray[np.int64]
    calibration: ViewCalibration | None = None

    @property
    def found(self) -> npt.NDArray[np.bool_]:
        """Per sphere (M,), True if a detection was assigned."""
        return self.detection_of_sphere >= 0


ORIENTATIONS = {
    "identity": np.array([[1, 0], [0, 1]]),
    "flip_x": np.array([[-1, 0], [0, 1]]),
    "flip_y": np.array([[1, 0], [0, -1]]),
    "rot180": np.array([[-1, 0], [0, -1]]),
    "rot90": np.array([[0, -1], [1, 0]]),
    "rot270": np.array([[0, 1], [-1, 0]]),
    "transpose": np.array([[0, 1], [1, 0]]),
    "anti_transpose": np.array([[0, -1], [-1, 0]]),
}


def vote_shift(predicted: Array, detections: Array) -> tuple[Array, int]:
    """The shift that lines up the most predicted points with detections (2,), and its vote."""
    offsets = (detections[np.newaxis] - predicted[:, np.newaxis]).reshape(-1, 2)
    keep = np.all(np.abs(offsets) < SEARCH_RANGE_PX, axis=1)
    offsets = offsets[keep]
    if len(offsets) == 0:
        return np.zeros(2), 0
    bins = int(2 * SEARCH_RANGE_PX / VOTE_BIN_PX)
    cells = np.floor((offsets + SEARCH_RANGE_PX) / VOTE_BIN_PX).astype(int).clip(0, bins - 1)
    votes = np.bincount(cells[:, 0] * (bins + 1) + cells[:, 1], minlength=(bins + 1) ** 2).reshape(bins + 1, bins + 1)
    votes = votes[:-1, :-1] + votes[1:, :-1] + votes[:-1, 1:] + votes[1:, 1:]  # 2x2 cells: no bin-edge losses
    i, j = np.unravel_index(np.argmax(votes), votes.shape)
    in_peak = np.all((cells >= [i, j]) & (cells <= [i + 1, j + 1]), axis=1)
    return np.median(offsets[in_peak], axis=0), int(votes[i, j])


def count_within(predicted: Array, detections: Array, gate: float) -> tuple[int, float]:
    """How many predicted points have a detection within ``gate``, and their mean distance."""
    d = np.min(np.linalg.norm(predicted[:, np.newaxis] - detections[np.newaxis], axis=2), axis=1)
    close = d < gate
    return int(close.sum()), float(d[close].mean()) if close.any() else np.inf


def search_pose(X_world: Array, detections: Array, P_nominal: Array, image_centre: Array) -> tuple[Array, str]:
    """Step 1: predicted sphere positions (M, 2) of the best hypothesis, and its orientation."""
    centroid = X_world.mean(axis=0)

    def predict(tilt_x: float, tilt_y: float, roll: float, flip: np.ndarray) -> Array:
        R = matrix_from_euler("xy", [tilt_x, tilt_y], degrees=True)
        p = project(P_nominal, (X_world - centroid) @ R.T + centroid) - image_centre
        c, s = np.cos(np.radians(roll)), np.sin(np.radians(roll))
        return p @ np.array([[c, -s], [s, c]]).T @ flip.T + image_centre

    def score(predicted: Array) -> tuple[tuple[int, float], Array]:
        shift, _ = vote_shift(predicted, detections)
        n, mean = count_within(predicted + shift, detections, COARSE_GATE_PX)
        return (n, -mean), predicted + shift

    best_name, best_score = "identity", score(predict(0.0, 0.0, 0.0, ORIENTATIONS["identity"]))[0]
    if best_score[0] < EASY_FRACTION * len(X_world):  # the nominal pose does not explain the image
        for name, flip in ORIENTATIONS.items():  # the display transform, on a coarse tilt grid
            for tx in COARSE_TILTS_DEG:
                for ty in COARSE_TILTS_DEG:
                    s, _ = score(predict(tx, ty, 0.0, flip))
                    if s > best_score:
                        best_name, best_score = name, s
    best, best_pred = (-1, 0.0), None
    for tx in SEARCH_TILTS_DEG:
        for ty in SEARCH_TILTS_DEG:
            for roll in SEARCH_ROLLS_DEG:
                s, predicted = score(predict(tx, ty, roll, ORIENTATIONS[best_name]))
                if s > best:
                    best, best_pred = s, predicted
    return best_pred, best_name


def assign(predicted: Array, detections: Array, gate: float) -> npt.NDArray[np.int64]:
    """Hungarian assignment of spheres to detections, pairs farther than ``gate`` cut (M,)."""
    cost = np.linalg.norm(predicted[:, np.newaxis] - detections[np.newaxis], axis=2)
    big = 1e6
    rows, cols = scipy.optimize.linear_sum_assignment(np.where(cost < gate, cost, big))
    result = np.full(len(predicted), -1, dtype=np.int64)
    good = cost[rows, cols] < gate
    result[rows[good]] = cols[good]
    return result


def match_spheres(
    X_world: npt.ArrayLike,
    detections_px: npt.ArrayLike,
    P_nominal: npt.ArrayLike,
    image_centre_px: npt.ArrayLike,
    min_matches: int = 10,
    ids: tuple[str, ...] | None = None,
    radius_px: float = 500.0,
) -> SphereMatch:
    """Assign detections to the object's spheres (steps 1 and 2 above).

    Args:
        X_world: shape (M, 3), the object file's sphere centres, mm.
        detections_px: shape (N, 2), blob centres in the raw image.
        P_nominal: shape (3, 4), the camera of the case's nominal C-arm pose (a hint).
        image_centre_px: shape (2,), the viewing circle's centre (the distortion centre).
        min_matches: fewer matched spheres than this is an error.
        ids: the spheres' names, for messages (default: their row numbers).
        radius_px: the viewing circle's radius (normalises the distortion model, ``calibrate_view``).

    Raises:
        PlannerError: too few blobs, or too few spheres could be matched (the object file does
            not describe the object in the image, or the nominal pose is far off).
    """
    X_world = np.asarray(X_world, dtype=np.float64)
    detections = np.asarray(detections_px, dtype=np.float64)
    centre = np.asarray(image_centre_px, dtype=np.float64)
    if len(detections) < min_matches:
        raise PlannerError(
            f"only {len(detections)} sphere blobs were found; "
            f"at least {min_matches} are needed to match the object file"
        )
    predicted, orientation = search_pose(X_world, detections, np.asarray(P_nominal, dtype=np.float64), centre)
    matched = assign(predicted, detections, COARSE_GATE_PX)
    for gate in GATES_PX:
        matched = refit_and_assign(X_world, detections, matched, gate, min_matches)
    found = matched >= 0
    if found.sum() < min_matches:
        raise too_few_matched(found, ids, len(detections))
    calibration = calibrate_view(X_world[found], detections[matched[found]], centre, radius_px=radius_px)
    calibrated_on = matched
    for _ in range(5):  # with the distortion modelled, the last gate can be tight
        previous = matched
        matched = assign(calibration.project_raw(X_world), detections, FINAL_GATE_PX)
        found = matched >= 0
        if found.sum() < min_matches or np.array_equal(previous, matched):
            break
        calibration = calibrate_view(X_world[found], detections[matched[found]], centre, radius_px=radius_px)
        calibrated_on = matched
    found = matched >= 0
    if found.sum() < min_matches:
        raise too_few_matched(found, ids, len(detections))
    residual = np.linalg.norm(calibration.project_raw(X_world[found]) - detections[matched[found]], axis=1)
    spurious = np.setdiff1d(np.arange(len(detections)), matched[found])
    final = (
        calibration if np.array_equal(calibrated_on, matched) else None
    )  # the same spheres: the caller need not refit
    return SphereMatch(matched, float(np.sqrt(np.mean(residual**2))), orientation, spurious, final)


def too_few_matched(found: npt.NDArray[np.bool_], ids: tuple[str, ...] | None, blobs: int) -> PlannerError:
    """The error for a match with too few spheres, naming the spheres that were not found."""
    names = ids if ids is not None else tuple(str(i) for i in range(len(found)))
    missing = ", ".join(name for name, ok in zip(names, found) if not ok)
    return PlannerError(
        f"only {found.sum()} of {len(found)} spheres could be matched to the {blobs} blobs found "
        f"(not found: {missing}): "
        "the calibration object file does not match the image, or the nominal C-arm pose is far off"
    )


def refit_and_assign(
    X_world: Array, detections: Array, matched: npt.NDArray[np.int64], gate: float, min_matches: int
) -> npt.NDArray[np.int64]:
    """Fit a DLT camera to the matched pairs and re-assign with ``gate``, until stable."""
    for _ in range(10):
        found = matched >= 0
        if found.sum() < min_matches:
            return matched
        try:
            P = dlt_camera(X_world[found], detections[matched[found]])
        except DegenerateConfigurationError:
            return matched
        new = assign(project(P, X_world), detections, gate)
        if np.array_equal(new, matched):
            return new
        matched = new
    return matched
