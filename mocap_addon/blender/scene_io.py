"""Scene <-> engine arrays for the generic model: read an armature + mesh as a
:class:`~mocap_addon.rig.Rig`, resolve bone roles and body parts by rig family, find the generic
model in a scene, and pose an armature from an engine pose.

Rig families resolved automatically (ARCHITECTURE.md section 5):

* the embedded sample rig / MakeHuman & MPFB default skeleton (``upperarm01.L`` ...; the
  ``mocap_roles`` property wins when present),
* MPFB / MakeHuman "game engine" skeleton (``upperarm_l``, ``lowerarm_l``, ``thigh_l``, ``calf_l``),
* generated Rigify rigs: the FK controls ``upper_arm_fk.L``, ``forearm_fk.L``, ``hand_fk.L``,
  ``thigh_fk.L``, ``shin_fk.L``, ``foot_fk.L``, ``torso`` (never ``ORG-``/``DEF-``/``MCH-`` bones or
  the metarig).  The FK controls do not deform; :func:`rig_from_objects` moves the weights of each
  role's ``DEF-`` bones (``DEF-upper_arm.L``, ``DEF-upper_arm.L.001`` ...) onto its FK control so
  that posing the control in the engine moves the skin as the generated rig does in FK mode,
* Mixamo (``mixamorig:LeftArm`` ...; any ``prefix:`` or none; mind the 0.01 object scale, which
  :func:`rig_from_objects` applies: the Rig is in world metres).
"""
from __future__ import annotations

import json
import re

import bpy
import numpy as np
from mathutils import Matrix, Quaternion

from ..errors import MocapError
from ..rig import PARTS, ROLES, Rig, rest_frames  # noqa: F401  (rest_frames re-exported for callers)

# --------------------------------------------------------------------------- rig families
# role -> candidate bone lists; "{S}" is the side token of the family, tried in order; every
# bone of a candidate list must exist, the first complete candidate wins.
_SIDE = {"l": ("L", "l", "Left", "left"), "r": ("R", "r", "Right", "right")}

FAMILIES = {
    "makehuman": {
        "root": [["root"]],
        "spine": [["spine05", "spine04", "spine03", "spine02", "spine01"], ["spine04", "spine03", "spine02", "spine01"]],
        "upper_arm": [["upperarm01.{S}", "upperarm02.{S}"], ["upperarm01.{S}"]],
        "forearm": [["lowerarm01.{S}", "lowerarm02.{S}"], ["lowerarm01.{S}"]],
        "hand": [["wrist.{S}"]],
        "thigh": [["upperleg01.{S}", "upperleg02.{S}"], ["upperleg01.{S}"]],
        "shin": [["lowerleg01.{S}", "lowerleg02.{S}"], ["lowerleg01.{S}"]],
        "foot": [["foot.{S}"]],
    },
    "game_engine": {  # MPFB / MakeHuman game-engine skeleton (Unreal-style names)
        "root": [["pelvis"], ["root"]],
        "spine": [["spine_01", "spine_02", "spine_03"], ["spine_01", "spine_02"]],
        "upper_arm": [["upperarm_{s}", "upperarm_twist_01_{s}"], ["upperarm_{s}"]],
        "forearm": [["lowerarm_{s}", "lowerarm_twist_01_{s}"], ["lowerarm_{s}"]],
        "hand": [["hand_{s}"]],
        "thigh": [["thigh_{s}", "thigh_twist_01_{s}"], ["thigh_{s}"]],
        "shin": [["calf_{s}", "calf_twist_01_{s}"], ["calf_{s}"]],
        "foot": [["foot_{s}"]],
    },
    "rigify": {
        "root": [["torso"]],
        "spine": [["spine_fk.001", "spine_fk.002", "spine_fk.003"], ["spine_fk.001", "spine_fk.002"], ["chest"]],
        "upper_arm": [["upper_arm_fk.{S}"]],
        "forearm": [["forearm_fk.{S}"]],
        "hand": [["hand_fk.{S}"]],
        "thigh": [["thigh_fk.{S}"]],
        "shin": [["shin_fk.{S}"]],
        "foot": [["foot_fk.{S}"]],
    },
    "mixamo": {
        "root": [["{P}Hips"]],
        "spine": [["{P}Spine", "{P}Spine1", "{P}Spine2"], ["{P}Spine", "{P}Spine1"], ["{P}Spine"]],
        "upper_arm": [["{P}{Side}Arm"]],
        "forearm": [["{P}{Side}ForeArm"]],
        "hand": [["{P}{Side}Hand"]],
        "thigh": [["{P}{Side}UpLeg"]],
        "shin": [["{P}{Side}Leg"]],
        "foot": [["{P}{Side}Foot"]],
    },
}
"""Role tables per rig family; ``{S}`` = L/R, ``{s}`` = l/r, ``{Side}`` = Left/Right, ``{P}`` = the
Mixamo name prefix (``mixamorig:``, ``mixamorig1:`` or none)."""

