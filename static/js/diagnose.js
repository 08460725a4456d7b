// Diagnose tab: synthesise (concealed-effect generator) or upload recordings, run `diagnose`,
// show the verdict with its test, where the mismatch is (channels, equations, onset, drivers),
// the ranked explanations with parameter uncertainty and evidence, the equation x time residual
// map and the before/after overlay on the holdout.

import { api, jobResult, submitJob, followJob, isSuccess, jobFileUrl } from "./api.js";
import { $, el, showMsg, errorText, renderJobLine, intOr, floatOr, fmt, selectedValues, toast,
  refreshRecordings, filesList, jobFailureText, rememberJob } from "./ui.js";
import { draw, purge, baseLayout, axis, line, COLORS, isNumArray, relTime } from "./plots.js";

import { noteJob } from "./jobs.js";
import { channelLabel, channelSymbol, channelUnit, driverLabel, equationLabel, readable } from "./labels.js";

/** Onsets are reported from the first sample: every time axis of this tab counts from there. */
const REL_T = "t − t₀ (s, t₀ = first sample)";

let current = null;

// ---------- synthesise ----------

async function synthesise(ev) {
  ev.preventDefault();
  const form = ev.currentTarget;
  const button = $("synth-run");
  showMsg("diag-msg", "");
  const effects = form.elements.effects.value.split(/[\n;]+/).map((s) => s.trim()).filter(Boolean);
  const channels = form.elements.channels.value.split(/[\s,]+/).map((s) => s.trim()).filter(Boolean);
  const seed = intOr(form.elements.seed.value, undefined);
  const base = { effects, noise: floatOr(form.elements.noise.value, undefined), steps: intOr(form.elements.steps.value, undefined) };
  if (channels.length) base.channels = channels;
  if (form.elements.pair.checked && seed === undefined) { showMsg("diag-msg", "seed: give a seed to make a pair"); return; }
  const seeds = form.elements.pair.checked ? [seed, seed + 1] : [seed];
  button.disabled = true;
  renderJobLine("diag-job", null);
  const made = [];
  try {
    for (const s of seeds) {
      const sub = await api("/api/recordings/synthetic", { json: { ...base, seed: s } });
      if (sub && Array.isArray(sub.columns)) { made.push(String(sub.id)); continue; }  // stored at once
      // The generator runs as a `synth` job; its CSVs become stored recordings (result.recording_ids).
      noteJob(sub);
      renderJobLine("diag-job", { kind: "synth", status: "queued", progress: 0, ...sub });
      const job = await followJob(sub.id, { onJob: (j) => renderJobLine("diag-job", j) }).promise;
      if (!isSuccess(job.status)) throw new Error(jobFailureText("synthesis", job));
      const result = await jobResult(job.id);
      const ids = result.recording_ids || (result.recording_id ? [result.recording_id] : []);
      if (!ids.length) throw new Error("the synth job stored no recording");
      made.push(String(ids[0]));
    }
    await refreshRecordings();
    const diag = $("diag-form");
    for (const opt of diag.elements.recordings.options) opt.selected = opt.value === made[0];
    if (made[1]) diag.elements.holdout.value = made[1];
    toast(made.length > 1 ? "synthesised a recording and its holdout" : "synthesised a recording");
  } catch (err) {
    showMsg("diag-msg", `synthesis: ${errorText(err)}`);
  } finally {
    button.disabled = false;
  }
}

// ---------- rendering ----------

function list(values) {
  if (values === null || values === undefined) return "—";
  if (Array.isArray(values)) {
    if (!values.length) return "none";
    return values.map((v) => (v && typeof v === "object" ? (v.driver ?? v.name ?? v.channel ?? JSON.stringify(v)) : v)).join(", ");
  }
  if (typeof values === "object") return Object.entries(values).map(([k, v]) => `${k} (${fmt(v, 3)})`).join(", ");
  return String(values);
}

const EVIDENCE_NAMES = { delta_bic: "ΔBIC", dbic: "ΔBIC", bic: "BIC", lr: "LR", likelihood_ratio: "likelihood ratio",
  p_value: "p", joint: "joint fit" };

