"""Scene.mocap property tree (MOCAP_PG_*): everything the Mocap panels show and the operators read.

Property names (stable; other operators read them — keep backward compatible)::

    scene.mocap : MOCAP_PG_state
      # Model (generic rig, ARCHITECTURE.md section 5)
      .armature            Object (ARMATURE) — the user's generic rig (never modified in place)
      .mesh                Object (MESH) — the mesh it deforms; landmark vertices live in its custom
                           property ``mocap_landmarks`` (JSON string or dict: name -> vertex index)
      .roles[]             MOCAP_PG_role: .name (role, e.g. "upper_arm_l"), .bones (comma-separated
                           ordered bone names, "" = unmapped), .auto (True if resolved automatically).
                           Every edit is mirrored to the armature's ``mocap_roles`` ID property (JSON
                           role -> [bones]) that ``scene_io.resolve_roles`` / ``rig_from_objects`` read.
      .active_role_index   int
      # Views (one per photo / physical camera)
      .views[]             MOCAP_PG_view (see below)
      .active_view_index   int
      .active_landmark_index  int, index into every view's .landmarks (all views hold the same names
                           in the same order: the vocabulary, ARCHITECTURE.md section 4)
      # Reconstruction (written by the build operator, read by predict / overlay)
      .points3d[]          MOCAP_PG_point3d: .name (landmark), .co (3 floats, world metres),
                           .error_px (mean reprojection error of that landmark, px, -1 unknown)
      .calibration_error_px  float, mean reprojection error over all views (-1 = not calibrated)
      .focal_estimated     bool, at least one focal length was estimated rather than given
      .intermediate_armature / .intermediate_mesh / .subject_armature / .subject_mesh : Object
                           results of build (chapter 4) and refine (chapter 6), None before
      # Settings shown in the panels
      .subject_height_m    float (0 = unknown)
      .estimate_focal      bool, estimate focal lengths where none is given
      .bundle_adjust       bool, final bundle adjustment
      .stance_fit          bool, pose the generic rig like the subject before the warp
      .silhouette_source   enum 'MASKS' (view mask images) | 'AUTO' (automatic segmentation)
      .refine_iterations   int
      .frame_start / .frame_end  int, tracked frame range (0/0 = scene range)
      .track_arm_l / .track_arm_r  bool
      .initial_pose        enum 'PREPOSE' | 'SCENE'
      .apply_to_generic    bool, also key the user's generic rig
      .export_format       enum 'BVH' | 'FBX'
      .output_dir          str (dir path, default "//mocap_out")
      .overlay_show        bool, draw the viewport overlay
      .overlay_point_size  float, px
      .last_report         str, one-line summary of the last operator run

    view : MOCAP_PG_view
      .name                str, the view name (kept equal to the camera's ``mocap_view`` ID prop)
      .camera              Object (CAMERA) — carries ``mocap_view``, ``mocap_size`` (R's bridge)
      .image_path / .mask_path   str file paths ("//" relative paths allowed)
      .width / .height     int, photo size in pixels (0 = unknown)
      .focal_mode          enum 'ESTIMATE' | 'MM' | 'PX'; .focal_mm, .sensor_width_mm, .focal_px
      .use_principal_point bool; .principal_point (2 floats, OpenCV px)
      .dist                5 floats [k1, k2, p1, p2, k3]
      .camera_given        bool: the camera object's pose/intrinsics were given (capture "camera")
      .clip                MovieClip — the view's video for tracking; .frames_path (image pattern
                           alternative); .time_offset_s, .video_fps (0 = scene), .video_scale (0 = auto)
      .calibrated          bool; .reprojection_error_px float (-1 = unknown)
      .landmarks[]         MOCAP_PG_landmark: .name, .x, .y (OpenCV pixels of the photo),
                           .state enum 'MISSING' | 'PLACED' | 'PREDICTED', .error_px (-1 unknown)
      .extra               str, JSON kept from an imported capture (exact values, inline camera) so
                           export reproduces it; internal.

Helpers: :func:`ensure_roles`, :func:`ensure_landmarks`, :func:`active_view`, :func:`view_by_name`,
:func:`landmark_entry`, :func:`role_bones`.  Writers for other steps live in the bridge:
``views_io.store_calibration(scene, cams, points, view_errors, landmark_errors, focal_estimated)``
(build -> cameras, ``calibrated``, errors, ``points3d``), ``views_io.set_points3d``,
``views_io.scene_to_capture(scene) -> jobs.Capture`` (the scene's views/landmarks as plain data),
``model_io.pick_model / refresh_roles / set_role``.
"""
import bpy

