#!/usr/bin/env python3
"""End-to-end browser test of web/www: headless Chromium (Debian's chromium + chromium-driver,
driven over the W3C WebDriver HTTP protocol with the standard library only, so no network or
npm is needed) loads the page, fits the shipped example on WebGPU (SwiftShader), and the angles
are checked against the native `b3d-wgpu fit` of the same file.

Needs web/build.sh to have written web/www/pkg and the native fits' .mot, e.g.
    cargo run --release -- fit data/walk.trc --out target/web-native --no-plot
    cargo run --release -- fit data/walk.trc --out target/web-native-gpu --no-plot --solver gpu
    python3 web/test/e2e.py

Checks: the page reports a WebGPU adapter; the fit (LM on the GPU by default) completes; the
native GPU fit's determined coordinates (GPU_COLUMNS) agree within 2e-2 rad / 5 mm (f32 on two
different adapters), and with the CPU LM every .mot column of the native CPU fit within 1e-3
(radians for angles, metres for translations);
the GPU FK of the fitted frames (run with the GPU LM) matches the f64 FK (<= 1e-4 m) and the batched `b3d.fk` is
consistent across a batch; without WebGPU the page shows its message and still fits (CPU) to
the same numbers. Writes target/web-e2e/page.png (and page-no-webgpu.png) for inspection.

Issue 24 (the page as a lab tool), with the native fit of the lab-protocol fixture
    cargo run --release -- fit web/test/lab/gait2392_walk.trc --markerset web/test/lab/gait2392_markers.xml \
        --weights web/test/lab/gait2392_tasks.xml --out target/web-native-lab --no-plot
- the GPU fit of the example runs in a Web Worker with named phases (compile, pose, fk), and the
  main thread runs no task longer than MAIN_THREAD_BOUND_MS during it (Long Tasks API; the
  longest gap of a 10 ms timer is printed too);
- the Gait2392-style trial with its marker set and IK task file uploaded fits on the solver the
  adapter's default picks (CPU on SwiftShader), and the page's `.mot` download (read from the
  link's blob) matches the CLI's `.mot` within the CPU-path bound (and is reported if identical);
  the warning names the segments the protocol leaves unobserved (the arms), not the legs;
- a broken file then leaves a clean error state (no result shown), and choosing the same trial
  again fits it again and clears the error;
- back on the built-in markers, the same trial is fitted with the prominent warning naming the
  unobserved thighs (the alias table matches R.ASIS, R.Knee.Lat, ...);
- Cancel stops a GPU fit during its shader compile and leaves the page usable; the example
  offers the % gait cycle axis;
- screenshots lab.png (1320x1000), lab-1024.png (1024x768, no sideways scroll),
  lab-builtin-warning.png, lab-refused.png and page-cycle.png;
- the example against the lab marker set is refused (one marker matched), naming the pelvis.
"""

import argparse
import base64
import json
import math
import os
import pathlib
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.error
import urllib.request

HERE = pathlib.Path(__file__).resolve().parent
REPO = HERE.parent.parent
sys.path.insert(0, str(HERE.parent))
import serve  # noqa: E402  (web/serve.py)

