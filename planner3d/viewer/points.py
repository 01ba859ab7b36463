"""Picking and triangulation on a pre-calibrated case (no arm): the controller behind the viewer (no viser).

A pre-calibrated case (``workflow.precalibrated``: another tool's calibration of each view, two
target images, no arm) has no plan: its workflow is ::

    calibrate (done: pre-calibrated) -> pick -> export

The user picks named points (P1, P2, … or names of their own) in both images, as in the planning
viewer (``PickSession``: a click snaps to the bead under it, else onto the other view's epipolar
curve); each point picked in both views is triangulated with its residuals by the function
``planner3d markers`` uses (``workflow.markers.triangulate_pairs``: optimal method, epipolar and
reprojection residuals), and the points are exported as CSV (written atomically, never into the
case's folder: recorded cases are never modified in place).

The beads are ``planner3d markers``'s detections (``workflow.markers.find_markers``), found in
the background once the first tab is drawn (``prepare_in_background``, as the planning session
prepares its snaps); a click within ``BEAD_SNAP_RADIUS_PX`` of one takes its sub-pixel centre.

A snap that moved a click more than ``CONFIRM_MOVE_PX`` *screen* pixels asks for confirmation: the
tab says how many image pixels one screen pixel showed at the click (at fit zoom about three on a
1760 px image), so a click a few image pixels off a bead is no surprise.

Like the planning session, an action swaps the picks under ``lock`` (a short lock: the snaps are
look-ups), the points are triangulated outside it and published only if no newer change arrived
meanwhile, and the listeners are called outside the lock.
"""

from __future__ import annotations

import csv
import io
import threading
import unicodedata
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import numpy.typing as npt

from planner3d.errors import PlannerError
from planner3d.geometry.calibration import ViewCalibration
from planner3d.geometry.camera import decompose_projection
from planner3d.geometry.triangulation import closest_point_of_rays
from planner3d.io.case import RecordedCase
from planner3d.io.csv_cells import spreadsheet_text
from planner3d.io.images import write_bytes_atomic
from planner3d.viewer.picking import PickSession
from planner3d.viewer.session import CONFIRM_MOVE_PX, Announcer, Change
from planner3d.viewer.uploads import viewer_cases_dir
from planner3d.workflow.markers import MarkerResult, find_markers, triangulate_pairs
from planner3d.workflow.precalibrated import precalibrated_views

Array = npt.NDArray[np.float64]

STEPS = ("calibrate", "pick", "export")
#: A click this close to a detected bead takes the bead's centre, px (beads are ~4-5 px across).
BEAD_SNAP_RADIUS_PX = 10.0
MAX_NAME_LENGTH = 40
#: The actions ``why_not`` knows (the renderer has one control each).
ACTIONS = ("calibrate", "plan", "pick", "new_point", "rename", "confirm", "undo", "remove", "export", "download")


@dataclass(frozen=True, eq=False)
class NamedPoint:
    """One named point and what follows from its picks.

    Attributes:
        id: the pick kind behind it (``P1``, ``P2``, …; never changes).  name: what the user calls it.
        px: view name -> (2,) raw pixel used (after the snaps), or None where not picked.
        snap: view name -> ``"bead"``, ``"curve"`` or None (the click kept).
        moved_px: view name -> how far the snaps moved the click, px (0 where not picked).
        world_mm: shape (3,), triangulated (optimal method), or None (not picked in both views,
            or behind a source).
        epipolar_px, reprojection_px: the residuals of ``workflow.markers.triangulate_pairs``,
            corrected px (None without ``world_mm``).
    """

    id: str
    name: str
    px: dict[str, Array | None]
    snap: dict[str, str | None]
    moved_px: dict[str, float]
    world_mm: Array | None
    epipolar_px: float | None
    reprojection_px: float | None

    @property
    def on_curve(self) -> bool:
        """One pick was put on the other's epipolar curve: its residuals are zero by construction."""
        return self.world_mm is not None and "curve" in self.snap.values()


def common_field_centre(views: dict[str, ViewCalibration]) -> Array:
    """shape (3,): where the two views' optical axes pass closest (the middle of the common field), world mm."""
    (_, R1, C1), (_, R2, C2) = (decompose_projection(v.P) for v in views.values())
    return closest_point_of_rays(C1, R1[2], C2, R2[2])