/** One statistical test in words: "T = 812 (threshold 451, p = 1e-9)". */
function testText(t) {
  const parts = [];
  if (t.statistic !== undefined) parts.push(`T = ${fmt(t.statistic, 4)}`);
  const extra = [];
  if (t.threshold !== undefined && t.threshold !== null) extra.push(`threshold ${fmt(t.threshold, 4)}`);
  if (t.p_value !== undefined && t.p_value !== null) extra.push(`p = ${fmt(t.p_value, 2)}`);
  if (t.dof !== undefined) extra.push(`${t.dof} dof`);
  if (t.reject !== undefined) extra.push(t.reject ? "rejects the nominal model" : "consistent with noise");
  let text = parts.join("");
  if (extra.length) text += ` (${extra.join(", ")})`;
  // "lift_coefficient:ripple" -> "lift coefficient (ripple)", as the explanations are titled
  // (core/diagnose/labels.py candidate_title does the same for report.html)
  if (t.candidate) {
    const [kind, ...target] = String(t.candidate).split(":");
    text = `${readable(kind)}${target.length ? ` (${target.join(":")})` : ""}: ${text}`;
  }
  return text || JSON.stringify(t);
}

function renderVerdict(report) {
  const box = $("diag-verdict");
  box.replaceChildren();
  const detected = report.mismatch_detected;
  const test = report.test && typeof report.test === "object" ? report.test : {};
  box.className = `card verdict ${detected ? "bad" : "good"}`;
  box.append(el("h2", { id: "diag-verdict-text" }, detected === undefined ? "No verdict in the report"
    : detected ? "Mismatch detected" : "No significant mismatch"));
  const heading = box.firstChild.textContent.toLowerCase();
  if (report.verdict && typeof report.verdict === "string" && report.verdict.toLowerCase() !== heading) {
    box.append(el("p", { class: "verdict-words" }, report.verdict));
  }
  const facts = [];
  if (test.name || test.kind || test.method) facts.push(["test", String(test.name || test.kind || test.method)]);
  if (test.statistic !== undefined) facts.push(["statistic", fmt(test.statistic, 5)]);
  if (test.threshold !== undefined) facts.push(["threshold", fmt(test.threshold, 5)]);
  for (const [k, v] of Object.entries(test)) {
    if (["name", "kind", "method", "statistic", "threshold"].includes(k) || v === null || v === undefined) continue;
    // nested tests (e.g. whiteness, score) each get a line of their own
    if (typeof v === "object" && !Array.isArray(v)) facts.push([`${k.replaceAll("_", " ")} test`, testText(v)]);
    else if (typeof v !== "object") facts.push([k.replaceAll("_", " "), typeof v === "number" ? fmt(v, 4) : String(v)]);
  }
  const loc = report.located || {};
  if (detected || Object.keys(loc).length) {
    facts.push(["channels", Array.isArray(loc.channels) ? list(loc.channels.map(channelSymbol)) : list(loc.channels)]);
    facts.push(["equations", Array.isArray(loc.equations) ? list(loc.equations.map(equationLabel)) : list(loc.equations)]);
    let onset = "from the start (none found)";
    if (loc.onset_s !== null && loc.onset_s !== undefined) {
      onset = `${fmt(loc.onset_s, 4)} s after the first sample`;
      if (loc.onset_std_s !== undefined && loc.onset_std_s !== null) onset += ` (± ${fmt(loc.onset_std_s, 2)} s)`;
    }
    facts.push(["onset", onset]);
    facts.push(["drivers", Array.isArray(loc.drivers) ? list(loc.drivers.map((d) => driverLabel(typeof d === "object" ? d.driver ?? d.name : d))) : list(loc.drivers)]);
  }
  const pn = report.process_noise;
  if (pn && typeof pn === "object" && typeof pn.verdict === "string") {
    facts.push(["process noise", pn.verdict]);  // core/diagnose/process_noise.py
  }
  box.append(el("dl", { class: "facts" }, facts.map(([k, v]) => [el("dt", {}, k), el("dd", {}, v)])));
  const amb = report.ambiguity || (report.ambiguous && report.ambiguous !== true ? report.ambiguous : null);
  if (report.ambiguous || amb) {
    let text = "Two or more explanations cannot be told apart on this data.";
    if (typeof amb === "string") text = amb;
    else if (Array.isArray(amb)) text = `Cannot be told apart on this data: ${amb.map((a) => (typeof a === "object" ? JSON.stringify(a) : a)).join("; ")}`;
    else if (amb && typeof amb === "object") {
      const between = Array.isArray(amb.between) ? amb.between.map(readable).join(" and ") : null;
      const exp = amb.experiment && typeof amb.experiment === "object" ? amb.experiment.text : amb.experiment;
      text = (between ? `${between} cannot be told apart on this data` : "Ambiguous explanation")
        + (amb.delta_bic !== undefined ? ` (ΔBIC ${fmt(amb.delta_bic, 3)})` : "") + "."
        + (exp ? ` To separate them: ${exp}` : "");
    }
    box.append(el("p", { class: "ambiguous", id: "diag-ambiguity" }, "⚠ ", text));
  }
  box.hidden = false;
}

