"""The planning session: a thin holder of the viewer's input and of the latest result (no viser).

One ``PlanningSession`` per open case, shared by every browser tab. Its steps are the theatre's
(thesis Chapter 6, Figure 7.2)::

    calibrate -> pick -> plan -> set the arm -> verify

The session holds the targeting's *input* (the clicks, the snap settings, the imaging angles,
the confirmed moves: ``workflow.targeting.TargetingInput``) and the latest *result* of the
pipeline (``workflow.targeting.stages``) on it. An action swaps the input under ``lock`` (a few
microseconds), then computes outside it; each stage's result is published only if no newer input
arrived meanwhile. Everything shown is derived from the current input: the refined picks, the
target views, the unconfirmed moves, the plan and its verdict; a verification is shown only with
the plan it was made for. Listeners (one renderer per server) hear a typed ``Event`` after each
change, never under the lock; the live arm's thread only swaps its reading.

A click is answered at once: the click and its curve in the other image (``Change.CLICK``), then
the snaps (``Change.PICKS``), then the plan (``Change.PLAN``).

What an action may do is asked first: each control is one declaration in ``ACTIONS`` (its label,
its ``why_not`` reason function and its handler); ``why_not(action)`` is None when the action is
possible, else the reason in words (the renderer disables the control and shows the reason as
its hint line). An action that fails keeps its message in ``errors[action]``.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from datetime import UTC, datetime
from enum import StrEnum
from pathlib import Path
from typing import Protocol

import numpy as np
import numpy.typing as npt

from planner3d.arm.description import N_JOINTS, load_arm
from planner3d.errors import PlannerError
from planner3d.io.case import RecordedCase, ViewSelection, load_case
from planner3d.readout.reader import Reading
from planner3d.rehearsal.history import Attempt, AttemptHistory
from planner3d.viewer.uploads import default_copy_folder, write_case_copy
from planner3d.workflow.calibrate import CaseCalibration
from planner3d.workflow.calibration_cache import cached_calibrate_case
from planner3d.workflow.case_plan import label_markers_of, marker_candidates_of, marker_radius_px
from planner3d.workflow.plan import Plan
from planner3d.workflow.score import score_selections
from planner3d.workflow.targeting import (
    CONFIRM_MOVE_PX,
    POINT_KINDS,
    Click,
    RefinedPick,
    SnapMemo,
    TargetingInput,
    TargetingResult,
    Verdict,
    depth_checks,
    marker_snap,
    provisional,
    stages,
)
from planner3d.workflow.verify import Verification, parse_verify, verify_case

__all__ = ["CONFIRM_MOVE_PX", "Verdict", "depth_checks"]

Array = npt.NDArray[np.float64]

STEPS = ("calibrate", "pick", "plan", "set the arm", "verify")
#: A typed imaging angle this many read-out counts or more from the current one must be confirmed.
CONFIRM_ANGLE_COUNTS = 3


class Change(StrEnum):
    """What a change touched (a renderer redraws only those parts)."""

    ALL = "all"
    CLICK = "click"  # a click just received: its pick and its curve (``Event.click``), drawn at once
    PICKS = "picks"
    PLAN = "plan"
    STEPS = "steps"
    PROGRESS = "progress"
    CALIBRATION = "calibration"
    IMAGES = "images"
    ERRORS = "errors"
    MESSAGES = "messages"
    SNAPS = "snaps"
    ANGLES = "angles"
    LIVE = "live"
    REHEARSAL = "rehearsal"
    VERIFICATION = "verification"
    POINTS = "points"
    BEADS = "beads"


@dataclass(frozen=True)
class Event:
    """One change of a session, as its listeners hear it.

    Attributes:
        changes: the parts that changed.
        click: (view, kind) of the click a ``Change.CLICK`` is about, else None.
        by: the tab (``Tab.id``) whose action made it, or None (the server, the live arm).
        summary: one line on what changed, for the other tabs ("" when not worth telling).
    """

    changes: frozenset[Change]
    click: tuple[str, str] | None = None
    by: int | None = None
    summary: str = ""


Listener = Callable[[Event], None]


class TabInputs(Protocol):
    """What a handler may read from the tab that pressed its control."""

    id: int
    kind: str

    def text(self, field: str) -> str | list[str]:
        """A text field's value: ``"trainee"``, ``"angles"`` (five texts), ``"folder"``."""


class ViewerSession(Protocol):
    """What every renderer (``viewer.tab``) asks of a session: the planning session and the
    points mode (``viewer.points``) both provide it."""

    case: RecordedCase
    names: tuple[str, ...]
    errors: dict[str, str]
    messages: dict[str, str]
    snap_curve: bool
    snap_feature: bool
    #: the plan drawn (the points mode has none: None)
    plan: Plan | None
    #: whether a rehearsal's truth is shown (the points mode has no truth: False)
    revealed: bool

    @property
    def kinds(self) -> tuple[str, ...]: ...

    @property
    def picks(self):
        """The picks shown: ``get(view, kind)`` -> a pick with ``point_px``, ``clicked_px``, ``source``,
        ``moved_px``; ``picks()``, ``other(view)``, ``curve(view_to, kind)``; None before picking."""

    @property
    def unconfirmed(self) -> dict[tuple[str, str], str]: ...

    def suggestion_for(self, kind: str):
        """A (view, match) suggestion for ``kind``, or None."""

    def subscribe(self, listener: Listener) -> None: ...

    def run(self, action: str, function: Callable[[], object], by: int | None = None) -> object | None: ...

    def why_not(self, action: str, kind: str | None = None) -> str | None: ...

    def step(self) -> int: ...

    def next_instruction(self, kind: str | None = None) -> str: ...

    def pick(self, view: str, kind: str, pixel_px: npt.ArrayLike, by: int | None = None) -> object: ...

    def prepare_in_background(self) -> None: ...


