"""Shared fixtures: where the test data and the customer's hardware files are, a private cache."""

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

TEST_DATA = Path(__file__).resolve().parent / "data"

#: The slow part of the suite, marked ``slow`` here (``pytest -m "not slow"`` leaves it out; CI runs
#: everything): test files by path, the slowest first. Chosen from ``--durations=0`` of the whole
#: suite on this 2-core machine at load 15-25 (1735 s of tests, and the browser's 667 s): the files
#: that took 28 s or more there; what remains took 262 s there.
SLOW = (
    "tests/viewer/test_browser",  # every browser test file (test_browser*.py)
    "tests/detection/test_wrist_markers.py",
    "tests/io/test_saves.py",
    "tests/cli/test_bench_cli.py",
    "tests/rehearsal/test_score.py",
    "tests/viewer/test_app.py",
    "tests/packaging/test_standalone.py",
    "tests/viewer/test_session.py",
    "tests/workflow/test_plan.py",
    "tests/workflow/test_degenerate.py",
    "tests/detection/test_spheres.py",
    "tests/simulate/test_theatre.py",
    "tests/packaging/test_wheel.py",
    "tests/workflow/test_calibrate.py",
    "tests/workflow/test_accuracy.py",
    "tests/workflow/test_calibration_cache.py",
    "tests/detection/test_snap.py",
    "tests/workflow/test_verify.py",
    "tests/io/test_loader_fuzz.py",
    "tests/workflow/test_target_views.py",
    "tests/workflow/test_markers_real.py",
    # added with the merge of issues 18-21 (not yet in a measured --durations run): the record of
    # every bundled case's plan, the detection cache's real snaps, and the second placement's fits
    "tests/workflow/test_same_results.py",
    "tests/workflow/test_detection_cache.py",
    "tests/geometry/test_placements.py",
    "tests/bench/test_hostile_slow.py",  # bench hostile's scenarios on a calibrated case (a plan each)
)


#: Tests that run one after another in one worker process when the suite runs in parallel
#: (``-n auto --dist loadgroup`` in pyproject.toml): each browser test drives a headless Chromium
#: that itself needs both cores (SwiftShader renders on the CPU), so two at once only slow each
#: other past their waits; the rest of the suite runs beside them on the other worker.
ONE_AT_A_TIME = {"browser": ("tests/viewer/test_browser",)}


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.nodeid.startswith(SLOW):
            item.add_marker(pytest.mark.slow)
        for group, prefixes in ONE_AT_A_TIME.items():
            if item.nodeid.startswith(prefixes):
                item.add_marker(pytest.mark.xdist_group(group))


@pytest.fixture(scope="session")
def test_data_dir() -> Path:
    """``tests/data/``: outside data the tests use as oracles (sources and licences in its README)."""
    return TEST_DATA


@pytest.fixture(scope="session")
def hardware_dir() -> Path:
    """The customer's hardware files as bundled with the planner (``assets/hardware``)."""
    from planner3d.paths import assets_dir

    return assets_dir() / "hardware"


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
def _session_cache_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("planner3d-cache")


@pytest.fixture(autouse=True)
def _cache_outside_home(_session_cache_dir: Path, monkeypatch) -> None:
    """The calibration cache of every test (and of the commands it runs) lives in a temporary folder, never under ~."""
    monkeypatch.setenv("PLANNER3D_CACHE_DIR", str(_session_cache_dir))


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
