// Plots of any model file's run, labelled with the model's own names and units: the result's
// `channels` (CSV column -> {name, unit, kind, description}) says what each column is.
//   drawModelRun   simulate: one plot per kind of variable (inputs, states, algebraic
//                  variables, outputs) and unit; a recording's channels as markers beside them
//   drawModelFit   train: stacked rows of inputs, each observed channel recorded vs model,
//                  algebraic variables and the errors model − recorded

import { el } from "./ui.js";
import { draw, purge, baseLayout, axis, line, COLORS, isNumArray } from "./plots.js";

const KINDS = [["control", "Inputs"], ["state", "States"], ["algebraic", "Algebraic variables"], ["output", "Outputs"]];
const PALETTE = ["#1971c2", "#d6336c", "#2b8a3e", "#e67700", "#6f42c1", "#0c8599", "#c92a2a", "#5c940d"];

const unitText = (u) => (u && u !== "1" ? u : "");
// a dimensionless variable reads "(–)": every axis names its unit
const withUnit = (name, u) => `${name} (${unitText(u) || "–"})`;

/** [{kind, title, unit, columns}] of a result's channels, one group per kind and unit. */
function groups(channels, cols) {
  const out = [];
  for (const [kind, title] of KINDS) {
    const byUnit = new Map();
    for (const [c, info] of Object.entries(channels || {})) {
      if (info.kind !== kind || !isNumArray(cols[c])) continue;
      const u = unitText(info.unit);
      if (!byUnit.has(u)) byUnit.set(u, []);
      byUnit.get(u).push(c);
    }
    for (const [u, columns] of byUnit) out.push({ kind, title, unit: u, columns });
  }
  return out;
}

export function drawModelRun(containerId, result, recorded = null) {
  const box = document.getElementById(containerId);
  for (const node of box.querySelectorAll(".plot")) purge(node.id);
  box.replaceChildren();
  const cols = result.columns || {};
  const channels = result.channels || {};
  const t = cols.t || [];
  const rec = recorded && isNumArray(recorded.t) ? recorded : null;
  groups(channels, cols).forEach((g, i) => {
    const id = `${containerId}-${i}`;
    box.append(el("div", { class: "card plot", id, "data-kind": g.kind }));
    const traces = [];
    g.columns.forEach((c, k) => {
      const info = channels[c];
      const color = PALETTE[k % PALETTE.length];
      if (rec && g.kind !== "control" && isNumArray(rec[c])) {
        traces.push(line(rec.t, rec[c], `${info.name} recorded`, COLORS.recorded,
          { mode: "markers", marker: { size: 3, color: COLORS.recorded } }));
      }
      traces.push(line(t, cols[c], rec && isNumArray(rec[c]) && g.kind !== "control" ? `${info.name} model` : info.name, color,
        g.kind === "control" ? { line: { shape: "hv" } } : {}));
    });
    const names = g.columns.map((c) => channels[c].name).join(", ");
    draw(id, traces, baseLayout(`${g.title}: ${withUnit(names, g.unit)}`, {
      xaxis: axis("t (s)"), yaxis: axis(withUnit(names, g.unit)), showlegend: traces.length > 1 }));
  });
}

export function drawModelFit(id, result) {
  const plots = result.plots || {};
  const channels = result.channels || {};
  const model = plots.model || {};
  const recorded = plots.recorded || {};
  const errors = plots.errors || {};
  const t = plots.t || model.t || [];
  if (!isNumArray(t)) return;
  const rows = [];
  const traces = [];
  const yref = () => `y${rows.length === 1 ? "" : rows.length}`;
  const info = (c) => channels[c] || { name: c, unit: "" };
  for (const [c, v] of Object.entries(channels)) {
    if (v.kind !== "control" || !isNumArray(model[c])) continue;
    rows.push(withUnit(v.name, v.unit));
    traces.push(line(t, model[c], v.name, COLORS.alpha, { showlegend: false, line: { shape: "hv" }, yaxis: yref() }));
  }
  for (const c of Object.keys(errors)) {
    const v = info(c);
    rows.push(withUnit(v.name, v.unit));
    const ya = yref();
    if (isNumArray(recorded[c])) traces.push(line(t, recorded[c], `${v.name} recorded`, COLORS.recorded, { yaxis: ya }));
    if (isNumArray(model[c])) traces.push(line(t, model[c], `${v.name} model`, COLORS.model, { yaxis: ya, line: { dash: "dash" } }));
  }
  for (const [c, v] of Object.entries(channels)) {
    if (v.kind !== "algebraic" || !isNumArray(model[c])) continue;
    rows.push(withUnit(v.name, v.unit));
    traces.push(line(t, model[c], v.name, COLORS.beta, { showlegend: false, yaxis: yref() }));
  }
  for (const [c, e] of Object.entries(errors)) {
    const v = info(c);
    rows.push(withUnit(`error of ${v.name}`, v.unit));
    traces.push(line(t, e, `${v.name} model − recorded`, COLORS.error, { showlegend: false, yaxis: yref() }));
  }
  if (!rows.length) return;
  const n = rows.length;
  const gap = 0.05;
  const h = (1 - gap * (n - 1)) / n;
  const layout = baseLayout(`Fit on the training recording ${plots.recording || ""}`.trim(), {
    // rows tall enough for their titles ("error of rod_force (N)") and a top margin that holds the
    // title and the legend above the first row, not over it
    height: Math.max(380, 200 * n), margin: { l: 80, r: 16, t: 84, b: 44 },
    xaxis: axis("t (s)", { anchor: `y${n === 1 ? "" : n}` }),
  });
  rows.forEach((title, i) => {
    const top = 1 - i * (h + gap);
    layout[i === 0 ? "yaxis" : `yaxis${i + 1}`] = axis(title, { domain: [Math.max(0, top - h), top], exponentformat: "power" });
  });
  document.getElementById(id).style.minHeight = `${layout.height + 10}px`;
  draw(id, traces, layout);
}