class Announcer:
    """Listeners, kept errors and messages: the part of a session every renderer relies on (the
    planning session and the points mode each own one)."""

    def __init__(self) -> None:
        self.errors: dict[str, str] = {}
        self.messages: dict[str, str] = {}
        self._listeners: list[Listener] = []
        self._error_steps: dict[str, int] = {}  # the workflow's step each kept error was made at

    def step(self) -> int:
        """Index of the workflow's step now (each session says)."""
        raise NotImplementedError

    def stale_errors(self) -> set[str]:
        """The kept errors made at another step of the workflow than now: their cause is gone
        (a pick refused before targeting, once targeting): not shown."""
        step = self.step()
        return {a for a, at in self._error_steps.items() if a in self.errors and at != step}

    def subscribe(self, listener: Listener) -> None:
        """Call ``listener(event)`` after every change."""
        self._listeners.append(listener)

    def unsubscribe(self, listener: Listener) -> None:
        self._listeners.remove(listener)

    def announce(self, *changes: Change, click: tuple[str, str] | None = None, by=None, summary: str = "") -> None:
        """Tell every listener (never called under a session's lock)."""
        event = Event(frozenset(changes), click, by, summary)
        for listener in list(self._listeners):
            listener(event)

    def run(self, action: str, function: Callable[[], object], by: int | None = None) -> object | None:
        """Run a control's action: its error (a PlannerError) is kept under ``errors[action]`` and
        announced instead of raised; success clears it. Returns the action's result (None on error)."""
        try:
            result = function()
        except PlannerError as exc:
            self.errors[action] = str(exc)
            self._error_steps[action] = self.step()
            self.announce(Change.ERRORS, by=by)
            return None
        if self.errors.pop(action, None) is not None:
            self.announce(Change.ERRORS, by=by)
        return result


@dataclass(frozen=True)
class Action:
    """One control of the panel: its label, why it is not possible now, and what it does.

    Attributes:
        name: the key of ``errors`` and of ``why_not``.
        label: the button's text.
        why_not: (session, kind) -> None if possible, else the reason in words.
        handler: (session, the tab that pressed it) -> the session's method called with the tab's values.
        folder: the panel's section it sits in.
    """

    name: str
    label: str
    why_not: Callable[[PlanningSession, str | None], str | None]
    handler: Callable[[PlanningSession, TabInputs], object]
    folder: str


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


class Board:
    """The picks of one targeting result as the renderers read them (no state of its own).

    Args:
        result: the pipeline's result (possibly a click's provisional one).
        pick_count: how many picks the attempt has made.
    """

    def __init__(self, result: TargetingResult, pick_count: int = 0) -> None:
        self.result = result
        self.pick_count = pick_count
        self.views = result.input.calibration.views
        self.curve_views = result.curve_views or dict(self.views)
        self.kinds = result.input.kinds
        self._curves: dict[tuple, Array | None] = {}
        self._points: dict[str, Array] | None = None

    def get(self, view: str, kind: str) -> RefinedPick | None:
        return self.result.picks.get((view, kind))

    def other(self, view: str) -> str:
        a, b = self.views
        return b if view == a else a

    def picks(self) -> tuple[RefinedPick, ...]:
        """Every current pick, views then kinds in order."""
        return tuple(p for v in self.views for k in self.kinds if (p := self.get(v, k)) is not None)

    def complete(self) -> bool:
        return all(self.get(v, k) is not None for v in self.views for k in self.kinds)

    def curve(self, view_to: str, kind: str, samples: int = 200) -> Array | None:
        """The epipolar curve (M, 2) in ``view_to``'s raw image of the other view's pick of ``kind``."""
        key = (view_to, kind, samples)
        if key not in self._curves:
            self._curves[key] = replace(self.result, curve_views=self.curve_views).curve(view_to, kind, samples)
        return self._curves[key]

    def triangulated_all(self) -> dict[str, Array]:
        """kind -> world point (3,) mm of every kind picked in both views (calibrated views)."""
        from planner3d.geometry.stereo import triangulate_raw

        if self._points is None:
            v1, v2 = self.views
            kinds = [k for k in self.kinds if self.get(v1, k) is not None and self.get(v2, k) is not None]
            self._points = {}
            if kinds:
                x1 = np.array([self.get(v1, k).point_px for k in kinds])
                x2 = np.array([self.get(v2, k).point_px for k in kinds])
                self._points = dict(zip(kinds, triangulate_raw(self.views[v1], self.views[v2], x1, x2)))
        return self._points

    def triangulated(self, kind: str) -> Array | None:
        return self.triangulated_all().get(kind)

    def covariance(self, kind: str, sigma_px: float) -> Array | None:
        """The triangulated point's covariance (3, 3) mm² for a pick noise ``sigma_px``, or None."""
        from planner3d.geometry.stereo import triangulation_covariance_raw

        X = self.triangulated(kind)
        if X is None:
            return None
        v1, v2 = self.views
        return triangulation_covariance_raw(self.views[v1], self.views[v2], X[np.newaxis], sigma_px)[0]

    def selections(self) -> dict[str, ViewSelection]:
        """The picks as a case's ``selections``: the clicks as made (``planner3d plan`` snaps them as
        the viewer did), a curve-snapped point where the curve put it."""
        out = {}
        for view in self.views:
            px = {}
            for k in self.kinds:
                p = self.get(view, k)
                if p is not None:
                    px[k] = p.at_px if p.source in ("curve", "measured") else p.clicked_px
            markers = {m: px[m] for m in self.result.input.markers.ids if m in px}
            out[view] = ViewSelection(markers, px.get("entry"), px.get("target"))
        return out


