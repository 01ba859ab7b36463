"""Verification before insertion (thesis 7.2.2-7.2.3, issue 5): where does the needle, as set, point?

After the surgeon has set the arm to the plan, a new stereo pair is taken with the arm in view
(the same calibration). The wrist markers in these *verify images* give the actual wrist frame
in the world (registered as in planning: with entry and target re-picked in the verify pair,
the planner's registration, which also estimates the pair's C-arm re-positioning; with the
markers alone, the rigid marker fit), hence the actual needle line: through the gyro-centre
along -x of the wrist frame. Before the needle goes in this reports

- the predicted miss at the target and at the entry: the perpendicular distance from the
  planned (triangulated) points to the actual line, and, when the verify selections carry entry
  and target picks too, from those points triangulated again in the verify images. The second
  is the better estimate: the points share the verify pair's C-arm re-positioning with the line,
  while the planned points carry the target pair's (``planner3d bench accuracy`` prints both
  against the simulated truth);
- what a second targeting round would set (the thesis's second round): the plan re-run with the
  verify images as target images and the verify joint angles as the imaging angles, and the
  change per joint from the angles now set;
- whether that second round is worth it (``second_round_advice``): it is read and set through the
  same LCD, so it cannot get under the read-out's own spread (``arm.readout_spread``), and it adds
  the verify pair's own picking and re-positioning errors (``bench accuracy`` prints the advised
  policy next to a second round every time). It is advised only when
  the predicted miss exceeds ``ADVISE_RATIO`` times the second round's read-out median.

The ``verify`` block of ``case.json`` (an optional top-level field of the recorded-case format;
paths relative to the case folder, never leaving it)::

    "verify": {
      "views": {"0deg":  {"target_image": "verify_0.png"},
                "20deg": {"target_image": "verify_20.png"}},
      "joint_angles_deg": [t1, t2, t3, t4, t5],
      "selections": {
        "0deg":  {"wrist_markers": {"M1": [x, y], "M2": [x, y], "M3": [x, y], "M4": [x, y]},
                  "entry": [x, y], "target": [x, y]},
        "20deg": {"...": "same"}},
      "ground_truth": {"joint_angles_deg": [t1, t2, t3, t4, t5]}
    }

- ``views``: one entry per view of the case (same names, same C-arm poses as the target images),
  each with its verify image (any image format a case allows).
- ``joint_angles_deg``: θ1…θ5 read off the arm (LCD) while the verify images were taken, degrees.
- ``selections``: per view, the four wrist-marker clicks (raw pixels, as in the case's
  ``selections``); ``entry`` and ``target`` are optional (both or neither in every view) and are
  needed for the second round.
- ``ground_truth`` (optional; simulated cases): the arm's true angles at the verify images,
  for tests and rehearsal; never used to verify.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from planner3d.arm.description import N_JOINTS
from planner3d.errors import PlannerError
from planner3d.geometry.markers import MARKER_IDS, wrist_marker_centres
from planner3d.geometry.stereo import triangulate_raw
from planner3d.geometry.transforms import rigid_fit
from planner3d.io.case import (
    CASE_FILE,
    FieldProblems,
    RecordedCase,
    ViewSelection,
    parse_image_path,
    parse_joint_angles,
    parse_per_view,
    parse_selection,
)
from planner3d.io.images import read_image
from planner3d.targeting.miss import NeedleLine, miss_distance, needle_line_from_wrist
from planner3d.workflow.calibrate import CaseCalibration
from planner3d.workflow.case_plan import marker_candidates_of, plan_case
from planner3d.workflow.plan import Plan
from planner3d.workflow.targeting import marker_snap

Array = npt.NDArray[np.float64]

VERIFY_KEY = "verify"


@dataclass(frozen=True)
class VerifyBlock:
    """The parsed ``verify`` block (module docstring).

    Attributes:
        images: view name -> verify image path, relative to the case folder.
        joint_angles_deg: (5,) θ1…θ5 read at the verify images.
        selections: view name -> the clicks in the verify images.
        true_joint_angles_deg: (5,) the true angles (simulated cases), or None.
    """

    images: dict[str, str]
    joint_angles_deg: tuple[float, ...]
    selections: dict[str, ViewSelection]
    true_joint_angles_deg: tuple[float, ...] | None = None

    @property
    def has_entry_target(self) -> bool:
        return all(s.entry is not None and s.target is not None for s in self.selections.values())

    def to_json(self) -> dict:
        """The block as written in ``case.json``."""
        out: dict = {
            "views": {name: {"target_image": path} for name, path in self.images.items()},
            "joint_angles_deg": list(self.joint_angles_deg),
            "selections": {
                name: {
                    "wrist_markers": {k: list(v) for k, v in s.wrist_markers.items()},
                    **(
                        {"entry": list(s.entry), "target": list(s.target)}
                        if s.entry is not None and s.target is not None
                        else {}
                    ),
                }
                for name, s in self.selections.items()
            },
        }
        if self.true_joint_angles_deg is not None:
            out["ground_truth"] = {"joint_angles_deg": list(self.true_joint_angles_deg)}
        return out


def parse_verify(case: RecordedCase) -> VerifyBlock | None:
    """The case's ``verify`` block, validated, or None if the case has none.

    Raises:
        PlannerError: a malformed block; every problem at once, each as file: field: reason.
    """
    data = case.extra.get(VERIFY_KEY)
    if data is None:
        return None
    where = str(case.folder / CASE_FILE) if case.folder is not None else f"case {case.title!r}"
    p = FieldProblems(where)
    if not isinstance(data, dict):
        raise PlannerError(
            f"{where}: field 'verify': must be an object with 'views', 'joint_angles_deg' and 'selections', got "
            f"{data!r}"
        )
    unknown = sorted(set(data) - {"views", "joint_angles_deg", "selections", "ground_truth"})
    if unknown:
        p.add("verify", f"unknown key(s) {', '.join(unknown)}")
    names = [v.name for v in case.views]
    images: dict[str, str] = {}
    views = parse_per_view(data.get("views"), "verify.views", names, p, required="verify image")
    if views is not None:
        for name, view in views.items():
            if not isinstance(view, dict):
                p.add(f"verify.views.{name}", f"must be an object {{'target_image': file}}, got {view!r}")
            elif case.folder is None:
                p.add(f"verify.views.{name}.target_image", "the case has no folder to read the verify image from")
            else:
                path = parse_image_path(view.get("target_image"), f"verify.views.{name}.target_image", case.folder, p)
                if path is not None:
                    images[name] = path
    angles = parse_joint_angles(data.get("joint_angles_deg"), "verify.joint_angles_deg", p)
    selections: dict[str, ViewSelection] = {}
    sel = parse_per_view(data.get("selections"), "verify.selections", names, p, required="wrist-marker picks")
    if sel is not None:
        for name, value in sel.items():
            parsed = parse_selection(value, f"verify.selections.{name}", p, required_markers=MARKER_IDS, paired=True)
            if parsed is not None:
                selections[name] = parsed
        with_points = {n for n, s in selections.items() if s.entry is not None}
        if with_points and len(with_points) != len(selections):
            p.add("verify.selections", "entry and target are picked in some views only (all views or none)")
    truth = data.get("ground_truth")
    true_angles = None
    if truth is not None:
        if not isinstance(truth, dict):
            p.add("verify.ground_truth", f"must be an object, got {truth!r}")
        else:
            true_angles = parse_joint_angles(truth.get("joint_angles_deg"), "verify.ground_truth.joint_angles_deg", p)
    if p.items:
        raise PlannerError(f"{where}: verify block refused, {len(p.items)} problem(s): " + "; ".join(p.items))
    return VerifyBlock(images, angles, selections, true_angles)  # type: ignore[arg-type]


def require_verify(case: RecordedCase) -> VerifyBlock:
    """``parse_verify``, refusing a case without a ``verify`` block."""
    block = parse_verify(case)
    if block is None:
        raise PlannerError(
            f"{case.folder / CASE_FILE if case.folder else case.title}: field 'verify': missing (no verify images to "
            "check the set arm)"
        )
    return block


@dataclass(frozen=True, eq=False)
class Verification:
    """What the verify images say about the needle as set.

    Attributes:
        line: the actual needle line, world mm (registered wrist frame).
        T_world_wrist: (4, 4) the registered wrist frame at the verify images (the second round's
            registration when entry and target are picked, else the rigid marker fit).
        registration_rms_mm: the rigid marker fit's RMS residual (a check of the marker picks).
        markers_px: view name -> (4, 2) the refined marker picks (M1…M4), raw px.
        miss_target_mm, miss_entry_mm: the predicted misses at the planned target and entry.
        miss_target_repicked_mm, miss_entry_repicked_mm: at entry and target triangulated in the
            verify images (NaN without those picks).
        second_round: the plan re-run on the verify images (None without entry and target picks).
        correction_deg: (5,) second round's angles minus the angles read at the verify images
            (NaN without a second round).
    """

    line: NeedleLine
    T_world_wrist: Array
    registration_rms_mm: float
    markers_px: dict[str, Array]
    miss_target_mm: float
    miss_entry_mm: float
    miss_target_repicked_mm: float
    miss_entry_repicked_mm: float
    second_round: Plan | None
    correction_deg: Array

    def to_dict(self) -> dict:
        """JSON-ready summary."""
        advised, advice = second_round_advice(self)
        return {
            "miss_target_mm": self.miss_target_mm,
            "miss_entry_mm": self.miss_entry_mm,
            "miss_target_repicked_mm": None
            if math.isnan(self.miss_target_repicked_mm)
            else self.miss_target_repicked_mm,
            "miss_entry_repicked_mm": None if math.isnan(self.miss_entry_repicked_mm) else self.miss_entry_repicked_mm,
            "needle_origin_world_mm": self.line.origin_mm.tolist(),
            "needle_direction_world": self.line.direction.tolist(),
            "registration_rms_mm": self.registration_rms_mm,
            "second_round_joint_angles_deg": None
            if self.second_round is None
            else self.second_round.joint_angles_display.tolist(),
            "second_round_display_deg": None
            if self.second_round is None
            else self.second_round.joint_angles_display.tolist(),
            "correction_deg": None if self.second_round is None else self.correction_deg.tolist(),
            "second_round_advised": advised,
            "second_round_advice": advice,
        }


#: A second round is advised when the predicted miss at the target exceeds this many times the
#: median miss the read-out alone leaves the second round (its picking and re-positioning errors
#: come on top: on the simulated theatre a second round's miss is about 1.4 times that median).
ADVISE_RATIO = 1.5


def second_round_advice(verification: Verification) -> tuple[bool, str]:
    """(advised, why) for the second targeting round of a verification (module docstring)."""
    v = verification
    if v.second_round is None:
        return False, "no second round: pick the entry and the target in the verify images to have one"
    if not v.second_round.reachable or v.second_round.flags:
        why = "; ".join(v.second_round.reasons if not v.second_round.reachable else v.second_round.flags)
        return (
            False,
            f"the second round's plan is {'not reachable' if not v.second_round.reachable else 'flagged'} ({why}): "
            "check it before setting it",
        )
    predicted = v.miss_target_repicked_mm
    floor = v.second_round.readout_spread.target_median_mm
    if predicted > ADVISE_RATIO * floor:
        return True, (
            f"the predicted miss at the target, {predicted:.2f} mm, is well above what the read-out alone leaves a "
            f"second round ({floor:.2f} mm median): set the second round's angles"
        )
    return False, (
        f"the predicted miss at the target, {predicted:.2f} mm, is within what the read-out alone would leave a second "
        f"round ({floor:.2f} mm median, {v.second_round.readout_spread.target_p95_mm:.2f} mm in 95 %): a second round "
        "is not expected to do better"
    )


def load_verify_images(case: RecordedCase, block: VerifyBlock) -> dict[str, np.ndarray]:
    """view name -> verify image (H, W)."""
    folder = case.folder
    if folder is None:
        raise PlannerError(f"case {case.title!r} was not read from a folder: its verify images are unknown")
    return {name: read_image(folder / path) for name, path in block.images.items()}


def verify_case(
    case: RecordedCase,
    calibration: CaseCalibration,
    plan: Plan,
    snap: bool = True,
    block: VerifyBlock | None = None,
    registration: str | None = None,
) -> Verification:
    """Measure the needle line as set from the verify images and predict the miss (module docstring).

    Args:
        case: the case with its ``verify`` block.
        calibration: the case's calibration (the verify images use it too).
        plan: the plan the arm was set to (its triangulated entry and target are checked).
        snap: refine the verify entry/target picks to the feature under them (as in planning).
        block: the parsed block (default: ``require_verify(case)``).
        registration: the wrist registration of the second round and of the line (None: the
            planner's default); without entry/target picks the line is the rigid marker fit.

    Raises:
        PlannerError: no or a malformed block, a marker click with no marker blob near it.
    """
    block = block or require_verify(case)
    images = load_verify_images(case, block)
    markers = case.load_wrist_markers()
    names = list(calibration.views)
    refined = {}
    for name in names:
        candidates = marker_candidates_of(case, images[name], markers, str(case.folder / block.images[name]))
        px = []
        for marker_id in MARKER_IDS:
            snapped = marker_snap(images[name], candidates, block.selections[name].wrist_markers[marker_id], None)
            centre = None if snapped.feature == "none" else np.array(snapped.point_px)  # the planner's marker snap
            if centre is None:
                raise PlannerError(
                    f"{case.folder / block.images[name]}: no wrist-marker blob within reach of the {marker_id} click "
                    f"at {list(block.selections[name].wrist_markers[marker_id])} px"
                )
            px.append(centre)
        refined[name] = np.array(px)
    v1, v2 = (calibration.views[n] for n in names)
    markers_world = triangulate_raw(v1, v2, refined[names[0]], refined[names[1]])
    T_world_wrist, rms = rigid_fit(wrist_marker_centres(markers), markers_world)
    repicked = (float("nan"), float("nan"))
    second, correction = None, np.full(N_JOINTS, np.nan)
    if block.has_entry_target:
        # the second round registers the wrist in the verify pair as planning does (its default
        # registration also estimates the pair's re-positioning), with the re-picked points in the same frame
        options = {} if registration is None else {"registration": registration}
        second = plan_case(
            case,
            calibration,
            selections=block.selections,
            joint_angles_deg=block.joint_angles_deg,
            snap=snap,
            images=images,
            **options,
        )
        T_world_wrist = second.T_world_wrist
        correction = second.joint_angles_display - np.asarray(
            block.joint_angles_deg
        )  # reading to reading, whole counts
    line = needle_line_from_wrist(T_world_wrist)
    miss_entry, miss_target = (
        float(v) for v in miss_distance(line, np.array([plan.entry_world_mm, plan.target_world_mm]))
    )
    if second is not None:
        repicked = tuple(
            float(v) for v in miss_distance(line, np.array([second.entry_world_mm, second.target_world_mm]))
        )
    return Verification(
        line, T_world_wrist, float(rms), refined, miss_target, miss_entry, repicked[1], repicked[0], second, correction
    )


def verification_table(verification: Verification, step_deg) -> str:
    """The verification as the surgeon reads it, before the needle goes in."""
    v = verification
    lines = ["Verification (arm as set, from the verify images):"]
    if not math.isnan(v.miss_target_repicked_mm):
        lines.append(
            f"  predicted miss at the target: {v.miss_target_repicked_mm:.2f} mm, at the entry: "
            f"{v.miss_entry_repicked_mm:.2f} mm (entry and target re-picked in the verify images)"
        )
    lines.append(
        f"  predicted miss at the target: {v.miss_target_mm:.2f} mm, at the entry: {v.miss_entry_mm:.2f} mm "
        "(planned points; less exact: the C-arm was re-positioned in between)"
    )
    lines.append(f"  wrist registration residual: {v.registration_rms_mm:.2f} mm")
    if v.second_round is not None:
        lines.append("  a second targeting round would set:")
        for i, (value, delta, step) in enumerate(
            zip(v.second_round.joint_angles_display, v.correction_deg, step_deg), 1
        ):
            lines.append(f"    theta{i} = {value:8.{2 if step < 0.1 else 1}f} deg   (change {delta:+.2f} deg)")
    advised, why = second_round_advice(v)
    lines.append(f"  {'SECOND ROUND ADVISED' if advised else 'second round not advised'}: {why}")
    return "\n".join(lines)
