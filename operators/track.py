"""Operators: track step (thesis chapter 7) — ``mocap.track``.

Modal in the UI (a timer advances one frame per tick, progress bar + status line, ESC cancels and
keeps the frames done so far); a blocking loop over the same generator when Blender runs in the
background or the operator is called from a script (``not self.options.is_invoke``).
"""
import json
import os
import time

import bpy

from ..mocap_addon.errors import MocapError

_METHODS = (('nm', "Nelder-Mead", "Downhill simplex (annealing at zero temperature); the default: it tracked better "
                                   "than annealing on the footage measured (bench/TRACKING.md)"),
            ('sa', "Simplex annealing", "Nelder-Mead simplex with thermal fluctuations (thesis appendix A)"),
            ('cmaes', "CMA-ES", "Population method; evaluates a whole generation in one render pass"))


REPORT_TEXT = "mocap_track_report.json"
"""Text datablock holding the last tracking run's report (the CLI's ``report.json`` section)."""


def _abspath(p):
    return os.path.abspath(bpy.path.abspath(p)) if p else None


def take_from_scene(scene):
    """A ``jobs.Take`` from the Scene.mocap settings (views with a calibrated camera and a video).

    First-frame landmarks for pre-positioning are read from the camera's ``mocap_first_frame_landmarks``
    custom property (JSON ``{name: [x, y]}``, video pixels) when present.
    """
    from ..mocap_addon.jobs import Take, TakeView
    st = scene.mocap
    views = []
    for v in st.views:
        if v.camera is None or not (v.clip or v.frames_path):
            continue
        lms = {}
        raw = v.camera.get("mocap_first_frame_landmarks")
        if raw:
            lms = json.loads(raw) if isinstance(raw, str) else dict(raw)
        views.append(TakeView(name=v.name, video=_abspath(v.clip.filepath) if v.clip else None,
                              frames=None if v.clip else _abspath(v.frames_path),
                              time_offset_s=v.time_offset_s or None, fps=v.video_fps or None,
                              scale=v.video_scale or None, landmarks=lms))
    if not views:
        raise MocapError("no view has both a calibrated camera and a video or frame sequence (Views panel)")
    fs = st.frame_start or scene.frame_start
    fe = st.frame_end or scene.frame_end
    track = [g for g, on in (("arm_l", st.track_arm_l), ("arm_r", st.track_arm_r)) if on]
    rig = st.subject_armature.name if st.subject_armature else None
    bones = {}
    for r in st.roles:
        if r.bones and not r.auto:
            bones[r.name] = [b.strip() for b in r.bones.split(",") if b.strip()]
    return Take(views=views, frame_start=fs, frame_end=fe, track=track or ["arm_l", "arm_r"], bones=bones,
                rig=rig, initial_pose='scene' if st.initial_pose == 'SCENE' else 'prepose',
                fps=scene.render.fps / scene.render.fps_base)