ANGLE_TOL_RAD = 1e-3
TRANSLATION_TOL_M = 1e-3
# The GPU LM is f32: SwiftShader and lavapipe round differently, and along the flat directions
# of the fit the two end apart even after the f64 polish (measured on the example: hips, knees
# and ankles <= 0.3 degrees, elbows up to 0.87 degrees); the CPU path, f64 in both, is held
# to ANGLE_TOL_RAD. A broken kernel misses by degrees to tens of degrees.
GPU_ANGLE_TOL_RAD = 2e-2
GPU_TRANSLATION_TOL_M = 5e-3
FK_TOL_M = 1e-4
# The main thread's longest task during a GPU fit (the fit runs in a worker; the page only
# draws progress), from the browser's Long Tasks API (tasks over 50 ms are reported). A 10 ms
# timer's longest gap is printed beside it: on two cores shared with SwiftShader's threads (and
# other builds) it also counts time the OS gave the thread to no one (one run: 540 ms of gap with
# no task over 50 ms), so it is a measurement, not the bound.
MAIN_THREAD_BOUND_MS = 100.0
LAB = REPO / "web" / "test" / "lab"
TRANSLATIONS = {"pelvis_tx", "pelvis_ty", "pelvis_tz"}
# The GPU fits (f32 on SwiftShader here, on lavapipe natively) are compared on the coordinates
# the 102 markers determine. Each fingertip marker leaves its finger's MCP/PIP/DIP split free,
# the five lumbar levels share one trunk rotation, and the shoulder's elevation plane is
# undefined at low elevation: there f32 round-off picks different, equally good, solutions.
GPU_COLUMNS = {
    "pelvis_tx", "pelvis_ty", "pelvis_tz", "pelvis_tilt", "pelvis_list", "pelvis_rotation",
    "lumbar_extension", "lumbar_bending", "lumbar_rotation",
} | {f"{c}_{s}" for s in "rl" for c in (
    "hip_flexion", "hip_adduction", "hip_rotation", "knee_angle", "ankle_angle", "subtalar_angle",
    "arm_flex", "arm_add", "arm_rot", "elbow_flex",
)}

# Headless Chromium with WebGPU on SwiftShader (no GPU, no display); nothing reaches the network.
BASE_ARGS = [
    "--headless=new",
    "--no-sandbox",
    "--disable-dev-shm-usage",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-default-apps",
    "--disable-extensions",
    "--no-first-run",
    "--no-default-browser-check",
    "--disable-quic",
    "--window-size=1320,1000",
]
WEBGPU_ARGS = ["--enable-unsafe-webgpu", "--use-webgpu-adapter=swiftshader"]
# Chromium on Linux without those flags exposes navigator.gpu but grants no adapter.
NO_WEBGPU_ARGS: list = []


class Failure(Exception):
    """A check of the test failed."""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class WebDriver:
    """The few W3C WebDriver commands the test needs, over chromedriver's HTTP endpoint."""

    def __init__(self, chromedriver: str, log: pathlib.Path):
        self.port = free_port()
        self.log = open(log, "w")
        self.proc = subprocess.Popen([chromedriver, f"--port={self.port}", "--allowed-ips=127.0.0.1"], stdout=self.log, stderr=subprocess.STDOUT)
        self.base = f"http://127.0.0.1:{self.port}"
        for _ in range(100):
            try:
                if self.call("GET", "/status").get("ready"):
                    return
            except (urllib.error.URLError, ConnectionError):
                pass
            time.sleep(0.1)
        raise Failure(f"chromedriver did not start (log: {log})")

    def call(self, method: str, path: str, body=None, timeout: float = 120):
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.base + path, data=data, method=method, headers={"Content-Type": "application/json"})
        try:
            with urllib.request.urlopen(req, timeout=timeout) as r:
                return json.loads(r.read())["value"]
        except urllib.error.HTTPError as e:
            raise Failure(f"WebDriver {method} {path}: {e.code} {e.read().decode(errors='replace')[:2000]}") from None

    def close(self):
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        self.log.close()


