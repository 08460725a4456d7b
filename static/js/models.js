// The model pickers (Simulate, Train) and what the chosen model changes: the vehicle's
// description keeps the paper's forms and plots; a model file (GET /api/models/{id}: its
// controls, outputs, constants, slots, alternatives with units) gets forms built from it.
// Uploading a model file (.toml, .json) stores it (POST /api/models, parsed by the server,
// never executed) and picks it.

import { api, asList } from "./api.js";
import { $, el, toast, errorText, showMsg, selectedValues, recordingById } from "./ui.js";
import { registerChannels } from "./labels.js";

let models = [];
let current = { id: "", kind: "description", summary: null, name: "the paper's model" };
const listeners = [];

export function currentModel() { return current; }
export function isFileModel() { return current.kind === "file"; }
/** fn(model) after every change of the chosen model. */
export function onModelChange(fn) { listeners.push(fn); }

function label(m) {
  if (m.id === "paper") return "Reentry vehicle (default)";
  if (m.id === "reentry") return "reentry.toml (built in)";
  const name = String(m.name || m.id);
  return `${name.length > 28 ? `${name.slice(0, 27)}…` : name} (${String(m.id).slice(0, 6)})`;
}

export async function refreshModelPickers() {
  try {
    models = asList(await api("/api/models"), "models");
  } catch (err) {
    toast(`could not list models: ${errorText(err)}`, "error");
    return;
  }
  for (const select of document.querySelectorAll("select.model-picker")) {
    const keep = select.value;
    select.replaceChildren(...models.map((m) => el("option", { value: m.id === "paper" ? "" : m.id,
      dataset: { kind: m.kind || "description" } }, label(m))));
    select.value = keep;
    if (select.value !== keep) select.value = "";
  }
}

const unitText = (u) => (u && u !== "1" ? ` (${u})` : "");
const names = (vs) => vs.map((v) => `${v.name}${unitText(v.unit)}`).join(", ");

function summaryLines(s) {
  const out = [];
  if (s.description) out.push(el("div", {}, s.description));
  const row = (k, v) => (v ? out.push(el("div", {}, el("b", {}, `${k}: `), v)) : null);
  row("states", names(s.states));
  row("algebraic", names(s.algebraic));
  row("controls", names(s.controls));
  row("outputs", names(s.outputs));
  row("slots", s.slots.map((x) => `${x.name}(${x.inputs.map((i) => i.name).join(", ")})${x.trainable ? " neural" : ""}`).join(", "));
  row("integrator", `Radau IIA ${s.integrator.stages} stages, step ${s.integrator.dt_s} s, ${{ ode: "ODE", index1: "index-1 DAE", index2: "index-2 DAE (constraints)" }[s.index] || s.index}`);
  return out;
}

function check(group, value, text, checked, title) {
  return el("label", { class: "check", title: title || null },
    el("input", { type: "checkbox", name: group, value, checked: checked || null }), text);
}

function fill(form, group, items) {
  for (const box of form.querySelectorAll(`.checks[data-group="${group}"]`)) {
    box.replaceChildren(...(items.length ? items : [el("p", { class: "hint" }, "none in this model")]));
    box.closest("fieldset").dataset.empty = items.length ? "" : "1";
  }
}

