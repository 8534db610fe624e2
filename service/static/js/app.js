// The viewer: choose or drop 1..UHMR_MAX_VIEWS photos, optionally draw a box on each, send them
// to POST /reconstruct, then show the body in 3D with a frustum per view and each photo with
// the body drawn over it. The refine and keypoints toggles are the request's query; a 429 is
// sent again after its Retry-After (MAX_ATTEMPTS in all); the rigged GLB and the .npz are the
// shown request sent again with their Accept. Everything is served by the service itself; no
// CDN, no build step.
// `window.__uhmrViewer` mirrors the page's state for tests and for people poking at it.

import { Color } from "three";
import { base64ToArrayBuffer, parseGlb } from "./glb.js";
import { drawOverlay } from "./overlay.js";
import { BodyScene } from "./scene.js";

const config = JSON.parse(document.getElementById("uhmr-config").textContent);
const PALETTE = ["#4aa3ff", "#ff7a45", "#52c41a", "#d46bff", "#ffd23f", "#13c2c2", "#f759ab",
  "#a0d911"];
const MESH_RGB = [150, 190, 255];
const MIN_BOX_PX = 16; // the service's smallest box side
const MAX_ATTEMPTS = 4; // a request the service answers 429 is sent at most this many times
const MAX_WAIT_S = 30; // the longest Retry-After the page waits out before sending again
const FILES = { // the downloads the service makes on request (POST /reconstruct, Accept)
  glb: { accept: "model/gltf-binary", name: "body_rigged.glb", label: "Download rigged GLB" },
  npz: { accept: "application/x-npz", name: "smpl.npz", label: "Download SMPL .npz" },
};

const $ = (id) => document.getElementById(id);
const viewer = { status: "idle", views: 0, frusta: 0, overlays: [], error: null, result: null,
  waits: [], downloads: [] };
window.__uhmrViewer = viewer;

const views = []; // { file, bitmap, box: [x1, y1, x2, y2] | null, canvas }
let scene = null;
let lastResult = null;
let lastBitmaps = [];
let lastRequest = null; // what the shown result was asked with: the downloads send it again
let downloadUrls = [];

function color(i) { return PALETTE[i % PALETTE.length]; }

function setStatus(status) {
  viewer.status = status;
  document.body.dataset.status = status;
}

// ---- choosing views -------------------------------------------------------------------------

async function addFiles(fileList) {
  const files = [...fileList];
  const room = config.max_views - views.length;
  hideError();
  if (files.length > room) {
    showNotice(`This service takes at most ${config.max_views} views per request; ` +
      `kept the first ${Math.max(room, 0)} of ${files.length}.`);
  }
  for (const file of files.slice(0, Math.max(room, 0))) {
    let bitmap = null;
    try {
      // EXIF orientation applied, as the service decodes it: boxes are in these pixels.
      bitmap = await createImageBitmap(file, { imageOrientation: "from-image" });
    } catch {
      bitmap = null; // the service says what is wrong with it
    }
    views.push({ file, bitmap, box: null, canvas: null });
  }
  renderViews();
}

function renderViews() {
  const list = $("views");
  list.replaceChildren();
  views.forEach((v, i) => {
    const item = document.createElement("li");
    item.className = "view";
    item.style.setProperty("--view-color", color(i));
    const canvas = document.createElement("canvas");
    canvas.className = "thumb";
    canvas.setAttribute("aria-label", `view ${i}: drag to draw the person's box`);
    v.canvas = canvas;
    drawThumb(v);
    attachBoxDrawing(v);
    const caption = document.createElement("div");
    caption.className = "caption";
    const size = v.bitmap ? `${v.bitmap.width}×${v.bitmap.height}` : "not readable here";
    caption.innerHTML = `<b>view ${i}</b> <span></span> <small>${size}</small>`;
    caption.querySelector("span").textContent = v.file.name;
    const boxText = document.createElement("small");
    boxText.className = "box-text";
    boxText.textContent = v.box ? `box [${v.box.map(Math.round).join(", ")}]` : "box: detect";
    const clear = button("clear box", () => { v.box = null; renderViews(); });
    clear.disabled = !v.box;
    const remove = button("remove", () => { views.splice(i, 1); renderViews(); });
    caption.append(document.createElement("br"), boxText, clear, remove);
    item.append(canvas, caption);
    list.append(item);
  });
  viewer.views = views.length;
  $("send").disabled = views.length === 0 || viewer.status === "sending";
  $("count").textContent = `${views.length} / ${config.max_views} views`;
}

