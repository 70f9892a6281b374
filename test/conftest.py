"""Shared fixtures and paths for the test suite."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
ROUTES = ROOT / "ms_speed_planner" / "data" / "routes"


@pytest.fixture
def routes_dir() -> Path:
    """Directory of the bundled real roads."""
    return ROUTES