class PlanningSession(Announcer):
    """One case's planning, from calibration to verification (module docstring).

    Args:
        case: the loaded case.
        history_path: the rehearsal database (default: the user's data folder); only opened for a
            case with ground truth.
        rehearsal: start in rehearsal mode (expert picks hidden) if the case has ground truth.
    """

    def __init__(self, case: RecordedCase, *, history_path: str | Path | None = None, rehearsal: bool = False) -> None:
        super().__init__()
        self.lock = threading.Lock()  # guards the swaps of input and result; never held while computing
        self.case = case
        self.arm = load_arm(case.arm_path())
        self.markers = case.load_wrist_markers()
        self.names = tuple(v.name for v in case.views)
        self.calibration_images = images_of(case, "calibration")
        self.target_images = images_of(case, "target")
        self.calibration: CaseCalibration | None = None
        self.progress: tuple[str, float] | None = None
        # the input (swapped whole under the lock)
        self.targeting_on = False
        self.clicks: tuple[Click, ...] = ()
        self.confirmed: frozenset[tuple[str, str, tuple[float, float]]] = frozenset()
        self._history: list[tuple[tuple[Click, ...], frozenset]] = []
        self._order = 0
        self.pick_count = 0
        self.theta_imaging = np.array(
            case.joint_angles_deg if case.joint_angles_deg is not None else np.zeros(N_JOINTS), dtype=np.float64
        )
        self.pending_angles: Array | None = None  # typed angles far from the current ones, to confirm
        self.snap_curve = True
        self.snap_feature = True
        self.version = 0
        # the latest result of the current input (None: not targeting)
        self.result: TargetingResult | None = None
        self._verification: tuple[Verification, object] | None = None  # (verification, the plan it was made for)
        # A trainee's copy (ground truth, no picks) opens in rehearsal mode.
        self.rehearsal = case.ground_truth is not None and (rehearsal or not case.selections)
        self.expert_selections = expert_selections(case)
        self.history = AttemptHistory(history_path) if case.ground_truth is not None else None
        self.revealed = False
        self.last_attempt: Attempt | None = None
        self.trainee = ""
        self.attempt_started = time.monotonic()
        self.verify_block = parse_verify(case)
        self.live_reading: Reading | None = None
        self.live_step_deg: Array | None = None
        self._suggestions: dict[str, tuple[object, object]] = {}
        # What Proceed needs and calibration does not (the marker candidates, the recorded picks'
        # snaps) is prepared in the background once the first tab shows the images.
        self.memo = SnapMemo()
        self.candidates: dict[str, Array] = {}
        self._prepare_error: PlannerError | None = None
        self._prepared = threading.Thread(target=self._prepare_targeting, name="prepare-targeting", daemon=True)

    # ---- what the renderers read (all derived from the current result) ------------------------
    @property
    def kinds(self) -> tuple[str, ...]:
        return (*POINT_KINDS, *self.markers.ids)

    @property
    def picks(self) -> Board | None:
        """The current picks (None: not targeting yet)."""
        with self.lock:  # the count and the result of one input (a click swaps both under the lock)
            result, count = self.result, self.pick_count
        return None if result is None or not self.targeting_on else Board(result, count)

    @property
    def plan(self) -> Plan | None:
        result = self.result
        return None if result is None else result.plan

    @property
    def plan_error(self) -> str:
        result = self.result
        return "" if result is None else result.plan_error

    @property
    def unconfirmed(self) -> dict[tuple[str, str], str]:
        result = self.result
        return {} if result is None else dict(result.unconfirmed)

    @property
    def target_views(self):
        result = self.result
        return None if result is None else result.target_views

    @property
    def marker_candidates(self) -> dict[str, Array]:
        return self.candidates

    @property
    def verification(self) -> Verification | None:
        """The verification of the current plan (none once the plan changed)."""
        held = self._verification
        return held[0] if held is not None and held[1] is self.plan and self.plan is not None else None

    # ---- what is possible --------------------------------------------------------------------
    def why_not(self, action: str | Action, kind: str | None = None) -> str | None:
        """None if ``action`` is possible now (for pick kind ``kind`` where it matters), else why not, in words."""
        name = action.name if isinstance(action, Action) else action
        declared = ACTION_BY_NAME.get(name)
        if declared is None:
            raise PlannerError(f"unknown action {name!r}")
        return declared.why_not(self, kind)

    def step(self) -> int:
        """Index in ``STEPS`` of the step the workflow is at."""
        if self.calibration is None or not self.calibration.accepted:
            return 0
        picks = self.picks
        if picks is None or not picks.complete():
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
            return (
                "The calibration failed the thesis's error report (see Calibration): re-take or upload the calibration "
                "images."
            )
        picks = self.picks
        if picks is None:
            return "Calibration passed. Press **Proceed** to open the two target images."
        unconfirmed = self.unconfirmed
        if unconfirmed:
            (view, k), why = next(iter(unconfirmed.items()))
            return f"Check the **{k}** pick in {view}: {why}. Confirm it or click it again."
        missing = self.missing_picks()
        if missing:
            views = [n for n in self.names if picks.get(n, kind) is None] if kind else []
            if kind and views:
                other = picks.other(views[0])
                hint = ""
                if picks.get(other, kind) is not None:
                    tv = self.target_views
                    hint = " on its epipolar curve" + (f", {tv.describe()}" if tv is not None else "")
                return f"Click the **{kind}** in the **{views[0]}** image{hint}. Still to pick: {', '.join(missing)}."
            return f"Choose a point to pick. Still to pick: {', '.join(missing)}."
        verdict = self.verdict()
        if verdict.status == "check picks":
            return "**Check the picks:** " + "; ".join(verdict.reasons)
        if verdict.status == "no plan":
            return "No plan yet" + (f": {verdict.reasons[0]}" if verdict.reasons else " (planning…)")
        if verdict.status != "reachable":
            return "The plan is **not reachable**: " + "; ".join(verdict.reasons)
        plan = self.plan
        dial = " · ".join(f"θ{i + 1} {v:.{d}f}" for i, (v, d) in enumerate(zip(dial_angles_deg(plan), self.digits())))
        text = f"Set the arm: {dial}; insertion depth {plan.insertion_depth_mm:.1f} mm."
        if self.verify_block is not None:
            text += (
                " Then take the verify pair and press **Verify**."
                if self.verification is None
                else " Verified: see Plan."
            )
        return text

    def missing_picks(self) -> list[str]:
        """Labels ('M2 in 20deg', 'entry', ...) of what is not picked yet."""
        picks = self.picks
        out = []
        for k in self.kinds:
            absent = [n for n in self.names if picks is None or picks.get(n, k) is None]
            if len(absent) == 2:
                out.append(k)
            elif absent:
                out.append(f"{k} in {absent[0]}")
        return out

    def verdict(self) -> Verdict:
        """The plan panel's verdict (``workflow.targeting.verdict_of``): never "reachable" while a
        pick is unconfirmed or a plausibility check fails."""
        result = self.result
        if result is None or result.verdict is None:
            return Verdict("no plan", (result.plan_error,) if result is not None and result.plan_error else ())
        return result.verdict

    def settable(self) -> bool:
        """Whether the screen may show the plan's angles as angles to set (issue 19 item 1)."""
        return self.plan is not None and self.verdict().settable

    def digits(self) -> list[int]:
        """Decimals per joint: as many as the read-out step shows."""
        return [max(0, int(np.ceil(-np.log10(s)))) for s in self.case.joint_step_deg]

    # ---- the input and the computation ---------------------------------------------------------
    def _input(self) -> TargetingInput | None:
        """The pipeline's input now (under the lock), or None when not targeting."""
        if not self.targeting_on or self.calibration is None:
            return None
        return TargetingInput(
            self.case,
            self.calibration,
            self.target_images,
            self.candidates,
            self.arm,
            self.markers,
            self.clicks,
            tuple(float(v) for v in self.theta_imaging),
            snap_points=self.snap_feature,
            snap_curve=self.snap_curve,
            confirmed=frozenset((v, k) for v, k, px in self.confirmed if self._click_px(v, k) == px),
            marker_radius_px=self._marker_radius(),
        )

    def _click_px(self, view: str, kind: str) -> tuple[float, float] | None:
        c = next((c for c in self.clicks if c.view == view and c.kind == kind), None)
        return None if c is None else c.px

    def _marker_radius(self) -> tuple[float, float]:
        return marker_radius_px(self.case, self.markers)

    def _swap(
        self,
        change: Callable[[], None],
        *changes: Change,
        by: int | None = None,
        summary: str = "",
        click: tuple[str, str] | None = None,
    ) -> None:
        """Change the input (``change`` runs under the lock), announce it, then recompute outside
        the lock; each stage's result is published only if no newer input arrived meanwhile."""
        with self.lock:
            change()
            self.version += 1
            version, inp = self.version, self._input()
            self.result = None if inp is None else provisional(inp, self.result)  # the clicks shown at once
        if click is not None:
            self.announce(Change.CLICK, click=click, by=by, summary=summary)
        if changes:
            self.announce(*changes, by=by, summary=summary)
        self._compute(version, inp, by)

    def _compute(self, version: int, inp: TargetingInput | None, by: int | None = None) -> None:
        if inp is None:
            with self.lock:
                if self.version == version:
                    self.result = None
            self.announce(Change.PICKS, Change.PLAN, Change.STEPS, by=by)
            return
        for result in stages(inp, self.memo):
            if result.stage not in ("curves", "plan"):
                continue
            with self.lock:
                if self.version != version:
                    return  # a newer input: its own computation publishes
                self.result = result
            if result.stage == "curves":
                self.announce(Change.PICKS, by=by)
            else:
                self.announce(Change.PICKS, Change.PLAN, Change.STEPS, by=by)

    def _push(self) -> None:
        """The input's clicks before a change, for ``undo`` (under the lock)."""
        self._history.append((self.clicks, self.confirmed))
        del self._history[:-200]

    def _set_click(self, view: str, kind: str, px, measured: str | None = None) -> None:
        """One click replaced (under the lock)."""
        self._order += 1
        new = Click(view, kind, (float(px[0]), float(px[1])), self._order, measured)
        self.clicks = tuple(c for c in self.clicks if (c.view, c.kind) != (view, kind)) + (new,)

    def _drop_click(self, view: str, kind: str) -> None:
        self.clicks = tuple(c for c in self.clicks if (c.view, c.kind) != (view, kind))

    # ---- 1. calibration ----------------------------------------------------------------------
    def calibrate(self) -> CaseCalibration:
        """``cached_calibrate_case`` with progress announced; then the report (and Proceed if it passed)."""
        with self.lock:
            if self.progress is not None:
                raise PlannerError("calibration is already running")
            self.progress = ("detecting spheres", 0.0)
        self.prepare_in_background()
        self.announce(Change.PROGRESS)

        def progress(stage: str, fraction: float) -> None:
            with self.lock:
                self.progress = (stage, float(np.clip(fraction, 0.0, 1.0)))
            self.announce(Change.PROGRESS)

        try:
            calibration = cached_calibrate_case(self.case, progress=progress)
        except BaseException:
            with self.lock:
                self.progress = None
            raise

        def done() -> None:
            self.progress = None
            self.calibration = calibration

        self._swap(done, Change.CALIBRATION, Change.PROGRESS, Change.STEPS)
        return calibration

    def upload_calibration_image(self, view: str, image: np.ndarray, by: int | None = None) -> None:
        """Use an uploaded calibration image for ``view``: written as a new case (the open one is
        not touched); everything derived from the old calibration goes (picks, plan, verification)."""
        from planner3d.viewer.uploads import case_with_calibration_image

        case = case_with_calibration_image(self.case, view, image)

        def change() -> None:
            self.case = case
            self.calibration_images = images_of(case, "calibration")
            self.calibration = None
            self.targeting_on = False
            self.clicks, self.confirmed, self._history = (), frozenset(), []
            self._verification = None

        self._swap(
            change,
            Change.CALIBRATION,
            Change.IMAGES,
            Change.PICKS,
            Change.PLAN,
            Change.STEPS,
            by=by,
            summary=f"a new {view} calibration image was uploaded: calibrate again",
        )

    def _prepare_targeting(self) -> None:
        """Marker candidates of both target images and the snaps of the recorded picks (background thread)."""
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
            with self.lock:
                self._prepare_error = exc
            return
        with self.lock:
            self.candidates = candidates
        from planner3d.workflow.targeting import refine_view

        clicks = recorded_clicks(self.case)
        for n in self.names:  # remembered: Proceed then only assembles (the snaps need no calibration)
            mine = {c.kind: c for c in clicks if c.view == n}
            refine_view(
                n, self.target_images[n], candidates[n], mine, self.markers.ids, True, self._marker_radius(), self.memo
            )

    def prepare_in_background(self) -> None:
        """Start preparing targeting (marker candidates, the recorded picks' snaps) if not started yet."""
        with self.lock:
            if self._prepared.ident is None:
                self._prepared.start()

    def proceed(self, by: int | None = None) -> Board:
        """To targeting: the marker candidates, the case's picks (unless rehearsing), the plan."""
        reason = self.why_not("proceed")
        if reason is not None:
            raise PlannerError(reason)
        with self.lock:
            self.progress = ("finding the wrist-marker candidates", 0.1)
        self.announce(Change.PROGRESS)
        self.prepare_in_background()
        self._prepared.join()
        try:
            if self._prepare_error is not None:
                raise self._prepare_error

            def change() -> None:
                self.targeting_on = True
                self.clicks = recorded_clicks(self.case) if self.case.selections and not self.rehearsal else ()
                self._order = len(self.clicks)
                self.confirmed, self._history, self.pick_count = frozenset(), [], 0
                self._verification = None
                self.attempt_started = time.monotonic()
                self.progress = None

            self._swap(change, Change.IMAGES, Change.PICKS, Change.PROGRESS, Change.STEPS, by=by)
        finally:
            if self.progress is not None:
                with self.lock:
                    self.progress = None
                self.announce(Change.PROGRESS)
        return self.picks

    # ---- 2. targeting ------------------------------------------------------------------------
    def pick(self, view: str, kind: str, pixel_px: npt.ArrayLike, by: int | None = None) -> RefinedPick | None:
        """A click at a raw pixel: announced at once with its curve, then snapped and planned.

        A wrist-marker click on a dot another marker label holds swaps the two labels in that view
        (the one-click correction of an auto-labelling). A pick moved by the snaps by more than
        ``CONFIRM_MOVE_PX`` waits for confirmation (``confirm``); until then the plan says "check picks".
        """
        if not self.targeting_on:
            raise PlannerError("calibrate and proceed to targeting before picking")
        if view not in self.names:
            raise PlannerError(f"unknown view {view!r} (views: {', '.join(self.names)})")
        if kind not in self.kinds:
            raise PlannerError(f"unknown pick kind {kind!r} (expected one of {', '.join(self.kinds)})")
        px = np.asarray(pixel_px, dtype=np.float64).reshape(2)
        if not np.all(np.isfinite(px)):
            raise PlannerError(f"the click at {px} is not on the image")
        swap_with = self._marker_on_another_label(view, kind, px)

        def change() -> None:
            self._push()
            before = self._click_px(view, kind)
            self._set_click(view, kind, px)
            if swap_with is not None:
                if before is None:
                    self._drop_click(view, swap_with)
                else:
                    self._set_click(view, swap_with, before)
            self.pick_count += 1

        self._swap(change, by=by, click=(view, kind), summary=f"{kind} picked in {view}")
        picks = self.picks
        return None if picks is None else picks.get(view, kind)

    def _marker_on_another_label(self, view: str, kind: str, px: Array) -> str | None:
        """The marker whose dot a marker click of ``kind`` lands on (its snap within 1 px of it), or None."""
        result = self.result
        if kind not in self.markers.ids or result is None or view not in self.candidates:
            return None
        snapped = self.memo.get(
            ("marker", view, (float(px[0]), float(px[1]))),
            lambda: marker_snap(self.target_images[view], self.candidates[view], px, self._marker_radius()),
        )
        for other in self.markers.ids:
            held = result.picks.get((view, other))
            if other != kind and held is not None and np.hypot(*np.subtract(held.point_px, snapped.point_px)) < 1.0:
                return other
        return None

    def confirm(self, view: str | None = None, kind: str | None = None, by: int | None = None) -> None:
        """Accept a moved pick where the snaps put it (default: every unconfirmed pick)."""
        keys = [k for k in self.unconfirmed if (view is None or k[0] == view) and (kind is None or k[1] == kind)]
        if not keys:
            raise PlannerError("no moved pick to confirm")

        def change() -> None:
            self._push()
            self.confirmed = self.confirmed | {(v, k, self._click_px(v, k)) for v, k in keys}

        self._swap(change, Change.PICKS, Change.STEPS, by=by, summary="moved picks confirmed")

    def keep_as_clicked(self, view: str, kind: str, by: int | None = None) -> None:
        """Refuse the snaps of a moved pick: the point stays where it was clicked."""
        px = self._click_px(view, kind)
        if px is None:
            raise PlannerError(f"{kind} is not picked in {view}")

        def change() -> None:
            self._push()
            self._set_click(view, kind, px, measured="clicked")

        self._swap(change, Change.PICKS, Change.STEPS, by=by, summary=f"{kind} in {view} kept as clicked")

    def suggestion_for(self, kind: str):
        """The patch-match suggestion (view, CurveMatch) for ``kind`` where it is picked in one view only, or None."""
        from planner3d.detection.epipolar_match import PATCH_RADIUS_PX, match_along_curve

        picks = self.picks
        if picks is None:
            return None
        cached = self._suggestions.get(kind)
        if cached is not None and cached[0] is picks.result:
            return cached[1]
        found = None
        for n in self.names:
            source = picks.get(picks.other(n), kind)
            if picks.get(n, kind) is None and source is not None:
                curve = picks.curve(n, kind)
                if curve is not None and len(curve):
                    try:
                        match = match_along_curve(
                            self.target_images[source.view],
                            np.array(source.point_px),
                            self.target_images[n],
                            curve,
                            PATCH_RADIUS_PX,
                        )
                    except PlannerError:
                        match = None
                    found = None if match is None else (n, match)
                break
        self._suggestions[kind] = (picks.result, found)
        return found

    def accept_suggestion(self, kind: str, by: int | None = None) -> None:
        """Take the patch-match suggestion as a click in the view that lacks ``kind`` (then snapped as a click)."""
        reason = self.why_not("accept_suggestion", kind)
        if reason is not None:
            raise PlannerError(reason)
        view, match = self.suggestion_for(kind)
        self.pick(view, kind, match.point_px, by=by)

    def label_markers(self, by: int | None = None) -> None:
        """Find and label M1-M4 in both target images as the planner does (``workflow.case_plan.label_markers_of``:
        a marker the detector missed is recovered where the other three put it)."""
        reason = self.why_not("auto_label")
        if reason is not None:
            raise PlannerError(reason)
        labelling = label_markers_of(
            self.case, self.calibration.views, self.target_images, self.candidates, self.markers
        )

        def change() -> None:
            self._push()
            for n in self.names:
                for marker_id, px in labelling.pixels[n].items():
                    self._set_click(n, marker_id, px, measured="marker")  # the detector's measured centre
                    self.pick_count += 1

        self._swap(change, Change.PICKS, Change.STEPS, by=by, summary="wrist markers auto-labelled")

    def undo(self, by: int | None = None) -> None:
        if not self._history:
            raise PlannerError("nothing to undo")

        def change() -> None:
            if self._history:
                self.clicks, self.confirmed = self._history.pop()

        self._swap(change, Change.PICKS, Change.STEPS, by=by, summary="a pick was undone")

    def remove(self, kind: str, by: int | None = None) -> None:
        """Delete ``kind``'s picks in both views."""
        reason = self.why_not("remove", kind)
        if reason is not None:
            raise PlannerError(reason)

        def change() -> None:
            self._push()
            for n in self.names:
                self._drop_click(n, kind)

        self._swap(change, Change.PICKS, Change.STEPS, by=by, summary=f"{kind} removed")

    def set_snaps(self, curve: bool, feature: bool, by: int | None = None) -> None:
        """Switch the curve snap and the entry/target feature snap (every pick is redone with the new
        setting; wrist-marker clicks always take their blob's centre, as ``planner3d plan`` does)."""

        def change() -> None:
            self.snap_curve, self.snap_feature = bool(curve), bool(feature)

        self._swap(change, Change.SNAPS, Change.PICKS, by=by, summary="snap settings changed")

    def set_joint_angles(self, values: Sequence[object], by: int | None = None, confirmed: bool = False) -> None:
        """The imaging-time joint angles (typed text or numbers), refused whole if any is wrong; re-plans.

        The images cannot reveal a mistyped angle (issue 19 item 2): a change of any angle by more
        than ``CONFIRM_ANGLE_COUNTS`` read-out counts is kept pending and refused with the old and
        the new value, until ``confirm_angles`` (or ``confirmed``: a reading of the live arm).
        """
        theta = parse_joint_angles(values, self.arm.joint_limits_deg)
        changes = angle_changes(self.theta_imaging, theta, np.asarray(self.case.joint_step_deg), self.digits())
        if changes and not confirmed:
            with self.lock:
                self.pending_angles = theta
            self.announce(Change.ANGLES, by=by)
            raise PlannerError(
                "check the imaging angles: " + "; ".join(changes) + " — press **Confirm new angles** to plan with them"
            )

        def change() -> None:
            self.theta_imaging = theta
            self.pending_angles = None
            self.case = replace(self.case, joint_angles_deg=tuple(float(v) for v in theta))

        self._swap(change, Change.ANGLES, by=by, summary="the imaging angles were changed")

    def confirm_angles(self, by: int | None = None) -> None:
        """Plan with the pending imaging angles (``set_joint_angles`` kept them for confirmation)."""
        pending = self.pending_angles
        if pending is None:
            raise PlannerError("no changed angles to confirm")
        self.errors.pop("angles", None)
        self.set_joint_angles(list(pending), by=by, confirmed=True)

    def save_case(self, folder: str | Path | None = None, by: int | None = None) -> RecordedCase:
        """Write the current picks and imaging-time angles as a new case (the open one is not touched)."""
        if self.why_not("save") is not None:
            raise PlannerError(self.why_not("save"))
        angles = tuple(float(v) for v in self.theta_imaging)
        target = folder or default_copy_folder(self.case, "planned")
        saved = write_case_copy(self.case, target, selections=self.picks.selections(), joint_angles_deg=angles)
        self.messages["save"] = f"saved as `{saved.folder}`"
        self.announce(Change.MESSAGES, by=by)
        return saved

    # ---- 3. verify ---------------------------------------------------------------------------
    def verify(self, by: int | None = None) -> Verification:
        """The verification round (``verify_case``): the needle as set, from the verify images."""
        if self.why_not("verify") is not None:
            raise PlannerError(self.why_not("verify"))
        plan = self.plan
        verification = verify_case(self.case, self.calibration, plan, block=self.verify_block)
        with self.lock:
            self._verification = (verification, plan)
        self.announce(Change.VERIFICATION, Change.STEPS, by=by, summary="verified")
        return verification

    # ---- live arm ----------------------------------------------------------------------------
    def live_update(self, reading: Reading) -> None:
        """One reading from the live arm's thread (a swap under the lock; it never waits on a computation)."""
        with self.lock:
            became_live = reading.is_live != (self.live_reading is not None and self.live_reading.is_live)
            self.live_reading = reading
        self.announce(Change.LIVE, *((Change.STEPS,) if became_live else ()))

    def capture_imaging_angles(self, by: int | None = None) -> None:
        """Take the live arm's angles as the imaging-time angles (the arm must be live)."""
        reading = self.live_reading
        if reading is None or not reading.is_live:
            raise PlannerError(
                f"the arm is not live ({reading.message if reading else 'no live mode'}): nothing to capture"
            )
        self.set_joint_angles(list(reading.theta_deg), by=by, confirmed=True)  # read, not typed

    # ---- rehearsal ---------------------------------------------------------------------------
    def start_attempt(self, trainee: str | None = None, by: int | None = None) -> None:
        """Rehearsal: hide the truth and the expert's picks again, clear the trainee's picks, start the clock."""
        if self.why_not("start_attempt") is not None:
            raise PlannerError(self.why_not("start_attempt"))

        def change() -> None:
            self.rehearsal, self.revealed, self.last_attempt = True, False, None
            if trainee is not None:
                self.trainee = trainee
            self._push()
            self.clicks, self.confirmed, self.pick_count = (), frozenset(), 0
            self.attempt_started = time.monotonic()

        self._swap(change, Change.PICKS, Change.REHEARSAL, Change.STEPS, by=by, summary="a new attempt was started")

    def score(self, trainee: str | None = None, by: int | None = None) -> Attempt:
        """Score the trainee's picks as the needle would go (``workflow.score.score_selections`` on
        the plan shown: the arm set by its LCD on its true base, the miss at the true target and
        entry), store it and reveal the truth."""
        if self.why_not("score") is not None:
            raise PlannerError(self.why_not("score"))
        picks, plan = self.picks, self.plan
        name = (trainee if trainee is not None else self.trainee).strip() or "trainee"
        result = score_selections(
            self.case,
            picks.selections(),
            self.calibration,
            time_s=time.monotonic() - self.attempt_started,
            picks=self.pick_count,
            plan=plan,
        )
        attempt = Attempt(
            name,
            self.case.name,
            self.case.title,
            datetime.now(UTC).isoformat(timespec="seconds"),
            result,
            tuple(result.joint_angles_deg),
        )
        with self.lock:
            self.trainee = name
            self.last_attempt = self.history.add(attempt)
            self.revealed = True
        self.announce(Change.REHEARSAL, by=by, summary=f"{name}'s attempt was scored")
        return self.last_attempt

    def attempts(self) -> list[Attempt]:
        """The current trainee's attempts on this case, oldest first."""
        return [] if self.history is None else self.history.attempts(self.trainee or "trainee", self.case.name)


