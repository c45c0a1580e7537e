"""Convert the official MHR assets into our rig layout ("b3d-mhr" v1, safetensors).

The layout is documented in model/src/mhr/layout.rs (and README.md, "MHR rig"); the Rust loader
`MhrRig::load` reads it, as it reads the Comfy-Org `mhr.*` layout.

Inputs, as facebookresearch/MHR distributes them in its release `assets.zip`:
  * `lod{L}.fbx`                       skeleton, mesh, skin clusters, 117 blend shapes
  * `compact_v6_1.model`               parameter transform (204 model parameters), same for all LODs
  * `corrective_blendshapes_lod{L}.npz` key `corrective_blendshapes`, [3000, V, 3]
  * `corrective_activation.npz`        keys `0.sparse_indices` [2, K], `0.sparse_weight` [K]
  * optionally the SAM-3D-Body keypoint regressor `head_pose.keypoint_mapping` [308, V + J]
    (a buffer of its checkpoint, not an MHR asset) as .npy, or as a tensor of a safetensors file.

    tools/.venv/bin/python tools/convert_mhr.py --assets DIR --lod 1 --out mhr_lod1.safetensors \
        [--keypoints ckpt.safetensors:head_pose.keypoint_mapping] [--check]

Reading the FBX and `.model` needs pymomentum (`pip install pymomentum-cpu`; wheels exist for
CPython >= 3.12 only, so this cannot run in the project's 3.11 venv; use a 3.12 venv with numpy).
Its `Character.load_fbx(fbx, model, load_blendshapes=True)` is what `MHR.from_files` uses, so the
skeleton, parameter transform, skin weights and blend shapes come out exactly as upstream sees
them. `--check` also runs Meta's `mhr.MHR` (if importable) on random inputs and compares its
vertices with this file's float64 forward (`forward_f64` below, the same math as the Rust CPU
reference).

Conventions kept from upstream:
  * the parameter transform is the torch path's plain matrix (C++ offsets are not applied; a
    non-zero offset is reported);
  * skin weights <= 1e-5 are dropped, as pymomentum's flattening does;
  * the inverse bind poses are momentum's 4x4 matrices turned into [t, q xyzw, s] (uniform
    scale from the determinant, rotation by SVD projection, as `skel_state.from_matrix` does);
  * identity shapes are blend shapes 0..44, expressions 45..116.
"""

import argparse
import json
import os
import struct
import sys

import numpy as np

LN2_F32 = 0.6931471824645996
SKIPPED_JOINTS = 2
N_IDENTITY = 45
N_EXPRESSION = 72


# ---- safetensors writing (no dependency beyond numpy) --------------------------------------

_DTYPES = {np.dtype("float32"): "F32", np.dtype("float64"): "F64", np.dtype("int32"): "I32", np.dtype("int64"): "I64"}


def write_safetensors(path, tensors, metadata=None):
    """Writes {name: ndarray} (F32/F64/I32/I64, little endian, C order) to `path`, sorted by name."""
    header = {}
    blobs = []
    offset = 0
    for name in sorted(tensors):
        a = np.ascontiguousarray(tensors[name])
        if a.dtype not in _DTYPES:
            raise ValueError(f"{name}: unsupported dtype {a.dtype}")
        b = a.astype(a.dtype.newbyteorder("<"), copy=False).tobytes()
        header[name] = {"dtype": _DTYPES[a.dtype], "shape": list(a.shape), "data_offsets": [offset, offset + len(b)]}
        blobs.append(b)
        offset += len(b)
    if metadata:
        header["__metadata__"] = {k: str(v) for k, v in metadata.items()}
    text = json.dumps(header, separators=(",", ":")).encode()
    text += b" " * ((8 - len(text) % 8) % 8)
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(text)))
        f.write(text)
        for b in blobs:
            f.write(b)


def read_safetensors(path):
    """Reads a safetensors file into {name: ndarray} plus its metadata dict."""
    with open(path, "rb") as f:
        n = struct.unpack("<Q", f.read(8))[0]
        header = json.loads(f.read(n))
        data = f.read()
    names = {"F32": "<f4", "F64": "<f8", "I32": "<i4", "I64": "<i8", "F16": "<f2", "U8": "u1"}
    out = {}
    for name, info in header.items():
        if name == "__metadata__":
            continue
        a, b = info["data_offsets"]
        if info["dtype"] == "BF16":
            raw = np.frombuffer(data[a:b], "<u2").astype(np.uint32) << 16
            arr = raw.view(np.float32)
        else:
            arr = np.frombuffer(data[a:b], names[info["dtype"]])
        out[name] = arr.reshape(info["shape"])
    return out, header.get("__metadata__", {})


# ---- the rig in our layout and its float64 forward ------------------------------------------


