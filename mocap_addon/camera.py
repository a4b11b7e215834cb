"""Pinhole camera model in the OpenCV convention (ARCHITECTURE.md section 3).

World -> camera: ``x_cam = R @ X + t``; the camera looks along +Z, +x right, +y down.
Pixels: origin at the centre of the top-left pixel, +x right, +y down.
``K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``. Lens distortion is OpenCV's
``dist = [k1, k2, p1, p2, k3]``; the solvers work on ideal (undistorted) pixels, so distortion is
removed once at the boundary with :func:`undistort_pixels`.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np


def make_K(focal_px, size, principal_point=None):
    """Intrinsic matrix for square pixels.

    Parameters
    ----------
    focal_px : float
        Focal length in pixels (fx = fy).
    size : (int, int)
        Image (width, height) in pixels.
    principal_point : (float, float), optional
        (cx, cy) in OpenCV pixel coordinates; default the image centre ``((w-1)/2, (h-1)/2)``.

    Returns
    -------
    K : (3, 3) float64
    """
    w, h = size
    if principal_point is None:
        principal_point = ((w - 1) / 2.0, (h - 1) / 2.0)
    cx, cy = principal_point
    return np.array([[focal_px, 0.0, cx], [0.0, focal_px, cy], [0.0, 0.0, 1.0]], dtype=np.float64)


@dataclass
class Camera:
    """A calibrated pinhole camera.

    Attributes
    ----------
    K : (3, 3) float64 intrinsics (pixels).
    R : (3, 3) float64 rotation world -> camera.
    t : (3,) float64 translation world -> camera (metres).
    size : (int, int) image (width, height) in pixels.
    dist : (5,) float64 OpenCV distortion ``[k1, k2, p1, p2, k3]`` (zeros = ideal pinhole).
    name : str view name.
    """

    K: np.ndarray
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    t: np.ndarray = field(default_factory=lambda: np.zeros(3))
    size: tuple = (640, 480)
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))
    name: str = ""

    def __post_init__(self):
        self.K = np.asarray(self.K, dtype=np.float64).reshape(3, 3)
        self.R = np.asarray(self.R, dtype=np.float64).reshape(3, 3)
        self.t = np.asarray(self.t, dtype=np.float64).reshape(3)
        self.dist = np.zeros(5) if self.dist is None else np.asarray(self.dist, dtype=np.float64).ravel()
        if self.dist.size < 5:
            self.dist = np.concatenate([self.dist, np.zeros(5 - self.dist.size)])
        self.size = (int(self.size[0]), int(self.size[1]))

    # ------------------------------------------------------------------ properties
    @property
    def focal(self) -> float:
        """Mean focal length in pixels."""
        return 0.5 * (self.K[0, 0] + self.K[1, 1])

    @property
    def center(self) -> np.ndarray:
        """(3,) camera centre in world coordinates: ``-R.T @ t``."""
        return -self.R.T @ self.t

    @property
    def axis(self) -> np.ndarray:
        """(3,) unit optical axis (viewing direction) in world coordinates."""
        return self.R[2].copy()

    @property
    def P(self) -> np.ndarray:
        """(3, 4) projection matrix ``K [R | t]``."""
        return self.K @ np.hstack([self.R, self.t[:, None]])

    def copy(self, **changes) -> "Camera":
        c = replace(self, K=self.K.copy(), R=self.R.copy(), t=self.t.copy(), dist=self.dist.copy())
        for k, v in changes.items():
            setattr(c, k, v)
        c.__post_init__()
        return c

    def scaled(self, s: float) -> "Camera":
        """The same physical camera for an image uniformly scaled by ``s`` (video downscale).

        Pixel centres map as ``x' = s * (x + 0.5) - 0.5``.
        """
        K = self.K.copy()
        K[0, 0] *= s
        K[1, 1] *= s
        K[0, 2] = s * (K[0, 2] + 0.5) - 0.5
        K[1, 2] = s * (K[1, 2] + 0.5) - 0.5
        size = (int(round(self.size[0] * s)), int(round(self.size[1] * s)))
        return self.copy(K=K, size=size)

    # ------------------------------------------------------------------ geometry
    def to_camera(self, X):
        """World points ``X: (N, 3)`` -> camera-frame points ``(N, 3)``."""
        X = np.asarray(X, dtype=np.float64)
        return X @ self.R.T + self.t

    def project(self, X, with_depth=False, distort=False):
        """Project world points to pixels.

        Parameters
        ----------
        X : (N, 3) float world points (metres).
        with_depth : bool, also return the camera-frame depth z (N,).
        distort : bool, apply ``self.dist`` (default: ideal pinhole pixels).

        Returns
        -------
        uv : (N, 2) float64 OpenCV pixel coordinates (NaN where z <= 0).
        depth : (N,) float64, only if ``with_depth``.
        """
        Xc = self.to_camera(X)
        z = Xc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xn = Xc[:, :2] / z[:, None]
        xn[z <= 0] = np.nan
        if distort and np.any(self.dist):
            xn = distort_normalized(xn, self.dist)
        uv = xn @ self.K[:2, :2].T + self.K[:2, 2]
        return (uv, z) if with_depth else uv

    def rays(self, uv):
        """Back-project pixels to world rays.

        Parameters
        ----------
        uv : (N, 2) ideal pinhole pixels.

        Returns
        -------
        origin : (3,) camera centre; directions : (N, 3) unit world directions.
        """
        uv = np.atleast_2d(np.asarray(uv, dtype=np.float64))
        h = np.hstack([uv, np.ones((len(uv), 1))])
        d_cam = np.linalg.solve(self.K, h.T).T
        d = d_cam @ self.R  # R.T @ d_cam for each row
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return self.center, d

    def in_image(self, uv, margin=0.0):
        """(N,) bool: pixel inside the image ([-0.5, w-0.5] x [-0.5, h-0.5]) shrunk by ``margin``."""
        uv = np.asarray(uv)
        w, h = self.size
        return ((uv[:, 0] >= -0.5 + margin) & (uv[:, 0] <= w - 0.5 - margin)
                & (uv[:, 1] >= -0.5 + margin) & (uv[:, 1] <= h - 0.5 - margin))

    # ------------------------------------------------------------------ serialisation
    def to_dict(self) -> dict:
        """The job-file camera format of ARCHITECTURE.md section 6 (plus size)."""
        return {"K": self.K.tolist(), "R": self.R.tolist(), "t": self.t.tolist(),
                "dist": self.dist.tolist(), "size": list(self.size)}

    @classmethod
    def from_dict(cls, d: dict, size=None, name="") -> "Camera":
        size = d.get("size", size)
        if size is None:
            K = np.asarray(d["K"], dtype=float)
            size = (int(round(2 * K[0, 2] + 1)), int(round(2 * K[1, 2] + 1)))
        return cls(K=d["K"], R=d.get("R", np.eye(3)), t=d.get("t", np.zeros(3)),
                   size=tuple(size), dist=d.get("dist"), name=name)


# ---------------------------------------------------------------------- rotations
def rodrigues(rvec):
    """Axis-angle ``(3,)`` -> rotation matrix ``(3, 3)`` (same as ``cv2.Rodrigues``)."""
    rvec = np.asarray(rvec, dtype=np.float64).ravel()
    th = np.linalg.norm(rvec)
    if th < 1e-12:
        k = rvec
        Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        return np.eye(3) + Kx
    k = rvec / th
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * Kx + (1 - np.cos(th)) * (Kx @ Kx)


def rotation_to_rvec(R):
    """Rotation matrix ``(3, 3)`` -> axis-angle ``(3,)`` (robust near 0 and pi)."""
    R = np.asarray(R, dtype=np.float64)
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_rotvec()


def rotation_angle_deg(Ra, Rb) -> float:
    """Angle in degrees of the relative rotation ``Ra @ Rb.T``."""
    c = (np.trace(Ra @ Rb.T) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def look_at(center, target, up=(0.0, 0.0, 1.0)):
    """World->camera rotation and translation of a camera at ``center`` looking at ``target``.

    Returns ``(R (3,3), t (3,))`` in the OpenCV convention (+y down in the image, so the world
    ``up`` vector appears upwards).
    """
    center = np.asarray(center, float)
    z = np.asarray(target, float) - center
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, np.array([0.0, 1.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ center


# ---------------------------------------------------------------------- distortion
def distort_normalized(xn, dist):
    """Apply OpenCV distortion to normalised coordinates ``(N, 2)``."""
    k1, k2, p1, p2, k3 = np.asarray(dist, float)[:5]
    x, y = xn[:, 0], xn[:, 1]
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 ** 2 + k3 * r2 ** 3
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([xd, yd], axis=1)


def undistort_pixels(uv, K, dist):
    """Remove lens distortion from pixels ``(N, 2)`` -> ideal pinhole pixels ``(N, 2)``.

    Uses ``cv2.undistortPoints`` when any coefficient is non-zero; identity otherwise.
    """
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    if dist is None or not np.any(dist):
        return uv.copy()
    import cv2

    out = cv2.undistortPoints(uv.reshape(-1, 1, 2), np.asarray(K, float), np.asarray(dist, float),
                              P=np.asarray(K, float))
    return out.reshape(-1, 2)