function button(label, onClick) {
  const b = document.createElement("button");
  b.type = "button";
  b.textContent = label;
  b.addEventListener("click", onClick);
  return b;
}

function drawThumb(v, draft) {
  const canvas = v.canvas;
  const ctx = canvas.getContext("2d");
  if (!v.bitmap) {
    canvas.width = 160; canvas.height = 120;
    ctx.fillStyle = "#333"; ctx.fillRect(0, 0, 160, 120);
    return;
  }
  canvas.width = v.bitmap.width;
  canvas.height = v.bitmap.height;
  ctx.drawImage(v.bitmap, 0, 0);
  const box = draft || v.box;
  if (box) {
    ctx.strokeStyle = getComputedStyle(canvas.parentElement || document.body)
      .getPropertyValue("--view-color") || "#4aa3ff";
    ctx.lineWidth = Math.max(2, v.bitmap.width / 160);
    ctx.strokeRect(box[0], box[1], box[2] - box[0], box[3] - box[1]);
  }
}

function attachBoxDrawing(v) {
  if (!v.bitmap) return;
  const canvas = v.canvas;
  let start = null;
  const toImage = (e) => {
    const r = canvas.getBoundingClientRect();
    const x = (e.clientX - r.left) / r.width * v.bitmap.width;
    const y = (e.clientY - r.top) / r.height * v.bitmap.height;
    return [Math.min(Math.max(x, 0), v.bitmap.width), Math.min(Math.max(y, 0), v.bitmap.height)];
  };
  const boxOf = (a, b) => [Math.min(a[0], b[0]), Math.min(a[1], b[1]),
    Math.max(a[0], b[0]), Math.max(a[1], b[1])];
  canvas.addEventListener("pointerdown", (e) => {
    start = toImage(e);
    canvas.setPointerCapture(e.pointerId);
    e.preventDefault();
  });
  canvas.addEventListener("pointermove", (e) => {
    if (start) drawThumb(v, boxOf(start, toImage(e)));
  });
  canvas.addEventListener("pointerup", (e) => {
    if (!start) return;
    const box = boxOf(start, toImage(e));
    start = null;
    // A click (or a sliver) keeps the previous box; the service needs 16 px a side.
    if (box[2] - box[0] >= MIN_BOX_PX && box[3] - box[1] >= MIN_BOX_PX) {
      v.box = box.map((c) => Math.round(c * 10) / 10);
    }
    renderViews();
  });
}

// ---- sending --------------------------------------------------------------------------------

function authHeaders() {
  const key = $("api-key").value.trim();
  return key ? { Authorization: `Bearer ${key}` } : {};
}

// What a request asks for: the views' files and boxes as they are now, and the options.
function snapshotRequest() {
  const params = new URLSearchParams({ refine: $("opt-refine").checked ? "keypoints" : "none" });
  if ($("opt-keypoints").checked) params.set("keypoints", "true");
  return { files: views.map((v) => v.file), boxes: views.some((v) => v.box)
    ? JSON.stringify(views.map((v) => v.box)) : null, query: params.toString() };
}

// One POST /reconstruct; resolves (never rejects) with the status, the body, Retry-After.
function postOnce(request, accept, responseType, onUpload) {
  const form = new FormData();
  request.files.forEach((file) => form.append("images", file, file.name));
  if (request.boxes) form.append("boxes", request.boxes);
  const xhr = new XMLHttpRequest();
  xhr.open("POST", `reconstruct?${request.query}`);
  for (const [k, val] of Object.entries(authHeaders())) xhr.setRequestHeader(k, val);
  xhr.setRequestHeader("Accept", accept);
  xhr.responseType = responseType;
  if (onUpload) {
    xhr.upload.onprogress = (e) => { if (e.lengthComputable) onUpload(e.loaded / e.total); };
    xhr.upload.onload = () => onUpload(1);
  }
  return new Promise((resolve) => {
    xhr.onerror = () => resolve({ status: 0, body: null, retryAfter: null, type: null });
    xhr.onload = () => resolve({ status: xhr.status, body: xhr.response,
      retryAfter: xhr.getResponseHeader("Retry-After"),
      type: xhr.getResponseHeader("Content-Type") });
    xhr.send(form);
  });
}

