"""The dashboard in a real browser: the system Chromium driven by Playwright (sync API).

Two servers, each the real app under uvicorn in a subprocess on a free loopback port with its
own temporary data directory:

* ``fake_server`` replaces the dashboard's job kinds with the stand-ins of ``fake_kinds.py``
  (documented result shapes, deterministic, fast): every tab's rendering, the live training
  curve, the jobs table with cancel and errors, the token prompt and the narrow layout.
* ``core_server`` runs the core's own kinds: a simulation and a short training end to end
  (skipped, with the reason, while ``semidae.core.interfaces.tasks`` is not importable by the server).

Every page must load with no console error and no uncaught exception (the CSP is the
service's: scripts from the origin only). Screenshots go to tests/browser/screenshots/
(gitignored) at 1280x800 and 420x800.

Chromium is never downloaded: without it the tests skip, unless the environment variable CI
is set, when they fail.
"""
from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import sys
import time
from pathlib import Path

import httpx
import pytest

pytestmark = pytest.mark.browser

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
SHOTS = HERE / "screenshots"
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
DESKTOP = {"width": 1280, "height": 800}
NARROW = {"width": 420, "height": 800}
#: Diagnostic kinds of the service itself (tests.support.fakes): a slow job to cancel, one that fails.
SERVICE_FAKES = {"sleep": "tests.support.fakes:sleep", "fail": "tests.support.fakes:fail"}
TOKEN = "browser-test-token"
#: Playwright's wait for one UI step; generous because CI machines may be loaded.
STEP_TIMEOUT_MS = 45_000

if str(HERE) not in sys.path:  # fake_kinds, whatever pytest's import mode
    sys.path.insert(0, str(HERE))


def _require_chromium() -> None:
    if os.path.exists(CHROMIUM) and os.access(CHROMIUM, os.X_OK):
        return
    why = f"system Chromium not found at {CHROMIUM} (apt-get install chromium); the tests never download a browser"
    if os.environ.get("CI"):
        pytest.fail(why + " - CI is set, so this is a failure")
    pytest.skip(why)


@contextlib.contextmanager
def _serve(data_dir: Path, extra_kinds: dict[str, str], token: str | None = None):
    """The real app under uvicorn in a subprocess (:func:`tests.support.loadtest.serving`), its
    output in ``<data_dir>.log``, the stand-ins of this folder importable; yields its base URL."""
    from tests.support.loadtest import serving

    env = {"SEMIDAE_EXTRA_KINDS": json.dumps(extra_kinds), "PYTHONPATH": str(HERE), "SEMIDAE_API_TOKEN": token}
    with serving(data_dir, env, timeout_s=60, log_path=data_dir.parent / f"{data_dir.name}.log") as base:
        yield base


@pytest.fixture(scope="module")
def browser():
    _require_chromium()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture(scope="module")
def fake_server(tmp_path_factory):
    _require_chromium()
    import fake_kinds  # noqa: F401  (fails early, here, if the stand-ins cannot be imported)

    with _serve(tmp_path_factory.mktemp("fake") / "data", {**fake_kinds.KINDS, **SERVICE_FAKES}) as base:
        yield base


@pytest.fixture(scope="module")
def core_server(tmp_path_factory):
    _require_chromium()
    with _serve(tmp_path_factory.mktemp("core") / "data", SERVICE_FAKES) as base:
        if not httpx.get(f"{base}/api/health").json().get("core"):
            pytest.skip("the server reports core=false: semidae.core.interfaces.tasks (the lead's job facade) is not importable yet")
        yield base


class Page:
    """A browser page with its console errors collected; ``check()`` asserts there were none."""

    def __init__(self, browser, base: str, viewport=DESKTOP):
        self.context = browser.new_context(viewport=viewport)
        self.page = self.context.new_page()
        self.base = base
        self.errors: list[str] = []
        self.allowed: list[str] = []
        self.page.on("console", lambda m: m.type == "error" and self.errors.append(m.text))
        self.page.on("pageerror", lambda e: self.errors.append(f"uncaught: {e}"))
        self.page.set_default_timeout(STEP_TIMEOUT_MS)

    def open(self, tab: str = "simulate"):
        self.page.goto(f"{self.base}/#{tab}")
        self.page.wait_for_selector("body[data-ready='1']")
        return self.page

    def shot(self, name: str) -> None:
        """The window as the user sees it (``name.png``) and the whole page (``name_full.png``)."""
        SHOTS.mkdir(parents=True, exist_ok=True)
        self.page.screenshot(path=str(SHOTS / f"{name}.png"))
        self.page.screenshot(path=str(SHOTS / f"{name}_full.png"), full_page=True)

    def check(self) -> None:
        errors = [e for e in self.errors if not any(a in e for a in self.allowed)]
        assert not errors, f"console errors: {errors}"

    def close(self) -> None:
        self.context.close()


