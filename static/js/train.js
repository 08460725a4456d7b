// Train / Reproduce tab: launch the paper's experiment (`reproduce`) or a training on uploaded
// recordings (`train`); draw the training curve live from the job's loss events; then the paper's
// Fig. 2 (α, A recorded against the model, β, |error of A|) and the MSE/RMSE table beside the
// paper's numbers.

import { jobResult, submitJob, followJob, isSuccess, jobFileUrl } from "./api.js";
import { $, el, showMsg, errorText, renderJobLine, formValues, intOr, fmt, selectedValues,
  filesList, jobFailureText, rememberJob } from "./ui.js";
import { draw, purge, baseLayout, axis, line, COLORS, isNumArray, pickSeries } from "./plots.js";
import { noteJob } from "./jobs.js";
import { isFileModel } from "./models.js";
import { drawModelFit } from "./modelplots.js";
import { registerChannels } from "./labels.js";
import { armLabel, armShort, candidateLabel, ratioLabel, channelSymbol, channelUnit, channelLabel } from "./labels.js";

let current = null;
let runs = [];          // [{train: {x, y}, validation: {x, y}}], a new run when iterations restart
let drawPending = false;

const SETS = ["train", "validation", "test"];
const MODEL_ROWS = ["semi_empirical_5", "semi_empirical_best", "semi_empirical_shape_paper_data", "nominal", "narx"];

// ---------- live training curve ----------

function resetCurve() {
  runs = [];
  purge("train-plot-loss");
}

const RUN_COLORS = ["#1971c2", "#2b8a3e", "#ae3ec9", "#e8590c", "#0c8599", "#c92a2a", "#5c940d", "#862e9c"];

function addLossPoint(ev, redraw = true) {
  const it = Number(ev.iteration);
  // the experiment trains several arms one after the other; each is its own pair of curves
  const label = ev.arm ?? ev.model ?? ev.phase ?? ev.run ?? null;
  let run = label !== null ? runs.find((r) => r.label === String(label)) : runs[runs.length - 1];
  const restarted = run && label === null && Number.isFinite(it) && run.train.x.length && it <= run.train.x[run.train.x.length - 1];
  if (!run || restarted) {
    run = { label: label === null ? null : String(label), train: { x: [], y: [] }, validation: { x: [], y: [] } };
    runs.push(run);
  }
  const x = Number.isFinite(it) ? it : run.train.x.length;
  const tr = ev.train ?? ev.train_rmse_deg ?? ev.train_rmse ?? ev.loss;
  const va = ev.validation ?? ev.validation_rmse_deg ?? ev.validation_rmse ?? ev.val;
  if (tr !== undefined && tr !== null && Number.isFinite(Number(tr))) { run.train.x.push(x); run.train.y.push(Number(tr)); }
  if (va !== undefined && va !== null && Number.isFinite(Number(va))) { run.validation.x.push(x); run.validation.y.push(Number(va)); }
  if (redraw) scheduleCurve();
}

function scheduleCurve() {
  if (drawPending) return;
  drawPending = true;
  requestAnimationFrame(() => { drawPending = false; drawCurve(); });
}

function drawCurve(yTitle = "RMSE (train, validation)") {
  const traces = [];
  runs.forEach((run, i) => {
    const prefix = run.label ? `${armShort(run.label)}, ` : runs.length > 1 ? `run ${i + 1}, ` : "";
    const color = runs.length > 1 ? RUN_COLORS[i % RUN_COLORS.length] : null;
    const style = (base) => ({ mode: "lines+markers", marker: { size: 4 }, line: base });
    if (run.train.x.length) {
      traces.push(line(run.train.x, run.train.y, `${prefix}train`, color || COLORS.train, style({ dash: "solid" })));
    }
    if (run.validation.x.length) {
      traces.push(line(run.validation.x, run.validation.y, `${prefix}validation`, color || COLORS.validation, style({ dash: color ? "dash" : "solid" })));
    }
  });
  if (!traces.length) return;
  $("train-empty").hidden = true;
  const allPositive = traces.every((t) => t.y.every((v) => v > 0));
  const maxIt = Math.max(1, ...traces.map((t) => Math.max(...t.x)));
  draw("train-plot-loss", traces, baseLayout("Training curve", {
    xaxis: axis("LM iteration", { dtick: Math.max(1, Math.ceil(maxIt / 10)) }),
    yaxis: axis(yTitle, allPositive ? logTicks(traces.flatMap((t) => t.y)) : { type: "linear" }),
    hovermode: "closest",
  }));
}

