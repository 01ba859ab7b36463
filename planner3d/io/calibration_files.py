"""Another tool's camera calibration: MayaCam 2.0 and the 11-parameter DLT (XROMM / XMALab), both ways.

Both formats hold one pinhole camera; here each becomes (or is made from) our P, which maps
world mm to pixels in *our* frame: x right, y down, the centre of the top-left pixel at (0, 0).

Pixel frames, established from XMALab's source (github.com/XROMMPackages/xmalab, read at commit
ce5f06ec, file ``src/core/Camera.cpp``; ``src/processing/MarkerDetection.cpp`` for the frame its
points are measured in):

- XMALab measures marker centres with OpenCV (``cv::moments`` of contours, SimpleBlobDetector
  key points) in pixel-index coordinates, so its internal frame is OpenCV's: x right, y down,
  top-left pixel *centre* at (0, 0) -- ours. ``Camera::saveMayaCamVersion2`` writes its camera
  matrix, rotation and translation as they are (``K [R | t]``, K = ``cameramatrix``, R from the
  calibration image's Rodrigues vector), so a **MayaCam 2.0** file needs no conversion. The
  same file's other exporters confirm the pixel-centre origin: they flip y as ``(height - 1) - y``
  (a corner origin would flip as ``height - y``) and add 1 "for coordinates from 1" (MATLAB's
  1-based pixel centres).
- ``Camera::getDLT`` (what XMALab's "Export DLT" writes) first flips y with
  ``c_y' = (height - 1) - c_y`` and negates R's rows 0 and 2 and t's x and z ("adjust y -
  inversion"), then adds the third row to rows one and two ("+1 for x coordinates from 1") and
  divides by P[2, 3]. So the **DLT11** image frame is the MATLAB/DLTdv one: 1-based pixel
  centres, y *up* from the bottom row: u = x + 1, v = height - y. Converting needs the image
  height, which a DLT file does not carry (the case's image gives it).

MayaCam 2.0 text (as XMALab writes it; ``ExternalCalibrationFrame.cpp`` reads it back)::

    image size
    1760,1760

    camera matrix
    fx,s,cx
    0,fy,cy
    0,0,1

    rotation
    r11,r12,r13
    ...

    translation
    tx
    ty
    tz

optionally followed by ``undistortion`` and OpenCV's eight model coefficients; a file with a
non-zero undistortion block is refused (undistort the images in XMALab, or give the view a
``distortion`` block in our form).

DLT11 text: L1 ... L11, one per line (u = (L1 X + L2 Y + L3 Z + L4) / (L9 X + L10 Y + L11 Z + 1),
v likewise with L5 ... L8), L12 = 1 implied. XMALab's "MergedDlts" CSV (one column per camera)
is refused with a message naming the column count.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from planner3d.errors import PlannerError
from planner3d.geometry.camera import decompose_projection, normalise_projection
from planner3d.io.file_names import file_in, safe_stem
from planner3d.io.images import write_bytes_atomic
from planner3d.safe_files import read_text

if TYPE_CHECKING:
    from planner3d.geometry.calibration import ViewCalibration

Array = npt.NDArray[np.float64]

#: ``views[i].calibration.format`` values of a pre-calibrated case (``planner3d.io.case``).
FORMATS = ("mayacam2", "dlt11")
#: A MayaCam rotation must be orthonormal to this (the files hold 12 significant digits).
ROTATION_TOLERANCE = 1e-6
#: Largest magnitudes read: camera-matrix entries, px; translation, mm (a kilometre); DLT coefficients.
MAX_PIXELS_MAGNITUDE = 1e7
MAX_TRANSLATION_MM = 1e6
MAX_DLT_MAGNITUDE = 1e12
#: Smallest focal length a MayaCam camera matrix may state, px (below it the camera is at infinity).
MIN_FOCAL_PX = 1.0
#: Largest image side a calibration file may state, px (as a case's ``carm.image_size_px``).
MAX_IMAGE_SIDE_PX = 100_000
#: Significant digits written (XMALab writes 12).
DIGITS = 12


@dataclass(frozen=True, eq=False)
class MayaCam:
    """One MayaCam 2.0 camera: a world point X (mm) maps to K (R X + t), pixels in our frame.

    Attributes:
        image_size_px: (width, height).
        K: shape (3, 3), camera matrix, px.
        R: shape (3, 3), rotation world -> camera.
        t: shape (3,), translation, mm.
    """

    image_size_px: tuple[int, int]
    K: Array
    R: Array
    t: Array

    @property
    def P(self) -> Array:
        """shape (3, 4), K [R | t], unit norm with det(P[:, :3]) > 0."""
        return normalise_projection(self.K @ np.hstack([self.R, self.t[:, np.newaxis]]))


class CalibrationFileError(PlannerError):
    """A calibration file that cannot be read (the message names the file, line and expectation)."""


def _lines(path: Path) -> list[str]:
    """The file's lines, read as untrusted (``safe_files``: a regular file, 1 MiB at most, UTF-8)."""
    if not os.path.lexists(path):
        raise CalibrationFileError(f"{path}: calibration file not found")
    try:
        return read_text(path, "calibration").splitlines()
    except PlannerError as exc:
        raise CalibrationFileError(f"{exc} (expected a MayaCam 2.0 or DLT11 text file)") from None