# Rigify: deform bones whose weights follow each FK control (name stem, without DEF-/side/.00N)
RIGIFY_DEF = {"upper_arm_fk": "upper_arm", "forearm_fk": "forearm", "hand_fk": "hand",
              "thigh_fk": "thigh", "shin_fk": "shin", "foot_fk": "foot"}

_PART_WORDS = (  # (keywords, part or part stem), checked in order on the lower-cased bare name
    (("head", "jaw", "eye", "ear", "face", "teeth", "tongue", "nose", "lip", "brow", "cheek", "chin",
      "skull", "temple", "forehead"), "head"),
    (("neck",), "neck"),
    (("hand", "wrist", "palm", "finger", "thumb", "index", "middle", "ring", "pinky", "metacarpal"), "hand"),
    (("forearm", "lowerarm", "lower_arm", "elbow", "ulna", "radius"), "forearm"),
    (("toe", "foot", "heel", "ankle", "ball"), "foot"),
    (("thigh", "upleg", "upperleg", "upper_leg", "femur"), "thigh"),
    (("shin", "calf", "lowerleg", "lower_leg", "knee", "leg"), "shin"),
    (("shoulder", "clavicle", "scapula", "breast", "chest", "spine", "pelvis", "hips", "torso", "root"), "torso"),
    (("upperarm", "upper_arm", "arm", "humerus"), "upper_arm"),
)


def bare_name(name: str) -> str:
    """Bone name without Rigify layer prefixes (DEF-/ORG-/MCH-) and Mixamo-style ``prefix:``."""
    n = name.split(":")[-1]
    return re.sub(r"^(DEF|ORG|MCH|VIS|WGT)[-_]", "", n)


def bone_side(name: str, x=None):
    """'l', 'r' or None from a bone name (``.L``, ``_l``, ``Left`` ...), else from ``x`` (+X = left)."""
    n = re.sub(r"(\.\d+)+$", "", bare_name(name))
    if re.search(r"([._\- ](L|l|left|Left)$)|(^(L|l|Left|left)[._\-])|^Left|Left", n):
        return "l"
    if re.search(r"([._\- ](R|r|right|Right)$)|(^(R|r|Right|right)[._\-])|^Right|Right", n):
        return "r"
    if x is not None and abs(x) > 1e-3:
        return "l" if x > 0 else "r"
    return None


def _tokens(name):
    """Lower-case words of a bare bone name (split at separators, digits and camelCase)."""
    n = re.sub(r"([a-z])([A-Z])", r"\1 \2", bare_name(name))
    return [t for t in re.split(r"[^A-Za-z]+", n.lower()) if t]


def _part_from_name(name, x=None):
    low = bare_name(name).lower()
    toks = _tokens(name)
    for words, part in _PART_WORDS:
        # head/hand words must start a word ("ear" is inside "forearm", "wrist" inside "twist");
        # the others may sit inside compounds ("LeftUpLeg", "upperarm01")
        hit = (any(t.startswith(w) for t in toks for w in words) if part in ("head", "hand")
               else any(w in low for w in words))
        if hit:
            if part in ("head", "neck", "torso"):
                return part
            side = bone_side(name, x)
            return f"{part}_{side}" if side else None
    return None