@pytest.fixture
def fake_page(browser, fake_server):
    p = Page(browser, fake_server)
    yield p
    p.close()


# ---------------------------------------------------------------- helpers on the DOM


def plot_traces(page, plot_id: str) -> list[dict]:
    """Trace name, point count and first/last y of a drawn Plotly plot (by container id)."""
    return page.evaluate("""(id) => {
        const n = document.getElementById(id);
        if (!n || !n.data) return [];
        return n.data.map((t) => ({name: t.name || '', type: t.type || 'scatter',
            n: (t.type === 'heatmap' ? (t.z || []).length : (t.y || []).length),
            first: t.type === 'heatmap' ? null : (t.y || [])[0],
            last: t.type === 'heatmap' ? null : (t.y || [])[(t.y || []).length - 1]}));
    }""", plot_id)


def axes_cover_data(page, plot_id: str) -> bool:
    """The drawn x and y ranges contain every point (no stale axes after live redraws)."""
    return page.evaluate("""(id) => {
        const n = document.getElementById(id), L = n._fullLayout;
        const xs = n.data.flatMap((t) => t.x), ys = n.data.flatMap((t) => t.y).filter((v) => v > 0 || L.yaxis.type !== 'log');
        const conv = (v, ax) => (ax.type === 'log' ? Math.log10(v) : v);
        const inside = (vals, ax) => vals.every((v) => conv(v, ax) >= ax.range[0] - 1e-9 && conv(v, ax) <= ax.range[1] + 1e-9);
        return inside(xs, L.xaxis) && inside(ys, L.yaxis);
    }""", plot_id)


def svg_trace_count(page, plot_id: str) -> int:
    """Traces Plotly actually drew into the SVG/canvas of a plot (not just data attached to it)."""
    return page.evaluate("""(id) => {
        const n = document.getElementById(id);
        if (!n || !n.classList.contains('js-plotly-plot')) return 0;
        const lines = [...n.querySelectorAll('.scatterlayer .trace path.js-line')]
            .filter((p) => (p.getAttribute('d') || '').length > 10).length;
        const pts = n.querySelectorAll('.scatterlayer .trace .points path').length ? 1 : 0;
        const heat = n.querySelectorAll('.heatmaplayer .hm image, .heatmaplayer image').length;
        return lines + pts + heat;
    }""", plot_id)


def wait_plot(page, plot_id: str, timeout_ms: int = STEP_TIMEOUT_MS) -> None:
    page.wait_for_selector(f"#{plot_id}.js-plotly-plot .main-svg", timeout=timeout_ms)


def job_status(page, box_id: str) -> str:
    return page.locator(f"#{box_id} .status").first.inner_text().strip()


def wait_job_end(page, box_id: str, timeout_ms: int = 90_000) -> str:
    page.wait_for_function("""(id) => {
        const s = document.querySelector('#' + id + ' .status');
        return s && !['queued', 'running'].includes(s.textContent.trim());
    }""", arg=box_id, timeout=timeout_ms)
    return job_status(page, box_id)


def latest_job(base: str, kind: str) -> dict:
    jobs = httpx.get(f"{base}/api/jobs", params={"kind": kind}).json()
    assert jobs, f"no {kind} job was submitted"
    return jobs[0]


def job_result(base: str, job_id: str) -> dict:
    r = httpx.get(f"{base}/api/jobs/{job_id}/result")
    assert r.status_code == 200, r.text
    return r.json()["result"]


# ---------------------------------------------------------------- stand-in kinds: every tab


def test_dashboard_loads_with_plotly_and_no_console_errors(fake_page):
    page = fake_page.open()
    assert page.title() == "semidae dashboard"
    assert page.evaluate("() => typeof window.Plotly === 'object' && typeof Plotly.react === 'function'")
    page.wait_for_selector("#health.ok")
    for tab in ("simulate", "train", "diagnose", "jobs"):
        page.click(f"#tab-{tab}")
        assert page.is_visible(f"#panel-{tab}")
        assert page.get_attribute(f"#tab-{tab}", "aria-selected") == "true"
        assert page.url.endswith(f"#{tab}")
    page.focus("#tab-jobs")
    page.keyboard.press("ArrowRight")  # wraps round to the first tab
    assert page.is_visible("#panel-simulate") and not page.is_visible("#panel-jobs")
    page.keyboard.press("ArrowLeft")
    assert page.is_visible("#panel-jobs")
    # the CSP the page runs under is the service's: scripts from the origin only
    csp = httpx.get(fake_page.base + "/").headers.get("content-security-policy", "")
    assert "script-src 'self'" in csp and "unsafe-eval" not in csp
    fake_page.check()