def default_export_folder() -> Path:
    """Where CSV exports go unless told: next to the viewer's cases (``…/planner3d/exports``)."""
    return viewer_cases_dir().parent / "exports"


def check_point_name(name: object, taken: set[str]) -> str:
    """A point's name, trimmed; refused (with why) if empty, too long, with control characters, or taken."""
    text = str(name).strip()
    if not text:
        raise PlannerError("a point's name cannot be empty")
    if len(text) > MAX_NAME_LENGTH:
        raise PlannerError(f"a point's name has at most {MAX_NAME_LENGTH} characters ({len(text)} given)")
    if any(unicodedata.category(c).startswith("C") for c in text):
        raise PlannerError(f"a point's name cannot contain control characters (tab, new line): {text!r}")
    if text in taken:
        raise PlannerError(f"another point is already called {text!r}")
    return text


class PointsSession(Announcer):
    """The named points of one pre-calibrated case (module docstring); shared by every browser tab.

    A pre-calibrated case with an arm opens here too (its plan is ``planner3d plan``'s).

    Args:
        case: a loaded case whose views are all pre-calibrated (``case.precalibrated``).
        views: the two views' calibrations (default: ``precalibrated_views(case)``).
        beads: ``planner3d markers``'s result for the case (default: found in the background).
    """

    #: No plan, no arm, no ground truth in this mode (``session.ViewerSession``: what every renderer asks).
    plan = None
    revealed = False

    def __init__(
        self, case: RecordedCase, views: dict[str, ViewCalibration] | None = None, beads: MarkerResult | None = None
    ) -> None:
        if not case.precalibrated:
            raise PlannerError(
                f"{case.folder}: not a pre-calibrated case (it carries calibration images): open it in the planning "
                "viewer"
            )
        super().__init__()
        self.lock = threading.Lock()  # guards the swaps of the picks and the points; never held while announcing
        self.case = case
        self.views = dict(views) if views is not None else precalibrated_views(case)
        if len(self.views) != 2:
            raise PlannerError(
                f"{case.folder}: points are triangulated from exactly two views, the case has {len(self.views)}"
            )
        self.names = tuple(self.views)
        self.images = {n: case.load_image(n, "target") for n in self.names}
        self.picks = PickSession(self.views, self.images, (), feature_snapper=self._bead_snap, point_kinds=())
        self.point_names: dict[str, str] = {}
        self.snap_curve = True
        self.snap_feature = True
        self.unconfirmed: dict[tuple[str, str], str] = {}
        self.last_export: Path | None = None
        self.version = 0
        self._points: tuple[NamedPoint, ...] = ()
        self._scale: dict[tuple[str, str], float] = {}  # (view, kind) -> image px per screen px at the click
        self._beads = beads
        self._beads_error = ""
        self._beads_done = threading.Event()
        self._bead_search: threading.Thread | None = None
        if beads is not None:
            self._beads_done.set()
        self.new_point()

    @property
    def kinds(self) -> tuple[str, ...]:
        """The points' ids, in order of creation."""
        return self.picks.kinds

    # ---- the swap: ``session.Announcer`` (the renderers' ``session.ViewerSession``) -----------
    def _swap(self, change, *changes: Change, click: tuple[str, str] | None = None):
        """Run ``change`` under the lock (it returns the action's result), announce the click, then
        triangulate outside the lock and publish the points unless a newer change arrived; then
        announce ``changes``."""
        with self.lock:
            result = change()
            self.version += 1
            version, snapshot = self.version, self._snapshot()
        if click is not None:
            self.announce(Change.CLICK, click=click)
        points = solve_points(self.views, *snapshot)
        with self.lock:
            if self.version != version:
                return result  # a newer change: its own swap publishes
            self._points = points
        self.announce(*changes)
        return result

    def _snapshot(self):
        """What the points follow from (under the lock): the ids, names and picks."""
        picks = {(n, k): self.picks.get(n, k) for n in self.names for k in self.kinds}
        return self.names, self.kinds, dict(self.point_names), picks

    # ---- the beads ---------------------------------------------------------------------------
    def prepare_in_background(self) -> None:
        """Find the beads in the background (once): the renderer starts it after the first tab is
        drawn, so the search does not delay the first X-ray on the page."""
        with self.lock:
            if self._bead_search is None and not self._beads_done.is_set():
                self._bead_search = threading.Thread(target=self._find_beads, name="find-beads", daemon=True)
                self._bead_search.start()

    def _find_beads(self) -> None:
        try:
            self._beads = find_markers(self.case, self.views)
        except PlannerError as exc:
            self._beads_error = str(exc)
        finally:
            self._beads_done.set()
        self.announce(Change.BEADS)

    def beads(self, timeout_s: float | None = None) -> MarkerResult | None:
        """``planner3d markers``'s result (waits up to ``timeout_s`` for the background search; None if not ready or
        failed)."""
        self.prepare_in_background()
        self._beads_done.wait(timeout_s)
        return self._beads

    def beads_status(self) -> str:
        """One line on the bead search, for the panel."""
        if not self._beads_done.is_set():
            return "Looking for beads in both images…"
        if self._beads is None:
            return f"No bead snapping: {self._beads_error}"
        counts = ", ".join(f"{len(d)} in {n}" for n, d in self._beads.detections.items())
        warning = "".join(f" Warning: {reason}." for reason in self._beads.reasons)  # e.g. images exchanged
        return f"Beads found: {counts}; a click within {BEAD_SNAP_RADIUS_PX:g} px of one takes its centre.{warning}"

    def _bead_snap(self, view: str, click_px: Array, kind: str) -> tuple[Array, str] | None:
        """The feature snap: the detected bead nearest the click, if within ``BEAD_SNAP_RADIUS_PX``
        (a look-up: ``pick`` waits for the bead search before it takes the lock)."""
        beads = self._beads
        if beads is None or not self.snap_feature:
            return None
        centres = beads.detections[view].centres_px
        if len(centres) == 0:
            return None
        d = np.linalg.norm(centres - click_px, axis=1)
        i = int(np.argmin(d))
        return (centres[i].copy(), "bead") if d[i] <= BEAD_SNAP_RADIUS_PX else None

    # ---- what is possible --------------------------------------------------------------------
    def why_not(self, action: str, kind: str | None = None) -> str | None:
        """None if ``action`` is possible now (for point ``kind`` where it matters), else why not, in words."""
        if action == "calibrate":
            formats = ", ".join(sorted({v.calibration["format"] for v in self.case.views}))
            return f"pre-calibrated ({formats} files): nothing to calibrate"
        if action == "plan":
            if self.case.has_arm:
                return (
                    "the viewer plans the cases it calibrates: plan this pre-calibrated case with `planner3d plan "
                    f"{self.case.folder}`"
                )
            return "this case has no arm: it is for picking and triangulating points, not for planning a needle"
        if action in ("pick", "new_point", "rename"):
            return None
        if action == "confirm":
            return None if self.unconfirmed else "no moved pick to confirm"
        if action == "undo":
            return None if self.picks.can_undo() else "nothing to undo"
        if action == "remove":
            return (
                None
                if kind is not None and any(self.picks.get(n, kind) for n in self.names)
                else f"{self.point_names.get(kind, kind)} is not picked"
            )
        if action in ("export", "download"):
            return None if any(p.world_mm is not None for p in self.points()) else "pick a point in both images first"
        raise PlannerError(f"unknown action {action!r}")

    def step(self) -> int:
        """Index in ``STEPS`` of the step the workflow is at (calibration is always done)."""
        return 2 if self.why_not("export") is None else 1

    def next_instruction(self, kind: str) -> str:
        """What to do next, in words, for a tab whose selected point is ``kind``."""
        name = self.point_names.get(kind, kind)
        missing = [n for n in self.names if self.picks.get(n, kind) is None]
        if len(missing) == 2:
            return f"click **{name}** in either image (a click near a bead takes its centre)."
        if missing:
            return f"click **{name}** in **{missing[0]}**, on its epipolar curve."
        if self.unconfirmed:
            return "a pick was moved by the snap: check it, then **Confirm moved picks** (or undo)."
        return f"**{name}** is triangulated: pick the next point, or **Export CSV**."

    # ---- actions -----------------------------------------------------------------------------
    def new_point(self, name: str | None = None) -> str:
        """A point to pick; returns its id. Unnamed: the first point picked in neither image, if
        there is one, else a new one named the next free ``P<n>``; named: always a new one."""

        def change() -> str:
            empty = [k for k in self.kinds if all(self.picks.get(v, k) is None for v in self.names)]
            if name is None and empty:
                return empty[0]
            n = len(self.kinds) + 1
            while f"P{n}" in self.kinds or f"P{n}" in self.point_names.values():
                n += 1
            point_id = f"P{n}"
            label = check_point_name(point_id if name is None else name, set(self.point_names.values()))
            self.picks.add_kind(point_id)
            self.point_names[point_id] = label
            return point_id

        return self._swap(change, Change.POINTS)

    def rename(self, kind: str, name: str) -> None:
        """Give point ``kind`` the name ``name`` (unique, printable)."""

        def change() -> None:
            self._check_kind(kind)
            self.point_names[kind] = check_point_name(name, {v for k, v in self.point_names.items() if k != kind})

        self._swap(change, Change.POINTS, Change.PICKS)

    def pick(self, view: str, kind: str, pixel_px: npt.ArrayLike, image_px_per_screen_px: float = 1.0) -> None:
        """A click at a raw pixel of ``view`` for point ``kind``, snapped to a bead (else onto the curve).

        ``image_px_per_screen_px``: how many image pixels one screen pixel showed at the click (the
        tab's zoom); a snap is judged in screen pixels (``CONFIRM_MOVE_PX``).
        """
        px = np.asarray(pixel_px, dtype=np.float64).reshape(2)
        if not np.all(np.isfinite(px)):
            raise PlannerError(f"the click at {px} is not on the image")
        self._check_kind(kind)
        w, h = self.picks.image_size(view)
        if not (-0.5 <= px[0] <= w - 0.5 and -0.5 <= px[1] <= h - 0.5):
            raise PlannerError(f"the click at ({px[0]:.1f}, {px[1]:.1f}) is outside {view}'s {w} x {h} image")
        scale = float(image_px_per_screen_px) if np.isfinite(image_px_per_screen_px) else 1.0
        self.beads(timeout_s=30.0)  # the first clicks may come before the bead search ends: wait outside the lock

        def change() -> None:
            self._scale[(view, kind)] = max(scale, 1e-6)
            self.picks.pick(view, kind, px)
            for n in self.names:  # the partner's curve snap depends on this pick
                self._check_moved(n, kind)

        self._swap(change, Change.PICKS, Change.POINTS, click=(view, kind))

    def set_snaps(self, curve: bool, feature: bool) -> None:
        """Switch the curve snap and the bead snap (for the next picks)."""

        def change() -> None:
            self.snap_curve = self.picks.snap_to_curve = bool(curve)
            self.snap_feature = bool(feature)

        self._swap(change, Change.PICKS)

    def confirm(self) -> None:
        """Accept every pick the snaps moved far from its click."""
        self._swap(self.unconfirmed.clear, Change.PICKS, Change.POINTS)

    def undo(self) -> None:
        def change() -> None:
            if not self.picks.undo():
                raise PlannerError("nothing to undo")
            self._recheck_all()

        self._swap(change, Change.PICKS, Change.POINTS)

    def remove(self, kind: str) -> None:
        """Delete point ``kind``'s picks in both views (undoable); the name stays for a new pick."""

        def change() -> None:
            reason = self.why_not("remove", kind)
            if reason is not None:
                raise PlannerError(reason)
            for n in self.names:
                self.picks.remove(n, kind)
            self._recheck_all()

        self._swap(change, Change.PICKS, Change.POINTS)

    def _check_kind(self, kind: str) -> None:
        if kind not in self.kinds:
            raise PlannerError(f"unknown point {kind!r} (points: {', '.join(self.kinds)})")

    def _check_moved(self, view: str, kind: str) -> None:
        pick = self.picks.get(view, kind)
        self.unconfirmed.pop((view, kind), None)
        if pick is not None:
            on_screen = pick.moved_px / self._scale.get((view, kind), 1.0)
            if on_screen > CONFIRM_MOVE_PX:
                self.unconfirmed[(view, kind)] = (
                    f"moved {pick.moved_px:.1f} px by the "
                    f"{'bead' if pick.feature_px is not None and pick.use_feature else 'curve'} snap"
                )

    def _recheck_all(self) -> None:
        for key in list(self.unconfirmed):
            if self.picks.get(*key) is None:
                del self.unconfirmed[key]

    # ---- what follows from the picks ----------------------------------------------------------
    def suggestion_for(self, kind: str) -> None:
        """No patch-match suggestion in this mode (beads snap instead); asked by the shared renderer."""

    def points(self) -> tuple[NamedPoint, ...]:
        """Every named point with its pixels, 3D position and residuals, as last published."""
        return self._points

    def csv_text(self) -> str:
        """The points picked in both views as CSV: name, pixel per view, world mm, residuals px."""
        points = [p for p in self.points() if p.world_mm is not None]
        if not points:
            raise PlannerError("nothing to export: pick a point in both images first")
        out = io.StringIO()
        writer = csv.writer(out, lineterminator="\n")
        writer.writerow(
            [
                "name",
                *(f"{n}_{c}_px" for n in self.names for c in "xy"),
                "x_mm",
                "y_mm",
                "z_mm",
                "epipolar_px",
                "reprojection_px",
            ]
        )
        for p in points:
            pixels = [f"{v:.3f}" for n in self.names for v in p.px[n]]
            writer.writerow(
                [
                    spreadsheet_text(p.name),  # a name like '=HYPERLINK(...)' stays text (OWASP)
                    *pixels,
                    *(f"{v:.4f}" for v in p.world_mm),
                    f"{p.epipolar_px:.3f}",
                    f"{p.reprojection_px:.3f}",
                ]
            )
        return out.getvalue()

    def csv_filename(self) -> str:
        stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
        return f"{self.case.name or 'case'}-points-{stamp}.csv"

    def export_csv(self, folder: str | Path | None = None) -> Path:
        """Write the points' CSV atomically into ``folder`` (default ``default_export_folder()``, made
        if missing); returns the file. Refused: a folder that does not exist (other than the default),
        the case's own folder or one inside it, a file of that name already there."""
        text = self.csv_text()
        target = (
            default_export_folder()
            if folder is None or not str(folder).strip()
            else Path(str(folder).strip()).expanduser()
        )
        if folder is None or not str(folder).strip():
            target.mkdir(parents=True, exist_ok=True)
        elif not target.is_dir():
            raise PlannerError(f"the export folder {target} does not exist (or is not a folder)")
        if self.case.folder is not None and target.resolve().is_relative_to(Path(self.case.folder).resolve()):
            raise PlannerError(
                f"{target} is inside the case's folder {self.case.folder}, which is never modified: choose another "
                "folder"
            )
        path = target / self.csv_filename()
        if path.exists():
            raise PlannerError(f"{path} already exists: wait a second or choose another folder")
        try:
            write_bytes_atomic(path, text.encode("utf-8"))
        except OSError as exc:
            raise PlannerError(f"could not write {path}: {exc.strerror or exc}") from exc
        count = text.count("\n") - 1
        with self.lock:
            self.last_export = path
            self.messages["export"] = f"Wrote {count} point{'s' if count != 1 else ''} to `{path}`"
        self.announce(Change.POINTS)
        return path


