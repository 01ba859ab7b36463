"""Recorded cases: read, validate and write the exchange format (``assets/spec/recorded-case.md``, version 1).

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

import json
import math
import os
import shutil
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import numpy.typing as npt

from planner3d.arm.description import N_JOINTS
from planner3d.arm.readout_mapping import joint_step_deg, load_readout_mapping
from planner3d.errors import PlannerError
from planner3d.geometry.distortion import model_from_dict
from planner3d.geometry.markers import MarkerSet
from planner3d.io.deidentify import copy_without_identifiers
from planner3d.io.images import current_umask, read_image, write_bytes_atomic, write_image
from planner3d.io.marker_files import read_calibration_object, read_wrist_markers
from planner3d.io.saves import recover_folder, replace_folder, temp_sibling_prefix
from planner3d.safe_files import check_regular_file, read_json

FORMAT = "planner3d-case"
VERSION = 1
CASE_FILE = "case.json"
IMAGE_KINDS = ("calibration", "target")
#: Sane ranges of the numbers of a case (beyond them a value is a typo or an attack, never data).
#: Joint angles: two turns either way at most (the arm's own joint limits are checked when planning).
JOINT_ANGLE_RANGE_DEG = (-720.0, 720.0)
#: One read-out count: [0.0001, 45] degrees (a 10-bit pot counts 0.26°; the arm's read-out is checked when planning).
JOINT_STEP_RANGE_DEG = (1e-4, 45.0)
GYRO_OFFSET_RANGE_MM = (0.0, 2000.0)
#: Source-to-image and source-to-isocentre distances, mm; detector pixel size, mm.
SID_RANGE_MM = (10.0, 10000.0)
PIXEL_SIZE_RANGE_MM = (0.001, 10.0)
ORBITAL_RANGE_DEG = (-360.0, 360.0)
LATERAL_RANGE_MM = (-5000.0, 5000.0)
#: Picks: raw pixels, within a million pixels of the image (then checked against its size).
PIXEL_RANGE_PX = (-1e6, 1e6)
#: Any other number of a case (ground truth, P matrices): magnitude at most 1e12.
MAX_MAGNITUDE = 1e12
MAX_IMAGE_SIDE_PX = 100_000
MAX_VIEWS = 16
TRAINEE_TITLE = " (trainee copy)"


#: A case without ``joint_step_deg`` and without its own arm file: one 10-bit count of the bundled
#: arm description's potentiometers (the spec: absent means 10-bit).
DEFAULT_JOINT_STEP_DEG = joint_step_deg(10)
#: The largest ``gyro_offset_range_mm`` accepted: beyond it the gyro-centre could leave the
#: needle guide's travel before the entry (an assumption of the set-up, mm).
MAX_GYRO_OFFSET_RANGE_MM = 50.0

#: ``views[i].calibration.format`` values (``planner3d.io.calibration_files``).
CALIBRATION_FORMATS = ("mayacam2", "dlt11")

_KNOWN_KEYS = {
    "format",
    "version",
    "title",
    "calibration_object",
    "wrist_markers",
    "arm",
    "carm",
    "views",
    "joint_angles_deg",
    "joint_step_deg",
    "gyro_offset_mm",
    "gyro_offset_range_mm",
    "selections",
    "ground_truth",
    "calibration_from",
}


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
    in a calibration-only case.
    """

    name: str
    orbital_deg: float
    lateral_mm: float
    calibration_image: str | None
    target_image: str | None
    source: Mapping[str, object] | None = None
    calibration: Mapping[str, str] | None = None
    distortion: Mapping[str, object] | None = None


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


_TRUTH_ARRAYS = {
    "calibration_P": (3, 4),
    "target_P": (3, 4),
    "sphere_centres_px": (-1, 2),
    "sphere_blob_centres_px": (-1, 2),
    "marker_centres_px": (-1, 2),
    "marker_blob_centres_px": (-1, 2),
    "entry_px": (2,),
    "target_px": (2,),
}


_TRUTH_KEYS = {"entry_world_mm", "target_world_mm", "joint_angles_deg", "T_world_base", "views", "scene", "plan"}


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

    def load_image(self, view_name: str, kind: str) -> np.ndarray:
        """A view's image, shape (H, W), uint8 or uint16 (``read_image``)."""
        return read_image(self.image_path(view_name, kind))

    def load_calibration_object(self) -> MarkerSet:
        """The calibration object's spheres (world frame, mm)."""
        return read_calibration_object(self._require_folder() / self.calibration_object)

    def load_wrist_markers(self) -> MarkerSet:
        """The wrist markers (wrist frame, mm)."""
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


# ----------------------------------------------------------------------------------------------
# Loading


class _Problems:
    """Collects every problem found while reading a case (file: field: reason)."""

    def __init__(self, where: str):
        self.where = where
        self.items: list[str] = []

    def add(self, field_name: str, reason: str, where: str | None = None) -> None:
        if len(reason) > 400:  # a huge value quoted back is no help
            reason = reason[:400] + "…"
        self.items.append(f"{where or self.where}: field {field_name[:200]!r}: {reason}")


#: The problem collector the public field parsers below report into (``add(field, reason)``,
#: ``items``): other blocks of ``case.json`` (``workflow.verify``) are parsed with the same rules.
FieldProblems = _Problems


