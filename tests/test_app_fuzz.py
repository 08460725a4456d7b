"""Schemathesis against the app's own OpenAPI: generated requests (bounded in number) must never
produce a 500, and every response must match the schema the app declares."""
from __future__ import annotations

import tempfile
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, settings

schemathesis = pytest.importorskip("schemathesis")
from schemathesis.checks import not_a_server_error  # noqa: E402
from schemathesis.specs.openapi.checks import (  # noqa: E402
    content_type_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from app.config import Settings  # noqa: E402
from app.main import create_app  # noqa: E402

DATA_DIR = Path(tempfile.mkdtemp(prefix="semidae-fuzz-"))
# Jobs the fuzzer manages to queue must stay cheap: one at a time, short wall time.
APP = create_app(Settings(data_dir=DATA_DIR, max_concurrent_jobs=1, job_wall_time_s=5, max_upload_bytes=100_000,
                          allowed_hosts=["testserver", "localhost"]))
schema = schemathesis.openapi.from_asgi("/openapi.json", APP)


@pytest.fixture(scope="module", autouse=True)
def lifespan():
    with TestClient(APP):
        yield


@schema.parametrize()
@settings(max_examples=12, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
def test_no_500_and_responses_match_the_schema(case):
    case.call_and_validate(checks=[not_a_server_error, response_schema_conformance,
                                   status_code_conformance, content_type_conformance])
