// Small DOM helpers shared by the tabs: element building, messages, the job progress line,
// the recording and model pickers, number formatting. No framework; CSP-safe (no inline code).

import { api, asList, isActive, isSuccess, uploadRecording, cancelJob, describeDetail } from "./api.js";
import { channelSymbol } from "./labels.js";

export function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === undefined || v === null || v === false) continue;
    if (k === "class") node.className = v;
    else if (k === "text") node.textContent = v;
    else if (k.startsWith("on") && typeof v === "function") node.addEventListener(k.slice(2), v);
    else if (k === "dataset") Object.assign(node.dataset, v);
    else node.setAttribute(k, v === true ? "" : String(v));
  }
  for (const c of children.flat(Infinity)) {
    if (c === undefined || c === null || c === false) continue;
    node.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
  return node;
}

export const $ = (id) => document.getElementById(id);

export function showMsg(id, text, kind = "error") {
  const node = $(id);
  if (!node) return;
  node.textContent = text || "";
  node.className = `msg ${text ? kind : ""}`;
}

export function errorText(err) {
  if (!err) return "";
  if (err.message) return err.message;
  return describeDetail(err);
}

export function toast(text, kind = "info") {
  const box = $("toasts");
  if (!box) return;
  const t = el("div", { class: `toast ${kind}`, role: "status" }, text);
  box.append(t);
  setTimeout(() => t.remove(), 6000);
}

/** Numbers for people: fixed for ordinary sizes, exponent for tiny or huge ones. */
export function fmt(x, digits = 4) {
  if (x === null || x === undefined || x === "") return "—";
  if (typeof x === "boolean") return x ? "yes" : "no";
  const n = Number(x);
  if (!Number.isFinite(n)) return String(x);
  if (n === 0) return "0";
  const a = Math.abs(n);
  if (a < 1e-3 || a >= 1e6) return n.toExponential(Math.max(1, digits - 1));
  return Number(n.toPrecision(digits)).toString();
}

export function fmtTime(iso) {
  if (!iso) return "—";
  const d = new Date(iso);
  if (Number.isNaN(d.getTime())) return String(iso);
  return d.toLocaleString(undefined, { hour12: false });
}

export function duration(job) {
  const s = job.started_at ? new Date(job.started_at) : null;
  if (!s || Number.isNaN(s.getTime())) return "—";
  const e = job.finished_at ? new Date(job.finished_at) : new Date();
  const sec = Math.max(0, (e - s) / 1000);
  return sec < 60 ? `${sec.toFixed(1)} s` : `${Math.floor(sec / 60)} min ${Math.round(sec % 60)} s`;
}

export function progressBar(fraction, status) {
  const p = Math.max(0, Math.min(1, Number(fraction) || 0));
  const bar = el("div", { class: `progress ${String(status || "").toLowerCase()}`, role: "progressbar",
    "aria-valuemin": "0", "aria-valuemax": "100", "aria-valuenow": String(Math.round(p * 100)) });
  const fill = el("div", { class: "fill" });
  fill.style.width = `${(p * 100).toFixed(1)}%`;
  bar.append(fill);
  return bar;
}

export function statusBadge(status) {
  const s = String(status || "unknown").toLowerCase();
  return el("span", { class: `status status-${s}` }, s);
}

/** The line under a Run button: status, progress bar, message, cancel. */
export function renderJobLine(id, job) {
  const box = $(id);
  if (!box) return;
  box.replaceChildren();
  if (!job) return;
  const active = isActive(job.status);
  const pct = Math.round((Number(job.progress) || 0) * 100);
  const head = el("div", { class: "jobline-head" }, statusBadge(job.status),
    el("span", { class: "jobid", title: job.id }, `${job.kind || "job"} ${String(job.id).slice(0, 8)}`),
    el("span", { class: "pct" }, `${pct}%`));
  if (active) {
    head.append(el("button", { type: "button", class: "small danger", onclick: async () => {
      try { await cancelJob(job.id); toast("cancel requested"); } catch (e) { toast(errorText(e), "error"); }
    } }, "Cancel"));
  }
  box.append(head, progressBar(job.progress, job.status));
  const text = job.error ? describeDetail(job.error) : job.message;
  if (text) box.append(el("div", { class: job.error ? "jobmsg error" : "jobmsg" }, String(text)));
}