def load_case_json(folder: str | Path) -> dict:
    """The raw ``case.json`` object of a folder (no validation beyond JSON).

    Raises:
        PlannerError: missing folder or file, invalid JSON, not an object.
    """
    path = Path(folder) / CASE_FILE
    if not os.path.lexists(path):
        raise PlannerError(f"{path}: not found (a case folder holds a {CASE_FILE})")
    data = read_json(path, "case")  # regular file, size cap, bounded depth and numbers
    if not isinstance(data, dict):
        raise PlannerError(f"{path}: expected a JSON object at the top level, got {type(data).__name__}")
    return data


def load_case(folder: str | Path, *, check_images: bool = True) -> RecordedCase:
    """Read and validate a recorded case.

    Args:
        folder: the case folder (holding ``case.json``).
        check_images: read every image to check it decodes and that sizes agree (default).

    Returns:
        the case, with ``folder`` set.

    Raises:
        CaseError: with every problem found (missing file, unreadable image, unexpected size, wrong
            number of joint angles, a selection naming an unknown marker or view, a path leaving the
            case folder, bad types...), each as "file: field 'name': reason".
    """
    folder = Path(folder)
    if not folder.is_dir() and not os.path.lexists(folder):
        recover_folder(folder)  # a save killed between its renames left the case beside (io.saves)
    if not folder.is_dir():
        raise CaseError(folder, [f"{folder}: case folder not found"])
    try:
        data = load_case_json(folder)
    except PlannerError as exc:
        raise CaseError(folder, [str(exc)]) from None
    problems = _Problems(str(folder / CASE_FILE))
    case = _parse_case(data, folder, problems)
    _check_files(case, folder, problems, check_images)  # also when fields were bad: report everything at once
    if problems.items:
        raise CaseError(folder, problems.items)
    return case


def _parse_case(data: dict, folder: Path, p: _Problems) -> RecordedCase:
    """The case as far as its fields are valid (each bad field recorded in ``p`` and left at a placeholder)."""
    if data.get("format") != FORMAT:
        p.add("format", f"must be {FORMAT!r}, got {data.get('format')!r}")
    if data.get("version") != VERSION:
        p.add("version", f"must be {VERSION} (the version this planner reads), got {data.get('version')!r}")
    title = data.get("title", "")
    if not isinstance(title, str):
        p.add("title", f"must be a string, got {title!r}")
    calibration_from = _parse_calibration_from(data.get("calibration_from"), folder, p)
    views = _parse_views(data.get("views"), folder, calibration_from is not None, p)
    precalibrated = bool(views) and all(v.calibration is not None for v in views)
    if precalibrated and calibration_from is not None:
        p.add("calibration_from", "must be absent: every view carries its own calibration file")
    # a pre-calibrated case needs no calibration object, and no arm (a picking-and-triangulation case)
    paths = {
        key: _relative_path(data.get(key), key, folder, p) if data.get(key) is not None or not precalibrated else None
        for key in ("calibration_object", "wrist_markers")
    }
    arm = _relative_path(data["arm"], "arm", folder, p) if data.get("arm") is not None else None
    carm = _parse_carm(data.get("carm"), p) if data.get("carm") is not None or not precalibrated else None
    targeting = any(v.target_image is not None for v in views) and not (
        precalibrated and paths["wrist_markers"] is None
    )
    angles = _vector(
        data.get("joint_angles_deg"), N_JOINTS, "joint_angles_deg", p, required=targeting, limits=JOINT_ANGLE_RANGE_DEG
    )
    steps = _vector(
        data.get("joint_step_deg"),
        N_JOINTS,
        "joint_step_deg",
        p,
        required=False,
        positive=True,
        limits=JOINT_STEP_RANGE_DEG,
    )
    gyro = data.get("gyro_offset_mm")
    if gyro is None and targeting:
        p.add("gyro_offset_mm", "missing (a case with target images needs it, mm)")
    elif gyro is not None and not _is_number(gyro, *GYRO_OFFSET_RANGE_MM):
        p.add(
            "gyro_offset_mm",
            f"must be a number in [{GYRO_OFFSET_RANGE_MM[0]:g}, {GYRO_OFFSET_RANGE_MM[1]:g}] (mm), got {gyro!r}",
        )
    gyro_range = data.get("gyro_offset_range_mm")
    if gyro_range is not None and not _is_number(gyro_range, 0.0, MAX_GYRO_OFFSET_RANGE_MM):
        p.add(
            "gyro_offset_range_mm", f"must be a number from 0 to {MAX_GYRO_OFFSET_RANGE_MM:g} (mm), got {gyro_range!r}"
        )
        gyro_range = None
    selections = _parse_selections(data.get("selections"), views, p)
    truth = _parse_truth(data.get("ground_truth"), views, p)
    return RecordedCase(
        title=title if isinstance(title, str) else "",
        carm=carm
        or (None if precalibrated else CArmNominal(1.0, 0.5, 1.0)),  # placeholder: carm's problems are recorded
        views=tuple(views),
        calibration_object=paths["calibration_object"] or "",
        wrist_markers=paths["wrist_markers"] or "",
        arm=arm,
        joint_angles_deg=angles,
        joint_step_deg=steps if steps is not None else _default_joint_step(folder, arm),
        gyro_offset_mm=float(gyro) if _is_number(gyro, *GYRO_OFFSET_RANGE_MM) else None,
        gyro_offset_range_mm=None if gyro_range is None else float(gyro_range),
        selections=selections,
        ground_truth=truth,
        calibration_from=calibration_from,
        extra={k: v for k, v in data.items() if k not in _KNOWN_KEYS},
        folder=folder,
    )


