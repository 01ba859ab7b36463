"""The package as a user installs it: a wheel with every module and the bundled data, working from any folder."""

from __future__ import annotations

import json
import os
import re
import shutil
import site
import subprocess
import sys
import venv
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
#: What the product reads at run time besides its modules (folder in the repository -> in the package).
DATA = {"assets": "planner3d/assets", "urdf": "planner3d/urdf", "meshes": "planner3d/meshes"}


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel built from a copy of the source tree (the checkout itself gets no build/ folder)."""
    source = tmp_path_factory.mktemp("source")
    for name in ("pyproject.toml", "README.md", "planner3d", *DATA):
        if (REPO / name).is_dir():
            shutil.copytree(REPO / name, source / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(REPO / name, source / name)
    dist = tmp_path_factory.mktemp("dist")
    build = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(dist), str(source)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert build.returncode == 0, build.stderr[-3000:]
    (found,) = dist.glob("planner3d-*.whl")
    return found


def test_the_wheel_holds_every_module_and_the_bundled_data(wheel: Path) -> None:
    names = set(zipfile.ZipFile(wheel).namelist())
    modules = {p.relative_to(REPO).as_posix() for p in (REPO / "planner3d").rglob("*.py")}
    assert modules - names == set()
    for folder, packaged in DATA.items():
        files = {
            f"{packaged}/{p.relative_to(REPO / folder).as_posix()}" for p in (REPO / folder).rglob("*") if p.is_file()
        }
        assert files and files - names == set(), folder
    assert "planner3d/assets/cases/rep1-run1/case.json" in names and "planner3d/assets/spec/recorded-case.md" in names
    assert not any(n.startswith(("tests/", "assets/", "firmware/")) for n in names)
    entry_points = zipfile.ZipFile(wheel).read(next(n for n in names if n.endswith("entry_points.txt"))).decode()
    assert re.search(r"planner3d\s*=\s*planner3d\.cli:main", entry_points)


@pytest.fixture(scope="module")
def installed(wheel: Path, tmp_path_factory) -> Path:
    """A venv in another folder with the wheel installed, seeing the test environment's packages
    (numpy and friends) through a ``.pth`` file after its own: the base interpreter's packages
    need not hold them (the suite normally runs inside a venv). A ``.pth`` line only adds its
    folder, so the checkout's editable install there is not activated."""
    where = tmp_path_factory.mktemp("venv") / "env"
    venv.EnvBuilder(system_site_packages=False, with_pip=False).create(where)
    python = where / "bin" / "python"
    own = subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    Path(own, "test-environment.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    install = subprocess.run(
        [str(python), "-m", "pip", "install", "-q", "--no-deps", "--no-index", str(wheel)],
        capture_output=True,
        text=True,
        timeout=600,
        env=_clean_env(),
    )
    assert install.returncode == 0, install.stderr[-3000:]
    return where


def _clean_env() -> dict:
    """The environment without this checkout on PYTHONPATH (the venv must find its own copy)."""
    return {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}


def test_the_installed_copy_is_used_and_has_its_data(installed: Path, tmp_path: Path) -> None:
    code = (
        "import planner3d, planner3d.paths as p\nfrom planner3d.arm.urdf_model import URDF_PATH\n"
        "print(planner3d.__file__); print(p.assets_dir()); print(p.repository_root() / URDF_PATH)"
    )
    run = subprocess.run(
        [str(installed / "bin" / "python"), "-c", code],
        cwd=tmp_path,
        env=_clean_env(),
        capture_output=True,
        text=True,
        check=True,
    )
    module, assets, urdf = (Path(line) for line in run.stdout.splitlines())
    assert installed in module.parents and installed in assets.parents and REPO not in module.parents
    assert (assets / "hardware" / "calibration_object.csv").is_file() and urdf.is_file()
    for mesh in re.findall(r'filename="([^"]+)"', urdf.read_text()):
        assert (urdf.parent / mesh).is_file(), mesh


def test_the_installed_command_lists_and_plans_a_bundled_case_from_another_folder(
    installed: Path, tmp_path: Path
) -> None:
    command = str(installed / "bin" / "planner3d")
    cases = subprocess.run(
        [command, "cases"], cwd=tmp_path, env=_clean_env(), capture_output=True, text=True, timeout=120
    )
    assert cases.returncode == 0, cases.stderr
    assert "rep1-run1" in cases.stdout and "porcine-kidney" in cases.stdout
    plan = subprocess.run(
        [command, "plan", "rep1-run1", "--json"],
        cwd=tmp_path,
        env=_clean_env(),
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert plan.returncode == 0, plan.stderr
    data = json.loads(plan.stdout)
    assert len(data["joint_angles_deg"]) == 5 and data["calibration_accepted"] is True
    assert list(tmp_path.iterdir()) == []  # nothing written in the working folder
