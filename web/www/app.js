// The page: probe WebGPU, fit a marker file (or the shipped example) against the built-in
// markers or a lab's OpenSim marker set in a Web Worker (docs/web.md), draw the skeleton and
// markers per frame and the hip/knee/ankle waveforms, offer the CLI's .mot and .json. No
// bundler, no network: everything comes from this folder (pkg/ is written by web/build.sh).
import initWasm, { connect, example_trc, default_solver } from "./pkg/b3d_web.js";

const $ = (id) => document.getElementById(id);
const params = new URLSearchParams(location.search);
// Read by the end-to-end test (web/test/e2e.py): done/error flags and the fitted numbers.
const status = (window.b3dState = { done: false, error: null, result: null, webgpu: null, adapter: null, warning: null, phases: [], defaultSolver: null, worker: null });
let b3d = null; // the main thread's instance: the console's API, and the fit when no worker runs
let current = null; // { fit, view } of the last finished fit
let adapterLabel = "", adapterFallback = false;
// The lab protocol and the trial of the next fit; null = built-in markers / no trial yet.
const inputs = { trial: null, markerset: null, tasks: null };

function message(text, isError) {
  const m = $("message");
  m.textContent = text;
  m.className = "message" + (isError ? " error" : "");
  m.style.display = text ? "block" : "none";
}

function warning(text) {
  status.warning = text || null;
  $("warning").textContent = text ? `Warning: ${text}` : "";
  $("warning").style.display = text ? "block" : "none";
}

async function probeWebGPU() {
  if (!navigator.gpu) {
    return "this browser has no WebGPU (navigator.gpu is missing). Use a current Chrome, Edge, Safari or Firefox; on Linux, Chrome needs chrome://flags/#enable-unsafe-webgpu.";
  }
  try {
    const a = await navigator.gpu.requestAdapter();
    if (!a) return "WebGPU is present but offers no adapter (disabled or blocklisted for this GPU).";
    const i = a.info ?? {};
    adapterFallback = !!i.isFallbackAdapter;
    adapterLabel = [i.vendor, i.architecture, i.device, i.description].filter(Boolean).join(" ") + (i.isFallbackAdapter ? " (software fallback)" : "");
  } catch (e) {
    return `WebGPU's requestAdapter failed: ${e}`;
  }
  return null;
}

function fail(e) {
  const text = e && e.message ? e.message : String(e);
  status.error = text;
  $("status").textContent = "failed";
  message(`Error: ${text}`, true);
  console.error(e);
}

// ---- the worker ------------------------------------------------------------------------------

let worker = null, workerReady = null;

function startWorker(webgpu) {
  if (params.get("worker") === "0" || typeof Worker === "undefined") return null;
  try {
    const w = new Worker("worker.js", { type: "module" });
    workerReady = new Promise((resolve, reject) => {
      w.onmessage = (ev) => (ev.data.type === "ready" ? resolve(ev.data) : ev.data.type === "error" ? reject(new Error(ev.data.message)) : null);
      w.onerror = (ev) => reject(new Error(`the fit worker failed to start: ${ev.message ?? ev}`));
    });
    w.postMessage({ type: "init", webgpu });
    return w;
  } catch (e) {
    console.warn("no module workers, fitting in the page", e);
    return null;
  }
}

// One fit in the worker: resolves to the fit's plain arrays; `progress(phase, done, total)`.
function fitInWorker(job, progress) {
  return workerReady.then((info) => new Promise((resolve, reject) => {
    status.worker = info;
    cancelFit = () => {
      worker.terminate();
      worker = startWorker(!!status.webgpu);
      reject(new Error("cancelled"));
    };
    worker.onmessage = (ev) => {
      const m = ev.data;
      if (m.type === "progress") progress(m.phase, m.done, m.total);
      else if (m.type === "done") resolve(m.fit);
      else if (m.type === "error" || m.type === "panic") reject(new Error(m.message));
    };
    worker.postMessage({ type: "fit", ...job });
  }));
}

