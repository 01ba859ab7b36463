"""The targeting pipeline: clicks in, plan out (thesis 6.2 and Chapter 5; issue 18.1).

One pure function, ``targeting(TargetingInput) -> TargetingResult``, is what ``planner3d plan``,
the viewer, the rehearsal score, the verification's second round and the target-view curves
run. Its stages, in order (``stages`` yields each result as it is finished, so the viewer can
show the curve first, then the snaps, then the plan):

1. **snaps**: each click refined from its image with the planner's one snap policy: a wrist-marker
   click to the marker blob within 5 px (or the marker the detector missed, measured where it is),
   entry and target of one view snapped together (``detection.snap.snap_entry_target``: two
   washers never merge into one ring); a point already measured (an auto-labelled marker) stays.
2. **views**: once the four markers are measured in both images, the views as the target images
   were taken (``workflow.target_views``: the C-arm's re-positioning undone); the curves and the
   curve snap use them.
3. **curve snap** (optional, the viewer's): a point with no image feature under it, picked after
   its partner in the other view, moved onto the partner's epipolar curve.
4. **plan**: ``workflow.plan.checked_plan`` on the refined picks, and the verdict (a pick moved
   far by the snaps and not confirmed, the plan's flags, an implausible depth: "check picks").

Everything is a frozen record; the memo (``SnapMemo``) only remembers snaps already made (the same
click in the same image snaps the same way).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from planner3d.arm.description import ArmDescription
from planner3d.detection.pick_consistency import swapped_target_images
from planner3d.detection.snap import SnapResult, entry_target_from_singles, snap_pick
from planner3d.errors import PlannerError
from planner3d.geometry.calibration import ViewCalibration
from planner3d.geometry.markers import MarkerSet
from planner3d.geometry.stereo import PICK_SIGMA_PX, epipolar_curve_of_pick, snap_to_epipolar_line
from planner3d.io.case import RecordedCase
from planner3d.workflow.calibrate import CaseCalibration
from planner3d.workflow.detection_cache import cached_measure_clicked_marker, cached_snap_entry_target
from planner3d.workflow.plan import DEFAULT_REGISTRATION, Picks, checked_plan
from planner3d.workflow.target_views import target_views

Array = npt.NDArray[np.float64]

POINT_KINDS = ("entry", "target")
#: A pick the snaps moved farther than this from the click must be confirmed before the plan is settable, px.
CONFIRM_MOVE_PX = 3.0


@dataclass(frozen=True)
class Click:
    """One click of one kind in one view, as made (raw px).

    Attributes:
        view, kind: the view name; ``"entry"``, ``"target"`` or a wrist-marker id.
        px: (x, y) where the user clicked.
        order: when it was made (a larger number is later): a later pick is curve-snapped onto
            an earlier partner's curve, never the other way.
        measured: the image feature this point was already measured on (an auto-labelled
            marker's blob centre), ``"clicked"`` for a point the user keeps as clicked, or None:
            such a point is not snapped again.
        curve_snap: whether the curve snap may move it (a recorded pick: no, as ``planner3d plan``).
    """

    view: str
    kind: str
    px: tuple[float, float]
    order: int = 0
    measured: str | None = None
    curve_snap: bool = True


@dataclass(frozen=True)
class RefinedPick:
    """A pick as the plan uses it: where it came from and how uncertain it is.

    Attributes:
        view, kind, clicked_px: as the click.
        at_px: (x, y) the point used, raw px (``point_px`` as an array).
        source: ``"click"`` (as clicked), the feature it was snapped to (``"marker"``,
            ``"washer"``, ``"blob"``), ``"measured"`` (given measured), ``"kept"`` (kept as
            clicked by the user: no snap) or ``"curve"`` (moved onto the other view's epipolar curve).
        snap: the feature snap's record (None: not feature-snapped).
        curve_distance_px: how far the curve snap moved it, corrected px (0 when not).
        sigma_px: its 1-sigma pixel uncertainty, as the plan's covariance assumes it.
    """

    view: str
    kind: str
    clicked_px: tuple[float, float]
    at_px: tuple[float, float]
    source: str
    snap: SnapResult | None = None
    curve_distance_px: float = 0.0
    sigma_px: float = PICK_SIGMA_PX

    @property
    def point_px(self) -> Array:
        """shape (2,): the point used, raw px."""
        return np.array(self.at_px, dtype=np.float64)

    @property
    def moved_px(self) -> float:
        """How far the point is from the click, px."""
        return float(np.hypot(self.point_px[0] - self.clicked_px[0], self.point_px[1] - self.clicked_px[1]))

    @property
    def feature(self) -> str | None:
        """The image feature the point sits on, or None."""
        if self.source == "measured":
            return self.snap.feature if self.snap is not None else "measured"
        return self.source if self.source not in ("click", "curve", "kept") else None


@dataclass(frozen=True, eq=False)
class TargetingInput:
    """Everything a targeting is made from (nothing else is read).

    Attributes:
        case: the case (gyro offset, read-out step, marker file, arm, calibration's verdict).
        calibration: its calibrated views.
        images: view name -> target image (H, W), raw.
        candidates: view name -> (K, 2) the marker blobs of that view's target image.
        arm, markers: the arm's description and the wrist-marker file.
        clicks: the current click of each (view, kind), at most one each.
        theta_imaging_deg: (5,) the joint angles read at imaging.
        snap_points: snap entry and target to the feature under them.
        snap_curve: move a later pick with no feature onto its partner's epipolar curve.
        confirmed: (view, kind) of moved picks the user accepted where the snaps put them.
        registration: the wrist registration (``workflow.plan.REGISTRATIONS``).
        marker_radius_px: the markers' imaged radius range, to measure a marker the detector
            missed; None: a marker click with no blob stays as clicked.
        detection_cache: the snaps and missed-marker measurements kept in and read from the
            detection cache (``workflow.detection_cache``; ``planner3d plan``), keyed by the
            image's content and the clicks.
    """

    case: RecordedCase
    calibration: CaseCalibration
    images: Mapping[str, np.ndarray]
    candidates: Mapping[str, Array]
    arm: ArmDescription
    markers: MarkerSet
    clicks: tuple[Click, ...] = ()
    theta_imaging_deg: tuple[float, ...] = ()
    snap_points: bool = True
    snap_curve: bool = False
    confirmed: frozenset[tuple[str, str]] = frozenset()
    registration: str = ""
    marker_radius_px: tuple[float, float] | None = None
    detection_cache: bool = False

    @property
    def names(self) -> tuple[str, str]:
        return tuple(self.calibration.views)

    @property
    def kinds(self) -> tuple[str, ...]:
        return (*POINT_KINDS, *self.markers.ids)

    def click(self, view: str, kind: str) -> Click | None:
        return next((c for c in self.clicks if c.view == view and c.kind == kind), None)

    def complete(self) -> bool:
        """Every kind clicked in both views."""
        have = {(c.view, c.kind) for c in self.clicks}
        return all((n, k) in have for n in self.names for k in self.kinds)


@dataclass(frozen=True, eq=False)
class TargetingResult:
    """What a targeting gives, stage by stage (fields of later stages None until they are done).

    Attributes:
        input: what it was made from.
        stage: the last finished stage: ``"snaps"``, ``"views"``, ``"curves"`` or ``"plan"``.
        picks: (view, kind) -> the refined pick.
        target_views: the views as the target images were taken (``workflow.target_views``), or None.
        curve_views: the views the curves use (the target views, else the calibrated views).
        plan: the plan (None: incomplete picks, or ``plan_error``).
        plan_error: why there is no plan, in words ("" when there is one).
        unconfirmed: (view, kind) -> why a moved pick waits for confirmation.
        verdict: the plan's verdict (``Verdict``).
    """

    input: TargetingInput
    stage: str
    picks: dict[tuple[str, str], RefinedPick]
    target_views: object | None = None
    curve_views: dict[str, ViewCalibration] = field(default_factory=dict)
    plan: object | None = None
    plan_error: str = ""
    unconfirmed: dict[tuple[str, str], str] = field(default_factory=dict)
    verdict: Verdict | None = None

    def get(self, view: str, kind: str) -> RefinedPick | None:
        return self.picks.get((view, kind))

    def curve(self, view_to: str, kind: str, samples: int = 200) -> Array | None:
        """The epipolar curve (M, 2) in ``view_to``'s raw image of the other view's pick of ``kind``."""
        names = self.input.names
        source = self.picks.get((names[1 - names.index(view_to)], kind))
        if source is None:
            return None
        views = self.curve_views or self.input.calibration.views
        h, w = self.input.images[view_to].shape[:2]
        return epipolar_curve_of_pick(views[source.view], views[view_to], source.point_px, (w, h), samples)


@dataclass(frozen=True)
class Verdict:
    """What the plan says: ``"no plan"``, ``"check picks"``, ``"not reachable"`` or ``"reachable"``, and why."""

    status: str
    reasons: tuple[str, ...] = ()

    @property
    def settable(self) -> bool:
        """Whether the arm may be set to the plan (everything checked, reachable)."""
        return self.status == "reachable"


class SnapMemo:
    """The snaps already made, keyed by the view, the kind(s) and the click(s): the same click in
    the same image snaps the same way. Not thread-safe by itself: one per session, used by one
    computation at a time, or shared where a lost entry only costs a recomputation."""

    def __init__(self, limit: int = 512) -> None:
        self._entries: dict[tuple, object] = {}
        self._limit = limit

    def get(self, key: tuple, make):
        if key not in self._entries:
            if len(self._entries) >= self._limit:
                self._entries.clear()
            self._entries[key] = make()
        return self._entries[key]


def marker_snap(
    image: np.ndarray,
    candidates: Array,
    click_px: npt.ArrayLike,
    radius_range_px: tuple[float, float] | None,
    cached: bool = False,
) -> SnapResult:
    """A wrist-marker click refined (thesis 6.2, improved): the marker candidate within 5 px
    (``candidates`` (K, 2)), or with ``radius_range_px`` and none there, the marker the detector
    missed measured within 5 px; ``feature == "none"``: nothing found, the click stands.
    ``cached``: that measurement kept in and read from the detection cache."""
    from planner3d.detection.wrist_markers import measure_clicked_marker, snap_to_candidate

    click = np.asarray(click_px, dtype=np.float64).reshape(2)
    centre = snap_to_candidate(candidates, click)
    if centre is None and radius_range_px is not None:
        measure = cached_measure_clicked_marker if cached else measure_clicked_marker
        centre = measure(image, candidates, click, radius_range_px)
    point = click if centre is None else centre
    return SnapResult(
        tuple(point), tuple(click), "none" if centre is None else "marker", float(np.linalg.norm(point - click))
    )


def point_snaps(
    image: np.ndarray,
    entry: Click | None,
    target: Click | None,
    memo: SnapMemo | None = None,
    view: str = "",
    cached: bool = False,
) -> dict[str, SnapResult]:
    """Entry and target of one view snapped by the one policy: together when both are clicked
    (``snap_entry_target``; without ``cached``, from each click's own snap kept in ``memo``, so a
    moved click is the only one snapped again), else the one alone (``snap_pick``, as
    ``snap_entry_target`` starts). ``cached``: the pair's snaps kept in and read from the
    detection cache."""
    memo = memo or SnapMemo()

    def alone(click: Click) -> SnapResult:
        return memo.get(("one", view, click.px), lambda: snap_pick(image, np.array(click.px), "auto"))

    if entry is not None and target is not None:
        key = ("pair", view, entry.px, target.px)
        if cached:
            a, b = memo.get(key, lambda: cached_snap_entry_target(image, np.array(entry.px), np.array(target.px)))
        else:  # from each click's own snap, kept: a moved click is the only one snapped again
            a, b = memo.get(
                key, lambda: entry_target_from_singles(image, entry.px, target.px, alone(entry), alone(target))
            )
        return {"entry": a, "target": b}
    one = entry or target
    if one is None:
        return {}
    return {one.kind: alone(one)}


def refine_view(
    view: str,
    image: np.ndarray,
    candidates: Array,
    clicks: Mapping[str, Click],
    marker_ids: tuple[str, ...],
    snap_points: bool = True,
    marker_radius_px: tuple[float, float] | None = None,
    memo: SnapMemo | None = None,
    cached: bool = False,
) -> dict[str, RefinedPick]:
    """Stage 1 in one view: kind -> its click refined from the image (module docstring).

    Args:
        clicks: kind -> the click of that kind in this view.
        candidates: (K, 2) the marker blobs of ``image``.
    """
    memo = memo or SnapMemo()
    out: dict[str, RefinedPick] = {}
    for m in marker_ids:
        c = clicks.get(m)
        if c is None:
            continue
        if c.measured == "clicked":
            out[m] = RefinedPick(view, m, c.px, c.px, "kept", SnapResult(c.px, c.px, "none", 0.0))
            continue
        if c.measured is not None:
            out[m] = RefinedPick(view, m, c.px, c.px, "measured", SnapResult(c.px, c.px, "marker", 0.0))
            continue
        s = memo.get(("marker", view, c.px), lambda c=c: marker_snap(image, candidates, c.px, marker_radius_px, cached))
        out[m] = RefinedPick(view, m, c.px, s.point_px, "click" if s.feature == "none" else s.feature, s)
    points = {k: clicks.get(k) for k in POINT_KINDS}
    free = {k: c for k, c in points.items() if c is not None and c.measured is None}
    snaps = point_snaps(image, free.get("entry"), free.get("target"), memo, view, cached) if snap_points else {}
    for k, c in points.items():
        if c is None:
            continue
        if c.measured is not None:
            out[k] = RefinedPick(view, k, c.px, c.px, "kept" if c.measured == "clicked" else "measured")
        elif k in snaps:
            s = snaps[k]
            out[k] = RefinedPick(view, k, c.px, s.point_px, "click" if s.feature == "none" else s.feature, s)
        else:
            out[k] = RefinedPick(view, k, c.px, c.px, "click")
    return out


def refine_clicks(inp: TargetingInput, memo: SnapMemo | None = None) -> dict[tuple[str, str], RefinedPick]:
    """Stage 1: every click refined from its image (``refine_view`` in each view)."""
    memo = memo or SnapMemo()
    out: dict[tuple[str, str], RefinedPick] = {}
    for n in inp.names:
        clicks = {c.kind: c for c in inp.clicks if c.view == n}
        refined = refine_view(
            n,
            inp.images[n],
            inp.candidates[n],
            clicks,
            inp.markers.ids,
            inp.snap_points,
            inp.marker_radius_px,
            memo,
            inp.detection_cache,
        )
        out.update({(n, k): p for k, p in refined.items()})
    return out


def measured_markers(inp: TargetingInput, picks: Mapping[tuple[str, str], RefinedPick]) -> dict[str, dict[str, Array]]:
    """View name -> marker id -> (2,) px of the markers measured in the image (snapped to a blob, or
    given measured): a marker left as clicked carries a pixel of noise, which four markers would
    read as the C-arm's re-positioning."""
    return {
        n: {
            m: np.array(p.point_px)
            for m in inp.markers.ids
            if (p := picks.get((n, m))) is not None and p.source in ("marker", "measured")
        }
        for n in inp.names
    }


def views_of(inp: TargetingInput, picks: Mapping[tuple[str, str], RefinedPick]):
    """Stage 2: the target views (``workflow.target_views``) from the measured markers, or None."""
    markers = measured_markers(inp, picks)
    if not all(len(markers[n]) == len(inp.markers.ids) for n in inp.names):
        return None
    try:
        return target_views(inp.calibration.views, markers, inp.markers, inp.theta_imaging_deg, inp.arm)
    except (PlannerError, ValueError, np.linalg.LinAlgError):
        return None  # the plan says what is wrong with the markers; the curves stay the calibration's


def curve_snapped(
    inp: TargetingInput, picks: Mapping[tuple[str, str], RefinedPick], views: Mapping[str, ViewCalibration]
) -> dict[tuple[str, str], RefinedPick]:
    """Stage 3: a later pick with no image feature under it moved onto its earlier partner's curve."""
    out = dict(picks)
    if not inp.snap_curve:
        return out
    n1, n2 = inp.names
    for kind in inp.kinds:
        a, b = picks.get((n1, kind)), picks.get((n2, kind))
        if a is None or b is None:
            continue
        later, earlier = (b, a) if inp.click(n2, kind).order >= inp.click(n1, kind).order else (a, b)
        if later.source != "click" or not inp.click(later.view, kind).curve_snap:
            continue  # image evidence (a feature, or a measured point) is kept where it is
        snapped, distance = snap_to_epipolar_line(
            views[earlier.view], views[later.view], earlier.point_px, later.point_px
        )
        out[(later.view, kind)] = replace(
            later, at_px=(float(snapped[0]), float(snapped[1])), source="curve", curve_distance_px=float(distance)
        )
    return out


def unconfirmed_of(inp: TargetingInput, picks: Mapping[tuple[str, str], RefinedPick]) -> dict[tuple[str, str], str]:
    """(view, kind) -> why: each pick the snaps moved more than ``CONFIRM_MOVE_PX`` that is not confirmed."""
    out = {}
    for key, p in picks.items():
        if key in inp.confirmed or p.source in ("measured", "kept") or p.moved_px <= CONFIRM_MOVE_PX:
            continue
        by = {"curve": "the epipolar-curve snap"}.get(p.source, "the feature snap")
        out[key] = f"moved {p.moved_px:.1f} px from the click by {by}"
    return out


def depth_checks(depth_mm: float, needle_length_mm: float | None, gyro_offset_mm: float | None) -> tuple[str, ...]:
    """Why an implied insertion depth (gyro-centre to target, mm) is implausible: longer than the
    needle, or shorter than the gyro-centre's offset before the entry (the target in front of the skin)."""
    out = []
    if needle_length_mm is not None and depth_mm > needle_length_mm:
        out.append(
            f"the implied insertion depth {depth_mm:.1f} mm is longer than the {needle_length_mm:.0f} mm needle: "
            "a pick is probably wrong"
        )
    if gyro_offset_mm is not None and depth_mm < gyro_offset_mm:
        out.append(
            f"the implied insertion depth {depth_mm:.1f} mm puts the target in front of the entry "
            f"({gyro_offset_mm:.0f} mm gyro-centre offset)"
        )
    return tuple(out)


def verdict_of(inp: TargetingInput, plan, plan_error: str, unconfirmed: Mapping[tuple[str, str], str]) -> Verdict:
    """Never "reachable" while a pick is unconfirmed or a plausibility check fails."""
    if plan is None:
        return Verdict("no plan", (plan_error,) if plan_error else ())
    checks = tuple(f"{k} in {v}: {why}" for (v, k), why in unconfirmed.items()) + tuple(plan.flags)
    checks += depth_checks(plan.insertion_depth_mm, inp.arm.links.get("needle_length_mm"), inp.case.gyro_offset_mm)
    if checks:
        return Verdict("check picks", checks)
    if not plan.reachable:
        return Verdict("not reachable", tuple(plan.reasons))
    return Verdict("reachable")


def plan_of(inp: TargetingInput, picks: Mapping[tuple[str, str], RefinedPick], memo: SnapMemo | None = None):
    """Stage 4: ``checked_plan`` (as ``planner3d plan``) on the refined picks -> (plan, error); the
    target images' swap check, which needs no picks, remembered in ``memo``.

    Raises:
        PlannerError: only what ``checked_plan`` raises for input no viewer could fix (the CLI's
            refusals); the viewer keeps the message as ``plan_error``.
    """
    if not inp.complete():
        return None, "pick the four wrist markers, the entry and the target in both images"
    refined = {
        n: Picks(
            {m: np.array(picks[(n, m)].point_px) for m in inp.markers.ids},
            np.array(picks[(n, "entry")].point_px),
            np.array(picks[(n, "target")].point_px),
            {k: picks[(n, k)].snap for k in (*inp.markers.ids, *POINT_KINDS) if picks[(n, k)].snap is not None},
        )
        for n in inp.names
    }
    clicks = {n: {m: inp.click(n, m).px for m in inp.markers.ids} for n in inp.names}
    candidates = dict(inp.candidates)
    wrist = inp.markers  # the calibration by identity (the key holds it), the markers and blobs by value
    key = (
        "swapped",
        inp.calibration,
        wrist.ids,
        wrist.groups,
        wrist.centres_mm.tobytes(),
        wrist.diameters_mm.tobytes(),
    )
    key += tuple((n, np.asarray(candidates[n], dtype=np.float64).tobytes()) for n in inp.names)
    swapped = (memo or SnapMemo()).get(
        key, lambda: swapped_target_images(candidates, inp.calibration.views, inp.markers)
    )
    plan = checked_plan(
        inp.case,
        inp.calibration,
        refined,
        clicks,
        candidates,
        np.asarray(inp.theta_imaging_deg, dtype=np.float64),
        inp.arm,
        inp.markers,
        inp.registration or DEFAULT_REGISTRATION,
        swapped,
    )
    return plan, ""


def provisional(inp: TargetingInput, previous: TargetingResult | None) -> TargetingResult:
    """The result shown while ``inp`` is being computed: each click as the previous result refined
    it if it is unchanged, else as clicked; the previous target views; no plan yet."""
    picks = {}
    for c in inp.clicks:
        old = None if previous is None else previous.picks.get((c.view, c.kind))
        if old is not None and old.clicked_px == c.px and old.source != "click":
            picks[(c.view, c.kind)] = old
        else:
            picks[(c.view, c.kind)] = RefinedPick(c.view, c.kind, c.px, c.px, "click")
    views = previous.curve_views if previous is not None and previous.curve_views else dict(inp.calibration.views)
    target = None if previous is None else previous.target_views
    return TargetingResult(inp, "click", picks, target_views=target, curve_views=views)


def stages(
    inp: TargetingInput, memo: SnapMemo | None = None, *, views: bool = True, strict: bool = False
) -> Iterator[TargetingResult]:
    """The targeting, yielded stage by stage (module docstring); the last is the whole result.

    ``views=False`` leaves the target views out (the command line draws no curve). A PlannerError
    of the plan is kept as ``plan_error`` (the viewer shows it), or raised with ``strict``.
    """
    picks = refine_clicks(inp, memo)
    result = TargetingResult(inp, "snaps", picks, curve_views=dict(inp.calibration.views))
    yield result
    found = None
    if views:  # they change only with the measured markers (and the angles): remembered
        markers = measured_markers(inp, picks)
        key = ("views", inp.calibration, inp.theta_imaging_deg)  # by identity: the key holds it
        key += tuple((n, m, tuple(p)) for n in inp.names for m, p in markers[n].items())
        found = (memo or SnapMemo()).get(key, lambda: views_of(inp, picks))
    curve_views = dict(found.views) if found is not None else dict(inp.calibration.views)
    result = replace(result, stage="views", target_views=found, curve_views=curve_views)
    yield result
    picks = curve_snapped(inp, picks, curve_views)
    unconfirmed = unconfirmed_of(inp, picks)
    result = replace(result, stage="curves", picks=picks, unconfirmed=unconfirmed)
    yield result
    try:
        made, error = plan_of(inp, picks, memo)
    except PlannerError as exc:
        if strict:
            raise
        made, error = None, str(exc)
    yield replace(result, stage="plan", plan=made, plan_error=error, verdict=verdict_of(inp, made, error, unconfirmed))


def targeting(
    inp: TargetingInput, memo: SnapMemo | None = None, *, views: bool = True, strict: bool = False
) -> TargetingResult:
    """The whole targeting (every stage, ``stages``) of one input."""
    *_, last = stages(inp, memo, views=views, strict=strict)
    return last
