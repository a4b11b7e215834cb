"""Background plates learned while tracking (beyond the thesis; opt-in, ``TrackOptions.background``).

The thesis's criterion (7.6) compares the searched part's synthetic pixels with the real ones. Its
textures are re-learned at the tracked pose, so a pose error made at one frame is baked into the next
texture and is not corrected: the criterion has no absolute anchor, and the tracker drifts. The
cameras are static, though, and most of each frame is background the tracker has already seen. A
:class:`BackgroundPlates` keeps, per view, a running image of the pixels the puppet did not cover
(with a safety margin); the renderer adds a cost to every pixel of the searched part whose real colour
matches that plate ("this pixel looks like the background seen there before"), which pulls the limbs
back onto the subject's silhouette.

Pixels the puppet has always covered (the static torso) stay unknown and cost nothing; where a
background object moves or the light changes, the pixel stops matching and costs nothing until the
plate has followed it (``rate``). The known risk: once the tracked arm is further from the real one
than ``margin_px``, the real arm is learned as background and the error is held (bench/TRACKING.md).
"""
from __future__ import annotations

import numpy as np

from .errors import MocapError


class BackgroundPlates:
    """Per-view running background images.

    Parameters
    ----------
    cameras : list[Camera] (``name``, ``size``).
    margin_px : int, pixels around the puppet's silhouette that are not learned (pose error, blur).
    rate : float in (0, 1], blend factor of a new observation into a known plate pixel.

    Attributes
    ----------
    plates : dict view name -> (H, W, 4) float32: RGB in 0..1 (row 0 = top of the image) and, in
        channel 3, 1 where the pixel has been seen as background, else 0.
    """

    def __init__(self, cameras, margin_px=6, rate=0.25):
        if not 0.0 < rate <= 1.0:
            raise MocapError(f"background plate rate must be in (0, 1], got {rate}")
        self.cameras = list(cameras)
        self.margin_px, self.rate = int(margin_px), float(rate)
        self.plates = {c.name: np.zeros((c.size[1], c.size[0], 4), np.float32) for c in self.cameras}

    def update(self, images, depth) -> None:
        """Learn the pixels outside the puppet.

        Parameters
        ----------
        images : dict view name -> (H, W, 3) uint8 RGB, the current frame.
        depth : list (camera order) of (H, W) float z-buffers of the whole puppet at its current pose
            (inf = background), e.g. ``GPUPartRenderer.depth_maps``.
        """
        import cv2

        k = 2 * self.margin_px + 1
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
        for cam, z in zip(self.cameras, depth):
            body = np.isfinite(np.asarray(z)).astype(np.uint8)
            if body.shape != (cam.size[1], cam.size[0]):
                raise MocapError(f"view {cam.name}: depth map is {body.shape[1]}x{body.shape[0]}, camera is "
                                 f"{cam.size[0]}x{cam.size[1]}")
            free = cv2.dilate(body, kernel) == 0
            plate = self.plates[cam.name]
            rgb = np.asarray(images[cam.name])[..., :3].astype(np.float32) / 255.0
            known = plate[..., 3] > 0.5
            new = free & ~known
            old = free & known
            plate[new, :3] = rgb[new]
            plate[new, 3] = 1.0
            plate[old, :3] += self.rate * (rgb[old] - plate[old, :3])

    def known_fraction(self) -> dict:
        """View name -> fraction of the image whose background is known."""
        return {n: float(np.mean(p[..., 3] > 0.5)) for n, p in self.plates.items()}
