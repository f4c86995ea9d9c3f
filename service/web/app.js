// The featdet web app: pick a cloud, set parameters, run one job, follow it, look at the
// labelled cloud, list past jobs. It talks only to the server that served it, through
// the same public API as any client (POST /jobs, GET /jobs/{id}, .../results).
import { loadParameterFields, ParameterForm } from "./form.js";
import { readPly } from "./ply.js";
import { Viewer, webglAvailable } from "./viewer.js";

const config = JSON.parse(document.getElementById("featdet-config").textContent);
const ROOT = config.root || "";
const REL_RESULTS = "http://www.opengis.net/def/rel/ogc/1.0/results";
const UNFINISHED = new Set(["accepted", "running"]);
const POLL_MS = 400;
const $ = (id) => document.getElementById(id);

// -- HTTP ---------------------------------------------------------------------------
class ApiError extends Error {
  constructor(message, status, problem) {
    super(message);
    this.status = status;
    this.problem = problem;
  }
}

function headers(extra = {}) {
  const h = { Accept: "application/json", ...extra };
  const key = localStorage.getItem("featdet.apiKey");
  if (key) h.Authorization = `Bearer ${key}`;
  return h;
}

/** fetch; a non-2xx answer throws ApiError with the problem's detail. */
async function api(url, { method = "GET", body, accept } = {}) {
  const r = await fetch(url, { method, body, headers: headers(accept ? { Accept: accept } : {}) });
  if (!r.ok) {
    let problem = null;
    try { problem = await r.json(); } catch (e) { /* not JSON */ }
    const detail = problem && (problem.detail || problem.title);
    throw new ApiError(detail || `${r.status} ${r.statusText}`, r.status, problem);
  }
  return r;
}

const fetchJson = async (url) => (await api(url)).json();

/** POST /jobs with XMLHttpRequest, for its upload progress (fetch has none). */
function postJob(body, onProgress) {
  return new Promise((resolve, reject) => {
    const xhr = new XMLHttpRequest();
    xhr.open("POST", `${ROOT}/jobs`);
    for (const [k, v] of Object.entries(headers())) xhr.setRequestHeader(k, v);
    xhr.upload.onprogress = (e) => e.lengthComputable && onProgress(e.loaded / e.total);
    xhr.onerror = () => reject(new ApiError("the upload failed (connection lost?)", 0, null));
    xhr.onload = () => {
      let doc = null;
      try { doc = JSON.parse(xhr.responseText); } catch (e) { /* not JSON */ }
      if (xhr.status >= 200 && xhr.status < 300 && doc) resolve(doc);
      else reject(new ApiError((doc && (doc.detail || doc.title)) || `${xhr.status} ${xhr.statusText}`, xhr.status, doc));
    };
    xhr.send(body);
  });
}

// -- job status ---------------------------------------------------------------------
const statusEl = $("job-status");
const progressEl = $("job-progress");

function showStatus(info) {
  statusEl.classList.toggle("error", info.status === "failed");
  statusEl.replaceChildren();
  const word = document.createElement("span");
  word.className = "word";
  word.textContent = info.status;
  statusEl.append(word, ` · ${info.progress ?? 0}% · ${info.message || ""}`);
  statusEl.dataset.status = info.status;
  statusEl.dataset.jobId = info.jobID;
  progressEl.hidden = !UNFINISHED.has(info.status);
  progressEl.value = info.progress ?? 0;
}

function showError(message) {
  statusEl.classList.add("error");
  statusEl.textContent = message;
  statusEl.dataset.status = "error";
  progressEl.hidden = true;
}

// -- the form -----------------------------------------------------------------------
const fileInput = $("cloud-file");
const runButton = $("run");
let form = null;
let sampleFile = null;  // the sample, when "use the sample" was chosen

function chosenFile() {
  return fileInput.files && fileInput.files.length ? fileInput.files[0] : sampleFile;
}