/**
 * A log axis whose labels cannot collide: one label per decade (10⁻³, 10⁻²) when the data span two
 * decades or more, else a few labels at 1-2-5 values (Plotly's default labels every digit, 2 … 9,
 * beside the power of ten and they overlap on a small plot).
 */
function logTicks(values) {
  const pos = values.filter((v) => v > 0);
  const lo = Math.log10(Math.min(...pos));
  const hi = Math.log10(Math.max(...pos));
  if (hi - lo >= 2) return { type: "log", dtick: hi - lo > 6 ? 2 : 1, exponentformat: "power", minor: { ticks: "outside", dtick: "D1" } };
  // under two decades: a few 1-2-5 (else 1…9) values inside the data range, as 5e-4, 1e-3, 2e-3
  const inside = (mantissas) => {
    const vals = [];
    for (let d = Math.floor(lo); d <= Math.ceil(hi); d++) {
      for (const m of mantissas) { const v = m * 10 ** d; if (Math.log10(v) >= lo - 0.02 && Math.log10(v) <= hi + 0.02) vals.push(v); }
    }
    return vals;
  };
  let vals = inside([1, 2, 5]);
  if (vals.length < 3) vals = inside([1, 2, 3, 4, 5, 6, 7, 8, 9]);
  if (vals.length > 5) vals = vals.filter((_, i) => i % Math.ceil(vals.length / 5) === 0);
  return { type: "log", tickvals: vals, ticktext: vals.map((v) => v.toExponential(0).replace("e+", "e")) };
}

/** The curve from a result's history: a list of rows, or lists by arm ({semi_empirical_5: [...]}). */
function curveFromHistory(history, yTitle = "RMSE of A (deg)") {
  const groups = Array.isArray(history) ? [[null, history]]
    : history && typeof history === "object" ? Object.entries(history).filter(([, v]) => Array.isArray(v)) : [];
  if (!groups.some(([, rows]) => rows.length)) return false;
  runs = [];
  for (const [label, rows] of groups) {
    for (const h of rows) {
      addLossPoint({ arm: label, iteration: h.iteration, train: h.train_rmse_deg ?? h.train_rmse ?? h.train,
        validation: h.validation_rmse_deg ?? h.validation_rmse ?? h.validation }, false);
    }
  }
  drawCurve(yTitle);
  return true;
}

// ---------- Fig. 2 ----------

/** The recorded/model pair of the plots: A by preference, else the first `<channel>_recorded`. */
function observedPair(plots) {
  if (isNumArray(plots.A_recorded_deg) || isNumArray(plots.A_model_deg)) {
    return { channel: "A_deg", recorded: plots.A_recorded_deg, model: plots.A_model_deg, nominal: plots.A_nominal_deg };
  }
  const key = Object.keys(plots).find((k) => k.endsWith("_recorded") && isNumArray(plots[k]));
  if (!key) return null;
  const channel = key.slice(0, -"_recorded".length);
  return { channel, recorded: plots[key], model: plots[`${channel}_model`], nominal: plots[`${channel}_nominal`] };
}