// Seconds to wait from a Retry-After header (seconds or an HTTP date), within [0, MAX_WAIT_S].
function retryAfterSeconds(header) {
  const seconds = header === null ? NaN : Number(header);
  const wait = Number.isFinite(seconds) ? seconds
    : (Date.parse(header) - Date.now()) / 1000;
  return Math.min(Math.max(Number.isFinite(wait) ? wait : 1, 0), MAX_WAIT_S);
}

// Sends `request` until it is answered with anything but 429 or MAX_ATTEMPTS were made,
// waiting out each 429's Retry-After and saying so through `show(text)`.
async function postWithRetry(request, accept, responseType, show, onUpload) {
  for (let attempt = 1; ; attempt++) {
    const answer = await postOnce(request, accept, responseType, onUpload);
    if (answer.status !== 429 || attempt >= MAX_ATTEMPTS) return { ...answer, attempt };
    const wait = retryAfterSeconds(answer.retryAfter);
    viewer.waits.push(wait);
    const until = performance.now() + wait * 1000;
    for (let left = wait; left > 0; left = (until - performance.now()) / 1000) {
      show(`the service is busy (429): sending again in ${Math.ceil(left)} s ` +
        `(attempt ${attempt + 1} of ${MAX_ATTEMPTS})`);
      await new Promise((ok) => setTimeout(ok, Math.min(left * 1000, 250)));
    }
  }
}

// The service's error from an answer that is not a 200 (JSON or a Blob of JSON).
async function errorOf(answer) {
  let body = answer.body;
  if (body instanceof Blob) {
    try { body = JSON.parse(await body.text()); } catch { body = null; }
  }
  if (answer.status === 0) {
    return { code: "network_error", message: "the service could not be reached", field: null };
  }
  const tried = answer.attempt > 1 ? ` (sent ${answer.attempt} times)` : "";
  if (body && body.error) {
    return { ...body.error, message: body.error.message + tried, status: answer.status };
  }
  return { code: `http_${answer.status}`, message: `the service answered ${answer.status}${tried}`,
    field: null, status: answer.status };
}

async function send() {
  if (!views.length) return;
  hideError();
  setStatus("sending");
  renderViews();
  const request = snapshotRequest();
  const started = performance.now();
  let timer = null;
  const progress = (fraction, text) => {
    $("progress").hidden = false;
    if (fraction === null) $("progress-bar").removeAttribute("value");
    else $("progress-bar").value = fraction;
    $("progress-text").textContent = text;
  };
  const onUpload = (fraction) => {
    clearInterval(timer);
    if (fraction < 1) { progress(fraction, `uploading ${Math.round(100 * fraction)}%`); return; }
    const since = performance.now();
    timer = setInterval(() => progress(null, `reconstructing… ${
      ((performance.now() - since) / 1000).toFixed(1)} s`), 100);
  };
  progress(0, "uploading");
  const answer = await postWithRetry(request, "application/json", "json",
    (text) => { clearInterval(timer); progress(null, text); }, onUpload);
  clearInterval(timer);
  $("progress").hidden = true;
  if (answer.status === 200 && answer.body && answer.body.views) {
    lastRequest = request;
    showResult(answer.body, performance.now() - started).catch((e) =>
      fail({ code: "viewer_error", message: String(e), field: null }));
  } else {
    fail(await errorOf(answer));
  }
}

