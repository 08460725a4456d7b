// Train / Reproduce tab: launch the paper's experiment (`reproduce`) or a training on uploaded
// recordings (`train`); draw the training curve live from the job's loss events; then the paper's
// Fig. 2 (α, A recorded against the model, β, |error of A|) and the MSE/RMSE table beside the
// paper's numbers.

import { api, jobResult, submitJob, followJob, isSuccess, jobFileUrl } from "./api.js";
import { $, el, showMsg, errorText, renderJobLine, formValues, intOr, fmt, selectedValues,
  filesList, jobFailureText } from "./ui.js";
import { draw, purge, baseLayout, axis, line, COLORS, isNumArray } from "./plots.js";
import { noteJob } from "./jobs.js";

let current = null;
let runs = [];          // [{train: {x, y}, validation: {x, y}}], a new run when iterations restart
let drawPending = false;

const SETS = ["train", "validation", "test"];
const MODEL_ROWS = [
  ["semi_empirical_5", "semi-empirical, 1–5–1 (paper's protocol)"],
  ["semi_empirical_best", "semi-empirical, size chosen by validation"],
  ["nominal", "nominal model, untrained"],
  ["narx", "NARX (black box)"],
];

// ---------- live training curve ----------

function resetCurve() {
  runs = [];
  purge("train-plot-loss");
}

function addLossPoint(ev) {
  const it = Number(ev.iteration);
  let run = runs[runs.length - 1];
  if (!run || (Number.isFinite(it) && run.train.x.length && it <= run.train.x[run.train.x.length - 1])) {
    run = { train: { x: [], y: [] }, validation: { x: [], y: [] } };
    runs.push(run);
  }
  const x = Number.isFinite(it) ? it : run.train.x.length;
  const tr = ev.train ?? ev.train_rmse_deg ?? ev.loss;
  const va = ev.validation ?? ev.validation_rmse_deg ?? ev.val;
  if (tr !== undefined && tr !== null) { run.train.x.push(x); run.train.y.push(Number(tr)); }
  if (va !== undefined && va !== null) { run.validation.x.push(x); run.validation.y.push(Number(va)); }
  scheduleCurve();
}

function scheduleCurve() {
  if (drawPending) return;
  drawPending = true;
  requestAnimationFrame(() => { drawPending = false; drawCurve(); });
}

function drawCurve(yTitle = "error (train, validation)") {
  const traces = [];
  runs.forEach((run, i) => {
    const suffix = runs.length > 1 ? ` (run ${i + 1})` : "";
    const dash = i % 2 ? "dot" : "solid";
    if (run.train.x.length) traces.push(line(run.train.x, run.train.y, `train${suffix}`, COLORS.train, { mode: "lines+markers", line: { dash }, marker: { size: 4 } }));
    if (run.validation.x.length) traces.push(line(run.validation.x, run.validation.y, `validation${suffix}`, COLORS.validation, { mode: "lines+markers", line: { dash }, marker: { size: 4 } }));
  });
  if (!traces.length) return;
  $("train-empty").hidden = true;
  const allPositive = traces.every((t) => t.y.every((v) => v > 0));
  draw("train-plot-loss", traces, baseLayout("Training curve", {
    xaxis: axis("iteration"), yaxis: axis(yTitle, { type: allPositive ? "log" : "linear", exponentformat: "power" }),
    hovermode: "closest",
  }));
}

function curveFromHistory(history) {
  if (!Array.isArray(history) || !history.length) return false;
  runs = [];
  for (const h of history) {
    addLossPoint({ iteration: h.iteration, train: h.train_rmse_deg ?? h.train, validation: h.validation_rmse_deg ?? h.validation });
  }
  drawCurve("RMSE of A (deg)");
  return true;
}

// ---------- Fig. 2 ----------

