"""The dashboard on each example model file (examples/cascaded_tanks, pendulum, aircraft): upload
the file through the page, upload a recording of it, simulate on the recording and train from
it, with forms built from the model and plots labelled with its names and units. Headless
system Chromium, the real app under uvicorn with the core's kinds (network closed: loopback
only). Screenshots go to docs/screenshots/model_<example>_{simulate,train}.png.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

from test_dashboard import (NARROW, ROOT, Page, browser, core_server, job_result, latest_job,  # noqa: E402,F401
                            plot_traces, svg_trace_count, wait_job_end, wait_plot)
from test_readability import AXES_JS, OVERLAP_JS, UNIT, _shot  # noqa: E402

import httpx  # noqa: E402

pytestmark = pytest.mark.browser


def _tanks(fm, rng):
    u = np.repeat(rng.uniform(2.0, 8.0, 12), 10)[:101]
    fm.model.set_constant("k4", 0.035)
    return {"u_V": u}, u[:, None], {"y_V": 0.05}


def _pendulum(fm, rng):
    force = np.repeat(rng.uniform(-2.0, 2.0, 6), 20)[:101]
    fm.model.set_constant("g", 9.5)
    return {"force_N": force}, force[:, None], {"angle_deg": 0.1, "rod_force_N": 0.01}


def _aircraft(fm, rng):
    elevator = 1.35 + np.repeat(rng.uniform(-2.5, 2.5, 11), 20)[:201]
    return {"elevator_deg": elevator}, np.radians(elevator)[:, None], {"alpha_deg": 0.05, "q_degps": 0.1}


#: example -> (model file, recording maker, what to train: ("slot"|"constant", name), plot titles expected)
EXAMPLES = {
    "cascaded_tanks": ("examples/cascaded_tanks/tanks.toml", _tanks, ("slot", "upper_outflow"),
                       ["Inputs: u (V)", "States: x1, x2 (V)", "Outputs: y (V)"]),
    "pendulum": ("examples/pendulum/pendulum.toml", _pendulum, ("constant", "g"),
                 ["Inputs: force (N)", "States: px, py (m)", "Algebraic variables: lam (1/s^2)", "Outputs: angle (deg)"]),
    "aircraft": ("examples/aircraft/aircraft.toml", _aircraft, ("slot", "pitching_moment"),
                 ["Inputs: elevator (deg)", "States: alpha, theta (deg)", "States: q (deg/s)"]),
}


def _recording(name: str, path: Path) -> Path:
    """A noisy recording of the example's truth (one constant changed or, for the aircraft, as filed)."""
    from semidae.core.data.recordings import model_schema, write_recording
    from semidae.core.flayer.simulate import simulate
    from semidae.core.models.model_builder import load_model

    file, make, _, _ = EXAMPLES[name]
    fm = load_model(ROOT / file)
    rng = np.random.default_rng(7)
    controls, u, sigma = make(fm, rng)
    tr = simulate(fm.model, u[None], fm.setup.y0, h=fm.setup.dt_s, form=fm.setup.form,
                  z0_guess=fm.setup.z0_guess[None] if fm.model.n_z else None)
    cols = tr.columns(0)
    rec = dict(controls)
    rec.update({c: cols[c] + rng.normal(0.0, s, len(cols["t"])) for c, s in sigma.items()})
    write_recording(path, cols["t"], rec, precision=None, schema=model_schema(fm.model, fm.sigma, bounds=False))
    return path


def _recorded_columns(csv: Path) -> list[str]:
    return csv.read_text().splitlines()[0].split(",")


def _readable(page, panel: str) -> None:
    """Every used axis names its unit and no tick labels collide, at the page's current width."""
    root = page.locator(f"#panel-{panel}").element_handle()
    axes = [a for a in page.evaluate(AXES_JS, root) if a["used"] or a["axis"] in ("xaxis", "yaxis")]
    assert axes, "no plot drawn"
    for a in axes:
        if a["axis"].startswith("y") or a["axis"] == "xaxis" or a["title"]:
            assert UNIT.search(a["title"]), f"{a['plot']} {a['axis']}: title {a['title']!r} names no unit"
    assert not page.evaluate(OVERLAP_JS, root)


def _read_at_both_widths(page, panel: str) -> None:
    _readable(page, panel)
    width = page.viewport_size
    page.set_viewport_size(NARROW)
    page.wait_for_timeout(600)  # Plotly redraws on resize
    _readable(page, panel)
    page.set_viewport_size(width)
    page.wait_for_timeout(600)


def _axis_titles(page, plot_id: str) -> list[str]:
    return page.evaluate("""(id) => { const L = document.getElementById(id)._fullLayout;
        return Object.keys(L).filter((k) => /^yaxis\\d*$/.test(k)).sort().map((k) => L[k].title.text); }""", plot_id)


