"""Developer tool: convert the CC0 MakeHuman assets into ``sample_rigs/makehuman_body.npz``.

Run once (``make sample-rig``); the npz is committed. Reads ``../shared/data/makehuman`` (or the
folder given as argv[1]).

What it does
------------
* keeps the ``body`` group of ``base.obj`` only (13,380 vertices, quads, UVs), drops helpers;
* converts decimetres, +Y up, facing +Z to metres, Z up, facing -Y, feet on z = 0;
* reduces the 163-bone default skeleton to a 36-bone body skeleton (fingers, toes, face, breasts
  merged into their nearest kept ancestor); joints = mean of their vertex lists (helpers included);
* merges skin weights of dropped bones into the kept ancestor and normalises them;
* stores each kept bone's rotation plane (3 joint positions) for hinge axes;
* picks the 32 landmark vertices of ARCHITECTURE.md section 4 by geometric rules on the mesh,
  the right side as the mirror of the left;
* writes the macro shape targets restricted to body vertices (metres, Blender axes).
"""
import json
import os
import sys

import numpy as np
from scipy.spatial import cKDTree

SRC = sys.argv[1] if len(sys.argv) > 1 else os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data", "makehuman")
DST = os.path.join(os.path.dirname(__file__), "..", "sample_rigs")

KEEP = ["root", "spine05", "spine04", "spine03", "spine02", "spine01", "neck01", "neck02", "neck03", "head"]
for s in ("L", "R"):
    KEEP += [f"clavicle.{s}", f"shoulder01.{s}", f"upperarm01.{s}", f"upperarm02.{s}",
             f"lowerarm01.{s}", f"lowerarm02.{s}", f"wrist.{s}", f"pelvis.{s}", f"upperleg01.{s}",
             f"upperleg02.{s}", f"lowerleg01.{s}", f"lowerleg02.{s}", f"foot.{s}"]


def to_blender(p):
    """MakeHuman OBJ (dm, +Y up, faces +Z) -> Blender (m, Z up, faces -Y)."""
    p = np.asarray(p, float)
    return np.stack([p[..., 0], -p[..., 2], p[..., 1]], axis=-1) * 0.1


def read_obj(path):
    verts, uvs, faces, face_uv, groups = [], [], [], [], []
    group = None
    with open(path) as f:
        for line in f:
            if line.startswith("v "):
                verts.append([float(x) for x in line.split()[1:4]])
            elif line.startswith("vt "):
                uvs.append([float(x) for x in line.split()[1:3]])
            elif line.startswith("g "):
                group = line.split()[1]
            elif line.startswith("f "):
                idx = [tok.split("/") for tok in line.split()[1:]]
                faces.append([int(i[0]) - 1 for i in idx])
                face_uv.append([int(i[1]) - 1 if len(i) > 1 and i[1] else -1 for i in idx])
                groups.append(group)
    return np.array(verts), np.array(uvs), faces, face_uv, groups