export function drawFig2(plots, title) {
  if (!plots || !isNumArray(plots.t)) return;
  const t = plots.t;
  const traces = [];
  const rows = [];
  if (isNumArray(plots.alpha_deg)) {
    rows.push("α (deg)");
    traces.push(line(t, plots.alpha_deg, "α", COLORS.alpha, { showlegend: false, line: { shape: "hv" }, yaxis: `y${rows.length === 1 ? "" : rows.length}` }));
  }
  if (isNumArray(plots.A_recorded_deg) || isNumArray(plots.A_model_deg)) {
    rows.push("A (deg)");
    const ya = `y${rows.length === 1 ? "" : rows.length}`;
    if (isNumArray(plots.A_recorded_deg)) traces.push(line(t, plots.A_recorded_deg, "A recorded", COLORS.recorded, { yaxis: ya }));
    if (isNumArray(plots.A_model_deg)) traces.push(line(t, plots.A_model_deg, "A model", COLORS.model, { yaxis: ya, line: { dash: "dash" } }));
  }
  if (isNumArray(plots.beta_deg)) {
    rows.push("β (deg)");
    traces.push(line(t, plots.beta_deg, "β", COLORS.beta, { showlegend: false, yaxis: `y${rows.length === 1 ? "" : rows.length}` }));
  }
  let err = plots.error_deg;
  if (!isNumArray(err) && isNumArray(plots.A_recorded_deg) && isNumArray(plots.A_model_deg)) {
    err = plots.A_model_deg.map((m, i) => Number(m) - Number(plots.A_recorded_deg[i]));
  }
  if (isNumArray(err)) {
    rows.push("|error of A| (deg)");
    traces.push(line(t, err.map((e) => Math.abs(Number(e))), "|A model − A recorded|", COLORS.error,
      { showlegend: false, yaxis: `y${rows.length === 1 ? "" : rows.length}` }));
  }
  if (!rows.length) return;
  const n = rows.length;
  const gap = 0.06;
  const h = (1 - gap * (n - 1)) / n;
  const layout = baseLayout(title || "The paper's Fig. 2", {
    height: Math.max(380, 170 * n),
    margin: { l: 72, r: 16, t: 58, b: 44 },
    xaxis: axis("t (s)", { anchor: `y${n === 1 ? "" : n}` }),
  });
  rows.forEach((title, i) => {
    const key = i === 0 ? "yaxis" : `yaxis${i + 1}`;
    const top = 1 - i * (h + gap);
    layout[key] = axis(title, { domain: [Math.max(0, top - h), top], exponentformat: "power" });
  });
  // every trace shares the x axis; only the bottom row shows its tick labels
  draw("train-plot-fig2", traces, layout);
}

// ---------- error table ----------

function metricPair(entry) {
  if (entry === null || entry === undefined) return null;
  if (typeof entry === "number") return { rmse: entry, mse: entry * entry, derived: true };
  if (typeof entry === "object") {
    const rmse = entry.rmse_deg ?? entry.rmse;
    const mse = entry.mse_deg2 ?? entry.mse;
    if (rmse === undefined && mse === undefined) return null;
    return { rmse: rmse ?? (mse !== undefined ? Math.sqrt(mse) : undefined), mse: mse ?? (rmse !== undefined ? rmse * rmse : undefined) };
  }
  return null;
}

function metricsTable(rows, note) {
  const head = el("tr", {}, el("th", { rowspan: "2" }, "model"),
    SETS.map((s) => el("th", { colspan: "2", class: "center" }, s)));
  const sub = el("tr", {}, SETS.map(() => [el("th", {}, "MSE (deg²)"), el("th", {}, "RMSE (deg)")]));
  const body = rows.map(([label, metrics, cls]) => el("tr", { class: cls || "" }, el("th", { class: "rowhead" }, label),
    SETS.map((s) => {
      const m = metricPair(metrics ? metrics[s] : undefined);
      if (!m) return [el("td", {}, "—"), el("td", {}, "—")];
      return [el("td", { class: "num" }, fmt(m.mse, 5) + (m.derived ? "*" : "")), el("td", { class: "num" }, fmt(m.rmse, 5))];
    })));
  const box = $("train-metrics");
  box.replaceChildren(el("h3", {}, "Errors of A"),
    el("div", { class: "table-wrap" }, el("table", { class: "metrics", id: "metrics-table" }, el("thead", {}, head, sub), el("tbody", {}, body))));
  if (note) box.append(el("p", { class: "hint" }, note));
  box.hidden = false;
}