def angle_changes(before_deg: Array, after_deg: Array, step_deg: Array, digits: list[int]) -> list[str]:
    """'θ1 47.8° -> 0.0° (185 counts)' for each joint whose angle moves by more than
    ``CONFIRM_ANGLE_COUNTS`` read-out counts (shapes (5,))."""
    counts = np.abs(np.asarray(after_deg) - np.asarray(before_deg)) / np.asarray(step_deg)
    return [
        f"θ{i + 1} {before_deg[i]:.{digits[i]}f}° -> {after_deg[i]:.{digits[i]}f}° ({counts[i]:.0f} counts)"
        for i in range(len(counts))
        if counts[i] > CONFIRM_ANGLE_COUNTS
    ]


def recorded_clicks(case: RecordedCase) -> tuple[Click, ...]:
    """The case's recorded picks as the pipeline's clicks, in the order ``planner3d plan`` reads them."""
    out, order = [], 0
    for n, selection in (case.selections or {}).items():
        points = {k: getattr(selection, k) for k in POINT_KINDS if getattr(selection, k) is not None}
        for kind, px in {**dict(selection.wrist_markers), **points}.items():
            order += 1
            out.append(Click(n, kind, (float(px[0]), float(px[1])), order, curve_snap=False))
    return tuple(out)