// Without a worker: the same call in the page, which yields to the event loop between solves.
async function fitInPage(job, progress) {
  let cancelled = false;
  cancelFit = () => { cancelled = true; };
  const fit = await b3d.fit(job.name, job.data, job.msName, job.ms, job.tasksName, job.tasks, job.gpu, (p, d, t) => {
    if (cancelled) throw new Error("cancelled");
    progress(p, d, t);
  });
  if (cancelled) throw new Error("cancelled");
  const o = {};
  for (const k of ["frames", "times", "qpos", "nq", "columns", "values", "marker_names", "observed", "fitted", "body_names", "parents", "body_xpos", "rms", "flags", "flag_groups", "fk_max_error", "solver", "summary", "matched", "unknown", "absent", "duplicates", "warning", "unobserved", "notes", "strikes_right", "strikes_left", "mot", "json", "stem", "fit_seconds", "fk_seconds"]) o[k] = fit[k];
  return o;
}

let cancelFit = null;
let notice = ""; // why there is no WebGPU, shown until the page is reloaded

// ---- start -----------------------------------------------------------------------------------

async function start() {
  try {
    await initWasm();
  } catch (e) {
    fail(`could not load the WebAssembly module (pkg/b3d_web_bg.wasm; run web/build.sh): ${e}`);
    return;
  }
  const why = await probeWebGPU();
  worker = startWorker(why === null);
  b3d = await connect(why === null);
  window.b3d = b3d; // the API, for the console and the end-to-end test
  status.webgpu = !b3d.gpu_error;
  status.adapter = b3d.gpu_error ? null : `${adapterLabel || "unnamed adapter"} (wgpu: ${b3d.adapter})`;
  if (b3d.gpu_error) {
    $("adapter").textContent = "none";
    // A standing notice: every load's clearing of messages keeps it.
    notice = `WebGPU is not available: ${why ?? b3d.gpu_error} The fit still runs on the CPU in WebAssembly, without the GPU FK and GPU LM.`;
    message(notice, false);
    $("solver").value = "cpu";
    $("solver").disabled = true;
  } else {
    $("adapter").textContent = status.adapter;
    // The default follows the adapter: the CPU solver on software adapters (default_solver).
    status.defaultSolver = default_solver(adapterLabel, adapterFallback);
    $("solver").value = params.get("solver") ?? status.defaultSolver;
    for (const o of $("solver").options) if (o.value === status.defaultSolver) o.text += " (default for this adapter)";
  }
  $("example").disabled = false;
  $("status").textContent = "ready" + (worker ? "" : " (no module worker: fitting in the page)");
  if (params.get("autorun") === "example") runFit({ name: "walk.trc", data: exampleBytes() });
}

// The example as the bytes of a file, like a chosen one.
function exampleBytes() {
  return new TextEncoder().encode(example_trc());
}

// ---- the fit ---------------------------------------------------------------------------------

const PHASES = {
  compile: (d, t) => `compiling the GPU solver's shaders, then scaling the subject over ${t} frames`,
  scale: (d, t) => `scaling the subject over ${t} frames`,
  pose: (d, t) => `pose fit: ${d}/${t} frames`,
  fk: (d, t) => `GPU forward kinematics of ${t} frames (checked against f64)`,
};

function clearResult() {
  current = null;
  status.result = null;
  status.error = null;
  status.done = false;
  status.phases = [];
  message(notice, false);
  warning("");
  $("summary").textContent = "";
  $("details").textContent = "";
  $("downloads").textContent = "";
  $("frameinfo").textContent = "";
  $("frame").disabled = true;
  $("cycle").disabled = true;
  for (const id of ["view", "plots"]) { const c = $(id); c.getContext("2d").clearRect(0, 0, c.width, c.height); }
}

function busy(on) {
  for (const id of ["example", "file", "markerset", "tasks", "clearset", "solver"]) $(id).disabled = on || (id === "clearset" && !inputs.markerset && !inputs.tasks) || (id === "solver" && !status.webgpu);
  $("progressbox").style.display = on ? "flex" : "none";
}