def bone_parts_for(bone_names, parents, roles, heads=None):
    """Bone -> body part (:data:`mocap_addon.rig.PARTS`) for any rig.

    Role bones take their role's part (``upper_arm_l`` ...; root/spine -> torso); other bones by
    name keywords (fingers -> hand, toes -> foot, jaw/eyes -> head ...), else their parent's part,
    else torso.

    Parameters
    ----------
    bone_names : list[str] (parents before children)
    parents : (B,) int
    roles : dict role -> [bone names]
    heads : (B, 3) optional bone heads (world), used for the side of unsided limb names.

    Returns
    -------
    dict str -> str
    """
    role_part = {}
    for role, bones in roles.items():
        part = "torso" if role in ("root", "spine") else role
        if part in PARTS:
            for b in bones:
                role_part[b] = part
    out = {}
    for i, b in enumerate(bone_names):
        part = role_part.get(b)
        if part is None:
            part = _part_from_name(b, None if heads is None else heads[i][0])
        if part is None or part not in PARTS:
            p = int(parents[i])
            part = out[bone_names[p]] if p >= 0 else "torso"
        out[b] = part
    return out


def _mixamo_prefix(names):
    for n in names:
        m = re.match(r"^(.*:)?Hips$", n)
        if m:
            return m.group(1) or ""
    return "mixamorig:"


def resolve_roles(arm_obj, family=None):
    """Role -> bone list for an armature, by rig family.

    Parameters
    ----------
    arm_obj : armature object (or anything with ``.data.bones``)
    family : str, optional
        Force one of :data:`FAMILIES`; default: the family that maps the most roles.

    Returns
    -------
    roles : dict role -> list of bone names (only the resolved roles)
    missing : list of role names of :data:`mocap_addon.rig.ROLES` that could not be mapped
    """
    names = set(b.name for b in arm_obj.data.bones)
    if family is None and "mocap_roles" in arm_obj.keys():
        stored = json.loads(arm_obj["mocap_roles"])
        roles = {r: list(b) for r, b in stored.items() if b and all(x in names for x in b)}
        if roles:
            return roles, [r for r in ROLES if r not in roles]
    prefix = _mixamo_prefix(names)
    best = ({}, None)
    for fam, table in FAMILIES.items():
        if family is not None and fam != family:
            continue
        roles = {}
        for role in ROLES:
            if role in ("root", "spine"):
                stem, sides = role, [None]
            else:
                stem, side = role.rsplit("_", 1)
                sides = [side]
            for side in sides:
                for cand in table.get(stem, []):
                    tokens = [{"S": S, "s": S.lower(), "Side": ("Left" if side == "l" else "Right"), "P": prefix}
                              for S in (_SIDE[side][:2] if side else ("",))]
                    hit = None
                    for tk in tokens:
                        bones = [c.format(**tk) for c in cand]
                        if all(b in names for b in bones):
                            hit = bones
                            break
                    if hit:
                        roles[role] = hit
                        break
        if len(roles) > len(best[0]):
            best = (roles, fam)
    roles = best[0]
    return roles, [r for r in ROLES if r not in roles]


def rig_family(arm_obj):
    """Name of the :data:`FAMILIES` entry that maps the most roles of ``arm_obj`` (or None)."""
    best, n = None, 0
    for fam in FAMILIES:
        k = len(resolve_roles(arm_obj, family=fam)[0])
        if k > n:
            best, n = fam, k
    return best


# --------------------------------------------------------------------------- landmarks
def get_landmarks(mesh_obj) -> dict:
    """``mocap_landmarks`` of a mesh object (or its mesh data) as ``{name: vertex index}``."""
    for holder in (mesh_obj, mesh_obj.data):
        if "mocap_landmarks" in holder.keys():
            raw = holder["mocap_landmarks"]
            d = json.loads(raw) if isinstance(raw, str) else dict(raw)
            return {str(k): int(v) for k, v in d.items()}
    return {}


def set_landmarks(mesh_obj, landmarks: dict):
    """Store ``{name: vertex index}`` as the mesh object's ``mocap_landmarks`` (JSON)."""
    n = len(mesh_obj.data.vertices)
    bad = {k: v for k, v in landmarks.items() if not 0 <= int(v) < n}
    if bad:
        raise MocapError(f"mesh {mesh_obj.name!r} has {n} vertices; landmark indices out of range: {bad}")
    mesh_obj["mocap_landmarks"] = json.dumps({str(k): int(v) for k, v in landmarks.items()})


