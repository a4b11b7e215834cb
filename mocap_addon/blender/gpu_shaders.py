"""GLSL shaders of the puppet renderer, built lazily through ``GPUShaderCreateInfo``.

Never called at import or register time: :func:`get` creates a shader on first use and caches it.

Conventions shared with ``gpu_render``:

* Bone data texture ``bones`` (RGBA32F): row ``k`` = hypothesis ``k``; texels ``3 b .. 3 b + 2`` are the
  rows of bone ``b``'s (3 x 4) skinning matrix; texel ``3 B + v`` holds view ``v``'s window shift
  ``(dx, dy)`` (framebuffer = ROI window coordinates + shift) and in ``zw`` the top-right corner of the
  scored window in framebuffer px (the moving occluders are clipped to it), texel ``3 B + 2 v + 1``
  the valid framebuffer rectangle ``(x0, y0, x1, y1)`` of that hypothesis' tile.
* Atlas texture coordinates ``uvt`` (and ``uvt2`` into ``atlas2``, the anchor texture set's) are
  continuous texel coordinates (texel centre at i + 0.5, GL row 0 = atlas bottom); ``uvt.x < 0``
  selects the per-vertex fallback colour.
* ``fcol`` / ``fcol2``: the fallback colour is the vertex's body part's mean texture colour (the
  region term, compiled in as ``REGION_W``, compares every part pixel with it).
* Alpha of ``atlas2`` and of ``real`` (with the anchor's *detail* term, compiled in as
  ``ANCHOR_DETAIL``): the grey image's high-pass (grey minus its Gaussian blur, 0..1 units,
  ``gpu_render.DETAIL_SIGMA``); 1 otherwise (unused).
* ``static_zl`` (RGBA32F): r = camera depth z of the static body (1e30 = empty), g = label.
"""
from __future__ import annotations

_CACHE = {}

_VERT_COMMON = """
vec3 skin_pos(int k)
{
  vec4 p = vec4(pos, 1.0);
#ifdef RIGID
  /* rigid skinning: the dominant bone only (3 texel fetches instead of 12) */
  int b0 = int(bidx[0] + 0.5);
  return vec3(dot(texelFetch(bones, ivec2(3 * b0, k), 0), p),
              dot(texelFetch(bones, ivec2(3 * b0 + 1, k), 0), p),
              dot(texelFetch(bones, ivec2(3 * b0 + 2, k), 0), p));
#else
  /* the weights come sorted, strongest first, zero-padded (gpu_render._top4): stop at the first zero,
     so a run of vertices with one or two bones fetches one or two matrices */
  vec3 o = vec3(0.0);
  for (int i = 0; i < 4; i++) {
    float w = bw[i];
    if (w == 0.0) break;
    int b = int(bidx[i] + 0.5);
    vec4 r0 = texelFetch(bones, ivec2(3 * b + 0, k), 0);
    vec4 r1 = texelFetch(bones, ivec2(3 * b + 1, k), 0);
    vec4 r2 = texelFetch(bones, ivec2(3 * b + 2, k), 0);
    o += w * vec3(dot(r0, p), dot(r1, p), dot(r2, p));
  }
  return o;
#endif
}
"""

_FRAG_COMMON = """
vec3 sample_atlas(vec2 t)
{
  /* hardware filtering: bilinear (Python float textures sample linearly, clamped) or trilinear with
     mipmaps (atlas from a Blender image, gpu.texture.from_image) */
  return texture(atlas, t / vec2(textureSize(atlas, 0))).rgb;
}
"""


_VERT_HEAD = """
void main()
{
  int k = gl_InstanceID;
  vec3 X = skin_pos(k);
  vec4 c = viewproj * vec4(X, 1.0);
  vec4 sh = texelFetch(bones, ivec2(3 * n_bones + 2 * view, k), 0);
  vec4 rect = texelFetch(bones, ivec2(3 * n_bones + 2 * view + 1, k), 0);
"""
"""Start of the puppet vertex stages' ``main``: hypothesis ``k``'s skinned vertex ``c`` (clip space), its
window shift ``sh`` and tile rectangle ``rect`` (module docstring)."""

_VERT_PLACE = """
  /* ROI window -> framebuffer window: fb = win + sh.xy ; valid framebuffer rectangle: rect */
  vec2 s = roi_size / fb_size;
  c.xy = c.xy * s + c.w * (s - 1.0 + 2.0 * sh.xy / fb_size);
  gl_Position = c;
  /* clip to the tile rectangle (framebuffer px): triangles outside it are dropped before setup */
  vec2 fbw = (c.xy + c.w) * 0.5 * fb_size;  /* framebuffer px times c.w */
  gl_ClipDistance[0] = fbw.x - rect.x * c.w;
  gl_ClipDistance[1] = fbw.y - rect.y * c.w;
  gl_ClipDistance[2] = rect.z * c.w - fbw.x;
  gl_ClipDistance[3] = rect.w * c.w - fbw.y;
"""
"""Placement of a skinned vertex ``c`` (clip space) in its hypothesis' tile, shared by the scored and
the occluder vertex stages so that both compute bit-identical depths."""


