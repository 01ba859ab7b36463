"""MayaCam 2.0 and DLT11 files: against OpenCV's projection, against each other, and bad files refused."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from planner3d.geometry.camera import project
from planner3d.io.calibration_files import (
    CalibrationFileError,
    dlt11_from_projection,
    mayacam_from_projection,
    mayacam_text,
    read_dlt11,
    read_mayacam,
    write_dlt11,
    write_mayacam,
)
from planner3d.paths import assets_dir

REAL = assets_dir() / "cases" / "real-wrist-0002"
FILES = [REAL / "xr_calib_wrist_cam01.txt", REAL / "xr_calib_wrist_cam02.txt"]


def world_points(seed: int = 0, n: int = 50) -> np.ndarray:
    """Points around the real recording's common field (the wrist), mm."""
    return np.random.default_rng(seed).uniform([60, 60, 20], [200, 200, 140], size=(n, 3))


def numbers_of(path: Path) -> list[list[float]]:
    """Every line of numbers in a MayaCam file, parsed independently of the reader under test."""
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append([float(v) for v in line.split(",")])
        except ValueError:
            continue
    return rows


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.stem)
def test_mayacam_P_projects_like_opencv(path: Path) -> None:
    rows = numbers_of(path)
    K, R, t = np.array(rows[1:4]), np.array(rows[4:7]), np.array(rows[7:10]).ravel()
    X = world_points()
    expected, _ = cv2.projectPoints(X, cv2.Rodrigues(R)[0], t, K, None)
    camera = read_mayacam(path)
    assert camera.image_size_px == tuple(int(v) for v in rows[0])
    np.testing.assert_allclose(project(camera.P, X), expected[:, 0, :], atol=1e-6)


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.stem)
def test_dlt11_is_in_xmalabs_image_frame(path: Path, tmp_path: Path) -> None:
    """XMALab's DLT: 1-based pixels, y up from the bottom row (Camera::getDLT): u = x + 1, v = H - y."""
    camera = read_mayacam(path)
    height = camera.image_size_px[1]
    write_dlt11(tmp_path / "cam.dlt", camera.P, height)
    L = [float(line) for line in (tmp_path / "cam.dlt").read_text().split()]
    assert len(L) == 11
    X = world_points(1)
    w = X @ L[8:11] + 1.0
    u = (X @ L[0:3] + L[3]) / w
    v = (X @ L[4:7] + L[7]) / w
    ours, _ = cv2.projectPoints(X, cv2.Rodrigues(camera.R)[0], camera.t, camera.K, None)
    np.testing.assert_allclose(u, ours[:, 0, 0] + 1.0, atol=1e-6)
    np.testing.assert_allclose(v, height - ours[:, 0, 1], atol=1e-6)


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.stem)
def test_mayacam_to_dlt11_and_back(path: Path, tmp_path: Path) -> None:
    original = read_mayacam(path)
    write_dlt11(tmp_path / "cam.dlt", original.P, original.image_size_px[1])
    P = read_dlt11(tmp_path / "cam.dlt", original.image_size_px[1])
    write_mayacam(tmp_path / "cam.txt", mayacam_from_projection(P, original.image_size_px))
    again = read_mayacam(tmp_path / "cam.txt")
    np.testing.assert_allclose(again.K, original.K, rtol=1e-8, atol=1e-7)
    np.testing.assert_allclose(again.R, original.R, atol=1e-9)
    np.testing.assert_allclose(again.t, original.t, rtol=1e-8, atol=1e-7)
    assert again.image_size_px == original.image_size_px
    X = world_points(2)
    np.testing.assert_allclose(project(P, X), project(original.P, X), atol=1e-6)


def test_written_mayacam_has_xmalabs_layout() -> None:
    text = mayacam_text(read_mayacam(FILES[0]))
    titles = [line for line in text.splitlines() if line and not line[0].isdigit() and not line[0] == "-"]
    assert titles == ["image size", "camera matrix", "rotation", "translation"]
    assert text.splitlines()[1] == "1760,1760"


