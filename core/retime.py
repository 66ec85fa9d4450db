"""Observations and labels of a package resampled to another frame rate.

The recognisers' features are per frame (Li et al.'s v is the change of d
from one frame to the next; an HMM state lasts a number of frames), so a
model only reads sequences at the frame rate it was trained at.  A package
recorded at another rate is resampled to the model's rate before
recognition, and the frames of what is detected are mapped back.

Hand positions are interpolated linearly in time (a frame next to an
unknown one stays unknown: no hand is invented across a gap); object
detections are taken from the nearest source frame (an object is present or
absent, never half present); labels move to the nearest frame of the new
rate, tolerances with them.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from .formats import DEFAULT_TOLERANCE_FRAMES, Annotations, HandTable, LimbTable, ObjectTable, SequencePackage

#: frame rates closer than this (relative) are the same rate: no resampling
SAME_RATE = 1e-3


def same_rate(a: float, b: float) -> bool:
    return abs(a - b) <= SAME_RATE * max(a, b)


def _check_rates(src_fps: float, dst_fps: float) -> None:
    for name, v in (("source fps", src_fps), ("target fps", dst_fps)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be a positive number, got {v!r}")


def retimed_frame_count(frame_count: int, src_fps: float, dst_fps: float) -> int:
    """Frames of the resampled sequence: the same duration, first frames aligned at t = 0."""
    _check_rates(src_fps, dst_fps)
    if frame_count <= 0:
        return 0
    return int(math.floor((frame_count - 1) * dst_fps / src_fps + 1e-9)) + 1


def to_source_frame(frame: int, src_fps: float, dst_fps: float, frame_count: int) -> int:
    """The source frame nearest to frame ``frame`` of the resampled sequence."""
    return int(min(max(round(frame * src_fps / dst_fps), 0), frame_count - 1))


def retime_series(values: np.ndarray, src_fps: float, dst_fps: float) -> np.ndarray:
    """(T, ...) per-frame values at ``src_fps`` -> (T', ...) at ``dst_fps``, linear in time.

    A new frame between two source frames where either is unknown (NaN) is
    unknown: no position is invented across a gap.
    """
    _check_rates(src_fps, dst_fps)
    values = np.asarray(values, dtype=float)
    T = values.shape[0]
    n = retimed_frame_count(T, src_fps, dst_fps)
    if T == 0:
        return values.copy()
    t = np.arange(n) * (src_fps / dst_fps)  # in source frames
    i0 = np.clip(np.floor(t + 1e-9).astype(np.int64), 0, T - 1)
    i1 = np.clip(i0 + 1, 0, T - 1)
    w = (t - i0).reshape((n,) + (1,) * (values.ndim - 1))
    out = (1.0 - w) * values[i0] + w * values[i1]
    exact = np.abs(t - i0) < 1e-9
    out[exact] = values[i0[exact]]  # a frame on a source frame is that frame, whatever its neighbour
    return out


def retime_objects(table: ObjectTable, src_fps: float, dst_fps: float, src_frame_count: int) -> ObjectTable:
    """Object rows at ``src_fps`` -> rows at ``dst_fps``: each new frame shows the nearest source frame's detections."""
    n = retimed_frame_count(src_frame_count, src_fps, dst_fps)
    src_of = np.array([to_source_frame(k, src_fps, dst_fps, src_frame_count) for k in range(n)], dtype=np.int64)
    order = np.argsort(table.frame, kind="stable")
    frames = table.frame[order]
    starts = np.searchsorted(frames, src_of, side="left")
    ends = np.searchsorted(frames, src_of, side="right")
    rows = [order[s:e] for s, e in zip(starts, ends)]
    idx = np.concatenate(rows) if rows else np.zeros(0, dtype=np.int64)
    new_frame = np.concatenate([np.full(len(r), k, dtype=np.int64) for k, r in enumerate(rows)]) if rows else np.zeros(0, dtype=np.int64)
    return ObjectTable(new_frame, table.camera[idx], table.object[idx], table.type[idx], table.xywh[idx].reshape(-1, 4))


def retime_annotations(ann: Annotations, src_fps: float, dst_fps: float, src_frame_count: int) -> Annotations:
    """Labels moved to the nearest frames at ``dst_fps``; every tolerance (the default one too) scaled with the rate."""
    n = retimed_frame_count(src_frame_count, src_fps, dst_fps)
    k = dst_fps / src_fps

    def frame(f: int) -> int:
        return int(min(max(round(f * k), 0), n - 1))

    labels = []
    for lab in ann.labels:
        tol = lab.tolerance_frames if lab.tolerance_frames is not None else DEFAULT_TOLERANCE_FRAMES
        labels.append(lab.model_copy(update={"start_frame": frame(lab.start_frame), "end_frame": frame(lab.end_frame),
                                             "tolerance_frames": int(round(tol * k))}))
    return ann.model_copy(update={"labels": labels})


def retime_package(pkg: SequencePackage, dst_fps: float) -> SequencePackage:
    """The package's observations (hand, objects, limb) and its own annotations at ``dst_fps``; videos are not touched."""
    src = float(pkg.meta.fps)
    _check_rates(src, dst_fps)
    T = int(pkg.meta.frame_count)
    n = retimed_frame_count(T, src, dst_fps)
    meta = pkg.meta.model_copy(update={"fps": float(dst_fps), "frame_count": n})
    hand = None if pkg.hand is None else HandTable({c: retime_series(v, src, dst_fps) for c, v in pkg.hand.xy.items()})
    objects = None if pkg.objects is None else retime_objects(pkg.objects, src, dst_fps, T)
    limb = None if pkg.limb is None else LimbTable(retime_series(pkg.limb.joints, src, dst_fps))
    annotations = None if pkg.annotations is None else retime_annotations(pkg.annotations, src, dst_fps, T)
    return replace(pkg, meta=meta, hand=hand, objects=objects, limb=limb, annotations=annotations)
