"""The camera model shared by the simulator and the front end.

A pinhole camera in the OpenCV frame (z forward = body x, x right = -body y,
y down), mounted at `height_m` above the floor and `forward_offset_m` ahead of
the robot's rotation centre (DESIGN.md, "Conventions"). Real mounts are not
ideal: the physical camera may be pitched and rolled against the
level "ideal" camera, and its lens distorts with OpenCV's radial-tangential
model (k1, k2, p1, p2, k3).

Two frames matter:
- the physical camera frame `c`: where pixels are measured;
- the ideal camera frame `i`: level, z along body x; the planar model of the
  thesis (seed slides 13-15) holds here.
`iRc` rotates physical-camera vectors into the ideal frame. The simulator uses
the true tilt; the front end uses the tilt it calibrated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from visnav.errors import VisnavError


class CameraModelError(VisnavError, ValueError):
    """A camera parameter is out of range."""


def tilt_rotation(pitch_rad: float, roll_rad: float) -> np.ndarray:
    """(3, 3) `iRc` for a camera pitched down by `pitch_rad` and rolled by `roll_rad`.

    Roll is about the optical axis (positive = image content turns clockwise as
    the camera turns counter-clockwise seen from behind), pitch about the
    camera x axis (positive = optical axis tilted towards the floor).
    """
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    # optical axis (0,0,1) in the ideal frame -> (0, sin p, cos p): y is down.
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cp, sp], [0.0, -sp, cp]])
    rz = np.array([[cr, -sr, 0.0], [sr, cr, 0.0], [0.0, 0.0, 1.0]])
    return rx @ rz


@dataclass(frozen=True)
class PinholeCamera:
    """Intrinsics, distortion and mount of the robot's single forward camera.

    Attributes:
        width_px, height_px: image size.
        fx_px, fy_px, cx_px, cy_px: pinhole intrinsics (pixels); the principal point defaults to
            the image centre ((width_px - 1) / 2, (height_px - 1) / 2: pixel centres at integers).
        height_m: optical centre above the floor.
        forward_offset_m: optical centre ahead of the robot's rotation centre (body x).
        dist_coeffs: (k1, k2, p1, p2, k3), OpenCV radial-tangential; zeros = ideal lens.
        pitch_rad, roll_rad: mount tilt of the physical camera against the level one.
        planar_motion: the planar model of seed slides 13-15 holds in the levelled frame (True unless
            a calibration measured the floor tilting under the robot: `frontend.calibration`); the
            front end then takes the general estimate for every relative pose.
    """

    width_px: int = 640
    height_px: int = 480
    fx_px: float = 500.0
    fy_px: float = 500.0
    cx_px: float | None = None
    cy_px: float | None = None
    height_m: float = 0.5
    forward_offset_m: float = 0.0
    dist_coeffs: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    pitch_rad: float = 0.0
    roll_rad: float = 0.0
    planar_motion: bool = True

    def __post_init__(self) -> None:
        if self.width_px <= 0 or self.height_px <= 0:
            raise CameraModelError(f"image size must be positive, got {self.width_px}x{self.height_px}")
        if self.cx_px is None:
            object.__setattr__(self, "cx_px", (self.width_px - 1) / 2.0)
        if self.cy_px is None:
            object.__setattr__(self, "cy_px", (self.height_px - 1) / 2.0)
        vals = (self.fx_px, self.fy_px, self.cx_px, self.cy_px, self.height_m, self.forward_offset_m,
                self.pitch_rad, self.roll_rad, *self.dist_coeffs)
        if not all(math.isfinite(v) for v in vals):
            raise CameraModelError("camera parameters must be finite")
        if self.fx_px <= 0 or self.fy_px <= 0:
            raise CameraModelError(f"focal lengths must be positive, got fx={self.fx_px} fy={self.fy_px}")
        if len(self.dist_coeffs) != 5:
            raise CameraModelError("dist_coeffs must be (k1, k2, p1, p2, k3)")

    @classmethod
    def from_size(cls, width_px: int, height_px: int, focal_px: float, **kw) -> PinholeCamera:
        """A camera of this image size and focal length (square pixels, principal point at the centre);
        `kw`: any other attribute (e.g. `dist_coeffs`, `height_m`)."""
        return cls(width_px=int(width_px), height_px=int(height_px), fx_px=float(focal_px), fy_px=float(focal_px), **kw)

    # ------------------------------------------------------------------ basics
    @property
    def K(self) -> np.ndarray:
        """(3, 3) intrinsic matrix."""
        return np.array([[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]])

    @property
    def dist(self) -> np.ndarray:
        """(5,) distortion coefficients as OpenCV wants them."""
        return np.asarray(self.dist_coeffs, dtype=float)

    @property
    def is_distorted(self) -> bool:
        return any(c != 0.0 for c in self.dist_coeffs)

    @property
    def is_tilted(self) -> bool:
        return self.pitch_rad != 0.0 or self.roll_rad != 0.0

    @property
    def iRc(self) -> np.ndarray:
        """(3, 3) rotation from the physical camera frame into the level ideal frame."""
        return tilt_rotation(self.pitch_rad, self.roll_rad)

    @property
    def hfov_rad(self) -> float:
        return 2.0 * math.atan2(self.width_px / 2.0, self.fx_px)

    def ideal(self) -> PinholeCamera:
        """The same camera with no tilt and no distortion."""
        return replace(self, dist_coeffs=(0.0,) * 5, pitch_rad=0.0, roll_rad=0.0)

    def with_tilt(self, pitch_rad: float, roll_rad: float) -> PinholeCamera:
        """The same camera with a (calibrated) mount tilt."""
        return replace(self, pitch_rad=float(pitch_rad), roll_rad=float(roll_rad))

    def with_planar_motion(self, planar_motion: bool) -> PinholeCamera:
        """The same camera, marked as moving (or not) under the planar model."""
        return replace(self, planar_motion=bool(planar_motion))

    # ------------------------------------------------------------- geometry
    @staticmethod
    def body_to_ideal(points_b: np.ndarray, height_m: float, forward_offset_m: float) -> np.ndarray:
        """(N, 3) body points (x fwd, y left, z up, z=0 on the floor) -> (N, 3) ideal-camera points."""
        p = np.asarray(points_b, dtype=float).reshape(-1, 3)
        return np.stack([-p[:, 1], height_m - p[:, 2], p[:, 0] - forward_offset_m], axis=1)

    def world_to_ideal(self, points_w: np.ndarray, wTb: tuple[float, float, float]) -> np.ndarray:
        """(N, 3) world points (x, y, z up) seen from robot pose wTb=(x, y, theta) -> (N, 3) ideal-camera points."""
        x, y, th = wTb
        p = np.asarray(points_w, dtype=float).reshape(-1, 3)
        c, s = math.cos(th), math.sin(th)
        dx, dy = p[:, 0] - x, p[:, 1] - y
        pb = np.stack([c * dx + s * dy, -s * dx + c * dy, p[:, 2]], axis=1)
        return self.body_to_ideal(pb, self.height_m, self.forward_offset_m)

    def project_ideal(self, points_i: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ideal-camera points -> ((N, 2) pixels of the physical camera, (N,) bool in front and in image).

        Applies the mount tilt and the lens distortion, so it is what the
        physical sensor sees.
        """
        p = np.asarray(points_i, dtype=float).reshape(-1, 3)
        pc = p @ self.iRc  # c = iRc^T i  (row vectors)
        in_front = pc[:, 2] > 1e-9
        z = np.where(in_front, pc[:, 2], 1.0)
        xn = np.stack([pc[:, 0] / z, pc[:, 1] / z], axis=1)
        px = self.distort_normalized(xn)
        u = px @ np.array([[self.fx_px, 0.0], [0.0, self.fy_px]]) + np.array([self.cx_px, self.cy_px])
        in_img = ((u[:, 0] >= -0.5) & (u[:, 0] <= self.width_px - 0.5)
                  & (u[:, 1] >= -0.5) & (u[:, 1] <= self.height_px - 0.5))
        return u, in_front & in_img

    def project_world(self, points_w: np.ndarray, wTb: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
        """World points seen from pose wTb -> (pixels (N, 2), visible mask (N,))."""
        return self.project_ideal(self.world_to_ideal(points_w, wTb))

    def distort_normalized(self, xn: np.ndarray) -> np.ndarray:
        """(N, 2) undistorted normalised coordinates -> (N, 2) distorted normalised coordinates."""
        xn = np.asarray(xn, dtype=float).reshape(-1, 2)
        if not self.is_distorted:
            return xn.copy()
        k1, k2, p1, p2, k3 = self.dist_coeffs
        x, y = xn[:, 0], xn[:, 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return np.stack([xd, yd], axis=1)

    def undistort_pixels(self, px: np.ndarray) -> np.ndarray:
        """(N, 2) measured pixels -> (N, 2) undistorted normalised coordinates of the physical camera."""
        px = np.asarray(px, dtype=float).reshape(-1, 2)
        if px.size and not np.all(np.isfinite(px)):
            raise CameraModelError("pixel coordinates must be finite")
        if not self.is_distorted:
            return (px - np.array([self.cx_px, self.cy_px])) / np.array([self.fx_px, self.fy_px])
        if px.shape[0] == 0:
            return px.copy()
        # OpenCV's default is 5 fixed iterations, visibly short at the corners
        # with k1 = -0.25; iterate to convergence instead.
        out = cv2.undistortPoints(px.reshape(-1, 1, 2), self.K, self.dist, None, np.eye(3), np.eye(3),
                                  (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-9))
        return out.reshape(-1, 2)

    def pixels_to_ideal_rays(self, px: np.ndarray) -> np.ndarray:
        """(N, 2) measured pixels -> (N, 3) unit bearing vectors in the level ideal frame.

        Undistorts with the lens model, then rotates by this camera's `iRc`
        (for the front end: the calibrated tilt), so the planar model holds.
        """
        xn = self.undistort_pixels(px)
        rays = np.concatenate([xn, np.ones((xn.shape[0], 1))], axis=1) @ self.iRc.T
        return rays / np.linalg.norm(rays, axis=1, keepdims=True)

    def pixels_to_ideal_normalized(self, px: np.ndarray) -> np.ndarray:
        """(N, 2) measured pixels -> (N, 2) normalised coordinates (x/z, y/z) in the level ideal frame."""
        r = self.pixels_to_ideal_rays(px)
        return r[:, :2] / r[:, 2:3]