from .mocap_addon.rig import LANDMARKS, ROLES

# Blender >= 4.5 warns about "//" paths unless a path property says it supports them.
_REL = {'PATH_SUPPORTS_BLEND_RELATIVE'} if bpy.app.version >= (4, 5, 0) else set()

_STATES = (('MISSING', "Missing", "Not placed in this view"),
           ('PLACED', "Placed", "Placed by the user"),
           ('PREDICTED', "Predicted", "Projected from the 3D reconstruction; confirm or move it"))


def _poll_camera(self, obj):
    return obj.type == 'CAMERA'


def _poll_armature(self, obj):
    return obj.type == 'ARMATURE'


def _poll_mesh(self, obj):
    return obj.type == 'MESH'


class MOCAP_PG_landmark(bpy.types.PropertyGroup):
    """One landmark in one view (``name`` = vocabulary name)."""

    x: bpy.props.FloatProperty(name="x", description="Pixel column (OpenCV: centre of the left pixel = 0)")
    y: bpy.props.FloatProperty(name="y", description="Pixel row (OpenCV: centre of the top pixel = 0, down)")
    state: bpy.props.EnumProperty(name="State", items=_STATES, default='MISSING')
    error_px: bpy.props.FloatProperty(name="Error", default=-1.0, description="Reprojection error, px")


def _view_name_update(self, context):
    """Keep view names unique (``cam1.001`` like Blender) and the camera's ``mocap_view`` in sync."""
    scene = self.id_data
    others = [v.name for v in scene.mocap.views if v.as_pointer() != self.as_pointer()] \
        if isinstance(scene, bpy.types.Scene) else []
    if self.name in others:
        k = 1
        while f"{self.name}.{k:03d}" in others:
            k += 1
        self.name = f"{self.name}.{k:03d}"  # re-enters this callback once, with a free name
        return
    cam = self.camera
    if cam is not None and cam.get("mocap_view") != self.name:
        cam["mocap_view"] = self.name