# ---- the controls: one declaration each -------------------------------------------------------
def _targeting_first(s: PlanningSession) -> str | None:
    return None if s.targeting_on else "calibrate and proceed to targeting first"


def _why_not_proceed(s: PlanningSession, kind) -> str | None:
    if s.calibration is None:
        return "calibrate first"
    if not s.calibration.accepted:
        return "the calibration failed the error report: re-take the calibration images"
    if len(s.target_images) != 2:
        return "the case has no target images (a calibration-only case)"
    return "already targeting" if s.targeting_on else None


def _why_not_auto_label(s: PlanningSession, kind) -> str | None:
    if all(len(s.candidates.get(n, ())) for n in s.names):
        return None
    return "no marker candidates found in the target images"


def _why_not_suggestion(s: PlanningSession, kind) -> str | None:
    if kind is not None and s.suggestion_for(kind) is not None:
        return None
    return f"no suggestion for {kind}: pick it in one image first"


def _why_not_remove(s: PlanningSession, kind) -> str | None:
    picks = s.picks
    return None if kind is not None and any(picks.get(n, kind) for n in s.names) else f"{kind} is not picked"


def _why_not_capture(s: PlanningSession, kind) -> str | None:
    return None if s.live_reading is not None and s.live_reading.is_live else "the arm is not live"


