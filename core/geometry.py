"""Camera geometry both papers rest on.

- The pinhole camera in the OpenCV convention (``x_cam = R @ x_world + t``,
  pixel = ``K @ x_cam / z``), built from the view parameters of Li et al.
  Table I (distance to table, height, pan, tilt).
- The object-vicinity ellipse of Li et al. Eq. 2.
- Multi-view linear triangulation (DLT).
- Absolute orientation with unit quaternions (Horn 1987, Hahn et al. [10]),
  used to normalise trajectories for translation, rotation and scale.

World frame: metres, right-handed, z up; for the tabletop the table top is z = 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def intrinsics(focal_px: float, width: int, height: int, cx: float | None = None, cy: float | None = None) -> np.ndarray:
    """K for square pixels, principal point at the image centre unless given."""
    cx = (width / 2.0) if cx is None else cx
    cy = (height / 2.0) if cy is None else cy
    return np.array([[focal_px, 0.0, cx], [0.0, focal_px, cy], [0.0, 0.0, 1.0]])


def look_rotation(pan_deg: float, tilt_deg: float) -> np.ndarray:
    """World->camera rotation for a camera panned about world z and tilted down.

    pan 0 looks along world +y; positive pan turns the view towards +x
    (clockwise seen from above); tilt is the downward angle from horizontal.
    Rows are the camera axes (x right, y down, z forward) in world coordinates.
    """
    p, c = math.radians(pan_deg), math.radians(tilt_deg)
    forward_h = np.array([math.sin(p), math.cos(p), 0.0])
    right = np.array([math.cos(p), -math.sin(p), 0.0])
    forward = math.cos(c) * forward_h + math.sin(c) * np.array([0.0, 0.0, -1.0])
    down = np.cross(forward, right)
    return np.vstack([right, down, forward])


@dataclass
class Camera:
    """A calibrated pinhole camera. ``K`` in pixels, ``R``/``t`` world->camera, ``t`` in metres."""

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    width: int
    height: int

    def __post_init__(self) -> None:
        self.K = np.asarray(self.K, dtype=float).reshape(3, 3)
        self.R = np.asarray(self.R, dtype=float).reshape(3, 3)
        self.t = np.asarray(self.t, dtype=float).reshape(3)

    @classmethod
    def from_view(
        cls,
        *,
        distance_m: float,
        height_m: float,
        pan_deg: float,
        tilt_deg: float,
        focal_px: float,
        width: int = 320,
        height: int = 240,
        target_xy: tuple[float, float] = (0.0, 0.0),
    ) -> "Camera":
        """A camera ``distance_m`` (horizontal) from ``target_xy`` and ``height_m`` above z = 0,
        looking towards the target with the given pan and downward tilt (Li et al. Table I)."""
        R = look_rotation(pan_deg, tilt_deg)
        p = math.radians(pan_deg)
        centre = np.array([target_xy[0] - distance_m * math.sin(p), target_xy[1] - distance_m * math.cos(p), height_m])
        return cls(intrinsics(focal_px, width, height), R, -R @ centre, width, height)

    @classmethod
    def from_spec(cls, spec) -> "Camera":
        """From a :class:`core.formats.CameraSpec` that carries R and t."""
        if spec.R is None or spec.t is None:
            raise ValueError(f"camera {spec.id!r} has no extrinsics R, t")
        return cls(np.asarray(spec.K), np.asarray(spec.R), np.asarray(spec.t), spec.width, spec.height)

    @property
    def centre(self) -> np.ndarray:
        """Optical centre in world coordinates, ``-R^T t``."""
        return -self.R.T @ self.t

    @property
    def P(self) -> np.ndarray:
        """3x4 projection matrix ``K [R | t]``."""
        return self.K @ np.hstack([self.R, self.t[:, None]])

    def to_camera(self, X: np.ndarray) -> np.ndarray:
        X = np.asarray(X, dtype=float)
        return X @ self.R.T + self.t

    def project(self, X: np.ndarray) -> np.ndarray:
        """World points (..., 3) -> pixels (..., 2). Points behind the camera give NaN."""
        Xc = self.to_camera(X)
        z = Xc[..., 2:3]
        uvw = Xc @ self.K.T
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = uvw[..., :2] / uvw[..., 2:3]
        return np.where(z > 1e-9, uv, np.nan)

    def depth(self, X: np.ndarray) -> np.ndarray:
        return self.to_camera(X)[..., 2]

    def ray(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Back-projection: the world ray (origin, unit direction) through pixels (..., 2)."""
        uv = np.asarray(uv, dtype=float)
        homog = np.concatenate([uv, np.ones(uv.shape[:-1] + (1,))], axis=-1)
        d_cam = homog @ np.linalg.inv(self.K).T
        d_world = d_cam @ self.R  # R^T d
        d_world /= np.linalg.norm(d_world, axis=-1, keepdims=True)
        return np.broadcast_to(self.centre, d_world.shape).copy(), d_world

    def backproject(self, uv: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Pixels (..., 2) at camera depth z (...) -> world points (..., 3)."""
        uv = np.asarray(uv, dtype=float)
        depth = np.asarray(depth, dtype=float)
        homog = np.concatenate([uv, np.ones(uv.shape[:-1] + (1,))], axis=-1)
        Xc = (homog @ np.linalg.inv(self.K).T) * depth[..., None]
        return (Xc - self.t) @ self.R

    def backproject_to_plane(self, uv: np.ndarray, z: float = 0.0) -> np.ndarray:
        """Intersect the rays through pixels with the horizontal plane ``Z = z`` (NaN if parallel/behind)."""
        o, d = self.ray(uv)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (z - o[..., 2]) / d[..., 2]
        s = np.where(s > 0, s, np.nan)
        return o + d * s[..., None]

    def in_image(self, uv: np.ndarray, margin: float = 0.0) -> np.ndarray:
        uv = np.asarray(uv)
        return (uv[..., 0] >= -margin) & (uv[..., 0] < self.width + margin) & (uv[..., 1] >= -margin) & (uv[..., 1] < self.height + margin)


def vicinity_ellipse(
    centre_xy: tuple[float, float],
    radius_px: float,
    beta: float,
    focal_px: float,
    tilt_deg: float,
    principal_point: tuple[float, float],
) -> tuple[float, float]:
    """Semi-axes (a, b) of an object's projected vicinity, Li et al. Eq. 2.

    ``a = r * beta * cos(arctan(o'_x / f))``,
    ``b = r * beta * sin(c_t + arctan(o'_y / f))``,
    where ``(o'_x, o'_y)`` is the object's offset to the image centre (y down,
    so an object below the centre is seen more steeply and gets a larger b),
    ``r`` its radius in the image, ``f`` the focal length in pixels and
    ``c_t`` the camera's downward tilt.
    """
    ox = centre_xy[0] - principal_point[0]
    oy = centre_xy[1] - principal_point[1]
    a = radius_px * beta * math.cos(math.atan(ox / focal_px))
    b = radius_px * beta * math.sin(math.radians(tilt_deg) + math.atan(oy / focal_px))
    return a, max(b, 1e-6)


def vicinity_ellipses(
    centres: np.ndarray, radii: np.ndarray, beta: float, focal_px: float, tilt_deg: float, principal_point: tuple[float, float]
) -> np.ndarray:
    """Vectorised Li et al. Eq. 2 for many objects: centres (n, 2), radii (n,) -> (n, 2) semi-axes."""
    centres = np.asarray(centres, dtype=float).reshape(-1, 2)
    radii = np.asarray(radii, dtype=float).reshape(-1)
    ox = centres[:, 0] - principal_point[0]
    oy = centres[:, 1] - principal_point[1]
    a = radii * beta * np.cos(np.arctan(ox / focal_px))
    b = radii * beta * np.sin(math.radians(tilt_deg) + np.arctan(oy / focal_px))
    return np.stack([a, np.maximum(b, 1e-6)], axis=1)


def triangulate(cameras: list[Camera], uvs: np.ndarray) -> np.ndarray:
    """Linear multi-view triangulation (DLT) of one point seen at pixels ``uvs`` (n_views, 2).

    Views with NaN pixels are skipped; fewer than two valid views give NaN.
    """
    uvs = np.asarray(uvs, dtype=float)
    rows = []
    for cam, uv in zip(cameras, uvs):
        if not np.all(np.isfinite(uv)):
            continue
        P = cam.P
        rows.append(uv[0] * P[2] - P[0])
        rows.append(uv[1] * P[2] - P[1])
    if len(rows) < 4:
        return np.full(3, np.nan)
    A = np.asarray(rows)
    A /= np.linalg.norm(A, axis=1, keepdims=True)
    _, _, vt = np.linalg.svd(A)
    X = vt[-1]
    if abs(X[3]) < 1e-12:
        return np.full(3, np.nan)
    return X[:3] / X[3]


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion (w, x, y, z)."""
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


@dataclass
class Similarity:
    """``B ≈ scale * R @ A + t``."""

    scale: float
    R: np.ndarray
    t: np.ndarray

    def apply(self, X: np.ndarray) -> np.ndarray:
        return self.scale * (np.asarray(X) @ self.R.T) + self.t


def absolute_orientation(A: np.ndarray, B: np.ndarray, *, with_scale: bool = True, symmetric_scale: bool = True) -> Similarity:
    """Closed-form absolute orientation with unit quaternions (Horn, JOSA A 4(4), 1987).

    Finds scale s, rotation R and translation t minimising ``sum |B_i - (s R A_i + t)|^2``.
    The rotation is the eigenvector of the largest eigenvalue of Horn's
    symmetric 4x4 matrix N built from ``M = sum a'_i b'_i^T`` (Horn Eq. 4.x);
    the scale is Horn's symmetric form ``sqrt(sum|b'|^2 / sum|a'|^2)`` by
    default (it does not depend on which set is the reference), else the
    asymmetric least-squares one.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    if A.shape != B.shape or A.ndim != 2 or A.shape[1] != 3:
        raise ValueError(f"absolute_orientation needs two (n, 3) point sets of equal shape, got {A.shape} and {B.shape}")
    if A.shape[0] < 3:
        raise ValueError("absolute_orientation needs at least 3 point pairs")
    ca, cb = A.mean(axis=0), B.mean(axis=0)
    a, b = A - ca, B - cb
    M = a.T @ b
    Sxx, Sxy, Sxz = M[0]
    Syx, Syy, Syz = M[1]
    Szx, Szy, Szz = M[2]
    N = np.array(
        [
            [Sxx + Syy + Szz, Syz - Szy, Szx - Sxz, Sxy - Syx],
            [Syz - Szy, Sxx - Syy - Szz, Sxy + Syx, Szx + Sxz],
            [Szx - Sxz, Sxy + Syx, -Sxx + Syy - Szz, Syz + Szy],
            [Sxy - Syx, Szx + Sxz, Syz + Szy, -Sxx - Syy + Szz],
        ]
    )
    vals, vecs = np.linalg.eigh(N)
    q = vecs[:, np.argmax(vals)]
    R = quaternion_to_matrix(q)
    if with_scale:
        sa = float(np.sum(a * a))
        if sa < 1e-18:
            s = 1.0
        elif symmetric_scale:
            s = math.sqrt(float(np.sum(b * b)) / sa)
        else:
            s = float(np.sum(b * (a @ R.T))) / sa
    else:
        s = 1.0
    t = cb - s * (R @ ca)
    return Similarity(s, R, t)
