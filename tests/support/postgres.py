"""A fresh PostgreSQL database per test, on the server named by ``SEMIDAE_TEST_DATABASE_URL``.

``.ci/run`` starts a throwaway server on loopback (``.ci/postgres-start``) and exports the
URL; without it (or without psycopg) the tests that need PostgreSQL skip, saying so.
"""
from __future__ import annotations

import os
import secrets
from contextlib import contextmanager
from typing import Iterator
from urllib.parse import urlsplit, urlunsplit

import pytest

ENV = "SEMIDAE_TEST_DATABASE_URL"


def server_url() -> str:
    """The test server's URL, or skip the test with the reason."""
    url = os.environ.get(ENV)
    if not url:
        pytest.skip(f"no PostgreSQL server for the tests: set {ENV} (eval \"$(bash .ci/postgres-start)\")")
    try:
        import psycopg  # noqa: F401
    except ImportError:
        pytest.skip("psycopg is not installed (pip install -e '.[postgres]')")
    return url


@contextmanager
def fresh_database() -> Iterator[str]:
    """Create an empty database on the test server; yields its URL; drops it afterwards."""
    import psycopg

    url = server_url()
    name = f"semidae_test_{secrets.token_hex(6)}"
    with psycopg.connect(url, autocommit=True) as admin:
        admin.execute(f'CREATE DATABASE "{name}"')
    parts = urlsplit(url)
    try:
        yield urlunsplit(parts._replace(path=f"/{name}"))
    finally:
        with psycopg.connect(url, autocommit=True) as admin:
            admin.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