function evidenceText(ev) {
  if (ev === null || ev === undefined) return "—";
  if (typeof ev === "number") return fmt(ev, 4);
  if (typeof ev === "object") {
    return Object.entries(ev).filter(([, v]) => v !== null && v !== undefined && v !== false)
      .map(([k, v]) => (v === true ? (EVIDENCE_NAMES[k] || k) : `${EVIDENCE_NAMES[k] || k.replaceAll("_", " ")} ${typeof v === "number" ? fmt(v, 4) : v}`))
      .join(" · ");
  }
  return String(ev);
}

function paramsTable(parameters) {
  const params = parameters && typeof parameters === "object" ? Object.entries(parameters) : [];
  if (!params.length) return null;
  return el("table", { class: "params" },
    el("thead", {}, el("tr", {}, el("th", {}, "parameter"), el("th", {}, "value"), el("th", {}, "± 1σ"), el("th", {}, "unit"))),
    el("tbody", {}, params.map(([name, p]) => {
      const pv = p && typeof p === "object" ? p : { value: p };
      // the report's readable label ("bias of A", "h: heat transfer coefficient"); the name when it has none
      return el("tr", {}, pv.label ? el("td", {}, pv.label) : el("td", { class: "mono" }, name), el("td", { class: "num" }, fmt(pv.value, 5)),
        el("td", { class: "num" }, pv.std === undefined || pv.std === null ? "—" : fmt(pv.std, 3)), el("td", {}, pv.unit === "1" ? "dimensionless" : pv.unit || ""));
    })));
}

function explanationItem(item, cls) {
  return el("li", { class: cls },
    el("div", { class: "expl-head" }, el("span", { class: "effect" }, item.effect ? readable(item.effect) + (item.variant ? ` (${readable(item.variant)})` : "") : "unnamed"),
      el("span", { class: "evidence" }, "evidence: ", evidenceText(item.evidence))),
    item.description ? el("p", {}, item.description) : null,
    item.formula ? el("p", { class: "mono" }, item.formula) : null,
    paramsTable(item.parameters));
}

function renderExplanations(report) {
  const box = $("diag-explanations");
  const items = Array.isArray(report.explanation) ? report.explanation : [];
  box.replaceChildren(el("h3", {}, "Explanations, best first"));
  if (!items.length) {
    box.append(el("p", { class: "hint" }, report.mismatch_detected ? "No explanation in the report." : "Nothing to explain."));
  } else {
    box.append(el("ol", { class: "explanations", id: "diag-explanation-list" },
      items.map((item, i) => explanationItem(item, i === 0 ? "best" : ""))));
  }
  const alts = Array.isArray(report.alternatives) ? report.alternatives : [];
  if (alts.length) {
    box.append(el("details", { class: "alternatives" }, el("summary", {}, `Alternatives considered (${alts.length})`),
      el("ol", { class: "explanations", id: "diag-alternatives" }, alts.map((a) => explanationItem(a, "alt")))));
  }
  if (report.neural && typeof report.neural === "object") {
    box.append(el("h3", {}, report.neural.formula ? "Neural term and the formula it became"
      : "Neural correction (nothing in the library explained it)"), nested(report.neural));
  }
  box.hidden = false;
}

