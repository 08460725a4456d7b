"""Shared test set-up: an isolated kernel cache, the source tree on subprocesses' path, built models.

- ``SEMIDAE_CACHE_DIR`` points at a temporary folder for the whole session, so the suite never
  reads or writes the user's ``~/.cache/semidae`` (and a stale entry there cannot hide a bug).
  A developer may name a folder of the suite's own in ``SEMIDAE_TEST_CACHE_DIR`` instead: it is
  kept, so the next run loads the generated kernels and compiled loops (the code generation and
  gcc are most of a quick run's CPU time). Entries are keyed by the generating code's version and
  the C source, so an edit to the code generation is compiled anew; CI leaves it unset. Under
  pytest-xdist the workers share the controller's folder (``SEMIDAE_TEST_RUN_CACHE_DIR``; the
  cache's writes are atomic renames, safe across processes), and the controller removes it.
- ``SEMIDAE_SEED_CACHE=0``: the seed shipped with the package (``core/kernels/seed/``) is ignored,
  so an empty cache is a real miss and the code generation is what is tested; only
  ``tests/test_seed_cache.py`` switches it on.
- ``PYTHONPATH`` gets the repository root, so servers and workers started as subprocesses can
  import the test-only job kinds in ``tests.support.fakes``.
- Markers: ``slow`` (longer numerical checks, end-to-end runs), ``browser`` (headless Chromium),
  ``docker`` (image builds, compose); browser and docker tests are ``slow`` too, so a developer's
  quick loop is ``python -m pytest -q -m "not slow"``; CI runs everything. The quick loop compiles
  the model libraries with ``-O0`` (:data:`QUICK_LOOP_CFLAGS`), the full suite with the shipped flags.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

_KEEP = os.environ.get("SEMIDAE_TEST_CACHE_DIR")
#: the folder the pytest-xdist controller made, inherited by its workers: one cache for the run
_RUN_CACHE = "SEMIDAE_TEST_RUN_CACHE_DIR"
_WORKER = os.environ.get("PYTEST_XDIST_WORKER") is not None
#: whether this process made the folder and removes it at the end (a worker leaves it to the controller)
_OWNED = False
if _KEEP:
    _CACHE = str(Path(_KEEP).expanduser().resolve())
elif _WORKER and os.environ.get(_RUN_CACHE):
    _CACHE = os.environ[_RUN_CACHE]
else:
    _CACHE, _OWNED = tempfile.mkdtemp(prefix="semidae-test-cache-"), True
    os.environ[_RUN_CACHE] = _CACHE
Path(_CACHE).mkdir(parents=True, exist_ok=True)
os.environ["SEMIDAE_CACHE_DIR"] = _CACHE
os.environ["SEMIDAE_SEED_CACHE"] = "0"
os.environ["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


#: gcc flags of the quick loop (``-m "not slow"``): -O0 compiles the ~50 model libraries a quick run
#: needs in a third of -O1's CPU time; the arithmetic is the same (IEEE double, no -ffast-math, no
#: FMA contraction without -mfma), and the full suite (CI) compiles with the shipped -O1
QUICK_LOOP_CFLAGS = "-O0"


def pytest_configure(config):
    """The quick loop compiles with :data:`QUICK_LOOP_CFLAGS` unless ``SEMIDAE_CFLAGS`` is set
    (servers and CLI runs started by the tests inherit it)."""
    if "not slow" in (config.option.markexpr or "") and "SEMIDAE_CFLAGS" not in os.environ:
        os.environ["SEMIDAE_CFLAGS"] = QUICK_LOOP_CFLAGS


def pytest_collection_modifyitems(config, items):
    """Browser and docker tests are long by nature: they are ``slow`` as well (``-m "not slow"``).

    Under pytest-xdist (README's ``-n auto --dist loadgroup``) each test file is one unit of work,
    so a module's fixtures (a diagnosis run once for several assertions) are built on one worker
    only, and every docker test is in one unit: the compose deployments build the same image and
    the stand-in base image, one after the other."""
    grouped = config.pluginmanager.hasplugin("xdist")
    for item in items:
        docker = item.get_closest_marker("docker") is not None
        if item.get_closest_marker("browser") or docker:
            item.add_marker(pytest.mark.slow)
        if grouped:
            item.add_marker(pytest.mark.xdist_group("docker" if docker else item.nodeid.split("::")[0]))


def pytest_terminal_summary(terminalreporter):
    """The docker-compose deployments' figures (tests/deploy/conftest.py: on the tests' reports,
    so a pytest-xdist worker's reach the controller)."""
    from tests.support.deploy import FIGURE_KEY

    lines = [value for reports in terminalreporter.stats.values() for r in reports
             for key, value in getattr(r, "user_properties", ()) if key == FIGURE_KEY]
    if lines:
        terminalreporter.write_sep("-", "docker-compose deployments")
        for line in lines:
            terminalreporter.write_line(line)


def pytest_sessionfinish(session, exitstatus):
    import shutil

    if _OWNED:
        shutil.rmtree(_CACHE, ignore_errors=True)


@pytest.fixture(scope="session")
def cache_dir() -> Path:
    """The session's kernel cache folder (``$SEMIDAE_CACHE_DIR``)."""
    return Path(_CACHE)


@pytest.fixture
def serve(tmp_path):
    """A factory of real servers (uvicorn in a subprocess on a free loopback port), stopped at the end.

    ``base = serve(extra_kinds={"sleep": "tests.support.fakes:sleep"}, env={...})`` returns the
    base URL once ``/api/health`` answers; the data directory is ``tmp_path / "data-N"``.
    """
    import json

    from tests.support.loadtest import free_port, start_server, stop_server

    procs = []

    def start(extra_kinds: dict | None = None, env: dict | None = None) -> str:
        port = free_port()
        more = dict(env or {})
        if extra_kinds:
            more["SEMIDAE_EXTRA_KINDS"] = json.dumps(extra_kinds)
        procs.append(start_server(tmp_path / f"data-{len(procs)}", port, more))
        return f"http://127.0.0.1:{port}"

    yield start
    for proc in procs:
        stop_server(proc)


@pytest.fixture(scope="session")
def built():
    """The standard built models (paper, nominal vehicle, model files), built once per session;
    each call returns a private copy (``tests/support/models.py``)."""
    from tests.support.models import BuiltModels

    return BuiltModels()
