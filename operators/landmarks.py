"""Operators: landmarks step (vertex assignment on the generic mesh, 2D placement, prediction, clips)."""
import bpy
from bpy.props import BoolProperty, FloatVectorProperty, IntProperty, StringProperty

from ..mocap_addon.blender import views_io
from ..mocap_addon.errors import MocapError
from ..mocap_addon.rig import LANDMARKS
from ..mocap_addon.viewcoords import inside_image, nearest, pixel_to_region, region_to_pixel
from .views import _Guard, _view_name_arg

PICK_RADIUS_PX = 12.0


def _undo_push(message):
    """One undo step per click/drag/delete inside the modal operator (no-op without a window)."""
    try:
        bpy.ops.ed.undo_push(message=message)
    except RuntimeError:
        pass


def _landmark_arg(op, context, view=None):
    """The landmark named by ``op.landmark`` or the active one."""
    st = context.scene.mocap
    if op.landmark:
        if op.landmark not in LANDMARKS and (view is None or op.landmark not in views_io.landmark_names(view)):
            raise MocapError(f"unknown landmark name {op.landmark!r} (known: {', '.join(LANDMARKS)})")
        return op.landmark
    names = views_io.landmark_names(view) if view is not None and len(view.landmarks) else list(LANDMARKS)
    if 0 <= st.active_landmark_index < len(names):
        return names[st.active_landmark_index]
    raise MocapError("no landmark selected")


def _generic_mesh(context):
    st = context.scene.mocap
    obj = st.mesh
    if obj is None and context.active_object is not None and context.active_object.type == 'MESH':
        obj = context.active_object
    if obj is None:
        raise MocapError("no generic mesh: pick the mesh in the Model panel")
    return obj


def _selected_vertex(obj):
    """Index of the active (or the only) selected vertex of a mesh in Edit Mode."""
    import bmesh

    bm = bmesh.from_edit_mesh(obj.data)
    act = bm.select_history.active
    if isinstance(act, bmesh.types.BMVert):
        return act.index
    sel = [v.index for v in bm.verts if v.select]
    if len(sel) != 1:
        raise MocapError(f"select exactly one vertex of {obj.name} ({len(sel)} selected)")
    return sel[0]


class MOCAP_OT_assign_landmark_vertex(_Guard, bpy.types.Operator):
    bl_idname = "mocap.assign_landmark_vertex"
    bl_label = "Assign Selected Vertex"
    bl_description = "Use the selected vertex of the generic mesh (Edit Mode) as the active landmark"
    bl_options = {'REGISTER', 'UNDO'}

    landmark: StringProperty(name="Landmark", description="Landmark name (default: the active one)")
    vertex: IntProperty(name="Vertex", default=-1, description="Vertex index (default: the selected vertex)")

    @classmethod
    def poll(cls, context):
        return context.scene.mocap.mesh is not None or (
            context.active_object is not None and context.active_object.type == 'MESH')

    def run(self, context):
        obj = _generic_mesh(context)
        name = _landmark_arg(self, context)
        idx = self.vertex
        if idx < 0:
            if obj.mode != 'EDIT':
                raise MocapError(f"enter Edit Mode on {obj.name} and select one vertex (or pass vertex=)")
            idx = _selected_vertex(obj)
        views_io.merge_mesh_landmarks(obj, {name: idx})
        views_io.record_model_landmark(context.scene, name, idx)
        return f"landmark {name} = vertex {idx} of {obj.name}"


