"""Sliding-window features of Hahn et al. Sec. 3.1.

The window ``Z_t`` (Eq. 1) holds the last ``W`` smoothed wrist positions.
Two feature sets are extracted from it:

- transfer features: (i) the travelled distance along the window's
  trajectory, (ii) the maximum angle between two consecutive motion
  direction vectors;
- working-action features: the minimum distance over the window to each
  known 3D site.
"""

from __future__ import annotations

import numpy as np

# Steps shorter than this (metres) have no meaningful direction; their angle
# with a neighbour counts as 0 rather than as noise blown up to 180 degrees.
MIN_STEP_FOR_DIRECTION = 1e-4


def sliding_window(track: np.ndarray, t: int, W: int) -> np.ndarray:
    """Hahn et al. Eq. 1: ``Z_t = [p_(t-W+1), ..., p_t]`` as a (W, 3) array (needs t >= W-1)."""
    if t < W - 1:
        raise ValueError(f"window of size {W} needs frame t >= {W - 1}, got t={t}")
    return np.asarray(track[t - W + 1 : t + 1], dtype=float)


def transfer_features(window: np.ndarray) -> np.ndarray:
    """(travelled distance in metres, maximum angle in radians between consecutive motion directions).

    The two features of Hahn et al.'s transfer classifier (Sec. 3.1).
    """
    steps = np.diff(window, axis=0)
    lengths = np.linalg.norm(steps, axis=1)
    travelled = float(lengths.sum())
    if steps.shape[0] < 2:
        return np.array([travelled, 0.0])
    a, b = steps[:-1], steps[1:]
    la, lb = lengths[:-1], lengths[1:]
    ok = (la > MIN_STEP_FOR_DIRECTION) & (lb > MIN_STEP_FOR_DIRECTION)
    cos = np.einsum("ij,ij->i", a, b) / np.maximum(la * lb, 1e-300)
    angles = np.where(ok, np.arccos(np.clip(cos, -1.0, 1.0)), 0.0)
    return np.array([travelled, float(angles.max())])


def site_distances(window: np.ndarray, sites: np.ndarray) -> np.ndarray:
    """Minimum distance over the window to each site: (S,) metres (working-action features, Sec. 3.1)."""
    d = np.linalg.norm(window[:, None, :] - sites[None, :, :], axis=2)
    return d.min(axis=0)


def window_features(window: np.ndarray, sites: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Both feature vectors of one window: (transfer features (2,), site distances (S,))."""
    return transfer_features(window), site_distances(window, sites)


def all_windows(track: np.ndarray, W: int) -> np.ndarray:
    """Every window Z_t (Eq. 1) of a (T, 3) track, t = W-1 .. T-1: (T - W + 1, W, 3) (a read-only view)."""
    track = np.asarray(track, dtype=float)
    if track.shape[0] < W:
        return np.zeros((0, W, 3))
    return np.lib.stride_tricks.sliding_window_view(track, W, axis=0).transpose(0, 2, 1)


def transfer_features_batch(windows: np.ndarray) -> np.ndarray:
    """:func:`transfer_features` of n windows (n, W, 3) at once: (n, 2)."""
    steps = np.diff(windows, axis=1)
    lengths = np.linalg.norm(steps, axis=2)
    travelled = lengths.sum(axis=1)
    if steps.shape[1] < 2:
        return np.stack([travelled, np.zeros_like(travelled)], axis=1)
    a, b = steps[:, :-1], steps[:, 1:]
    la, lb = lengths[:, :-1], lengths[:, 1:]
    ok = (la > MIN_STEP_FOR_DIRECTION) & (lb > MIN_STEP_FOR_DIRECTION)
    cos = np.sum(a * b, axis=2) / np.maximum(la * lb, 1e-300)
    angles = np.where(ok, np.arccos(np.clip(cos, -1.0, 1.0)), 0.0)
    return np.stack([travelled, angles.max(axis=1)], axis=1)


def site_distances_batch(windows: np.ndarray, sites: np.ndarray) -> np.ndarray:
    """:func:`site_distances` of n windows at once: (n, S)."""
    d = np.linalg.norm(windows[:, :, None, :] - sites[None, None, :, :], axis=3)
    return d.min(axis=1)


def segment_distances(points: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance of each point (n, 3) to each line segment ``starts[m] -> ends[m]`` (m, 3), and where along it.

    Returns (distance (n, m) metres, position s (n, m) in [0, 1] of the
    nearest point of the segment).  The measured quantities of the
    path-based "known" test (docs/workcell.md): a transfer runs from one
    site to the next, so known motion stays near the segment between them.
    A zero-length segment is its start point.
    """
    points = np.atleast_2d(np.asarray(points, dtype=float))
    starts = np.atleast_2d(np.asarray(starts, dtype=float))
    chord = np.atleast_2d(np.asarray(ends, dtype=float)) - starts
    length2 = np.einsum("mk,mk->m", chord, chord)
    rel = points[:, None, :] - starts[None, :, :]
    s = np.clip(np.einsum("nmk,mk->nm", rel, chord) / np.where(length2 > 1e-12, length2, 1.0), 0.0, 1.0)
    off = rel - s[:, :, None] * chord[None, :, :]
    return np.sqrt(np.einsum("nmk,nmk->nm", off, off)), s


def approach_features(windows: np.ndarray, sites: np.ndarray, horizontal: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """How each window moves towards each site: (progress (n, S) metres, heading cosine (n, S)).

    ``progress`` is the decrease of the wrist's distance to the site over the
    window (first to last point), ``heading`` the cosine between the window's
    displacement and the direction from its first point to the site, in 3D
    or (``horizontal``) of their projections on the floor plane (world z is
    up, formats.md), where a transfer's lift does not turn it; used to return
    from safety mode when the wrist heads back to a site.
    """
    windows = np.asarray(windows, dtype=float)
    first, last = windows[:, 0, :], windows[:, -1, :]
    to_site = sites[None, :, :] - first[:, None, :]
    r0 = np.linalg.norm(to_site, axis=2)
    r1 = np.linalg.norm(sites[None, :, :] - last[:, None, :], axis=2)
    disp = last - first
    if horizontal:
        to_site = to_site * np.array([1.0, 1.0, 0.0])
        disp = disp * np.array([1.0, 1.0, 0.0])
    heading = np.einsum("nsk,nk->ns", to_site, disp) / np.maximum(np.linalg.norm(to_site, axis=2) * np.linalg.norm(disp, axis=1)[:, None], 1e-12)
    return r0 - r1, heading