function extensionOk(name) {
  const ext = name.includes(".") ? name.split(".").pop().toLowerCase() : "";
  return !config.extensions.length || config.extensions.includes(ext);
}

function updateRunButton() {
  const file = chosenFile();
  const ok = !!file && extensionOk(file.name) && !!form;
  runButton.disabled = !ok;
  $("file-name").textContent = file
    ? `${file.name} (${(file.size / 1e6).toFixed(file.size < 1e5 ? 3 : 1)} MB)` +
      (extensionOk(file.name) ? "" : ` — not a format this server reads (${config.extensions.join(", ")})`)
    : "";
}

fileInput.addEventListener("change", () => { sampleFile = null; updateRunButton(); });

$("use-sample").addEventListener("click", async () => {
  try {
    const blob = await (await api(`${ROOT}/samples/cube.ply`, { accept: "application/x-ply" })).blob();
    sampleFile = new File([blob], "cube.ply", { type: "application/x-ply" });
    fileInput.value = "";
    if (form) form.set("truth", "label");
    updateRunButton();
  } catch (e) {
    showError(`Could not fetch the sample: ${e.message}`);
  }
});

$("reset-params").addEventListener("click", () => form && form.reset());

async function setUpForm() {
  const formEl = $("params-form");
  try {
    const { fields, source } = await loadParameterFields(ROOT, fetchJson);
    form = new ParameterForm(formEl, fields, config.presets);
    formEl.dataset.source = source;
  } catch (e) {
    formEl.textContent = `Could not load the parameters: ${e.message}`;
  }
  updateRunButton();
}

$("params-form").addEventListener("submit", async (event) => {
  event.preventDefault();
  const file = chosenFile();
  if (!file || !form) return;
  let params;
  try {
    params = form.params();
  } catch (e) {
    showError(`Invalid parameter: ${e.message}`);
    return;
  }
  const body = new FormData();
  body.append("file", file, file.name);
  body.append("params", JSON.stringify(params));
  runButton.disabled = true;
  statusEl.classList.remove("error");
  statusEl.textContent = `uploading ${file.name}...`;
  statusEl.dataset.status = "uploading";
  try {
    const info = await postJob(body, (done) => {
      statusEl.textContent = `uploading ${file.name}: ${Math.round(100 * done)}%`;
      progressEl.hidden = false;
      progressEl.value = 100 * done;
    });
    names.set(info.jobID, file.name);
    history.replaceState(null, "", `#job=${info.jobID}`);  // a reload follows it on
    showStatus(info);
    refreshJobs();
    follow(info.jobID);
  } catch (e) {
    const field = e.problem && e.problem.field ? ` (${e.problem.field})` : "";
    showError(`${e.message}${field}`);
  } finally {
    updateRunButton();
  }
});

// -- following a job ----------------------------------------------------------------
let followed = null;  // the job whose status #job-status shows

async function follow(jobId) {
  followed = jobId;
  let last = "";
  while (followed === jobId) {
    let info;
    try {
      info = await fetchJson(`${ROOT}/jobs/${encodeURIComponent(jobId)}`);
    } catch (e) {
      showError(e.message);
      return;
    }
    if (followed !== jobId) return;
    showStatus(info);
    if (info.status !== last) refreshJobs();
    last = info.status;
    if (!UNFINISHED.has(info.status)) {
      if (info.status === "successful") openResult(jobId);
      return;
    }
    await new Promise((resolve) => setTimeout(resolve, POLL_MS));
  }
}

// -- the viewer ---------------------------------------------------------------------
const viewerEl = $("viewer");
const viewerMessage = $("viewer-message");
let viewer = null;
let opened = null;  // job id shown in the viewer

function ensureViewer() {
  if (viewer) return viewer;
  if (!webglAvailable()) throw new Error("this browser has no WebGL, so it cannot show the cloud");
  viewer = new Viewer(viewerEl);
  viewerEl.viewer = viewer;  // for the browser tests and the screenshot tool
  return viewer;
}

