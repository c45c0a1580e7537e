#!/usr/bin/env python3
"""MuJoCo's C FK loop on B3D-99, the peer of benches/fk.rs on the same machine.

Compiles a small C program against the mujoco wheel's own headers and libmujoco (so the
numbers are MuJoCo's C code, not Python call overhead), draws the same kind of random
in-range poses as the Rust bench, and times, single-threaded:
  - mj_kinematics per pose (FK);
  - mj_kinematics + mj_comPos + mj_jacSite for all 102 sites per pose (Jacobians).
Prints µs/pose and poses/s as JSON.

Usage (from the repository root):
    tools/.venv/bin/python tools/bench_mujoco_fk.py [--poses 20000]
"""

import argparse
import json
import pathlib
import subprocess
import tempfile

import mujoco
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
PKG = pathlib.Path(mujoco.__file__).parent

C_SOURCE = r"""
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include <mujoco/mujoco.h>

static double now(void) {
  struct timespec t; clock_gettime(CLOCK_MONOTONIC, &t); return t.tv_sec + 1e-9 * t.tv_nsec;
}

int main(int argc, char** argv) {
  char err[1000];
  mjModel* m = mj_loadXML(argv[1], NULL, err, sizeof err);
  if (!m) { fprintf(stderr, "%s\n", err); return 1; }
  int n = atoi(argv[3]), njac = atoi(argv[4]);
  double* q = malloc(sizeof(double) * n * m->nq);
  FILE* f = fopen(argv[2], "rb");
  if (fread(q, sizeof(double), (size_t)n * m->nq, f) != (size_t)n * m->nq) return 2;
  fclose(f);
  mjData* d = mj_makeData(m);
  double sink = 0, t0 = now();
  for (int i = 0; i < n; i++) {
    mju_copy(d->qpos, q + (size_t)i * m->nq, m->nq);
    mj_kinematics(m, d);
    sink += d->site_xpos[0];
  }
  double fk = (now() - t0) / n;
  double* jacp = malloc(sizeof(double) * 3 * m->nv);
  t0 = now();
  for (int i = 0; i < njac; i++) {
    mju_copy(d->qpos, q + (size_t)i * m->nq, m->nq);
    mj_kinematics(m, d);
    mj_comPos(m, d);
    for (int s = 0; s < m->nsite; s++) { mj_jacSite(m, d, jacp, NULL, s); sink += jacp[0]; }
  }
  double jac = (now() - t0) / njac;
  printf("{\"fk_us\": %.4f, \"jac_us\": %.4f, \"sink\": %g}\n", 1e6 * fk, 1e6 * jac, sink);
  return 0;
}
"""


def poses(m, n, rng):
    q = np.zeros((n, m.nq))
    for i in range(n):
        q[i] = m.qpos0
        for j in range(m.njnt):
            a, t = m.jnt_qposadr[j], m.jnt_type[j]
            if t in (mujoco.mjtJoint.mjJNT_FREE, mujoco.mjtJoint.mjJNT_BALL):
                off = 3 if t == mujoco.mjtJoint.mjJNT_FREE else 0
                if off:
                    q[i, a:a + 3] = [rng.uniform(-.5, .5), rng.uniform(-.5, .5), rng.uniform(.8, 1.2)]
                ax = rng.normal(size=3)
                ax /= np.linalg.norm(ax)
                h = 0.5 * rng.uniform(0, 3.14 if off else 1.05)
                q[i, a + off:a + off + 4] = [np.cos(h), *(np.sin(h) * ax)]
            else:
                lo, hi = m.jnt_range[j]
                q[i, a] = rng.uniform(lo, hi) if m.jnt_limited[j] else rng.uniform(-3.14, 3.14)
    return q


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--poses", type=int, default=20000)
    ap.add_argument("--jac-poses", type=int, default=2000)
    args = ap.parse_args()
    model = ROOT / "ik" / "data" / "b3d99.xml"
    m = mujoco.MjModel.from_xml_path(str(model))
    q = poses(m, args.poses, np.random.default_rng(3))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = pathlib.Path(tmp)
        (tmp / "fk.c").write_text(C_SOURCE)
        lib = next(PKG.glob("libmujoco.so*"))
        subprocess.run(["gcc", "-O2", str(tmp / "fk.c"), "-I", str(PKG / "include"), str(lib),
                        f"-Wl,-rpath,{PKG}", "-o", str(tmp / "fk")], check=True)
        q.astype(np.float64).tofile(tmp / "q.bin")
        out = subprocess.run([str(tmp / "fk"), str(model), str(tmp / "q.bin"), str(args.poses), str(args.jac_poses)],
                             check=True, capture_output=True, text=True).stdout
    r = json.loads(out)
    r.update({"mujoco": mujoco.__version__, "fk_poses_per_s": 1e6 / r["fk_us"], "jac_poses_per_s": 1e6 / r["jac_us"]})
    del r["sink"]
    print(json.dumps(r, indent=1))


if __name__ == "__main__":
    main()