def _default_joint_step(folder: Path, arm: str | None) -> tuple[float, ...]:
    """One 10-bit count of the case's own arm description (its problems are reported by ``_check_files``)."""
    if arm is not None and (folder / arm).is_file():
        try:
            return joint_step_deg(10, folder / arm)
        except PlannerError:
            pass
    return DEFAULT_JOINT_STEP_DEG


def _is_number(value: object, low: float = -MAX_MAGNITUDE, high: float = MAX_MAGNITUDE) -> bool:
    """A JSON number (not a bool), finite, within [low, high] (a huge int is out of range, not an error)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    try:
        number = float(value)
    except OverflowError:
        return False
    return math.isfinite(number) and low <= number <= high


def _relative_path(value: object, name: str, folder: Path, p: _Problems) -> str | None:
    """A path inside the case folder (checked lexically and after resolving links)."""
    if not isinstance(value, str) or not value:
        p.add(name, f"must be a file name relative to the case folder, got {value!r}")
        return None
    if "\0" in value or len(value) > 1024:
        p.add(name, f"must be a file name relative to the case folder, got {value[:80]!r}")
        return None
    rel = Path(value)
    try:
        root = folder.resolve()
        inside = not rel.is_absolute() and ".." not in rel.parts and (root / rel).resolve().is_relative_to(root)
    except (OSError, RuntimeError, ValueError) as exc:  # a link loop, a name too long
        p.add(name, f"path {value!r} cannot be resolved ({getattr(exc, 'strerror', None) or exc})")
        return None
    if not inside:
        p.add(name, f"path {value!r} leaves the case folder (paths must stay inside it)")
        return None
    return value


def _parse_carm(value: object, p: _Problems) -> CArmNominal | None:
    if not isinstance(value, dict):
        p.add("carm", f"must be an object with sid_mm, sod_mm, pixel_mm, got {value!r}")
        return None
    numbers = {}
    ranges = {"sid_mm": SID_RANGE_MM, "sod_mm": SID_RANGE_MM, "pixel_mm": PIXEL_SIZE_RANGE_MM}
    for key, (low, high) in ranges.items():
        v = value.get(key)
        if not _is_number(v, low, high):
            p.add(f"carm.{key}", f"must be a number > 0, within [{low:g}, {high:g}] mm, got {v!r}")
            v = None
        numbers[key] = v
    if all(v is not None for v in numbers.values()) and numbers["sod_mm"] >= numbers["sid_mm"]:
        p.add("carm.sod_mm", f"must be less than sid_mm ({numbers['sid_mm']}), got {numbers['sod_mm']}")
    size = value.get("image_size_px")
    if size is not None and not (
        isinstance(size, list)
        and len(size) == 2
        and all(isinstance(s, int) and not isinstance(s, bool) and 0 < s <= MAX_IMAGE_SIDE_PX for s in size)
    ):
        p.add("carm.image_size_px", f"must be [width, height] in whole pixels, got {size!r}")
        size = None
    if any(v is None for v in numbers.values()):
        return None
    return CArmNominal(*(float(numbers[k]) for k in ("sid_mm", "sod_mm", "pixel_mm")), tuple(size) if size else None)


def _parse_calibration_from(value: object, folder: Path, p: _Problems) -> str | None:
    if value is None:
        return None
    if not isinstance(value, str) or not value or value in (".", "..") or Path(value).name != value:
        p.add("calibration_from", f"must name a sibling case folder (a plain folder name), got {value!r}")
        return None
    if not os.path.lexists(folder.parent / value / CASE_FILE):
        p.add("calibration_from", f"no case {value!r} beside this one ({folder.parent / value / CASE_FILE} not found)")
        return None
    try:
        check_regular_file(folder.parent / value / CASE_FILE, "case")
        inside = (folder.parent / value).resolve().parent == folder.parent.resolve()
    except PlannerError as exc:
        p.add("calibration_from", str(exc))
        return None
    except (OSError, RuntimeError) as exc:
        p.add("calibration_from", f"{value!r} cannot be resolved ({exc})")
        return None
    if not inside:
        p.add(
            "calibration_from", f"{value!r} is a link out of {folder.parent} (the case must be a real sibling folder)"
        )
        return None
    return value


def _parse_views(value: object, folder: Path, shared_calibration: bool, p: _Problems) -> list[CaseView]:
    if not isinstance(value, list) or not 2 <= len(value) <= MAX_VIEWS:
        got = f"{len(value)} views" if isinstance(value, list) else repr(value)
        p.add("views", f"must be a list of at least 2 views (a stereo pair; at most {MAX_VIEWS}), got {got}")
        return []
    views, names = [], set()
    for i, v in enumerate(value):
        where = f"views[{i}]"
        if not isinstance(v, dict):
            p.add(where, f"must be an object, got {v!r}")
            continue
        name = v.get("name")
        if not isinstance(name, str) or not name:
            p.add(f"{where}.name", f"must be a non-empty string, got {name!r}")
            continue
        if name in names:
            p.add(f"{where}.name", f"duplicate view name {name!r}")
        names.add(name)
        calibration, distortion = _parse_precalibration(v, where, folder, p)
        ranges = {"orbital_deg": ORBITAL_RANGE_DEG, "lateral_mm": LATERAL_RANGE_MM}
        for key, (low, high) in ranges.items():
            if calibration is not None and v.get(key) is None:
                v = {**v, key: 0.0}  # nominal pose hints: optional beside another tool's calibration
            if not _is_number(v.get(key), low, high):
                p.add(f"{where}.{key}", f"must be a number in [{low:g}, {high:g}], got {v.get(key)!r}")
        cal = v.get("calibration_image")
        if calibration is not None:
            if cal is not None:
                p.add(f"{where}.calibration_image", "must be absent: the view carries its calibration in 'calibration'")
            cal = None
            if v.get("target_image") is None:
                p.add(f"{where}.target_image", "missing: a pre-calibrated view needs its target image")
        elif shared_calibration and cal is not None:
            p.add(
                f"{where}.calibration_image", "must be absent: the case takes its calibration from 'calibration_from'"
            )
        elif not shared_calibration:
            cal = _relative_path(cal, f"{where}.calibration_image", folder, p)
        tgt = v.get("target_image")
        if tgt is not None:
            tgt = _relative_path(tgt, f"{where}.target_image", folder, p)
        elif shared_calibration:
            p.add(f"{where}.target_image", "missing: a case that borrows its calibration must have target images")
        source = v.get("source")
        if source is not None and not isinstance(source, dict):
            p.add(f"{where}.source", f"must be an object, got {source!r}")
        if all(_is_number(v.get(key), *ranges[key]) for key in ranges):
            views.append(
                CaseView(
                    name, float(v["orbital_deg"]), float(v["lateral_mm"]), cal, tgt, source, calibration, distortion
                )
            )
    if views and any(v.calibration is not None for v in views) and not all(v.calibration is not None for v in views):
        p.add("views", "either every view carries a 'calibration' file (pre-calibrated) or none does")
    return views


def _parse_precalibration(v: dict, where: str, folder: Path, p: _Problems) -> tuple[dict | None, dict | None]:
    """A view's ``calibration`` {"format", "file"} and ``distortion`` blocks (spec: pre-calibrated views)."""
    block, distortion = v.get("calibration"), v.get("distortion")
    calibration = None
    if block is not None:
        if not isinstance(block, dict):
            p.add(f"{where}.calibration", f'must be an object {{"format": ..., "file": ...}}, got {block!r}')
        elif block.get("format") not in CALIBRATION_FORMATS:
            p.add(
                f"{where}.calibration.format",
                f"must be one of {', '.join(map(repr, CALIBRATION_FORMATS))}, got {block.get('format')!r}",
            )
        else:
            name = _relative_path(block.get("file"), f"{where}.calibration.file", folder, p)
            calibration = {"format": block["format"], "file": name} if name is not None else None
    if distortion is None:
        return calibration, None
    if block is None:
        p.add(f"{where}.distortion", "only a pre-calibrated view (with 'calibration') carries a distortion block")
        return calibration, None
    if not isinstance(distortion, dict):
        p.add(f"{where}.distortion", f"must be an object in the form `calibrate --json` prints, got {distortion!r}")
        return calibration, None
    try:
        model_from_dict(distortion)
    except PlannerError as exc:
        p.add(f"{where}.distortion", str(exc))
        return calibration, None
    return calibration, distortion