def test_api_docs_render_with_the_network_closed(fake_page):
    """/docs is Swagger UI served by the app itself: every request that does not go to this server
    is aborted, none is attempted, and the page lists the API's operations."""
    page, local = fake_page.page, fake_page.base
    outside: list[str] = []

    def route(r):
        if r.request.url.startswith(local) or r.request.url.startswith("data:"):
            return r.continue_()
        outside.append(r.request.url)
        return r.abort()

    page.route("**/*", route)
    page.goto(f"{local}/docs")
    page.wait_for_selector(".opblock-summary-path", timeout=STEP_TIMEOUT_MS)
    paths = page.locator(".opblock-summary-path").all_inner_texts()
    assert outside == [], f"/docs tried to reach the network: {outside}"
    assert "/api/jobs" in [p.strip().replace("\u200b", "") for p in paths], paths
    assert len(paths) >= 10, paths
    fake_page.check()


def test_simulation_draws_alpha_A_beta_H_V_from_the_job_result(fake_page):
    page = fake_page.open("simulate")
    page.select_option("#sim-source", "doublet")
    page.fill("#sim-form input[name=seed]", "3")
    page.fill("#sim-form input[name=steps]", "200")
    page.click("#sim-run")
    assert wait_job_end(page, "sim-job") == "succeeded"
    for pid in ("sim-plot-alpha", "sim-plot-A", "sim-plot-beta", "sim-plot-HV"):
        wait_plot(page, pid)
    job = latest_job(fake_page.base, "simulate")
    assert job["params"]["signal"] == {"kind": "doublet", "seed": 3} and job["params"]["steps"] == 200
    cols = job_result(fake_page.base, job["id"])["columns"]
    rows = len(cols["t"])
    assert rows == 201
    a = plot_traces(page, "sim-plot-A")
    assert a[0]["n"] == rows and a[0]["first"] == pytest.approx(cols["A_deg"][0]) and a[0]["last"] == pytest.approx(cols["A_deg"][-1])
    beta = plot_traces(page, "sim-plot-beta")
    assert beta[0]["last"] == pytest.approx(cols["beta_deg"][-1])
    hv = plot_traces(page, "sim-plot-HV")
    assert [t["name"] for t in hv] == ["H (km)", "V (m/s)"]
    assert hv[0]["first"] == pytest.approx(cols["H_m"][0] / 1000) and hv[1]["last"] == pytest.approx(cols["V_mps"][-1])
    for pid in ("sim-plot-alpha", "sim-plot-A", "sim-plot-beta"):
        assert svg_trace_count(page, pid) >= 1, pid
    assert svg_trace_count(page, "sim-plot-HV") >= 2
    summary = page.inner_text("#sim-summary")
    assert "75.54" in summary and "62.0399" in summary
    href = page.get_attribute("#sim-summary a", "href")
    assert httpx.get(fake_page.base + href).status_code == 200
    fake_page.shot("simulate_1280x800")
    page.set_viewport_size(NARROW)
    page.wait_for_timeout(400)
    # narrow: controls and plots stack in one column, nothing wider than the window
    assert page.evaluate("() => document.documentElement.scrollWidth") <= NARROW["width"] + 1
    box = page.locator("#sim-plot-A").bounding_box()
    assert box["width"] <= NARROW["width"]
    fake_page.shot("simulate_420x800")
    # a reload shows the tab's last job again (kept for this browser tab only)
    page.reload()
    page.wait_for_selector("body[data-ready='1']")
    wait_plot(page, "sim-plot-A")
    assert plot_traces(page, "sim-plot-A")[0]["n"] == rows
    assert job["id"][:8] in page.inner_text("#sim-job")
    fake_page.check()


