// The viewer: choose or drop 1..UHMR_MAX_VIEWS photos, optionally draw a box on each, send them
// to POST /reconstruct, then show the body in 3D with a frustum per view and each photo with
// the body drawn over it. Everything is served by the service itself; no CDN, no build step.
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

const $ = (id) => document.getElementById(id);
const viewer = { status: "idle", views: 0, frusta: 0, overlays: [], error: null, result: null };
window.__uhmrViewer = viewer;

const views = []; // { file, bitmap, box: [x1, y1, x2, y2] | null, canvas }
let scene = null;
let lastResult = null;
let lastBitmaps = [];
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

function send() {
  if (!views.length) return;
  hideError();
  setStatus("sending");
  renderViews();
  const form = new FormData();
  for (const v of views) form.append("images", v.file, v.file.name);
  if (views.some((v) => v.box)) form.append("boxes", JSON.stringify(views.map((v) => v.box)));
  const xhr = new XMLHttpRequest();
  xhr.open("POST", "reconstruct");
  for (const [k, val] of Object.entries(authHeaders())) xhr.setRequestHeader(k, val);
  xhr.setRequestHeader("Accept", "application/json");
  xhr.responseType = "json";
  const started = performance.now();
  let timer = null;
  const progress = (fraction, text) => {
    $("progress").hidden = false;
    if (fraction === null) $("progress-bar").removeAttribute("value");
    else $("progress-bar").value = fraction;
    $("progress-text").textContent = text;
  };
  xhr.upload.onprogress = (e) => {
    if (e.lengthComputable) progress(e.loaded / e.total,
      `uploading ${Math.round(100 * e.loaded / e.total)}%`);
  };
  xhr.upload.onload = () => {
    timer = setInterval(() => progress(null, `reconstructing… ${
      ((performance.now() - started) / 1000).toFixed(1)} s`), 100);
  };
  progress(0, "uploading");
  const done = () => { clearInterval(timer); $("progress").hidden = true; };
  xhr.onerror = () => {
    done();
    fail({ code: "network_error", message: "the service could not be reached", field: null });
  };
  xhr.onload = () => {
    done();
    const body = xhr.response;
    if (xhr.status === 200 && body && body.views) {
      showResult(body, performance.now() - started).catch((e) =>
        fail({ code: "viewer_error", message: String(e), field: null }));
    } else if (body && body.error) {
      fail({ ...body.error, status: xhr.status });
    } else {
      fail({ code: `http_${xhr.status}`, message: `the service answered ${xhr.status}`,
        field: null, status: xhr.status });
    }
  };
  xhr.send(form);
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
  const { mesh_glb_base64: glb, ...params } = body;
  const json = new Blob([JSON.stringify(params, null, 2)], { type: "application/json" });
  const jsonUrl = URL.createObjectURL(json);
  $("dl-json").href = jsonUrl;
  downloadUrls.push(jsonUrl);
  $("dl-glb").hidden = !glb;
  if (glb) {
    const url = URL.createObjectURL(new Blob([base64ToArrayBuffer(glb)],
      { type: "model/gltf-binary" }));
    $("dl-glb").href = url;
    downloadUrls.push(url);
  }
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
