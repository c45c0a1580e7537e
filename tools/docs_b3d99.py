#!/usr/bin/env python3
"""Regenerates docs/b3d99.md, the B3D-99 model card, from the model's own sources.

The numbers come from ik/data/b3d99.xml (the generated MJCF that b3d-ik embeds: bodies, joints,
ranges, sites, the knee locks) and ik/src/b3d99/table.rs (marker order, scale groups, the sign
comments of the hinges, the geometry constants); the script checks the two agree before it
writes anything. Python standard library only.

    python3 tools/docs_b3d99.py           # rewrite docs/b3d99.md
    python3 tools/docs_b3d99.py --check   # exit 1 if docs/b3d99.md is not what the sources give
"""

import argparse
import math
import re
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
XML = ROOT / "ik" / "data" / "b3d99.xml"
TABLE = ROOT / "ik" / "src" / "b3d99" / "table.rs"
OUT = ROOT / "docs" / "b3d99.md"


class Body:
    def __init__(self, name, parent, pos, mass):
        self.name, self.parent, self.pos, self.mass = name, parent, pos, mass
        self.joints = []  # (name, type, axis or None, range or None)
        self.sites = {}  # name -> pos


def floats(s):
    return [float(v) for v in s.split()]


def read_xml():
    root = ET.parse(XML).getroot()
    bodies = []

    def walk(el, parent):
        for b in el.findall("body"):
            inertial = b.find("inertial")
            mass = float(inertial.get("mass")) if inertial is not None else 0.0
            body = Body(b.get("name"), parent, floats(b.get("pos", "0 0 0")), mass)
            for j in b:
                if j.tag == "freejoint":
                    body.joints.append((j.get("name"), "free", None, None))
                elif j.tag == "joint":
                    kind = j.get("type", "hinge")
                    axis = floats(j.get("axis")) if j.get("axis") else None
                    rng = floats(j.get("range")) if j.get("range") else None
                    body.joints.append((j.get("name"), kind, axis, rng))
                elif j.tag == "site":
                    body.sites[j.get("name")] = floats(j.get("pos", "0 0 0"))
            bodies.append(body)
            walk(b, body.name)

    walk(root.find("worldbody"), "world")
    locked = [e.get("joint1") for e in root.iter("joint") if e.get("joint1")]
    return bodies, locked


def strip_side(name):
    for sfx in ("_r", "_l"):
        if name.endswith(sfx):
            return name[: -len(sfx)], sfx[1]
    return name, None


def snake(camel):
    return re.sub(r"(?<!^)([A-Z])", r"_\1", camel).lower()


def read_table():
    text = TABLE.read_text()
    groups = re.findall(r'"(\w+)"', re.search(r"pub const GROUPS: \[&str; 14\] = \[(.*?)\];", text, re.S).group(1))
    # Segment name -> group family, from the LEG and ARM rows.
    families = {
        name: snake(g) for name, g in re.findall(r'\("(\w+)",\s*"\w+",\s*\[[^\]]*\],\s*Group::(\w+)', text)
    }
    # The "+ means" comment of each hinge, keyed by its name literal or concat! suffix.
    signs, last = {}, None
    for line in text.splitlines():
        s = line.strip()
        if s.startswith("//") and not s.startswith("///") and "+ " in s:
            last = s
            continue
        m = re.search(r'\b(?:h|locked)\((?:concat!\(\$f, )?"(\w+)"', s)
        if m and last is not None:
            plus = re.search(r"\+ (.+?), [−±\-0-9]", last[last.index("+ ") :])
            signs[m.group(1)] = plus.group(1) if plus else last
            last = None
    markers = {}
    for block in ("MIDLINE_MARKERS", "LEFT_MARKERS", "VIRTUAL_MIDLINE", "LEFT_VIRTUAL", "FACE"):
        body = re.search(rf"pub const {block}: \[MarkerSpec; \d+\] = \[(.*?)\n\];", text, re.S).group(1)
        rows = []
        for line in body.splitlines():
            m = re.search(r'm\("(\w+)", "(\w+)", ([-\d.]+), ([-\d.]+), ([-\d.]+)\),?\s*(?://\s*(.*))?', line)
            if m:
                rows.append((m.group(1), m.group(2), [float(m.group(k)) for k in (3, 4, 5)], m.group(6) or ""))
        markers[block] = rows
    consts = {}
    for name in ("PELVIS_HEIGHT", "HAND_LENGTH", "CARPUS"):
        consts[name] = float(re.search(rf"pub const {name}: f64 = ([-\d.]+);", text).group(1))
    for name in ("LUMBAR_HEIGHT", "LUMBAR_X"):
        consts[name] = [float(v) for v in re.findall(r"[-\d.]+", re.search(rf"pub const {name}: \[f64; 5\] = \[(.*?)\];", text).group(1))]
    rows = re.search(r"pub const BUCHHOLZ: \[\[f64; 4\]; 5\] = \[(.*?)\n\];", text, re.S).group(1)
    consts["BUCHHOLZ"] = [[float(v) for v in r.split(",")] for r in re.findall(r"\[([^\]]*)\]", rows)]
    fingers = re.findall(r'"(\w+)"', re.search(r"pub const FINGERS: \[&str; 5\] = \[(.*?)\];", text).group(1))
    consts["FINGERS"] = fingers
    return groups, families, signs, markers, consts