def _vector(
    value,
    n: int,
    name: str,
    p: _Problems,
    required: bool,
    positive: bool = False,
    limits: tuple[float, float] = (-MAX_MAGNITUDE, MAX_MAGNITUDE),
):
    if value is None:
        if required:
            p.add(name, f"missing (expected {n} numbers)")
        return None
    if not isinstance(value, list) or len(value) != n:
        got = f"{len(value)} values" if isinstance(value, list) else repr(value)
        p.add(name, f"must be a list of {n} numbers (θ1…θ5), got {got}")
        return None
    if not all(_is_number(v, *limits) and (v > 0 or not positive) for v in value):
        bounds = f"{'> 0, ' if positive else ''}in [{limits[0]:g}, {limits[1]:g}]"
        p.add(name, f"must hold {n} finite numbers {bounds} (degrees), got {value!r}")
        return None
    return tuple(float(v) for v in value)


def _pixel(value: object, name: str, p: _Problems) -> tuple[float, float] | None:
    if isinstance(value, list) and len(value) == 2 and all(_is_number(v, *PIXEL_RANGE_PX) for v in value):
        return (float(value[0]), float(value[1]))
    p.add(name, f"must be a pixel [x, y] of two finite numbers within ±{PIXEL_RANGE_PX[1]:g} px, got {value!r}")
    return None


def _parse_selections(
    value: object, views: list[CaseView], p: _Problems, prefix: str = "selections."
) -> dict[str, ViewSelection] | None:
    if value is None:
        return None
    per_view = parse_per_view(value, prefix.rstrip("."), [v.name for v in views], p)
    if per_view is None:
        return None
    out = {}
    for view_name, sel in per_view.items():
        selection = parse_selection(sel, f"{prefix}{view_name}", p)
        if selection is not None:
            out[view_name] = selection
    return out


def parse_per_view(
    value: object, where: str, view_names: list[str], p: _Problems, required: str | None = None
) -> dict | None:
    """A JSON object keyed by view name: its entries that name a view of the case.

    Args:
        value: the JSON value.
        where: its field name for messages (``selections``).
        view_names: the case's views (none known: every name is taken).
        p: collects the problems (not an object; a name that is no view; a view left out).
        required: what every view must have (``"verify image"``), or None if views may be left out.

    Returns:
        view name -> the raw entry, or None if ``value`` is not an object.
    """
    if not isinstance(value, dict):
        p.add(where or "(top level)", f"must be an object keyed by view name, got {value!r}")
        return None
    listed = ", ".join(sorted(view_names))
    for name in view_names if required else ():
        if name not in value:
            p.add(where, f"no {required} for view {name!r} (views: {listed})")
    out = {}
    for name, entry in value.items():
        if view_names and name not in view_names:
            p.add(f"{where}.{name}" if where else name, f"names no view of the case (views: {listed})")
            continue
        out[name] = entry
    return out


