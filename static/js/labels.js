// Names a reader sees, for the internal identifiers of results: channels with units, the state
// equations, drivers of a mismatch, the experiment's arms and the candidate modules. The Python
// reports use the same words (core/diagnose/labels.py, core/learning/reproduce.py arm_labels).

/** CSV column -> [symbol, unit]. */
export const CHANNELS = {
  t: ["t", "s"], alpha_deg: ["α", "deg"], H_m: ["H", "m"], xi_deg: ["ξ", "deg"], lambda_deg: ["λ", "deg"],
  V_mps: ["V", "m/s"], gamma_deg: ["γ", "deg"], A_deg: ["A", "deg"], beta_deg: ["β", "deg"],
};

/** A model file's columns (column -> {name, unit}); the vehicle's symbols stay as they are. */
export function registerChannels(map) {
  for (const [column, v] of Object.entries(map || {})) {
    if (!CHANNELS[column] && v && v.name) CHANNELS[column] = [v.name, v.unit && v.unit !== "1" ? v.unit : ""];
  }
}

/** Model variable names (equations, module inputs, drivers) -> symbol. */
const VARIABLES = { H: "H", xi: "ξ", lambda: "λ", V: "V", gamma: "γ", A: "A", alpha: "α", beta: "β", q: "q",
  alpha_flown: "α flown" };

export function channelSymbol(c) { return (CHANNELS[c] || [c])[0]; }
export function channelUnit(c) { return (CHANNELS[c] || [c, ""])[1]; }
/** "A (deg)" for A_deg; unknown names pass through. */
export function channelLabel(c) { const [s, u] = CHANNELS[c] || [c, ""]; return u ? `${s} (${u})` : s; }
/** The equation of a state: "A′" for A, "ξ′" for xi. */
export function equationLabel(e) { return VARIABLES[e] ? `${VARIABLES[e]}′` : String(e); }

/** A driver of the mismatch in words; `tau` is elapsed time, not the failure amplitude τ. */
export function driverLabel(d) {
  if (d === "tau") return "elapsed time t − t₀";
  if (d === "q") return "dynamic pressure q";
  return VARIABLES[d] || String(d);
}

const ARMS = {
  paper: "paper (reported)",
  nominal: "nominal model, untrained",
  semi_empirical_5: "semi-empirical, the paper's protocol (1–5–1)",
  semi_empirical_best: "semi-empirical, module chosen by validation",
  semi_empirical_shape_paper_data: "the chosen module on the paper's sequences",
  narx: "NARX black box",
};
/** Short names for legends. */
const ARMS_SHORT = {
  semi_empirical_5: "paper's protocol (1–5–1)", semi_empirical_best: "chosen module",
  semi_empirical_shape_paper_data: "chosen module, paper's data", nominal: "nominal", narx: "NARX",
};

/** The label an arm of the experiment carries (`result[arm].label`), else a readable default. */
export function armLabel(key, entry) {
  if (entry && typeof entry.label === "string" && entry.label) return entry.label;
  return ARMS[key] || readable(key);
}
export function armShort(key) { return ARMS_SHORT[key] || armLabel(key); }

/** A candidate module id of the experiment ("rbf_60_0.01", "correction_20_0.0") in words. */
export function candidateLabel(id) {
  const m = /^(rbf|correction|mlp)_(\d+)(?:_([\d.e+-]+))?$/.exec(String(id));
  if (!m) return readable(id);
  const [, kind, n, w] = m;
  const what = kind === "rbf" ? `nominal C_L + ${n}-unit RBF correction` : kind === "correction"
    ? `nominal C_L + ${n}-unit MLP correction` : `1–${n}–1 MLP`;
  return Number(w) > 0 ? `${what} (smoothness ${w})` : what;
}

/** The ratios of the experiment's test RMSE in words. */
export function ratioLabel(key) {
  const m = /^(\w+?)_over_(\w+?)_test_rmse$/.exec(String(key));
  const names = { best: "chosen module", narx: "NARX", paper: "paper", nominal: "nominal" };
  return m ? `${names[m[1]] || m[1]} / ${names[m[2]] || m[2]}` : readable(key);
}

/** Any other identifier: underscores to spaces. */
export function readable(id) { return String(id).replaceAll("_", " "); }
