"""The recorded case's records (``assets/spec/recorded-case.md``, version 1) and what its fields mean.

A recorded case is one folder (``case.json``, the marker files, optionally ``arm.json``, and the
calibration and target images of each view). ``load_case`` checks everything and reports *every*
problem at once (file, field, reason) in one ``CaseError``; ``write_case`` writes a whole case
into a temporary sibling folder, validates it by loading it back, and only then renames it into
place, refusing to replace an existing case unless asked. Cases are never modified in place.

Optional fields this module adds to the format (all may be absent):

- ``carm.image_size_px``: [width, height] of every image of the case, px.
- ``views[i].source``: free JSON object (e.g. the technical DICOM tags of an imported image).
- ``views[i].calibration`` / ``views[i].distortion`` (the spec's pre-calibrated views): another
  tool's calibration file (``planner3d.io.calibration_files``) instead of a calibration image,
  and optionally the raw -> corrected map in the form ``calibrate --json`` prints. All views of
  a case are pre-calibrated or none; such a case needs no ``carm`` and no calibration object,
  and without an arm (``joint_angles_deg``, ``wrist_markers``) it is a picking-and-triangulation
  case (``RecordedCase.has_arm`` False). A view's ``orbital_deg``/``lateral_mm`` are optional there.
- ``ground_truth`` (simulated or measured truth, for rehearsal scoring and tests; a planner never
  plans from it). Besides the contract's ``entry_world_mm`` / ``target_world_mm`` (shape (3,), mm):

  - ``joint_angles_deg``: (5,) the arm's true joint angles at imaging (``joint_angles_deg`` of the
    case is their read-out, quantised to ``joint_step_deg``).
  - ``T_world_base``: (4, 4) pose of the arm's base in the world frame, mm.
  - ``views``: per view name, an object with
    ``calibration_P`` / ``target_P`` (3, 4): the true pinhole P = K R [I | -C] of the calibration
    and of the target image (they differ by the C-arm's re-positioning error), mapping world mm to
    *ideal* (undistorted) pixels; ``calibration_distortion`` / ``target_distortion``: the true
    image-intensifier field of that image as a JSON object (``planner3d.simulate.intensifier``
    rebuilds it; it maps ideal -> raw pixels); ``sphere_centres_px`` (35, 2): the raw-pixel image of
    each calibration sphere's centre (projection through P, then the distortion), in the order
    of the calibration-object file; ``sphere_blob_centres_px`` (35, 2): the area centroid of each
    sphere's silhouette in the raw image (a cone beam does not image a sphere's centre at its
    blob's centre, and the distortion moves the centroid again); ``marker_centres_px`` /
    ``marker_blob_centres_px`` (4, 2): the same two for the wrist markers in the target image
    (marker-file order); ``entry_px`` / ``target_px`` (2,): noiseless raw pixels of the entry and
    target points in the target image.
  - ``plan``: the true answer of ``planner3d plan`` (the spec's CLI contract, base frame):
    ``joint_angles_deg`` (one elbow-up solution found on the forward kinematics; the wrist's
    θ4 ± 180°, -θ5 twin gives the same needle line), ``gyro_centre_base_mm``,
    ``needle_direction_base``, ``insertion_depth_mm``.
  - ``scene``: free JSON object describing what was imaged; the simulator writes ``kind``,
    ``session_seed``, ``phantom`` (its parameters), the true C-arm poses ``calibration_poses`` /
    ``target_poses``, ``T_world_bed``, ``rail_x_mm``, ``readout_zero_deg`` and ``theatre`` (every
    spread it used: re-positioning, click noise, ADC bits, the video chain and field stop).

  A case that borrows its calibration (``calibration_from``) still carries the calibration
  fields of its views' truth (the borrowed images' P, distortion and sphere pixels).

Unknown top-level fields are kept in ``RecordedCase.extra`` (unknown ``ground_truth`` fields in
``GroundTruth.extra``) and written back unchanged.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from planner3d.arm.readout_mapping import joint_step_deg
from planner3d.errors import PlannerError
from planner3d.geometry.markers import MarkerSet
from planner3d.io.case.fields import CASE_FILE, IMAGE_KINDS, _Problems, _relative_path, load_case_json
from planner3d.io.case.serialise import _truth_json, _view_truth_json, case_to_json
from planner3d.io.images import read_image
from planner3d.io.marker_files import read_calibration_object, read_wrist_markers

#: A case without ``joint_step_deg`` and without its own arm file: one 10-bit count of the bundled
#: arm description's potentiometers (the spec: absent means 10-bit).
DEFAULT_JOINT_STEP_DEG = joint_step_deg(10)


class CaseError(PlannerError):
    """A case that cannot be used; ``problems`` lists every reason found (file: field: reason)."""

    def __init__(self, folder: Path | str, problems: list[str]):
        self.problems = tuple(problems)
        super().__init__(f"{folder}: case refused, {len(problems)} problem(s): " + "; ".join(problems))


@dataclass(frozen=True)
class CArmNominal:
    """Nominal C-arm values read off its scales (hints, never exact).

    Attributes:
        sid_mm: source-to-image distance, mm.
        sod_mm: source-to-isocentre distance, mm.
        pixel_mm: detector pixel size, mm.
        image_size_px: (width, height) of the images, px, or None if not stated.
    """

    sid_mm: float
    sod_mm: float
    pixel_mm: float
    image_size_px: tuple[int, int] | None = None


@dataclass(frozen=True)
class CaseView:
    """One C-arm pose of the case and its images (paths relative to the case folder).

    ``calibration_image`` is None when the case takes its calibration from another case
    (``RecordedCase.calibration_from``) or when the view is pre-calibrated: then ``calibration``
    is ``{"format": "mayacam2" | "dlt11", "file": name}`` and ``distortion`` the optional
    raw <-> corrected map (``geometry.distortion.model_from_dict`` form). ``target_image`` is None
    in a calibration-only case. ``second_calibration_image`` (optional): the calibration object
    imaged again at a second placement on the bed, the C-arm unmoved (issue 21.3).
    """

    name: str
    orbital_deg: float
    lateral_mm: float
    calibration_image: str | None
    target_image: str | None
    source: Mapping[str, object] | None = None
    calibration: Mapping[str, str] | None = None
    distortion: Mapping[str, object] | None = None
    second_calibration_image: str | None = None


@dataclass(frozen=True)
class ViewSelection:
    """What the user picked in one view's target image (raw pixels, x right, y down).

    Attributes:
        wrist_markers: marker id -> (x, y) px; may hold fewer than all markers.
        entry: (x, y) px or None.
        target: (x, y) px or None.
    """

    wrist_markers: Mapping[str, tuple[float, float]]
    entry: tuple[float, float] | None = None
    target: tuple[float, float] | None = None


@dataclass(frozen=True, eq=False)
class ViewTruth:
    """Ground truth of one view (see the module docstring for each field's meaning); None = absent."""

    calibration_P: npt.NDArray[np.float64] | None = None
    target_P: npt.NDArray[np.float64] | None = None
    calibration_distortion: Mapping[str, object] | None = None
    target_distortion: Mapping[str, object] | None = None
    sphere_centres_px: npt.NDArray[np.float64] | None = None
    sphere_blob_centres_px: npt.NDArray[np.float64] | None = None
    marker_centres_px: npt.NDArray[np.float64] | None = None
    marker_blob_centres_px: npt.NDArray[np.float64] | None = None
    entry_px: npt.NDArray[np.float64] | None = None
    target_px: npt.NDArray[np.float64] | None = None

    def __eq__(self, other: object) -> bool:
        return isinstance(other, ViewTruth) and _view_truth_json(self) == _view_truth_json(other)


@dataclass(frozen=True, eq=False)
class GroundTruth:
    """What really was there (module docstring); ``entry_world_mm``/``target_world_mm`` shape (3,), mm.

    Entry and target are None only in a calibration-only case (no target images).
    """

    entry_world_mm: npt.NDArray[np.float64] | None
    target_world_mm: npt.NDArray[np.float64] | None
    joint_angles_deg: npt.NDArray[np.float64] | None = None
    T_world_base: npt.NDArray[np.float64] | None = None
    views: Mapping[str, ViewTruth] = field(default_factory=dict)
    scene: Mapping[str, object] | None = None
    plan: Mapping[str, object] | None = None
    extra: Mapping[str, object] = field(default_factory=dict)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, GroundTruth) and _truth_json(self) == _truth_json(other)