async function runFit(trial) {
  clearResult();
  inputs.trial = trial;
  busy(true);
  const gpu = $("solver").value === "gpu";
  const t0 = performance.now();
  let label = "starting";
  const tick = () => { $("status").textContent = `${trial.name}: ${label} (${((performance.now() - t0) / 1000).toFixed(1)} s)`; };
  const timer = setInterval(tick, 250);
  tick();
  const progress = (phase, done, total) => {
    label = (PHASES[phase] ?? ((d, t) => `${phase} ${d}/${t}`))(done, total);
    if (status.phases[status.phases.length - 1] !== phase) status.phases.push(phase);
    // The bar: scaling counts as the first tenth, the pose fit the next eight, FK the last.
    const f = phase === "pose" ? 0.1 + 0.8 * (done / Math.max(1, total)) : phase === "fk" ? 0.95 : 0.05;
    $("progressbar").value = f;
    $("phase").textContent = label;
    tick();
  };
  const job = {
    name: trial.name, data: trial.data, gpu,
    msName: inputs.markerset?.name ?? "", ms: inputs.markerset?.data ?? new Uint8Array(),
    tasksName: inputs.tasks?.name ?? "", tasks: inputs.tasks?.data ?? new Uint8Array(),
  };
  try {
    // A worker without a WebGPU device of its own cannot run the GPU LM: the page runs it then.
    const info = worker ? await workerReady.catch(() => null) : null;
    const inWorker = info && !(gpu && info.gpu_error);
    const fit = await (inWorker ? fitInWorker(job, progress) : fitInPage(job, progress));
    const ms = performance.now() - t0;
    show(fit, trial.name);
    const fkErr = fit.fk_max_error;
    $("status").textContent = `${trial.name}: fitted in ${fit.fit_seconds.toFixed(1)} s, LM on ${fit.solver.toUpperCase()}${inWorker ? " (in a worker)" : " (in the page)"}` + (Number.isNaN(fkErr) ? "" : `; GPU FK of ${fit.frames} frames ${fit.fk_seconds.toFixed(1)} s, vs f64 FK ${(fkErr * 1e6).toFixed(1)} µm`);
    status.result = {
      name: trial.name, frames: fit.frames, columns: fit.columns, values: Array.from(fit.values), solver: fit.solver,
      fk_max_error: Number.isNaN(fkErr) ? null : fkErr, summary: fit.summary, flags: fit.flags, flag_groups: fit.flag_groups,
      warning: fit.warning || null, unobserved: fit.unobserved, matched: fit.matched, markers: fit.marker_names.length,
      elapsed_ms: ms, fit_seconds: fit.fit_seconds, fk_seconds: fit.fk_seconds, stem: fit.stem, worker: !!inWorker,
    };
    status.done = true;
  } catch (e) {
    if (String(e.message ?? e) === "cancelled") {
      $("status").textContent = `${trial.name}: cancelled after ${((performance.now() - t0) / 1000).toFixed(1)} s`;
      status.cancelled = true;
    } else {
      clearResult();
      fail(e);
    }
  } finally {
    clearInterval(timer);
    cancelFit = null;
    busy(false);
  }
}

// ---- results ---------------------------------------------------------------------------------

function list(title, items) {
  if (!items.length) return null;
  const d = document.createElement("details");
  const s = document.createElement("summary");
  s.textContent = `${title} (${items.length})`;
  const ul = document.createElement("ul");
  for (const it of items) { const li = document.createElement("li"); li.textContent = it; ul.append(li); }
  d.append(s, ul);
  return d;
}

function download(name, blob) {
  const a = document.createElement("a");
  a.href = URL.createObjectURL(blob);
  a.download = name;
  a.id = `dl-${name.split(".").slice(1).join("-")}`;
  a.textContent = name;
  return a;
}

