"""The deployment tests' figures (build time, time to healthy, each check) in the terminal summary."""
from __future__ import annotations

import sys


def pytest_terminal_summary(terminalreporter):
    figures = getattr(sys.modules.get("tests.support.deploy"), "FIGURES", [])
    if figures:
        terminalreporter.write_sep("-", "docker-compose deployments")
        for line in figures:
            terminalreporter.write_line(line)
