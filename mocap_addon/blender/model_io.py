"""The generic model choice in the scene (``Scene.mocap.armature/mesh/roles``).

* :func:`pick_model` — set the armature + the mesh it deforms (explicit, or the only candidate via
  R's :func:`.scene_io.find_generic_model`) and resolve the bone roles.
* :func:`refresh_roles` — fill ``Scene.mocap.roles`` from :func:`.scene_io.resolve_roles`
  (automatic entries are marked ``auto``; user entries are kept).
* :func:`write_roles` — store the full role map on the armature as the ``mocap_roles`` ID property
  (JSON role -> [bones]); :func:`.scene_io.resolve_roles` reads it, so every later step (build,
  refine, track, batch) sees the user's mapping.  Only this ID property is written; the rig's
  bones, pose and mesh are never touched.
* :func:`role_status` — per role: bones, automatic?, valid? (for the Model panel).
"""
from __future__ import annotations

import json

from ..errors import MocapError
from ..rig import ROLES
from . import scene_io


def _bones_of(text):
    return [b.strip() for b in text.split(",") if b.strip()]


def _ensure_roles(st):
    have = {r.name for r in st.roles}
    for name in ROLES:
        if name not in have:
            st.roles.add().name = name


def pick_model(scene, armature=None, mesh=None):
    """Choose the generic model; returns ``(armature_obj, mesh_obj)``.

    With neither given, the only armature that deforms a mesh (MocapError naming the candidates
    otherwise); with a mesh only, its armature; with an armature only, the mesh it deforms.
    """
    arm, m = scene_io.find_generic_model(scene, rig=armature.name if armature is not None else None,
                                         mesh=mesh.name if mesh is not None else None)
    st = scene.mocap
    st.armature, st.mesh = arm, m
    refresh_roles(scene, keep_user=False)
    return arm, m


def refresh_roles(scene, keep_user=True):
    """Resolve roles of ``Scene.mocap.armature`` into ``Scene.mocap.roles``.

    Returns
    -------
    (resolved role names, missing role names)
    """
    st = scene.mocap
    arm = st.armature
    if arm is None:
        raise MocapError("no generic armature chosen; pick one in the Model panel or add the sample rig")
    _ensure_roles(st)
    user = {r.name: r.bones for r in st.roles if keep_user and not r.auto and r.bones.strip()}
    # automatic resolution ignores a previously stored map so that "auto" really means automatic
    stored = arm.get("mocap_roles")
    if stored is not None:
        del arm["mocap_roles"]
    try:
        auto, _ = scene_io.resolve_roles(arm)
    finally:
        if stored is not None:
            arm["mocap_roles"] = stored
    for r in st.roles:
        if r.name in user:
            r.bones, r.auto = user[r.name], False
        elif r.name in auto:
            r.bones, r.auto = ", ".join(auto[r.name]), True
        else:
            r.bones, r.auto = "", False
    write_roles(scene)
    resolved = [r.name for r in st.roles if r.bones.strip()]
    return resolved, [r for r in ROLES if r not in resolved]


def set_role(scene, role, bones):
    """Map ``role`` to ``bones`` (str "a, b" or list); validated against the armature. Returns the list."""
    st = scene.mocap
    if role not in ROLES:
        raise MocapError(f"unknown bone role {role!r} (known: {', '.join(ROLES)})")
    arm = st.armature
    if arm is None:
        raise MocapError("no generic armature chosen; pick one in the Model panel")
    names = _bones_of(bones) if isinstance(bones, str) else [str(b) for b in bones]
    missing = [b for b in names if b not in arm.data.bones]
    if missing:
        raise MocapError(f"armature {arm.name} has no bone {missing[0]!r} (role {role})")
    _ensure_roles(st)
    for r in st.roles:
        if r.name == role:
            r.bones, r.auto = ", ".join(names), False
    write_roles(scene)
    return names


def write_roles(scene):
    """Store the valid part of ``Scene.mocap.roles`` on the armature as ``mocap_roles`` (JSON)."""
    st = scene.mocap
    arm = st.armature
    if arm is None:
        return {}
    roles = {}
    for r in st.roles:
        b = _bones_of(r.bones)
        if b and all(x in arm.data.bones for x in b):
            roles[r.name] = b
    txt = json.dumps(roles)
    if arm.get("mocap_roles") != txt:
        arm["mocap_roles"] = txt
    return roles


def role_status(scene):
    """List of ``(role, bones list, auto bool, ok bool)`` in :data:`ROLES` order (ok = all bones exist)."""
    st = scene.mocap
    arm = st.armature
    by = {r.name: r for r in st.roles}
    out = []
    for name in ROLES:
        r = by.get(name)
        bones = _bones_of(r.bones) if r is not None else []
        ok = bool(bones) and arm is not None and all(b in arm.data.bones for b in bones)
        out.append((name, bones, bool(r.auto) if r is not None else False, ok))
    return out
