"""Fixtures for the geometry tests: nominal C-arm views, the 35-sphere object, the VGG data."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from planner3d.geometry.camera import camera_looking_at
from planner3d.io.marker_files import read_calibration_object


def nominal_carm_projection(orbital_deg: float, lateral_mm: float) -> np.ndarray:
    """P of the C-arm at a nominal pose, built from ../shared/hardware/README.md's numbers.

    Source 610 mm below the isocentre (0, 0, -135), image 1000 mm from the source, 0.305 mm/px,
    1280 x 1024 px; the C turns by -orbital about +y around an axis 110 mm below the isocentre,
    then moves lateral_mm along +x.
    """
    isocentre = np.array([0.0, 0.0, -135.0])
    axis_point = isocentre - [0.0, 0.0, 110.0]
    a = np.deg2rad(-orbital_deg)
    R_y = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    source = axis_point + R_y @ (isocentre - [0, 0, 610.0] - axis_point) + [lateral_mm, 0, 0]
    beam = R_y @ [0.0, 0.0, 1.0]
    return camera_looking_at(source, source + 610.0 * beam, [0.0, 1.0, 0.0], 1000.0 / 0.305, [639.5, 511.5])


@pytest.fixture(scope="session")
def carm_views() -> tuple[np.ndarray, np.ndarray]:
    """(P at 0 deg, P at 20 deg with 40 mm lateral shift)."""
    return nominal_carm_projection(0.0, 0.0), nominal_carm_projection(20.0, 40.0)


@pytest.fixture(scope="session")
def object_points(hardware_dir: Path) -> np.ndarray:
    """The customer's 35 sphere centres, shape (35, 3), mm."""
    return read_calibration_object(hardware_dir / "calibration_object.csv").centres_mm


@dataclass(frozen=True)
class MertonCollege:
    P: tuple[np.ndarray, ...]
    corners: tuple[np.ndarray, ...]
    matches: np.ndarray  # (M, 3) int, -1 where unseen
    points: np.ndarray  # (M, 3)


@pytest.fixture(scope="session")
def merton(shared_dir: Path) -> MertonCollege:
    """Oxford VGG 'Merton College I': three views, published P, corners, matches, 3D points."""
    root = shared_dir / "data" / "vgg-merton-college-1"
    P = tuple(np.loadtxt(root / "2D" / f"00{i}.P") for i in (1, 2, 3))
    corners = tuple(np.loadtxt(root / "2D" / f"00{i}.corners") for i in (1, 2, 3))
    rows = [line.split() for line in (root / "2D" / "nview-corners").read_text().splitlines() if line.strip()]
    matches = np.array([[-1 if v == "*" else int(v) for v in row] for row in rows])
    points = np.loadtxt(root / "3D" / "p3d")
    assert len(points) == len(matches), "p3d and nview-corners must have one row per 3D point"
    return MertonCollege(P, corners, matches, points)
