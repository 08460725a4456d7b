"""The deployment test's figures (build time, time to healthy, each check) in the terminal summary."""
from __future__ import annotations

import sys


def pytest_terminal_summary(terminalreporter):
    figures = getattr(sys.modules.get("tests.deploy.test_compose"), "FIGURES", [])
    if figures:
        terminalreporter.write_sep("-", "docker-compose deployment")
        for line in figures:
            terminalreporter.write_line(line)