// A download the service makes: the last result's request sent again with the file's Accept.
async function download(kind) {
  const file = FILES[kind];
  const btn = $(`dl-${kind}`);
  if (!lastRequest || btn.disabled) return;
  btn.disabled = true;
  const status = $("dl-status");
  status.textContent = `preparing ${file.name}…`;
  const answer = await postWithRetry(lastRequest, file.accept, "blob",
    (text) => { status.textContent = text; });
  btn.disabled = false;
  const entry = { kind, accept: file.accept, status: answer.status, type: answer.type,
    bytes: answer.body instanceof Blob ? answer.body.size : 0 };
  if (answer.status !== 200) {
    const error = await errorOf(answer);
    status.textContent = `${file.name}: ${error.status || ""} ${error.code}: ${error.message}`;
    viewer.downloads.push({ ...entry, error: error.code });
    return;
  }
  const url = URL.createObjectURL(answer.body);
  const link = document.createElement("a");
  link.href = url;
  link.download = file.name;
  document.body.append(link);
  link.click();
  link.remove();
  setTimeout(() => URL.revokeObjectURL(url), 60_000);
  status.textContent = `${file.name}: ${(answer.body.size / 1024).toFixed(0)} KiB`;
  viewer.downloads.push(entry);
}

function fail(error) {
  viewer.error = error;
  setStatus("error");
  const box = $("error");
  box.hidden = false;
  box.replaceChildren();
  const title = document.createElement("b");
  title.textContent = error.status ? `Refused (${error.status} ${error.code})` : "Failed";
  const msg = document.createElement("p");
  msg.className = "error-message";
  msg.textContent = error.message;
  box.append(title, msg);
  if (error.field) {
    const field = document.createElement("p");
    field.className = "error-field";
    field.textContent = `field: ${error.field}`;
    box.append(field);
  }
  if (error.status === 401) $("key-row").hidden = false;
  renderViews();
}

function hideError() { $("error").hidden = true; $("notice").hidden = true; }
function showNotice(text) { $("notice").hidden = false; $("notice").textContent = text; }

// ---- the result -----------------------------------------------------------------------------

async function showResult(body, elapsedMs) {
  const bitmaps = views.map((v) => v.bitmap);
  lastResult = body;
  lastBitmaps = bitmaps;
  const mesh = body.mesh_glb_base64 ? parseGlb(base64ToArrayBuffer(body.mesh_glb_base64)) : null;
  $("result").hidden = false;
  showStats(body, elapsedMs, mesh);
  showRefinement(body.refinement);
  if (!scene) scene = new BodyScene($("scene"));
  if (mesh) {
    scene.show(mesh, body.views, bitmaps, body.views.map((_, i) => new Color(color(i))),
      $("true-distance").checked);
  }
  viewer.frusta = scene.frusta.length;
  viewer.overlays = [];
  const list = $("overlays");
  list.replaceChildren();
  body.views.forEach((view, i) => {
    const fig = document.createElement("figure");
    fig.style.setProperty("--view-color", color(i));
    const canvas = document.createElement("canvas");
    canvas.className = "overlay";
    const drawn = bitmaps[i] ? drawOverlay(canvas, bitmaps[i], view, mesh, {
      mesh: true, joints: true, keypoints: true, rgb: MESH_RGB, css: color(i) }) : null;
    viewer.overlays.push(drawn);
    const cap = document.createElement("figcaption");
    const kp = view.detected_keypoints ? `, ${drawn ? drawn.keypoints : 0} keypoints` : "";
    cap.textContent = `view ${i}: box ${view.box_source}${kp}`;
    fig.append(canvas, cap);
    list.append(fig);
  });
  setDownloads(body);
  viewer.result = { views: body.views.length, timing: body.timing, batch: body.batch,
    refinement: body.refinement || null, vertices: mesh ? mesh.positions.length / 3 : 0,
    normals: Boolean(mesh && mesh.normals) };
  setStatus("done");
  renderViews();
  $("result").scrollIntoView({ behavior: "instant", block: "start" });
}

function showStats(body, elapsedMs, mesh) {
  const t = body.timing;
  const rows = [
    ["views", body.views.length],
    ["timing", `queue ${t.queue_ms.toFixed(1)} ms · inference ${t.inference_ms.toFixed(1)} ms` +
      ` · total ${t.total_ms.toFixed(1)} ms (round trip ${elapsedMs.toFixed(0)} ms)`],
    ["batch", `${body.batch.requests} request(s), ${body.batch.views} view(s) in the pass`],
    ["model", `${body.model.weights}${body.model.random_weights ? " (random weights!)" : ""}` +
      (body.model.trained_on ? `, trained on ${body.model.trained_on}` : "")],
    ["mesh", mesh ? `${mesh.positions.length / 3} vertices, ${mesh.indices.length / 3} faces`
      : "none"],
  ];
  const dl = $("stats");
  dl.replaceChildren();
  for (const [k, v] of rows) {
    const dt = document.createElement("dt"); dt.textContent = k;
    const dd = document.createElement("dd"); dd.textContent = String(v);
    dl.append(dt, dd);
  }
}

