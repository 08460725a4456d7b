// The REST client: every call to the semidae service goes through here.
// It adds the optional API token, turns {"detail": ...} errors into sentences, and follows a job
// through server-sent events with a polling fallback (the events stream may drop or be absent).

const TOKEN_KEY = "semidae.token";
const MUTATING = new Set(["POST", "PUT", "PATCH", "DELETE"]);
export const ACTIVE_STATUSES = new Set(["queued", "pending", "running", "submitted", "started"]);
const SUCCESS_STATUSES = new Set(["succeeded", "success", "done", "completed", "finished", "ok"]);

export class ApiError extends Error {
  constructor(status, message, detail) {
    super(message);
    this.status = status;
    this.detail = detail;
  }
}

export function isActive(status) {
  return ACTIVE_STATUSES.has(String(status || "").toLowerCase());
}

export function isSuccess(status) {
  return SUCCESS_STATUSES.has(String(status || "").toLowerCase());
}

/** Turn FastAPI/pydantic error details into a readable sentence naming the field. */
export function describeDetail(detail) {
  if (detail == null) return "";
  if (typeof detail === "string") return detail;
  if (Array.isArray(detail)) {
    return detail.map((d) => {
      if (d && typeof d === "object") {
        const loc = Array.isArray(d.loc) ? d.loc.filter((p) => p !== "body").join(".") : d.loc || d.field || "";
        const msg = d.msg || d.message || JSON.stringify(d);
        return loc ? `${loc}: ${msg}` : msg;
      }
      return String(d);
    }).join("; ");
  }
  if (typeof detail === "object") {
    const field = detail.field || detail.loc || "";
    const msg = detail.message || detail.msg || detail.error || JSON.stringify(detail);
    return field ? `${field}: ${msg}` : msg;
  }
  return String(detail);
}

function authHeaders() {
  const token = sessionStorage.getItem(TOKEN_KEY);
  return token ? { Authorization: `Bearer ${token}` } : {};
}

let tokenPrompt = null;

/** Ask for the API token once (a modal form); resolves true when a token was entered. */
function askToken() {
  if (tokenPrompt) return tokenPrompt;
  const dialog = document.getElementById("token-dialog");
  const input = document.getElementById("token-input");
  const form = document.getElementById("token-form");
  const cancel = document.getElementById("token-cancel");
  tokenPrompt = new Promise((resolve) => {
    const finish = (ok) => {
      form.removeEventListener("submit", onSubmit);
      cancel.removeEventListener("click", onCancel);
      dialog.removeEventListener("cancel", onCancel);
      if (dialog.open) dialog.close();
      tokenPrompt = null;
      resolve(ok);
    };
    const onSubmit = (ev) => {
      ev.preventDefault();
      const value = input.value.trim();
      if (!value) return;
      sessionStorage.setItem(TOKEN_KEY, value);
      input.value = "";
      finish(true);
    };
    const onCancel = (ev) => { ev.preventDefault(); finish(false); };
    form.addEventListener("submit", onSubmit);
    cancel.addEventListener("click", onCancel);
    dialog.addEventListener("cancel", onCancel);
    input.value = "";
    if (typeof dialog.showModal === "function") dialog.showModal(); else dialog.setAttribute("open", "");
    input.focus();
  });
  return tokenPrompt;
}

/**
 * Call the API. opts: {method, json, form (FormData), raw (return the Response)}.
 * A 401 on a mutating request asks for the token once, then retries.
 */
export async function api(path, opts = {}) {
  const method = (opts.method || (opts.json || opts.form ? "POST" : "GET")).toUpperCase();
  const send = async () => {
    const headers = { Accept: "application/json", ...authHeaders() };
    let body;
    if (opts.json !== undefined) {
      headers["Content-Type"] = "application/json";
      body = JSON.stringify(opts.json);
    } else if (opts.form) {
      body = opts.form;
    }
    return fetch(path, { method, headers, body });
  };
  let resp = await send();
  if (resp.status === 401 && MUTATING.has(method)) {
    sessionStorage.removeItem(TOKEN_KEY);
    if (await askToken()) resp = await send();
  }
  if (opts.raw) return resp;
  const text = await resp.text();
  let data = null;
  if (text) {
    try { data = JSON.parse(text); } catch (_) { data = text; }
  }
  if (!resp.ok) {
    const detail = data && typeof data === "object" && "detail" in data ? data.detail : data;
    let msg = describeDetail(detail) || resp.statusText || "request failed";
    if (resp.status === 401) msg = `not authorised (${msg}); reload the page to enter the API token again`;
    throw new ApiError(resp.status, `${msg} (HTTP ${resp.status})`, detail);
  }
  return data;
}