/** Show the vehicle's or the model file's parts of the forms, and build the latter. */
function applyModel() {
  const file = current.kind === "file";
  document.body.dataset.modelKind = file ? "file" : "description";
  for (const n of document.querySelectorAll(".vehicle-only")) n.hidden = file;
  for (const n of document.querySelectorAll(".file-only")) n.hidden = !file;
  $("brand-sub").textContent = `semi-empirical DAE models · ${file ? current.summary.name : "reentry vehicle"}`;
  for (const select of document.querySelectorAll("select.model-picker")) select.value = current.id;
  if (!file) {
    $("sim-controls-legend").textContent = "Angle of attack α";
    for (const n of document.querySelectorAll(".reduction-field")) n.hidden = false;
    return;
  }
  const s = current.summary;
  registerChannels(Object.fromEntries([...s.states, ...s.algebraic, ...s.controls, ...s.outputs]
    .map((v) => [v.column, { name: v.name, unit: v.unit }])));
  $("sim-model-summary").replaceChildren(...summaryLines(s));
  $("sim-controls-legend").textContent = s.controls.length ? `Controls: ${names(s.controls)}` : "Controls: none";
  for (const n of document.querySelectorAll(".reduction-field")) n.hidden = s.index !== "index2";
  const sim = $("sim-form");
  sim.elements.dt.value = String(s.integrator.dt_s);
  sim.elements.stages.value = String(s.integrator.stages);
  const train = $("train-form");
  const alts = s.alternatives.map((a) => check("alternative", a.name, `${a.name}: ${a.description}`, false));
  fill(sim, "alternative", alts);
  fill(train, "alternative", s.alternatives.map((a) => check("alternative", a.name, `${a.name}: ${a.description}`, false)));
  for (const n of document.querySelectorAll(".alternatives-field")) n.hidden = !s.alternatives.length;
  fill(train, "slot", s.slots.filter((x) => x.trainable).map((x, i) => check("slot", x.name,
    `${x.name}${unitText(x.unit)} of ${x.inputs.map((v) => `${v.name} ∈ [${v.range.join(", ")}]`).join(", ")}` +
    `${x.law ? " — law + neural correction" : " — neural"}`, i === 0, x.description)));
  fill(train, "constant", s.constants.map((c) => check("constant", c.name,
    `${c.name} = ${c.value}${unitText(c.unit)}${c.bounds ? ` ∈ [${c.bounds.join(", ")}]` : ""}`, false, c.description)));
  const observable = [...s.states, ...s.algebraic, ...s.outputs].filter((v) => v.sigma !== null && v.sigma !== undefined);
  const outputs = observable.filter((v) => v.kind === "output");
  fill(train, "observe_file", observable.map((v) => check("observe_file", v.column,
    `${v.name}${unitText(v.unit)}, σ ${v.sigma}`, outputs.length ? v.kind === "output" : true, v.description)));
  for (const box of train.querySelectorAll('input[name="observe_file"]')) {
    box.dataset.kind = (observable.find((v) => v.column === box.value) || {}).kind || "";
    box.dataset.default = box.checked ? "1" : "";
  }
  matchObserved();
}

/** The train form's observed-channel boxes matched to the chosen recordings: a channel one of
 * them lacks is unticked and disabled (the job would refuse it, naming the column); a channel
 * they all hold is enabled again with the model's default tick (outputs first). */
export function matchObserved() {
  const train = $("train-form");
  if (!train || current.kind !== "file") return;
  const chosen = selectedValues(train.elements.recordings).map(recordingById).filter(Boolean);
  for (const box of train.querySelectorAll('input[name="observe_file"]')) {
    const label = box.closest("label");
    const held = chosen.every((r) => Array.isArray(r.columns) && r.columns.includes(box.value));
    if (!held) {
      box.checked = false;
      box.disabled = true;
      label.classList.add("absent");
      label.dataset.note = "not in the chosen recording";
    } else if (box.disabled) {
      box.disabled = false;
      box.checked = box.dataset.default === "1";
      label.classList.remove("absent");
      delete label.dataset.note;
    }
  }
}

export async function selectModel(id) {
  try {
    if (!id) {
      const paper = models.find((m) => m.id === "paper");
      current = { id: "", kind: "description", summary: paper ? paper.summary : null, name: "the paper's model" };
    } else {
      const m = await api(`/api/models/${encodeURIComponent(id)}`);
      current = { id, kind: m.kind || "description", summary: m.summary, name: m.name };
    }
  } catch (err) {
    toast(`could not read the model: ${errorText(err)}`, "error");
    current = { id: "", kind: "description", summary: null, name: "the paper's model" };
  }
  applyModel();
  for (const fn of listeners) fn(current);
}

async function uploadModelFile(input) {
  const f = input.files && input.files[0];
  if (!f) return;
  showMsg("sim-msg", "");
  try {
    const text = await f.text();
    const format = f.name.toLowerCase().endsWith(".json") ? "json" : "toml";
    const stored = await api("/api/models", { json: { file: text, format } });
    await refreshModelPickers();
    await selectModel(stored.id);
    toast(`stored ${f.name} as model ${stored.name}`);
  } catch (err) {
    showMsg("sim-msg", `${f.name}: ${errorText(err)}`);
  } finally {
    input.value = "";
  }
}

export async function initModels() {
  for (const select of document.querySelectorAll("select.model-picker")) {
    select.addEventListener("change", () => selectModel(select.value));
  }
  $("model-upload").addEventListener("change", (ev) => uploadModelFile(ev.currentTarget));
  document.addEventListener("models-changed", () => refreshModelPickers());
  document.addEventListener("recordings-changed", () => matchObserved());
  $("train-form").elements.recordings.addEventListener("change", () => matchObserved());
  await refreshModelPickers();
  await selectModel("");
}