class Browser:
    """One Chromium session with a fresh profile."""

    def __init__(self, wd: WebDriver, binary: str, args: list, profile: pathlib.Path):
        self.wd = wd
        caps = {
            "browserName": "chrome",
            "goog:chromeOptions": {"binary": binary, "args": BASE_ARGS + args + [f"--user-data-dir={profile}"]},
            "goog:loggingPrefs": {"browser": "ALL"},
        }
        self.sid = wd.call("POST", "/session", {"capabilities": {"alwaysMatch": caps}})["sessionId"]
        # Async scripts wait on GPU work (a first kernel compile on SwiftShader takes seconds).
        self.cmd("POST", "/timeouts", {"script": 600_000})

    def cmd(self, method: str, what: str, body=None, timeout: float = 120):
        return self.wd.call(method, f"/session/{self.sid}{what}", body, timeout)

    def goto(self, url: str):
        self.cmd("POST", "/url", {"url": url})

    def js(self, script: str, *args):
        return self.cmd("POST", "/execute/sync", {"script": script, "args": list(args)})

    def element(self, css: str) -> str:
        r = self.cmd("POST", "/element", {"using": "css selector", "value": css})
        return next(iter(r.values()))

    def choose_file(self, css: str, path: pathlib.Path):
        """Choose `path` in the file input `css`, as a user would (fires `change`)."""
        self.cmd("POST", f"/element/{self.element(css)}/value", {"text": str(path)})

    def click(self, css: str):
        self.cmd("POST", f"/element/{self.element(css)}/click", {})

    def window(self, width: int, height: int):
        self.cmd("POST", "/window/rect", {"width": width, "height": height})

    def screenshot(self, path: pathlib.Path):
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        tmp.write_bytes(base64.b64decode(self.cmd("GET", "/screenshot")))
        tmp.replace(path)

    def console(self) -> list:
        try:
            return [f"{e.get('level')}: {e.get('message')}" for e in self.cmd("POST", "/se/log", {"type": "browser"})]
        except Failure:
            return []

    def close(self):
        try:
            self.cmd("DELETE", "")
        except Failure:
            pass


def read_mot(path: pathlib.Path):
    """Column names (without time) and rows of an OpenSim .mot written by `b3d-wgpu fit`."""
    lines = path.read_text().splitlines()
    end = lines.index("endheader")
    names = lines[end + 1].split("\t")
    if names[0] != "time":
        raise Failure(f"{path}: expected a time column first, got {names[0]!r}")
    rows = [[float(v) for v in l.split("\t")] for l in lines[end + 2:] if l.strip()]
    return names[1:], [r[1:] for r in rows]


def wait_done(b: Browser, timeout_s: float):
    t0 = time.time()
    last = ""
    while time.time() - t0 < timeout_s:
        s = b.js("const s = window.b3dState; return s ? {done: s.done, error: s.error, status: document.getElementById('status').textContent} : null;")
        if s:
            if s["error"]:
                raise Failure(f"the page reported an error: {s['error']}")
            if s["done"]:
                return
            # The status ends in a running clock: print when the phase changes, not each tick.
            phase = s["status"].rsplit(" (", 1)[0]
            if phase != last:
                last = phase
                print(f"  [{time.time() - t0:5.1f} s] {s['status']}", flush=True)
        time.sleep(0.5)
    raise Failure(f"no completion flag after {timeout_s} s (last status: {last!r})")


def batched_fk(b: Browser) -> str:
    """The page's batched GPU FK (`b3d.fk`) on three poses: shapes, finite values, and each
    pose's rows equal to those of the same pose alone (no cross-talk between batch items)."""
    r = b.cmd("POST", "/execute/async", {"script": """
        const done = arguments[arguments.length - 1];
        const b3d = window.b3d, nq = b3d.nq, q0 = b3d.neutral_qpos();
        const one = new Float32Array(q0), three = new Float32Array(3 * nq);
        for (let k = 0; k < 3; k++) three.set(q0, k * nq);
        three[nq + 2] += 0.5;          // pose 2: the root half a metre higher
        three[2 * nq + 11] += 0.3;     // pose 3: knee_angle_r (qpos 11, after root 7 + hip ball 4) bent
        Promise.all([b3d.fk(one), b3d.fk(three)])
          .then(([a, c]) => done({nb: b3d.body_names().length, a: Array.from(a.xpos), c: Array.from(c.xpos), sa: a.site_xpos.length, sc: c.site_xpos.length}))
          .catch((e) => done({error: String(e)}));""", "args": []}, timeout=300)
    if r.get("error"):
        raise Failure(f"b3d.fk failed: {r['error']}")
    n = 3 * r["nb"]
    a, c = r["a"], r["c"]
    if len(a) != n or len(c) != 3 * n or r["sc"] != 3 * r["sa"]:
        raise Failure(f"b3d.fk shapes: xpos {len(a)} and {len(c)} for {r['nb']} bodies, sites {r['sa']} and {r['sc']}")
    if not all(math.isfinite(v) for v in a + c):
        raise Failure("b3d.fk returned non-finite positions")
    d0 = max(abs(x - y) for x, y in zip(a, c[:n]))
    lift = [c[n + i] - a[i] for i in range(n)]
    d1 = max(abs(lift[i] - (0.5 if i % 3 == 2 else 0.0)) for i in range(3, n))
    d2 = max(abs(x - y) for x, y in zip(a, c[2 * n:]))
    if d0 > 1e-6 or d1 > 1e-5 or d2 < 1e-3:
        raise Failure(f"b3d.fk batch items are inconsistent: same pose {d0:.2e} m apart, lifted pose off by {d1:.2e} m, bent pose moved {d2:.2e} m")
    return f"b3d.fk: batch of 3 consistent (same pose {d0:.1e} m, +0.5 m root lift exact to {d1:.1e} m, bent knee moves bodies {d2 * 100:.1f} cm)"