def test_reproduce_shows_live_curve_fig2_and_the_table_beside_the_paper(fake_page):
    page = fake_page.open("train")
    assert page.is_checked("#repro-form input[name=quick]")
    page.click("#repro-run")
    # the training curve grows while the job is still running (server-sent loss events)
    page.wait_for_function("""() => {
        const n = document.getElementById('train-plot-loss');
        const s = document.querySelector('#train-job .status');
        return n && n.data && n.data[0] && n.data[0].y.length >= 2 && s && s.textContent === 'running';
    }""", timeout=STEP_TIMEOUT_MS)
    assert wait_job_end(page, "train-job") == "succeeded"
    wait_plot(page, "train-plot-fig2")
    job = latest_job(fake_page.base, "reproduce")
    assert job["params"]["quick"] is True
    result = job_result(fake_page.base, job["id"])
    curve = plot_traces(page, "train-plot-loss")
    assert [t["name"] for t in curve] == ["train", "validation"]
    assert curve[0]["n"] == len(result["history"])
    assert curve[0]["last"] == pytest.approx(result["history"][-1]["train_rmse_deg"])
    assert axes_cover_data(page, "train-plot-loss")
    wait_plot(page, "train-plot-fig2")
    fig2 = plot_traces(page, "train-plot-fig2")
    assert [t["name"] for t in fig2] == ["α", "A recorded", "A model", "β", "|A model − A recorded|"]
    err = result["plots"]["error_deg"]
    assert fig2[-1]["n"] == len(err) and fig2[-1]["last"] == pytest.approx(abs(err[-1]))
    assert svg_trace_count(page, "train-plot-fig2") >= 5
    # the table: the paper's row, then each model, MSE and RMSE per set
    rows = page.locator("#metrics-table tbody tr")
    assert rows.count() == 6
    heads = page.locator("#metrics-table tbody th").all_inner_texts()
    assert heads[2] == "semi-empirical, module chosen by validation (12 sequences): nominal C_L + 60-unit RBF correction (smoothness 0.01)"
    assert heads[3] == "the chosen module on the paper's sequences"
    assert not any(word in " ".join(heads) for word in ("semi_empirical", "rbf_", "hidden)", "narx"))
    paper = rows.nth(0).inner_text()
    assert "0.0018368" in paper and "0.0021458" in paper and "0.0025168" in paper
    best = rows.nth(2).inner_text()
    assert "2.3000e-4" in best  # test RMSE of semi_empirical_best
    assert "5.2900e-8" in best  # its MSE (deg²)
    links = page.locator("#train-files a")
    assert {links.nth(i).inner_text() for i in range(links.count())} == set(result["files"])
    fake_page.shot("reproduce_1280x800")
    page.set_viewport_size(NARROW)
    page.wait_for_timeout(400)
    fake_page.shot("reproduce_420x800")
    fake_page.check()


def test_training_on_an_uploaded_recording(fake_page, tmp_path):
    import fake_kinds

    cols = fake_kinds.trajectory(50)
    csv = tmp_path / "flight.csv"
    csv.write_text("t,alpha_deg,A_deg\n" + "\n".join(f"{t!r},{a!r},{A!r}" for t, a, A in zip(cols["t"], cols["alpha_deg"], cols["A_deg"])))
    page = fake_page.open("train")
    # limits and defaults come from the server's parameter model (GET /api/kinds), not the page
    page.wait_for_function("() => document.querySelector('#train-form input[name=hidden]').max === '500'")
    page.set_input_files("#train-form input[type=file]", str(csv))
    page.wait_for_function("() => document.querySelector('#train-form select[name=recordings]').selectedOptions.length === 1")
    assert "51 rows" in page.inner_text("#train-form select[name=recordings]")
    page.fill("#train-form input[name=hidden]", "3")
    page.fill("#train-form input[name=max_iterations]", "4")
    page.select_option("#train-form select[name=module_kind]", "correction")
    page.fill("#train-form input[name=restarts]", "2")
    page.select_option("#train-form select[name=robust]", "huber")
    page.click("#train-run")
    assert wait_job_end(page, "train-job") == "succeeded"
    wait_plot(page, "train-plot-fig2")
    job = latest_job(fake_page.base, "train")
    assert job["params"]["hidden"] == 3 and job["params"]["max_iterations"] == 4
    assert job["params"]["observe"] == ["A_deg"] and len(job["params"]["recordings"]) == 1
    assert job["params"]["module_kind"] == "correction" and job["params"]["restarts"] == 2
    assert job["params"].get("ridge", 0.0) == 0.0  # the default the form was filled with from /api/kinds
    wait_plot(page, "train-plot-fig2")
    assert plot_traces(page, "train-plot-loss")[0]["n"] == 4
    assert page.locator("#metrics-table tbody tr").count() == 1
    assert job["params"]["robust"] == "huber"  # the robust training's outliers are counted in the view
    assert "Robust loss (Huber, k = 2, 2 IRLS rounds): 3 samples treated as outliers" in page.inner_text("#train-metrics")
    fake_page.check()


def test_a_refused_submission_names_the_field(fake_page):
    page = fake_page.open("simulate")
    fake_page.allowed.append("status of 422")  # the browser logs the refused request itself
    page.fill("#sim-form input[name=steps]", "30000")  # over the service's per-job limit
    page.click("#sim-run")
    page.wait_for_selector("#sim-msg.error")
    msg = page.inner_text("#sim-msg")
    assert msg.startswith("params.steps: at most 20000 steps per job") and "(HTTP 422)" in msg
    assert page.is_enabled("#sim-run") and page.inner_text("#sim-job") == ""
    fake_page.check()


