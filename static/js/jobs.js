// Jobs tab: every job with its status, progress bar, message or error in words, timings, a
// cancel button for queued and running ones, and "show" to open a finished result in its tab.
// Polls /api/jobs while any job is active or the tab is open.

import { api, asList, cancelJob, isActive, isSuccess, describeDetail } from "./api.js";
import { $, el, toast, errorText, fmtTime, duration, progressBar, statusBadge } from "./ui.js";

let opener = () => {};
const VIEWABLE = new Set(["simulate", "train", "reproduce", "diagnose"]);
let timer = null;
let lastActive = 0;

/** main.js tells us how to open a finished job's result in its tab. */
export function setOpener(fn) { opener = fn; }

/** A tab just submitted a job: refresh soon so the badge and table follow it. */
export function noteJob() {
  schedule(300);
}

function schedule(ms) {
  clearTimeout(timer);
  timer = setTimeout(refreshJobs, ms);
}

function tabVisible() {
  const panel = $("panel-jobs");
  return panel && !panel.hidden;
}

function jobRow(job) {
  const active = isActive(job.status);
  const errText = job.error ? describeDetail(job.error) : "";
  const actions = el("td", { class: "actions" });
  if (active) {
    actions.append(el("button", { type: "button", class: "small danger", "data-action": "cancel", onclick: async () => {
      try {
        await cancelJob(job.id);
        toast(`cancel requested for ${job.kind} ${String(job.id).slice(0, 8)}`);
      } catch (err) { toast(errorText(err), "error"); }
      schedule(200);
    } }, "Cancel"));
    if (VIEWABLE.has(job.kind)) {
      actions.append(" ", el("button", { type: "button", class: "small", "data-action": "watch", onclick: () => opener(job) }, "Watch"));
    }
  } else if (isSuccess(job.status) && (VIEWABLE.has(job.kind) || job.kind === "synth")) {
    actions.append(el("button", { type: "button", class: "small", "data-action": "show", onclick: () => opener(job) }, "Show"));
  }
  const pct = Math.round((Number(job.progress) || 0) * 100);
  return el("tr", { class: `job-row status-row-${String(job.status).toLowerCase()}`, "data-job-id": job.id },
    el("td", { class: "mono", title: job.id }, String(job.id).slice(0, 8)),
    el("td", {}, job.kind || "—"),
    el("td", {}, statusBadge(job.status)),
    el("td", { class: "progress-cell" }, progressBar(job.progress, job.status), el("span", { class: "pct" }, `${pct}%`)),
    el("td", { class: errText ? "error-text" : "" }, errText || job.message || ""),
    el("td", { class: "nowrap" }, fmtTime(job.created_at)),
    el("td", { class: "nowrap" }, duration(job)),
    actions);
}

export async function refreshJobs() {
  clearTimeout(timer);
  const kind = $("jobs-kind").value;
  const status = $("jobs-status").value;
  const q = new URLSearchParams({ limit: "100" });
  if (kind) q.set("kind", kind);
  if (status) q.set("status", status);
  let jobs = [];
  try {
    jobs = asList(await api(`/api/jobs?${q}`), "jobs");
  } catch (err) {
    if (tabVisible()) toast(`could not list jobs: ${errorText(err)}`, "error");
    schedule(5000);
    return;
  }
  const body = $("jobs-table").querySelector("tbody");
  body.replaceChildren(...jobs.map(jobRow));
  $("jobs-empty").hidden = jobs.length > 0;
  $("jobs-table").hidden = jobs.length === 0;

  const active = jobs.filter((j) => isActive(j.status)).length;
  const badge = $("jobs-active-count");
  if (!kind && !status) {
    badge.textContent = String(active);
    badge.hidden = active === 0;
    lastActive = active;
  }
  if (active || lastActive || tabVisible()) schedule(active ? 1500 : 4000);
}

export function initJobs() {
  $("jobs-refresh").addEventListener("click", refreshJobs);
  $("jobs-kind").addEventListener("change", refreshJobs);
  $("jobs-status").addEventListener("change", refreshJobs);
  refreshJobs();
}