class MOCAP_OT_track(bpy.types.Operator):
    """Track the arms frame by frame and keyframe the subject rig (static torso assumed)"""

    bl_idname = "mocap.track"
    bl_label = "Track Arms"
    bl_description = ("Track the arms over the frame range by matching the textured subject model to the "
                      "video frames (a simplex search per body part), and keyframe the subject rig. "
                      "Assumes the torso does not move. ESC cancels and keeps the frames done")
    bl_options = {'REGISTER', 'UNDO'}

    method: bpy.props.EnumProperty(name="Search", items=_METHODS, default='nm')   # TRACK_SEARCH_DEFAULTS
    max_evals: bpy.props.IntProperty(name="Evaluations per part", default=60, min=10, max=5000,
                                     description="Criterion evaluations per body part and frame")
    predict: bpy.props.BoolProperty(name="Constant-velocity prediction", default=True)
    prior_velocity: bpy.props.FloatProperty(name="Prior velocity", default=1.0,  # tracker.DEFAULT_PRIOR_VELOCITY
                                            min=0.0, max=1.0,
                                            description="Where the shoulder and forearm twists' temporal prior "
                                                        "is centred: the last frame's pose plus this fraction "
                                                        "of the predicted change (1 = the constant-velocity "
                                                        "prediction, 0 = the last pose)")
    rescue: bpy.props.FloatProperty(name="Rescue margin", default=5.0, min=0.0, max=255.0,  # tracker.DEFAULT_RESCUE
                                    description="After each arm's part searches, refine the arm by a joint search "
                                                "of all its joints scoring the whole arm when its criterion rose "
                                                "more than this (intensity units) above its median over the last "
                                                "frames: catches fast starts the part searches miss; 0 = off")
    anchor: bpy.props.FloatProperty(name="Anchor texture", default=0.6, min=0.0, max=1.0,  # tracker.DEFAULT_ANCHOR
                                    description="Weight of the anchor texture (the first frame's, plus "
                                                "keyframes) in the image criterion, "
                                                "against drift of the textures re-learned every frame "
                                                "(0 = the thesis's criterion)")
    anchor_keyframes: bpy.props.IntProperty(name="Anchor keyframes", default=32,  # tracker.DEFAULT_ANCHOR_KEYFRAMES
                                            min=1, max=256,
                                            description="Texture sets the anchor may hold: later frames that show "
                                                        "arm surface the anchor never saw are added (1 = the first "
                                                        "frame's texture only)")

    region: bpy.props.FloatProperty(name="Region term", default=0.0, min=0.0, max=1.0,  # tracker.DEFAULT_REGION
                                    description="Experimental: weight of the region term, each part pixel also "
                                                "compared with the part's mean colour, which shows the arm's "
                                                "outline even where the textures drifted (0 = off)")

    edges: bpy.props.FloatProperty(name="Edge term", default=0.5, min=0.0, max=10.0,  # tracker.DEFAULT_EDGES
                                   description="Weight of the edge term: the arm's outline should lie on edges "
                                               "of the frame, a cue the re-learned textures cannot drift "
                                               "(0 = off)")
    forearm_edge_gain: bpy.props.FloatProperty(name="Forearm edge gain", default=2.0,  # tracker.DEFAULT_FOREARM_EDGE_GAIN
                                               min=0.0, max=10.0,
                                               description="The edge term's weight in the forearm searches is the "
                                                           "edge term times this: the forearm and hand outline "
                                                           "pins the elbow and the forearm twist (1 = the same "
                                                           "weight as the upper arm's)")
    edge_visibility: bpy.props.BoolProperty(name="Edge term by visibility", default=True,  # tracker.DEFAULT_EDGE_VISIBILITY
                                            description="Each part search weighs the edge term by the share of "
                                                        "the part the views see, so that the one view that sees "
                                                        "an arm does not carry the weight of two")

    cross_view: bpy.props.FloatProperty(name="Cross-view term", default=0.0,  # tracker.DEFAULT_CROSS_VIEW
                                        min=0.0, max=1.0,
                                        description="Weight of the cross-view term: each arm pixel is also "
                                                    "compared with the texture another camera painted, which "
                                                    "matches the frame only at the right pose (0 = off)")
    anchor_detail: bpy.props.FloatProperty(name="Anchor detail", default=0.5,  # tracker.DEFAULT_ANCHOR_DETAIL
                                           min=0.0, max=1.0,
                                           description="Weight of the detail term in the error against the "
                                                       "anchor: high-pass grey images, which a change of "
                                                       "shading leaves alone (0 = colour only)")
    stills: bpy.props.EnumProperty(name="Photo texture", default='first',  # tracker.DEFAULT_STILLS
                                   items=(('off', "Off", "The anchor holds the video's keyframes only"),
                                          ('first', "First", "The capture photos' texture comes first in the "
                                                             "anchor, the video's keyframes where no photo saw "
                                                             "the surface"),
                                          ('fallback', "Fallback", "The photos' texture where no video keyframe "
                                                                   "saw the surface")),
                                   description="How the anchor texture uses the capture photos the subject "
                                               "model was built from")

    skinning: bpy.props.EnumProperty(name="Skinning", default='linear',  # tracker.DEFAULT_SKINNING
                                     items=(('linear', "Linear blend", "The puppet's mesh follows its bones by "
                                                                      "the rig's vertex weights, as Blender "
                                                                      "deforms it"),
                                            ('rigid', "Rigid", "Each vertex follows its dominant bone only "
                                                               "(the thesis)")),
                                     description="How the tracker's puppet mesh follows its bones, in the "
                                                 "renderer and in the re-learned textures")

    _timer = None
    _gen = None
    _result = None

    @classmethod
    def poll(cls, context):
        st = getattr(context.scene, "mocap", None)
        if st is None or st.subject_armature is None:
            cls.poll_message_set("Build the subject model first")
            return False
        if not any(v.camera is not None and (v.clip or v.frames_path) for v in st.views):
            cls.poll_message_set("Give a calibrated view a video or frame sequence")
            return False
        return True

    def _start(self, context):
        from ..mocap_addon.anneal import AnnealOptions
        from ..mocap_addon.blender import track_io
        from ..mocap_addon.tracker import TrackOptions
        take = take_from_scene(context.scene)
        from ..mocap_addon.tracker import TRACK_SEARCH_DEFAULTS
        opt = TrackOptions(search=AnnealOptions(**{**TRACK_SEARCH_DEFAULTS, "method": self.method,
                                                   "max_evals": self.max_evals}), predict=self.predict,
                           anchor=self.anchor, anchor_keyframes=self.anchor_keyframes,
                           region=self.region, stills=self.stills, anchor_detail=self.anchor_detail,
                           edges=self.edges, forearm_edge_gain=self.forearm_edge_gain,
                           edge_visibility=self.edge_visibility, cross_view=self.cross_view,
                           skinning=self.skinning, prior_velocity=self.prior_velocity,
                           rescue=self.rescue)
        st = context.scene.mocap
        generic = track_io.generic_rig(context.scene, "Also key the generic rig") if st.apply_to_generic else None
        self._inputs = track_io.prepare(take, context.scene, opt)
        self._n = len(self._inputs.frames)
        self._done = 0
        self._result = None
        self._t0 = time.perf_counter()
        self._gen = track_io.run(self._inputs, keyer=track_io.keyer_for(self._inputs, generic))

    def _step(self, context):
        """Advance one frame; False when finished."""
        try:
            p = next(self._gen)
        except StopIteration as stop:
            self._result = stop.value
            return False
        self._done = p.index + 1
        context.scene.mocap.last_report = f"Tracking {self._done}/{self._n}: {p.message}"
        return True

    def _finish(self, context, cancelled=False):
        self._gen.close()  # writes any pending keyframes
        n = self._done
        msg = (f"Tracking cancelled after {n} of {self._n} frames; keyframes kept" if cancelled
               else f"Tracked {n} frames")
        if self._result is not None:   # the CLI's report.json, in the .blend (Text Editor)
            from ..mocap_addon.blender import output, track_io
            rep = track_io.report(self._inputs, self._result, time.perf_counter() - self._t0)
            text = bpy.data.texts.get(REPORT_TEXT) or bpy.data.texts.new(REPORT_TEXT)
            text.from_string(output.to_json(rep))
            msg += f"; report in the text {REPORT_TEXT!r}"
        context.scene.mocap.last_report = msg
        self.report({'WARNING' if cancelled else 'INFO'}, msg)

    def execute(self, context):
        try:
            self._start(context)
            while self._step(context):
                pass
        except MocapError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        self._finish(context)
        return {'FINISHED'}

    def invoke(self, context, event):
        if bpy.app.background:
            return self.execute(context)
        try:
            self._start(context)
        except MocapError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        wm = context.window_manager
        wm.progress_begin(0, self._n)
        self._timer = wm.event_timer_add(0.01, window=context.window)
        wm.modal_handler_add(self)
        return {'RUNNING_MODAL'}

    def modal(self, context, event):
        wm = context.window_manager
        if event.type == 'ESC':
            self._cleanup(context)
            self._finish(context, cancelled=True)
            return {'FINISHED'}
        if event.type != 'TIMER':
            return {'PASS_THROUGH'}
        try:
            more = self._step(context)
        except MocapError as err:
            self._cleanup(context)
            self._gen.close()
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        wm.progress_update(self._done)
        for area in context.screen.areas if context.screen else ():
            area.tag_redraw()
        if not more:
            self._cleanup(context)
            self._finish(context)
            return {'FINISHED'}
        return {'RUNNING_MODAL'}

    def _cleanup(self, context):
        wm = context.window_manager
        if self._timer is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        wm.progress_end()


classes = (MOCAP_OT_track,)