def compare(native_path: pathlib.Path, result: dict, only: set | None = None, angle_tol: float = ANGLE_TOL_RAD, translation_tol: float = TRANSLATION_TOL_M) -> str:
    names, rows = read_mot(native_path)
    if only is not None:
        keep = [j for j, n in enumerate(names) if n in only]
        if len(keep) != len(only):
            raise Failure(f"the native .mot lacks {sorted(only - set(names))}")
        names = [names[j] for j in keep]
        rows = [[row[j] for j in keep] for row in rows]
    cols = result["columns"]
    if result["frames"] != len(rows):
        raise Failure(f"browser fitted {result['frames']} frames, native {len(rows)}")
    if len(result["values"]) != len(rows) * len(cols):
        raise Failure(f"browser returned {len(result['values'])} values for {len(rows)} frames x {len(cols)} columns")
    missing = [n for n in names if n not in cols]
    if missing:
        raise Failure(f"columns of the native .mot missing in the browser fit: {missing}")
    worst = (0.0, "", 0)
    bad = []
    for j, n in enumerate(names):
        c = cols.index(n)
        for f, row in enumerate(rows):
            web = result["values"][f * len(cols) + c]
            nat = row[j]
            if nat is None or math.isnan(nat):
                if web is not None and not math.isnan(web):
                    bad.append(f"{n} frame {f}: native NaN, browser {web}")
                continue
            if web is None:
                bad.append(f"{n} frame {f}: browser has no value")
                continue
            err = abs(web - nat) if n in TRANSLATIONS else math.radians(abs(web - nat))
            tol = translation_tol if n in TRANSLATIONS else angle_tol
            if err > tol:
                bad.append(f"{n} frame {f}: browser {web:.6f}, native {nat:.6f}")
            if n not in TRANSLATIONS and err > worst[0]:
                worst = (err, n, f)
    if bad:
        raise Failure(f"{len(bad)} values differ beyond tolerance, e.g.:\n  " + "\n  ".join(bad[:12]))
    return f"{len(names)} columns x {len(rows)} frames match the native fit; largest angle difference {worst[0]:.2e} rad ({worst[1]}, frame {worst[2]})"


MONITOR = """
const m = window.b3dMon = {maxGap: 0, samples: 0, last: performance.now(), long: []};
m.timer = setInterval(() => {
  const n = performance.now(), g = n - m.last;
  m.last = n;
  const s = window.b3dState;
  if (!s || s.done || s.error) return;
  m.samples++;
  if (g > m.maxGap) m.maxGap = g;
}, 10);
try { new PerformanceObserver((l) => { for (const e of l.getEntries()) m.long.push(e.duration); }).observe({type: "longtask"}); } catch (e) {}
"""


