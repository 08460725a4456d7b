// Simulate tab: choose α (a generated signal or a recording), run a `simulate` job, plot
// α(t), A(t), β(t), H(t) and V(t) from the job's result columns.

import { api, jobResult, submitJob, followJob, isSuccess, jobFileUrl } from "./api.js";
import { $, el, showMsg, errorText, renderJobLine, formValues, intOr, floatOr, fmt, jobFailureText, rememberJob } from "./ui.js";
import { draw, baseLayout, axis, line, COLORS, isNumArray, first } from "./plots.js";
import { noteJob } from "./jobs.js";
import { isFileModel, currentModel } from "./models.js";
import { drawModelRun } from "./modelplots.js";

let current = null;

function paramsFromForm(form) {
  const v = formValues(form);
  const params = {
    steps: intOr(v.steps, undefined),
    dt: floatOr(v.dt, undefined),
    stages: intOr(v.stages, undefined),
    reduction: v.reduction || undefined,
  };
  if (v.model) params.model = v.model;
  if (isFileModel()) {
    // a model file integrates in its own form; the reduction is a choice only with constraints
    if (currentModel().summary.index !== "index2") delete params.reduction;
    const alternatives = Array.from(form.querySelectorAll('input[name="alternative"]:checked')).map((i) => i.value);
    if (alternatives.length) params.alternatives = alternatives;
  }
  if (v.source === "recording") {
    if (!v.recording) throw new Error("recording: choose a stored recording or upload a CSV first");
    params.recording = v.recording;
    // The recording fixes the control sequence and its length.
    delete params.steps;
    delete params.dt;
  } else {
    params.signal = { kind: v.source, seed: intOr(v.seed, undefined) };
  }
  return params;
}

function syncSource() {
  const form = $("sim-form");
  const rec = form.elements.source.value === "recording";
  for (const n of form.querySelectorAll(".rec-only")) n.hidden = !rec;
  for (const n of form.querySelectorAll(".sig-only")) n.hidden = rec;
  form.elements.steps.disabled = rec;
  form.elements.dt.disabled = rec;
}

/**
 * recorded: the columns of the recording that drove the simulation (if any); its channels are
 * drawn as markers beside the simulated ones, so a model-data mismatch shows at once.
 */
export function renderSimulation(jobId, result, recorded = null) {
  const cols = first((result && result.columns) || {}) || {};
  const t = cols.t || [];
  if (!isNumArray(t)) {
    showMsg("sim-msg", "the result holds no time column `t` to plot");
    return;
  }
  $("sim-empty").hidden = true;
  if (result.channels) {  // a model file's run: its own names and units
    drawModelRun("sim-model-plots", result, recorded);
    renderSummary(jobId, result, t);
    return;
  }
  const xa = axis("t (s)");
  const plot = (id, title, traces, yTitle, extra = {}) =>
    draw(id, traces, baseLayout(title, { xaxis: xa, yaxis: axis(yTitle), showlegend: traces.length > 1,
      ...(traces.length > 1 ? {} : { margin: { l: 64, r: 16, t: 38, b: 44 } }), ...extra }));

  if (isNumArray(cols.alpha_deg)) {
    plot("sim-plot-alpha", "Angle of attack α(t)",
      [line(t, cols.alpha_deg, "α", COLORS.alpha, { line: { shape: "hv" } })], "α (deg)");
  }
  const rec = recorded && isNumArray(recorded.t) ? recorded : null;
  const withRecorded = (traces, key, scale = 1, extra = {}) => {
    if (rec && isNumArray(rec[key])) {
      const label = { A_deg: "A", beta_deg: "β", V_mps: "V (m/s)", H_m: "H (km)" }[key] || key;
      traces.unshift(line(rec.t, rec[key].map((v) => (v === null ? null : v * scale)), `${label} recorded`, COLORS.recorded,
        { mode: "markers", marker: { size: 3, color: COLORS.recorded }, ...extra }));
    }
    return traces;
  };
  if (isNumArray(cols.A_deg)) {
    plot("sim-plot-A", "Azimuth A(t)", withRecorded([line(t, cols.A_deg, rec ? "A simulated" : "A", COLORS.model)], "A_deg"), "A (deg)");
  }
  if (isNumArray(cols.beta_deg)) {
    plot("sim-plot-beta", "Bank angle β(t)", withRecorded([line(t, cols.beta_deg, rec ? "β simulated" : "β", COLORS.beta)], "beta_deg"), "β (deg)");
  }
  const hv = [];
  if (isNumArray(cols.H_m)) hv.push(line(t, cols.H_m.map((h) => h / 1000), "H (km)", COLORS.H));
  if (isNumArray(cols.V_mps)) hv.push(line(t, cols.V_mps, "V (m/s)", COLORS.V, { yaxis: "y2" }));
  withRecorded(hv, "V_mps", 1, { yaxis: "y2" });
  withRecorded(hv, "H_m", 1e-3);
  if (hv.length) {
    plot("sim-plot-HV", "Altitude H(t) and velocity V(t)", hv, "H (km)", {
      yaxis: axis("H (km)", { tickfont: { color: COLORS.H } }),
      yaxis2: axis("V (m/s)", { overlaying: "y", side: "right", showgrid: false, tickfont: { color: COLORS.V } }),
      margin: { l: 64, r: 64, t: 58, b: 44 },
    });
  }

  renderSummary(jobId, result, t);
}