def _numbers(path: Path, lines: list[str], index: int, count: int, what: str) -> list[float]:
    """The ``count`` comma-separated finite numbers on line ``index`` (0-based) of a file."""
    if index >= len(lines):
        raise CalibrationFileError(
            f"{path}: line {index + 1}: expected {what} ({count} comma-separated numbers), got the end of the file"
        )
    text = lines[index].strip()
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != count or not all(np.isfinite(values)):
        raise CalibrationFileError(
            f"{path}: line {index + 1}: expected {what} ({count} comma-separated numbers), got {text[:60]!r}"
        )
    return values


def _section(path: Path, lines: list[str], index: int, title: str) -> int:
    """Skip blank lines from ``index``; the next line must be ``title``; returns the line after it."""
    while index < len(lines) and not lines[index].strip():
        index += 1
    got = lines[index].strip() if index < len(lines) else "the end of the file"
    if got.lower() != title:
        raise CalibrationFileError(
            f"{path}: line {index + 1}: expected the section title {title!r} (MayaCam 2.0), got {got[:60]!r}"
        )
    return index + 1


def read_mayacam(path: str | Path) -> MayaCam:
    """Read a MayaCam 2.0 file (XMALab's export); pixels are already in our frame (module docstring).

    Raises:
        CalibrationFileError: a missing section, a line without the expected numbers (line number
            and expectation in the message), a rotation that is not a rotation, a camera matrix
            that is not upper triangular with positive focal lengths, a non-zero undistortion block.
    """
    path = Path(path)
    lines = _lines(path)
    i = _section(path, lines, 0, "image size")
    width, height = _numbers(path, lines, i, 2, "the image size 'width,height'")
    if not (width == int(width) > 0 and height == int(height) > 0 and max(width, height) <= MAX_IMAGE_SIDE_PX):
        raise CalibrationFileError(
            f"{path}: line {i + 1}: the image size must be two whole numbers in [1, {MAX_IMAGE_SIDE_PX}], "
            f"got {lines[i].strip()[:60]!r}"
        )
    i = _section(path, lines, i + 1, "camera matrix")
    K = np.array([_numbers(path, lines, i + r, 3, f"camera-matrix row {r + 1}") for r in range(3)])
    i = _section(path, lines, i + 3, "rotation")
    R = np.array([_numbers(path, lines, i + r, 3, f"rotation row {r + 1}") for r in range(3)])
    i = _section(path, lines, i + 3, "translation")
    t = np.array([_numbers(path, lines, i + r, 1, f"translation component {'xyz'[r]} (mm)")[0] for r in range(3)])
    if not (np.allclose(K[2], [0, 0, 1]) and abs(K[1, 0]) <= 1e-9 * K[1, 1] and K[0, 0] > 0 and K[1, 1] > 0):
        raise CalibrationFileError(
            f"{path}: field 'camera matrix': expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, "
            f"got {K.tolist()}"
        )
    if min(K[0, 0], K[1, 1]) < MIN_FOCAL_PX:
        raise CalibrationFileError(
            f"{path}: field 'camera matrix': expected focal lengths fx, fy of at least {MIN_FOCAL_PX:g} px "
            f"(a C-arm's are thousands), got fx {K[0, 0]:g}, fy {K[1, 1]:g}"
        )
    with np.errstate(all="ignore"):  # entries of 1e300 overflow: not a rotation, said below
        orthonormal = bool(np.max(np.abs(R @ R.T - np.eye(3))) <= ROTATION_TOLERANCE)
    if not orthonormal or np.linalg.det(R) < 0:
        raise CalibrationFileError(
            f"{path}: field 'rotation': expected a rotation matrix (orthonormal, det +1), got {R.tolist()}"
        )
    if np.max(np.abs(K)) > MAX_PIXELS_MAGNITUDE:
        raise CalibrationFileError(
            f"{path}: field 'camera matrix': expected entries within ±{MAX_PIXELS_MAGNITUDE:g} px, got {K.tolist()}"
        )
    if np.max(np.abs(t)) > MAX_TRANSLATION_MM:
        raise CalibrationFileError(
            f"{path}: field 'translation': expected components within ±{MAX_TRANSLATION_MM:g} mm, got {t.tolist()}"
        )
    _check_no_undistortion(path, lines, i + 3)
    camera = MayaCam((int(width), int(height)), K, R, t)
    _checked_projection(path, lambda: camera.P, "'camera matrix', 'rotation' and 'translation'")
    return camera