def quat_mul(a, b):
    x1, y1, z1, w1 = np.moveaxis(a, -1, 0)
    x2, y2, z2, w2 = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        ],
        -1,
    )


def quat_normalize(q):
    return q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), 1e-12)


def quat_rotate(q, v):
    a = q[..., :3]
    av = np.cross(a, v)
    return v + 2.0 * (av * q[..., 3:4] + np.cross(a, av))


def euler_xyz_quat(r):
    """Quaternion (xyzw) of Rz(rz)·Ry(ry)·Rx(rx)."""
    sr, cr = np.sin(r[..., 0] / 2), np.cos(r[..., 0] / 2)
    sp, cp = np.sin(r[..., 1] / 2), np.cos(r[..., 1] / 2)
    sy, cy = np.sin(r[..., 2] / 2), np.cos(r[..., 2] / 2)
    return np.stack(
        [sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy], -1
    )


def compose(a, b):
    """Similarity a ∘ b on packed [t, q, s] rows, both quaternions renormalised first."""
    qa, qb = quat_normalize(a[..., 3:7]), quat_normalize(b[..., 3:7])
    t = a[..., :3] + a[..., 7:8] * quat_rotate(qa, b[..., :3])
    return np.concatenate([t, quat_mul(qa, qb), a[..., 7:8] * b[..., 7:8]], -1)


def inverse_state(s):
    q = quat_normalize(s[..., 3:7])
    qi = q * np.array([-1.0, -1.0, -1.0, 1.0])
    inv_s = 1.0 / s[..., 7:8]
    t = -inv_s * quat_rotate(qi, s[..., :3])
    return np.concatenate([t, qi, inv_s], -1)


def corrective_features(jp):
    """6D features [R00, R10, R20, R01, R11, R21] of Rz·Ry·Rx minus the identity, joints 2..."""
    r = jp.reshape(jp.shape[0], -1, 7)[:, SKIPPED_JOINTS:, 3:6]
    sx, cx = np.sin(r[..., 0]), np.cos(r[..., 0])
    sy, cy = np.sin(r[..., 1]), np.cos(r[..., 1])
    sz, cz = np.sin(r[..., 2]), np.cos(r[..., 2])
    f = np.stack([cy * cz - 1.0, cy * sz, -sy, -cx * sz + sx * sy * cz, cx * cz + sx * sy * sz - 1.0, sx * cy], -1)
    return f.reshape(jp.shape[0], -1)


def forward_f64(rig, identity, model_params, expr, correctives=True):
    """Every stage of the MHR forward in float64, for rig tensors in our layout (a dict)."""
    g = {k: np.asarray(v, np.float64) for k, v in rig.items()}
    parents = np.asarray(rig["skeleton.parents"]).astype(int)
    J = len(parents)
    B = model_params.shape[0]
    identity = np.broadcast_to(identity, (B, identity.shape[1]))
    out = {}
    out["rest_identity"] = g["blendshapes.base"][None] + np.einsum("bi,ivd->bvd", identity, g["blendshapes.identity"])
    out["rest_blendshaped"] = out["rest_identity"] + np.einsum("be,evd->bvd", expr, g["blendshapes.expression"])
    jp = model_params @ g["parameter_transform"].T
    out["joint_params"] = jp
    p = jp.reshape(B, J, 7)
    t = g["skeleton.offsets"][None] + p[..., :3]
    q = quat_mul(np.broadcast_to(g["skeleton.prerotations"], (B, J, 4)), euler_xyz_quat(p[..., 3:6]))
    s = np.exp(LN2_F32 * p[..., 6:7])
    local = np.concatenate([t, q, s], -1)
    out["local_skel_state"] = local
    glob = np.zeros_like(local)
    for j in range(J):
        if parents[j] < 0:
            glob[:, j] = np.concatenate([local[:, j, :3], quat_normalize(local[:, j, 3:7]), local[:, j, 7:]], -1)
        else:
            glob[:, j] = compose(glob[:, parents[j]], local[:, j])
    out["skel_state"] = glob
    feats = corrective_features(jp)
    idx = np.asarray(rig["correctives.sparse_indices"]).astype(int)
    hidden = np.zeros((B, g["correctives.dense"].shape[1]))
    np.add.at(hidden.T, idx[0], (g["correctives.sparse_weights"][:, None] * feats[:, idx[1]].T))
    hidden = np.maximum(hidden, 0.0)
    offsets = (hidden @ g["correctives.dense"].T).reshape(B, -1, 3)
    out["pose_corr_features"], out["pose_corr_hidden"], out["pose_corr_offsets"] = feats, hidden, offsets
    if not correctives:
        offsets = np.zeros_like(offsets)
    rest = out["rest_blendshaped"] + offsets
    out["rest_corrected"] = rest
    m = compose(glob, np.broadcast_to(g["skeleton.inverse_bind_pose"], glob.shape))
    m = np.concatenate([m[..., :3], quat_normalize(m[..., 3:7]), m[..., 7:]], -1)
    out["skin_joint_transforms"] = m
    vi = np.asarray(rig["skin.vertices"]).astype(int)
    ji = np.asarray(rig["skin.joints"]).astype(int)
    w = g["skin.weights"]
    mj = m[:, ji]
    posed = mj[..., :3] + quat_rotate(mj[..., 3:7], mj[..., 7:8] * rest[:, vi])
    verts = np.zeros_like(rest)
    np.add.at(verts.transpose(1, 0, 2), vi, (w[None, :, None] * posed).transpose(1, 0, 2))
    out["vertices"] = verts
    if "keypoints.regressor" in g:
        cols = np.concatenate([verts, glob[..., :3]], 1)
        out["keypoints"] = np.einsum("rc,bcd->brd", g["keypoints.regressor"], cols)
    return out