class MOCAP_PG_view(bpy.types.PropertyGroup):
    """A photo / physical camera and its landmarks."""

    name: bpy.props.StringProperty(name="Name", update=_view_name_update)
    camera: bpy.props.PointerProperty(name="Camera", type=bpy.types.Object, poll=_poll_camera)
    image_path: bpy.props.StringProperty(name="Photo", subtype='FILE_PATH', options=_REL)
    mask_path: bpy.props.StringProperty(name="Mask", subtype='FILE_PATH', options=_REL,
                                        description="Silhouette mask image (white = subject), optional")
    width: bpy.props.IntProperty(name="Width", min=0)
    height: bpy.props.IntProperty(name="Height", min=0)
    focal_mode: bpy.props.EnumProperty(name="Focal length", items=(
        ('ESTIMATE', "Estimate", "Estimate the focal length during calibration (reliable for wide angles)"),
        ('MM', "mm", "Focal length in mm and sensor width in mm"),
        ('PX', "px", "Focal length in pixels")), default='ESTIMATE')
    focal_mm: bpy.props.FloatProperty(name="Focal (mm)", default=50.0, min=0.1)
    sensor_width_mm: bpy.props.FloatProperty(name="Sensor width (mm)", default=36.0, min=0.1)
    focal_px: bpy.props.FloatProperty(name="Focal (px)", default=1000.0, min=0.1)
    use_principal_point: bpy.props.BoolProperty(name="Principal point", default=False)
    principal_point: bpy.props.FloatVectorProperty(name="Principal point", size=2)
    dist: bpy.props.FloatVectorProperty(name="Distortion", size=5, description="OpenCV k1 k2 p1 p2 k3")
    camera_given: bpy.props.BoolProperty(name="Camera given", default=False,
                                         description="The camera was given (not solved): fixes or initialises it")
    clip: bpy.props.PointerProperty(name="Video", type=bpy.types.MovieClip)
    frames_path: bpy.props.StringProperty(name="Frames", subtype='FILE_PATH', options=_REL,
                                          description="Numbered image pattern, e.g. //cam1/frame_%04d.png")
    time_offset_s: bpy.props.FloatProperty(name="Time offset (s)", description="This video's clock minus the take's")
    video_fps: bpy.props.FloatProperty(name="Video fps", min=0.0, description="0 = scene fps")
    video_scale: bpy.props.FloatProperty(name="Video scale", min=0.0,
                                         description="Video pixels per photo pixel (0 = from the sizes)")
    calibrated: bpy.props.BoolProperty(name="Calibrated", default=False)
    reprojection_error_px: bpy.props.FloatProperty(name="Reprojection error (px)", default=-1.0)
    landmarks: bpy.props.CollectionProperty(type=MOCAP_PG_landmark)
    extra: bpy.props.StringProperty(options={'HIDDEN'})


def _role_update(self, context):
    """A user edit makes the entry manual and stores the map on the armature (``mocap_roles``)."""
    self.auto = False
    scene = self.id_data
    if isinstance(scene, bpy.types.Scene):
        from .mocap_addon.blender import model_io
        model_io.write_roles(scene)


class MOCAP_PG_role(bpy.types.PropertyGroup):
    """Bone role -> ordered bone names of the generic armature."""

    bones: bpy.props.StringProperty(name="Bones", description="Bone name(s), comma-separated, in order",
                                    update=_role_update)
    auto: bpy.props.BoolProperty(name="Automatic", default=False)


class MOCAP_PG_point3d(bpy.types.PropertyGroup):
    """A reconstructed 3D landmark (world metres)."""

    co: bpy.props.FloatVectorProperty(name="Location", size=3, subtype='TRANSLATION')
    error_px: bpy.props.FloatProperty(name="Error (px)", default=-1.0)


