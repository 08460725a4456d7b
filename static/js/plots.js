// Plotly helpers: one look for every plot, responsive sizing, and resizing when a hidden tab
// becomes visible (Plotly measures its container when it draws).

const CONFIG = { responsive: true, displaylogo: false, scrollZoom: false,
  modeBarButtonsToRemove: ["lasso2d", "select2d"] };

const COLORS = {
  alpha: "#6f42c1", recorded: "#212529", model: "#d6336c", nominal: "#868e96",
  corrected: "#2b8a3e", beta: "#1971c2", H: "#e67700", V: "#0c8599", train: "#1971c2",
  validation: "#e8590c", error: "#c92a2a",
};
export { COLORS };

function plotly() {
  if (typeof window.Plotly === "undefined") throw new Error("Plotly did not load from /vendor/plotly.min.js");
  return window.Plotly;
}

export function baseLayout(title, extra = {}) {
  return {
    title: title ? { text: title, x: 0.01, xanchor: "left", y: 0.99, yref: "container", yanchor: "top", font: { size: 14 } } : undefined,
    margin: { l: 64, r: 16, t: title ? 58 : 30, b: 44 },
    autosize: true,
    hovermode: "x unified",
    legend: { orientation: "h", x: 0, xanchor: "left", y: 1.0, yanchor: "bottom", bgcolor: "rgba(255,255,255,0)" },
    paper_bgcolor: "rgba(0,0,0,0)",
    plot_bgcolor: "#fff",
    font: { family: "system-ui, -apple-system, Segoe UI, Roboto, sans-serif", size: 12 },
    ...extra,
  };
}

export function axis(title, extra = {}) {
  return { title: { text: title }, zeroline: false, gridcolor: "#e9ecef", automargin: true, ...extra };
}

export function line(x, y, name, color, extra = {}) {
  return { type: "scatter", mode: "lines", x, y, name, line: { color, width: 1.6, ...(extra.line || {}) },
    ...Object.fromEntries(Object.entries(extra).filter(([k]) => k !== "line")) };
}

const pending = new Map();
const generation = new Map();  // bumped by purge(): queued redraws of the old content are dropped

/**
 * Draw (or redraw) a plot into a container by id; shows the container. Redraws of one plot are
 * queued: Plotly.react is asynchronous and two overlapping calls can leave stale axes.
 * Arrays are copied so that Plotly sees new data even when the caller grows its arrays in place.
 */
export function draw(id, traces, layout) {
  const node = document.getElementById(id);
  if (!node) return null;
  node.hidden = false;
  node.classList.add("has-plot");
  const data = traces.map((t) => ({ ...t, x: Array.isArray(t.x) ? t.x.slice() : t.x, y: Array.isArray(t.y) ? t.y.slice() : t.y }));
  const lib = plotly();
  const gen = generation.get(id) || 0;
  const next = (pending.get(id) || Promise.resolve())
    .catch(() => undefined)
    .then(() => ((generation.get(id) || 0) === gen ? lib.react(node, data, layout, CONFIG) : undefined));
  pending.set(id, next);
  next.finally(() => { if (pending.get(id) === next) pending.delete(id); }).catch(() => undefined);
  return next;
}

export function purge(id) {
  generation.set(id, (generation.get(id) || 0) + 1);
  const node = document.getElementById(id);
  if (!node) return;
  if (window.Plotly && node.classList.contains("js-plotly-plot")) window.Plotly.purge(node);
  node.classList.remove("has-plot");
  node.replaceChildren();
}

/** Append points to a live plot's traces (one array per trace). */
export function extend(id, xs, ys) {
  const node = document.getElementById(id);
  if (!node || !node.classList.contains("js-plotly-plot")) return;
  const idx = ys.map((_, i) => i);
  plotly().extendTraces(node, { x: xs, y: ys }, idx);
}

/** Resize the plots inside a container (after its tab became visible). */
export function resizeWithin(root) {
  if (!window.Plotly || !root) return;
  for (const node of root.querySelectorAll(".js-plotly-plot")) {
    try { window.Plotly.Plots.resize(node); } catch (_) { /* not drawn yet */ }
  }
}

/** Relative time in seconds from the first sample, so mission time 419 s reads as 0. */
export function relTime(t) {
  if (!Array.isArray(t) || !t.length) return [];
  const t0 = Number(t[0]);
  return t.map((v) => Number(v) - t0);
}

export function isNumArray(a) {
  return Array.isArray(a) && a.length > 0 && a.some((v) => v !== null && Number.isFinite(Number(v)));
}

/** First element of a list (batched results), the value itself otherwise. */
export function first(v) {
  return Array.isArray(v) ? v[0] : v;
}

/**
 * The Fig. 2 series of a result: `plots` may be one set of columns, a list of them (one per
 * recording) or sets by name ({test: {...}, train: {...}}); prefer the test set.
 */
export function pickSeries(plots) {
  if (!plots || typeof plots !== "object") return null;
  if (Array.isArray(plots)) return pickSeries(plots[0]);
  if (Array.isArray(plots.t)) return plots;
  for (const key of ["test", "validation", "train"]) if (plots[key] && Array.isArray(plots[key].t)) return plots[key];
  const named = Object.values(plots).find((v) => v && typeof v === "object" && Array.isArray(v.t));
  return named || null;
}
