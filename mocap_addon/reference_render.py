"""A slow, exact CPU implementation of :class:`~mocap_addon.criterion.PartRenderer` (numpy only).

Same semantics as the GPU renderer (``mocap_addon.blender.gpu_render.GPUPartRenderer``): texture of
the view's own camera first, other cameras for triangles it never saw, part colour for the rest,
bilinear texture sampling at perspective-correct texture coordinates, labels by triangle part, the
static body rendered once per part search, occlusion by depth. Meant for engine tests of the
tracker and as a cross-check of the GPU path; tens of milliseconds per hypothesis and view.
"""
from __future__ import annotations

import numpy as np

from .criterion import DEFAULT_OCCLUSION_PENALTY, EvalResult, batched_skinning, combine, subtree
from .errors import MocapError
from .rig import PARTS
from .skeleton import forward_kinematics, skinning_matrices
from .texture import learn_textures, rasterize


def _face_labels(vertex_parts, faces):
    p = vertex_parts[faces]
    lab = p[:, 0].copy()
    same = p[:, 1] == p[:, 2]
    lab[same] = p[same, 1]
    return lab


def _bilinear(img, x, y):
    """Bilinear samples of ``img (h, w, 3)`` at OpenCV pixel coordinates -> (N, 3) float 0..1."""
    h, w = img.shape[:2]
    x = np.clip(x, 0, w - 1)
    y = np.clip(y, 0, h - 1)
    x0 = np.floor(x).astype(int)
    y0 = np.floor(y).astype(int)
    x1 = np.minimum(x0 + 1, w - 1)
    y1 = np.minimum(y0 + 1, h - 1)
    fx = (x - x0)[:, None]
    fy = (y - y0)[:, None]
    im = img.astype(np.float64) / 255.0
    top = im[y0, x0] * (1 - fx) + im[y0, x1] * fx
    bot = im[y1, x0] * (1 - fx) + im[y1, x1] * fx
    return top * (1 - fy) + bot * fy