def wait_ready(b: Browser, timeout_s: float = 120):
    for _ in range(int(timeout_s * 4)):
        s = b.js("const s = window.b3dState; return s && {webgpu: s.webgpu, ready: !document.getElementById('example').disabled, error: s.error};")
        if s and s["error"]:
            raise Failure(f"the page failed to start: {s['error']}")
        if s and s["ready"]:
            return
        time.sleep(0.25)
    raise Failure("the page did not become ready")


def page_text(b: Browser) -> dict:
    return b.js("""const t = (id) => document.getElementById(id).textContent;
        const shown = (id) => getComputedStyle(document.getElementById(id)).display !== 'none';
        return {summary: t('summary'), warning: shown('warning') ? t('warning') : '', message: shown('message') ? t('message') : '',
                details: Array.from(document.querySelectorAll('#details summary')).map((s) => s.textContent),
                downloads: Array.from(document.querySelectorAll('#downloads a')).map((a) => a.textContent),
                scroll: document.documentElement.scrollWidth, width: document.documentElement.clientWidth};""")


def fit_file(b: Browser, css: str, path: pathlib.Path, timeout_s: float):
    b.js("window.b3dState.done = false; window.b3dState.error = null;")
    b.choose_file(css, path)
    wait_done(b, timeout_s)
    return b.js("return window.b3dState;")


