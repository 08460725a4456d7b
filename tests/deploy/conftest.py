"""The deployment tests' figures (build time, time to healthy, each check) on their test reports.

Each line :func:`tests.support.deploy.figure` records is attached to the next report of the test
that recorded it (``user_properties``, key :data:`tests.support.deploy.FIGURE_KEY`), so the
figures reach the terminal summary (``tests/conftest.py``) from a pytest-xdist worker as from a
single process."""
from __future__ import annotations

import pytest

from tests.support import deploy

_attached = 0  # FIGURES already attached to a report


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    global _attached
    outcome = yield
    report = outcome.get_result()
    report.user_properties.extend((deploy.FIGURE_KEY, line) for line in deploy.FIGURES[_attached:])
    _attached = len(deploy.FIGURES)