# --------------------------------------------------------------------------- reading a rig
def _similarity(M, what):
    """Split a 4x4 world matrix into (rotation (3,3), uniform scale, translation (3,))."""
    M = np.asarray(M, dtype=np.float64)
    A = M[:3, :3]
    U, s, Vt = np.linalg.svd(A)
    if s.max() - s.min() > 1e-3 * s.max():
        raise MocapError(f"{what} has a non-uniform scale {np.round(s, 4).tolist()}; apply the scale "
                         "(Ctrl+A > Scale) first")
    R = U @ Vt
    if np.linalg.det(R) < 0:
        raise MocapError(f"{what} is mirrored (negative scale); apply the scale first")
    return R, float(s.mean()), M[:3, 3].copy()


def _deform_armature(mesh_obj):
    for m in mesh_obj.modifiers:
        if m.type == 'ARMATURE' and m.object is not None:
            return m.object
    if mesh_obj.parent is not None and mesh_obj.parent_type == 'ARMATURE':
        return mesh_obj.parent
    return None


def deform_armature(mesh_obj):
    """The armature object deforming ``mesh_obj`` (Armature modifier, else armature parent), or None."""
    return _deform_armature(mesh_obj)


def _sorted_bones(bones):
    """Bones ordered parents before children: the given order when it already is, else depth first."""
    seen, ok = set(), True
    for b in bones:
        if b.parent is not None and b.parent.name not in seen:
            ok = False
            break
        seen.add(b.name)
    if ok:
        return list(bones)
    out = []

    def visit(b):
        out.append(b)
        for c in b.children:
            visit(c)
    for b in bones:
        if b.parent is None:
            visit(b)
    return out


def read_weights(mesh_obj, bone_names, deform=None, sparse=False):
    """Skin weights from the vertex groups named after (deforming) bones; other groups are ignored.

    Parameters
    ----------
    mesh_obj : mesh object
    bone_names : list[str], length B
    deform : (B,) bool, optional — only these bones' groups count (Blender's Armature modifier
        ignores groups of bones with ``use_deform`` off); default all.
    sparse : bool — return ``(rows, cols, values)`` triplets instead of a dense matrix.

    Returns
    -------
    (V, B) float32, or ``(rows (N,) int64, cols (N,) int64, values (N,) float32)``.

    One pass over the vertices' group entries (Blender offers no bulk getter for deform weights).
    """
    me = mesh_obj.data
    col = {b: i for i, b in enumerate(bone_names) if deform is None or deform[i]}
    g2b = {g.index: col[g.name] for g in mesh_obj.vertex_groups if g.name in col}
    rows, cols, vals = [], [], []
    if g2b:
        for v in me.vertices:
            for g in v.groups:
                b = g2b.get(g.group)
                if b is not None and g.weight > 0:
                    rows.append(v.index)
                    cols.append(b)
                    vals.append(g.weight)
    trip = np.asarray(rows, np.int64), np.asarray(cols, np.int64), np.asarray(vals, np.float32)
    if sparse:
        return trip
    W = np.zeros((len(me.vertices), len(bone_names)), dtype=np.float32)
    np.add.at(W, trip[:2], trip[2])
    return W


def _rigify_targets(bone_names, roles):
    """(B,) int column map: each role FK control's ``DEF-`` bones -> the control, others -> self."""
    target = np.arange(len(bone_names))
    index = {n: i for i, n in enumerate(bone_names)}
    for bones in roles.values():
        for b in bones:
            m = re.match(r"^(.*_fk)\.(L|R)$", b)
            if not m or m.group(1) not in RIGIFY_DEF:
                continue
            pat = re.compile(rf"^DEF-{re.escape(RIGIFY_DEF[m.group(1)])}\.{m.group(2)}(\.\d+)?$")
            for n, k in index.items():
                if pat.match(n):
                    target[k] = index[b]
    return target