def test_dlt11_needs_L12_normalisable_camera() -> None:
    P = read_mayacam(FILES[0]).P.copy()
    P[:, 3] = 0.0  # world origin at the source: on its principal plane
    with pytest.raises(Exception, match="principal plane"):
        dlt11_from_projection(P, 1760)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda lines: lines[:6] + lines[7:], r"line 7: expected camera-matrix row 3"),
        (lambda lines: ["image size", "1760"] + lines[2:], r"line 2: expected the image size"),
        (lambda lines: lines[:4] + ["6167.3,0,x"] + lines[5:], r"line 5: expected camera-matrix row 1"),
        (
            lambda lines: [line.replace("rotation", "rotations") for line in lines],
            r"line 9: expected the section title 'rotation'",
        ),
        (lambda lines: lines[:9] + ["1,0,0", "0,1,0", "0,0,-1"] + lines[12:], r"rotation.: expected a rotation matrix"),
        (lambda lines: lines + ["", "undistortion", "0.1", "0", "0", "0", "0", "0", "0", "0"], r"undistortion"),
        (lambda lines: lines[:-1], r"line 17: expected translation component z"),
    ],
)
def test_malformed_mayacam_is_refused_with_line_and_expectation(tmp_path: Path, edit, message: str) -> None:
    lines = FILES[0].read_text().splitlines()
    bad = tmp_path / "bad.txt"
    bad.write_text("\n".join(edit(lines)) + "\n")
    with pytest.raises(CalibrationFileError, match=message):
        read_mayacam(bad)


def test_zero_undistortion_block_is_accepted(tmp_path: Path) -> None:
    path = tmp_path / "cam.txt"
    path.write_text(FILES[0].read_text() + "\nundistortion\n" + "0\n" * 8)
    np.testing.assert_allclose(read_mayacam(path).P, read_mayacam(FILES[0]).P)


@pytest.mark.parametrize(
    "text, message",
    [
        ("1\n" * 10, r"expected the 11 DLT coefficients .* got 10"),
        ("1\n" * 5 + "abc\n" + "1\n" * 5, r"line 6: expected DLT coefficient L6"),
        ("1,2\n" * 11, r"line 1: expected one DLT coefficient per line, got 2"),
        ("0\n" * 11, r"expected a finite camera"),
    ],
)
def test_malformed_dlt11_is_refused(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "cam.dlt"
    path.write_text(text)
    with pytest.raises(CalibrationFileError, match=message):
        read_dlt11(path, 1760)


def test_missing_and_binary_files_are_refused(tmp_path: Path) -> None:
    with pytest.raises(CalibrationFileError, match="not found"):
        read_mayacam(tmp_path / "none.txt")
    (tmp_path / "bin.txt").write_bytes(b"\xff\xfe\x00\x81" * 10)
    with pytest.raises(CalibrationFileError, match="not UTF-8 text"):
        read_mayacam(tmp_path / "bin.txt")


@pytest.mark.parametrize(
    "row, field",
    [
        ("1e-300,0,880", "camera matrix"),  # a focal length of nothing: the source at infinity
        ("1e-12,0,880", "camera matrix"),
        ("0.5,0,880", "camera matrix"),
        ("6000,0,9e6", "camera matrix"),  # a principal point 9e6 px away: P's left 3x3 singular
        ("6000,9e6,880", "camera matrix"),
    ],
)
def test_a_mayacam_camera_at_infinity_is_refused_naming_file_and_field(tmp_path: Path, row: str, field: str) -> None:
    lines = FILES[0].read_text().splitlines()
    at = lines.index("camera matrix") + 1
    bad = tmp_path / "cam.txt"
    bad.write_text("\n".join(lines[:at] + [row] + lines[at + 1 :]) + "\n")
    with pytest.raises(CalibrationFileError) as refused:
        read_mayacam(bad)
    message = str(refused.value)
    assert str(bad) in message and f"'{field}'" in message and "expected" in message
    assert "P[:, :3]" not in message and "non-finite values" not in message


def test_a_dlt11_camera_at_infinity_is_refused_naming_file_and_field(tmp_path: Path) -> None:
    path = tmp_path / "cam.dlt"
    path.write_text("1\n2\n3\n4\n2\n4\n6\n8\n0\n0\n0\n")  # rows 1 and 2 parallel: no camera centre
    with pytest.raises(CalibrationFileError) as refused:
        read_dlt11(path, 1760)
    assert str(path) in str(refused.value) and "'L1..L11'" in str(refused.value)
    assert "P[:, :3]" not in str(refused.value)
