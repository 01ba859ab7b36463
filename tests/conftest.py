"""Shared fixtures: where the outside data and the customer's hardware files are."""

from __future__ import annotations

import os
import sys
from pathlib import Path

# The suite runs many small least-squares problems at once on a 2-core machine; OpenBLAS's own
# threads only fight over the cores there (measured: 20x slower SVDs under load). Set before numpy
# loads; the product itself keeps the default.
if "numpy" not in sys.modules:
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

# Property tests check results, not speed: no per-example deadline on a shared 2-core machine.
settings.register_profile("planner3d", deadline=None)
settings.load_profile("planner3d")

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    """``../shared`` beside the checkout (CI lays a copy there, read-only)."""
    if not SHARED.is_dir():
        pytest.fail(f"{SHARED} is missing: the tests need the shared data beside the checkout")
    return SHARED


@pytest.fixture(scope="session")
def hardware_dir(shared_dir: Path) -> Path:
    return shared_dir / "hardware"


@pytest.fixture(scope="session")
def simulated_case(tmp_path_factory):
    """A factory of simulated recorded cases, each rendered once per test session.

    ``simulated_case(scene, seed, **options)`` -> the case folder (options as
    ``planner3d.simulate.library.simulate_case``).
    """
    from planner3d.simulate.library import simulate_case

    root = tmp_path_factory.mktemp("simulated")
    made: dict = {}

    def make(scene: str = "phantom1", seed: int = 0, **options) -> Path:
        key = (scene, seed, tuple(sorted(options.items())))
        if key not in made:
            folder = root / f"{scene}-{seed}-{len(made)}"
            simulate_case(folder, scene, seed, **options)
            made[key] = folder
        return made[key]

    return make


@pytest.fixture(scope="session")
def bundled_calibration():
    """``bundled_calibration(case)`` -> the case's ``CaseCalibration``, made once per set of
    calibration images (bundled cases sharing a calibration share it)."""
    from planner3d.workflow.calibrate import calibrate_case

    made: dict = {}

    def get(case):
        key = str(case.image_path(case.views[0].name, "calibration").parent)
        if key not in made:
            made[key] = calibrate_case(case)
        return made[key]

    return get