def parse_selection(
    value: object, where: str, p: _Problems, required_markers: tuple[str, ...] | None = None, paired: bool = False
) -> ViewSelection | None:
    """One view's picks, ``{"wrist_markers": {id: [x, y]}, "entry": [x, y], "target": [x, y]}``.

    Args:
        value: the JSON value.
        where: its field name for messages (``selections.0deg``).
        p: collects the problems.
        required_markers: if given, exactly these marker ids (all of them, no others).
        paired: entry and target must come together (both or neither).

    Returns:
        the selection (bad pixels left out), or None if ``value`` is not an object.
    """
    if not isinstance(value, dict):
        p.add(where, f"must be an object with 'wrist_markers' (and optionally 'entry', 'target'), got {value!r}")
        return None
    markers_in = value.get("wrist_markers", None if required_markers else {})
    markers = {}
    if not isinstance(markers_in, dict):
        p.add(f"{where}.wrist_markers", f"must be an object marker id -> [x, y], got {markers_in!r}")
    else:
        absent = [m for m in required_markers or () if m not in markers_in]
        if absent:
            p.add(
                f"{where}.wrist_markers",
                f"missing {', '.join(absent)} (all {len(required_markers)} markers are needed)",
            )
        for marker_id, px in markers_in.items():
            if required_markers and marker_id not in required_markers:
                p.add(f"{where}.wrist_markers.{marker_id}", f"unknown marker (expected {', '.join(required_markers)})")
                continue
            xy = _pixel(px, f"{where}.wrist_markers.{marker_id}", p)
            if xy is not None:
                markers[marker_id] = xy
    entry = _pixel(value["entry"], f"{where}.entry", p) if value.get("entry") is not None else None
    target = _pixel(value["target"], f"{where}.target", p) if value.get("target") is not None else None
    if paired and (value.get("entry") is None) != (value.get("target") is None):
        p.add(where, "give both 'entry' and 'target' or neither")
    return ViewSelection(markers, entry, target)


def parse_image_path(value: object, name: str, folder: Path, p: _Problems) -> str | None:
    """An image file inside the case folder (``_relative_path``) that exists.

    Returns:
        the path as written (relative to ``folder``), or None (the problem recorded in ``p``).
    """
    path = _relative_path(value, name, folder, p)
    if path is not None and not (folder / path).is_file():
        p.add(name, f"file {value!r} not found in the case folder")
        return None
    return path


def parse_joint_angles(value: object, name: str, p: _Problems, required: bool = True) -> tuple[float, ...] | None:
    """θ1…θ5 in degrees: a list of ``N_JOINTS`` finite numbers (None if absent and not required)."""
    return _vector(value, N_JOINTS, name, p, required=required)


def _array(value: object, shape: tuple[int, ...], name: str, p: _Problems) -> np.ndarray | None:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        arr = None
    ok = (
        arr is not None
        and arr.ndim == len(shape)
        and all(s == -1 or s == t for s, t in zip(shape, arr.shape))
        and np.all(np.isfinite(arr))
        and np.all(np.abs(arr) <= MAX_MAGNITUDE)
    )
    if not ok:
        want = " x ".join("N" if s == -1 else str(s) for s in shape)
        p.add(name, f"must be a {want} array of finite numbers, got {str(value)[:60]!r}")
        return None
    return arr


def _parse_truth(value: object, views: list[CaseView], p: _Problems) -> GroundTruth | None:
    targeting = any(v.target_image is not None for v in views)
    if value is None:
        return None
    if not isinstance(value, dict):
        p.add("ground_truth", f"must be an object, got {value!r}")
        return None
    entry = target = None
    if value.get("entry_world_mm") is not None or targeting:
        entry = _array(value.get("entry_world_mm"), (3,), "ground_truth.entry_world_mm", p)
    if value.get("target_world_mm") is not None or targeting:
        target = _array(value.get("target_world_mm"), (3,), "ground_truth.target_world_mm", p)
    angles = value.get("joint_angles_deg")
    angles = _array(angles, (N_JOINTS,), "ground_truth.joint_angles_deg", p) if angles is not None else None
    T = value.get("T_world_base")
    T = _array(T, (4, 4), "ground_truth.T_world_base", p) if T is not None else None
    truth_views = {}
    names = {v.name for v in views}
    views_in = value.get("views", {})
    if not isinstance(views_in, dict):
        p.add("ground_truth.views", f"must be an object keyed by view name, got {views_in!r}")
        views_in = {}
    for view_name, vt in views_in.items():
        where = f"ground_truth.views.{view_name}"
        if view_name not in names or not isinstance(vt, dict):
            p.add(where, "must be an object for one of the case's views")
            continue
        fields = {}
        for key, shape in _TRUTH_ARRAYS.items():
            if vt.get(key) is not None:
                fields[key] = _array(vt[key], shape, f"{where}.{key}", p)
        for key in ("calibration_distortion", "target_distortion"):
            if vt.get(key) is not None:
                if isinstance(vt[key], dict):
                    fields[key] = vt[key]
                else:
                    p.add(f"{where}.{key}", f"must be an object, got {vt[key]!r}")
        truth_views[view_name] = ViewTruth(**fields)
    scene, plan = value.get("scene"), value.get("plan")
    for key, block in (("scene", scene), ("plan", plan)):
        if block is not None and not isinstance(block, dict):
            p.add(f"ground_truth.{key}", f"must be an object, got {block!r}")
    if targeting and (entry is None or target is None):
        return None
    extra = {k: v for k, v in value.items() if k not in _TRUTH_KEYS}
    return GroundTruth(entry, target, angles, T, truth_views, scene, plan, extra)