def lab_protocol(b: Browser, url: str, native: pathlib.Path, out: pathlib.Path, timeout_s: float) -> None:
    """Issue 24: marker-set upload, the .mot download vs the CLI, errors, re-selection, warnings."""
    b.goto(url)
    wait_ready(b)
    d = b.js("return window.b3dState.defaultSolver;")
    b.choose_file("#markerset", LAB / "gait2392_markers.xml")
    b.choose_file("#tasks", LAB / "gait2392_tasks.xml")
    t0 = time.time()
    s = fit_file(b, "#file", LAB / "gait2392_walk.trc", timeout_s)
    r = s["result"]
    print(f"lab trial with its marker set: {r['summary']} ({time.time() - t0:.1f} s, LM on {r['solver']}, default {d}, worker {r['worker']})")
    if r["solver"] != d or (d != "cpu" and "swiftshader" in (s["adapter"] or "").lower()):
        raise Failure(f"the default solver on {s['adapter']!r} should be the CPU one; the page chose {d!r} and ran {r['solver']!r}")
    if r["matched"] != r["markers"]:
        raise Failure(f"the lab marker set should match every column: {r['matched']} of {r['markers']}")
    w = r["warning"] or ""
    if "right upper arm" not in w or "thigh" in w or "shank" in w:
        raise Failure(f"the lab protocol's warning should name the arms and not the legs: {w!r}")
    mot = b.cmd("POST", "/execute/async", {"script": """const done = arguments[arguments.length - 1];
        fetch(document.getElementById('dl-mot').href).then((r) => r.text()).then(done, (e) => done('ERROR ' + e));""", "args": []})
    (out / "lab-download.mot").write_text(mot)
    names, rows = read_mot(out / "lab-download.mot")
    web = {"frames": len(rows), "columns": names, "values": [v for row in rows for v in row]}
    same = mot == native.read_text()
    print("lab .mot download vs CLI .mot: " + compare(native, web) + ("; byte-identical" if same else "; not byte-identical"))
    txt = page_text(b)
    if not any(n.endswith(".mot") for n in txt["downloads"]) or not any(n.endswith(".json") for n in txt["downloads"]):
        raise Failure(f"downloads missing: {txt['downloads']}")
    b.screenshot(out / "lab.png")
    b.window(1024, 768)
    time.sleep(0.5)
    txt = page_text(b)
    b.screenshot(out / "lab-1024.png")
    if txt["scroll"] > txt["width"]:
        raise Failure(f"at 1024x768 the page scrolls sideways: content {txt['scroll']} px in {txt['width']} px")
    print(f"at 1024x768: content {txt['scroll']} px wide in a {txt['width']} px viewport (no sideways scroll)")
    b.window(1320, 1000)
    # The refusal: the example (B3D-99's names) against the lab marker set matches one marker.
    b.js("window.b3dState.done = false; window.b3dState.error = null;")
    b.click("#example")
    for _ in range(240):
        s = b.js("return window.b3dState;")
        if s["error"] or s["done"]:
            break
        time.sleep(0.25)
    txt = page_text(b)
    if not s["error"] or "not fitted" not in s["error"] or "pelvis" not in s["error"] or s["result"] is not None or txt["summary"]:
        raise Failure(f"the example against the lab marker set should be refused, naming the unobserved pelvis: {s['error']!r}, page {txt}")
    b.screenshot(out / "lab-refused.png")
    print(f"refused below the threshold: {s['error'][:110]}…")
    # A broken file: a clean error state (no result, no stale warning), then the same trial again.
    bad = out / "broken.trc"
    bad.write_text("PathFileType\t4\t(X/Y/Z)\tbroken.trc\nnot a header\n")
    b.js("window.b3dState.done = false; window.b3dState.error = null;")
    b.choose_file("#file", bad)
    for _ in range(240):
        s = b.js("return window.b3dState;")
        if s["error"]:
            break
        time.sleep(0.25)
    txt = page_text(b)
    if not s["error"] or s["result"] is not None or txt["summary"] or txt["warning"] or "broken.trc" not in txt["message"]:
        raise Failure(f"a broken file should leave a clean error state: error {s['error']!r}, result {s['result'] is not None}, page {txt}")
    print(f"broken file: clean error state ({s['error'][:90]}…)")
    s = fit_file(b, "#file", LAB / "gait2392_walk.trc", timeout_s)
    txt = page_text(b)
    if txt["message"] or s["error"]:
        raise Failure(f"the error banner should be gone after a successful fit: {txt['message']!r}")
    print("the same trial chosen again: fitted, error cleared")
    # The built-in markers on the same trial: the alias table's matches, and the warning.
    b.js("window.b3dState.done = false;")
    b.click("#clearset")
    wait_done(b, timeout_s)
    r = b.js("return window.b3dState.result;")
    txt = page_text(b)
    b.screenshot(out / "lab-builtin-warning.png")
    if not r["warning"] or "right thigh" not in r["warning"] or "right thigh" not in txt["warning"]:
        raise Failure(f"with the built-in markers the page should warn about the thighs: {r['warning']!r}")
    if not any(d.startswith("marker-set markers absent") for d in txt["details"]):
        raise Failure(f"the absent markers should be folded into a section: {txt['details']}")
    print(f"built-in markers: {r['summary']}; warning shown: {txt['warning'][:140]}…")
    # Cancel: a GPU fit of the example stopped during its shader compile; the page stays usable.
    b.js("window.b3dState.done = false; document.getElementById('solver').value = 'gpu';")
    b.click("#example")
    time.sleep(3)
    pre = b.js("return {status: document.getElementById('status').textContent, bar: getComputedStyle(document.getElementById('progressbox')).display, error: window.b3dState.error};")
    if pre["bar"] == "none":
        raise Failure(f"a running fit should show its progress bar and cancel button: {pre}")
    b.click("#cancel")
    time.sleep(1)
    s = b.js("return {cancelled: window.b3dState.cancelled, error: window.b3dState.error, done: window.b3dState.done, status: document.getElementById('status').textContent, bar: getComputedStyle(document.getElementById('progressbox')).display};")
    if not s["cancelled"] or s["error"] or s["done"] or "cancelled" not in s["status"] or s["bar"] != "none":
        raise Failure(f"cancel should stop the fit and say so: {s}")
    print(f"cancel: {s['status']}")