function showRefinement(ref) {
  const box = $("refinement");
  box.hidden = !ref;
  if (!ref) return;
  box.replaceChildren();
  const head = document.createElement("p");
  head.textContent = `Keypoint refinement: ${ref.applied ? "applied" : "not applied"} ` +
    `(${ref.reason}), ${ref.iterations} iterations, ${ref.time_ms.toFixed(0)} ms`;
  const ul = document.createElement("ul");
  ref.views.forEach((v, i) => {
    const li = document.createElement("li");
    const err = v.error_before_px != null && v.error_after_px != null
      ? `: median error ${v.error_before_px.toFixed(1)} → ${v.error_after_px.toFixed(1)} px` : "";
    const odd = v.consistent === false
      ? " (inconsistent: the shared body does not explain this view; left out of it)" : "";
    li.textContent = `view ${i}: ${v.reason}, ${v.keypoints} keypoints${err}${odd}`;
    if (odd) li.className = "inconsistent";
    ul.append(li);
  });
  box.append(head, ul);
}

function setDownloads(body) {
  for (const url of downloadUrls) URL.revokeObjectURL(url);
  downloadUrls = [];
  const { mesh_glb_base64: _glb, ...params } = body; // the JSON without the base64 mesh
  const json = new Blob([JSON.stringify(params, null, 2)], { type: "application/json" });
  const jsonUrl = URL.createObjectURL(json);
  $("dl-json").href = jsonUrl;
  downloadUrls.push(jsonUrl);
  $("dl-status").textContent = "";
}

// ---- the service's own description ----------------------------------------------------------

async function loadInfo() {
  if (config.api_key_required && !$("api-key").value.trim()) {
    $("model-info").textContent = "API key needed";
    return;
  }
  try {
    const r = await fetch("info", { headers: authHeaders() });
    if (!r.ok) {
      $("model-info").textContent = r.status === 401 ? "API key not accepted" : `info: ${r.status}`;
      return;
    }
    const info = await r.json();
    $("model-info").textContent = `${info.model.weights || "model"} weights` +
      (info.ready ? "" : " (loading)");
    $("warning").hidden = !info.warning;
    $("warning").textContent = info.warning || "";
  } catch {
    $("model-info").textContent = "service unreachable";
  }
}

function init() {
  $("key-row").hidden = !config.api_key_required;
  $("max-views").textContent = String(config.max_views);
  $("files").addEventListener("change", (e) => { addFiles(e.target.files); e.target.value = ""; });
  const drop = $("drop");
  drop.addEventListener("dragover", (e) => { e.preventDefault(); drop.classList.add("over"); });
  drop.addEventListener("dragleave", () => drop.classList.remove("over"));
  drop.addEventListener("drop", (e) => {
    e.preventDefault();
    drop.classList.remove("over");
    addFiles(e.dataTransfer.files);
  });
  $("send").addEventListener("click", send);
  $("opt-refine").checked = config.refine === "keypoints"; // the service's default
  for (const kind of Object.keys(FILES)) {
    $(`dl-${kind}`).textContent = FILES[kind].label;
    $(`dl-${kind}`).addEventListener("click", () => download(kind));
  }
  $("clear").addEventListener("click", () => { views.length = 0; hideError(); renderViews(); });
  $("api-key").addEventListener("change", loadInfo);
  $("true-distance").addEventListener("change", () => {
    if (lastResult && lastResult.mesh_glb_base64 && scene) {
      const mesh = parseGlb(base64ToArrayBuffer(lastResult.mesh_glb_base64));
      scene.show(mesh, lastResult.views, lastBitmaps,
        lastResult.views.map((_, i) => new Color(color(i))), $("true-distance").checked);
      viewer.frusta = scene.frusta.length;
      viewer.trueDistance = $("true-distance").checked;
    }
  });
  renderViews();
  setStatus("idle");
  loadInfo();
}

init();