def _why_not_verify(s: PlanningSession, kind) -> str | None:
    if s.verify_block is None:
        return "the case has no verify images"
    return None if s.plan is not None else "make a plan first"


def _why_not_rehearse(s: PlanningSession, kind) -> str | None:
    return None if s.history is not None else "the case has no ground truth: no rehearsal"


def _why_not_score(s: PlanningSession, kind) -> str | None:
    if s.history is None:
        return "the case has no ground truth: no rehearsal"
    if not s.picks.complete():
        return (
            "pick the four wrist markers, the entry and the target in both images first (the score is the plan's "
            "needle)"
        )
    return None


def _after_targeting(why: Callable[[PlanningSession, str | None], str | None]):
    """``why`` once targeting, else "proceed first"."""
    return lambda s, kind: _targeting_first(s) or why(s, kind)


ACTIONS: tuple[Action, ...] = (
    Action(
        "calibrate",
        "Calibrate",
        lambda s, kind: "calibrating…" if s.progress is not None else None,
        lambda s, tab: s.calibrate(),
        "1 · Calibrate",
    ),
    Action("proceed", "Proceed to targeting", _why_not_proceed, lambda s, tab: s.proceed(by=tab.id), "1 · Calibrate"),
    Action("pick", "Pick", _after_targeting(lambda s, kind: None), lambda s, tab: None, "2 · Pick"),
    Action(
        "auto_label",
        "Auto-label wrist markers",
        _after_targeting(_why_not_auto_label),
        lambda s, tab: s.label_markers(by=tab.id),
        "2 · Pick",
    ),
    Action(
        "accept_suggestion",
        "Accept suggestion",
        _after_targeting(_why_not_suggestion),
        lambda s, tab: s.accept_suggestion(tab.kind, by=tab.id),
        "2 · Pick",
    ),
    Action(
        "confirm",
        "Confirm moved picks",
        _after_targeting(lambda s, kind: None if s.unconfirmed else "no moved pick to confirm"),
        lambda s, tab: s.confirm(by=tab.id),
        "2 · Pick",
    ),
    Action(
        "undo",
        "Undo",
        _after_targeting(lambda s, kind: None if s._history else "nothing to undo"),
        lambda s, tab: s.undo(by=tab.id),
        "2 · Pick",
    ),
    Action(
        "remove",
        "Remove selected pick",
        _after_targeting(_why_not_remove),
        lambda s, tab: s.remove(tab.kind, by=tab.id),
        "2 · Pick",
    ),
    Action(
        "angles",
        "Submit angles",
        _after_targeting(lambda s, kind: None),
        lambda s, tab: s.set_joint_angles(tab.text("angles"), by=tab.id),
        "2 · Pick",
    ),
    Action(
        "confirm_angles",
        "Confirm new angles",
        _after_targeting(lambda s, kind: None if s.pending_angles is not None else "no changed angles to confirm"),
        lambda s, tab: s.confirm_angles(by=tab.id),
        "2 · Pick",
    ),
    Action(
        "capture",
        "Take angles from the live arm",
        _after_targeting(_why_not_capture),
        lambda s, tab: s.capture_imaging_angles(by=tab.id),
        "2 · Pick",
    ),
    Action(
        "save",
        "Save picks and angles as a new case",
        _after_targeting(lambda s, kind: None if s.picks.picks() else "nothing picked yet"),
        lambda s, tab: s.save_case(by=tab.id),
        "2 · Pick",
    ),
    Action(
        "verify",
        "Verify (verify images)",
        _after_targeting(_why_not_verify),
        lambda s, tab: s.verify(by=tab.id),
        "5 · Verify",
    ),
    Action(
        "start_attempt",
        "Start attempt",
        _after_targeting(_why_not_rehearse),
        lambda s, tab: s.start_attempt(tab.text("trainee"), by=tab.id),
        "Rehearsal",
    ),
    Action(
        "score",
        "Score attempt",
        _after_targeting(_why_not_score),
        lambda s, tab: s.score(tab.text("trainee"), by=tab.id),
        "Rehearsal",
    ),
)
ACTION_BY_NAME = {a.name: a for a in ACTIONS}
