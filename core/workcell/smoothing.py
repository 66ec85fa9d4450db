"""Kalman smoothing of the 3D wrist trajectory (Hahn et al. Sec. 3.1, pre-processing).

"noise and outliers in the trajectory data are reduced by applying a Kalman
Filter based smoothing procedure [...] The kinematic model of the Kalman
Filter is a constant-velocity model."

State ``x = (X, Y, Z, vX, vY, vZ)`` in metres and metres/second; the
measurement is the tracked wrist position.  Frames where tracking was lost
(NaN rows of ``limb3d.csv``) are bridged by prediction only: they never enter
as measurements.  A gap longer than ``max_gap`` frames resets the filter, so
the first position after it starts a fresh track instead of being pulled
towards an extrapolation that has long lost its meaning.

The live path (:class:`WristSmoother`) is causal.  :func:`smooth_track` runs
the same filter over a whole sequence and, with ``rts=True``, adds the
Rauch-Tung-Striebel backward pass for offline analysis.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np
from filterpy.kalman import KalmanFilter


@dataclass(frozen=True)
class KalmanParams:
    """Noise model of the constant-velocity filter.

    ``measurement_std``: tracking noise of one wrist coordinate, metres.
    ``accel_std``: white-noise acceleration driving the velocity, m/s^2
    (discrete white-noise acceleration model, Bar-Shalom).
    ``max_gap``: longest run of lost frames bridged by prediction; a longer
    run resets the filter at the next measurement.
    """

    measurement_std: float = 0.012
    accel_std: float = 4.0
    max_gap: int = 8

    def __post_init__(self) -> None:
        if not (self.measurement_std > 0 and np.isfinite(self.measurement_std)):
            raise ValueError(f"measurement_std must be a positive number of metres, got {self.measurement_std!r}")
        if not (self.accel_std > 0 and np.isfinite(self.accel_std)):
            raise ValueError(f"accel_std must be a positive number of m/s^2, got {self.accel_std!r}")
        if int(self.max_gap) < 0:
            raise ValueError(f"max_gap must be >= 0 frames, got {self.max_gap!r}")


def constant_velocity_filter(dt: float, params: KalmanParams) -> KalmanFilter:
    """A filterpy KalmanFilter with Hahn et al.'s constant-velocity kinematic model in 3D.

    ``F`` advances position by ``v dt``; ``Q`` is the discrete white-noise
    acceleration covariance ``G G^T accel_std^2`` with ``G = (dt^2/2, dt)``
    per axis; ``H`` picks the position; ``R = measurement_std^2 I``.
    """
    if not (dt > 0 and np.isfinite(dt)):
        raise ValueError(f"time step dt must be positive, got {dt!r}")
    kf = KalmanFilter(dim_x=6, dim_z=3)
    F = np.eye(6)
    F[0:3, 3:6] = dt * np.eye(3)
    g = np.array([0.5 * dt * dt, dt])
    q1 = np.outer(g, g) * params.accel_std**2
    Q = np.zeros((6, 6))
    for axis in range(3):
        idx = [axis, axis + 3]
        Q[np.ix_(idx, idx)] = q1
    kf.F = F
    kf.Q = Q
    kf.H = np.hstack([np.eye(3), np.zeros((3, 3))])
    kf.R = np.eye(3) * params.measurement_std**2
    kf.P = np.eye(6)
    return kf


def _initial_covariance(params: KalmanParams) -> np.ndarray:
    # position known to the measurement noise, velocity to a brisk hand speed (1 m/s)
    return np.diag([params.measurement_std**2] * 3 + [1.0] * 3)


class WristSmoother:
    """Causal, frame-by-frame constant-velocity Kalman filter of the wrist.

    ``step(z)`` takes one tracked position (3,) or NaNs when lost and returns
    the filtered position, or None before the first measurement and after a
    gap longer than ``params.max_gap`` (the track is then considered lost).
    ``gap`` counts the lost frames since the last measurement.
    """

    def __init__(self, dt: float, params: KalmanParams = KalmanParams()):
        self.dt = float(dt)
        self.params = params
        self.kf = constant_velocity_filter(self.dt, params)
        self.initialised = False
        self.gap = 0

    def reset(self) -> None:
        self.initialised = False
        self.gap = 0

    def step(self, z: np.ndarray) -> Optional[np.ndarray]:
        z = np.asarray(z, dtype=float).reshape(3)
        measured = bool(np.all(np.isfinite(z)))
        if not measured:
            self.gap += 1
            if not self.initialised or self.gap > self.params.max_gap:
                self.initialised = False
                return None
            self.kf.predict()  # bridge the gap by prediction only
            return self.kf.x[0:3].copy()
        if not self.initialised:
            self.kf.x = np.concatenate([z, np.zeros(3)])
            self.kf.P = _initial_covariance(self.params)
            self.initialised = True
        else:
            self.kf.predict()
            self.kf.update(z)
        self.gap = 0
        return self.kf.x[0:3].copy()


def smooth_track(points: np.ndarray, dt: float, params: KalmanParams = KalmanParams(), *, rts: bool = False) -> np.ndarray:
    """Smooth a whole (T, 3) track; NaN rows are bridged, never measured.

    Causal filtering by default (the same numbers :class:`WristSmoother`
    gives frame by frame); ``rts=True`` adds the Rauch-Tung-Striebel
    backward pass (offline analysis only: it looks into the future).  Runs
    that are lost longer than ``params.max_gap`` stay NaN and split the
    track into independently smoothed pieces.
    """
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"smooth_track needs a (T, 3) array of positions, got shape {pts.shape}")
    out = np.full_like(pts, np.nan)
    smoother = WristSmoother(dt, params)
    if not rts:
        for t in range(pts.shape[0]):
            p = smoother.step(pts[t])
            if p is not None:
                out[t] = p
        return out
    # RTS: filter each bridged piece forward with filterpy's batch filter, then smooth it backwards
    valid = np.all(np.isfinite(pts), axis=1)
    for start, stop in _pieces(valid, params.max_gap):
        kf = constant_velocity_filter(dt, params)
        kf.x = np.concatenate([pts[start], np.zeros(3)])
        kf.P = _initial_covariance(params)
        zs = [pts[t] if valid[t] else None for t in range(start + 1, stop)]
        if not zs:
            out[start] = pts[start]
            continue
        means, covs, _, _ = kf.batch_filter(zs)
        means = np.concatenate([kf_x0(pts[start])[None], means[:, :, 0] if means.ndim == 3 else means], axis=0)
        covs = np.concatenate([_initial_covariance(params)[None], covs], axis=0)
        xs, _, _, _ = kf.rts_smoother(means[:, :, None], covs)
        out[start:stop] = xs[:, 0:3, 0]
    return out


def kf_x0(p: np.ndarray) -> np.ndarray:
    return np.concatenate([p, np.zeros(3)])


def _pieces(valid: np.ndarray, max_gap: int) -> list[tuple[int, int]]:
    """[start, stop) ranges that begin and end with a measurement and hold no gap longer than max_gap."""
    idx = np.flatnonzero(valid)
    if idx.size == 0:
        return []
    pieces = []
    start = prev = int(idx[0])
    for i in idx[1:]:
        i = int(i)
        if i - prev - 1 > max_gap:
            pieces.append((start, prev + 1))
            start = i
        prev = i
    pieces.append((start, prev + 1))
    return pieces
