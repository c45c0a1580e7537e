// The page: probe WebGPU, open b3d-web, fit a marker file (or the shipped example), draw the
// skeleton and markers per frame and the hip/knee/ankle waveforms. No bundler, no network:
// everything comes from this folder (pkg/ is written by web/build.sh).
import initWasm, { connect, example_trc } from "./pkg/b3d_web.js";

const $ = (id) => document.getElementById(id);
const params = new URLSearchParams(location.search);
// Read by the end-to-end test (web/test/e2e.py): done/error flags and the fitted numbers.
const status = (window.b3dState = { done: false, error: null, result: null, webgpu: null, adapter: null });
// Where the page runs the LM: the batched GPU solver (b3d_ik::lm::gpu, all frames in one batch)
// or the f64 CPU reference (frame after frame); `?solver=` overrides it.
const DEFAULT_LM = "gpu";
let b3d = null;
let current = null; // { fit, view } of the last finished fit

function message(text, isError) {
  const m = $("message");
  m.textContent = text;
  m.className = isError ? "error" : "";
  m.style.display = text ? "block" : "none";
}

let adapterLabel = "";

async function probeWebGPU() {
  if (!navigator.gpu) {
    return "this browser has no WebGPU (navigator.gpu is missing). Use a current Chrome, Edge, Safari or Firefox; on Linux, Chrome needs chrome://flags/#enable-unsafe-webgpu.";
  }
  try {
    const a = await navigator.gpu.requestAdapter();
    if (!a) return "WebGPU is present but offers no adapter (disabled or blocklisted for this GPU).";
    const i = a.info ?? {};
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

async function start() {
  try {
    await initWasm();
  } catch (e) {
    fail(`could not load the WebAssembly module (pkg/b3d_web_bg.wasm; run web/build.sh): ${e}`);
    return;
  }
  const why = await probeWebGPU();
  b3d = await connect(why === null);
  window.b3d = b3d; // the API, for the console and the end-to-end test
  status.webgpu = !b3d.gpu_error;
  status.adapter = b3d.gpu_error ? null : `${adapterLabel || "unnamed adapter"} (wgpu: ${b3d.adapter})`;
  if (b3d.gpu_error) {
    $("adapter").textContent = "none";
    message(`WebGPU is not available: ${why ?? b3d.gpu_error} The fit still runs on the CPU in WebAssembly, without the GPU FK and GPU LM.`, false);
    $("solver").value = "cpu";
    $("solver").disabled = true;
  } else {
    $("adapter").textContent = status.adapter;
  }
  $("example").disabled = false;
  $("status").textContent = "ready";
  if (!b3d.gpu_error) $("solver").value = params.get("solver") ?? DEFAULT_LM;
  if (params.get("autorun") === "example") runFit("walk.trc", exampleBytes());
}

// The example as the bytes of a file, like a chosen one.
function exampleBytes() {
  return new TextEncoder().encode(example_trc());
}

async function runFit(name, data) {
  $("example").disabled = true;
  $("file").disabled = true;
  status.done = false;
  status.error = null;
  const gpuLm = $("solver").value === "gpu";
  const t0 = performance.now();
  $("status").textContent = `fitting ${name}…`;
  try {
    const fit = await b3d.fit(name, data, gpuLm, (done, total) => {
      $("status").textContent = `fitting ${name}: ${done}/${total} frames (${((performance.now() - t0) / 1000).toFixed(1)} s)`;
    });
    const ms = performance.now() - t0;
    show(fit, name);
    const fkErr = fit.fk_max_error;
    $("status").textContent = `${name}: fitted in ${fit.fit_seconds.toFixed(1)} s, LM on ${fit.solver.toUpperCase()}` + (Number.isNaN(fkErr) ? "" : `; GPU FK of ${fit.frames} frames ${fit.fk_seconds.toFixed(1)} s, vs f64 FK ${(fkErr * 1e6).toFixed(1)} µm`);
    status.result = {
      name,
      frames: fit.frames,
      columns: fit.columns,
      values: Array.from(fit.values),
      solver: fit.solver,
      fk_max_error: Number.isNaN(fkErr) ? null : fkErr,
      summary: fit.summary,
      flags: fit.flags,
      elapsed_ms: ms,
      fit_seconds: fit.fit_seconds,
      fk_seconds: fit.fk_seconds,
    };
    status.done = true;
  } catch (e) {
    fail(e);
  } finally {
    $("example").disabled = false;
    $("file").disabled = false;
  }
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
  g.strokeStyle = "#27ae60"; g.lineWidth = 1.5;
  for (let k = 0; k < nm; k++) {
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
  const t = fit.times, t0 = t[0], t1 = t[t.length - 1] > t0 ? t[t.length - 1] : t0 + 1;
  const h = cv.height / PANELS.length, left = 54, right = 14;
  PANELS.forEach(([key, label], i) => {
    const top = i * h + 22, bottom = (i + 1) * h - 22;
    const r = series(`${key}_r`), l = series(`${key}_l`);
    const all = [...(r ?? []), ...(l ?? [])].filter(Number.isFinite);
    let lo = Math.min(...all), hi = Math.max(...all);
    if (!(hi > lo)) { lo -= 1; hi += 1; }
    const m = 0.08 * (hi - lo); lo -= m; hi += m;
    const X = (v) => left + ((v - t0) / (t1 - t0)) * (cv.width - left - right);
    const Y = (v) => bottom - ((v - lo) / (hi - lo)) * (bottom - top);
    g.strokeStyle = "#e3e8ef"; g.lineWidth = 1;
    g.strokeRect(left, top, cv.width - left - right, bottom - top);
    if (lo < 0 && hi > 0) { g.beginPath(); g.moveTo(left, Y(0)); g.lineTo(cv.width - right, Y(0)); g.stroke(); }
    g.fillStyle = "#1d2430"; g.font = "bold 13px system-ui"; g.fillText(`${label} (°)`, left, top - 6);
    g.font = "12px system-ui";
    g.fillStyle = "#c0392b"; g.fillText("right", cv.width - right - 70, top - 6);
    g.fillStyle = "#2c6fbb"; g.fillText("left", cv.width - right - 30, top - 6);
    g.font = "11px system-ui"; g.fillStyle = "#5a6472";
    g.fillText(hi.toFixed(0), 8, top + 10); g.fillText(lo.toFixed(0), 8, bottom);
    if (i === PANELS.length - 1) g.fillText(`time (s) ${t0.toFixed(2)} – ${t1.toFixed(2)}`, left, bottom + 16);
    for (const [s, col] of [[r, "#c0392b"], [l, "#2c6fbb"]]) {
      if (!s) continue;
      g.strokeStyle = col; g.lineWidth = 2; g.beginPath();
      s.forEach((v, k) => (k ? g.lineTo(X(t[k]), Y(v)) : g.moveTo(X(t[k]), Y(v))));
      g.stroke();
    }
    g.strokeStyle = "#1d2430"; g.setLineDash([4, 3]);
    g.beginPath(); g.moveTo(X(t[f]), top); g.lineTo(X(t[f]), bottom); g.stroke();
    g.setLineDash([]);
  });
}

function show(fit, name) {
  current = { fit, view: viewOf(fit) };
  const fr = $("frame");
  fr.max = String(fit.frames - 1);
  fr.value = String(Math.min(fit.frames - 1, Math.max(0, Number(params.get("frame") ?? 0) || 0)));
  fr.disabled = false;
  $("summary").textContent = `${name}: ${fit.summary}` + (fit.flags.length ? `; flagged: ${fit.flags.join("; ")}` : "");
  draw();
}

$("frame").addEventListener("input", draw);
$("azimuth").addEventListener("input", draw);
$("example").addEventListener("click", () => runFit("walk.trc", exampleBytes()));
$("file").addEventListener("change", async (ev) => {
  const file = ev.target.files[0];
  // Bytes, not text: a C3D is binary.
  if (file) runFit(file.name, new Uint8Array(await file.arrayBuffer()));
});
start().catch(fail);
