"""The repository stands alone: a clone of the committed tree, with nothing beside it, collects the suite."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def _git(*args: str, cwd: Path = REPO) -> str:
    return subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, check=True).stdout.strip()


@pytest.fixture(scope="module")
def clone(tmp_path_factory) -> Path:
    """A clone of the committed HEAD in an empty temporary folder (no ``shared`` beside it)."""
    if shutil.which("git") is None or not (REPO / ".git").exists():
        pytest.skip("not a git checkout: there is no committed tree to clone")
    head = _git("rev-parse", "HEAD")
    parent = tmp_path_factory.mktemp("standalone")
    target = parent / "planner3d"
    subprocess.run(["git", "clone", "-q", "--no-checkout", str(REPO), str(target)], check=True, capture_output=True)
    _git("checkout", "-q", head, cwd=target)
    assert sorted(p.name for p in parent.iterdir()) == ["planner3d"]
    return target


def test_a_clone_collects_the_whole_suite_without_errors(clone: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(clone)}
    run = subprocess.run(
        [sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider"],
        cwd=clone,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    tail = (run.stdout + run.stderr)[-3000:]
    assert run.returncode == 0, tail
    assert not re.search(r"\berrors?\b", run.stdout.splitlines()[-1]), tail
    assert re.search(r"\d+ tests? collected", run.stdout), tail


def test_the_clone_has_the_data_the_tests_read(clone: Path) -> None:
    for path in (
        "tests/data/vgg-merton-college-1/3D/p3d",
        "tests/data/README.md",
        "assets/hardware/README.md",
        "assets/hardware/calibration_object.csv",
        "assets/hardware/wrist_markers.csv",
        "assets/spec/recorded-case.md",
    ):
        assert (clone / path).is_file(), path


def test_no_code_or_test_builds_a_path_beside_the_checkout() -> None:
    pattern = re.compile(r'(parent|parents\[[0-9]+\]) */ *"shared"|"\.\./shared|\.\./shared')
    hits = [
        f"{p.relative_to(REPO)}:{n}"
        for folder in ("planner3d", "tests")
        for p in (REPO / folder).rglob("*.py")
        for n, line in enumerate(p.read_text().splitlines(), 1)
        if pattern.search(line)
    ]
    assert hits == []


def test_readme_links_point_inside_the_repository() -> None:
    text = (REPO / "README.md").read_text()
    links = re.findall(r"\]\(([^)#]+)", text)
    assert links, "README.md has links"
    for link in links:
        if not re.match(r"[a-z]+://", link):
            assert (REPO / link).exists(), link
    assert "../" not in text


def test_ci_runs_the_readme_quick_start_verbatim() -> None:
    quick = (REPO / "README.md").read_text().split("## Quick start", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```bash\n(.*?)\n```", quick, re.S)
    assert len(blocks) == 3 and all("\n" not in b for b in blocks), "venv line, then the two commands, one line each"
    venv_line, _, test_command = blocks
    assert "venv" in venv_line and "activate" in venv_line and "apt-get" in quick and "sudo" in quick
    ci = (REPO / ".ci" / "run").read_text().splitlines()
    assert test_command in ci and any(line.strip() == venv_line for line in ci)
