"""Security and hostile input at the service boundary: token, CORS, headers, path traversal,
size limits, storage faults and the generic 500."""
from __future__ import annotations

import pickle
import sqlite3
import time
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from semidae.app.config import Settings
from semidae.app.jobs import registry
from tests.support import fakes
from semidae.app.main import create_app
from semidae.app.middleware import DASHBOARD_CSP
from semidae.app.serve import check_data_dir, run

TOKEN = "s3cret-token-value"


@pytest.fixture(autouse=True)
def fake_kinds():
    registry.register_kind("sleep", fakes.sleep)
    registry.register_kind("report", fakes.make_recording)
    yield
    registry.unregister_kind("sleep")
    registry.unregister_kind("report")


def client_for(tmp_path: Path, **kw) -> TestClient:
    return TestClient(create_app(Settings(data_dir=tmp_path / "data", **kw)), base_url="http://localhost")


def finished(c, job_id):
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        job = c.get(f"/api/jobs/{job_id}").json()
        if job["status"] not in ("queued", "running"):
            return job
        time.sleep(0.05)
    raise AssertionError("job did not finish")


def test_defaults_are_loopback_no_token_no_cors():
    s = Settings()
    assert s.host == "127.0.0.1" and s.api_token is None and s.cors_origins == []


def test_token_required_on_every_mutating_endpoint(tmp_path):
    with client_for(tmp_path, api_token=TOKEN) as c:
        mutating = [("post", "/api/jobs", {"json": {"kind": "sleep"}}),
                    ("post", "/api/models", {"json": {"name": "m", "description": {}}}),
                    ("post", "/api/recordings", {"files": {"file": ("a.csv", b"t,alpha_deg\n", "text/csv")}}),
                    ("post", "/api/recordings/synthetic", {"json": {}}),
                    ("delete", "/api/jobs/0123456789abcdef", {}),
                    ("delete", "/api/models/0123456789abcdef", {}),
                    ("delete", "/api/recordings/0123456789abcdef", {})]
        for method, path, kw in mutating:
            for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": TOKEN},
                            {"Authorization": f"Basic {TOKEN}"}):
                r = getattr(c, method)(path, headers=headers, **kw)
                assert r.status_code == 401, (method, path, headers, r.status_code)
                assert r.headers["www-authenticate"] == "Bearer" and "SEMIDAE_API_TOKEN" in r.json()["detail"]
        assert c.get("/api/jobs").json() == [] and c.get("/api/recordings").json() == []
        # reads stay open; the right token passes
        assert c.get("/api/health").json()["auth_required"] is True
        ok = c.post("/api/jobs", json={"kind": "sleep", "params": {"seconds": 0.01}},
                    headers={"Authorization": f"Bearer {TOKEN}"})
        assert ok.status_code == 202
        assert c.delete("/api/models/0123456789abcdef", headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 404


def test_token_comparison_is_constant_time(monkeypatch, tmp_path):
    import hmac

    from semidae.app import deps

    calls = []
    real = hmac.compare_digest
    monkeypatch.setattr(deps.hmac, "compare_digest", lambda a, b: calls.append((a, b)) or real(a, b))
    with client_for(tmp_path, api_token=TOKEN) as c:
        c.post("/api/jobs", json={"kind": "sleep"}, headers={"Authorization": "Bearer guess"})
    assert calls == [(b"guess", TOKEN.encode())]


def test_cors_off_by_default_and_exact_when_configured(tmp_path):
    with client_for(tmp_path) as c:
        r = c.get("/api/health", headers={"Origin": "http://evil.example"})
        assert "access-control-allow-origin" not in r.headers
        pre = c.options("/api/jobs", headers={"Origin": "http://evil.example", "Access-Control-Request-Method": "POST"})
        assert "access-control-allow-origin" not in pre.headers
    with client_for(tmp_path, cors_origins=["http://lab.example"]) as c:
        r = c.get("/api/health", headers={"Origin": "http://lab.example"})
        assert r.headers["access-control-allow-origin"] == "http://lab.example"
        r = c.get("/api/health", headers={"Origin": "http://evil.example"})
        assert "access-control-allow-origin" not in r.headers


def test_security_headers_on_dashboard_and_api(tmp_path):
    with client_for(tmp_path) as c:
        for path in ("/", "/api/health", "/vendor/plotly.min.js"):
            r = c.get(path)
            assert r.headers["x-content-type-options"] == "nosniff", path
            assert r.headers["x-frame-options"] == "DENY", path
            assert r.headers["referrer-policy"] == "no-referrer", path
            assert r.headers["content-security-policy"] == DASHBOARD_CSP, path
        assert "script-src 'self';" in DASHBOARD_CSP and "frame-ancestors 'none'" in DASHBOARD_CSP


def test_plotly_is_served_locally(tmp_path):
    import plotly

    bundle = Path(plotly.__file__).parent / "package_data" / "plotly.min.js"
    with client_for(tmp_path) as c:
        r = c.get("/vendor/plotly.min.js")
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/javascript")
        assert r.content == bundle.read_bytes()


def test_dashboard_is_served_at_root(tmp_path):
    from semidae.app.main import static_dir

    index = static_dir() / "index.html"
    if not index.is_file():
        pytest.skip("the dashboard has no index.html yet")
    with client_for(tmp_path) as c:
        r = c.get("/")
        assert r.status_code == 200 and r.content == index.read_bytes()


def test_files_only_by_declared_name(tmp_path):
    with client_for(tmp_path) as c:
        job = finished(c, c.post("/api/jobs", json={"kind": "sleep", "params": {"seconds": 0.01}}).json()["id"])
        base = f"/api/jobs/{job['id']}/files"
        assert c.get(f"{base}/table.csv").status_code == 200
        for name in ("result.json", "..%2F..%2Fsemidae.sqlite3", "%2e%2e", "%2Fetc%2Fpasswd",
                     "table.csv%00", "TABLE.CSV", "..%5C..%5Csemidae.sqlite3", "..%2fout%2ftable.csv"):
            r = c.get(f"{base}/{name}")
            assert r.status_code == 404, (name, r.status_code)
        assert c.get(f"/api/jobs/..%2F..%2F{job['id']}/files/table.csv").status_code == 404


def report_with_script(params, out_dir, progress):
    """A module-level kind (the spawned worker imports it by name)."""
    (Path(out_dir) / "report.html").write_text("<script>alert(1)</script>")
    return {"files": ["report.html"]}


def test_html_reports_are_sandboxed(tmp_path):
    registry.register_kind("report", report_with_script)
    with client_for(tmp_path) as c:
        job = finished(c, c.post("/api/jobs", json={"kind": "report"}).json()["id"])
        assert job["status"] == "succeeded", job
        r = c.get(f"/api/jobs/{job['id']}/files/report.html")
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
        assert r.headers["content-security-policy"].startswith("sandbox allow-scripts")
        assert r.headers["x-frame-options"] == "SAMEORIGIN"


def test_oversized_body_is_413_before_parsing(tmp_path):
    with client_for(tmp_path, max_upload_bytes=1000) as c:
        huge = b"x" * 200_000
        r = c.post("/api/models", content=huge, headers={"Content-Type": "application/json"})
        assert r.status_code == 413 and "SEMIDAE_MAX_UPLOAD_BYTES" in r.json()["detail"]

        def chunks():
            for _ in range(100):
                yield b"y" * 10_000

        r = c.post("/api/jobs", content=chunks(), headers={"Content-Type": "application/json"})
        assert r.status_code == 413


@pytest.mark.parametrize("payload", [
    pickle.dumps({"t": [1, 2]}),
    b"=cmd|'/C calc'!A0,alpha_deg\n1,2\n",
    b"\x00\x01\x02\xff\xfe",
    b"t,alpha_deg\n" + b"419," * 5000 + b"\n",
])
def test_hostile_uploads_are_rejected_not_executed(tmp_path, payload):
    with client_for(tmp_path) as c:
        r = c.post("/api/recordings", files={"file": ("x.csv", payload, "text/csv")})
        assert r.status_code == 422, r.text
        assert c.get("/api/recordings").json() == []


def test_store_failure_is_a_clear_error_not_a_crash(tmp_path, monkeypatch):
    from semidae.app.store import Store

    def full(self, *a, **k):
        raise sqlite3.OperationalError("database or disk is full")

    with client_for(tmp_path) as c:
        monkeypatch.setattr(Store, "add_model", full)
        r = c.post("/api/models", json={"name": "m", "description": {}})
        assert r.status_code == 507 and "disk full" in r.json()["detail"]
        monkeypatch.setattr(Store, "create_job", lambda *a, **k: (_ for _ in ()).throw(PermissionError(13, "Permission denied")))
        r = c.post("/api/jobs", json={"kind": "sleep"})
        assert r.status_code == 503 and "Permission denied" in r.json()["detail"]
        assert c.get("/api/health").status_code == 200


def test_real_bugs_get_a_generic_500(tmp_path, monkeypatch):
    from semidae.app.routers import models as models_router

    monkeypatch.setattr(models_router, "paper_description", lambda: 1 / 0)
    app = create_app(Settings(data_dir=tmp_path / "data"))
    with TestClient(app, raise_server_exceptions=False, base_url="http://localhost") as c:
        r = c.get("/api/models/paper")
        assert r.status_code == 500
        assert r.json()["detail"].startswith("internal server error (reference ")
        assert "ZeroDivision" not in r.text


def test_unusable_data_dir_is_a_one_line_error(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    assert "cannot create the data directory" in check_data_dir(blocker / "data")
    assert check_data_dir(tmp_path / "fine") is None
    assert run(data_dir=blocker / "data") == 2
    err = capsys.readouterr().err
    assert err.startswith("semidae serve: cannot create the data directory") and "Traceback" not in err


def test_bad_extra_kind_setting_stops_start_up_with_the_name(tmp_path):
    app = create_app(Settings(data_dir=tmp_path / "data", extra_kinds={"x": "no_such_module:f"}))
    with pytest.raises(RuntimeError, match=r"SEMIDAE_EXTRA_KINDS\['x'\]: cannot load 'no_such_module:f'"):
        with TestClient(app):
            pass


def test_foreign_host_header_is_refused_on_loopback(tmp_path):
    with client_for(tmp_path) as c:
        assert c.get("/api/health", headers={"Host": "127.0.0.1:8000"}).status_code == 200
        assert c.get("/api/health", headers={"Host": "[::1]:8000"}).status_code == 200
        r = c.get("/api/health", headers={"Host": "rebind.evil.example:8000"})
        assert r.status_code == 400 and "SEMIDAE_ALLOWED_HOSTS" in r.json()["detail"]
    with client_for(tmp_path, host="0.0.0.0") as c:  # behind compose: any name reaches it
        assert c.get("/api/health", headers={"Host": "api.internal"}).status_code == 200


def test_cross_origin_mutations_are_refused(tmp_path):
    with client_for(tmp_path, cors_origins=["http://lab.example"]) as c:
        body = {"kind": "sleep", "params": {"seconds": 0.01}}
        r = c.post("/api/jobs", json=body, headers={"Origin": "http://evil.example"})
        assert r.status_code == 403 and "SEMIDAE_CORS_ORIGINS" in r.json()["detail"]
        r = c.post("/api/recordings", headers={"Origin": "null"},
                   files={"file": ("a.csv", b"t,alpha_deg\n419,40\n419.2,41\n", "text/csv")})
        assert r.status_code == 403
        assert c.get("/api/jobs").json() == [] and c.get("/api/recordings").json() == []
        assert c.post("/api/jobs", json=body, headers={"Origin": "http://localhost"}).status_code == 202
        assert c.post("/api/jobs", json=body, headers={"Origin": "http://lab.example"}).status_code == 202