def rig_from_objects(arm_obj, mesh_obj, name=None, prune=True) -> Rig:
    """Read a generic model from the scene as a :class:`Rig` in world space.

    Parameters
    ----------
    arm_obj : armature object
    mesh_obj : mesh object deformed by ``arm_obj``
    name : str, optional (default the armature object's name)
    prune : bool
        Leave out bones that neither deform the mesh (after the Rigify weight move) nor carry a
        role nor are an ancestor of such a bone (a generated Rigify rig: ~700 bones -> the few
        dozen the engine needs).  The kept bones' parents are unchanged.

    Returns
    -------
    Rig
        * ``verts`` (V, 3): the rest mesh (mesh data, i.e. before any modifier or armature deform)
          in world metres (``mesh_obj.matrix_world`` applied, so a Mixamo rig's 0.01 object scale
          is applied),
        * bones: the armature's bones (see ``prune``), parents before children (in the order of the
          ``mocap_bone_order`` property when present, so a built rig reads back in its own bone
          order; else Blender's), heads/tails in world space,
          ``bone_rest`` = world rotation of ``bone.matrix_local`` (columns x, y, z),
        * ``weights`` (V, B): vertex groups of deforming bones, rows normalised (vertices with no
          weight are bound to the first root bone); Rigify DEF weights moved onto FK controls,
        * ``landmarks`` from ``mocap_landmarks``, ``roles`` from ``mocap_roles`` or
          :func:`resolve_roles`, ``bone_parts`` from ``mocap_bone_parts`` or :func:`bone_parts_for`,
        * ``polys``/``loop_uv`` only when the mesh is all quads (else None); ``faces`` triangles.
    """
    if arm_obj is None or arm_obj.type != 'ARMATURE':
        raise MocapError(f"{getattr(arm_obj, 'name', arm_obj)!r} is not an armature")
    if mesh_obj is None or mesh_obj.type != 'MESH':
        raise MocapError(f"{getattr(mesh_obj, 'name', mesh_obj)!r} is not a mesh")
    Ra, sa, ta = _similarity(arm_obj.matrix_world, f"armature {arm_obj.name!r}")
    Rm, sm, tm = _similarity(mesh_obj.matrix_world, f"mesh {mesh_obj.name!r}")
    me = mesh_obj.data
    V = len(me.vertices)
    co = np.empty(V * 3, dtype=np.float32)
    me.vertices.foreach_get("co", co)
    verts = (co.reshape(V, 3).astype(np.float64) * sm) @ Rm.T + tm

    bones = _sorted_bones(arm_obj.data.bones)
    if "mocap_bone_order" in arm_obj.keys():  # the order the rig was built with (rig_builder)
        order = json.loads(arm_obj["mocap_bone_order"])
        by_name = {b.name: b for b in bones}
        if sorted(order) == sorted(by_name):
            cand = [by_name[n] for n in order]
            if _sorted_bones(cand) == cand:
                bones = cand
    roles, _ = resolve_roles(arm_obj)
    all_names = [b.name for b in bones]
    rows, cols, vals = read_weights(mesh_obj, all_names, deform=[b.use_deform for b in bones], sparse=True)
    if any(n.startswith("DEF-") for n in all_names):
        cols = _rigify_targets(all_names, roles)[cols]
    if prune:
        idx = {n: i for i, n in enumerate(all_names)}
        keep = np.zeros(len(bones), dtype=bool)
        keep[np.unique(cols)] = True
        keep[[idx[b] for bl in roles.values() for b in bl]] = True
        for k in np.flatnonzero(keep):  # and every ancestor
            b = bones[k].parent
            while b is not None and not keep[idx[b.name]]:
                keep[idx[b.name]] = True
                b = b.parent
        if not keep.any() and len(bones):
            keep[0] = True
        newcol = np.cumsum(keep) - 1
        cols = newcol[cols]
        bones = [b for b, k in zip(bones, keep) if k]
    names = [b.name for b in bones]
    index = {n: i for i, n in enumerate(names)}
    parents = np.array([index[b.parent.name] if b.parent else -1 for b in bones], dtype=np.int32)
    heads = np.array([b.head_local for b in bones], dtype=np.float64).reshape(-1, 3) * sa @ Ra.T + ta
    tails = np.array([b.tail_local for b in bones], dtype=np.float64).reshape(-1, 3) * sa @ Ra.T + ta
    frames = np.array([np.array(b.matrix_local)[:3, :3] for b in bones]).reshape(-1, 3, 3)
    frames = np.einsum("ij,bjk->bik", Ra, frames)
    # re-orthonormalise (float32 storage) keeping y along the bone and x as stored
    rest = rest_frames(heads, tails, frames[:, :, 0]) if len(bones) else frames

    me.calc_loop_triangles()
    tris = np.empty(len(me.loop_triangles) * 3, dtype=np.int32)
    me.loop_triangles.foreach_get("vertices", tris)
    nloops = np.empty(len(me.polygons), dtype=np.int32)
    me.polygons.foreach_get("loop_total", nloops)
    polys = loop_uv = None
    if len(nloops) and np.all(nloops == 4):
        lv = np.empty(len(me.loops), dtype=np.int32)
        me.loops.foreach_get("vertex_index", lv)
        polys = lv.reshape(-1, 4)
        uvl = me.uv_layers.active
        if uvl is not None:
            uv = np.empty(len(me.loops) * 2, dtype=np.float32)
            uvl.data.foreach_get("uv", uv)
            loop_uv = uv.reshape(-1, 4, 2).astype(np.float64)

    W = np.zeros((V, len(names)), dtype=np.float32)
    np.add.at(W, (rows, cols), vals)
    s = W.sum(axis=1)
    if len(names):
        root = int(np.flatnonzero(parents < 0)[0])
        W[s <= 0, root] = 1.0
        s = W.sum(axis=1)
    W /= s[:, None]

    if "mocap_bone_parts" in arm_obj.keys():
        parts = {k: v for k, v in json.loads(arm_obj["mocap_bone_parts"]).items() if k in index}
        missing = [n for n in names if n not in parts]
        if missing:
            parts.update({k: v for k, v in bone_parts_for(names, parents, roles, heads).items() if k in missing})
    else:
        parts = bone_parts_for(names, parents, roles, heads)
    lms = {k: v for k, v in get_landmarks(mesh_obj).items() if 0 <= v < V}
    return Rig(name=name or arm_obj.name, verts=verts, faces=tris.reshape(-1, 3), bone_names=names,
               bone_parents=parents, bone_heads=heads, bone_tails=tails, bone_rest=rest, weights=W,
               landmarks=lms, roles=roles, bone_parts=parts, polys=polys, loop_uv=loop_uv)