class MOCAP_OT_place_landmark(_Guard, bpy.types.Operator):
    bl_idname = "mocap.place_landmark"
    bl_label = "Place Landmarks"
    bl_description = ("Click on the photo in a camera view to place the active landmark and go to the next "
                      "missing one; drag a point to move it, Delete removes, Esc leaves")
    bl_options = {'REGISTER', 'UNDO'}

    view: StringProperty(name="View", description="View name (default: the view of the scene camera / active)")
    landmark: StringProperty(name="Landmark", description="Landmark name (default: the active one)")
    pixel: FloatVectorProperty(name="Pixel", size=2, description="Photo pixel, OpenCV convention",
                               options={'SKIP_SAVE'})

    @classmethod
    def poll(cls, context):
        return len(context.scene.mocap.views) > 0

    # ---------------------------------------------------------------- headless path
    def run(self, context):
        if not self.properties.is_property_set("pixel", ghost=False):
            raise MocapError("place_landmark: give pixel=(x, y) (photo pixels), or click in a camera view")
        view = _view_name_arg(self, context)
        name = _landmark_arg(self, context, view)
        views_io.set_landmark(view, name, tuple(self.pixel))
        return f"view {view.name}: {name} at ({self.pixel[0]:.1f}, {self.pixel[1]:.1f})"

    # ---------------------------------------------------------------- interactive path
    def invoke(self, context, event):
        if self.properties.is_property_set("pixel", ghost=False):
            return self.execute(context)
        area = context.area
        region = next((r for r in area.regions if r.type == 'WINDOW'), None) if area is not None else None
        rv3d = getattr(area.spaces.active, "region_3d", None) if area is not None and area.type == 'VIEW_3D' else None
        if region is None or rv3d is None or rv3d.view_perspective != 'CAMERA':
            self.report({'ERROR'}, "look through a view's camera first (Numpad 0 or 'Look Through View')")
            return {'CANCELLED'}
        # the sidebar button runs this in the UI region: events are mapped to the main region below
        self._region, self._rv3d = region, rv3d
        st = context.scene.mocap
        self._view = None
        for v in st.views:
            if v.camera is not None and v.camera == context.scene.camera:
                self._view = v
        if self._view is None:
            self.report({'ERROR'}, f"the scene camera {getattr(context.scene.camera, 'name', None)} is not a view")
            return {'CANCELLED'}
        st.active_view_index = list(st.views).index(self._view)
        self._drag = None
        self._status(context)
        context.window_manager.modal_handler_add(self)
        return {'RUNNING_MODAL'}

    def _status(self, context):
        v = self._view
        st = context.scene.mocap
        name = v.landmarks[st.active_landmark_index].name if 0 <= st.active_landmark_index < len(v.landmarks) else ""
        n = sum(lm.state == 'PLACED' for lm in v.landmarks)
        context.area.header_text_set(f"View {v.name}: click to place {name} ({n}/{len(v.landmarks)} placed) — "
                                     f"drag to move, Del removes, Esc leaves")

    def _mouse(self, event):
        """Cursor in the main 3D View region's coordinates, or None outside that region."""
        r = self._region
        x, y = event.mouse_x - r.x, event.mouse_y - r.y
        return (x, y) if 0 <= x < r.width and 0 <= y < r.height else None

    def _pixel(self, context, event):
        """(photo pixel (2,), camera frame) under the cursor, or (None, None)."""
        m = self._mouse(event)
        frame = views_io.camera_frame_in_region(context.scene, self._view.camera, self._region, self._rv3d)
        if frame is None or m is None:
            return None, None
        size = views_io.view_size(self._view)
        return region_to_pixel(m, frame, size), frame

    def _hit(self, frame, event):
        """Index of the landmark (placed or predicted) under the cursor, or -1."""
        v = self._view
        idx = [i for i, lm in enumerate(v.landmarks) if lm.state != 'MISSING']
        m = self._mouse(event)
        if not idx or m is None:
            return -1
        pts = pixel_to_region([(v.landmarks[i].x, v.landmarks[i].y) for i in idx], frame, views_io.view_size(v))
        k = nearest(pts, m, PICK_RADIUS_PX)
        return idx[k] if k >= 0 else -1

    def _finish(self, context):
        context.area.header_text_set(None)
        context.area.tag_redraw()

    def modal(self, context, event):
        st = context.scene.mocap
        v = self._view
        if context.area is None:
            return {'CANCELLED'}
        if event.type in {'ESC', 'RIGHTMOUSE'} and event.value == 'PRESS':
            self._finish(context)
            return {'FINISHED'}
        if event.type == 'MOUSEMOVE' and self._drag is not None:
            px, _ = self._pixel(context, event)
            if px is not None and inside_image(px, views_io.view_size(v)):
                lm = v.landmarks[self._drag]
                lm.x, lm.y = float(px[0]), float(px[1])
                lm.state = 'PLACED'
                context.area.tag_redraw()
            return {'RUNNING_MODAL'}
        if event.type == 'LEFTMOUSE':
            px, frame = self._pixel(context, event)
            if px is None:
                return {'PASS_THROUGH'}
            if event.value == 'PRESS':
                hit = self._hit(frame, event)
                if hit >= 0:
                    self._drag = hit
                    st.active_landmark_index = hit
                    return {'RUNNING_MODAL'}
                if not inside_image(px, views_io.view_size(v)):
                    return {'PASS_THROUGH'}
                i = st.active_landmark_index
                if 0 <= i < len(v.landmarks):
                    views_io.set_landmark(v, v.landmarks[i].name, px)
                    st.active_landmark_index = views_io.next_missing(v, i)
                    _undo_push("Place landmark")
                self._status(context)
                context.area.tag_redraw()
                return {'RUNNING_MODAL'}
            if event.value == 'RELEASE' and self._drag is not None:
                self._drag = None
                _undo_push("Move landmark")
                self._status(context)
                return {'RUNNING_MODAL'}
        if event.type in {'DEL', 'X', 'BACK_SPACE'} and event.value == 'PRESS':
            _, frame = self._pixel(context, event)
            if frame is None:
                return {'PASS_THROUGH'}
            hit = self._hit(frame, event)
            i = hit if hit >= 0 else st.active_landmark_index
            if 0 <= i < len(v.landmarks):
                views_io.clear_landmark(v, v.landmarks[i].name)
                st.active_landmark_index = i
                _undo_push("Remove landmark")
            self._status(context)
            context.area.tag_redraw()
            return {'RUNNING_MODAL'}
        return {'PASS_THROUGH'}


