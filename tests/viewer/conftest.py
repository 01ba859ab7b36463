"""A synthetic calibrated stereo pair with known world points, for the viewer's handler tests.

Two C-arm views from the simulator's nominal C-arm model (2 x 2 binned images),
each with an image-intensifier distortion, and target images with dark blobs where the entry,
target and wrist markers project, so that feature snapping and patch matching have something to find.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import pytest

from planner3d.geometry.calibration import ViewCalibration
from planner3d.geometry.camera import decompose_projection
from planner3d.geometry.carm import CArmGeometry, CArmPose, carm_projection
from planner3d.geometry.distortion import IntensifierDistortion

WIDTH, HEIGHT = 640, 512
PIXEL_MM = 0.61  # 1280 x 1024 at 0.305 mm, binned 2 x 2


def nominal_projection(orbital_deg: float, lateral_mm: float) -> np.ndarray:
    """The simulator's nominal C-arm camera, for a 2 x 2 binned image."""
    geometry = CArmGeometry(pixel_mm=PIXEL_MM, width_px=WIDTH, height_px=HEIGHT)
    return carm_projection(geometry, CArmPose(orbital_deg, lateral_mm))


def project_opencv(P: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Corrected pixels (N, 2) of world points through OpenCV's projectPoints (an independent oracle)."""
    K, R, C = decompose_projection(P)
    rvec = cv2.Rodrigues(R)[0]
    image_points, _ = cv2.projectPoints(np.asarray(X, np.float64).reshape(-1, 1, 3), rvec, -R @ C, K, None)
    return image_points.reshape(-1, 2)


@dataclass(frozen=True, eq=False)
class StereoScene:
    views: dict[str, ViewCalibration]
    images: dict[str, np.ndarray]
    points_world: dict[str, np.ndarray]  # kind -> (3,) mm
    raw_px: dict[str, dict[str, np.ndarray]]  # view -> kind -> (2,) raw px (through OpenCV + distortion)
    marker_ids: tuple[str, ...]


def blob_image(centres: list[np.ndarray], radii: list[float], seed: int) -> np.ndarray:
    y, x = np.mgrid[0:HEIGHT, 0:WIDTH].astype(np.float64)
    image = np.full((HEIGHT, WIDTH), 190.0) - 20.0 * (x / WIDTH)
    for (cx, cy), r in zip(centres, radii):
        image -= 130.0 * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * r**2))
    image += np.random.default_rng(seed).normal(0.0, 1.5, image.shape)
    return np.clip(image, 0, 255).astype(np.uint8)


@pytest.fixture(scope="session")
def stereo() -> StereoScene:
    P = {"0deg": nominal_projection(0.0, 0.0), "20deg": nominal_projection(20.0, 40.0)}
    distortion = {
        "0deg": IntensifierDistortion((322.0, 250.0), 250.0, (0.04, 0.01, 0.0), (0.01, 0.0), (0.3, -0.2)),
        "20deg": IntensifierDistortion((317.0, 258.0), 250.0, (0.05, 0.0, 0.0), (-0.008, 0.0), (-0.2, 0.1)),
    }
    views = {name: ViewCalibration(P[name], distortion[name], np.zeros((0, 2)), "ground truth") for name in P}
    points = {
        "entry": np.array([-12.0, 8.0, -150.0]),
        "target": np.array([-4.0, 14.0, -185.0]),
        "M1": np.array([30.0, -40.0, -60.0]),
        "M2": np.array([55.0, -35.0, -75.0]),
        "M3": np.array([42.0, -20.0, -65.0]),
        "M4": np.array([40.0, -52.0, -70.0]),
    }
    raw = {name: {k: distortion[name].to_raw(project_opencv(P[name], X))[0] for k, X in points.items()} for name in P}
    radii = {"entry": 3.0, "target": 4.5, "M1": 2.0, "M2": 2.0, "M3": 2.0, "M4": 2.0}
    images = {
        name: blob_image(list(raw[name].values()), [radii[k] for k in raw[name]], seed=i) for i, name in enumerate(P)
    }
    return StereoScene(views, images, points, raw, ("M1", "M2", "M3", "M4"))


@pytest.fixture(scope="session")
def case_folder():
    """The bundled repeatability-1 case (simulated theatre, seed 2026): ground truth and expert picks."""
    from planner3d.paths import assets_dir

    folder = assets_dir() / "cases" / "rep1-run1"
    if not (folder / "case.json").is_file():
        pytest.fail(f"{folder} is missing: the bundled case library (planner3d cases --rebuild) is needed")
    return folder