def _check_files(case: RecordedCase, folder: Path, p: _Problems, check_images: bool) -> None:
    """The files a parsed case names exist and parse; images decode and agree in size; picks are inside."""
    markers = None
    if case.calibration_object:
        try:
            read_calibration_object(folder / case.calibration_object)
        except PlannerError as exc:
            p.add("calibration_object", str(exc))
    if case.wrist_markers:
        try:
            markers = read_wrist_markers(folder / case.wrist_markers)
        except PlannerError as exc:
            p.add("wrist_markers", str(exc))
    if case.arm is not None:
        try:
            read_json(folder / case.arm, "json")
            load_readout_mapping(folder / case.arm)
        except PlannerError as exc:
            p.add("arm", str(exc))
    sizes: dict[str, tuple[int, int]] = {}
    for i, view in enumerate(case.views):
        for kind in IMAGE_KINDS:
            if kind == "target" and view.target_image is None:
                continue
            if kind == "calibration" and view.calibration_image is None and case.calibration_from is None:
                continue  # a bad or missing name: already reported
            field_name = f"views[{i}].{kind}_image"
            try:
                path = case.image_path(view.name, kind)
            except PlannerError as exc:
                p.add(field_name, str(exc))
                continue
            if not os.path.lexists(path):
                p.add(field_name, f"file {str(path.relative_to(folder.parent))!r} not found")
                continue
            try:
                check_regular_file(path, "image")  # a FIFO, a device, a dangling link: refused by name
            except PlannerError as exc:
                p.add(field_name, str(exc))
                continue
            if check_images:
                try:
                    image = read_image(path)
                except PlannerError as exc:
                    p.add(field_name, f"unreadable image ({exc})")
                    continue
                sizes[f"{view.name} {kind}"] = (image.shape[1], image.shape[0])
    stated = case.carm.image_size_px if case.carm is not None else None
    expected = stated or (next(iter(sizes.values())) if sizes else None)
    for label, size in sizes.items():
        if size != expected:
            p.add(
                "views",
                f"{label} image is {size[0]}x{size[1]} px, expected {expected[0]}x{expected[1]} px "
                f"({'carm.image_size_px' if stated else 'the size of the first image'})",
            )
    _check_calibration_files(case, folder, sizes, p)
    _check_selections(case, markers, expected, p)


def _check_calibration_files(case: RecordedCase, folder: Path, sizes: dict[str, tuple[int, int]], p: _Problems) -> None:
    """Pre-calibrated views: each file parses, fits its image's size, and the views share a field."""
    from planner3d.geometry.frusta import check_common_field  # scipy: only for cases that need it
    from planner3d.io.calibration_files import read_calibration_file

    cameras = {}
    for i, view in enumerate(case.views):
        if view.calibration is None:
            continue
        size = sizes.get(f"{view.name} target") or (case.carm.image_size_px if case.carm is not None else None)
        if size is None and view.calibration["format"] == "dlt11":
            try:  # images not read: check the file's form only (a DLT's y axis needs the image height)
                read_calibration_file(folder / view.calibration["file"], "dlt11", (1, 1))
            except PlannerError as exc:
                p.add(f"views[{i}].calibration.file", str(exc))
            continue
        try:
            P, file_size = read_calibration_file(folder / view.calibration["file"], view.calibration["format"], size)
        except PlannerError as exc:
            p.add(f"views[{i}].calibration.file", str(exc))
            continue
        if file_size is not None and size is not None and tuple(file_size) != tuple(size):
            p.add(
                f"views[{i}].calibration.file",
                f"{view.calibration['file']} is for {file_size[0]}x{file_size[1]} px images, "
                f"but the target image {view.target_image} is {size[0]}x{size[1]} px",
            )
            continue
        if file_size or size:
            cameras[view.name] = (P, tuple(file_size or size))
    names = list(cameras)
    for a, b in zip(names, names[1:]):
        try:
            check_common_field(cameras[a][0], cameras[a][1], cameras[b][0], cameras[b][1], (a, b))
        except PlannerError as exc:
            p.add("views", str(exc))


def _check_selections(
    case: RecordedCase, markers: MarkerSet | None, size, p: _Problems, prefix: str = "selections."
) -> None:
    views = {v.name: v for v in case.views}
    for view_name, sel in (case.selections or {}).items():
        where = f"{prefix}{view_name}"
        if view_name not in views:
            continue  # the views themselves were refused
        if views[view_name].target_image is None:
            p.add(where, "the view has no target image to pick in")
        points = dict(sel.wrist_markers)
        if markers is not None:
            for marker_id in sel.wrist_markers:
                if marker_id not in markers.ids:
                    p.add(
                        f"{where}.wrist_markers.{marker_id}",
                        f"names no marker of {case.wrist_markers} (markers: {', '.join(markers.ids)})",
                    )
        points.update({k: v for k, v in (("entry", sel.entry), ("target", sel.target)) if v is not None})
        if size is None:
            continue
        for key, (x, y) in points.items():
            if not (-0.5 <= x <= size[0] - 0.5 and -0.5 <= y <= size[1] - 0.5):
                p.add(f"{where}.{key}", f"pixel ({x}, {y}) lies outside the {size[0]}x{size[1]} image")