function renderResidualMap(report) {
  const map = report.residual_map;
  if (!map || !Array.isArray(map.values) || !map.values.length) { purge("diag-plot-map"); return; }
  const t = isNumArray(map.t) ? relTime(map.t) : map.values[0].map((_, i) => i);
  const eqs = Array.isArray(map.equations) ? map.equations.map(equationLabel) : map.values.map((_, i) => `eq ${i + 1}`);
  const flat = map.values.flat().map((v) => Math.abs(Number(v))).filter(Number.isFinite).sort((a, b) => a - b);
  const zmax = flat.length ? Math.max(flat[Math.floor(0.99 * (flat.length - 1))], 1e-12) : 1;
  const shapes = [];
  const onset = report.located ? report.located.onset_s : null;
  if (onset !== null && onset !== undefined && Number.isFinite(Number(onset)) && t.length) {
    const x = Number(onset);
    shapes.push({ type: "line", xref: "x", yref: "paper", x0: x, x1: x, y0: 0, y1: 1, line: { color: "#000", width: 2, dash: "dash" } });
  }
  const mapHeight = Math.max(260, 60 + 34 * eqs.length);
  $("diag-plot-map").style.minHeight = `${mapHeight + 10}px`;
  draw("diag-plot-map", [{
    type: "heatmap", x: t, y: eqs, z: map.values, zmin: -zmax, zmax, colorscale: "RdBu",  // plotly.js: blue low, red high (as the one-page figure)
    colorbar: { title: { text: typeof map.unit === "string" ? map.unit : /z-score/.test(map.note || "") ? "z-score (σ)" : "residual" }, thickness: 12 },
    hovertemplate: "equation %{y} at t − t₀ = %{x} s: %{z:.3g}<extra></extra>",
  }], baseLayout("Residuals: equation × time" + (shapes.length ? " (dashed: onset)" : ""), {
    xaxis: axis(REL_T), yaxis: axis("state equation", { type: "category", automargin: true, autorange: "reversed" }), shapes, hovermode: "closest",
    height: mapHeight,
  }));
}

/** The holdout(s) before / after, one channel at a time (the located ones first). */
function renderOverlay(report) {
  const box = $("diag-overlay");
  // one overlay, or one per holdout
  const overlays = [].concat(report.holdout_overlay || []).filter((o) => o && o.channels && typeof o.channels === "object" && isNumArray(o.t));
  const choices = overlays.flatMap((ov, i) => Object.keys(ov.channels).map((c) => ({ ov, channel: c,
    gain: improvement(ov.channels[c]),
    label: overlays.length > 1 ? `${channelLabel(c)} (${ov.name || `holdout ${i + 1}`})` : channelLabel(c) })));
  if (!choices.length) { purge("diag-plot-overlay"); box.hidden = true; return; }
  // the channel the correction improves most comes first (the one worth looking at)
  choices.sort((a, b) => b.gain - a.gain);
  const picker = $("diag-overlay-channel");
  picker.replaceChildren(...choices.map((c, i) => el("option", { value: String(i) }, c.label)));
  picker.value = "0";
  const plot = () => {
    const { ov, channel, label } = choices[Number(picker.value)] || choices[0];
    const series = ov.channels[channel] || {};
    const t = relTime(ov.t);
    const traces = [];
    const rec = series.recorded;
    if (isNumArray(series.nominal)) traces.push(line(t, series.nominal, "nominal model", COLORS.nominal, { line: { dash: "dash" } }));
    if (isNumArray(series.corrected)) traces.push(line(t, series.corrected, "corrected model", COLORS.corrected));
    // the recorded samples on top, so the lines do not hide them
    if (isNumArray(rec)) traces.push(line(t, rec, "recorded", COLORS.recorded, { mode: "markers", marker: { size: 4, color: COLORS.recorded, opacity: 0.65 } }));
    // the misfit is tiny beside the channel's range: draw model − recorded underneath
    const diff = (m) => m.map((v, k) => (v === null || rec[k] === null ? null : Number(v) - Number(rec[k])));
    const lower = isNumArray(rec) ? [["nominal", COLORS.nominal, "dash"], ["corrected", COLORS.corrected, "solid"]]
      .filter(([key]) => isNumArray(series[key]))
      .map(([key, color, dash]) => line(t, diff(series[key]), `${key} − recorded`, color, { yaxis: "y2", showlegend: false, line: { dash } })) : [];
    const unit = channelUnit(channel);
    const layout = baseLayout(`Holdout ${label}: before / after`, { xaxis: axis(REL_T, { anchor: lower.length ? "y2" : "y" }) });
    layout.yaxis = axis(channelLabel(channel), lower.length ? { domain: [0.4, 1] } : {});
    if (lower.length) layout.yaxis2 = axis(`model − recorded${unit ? ` (${unit})` : ""}`, { domain: [0, 0.32] });
    layout.height = lower.length ? 440 : undefined;
    $("diag-plot-overlay").style.minHeight = lower.length ? "450px" : "";
    draw("diag-plot-overlay", traces.concat(lower), layout);
  };
  picker.onchange = plot;
  box.hidden = false;
  plot();
}