def _puppet_inputs(info, rigid):
    """The inputs every puppet shader declares: skinning attributes, the bone/tile data texture and the
    placement push constants (``_VERT_HEAD``, ``_VERT_PLACE``)."""
    if rigid:
        info.define("RIGID")
    info.vertex_in(0, "VEC3", "pos")
    info.vertex_in(1, "VEC4", "bidx")
    info.vertex_in(2, "VEC4", "bw")
    info.sampler(0, "FLOAT_2D", "bones")
    info.push_constant("MAT4", "viewproj")
    info.push_constant("VEC2", "roi_size")
    info.push_constant("VEC2", "fb_size")
    info.push_constant("INT", "view")
    info.push_constant("INT", "n_bones")


def _occluder_info(rigid=False):
    """The moving occluders of a part search (triangles that move with the searched part but are not
    scored): depth only, with no varyings and a fragment stage writing zeros, so they cost no texture
    work or interpolation set-up."""
    import gpu

    info = gpu.types.GPUShaderCreateInfo()
    _puppet_inputs(info, rigid)
    info.fragment_out(0, "VEC4", "out_terms")
    info.vertex_source(_VERT_COMMON + _VERT_HEAD + """
  rect.zw = min(rect.zw, sh.zw);   /* only the scored window: occluder fragments elsewhere are idle */
""" + _VERT_PLACE + "}\n")
    info.fragment_source("void main() { out_terms = vec4(0.0); }\n")
    return info