def read_selections(path: str | Path, case: RecordedCase) -> dict[str, ViewSelection]:
    """Picks for ``case`` from a JSON file holding one object in the form of ``case.json``'s
    ``selections`` (a trainee's saved picks), checked as the case's own are: known views with
    target images, known marker ids, pixels of two finite numbers inside the image.

    Raises:
        PlannerError: unreadable file, invalid JSON, or every bad field listed
            ("PICKS.json: field '0deg.entry': reason").
    """
    path = Path(path)
    data = read_json(path, "json")  # a regular file, size-capped, bounded JSON
    problems = _Problems(str(path))
    if not isinstance(data, dict):
        raise PlannerError(
            f"{path}: must hold one JSON object keyed by view name (the form of case.json's selections), got {type(data).__name__}"
        )
    selections = _parse_selections(data, list(case.views), problems, prefix="") or {}
    markers = case.load_wrist_markers() if case.folder is not None else None
    size = case.carm.image_size_px
    if size is None and case.folder is not None and case.views and case.views[0].target_image is not None:
        shape = case.load_image(case.views[0].name, "target").shape
        size = (shape[1], shape[0])
    _check_selections(replace(case, selections=selections), markers, size, problems, prefix="")
    for view in (v for v in case.views if v.target_image is not None):  # a plan needs every pick of every view
        selection = selections.get(view.name)
        lacking = (
            []
            if selection is None
            else [m for m in (markers.ids if markers else ()) if m not in selection.wrist_markers]
        )
        lacking += [] if selection is None else [k for k in ("entry", "target") if getattr(selection, k) is None]
        if selection is None and view.name not in data:
            problems.add(view.name, "missing: every view's picks are needed (the four wrist markers, entry and target)")
        elif lacking:
            problems.add(view.name, f"picks missing: {', '.join(lacking)} (a plan needs all of them)")
    if problems.items:
        raise PlannerError(f"{path}: picks refused, {len(problems.items)} problem(s): " + "; ".join(problems.items))
    return selections


# ----------------------------------------------------------------------------------------------
# Writing


def _as_list(value) -> list | None:
    return None if value is None else np.asarray(value, dtype=np.float64).tolist()


def _view_truth_json(vt: ViewTruth) -> dict:
    out: dict = {}
    for key in _TRUTH_ARRAYS:
        if getattr(vt, key) is not None:
            out[key] = _as_list(getattr(vt, key))
    for key in ("calibration_distortion", "target_distortion"):
        if getattr(vt, key) is not None:
            out[key] = dict(getattr(vt, key))
    return out


def _truth_json(truth: GroundTruth) -> dict:
    out: dict = {}
    if truth.entry_world_mm is not None:
        out["entry_world_mm"] = _as_list(truth.entry_world_mm)
    if truth.target_world_mm is not None:
        out["target_world_mm"] = _as_list(truth.target_world_mm)
    if truth.joint_angles_deg is not None:
        out["joint_angles_deg"] = _as_list(truth.joint_angles_deg)
    if truth.T_world_base is not None:
        out["T_world_base"] = _as_list(truth.T_world_base)
    if truth.views:
        out["views"] = {name: _view_truth_json(vt) for name, vt in truth.views.items()}
    if truth.scene is not None:
        out["scene"] = dict(truth.scene)
    if truth.plan is not None:
        out["plan"] = dict(truth.plan)
    out.update(truth.extra)
    return out


def case_to_json(case: RecordedCase) -> dict:
    """The ``case.json`` object of a case (contract fields first, then the optional ones)."""
    out: dict = {"format": FORMAT, "version": VERSION, "title": case.title}
    for key in ("calibration_object", "wrist_markers"):
        if getattr(case, key) or not case.precalibrated:
            out[key] = getattr(case, key)
    if case.arm is not None:
        out["arm"] = case.arm
    if case.calibration_from is not None:
        out["calibration_from"] = case.calibration_from
    if case.carm is not None:
        carm: dict = {"sid_mm": case.carm.sid_mm, "sod_mm": case.carm.sod_mm, "pixel_mm": case.carm.pixel_mm}
        if case.carm.image_size_px is not None:
            carm["image_size_px"] = list(case.carm.image_size_px)
        out["carm"] = carm
    views = []
    for v in case.views:
        view: dict = {"name": v.name, "orbital_deg": v.orbital_deg, "lateral_mm": v.lateral_mm}
        if v.calibration_image is not None:
            view["calibration_image"] = v.calibration_image
        if v.target_image is not None:
            view["target_image"] = v.target_image
        if v.source is not None:
            view["source"] = dict(v.source)
        if v.calibration is not None:
            view["calibration"] = dict(v.calibration)
        if v.distortion is not None:
            view["distortion"] = dict(v.distortion)
        views.append(view)
    out["views"] = views
    if case.joint_angles_deg is not None:
        out["joint_angles_deg"] = list(case.joint_angles_deg)
    if case.has_arm or not case.precalibrated:
        out["joint_step_deg"] = list(case.joint_step_deg)
    if case.gyro_offset_mm is not None:
        out["gyro_offset_mm"] = case.gyro_offset_mm
    if case.gyro_offset_range_mm is not None:
        out["gyro_offset_range_mm"] = case.gyro_offset_range_mm
    if case.selections is not None:
        out["selections"] = {
            name: {
                "wrist_markers": {k: list(xy) for k, xy in sel.wrist_markers.items()},
                **({"entry": list(sel.entry)} if sel.entry is not None else {}),
                **({"target": list(sel.target)} if sel.target is not None else {}),
            }
            for name, sel in case.selections.items()
        }
    if case.ground_truth is not None:
        out["ground_truth"] = _truth_json(case.ground_truth)
    out.update(case.extra)
    return out