async function openResult(jobId) {
  opened = jobId;
  viewerEl.dataset.state = "loading";
  viewerMessage.hidden = false;
  viewerMessage.textContent = "Loading the labelled cloud...";
  markCurrent();
  try {
    const base = `${ROOT}/jobs/${encodeURIComponent(jobId)}/results`;
    const [buffer, results] = await Promise.all([
      api(`${base}?format=ply`, { accept: "application/x-ply" }).then((r) => r.arrayBuffer()),
      fetchJson(`${base}?format=json`),
    ]);
    if (opened !== jobId) return;
    const t0 = performance.now();
    const cloud = readPly(buffer);
    if (results.labels) delete results.labels;  // the PLY has them, typed
    const v = ensureViewer();
    v.show(cloud, spacingOf(results.parameters));
    viewerMessage.hidden = true;
    viewerEl.dataset.state = "ready";
    viewerEl.dataset.jobId = jobId;
    viewerEl.dataset.points = String(cloud.count);
    viewerEl.dataset.parseMs = String(Math.round(performance.now() - t0));
    showSummary(jobId, cloud, results);
    $("saliency-max").textContent = fmt(v.saliencyMax);
    history.replaceState(null, "", `#job=${jobId}`);
  } catch (e) {
    if (opened !== jobId) return;
    viewerEl.dataset.state = "error";
    viewerMessage.hidden = false;
    viewerMessage.textContent = `Cannot show job ${jobId}: ${e.message}`;
  }
}

/** The cloud's spacing as the detection resolved it, in the cloud's units. */
function spacingOf(parameters) {
  if (!parameters) return 0;
  for (const key of ["spacing", "mean_spacing", "spacing_abs"]) {
    if (typeof parameters[key] === "number" && parameters[key] > 0) return parameters[key];
  }
  return 0;
}

function fmt(v) {
  if (typeof v !== "number") return String(v);
  if (Number.isInteger(v)) return v.toLocaleString("en");
  return Math.abs(v) >= 100 ? v.toFixed(1) : Math.abs(v) >= 0.01 ? v.toFixed(3) : v.toExponential(2);
}

function showSummary(jobId, cloud, results) {
  const counts = results.counts || countLabels(cloud.labels);
  for (const [label, key] of [[0, "non_feature"], [1, "feature"], [2, "boundary"]]) {
    const el = document.querySelector(`[data-count="${label}"]`);
    el.textContent = counts[key] !== undefined ? `(${fmt(counts[key])})` : "";
  }
  const dl = $("result-summary");
  dl.replaceChildren();
  const add = (k, v) => {
    const dt = document.createElement("dt"); dt.textContent = k;
    const dd = document.createElement("dd"); dd.textContent = v;
    dl.append(dt, dd);
  };
  add("job", names.get(jobId) || jobId.slice(0, 8));
  add("points", fmt(cloud.count));
  for (const key of ["feature", "boundary"]) if (counts[key] !== undefined) add(key, fmt(counts[key]));
  const p = results.parameters || {};
  if (p.preset) add("preset", p.preset);
  if (results.timings && typeof results.timings.total === "number") add("time", `${results.timings.total.toFixed(2)} s`);
  dl.hidden = false;
  $("result-empty").hidden = true;
  const table = $("metrics");
  const body = table.tBodies[0];
  body.replaceChildren();
  const m = results.metrics;
  if (m) {
    const titles = { f1: "F1", precision: "Precision", recall: "Recall", iou: "IoU", mcc: "MCC",
      tp: "TP", fp: "FP", tn: "TN", fn: "FN" };
    const keys = [...Object.keys(titles), ...Object.keys(m).filter((k) => !(k in titles))];
    for (const key of keys) {
      const value = m[key];
      if (typeof value !== "number") continue;
      const tr = document.createElement("tr");
      const th = document.createElement("th"); th.textContent = titles[key] || key;
      const td = document.createElement("td"); td.textContent = fmt(value); td.dataset.metric = key;
      tr.append(th, td);
      body.appendChild(tr);
    }
  }
  table.hidden = !m;
}