def right_name(left):
    if left[:1] == "l":
        return "r" + left[1:]
    if left[:1] == "L":
        return "R" + left[1:]
    return left


def right_body(left):
    return left[:-2] + "_r" if left.endswith("_l") else left


def marker_order(markers):
    """The 102 markers as ik/src/b3d99/build.rs `markers()` orders them: (name, body, pos, note)."""
    out = list(markers["MIDLINE_MARKERS"]) + list(markers["LEFT_MARKERS"])
    out += [(right_name(n), right_body(b), [p[0], p[1], -p[2]], c) for n, b, p, c in markers["LEFT_MARKERS"]]
    out += list(markers["VIRTUAL_MIDLINE"]) + list(markers["LEFT_VIRTUAL"])
    out += [(right_name(n), right_body(b), [p[0], p[1], -p[2]], c) for n, b, p, c in markers["LEFT_VIRTUAL"]]
    tips = [(f"{s}_tip{k}", None, None, "") for s in "rl" for k in range(1, 6)]
    return out + tips + list(markers["FACE"])


def fail(msg):
    sys.exit(f"docs_b3d99.py: {msg}")


def num(v, digits=6):
    s = f"{v:.{digits}f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def deg(rad):
    d = math.degrees(rad)
    return num(round(d, 1), 1)


def vec(p):
    return "(" + ", ".join(num(v) for v in p) + ")"