function show(fit, name) {
  const nm = fit.marker_names.length;
  const present = Array.from({ length: nm }, (_, k) => {
    for (let f = 0; f < fit.frames; f++) if (!Number.isNaN(fit.observed[(f * nm + k) * 3])) return true;
    return false;
  });
  current = { fit, view: viewOf(fit), present };
  const fr = $("frame");
  fr.max = String(fit.frames - 1);
  fr.value = String(Math.min(fit.frames - 1, Math.max(0, Number(params.get("frame") ?? 0) || 0)));
  fr.disabled = false;
  warning(fit.warning);
  const nflag = fit.flags.length;
  $("summary").textContent = `${name}: ${fit.summary}` + (nflag ? `; ${nflag} frame(s) flagged` : "");
  const det = $("details");
  det.textContent = "";
  for (const d of [
    list("flagged frames", fit.flag_groups),
    list("file markers not in the marker set (ignored)", fit.unknown),
    list("marker-set markers absent from the file", fit.absent),
    list("duplicate columns (ignored)", fit.duplicates),
    list("notes (marker set import, held coordinates)", fit.notes),
  ]) if (d) det.append(d);
  const dl = $("downloads");
  dl.textContent = "Download: ";
  dl.append(download(`${fit.stem}.mot`, new Blob([fit.mot], { type: "text/plain" })),
    download(`${fit.stem}.json`, new Blob([fit.json], { type: "application/json" })));
  for (const [id, suffix] of [["plots", "angles"], ["view", "skeleton"]]) {
    const a = document.createElement("a");
    a.href = "#"; a.id = `dl-${suffix}-png`; a.textContent = `${fit.stem}.${suffix}.png`;
    a.addEventListener("click", (ev) => { ev.preventDefault(); $(id).toBlob((b) => { const t = download(a.textContent, b); t.click(); URL.revokeObjectURL(t.href); }); });
    dl.append(a);
  }
  const cycles = fit.strikes_right.length >= 2 || fit.strikes_left.length >= 2;
  $("cycle").disabled = !cycles;
  $("cyclebox").title = cycles ? "" : "fewer than two heel strikes on each side: no complete gait cycle";
  if (!cycles) $("cycle").checked = false;
  draw();
}

// ---- drawing -------------------------------------------------------------------------------

// Lab frames differ (OpenSim Y-up, Z-up labs): up is the axis of the body's largest extent,
// forward the other axis along which the pelvis travels most.
function viewOf(fit) {
  const nb = fit.body_names.length;
  const x = fit.body_xpos;
  const ext = [0, 1, 2].map((c) => {
    let lo = Infinity, hi = -Infinity;
    for (let b = 1; b < nb; b++) { const v = x[b * 3 + c]; lo = Math.min(lo, v); hi = Math.max(hi, v); }
    return hi - lo;
  });
  const up = ext.indexOf(Math.max(...ext));
  const pelvis = Math.max(1, fit.body_names.indexOf("pelvis"));
  const rest = [0, 1, 2].filter((c) => c !== up);
  const travel = rest.map((c) => Math.abs(x[((fit.frames - 1) * nb + pelvis) * 3 + c] - x[pelvis * 3 + c]));
  const fwd = travel[0] >= travel[1] ? rest[0] : rest[1];
  const side = rest.find((c) => c !== fwd);
  return { up, fwd, side, nb };
}

function project(v, az) {
  const c = Math.cos(az), s = Math.sin(az);
  return (p) => [c * p[v.fwd] + s * p[v.side], p[v.up]];
}

