"""The deployment tests' figures (build time, time to healthy, each check) on their test reports.

Each line :func:`tests.support.deploy.figure` records is attached to the next report of the test
that recorded it (``user_properties``, key :data:`FIGURE_KEY`), so the figures reach the terminal
summary (``tests/conftest.py``) from a pytest-xdist worker as from a single process."""
from __future__ import annotations

import sys

import pytest

FIGURE_KEY = "deploy figure"
_attached = 0  # FIGURES already attached to a report


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    global _attached
    outcome = yield
    figures = getattr(sys.modules.get("tests.support.deploy"), "FIGURES", [])
    report = outcome.get_result()
    report.user_properties.extend((FIGURE_KEY, line) for line in figures[_attached:])
    _attached = len(figures)
