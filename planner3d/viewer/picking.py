"""The viewer's picks on the two target images, and what follows from them (no GUI code).

A pick is one point of one kind (``entry``, ``target`` or a wrist marker id) in one view. Every
pick goes through the same steps, each shown and switchable in the viewer:

1. the click, in raw pixels;
2. the feature snap: the image feature under the click (marker blob, washer ring centre, calyx
   blob), found by the feature snapper (``planner3d.detection.snap``);
3. the curve snap: when the same kind is already picked in the other view and the feature snap
   found nothing, the point is moved onto that pick's epipolar curve (``snap_to_epipolar_line``);
   a feature found in the image is kept where it is, as ``planner3d plan`` keeps it.

The curves and the curve snap use ``curve_views``: the calibrated views until the wrist markers
are picked, then the views as the target images were taken (``set_curve_views``, from
``workflow.target_views``: the C-arm's re-positioning undone).

From the picks come the epipolar curves drawn on the other image, the patch-match suggestion along
them (``planner3d.detection.epipolar_match``), and the triangulated points with their covariance.
Everything is computed by the core functions the command line uses; this module only keeps the
picks, their order and the undo history.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from planner3d.detection.epipolar_match import PATCH_RADIUS_PX, CurveMatch, match_along_curve
from planner3d.errors import PlannerError
from planner3d.geometry.calibration import ViewCalibration
from planner3d.geometry.stereo import (
    epipolar_curve_of_pick,
    snap_to_epipolar_line,
    triangulate_raw,
    triangulation_covariance_raw,
)
from planner3d.io.case import ViewSelection

Array = npt.NDArray[np.float64]
PointKinds = ("entry", "target")

#: A feature snapper: (view name, click (2,) px, pick kind) -> (snapped (2,) px, feature name) or None.
FeatureSnapper = Callable[[str, Array, str], "tuple[Array, str] | None"]


@dataclass(frozen=True)
class Pick:
    """One pick and its snaps (raw px, x right, y down).

    Attributes:
        view: the view name.  kind: ``"entry"``, ``"target"`` or a wrist marker id.
        clicked_px: where the user clicked.
        feature_px: the feature snap's point, or None (nothing found, or no snapper).
        feature: what the feature snap found (e.g. ``"marker blob"``), or None.
        use_feature: whether the feature snap is applied (the user may switch it off per pick).
        curve_px: the point after snapping onto the other view's epipolar curve, or None.
        curve_distance_px: how far the curve snap moved it, corrected px (0 when not snapped).
    """

    view: str
    kind: str
    clicked_px: tuple[float, float]
    feature_px: tuple[float, float] | None = None
    feature: str | None = None
    use_feature: bool = True
    curve_px: tuple[float, float] | None = None
    curve_distance_px: float = 0.0

    @property
    def before_curve_px(self) -> Array:
        """shape (2,): the click, or its feature snap when applied."""
        if self.use_feature and self.feature_px is not None:
            return np.array(self.feature_px)
        return np.array(self.clicked_px)

    @property
    def point_px(self) -> Array:
        """shape (2,): the point used for triangulation (after every applied snap)."""
        return np.array(self.curve_px) if self.curve_px is not None else self.before_curve_px

    @property
    def moved_px(self) -> float:
        """How far the snaps moved the point from the click, px."""
        return float(np.linalg.norm(self.point_px - np.array(self.clicked_px)))

    @property
    def source(self) -> str:
        """Where the point came from, as ``workflow.targeting.RefinedPick.source`` says it."""
        if self.curve_px is not None:
            return "curve"
        return self.feature if self.use_feature and self.feature_px is not None and self.feature else "click"


class PickSession:
    """The picks of one targeting, with undo.

    Args:
        views: view name -> calibration, exactly two views.
        images: view name -> target image (H, W), raw.
        marker_ids: the wrist markers' ids (from the case's marker file).
        feature_snapper: the feature snap, or None for none.
        snap_to_curve: snap a second pick onto the first pick's epipolar curve (default on).
        match_radius_px: half-size of the patch matched along the curve for the suggestion, px.
        point_kinds: the kinds before the markers (default entry and target; a pre-calibrated
            case's named points start empty and grow with ``add_kind``).
    """

    def __init__(
        self,
        views: Mapping[str, ViewCalibration],
        images: Mapping[str, np.ndarray],
        marker_ids: tuple[str, ...],
        feature_snapper: FeatureSnapper | None = None,
        snap_to_curve: bool = True,
        match_radius_px: int = PATCH_RADIUS_PX,
        point_kinds: tuple[str, ...] = PointKinds,
    ) -> None:
        if len(views) != 2 or set(views) != set(images):
            raise PlannerError(
                f"picking needs two calibrated views with their images, got views {list(views)} and images "
                f"{list(images)}"
            )
        self.views = dict(views)
        self.curve_views = dict(views)
        self.images = dict(images)
        self.kinds = (*point_kinds, *marker_ids)
        self.marker_ids = tuple(marker_ids)
        self.feature_snapper = feature_snapper
        self.snap_to_curve = snap_to_curve
        self.match_radius_px = match_radius_px
        self.pick_count = 0
        self._picks: dict[tuple[str, str], Pick] = {}
        self._undo: list[dict[tuple[str, str], Pick]] = []
        self._points_cache: tuple[dict, dict[str, Array]] | None = None
        self._curves: dict[tuple, Array] = {}

    # ---- picks -------------------------------------------------------------------------------
    def add_kind(self, kind: str) -> None:
        """One more kind to pick (a named point of a pre-calibrated case)."""
        if kind in self.kinds:
            raise PlannerError(f"{kind!r} is already a pick kind")
        self.kinds = (*self.kinds, kind)

    def other(self, view: str) -> str:
        """The other view's name."""
        self._check_view(view)
        return next(name for name in self.views if name != view)

    def image_size(self, view: str) -> tuple[int, int]:
        """(width, height) of a view's image, px."""
        height, width = self.images[view].shape[:2]
        return width, height

    def pick(self, view: str, kind: str, clicked_px: npt.ArrayLike, snap_feature: bool = True) -> Pick:
        """Set (or move) the pick of ``kind`` in ``view`` at a click; returns it with its snaps.

        With ``snap_feature=False`` the feature snap is left for ``refine_feature`` (the viewer
        draws the pick and its curve first, then refines it: the feature snap can take longer).
        """
        self._check_view(view)
        if kind not in self.kinds:
            raise PlannerError(f"unknown pick kind {kind!r} (expected one of {', '.join(self.kinds)})")
        click = np.asarray(clicked_px, dtype=np.float64).reshape(2)
        new = Pick(view, kind, (float(click[0]), float(click[1])))
        self._push()
        self._picks[(view, kind)] = self._curve_snapped(new)
        self.pick_count += 1
        if snap_feature:
            self.refine_feature(view, kind)
        return self._picks[(view, kind)]

    def refine_feature(self, view: str, kind: str) -> Pick | None:
        """Apply the feature snap to a pick's click (then its curve snap again); part of the same pick, not undone
        separately."""
        current = self._picks.get((view, kind))
        if current is None or self.feature_snapper is None:
            return current
        snapped = self.feature_snapper(view, np.array(current.clicked_px), kind)
        feature_px, feature = (None, None) if snapped is None else (tuple(float(v) for v in snapped[0]), snapped[1])
        self._picks[(view, kind)] = self._curve_snapped(replace(current, feature_px=feature_px, feature=feature))
        return self._picks[(view, kind)]

    def set_use_feature(self, view: str, kind: str, use: bool) -> Pick | None:
        """Switch a pick's feature snap on or off (its curve snap is redone)."""
        current = self._picks.get((view, kind))
        if current is None:
            return None
        self._push()
        self._picks[(view, kind)] = self._curve_snapped(replace(current, use_feature=use))
        return self._picks[(view, kind)]

    def accept(self, view: str, kind: str, point_px: npt.ArrayLike, feature: str | None = None) -> Pick:
        """Take a point (e.g. the patch-match suggestion) as the pick itself, without snapping it;
        ``feature`` names the image feature it was measured on, if it was (e.g. an auto-labelled
        marker's blob centre): the pick then counts as feature-snapped there."""
        p = np.asarray(point_px, dtype=np.float64).reshape(2)
        xy = (float(p[0]), float(p[1]))
        self._push()
        self._picks[(view, kind)] = (
            Pick(view, kind, xy) if feature is None else Pick(view, kind, xy, feature_px=xy, feature=feature)
        )
        self.pick_count += 1
        return self._picks[(view, kind)]

    def remove(self, view: str, kind: str) -> None:
        """Delete one pick (undoable)."""
        if (view, kind) in self._picks:
            self._push()
            del self._picks[(view, kind)]

    def clear(self) -> None:
        """Delete every pick (undoable)."""
        if self._picks:
            self._push()
            self._picks.clear()

    def can_undo(self) -> bool:
        """Whether there is a step to undo."""
        return bool(self._undo)

    def undo(self) -> bool:
        """Go back one step; False if there is nothing to undo."""
        if not self._undo:
            return False
        self._picks = self._undo.pop()
        return True

    def get(self, view: str, kind: str) -> Pick | None:
        return self._picks.get((view, kind))

    def picks(self) -> tuple[Pick, ...]:
        """Every current pick, views then kinds in order."""
        return tuple(self._picks[(v, k)] for v in self.views for k in self.kinds if (v, k) in self._picks)

    def set_curve_views(self, views: Mapping[str, ViewCalibration] | None) -> bool:
        """The views the epipolar curves and the curve snap use (None: the calibrated views); every
        curve-snapped pick is snapped again with them. Returns whether they changed."""
        new = dict(views) if views is not None else dict(self.views)
        if set(new) != set(self.views):
            raise PlannerError(f"curve views {list(new)} are not the picking views {list(self.views)}")
        if all(new[n] is self.curve_views[n] for n in new):
            return False
        self.curve_views = new
        self._curves.clear()
        for key, pick in list(self._picks.items()):
            if pick.curve_px is not None:
                self._picks[key] = self._curve_snapped(pick)
        return True

    # ---- what follows from the picks ----------------------------------------------------------
    def curve(self, view_to: str, kind: str, samples: int = 200) -> Array | None:
        """The epipolar curve (M, 2) in ``view_to``'s raw image of the other view's pick of ``kind``."""
        source = self._picks.get((self.other(view_to), kind))
        if source is None:
            return None
        key = (view_to, kind, samples, tuple(source.point_px))
        if key not in self._curves:  # a curve changes only with its source pick
            if len(self._curves) > 256:
                self._curves.clear()
            self._curves[key] = epipolar_curve_of_pick(
                self.curve_views[source.view],
                self.curve_views[view_to],
                source.point_px,
                self.image_size(view_to),
                samples,
            )
        return self._curves[key]

    def suggestion(self, view_to: str, kind: str) -> CurveMatch | None:
        """The patch-match suggestion for ``kind`` along its curve in ``view_to`` (None: no curve or no match)."""
        curve = self.curve(view_to, kind)
        source = self._picks.get((self.other(view_to), kind))
        if curve is None or source is None or len(curve) == 0:
            return None
        try:
            return match_along_curve(
                self.images[source.view], source.point_px, self.images[view_to], curve, self.match_radius_px
            )
        except PlannerError:
            return None

    def triangulated(self, kind: str) -> Array | None:
        """The world point (3,) mm of ``kind`` picked in both views, or None."""
        return self.triangulated_all().get(kind)

    def triangulated_all(self) -> dict[str, Array]:
        """kind -> world point (3,) mm of every kind picked in both views (one batched triangulation)."""
        if self._points_cache is not None and self._points_cache[0] == self._picks:
            return self._points_cache[1]
        kinds = [k for k in self.kinds if all(p is not None for p in self._pair(k))]
        points: dict[str, Array] = {}
        if kinds:
            v1, v2 = self.views
            x1 = np.array([self._picks[(v1, k)].point_px for k in kinds])
            x2 = np.array([self._picks[(v2, k)].point_px for k in kinds])
            points = dict(zip(kinds, triangulate_raw(self.views[v1], self.views[v2], x1, x2)))
        self._points_cache = (dict(self._picks), points)
        return points

    def covariance(self, kind: str, sigma_px: float) -> Array | None:
        """The triangulated point's covariance (3, 3) mm² for a pick noise ``sigma_px``, or None."""
        X = self.triangulated(kind)
        if X is None:
            return None
        v1, v2 = self.views
        return triangulation_covariance_raw(self.views[v1], self.views[v2], X[np.newaxis], sigma_px)[0]

    def selections(self) -> dict[str, ViewSelection]:
        """The picks as the case's ``selections`` (per view: wrist markers, entry, target)."""
        out = {}
        for view in self.views:
            markers = {m: tuple(self._picks[(view, m)].point_px) for m in self.marker_ids if (view, m) in self._picks}
            points = {
                k: tuple(self._picks[(view, k)].point_px) if (view, k) in self._picks else None for k in PointKinds
            }
            out[view] = ViewSelection(markers, points["entry"], points["target"])
        return out

    def complete(self) -> bool:
        """Every kind picked in both views."""
        return all((v, k) in self._picks for v in self.views for k in self.kinds)

    # ---- internals ---------------------------------------------------------------------------
    def _pair(self, kind: str) -> tuple[Pick | None, Pick | None]:
        v1, v2 = self.views
        return self._picks.get((v1, kind)), self._picks.get((v2, kind))

    def _curve_snapped(self, pick: Pick) -> Pick:
        other = self._picks.get((self.other(pick.view), pick.kind))
        on_feature = (
            pick.use_feature and pick.feature_px is not None
        )  # image evidence: kept, as ``planner3d plan`` keeps it
        if not self.snap_to_curve or other is None or on_feature:
            return replace(pick, curve_px=None, curve_distance_px=0.0)
        snapped, distance = snap_to_epipolar_line(
            self.curve_views[other.view], self.curve_views[pick.view], other.point_px, pick.before_curve_px
        )
        return replace(pick, curve_px=(float(snapped[0]), float(snapped[1])), curve_distance_px=distance)

    def _push(self) -> None:
        self._undo.append(dict(self._picks))

    def _check_view(self, view: str) -> None:
        if view not in self.views:
            raise PlannerError(f"unknown view {view!r} (views: {', '.join(self.views)})")