def _puppet_info(mode, rigid=False, anchor=False, region=0.0, detail=0.0, cross=0.0):
    """``mode``: 'static' (z/label + colour outputs), 'zl' (z/label only: a part search's static body,
    no texture work and no discard, so llvmpipe tests depth before shading) or 'crit' (per-pixel
    criterion terms);
    ``rigid``: skin by the first (dominant) bone only; ``anchor`` ('crit' only): also compare with the
    anchor texture (``uvt2``; a variant, so the criterion without it pays nothing for it); ``region``
    ('crit' only): the region term's weight, compiled in (0 = no region term); ``detail`` (with
    ``anchor``): weight 0..1 of the anchor's detail term, compiled in (0 = none); ``cross`` ('crit'
    only): weight 0..1 of the cross-view term (``uvt3``, the texture another camera painted), compiled
    in (0 = none)."""
    import gpu

    iface = gpu.types.GPUStageInterfaceInfo(
        f"mocap_puppet_{mode}{'_rigid' if rigid else ''}{'_anchor' if anchor else ''}"
        f"{f'_region{int(round(region * 1e6))}' if region else ''}"
        f"{f'_detail{int(round(detail * 1e6))}' if detail else ''}"
        f"{f'_cross{int(round(cross * 1e6))}' if cross else ''}_iface")
    if mode != "zl":
        iface.smooth("VEC2", "v_uvt")
        iface.smooth("VEC3", "v_fcol")
    if anchor:
        iface.smooth("VEC2", "v_uvt2")
        iface.smooth("VEC3", "v_fcol2")
    if cross:
        iface.smooth("VEC2", "v_uvt3")
    iface.smooth("FLOAT", "v_z")
    iface.flat("FLOAT", "v_label")
    iface.flat("VEC4", "v_rect")
    iface.flat("VEC2", "v_shift")
    info = gpu.types.GPUShaderCreateInfo()
    _puppet_inputs(info, rigid)
    if anchor:
        info.define("ANCHOR")
    info.vertex_in(3, "FLOAT", "label")
    info.vertex_in(4, "VEC2", "uvt")
    info.vertex_in(5, "VEC3", "fcol")
    if anchor:
        info.vertex_in(6, "VEC2", "uvt2")
        info.vertex_in(7, "VEC3", "fcol2")
    if cross:
        # the cross-view term's weight 0..1, compile-time (as REGION_W): each pixel's error against
        # the view's own texture mixes in the error against the texture another camera painted (uvt3)
        info.define("CROSS_W", f"{float(cross):.6f}")
        info.vertex_in(8, "VEC2", "uvt3")
    info.vertex_out(iface)
    if mode == "zl":
        info.define("ZL_ONLY")
    else:
        info.sampler(1, "FLOAT_2D", "atlas")
    if mode == "crit":
        info.sampler(2, "FLOAT_2D", "static_zl")
        info.sampler(3, "FLOAT_2D", "real")
        info.push_constant("INT", "mask_bits")
        # background plate of the ROI (rgb, a = known) and bgparams = (weight, lo, hi, anchor): a part
        # pixel whose real colour is within lo..hi units of the known background costs up to ``weight``
        # more; ``anchor`` in 0..1 mixes in the error against the anchor texture (uvt2 / fcol2; ANCHOR variant)
        info.sampler(4, "FLOAT_2D", "bg")
        info.push_constant("VEC4", "bgparams")
        if region:
            # region term weight 0..1, a compile-time constant (the push constants are at their 128-byte
            # minimum): mixes in the error against the part's flat mean colour (fcol2 with the anchor,
            # fcol without), a cue that does not depend on where the texture sits on the surface
            info.define("REGION_W", f"{float(region):.6f}")
        if anchor:
            info.sampler(5, "FLOAT_2D", "atlas2")   # the anchor texture set's atlas
            if detail:
                # detail term weight 0..1 (compile-time, as REGION_W): the anchor pixel's error mixes in
                # DETAIL_GAIN x the difference of the high-pass grey values (the alpha channels), which
                # a smooth change of shading leaves alone
                info.define("ANCHOR_DETAIL", f"{float(detail):.6f}")
                info.define("DETAIL_GAIN", f"{float(DETAIL_GAIN):.6f}")
        info.fragment_out(0, "VEC4", "out_terms")
    elif mode == "zl":
        info.fragment_out(0, "VEC4", "out_zl")
    else:
        info.fragment_out(0, "VEC4", "out_zl")
        info.fragment_out(1, "VEC4", "out_color")
    info.vertex_source(_VERT_COMMON + _VERT_HEAD + _VERT_PLACE + """
#ifndef ZL_ONLY
  v_uvt = uvt;
  v_fcol = fcol;
#endif
#ifdef ANCHOR
  v_uvt2 = uvt2;
  v_fcol2 = fcol2;
#endif
#ifdef CROSS_W
  v_uvt3 = uvt3;
#endif
  v_z = c.w;
  v_label = label;
  v_rect = rect;
  v_shift = sh.xy;
}
""")
    if mode == "crit":
        frag = _FRAG_COMMON + """
void main()
{
  /* no discard: the vertex shader's clip distances already cut the triangles to the tile, and a
     shader without discard lets llvmpipe test depth before shading (README, Measured figures) */
  ivec2 p = ivec2(gl_FragCoord.xy - v_shift);
  float zs = texelFetch(static_zl, p, 0).r;
  float m = float((mask_bits >> int(v_label + 0.5)) & 1);
  float vis = (v_z <= zs) ? m : 0.0;
  vec3 synt = (v_uvt.x < 0.0) ? v_fcol : sample_atlas(v_uvt);
  vec3 rl = texelFetch(real, p, 0).rgb;
  float e = dot(abs(synt - rl), vec3(85.0));  /* mean over RGB, 0..255 units */
#ifdef CROSS_W
  {
    vec3 sx = (v_uvt3.x < 0.0) ? synt : sample_atlas(v_uvt3);
    e = mix(e, dot(abs(sx - rl), vec3(85.0)), CROSS_W);
  }
#endif
#ifdef ANCHOR
  {
    vec4 s2 = (v_uvt2.x < 0.0) ? vec4(v_fcol2, 0.0) : texture(atlas2, v_uvt2 / vec2(textureSize(atlas2, 0)));
    float e2 = dot(abs(s2.rgb - rl), vec3(85.0));
#ifdef ANCHOR_DETAIL
    e2 = mix(e2, 255.0 * DETAIL_GAIN * abs(s2.a - texelFetch(real, p, 0).a), ANCHOR_DETAIL);
#endif
    e = mix(e, e2, bgparams.w);
  }
#endif
#ifdef REGION_W
  {
#ifdef ANCHOR
    vec3 flat_col = v_fcol2;
#else
    vec3 flat_col = v_fcol;
#endif
    e = mix(e, dot(abs(flat_col - rl), vec3(85.0)), REGION_W);
  }
#endif
  if (bgparams.x > 0.0) {
    vec4 bgv = texelFetch(bg, p, 0);
    if (bgv.a > 0.5) {
      e += bgparams.x * (1.0 - smoothstep(bgparams.y, bgparams.z, dot(abs(rl - bgv.rgb), vec3(85.0))));
    }
  }
  out_terms = vec4(e * vis, vis, m, 0.0);
}
"""
    elif mode == "zl":
        frag = """
void main()
{
  out_zl = vec4(v_z, v_label, 0.0, 1.0);
}
"""
    else:
        frag = _FRAG_COMMON + """
void main()
{
  vec2 fc = gl_FragCoord.xy;
  if (fc.x < v_rect.x || fc.y < v_rect.y || fc.x >= v_rect.z || fc.y >= v_rect.w) discard;
  vec3 synt = (v_uvt.x < 0.0) ? v_fcol : sample_atlas(v_uvt);
  out_zl = vec4(v_z, v_label, 0.0, 1.0);
  out_color = vec4(synt, 1.0);
}
"""
    info.fragment_source(frag)
    return info


