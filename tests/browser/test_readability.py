"""Every tab read as a newcomer would: plots with titled axes and units, tick labels that do not
run into each other at a desktop (1280 px) and a phone (420 px) width, and tables, legends and
dropdowns that use words and symbols, not the identifiers of the result JSON.

Checked on the fake job kinds of ``fake_kinds.py`` (the documented result shapes, fast), and
again on real results: ``test_screenshots_of_real_results`` starts the real server with the core's
own kinds, runs the paper's quick scenario (a simulation, a ``quick`` reproduce training, a
synthetic recording with its holdout and its diagnosis, seconds each), checks every tab the same
way and saves the screenshots README shows (``docs/screenshots/``: every tab and the diagnosis's
report.html, 1280 px wide, the whole page).
"""
from __future__ import annotations

import re

import pytest

import httpx

from test_dashboard import (DESKTOP, NARROW, ROOT, STEP_TIMEOUT_MS, Page, browser, core_server,  # noqa: F401
                            fake_server, latest_job, wait_job_end, wait_plot)

pytestmark = pytest.mark.browser

DOCS_SHOTS = ROOT / "docs" / "screenshots"
#: a y-axis title must name a unit "(deg)", noise units "σ", or be a category axis (equations)
UNIT = re.compile(r"\(([^)]*)\)|σ|equation|iteration")
#: identifiers of the result JSON: snake_case words (C_L and C_D are the engineers' own names)
IDENTIFIER = re.compile(r"\b(?!C_[LD]\b)[A-Za-z]+(?:_[A-Za-z0-9]+)+\b")

AXES_JS = """(root) => {
  const out = [];
  for (const node of root.querySelectorAll('.js-plotly-plot')) {
    if (!node.offsetParent) continue;  // not shown
    const L = node._fullLayout;
    for (const key of Object.keys(L).filter((k) => /^[xy]axis\\d*$/.test(k))) {
      const ax = L[key];
      if (ax.visible === false) continue;
      const used = node.data.some((t) => (t[key[0] + 'axis'] || key[0]) === (key[0] + key.slice(5)));
      out.push({plot: node.id, axis: key, title: (ax.title && ax.title.text) || '', used,
                type: node.data[0] && node.data[0].type});
    }
  }
  return out;
}"""

OVERLAP_JS = """(root) => {
  const hits = [];
  for (const node of root.querySelectorAll('.js-plotly-plot')) {
    if (!node.offsetParent) continue;
    const groups = {};
    for (const g of node.querySelectorAll('g.xtick, g.ytick, g[class$="tick"]')) {
      const cls = [...g.classList].find((c) => /^[xy]\\d*tick$/.test(c));
      const text = g.querySelector('text');
      if (!cls || !text || !text.textContent.trim()) continue;
      const r = text.getBoundingClientRect();
      if (r.width === 0) continue;
      (groups[cls] = groups[cls] || []).push({t: text.textContent, r});
    }
    for (const [cls, ticks] of Object.entries(groups)) {
      for (let i = 0; i < ticks.length; i++) for (let j = i + 1; j < ticks.length; j++) {
        const a = ticks[i].r, b = ticks[j].r;
        const ox = Math.min(a.right, b.right) - Math.max(a.left, b.left);
        const oy = Math.min(a.bottom, b.bottom) - Math.max(a.top, b.top);
        if (ox > 0.5 && oy > 0.5) hits.push(`${node.id} ${cls}: '${ticks[i].t}' over '${ticks[j].t}'`);
      }
    }
  }
  return hits;
}"""

WORDS_JS = """(root) => {
  const texts = [];
  const shown = (e) => e.offsetParent !== null || e.closest('svg');
  for (const e of root.querySelectorAll('table th, table td, .legendtext, .gtitle, .g-xtitle, .g-ytitle, select option, dl dt, dl dd, h2, h3')) {
    // fitted-parameter tables are read too: their rows carry the report's readable labels
    if (((e.closest('code') || e.closest('.mono')) && !e.closest('table.params')) || !shown(e)) continue;
    if (e.querySelector('table')) continue;  // a cell holding a table: its own cells are read one by one
    texts.push(e.textContent.trim());
  }
  return texts;
}"""