function countLabels(labels) {
  const c = [0, 0, 0];
  if (labels) for (let i = 0; i < labels.length; i++) c[labels[i]] += 1;
  return { non_feature: c[0], feature: c[1], boundary: c[2] };
}

for (const box of document.querySelectorAll("#label-toggles input[type=checkbox]")) {
  box.addEventListener("change", () => viewer && viewer.setShown(Number(box.dataset.label), box.checked));
}
for (const radio of document.querySelectorAll("input[name=colour]")) {
  radio.addEventListener("change", () => {
    if (!radio.checked) return;
    $("saliency-ramp").hidden = radio.value !== "saliency";
    if (viewer) viewer.setMode(radio.value);
  });
}
$("point-size").addEventListener("input", (e) => viewer && viewer.setSize(Number(e.target.value)));
$("shade").addEventListener("change", (e) => viewer && viewer.setShade(e.target.checked));
$("reset-view").addEventListener("click", () => viewer && viewer.resetView());

// -- the jobs list ------------------------------------------------------------------
// The server never keeps the upload's name; this browser remembers the ones it sent.
const names = {
  map: JSON.parse(localStorage.getItem("featdet.names") || "{}"),
  get(id) { return this.map[id]; },
  set(id, name) {
    this.map[id] = name;
    const ids = Object.keys(this.map);
    if (ids.length > 200) delete this.map[ids[0]];
    localStorage.setItem("featdet.names", JSON.stringify(this.map));
  },
};

const jobsEl = $("jobs");
let jobsTimer = null;
let jobsBusy = false;

async function refreshJobs() {
  if (jobsBusy) return;
  jobsBusy = true;
  clearTimeout(jobsTimer);
  try {
    const list = await fetchJson(`${ROOT}/jobs?limit=20`);
    renderJobs(list);
    $("jobs-message").textContent = list.jobs.length ? "" : "No jobs yet.";
    if (list.jobs.some((j) => UNFINISHED.has(j.status))) jobsTimer = setTimeout(refreshJobs, 1500);
  } catch (e) {
    $("jobs-message").textContent = e.status === 401
      ? "This server needs an API key (below the form)." : `Could not list the jobs: ${e.message}`;
    if (e.status === 401) $("api-key-box").open = true;
  } finally {
    jobsBusy = false;
  }
}

function renderJobs(list) {
  $("jobs-total").textContent = list.numberMatched > list.jobs.length
    ? `(${list.jobs.length} newest of ${list.numberMatched})` : `(${list.jobs.length})`;
  jobsEl.replaceChildren(...list.jobs.map(jobItem));
  markCurrent();
}