@dataclass(frozen=True)
class RecordedCase:
    """One recorded planning session (``case.json`` plus the files it names).

    Attributes:
        title: human title.
        carm: the nominal C-arm values (None in a pre-calibrated case that states none).
        views: the poses (normally "0deg" and "20deg"), in file order.
        calibration_object: path of the calibration-object CMM file, relative to the folder.
        wrist_markers: path of the wrist-marker file, relative to the folder.
        arm: path of the arm description, or None for the bundled prototype.
        joint_angles_deg: θ1…θ5 read off the arm at the target images, or None (calibration only).
        joint_step_deg: the read-out resolution per joint (default: 10-bit).
        gyro_offset_mm: gyro-centre distance before the entry point, or None (calibration only).
        gyro_offset_range_mm: how far (+-) the planner may move the gyro-centre from
            ``gyro_offset_mm`` to set the needle line closer on the LCD grid, or None (the
            planner's default, ``arm.readout_setting.GYRO_OFFSET_RANGE_MM``).
        selections: per view name the recorded picks, or None (a trainee's case).
        ground_truth: the truth, or None.
        calibration_from: the sibling case folder whose calibration images this case uses, or None.
        extra: unknown top-level fields, kept as read.
        folder: where it was read from (not part of equality).
    """

    title: str
    carm: CArmNominal | None
    views: tuple[CaseView, ...]
    calibration_object: str = "calibration_object.csv"
    wrist_markers: str = "wrist_markers.csv"
    arm: str | None = None
    joint_angles_deg: tuple[float, ...] | None = None
    joint_step_deg: tuple[float, ...] = DEFAULT_JOINT_STEP_DEG
    gyro_offset_mm: float | None = None
    gyro_offset_range_mm: float | None = None
    selections: Mapping[str, ViewSelection] | None = None
    ground_truth: GroundTruth | None = None
    calibration_from: str | None = None
    extra: Mapping[str, object] = field(default_factory=dict)
    folder: Path | None = field(default=None, compare=False)

    @property
    def precalibrated(self) -> bool:
        """True when every view carries another tool's calibration (no calibration images)."""
        return bool(self.views) and all(v.calibration is not None for v in self.views)

    @property
    def has_arm(self) -> bool:
        """True when the case describes the arm (joint angles and wrist markers): it can be planned."""
        return self.joint_angles_deg is not None and bool(self.wrist_markers)

    def calibration_path(self, view_name: str) -> Path:
        """The calibration file of a pre-calibrated view."""
        view = self.view(view_name)
        if view.calibration is None:
            raise PlannerError(
                f"{self._where()}: view {view_name!r} is not pre-calibrated (it has no 'calibration' file)"
            )
        return self._require_folder() / view.calibration["file"]

    @property
    def name(self) -> str:
        """The case folder's name (``""`` for a case not read from disk)."""
        return self.folder.name if self.folder is not None else ""

    def view(self, name: str) -> CaseView:
        """The view called ``name``; PlannerError naming the known views otherwise."""
        for view in self.views:
            if view.name == name:
                return view
        raise PlannerError(f"{self._where()}: no view named {name!r} (views: {', '.join(v.name for v in self.views)})")

    def image_path(self, view_name: str, kind: str) -> Path:
        """The file of a view's ``"calibration"`` or ``"target"`` image (following ``calibration_from``)."""
        folder = self._require_folder()
        if kind not in IMAGE_KINDS:
            raise PlannerError(f"image kind must be one of {IMAGE_KINDS}, got {kind!r}")
        view = self.view(view_name)
        if kind == "target":
            if view.target_image is None:
                raise PlannerError(f"{self._where()}: view {view_name!r} has no target image (calibration-only case)")
            return folder / view.target_image
        if self.calibration_from is None:
            return folder / view.calibration_image  # type: ignore[operator]
        sibling = folder.parent / self.calibration_from
        other = load_case_json(sibling)
        views = other.get("views")
        for v in views if isinstance(views, list) else []:
            name = v.get("name") if isinstance(v, dict) else None
            image = v.get("calibration_image") if name == view_name else None
            if isinstance(image, str):
                problems = _Problems(str(sibling / CASE_FILE))
                if _relative_path(image, "calibration_image", sibling, problems) is None:  # same checks as our own
                    raise PlannerError(problems.items[0])
                return sibling / image
        raise PlannerError(f"{sibling / CASE_FILE}: no calibration image for view {view_name!r}")

    def second_calibration_path(self, view_name: str) -> Path | None:
        """The file of a view's second calibration image (following ``calibration_from``), or None."""
        folder = self._require_folder()
        if self.calibration_from is None:
            name = self.view(view_name).second_calibration_image
            return None if name is None else folder / name
        sibling = folder.parent / self.calibration_from
        views = load_case_json(sibling).get("views")
        for v in views if isinstance(views, list) else []:
            image = v.get("second_calibration_image") if isinstance(v, dict) and v.get("name") == view_name else None
            if isinstance(image, str):
                problems = _Problems(str(sibling / CASE_FILE))
                if _relative_path(image, "second_calibration_image", sibling, problems) is None:
                    raise PlannerError(problems.items[0])
                return sibling / image
        return None

    def load_image(self, view_name: str, kind: str) -> np.ndarray:
        """A view's image, shape (H, W), uint8 or uint16 (``read_image``)."""
        return read_image(self.image_path(view_name, kind))

    def load_calibration_object(self) -> MarkerSet:
        """The calibration object's spheres (world frame, mm)."""
        return read_calibration_object(self._require_folder() / self.calibration_object)

    def load_wrist_markers(self) -> MarkerSet:
        """The wrist markers (wrist frame, mm)."""
        if not self.wrist_markers:
            raise PlannerError(f"{self._where()}: field 'wrist_markers': the case names no wrist-marker file (no arm)")
        return read_wrist_markers(self._require_folder() / self.wrist_markers)

    def arm_path(self) -> Path | None:
        """The arm description file of this case, or None for the bundled prototype."""
        return None if self.arm is None else self._require_folder() / self.arm

    def to_json(self) -> dict:
        """The ``case.json`` object of this case."""
        return case_to_json(self)

    def _require_folder(self) -> Path:
        if self.folder is None:
            raise PlannerError(f"case {self.title!r} was not read from a folder: its files are unknown")
        return self.folder

    def _where(self) -> str:
        return str(self.folder / CASE_FILE) if self.folder else f"case {self.title!r}"