export function drawFig2(allPlots, title) {
  const plots = pickSeries(allPlots);
  if (!plots || !isNumArray(plots.t)) return;
  const t = plots.t;
  const traces = [];
  const rows = [];
  const yref = () => `y${rows.length === 1 ? "" : rows.length}`;
  if (isNumArray(plots.alpha_deg)) {
    rows.push("α (deg)");
    traces.push(line(t, plots.alpha_deg, "α", COLORS.alpha, { showlegend: false, line: { shape: "hv" }, yaxis: yref() }));
  }
  const pair = observedPair(plots);
  let sym = "A";
  let unit = "deg";
  if (pair) {
    sym = channelSymbol(pair.channel);
    unit = channelUnit(pair.channel);
    rows.push(`${sym} (${unit})`);
    const ya = yref();
    if (isNumArray(pair.recorded)) traces.push(line(t, pair.recorded, `${sym} recorded`, COLORS.recorded, { yaxis: ya }));
    if (isNumArray(pair.model)) traces.push(line(t, pair.model, `${sym} model`, COLORS.model, { yaxis: ya, line: { dash: "dash" } }));
    if (isNumArray(pair.nominal)) traces.push(line(t, pair.nominal, `${sym} nominal (untrained)`, COLORS.nominal, { yaxis: ya, line: { dash: "dot" } }));
  }
  if (isNumArray(plots.beta_deg)) {
    rows.push("β (deg)");
    traces.push(line(t, plots.beta_deg, "β", COLORS.beta, { showlegend: false, yaxis: yref() }));
  }
  let err = pair && pair.channel === "A_deg" ? plots.error_deg : undefined;
  if (!isNumArray(err) && pair && isNumArray(pair.recorded) && isNumArray(pair.model)) {
    err = pair.model.map((m, i) => Number(m) - Number(pair.recorded[i]));
  }
  if (isNumArray(err)) {
    rows.push(`|error of ${sym}| (${unit})`);
    traces.push(line(t, err.map((e) => Math.abs(Number(e))), `|${sym} model − ${sym} recorded|`, COLORS.error,
      { showlegend: false, yaxis: yref() }));
  }
  if (!rows.length) return;
  const n = rows.length;
  const gap = 0.06;
  const h = (1 - gap * (n - 1)) / n;
  const layout = baseLayout(title || "The paper's Fig. 2", {
    height: Math.max(380, 170 * n),
    margin: { l: 72, r: 16, t: 58, b: 44 },
    // every row shares the one x axis, drawn under the bottom row
    xaxis: axis("t (s)", { anchor: `y${n === 1 ? "" : n}` }),
  });
  rows.forEach((rowTitle, i) => {
    const key = i === 0 ? "yaxis" : `yaxis${i + 1}`;
    const top = 1 - i * (h + gap);
    layout[key] = axis(rowTitle, { domain: [Math.max(0, top - h), top], exponentformat: "power" });
  });
  const node = $("train-plot-fig2");
  node.style.minHeight = `${layout.height + 10}px`;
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
    return { rmse: rmse ?? (mse !== undefined ? Math.sqrt(mse) : undefined), mse: mse ?? (rmse !== undefined ? rmse * rmse : undefined),
      noise: entry.rms_noise_units };
  }
  return null;
}

/**
 * rows: [{label, metrics: {train, validation, test}, cls, title}]; opts: {heading, sets, unit, note}.
 * A column of RMS in noise units appears when the metrics carry it.
 */
function metricsTable(rows, opts = {}) {
  const sets = (opts.sets || SETS).filter((s) => rows.some((r) => metricPair(r.metrics ? r.metrics[s] : undefined)));
  const shown = sets.length ? sets : (opts.sets || SETS);
  const withNoise = rows.some((r) => shown.some((s) => metricPair(r.metrics ? r.metrics[s] : undefined)?.noise !== undefined));
  const unit = opts.unit === undefined ? "deg" : opts.unit;
  const cols = [`MSE${unit ? ` (${unit}²)` : ""}`, `RMSE${unit ? ` (${unit})` : ""}`].concat(withNoise ? ["RMS (σ)"] : []);
  const head = el("tr", {}, el("th", { rowspan: "2" }, "model"),
    shown.map((s) => el("th", { colspan: String(cols.length), class: "center" }, s)));
  const sub = el("tr", {}, shown.map(() => cols.map((c) => el("th", {}, c))));
  const body = rows.map((r) => el("tr", { class: r.cls || "", title: r.title || null }, el("th", { class: "rowhead" }, r.label),
    shown.map((s) => {
      const m = metricPair(r.metrics ? r.metrics[s] : undefined);
      if (!m) return cols.map(() => el("td", {}, "—"));
      const cells = [el("td", { class: "num" }, fmt(m.mse, 5) + (m.derived ? "*" : "")), el("td", { class: "num" }, fmt(m.rmse, 5))];
      if (withNoise) cells.push(el("td", { class: "num" }, m.noise === undefined ? "—" : fmt(m.noise, 3)));
      return cells;
    })));
  const box = $("train-metrics");
  box.replaceChildren(el("h3", {}, opts.heading || "Errors of A"),
    el("div", { class: "table-wrap" }, el("table", { class: "metrics", id: "metrics-table" }, el("thead", {}, head, sub), el("tbody", {}, body))));
  for (const line of [].concat(opts.note || [])) if (line) box.append(el("p", { class: "hint" }, line));
  box.hidden = false;
}

