// Form defaults and limits from the server's job parameter models (GET /api/kinds), so the
// dashboard never repeats them: each form's inputs named like a parameter of its job kind get
// the schema's default (as their initial value), minimum and maximum.
import { api } from "./api.js";

// form id -> the job kind whose parameters its inputs carry
const FORMS = { "sim-form": "simulate", "train-form": "train", "repro-form": "reproduce", "synth-form": "synth" };

// The {type, default, minimum, maximum} of a JSON Schema property (Optional[...] is anyOf with null).
function leaf(prop) {
  const alt = (prop.anyOf || []).find((p) => p.type && p.type !== "null") || {};
  return { ...alt, ...prop };
}

export function applySchema(form, schema) {
  const props = (schema && schema.properties) || {};
  for (const [name, raw] of Object.entries(props)) {
    const prop = leaf(raw);
    for (const input of form.querySelectorAll(`[name="${name}"]`)) {
      if (input.type === "checkbox" && Array.isArray(prop.default)) {
        input.checked = prop.default.includes(input.value);
      } else if (input.type === "checkbox") {
        // a switch (reproduce's quick) keeps the page's choice: the dashboard opens on the fast demo
      } else if (prop.default !== undefined && prop.default !== null && !Array.isArray(prop.default)) {
        input.value = String(prop.default);
        input.defaultValue = String(prop.default);
      }
      if (input.type === "number") {
        if (prop.minimum !== undefined) input.min = String(prop.minimum);
        if (prop.maximum !== undefined) input.max = String(prop.maximum);
      }
      if (prop.description && !input.title) input.title = prop.description;
    }
  }
}

export async function applyParameterDefaults() {
  let kinds;
  try { kinds = await api("/api/kinds"); } catch { return; }  // an older server: keep the page's values
  const byName = Object.fromEntries((kinds || []).map((k) => [k.name, k.parameters]));
  for (const [id, kind] of Object.entries(FORMS)) {
    const form = document.getElementById(id);
    if (form && byName[kind]) applySchema(form, byName[kind]);
  }
}