/** A finished-but-not-succeeded job, in words. */
export function jobFailureText(what, job) {
  const reason = job.error ? describeDetail(job.error) : job.message;
  return reason ? `${what} ${job.status}: ${reason}` : `${what} ${job.status}`;
}

// ---------- the last job of each tab, kept for this browser tab (survives a reload) ----------

const LAST_KEY = "semidae.last";

export function rememberJob(tab, jobId) {
  try {
    const last = JSON.parse(sessionStorage.getItem(LAST_KEY) || "{}");
    last[tab] = jobId;
    sessionStorage.setItem(LAST_KEY, JSON.stringify(last));
  } catch (_) { /* storage unavailable: nothing to restore later */ }
}

export function rememberedJobs() {
  try { return JSON.parse(sessionStorage.getItem(LAST_KEY) || "{}"); } catch (_) { return {}; }
}

export function formValues(form) {
  const fd = new FormData(form);
  const out = {};
  for (const [k, v] of fd.entries()) {
    if (v instanceof File) continue;
    if (k in out) out[k] = [].concat(out[k], v);
    else out[k] = v;
  }
  return out;
}

export function selectedValues(select) {
  return Array.from(select.selectedOptions).map((o) => o.value).filter((v) => v !== "");
}

export function intOr(value, fallback) {
  const n = Number.parseInt(value, 10);
  return Number.isFinite(n) ? n : fallback;
}

export function floatOr(value, fallback) {
  const n = Number.parseFloat(value);
  return Number.isFinite(n) ? n : fallback;
}

// ---------- recordings and models pickers ----------

let recordingsCache = [];

/** A recording in a picker: "name (id) · rows" shown, the channels too in the tooltip
 * (the sidebar is narrow: a full label was cut off mid-word). Returns [shown, tooltip]. */
function recordingLabel(r) {
  const name = r.name || r.filename || r.id;
  const rows = r.rows ?? r.n_rows ?? r.samples;
  const cols = Array.isArray(r.columns) ? r.columns : r.channels;
  const chans = Array.isArray(cols) ? cols.filter((c) => c !== "t" && c !== "alpha_deg") : null;
  let label = name === r.id ? String(name) : `${name} (${String(r.id).slice(0, 6)})`;
  if (rows !== undefined) label += ` · ${rows} rows`;
  const full = chans && chans.length ? `${label} · ${chans.map(channelSymbol).join(", ")}` : label;
  return [label, full];
}

/** The listed recording ``id`` ({id, name, columns, ...}), or undefined. */
export function recordingById(id) { return recordingsCache.find((r) => String(r.id) === String(id)); }

export async function refreshRecordings() {
  try {
    recordingsCache = asList(await api("/api/recordings"), "recordings");
    // newest first: a fresh upload or synthesis is the default choice
    recordingsCache.reverse().sort((a, b) => String(b.created_at || "").localeCompare(String(a.created_at || "")));
  } catch (err) {
    toast(`could not list recordings: ${errorText(err)}`, "error");
    return;
  }
  for (const select of document.querySelectorAll("select.recording-select")) {
    const keep = new Set(selectedValues(select));
    select.replaceChildren();
    if (!select.multiple) {
      const empty = select.dataset.empty || "—";
      if (select.dataset.optional || recordingsCache.length === 0) select.append(el("option", { value: "" }, empty));
    }
    for (const r of recordingsCache) {
      const [shown, full] = recordingLabel(r);
      const opt = el("option", { value: r.id, title: full }, shown);
      if (keep.has(String(r.id))) opt.selected = true;
      select.append(opt);
    }
  }
  document.dispatchEvent(new Event("recordings-changed"));  // forms matched to the recordings' columns
}

