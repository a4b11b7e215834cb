"""Scene building for synthetic captures: textured subject, lights, cluttered background, cameras.

Used by :mod:`mocap_addon.blender.synth`.  Everything is procedural (no image files) and seeded.

Subject appearance: skin (head, neck, hands) with a noise-modulated tone, a shirt with wave bands on
the torso, long sleeves with a checker pattern in limb coordinates (axial position x angle about the
bone axis) plus one bright stripe on one side of each sleeve — so forearm and upper-arm twist are
visible — trousers with a coarser checker, dark shoes.  The limb coordinates are per-vertex
attributes (``synth_limb`` = (t, cos a, sin a), ``synth_region``) computed on the rest mesh, so the
pattern sticks to the skin when the armature deforms it.
"""
from __future__ import annotations

import math

import bpy
import numpy as np

from ..rig import PARTS

REGION_SKIN, REGION_SHIRT, REGION_SLEEVE, REGION_TROUSERS, REGION_SHOES = 0, 1, 2, 3, 4
_REGION_OF_PART = {"head": 0, "neck": 0, "hand_l": 0, "hand_r": 0, "torso": 1, "upper_arm_l": 2,
                   "upper_arm_r": 2, "forearm_l": 2, "forearm_r": 2, "thigh_l": 3, "thigh_r": 3,
                   "shin_l": 3, "shin_r": 3, "foot_l": 4, "foot_r": 4}
SUBJECT_INDEX = 1
"""``pass_index`` of the subject mesh."""


# ---------------------------------------------------------------------- numpy: appearance attributes
def limb_attributes(rig):
    """Per-vertex appearance attributes on the rest mesh.

    Returns
    -------
    region : (V,) float32 region code (REGION_*).
    limb : (V, 3) float32 ``(t, cos a, sin a)``: axial distance (m) from the limb's proximal joint and
        the angle about the limb axis measured from the first bone's rest x axis (0 on non-limbs).
    """
    parts = rig.vertex_parts()
    region = np.array([_REGION_OF_PART[PARTS[p]] for p in parts], dtype=np.float32)
    limb = np.zeros((len(rig.verts), 3), dtype=np.float32)
    for role in ("upper_arm_l", "forearm_l", "upper_arm_r", "forearm_r", "thigh_l", "shin_l", "thigh_r", "shin_r"):
        if role not in rig.roles:
            continue
        bones = rig.role_bones(role)
        sel = parts == PARTS.index(role)
        a, b = rig.bone_heads[bones[0]], rig.bone_tails[bones[-1]]
        y = (b - a) / np.linalg.norm(b - a)
        x = rig.bone_rest[bones[0]][:, 0]
        x = x - (x @ y) * y
        x /= np.linalg.norm(x)
        z = np.cross(x, y)
        d = rig.verts[sel] - a
        ang = np.arctan2(d @ z, d @ x)
        limb[sel] = np.stack([d @ y, np.cos(ang), np.sin(ang)], axis=1)
    return region, limb


def set_point_attribute(mesh, name, values):
    """Add a POINT attribute (FLOAT or FLOAT_VECTOR) with ``values`` (V,) or (V, 3)."""
    values = np.asarray(values, dtype=np.float32)
    kind = 'FLOAT' if values.ndim == 1 else 'FLOAT_VECTOR'
    attr = mesh.attributes.get(name) or mesh.attributes.new(name, kind, 'POINT')
    attr.data.foreach_set("value" if kind == 'FLOAT' else "vector", values.ravel())
    return attr


# ---------------------------------------------------------------------- node helpers
def _new_material(name):
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    nt = mat.node_tree
    for n in list(nt.nodes):
        nt.nodes.remove(n)
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    bsdf = nt.nodes.new("ShaderNodeBsdfPrincipled")
    nt.links.new(bsdf.outputs["BSDF"], out.inputs["Surface"])
    return mat, nt, bsdf


def _sock(node, name, kind=None, out=False):
    socks = node.outputs if out else node.inputs
    for s in socks:
        if s.name == name and (kind is None or s.type == kind) and (out or s.enabled):
            return s
    for s in socks:
        if s.name == name and (kind is None or s.type == kind):
            return s
    raise KeyError(f"{node.bl_idname} has no socket {name!r} ({kind})")


def _mix(nt, fac, a, b):
    """Colour mix node: returns its Result socket (``a`` at fac 0, ``b`` at fac 1)."""
    m = nt.nodes.new("ShaderNodeMix")
    m.data_type = 'RGBA'
    for sock, val in ((_sock(m, "Factor", 'VALUE'), fac), (_sock(m, "A", 'RGBA'), a), (_sock(m, "B", 'RGBA'), b)):
        if isinstance(val, bpy.types.NodeSocket):
            nt.links.new(val, sock)
        else:
            sock.default_value = val
    return _sock(m, "Result", 'RGBA', out=True)


