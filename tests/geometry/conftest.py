"""Fixtures for the geometry tests: nominal C-arm views, the 35-sphere object, the VGG data."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from planner3d.geometry.carm import CArmGeometry, CArmPose, carm_projection
from planner3d.io.marker_files import read_calibration_object


def nominal_carm_projection(orbital_deg: float, lateral_mm: float) -> np.ndarray:
    """P of the C-arm at a nominal pose (the simulator's model of assets/hardware/README.md)."""
    return carm_projection(CArmGeometry(), CArmPose(orbital_deg, lateral_mm))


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
def merton(test_data_dir: Path) -> MertonCollege:
    """Oxford VGG 'Merton College I': three views, published P, corners, matches, 3D points."""
    root = test_data_dir / "vgg-merton-college-1"
    P = tuple(np.loadtxt(root / "2D" / f"00{i}.P") for i in (1, 2, 3))
    corners = tuple(np.loadtxt(root / "2D" / f"00{i}.corners") for i in (1, 2, 3))
    rows = [line.split() for line in (root / "2D" / "nview-corners").read_text().splitlines() if line.strip()]
    matches = np.array([[-1 if v == "*" else int(v) for v in row] for row in rows])
    points = np.loadtxt(root / "3D" / "p3d")
    assert len(points) == len(matches), "p3d and nview-corners must have one row per 3D point"
    return MertonCollege(P, corners, matches, points)