class NumpyPartRenderer:
    """CPU reference renderer (see module docstring); constructor like ``GPUPartRenderer``."""

    def __init__(self, rig, cameras, rigid=True, occlusion_penalty=DEFAULT_OCCLUSION_PENALTY, faces=None):
        self.rig, self.cameras = rig, list(cameras)
        self.rigid, self.penalty = rigid, float(occlusion_penalty)
        self.faces = np.asarray(rig.faces if faces is None else faces, dtype=np.int64)
        self.face_label = _face_labels(rig.vertex_parts(), self.faces)
        self.textures = None
        self._frame = None
        self._part = None
        W = np.asarray(rig.weights, float)
        if rigid:
            W = np.zeros_like(W)
            W[np.arange(len(W)), rig.dominant_bone()] = 1.0
        self._W = W

    def _skin(self, S):
        """(V, 3) posed vertices for skinning matrices ``S (B, 4, 4)``."""
        A = np.einsum("vb,bij->vij", self._W, S[:, :3, :])
        return np.einsum("vij,vj->vi", A[:, :, :3], self.rig.verts) + A[:, :, 3]

    def learn_textures(self, images, pose, frame=0, root_offset=None, tol=0.01):
        V = self._skin(skinning_matrices(self.rig, pose, root_offset))
        ts = learn_textures(self.cameras, [images[c.name] for c in self.cameras], V, self.faces,
                            self.rig.vertex_parts(), len(PARTS), frame=frame, tol=tol)
        self.set_textures(ts)
        return ts

    def set_textures(self, textures) -> None:
        if textures.face_visible.shape[1] != len(self.faces):
            raise MocapError("textures were learned on other triangles than this renderer draws")
        self.textures = textures
        self._src = [textures.sources(v) for v in range(len(self.cameras))]

    def set_frame(self, images) -> None:
        frame = []
        for cam in self.cameras:
            if cam.name not in images:
                raise MocapError(f"no image for view {cam.name!r} in this frame")
            img = np.asarray(images[cam.name])[..., :3]
            if img.shape[:2] != (cam.size[1], cam.size[0]):
                raise MocapError(f"view {cam.name}: frame is {img.shape[1]}x{img.shape[0]}, camera expects "
                                 f"{cam.size[0]}x{cam.size[1]}")
            frame.append(img)
        self._frame = frame

    def _shade(self, v, face, bary):
        """(h, w, 3) float 0..1 colours of the pixels ``face >= 0``."""
        h, w = face.shape
        out = np.zeros((h, w, 3))
        m = face >= 0
        f = face[m]
        b = bary[m]
        col = np.zeros((len(f), 3))
        if self.textures is None:
            col[:] = 0.5
        else:
            ts = self.textures
            src = self._src[v][f]
            col[:] = ts.part_color[self.face_label[f]]
            for c in np.unique(src[src >= 0]):
                s = src == c
                uv = np.einsum("nk,nkd->nd", b[s], ts.uv[c][self.faces[f[s]]].astype(np.float64))
                col[s] = _bilinear(ts.images[c], uv[:, 0], uv[:, 1])
        out[m] = col
        return out

    def render(self, pose, view, root_offset=None, faces_sel=None):
        """(image (H, W, 3) uint8, labels (H, W) int16 part id + 1, depth (H, W) float32)."""
        cam = self.cameras[view]
        V = self._skin(skinning_matrices(self.rig, pose, root_offset))
        uv, z = cam.project(V, with_depth=True)
        subset = None
        if faces_sel is not None:
            subset = np.zeros(len(self.faces), bool)
            subset[faces_sel] = True
        depth, face, bary = rasterize(uv, z, self.faces, cam.size, subset)
        img = np.clip(np.rint(self._shade(view, face, bary) * 255), 0, 255).astype(np.uint8)
        lab = np.where(face >= 0, self.face_label[np.maximum(face, 0)] + 1, 0).astype(np.int16)
        return img, lab, depth.astype(np.float32)

    def occlusion_ratios(self, pose, parts, root_offset=None):
        vis, tot = np.zeros(len(parts)), np.zeros(len(parts))
        for v in range(len(self.cameras)):
            lab = self.render(pose, v, root_offset)[1]
            for j, p in enumerate(parts):
                vis[j] += np.count_nonzero(lab == p + 1)
                tot[j] += np.count_nonzero(self.render(pose, v, root_offset, np.flatnonzero(self.face_label == p))[1]
                                           == p + 1)
        return np.where(tot > 0, vis / np.maximum(tot, 1), 0.0)

    def begin_part(self, search_bones, pose, mask_parts=None, root_offset=None, roi=None) -> None:
        if self._frame is None:
            raise MocapError("set_frame() must be called before begin_part()")
        rig = self.rig
        pose = np.asarray(pose, float)
        moving = subtree(rig.bone_parents, list(search_bones))
        corner_moving = (self._W[:, moving] > 0).any(axis=1)
        face_moving = corner_moving[self.faces].any(axis=1)
        if mask_parts is None:
            mask_parts = sorted({PARTS.index(rig.bone_parts.get(rig.bone_names[b], "torso")) for b in search_bones})
        V0 = self._skin(skinning_matrices(rig, pose, root_offset))
        static = []
        for cam in self.cameras:
            uv, z = cam.project(V0, with_depth=True)
            static.append(rasterize(uv, z, self.faces, cam.size, ~face_moving)[0])
        self._part = dict(pose=pose, moving=moving, face_moving=face_moving, mask=set(int(p) for p in mask_parts),
                          static=static, root_offset=root_offset, G0=forward_kinematics(rig, pose, root_offset))

    def end_part(self) -> None:
        self._part = None

    def evaluate(self, poses) -> EvalResult:
        if self._part is None:
            raise MocapError("begin_part() must be called before evaluate()")
        P = self._part
        poses = np.asarray(poses, float)
        if poses.ndim == 3:
            poses = poses[None]
        S = batched_skinning(self.rig, P["pose"], poses, P["moving"], P["root_offset"], G0=P["G0"])
        K, nV = len(poses), len(self.cameras)
        es, n, u = np.zeros((K, nV)), np.zeros((K, nV)), np.zeros((K, nV))
        mask_lab = np.array(sorted(P["mask"]))
        for k in range(K):
            V = self._skin(S[k])
            for v, cam in enumerate(self.cameras):
                uv, z = cam.project(V, with_depth=True)
                d, face, bary = rasterize(uv, z, self.faces, cam.size, P["face_moving"])
                inm = (face >= 0) & np.isin(self.face_label[np.maximum(face, 0)], mask_lab)
                vis = inm & (d <= P["static"][v])
                col = self._shade(v, np.where(vis, face, -1), bary)
                diff = np.abs(col[vis] * 255.0 - self._frame[v][vis]).mean(axis=1)
                es[k, v], n[k, v], u[k, v] = diff.sum(), vis.sum(), inm.sum()
        return combine(es, n, u, self.penalty)