/** RMS(nominal − recorded) / RMS(corrected − recorded) of one overlay channel (0 when unknown). */
function improvement(series) {
  const rec = series && series.recorded;
  const rms = (m) => {
    if (!isNumArray(m) || !isNumArray(rec)) return NaN;
    let s = 0; let n = 0;
    m.forEach((v, k) => { if (v !== null && rec[k] !== null) { const d = Number(v) - Number(rec[k]); s += d * d; n += 1; } });
    return n ? Math.sqrt(s / n) : NaN;
  };
  const ratio = rms(series && series.nominal) / rms(series && series.corrected);
  return Number.isFinite(ratio) ? ratio : 0;
}

function noiseUnits(v) {
  if (v === null || v === undefined) return undefined;
  if (typeof v === "number") return v;
  if (typeof v === "object") return v.rms_noise_units ?? v.rms ?? v.value;
  return undefined;
}

/** Rows [data, channel, nominal, corrected] from the report's `fit`, in noise units. */
function fitRows(fit) {
  const rows = [];
  const pairOf = (tab) => [tab.nominal ?? tab.before, tab.corrected ?? tab.after];
  if (fit.recordings && typeof fit.recordings === "object") {
    const [nom, cor] = pairOf(fit.recordings);
    for (const ch of Object.keys(nom || cor || {})) {
      rows.push(["recordings", ch, noiseUnits(nom?.[ch]), noiseUnits(cor?.[ch])]);
    }
  }
  const holds = Array.isArray(fit.holdouts) ? fit.holdouts : fit.holdouts && typeof fit.holdouts === "object" ? [fit.holdouts] : [];
  holds.forEach((h, i) => {
    // a stored recording's id (hex) is no name for a reader: number the holdouts instead
    const name = h.name && !/^[0-9a-f]{8,}$/.test(String(h.name)) ? `holdout ${h.name}` : `holdout ${i + 1}`;
    if (h.errors_noise_units) {
      for (const [ch, v] of Object.entries(h.errors_noise_units)) {
        rows.push([name, ch, v.nominal, v.corrected, v.nominal_vs_truth, v.corrected_vs_truth]);
      }
    } else {
      const [nom, cor] = pairOf(h);
      for (const ch of Object.keys(nom || cor || {})) rows.push([name, ch, noiseUnits(nom?.[ch]), noiseUnits(cor?.[ch])]);
    }
  });
  return rows;
}