class MOCAP_OT_clear_landmark(_Guard, bpy.types.Operator):
    bl_idname = "mocap.clear_landmark"
    bl_label = "Remove Landmark"
    bl_description = "Mark a landmark as missing in a view"
    bl_options = {'REGISTER', 'UNDO'}

    view: StringProperty(name="View")
    landmark: StringProperty(name="Landmark")

    @classmethod
    def poll(cls, context):
        return len(context.scene.mocap.views) > 0

    def run(self, context):
        view = _view_name_arg(self, context)
        name = _landmark_arg(self, context, view)
        views_io.clear_landmark(view, name)
        return f"view {view.name}: {name} removed"


class MOCAP_OT_confirm_landmarks(_Guard, bpy.types.Operator):
    bl_idname = "mocap.confirm_landmarks"
    bl_label = "Confirm Predicted"
    bl_description = "Accept predicted landmarks as placed (the active one, or all in the view)"
    bl_options = {'REGISTER', 'UNDO'}

    view: StringProperty(name="View")
    landmark: StringProperty(name="Landmark")
    all: BoolProperty(name="All in view", default=False)

    @classmethod
    def poll(cls, context):
        return len(context.scene.mocap.views) > 0

    def run(self, context):
        view = _view_name_arg(self, context)
        names = [lm.name for lm in view.landmarks if lm.state == 'PREDICTED'] if self.all else \
            [_landmark_arg(self, context, view)]
        n = 0
        for lm in view.landmarks:
            if lm.name in names and lm.state == 'PREDICTED':
                lm.state = 'PLACED'
                n += 1
        return f"view {view.name}: {n} landmark(s) confirmed"


class MOCAP_OT_predict_landmarks(_Guard, bpy.types.Operator):
    bl_idname = "mocap.predict_landmarks"
    bl_label = "Predict Missing"
    bl_description = "Project the reconstructed 3D landmarks into the calibrated views where they are missing"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return len(context.scene.mocap.points3d) > 0

    def run(self, context):
        out = views_io.predict_missing(context.scene)
        total = sum(out.values())
        return f"predicted {total} landmark(s): " + ", ".join(f"{k} {v}" for k, v in out.items())


class MOCAP_OT_import_clip_tracks(_Guard, bpy.types.Operator):
    bl_idname = "mocap.import_clip_tracks"
    bl_label = "Import Clip Tracks"
    bl_description = "Use Movie Clip Editor tracks named like landmarks as this view's landmarks"
    bl_options = {'REGISTER', 'UNDO'}

    view: StringProperty(name="View")
    clip: StringProperty(name="Clip", description="Movie Clip name (default: the view's video)")
    frame: IntProperty(name="Frame", default=-1, description="Clip frame (default: the clip's first frame)")

    @classmethod
    def poll(cls, context):
        return len(context.scene.mocap.views) > 0

    def run(self, context):
        view = _view_name_arg(self, context)
        clip = None
        if self.clip:
            clip = bpy.data.movieclips.get(self.clip)
            if clip is None:
                raise MocapError(f"no Movie Clip named {self.clip!r}")
        names, skipped = views_io.import_clip_tracks(view, clip, None if self.frame < 0 else self.frame)
        msg = f"view {view.name}: {len(names)} landmark(s) from tracks"
        if skipped:
            msg += f" (ignored: {', '.join(skipped)})"
        return msg


classes = (MOCAP_OT_assign_landmark_vertex, MOCAP_OT_place_landmark, MOCAP_OT_clear_landmark,
           MOCAP_OT_confirm_landmarks, MOCAP_OT_predict_landmarks, MOCAP_OT_import_clip_tracks)