class MOCAP_PG_state(bpy.types.PropertyGroup):
    """Per-scene Markerless Mocap state."""

    armature: bpy.props.PointerProperty(name="Armature", type=bpy.types.Object, poll=_poll_armature,
                                        description="The generic rig (kept untouched)")
    mesh: bpy.props.PointerProperty(name="Mesh", type=bpy.types.Object, poll=_poll_mesh,
                                    description="The mesh deformed by the generic rig")
    roles: bpy.props.CollectionProperty(type=MOCAP_PG_role)
    active_role_index: bpy.props.IntProperty()

    views: bpy.props.CollectionProperty(type=MOCAP_PG_view)
    active_view_index: bpy.props.IntProperty(name="Active view")
    active_landmark_index: bpy.props.IntProperty(name="Active landmark")

    points3d: bpy.props.CollectionProperty(type=MOCAP_PG_point3d)
    calibration_error_px: bpy.props.FloatProperty(name="Calibration error (px)", default=-1.0)
    focal_estimated: bpy.props.BoolProperty(default=False)
    intermediate_armature: bpy.props.PointerProperty(type=bpy.types.Object, poll=_poll_armature)
    intermediate_mesh: bpy.props.PointerProperty(type=bpy.types.Object, poll=_poll_mesh)
    subject_armature: bpy.props.PointerProperty(type=bpy.types.Object, poll=_poll_armature)
    subject_mesh: bpy.props.PointerProperty(type=bpy.types.Object, poll=_poll_mesh)

    subject_height_m: bpy.props.FloatProperty(name="Subject height (m)", default=0.0, min=0.0, max=3.0,
                                              description="Known body height; 0 = unknown (scale from the model)")
    estimate_focal: bpy.props.BoolProperty(name="Estimate focal lengths", default=True)
    bundle_adjust: bpy.props.BoolProperty(name="Bundle adjustment", default=True)
    stance_fit: bpy.props.BoolProperty(name="Fit stance", default=True,
                                       description="Pose the generic rig like the subject before the warp")
    silhouette_source: bpy.props.EnumProperty(name="Silhouettes", items=(
        ('MASKS', "Masks", "Use each view's mask image"),
        ('AUTO', "Automatic", "Segment the subject automatically")), default='MASKS')
    refine_iterations: bpy.props.IntProperty(name="Iterations", default=3, min=1, max=50)
    frame_start: bpy.props.IntProperty(name="Start", default=0, min=0, description="0 = scene start")
    frame_end: bpy.props.IntProperty(name="End", default=0, min=0, description="0 = scene end")
    track_arm_l: bpy.props.BoolProperty(name="Left arm", default=True)
    track_arm_r: bpy.props.BoolProperty(name="Right arm", default=True)
    initial_pose: bpy.props.EnumProperty(name="Start pose", items=(
        ('PREPOSE', "Pre-position", "Fit to the landmarks of the first frame"),
        ('SCENE', "Scene", "Use the rig's pose at the start frame")), default='PREPOSE')
    apply_to_generic: bpy.props.BoolProperty(name="Also key the generic rig", default=False)
    export_format: bpy.props.EnumProperty(name="Format", items=(('BVH', "BVH", ""), ('FBX', "FBX", "")),
                                          default='BVH')
    output_dir: bpy.props.StringProperty(name="Output folder", subtype='DIR_PATH', default="//mocap_out",
                                          options=_REL)
    overlay_show: bpy.props.BoolProperty(name="Overlay", default=True,
                                         description="Draw landmarks and reprojections in camera views")
    overlay_point_size: bpy.props.FloatProperty(name="Point size", default=8.0, min=2.0, max=40.0)
    last_report: bpy.props.StringProperty(name="Last report")
    extra: bpy.props.StringProperty(options={'HIDDEN'})


# ---------------------------------------------------------------------- helpers
def ensure_landmarks(view, vocabulary=LANDMARKS):
    """Give ``view.landmarks`` one entry per vocabulary name, in vocabulary order (idempotent)."""
    from .mocap_addon.blender.views_io import ensure_landmarks as _ensure
    _ensure(view, vocabulary)


def ensure_roles(state, roles=ROLES):
    """Give ``state.roles`` one entry per bone role (idempotent)."""
    have = {r.name for r in state.roles}
    for name in roles:
        if name not in have:
            state.roles.add().name = name


def role_bones(state):
    """dict role -> list of bone names (mapped roles only)."""
    return {r.name: [b.strip() for b in r.bones.split(",") if b.strip()] for r in state.roles if r.bones.strip()}


def active_view(state):
    """The active MOCAP_PG_view or None."""
    if 0 <= state.active_view_index < len(state.views):
        return state.views[state.active_view_index]
    return None


def view_by_name(state, name):
    for v in state.views:
        if v.name == name:
            return v
    return None


def landmark_entry(view, name):
    for lm in view.landmarks:
        if lm.name == name:
            return lm
    return None


classes = (MOCAP_PG_landmark, MOCAP_PG_view, MOCAP_PG_role, MOCAP_PG_point3d, MOCAP_PG_state)


def register():
    for c in classes:
        bpy.utils.register_class(c)
    bpy.types.Scene.mocap = bpy.props.PointerProperty(type=MOCAP_PG_state)


def unregister():
    del bpy.types.Scene.mocap
    for c in reversed(classes):
        bpy.utils.unregister_class(c)