def _math(nt, op, a, b=0.0, c=0.5):
    m = nt.nodes.new("ShaderNodeMath")
    m.operation = op
    for sock, val in ((m.inputs[0], a), (m.inputs[1], b), (m.inputs[2], c)):
        if isinstance(val, bpy.types.NodeSocket):
            nt.links.new(val, sock)
        else:
            sock.default_value = val
    return m.outputs[0]


def _rgba(c):
    return (float(c[0]), float(c[1]), float(c[2]), 1.0)


def _attr(nt, name, out="Fac"):
    a = nt.nodes.new("ShaderNodeAttribute")
    a.attribute_name = name
    a.attribute_type = 'GEOMETRY'
    return a.outputs[out]


def body_material(skin_rgb=(0.75, 0.55, 0.45), seed=0, name="Synth Body"):
    """The subject material (see module docstring)."""
    rng = np.random.default_rng(seed + 101)
    mat, nt, bsdf = _new_material(name)
    region = _attr(nt, "synth_region")
    limb = nt.nodes.new("ShaderNodeSeparateXYZ")
    nt.links.new(_attr(nt, "synth_limb", "Vector"), limb.inputs[0])
    t, c, s = limb.outputs[0], limb.outputs[1], limb.outputs[2]
    ang = _math(nt, 'ARCTAN2', s, c)  # -pi .. pi
    turns = _math(nt, 'DIVIDE', ang, 2 * math.pi)

    # skin: subtle noise between two tones
    tc = nt.nodes.new("ShaderNodeTexCoord")
    noise = nt.nodes.new("ShaderNodeTexNoise")
    noise.inputs["Scale"].default_value = 40.0
    nt.links.new(tc.outputs["Object"], noise.inputs["Vector"])
    skin = np.asarray(skin_rgb)
    skin_col = _mix(nt, noise.outputs["Fac"], _rgba(skin * 0.85), _rgba(np.minimum(skin * 1.1, 1)))

    # shirt: wave bands + noise on the torso
    shirt_a = rng.uniform(0.1, 0.6, 3)
    shirt_b = np.clip(shirt_a[::-1] + 0.3, 0, 1)
    wave = nt.nodes.new("ShaderNodeTexWave")
    wave.inputs["Scale"].default_value = 6.0
    wave.inputs["Distortion"].default_value = 4.0
    nt.links.new(tc.outputs["Object"], wave.inputs["Vector"])
    shirt_col = _mix(nt, wave.outputs["Fac"], _rgba(shirt_a), _rgba(shirt_b))

    # sleeves: checker in (t, angle) + one bright stripe (asymmetric marking)
    def limb_checker(k_t, k_a, ca, cb):
        comb = nt.nodes.new("ShaderNodeCombineXYZ")
        nt.links.new(_math(nt, 'MULTIPLY', t, k_t), comb.inputs[0])
        nt.links.new(_math(nt, 'MULTIPLY', turns, k_a), comb.inputs[1])
        chk = nt.nodes.new("ShaderNodeTexChecker")
        chk.inputs["Scale"].default_value = 1.0
        nt.links.new(comb.outputs[0], chk.inputs["Vector"])
        chk.inputs["Color1"].default_value = _rgba(ca)
        chk.inputs["Color2"].default_value = _rgba(cb)
        return chk.outputs["Color"]

    sleeve_col = limb_checker(9.0, 4.0, np.clip(shirt_a * 0.6, 0, 1), (0.9, 0.85, 0.3))
    stripe = _math(nt, 'MULTIPLY', _math(nt, 'GREATER_THAN', ang, 0.15), _math(nt, 'LESS_THAN', ang, 0.75))
    sleeve_col = _mix(nt, stripe, sleeve_col, (0.95, 0.1, 0.05, 1.0))
    stripe2 = _math(nt, 'MULTIPLY', _math(nt, 'GREATER_THAN', ang, -2.2), _math(nt, 'LESS_THAN', ang, -1.9))
    sleeve_col = _mix(nt, stripe2, sleeve_col, (0.05, 0.2, 0.9, 1.0))
    trousers = rng.uniform(0.05, 0.35, 3)
    trousers_col = limb_checker(5.0, 4.0, trousers, np.clip(trousers + 0.25, 0, 1))
    shoes_col = (0.06, 0.05, 0.05, 1.0)

    col = skin_col
    for k, c_ in ((REGION_SHIRT, shirt_col), (REGION_SLEEVE, sleeve_col), (REGION_TROUSERS, trousers_col),
                  (REGION_SHOES, shoes_col)):
        col = _mix(nt, _math(nt, 'COMPARE', region, float(k)), col, c_)
    nt.links.new(col, bsdf.inputs["Base Color"])
    bsdf.inputs["Roughness"].default_value = 0.65
    return mat