def _reduce_info():
    import gpu

    info = gpu.types.GPUShaderCreateInfo()
    info.vertex_in(0, "VEC2", "pos")
    info.sampler(0, "FLOAT_2D", "src")
    info.push_constant("IVEC2", "tile")      # source tile size (px)
    info.push_constant("IVEC2", "rtile")     # reduced tile size (px)
    info.push_constant("INT", "block")
    info.fragment_out(0, "VEC4", "out_sum")
    info.vertex_source("void main() { gl_Position = vec4(pos, 0.0, 1.0); }")
    info.fragment_source("""
void main()
{
  ivec2 o = ivec2(gl_FragCoord.xy);
  ivec2 t = o / rtile;
  ivec2 i = o - t * rtile;
  ivec2 s0 = t * tile + i * block;
  ivec2 s1 = min(s0 + block, t * tile + tile);
  vec4 acc = vec4(0.0);
  for (int y = s0.y; y < s1.y; y++) {
    for (int x = s0.x; x < s1.x; x++) {
      acc += texelFetch(src, ivec2(x, y), 0);
    }
  }
  out_sum = acc;
}
""")
    return info


def _flat_info():
    """Simple test / overlay shader: world positions, per-vertex colour, optional texture."""
    import gpu

    iface = gpu.types.GPUStageInterfaceInfo("mocap_flat_iface")
    iface.smooth("VEC4", "v_col")
    iface.smooth("VEC2", "v_uv")
    info = gpu.types.GPUShaderCreateInfo()
    info.vertex_in(0, "VEC3", "pos")
    info.vertex_in(1, "VEC4", "col")
    info.vertex_in(2, "VEC2", "uv")
    info.vertex_out(iface)
    info.sampler(0, "FLOAT_2D", "tex")
    info.push_constant("MAT4", "viewproj")
    info.push_constant("INT", "use_tex")
    info.fragment_out(0, "VEC4", "out_color")
    info.vertex_source("void main() { gl_Position = viewproj * vec4(pos, 1.0); v_col = col; v_uv = uv; }")
    info.fragment_source("""
void main()
{
  if (use_tex != 0) {
    ivec2 sz = textureSize(tex, 0);
    ivec2 p = clamp(ivec2(floor(v_uv * vec2(sz))), ivec2(0), sz - 1);
    out_color = texelFetch(tex, p, 0);
  } else {
    out_color = v_col;
  }
}
""")
    return info


DETAIL_GAIN = 2.0
"""Scale of the detail term: intensity units (0..255) per unit of high-pass grey difference, x 255."""


_BUILDERS = {"static": lambda: _puppet_info("static"), "crit": lambda: _puppet_info("crit"),
             "static_rigid": lambda: _puppet_info("static", True), "crit_rigid": lambda: _puppet_info("crit", True),
             "zl": lambda: _puppet_info("zl"), "zl_rigid": lambda: _puppet_info("zl", True),
             "crit_anchor": lambda: _puppet_info("crit", anchor=True),
             "crit_rigid_anchor": lambda: _puppet_info("crit", True, anchor=True),
             "occ": lambda: _occluder_info(), "occ_rigid": lambda: _occluder_info(True),
             "reduce": _reduce_info, "flat": _flat_info}


def get(name, region=0.0, detail=0.0, cross=0.0):
    """The cached ``GPUShader`` ``name`` ('static', 'zl', 'crit', 'occ', '..._rigid', 'crit..._anchor', 'reduce',
    'flat'), created on first use; ``region`` > 0 (a 'crit' shader): the variant with that region-term
    weight compiled in, ``detail`` > 0 (a 'crit..._anchor' shader) the same for the anchor's detail
    term, ``cross`` > 0 (a 'crit' shader) for the cross-view term (one shader per weights in use)."""
    import gpu

    region, detail, cross = float(region), float(detail), float(cross)
    key = (name, region, detail, cross)
    sh = _CACHE.get(key)
    if sh is None:
        if region or detail or cross:
            if not name.startswith("crit"):
                term = "region" if region else "detail" if detail else "cross-view"
                raise ValueError(f"shader {name!r} has no {term} term")
            if detail and "_anchor" not in name:
                raise ValueError(f"shader {name!r} has no detail term")
            info = _puppet_info("crit", "_rigid" in name, "_anchor" in name, region, detail, cross)
        else:
            info = _BUILDERS[name]()
        sh = _CACHE[key] = gpu.shader.create_from_info(info)
    return sh
