"""Schemathesis against the app's own OpenAPI: generated requests (bounded in number) must never
produce a 500, and every response must match the schema the app declares."""
from __future__ import annotations

import json
import tempfile
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings

schemathesis = pytest.importorskip("schemathesis")
from schemathesis.checks import not_a_server_error  # noqa: E402
from schemathesis.specs.openapi.checks import (  # noqa: E402
    content_type_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from semidae.app.config import Settings  # noqa: E402
from semidae.app.main import create_app  # noqa: E402

DATA_DIR = Path(tempfile.mkdtemp(prefix="semidae-fuzz-"))
# Jobs the fuzzer manages to queue must stay cheap: one at a time, short wall time.
APP = create_app(Settings(data_dir=DATA_DIR, max_concurrent_jobs=1, job_wall_time_s=5, max_upload_bytes=100_000,
                          allowed_hosts=["testserver", "localhost"]))
schema = schemathesis.openapi.from_asgi("/openapi.json", APP)


@pytest.fixture(scope="module", autouse=True)
def lifespan():
    with TestClient(APP, base_url="http://localhost") as client:
        yield client


#: every operation of the app's schema, one test each: ``schema.parametrize()`` gives its items one
#: shared node id, which pytest-xdist's scheduler keys its work by (only the first ran there)
OPERATIONS = [result.ok() for result in schema.get_all_operations()]


@pytest.mark.parametrize("operation", OPERATIONS, ids=[op.label for op in OPERATIONS])
def test_no_500_and_responses_match_the_schema(operation):
    @given(case=operation.as_strategy())
    @settings(max_examples=12, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
    def check(case):
        case.call_and_validate(checks=[not_a_server_error, response_schema_conformance,
                                       status_code_conformance, content_type_conformance])

    check()


# ---------------------------------------------------------------- model JSON properties

from hypothesis import strategies as st  # noqa: E402

#: a cluster, a property-based fuzzer or fresh processes: outside the quick loop (pytest -m 'not slow')
pytestmark = pytest.mark.slow

JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-10**12, 10**12) | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=10), inner, max_size=4),
    max_leaves=12)


def _paper(client):
    return client.get("/api/models/paper").json()["description"]


def _mutate(doc, path, value):
    doc = json.loads(json.dumps(doc))
    node = doc
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return doc


def _leaf_paths(doc, prefix=()):
    if isinstance(doc, dict) and doc:
        for k, v in doc.items():
            yield from _leaf_paths(v, (*prefix, k))
    else:
        yield prefix


@settings(max_examples=60, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(data=st.data())
def test_model_json_is_stored_only_when_core_accepts_it(lifespan, data):
    client = lifespan
    if True:
        paper = _paper(client)
        paths = sorted(_leaf_paths(paper))
        path = data.draw(st.sampled_from(paths))
        doc = _mutate(paper, path, data.draw(JSON_VALUES))
        before = client.get("/api/models").json()
        r = client.post("/api/models", json={"name": "fuzzed", "description": doc})
        assert r.status_code in (201, 422), r.text
        if r.status_code == 422:
            loc = r.json()["detail"][0]["loc"]
            assert loc[:2] == ["body", "description"]
            assert client.get("/api/models").json() == before
        else:
            stored = client.get(f"/api/models/{r.json()['id']}").json()["description"]
            again = client.post("/api/models", json={"name": "round trip", "description": stored})
            assert again.status_code == 201 and again.json()["description"] == stored
            client.delete(f"/api/models/{again.json()['id']}")
            client.delete(f"/api/models/{r.json()['id']}")


@settings(max_examples=40, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(doc=st.dictionaries(st.text(max_size=12), JSON_VALUES, max_size=6))
def test_arbitrary_json_objects_never_crash_model_creation(lifespan, doc):
    client = lifespan
    if True:
        r = client.post("/api/models", json={"name": "x", "description": doc})
        assert r.status_code in (201, 422), r.text
        if r.status_code == 201:
            client.delete(f"/api/models/{r.json()['id']}")