@pytest.mark.parametrize("name", list(EXAMPLES))
def test_example_model_simulate_and_train_views(browser, core_server, tmp_path, name):  # noqa: F811
    server = core_server
    file, _, (what, trained), titles = EXAMPLES[name]
    p = Page(browser, server)
    try:
        page = p.open("simulate")
        page.wait_for_selector("#sim-model option[value='reentry']", state="attached")
        page.set_input_files("#model-upload", str(ROOT / file))
        page.wait_for_selector("body[data-model-kind='file']")
        model_id = page.eval_on_selector("#sim-model", "s => s.value")
        assert httpx.get(f"{server}/api/models/{model_id}").json()["summary"]["name"] in (name, "aircraft_longitudinal")
        # the forms come from the model: its controls in the legend, no vehicle parts showing
        legend = page.inner_text("#sim-controls-legend")
        assert legend.startswith("Controls: ") and "α" not in legend
        assert page.is_hidden("#repro-form")
        csv = _recording(name, tmp_path / f"{name}.csv")
        page.select_option("#sim-form select[name=source]", "recording")
        before = page.eval_on_selector("#sim-form select[name=recording]", "s => s.value")
        page.set_input_files("#sim-form input.upload-input", str(csv))
        try:
            page.wait_for_function("(old) => { const v = document.querySelector('#sim-form select[name=recording]').value;"
                                   " return v !== '' && v !== old; }", arg=before, timeout=20_000)
        except Exception:
            raise AssertionError(f"upload: {page.inner_text('#sim-msg')!r} {p.errors}") from None
        page.click("#sim-run")
        assert wait_job_end(page, "sim-job", timeout_ms=180_000) == "succeeded", page.inner_text("#sim-job")
        wait_plot(page, "sim-model-plots-0")
        shown = page.eval_on_selector_all("#sim-model-plots .plot", "ns => ns.map((n) => n._fullLayout.title.text)")
        for title in titles:
            assert title in shown, (title, shown)
        job = latest_job(server, "simulate")
        result = job_result(server, job["id"])
        for i in range(len(shown)):
            assert svg_trace_count(page, f"sim-model-plots-{i}") >= 1
        # the plotted outputs are the job's numbers
        first_output = [c for c, v in result["channels"].items() if v["kind"] in ("output", "state")][0]
        traces = {t["name"]: t for i in range(len(shown)) for t in plot_traces(page, f"sim-model-plots-{i}")}
        label = result["channels"][first_output]["name"]
        trace = traces.get(f"{label} model") or traces[label]
        assert trace["last"] == pytest.approx(result["columns"][first_output][-1], rel=1e-9)
        _read_at_both_widths(page, "simulate")
        _shot(page, f"model_{name}_simulate")

        page.click("#tab-train")
        page.select_option("#train-form select[name=recordings]", [page.eval_on_selector(
            "#sim-form select[name=recording]", "s => s.value")])
        for box in page.query_selector_all("#train-form input[name=slot]:checked"):
            box.uncheck()
        page.check(f"#train-form input[name={what}][value={trained}]")
        # the observed-channel boxes are matched to the chosen recording: a channel it lacks is
        # unticked and disabled, the ones it holds keep the model's default ticks
        recorded = set(_recorded_columns(csv))
        boxes = page.query_selector_all("#train-form input[name=observe_file]")
        for box in boxes:
            held = box.get_attribute("value") in recorded
            assert box.is_enabled() == held, (box.get_attribute("value"), recorded)
            assert held or not box.is_checked()
        ticked = {b.get_attribute("value") for b in boxes if b.is_checked()}
        assert ticked and ticked <= recorded, (ticked, recorded)
        page.fill("#train-form input[name=max_iterations]", "3")
        page.click("#train-run")
        status = wait_job_end(page, "train-job", timeout_ms=300_000)
        assert status == "succeeded", page.inner_text("#train-job") + page.inner_text("#train-msg")
        wait_plot(page, "train-plot-fig2")
        job = latest_job(server, "train")
        assert job["params"]["model"] == model_id
        assert (job["params"]["module"] if what == "slot" else job["params"]["constants"]) == [trained]
        res = job_result(server, job["id"])
        rows = _axis_titles(page, "train-plot-fig2")
        for c in res["observe"]:
            info = res["channels"][c]
            unit = f" ({info['unit'] if info['unit'] not in ('', '1') else '–'})"
            assert f"{info['name']}{unit}" in rows and f"error of {info['name']}{unit}" in rows, rows
        assert page.locator("#metrics-table tbody tr").count() == len(res["observe"])
        notes = page.inner_text("#train-metrics")
        assert "Extrapolation:" in notes
        if what == "constant":
            assert f"{trained} = " in notes
        _read_at_both_widths(page, "train")
        _shot(page, f"model_{name}_train")
        p.check()
    finally:
        p.close()