function draw() {
  if (!current) return;
  const { fit, view } = current;
  const f = Number($("frame").value);
  const az = (Number($("azimuth").value) * Math.PI) / 180;
  const cv = $("view"), g = cv.getContext("2d");
  g.fillStyle = "#fbfcfe";
  g.fillRect(0, 0, cv.width, cv.height);
  const P = project(view, az);
  const nb = view.nb, nm = fit.marker_names.length;
  const pt = (arr, i) => [arr[i * 3], arr[i * 3 + 1], arr[i * 3 + 2]];
  // One scale for all frames; the view follows the pelvis, the ground ticks show the travel.
  let lo = [Infinity, Infinity], hi = [-Infinity, -Infinity];
  const pel = fit.body_names.indexOf("pelvis");
  for (let fr = 0; fr < fit.frames; fr++) {
    const c = P(pt(fit.body_xpos, fr * nb + pel));
    for (let b = 1; b < nb; b++) {
      const q = P(pt(fit.body_xpos, fr * nb + b));
      lo = [Math.min(lo[0], q[0] - c[0]), Math.min(lo[1], q[1])];
      hi = [Math.max(hi[0], q[0] - c[0]), Math.max(hi[1], q[1])];
    }
  }
  const pad = 0.25;
  const sc = Math.min((cv.width - 40) / (hi[0] - lo[0] + 2 * pad), (cv.height - 40) / (hi[1] - lo[1] + 2 * pad));
  const cx = P(pt(fit.body_xpos, f * nb + pel))[0];
  const S = (p) => { const q = P(p); return [cv.width / 2 + (q[0] - cx) * sc, cv.height - 20 - (q[1] - lo[1] + pad) * sc]; };
  const gy = cv.height - 20 - pad * sc;
  g.strokeStyle = "#b8c1cc"; g.lineWidth = 1;
  g.beginPath(); g.moveTo(10, gy); g.lineTo(cv.width - 10, gy); g.stroke();
  for (let m = Math.ceil(cx - cv.width / 2 / sc) * 4; m / 4 <= cx + cv.width / 2 / sc; m++) {
    const x = cv.width / 2 + (m / 4 - cx) * sc;
    g.beginPath(); g.moveTo(x, gy); g.lineTo(x, gy + (m % 4 ? 4 : 9)); g.stroke();
  }
  g.fillStyle = "#5a6472"; g.font = "11px system-ui";
  g.fillText("ground ticks every 0.25 m", 12, cv.height - 4);
  const color = (name) => (name.endsWith("_r") ? "#c0392b" : name.endsWith("_l") ? "#2c6fbb" : "#39424e");
  g.lineCap = "round";
  for (let b = 2; b < nb; b++) {
    const p = fit.parents[b];
    if (p === 0) continue;
    const a = S(pt(fit.body_xpos, f * nb + b)), c = S(pt(fit.body_xpos, f * nb + p));
    g.strokeStyle = color(fit.body_names[b]);
    g.lineWidth = fit.body_names[b].match(/(prox|mid|dist|mc)_/) ? 1.5 : 4;
    g.beginPath(); g.moveTo(c[0], c[1]); g.lineTo(a[0], a[1]); g.stroke();
  }
  const head = fit.body_names.indexOf("head");
  if (head > 0) {
    const hp = pt(fit.body_xpos, f * nb + head);
    hp[view.up] += 0.1;
    const h = S(hp);
    g.strokeStyle = "#39424e"; g.lineWidth = 3;
    g.beginPath(); g.arc(h[0], h[1], 0.1 * sc, 0, 2 * Math.PI); g.stroke();
  }
  for (let k = 0; k < nm; k++) {
    const o = pt(fit.observed, f * nm + k);
    if (o.some(Number.isNaN)) continue;
    const s = S(o);
    g.fillStyle = "#f39c12";
    g.beginPath(); g.arc(s[0], s[1], 3, 0, 2 * Math.PI); g.fill();
  }
  // Fitted sites only of markers the file has: the set's absent ones would be noise here.
  g.strokeStyle = "#27ae60"; g.lineWidth = 1.5;
  for (let k = 0; k < nm; k++) {
    if (!current.present[k]) continue;
    const s = S(pt(fit.fitted, f * nm + k));
    g.beginPath(); g.arc(s[0], s[1], 4.5, 0, 2 * Math.PI); g.stroke();
  }
  $("frameinfo").textContent = `${f + 1}/${fit.frames}, t = ${fit.times[f].toFixed(3)} s, RMS ${(fit.rms[f] * 1e3).toFixed(1)} mm`;
  plots(f);
}

const PANELS = [
  ["hip_flexion", "hip flexion"],
  ["knee_angle", "knee flexion"],
  ["ankle_angle", "ankle dorsiflexion"],
];

