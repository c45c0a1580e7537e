// The fit off the page's main thread (docs/web.md#the-worker): a module Web Worker that loads
// its own copy of b3d-web, opens WebGPU where the browser offers it in workers, and runs
// `b3d.fit`, posting named phases and the finished arrays back. The page cancels a fit by
// terminating the worker.
import initWasm, { connect } from "./pkg/b3d_web.js";

let ready = null;

async function open(webgpu) {
  await initWasm();
  // A worker has its own navigator.gpu; the page tells it whether the page found an adapter.
  const ok = webgpu && !!self.navigator?.gpu && !!(await self.navigator.gpu.requestAdapter().catch(() => null));
  return connect(ok);
}

// Everything the page draws and the test reads, as plain data (typed arrays are transferred).
function plain(fit) {
  const o = {};
  for (const k of ["frames", "times", "qpos", "nq", "columns", "values", "marker_names", "observed", "fitted",
    "body_names", "parents", "body_xpos", "rms", "flags", "flag_groups", "fk_max_error", "solver", "summary",
    "matched", "unknown", "absent", "duplicates", "warning", "unobserved", "notes", "strikes_right", "strikes_left",
    "mot", "json", "stem", "fit_seconds", "fk_seconds"]) {
    o[k] = fit[k];
  }
  fit.free();
  return o;
}

self.onmessage = async (ev) => {
  const m = ev.data;
  try {
    if (m.type === "init") {
      ready = open(m.webgpu);
      const b3d = await ready;
      self.postMessage({ type: "ready", gpu_error: b3d.gpu_error ?? null, adapter: b3d.adapter });
    } else if (m.type === "fit") {
      const b3d = await ready;
      const progress = (phase, done, total) => self.postMessage({ type: "progress", phase, done, total });
      const fit = plain(await b3d.fit(m.name, m.data, m.msName, m.ms, m.tasksName, m.tasks, m.gpu, progress));
      const transfer = Object.values(fit).filter((v) => ArrayBuffer.isView(v)).map((v) => v.buffer);
      self.postMessage({ type: "done", fit }, transfer);
    }
  } catch (e) {
    self.postMessage({ type: "error", message: e && e.message ? e.message : String(e) });
  }
};