def main() -> int:
    ap = argparse.ArgumentParser(description="end-to-end browser test of web/www")
    ap.add_argument("--native", type=pathlib.Path, default=REPO / "target/web-native/walk.mot", help="the native CPU fit's .mot of data/walk.trc")
    ap.add_argument("--native-gpu", type=pathlib.Path, default=REPO / "target/web-native-gpu/walk.mot", help="the native GPU fit's (--solver gpu) .mot of data/walk.trc")
    ap.add_argument("--native-lab", type=pathlib.Path, default=REPO / "target/web-native-lab/gait2392_walk.mot", help="the native CPU fit's .mot of the lab-protocol fixture")
    ap.add_argument("--out", type=pathlib.Path, default=REPO / "target/web-e2e", help="screenshots and logs")
    ap.add_argument("--chromium", default=shutil.which("chromium") or "/usr/bin/chromium")
    ap.add_argument("--chromedriver", default=shutil.which("chromedriver") or "/usr/bin/chromedriver")
    ap.add_argument("--solver", choices=["cpu", "gpu"], help="where the page runs the per-frame LM (default: the page's DEFAULT_LM)")
    ap.add_argument("--timeout", type=float, default=900, help="seconds to wait for the fit")
    ap.add_argument("--skip-no-webgpu", action="store_true", help="skip the check of the page without WebGPU")
    ap.add_argument("--skip-example", action="store_true", help="development: skip the GPU fit of the example (and the main-thread bound)")
    args = ap.parse_args()

    if not (serve.ROOT / "pkg" / "b3d_web_bg.wasm").exists():
        print("FAIL: web/www/pkg/b3d_web_bg.wasm is missing; run web/build.sh", file=sys.stderr)
        return 1
    for path, flag in [(args.native, ""), (args.native_gpu, " --solver gpu")]:
        if not path.exists():
            print(f"FAIL: {path} is missing; run: cargo run --release -- fit data/walk.trc --out {path.parent} --no-plot{flag}", file=sys.stderr)
            return 1
    if not args.native_lab.exists():
        print(f"FAIL: {args.native_lab} is missing; run: cargo run --release -- fit web/test/lab/gait2392_walk.trc --markerset web/test/lab/gait2392_markers.xml --weights web/test/lab/gait2392_tasks.xml --out {args.native_lab.parent} --no-plot", file=sys.stderr)
        return 1
    args.out.mkdir(parents=True, exist_ok=True)
    srv = serve.server(0)
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    url = f"http://127.0.0.1:{srv.server_address[1]}/index.html"
    wd = WebDriver(args.chromedriver, args.out / "chromedriver.log")
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="b3d-e2e-"))
    ok = True
    try:
        b = Browser(wd, args.chromium, WEBGPU_ARGS, tmp / "webgpu")
        try:
            # The GPU LM unless asked otherwise (the adapter's default is the CPU on SwiftShader),
            # so the main thread is measured during a GPU fit.
            if args.skip_example:
                lab_protocol(b, url, args.native_lab, args.out, args.timeout)
                return 0
            solver = args.solver or "gpu"
            b.goto(f"{url}?frame=12&solver={solver}")
            wait_ready(b)
            b.js(MONITOR)
            t0 = time.time()
            b.click("#example")
            try:
                wait_done(b, args.timeout)
            finally:
                b.screenshot(args.out / "page.png")
                (args.out / "console.log").write_text("\n".join(b.console()) + "\n")
            s = b.js("return window.b3dState;")
            r = s["result"]
            mon = b.js("clearInterval(window.b3dMon.timer); return window.b3dMon;")
            longest = max(mon["long"], default=0.0)
            print(f"main thread during the {r['solver']} fit: longest task {longest:.0f} ms (bound {MAIN_THREAD_BOUND_MS:.0f} ms; {len(mon['long'])} over 50 ms), longest 10 ms-timer gap {mon['maxGap']:.0f} ms over {mon['samples']} samples; phases {s['phases']}; in a worker: {r['worker']}")
            if not r["worker"]:
                raise Failure("the fit should run in a Web Worker")
            if mon["samples"] < 10 or longest > MAIN_THREAD_BOUND_MS:
                raise Failure(f"the main thread ran a {longest:.0f} ms task during the fit ({mon['samples']} timer samples; bound {MAIN_THREAD_BOUND_MS} ms)")
            if r["solver"] == "gpu" and [p for p in ("compile", "pose", "fk") if p not in s["phases"]]:
                raise Failure(f"a GPU fit should name the phases compile, pose and fk, got {s['phases']}")
            print(f"adapter: {s['adapter']!r}; fit in {time.time() - t0:.1f} s (page: fit {r['fit_seconds']:.1f} s, GPU FK {r['fk_seconds']:.1f} s), LM on {r['solver']}; {r['summary']}")
            if not s["webgpu"] or not s["adapter"]:
                raise Failure(f"the page found no WebGPU adapter (flags {WEBGPU_ARGS}); console in {args.out / 'console.log'}")
            if args.solver and r["solver"] != args.solver:
                raise Failure(f"asked for the LM on {args.solver}, the page ran it on {r['solver']}")
            # The page checks its GPU FK against the f64 FK with the GPU LM (docs/web.md).
            if r["solver"] == "gpu":
                if r["fk_max_error"] is None or not r["fk_max_error"] <= FK_TOL_M:
                    raise Failure(f"GPU FK of the fitted frames differs from the f64 FK by {r['fk_max_error']} m (tolerance {FK_TOL_M})")
                print(f"GPU FK vs f64 FK: {r['fk_max_error'] * 1e6:.2f} um")
            if r["solver"] == "gpu":
                print("GPU LM vs native GPU LM: " + compare(args.native_gpu, r, GPU_COLUMNS, GPU_ANGLE_TOL_RAD, GPU_TRANSLATION_TOL_M))
            else:
                print("CPU LM vs native CPU LM: " + compare(args.native, r))
            print(batched_fk(b))
            # The % gait cycle axis (heel strikes from the fitted heel speed).
            c = b.js("const c = document.getElementById('cycle'); if (!c.disabled) c.click(); return {disabled: c.disabled, checked: c.checked, r: window.b3dState.result && document.getElementById('summary').textContent};")
            if c["disabled"] or not c["checked"]:
                raise Failure(f"the example's 2 s walk should offer the % gait cycle axis: {c}")
            b.screenshot(args.out / "page-cycle.png")
            b.js("document.getElementById('cycle').click();")
            (args.out / "result.json").write_text(json.dumps({k: s[k] for k in ("adapter", "webgpu")} | {"result": r}))
            lab_protocol(b, url, args.native_lab, args.out, args.timeout)
        finally:
            b.close()
        if not args.skip_no_webgpu:
            b = Browser(wd, args.chromium, NO_WEBGPU_ARGS, tmp / "nowebgpu")
            try:
                b.goto(f"{url}?autorun=example&frame=12")
                for _ in range(120):
                    s = b.js("const s = window.b3dState; return s && {webgpu: s.webgpu, error: s.error, msg: document.getElementById('message').textContent, shown: getComputedStyle(document.getElementById('message')).display};")
                    if s and s["webgpu"] is not None:
                        break
                    time.sleep(0.25)
                if not s or s["webgpu"] is not False or s["shown"] == "none" or "WebGPU is not available" not in s["msg"]:
                    b.screenshot(args.out / "page-no-webgpu.png")
                    raise Failure(f"without WebGPU the page should say so; got {s}")
                print(f"without WebGPU: {s['msg'][:100]}…")
                # It still fits, on the CPU, to the same numbers (body origins from the f64 FK).
                try:
                    wait_done(b, args.timeout)
                finally:
                    b.screenshot(args.out / "page-no-webgpu.png")
                r = b.js("return window.b3dState.result;")
                if r["solver"] != "cpu" or r["fk_max_error"] is not None:
                    raise Failure(f"without WebGPU the fit should run on the CPU with no GPU FK, got solver {r['solver']}, fk error {r['fk_max_error']}")
                print(f"without WebGPU, CPU fit in {r['fit_seconds']:.1f} s: " + compare(args.native, r))
            finally:
                b.close()
    except Failure as e:
        print(f"FAIL: {e}", file=sys.stderr)
        ok = False
    finally:
        wd.close()
        srv.shutdown()
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"screenshots in {args.out}")
    print("PASS" if ok else "FAILED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