def main():
    verts_all, uvs_all, faces, face_uv, groups = read_obj(os.path.join(SRC, "base.obj"))
    body = [i for i, g in enumerate(groups) if g == "body"]
    quads = np.array([faces[i] for i in body], dtype=np.int64)
    quv = np.array([face_uv[i] for i in body], dtype=np.int64)
    assert quads.shape[1] == 4, "body is expected to be all quads"
    used = np.unique(quads)
    remap = -np.ones(len(verts_all), dtype=np.int64)
    remap[used] = np.arange(len(used))
    verts = to_blender(verts_all[used])
    zmin = verts[:, 2].min()
    verts[:, 2] -= zmin
    quads = remap[quads]
    loop_uv = uvs_all[quv.ravel()].reshape(-1, 4, 2)

    skel = json.load(open(os.path.join(SRC, "default.mhskel")))
    bones, joints = skel["bones"], skel["joints"]

    def joint_pos(name):
        return to_blender(verts_all[joints[name]].mean(axis=0)) - np.array([0, 0, zmin])

    def kept_ancestor(b):
        while b is not None and b not in KEEP:
            b = bones[b]["parent"]
        return b

    heads = np.array([joint_pos(bones[b]["head"]) for b in KEEP])
    tails = np.array([joint_pos(bones[b]["tail"]) for b in KEEP])
    parents = np.array([KEEP.index(bones[b]["parent"]) if bones[b]["parent"] else -1 for b in KEEP])
    planes = np.array([[joint_pos(j) for j in skel["planes"][bones[b]["rotation_plane"]]] for b in KEEP])

    W = np.zeros((len(verts_all), len(KEEP)))
    wts = json.load(open(os.path.join(SRC, "default_weights.mhw")))["weights"]
    for b, pairs in wts.items():
        a = kept_ancestor(b)
        if a is None:
            continue
        pairs = np.array(pairs)
        np.add.at(W[:, KEEP.index(a)], pairs[:, 0].astype(int), pairs[:, 1])
    W = W[used]
    s = W.sum(axis=1, keepdims=True)
    assert (s > 0).all(), "every body vertex must have a weight"
    W /= s
    # compact: top-4 influences per vertex
    order = np.argsort(-W, axis=1)[:, :4]
    wv = np.take_along_axis(W, order, axis=1)
    wv /= wv.sum(axis=1, keepdims=True)

    # distal thumb / middle-finger bones of the full skeleton (merged into wrist.L above): their
    # vertices and directions give the digit tips
    digits = {}
    for key, bone in (("thumb", "finger1-3.L"), ("middle", "finger3-3.L")):
        wv_b = np.zeros(len(verts_all))
        pairs = np.array(wts[bone])
        wv_b[pairs[:, 0].astype(int)] = pairs[:, 1]
        h, t = joint_pos(bones[bone]["head"]), joint_pos(bones[bone]["tail"])
        digits[key] = (wv_b[used] > 0.5, h, t)
    landmarks = pick_landmarks(verts, heads, tails, W, planes, digits)

    # macro targets, restricted to body verts, metres in Blender axes
    tz = np.load(os.path.join(SRC, "targets_macro.npz"), allow_pickle=True)
    tnames = sorted({k[:-len(".index")] for k in tz.files if k.endswith(".index")})
    targ = {}
    for n in tnames:
        idx = tz[n + ".index"].astype(np.int64)
        vec = tz[n + ".vector"].astype(np.float64) * 1e-3  # OBJ units (dm)
        keep = remap[idx] >= 0
        short = n.replace("macrodetails/", "").replace("/", "__")
        targ["target:" + short + ":index"] = remap[idx[keep]].astype(np.int32)
        targ["target:" + short + ":vector"] = (to_blender(vec[keep]) * 10000).round().astype(np.int16)  # 0.1 mm

    out = os.path.join(DST, "makehuman_body.npz")
    np.savez_compressed(
        out,
        verts=verts.astype(np.float32), quads=quads.astype(np.int32), loop_uv=loop_uv.astype(np.float32),
        bone_names=np.array(KEEP), bone_heads=heads.astype(np.float32), bone_tails=tails.astype(np.float32),
        bone_parents=parents.astype(np.int32), bone_planes=planes.astype(np.float32),
        weight_index=order.astype(np.int16), weight_value=wv.astype(np.float32),
        landmark_names=np.array(list(landmarks)), landmark_vertices=np.array(list(landmarks.values()), dtype=np.int32),
        **targ,
    )
    print("wrote", out, os.path.getsize(out) // 1024, "KiB;", len(verts), "verts", len(quads), "quads", len(KEEP), "bones")
    h = verts[:, 2].max()
    print("height %.3f m" % h)
    for k, v in landmarks.items():
        print("  %-14s %6d  %s" % (k, v, np.round(verts[v], 3)))


def pick_landmarks(V, heads, tails, W, planes, digits):
    """Geometric rules on the rest mesh; left side picked, right side mirrored (x -> -x).

    Checked by eye in the 4-side renders of ``tests/blender/test_sample_rig.py`` (artifacts/).
    """
    B = {n: i for i, n in enumerate(KEEP)}
    dom = np.argmax(W, axis=1)
    tree = cKDTree(V)

    def on_part(bones):
        return np.isin(dom, [B[b] for b in bones])

    def nearest(p, mask=None):
        idx = np.flatnonzero(mask) if mask is not None else np.arange(len(V))
        return int(idx[np.argmin(np.linalg.norm(V[idx] - p, axis=1))])

    def extreme(mask, direction, near=None, radius=None):
        idx = np.flatnonzero(mask)
        if near is not None:
            idx = idx[np.linalg.norm(V[idx] - near, axis=1) < radius]
        return int(idx[np.argmax(V[idx] @ np.asarray(direction, float))])

    j = lambda b: heads[B[b]]  # noqa: E731  joint at the head of bone b
    t = lambda b: tails[B[b]]  # noqa: E731
    head = on_part(["head", "neck03"])
    L = {}
    L["head_top"] = extreme(head & (np.abs(V[:, 0]) < 0.01), [0, 0, 1])
    L["nose_tip"] = extreme(head & (np.abs(V[:, 0]) < 0.005), [0, -1, 0])
    chin_z = V[L["nose_tip"], 2] - 0.07
    L["chin"] = extreme(head & (np.abs(V[:, 0]) < 0.005) & (np.abs(V[:, 2] - chin_z) < 0.03), [0, -1, -0.6])
    ear_z = V[L["nose_tip"], 2]
    L["ear_l"] = extreme(head & (np.abs(V[:, 2] - ear_z) < 0.02) & (np.abs(V[:, 1] - j("head")[1]) < 0.03), [1, 0, 0])
    neck_base = j("neck01")
    front = (np.abs(V[:, 0]) < 0.006)
    # suprasternal notch: front midline where the chest meets the neck, ~3 cm above the
    # sternoclavicular joints (the clavicle heads)
    notch_z = j("clavicle.L")[2] + 0.03
    cand = (np.abs(V[:, 0]) < 1e-4) & (V[:, 1] < neck_base[1]) & (np.abs(V[:, 2] - notch_z) < 0.008)
    L["jugular_notch"] = extreme(cand, [0, -1, 0])
    L["c7"] = extreme(front & (V[:, 1] > neck_base[1]) & (np.abs(V[:, 2] - neck_base[2]) < 0.03), [0, 1, 0])
    # shoulder: acromion, top of the shoulder above the upper-arm head
    sh = j("upperarm01.L")
    L["shoulder_l"] = extreme(np.linalg.norm(V - sh, axis=1) < 0.08, [0.3, 0, 1])
    # elbow: lateral epicondyle -> the outer point at the elbow joint, away from the body
    el = j("lowerarm01.L")
    arm_dir = el - sh
    arm_dir /= np.linalg.norm(arm_dir)
    out_dir = np.cross(arm_dir, [0, 1, 0])
    out_dir *= np.sign(out_dir[0]) if out_dir[0] != 0 else 1
    # lateral epicondyle: on the elbow's flexion axis (normal of the forearm's rotation plane),
    # lateral of the joint
    P = planes[B["lowerarm01.L"]]
    hinge = np.cross(P[1] - P[0], P[2] - P[0])
    hinge /= np.linalg.norm(hinge)
    hinge *= np.sign(hinge[0])
    rel = V - el
    off_axis = np.linalg.norm(rel - np.outer(rel @ hinge, hinge), axis=1)
    L["elbow_l"] = extreme((off_axis < 0.012) & (rel @ hinge > 0), hinge, near=el, radius=0.08)
    wr = j("wrist.L")
    fa_dir = wr - el
    fa_dir /= np.linalg.norm(fa_dir)
    out2 = np.cross(fa_dir, [0, 1, 0])
    out2 *= np.sign(out2[0])
    L["wrist_l"] = extreme(np.abs((V - wr) @ fa_dir) < 0.008, out2, near=wr, radius=0.06)
    hand = on_part(["wrist.L"])
    hand_dir = t("wrist.L") - wr
    hand_dir /= np.linalg.norm(hand_dir)
    # digit tips: the farthest vertex of the distal thumb / middle-finger phalanx along it
    for name, key in (("thumb_tip_l", "thumb"), ("finger_tip_l", "middle")):
        mask, h, t = digits[key]
        L[name] = extreme(hand & mask, (t - h) / np.linalg.norm(t - h))
    chest = on_part(["spine01", "spine02", "clavicle.L"]) & (V[:, 0] > 0.05)
    nip_z = j("spine01")[2] - 0.06
    L["nipple_l"] = extreme(chest & (np.abs(V[:, 2] - nip_z) < 0.05) & (V[:, 0] < 0.14), [0, -1, 0])
    # navel: the dent of the front midline profile (most posterior point) between the hips'
    # top (spine04 head) and the lower ribs (spine02 head)
    belly = front & (V[:, 1] < j("spine04")[1] - 0.08) & (V[:, 2] > j("spine04")[2] + 0.015) \
        & (V[:, 2] < j("spine02")[2] - 0.03)
    L["navel"] = extreme(belly, [0, 1, 0])
    back = front & (V[:, 1] > 0)
    L["sacrum"] = nearest(np.array([0, V[back, 1].max(), j("spine05")[2] - 0.04]), back)
    hip = j("upperleg01.L")
    L["hip_l"] = extreme(np.abs(V[:, 2] - (hip[2] - 0.02)) < 0.015, [1, 0, 0], near=hip, radius=0.25)
    # crotch: the lowest point of the midline (the legs are off the midline)
    L["crotch"] = extreme(front & (V[:, 2] < hip[2]), [0, 0, -1])
    kn = j("lowerleg01.L")
    L["knee_l"] = extreme(np.abs(V[:, 2] - kn[2]) < 0.01, [0, -1, 0], near=kn, radius=0.1)
    an = j("foot.L")
    L["ankle_l"] = extreme(np.abs(V[:, 2] - an[2]) < 0.01, [1, 0, 0], near=an, radius=0.08)
    foot = on_part(["foot.L"])
    L["heel_l"] = extreme(foot & (V[:, 2] < 0.05), [0, 1, 0])
    L["toe_l"] = extreme(foot, [0, -1, -0.2])
    # mirror left -> right
    out = {}
    order = ["head_top", "nose_tip", "chin", "ear_l", "ear_r", "jugular_notch", "c7", "shoulder_l", "shoulder_r",
             "elbow_l", "elbow_r", "wrist_l", "wrist_r", "thumb_tip_l", "thumb_tip_r", "finger_tip_l", "finger_tip_r",
             "nipple_l", "nipple_r", "navel", "sacrum", "hip_l", "hip_r", "crotch", "knee_l", "knee_r", "ankle_l",
             "ankle_r", "heel_l", "heel_r", "toe_l", "toe_r"]
    for name in order:
        if name in L:
            out[name] = L[name]
        else:
            left = L[name[:-2] + "_l"]
            m = V[left] * [-1, 1, 1]
            out[name] = int(tree.query(m)[1])
    return out


if __name__ == "__main__":
    main()