CaseFile = np.ndarray | bytes | str | Path


def write_case(
    case: RecordedCase,
    folder: str | Path,
    files: Mapping[str, CaseFile],
    *,
    overwrite: bool = False,
) -> RecordedCase:
    """Write a whole case atomically and return it as read back.

    Everything goes into a temporary sibling folder, which is then validated with ``load_case``
    and renamed into place (``io.saves.replace_folder``: fsync'ed; killed at any step, the next
    load or write finds the old case or the new one there); on any problem nothing is left behind.
    Copied images carry their pixels and geometry, never patient data (``io.deidentify``).

    Args:
        case: the case (its ``folder`` is ignored).
        folder: the case folder to create.
        files: relative file name -> content: an image array (H, W) uint8/uint16 (encoded from the
            name's suffix), bytes, or a path (str or Path) of a file to copy. ``case.json`` is
            written from ``case`` and must not be in ``files``.
        overwrite: replace an existing case folder (default: refuse).

    Raises:
        PlannerError: the folder exists (and not ``overwrite``), a file name leaves the folder.
        CaseError: the written case does not load (every problem listed).
    """
    folder = Path(folder)
    recover_folder(folder)  # finish an earlier save that was killed (io.saves)
    if folder.exists() and not overwrite:
        raise PlannerError(f"{folder}: a case (or file) already exists there; refusing to overwrite it")
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=temp_sibling_prefix(folder), suffix=".tmp", dir=folder.parent))
    os.chmod(tmp, 0o777 & ~current_umask())  # mkdtemp makes 0700: the case folder gets the user's usual mode
    try:
        for name, content in files.items():
            rel = Path(name)
            if name == CASE_FILE or rel.is_absolute() or ".." in rel.parts:
                raise PlannerError(f"{folder}: cannot write file {name!r} into a case (stays inside, not {CASE_FILE})")
            target = tmp / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            if isinstance(content, np.ndarray):
                write_image(target, content)
            elif isinstance(content, bytes):
                write_bytes_atomic(target, content)
            else:
                copy_without_identifiers(content, target)
        try:
            text = json.dumps(case_to_json(case), indent=1, allow_nan=False) + "\n"
        except ValueError as exc:
            raise PlannerError(f"{folder}: the case holds a non-finite number, not written ({exc})") from None
        write_bytes_atomic(tmp / CASE_FILE, text.encode("utf-8"))
        load_case(tmp)
        _replace_folder(tmp, folder, overwrite)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return replace(load_case(folder, check_images=False), folder=folder)


def _replace_folder(tmp: Path, folder: Path, overwrite: bool) -> None:
    if folder.exists() and not overwrite:
        raise PlannerError(f"{folder}: appeared while writing; refusing to overwrite it")
    replace_folder(tmp, folder)  # fsync'ed, and never without a case at ``folder`` after recovery


def case_files(case: RecordedCase) -> dict[str, Path]:
    """The files of a loaded case that live in its own folder (relative name -> path), for copying."""
    folder = case._require_folder()
    names = [n for n in (case.calibration_object, case.wrist_markers) if n] + ([case.arm] if case.arm else [])
    for v in case.views:
        names += [n for n in (v.calibration_image, v.target_image) if n is not None]
        names += [v.calibration["file"]] if v.calibration is not None else []
    verify = case.extra.get("verify")  # workflow.verify's block: its images are the case's files too
    if isinstance(verify, dict) and isinstance(verify.get("views"), dict):
        names += [
            v["target_image"]
            for v in verify["views"].values()
            if isinstance(v, dict) and isinstance(v.get("target_image"), str)
        ]
    return {n: folder / n for n in names}


def trainee_copy(
    source: str | Path, destination: str | Path, *, share_calibration: bool = True, overwrite: bool = False
) -> RecordedCase:
    """A rehearsal copy of a case: selections removed, ground truth kept (for scoring).

    Args:
        source: the expert's case folder.
        destination: the new case folder.
        share_calibration: when the destination is a sibling of the source, take the calibration
            images through ``calibration_from`` instead of copying them.
        overwrite: replace an existing destination.

    Returns:
        the copy, as read back.
    """
    source, destination = Path(source), Path(destination)
    case = load_case(source)
    files = case_files(case)
    views = case.views
    calibration_from = case.calibration_from
    same_parent = source.resolve().parent == destination.resolve().parent
    if calibration_from is None and share_calibration and same_parent:
        calibration_from = source.name
        views = tuple(replace(v, calibration_image=None) for v in views)
        for v in case.views:
            files.pop(v.calibration_image, None)  # type: ignore[arg-type]
    elif calibration_from is not None and not same_parent:
        raise PlannerError(
            f"{source}: takes its calibration from {calibration_from!r}; its trainee copy must be a sibling folder"
        )
    title = case.title if case.title.endswith(TRAINEE_TITLE) else case.title + TRAINEE_TITLE
    copy = replace(case, title=title, selections=None, views=views, calibration_from=calibration_from, folder=None)
    return write_case(copy, destination, files, overwrite=overwrite)
