"""A cheap PartRenderer stand-in for engine tests: the 'criterion' is the mean pixel distance between
part vertices projected at the hypothesis and at a known pose of the current frame.  It exercises
the tracker's search, hierarchy, ordering and bookkeeping without images."""
import numpy as np

from mocap_addon.camera import Camera, look_at, make_K
from mocap_addon.criterion import EvalResult, batched_skinning, subtree
from mocap_addon.skeleton import skinning_matrices


def two_cameras(rig):
    c = rig.verts.mean(axis=0) + [0, 0, 0.25]
    cams = []
    for name, eye in (("cam1", c + [0.8, -2.8, 0.2]), ("cam2", c + [-1.6, -2.2, 0.4])):
        R, t = look_at(eye, c)
        cams.append(Camera(make_K(400.0, (320, 240)), R, t, size=(320, 240), name=name))
    return cams


class MockRenderer:
    def __init__(self, rig, cameras, truth, occlusion=None, per_part=150, seed=0):
        self.rig, self.cameras, self.truth = rig, cameras, truth
        self.occlusion = occlusion or {}
        self.parts = rig.vertex_parts()
        self.dom = rig.dominant_bone()
        self.rng = np.random.default_rng(seed)
        self.per_part = per_part
        self.log = []
        self.n_evals = 0

    def set_textures(self, t):
        pass

    def set_frame(self, images):
        self.frame = int(images[self.cameras[0].name][0, 0, 0])

    def _proj(self, S, vi):
        """S (K,B,4,4) -> (K, n_views, n, 2)."""
        v = self.rig.verts[vi]
        M = S[:, self.dom[vi]]                    # (K, n, 4, 4)
        X = np.einsum("knij,nj->kni", M[..., :3, :3], v) + M[..., :3, 3]
        out = []
        for c in self.cameras:
            xc = X @ c.R.T + c.t
            uv = xc[..., :2] / xc[..., 2:3]
            out.append(uv * [c.K[0, 0], c.K[1, 1]] + c.K[:2, 2])
        return np.stack(out, axis=1)

    def begin_part(self, search_bones, pose, mask_parts=None, root_offset=None, roi=None):
        self.log.append(("begin", tuple(search_bones), tuple(mask_parts or ())))
        self.moving = subtree(self.rig.bone_parents, search_bones)
        sel = []
        for p in mask_parts:
            idx = np.flatnonzero(self.parts == p)
            sel.append(idx[:: max(1, len(idx) // self.per_part)])
        self.vi = np.concatenate(sel)
        self.pose = pose
        St = skinning_matrices(self.rig, self.truth[self.frame])[None]
        self.target = self._proj(St, self.vi)

    def evaluate(self, poses):
        poses = np.asarray(poses)
        if poses.ndim == 3:
            poses = poses[None]
        S = batched_skinning(self.rig, self.pose, poses, self.moving)
        d = np.linalg.norm(self._proj(S, self.vi) - self.target, axis=-1).mean(axis=(1, 2))
        K = len(poses)
        self.n_evals += K
        one = np.ones((K, len(self.cameras)), dtype=np.int64)
        return EvalResult(E=d, error=d, visible=one, unoccluded=one, error_sum=d[:, None] * one,
                          occlusion_ratio=np.ones(K), low_confidence=np.zeros(K, bool))

    def end_part(self):
        pass

    def occlusion_ratios(self, pose, parts, root_offset=None):
        self.log.append(("occ", tuple(parts)))
        return np.array([self.occlusion.get(self.frame, {}).get(p, 1.0) for p in parts])


def frame_images(cameras, n):
    """Tiny images whose first pixel encodes the frame index (the mock reads it back)."""
    for f in range(n):
        img = np.full((2, 2, 3), f, dtype=np.uint8)
        yield f + 1, {c.name: img for c in cameras}
