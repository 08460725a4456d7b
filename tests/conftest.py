"""Shared test set-up: an isolated kernel cache, the source tree on subprocesses' path, built models.

- ``SEMIDAE_CACHE_DIR`` points at a temporary folder for the whole session, so the suite never
  reads or writes the user's ``~/.cache/semidae`` (and a stale entry there cannot hide a bug).
- ``PYTHONPATH`` gets the repository root, so servers and workers started as subprocesses can
  import the test-only job kinds in ``tests.support.fakes``.
- Markers: ``slow`` (longer numerical checks), ``browser`` (headless Chromium). A developer's
  quick loop is ``python -m pytest -m "not slow and not browser"``; CI runs everything.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

_CACHE = tempfile.mkdtemp(prefix="semidae-test-cache-")
os.environ["SEMIDAE_CACHE_DIR"] = _CACHE
os.environ["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def pytest_sessionfinish(session, exitstatus):
    import shutil

    shutil.rmtree(_CACHE, ignore_errors=True)


@pytest.fixture(scope="session")
def cache_dir() -> Path:
    """The session's kernel cache folder (``$SEMIDAE_CACHE_DIR``)."""
    return Path(_CACHE)