// Round tick positions covering [lo, hi] (about `n` of them: steps of 1, 2 or 5 × 10^k).
function ticks(lo, hi, n) {
  const raw = (hi - lo) / Math.max(1, n);
  const p = Math.pow(10, Math.floor(Math.log10(raw)));
  const step = [1, 2, 5, 10].map((m) => m * p).find((s) => s >= raw) ?? raw;
  const out = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + 1e-9 * step; v += step) out.push(Math.abs(v) < 1e-12 ? 0 : v);
  return { out, step };
}

function fmt(v, step) {
  return step >= 1 ? v.toFixed(0) : v.toFixed(Math.min(3, Math.ceil(-Math.log10(step))));
}

// The lines to draw per side, as [frame, x] pairs: the whole trial against time (s), or one
// line per gait cycle (heel strike to the next on that side) against % of the cycle.
function xLines(fit, side) {
  const t = Array.from(fit.times);
  if (!$("cycle").checked) {
    return { lines: [t.map((v, k) => [k, v])], lo: t[0], hi: t[t.length - 1] > t[0] ? t[t.length - 1] : t[0] + 1, unit: "time (s)" };
  }
  const s = Array.from(side === "r" ? fit.strikes_right : fit.strikes_left);
  const lines = [];
  for (let i = 0; i + 1 < s.length; i++) {
    lines.push(t.flatMap((v, k) => (v >= s[i] && v <= s[i + 1] ? [[k, (100 * (v - s[i])) / (s[i + 1] - s[i])]] : [])));
  }
  return { lines, lo: 0, hi: 100, unit: "gait cycle (%)" };
}

function plots(f) {
  const { fit } = current;
  const cv = $("plots"), g = cv.getContext("2d");
  g.fillStyle = "#fff";
  g.fillRect(0, 0, cv.width, cv.height);
  const ncol = fit.columns.length;
  const series = (name) => {
    const c = fit.columns.indexOf(name);
    return c < 0 ? null : Array.from({ length: fit.frames }, (_, i) => fit.values[i * ncol + c]);
  };
  const xs = { r: xLines(fit, "r"), l: xLines(fit, "l") };
  const { lo: x0, hi: x1, unit } = xs.r;
  const h = cv.height / PANELS.length, left = 58, right = 14;
  const X = (v) => left + ((v - x0) / (x1 - x0)) * (cv.width - left - right);
  PANELS.forEach(([key, label], i) => {
    const top = i * h + 24, bottom = (i + 1) * h - 30;
    const r = series(`${key}_r`), l = series(`${key}_l`);
    const all = [...(r ?? []), ...(l ?? [])].filter(Number.isFinite);
    let lo = Math.min(...all), hi = Math.max(...all);
    if (!(hi > lo)) { lo -= 1; hi += 1; }
    const m = 0.08 * (hi - lo); lo -= m; hi += m;
    const Y = (v) => bottom - ((v - lo) / (hi - lo)) * (bottom - top);
    g.strokeStyle = "#c9d1dc"; g.lineWidth = 1;
    g.strokeRect(left, top, cv.width - left - right, bottom - top);
    g.font = "11px system-ui"; g.fillStyle = "#5a6472"; g.textAlign = "right";
    const yt = ticks(lo, hi, 4);
    for (const v of yt.out) {
      g.strokeStyle = v === 0 ? "#9aa5b3" : "#eef1f5";
      g.beginPath(); g.moveTo(left, Y(v)); g.lineTo(cv.width - right, Y(v)); g.stroke();
      g.fillText(fmt(v, yt.step), left - 5, Y(v) + 4);
    }
    g.textAlign = "center";
    const xt = ticks(x0, x1, Math.max(3, Math.floor((cv.width - left - right) / 70)));
    for (const v of xt.out) {
      g.strokeStyle = "#9aa5b3";
      g.beginPath(); g.moveTo(X(v), bottom); g.lineTo(X(v), bottom + 4); g.stroke();
      g.fillText(fmt(v, xt.step), X(v), bottom + 15);
    }
    g.fillText(unit, left + (cv.width - left - right) / 2, bottom + 27);
    g.textAlign = "left";
    g.fillStyle = "#1d2430"; g.font = "bold 13px system-ui"; g.fillText(label, left, top - 7);
    g.font = "12px system-ui"; g.fillStyle = "#5a6472";
    g.save(); g.translate(14, (top + bottom) / 2); g.rotate(-Math.PI / 2); g.textAlign = "center"; g.fillText("angle (°)", 0, 0); g.restore();
    g.fillStyle = "#c0392b"; g.fillText("right", cv.width - right - 70, top - 7);
    g.fillStyle = "#2c6fbb"; g.fillText("left", cv.width - right - 30, top - 7);
    for (const [s, col, side] of [[r, "#c0392b", "r"], [l, "#2c6fbb", "l"]]) {
      if (!s) continue;
      g.strokeStyle = col; g.lineWidth = 2;
      for (const line of xs[side].lines) {
        g.beginPath();
        let pen = false;
        for (const [k, x] of line) {
          if (!Number.isFinite(s[k])) { pen = false; continue; }
          if (pen) g.lineTo(X(x), Y(s[k])); else g.moveTo(X(x), Y(s[k]));
          pen = true;
        }
        g.stroke();
      }
    }
    if (!$("cycle").checked) {
      g.strokeStyle = "#1d2430"; g.setLineDash([4, 3]);
      g.beginPath(); g.moveTo(X(fit.times[f]), top); g.lineTo(X(fit.times[f]), bottom); g.stroke();
      g.setLineDash([]);
    }
  });
}