function renderReproduce(jobId, result) {
  const rows = [];
  const used = new Set(["paper"]);
  if (result.paper) rows.push({ label: "paper (reported)", metrics: result.paper, cls: "paper-row", title: result.paper.note });
  for (const key of MODEL_ROWS) {
    const arm = result[key];
    if (!arm) continue;
    used.add(key);
    const chosen = key === "semi_empirical_best" && arm.chosen ? `: ${candidateLabel(arm.chosen)}` : "";
    rows.push({ label: armLabel(key, arm) + chosen, metrics: arm, title: arm.description });
  }
  for (const [key, val] of Object.entries(result)) {
    if (used.has(key) || !val || typeof val !== "object" || Array.isArray(val)) continue;
    if (SETS.some((s) => metricPair(val[s]))) rows.push({ label: armLabel(key, val), metrics: val, title: val.description });
  }
  const notes = [];
  const paperNote = result.paper && result.paper.note;
  notes.push(paperNote ? `Paper: ${paperNote}.` : "The paper states no units; its numbers are read as RMSE of A in degrees (docs/paper-experiment.md); * marks MSE derived as their square.");
  const ratios = result.ratios && typeof result.ratios === "object" ? result.ratios : null;
  if (ratios) {
    const parts = Object.entries(ratios).filter(([, v]) => v !== null && v !== undefined)
      .map(([k, v]) => `${ratioLabel(k)}: ${fmt(v, 3)}`);
    if (parts.length) notes.push(`Ratios of test RMSE — ${parts.join(" · ")}.`);
  }
  const best = result.semi_empirical_best;
  if (best && best.candidates && typeof best.candidates === "object") {
    const parts = Object.entries(best.candidates).map(([name, c]) =>
      `${candidateLabel(name)}: validation ${fmt(c.validation_rmse_deg, 3)}°, test ${fmt(c.test_rmse_deg, 3)}°`);
    if (parts.length) notes.push(`Module sizes tried (chosen by validation RMSE): ${parts.join(" · ")}.`);
  }
  metricsTable(rows, { heading: "Errors of A beside the paper's", note: notes });
  drawFig2(result.plots, "The paper's Fig. 2 on the test set");
  if (!curveFromHistory(result.history) && !runs.length) drawCurve();
}

/** Train metrics come per set, either one {mse, rmse} or one per observed channel. */
function renderTrain(jobId, result) {
  const metrics = result.metrics || {};
  const sets = ["train", "validation"];
  const perChannel = sets.some((s) => metrics[s] && typeof metrics[s] === "object" && !metricPair(metrics[s])
    && Object.values(metrics[s]).some((v) => metricPair(v)));
  const module = result.module && typeof result.module === "object" ? result.module : null;
  const slot = module && module.slot ? String(module.slot).replaceAll("_", " ") : "module";
  const what = module ? `trained ${slot}${module.hidden ? ` (${module.hidden} hidden units)` : ""}` : "trained model";
  let rows;
  let unit = "deg";
  if (perChannel) {
    const channels = [...new Set(sets.flatMap((s) => (metrics[s] ? Object.keys(metrics[s]) : [])))];
    const units = new Set(channels.map(channelUnit));
    unit = units.size === 1 ? [...units][0] : "";
    rows = channels.map((ch) => ({ label: `${what}, ${channelSymbol(ch)}${unit ? "" : ` (${channelUnit(ch)})`}`,
      metrics: Object.fromEntries(sets.map((s) => [s, metrics[s] ? metrics[s][ch] : undefined])) }));
  } else {
    rows = [{ label: what, metrics }];
  }
  const notes = [];
  if (result.status) notes.push(`Optimiser: ${typeof result.status === "object" ? JSON.stringify(result.status) : result.status}.`);
  if (result.seconds !== undefined) notes.push(`Training took ${fmt(result.seconds, 3)} s.`);
  if (result.robust === "huber") notes.push(robustNote(result));
  if (result.channels) notes.push(...fileModelNotes(result));
  metricsTable(rows, { heading: "Errors of the observed channels", sets, unit, note: notes });
  if (result.channels) drawModelFit("train-plot-fig2", result);
  else drawFig2(result.plots, "Fig. 2 on the first training recording");
  const first = Array.isArray(result.observe) && result.observe.length ? result.observe[0] : null;
  curveFromHistory(result.history, result.channels && first ? `RMSE of ${channelLabel(first)}` : undefined);
}

/** The robust training in words: how many samples the Huber loss treated as outliers (issue 13). */
function robustNote(result) {
  const n = Number(result.n_outliers) || 0;
  const rounds = result.robust_rounds !== undefined ? `, ${result.robust_rounds} IRLS rounds` : "";
  return `Robust loss (Huber, k = ${fmt(result.huber_k, 2)}${rounds}): ${n} sample${n === 1 ? "" : "s"} treated as `
    + `outlier${n === 1 ? "" : "s"} (spike score above ${fmt(result.outlier_threshold_z, 2)}), down-weighted; listed in outliers.json.`;
}

