"""One operative hand seen by several calibrated cameras: the views correct each other.

Li et al. track the hand in one camera (II-A).  A tabletop package often
brings several synchronised, calibrated views of the same hand, and where
the hand is hidden in one of them -- behind the cup it holds, behind a
plant's leaves -- that view's tracker can only report the visible end of the
arm, a few pixels to a few tens of pixels short of the hand.  The other
views usually see it.  :func:`fuse_hand_views` treats the per-camera tracks
as measurements of one 3D point per frame:

1. for every pair of views with a hand, the point is triangulated (DLT) and
   reprojected into every view; the views within ``tolerance_px`` of the
   reprojection are that pair's inliers (RANSAC over all pairs, exhaustive:
   at most a handful of views);
2. the best pair's inliers (most, then the smallest summed error) give the
   refined point, triangulated from all of them;
3. where at least ``min_agree`` views agree, every view gets the
   reprojection of the point, if it falls inside its image: a view whose
   track is off the point or that has no hand gets the hand the others see,
   and the views that agree get the point estimated from all of them
   instead of their own blob's centroid, so the track is the same 3D motion
   in every view (each tracker's jitter -- a blob's centroid moving with the
   fingers, the visible part of a hand -- would otherwise be noise in the
   speed feature v).

Two views always agree up to the epipolar line, so agreement needs three
views by default: a consensus of two could be two trackers on the same
wrong thing (the other, resting hand is a 3D point too).  Frames without
that agreement keep every view's track as its tracker reported it.  Units:
pixels.
"""

from __future__ import annotations

from itertools import combinations
from typing import Mapping, Sequence

import numpy as np

from ..geometry import Camera
from . import REFERENCE_WIDTH


def _null_vectors(A: np.ndarray) -> np.ndarray:
    """Homogeneous least-squares solutions of A X = 0, batched: A (..., rows, 4) -> X (..., 3) (NaN if at infinity)."""
    _, _, vt = np.linalg.svd(A)
    X = vt[..., -1, :]
    w = X[..., 3:4]
    with np.errstate(divide="ignore", invalid="ignore"):
        out = X[..., :3] / w
    return np.where(np.abs(w) > 1e-12, out, np.nan)


def _dlt_rows(P: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """The two DLT rows per view: P (C, 3, 4), uv (T, C, 2) -> (T, C, 2, 4), normalised, zero for views without a point."""
    rows = np.stack([uv[..., 0:1] * P[None, :, 2] - P[None, :, 0],
                     uv[..., 1:2] * P[None, :, 2] - P[None, :, 1]], axis=-2)
    norm = np.linalg.norm(rows, axis=-1, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        rows = rows / norm
    return np.where(np.isfinite(rows), rows, 0.0)


def _reproject(cameras: Sequence[Camera], X: np.ndarray) -> np.ndarray:
    """World points X (T, 3) -> pixels (T, C, 2) in every camera (NaN behind a camera or where X is NaN)."""
    return np.stack([cam.project(X) for cam in cameras], axis=1)


def fuse_hand_views(hand_xy: Mapping[str, np.ndarray], cameras: Mapping[str, Camera], *,
                    tolerance_px: float = 6.0, min_agree: int = 3, reference_width: int = REFERENCE_WIDTH) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Correct each view's hand track by the others' (multi-view consistency of one 3D hand point per frame).

    ``hand_xy``: camera -> (T, 2) pixels, NaN where that view has no hand;
    ``cameras``: the same ids, calibrated.  ``tolerance_px`` is the
    reprojection error below which a view agrees, at ``reference_width``
    (scaled with each camera's width).  Returns the corrected tracks and,
    per camera, a boolean (T,) mask of the frames that were replaced.
    Cameras without calibration, or fewer than ``min_agree`` of them, leave
    the tracks as they are.  (Replacing only the views off the point, and
    keeping the agreeing views' own tracks, was measured too: PER 33.2 %
    against 25.7 % on the recognition run of docs/results/vision.md.)
    """
    if min_agree < 2:
        raise ValueError(f"min_agree must be at least 2 (two views fix a point), got {min_agree}")
    if tolerance_px <= 0:
        raise ValueError(f"tolerance_px must be positive, got {tolerance_px}")
    ids = [c for c in hand_xy if c in cameras]
    out = {c: np.array(v, dtype=float, copy=True) for c, v in hand_xy.items()}
    replaced = {c: np.zeros(len(v), bool) for c, v in hand_xy.items()}
    if len(ids) < max(min_agree, 2):
        return out, replaced
    lengths = {len(hand_xy[c]) for c in ids}
    if len(lengths) != 1:
        raise ValueError(f"the cameras' hand tracks differ in length: { {c: len(hand_xy[c]) for c in ids} }")
    cams = [cameras[c] for c in ids]
    uv = np.stack([np.asarray(hand_xy[c], dtype=float) for c in ids], axis=1)  # (T, C, 2)
    T, C = uv.shape[:2]
    if T == 0:
        return out, replaced
    has = np.all(np.isfinite(uv), axis=-1)  # (T, C)
    tol = tolerance_px * np.array([cam.width / reference_width for cam in cams])  # (C,)
    P = np.stack([cam.P for cam in cams])
    rows = _dlt_rows(P, uv)  # (T, C, 2, 4)

    best_n = np.zeros(T, int)
    best_err = np.full(T, np.inf)
    best_in = np.zeros((T, C), bool)
    for i, j in combinations(range(C), 2):
        X = _null_vectors(np.concatenate([rows[:, i], rows[:, j]], axis=1))  # (T, 3)
        proj = _reproject(cams, X)
        err = np.hypot(*(proj - uv).transpose(2, 0, 1))  # (T, C), NaN where either is missing
        inl = has & (err <= tol[None]) & has[:, [i]] & has[:, [j]]
        n = inl.sum(axis=1)
        e = np.where(inl, err, 0.0).sum(axis=1)
        better = (n > best_n) | ((n == best_n) & (n > 0) & (e < best_err))
        best_n = np.where(better, n, best_n)
        best_err = np.where(better, e, best_err)
        best_in[better] = inl[better]

    X = _null_vectors((rows * best_in[..., None, None]).reshape(T, 2 * C, 4))
    agreed = best_n >= min_agree
    if not agreed.any():
        return out, replaced
    X[~agreed] = np.nan
    proj = _reproject(cams, X)
    inside = np.stack([cam.in_image(proj[:, k]) for k, cam in enumerate(cams)], axis=1)  # False where NaN
    fill = agreed[:, None] & inside  # (T, C)
    for k, c in enumerate(ids):
        out[c][fill[:, k]] = proj[fill[:, k], k]
        replaced[c] = fill[:, k].copy()
    return out, replaced