function renderReproduce(jobId, result) {
  const rows = [];
  if (result.paper) rows.push(["paper (reported)", result.paper, "paper-row"]);
  for (const [key, label] of MODEL_ROWS) {
    if (result[key]) {
      const hidden = result[key].hidden ?? result[key].hidden_units;
      rows.push([hidden !== undefined ? `${label} (${hidden} hidden)` : label, result[key]]);
    }
  }
  for (const [key, val] of Object.entries(result)) {
    if (rows.some((r) => r[1] === val) || key === "paper" || !val || typeof val !== "object") continue;
    if (SETS.some((s) => metricPair(val[s]))) rows.push([key.replaceAll("_", " "), val]);
  }
  metricsTable(rows, "The paper states no units; its numbers are read as RMSE of A in degrees (SPEC.md), so * marks MSE derived as their square.");
  drawFig2(result.plots, "The paper's Fig. 2 on the test set");
  if (!curveFromHistory(result.history) && !runs.length) drawCurve();
}

function renderTrain(jobId, result) {
  const metrics = result.metrics || {};
  metricsTable([["trained model", metrics]]);
  drawFig2(result.plots, "Fig. 2 on the training data");
  curveFromHistory(result.history);
}

export async function showTrainJob(job) {
  const result = await jobResult(job.id);
  if (!current || current.id !== job.id) {
    // opened from the Jobs tab: forget what the tab showed before
    if (current) current.stop();
    current = null;
    clearResults();
  }
  $("train-empty").hidden = true;
  if (job.kind === "reproduce") renderReproduce(job.id, result);
  else renderTrain(job.id, result);
  filesList("train-files", job.id, result.files, jobFileUrl);
}

function clearResults() {
  resetCurve();
  $("train-metrics").hidden = true;
  $("train-files").hidden = true;
  purge("train-plot-fig2");
}

/** Follow a train/reproduce job (just submitted, or opened from the Jobs tab): live curve, then results. */
export async function followTraining(job) {
  if (current) current.stop();
  showMsg("train-msg", "");
  clearResults();
  renderJobLine("train-job", { status: "queued", progress: 0, ...job });
  current = followJob(job.id, {
    onJob: (j) => renderJobLine("train-job", j),
    onEvent: (ev) => { if (ev.type === "loss") addLossPoint(ev); },
  });
  const done = await current.promise;
  if (done.detached) return;
  renderJobLine("train-job", done);
  if (isSuccess(done.status)) await showTrainJob(done);
  else showMsg("train-msg", jobFailureText(done.kind || job.kind, done));
}

async function launch(kind, params, button) {
  showMsg("train-msg", "");
  button.disabled = true;
  renderJobLine("train-job", null);
  try {
    const sub = await submitJob(kind, params);
    noteJob(sub);
    await followTraining({ kind, ...sub });
  } catch (err) {
    showMsg("train-msg", errorText(err));
  } finally {
    button.disabled = false;
  }
}

export function initTrain() {
  $("repro-form").addEventListener("submit", (ev) => {
    ev.preventDefault();
    const form = ev.currentTarget;
    const params = { quick: form.elements.quick.checked, seed: intOr(form.elements.seed.value, 0) };
    launch("reproduce", params, $("repro-run"));
  });
  $("train-form").addEventListener("submit", (ev) => {
    ev.preventDefault();
    const form = ev.currentTarget;
    const v = formValues(form);
    const recordings = selectedValues(form.elements.recordings);
    if (!recordings.length) {
      showMsg("train-msg", "recordings: choose at least one training recording (upload a CSV first)");
      return;
    }
    const observe = Array.from(form.querySelectorAll('input[name="observe"]:checked')).map((i) => i.value);
    if (!observe.length) { showMsg("train-msg", "observe: tick at least one observed channel"); return; }
    const params = {
      recordings, module: v.module || "lift_coefficient", hidden: intOr(v.hidden, 5), observe,
      max_iterations: intOr(v.max_iterations, 30), seed: intOr(v.seed, 0),
    };
    if (v.validation) params.validation = v.validation;
    launch("train", params, $("train-run"));
  });
}