function renderFit(report) {
  const box = $("diag-fit");
  const fit = report.fit;
  if (!fit || typeof fit !== "object") { box.hidden = true; return; }
  const rows = fitRows(fit);
  box.replaceChildren(el("h3", {}, "Fit before and after: RMS error in noise units (σ)"));
  if (!rows.length) {
    box.append(nested(fit));
  } else {
    const truth = rows.some((r) => r[4] !== undefined || r[5] !== undefined);
    const head = ["data", "channel", "nominal", "corrected", "better ×"].concat(truth ? ["nominal vs truth", "corrected vs truth"] : []);
    box.append(el("div", { class: "table-wrap" }, el("table", { class: "fit", id: "diag-fit-table" },
      el("thead", {}, el("tr", {}, head.map((h) => el("th", {}, h)))),
      el("tbody", {}, rows.map(([data, ch, nom, cor, nt, ct]) => {
        const ratio = Number(nom) > 0 && Number(cor) > 0 ? Number(nom) / Number(cor) : undefined;
        const cells = [el("td", {}, data), el("td", {}, channelLabel(ch)), el("td", { class: "num" }, fmt(nom, 3)),
          el("td", { class: `num ${Number(cor) <= 1.5 ? "ok" : ""}` }, fmt(cor, 3)), el("td", { class: "num" }, ratio === undefined ? "—" : fmt(ratio, 3))];
        if (truth) cells.push(el("td", { class: "num" }, fmt(nt, 3)), el("td", { class: "num" }, fmt(ct, 3)));
        return el("tr", {}, cells);
      })))));
  }
  const summary = fit.holdout_summary;
  if (summary && typeof summary === "object" && typeof summary.verdict === "string") {
    box.append(el("p", { class: summary.improves ? "ok" : "warn", id: "diag-holdout-verdict" }, `Holdout: ${summary.verdict}`));
  }
  for (const [k, v] of Object.entries(fit)) {
    if (typeof v === "string") box.append(el("p", { class: "hint" }, `${k.replaceAll("_", " ")}: ${v}`));
  }
  box.hidden = false;
}

/** Residuals of the first recording in noise units, nominal against corrected, one channel at a time. */
function renderResiduals(report) {
  const box = $("diag-residuals");
  const res = report.residuals;
  const channels = res && res.channels && typeof res.channels === "object" ? Object.keys(res.channels) : [];
  if (!channels.length || !isNumArray(res.t)) { purge("diag-plot-residual"); box.hidden = true; return; }
  const located = (report.located && Array.isArray(report.located.channels)) ? report.located.channels : [];
  const picker = $("diag-residual-channel");
  picker.replaceChildren(...channels.map((c) => el("option", { value: c }, channelLabel(c))));
  picker.value = located.find((c) => channels.includes(c)) || channels[0];
  const t = relTime(res.t);
  const plot = () => {
    const series = res.channels[picker.value] || {};
    const traces = [];
    if (isNumArray(series.nominal)) traces.push(line(t, series.nominal, "nominal model", COLORS.nominal));
    if (isNumArray(series.corrected)) traces.push(line(t, series.corrected, "corrected model", COLORS.corrected));
    draw("diag-plot-residual", traces, baseLayout(`Residual of ${channelSymbol(picker.value)} on the first recording (noise units)`,
      { xaxis: axis(REL_T), yaxis: axis("(model − recorded) / σ") }));
  };
  picker.onchange = plot;
  box.hidden = false;
  plot();
}

/** A readable rendering of an arbitrary nested JSON object: tables for flat objects of numbers. */
function nested(obj, depth = 0) {
  if (obj === null || obj === undefined) return el("span", {}, "—");
  if (typeof obj !== "object") return el("span", { class: typeof obj === "number" ? "num" : "" }, typeof obj === "number" ? fmt(obj, 4) : String(obj));
  if (Array.isArray(obj)) {
    if (obj.every((v) => typeof v !== "object")) return el("span", {}, obj.map((v) => (typeof v === "number" ? fmt(v, 4) : String(v))).join(", "));
    return el("div", {}, obj.map((v) => nested(v, depth + 1)));
  }
  const entries = Object.entries(obj);
  const inner = entries.filter(([, v]) => v && typeof v === "object" && !Array.isArray(v));
  // an object of objects of scalars (e.g. {before: {A_deg: 5}, after: {A_deg: 1}}) -> one table
  if (inner.length === entries.length && inner.every(([, v]) => Object.values(v).every((x) => x === null || typeof x !== "object"))) {
    const cols = [...new Set(inner.flatMap(([, v]) => Object.keys(v)))];
    return el("div", { class: "table-wrap" }, el("table", { class: "fit" },
      el("thead", {}, el("tr", {}, el("th", {}, ""), cols.map((c) => el("th", {}, c)))),
      el("tbody", {}, inner.map(([k, v]) => el("tr", {}, el("th", { class: "rowhead" }, k), cols.map((c) => el("td", { class: "num" }, v[c] === undefined ? "—" : (typeof v[c] === "number" ? fmt(v[c], 4) : String(v[c])))))))));
  }
  return el("dl", { class: "nested" }, entries.map(([k, v]) => [el("dt", {}, k.replaceAll("_", " ")), el("dd", {}, nested(v, depth + 1))]));
}

