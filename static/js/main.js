// Entry point: tab switching (kept in the URL hash), the health badge, and wiring the tabs.
//
// The dashboard is plain ES modules, no build step, and talks to the REST API alone:
//   api.js       fetch wrapper (token prompt on 401, errors in words), job results, following a job
//                (server-sent events with ?after=N resumption, plus polling of the job record)
//   ui.js        DOM helpers, job progress line, recording/model pickers, uploads
//   plots.js     Plotly helpers (Plotly itself is /vendor/plotly.min.js from the installed package)
//   simulate.js  Simulate tab        train.js  Train / Reproduce tab
//   diagnose.js  Diagnose tab        jobs.js   Jobs tab
//   params.js    form defaults and limits from the server's parameter models (GET /api/kinds)
//   models.js    the model pickers; forms built from a model file's summary (GET /api/models/{id})
//   modelplots.js  plots of any model's inputs, states, algebraic variables, outputs and errors
// The service's CSP allows scripts from the origin only: no inline code anywhere.

import { api, isActive, isSuccess } from "./api.js";
import { $, renderJobLine, rememberedJobs, refreshRecordings, refreshModels, wireUploads, toast, errorText } from "./ui.js";
import { resizeWithin } from "./plots.js";
import { initSimulate, showSimulationJob, followSimulation } from "./simulate.js";
import { initTrain, showTrainJob, followTraining } from "./train.js";
import { initDiagnose, showDiagnoseJob, followDiagnosis } from "./diagnose.js";
import { initJobs, refreshJobs, setOpener } from "./jobs.js";
import { applyParameterDefaults } from "./params.js";
import { initModels } from "./models.js";

const TABS = ["simulate", "train", "diagnose", "jobs"];

export function showTab(name) {
  if (!TABS.includes(name)) name = "simulate";
  for (const t of TABS) {
    const panel = $(`panel-${t}`);
    const tab = $(`tab-${t}`);
    const on = t === name;
    panel.hidden = !on;
    tab.setAttribute("aria-selected", on ? "true" : "false");
    tab.classList.toggle("active", on);
    tab.tabIndex = on ? 0 : -1;
  }
  if (location.hash !== `#${name}`) history.replaceState(null, "", `#${name}`);
  // Plotly sized hidden plots to a default; fit them to the now-visible panel.
  requestAnimationFrame(() => resizeWithin($(`panel-${name}`)));
  if (name === "jobs") refreshJobs();
}

async function health() {
  const box = $("health");
  try {
    const h = await api("/api/health");
    const status = (h && (h.status || h.state)) || "ok";
    box.textContent = `● ${status}`;
    box.title = h && typeof h === "object" ? Object.entries(h).map(([k, v]) => `${k}: ${typeof v === "object" ? JSON.stringify(v) : v}`).join("\n") : String(h);
    box.className = "health ok";
  } catch (err) {
    box.textContent = "● offline";
    box.title = errorText(err);
    box.className = "health down";
  }
}

/** "Show" / "Watch" in the Jobs tab: open the job in its tab, following it while it runs. */
async function openJob(job) {
  const running = isActive(job.status);
  try {
    if (job.kind === "simulate") {
      showTab("simulate");
      if (!running) renderJobLine("sim-job", job);
      await (running ? followSimulation(job) : showSimulationJob(job.id, job.params));
    } else if (job.kind === "train" || job.kind === "reproduce") {
      showTab("train");
      await (running ? followTraining(job) : showTrainJob(job));
    } else if (job.kind === "diagnose") {
      showTab("diagnose");
      await (running ? followDiagnosis(job) : showDiagnoseJob(job));
    } else if (job.kind === "synth") {
      await refreshRecordings();
      showTab("diagnose");
      toast("its recordings are in the Diagnose pickers");
    } else {
      toast(`no view for ${job.kind} jobs`);
    }
  } catch (err) {
    toast(`could not open the result: ${errorText(err)}`, "error");
  }
}

/** After a reload: show (or keep following) the last job each tab had. */
async function restoreJobs() {
  const views = {
    simulate: (job, running) => (running ? followSimulation(job) : showSimulationJob(job.id, job.params)),
    train: (job, running) => (running ? followTraining(job) : showTrainJob(job)),
    diagnose: (job, running) => (running ? followDiagnosis(job) : showDiagnoseJob(job)),
  };
  for (const [tab, id] of Object.entries(rememberedJobs())) {
    if (!views[tab] || !id) continue;
    api(`/api/jobs/${encodeURIComponent(id)}`)
      .then((job) => {
        renderJobLine(JOB_LINES[tab], job);
        if (!isActive(job.status) && !isSuccess(job.status)) return null;
        return views[tab](job, isActive(job.status));
      })
      .catch(() => { /* the job is gone (deleted, new data dir): nothing to restore */ });
  }
}

const JOB_LINES = { simulate: "sim-job", train: "train-job", diagnose: "diag-job" };

function init() {
  for (const t of TABS) $(`tab-${t}`).addEventListener("click", () => showTab(t));
  // arrow keys move between tabs (WAI-ARIA tabs pattern)
  document.querySelector(".tabs").addEventListener("keydown", (ev) => {
    if (ev.key !== "ArrowRight" && ev.key !== "ArrowLeft") return;
    const current = TABS.findIndex((t) => $(`tab-${t}`).getAttribute("aria-selected") === "true");
    const next = TABS[(current + (ev.key === "ArrowRight" ? 1 : TABS.length - 1)) % TABS.length];
    showTab(next);
    $(`tab-${next}`).focus();
    ev.preventDefault();
  });
  window.addEventListener("hashchange", () => showTab(location.hash.slice(1)));
  // Narrow windows: refit plots when the layout reflows.
  let resizeTimer = null;
  window.addEventListener("resize", () => {
    clearTimeout(resizeTimer);
    resizeTimer = setTimeout(() => resizeWithin(document.querySelector(".panel:not([hidden])")), 150);
  });
  initSimulate();
  initTrain();
  initDiagnose();
  wireUploads();
  setOpener(openJob);
  showTab(location.hash.slice(1) || "simulate");
  initJobs();
  refreshRecordings();
  refreshModels();
  health();
  applyParameterDefaults().then(() => initModels());
  setInterval(health, 30000);
  restoreJobs();
  if (typeof window.Plotly === "undefined") toast("Plotly did not load from /vendor/plotly.min.js: plots are unavailable", "error");
  document.body.dataset.ready = "1";
}

init();