def _shot(page, name: str) -> None:
    """The whole page, 1280 px wide, as a palette PNG (a few hundred kB at most for README)."""
    DOCS_SHOTS.mkdir(parents=True, exist_ok=True)
    path = DOCS_SHOTS / f"{name}.png"
    page.evaluate("() => window.scrollTo(0, 0)")  # else the sticky header is drawn where the page was scrolled
    page.wait_for_timeout(200)
    page.screenshot(path=str(path), full_page=True)
    try:
        from PIL import Image
    except ImportError:
        return
    with Image.open(path) as im:
        small = im.convert("RGB").quantize(colors=96, method=Image.Quantize.MEDIANCUT)
    small.save(path, optimize=True)


#: how long a real job of the paper's quick scenario may take on a busy 2-core machine
REAL_JOB_MS = 240_000


def _run_simulate(page, job_ms: int = 90_000):
    page.click("#sim-run")
    assert wait_job_end(page, "sim-job", job_ms) == "succeeded", page.inner_text("#sim-job")
    for pid in ("sim-plot-alpha", "sim-plot-A", "sim-plot-beta", "sim-plot-HV"):
        wait_plot(page, pid)


def _run_train(page, job_ms: int = 90_000):
    assert page.locator("#repro-form input[name=quick]").is_checked()  # the quick run, seconds
    page.click("#repro-run")
    assert wait_job_end(page, "train-job", job_ms) == "succeeded", page.inner_text("#train-job")
    wait_plot(page, "train-plot-fig2")
    wait_plot(page, "train-plot-loss")


def _run_diagnose(page, job_ms: int = 90_000):
    page.click("#synth-run")
    page.wait_for_function("() => document.querySelector('#diag-form select[name=holdout]').value !== ''",
                           timeout=max(job_ms, STEP_TIMEOUT_MS))
    page.click("#diag-run")
    assert wait_job_end(page, "diag-job", job_ms) == "succeeded", page.inner_text("#diag-job")
    for pid in ("diag-plot-map", "diag-plot-overlay", "diag-plot-residual"):
        wait_plot(page, pid)
    # the one-page picture of the diagnosis, as semidae diagnose --figures writes it
    from semidae.core.diagnose.figures import figures_available
    if figures_available():
        page.wait_for_function("() => { const i = document.getElementById('diag-glance-img'); "
                               "return i && i.complete && i.naturalWidth > 1000; }", timeout=STEP_TIMEOUT_MS)


def _run_jobs(page, job_ms: int = 90_000):
    page.wait_for_timeout(500)
    if not page.locator("#jobs-table tbody tr").count():  # run alone: make a job to list
        page.click("#tab-simulate")
        _run_simulate(page, job_ms)
        page.click("#tab-jobs")
    page.wait_for_selector("#jobs-table tbody tr")


TABS = {"simulate": _run_simulate, "train": _run_train, "diagnose": _run_diagnose, "jobs": _run_jobs}


def _check_readable(page, panel: str, width: int) -> None:
    root = page.locator(f"#panel-{panel}").element_handle()
    axes = page.evaluate(AXES_JS, root)
    for a in axes:
        if not a["used"] and a["axis"] not in ("xaxis", "yaxis"):
            continue
        if a["axis"].startswith("y"):
            assert UNIT.search(a["title"]), f"{a['plot']} {a['axis']} at {width} px: y title {a['title']!r} has no unit"
        elif a["axis"] == "xaxis" or a["title"]:  # shared x axes are titled once, under the bottom row
            assert UNIT.search(a["title"]), f"{a['plot']} {a['axis']} at {width} px: x title {a['title']!r} has no unit"
    overlaps = page.evaluate(OVERLAP_JS, root)
    assert not overlaps, f"overlapping tick labels at {width} px: {overlaps}"
    words = [w for w in page.evaluate(WORDS_JS, root) if IDENTIFIER.search(w)]
    assert not words, f"internal identifiers shown at {width} px: {words}"


