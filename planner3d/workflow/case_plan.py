"""The plan of a recorded case: its recorded picks through the targeting pipeline
(``workflow.targeting``), as ``planner3d plan`` prints it (thesis Chapter 5, Section 6.2; the steps
in ``workflow.plan``'s docstring)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from planner3d.arm.description import N_JOINTS, ArmDescription, load_arm
from planner3d.arm.kinematics import forward_kinematics
from planner3d.detection.viewing_circle import find_viewing_circle
from planner3d.detection.wrist_markers import MarkerLabelling, label_wrist_markers, marker_candidates
from planner3d.errors import PlannerError
from planner3d.geometry.calibration import ViewCalibration
from planner3d.geometry.markers import MarkerSet
from planner3d.io.case import CASE_FILE, RecordedCase, ViewSelection
from planner3d.targeting.plausibility import imaging_readout_problems
from planner3d.workflow.calibrate import CaseCalibration, expected_radius_px
from planner3d.workflow.detection_cache import cached_marker_candidates
from planner3d.workflow.plan import DEFAULT_REGISTRATION, Picks, Plan, check_registration, readout_range_deg
from planner3d.workflow.precalibrated import with_nominal_carm
from planner3d.workflow.targeting import Click, TargetingInput, refine_view, targeting

Array = npt.NDArray[np.float64]


def marker_radius_px(case: RecordedCase, markers: MarkerSet) -> tuple[float, float]:
    """The wrist markers' imaged radius range in the case's target images (their median diameter), px."""
    return expected_radius_px(case, float(np.median(markers.diameters_mm)))


def marker_candidates_of(
    case: RecordedCase, image: np.ndarray, markers: MarkerSet, source: str = "target image", use_cache: bool = False
) -> Array:
    """Sub-pixel centres (K, 2) of every blob of the wrist markers' size in a target image
    (``use_cache``: kept in and read from the detection cache, ``workflow.detection_cache``)."""
    radius = marker_radius_px(case, markers)
    if use_cache:
        return cached_marker_candidates(image, radius, source)
    return marker_candidates(image, find_viewing_circle(image, source), radius)


def label_markers_of(
    case: RecordedCase,
    views: dict[str, ViewCalibration],
    images: dict[str, np.ndarray],
    candidates: dict[str, Array],
    markers: MarkerSet,
) -> MarkerLabelling:
    """M1-M4 labelled in both target images (``label_wrist_markers``), with the case's images (to
    recover a marker the detector missed) and its arm at the imaging angles (to tell the marker
    file's near-symmetric labellings apart)."""
    theta = case.joint_angles_deg
    T_base_wrist = forward_kinematics(load_arm(case.arm_path()), np.asarray(theta)) if theta is not None else None
    radius = marker_radius_px(case, markers)
    return label_wrist_markers(
        candidates, views, markers, images=images, radius_range_px=radius, T_base_wrist=T_base_wrist
    )


def refine_picks(
    image: np.ndarray,
    selection: ViewSelection,
    markers: MarkerSet,
    candidates: Array,
    snap: bool,
    radius_range_px: tuple[float, float] | None = None,
) -> Picks:
    """A view's recorded picks refined by the pipeline's snap policy (``workflow.targeting.refine_view``).

    Raises:
        PlannerError: a pick missing.
    """
    missing = [m for m in markers.ids if m not in selection.wrist_markers]
    if missing or selection.entry is None or selection.target is None:
        absent = missing + [k for k in ("entry", "target") if getattr(selection, k) is None]
        raise PlannerError(f"picks missing: {', '.join(absent)}")
    refined = refine_view("", image, candidates, selection_clicks("", selection), markers.ids, snap, radius_range_px)
    return Picks(
        {m: np.array(refined[m].point_px) for m in markers.ids},
        np.array(refined["entry"].point_px),
        np.array(refined["target"].point_px),
        {k: refined[k].snap for k in (*markers.ids, "entry", "target") if refined[k].snap is not None},
    )


def selection_clicks(view: str, selection: ViewSelection) -> dict:
    """A recorded selection as the pipeline's clicks: kind -> ``targeting.Click``."""
    points = {k: getattr(selection, k) for k in ("entry", "target") if getattr(selection, k) is not None}
    return {
        k: Click(view, k, (float(px[0]), float(px[1]))) for k, px in {**dict(selection.wrist_markers), **points}.items()
    }


def plan_case(
    case: RecordedCase,
    calibration: CaseCalibration,
    selections: dict[str, ViewSelection] | None = None,
    joint_angles_deg: npt.ArrayLike | None = None,
    snap: bool = True,
    registration: str = DEFAULT_REGISTRATION,
    images: dict[str, np.ndarray] | None = None,
    arm: ArmDescription | None = None,
    use_cache: bool = False,
) -> Plan:
    """The five joint angles for a case (module docstring): the targeting pipeline
    (``workflow.targeting``) on the case's recorded picks.

    Args:
        case: the case (target images, marker file, gyro offset, read-out step, arm).
        calibration: its calibrated views.
        selections: view name -> picks; None = the case's recorded selections.
        joint_angles_deg: (5,) θ1…θ5 at imaging; None = the case's.
        snap: refine entry and target to the image feature under them.
        registration: a weighting of ``targeting.view_refinement.WEIGHTINGS`` (the marker file
            fitted while the second target view's re-positioning is estimated; default
            ``DEFAULT_REGISTRATION``), ``"rigid"`` (the
            rigid fit of the marker file to the triangulated markers) or ``"thesis"`` (5.2.2).
        images: view name -> target image (already loaded), else read from the case.
        arm: the arm description; None = the case's (or the bundled prototype).
        use_cache: keep the marker candidates and the entry/target snaps in the detection cache
            and read them back from it (``workflow.detection_cache``; ``planner3d plan``).

    Raises:
        PlannerError: missing picks, joint angles or gyro offset; an unknown registration.
    """
    return targeting(
        targeting_input(case, calibration, selections, joint_angles_deg, snap, registration, images, arm, use_cache),
        views=False,
        strict=True,
    ).plan


def targeting_input(
    case: RecordedCase,
    calibration: CaseCalibration,
    selections: dict[str, ViewSelection] | None = None,
    joint_angles_deg: npt.ArrayLike | None = None,
    snap: bool = True,
    registration: str = DEFAULT_REGISTRATION,
    images: dict[str, np.ndarray] | None = None,
    arm: ArmDescription | None = None,
    use_cache: bool = False,
) -> TargetingInput:
    """The pipeline's input from a case's recorded picks (``plan_case``'s arguments), refused with
    which field is wrong.

    Raises:
        PlannerError: missing picks, joint angles or gyro offset; an unknown registration.
    """
    check_registration(registration)
    case = with_nominal_carm(case, calibration.views)  # a pre-calibrated case may state no carm
    selections = selections if selections is not None else (case.selections or {})
    names = list(calibration.views)
    where = str(case.folder / CASE_FILE) if case.folder is not None else f"case {case.title!r}"
    absent = [n for n in names if n not in selections]
    if absent:
        raise PlannerError(f"{where}: field 'selections': no picks for view(s) {', '.join(absent)}")
    theta = joint_angles_deg if joint_angles_deg is not None else case.joint_angles_deg
    if theta is None or np.shape(theta) != (N_JOINTS,):
        raise PlannerError(
            f"{where}: field 'joint_angles_deg': the joint angles read at imaging ({N_JOINTS} values) are needed"
        )
    if case.gyro_offset_mm is None:
        raise PlannerError(f"{where}: field 'gyro_offset_mm' is needed to place the gyro-centre before the entry")
    arm = arm or load_arm(case.arm_path())
    if joint_angles_deg is None:  # the case's own read-out: refused naming the case file (issue 20.5)
        refused = imaging_readout_problems(theta, case.joint_step_deg, arm, readout_range_deg(arm))
        if refused:
            raise PlannerError(f"{where}: " + "; ".join(refused))
    markers = case.load_wrist_markers()
    for n in names:
        lacking = [m for m in markers.ids if m not in selections[n].wrist_markers]
        lacking += [k for k in ("entry", "target") if getattr(selections[n], k) is None]
        if lacking:
            raise PlannerError(f"{where}: field 'selections.{n}': picks missing: {', '.join(lacking)}")
    images = images or {n: case.load_image(n, "target") for n in names}
    candidates = {
        n: marker_candidates_of(case, images[n], markers, str(case.image_path(n, "target")), use_cache) for n in names
    }
    clicks = tuple(c for n in names for c in selection_clicks(n, selections[n]).values())
    return TargetingInput(
        case,
        calibration,
        images,
        candidates,
        arm,
        markers,
        clicks,
        tuple(float(v) for v in np.asarray(theta, dtype=np.float64)),
        snap_points=snap,
        registration=registration,
        marker_radius_px=marker_radius_px(case, markers),
        detection_cache=use_cache,
    )