/** A model file's training in words: fitted constants (and any held at a bound), initial states,
 * and where a trained slot's inputs leave the range the training visited. */
function fileModelNotes(result) {
  const notes = [];
  const unit = (c) => { const u = channelUnit(c); return u ? ` ${u}` : ""; };
  const consts = Object.entries(result.constants || {});
  if (consts.length) notes.push(`Fitted constants (SI): ${consts.map(([k, v]) => `${k} = ${fmt(v, 6)}`).join(", ")}.`);
  const clamped = Object.entries(result.clamped_constants || {});
  if (clamped.length) notes.push(`Held at a declared bound: ${clamped.map(([k, v]) => `${k} (${v.side} bound ${fmt(v.bound, 6)})`).join(", ")}.`);
  for (const [rec, states] of Object.entries(result.initial_states || {})) {
    const parts = Object.entries(states).map(([c, v]) => `${channelSymbol(c)} = ${fmt(v, 5)}${unit(c)}`);
    if (parts.length) notes.push(`Fitted initial state of ${rec}: ${parts.join(", ")}.`);
  }
  for (const [slot, inputs] of Object.entries(result.visited_ranges || {})) {
    notes.push(`Training visited ${slot}: ${Object.entries(inputs).map(([i, r]) => `${i} ∈ [${fmt(r[0], 4)}, ${fmt(r[1], 4)}]`).join(", ")}.`);
  }
  const flags = Array.isArray(result.extrapolation) ? result.extrapolation : [];
  notes.push(flags.length
    ? `Extrapolation: ${flags.map((f) => `${f.recording}: ${f.slot}(${f.input}) leaves [${fmt(f.visited_low, 4)}, ${fmt(f.visited_high, 4)}] from t = ${fmt(f.first_time_s, 5)} s (up to ${fmt(f.worst_value, 4)})`).join("; ")}.`
    : "Extrapolation: none (the validation inputs stay inside the ranges the training visited).");
  return notes;
}

export async function showTrainJob(job) {
  rememberJob("train", job.id);
  renderJobLine("train-job", job);
  let result = await jobResult(job.id);
  // results.json may come nested under `results` beside plots and files
  if (result && result.results && typeof result.results === "object") result = { ...result.results, ...result, results: undefined };
  if (!current || current.id !== job.id) {
    // opened from the Jobs tab: forget what the tab showed before
    if (current) current.stop();
    current = null;
    clearResults();
  }
  $("train-empty").hidden = true;
  if (result && result.channels) registerChannels(result.channels);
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
  rememberJob("train", job.id);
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
    const params = { quick: form.elements.quick.checked, seed: intOr(form.elements.seed.value, undefined) };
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
    const ticked = (name) => Array.from(form.querySelectorAll(`input[name="${name}"]:checked`)).map((i) => i.value);
    if (isFileModel()) {
      const params = { model: v.model, recordings, module: ticked("slot"), constants: ticked("constant"),
        observe: ticked("observe_file"), alternatives: ticked("alternative"),
        max_iterations: intOr(v.max_iterations, undefined), seed: intOr(v.seed, undefined),
        restarts: intOr(v.restarts, undefined), optimizer: v.optimizer || undefined };
      if (!params.module.length && !params.constants.length) {
        showMsg("train-msg", "module: tick a neural slot or a constant to train");
        return;
      }
      if (!params.observe.length) { showMsg("train-msg", "observe: tick at least one observed channel"); return; }
      const ridge = Number.parseFloat(v.ridge);
      if (Number.isFinite(ridge)) params.ridge = ridge;
      if (v.validation) params.validation = v.validation;
      launch("train", params, $("train-run"));
      return;
    }
    const observe = ticked("observe");
    if (!observe.length) { showMsg("train-msg", "observe: tick at least one observed channel"); return; }
    // values the user left empty are left out: the server's parameter model fills them (GET /api/kinds)
    const params = {
      model: v.model || undefined, recordings, module: v.module || undefined, module_kind: v.module_kind || undefined, hidden: intOr(v.hidden, undefined),
      observe, max_iterations: intOr(v.max_iterations, undefined), seed: intOr(v.seed, undefined),
      restarts: intOr(v.restarts, undefined), optimizer: v.optimizer || undefined, robust: v.robust || undefined,
    };
    const ridge = Number.parseFloat(v.ridge);
    if (Number.isFinite(ridge)) params.ridge = ridge;
    if (v.validation) params.validation = v.validation;
    launch("train", params, $("train-run"));
  });
}