@pytest.mark.parametrize("tab", list(TABS))
def test_tab_reads_at_a_glance(browser, fake_server, tab):  # noqa: F811
    p = Page(browser, fake_server)
    try:
        page = p.open(tab)
        TABS[tab](page)
        page.wait_for_timeout(300)
        axes = page.evaluate(AXES_JS, page.locator(f"#panel-{tab}").element_handle())
        assert tab == "jobs" or len(axes) >= 2, "no plot drawn"
        _check_readable(page, tab, DESKTOP["width"])
        page.set_viewport_size(NARROW)
        page.wait_for_timeout(600)  # Plotly redraws on resize
        _check_readable(page, tab, NARROW["width"])
        p.check()
    finally:
        p.close()


def _check_report(browser, path, min_axes: int, shot: str | None = None) -> None:
    """A diagnosis's report.html opened from disk: every used y axis titled with a unit, no
    overlapping ticks, no internal identifiers, no script error, the one-page picture shown;
    saved as ``docs/screenshots/<shot>.png`` when ``shot`` is given."""
    ctx = browser.new_context(viewport=DESKTOP)
    try:
        page = ctx.new_page()
        errors = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(path.as_uri())
        page.wait_for_selector(".js-plotly-plot")
        page.wait_for_timeout(500)
        body = page.locator("body").element_handle()
        axes = page.evaluate(AXES_JS, body)
        assert len(axes) >= min_axes
        for a in axes:
            if a["axis"].startswith("y") and a["used"]:
                assert UNIT.search(a["title"]), a
        assert not page.evaluate(OVERLAP_JS, body)
        words = [w for w in page.evaluate(WORDS_JS, body) if IDENTIFIER.search(w)]
        assert not words, f"internal identifiers in report.html: {words}"
        assert not errors, errors
        assert page.evaluate("() => document.querySelector('img.page').naturalWidth") > 1000
        if shot:
            _shot(page, shot)
    finally:
        ctx.close()


def test_diagnosis_report_html_reads_at_a_glance(browser, tmp_path):  # noqa: F811
    """report.html of a diagnosis (the fake kind's report rendered by the real renderer)."""
    pytest.importorskip("matplotlib")
    import fake_kinds
    from semidae.core.diagnose.report import render_html

    report = fake_kinds.diagnose({}, str(tmp_path), lambda *a: None)  # writes diagnosis.png too
    (tmp_path / "report.html").write_text(render_html(report, "diagnosis.png"), encoding="utf-8")
    _check_report(browser, tmp_path / "report.html", 8)


def _report_page(browser, base: str, folder) -> None:
    """The latest diagnosis's own report.html and one-page picture, as the service wrote them,
    checked like the stand-in's and saved as README's screenshot."""
    job = latest_job(base, "diagnose")
    names = set(job["files"])
    assert {"report.html", "diagnosis.png"} <= names, names
    for name in ("report.html", "diagnosis.png"):
        r = httpx.get(f"{base}/api/jobs/{job['id']}/files/{name}")
        assert r.status_code == 200, (name, r.text[:200])
        (folder / name).write_bytes(r.content)
    _check_report(browser, folder / "report.html", 4, shot="report")


@pytest.mark.slow
def test_screenshots_of_real_results(browser, core_server, tmp_path):  # noqa: F811
    """README's screenshots from real results: the real server and core kinds, the paper's quick
    scenario run for real in the order a newcomer would (simulate, a quick training, a synthetic
    recording with its holdout diagnosed, the jobs list), each tab checked for readability at
    1280 and 420 px, then saved (1280 px); then the diagnosis's report.html."""
    p = Page(browser, core_server)
    try:
        for tab in ("simulate", "train", "diagnose", "jobs"):
            page = p.open(tab)
            page.set_viewport_size(DESKTOP)
            TABS[tab](page, REAL_JOB_MS)
            page.wait_for_timeout(500)
            axes = page.evaluate(AXES_JS, page.locator(f"#panel-{tab}").element_handle())
            assert tab == "jobs" or len(axes) >= 2, "no plot drawn"
            _check_readable(page, tab, DESKTOP["width"])
            _shot(page, tab)
            page.set_viewport_size(NARROW)
            page.wait_for_timeout(600)
            _check_readable(page, tab, NARROW["width"])
        p.check()
    finally:
        p.close()
    _report_page(browser, core_server, tmp_path)