def clutter_material(rng, name):
    """A random procedural material for props / walls (voronoi, wave, checker, brick or magic)."""
    mat, nt, bsdf = _new_material(name)
    kind = rng.choice(["voronoi", "wave", "checker", "brick", "magic"])
    c1, c2 = rng.uniform(0.05, 0.95, 3), rng.uniform(0.05, 0.95, 3)
    tc = nt.nodes.new("ShaderNodeTexCoord")
    if kind == "checker":
        tex = nt.nodes.new("ShaderNodeTexChecker")
        tex.inputs["Color1"].default_value, tex.inputs["Color2"].default_value = _rgba(c1), _rgba(c2)
        tex.inputs["Scale"].default_value = float(rng.uniform(2, 8))
        out = tex.outputs["Color"]
    elif kind == "brick":
        tex = nt.nodes.new("ShaderNodeTexBrick")
        tex.inputs["Color1"].default_value, tex.inputs["Color2"].default_value = _rgba(c1), _rgba(c2)
        tex.inputs["Scale"].default_value = float(rng.uniform(2, 6))
        out = tex.outputs["Color"]
    elif kind == "magic":
        tex = nt.nodes.new("ShaderNodeTexMagic")
        tex.inputs["Scale"].default_value = float(rng.uniform(1, 4))
        out = tex.outputs["Color"]
    else:
        tex = nt.nodes.new("ShaderNodeTexVoronoi" if kind == "voronoi" else "ShaderNodeTexWave")
        tex.inputs["Scale"].default_value = float(rng.uniform(2, 8))
        fac = tex.outputs["Distance"] if kind == "voronoi" else tex.outputs["Fac"]
        out = _mix(nt, fac, _rgba(c1), _rgba(c2))
    nt.links.new(tc.outputs["Object"], tex.inputs["Vector"])
    nt.links.new(out, bsdf.inputs["Base Color"])
    bsdf.inputs["Roughness"].default_value = float(rng.uniform(0.3, 0.9))
    return mat


# ---------------------------------------------------------------------- scene parts
def _mesh_object(name, verts, faces, collection, mat=None):
    me = bpy.data.meshes.new(name)
    me.from_pydata([tuple(map(float, v)) for v in verts], [], [tuple(map(int, f)) for f in faces])
    me.update()
    if mat is not None:
        me.materials.append(mat)
    obj = bpy.data.objects.new(name, me)
    collection.objects.link(obj)
    return obj


def _box(size):
    sx, sy, sz = np.asarray(size) / 2
    v = np.array([[x, y, z] for x in (-sx, sx) for y in (-sy, sy) for z in (0, 2 * sz)])
    f = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    return v, f


def _cylinder(r, h, n=24, inward=False):
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.stack([r * np.cos(a), r * np.sin(a)], 1)
    v = np.concatenate([np.c_[ring, np.zeros(n)], np.c_[ring, np.full(n, h)]])
    f = [(i, (i + 1) % n, n + (i + 1) % n, n + i) for i in range(n)]
    if inward:
        f = [tuple(reversed(q)) for q in f]
    else:
        f += [tuple(range(n - 1, -1, -1)), tuple(range(n, 2 * n))]
    return v, f


def build_background(collection, cameras, seed=0, n_props=10, moving=2, frames=None):
    """Floor, surrounding wall, lights and textured props placed off every camera's line of sight.

    Parameters
    ----------
    cameras : list of engine Camera (props never stand between a camera and the subject).
    n_props : number of props; ``moving`` of them are keyframed to move over ``frames`` (a
        ``(first, last)`` frame range) when given.

    Returns
    -------
    list of the created objects.
    """
    rng = np.random.default_rng(seed + 7)
    objs = []
    far = max(np.linalg.norm(c.center[:2]) for c in cameras) + 8.0
    floor_mat = clutter_material(rng, "Synth Floor")
    objs.append(_mesh_object("Synth Floor", [(-far, -far, 0), (far, -far, 0), (far, far, 0), (-far, far, 0)],
                             [(0, 1, 2, 3)], collection, floor_mat))
    v, f = _cylinder(far, 12.0, n=32, inward=True)
    objs.append(_mesh_object("Synth Wall", v, f, collection, clutter_material(rng, "Synth Wall")))
    cam_az = np.array([math.atan2(c.center[1], c.center[0]) for c in cameras])
    cam_d = np.array([np.linalg.norm(c.center[:2]) for c in cameras])
    placed = 0
    tries = 0
    while placed < n_props and tries < 500:
        tries += 1
        r = rng.uniform(1.8, 7.0)
        az = rng.uniform(-np.pi, np.pi)
        size = rng.uniform(0.3, 1.2, 3) * [1, 1, 1.6]
        rad = 0.5 * np.hypot(size[0], size[1]) + 0.7  # prop + subject half-width + margin
        dang = np.abs((az - cam_az + np.pi) % (2 * np.pi) - np.pi)
        blocked = (dang < np.arcsin(min(0.99, rad / r)) + 0.05) & (r < cam_d + rad)
        if np.any(blocked):
            continue
        kind = rng.choice(["box", "cyl"])
        v, f = _box(size) if kind == "box" else _cylinder(size[0] / 2, size[2], n=16)
        ob = _mesh_object(f"Synth Prop {placed}", v, f, collection, clutter_material(rng, f"Synth Prop {placed}"))
        ob.location = (r * math.cos(az), r * math.sin(az), 0.0)
        ob.rotation_euler = (0.0, 0.0, float(rng.uniform(0, np.pi)))
        if frames is not None and placed < moving:
            f0, f1 = frames
            ob.keyframe_insert("location", frame=f0)
            ob.keyframe_insert("rotation_euler", frame=f0)
            ob.rotation_euler = (0.0, 0.0, ob.rotation_euler[2] + float(rng.uniform(1, 2)))
            da = 0.25 * rng.choice([-1, 1])
            ob.location = (r * math.cos(az + da), r * math.sin(az + da), float(rng.uniform(0, 0.3)))
            ob.keyframe_insert("location", frame=f1)
            ob.keyframe_insert("rotation_euler", frame=f1)
            ob["synth_moving"] = True
        objs.append(ob)
        placed += 1
    return objs