function jobItem(job) {
  const li = document.createElement("li");
  li.dataset.jobId = job.jobID;
  li.dataset.status = job.status;
  const head = document.createElement("div");
  head.className = "job-head";
  const name = document.createElement("span");
  name.className = "job-name";
  const label = names.get(job.jobID) || `job ${job.jobID.slice(0, 8)}`;
  if (job.status === "successful") {
    const open = document.createElement("button");
    open.type = "button";
    open.className = "open";
    open.textContent = label;
    open.title = "Show in the viewer";
    open.addEventListener("click", () => openResult(job.jobID));
    name.appendChild(open);
  } else {
    name.textContent = label;
  }
  const status = document.createElement("span");
  status.className = `status ${job.status}`;
  status.textContent = UNFINISHED.has(job.status) ? `${job.status} ${job.progress}%` : job.status;
  head.append(name, status);
  const meta = document.createElement("div");
  meta.className = "job-meta";
  meta.textContent = `${new Date(job.created).toLocaleString()} · ${job.message || ""}`;
  const actions = document.createElement("div");
  actions.className = "job-actions";
  if (job.status === "successful") {
    for (const link of job.links || []) {
      if (link.rel !== REL_RESULTS) continue;
      const a = document.createElement("a");
      const format = new URL(link.href, location.href).searchParams.get("format") || "json";
      a.href = link.href;
      a.textContent = format.toUpperCase();
      a.title = link.title || format;
      a.className = "download";
      a.dataset.format = format;
      a.setAttribute("download", "");
      a.addEventListener("click", (e) => download(e, a));
      actions.appendChild(a);
    }
  }
  const dismiss = document.createElement("button");
  dismiss.type = "button";
  dismiss.className = "secondary dismiss";
  dismiss.textContent = UNFINISHED.has(job.status) ? "Cancel" : "Dismiss";
  dismiss.addEventListener("click", async () => {
    dismiss.disabled = true;
    try {
      await api(`${ROOT}/jobs/${encodeURIComponent(job.jobID)}`, { method: "DELETE" });
    } catch (e) {
      $("jobs-message").textContent = e.message;
    }
    if (opened === job.jobID && !UNFINISHED.has(job.status)) closeViewer();
    if (location.hash === `#job=${job.jobID}` && !UNFINISHED.has(job.status)) {
      history.replaceState(null, "", location.pathname + location.search);
    }
    refreshJobs();
  });
  actions.appendChild(dismiss);
  li.append(head, meta, actions);
  return li;
}

/** With an API key a plain link cannot authenticate: fetch it and save the blob. */
async function download(event, a) {
  if (!localStorage.getItem("featdet.apiKey")) return;  // the browser downloads it
  event.preventDefault();
  try {
    const r = await api(a.href, { accept: "*/*" });
    const disposition = r.headers.get("content-disposition") || "";
    const match = /filename="([^"]+)"/.exec(disposition);
    const url = URL.createObjectURL(await r.blob());
    const tmp = document.createElement("a");
    tmp.href = url;
    tmp.download = match ? match[1] : "featdet-result";
    tmp.click();
    setTimeout(() => URL.revokeObjectURL(url), 10000);
  } catch (e) {
    $("jobs-message").textContent = e.message;
  }
}

function markCurrent() {
  for (const li of jobsEl.children) li.classList.toggle("current", li.dataset.jobId === opened);
}

function closeViewer() {
  opened = null;
  if (viewer && viewer.points) {
    viewer.scene.remove(viewer.points);
    viewer.render();
  }
  viewerEl.dataset.state = "empty";
  viewerMessage.hidden = false;
  viewerMessage.textContent = "Run a job or open one from the list to see its labelled cloud.";
  $("result-summary").hidden = true;
  $("metrics").hidden = true;
  $("result-empty").hidden = false;
  history.replaceState(null, "", location.pathname + location.search);
}

// -- API key ------------------------------------------------------------------------
const keyInput = $("api-key");
keyInput.value = localStorage.getItem("featdet.apiKey") || "";
$("api-key-form").addEventListener("submit", (e) => e.preventDefault());
keyInput.addEventListener("change", () => {
  const key = keyInput.value.trim();
  if (key) localStorage.setItem("featdet.apiKey", key);
  else localStorage.removeItem("featdet.apiKey");
  refreshJobs();
});

// -- start --------------------------------------------------------------------------
setUpForm();
refreshJobs().then(() => {
  // #job=<id> (set when a job is submitted or opened): follow it, or show its result.
  const m = /^#job=([0-9a-fA-F-]{8,64})$/.exec(location.hash);
  if (!m) return;
  const li = jobsEl.querySelector(`li[data-job-id="${m[1]}"]`);
  if (li && li.dataset.status === "successful") openResult(m[1]);
  else if (li && UNFINISHED.has(li.dataset.status)) follow(m[1]);
});