# --------------------------------------------------------------------------- finding the generic model
def _is_generated(obj):
    """Objects written by our own pipeline (never the user's generic model)."""
    if obj.get("mocap_generated"):
        return True
    if obj.name.endswith(("_intermediate", "_subject")):
        return True
    return any(c.name == "Mocap" for c in obj.users_collection)


def find_generic_model(scene=None, rig=None, mesh=None):
    """The user's generic model: ``(armature_obj, mesh_obj)``.

    Parameters
    ----------
    scene : bpy.types.Scene (default the context scene)
    rig, mesh : str, optional
        Object names (capture.json ``"rig"`` / ``"mesh"``); otherwise the only armature in the scene
        that deforms a mesh (pipeline outputs — ``mocap_generated`` objects, ``*_intermediate``,
        ``*_subject``, the ``Mocap`` collection — are skipped).  When that armature deforms several
        meshes (body, eyes, clothes) the one with ``mocap_landmarks``, else the most vertices, is used.

    Raises
    ------
    MocapError naming the candidates when there is none or more than one.
    """
    scene = scene or bpy.context.scene
    objs = scene.objects
    if rig is not None:
        arm = objs.get(rig)
        if arm is None or arm.type != 'ARMATURE':
            raise MocapError(f"no armature named {rig!r} in scene {scene.name!r}", where="rig")
    if mesh is not None:
        m = objs.get(mesh)
        if m is None or m.type != 'MESH':
            raise MocapError(f"no mesh named {mesh!r} in scene {scene.name!r}", where="mesh")
        a = _deform_armature(m)
        if rig is None:
            if a is None:
                raise MocapError(f"mesh {mesh!r} is not deformed by an armature", where="mesh")
            return a, m
        if a is not None and a != arm:
            raise MocapError(f"mesh {mesh!r} is deformed by {a.name!r}, not by {rig!r}", where="mesh")
        return arm, m
    pairs = {}
    for o in objs:
        if o.type != 'MESH' or _is_generated(o):
            continue
        a = _deform_armature(o)
        if a is not None and not _is_generated(a) and (rig is None or a.name == rig):
            pairs.setdefault(a.name, []).append(o)
    if not pairs:
        what = f"armature {rig!r} deforms no mesh" if rig else "no armature deforms a mesh in this scene"
        raise MocapError(f"{what}; add one (Mocap > Add Sample Rig) or name it with \"rig\"/\"mesh\"",
                         where="rig")
    if len(pairs) > 1:
        raise MocapError("several armatures deform meshes: " + ", ".join(sorted(pairs))
                         + "; choose one (\"rig\" in the capture file, or the Model panel)", where="rig")
    (aname, meshes), = pairs.items()
    meshes.sort(key=lambda m: (bool(get_landmarks(m)), len(m.data.vertices)), reverse=True)
    return objs[aname], meshes[0]