def _checked_projection(path: Path, make, fields: str) -> Array:
    """``make()``'s P, refused naming the file and its ``fields`` when it is no finite camera: P finite,
    its left 3x3 well away from singular (as ``decompose_projection`` needs: a camera centre not at
    infinity), so that nothing deeper in the planner meets a camera it cannot use."""
    try:
        with np.errstate(all="ignore"):
            P = make()
            if np.all(np.isfinite(P)):
                decompose_projection(P)
    except (PlannerError, ValueError, np.linalg.LinAlgError):
        raise CalibrationFileError(
            f"{path}: field {fields}: expected a finite camera (its source not at infinity), got a projection "
            "whose left 3x3 has no usable inverse (no camera centre)"
        ) from None
    if not np.all(np.isfinite(P)):
        raise CalibrationFileError(
            f"{path}: field {fields}: expected a finite camera, got a projection matrix with non-finite entries"
        )
    return P


def _check_no_undistortion(path: Path, lines: list[str], index: int) -> None:
    rest = [(k, line.strip()) for k, line in enumerate(lines[index:], index) if line.strip()]
    if not rest:
        return
    k, title = rest[0]
    if title.lower() != "undistortion":
        raise CalibrationFileError(
            f"{path}: line {k + 1}: expected the end of the file or an 'undistortion' section, got {title[:60]!r}"
        )
    values = []
    for k, text in rest[1:]:
        try:
            values += [float(v) for v in text.split(",")]
        except ValueError:
            raise CalibrationFileError(
                f"{path}: line {k + 1}: expected undistortion coefficients, got {text[:60]!r}"
            ) from None
    if any(abs(v) > 1e-9 for v in values):  # smaller moves a pixel by < 1e-5 px: zero as written by another tool
        raise CalibrationFileError(
            f"{path}: an 'undistortion' block with non-zero OpenCV coefficients is not supported: "
            "undistort the images in XMALab first, or give the view a 'distortion' block"
        )