// Canvases follow their panels' width (no sideways scroll on a 1024-px window).
function fitCanvases() {
  const pw = $("plots").parentElement.clientWidth - 22;
  const w = Math.max(320, Math.min(900, pw));
  if ($("plots").width !== w) $("plots").width = w;
  const vw = Math.max(240, Math.min(420, $("view").parentElement.clientWidth - 22));
  if ($("view").width !== vw) { $("view").width = vw; $("view").height = Math.round(vw * 1.2); }
  draw();
}

async function readFile(input) {
  const file = input.files[0];
  // Cleared at once, so choosing the same file again fires `change` again.
  input.value = "";
  // Bytes, not text: a C3D is binary.
  return file ? { name: file.name, data: new Uint8Array(await file.arrayBuffer()) } : null;
}

function describeInputs() {
  $("files").textContent = `marker set: ${inputs.markerset ? inputs.markerset.name : "built-in B3D-99 (102 markers)"}` +
    (inputs.tasks ? `; IK tasks: ${inputs.tasks.name}` : "") + (inputs.trial ? `; trial: ${inputs.trial.name}` : "");
  $("clearset").disabled = !inputs.markerset && !inputs.tasks;
}

async function protocolChanged(which, input) {
  const f = await readFile(input);
  if (!f) return;
  inputs[which] = f;
  describeInputs();
  clearResult();
  if (inputs.trial) runFit(inputs.trial);
  else $("status").textContent = `${f.name} loaded; choose a trial to fit`;
}

$("frame").addEventListener("input", draw);
$("azimuth").addEventListener("input", draw);
$("cycle").addEventListener("change", draw);
$("cancel").addEventListener("click", () => cancelFit && cancelFit());
$("example").addEventListener("click", () => { inputs.trial = { name: "walk.trc", data: exampleBytes() }; describeInputs(); runFit(inputs.trial); });
$("file").addEventListener("change", async (ev) => {
  const f = await readFile(ev.target);
  if (f) { inputs.trial = f; describeInputs(); runFit(f); }
});
$("markerset").addEventListener("change", (ev) => protocolChanged("markerset", ev.target));
$("tasks").addEventListener("change", (ev) => protocolChanged("tasks", ev.target));
$("clearset").addEventListener("click", () => { inputs.markerset = null; inputs.tasks = null; describeInputs(); clearResult(); if (inputs.trial) runFit(inputs.trial); });
window.addEventListener("resize", fitCanvases);
fitCanvases();
start().catch(fail);