/** The one-page picture the job wrote (diagnosis.png), when it wrote one. */
function renderGlance(jobId, report) {
  const box = $("diag-glance");
  const files = Array.isArray(report.files) ? report.files : [];
  if (!files.includes("diagnosis.png")) { box.hidden = true; return; }
  const url = jobFileUrl(jobId, "diagnosis.png");
  $("diag-glance-img").src = url;
  $("diag-glance-link").href = url;
  box.hidden = false;
}

export function renderDiagnosis(jobId, report) {
  $("diag-empty").hidden = true;
  renderVerdict(report);
  renderGlance(jobId, report);
  renderExplanations(report);
  renderResidualMap(report);
  renderOverlay(report);
  renderResiduals(report);
  renderFit(report);
  filesList("diag-files", jobId, report.files, jobFileUrl, "corrected");
}

export async function showDiagnoseJob(job) {
  rememberJob("diagnose", job.id);
  renderJobLine("diag-job", job);
  let report = await jobResult(job.id);
  if (report && report.report) report = { ...report.report, files: report.files };
  // The job result may be a summary without the plotted arrays; report.json has them all.
  const files = Array.isArray(report && report.files) ? report.files : [];
  const lacksPlots = !report.residual_map && !report.holdout_overlay && !report.residuals;
  if (lacksPlots && files.includes("report.json")) {
    try {
      const resp = await fetch(jobFileUrl(job.id, "report.json"));
      if (resp.ok) report = { ...(await resp.json()), ...report, files };
    } catch (_) { /* draw what the summary has */ }
  }
  renderDiagnosis(job.id, report);
}

// ---------- run ----------

async function run(ev) {
  ev.preventDefault();
  const form = ev.currentTarget;
  showMsg("diag-msg", "");
  const recordings = selectedValues(form.elements.recordings);
  if (!recordings.length) { showMsg("diag-msg", "recordings: choose at least one recording (synthesise or upload one)"); return; }
  const params = { recordings };
  if (form.elements.holdout.value) params.holdout = form.elements.holdout.value;
  if (form.elements.model.value) params.model = form.elements.model.value;
  if (form.elements.noise_model) params.noise_model = form.elements.noise_model.value;
  if (form.elements.robust) params.robust = form.elements.robust.value;
  const button = $("diag-run");
  button.disabled = true;
  renderJobLine("diag-job", null);
  try {
    const sub = await submitJob("diagnose", params);
    noteJob(sub);
    await followDiagnosis(sub);
  } catch (err) {
    showMsg("diag-msg", errorText(err));
  } finally {
    button.disabled = false;
  }
}

/** Follow a diagnose job (just submitted, or opened from the Jobs tab) and draw its report. */
export async function followDiagnosis(job) {
  if (current) current.stop();
  rememberJob("diagnose", job.id);
  showMsg("diag-msg", "");
  renderJobLine("diag-job", { kind: "diagnose", status: "queued", progress: 0, ...job });
  current = followJob(job.id, { onJob: (j) => renderJobLine("diag-job", j) });
  const done = await current.promise;
  if (done.detached) return;
  if (isSuccess(done.status)) await showDiagnoseJob(done);
  else showMsg("diag-msg", jobFailureText("diagnosis", done));
}

export function initDiagnose() {
  $("synth-form").addEventListener("submit", synthesise);
  $("synth-template").addEventListener("change", (ev) => {
    const text = $("synth-form").elements.effects;
    const pick = ev.currentTarget.value;
    if (!pick) return;
    text.value = text.value.trim() ? `${text.value.trim()}\n${pick}` : pick;
    ev.currentTarget.value = "";
  });
  $("diag-form").addEventListener("submit", run);
}
