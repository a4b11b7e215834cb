"""Status lines for the Mocap panels: what is done, what is missing (plain functions, tested).

Each ``*_status(scene)`` returns ``(summary str, problems list[str])``; a panel shows the summary
and one line per problem.  Nothing here changes the scene.
"""
import json

from ..mocap_addon.rig import LANDMARKS, ROLES

try:
    from ..mocap_addon.calibrate import MIN_LANDMARKS
except ImportError:  # calibration not in this build yet
    MIN_LANDMARKS = 6

ARM_ROLES = ("upper_arm_l", "forearm_l", "hand_l", "upper_arm_r", "forearm_r", "hand_r")


def operator_available(idname):
    """True when ``mocap.xyz`` is registered (buttons of steps not yet installed are hidden)."""
    import bpy

    mod, _, name = idname.partition(".")
    return hasattr(bpy.types, f"{mod.upper()}_OT_{name}")


def mesh_landmarks(mesh_obj):
    """dict name -> vertex index from the mesh's ``mocap_landmarks`` (JSON string or dict)."""
    if mesh_obj is None:
        return {}
    raw = mesh_obj.get("mocap_landmarks")
    if raw is None:
        return {}
    try:
        d = json.loads(raw) if isinstance(raw, str) else dict(raw)
    except (TypeError, ValueError):
        return {}
    return {str(k): int(v) for k, v in d.items()}


def model_status(scene):
    st = scene.mocap
    problems = []
    if st.armature is None or st.mesh is None:
        return "no generic model", ["pick an armature and its mesh, or add the sample rig"]
    mapped = {r.name for r in st.roles if r.bones.strip()}
    bones = st.armature.data.bones
    bad = [r.name for r in st.roles if r.bones.strip()
           and not all(b.strip() in bones for b in r.bones.split(",") if b.strip())]
    missing_arm = [r for r in ARM_ROLES if r not in mapped]
    if missing_arm:
        problems.append("arm roles not mapped: " + ", ".join(missing_arm))
    if bad:
        problems.append("roles naming bones that do not exist: " + ", ".join(bad))
    lms = mesh_landmarks(st.mesh)
    if not lms:
        problems.append(f"no landmark vertices on {st.mesh.name}: assign them in the Landmarks panel")
    summary = (f"{len(mapped)}/{len(ROLES)} roles, {len([n for n in LANDMARKS if n in lms])}/{len(LANDMARKS)} "
               f"landmark vertices")
    return summary, problems


def view_counts(view):
    """(placed, predicted) landmark counts of a view."""
    p = sum(lm.state == 'PLACED' for lm in view.landmarks)
    q = sum(lm.state == 'PREDICTED' for lm in view.landmarks)
    return p, q


def shared_counts(scene):
    """dict view name -> number of its placed landmarks also placed in at least one other view."""
    placed = {v.name: {lm.name for lm in v.landmarks if lm.state == 'PLACED'} for v in scene.mocap.views}
    out = {}
    for name, s in placed.items():
        others = set().union(*[o for n, o in placed.items() if n != name]) if len(placed) > 1 else set()
        out[name] = len(s & others)
    return out


def views_status(scene):
    st = scene.mocap
    n = len(st.views)
    if n == 0:
        return "no views", ["add a view from a photo (or import a capture.json)"]
    cal = [v for v in st.views if v.calibrated]
    errs = [v.reprojection_error_px for v in cal if v.reprojection_error_px >= 0]
    summary = f"{len(cal)}/{n} views calibrated"
    if errs:
        summary += f", {sum(errs) / len(errs):.1f} px"
    problems = []
    if n < 2:
        problems.append("calibration needs at least 2 views")
    for v in st.views:
        if v.camera is None:
            problems.append(f"view {v.name} has no camera")
        if not v.image_path:
            problems.append(f"view {v.name} has no photo")
    return summary, problems


def landmarks_status(scene):
    st = scene.mocap
    if not st.views:
        return "no views", []
    shared = shared_counts(scene)
    problems = []
    for v in st.views:
        if shared[v.name] < MIN_LANDMARKS:
            problems.append(f"view {v.name} has {shared[v.name]} landmarks seen in another view; "
                            f"calibration needs at least {MIN_LANDMARKS}")
    lms = mesh_landmarks(st.mesh)
    if st.mesh is not None:
        used = {lm.name for v in st.views for lm in v.landmarks if lm.state == 'PLACED'}
        nov = sorted(used - set(lms), key=LANDMARKS.index)
        if nov:
            problems.append("placed but no vertex on the mesh: " + ", ".join(nov))
    total_p = sum(view_counts(v)[0] for v in st.views)
    total_q = sum(view_counts(v)[1] for v in st.views)
    summary = f"{total_p} placed in {len(st.views)} views"
    if total_q:
        summary += f", {total_q} predicted (confirm or move)"
    return summary, problems


def build_status(scene):
    st = scene.mocap
    problems = []
    if st.armature is None or st.mesh is None:
        problems.append("choose the generic model first")
    problems += landmarks_status(scene)[1]
    if len(st.views) < 2:
        problems.append("needs at least 2 views")
    if st.intermediate_armature is not None:
        summary = f"intermediate model: {st.intermediate_armature.name}"
        if st.calibration_error_px >= 0:
            summary += f" ({st.calibration_error_px:.2f} px)"
    else:
        summary = "not built"
    if st.focal_estimated:
        summary += "; focal length estimated"
    return summary, problems


def silhouettes_status(scene):
    st = scene.mocap
    n = len(st.views)
    masks = sum(bool(v.mask_path) for v in st.views)
    problems = []
    if st.intermediate_armature is None:
        problems.append("build the intermediate model first")
    if st.silhouette_source == 'MASKS' and masks < n:
        problems.append(f"{n - masks} view(s) without a mask (or use automatic segmentation)")
    summary = f"masks {masks}/{n}"
    if st.subject_armature is not None:
        summary = f"subject model: {st.subject_armature.name}; " + summary
    return summary, problems


def track_status(scene):
    st = scene.mocap
    vids = [v for v in st.views if v.clip is not None or v.frames_path]
    problems = []
    if st.subject_armature is None and st.intermediate_armature is None:
        problems.append("build the subject model first")
    if not vids:
        problems.append("attach a video to at least one calibrated view")
    for v in vids:
        if not v.calibrated and not v.camera_given:
            problems.append(f"view {v.name} has a video but is not calibrated")
    if not (st.track_arm_l or st.track_arm_r):
        problems.append("choose at least one arm to track")
    arm = st.subject_armature
    keyed = arm is not None and arm.animation_data is not None and arm.animation_data.action is not None
    summary = f"{len(vids)} view(s) with video" + ("; keyframes written" if keyed else "")
    return summary, problems


def export_status(scene):
    st = scene.mocap
    arm = st.subject_armature
    if arm is None or arm.animation_data is None or arm.animation_data.action is None:
        return "nothing tracked yet", ["track a take first"]
    r = arm.animation_data.action.frame_range
    return f"{arm.name}: frames {int(r[0])}-{int(r[1])}", []