function renderSummary(jobId, result, t) {
  const summary = $("sim-summary");
  summary.replaceChildren();
  const facts = [];
  result = { ...result, beta0_deg: first(result.beta0_deg) };
  if (result.beta0_deg !== undefined) facts.push(["β0 consistent", `${fmt(result.beta0_deg, 6)}°`]);
  if (result.beta0_paper_deg !== undefined) facts.push(["β0 in the paper", `${fmt(result.beta0_paper_deg, 6)}°`]);
  if (result.beta0_deg !== undefined && result.beta0_paper_deg !== undefined) {
    facts.push(["difference", `${fmt(Number(result.beta0_deg) - Number(result.beta0_paper_deg), 4)}°`]);
  }
  if (result.model) facts.push(["model", String(result.model)]);
  if (result.source) facts.push([result.channels ? "controls from" : "α from", String(result.source)]);
  if (Array.isArray(result.alternatives) && result.alternatives.length) facts.push(["alternatives", result.alternatives.join(", ")]);
  if (result.stages !== undefined || result.reduction) {
    const form = { index2: "index 2", baumgarte: "0 = 2g′ + g", index1: "index 1", ode: "ODE" }[result.reduction] || "?";
    facts.push(["integrator", `Radau IIA, ${result.stages ?? "?"} stage(s), ${form}`]);
  }
  if (Array.isArray(result.extrapolation) && result.extrapolation.length) {
    facts.push(["extrapolation", result.extrapolation.map((f) => `${f.slot}(${f.input}) leaves [${fmt(f.visited_low, 4)}, ${fmt(f.visited_high, 4)}] at t = ${fmt(f.first_time_s, 5)} s`).join("; ")]);
  }
  facts.push(["samples", String(t.length)]);
  facts.push(["span", `${fmt(t[0], 6)} – ${fmt(t[t.length - 1], 6)} s`]);
  summary.append(el("div", { class: "chips" }, facts.map(([k, v]) => el("div", { class: "chip" }, el("span", { class: "k" }, k), el("span", { class: "v" }, v)))));
  const files = Array.isArray(result.files) ? result.files : [];
  if (files.length) {
    summary.append(el("div", { class: "filelinks" }, "Download: ",
      files.map((n) => el("a", { href: jobFileUrl(jobId, n), target: "_blank", rel: "noopener" }, n))));
  }
  summary.hidden = false;
}

export async function showSimulationJob(jobId, params = null) {
  rememberJob("simulate", jobId);
  const result = await jobResult(jobId);
  let recorded = null;
  const recId = params && typeof params.recording === "string" ? params.recording : null;
  if (recId) {
    try {
      const rec = await api(`/api/recordings/${encodeURIComponent(recId)}`);
      recorded = rec && (rec.data || rec.columns);
    } catch (_) { /* the recording was deleted: draw the simulation alone */ }
  }
  renderSimulation(jobId, result, recorded && !Array.isArray(recorded) ? recorded : null);
}

/** Follow a simulate job (just submitted, or opened from the Jobs tab) and draw its result. */
export async function followSimulation(job) {
  if (current) current.stop();
  rememberJob("simulate", job.id);
  showMsg("sim-msg", "");
  renderJobLine("sim-job", { kind: "simulate", status: "queued", progress: 0, ...job });
  current = followJob(job.id, { onJob: (j) => renderJobLine("sim-job", j) });
  const done = await current.promise;
  if (done.detached) return;
  if (isSuccess(done.status)) await showSimulationJob(done.id, done.params || job.params);
  else showMsg("sim-msg", jobFailureText("simulation", done));
}

async function run(ev) {
  ev.preventDefault();
  const form = $("sim-form");
  showMsg("sim-msg", "");
  let params;
  try { params = paramsFromForm(form); } catch (err) { showMsg("sim-msg", errorText(err)); return; }
  const button = $("sim-run");
  button.disabled = true;
  renderJobLine("sim-job", null);
  try {
    const sub = await submitJob("simulate", params);
    noteJob(sub);
    await followSimulation(sub);
  } catch (err) {
    showMsg("sim-msg", errorText(err));
  } finally {
    button.disabled = false;
  }
}

export function initSimulate() {
  const form = $("sim-form");
  form.addEventListener("submit", run);
  form.elements.source.addEventListener("change", syncSource);
  syncSource();
}
