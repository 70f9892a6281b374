"""
Shared fixtures, paths and the test tiers.

Tiers (pytest markers, registered here):

- ``unit``: pure functions and the core, against closed forms and measured data; about a minute and a
  half on two workers (``pytest -n 2 -m "unit and not slow"``);
- ``ros``: real rclpy nodes across processes, each test on its own ROS_DOMAIN_ID with loopback
  discovery, and bags read back with an independent reader;
- ``slow``: anything that takes more than about ten seconds (``pytest -m "not slow"`` is the
  quick tier).

``make test`` runs all of them, on two pytest-xdist workers: one runs the ``ros`` tests one after
the other, the other the rest, one file at a time (:func:`pytest_collection_modifyitems`).
"""

from __future__ import annotations

import functools
from pathlib import Path

import pytest

from ms_speed_planner.processes import single_threaded_blas

single_threaded_blas()  # as the entry points do; the xdist workers' spinning BLAS threads slowed each other

ROOT = Path(__file__).resolve().parent.parent
ROUTES = ROOT / "ms_speed_planner" / "data" / "routes"
DATA = Path(__file__).resolve().parent / "data"

TIERS = {
    "unit": "pure functions and the core, without ROS; about a minute and a half on two workers",
    "ros": "real rclpy nodes across processes, or bags read back with an independent reader",
    "slow": "takes more than about ten seconds",
}


def pytest_configure(config: pytest.Config) -> None:
    for name, text in TIERS.items():
        config.addinivalue_line("markers", f"{name}: {text}")
    if not config.pluginmanager.hasplugin("xdist"):   # a ROS install's pytest, without pytest-xdist
        config.addinivalue_line("markers", "xdist_group(name): the pytest-xdist worker group (no effect here)")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """
    Groups for ``pytest -n 2 --dist loadgroup`` (``make test``): one worker runs every ``ros`` test.

    The ROS tests start nodes and harnesses in subprocesses: run one at a time, as without xdist,
    they never compete with each other for the two cores. Every other file is one group, so that its
    module fixtures (whole-road plans) are computed once.
    """
    for item in items:
        group = "ros" if item.get_closest_marker("ros") else item.path.stem
        item.add_marker(pytest.mark.xdist_group(group))


class Routes:
    """The bundled real roads: their files, and each road built once per test session."""

    dir = ROUTES

    def path(self, name: str) -> Path:
        """Return the CSV of a bundled road (``name`` without the suffix)."""
        path = ROUTES / f"{name}.csv"
        if not path.is_file():
            raise FileNotFoundError(f"no bundled road {name!r} in {ROUTES}")
        return path

    @functools.lru_cache(maxsize=None)
    def road(self, name: str):
        """Return the road of a bundled file, built with the default settings (cached)."""
        from ms_speed_planner.io.road_files import load_road

        return load_road(self.path(name))


@pytest.fixture(scope="session")
def routes() -> Routes:
    """The bundled real roads (files and cached :class:`~ms_speed_planner.core.road.Road` objects)."""
    return Routes()
