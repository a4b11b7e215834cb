"""Panels of the Mocap sidebar tab: Model, Views, Landmarks (workflow order) and their UI lists."""
import bpy

from . import status

SPACE, REGION, CATEGORY = 'VIEW_3D', 'UI', "Mocap"
_STATE_ICON = {'PLACED': 'CHECKMARK', 'PREDICTED': 'QUESTION', 'MISSING': 'DOT'}


class _Base:
    bl_space_type = SPACE
    bl_region_type = REGION
    bl_category = CATEGORY


def draw_status(layout, summary, problems):
    """The panel's status line and one line per missing item."""
    col = layout.column(align=True)
    col.label(text=summary, icon='CHECKMARK' if not problems else 'INFO')
    for p in problems[:6]:
        col.label(text=p, icon='ERROR')
    if len(problems) > 6:
        col.label(text=f"... and {len(problems) - 6} more")


def op_button(layout, idname, text=None, icon='NONE', **props):
    """A button for ``idname`` if that operator is registered (others' steps may not be installed)."""
    if not status.operator_available(idname):
        return None
    op = layout.operator(idname, text=text, icon=icon) if text is not None else layout.operator(idname, icon=icon)
    for k, v in props.items():
        setattr(op, k, v)
    return op


# ---------------------------------------------------------------------- UI lists
class MOCAP_UL_roles(bpy.types.UIList):
    """Bone roles with their bones; red when a bone is missing."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        arm = data.armature
        bones = [b.strip() for b in item.bones.split(",") if b.strip()]
        ok = bool(bones) and arm is not None and all(b in arm.data.bones for b in bones)
        row = layout.row(align=True)
        row.label(text=item.name, icon='CHECKMARK' if ok else 'ERROR')
        sub = row.row(align=True)
        sub.alert = bool(bones) and not ok
        if arm is not None and len(bones) <= 1:
            sub.prop_search(item, "bones", arm.data, "bones", text="")
        else:
            sub.prop(item, "bones", text="")
        row.label(text="auto" if item.auto else "", icon='NONE')


class MOCAP_UL_views(bpy.types.UIList):
    """Views: name, landmarks placed, calibration state and error."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        p, q = status.view_counts(item)
        row = layout.row(align=True)
        row.prop(item, "name", text="", emboss=False, icon='CAMERA_DATA' if item.camera else 'ERROR')
        row.label(text=f"{p}" + (f"+{q}?" if q else ""))
        if item.calibrated:
            err = f"{item.reprojection_error_px:.1f} px" if item.reprojection_error_px >= 0 else ""
            row.label(text=err, icon='CHECKMARK')
        elif item.camera_given:
            row.label(text="given", icon='LOCKED')
        else:
            row.label(text="", icon='BLANK1')
        if item.clip is not None or item.frames_path:
            row.label(text="", icon='SEQUENCE')