def mayacam_from_projection(P: npt.ArrayLike, image_size_px: tuple[int, int]) -> MayaCam:
    """K, R, t of a finite camera P (RQ decomposition, ``decompose_projection``); t = -R C."""
    K, R, C = decompose_projection(P)
    return MayaCam((int(image_size_px[0]), int(image_size_px[1])), K, R, -R @ C)


def mayacam_text(camera: MayaCam) -> str:
    """The MayaCam 2.0 text of a camera, laid out as XMALab writes it."""

    def row(values) -> str:
        return ",".join(f"{float(v):.{DIGITS}g}" for v in values)

    width, height = camera.image_size_px
    parts = [
        "image size",
        f"{width},{height}",
        "",
        "camera matrix",
        *(row(r) for r in camera.K),
        "",
        "rotation",
        *(row(r) for r in camera.R),
        "",
        "translation",
        *(row([v]) for v in camera.t),
    ]
    return "\n".join(parts) + "\n"


def write_mayacam(path: str | Path, camera: MayaCam) -> None:
    """Write a MayaCam 2.0 file atomically."""
    write_bytes_atomic(Path(path), mayacam_text(camera).encode("utf-8"))


def _dlt_frame(height: int) -> Array:
    """A, shape (3, 3), with [x, y, 1] = A [u, v, 1]: DLT11 (1-based, y up) -> our frame."""
    return np.array([[1.0, 0.0, -1.0], [0.0, -1.0, float(height)], [0.0, 0.0, 1.0]])


def projection_from_dlt11(coefficients: npt.ArrayLike, image_height_px: int) -> Array:
    """Our P (3, 4) from the 11 DLT coefficients (XMALab's image frame, module docstring)."""
    L = np.append(np.asarray(coefficients, dtype=np.float64), 1.0).reshape(3, 4)
    return normalise_projection(_dlt_frame(image_height_px) @ L)


def dlt11_from_projection(P: npt.ArrayLike, image_height_px: int) -> Array:
    """The 11 DLT coefficients (11,) of our P, in XMALab's DLT image frame, L12 = 1.

    Raises:
        PlannerError: P[2, 3] = 0 in that frame (the world origin on the camera's principal
            plane: the DLT's normalisation L12 = 1 is impossible).
    """
    L = np.linalg.inv(_dlt_frame(image_height_px)) @ np.asarray(P, dtype=np.float64)
    if abs(L[2, 3]) < 1e-12 * np.linalg.norm(L):
        raise PlannerError("the world origin lies on the camera's principal plane: no DLT with L12 = 1 exists")
    return (L / L[2, 3]).ravel()[:11]


def read_dlt11(path: str | Path, image_height_px: int) -> Array:
    """Our P (3, 4) from a DLT11 file (one coefficient per line) and the image height.

    Raises:
        CalibrationFileError: not 11 numbers one per line (line number and expectation in the
            message), a multi-camera merged file, or coefficients that describe no camera.
    """
    path = Path(path)
    lines = [(k, line.strip()) for k, line in enumerate(_lines(path)) if line.strip()]
    values = []
    for k, text in lines:
        if "," in text:
            raise CalibrationFileError(
                f"{path}: line {k + 1}: expected one DLT coefficient per line, got {len(text.split(','))} "
                "comma-separated values (a merged multi-camera file? give each camera its own column as a file)"
            )
        try:
            value = float(text)
        except ValueError:
            value = float("nan")
        if not np.isfinite(value):
            raise CalibrationFileError(
                f"{path}: line {k + 1}: expected DLT coefficient L{len(values) + 1} (a number), got {text[:60]!r}"
            )
        values.append(value)
    if len(values) != 11:
        raise CalibrationFileError(
            f"{path}: expected the 11 DLT coefficients L1..L11, one per line (L12 = 1), got {len(values)}"
        )
    if max(abs(v) for v in values) > MAX_DLT_MAGNITUDE:
        raise CalibrationFileError(f"{path}: DLT coefficients must be within ±{MAX_DLT_MAGNITUDE:g}, got {values}")
    return _checked_projection(path, lambda: projection_from_dlt11(values, image_height_px), "'L1..L11'")