def build():
    bodies, locked = read_xml()
    groups, families, signs, markers, consts = read_table()
    by_name = {b.name: b for b in bodies}
    if len(groups) != 14:
        fail(f"table.rs lists {len(groups)} scale groups, expected 14")

    # Scale group of every body: its segment's family, else its parent's, else trunk.
    group_of = {}
    for b in bodies:
        stem, side = strip_side(b.name)
        if stem in families and families[stem] != "trunk":
            group_of[b.name] = f"{families[stem]}_{side}"
        elif b.parent in group_of:
            group_of[b.name] = group_of[b.parent]
        else:
            group_of[b.name] = "trunk"
        if group_of[b.name] not in groups:
            fail(f"body {b.name}: group {group_of[b.name]} is not in table.rs GROUPS")

    # qpos / dof addresses in MuJoCo order (depth-first, joints in declaration order).
    joints = []
    qadr = dadr = 0
    width = {"free": (7, 6), "ball": (4, 3), "hinge": (1, 1), "slide": (1, 1)}
    for b in bodies:
        for name, kind, axis, rng in b.joints:
            nq, nv = width[kind]
            joints.append((qadr, nq, dadr, nv, name, b.name, kind, axis, rng))
            qadr += nq
            dadr += nv
    if (qadr, dadr) != (99, 94):
        fail(f"the MJCF compiles to nq {qadr}, nv {dadr}; the card expects 99 / 94")
    for j in locked:
        if not any(x[4] == j for x in joints):
            fail(f"equality lock on unknown joint {j}")

    order = marker_order(markers)
    if len(order) != 102:
        fail(f"{len(order)} markers, expected 102")
    site_body = {s: b.name for b in bodies for s in b.sites}
    resolved = []
    for name, body, pos, note in order:
        if name not in site_body:
            fail(f"marker {name} is not a site of the MJCF")
        xb = site_body[name]
        xp = by_name[xb].sites[name]
        if body is not None and (xb != body or any(abs(a - b) > 1e-9 for a, b in zip(xp, pos))):
            fail(f"marker {name}: table.rs says {body} {pos}, the MJCF {xb} {xp}")
        resolved.append((name, xb, xp, note))

    def sign(name):
        # Exact stems first (`knee_rotation`), then the finger macro's suffixes (`_pip_flex`),
        # then the lumbar level stems (`l5s1_` + `rotation`).
        stem, _ = strip_side(name)
        if stem in signs:
            return signs[stem]
        for key, text in signs.items():
            if key.startswith("_") and stem.endswith(key):
                return text
        for key, text in signs.items():
            if stem.endswith("_" + key):
                return text
        return ""

    o = []
    w = o.append
    w("# B3D-99 model card")
    w("")
    w("<!-- Generated by tools/docs_b3d99.py from ik/data/b3d99.xml and ik/src/b3d99/table.rs;")
    w("     edit those (or the script's prose) and rerun the script, not this file. -->")
    w("")
    w("B3D-99 is the project's full-body biomechanical model, built to the description in the B3D")
    w("paper (Methods, \"Biomechanical model\"): a free pelvis, a five-level lumbar spine, neck, ball")
    w("hips and shoulders, knees with locked rotation and varus/valgus, ankle and subtalar joints,")
    w("elbow, pro/supination, a two-axis wrist and 20 hinges per hand, with 102 marker sites and 14")
    w("scale groups. The paper's own model is not public; this one is the project's, and stock MuJoCo")
    w("loads it unchanged, which is how the FK and Jacobians are checked against MuJoCo.")
    w("")
    w("| what | where |")
    w("|---|---|")
    w("| the table the model is generated from (one edit per segment, joint or marker) | `ik/src/b3d99/table.rs` |")
    w("| the generator (table → body rows → MJCF text) | `ik/src/b3d99/build.rs`, `ik/src/b3d99/writer.rs` |")
    w("| the generated MJCF, committed and embedded in the binary | `ik/data/b3d99.xml` |")
    w("| the loaded model with marker order, scale matrix and locks | `b3d_ik::b3d99::B3d99::get()` (`ik/src/b3d99/mod.rs`) |")
    w("| rewrite the MJCF after a table edit | `B3D_BLESS=1 cargo test -p b3d-ik --test b3d99` |")
    w("| rewrite this card | `python3 tools/docs_b3d99.py` (`--check` compares only) |")
    w("")
    nbody = len(bodies)
    nh = sum(1 for j in joints if j[6] == "hinge")
    nb = sum(1 for j in joints if j[6] == "ball")
    w(f"**Sizes:** nq = {qadr}, nv = {dadr}; {nbody} bodies (plus MuJoCo's world body 0); {len(joints)} joints")
    w(f"({nh} hinges, {nb} balls, one free); {len(order)} marker sites; {len(groups)} scale groups; {len(locked)} locked DOFs.")
    w("")
    w("nv is 94, not 98: the free joint and each ball have one velocity fewer than qpos numbers (a")
    w("unit quaternion of 4 numbers against an angular velocity of 3), so 99 − 1 − 4 = 94, which is")
    w("what MuJoCo compiles. The network-side representation in the paper (6D rotations for the root")
    w("and the four balls, 99 + 5 × 2 = 109 numbers) belongs to the biomechanical head; its layout is")
    w("derived from this qpos table ([head.md](head.md)).")
    w("")
    w("## Frames")
    w("")
    w("Every body frame follows OpenSim: +X anterior, +Y up along the segment, +Z to the subject's")
    w("right. The pelvis is turned +90° about world X (`quat=\"0.707107 0.707107 0 0\"`), so world Z is")
    w(f"up and the subject faces world +X, with the pelvis origin {num(consts['PELVIS_HEIGHT'])} m above the floor at the")
    w("neutral pose. All other body quaternions are the identity: at the neutral pose (hinges 0,")
    w("balls identity) every body frame is parallel to the pelvis's and the subject stands in the")
    w("anatomical position (palms forward). Left-side entries are the mirror images of the right-side")
    w("ones through the sagittal plane: positions (x, y, z) → (x, y, −z), joint axes (x, y, z) →")
    w("(−x, −y, z), so a positive angle is the same clinical motion on both sides. Units, quaternion")
    w("order and the clinical angle definitions: [conventions.md](conventions.md).")
    w("")
    w("## Generalized coordinates")
    w("")
    w("MuJoCo order (bodies depth-first, joints in declaration order). Axes are in the child body's")
    w("frame; ranges are MuJoCo's joint ranges (radians in the MJCF, degrees here); a ball's range is")
    w("its cone, the largest rotation angle. \"+ means\" is the table's sign comment; ball joints are")
    w("read through the decompositions in [conventions.md](conventions.md#clinical-angles).")
    w("")
    w("| qpos | dof | joint | body | type | axis | range (°) | + means |")
    w("|---|---|---|---|---|---|---|---|")
    for q, nq, d, nv, name, body, kind, axis, rng in joints:
        qs = f"{q}" if nq == 1 else f"{q}–{q + nq - 1}"
        ds = f"{d}" if nv == 1 else f"{d}–{d + nv - 1}"
        if kind == "free":
            typ, ax, rg, plus = "free", "—", "unlimited", "position (m, world) then quaternion (w, x, y, z)"
        elif kind == "ball":
            typ, ax, rg = "ball", "—", f"cone ≤ {deg(rng[1])}"
            stem, _ = strip_side(name)
            plus = {
                "hip": "quaternion (w, x, y, z) of the femur in the pelvis; hip flexion, adduction, internal rotation",
                "shoulder": "quaternion (w, x, y, z) of the humerus in the thorax; plane of elevation, elevation, internal rotation",
            }.get(stem, "quaternion (w, x, y, z)")
        else:
            typ, ax = kind, vec(axis)
            rg = f"{deg(rng[0])} … {deg(rng[1])}" if rng else "unlimited"
            plus = sign(name)
        if name in locked:
            plus = (plus + "; " if plus else "") + "**locked at 0**"
        w(f"| {qs} | {ds} | `{name}` | `{body}` | {typ} | {ax} | {rg} | {plus} |")
    w("")
    w("## Locked DOFs")
    w("")
    w("| joint | qpos | dof |")
    w("|---|---|---|")
    for j in locked:
        x = next(x for x in joints if x[4] == j)
        w(f"| `{j}` | {x[0]} | {x[2]} |")
    w("")
    w("The paper disables knee internal/external rotation and varus/valgus (and MTP flexion: B3D-99")
    w("has no MTP coordinate, the toes are rigid on the calcaneus). The knee hinges are present in")
    w("the model with their ranges, so a caller can free them, and held at 0 twice: the MJCF carries")
    w("a joint equality constraint per locked hinge (`<equality><joint joint1=… polycoef=\"0 0 0 0 0\"/>`)")
    w("so MuJoCo's solver holds them, and the IK (`ik/src/lm`) keeps them at their start value")
    w("(`B3d99::locked_dofs`, `B3d99::locked_qpos`). FK ignores locks, as MuJoCo's does.")
    w("")
    w("## Bodies")
    w("")
    w("Origins are in the parent's frame at unit scale (metres). Masses exist only so that MuJoCo's")
    w("compiler accepts the moving bodies; nothing in the project uses them.")
    w("")
    w("| # | body | parent | origin in parent (m) | scale group | mass (kg) |")
    w("|---|---|---|---|---|---|")
    for i, b in enumerate(bodies, start=1):
        w(f"| {i} | `{b.name}` | `{b.parent}` | {vec(b.pos)} | `{group_of[b.name]}` | {num(b.mass)} |")
    w("")
    w("## Scale groups")
    w("")
    w("Fourteen zero-centred group values δ set the per-body isotropic scales")
    w("`s_b = clip(1 + Σ_g M[b, g] · δ_g, 0.05, 5)` through a 0/1 matrix M (`ik/src/scale.rs`,")
    w("`B3d99::scale`): every body is in its own group and in `overall`, so a shank body gets")
    w("`1 + δ_shank + δ_overall`. The gradient is zero where the clip is active. A body's scale")
    w("multiplies the origins of its children (a child's origin is written in its parent's frame, so")
    w("the parent's scale sets the length of the segment ending at the child) and the positions of its")
    w("own sites; joint axes and orientations are not scaled, and marker offsets are added after")
    w("scaling, unscaled. Left and right groups are separate; tying them is the caller's choice.")
    w("")
    w("| δ | group | bodies |")
    w("|---|---|---|")
    for g_i, g in enumerate(groups):
        members = [b.name for b in bodies] if g == "overall" else [b.name for b in bodies if group_of[b.name] == g]
        if g == "overall":
            text = f"every body ({len(members)})"
        else:
            text = ", ".join(f"`{m}`" for m in members)
        w(f"| {g_i} | `{g}` | {text} |")
    w("")
    w("The paper (Appendix A.9) names the trunk group \"pelvis + head\"; here it also holds the five")
    w("lumbar segments and the thorax, which have no group of their own.")
    w("")
    w("## Markers")
    w("")
    w("The 102 sites in the model's marker order (`B3d99::marker_names`): 0–86 the BML-MoVi set (0–4")
    w("midline skin markers, 5–35 left skin markers, 36–66 their right mirrors, 67–86 virtual points")
    w("and joint centres), 87–96 fingertips (right thumb … little, then left), 97–101 face. Positions")
    w("are in the body's frame at unit scale (metres); a marker's fitted offset is added to them.")
    w("Notes are the table's placement comments (a right marker shares its left twin's).")
    w("")
    w("| # | marker | body | position (m) | placement |")
    w("|---|---|---|---|---|")
    for i, (name, body, pos, note) in enumerate(resolved):
        if not note and name.endswith(tuple(f"_tip{k}" for k in range(1, 6))):
            k = int(name[-1])
            note = f"tip of the {consts['FINGERS'][k - 1]} distal phalanx"
        if not note and all(v == 0 for v in pos):
            note = "the body's origin (its proximal joint centre)"
        w(f"| {i} | `{name}` | `{body}` | {vec(pos)} | {note} |")
    w("")
    w("MoVi's `lthumb`/`rthumb` sit on the hand body (as in the MoVi set), the fingertip sites on")
    w("the distal finger bodies. `mhip`, `CHip`, `LHip`/`RHip` are fixed points of the pelvis; the")
    w("other virtual joint centres are body origins (or a fixed point of the body, such as `LHand` at")
    w("mid palm and `LFoot` at the forefoot end of the foot segment).")
    w("")
    w("## Where the geometry comes from")
    w("")
    w("Dimensions are those of a 1.75 m, 75 kg adult (`ik/src/b3d99/table.rs`):")
    w("")
    w("- Pelvis, feet, the torso's neck and shoulder positions and the arm segments: the OpenSim")
    w("  skeleton of Rajagopal et al. (2015), as used by the public PBL MuJoCo humanoid. The lumbar")
    w("  joint (L5/S1) sits where that model's lumbar joint is.")
    femur = by_name["tibia_r"].pos
    tibia = by_name["talus_r"].pos
    w("- Thigh and shank: Winter's segment fractions of stature (0.245 H and 0.246 H), set as")
    w(f"  {num(-femur[1])} m and {num(-tibia[1])} m so that the pelvis height of {num(consts['PELVIS_HEIGHT'])} m leaves the sole at about floor level.")
    heights = consts["LUMBAR_HEIGHT"]
    w(f"- Lumbar spine: the L5/S1 → T12/L1 span ({num(sum(heights))} m) split over five levels of")
    w("  " + ", ".join(f"{num(h * 1000)}" for h in heights) + " mm (vertebral body plus disc, largest at L5),")
    w("  with anterior steps of " + ", ".join(f"{num(x * 1000)}" for x in consts["LUMBAR_X"]) + " mm, a lordosis that peaks at")
    w("  L3 and returns to the line of L5/S1 at T12/L1.")
    hl = consts["HAND_LENGTH"]
    w(f"- Hand: hand length {num(hl)} m with the metacarpal and phalanx lengths of Buchholz et al. (1992)")
    w(f"  as fractions of hand length; the metacarpal bases sit {num(consts['CARPUS'] * 1000)} mm distal of the wrist centre.")
    w("")
    w("| finger | metacarpal | proximal | middle | distal |")
    w("|---|---|---|---|---|")
    for f, row in zip(consts["FINGERS"], consts["BUCHHOLZ"]):
        cells = [("—" if v == 0 else f"{num(v, 3)} × {num(hl)} = {num(v * hl * 1000, 1)} mm") for v in row]
        w(f"| {f} | " + " | ".join(cells) + " |")
    w("")
    w("- Joint ranges: typical adult ranges of motion, written in the table in degrees beside the")
    w("  clinical sense of + (the lumbar ranges are per level). Hip and shoulder cones are "
      + f"{deg(by_name['femur_r'].joints[0][3][1])}° and {deg(by_name['humerus_r'].joints[0][3][1])}°.")
    w("- Markers: placed on the bodies the BML-MoVi set attaches them to, at anatomically sensible")
    w("  spots (no official MoVi coordinate table was available); the fitted per-marker offsets absorb")
    w("  the difference for a subject.")
    w("")
    return "\n".join(o)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="compare with docs/b3d99.md instead of writing it")
    args = ap.parse_args()
    text = build()
    if args.check:
        if not OUT.exists() or OUT.read_text() != text:
            sys.exit(f"{OUT.relative_to(ROOT)} is out of date: run python3 tools/docs_b3d99.py")
        return
    OUT.parent.mkdir(exist_ok=True)
    OUT.write_text(text)
    print(f"wrote {OUT.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