# --------------------------------------------------------------------------- posing
def apply_pose(arm_obj, rig: Rig, pose, bones=None):
    """Set pose bones' ``rotation_quaternion`` from an engine pose.

    Parameters
    ----------
    arm_obj : armature object the rig was read from (same rest frames)
    rig : Rig
    pose : (B, 3, 3) float local rotations in the bones' rest frames (``matrix_basis`` semantics,
        :mod:`mocap_addon.skeleton`)
    bones : iterable of bone names, optional — only these (default all rig bones)

    Posing Rigify FK controls switches the rig's limbs to FK (:func:`use_fk`).  Bones switch to
    ``rotation_mode = 'QUATERNION'``; the quaternion sign is kept continuous with
    the bone's current value (w . w_prev >= 0), so keyframes interpolate the short way.
    """
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape != (rig.n_bones, 3, 3):
        raise MocapError(f"pose has shape {pose.shape}; rig {rig.name!r} needs ({rig.n_bones}, 3, 3)")
    pbs = arm_obj.pose.bones
    sel = rig.bone_names if bones is None else list(bones)
    if any(re.search(r"_fk\.(L|R)$", n) for n in sel):
        use_fk(arm_obj)
    for bname in sel:
        pb = pbs.get(bname)
        if pb is None:
            raise MocapError(f"armature {arm_obj.name!r} has no bone {bname!r}")
        b = rig.bone_index(bname)
        q = Matrix(pose[b].tolist()).to_quaternion()
        prev = Quaternion(pb.rotation_quaternion) if pb.rotation_mode == 'QUATERNION' else None
        pb.rotation_mode = 'QUATERNION'
        if prev is not None and q.dot(prev) < 0:
            q.negate()
        pb.rotation_quaternion = q


def use_fk(arm_obj):
    """Switch a generated Rigify rig's limbs to FK (``IK_FK = 1`` on the limb parent bones), so the
    FK controls the roles map to drive the skin.  Returns the names of the bones switched."""
    out = []
    for pb in arm_obj.pose.bones:
        if "IK_FK" in pb.keys():
            pb["IK_FK"] = 1.0
            out.append(pb.name)
    return out


def evaluated_verts(mesh_obj, depsgraph=None):
    """(V, 3) float64 world positions of the evaluated (deformed) mesh."""
    dg = depsgraph or bpy.context.evaluated_depsgraph_get()
    ev = mesh_obj.evaluated_get(dg)
    me = ev.to_mesh()
    try:
        co = np.empty(len(me.vertices) * 3, dtype=np.float32)
        me.vertices.foreach_get("co", co)
    finally:
        ev.to_mesh_clear()
    M = np.array(mesh_obj.matrix_world, dtype=np.float64)
    return co.reshape(-1, 3).astype(np.float64) @ M[:3, :3].T + M[:3, 3]
