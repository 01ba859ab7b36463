"""Shared fixtures: where the outside data and the customer's hardware files are."""

from __future__ import annotations

from pathlib import Path

import pytest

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