def dlt11_text(P: npt.ArrayLike, image_height_px: int) -> str:
    """The DLT11 file text of P: L1..L11, one per line."""
    return "\n".join(f"{v:.{DIGITS + 3}g}" for v in dlt11_from_projection(P, image_height_px)) + "\n"


def write_dlt11(path: str | Path, P: npt.ArrayLike, image_height_px: int) -> None:
    """Write a DLT11 file atomically (XMALab's DLT image frame)."""
    write_bytes_atomic(Path(path), dlt11_text(P, image_height_px).encode("utf-8"))


def read_calibration_file(
    path: str | Path, fmt: str, image_size_px: tuple[int, int] | None
) -> tuple[Array, tuple[int, int] | None]:
    """P (3, 4) in our frame and the file's image size (MayaCam) or None (DLT11).

    Args:
        path: the file.  fmt: ``"mayacam2"`` or ``"dlt11"``.
        image_size_px: (width, height) of the view's image; a DLT11 needs its height.

    Raises:
        CalibrationFileError: unreadable or malformed, or a DLT11 without an image size.
    """
    if fmt == "mayacam2":
        camera = read_mayacam(path)
        return camera.P, camera.image_size_px
    if fmt == "dlt11":
        if image_size_px is None:
            raise CalibrationFileError(
                f"{path}: a DLT11 calibration needs the view's image (its height sets the DLT's y axis)"
            )
        return read_dlt11(path, image_size_px[1]), None
    raise CalibrationFileError(f"{path}: unknown calibration format {fmt!r} (expected one of {', '.join(FORMATS)})")


def export_calibrations(
    folder: str | Path,
    views: Mapping[str, ViewCalibration],
    image_size_px: tuple[int, int],
    formats: tuple[str, ...] = FORMATS,
) -> list[Path]:
    """Write each view's calibration for other tools (XMALab): MayaCam 2.0 and/or DLT11 files.

    P maps world points to *distortion-corrected* pixels, so beside each view's file goes its
    distortion block (``NAME_distortion.json``, the form ``calibrate --json`` prints, raw <->
    corrected): another tool must undistort the raw images with it first. ``views.json`` holds
    the ``views`` entries of a pre-calibrated case that uses the files (add ``target_image``).

    Args:
        folder: the folder to write into (created).
        views: view name -> calibration.
        image_size_px: (width, height) of the images.
        formats: ``"mayacam2"``, ``"dlt11"`` or both.

    Returns:
        the files written.
    """
    folder = Path(folder)
    unknown = [f for f in formats if f not in FORMATS]
    if unknown:
        raise PlannerError(f"unknown calibration format(s) {unknown} (expected {', '.join(FORMATS)})")
    stems = {name: safe_stem(name) for name in views}  # a view name is the case's: never a path
    if len(set(stems.values())) != len(stems):
        raise PlannerError(f"{folder}: the view names {list(stems)} give the same file names {list(stems.values())}")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise PlannerError(f"{folder}: cannot create the export folder ({exc.strerror})") from None
    written, entries = [], []
    for name, view in views.items():
        distortion = file_in(folder, f"{stems[name]}_distortion.json")
        write_bytes_atomic(distortion, (json.dumps(view.distortion.to_dict(), indent=1) + "\n").encode("utf-8"))
        written.append(distortion)
        for fmt in formats:
            path = file_in(folder, f"{stems[name]}_{fmt}.txt")
            if fmt == "mayacam2":
                write_mayacam(path, mayacam_from_projection(view.P, image_size_px))
            else:
                write_dlt11(path, view.P, image_size_px[1])
            written.append(path)
        entries.append(
            {
                "name": name,
                "calibration": {"format": formats[0], "file": f"{stems[name]}_{formats[0]}.txt"},
                "distortion": view.distortion.to_dict(),
            }
        )
    index = folder / "views.json"
    write_bytes_atomic(index, (json.dumps({"views": entries}, indent=1) + "\n").encode("utf-8"))
    return written + [index]
