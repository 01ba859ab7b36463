"""The planning session: the workflow's state machine behind the viewer (no GUI code, no viser).

One ``PlanningSession`` per open case, shared by every browser tab. Its steps are the theatre's
(thesis Chapter 6, Figure 7.2)::

    calibrate -> pick -> plan -> set the arm -> verify

Every action is a method that tests call without a browser; every change of state happens under
``lock`` (the live arm's thread included) and is announced to the listeners (the viser renderer,
one per server) with the set of parts that changed. What an action may do is asked first:
``why_not(action)`` is None when the action is possible, else the reason in words (the renderer
disables the button and shows the reason). An action that fails keeps its message in
``errors[action]`` (shown next to its control; other content is left alone).

Every number comes from the core and ``workflow``: ``cached_calibrate_case``, ``PickSession``
(stereo functions), ``feature_snap`` (the planner's snap policy), ``checked_plan`` (as
``planner3d plan``: its default registration and plausibility checks), ``label_markers_of``,
``score_selections``, ``verify_case``, ``target_views`` (the epipolar curves of the target images:
once the four wrist markers are picked in both, the C-arm's re-positioning they show is undone).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import numpy.typing as npt

from planner3d.arm.description import N_JOINTS, load_arm
from planner3d.errors import PlannerError
from planner3d.io.case import RecordedCase, load_case
from planner3d.readout.reader import Reading
from planner3d.rehearsal.history import Attempt, AttemptHistory
from planner3d.viewer.picking import Pick, PickSession
from planner3d.viewer.uploads import default_copy_folder, write_case_copy
from planner3d.workflow.calibrate import CaseCalibration, expected_radius_px
from planner3d.workflow.calibration_cache import cached_calibrate_case
from planner3d.workflow.plan import Picks, Plan, checked_plan, feature_snap, label_markers_of, marker_candidates_of
from planner3d.workflow.score import score_selections
from planner3d.workflow.target_views import TargetViews, target_views
from planner3d.workflow.verify import Verification, parse_verify, verify_case

Array = npt.NDArray[np.float64]
Listener = Callable[[frozenset[str]], None]

STEPS = ("calibrate", "pick", "plan", "set the arm", "verify")
#: A pick the snaps moved farther than this from the click is shown moved and must be confirmed, px.
CONFIRM_MOVE_PX = 3.0
#: The actions ``why_not`` knows (the renderer has one control each).
ACTIONS = (
    "calibrate",
    "proceed",
    "pick",
    "auto_label",
    "accept_suggestion",
    "undo",
    "remove",
    "confirm",
    "angles",
    "capture",
    "save",
    "verify",
    "start_attempt",
    "score",
)


@dataclass(frozen=True)
class Verdict:
    """What the plan panel says: ``"no plan"``, ``"check picks"``, ``"not reachable"`` or ``"reachable"``, and why."""

    status: str
    reasons: tuple[str, ...] = ()


def dial_angles_deg(plan: Plan) -> Array:
    """shape (5,): the one number per joint the surgeon dials, everywhere in the viewer: the LCD's
    reading of the plan (``Plan.joint_angles_display``, on the read-out's own grid)."""
    return np.asarray(plan.joint_angles_display, dtype=np.float64)


def parse_joint_angles(values: Sequence[object], limits_deg: Array) -> Array:
    """Typed joint angles -> (5,) degrees, refused with which joint and why (not a number, outside the arm's limits).

    Args:
        values: five entries (numbers or the text typed in the fields).
        limits_deg: shape (5, 2), the arm's [lower, upper] per joint, degrees.
    """
    if len(values) != 5:
        raise PlannerError(f"five joint angles are needed (θ1…θ5), got {len(values)}")
    out, problems = np.empty(5), []
    for i, value in enumerate(values):
        text = str(value).strip().replace("°", "")
        try:
            number = float(text)
        except ValueError:
            problems.append(f"θ{i + 1}: {str(value)!r} is not a number of degrees")
            continue
        lo, hi = limits_deg[i]
        if not math.isfinite(number):
            problems.append(f"θ{i + 1}: {text} is not a finite number of degrees")
        elif not lo <= number <= hi:
            problems.append(f"θ{i + 1} = {number:g}° is outside the arm's range for this joint ({lo:g}° to {hi:g}°)")
        out[i] = number
    if problems:
        raise PlannerError("; ".join(problems) + " — the angles were not changed")
    return out


def depth_checks(depth_mm: float, needle_length_mm: float | None, gyro_offset_mm: float | None) -> tuple[str, ...]:
    """Why an implied insertion depth (gyro-centre to target, mm) is implausible: longer than the
    needle, or shorter than the gyro-centre's offset before the entry (the target in front of the skin)."""
    out = []
    if needle_length_mm is not None and depth_mm > needle_length_mm:
        out.append(
            f"the implied insertion depth {depth_mm:.1f} mm is longer than the {needle_length_mm:.0f} mm needle: a pick is probably wrong"
        )
    if gyro_offset_mm is not None and depth_mm < gyro_offset_mm:
        out.append(
            f"the implied insertion depth {depth_mm:.1f} mm puts the target in front of the entry ({gyro_offset_mm:.0f} mm gyro-centre offset)"
        )
    return tuple(out)


def images_of(case: RecordedCase, kind: str) -> dict[str, np.ndarray]:
    """View name -> its ``"calibration"`` or ``"target"`` image, for the views that have one (a
    calibration-only case has no target images; a pre-calibrated case no calibration images)."""
    out = {}
    for v in case.views:
        has = (
            v.target_image is not None
            if kind == "target"
            else (v.calibration_image is not None or case.calibration_from is not None)
        )
        if has:
            out[v.name] = case.load_image(v.name, kind)
    return out


def expert_selections(case: RecordedCase):
    """The expert's picks to reveal after a rehearsal: the case's own, else those of the expert's
    case a trainee copy was made from (the sibling folder without ``-trainee``), else None."""
    if case.selections:
        return case.selections
    if case.folder is None or not case.name.endswith("-trainee"):
        return None
    try:
        return load_case(case.folder.parent / case.name.removesuffix("-trainee"), check_images=False).selections
    except PlannerError:
        return None


class PlanningSession:
    """One case's planning, from calibration to verification (module docstring).

    Args:
        case: the loaded case.
        history_path: the rehearsal database (default: the user's data folder); only opened for a
            case with ground truth.
        rehearsal: start in rehearsal mode (expert picks hidden) if the case has ground truth.
    """

    def __init__(self, case: RecordedCase, *, history_path: str | Path | None = None, rehearsal: bool = False) -> None:
        self.lock = threading.RLock()
        self.case = case
        self.arm = load_arm(case.arm_path())
        self.markers = case.load_wrist_markers()
        self.names = tuple(v.name for v in case.views)
        self.kinds = ("entry", "target", *self.markers.ids)
        self.calibration_images = images_of(case, "calibration")
        self.target_images = images_of(case, "target")
        self.calibration: CaseCalibration | None = None
        self.picks: PickSession | None = None
        self.marker_candidates: dict[str, Array] = {}
        self.target_views: TargetViews | None = None
        self._target_views_key: tuple | None = None
        self._target_views_for: tuple[int, int] | None = None  # (pick session, calibration) the key was made for
        self.plan: Plan | None = None
        self.plan_error = ""
        self.theta_imaging = np.array(
            case.joint_angles_deg if case.joint_angles_deg is not None else np.zeros(N_JOINTS), dtype=np.float64
        )
        self.snap_curve = True
        self.snap_feature = True
        self.unconfirmed: dict[tuple[str, str], str] = {}
        self.errors: dict[str, str] = {}
        self.progress: tuple[str, float] | None = None
        self.messages: dict[str, str] = {}
        # A trainee's copy (ground truth, no picks) opens in rehearsal mode.
        self.rehearsal = case.ground_truth is not None and (rehearsal or not case.selections)
        self.expert_selections = expert_selections(case)
        self.history = AttemptHistory(history_path) if case.ground_truth is not None else None
        self.revealed = False
        self.last_attempt: Attempt | None = None
        self.trainee = ""
        self.attempt_started = time.monotonic()
        self.verify_block = parse_verify(case)
        self.verification: Verification | None = None
        self.live_reading: Reading | None = None
        self.live_step_deg: Array | None = None
        self._listeners: list[Listener] = []
        self.version = 0
        self._suggestions: dict[str, tuple[int, object]] = {}
        # What Proceed needs and calibration does not (marker candidates, the recorded picks'
        # feature snaps) is prepared in the background once the first tab shows the images (or
        # when the calibration starts): Proceed then only assembles it.
        self._snap_cache: dict[tuple, object] = {}
        self._prepared = threading.Thread(target=self._prepare_targeting, name="prepare-targeting", daemon=True)

    # ---- listeners ---------------------------------------------------------------------------
    def subscribe(self, listener: Listener) -> None:
        """Call ``listener(changed)`` after every change (``changed``: names of the parts that changed)."""
        self._listeners.append(listener)

    def _changed(self, *parts: str) -> None:
        self.version += 1
        for listener in list(self._listeners):
            listener(frozenset(parts))

    def run(self, action: str, function: Callable[[], object]) -> object | None:
        """Run a control's action: its error (a PlannerError) is kept under ``errors[action]`` and
        announced instead of raised; success clears it. Returns the action's result (None on error)."""
        with self.lock:
            try:
                result = function()
            except PlannerError as exc:
                self.errors[action] = str(exc)
                self._changed("errors")
                return None
            if self.errors.pop(action, None) is not None:
                self._changed("errors")
            return result

    # ---- what is possible --------------------------------------------------------------------
    def why_not(self, action: str, kind: str | None = None) -> str | None:
        """None if ``action`` is possible now (for pick kind ``kind`` where it matters), else why not, in words."""
        targeting = self.picks is not None
        if action == "calibrate":
            return "calibrating…" if self.progress is not None else None
        if action == "proceed":
            if self.calibration is None:
                return "calibrate first"
            if not self.calibration.accepted:
                return "the calibration failed the error report: re-take the calibration images"
            if len(self.target_images) != 2:
                return "the case has no target images (a calibration-only case)"
            return "already targeting" if targeting else None
        if not targeting:
            return "calibrate and proceed to targeting first"
        picks = self.picks
        if action == "pick":
            return None
        if action == "auto_label":
            return (
                None
                if all(len(self.marker_candidates.get(n, ())) for n in self.names)
                else "no marker candidates found in the target images"
            )
        if action == "accept_suggestion":
            return (
                None
                if kind is not None and self.suggestion_for(kind) is not None
                else f"no suggestion for {kind}: pick it in one image first"
            )
        if action == "undo":
            return None if picks.can_undo() else "nothing to undo"
        if action == "remove":
            return None if kind is not None and any(picks.get(n, kind) for n in self.names) else f"{kind} is not picked"
        if action == "confirm":
            return None if self.unconfirmed else "no moved pick to confirm"
        if action in ("angles", "capture"):
            if action == "capture" and (self.live_reading is None or not self.live_reading.is_live):
                return "the arm is not live"
            return None
        if action == "save":
            return None if picks.picks() else "nothing picked yet"
        if action == "verify":
            if self.verify_block is None:
                return "the case has no verify images"
            return None if self.plan is not None else "make a plan first"
        if action == "start_attempt":
            return None if self.history is not None else "the case has no ground truth: no rehearsal"
        if action == "score":
            if self.history is None:
                return "the case has no ground truth: no rehearsal"
            if not picks.complete():
                return "pick the four wrist markers, the entry and the target in both images first (the score is the plan's needle)"
            return None
        raise PlannerError(f"unknown action {action!r}")

    def step(self) -> int:
        """Index in ``STEPS`` of the step the workflow is at."""
        if self.calibration is None or not self.calibration.accepted:
            return 0
        if self.picks is None or not self.picks.complete():
            return 1
        if self.plan is None or self.verdict().status != "reachable":
            return 2
        return 4 if self.verification is not None else 3

    def next_instruction(self, kind: str | None = None) -> str:
        """What to do next, in words, for a user whose pick selector is on ``kind``."""
        if self.progress is not None:
            return f"{self.progress[0]}…"
        if self.calibration is None:
            return "Press **Calibrate**: the planner finds the calibration object's spheres in both calibration images."
        if not self.calibration.accepted:
            return "The calibration failed the thesis's error report (see Calibration): re-take or upload the calibration images."
        if self.picks is None:
            return "Calibration passed. Press **Proceed** to open the two target images."
        if self.unconfirmed:
            (view, k), why = next(iter(self.unconfirmed.items()))
            return f"Check the **{k}** pick in {view}: {why}. Confirm it or click it again."
        missing = self.missing_picks()
        if missing:
            views = [n for n in self.names if self.picks.get(n, kind) is None] if kind else []
            if kind and views:
                other = self.picks.other(views[0])
                hint = ""
                if self.picks.get(other, kind) is not None:
                    hint = " on its epipolar curve" + (
                        f", {self.target_views.describe()}" if self.target_views is not None else ""
                    )
                return f"Click the **{kind}** in the **{views[0]}** image{hint}. Still to pick: {', '.join(missing)}."
            return f"Choose a point to pick. Still to pick: {', '.join(missing)}."
        verdict = self.verdict()
        if verdict.status == "check picks":
            return "**Check the picks:** " + "; ".join(verdict.reasons)
        if verdict.status != "reachable":
            return "The plan is **not reachable**: " + "; ".join(verdict.reasons)
        dial = " · ".join(
            f"θ{i + 1} {v:.{d}f}" for i, (v, d) in enumerate(zip(dial_angles_deg(self.plan), self.digits()))
        )
        text = f"Set the arm: {dial}; insertion depth {self.plan.insertion_depth_mm:.1f} mm."
        if self.verify_block is not None:
            text += (
                " Then take the verify pair and press **Verify**."
                if self.verification is None
                else " Verified: see Plan."
            )
        return text

    def missing_picks(self) -> list[str]:
        """Labels ('M2 in 20deg', 'entry', ...) of what is not picked yet."""
        out = []
        for k in self.kinds:
            absent = [n for n in self.names if self.picks.get(n, k) is None]
            if len(absent) == 2:
                out.append(k)
            elif absent:
                out.append(f"{k} in {absent[0]}")
        return out

    def verdict(self) -> Verdict:
        """The plan panel's verdict: never "reachable" while a pick is unconfirmed or a plausibility check fails."""
        if self.plan is None:
            return Verdict("no plan", (self.plan_error,) if self.plan_error else ())
        checks = tuple(f"{k} in {v}: {why}" for (v, k), why in self.unconfirmed.items()) + tuple(self.plan.flags)
        checks += depth_checks(
            self.plan.insertion_depth_mm, self.arm.links.get("needle_length_mm"), self.case.gyro_offset_mm
        )
        if checks:
            return Verdict("check picks", checks)
        if not self.plan.reachable:
            return Verdict("not reachable", tuple(self.plan.reasons))
        return Verdict("reachable")

    def digits(self) -> list[int]:
        """Decimals per joint: as many as the read-out step shows."""
        return [max(0, int(np.ceil(-np.log10(s)))) for s in self.case.joint_step_deg]

    # ---- 1. calibration ----------------------------------------------------------------------
    def calibrate(self) -> CaseCalibration:
        """``cached_calibrate_case`` with progress announced; then the report (and Proceed if it passed)."""
        with self.lock:
            if self.progress is not None:
                raise PlannerError("calibration is already running")
            self.progress = ("detecting spheres", 0.0)
            self.prepare_in_background()
        self._changed("progress")

        def progress(stage: str, fraction: float) -> None:
            self.progress = (stage, float(np.clip(fraction, 0.0, 1.0)))
            self._changed("progress")

        try:
            calibration = cached_calibrate_case(self.case, progress=progress)
        finally:
            self.progress = None
        with self.lock:
            self.calibration = calibration
            self._changed("calibration", "progress", "steps")
        return calibration

    def upload_calibration_image(self, view: str, image: np.ndarray) -> None:
        """Use an uploaded calibration image for ``view``: written as a new case (the open one is not touched)."""
        from planner3d.viewer.uploads import case_with_calibration_image

        case = case_with_calibration_image(self.case, view, image)
        with self.lock:
            self.case = case
            self.calibration_images = images_of(case, "calibration")
            self.calibration = None
            self.picks = None
            self.plan = None
            self._changed("calibration", "images", "picks", "plan", "steps")

    def _prepare_targeting(self) -> None:
        """Marker candidates of both target images and the feature snaps of the recorded picks (background thread)."""
        if len(self.target_images) != 2:
            return
        try:
            candidates = {
                n: marker_candidates_of(
                    self.case, self.target_images[n], self.markers, str(self.case.image_path(n, "target"))
                )
                for n in self.names
            }
        except PlannerError as exc:
            self._prepare_error = exc
            return
        self.marker_candidates = candidates
        for n, selection in (self.case.selections or {}).items():
            clicks = {
                **selection.wrist_markers,
                **{k: getattr(selection, k) for k in ("entry", "target") if getattr(selection, k) is not None},
            }
            for kind, click in clicks.items():
                self._snap(n, kind, np.asarray(click, dtype=np.float64))

    def prepare_in_background(self) -> None:
        """Start preparing targeting (marker candidates, the recorded picks' feature snaps) if not started yet."""
        with self.lock:
            if self._prepared.ident is None:
                self._prepared.start()

    def _snap(self, view: str, kind: str, click: Array):
        """``feature_snap`` of one click, remembered (the same click snaps the same way)."""
        key = (view, kind, float(click[0]), float(click[1]))
        if key not in self._snap_cache:
            radius = expected_radius_px(self.case, float(np.median(self.markers.diameters_mm)))
            self._snap_cache[key] = feature_snap(
                self.target_images[view], self.marker_candidates[view], kind, click, radius
            )
        return self._snap_cache[key]

    def proceed(self) -> PickSession:
        """To targeting: marker candidates, the pick session (with the case's picks unless rehearsing), the plan."""
        with self.lock:
            reason = self.why_not("proceed")
            if reason is not None:
                raise PlannerError(reason)
            self.progress = ("finding the wrist-marker candidates", 0.1)
            self._changed("progress")
            try:
                self.prepare_in_background()
                self._prepared.join()
                if getattr(self, "_prepare_error", None) is not None:
                    raise self._prepare_error
                self.progress = ("loading the picks", 0.5)
                self._changed("progress")
                self.picks = PickSession(
                    self.calibration.views,
                    self.target_images,
                    tuple(self.markers.ids),
                    self._feature_snapper(),
                    self.snap_curve,
                )
                if self.case.selections and not self.rehearsal:
                    self._load_recorded_selections()
                self.attempt_started = time.monotonic()
                self.progress = ("planning", 0.8)
                self._changed("progress")
                self._replan()
            finally:
                self.progress = None
            self._changed("images", "picks", "plan", "progress", "steps")
            return self.picks

    def _feature_snapper(self):
        """The planner's feature snap (``workflow.plan.feature_snap``) as the pick session's snapper."""

        def snapper(view: str, click: Array, kind: str) -> tuple[Array, str] | None:
            result = self._snap(view, kind, click)
            return None if result.feature == "none" else (np.array(result.point_px), result.feature)

        return snapper if self.snap_feature else None

    def _load_recorded_selections(self) -> None:
        """The case's picks, as recorded (no curve snap), then feature-snapped as ``planner3d plan`` does."""
        self.picks.snap_to_curve = False
        for n, selection in self.case.selections.items():
            for marker_id, px in selection.wrist_markers.items():
                self.picks.pick(n, marker_id, px)
            for k in ("entry", "target"):
                if getattr(selection, k) is not None:
                    self.picks.pick(n, k, getattr(selection, k))
        self.picks.snap_to_curve = self.snap_curve
        self.picks.pick_count = 0

    # ---- 2. targeting ------------------------------------------------------------------------
    def pick(self, view: str, kind: str, pixel_px: npt.ArrayLike) -> Pick:
        """A click at a raw pixel: the pick (curve snap first, announced, then the feature snap), re-plan.

        A wrist-marker click on a dot another marker label holds swaps the two labels in that view
        (the one-click correction of an auto-labelling). A pick moved by the snaps by more than
        ``CONFIRM_MOVE_PX`` waits for confirmation (``confirm``); until then the plan says "check picks".
        """
        with self.lock:
            if self.picks is None:
                raise PlannerError("calibrate and proceed to targeting before picking")
            px = np.asarray(pixel_px, dtype=np.float64).reshape(2)
            if not np.all(np.isfinite(px)):
                raise PlannerError(f"the click at {px} is not on the image")
            before = self.picks.get(view, kind)
            self.picks.pick(view, kind, px, snap_feature=False)
            self._changed(f"kind:{kind}")  # the pick and its curve drawn at once
            pick = self.picks.refine_feature(view, kind)
            swapped = self._swap_marker_labels(view, kind, before)
            self._check_moved(view, kind)
            if swapped is not None:
                self._check_moved(view, swapped)
            self._recheck_partner(view, kind)
            self._replan()
            self._changed("picks", "plan", "steps")
            return self.picks.get(view, kind) or pick

    def _swap_marker_labels(self, view: str, kind: str, before: Pick | None) -> str | None:
        """If ``kind`` (a marker) now sits on another marker's dot in ``view``, that marker takes ``kind``'s old place."""
        if kind not in self.markers.ids:
            return None
        point = self.picks.get(view, kind).point_px
        for other in self.markers.ids:
            held = self.picks.get(view, other)
            if other != kind and held is not None and np.linalg.norm(held.point_px - point) < 1.0:
                if before is None:
                    self.picks.remove(view, other)
                else:
                    self.picks.accept(view, other, before.point_px)
                return other
        return None

    def _check_moved(self, view: str, kind: str) -> None:
        pick = self.picks.get(view, kind)
        self.unconfirmed.pop((view, kind), None)
        if pick is None:
            return
        moved = float(np.linalg.norm(pick.point_px - np.array(pick.clicked_px)))
        if moved > CONFIRM_MOVE_PX:
            by = " and ".join(
                w
                for w, on in (
                    ("the feature snap", pick.use_feature and pick.feature_px is not None),
                    ("the epipolar-curve snap", pick.curve_px is not None),
                )
                if on
            )
            self.unconfirmed[(view, kind)] = f"moved {moved:.1f} px from the click by {by or 'the snaps'}"

    def _recheck_partner(self, view: str, kind: str) -> None:
        """The same kind in the other view: its curve snap follows this pick; recheck its move."""
        other = self.picks.other(view)
        if self.picks.get(other, kind) is not None and (other, kind) in self.unconfirmed:
            self._check_moved(other, kind)

    def confirm(self, view: str | None = None, kind: str | None = None) -> None:
        """Accept a moved pick where the snaps put it (default: every unconfirmed pick)."""
        with self.lock:
            keys = [k for k in self.unconfirmed if (view is None or k[0] == view) and (kind is None or k[1] == kind)]
            if not keys:
                raise PlannerError("no moved pick to confirm")
            for key in keys:
                del self.unconfirmed[key]
            self._changed("picks", "plan", "steps")

    def keep_as_clicked(self, view: str, kind: str) -> None:
        """Refuse the snaps of a moved pick: the point stays where it was clicked."""
        with self.lock:
            pick = self.picks.get(view, kind) if self.picks else None
            if pick is None:
                raise PlannerError(f"{kind} is not picked in {view}")
            self.picks.accept(view, kind, pick.clicked_px)
            self.unconfirmed.pop((view, kind), None)
            self._replan()
            self._changed("picks", "plan", "steps")

    def suggestion_for(self, kind: str):
        """The patch-match suggestion (view, CurveMatch) for ``kind`` where it is picked in one view only, or None."""
        if self.picks is None:
            return None
        cached = self._suggestions.get(kind)
        if cached is not None and cached[0] == self.version:
            return cached[1]
        found = None
        for n in self.names:
            if self.picks.get(n, kind) is None and self.picks.get(self.picks.other(n), kind) is not None:
                match = self.picks.suggestion(n, kind)
                found = None if match is None else (n, match)
                break
        self._suggestions[kind] = (self.version, found)
        return found

    def accept_suggestion(self, kind: str) -> None:
        """Take the patch-match suggestion as a click in the view that lacks ``kind`` (then snapped as a click)."""
        with self.lock:
            reason = self.why_not("accept_suggestion", kind)
            if reason is not None:
                raise PlannerError(reason)
            view, match = self.suggestion_for(kind)
            self.pick(view, kind, match.point_px)

    def label_markers(self) -> None:
        """Find and label M1-M4 in both target images as the planner does (``workflow.plan.label_markers_of``:
        a marker the detector missed is recovered where the other three put it)."""
        with self.lock:
            reason = self.why_not("auto_label")
            if reason is not None:
                raise PlannerError(reason)
            labelling = label_markers_of(
                self.case, self.calibration.views, self.target_images, self.marker_candidates, self.markers
            )
            for n in self.names:
                for marker_id, px in labelling.pixels[n].items():
                    self.picks.accept(n, marker_id, px, feature="marker")  # the detector's measured centre
                    self.unconfirmed.pop((n, marker_id), None)
            self._replan()
            self._changed("picks", "plan", "steps")

    def undo(self) -> None:
        with self.lock:
            if self.why_not("undo") is not None:
                raise PlannerError(self.why_not("undo"))
            self.picks.undo()
            for key in list(self.unconfirmed):
                self._check_moved(*key)
            self._replan()
            self._changed("picks", "plan", "steps")

    def remove(self, kind: str) -> None:
        """Delete ``kind``'s picks in both views."""
        with self.lock:
            reason = self.why_not("remove", kind)
            if reason is not None:
                raise PlannerError(reason)
            for n in self.names:
                self.picks.remove(n, kind)
                self.unconfirmed.pop((n, kind), None)
            self._replan()
            self._changed("picks", "plan", "steps")

    def set_snaps(self, curve: bool, feature: bool) -> None:
        """Switch the curve snap and the feature snap (every pick is redone with the new setting)."""
        with self.lock:
            self.snap_curve, self.snap_feature = bool(curve), bool(feature)
            if self.picks is not None:
                self.picks.snap_to_curve = self.snap_curve
                self.picks.feature_snapper = self._feature_snapper()
                for p in self.picks.picks():
                    if self.snap_feature and p.feature_px is None:
                        self.picks.refine_feature(p.view, p.kind)
                    if p.feature_px is not None or self.snap_feature:
                        self.picks.set_use_feature(p.view, p.kind, self.snap_feature)
                for key in list(self.unconfirmed):
                    self._check_moved(*key)
                self._replan()
            self._changed("picks", "plan", "steps", "snaps")

    def set_joint_angles(self, values: Sequence[object]) -> None:
        """The imaging-time joint angles (typed text or numbers), refused whole if any is wrong; re-plans."""
        with self.lock:
            theta = parse_joint_angles(values, self.arm.joint_limits_deg)
            self.theta_imaging = theta
            self.case = replace(self.case, joint_angles_deg=tuple(float(v) for v in theta))
            self._replan()
            self._changed("angles", "plan", "steps")

    def save_case(self, folder: str | Path | None = None) -> RecordedCase:
        """Write the current picks and imaging-time angles as a new case (the open one is not touched)."""
        with self.lock:
            if self.why_not("save") is not None:
                raise PlannerError(self.why_not("save"))
            angles = tuple(float(v) for v in self.theta_imaging)
            target = folder or default_copy_folder(self.case, "planned")
            saved = write_case_copy(self.case, target, selections=self.picks.selections(), joint_angles_deg=angles)
            self.messages["save"] = f"saved as `{saved.folder}`"
            self._changed("messages")
            return saved

    # ---- 3. plan -----------------------------------------------------------------------------
    def _update_curve_views(self) -> None:
        """The curves and the curve snap follow the target images' geometry (``workflow.target_views``)
        once the four wrist markers are picked and measured (feature-snapped) in both images;
        moved curve snaps are checked again."""
        picks = self.picks
        # only markers measured in the image (their feature snap): a marker left as clicked carries
        # a pixel of noise, which four markers would read as re-positioning; and never as
        # curve-snapped (a curve snap follows these views: the views must not follow it)
        measured = [picks.get(n, m) for n in self.names for m in self.markers.ids]
        measured = [p for p in measured if p is not None and p.use_feature and p.feature_px is not None]
        markers = {n: {p.kind: np.array(p.feature_px) for p in measured if p.view == n} for n in self.names}
        key = (tuple((n, m, tuple(p)) for n in self.names for m, p in markers[n].items()), tuple(self.theta_imaging))
        if key == self._target_views_key and self._target_views_for == (id(picks), id(self.calibration)):
            return
        found = None
        if all(len(markers[n]) == len(self.markers.ids) for n in self.names):
            try:
                found = target_views(self.calibration.views, markers, self.markers, self.theta_imaging, self.arm)
            except (PlannerError, ValueError, np.linalg.LinAlgError):
                found = None  # the plan says what is wrong with the markers; the curves stay the calibration's
        self.target_views = found
        self._target_views_key, self._target_views_for = key, (id(picks), id(self.calibration))
        if picks.set_curve_views(None if found is None else found.views):
            for p in picks.picks():
                if p.curve_px is not None:
                    self._check_moved(p.view, p.kind)

    def _replan(self) -> Plan | None:
        """``checked_plan`` (as ``planner3d plan``) on the current picks (every kind in both views), default registration."""
        picks = self.picks
        if picks is not None and self.calibration is not None:
            self._update_curve_views()
        if picks is None or self.calibration is None or not picks.complete():
            self.plan = None
            self.plan_error = (
                "" if picks is None else "pick the four wrist markers, the entry and the target in both images"
            )
            return None
        refined = {
            n: Picks(
                {m: picks.get(n, m).point_px for m in self.markers.ids},
                picks.get(n, "entry").point_px,
                picks.get(n, "target").point_px,
            )
            for n in self.names
        }
        try:
            clicks = {n: {m: picks.get(n, m).clicked_px for m in self.markers.ids} for n in self.names}
            self.plan = checked_plan(
                self.case,
                self.calibration,
                refined,
                clicks,
                self.marker_candidates,
                self.theta_imaging,
                self.arm,
                self.markers,
            )
            self.plan_error = ""
        except PlannerError as exc:
            self.plan, self.plan_error = None, str(exc)
        self.verification = None
        return self.plan

    def verify(self) -> Verification:
        """The verification round (``verify_case``): the needle as set, from the verify images."""
        with self.lock:
            if self.why_not("verify") is not None:
                raise PlannerError(self.why_not("verify"))
            self.verification = verify_case(self.case, self.calibration, self.plan, block=self.verify_block)
            self._changed("verification", "steps")
            return self.verification

    # ---- live arm ----------------------------------------------------------------------------
    def live_update(self, reading: Reading) -> None:
        """One reading from the live arm's thread (under the lock, like every change)."""
        with self.lock:
            became_live = reading.is_live != (self.live_reading is not None and self.live_reading.is_live)
            self.live_reading = reading
            self._changed("live", *(("steps",) if became_live else ()))

    def capture_imaging_angles(self) -> None:
        """Take the live arm's angles as the imaging-time angles (the arm must be live)."""
        with self.lock:
            reading = self.live_reading
            if reading is None or not reading.is_live:
                raise PlannerError(
                    f"the arm is not live ({reading.message if reading else 'no live mode'}): nothing to capture"
                )
            self.set_joint_angles(list(reading.theta_deg))

    # ---- rehearsal ---------------------------------------------------------------------------
    def start_attempt(self, trainee: str | None = None) -> None:
        """Rehearsal: hide the truth and the expert's picks again, clear the trainee's picks, start the clock."""
        with self.lock:
            if self.why_not("start_attempt") is not None:
                raise PlannerError(self.why_not("start_attempt"))
            self.rehearsal = True
            self.revealed = False
            self.last_attempt = None
            if trainee is not None:
                self.trainee = trainee
            self.picks.clear()
            self.picks.pick_count = 0
            self.unconfirmed.clear()
            self.attempt_started = time.monotonic()
            self._replan()
            self._changed("picks", "plan", "rehearsal", "steps")

    def score(self, trainee: str | None = None) -> Attempt:
        """Score the trainee's picks as the needle would go (``workflow.score.score_selections``: the
        plan from these picks, the arm set by its LCD on its true base, the miss at the true target
        and entry), store it and reveal the truth."""
        with self.lock:
            if self.why_not("score") is not None:
                raise PlannerError(self.why_not("score"))
            name = (trainee if trainee is not None else self.trainee).strip() or "trainee"
            result = score_selections(
                self.case,
                self.picks.selections(),
                self.calibration,
                time_s=time.monotonic() - self.attempt_started,
                picks=self.picks.pick_count,
            )
            angles = tuple(result.joint_angles_deg)
            attempt = Attempt(
                name,
                self.case.name,
                self.case.title,
                datetime.now(UTC).isoformat(timespec="seconds"),
                result,
                angles,
            )
            self.trainee = name
            self.last_attempt = self.history.add(attempt)
            self.revealed = True
            self._changed("rehearsal")
            return self.last_attempt

    def attempts(self) -> list[Attempt]:
        """The current trainee's attempts on this case, oldest first."""
        return [] if self.history is None else self.history.attempts(self.trainee or "trainee", self.case.name)