class MOCAP_UL_landmarks(bpy.types.UIList):
    """The landmark vocabulary with its state in the active view and its mesh vertex."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        st = context.scene.mocap
        row = layout.row(align=True)
        row.label(text=item.name, icon=_STATE_ICON.get(item.state, 'DOT'))
        if item.state != 'MISSING':
            row.label(text=f"{item.x:.1f}, {item.y:.1f}")
        else:
            row.label(text="missing")
        vid = _mesh_landmark_cache(st.mesh).get(item.name)
        row.label(text=f"v{vid}" if vid is not None else "no vertex")

    def filter_items(self, context, data, propname):
        items = getattr(data, propname)
        flags = [self.bitflag_filter_item] * len(items)
        if self.filter_name:
            f = self.filter_name.lower()
            flags = [self.bitflag_filter_item if f in it.name.lower() else 0 for it in items]
        return flags, []


_cache = {"key": None, "val": {}}


def _mesh_landmark_cache(mesh_obj):
    raw = mesh_obj.get("mocap_landmarks") if mesh_obj is not None else None
    key = (mesh_obj.name if mesh_obj is not None else None, raw if isinstance(raw, str) else id(raw))
    if _cache["key"] != key:
        _cache["key"], _cache["val"] = key, status.mesh_landmarks(mesh_obj)
    return _cache["val"]


# ---------------------------------------------------------------------- panels
class MOCAP_PT_model(_Base, bpy.types.Panel):
    bl_label = "Model"
    bl_idname = "MOCAP_PT_model"
    bl_order = 0

    def draw(self, context):
        st = context.scene.mocap
        layout = self.layout
        draw_status(layout, *status.model_status(context.scene))
        col = layout.column(align=True)
        col.prop(st, "armature")
        col.prop(st, "mesh")
        row = layout.row(align=True)
        op_button(row, "mocap.pick_model", text="Use Selected / Detect", icon='ARMATURE_DATA')
        op_button(row, "mocap.add_sample_rig", icon='OUTLINER_OB_ARMATURE')
        if st.armature is not None:
            row = layout.row(align=True)
            row.label(text="Bone roles")
            op_button(row, "mocap.resolve_roles", text="Resolve", icon='FILE_REFRESH')
            layout.template_list("MOCAP_UL_roles", "", st, "roles", st, "active_role_index", rows=6)


class MOCAP_PT_views(_Base, bpy.types.Panel):
    bl_label = "Views"
    bl_idname = "MOCAP_PT_views"
    bl_order = 1

    def draw(self, context):
        st = context.scene.mocap
        layout = self.layout
        draw_status(layout, *status.views_status(context.scene))
        row = layout.row()
        row.template_list("MOCAP_UL_views", "", st, "views", st, "active_view_index", rows=4)
        col = row.column(align=True)
        op_button(col, "mocap.add_view", text="", icon='ADD')
        op_button(col, "mocap.remove_view", text="", icon='REMOVE')
        col.separator()
        op_button(col, "mocap.move_view", text="", icon='TRIA_UP', direction='UP')
        op_button(col, "mocap.move_view", text="", icon='TRIA_DOWN', direction='DOWN')
        row = layout.row(align=True)
        op_button(row, "mocap.import_capture", text="Import", icon='IMPORT')
        op_button(row, "mocap.export_capture", text="Export", icon='EXPORT')


class MOCAP_PT_view_details(_Base, bpy.types.Panel):
    bl_label = "Active View"
    bl_idname = "MOCAP_PT_view_details"
    bl_parent_id = "MOCAP_PT_views"

    @classmethod
    def poll(cls, context):
        st = context.scene.mocap
        return 0 <= st.active_view_index < len(st.views)

    def draw(self, context):
        st = context.scene.mocap
        v = st.views[st.active_view_index]
        layout = self.layout
        layout.use_property_split = True
        layout.prop(v, "camera")
        op_button(layout, "mocap.set_active_view", text="Look Through", icon='VIEW_CAMERA', view=v.name)
        layout.prop(v, "image_path")
        layout.label(text=f"{v.width} x {v.height} px" if v.width else "photo size unknown")
        layout.prop(v, "mask_path")
        layout.prop(v, "focal_mode")
        if v.focal_mode == 'MM':
            layout.prop(v, "focal_mm")
            layout.prop(v, "sensor_width_mm")
        elif v.focal_mode == 'PX':
            layout.prop(v, "focal_px")
        layout.prop(v, "use_principal_point")
        if v.use_principal_point:
            layout.prop(v, "principal_point")
        op_button(layout, "mocap.update_view_camera", icon='CAMERA_DATA', view=v.name)
        box = layout.box()
        box.label(text="Video (tracking)", icon='SEQUENCE')
        box.prop(v, "clip")
        box.prop(v, "frames_path")
        box.prop(v, "time_offset_s")
        box.prop(v, "video_fps")
        box.prop(v, "video_scale")
        op_button(box, "mocap.attach_video", icon='FILE_MOVIE', view=v.name)
        if v.calibrated:
            layout.label(text=f"calibrated, {v.reprojection_error_px:.2f} px", icon='CHECKMARK')


class MOCAP_PT_landmarks(_Base, bpy.types.Panel):
    bl_label = "Landmarks"
    bl_idname = "MOCAP_PT_landmarks"
    bl_order = 2

    def draw(self, context):
        st = context.scene.mocap
        layout = self.layout
        draw_status(layout, *status.landmarks_status(context.scene))
        if not (0 <= st.active_view_index < len(st.views)):
            layout.label(text="add a view to place landmarks")
            return
        v = st.views[st.active_view_index]
        p, q = status.view_counts(v)
        layout.label(text=f"{v.name}: {p}/{len(v.landmarks)} placed" + (f", {q} predicted" if q else ""))
        layout.template_list("MOCAP_UL_landmarks", "", v, "landmarks", st, "active_landmark_index", rows=8)
        row = layout.row(align=True)
        op_button(row, "mocap.place_landmark", text="Place", icon='RESTRICT_SELECT_OFF')
        op_button(row, "mocap.clear_landmark", text="Remove", icon='X', view=v.name)
        row = layout.row(align=True)
        op_button(row, "mocap.predict_landmarks", text="Predict Missing", icon='VIEWZOOM')
        op_button(row, "mocap.confirm_landmarks", text="Confirm All", icon='CHECKMARK', view=v.name, all=True)
        op_button(layout, "mocap.assign_landmark_vertex", icon='VERTEXSEL')
        op_button(layout, "mocap.import_clip_tracks", icon='TRACKER', view=v.name)
        row = layout.row(align=True)
        row.prop(st, "overlay_show")
        row.prop(st, "overlay_point_size")


classes = (MOCAP_UL_roles, MOCAP_UL_views, MOCAP_UL_landmarks, MOCAP_PT_model, MOCAP_PT_views,
           MOCAP_PT_view_details, MOCAP_PT_landmarks)