def test_upload_of_a_bad_csv_says_what_is_wrong(fake_page, tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("time,alpha\n0,40\n")
    page = fake_page.open("train")
    fake_page.allowed.append("status of 422")  # the browser logs the refused upload itself
    page.set_input_files("#train-form input[type=file]", str(bad))
    page.wait_for_selector("#train-msg.error")
    msg = page.inner_text("#train-msg")
    assert "bad.csv" in msg and "file" in msg and "422" in msg
    fake_page.check()


def test_diagnose_synthesise_run_and_report(fake_page):
    page = fake_page.open("diagnose")
    page.fill("#synth-form textarea[name=effects]", "lift_coefficient=failure")
    page.select_option("#synth-template", "sensor_bias=A_deg:0.01")  # appends a line
    assert page.input_value("#synth-form textarea[name=effects]") == "lift_coefficient=failure\nsensor_bias=A_deg:0.01"
    page.fill("#synth-form input[name=steps]", "120")
    page.click("#synth-run")
    page.wait_for_function("() => document.querySelector('#diag-form select[name=holdout]').value !== ''", timeout=STEP_TIMEOUT_MS)
    synth = httpx.get(f"{fake_page.base}/api/jobs", params={"kind": "synth"}).json()
    assert len(synth) == 2 and {j["params"]["seed"] for j in synth} == {1, 2}
    assert synth[0]["params"]["effects"] == ["lift_coefficient=failure", "sensor_bias=A_deg:0.01"]
    page.click("#diag-run")
    assert wait_job_end(page, "diag-job") == "succeeded"
    job = latest_job(fake_page.base, "diagnose")
    assert len(job["params"]["recordings"]) == 1 and isinstance(job["params"]["holdout"], str)
    report = job_result(fake_page.base, job["id"])
    page.wait_for_selector("#diag-verdict-text")
    assert page.inner_text("#diag-verdict-text") == "Mismatch detected"
    verdict = page.inner_text("#diag-verdict")
    for text in ("912.4", "458.3", "A, β", "γ′, A′", "20 s after the first sample", "elapsed time t − t₀, α"):
        assert text in verdict, text
    assert "tau" not in verdict and "_deg" not in verdict
    items = page.locator("#diag-explanation-list > li")
    assert items.count() == len(report["explanation"])
    first = items.nth(0).inner_text()
    assert "lift coefficient" in first and "0.0127" in first and "4.00e-4" in first and "likelihood ratio 430.1" in first
    wait_plot(page, "diag-plot-map")
    heat = plot_traces(page, "diag-plot-map")
    assert heat[0]["type"] == "heatmap" and heat[0]["n"] == len(report["residual_map"]["equations"])
    assert svg_trace_count(page, "diag-plot-map") >= 1
    # the holdout before/after, a channel at a time, the channel the correction improves most first
    assert page.locator("#diag-overlay-channel option").count() == len(report["holdout_overlay"]["channels"])
    wait_plot(page, "diag-plot-overlay")
    assert page.inner_text("#diag-overlay-channel option:checked") == "β (deg)"
    overlay = plot_traces(page, "diag-plot-overlay")
    assert [t["name"] for t in overlay] == ["nominal model", "corrected model", "recorded", "nominal − recorded", "corrected − recorded"]
    ylayout = page.evaluate("() => { const L = document.getElementById('diag-plot-overlay').layout; return [L.yaxis.title.text, L.yaxis2.title.text]; }")
    assert ylayout == ["β (deg)", "model − recorded (deg)"]
    assert "whiteness test" in verdict and "p = 1.0e-12" in verdict and "score test" in verdict
    amb = page.inner_text("#diag-ambiguity")
    assert "lift coefficient and aero force scale cannot be told apart" in amb and "doublet" in amb
    assert page.locator("#diag-alternatives > li").count() == 1
    fit_rows = page.locator("#diag-fit-table tbody tr").all_inner_texts()
    assert len(fit_rows) == 3  # two channels on the recordings, one on the holdout
    assert "A (deg)" in fit_rows[0] and "6.1" in fit_rows[0] and "0.97" in fit_rows[0] and "6.29" in fit_rows[0]
    # residuals of the first recording, a channel at a time, the first located channel first
    assert page.locator("#diag-residual-channel option").count() == 2
    wait_plot(page, "diag-plot-residual")
    assert page.input_value("#diag-residual-channel") == "A_deg"
    page.select_option("#diag-residual-channel", "beta_deg")
    page.wait_for_function("() => document.getElementById('diag-plot-residual').layout.title.text.includes('of β')")
    res = plot_traces(page, "diag-plot-residual")
    assert [t["name"] for t in res] == ["nominal model", "corrected model"]
    assert res[1]["last"] == pytest.approx(report["residuals"]["channels"]["beta_deg"]["corrected"][-1])
    # every time axis of the tab counts from the first sample, as the onset does
    assert page.evaluate("() => document.getElementById('diag-plot-overlay').data[0].x[0]") == 0
    fake_page.shot("diagnose_1280x800")
    page.set_viewport_size(NARROW)
    page.wait_for_timeout(400)
    assert page.evaluate("() => document.documentElement.scrollWidth") <= NARROW["width"] + 1
    fake_page.shot("diagnose_420x800")
    fake_page.check()


def test_jobs_tab_progress_cancel_and_errors_in_words(fake_page):
    base = fake_page.base
    slow = httpx.post(f"{base}/api/jobs", json={"kind": "sleep", "params": {"seconds": 30, "ticks": 60}}).json()
    failed = httpx.post(f"{base}/api/jobs", json={"kind": "fail", "params": {"message": "params.steps: must be at least 1"}}).json()
    page = fake_page.open("jobs")
    row = page.locator(f"tr[data-job-id='{slow['id']}']")
    page.wait_for_function("""(id) => {
        const r = document.querySelector(`tr[data-job-id='${id}']`);
        return r && r.querySelector('.status').textContent === 'running'
            && Number(r.querySelector('[role=progressbar]').getAttribute('aria-valuenow')) > 0;
    }""", arg=slow["id"], timeout=STEP_TIMEOUT_MS)
    assert page.is_visible("#jobs-active-count")
    fail_row = page.locator(f"tr[data-job-id='{failed['id']}']")
    page.wait_for_function("(id) => document.querySelector(`tr[data-job-id='${id}'] .status`)?.textContent === 'failed'",
                           arg=failed["id"], timeout=STEP_TIMEOUT_MS)
    assert "params.steps: must be at least 1" in fail_row.inner_text()
    fake_page.shot("jobs_1280x800")
    row.locator("button[data-action=cancel]").click()
    page.wait_for_function("(id) => document.querySelector(`tr[data-job-id='${id}'] .status`)?.textContent === 'cancelled'",
                           arg=slow["id"], timeout=STEP_TIMEOUT_MS)
    assert httpx.get(f"{base}/api/jobs/{slow['id']}").json()["status"] == "cancelled"
    page.select_option("#jobs-status", "failed")
    page.wait_for_function("() => [...document.querySelectorAll('#jobs-table tbody .status')].every((s) => s.textContent === 'failed')")
    page.set_viewport_size(NARROW)
    page.wait_for_timeout(300)
    # the table scrolls inside its card; the page itself stays as wide as the window
    assert page.evaluate("() => document.documentElement.scrollWidth") <= NARROW["width"] + 1
    fake_page.shot("jobs_420x800")
    fake_page.check()


def test_watch_from_the_jobs_tab_follows_a_running_training(fake_page):
    base = fake_page.base
    sub = httpx.post(f"{base}/api/jobs", json={"kind": "train", "params": {"max_iterations": 20}}).json()
    page = fake_page.open("jobs")
    page.wait_for_selector(f"tr[data-job-id='{sub['id']}'] button[data-action=watch]")
    page.click(f"tr[data-job-id='{sub['id']}'] button[data-action=watch]")
    assert page.url.endswith("#train") and page.is_visible("#panel-train")
    wait_plot(page, "train-plot-loss")  # live, from the events stream
    assert wait_job_end(page, "train-job") == "succeeded"
    wait_plot(page, "train-plot-fig2")  # drawn with the final curve, from the result's history
    assert plot_traces(page, "train-plot-loss")[0]["n"] == 20
    # a finished job opens with "Show"
    page.click("#tab-jobs")
    page.click(f"tr[data-job-id='{sub['id']}'] button[data-action=show]")
    wait_plot(page, "train-plot-fig2")
    assert page.locator("#metrics-table tbody tr").count() == 1
    fake_page.check()


def test_simulation_driven_by_an_uploaded_recording(fake_page, tmp_path):
    import fake_kinds

    cols = fake_kinds.trajectory(30)
    csv = tmp_path / "alpha.csv"
    csv.write_text("t,alpha_deg,A_deg\n" + "\n".join(f"{t!r},{a!r},{A + 0.01!r}" for t, a, A in zip(cols["t"], cols["alpha_deg"], cols["A_deg"])))
    page = fake_page.open("simulate")
    page.select_option("#sim-source", "recording")
    assert page.is_disabled("#sim-form input[name=steps]") and not page.is_visible("#sim-form input[name=seed]")
    page.set_input_files("#sim-form input.upload-input", str(csv))
    page.wait_for_function("() => document.querySelector('#sim-form select[name=recording]').selectedOptions[0]?.textContent.startsWith('alpha ')")
    rec_id = page.eval_on_selector("#sim-form select[name=recording]", "(s) => s.value")
    page.click("#sim-run")
    assert wait_job_end(page, "sim-job") == "succeeded"
    params = latest_job(fake_page.base, "simulate")["params"]
    assert params["recording"] == rec_id and "signal" not in params and "steps" not in params
    stored = httpx.get(f"{fake_page.base}/api/recordings/{rec_id}").json()
    assert stored["rows"] == 31
    # the recorded A is drawn beside the simulated one; β was not recorded
    wait_plot(page, "sim-plot-A")
    a = plot_traces(page, "sim-plot-A")
    assert [t["name"] for t in a] == ["A recorded", "A simulated"]
    assert a[0]["n"] == 31 and a[0]["first"] == pytest.approx(cols["A_deg"][0] + 0.01)
    assert [t["name"] for t in plot_traces(page, "sim-plot-beta")] == ["β simulated"]
    fake_page.check()


def test_token_is_asked_once_and_sent_as_bearer(browser, tmp_path):
    import fake_kinds

    with _serve(tmp_path / "data", fake_kinds.KINDS, token=TOKEN) as base:
        p = Page(browser, base)
        try:
            p.allowed.append("status of 401")  # the first, refused submission
            page = p.open("simulate")
            page.fill("#sim-form input[name=steps]", "20")
            page.click("#sim-run")
            page.wait_for_selector("#token-dialog[open]")
            page.fill("#token-input", TOKEN)
            page.click("#token-form button.primary")
            assert wait_job_end(page, "sim-job") == "succeeded"
            wait_plot(page, "sim-plot-A")
            assert page.evaluate("() => sessionStorage.getItem('semidae.token')") == TOKEN
            # a second submission reuses the stored token: no dialog
            page.click("#sim-run")
            page.wait_for_timeout(300)
            assert not page.is_visible("#token-dialog")
            page.wait_for_function("() => document.querySelectorAll('#sim-job .status').length === 1")
            assert wait_job_end(page, "sim-job") == "succeeded"
            assert len(httpx.get(f"{base}/api/jobs", params={"kind": "simulate"}).json()) == 2
            p.check()
        finally:
            p.close()


# ---------------------------------------------------------------- the core's own kinds


@pytest.fixture
def core_page(browser, core_server):
    p = Page(browser, core_server)
    yield p
    p.close()


def test_core_simulation_of_the_paper_scenario(core_page):
    page = core_page.open("simulate")
    page.click("#sim-run")  # the paper's scenario: random steps, 400 steps of 0.2 s
    assert wait_job_end(page, "sim-job", timeout_ms=180_000) == "succeeded", page.inner_text("#sim-job")
    for pid in ("sim-plot-alpha", "sim-plot-A", "sim-plot-beta", "sim-plot-HV"):
        wait_plot(page, pid)
        assert svg_trace_count(page, pid) >= 1, pid
    job = latest_job(core_page.base, "simulate")
    cols = job_result(core_page.base, job["id"])["columns"]
    assert len(cols["t"]) == 401 and cols["t"][0] == pytest.approx(419.0)
    a = plot_traces(page, "sim-plot-A")[0]
    assert a["n"] == 401 and a["first"] == pytest.approx(67.681, abs=0.01)
    beta = plot_traces(page, "sim-plot-beta")[0]
    assert 0 < beta["first"] < 180 and math.isfinite(beta["last"])
    core_page.shot("core_simulate_1280x800")
    page.set_viewport_size(NARROW)
    page.wait_for_timeout(400)
    core_page.shot("core_simulate_420x800")
    core_page.check()


def test_core_short_training_on_a_simulated_recording(core_page, tmp_path):
    base = core_page.base
    # a short recording made by the core itself, downloaded and uploaded through the page
    sub = httpx.post(f"{base}/api/jobs", json={"kind": "simulate", "params": {"steps": 60, "signal": {"kind": "steps", "seed": 4}}}).json()
    deadline = time.monotonic() + 180
    while httpx.get(f"{base}/api/jobs/{sub['id']}").json()["status"] in ("queued", "running"):
        assert time.monotonic() < deadline, "the simulation for the training data did not finish"
        time.sleep(0.5)
    csv = tmp_path / "short.csv"
    csv.write_bytes(httpx.get(f"{base}/api/jobs/{sub['id']}/files/simulation.csv").content)
    page = core_page.open("train")
    page.set_input_files("#train-form input[type=file]", str(csv))
    page.wait_for_function("() => document.querySelector('#train-form select[name=recordings]').selectedOptions.length === 1")
    page.fill("#train-form input[name=hidden]", "3")
    page.fill("#train-form input[name=max_iterations]", "3")
    page.click("#train-run")
    status = wait_job_end(page, "train-job", timeout_ms=300_000)
    assert status == "succeeded", page.inner_text("#train-job") + page.inner_text("#train-msg")
    wait_plot(page, "train-plot-loss")
    assert plot_traces(page, "train-plot-loss")[0]["n"] >= 1
    wait_plot(page, "train-plot-fig2")
    assert svg_trace_count(page, "train-plot-fig2") >= 3
    # the table shows the job's numbers: RMSE of A on the training set, as the result has it
    result = job_result(base, latest_job(base, "train")["id"])
    rmse = result["metrics"]["train"]["A_deg"]["rmse"] if "A_deg" in result["metrics"]["train"] else result["metrics"]["train"]["rmse_deg"]
    cells = page.locator("#metrics-table tbody tr").first.locator("td.num").all_inner_texts()
    assert cells and float(cells[1].rstrip("*")) == pytest.approx(rmse, rel=1e-3)
    core_page.shot("core_train_1280x800")
    # keep the trained model and simulate with it
    page.click("#train-files button[data-action=keep-model]")
    page.wait_for_selector("#train-files button[data-action=keep-model]:has-text('Stored')")
    stored = [m for m in httpx.get(f"{base}/api/models").json() if not m["builtin"]]
    assert len(stored) == 1
    page.click("#tab-simulate")
    page.select_option("#sim-form select[name=model]", stored[0]["id"])
    page.fill("#sim-form input[name=steps]", "60")
    page.click("#sim-run")
    assert wait_job_end(page, "sim-job", timeout_ms=180_000) == "succeeded", page.inner_text("#sim-job") + page.inner_text("#sim-msg")
    assert latest_job(base, "simulate")["params"]["model"] == stored[0]["id"]
    wait_plot(page, "sim-plot-A")
    core_page.check()


@pytest.mark.slow
def test_core_reproduce_quick_shows_fig2_and_the_table_beside_the_paper(core_page):
    page = core_page.open("train")
    page.click("#repro-run")  # "quick" is ticked by default
    wait_plot(page, "train-plot-loss", timeout_ms=300_000)  # live, while the arms train
    assert wait_job_end(page, "train-job", timeout_ms=600_000) == "succeeded", page.inner_text("#train-job")
    wait_plot(page, "train-plot-fig2")
    result = job_result(core_page.base, latest_job(core_page.base, "reproduce")["id"])
    rows = page.locator("#metrics-table tbody tr")
    assert "paper" in rows.nth(0).inner_text() and "0.0025168" in rows.nth(0).inner_text()
    labels = rows.all_inner_texts()
    for key, words in (("semi_empirical_5", "1–5–1"), ("semi_empirical_best", "chosen by validation"),
                       ("nominal", "nominal"), ("narx", "NARX")):
        if key in result:
            assert any(words in label for label in labels), (key, labels)
    fig2 = plot_traces(page, "train-plot-fig2")
    names = [t["name"] for t in fig2]
    assert "A recorded" in names and "A model" in names
    assert axes_cover_data(page, "train-plot-loss")  # the final curve, from the result's history
    assert fig2[names.index("A model")]["n"] == len(result["plots"]["t"])
    assert svg_trace_count(page, "train-plot-fig2") >= 4
    core_page.shot("core_reproduce_1280x800")
    core_page.check()


@pytest.mark.slow
def test_core_synthesise_and_diagnose(core_page):
    base = core_page.base
    probe = httpx.post(f"{base}/api/recordings/synthetic", json={"effects": ["lift_coefficient=failure"], "seed": 1, "steps": 20}).json()
    deadline = time.monotonic() + 120
    while (job := httpx.get(f"{base}/api/jobs/{probe['id']}").json())["status"] in ("queued", "running"):
        assert time.monotonic() < deadline
        time.sleep(0.5)
    if job["status"] == "failed" and "not available" in (job["error"] or ""):
        pytest.skip(f"the core cannot synthesise or diagnose yet: {job['error']}")
    assert job["status"] == "succeeded", f"synth job {job['status']}: {job['error']}"
    page = core_page.open("diagnose")
    page.fill("#synth-form input[name=steps]", "150")
    page.click("#synth-run")
    # a recording and its holdout are synthesised and picked, or the tab says why not
    page.wait_for_function("""() => document.querySelector('#diag-form select[name=holdout]').value !== ''
        || document.querySelector('#diag-msg').textContent !== ''""", timeout=240_000)
    assert page.inner_text("#diag-msg") == ""
    page.click("#diag-run")
    assert wait_job_end(page, "diag-job", timeout_ms=600_000) == "succeeded", page.inner_text("#diag-job") + page.inner_text("#diag-msg")
    page.wait_for_selector("#diag-verdict-text")
    report = job_result(base, latest_job(base, "diagnose")["id"])
    assert page.inner_text("#diag-verdict-text") == ("Mismatch detected" if report["mismatch_detected"] else "No significant mismatch")
    if report.get("explanation"):
        # shown in words: lift_coefficient as "lift coefficient"
        assert report["explanation"][0]["effect"].replace("_", " ") in page.inner_text("#diag-explanation-list > li:first-child")
    # the summary result may leave the arrays to report.json; the tab draws them either way
    wait_plot(page, "diag-plot-map")
    assert svg_trace_count(page, "diag-plot-map") >= 1
    wait_plot(page, "diag-plot-overlay")
    assert svg_trace_count(page, "diag-plot-overlay") >= 3
    core_page.shot("core_diagnose_1280x800")
    core_page.check()