/** Lists may come bare or wrapped ({items: [...]}, {jobs: [...]}, ...). */
export function asList(data, key) {
  if (Array.isArray(data)) return data;
  if (data && typeof data === "object") {
    for (const k of [key, "items", "data", "results"]) {
      if (k && Array.isArray(data[k])) return data[k];
    }
  }
  return [];
}

export function submitJob(kind, params) {
  return api("/api/jobs", { json: { kind, params } });
}

export function cancelJob(id) {
  return api(`/api/jobs/${encodeURIComponent(id)}`, { method: "DELETE" });
}

/** The JSON result of a succeeded job; the service wraps it as {id, kind, status, result}. */
export async function jobResult(id) {
  const data = await api(`/api/jobs/${encodeURIComponent(id)}/result`);
  if (data && typeof data === "object" && data.result && typeof data.result === "object" && "status" in data) {
    return data.result;
  }
  return data;
}

export function jobFileUrl(id, name) {
  return `/api/jobs/${encodeURIComponent(id)}/files/${encodeURIComponent(name)}`;
}

/** Upload a CSV; with `model` (a model file's id) it is checked against that model's columns. */
export async function uploadRecording(file, model) {
  const form = new FormData();
  form.append("file", file, file.name);
  if (model) form.append("model", model);
  return api("/api/recordings", { form });
}

/**
 * Follow a job to its end. handlers: {onJob(job), onEvent(event)}. Resolves with the final job
 * record (marked `detached` when stop() came first); rejects only on a network failure that
 * outlasts retries or an unknown job. Returns {id, promise, stop}.
 */
export function followJob(id, handlers = {}) {
  let stopped = false;
  let source = null;
  let lastEventId = -1;
  let pollTimer = null;
  let reconnectTimer = null;
  let streamEnded = false;
  const seen = new Set();
  const enc = encodeURIComponent(id);

  const deliver = (raw, evType, evId) => {
    const seq = evId !== undefined && evId !== null && evId !== "" ? evId : raw && raw.seq;
    if (seq !== undefined && seq !== null && seq !== "") {
      const n = Number(seq);
      if (Number.isFinite(n)) {
        if (seen.has(n)) return;
        seen.add(n);
        lastEventId = Math.max(lastEventId, n);
      }
    }
    if (typeof raw === "string") {
      try { raw = JSON.parse(raw); } catch (_) { raw = { message: raw }; }
    }
    let data = raw;
    if (!data || typeof data !== "object") return;
    if (!data.type && evType && evType !== "message") data = { ...data, type: evType };
    if (handlers.onEvent) handlers.onEvent(data);
  };

  const openStream = () => {
    if (stopped || typeof EventSource === "undefined") return;
    const url = `/api/jobs/${enc}/events` + (lastEventId > 0 ? `?after=${lastEventId}` : "");
    source = new EventSource(url);
    const onMsg = (ev) => {
      deliver(ev.data, ev.type, ev.lastEventId);
      if (ev.type === "end") { streamEnded = true; if (source) source.close(); source = null; }
    };
    source.onmessage = onMsg;
    for (const t of ["progress", "loss", "status", "log", "end"]) {
      source.addEventListener(t, onMsg);
    }
    source.onerror = () => {
      // The server closes the stream when the job ends; reopen from the last event while active.
      if (source) source.close();
      source = null;
      if (!stopped && !streamEnded) reconnectTimer = setTimeout(openStream, 2000);
    };
  };

  let settle = null;
  let lastJob = { id };
  const promise = new Promise((resolve, reject) => {
    settle = resolve;
    let failures = 0;
    const poll = async () => {
      if (stopped) return;
      try {
        const job = await api(`/api/jobs/${enc}`);
        failures = 0;
        lastJob = job;
        if (handlers.onJob) handlers.onJob(job);
        if (!isActive(job.status)) {
          // Let the events stream drain (its `end` event) so the last losses are drawn.
          const started = Date.now();
          const finish = () => {
            if (streamEnded || !source || Date.now() - started > 3000) { resolve(job); stop(); }
            else setTimeout(finish, 100);
          };
          setTimeout(finish, 100);
          return;
        }
      } catch (err) {
        failures += 1;
        if (err instanceof ApiError && err.status === 404) { stop(); reject(err); return; }
        if (failures > 20) { stop(); reject(err); return; }
      }
      pollTimer = setTimeout(poll, 1000);
    };
    poll();
  });

  /** Stop following; a caller still awaiting the promise gets the last job marked detached. */
  function stop() {
    if (!stopped && settle) settle({ ...lastJob, detached: true });
    stopped = true;
    if (source) source.close();
    source = null;
    clearTimeout(pollTimer);
    clearTimeout(reconnectTimer);
  }

  openStream();
  return { id, promise, stop };
}