export async function refreshModels() {
  let models = [];
  try {
    models = asList(await api("/api/models"), "models");
  } catch (err) {
    toast(`could not list models: ${errorText(err)}`, "error");
  }
  document.dispatchEvent(new Event("models-changed"));  // the pickers of models.js
  for (const select of document.querySelectorAll("select.model-select")) {
    const keep = select.value;
    select.replaceChildren(el("option", { value: "" }, "the paper's model (default)"));
    for (const m of models) {
      const id = m.id ?? m.name;
      if (id === undefined || id === "paper" || (m.kind && m.kind !== "description")) continue;  // the vehicle's descriptions
      const label = m.name && m.name !== id ? `${m.name} (${id})` : String(id);
      select.append(el("option", { value: id }, label));
    }
    if (keep) select.value = keep;
  }
}

/** Wire every file input marked .upload-input: upload, refresh pickers, select the new ones. */
export function wireUploads() {
  for (const input of document.querySelectorAll("input.upload-input")) {
    input.addEventListener("change", async () => {
      const form = input.form;
      const files = Array.from(input.files || []);
      if (!files.length) return;
      const msgId = form.querySelector(".msg")?.id || `${form.id.split("-")[0]}-msg`;
      const ids = [];
      const picker = form.querySelector("select.model-picker");
      const chosen = picker && picker.selectedOptions[0];
      const model = chosen && chosen.dataset.kind === "file" ? chosen.value : undefined;
      for (const f of files) {
        try {
          const rec = await uploadRecording(f, model);
          ids.push(String(rec.id));
          toast(`uploaded ${f.name}`);
        } catch (err) {
          showMsg(msgId, `${f.name}: ${errorText(err)}`);
        }
      }
      input.value = "";
      if (!ids.length) return;
      showMsg(msgId, "");
      const target = form.querySelector("select.recording-select");
      await refreshRecordings();
      if (target) {
        for (const opt of target.options) if (ids.includes(opt.value)) opt.selected = true;
        if (!target.multiple) target.value = ids[ids.length - 1];
        target.dispatchEvent(new Event("change"));
      }
    });
  }
}

/** Store a job's model.json as a model of /api/models, so Simulate and Diagnose can pick it. */
async function keepModel(jobId, url, label, button) {
  button.disabled = true;
  try {
    const resp = await fetch(url);
    if (!resp.ok) throw new Error(`model.json: HTTP ${resp.status}`);
    const description = await resp.json();
    const name = `${label} ${String(jobId).slice(0, 8)}${description && description.name ? ` (${description.name})` : ""}`;
    // a model file (it has states) is stored as one; the vehicle's description as a description
    const body = description && description.states ? { name: name.slice(0, 200), file: JSON.stringify(description), format: "json" }
      : { name: name.slice(0, 200), description };
    const stored = await api("/api/models", { json: body });
    await refreshModels();
    toast(`stored as model ${stored.id}: pick it in Simulate or Diagnose`);
    button.textContent = "Stored as a model ✓";
  } catch (err) {
    toast(`could not store the model: ${errorText(err)}`, "error");
    button.disabled = false;
  }
}

export function filesList(boxId, jobId, files, urlOf, modelLabel = "trained") {
  const box = $(boxId);
  if (!box) return;
  box.replaceChildren();
  const names = Array.isArray(files) ? files : (files && typeof files === "object" ? Object.keys(files) : []);
  if (!names.length) { box.hidden = true; return; }
  box.hidden = false;
  box.append(el("h3", {}, "Files"),
    el("ul", {}, names.map((n) => el("li", {}, el("a", { href: urlOf(jobId, n), target: "_blank", rel: "noopener" }, n)))));
  if (names.includes("model.json")) {
    const button = el("button", { type: "button", class: "small", "data-action": "keep-model" }, "Keep model.json as a model");
    button.addEventListener("click", () => keepModel(jobId, urlOf(jobId, "model.json"), modelLabel, button));
    box.append(button);
  }
}

export { isActive, isSuccess };