def solve_points(
    views: dict[str, ViewCalibration],
    names: tuple[str, ...],
    kinds: tuple[str, ...],
    point_names: dict[str, str],
    picks: dict,
) -> tuple[NamedPoint, ...]:
    """Every named point from its picks ((view, id) -> ``picking.Pick`` or None), triangulated with
    its residuals by ``triangulate_pairs`` (the function ``planner3d markers`` uses)."""
    a, b = names
    both = [k for k in kinds if picks[(a, k)] is not None and picks[(b, k)] is not None]
    solved: dict[str, tuple[Array, float, float]] = {}
    if both:
        xa = np.array([picks[(a, k)].point_px for k in both])
        xb = np.array([picks[(b, k)].point_px for k in both])
        X, epipolar, reprojection, in_front = triangulate_pairs(views[a], views[b], xa, xb)
        solved = {k: (X[i], float(epipolar[i]), float(reprojection[i])) for i, k in enumerate(both) if in_front[i]}
    out = []
    for k in kinds:
        mine = {n: picks[(n, k)] for n in names}
        snap = {n: None if p is None or p.source == "click" else p.source for n, p in mine.items()}
        moved = {n: 0.0 if p is None else p.moved_px for n, p in mine.items()}
        X, e, r = solved.get(k, (None, None, None))
        px = {n: None if p is None else p.point_px for n, p in mine.items()}
        out.append(NamedPoint(k, point_names[k], px, snap, moved, X, e, r))
    return tuple(out)