# ---- conversion from the official assets ------------------------------------------------------


def _np(x):
    """torch tensors, Eigen arrays and lists alike as float64/int numpy arrays."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x)


def matrix_to_state(m):
    """4x4 similarity → [t, q xyzw, s]: s from det, R by SVD projection, q from R."""
    m = np.asarray(m, np.float64)
    a = m[:3, :3]
    s = np.cbrt(np.linalg.det(a))
    u, _, vt = np.linalg.svd(a / s)
    r = u @ vt
    w = np.sqrt(max(0.0, 1.0 + r[0, 0] + r[1, 1] + r[2, 2])) / 2
    if w > 1e-3:
        q = np.array([(r[2, 1] - r[1, 2]) / (4 * w), (r[0, 2] - r[2, 0]) / (4 * w), (r[1, 0] - r[0, 1]) / (4 * w), w])
    else:
        # Near 180°: take the largest diagonal axis for a stable square root.
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        x = np.sqrt(max(0.0, 1.0 + r[i, i] - r[j, j] - r[k, k])) / 2
        q = np.zeros(4)
        q[i] = x
        q[j] = (r[j, i] + r[i, j]) / (4 * x)
        q[k] = (r[k, i] + r[i, k]) / (4 * x)
        q[3] = (r[k, j] - r[j, k]) / (4 * x)
    return np.concatenate([m[:3, 3], q / np.linalg.norm(q), [s]])


def load_keypoints(spec, v, j):
    path, _, tensor = spec.partition(":")
    if path.endswith(".npy"):
        reg = np.load(path)
    else:
        tensors, _ = read_safetensors(path)
        reg = tensors[tensor or "head_pose.keypoint_mapping"]
    reg = np.asarray(reg, np.float32)
    if reg.ndim != 2 or reg.shape[1] != v + j:
        sys.exit(f"{spec}: keypoint regressor has shape {reg.shape}, expected [R, V + J = {v + j}]")
    return reg


def convert(args):
    try:
        import pymomentum.geometry as pym_geometry
    except ImportError:
        sys.exit("reading the FBX and .model needs pymomentum (pip install pymomentum-cpu, CPython >= 3.12)")
    folder = args.assets
    fbx = os.path.join(folder, f"lod{args.lod}.fbx")
    model = os.path.join(folder, "compact_v6_1.model")
    corr_path = os.path.join(folder, f"corrective_blendshapes_lod{args.lod}.npz")
    act_path = os.path.join(folder, "corrective_activation.npz")
    for p in (fbx, model, corr_path, act_path):
        if not os.path.exists(p):
            sys.exit(f"missing asset {p}")
    ch = pym_geometry.Character.load_fbx(fbx, model, load_blendshapes=True)
    sk = ch.skeleton
    parents = np.array([-1 if p is None or p < 0 or p >= len(sk.joint_parents) else p for p in sk.joint_parents], np.int32)
    J = len(parents)
    offsets = _np(sk.offsets).astype(np.float32).reshape(J, 3)
    prerot = _np(sk.pre_rotations).astype(np.float32).reshape(J, 4)
    pt = _np(ch.parameter_transform.transform).astype(np.float32)
    if pt.shape[0] != 7 * J:
        sys.exit(f"parameter transform has {pt.shape[0]} rows, expected 7·J = {7 * J}")
    pt_offsets = getattr(ch.parameter_transform, "offsets", None)
    if pt_offsets is not None and np.any(_np(pt_offsets) != 0):
        print("warning: the parameter transform has non-zero offsets; MHR's torch path ignores them, and so does this file")
    names = list(getattr(ch.parameter_transform, "names", []))
    bs = ch.blend_shape
    base = _np(bs.base_shape).astype(np.float32).reshape(-1, 3)
    V = base.shape[0]
    shapes = _np(bs.shape_vectors).astype(np.float32).reshape(-1, V, 3)
    if shapes.shape[0] != N_IDENTITY + N_EXPRESSION:
        sys.exit(f"{shapes.shape[0]} blend shapes, expected {N_IDENTITY} identity + {N_EXPRESSION} expression")
    # `load_fbx` gives the .model's parameters only (204); should the blend-shape parameters have
    # been appended already (`with_blend_shape`), their all-zero columns are dropped here.
    n_shapes = N_IDENTITY + N_EXPRESSION
    if pt.shape[1] > n_shapes and not np.any(pt[:, -n_shapes:]):
        pt = pt[:, :-n_shapes]
    index = _np(ch.skin_weights.index).astype(np.int64)
    weight = _np(ch.skin_weights.weight).astype(np.float32)
    sv, sj, sw = [], [], []
    for v in range(V):
        for k in range(index.shape[1]):
            if weight[v, k] > 1e-5:
                sv.append(v)
                sj.append(index[v, k])
                sw.append(weight[v, k])
    ibp = np.stack([matrix_to_state(m) for m in _np(ch.inverse_bind_pose).reshape(J, 4, 4)]).astype(np.float32)
    corr = np.load(corr_path)["corrective_blendshapes"].astype(np.float32)
    if corr.shape[1] != V:
        sys.exit(f"corrective_blendshapes has {corr.shape[1]} vertices, the FBX {V}")
    act = np.load(act_path)
    tensors = {
        "skeleton.parents": parents,
        "skeleton.offsets": offsets,
        "skeleton.prerotations": prerot,
        "skeleton.inverse_bind_pose": ibp,
        "parameter_transform": pt,
        "blendshapes.base": base,
        "blendshapes.identity": shapes[:N_IDENTITY],
        "blendshapes.expression": shapes[N_IDENTITY:],
        "skin.vertices": np.array(sv, np.int32),
        "skin.joints": np.array(sj, np.int32),
        "skin.weights": np.array(sw, np.float32),
        "correctives.sparse_indices": np.asarray(act["0.sparse_indices"]).astype(np.int64),
        "correctives.sparse_weights": np.asarray(act["0.sparse_weight"]).astype(np.float32),
        # [3000, V, 3] → the dense layer's weight [3·V, 3000], row = vertex·3 + coordinate.
        "correctives.dense": np.ascontiguousarray(corr.reshape(corr.shape[0], -1).T),
    }
    if args.keypoints:
        tensors["keypoints.regressor"] = load_keypoints(args.keypoints, V, J)
    meta = {"format": "b3d-mhr", "version": "1", "source": f"MHR assets lod{args.lod}", "joint_names": "\n".join(sk.joint_names)}
    if names:
        meta["model_parameter_names"] = "\n".join(names[: pt.shape[1]])
    write_safetensors(args.out, tensors, meta)
    print(f"wrote {args.out}: {J} joints, {V} vertices, {pt.shape[1]} model parameters, {len(sv)} skin triplets, "
          f"{tensors['correctives.sparse_weights'].shape[0]} sparse corrective entries")
    if args.check:
        check(args, tensors)


def check(args, tensors):
    """Compares this file's float64 forward with Meta's MHR.forward on random inputs."""
    try:
        import torch
        from mhr.mhr import MHR
    except ImportError:
        print("--check: the `mhr` package (and torch) are not importable; skipped")
        return
    rng = np.random.default_rng(0)
    n = tensors["parameter_transform"].shape[1]
    mp = rng.uniform(-0.3, 0.3, (2, n))
    mp[:, :3] = 0.0
    ident = rng.uniform(-1, 1, (2, N_IDENTITY))
    expr = rng.uniform(0, 0.5, (2, N_EXPRESSION))
    model = MHR.from_files(args.assets, device=torch.device("cpu"), lod=args.lod)
    with torch.no_grad():
        verts, _ = model(torch.tensor(ident, dtype=torch.float32), torch.tensor(mp, dtype=torch.float32), torch.tensor(expr, dtype=torch.float32))
    ours = forward_f64(tensors, ident, mp, expr)["vertices"]
    dev = np.abs(verts.numpy().astype(np.float64) - ours).max()
    print(f"--check: max |MHR.forward − ours| = {dev:.3e} cm over {verts.shape[1]} vertices")
    if dev > 1e-2:
        sys.exit("--check failed: the converted rig does not reproduce MHR.forward")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--assets", required=True, help="folder with lod*.fbx, compact_v6_1.model and the corrective npz files")
    ap.add_argument("--lod", type=int, default=1)
    ap.add_argument("--out", required=True)
    ap.add_argument("--keypoints", help="keypoint regressor: FILE.npy or FILE.safetensors[:TENSOR] ([R, V + J])")
    ap.add_argument("--check", action="store_true", help="compare with Meta's MHR.forward when the mhr package is importable")
    convert(ap.parse_args())


if __name__ == "__main__":
    main()