def build_lights(collection, seed=0, subject_height=1.8):
    """A sun and two area lights (invisible to the cameras)."""
    rng = np.random.default_rng(seed + 13)
    objs = []
    sun = bpy.data.lights.new("Synth Sun", 'SUN')
    sun.energy = 1.2
    sun.color = (1.0, 0.93, 0.84)
    o = bpy.data.objects.new("Synth Sun", sun)
    o.rotation_euler = (math.radians(40), 0.0, float(rng.uniform(0, 2 * np.pi)))
    collection.objects.link(o)
    objs.append(o)
    for i in range(2):
        L = bpy.data.lights.new(f"Synth Area {i}", 'AREA')
        L.energy = 350.0
        L.size = 3.0
        L.color = (1.0, 0.96, 0.9)
        o = bpy.data.objects.new(f"Synth Area {i}", L)
        az = rng.uniform(0, 2 * np.pi)
        pos = np.array([4.5 * math.cos(az), 4.5 * math.sin(az), subject_height + 2.0])
        o.location = pos.tolist()
        d = np.array([0, 0, subject_height / 2]) - pos
        o.rotation_euler = _track_euler(d)
        o.visible_camera = False
        collection.objects.link(o)
        objs.append(o)
    return objs


def _track_euler(direction):
    from mathutils import Vector

    return Vector(direction.tolist()).to_track_quat('-Z', 'Y').to_euler()


def setup_world(scene, color=(0.42, 0.41, 0.40), strength=0.35):
    world = bpy.data.worlds.new("Synth World")
    world.use_nodes = True
    bg = next(n for n in world.node_tree.nodes if n.type == 'BACKGROUND')
    bg.inputs["Color"].default_value = _rgba(color)
    bg.inputs["Strength"].default_value = strength
    scene.world = world
    return world


def setup_cycles(scene, samples=12, denoise=True, threads=None):
    """Cycles on the CPU, low samples, OpenImageDenoise when available, few bounces."""
    scene.render.engine = 'CYCLES'
    cy = scene.cycles
    cy.device = 'CPU'
    cy.samples = int(samples)
    cy.use_adaptive_sampling = False
    cy.max_bounces = 2
    cy.diffuse_bounces = 1
    cy.glossy_bounces = 1
    cy.transmission_bounces = 0
    cy.volume_bounces = 0
    cy.transparent_max_bounces = 2
    cy.caustics_reflective = cy.caustics_refractive = False
    try:
        import _cycles  # noqa: F401
        has_oidn = bool(getattr(_cycles, "with_openimagedenoise", False))
    except Exception:
        has_oidn = False
    cy.use_denoising = bool(denoise and has_oidn)
    if cy.use_denoising:
        cy.denoiser = 'OPENIMAGEDENOISE'
        cy.denoising_input_passes = 'RGB_ALBEDO'
        cy.denoising_prefilter = 'FAST'
    if hasattr(cy, "use_light_tree"):
        cy.use_light_tree = False
    scene.render.use_persistent_data = True
    if threads:
        scene.render.threads_mode = 'FIXED'
        scene.render.threads = int(threads)
    scene.view_settings.view_transform = 'Standard'
    scene.render.image_settings.file_format = 'PNG'
    scene.render.image_settings.color_mode = 'RGB'
    scene.render.image_settings.color_depth = '8'
    scene.render.film_transparent = False
    return cy.use_denoising
