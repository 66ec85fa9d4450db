"""Operative-hand detection and tracking in one camera (Li et al. II-A).

Per frame: adaptive skin segmentation (:mod:`core.vision.skin`), morphology,
connected components; in each skin blob the hand is located at the blob's
free end (the forearm enters the image from a border, the hand is the far
end); a constant-velocity Kalman filter (filterpy) predicts the hand and a
Mahalanobis gate picks the blob that continues the track.  Blobs that stay
still while the track is elsewhere (a face, a skin-coloured object) are
remembered as distractors and cannot start or steal the track.

Track states (``TrackStatus``), explicit in every frame's output:

- ``searching``: no hand yet, or lost; candidates are being collected,
- ``tracking``: measured this frame,
- ``occluded``: no blob in the gate; the filter coasts on its prediction
  for at most ``max_coast`` frames (the reported position is the prediction),
- ``lost``: the first frame after coasting ran out (no position),
- ``refound``: measured again after an occlusion or a loss.

Units: pixels and frames.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Optional

import cv2
import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter

from .skin import AdaptiveSkinModel, Blob, clean_mask, find_blobs


class TrackStatus(str, enum.Enum):
    SEARCHING = "searching"
    TRACKING = "tracking"
    OCCLUDED = "occluded"
    LOST = "lost"
    REFOUND = "refound"


@dataclass
class HandTrackerConfig:
    """Parameters of :class:`HandTracker` (pixels, frames).

    Sizes scale with the image: ``*_frac`` values are fractions of the image area.
    """

    min_blob_frac: float = 0.0003  # smallest skin blob considered (fraction of image area)
    max_blob_frac: float = 0.25  # larger blobs are background that happens to be skin-coloured
    meas_std_px: float = 1.5  # Kalman measurement noise
    accel_std_px: float = 1.5  # Kalman process noise (white acceleration), px / frame^2
    gate_chi2: float = 13.8  # Mahalanobis gate (chi^2, 2 dof, p = 0.999)
    min_gate_px: float = 6.0  # the gate is never smaller than this radius
    max_gate_px: float = 40.0  # ... nor larger, however long the filter coasted
    max_coast: int = 12  # frames the filter coasts through an occlusion before the track is lost
    confirm_frames: int = 3  # consecutive detections before a candidate becomes the track
    min_motion_px: float = 4.0  # a candidate must move this far (net) to be confirmed as the hand ...
    min_motion_fraction: float = 0.8  # ... and change this much of its area (summed over frames, frame differencing) ...
    motion_grey: int = 20  # grey-level change that counts as motion
    patience_frames: int = 150  # ... unless nothing moved for this long (then the largest candidate wins)
    distractor_still_px: float = 3.0  # a blob moving less than this per frame counts as still
    distractor_frames: int = 8  # frames a blob must stay still while not tracked to become a distractor
    adapt_every: int = 3  # frames between colour-model adaptations
    bootstrap_frames: int = 6  # after an acquisition, adapt every frame at bootstrap_rate ...
    bootstrap_rate: float = 0.4  # ... so the wide prior narrows onto this person's skin quickly
    adapt_after_steady: int = 4  # later, adapt only after this many consecutive tracked frames
    background_every: int = 15  # frames between background-histogram updates
    elongation_min: float = 1.6  # a blob less elongated than this (axis ratio) is the hand alone
    hand_length_radii: float = 2.2  # the hand's length along the forearm, in hand half-widths
    end_by_hint: bool = True  # pick the arm blob's hand end by the prediction (True) or as its wider end (False)
    end_motion_decay: float = 0.9  # forgetting factor of the per-end motion sums
    end_swap_ratio: float = 1.5  # switch to the other end of the arm blob when it moved this much more ...
    end_swap_px: float = 3.0  # ... plus this margin (px)
    min_area_ratio: float = 0.2  # a blob smaller than this fraction of the tracked area cannot take the track from afar


@dataclass
class HandObservation:
    """The tracker's output for one frame."""

    frame: int
    status: TrackStatus
    xy: Optional[tuple[float, float]]  # reported hand centre, None when lost/searching
    measured: bool  # a blob was assigned this frame
    blob_area: int = 0
    gate_px: float = 0.0  # the gate's radius this frame (sqrt of the largest innovation variance x chi2)


@dataclass
class _Candidate:
    xy: np.ndarray
    area: int
    hits: int = 1
    path: float = 0.0  # net displacement since the candidate was first seen (px)
    still: int = 0
    label: int = 0
    missed: int = 0
    origin: Optional[np.ndarray] = None
    palm_r: float = 0.0
    motion: float = 0.0  # accumulated changed-pixel fraction (frame differencing)
    pixels: Optional[np.ndarray] = None  # (k, 2) int pixel coordinates of a still distractor


def locate_hand(labels: np.ndarray, blob: Blob, image_shape: tuple[int, int], cfg: HandTrackerConfig,
                hint: Optional[np.ndarray] = None, exclude: Optional[np.ndarray] = None,
                other: Optional[list] = None) -> tuple[np.ndarray, float]:
    """The hand's centre inside one skin blob and the hand's half-width (px).

    A skin blob is the hand alone, or the hand with the bare forearm attached.
    Its principal axis is the forearm's direction; the hand is at one end
    of it: the end towards ``hint`` (the predicted hand, or the centroid of
    the pixels that moved) or, without a hint, the wider end.  The hand's
    half-width is the largest inscribed radius of the blob (distance
    transform); the hand centre is the centroid of the blob pixels within
    ``hand_length_radii`` half-widths of that end along the axis.  A compact
    blob (elongation below ``elongation_min``) is the hand alone: its centroid.
    An arm entering the image across a border has its root there: then the
    hand is the free end, whatever the hint.  Pixels set in ``exclude`` (known
    still distractors the hand touches) are left out.  Where the end is not
    decided by a border, the opposite end's estimate is appended to ``other``
    (the tracker compares how much each end moves).
    """
    x0, y0, w, h = blob.bbox
    inside = labels[y0:y0 + h, x0:x0 + w] == blob.label
    if exclude is not None:
        rest = inside & (exclude[y0:y0 + h, x0:x0 + w] == 0)
        if rest.sum() >= 0.2 * blob.area:
            inside = rest
    roi = np.zeros((h + 2, w + 2), np.uint8)
    roi[1:-1, 1:-1] = inside
    dist = cv2.distanceTransform(roi, cv2.DIST_L2, 3)[1:-1, 1:-1]
    r_max = float(dist.max())
    ys, xs = np.nonzero(inside)
    if len(xs) == 0:
        return blob.centroid.copy(), 0.0
    pts = np.stack([xs + x0, ys + y0], axis=1).astype(np.float64)
    c = pts.mean(axis=0)
    d = pts - c
    cov = d.T @ d / len(pts)
    vals, vecs = np.linalg.eigh(cov)
    if vals[1] <= cfg.elongation_min**2 * max(vals[0], 1e-9):
        return c, r_max
    axis = vecs[:, 1]
    s = d @ axis
    extent = cfg.hand_length_radii * max(r_max, 1.0)
    sel = [s >= s.max() - extent, s <= s.min() + extent]
    ends = [pts[m].mean(axis=0) for m in sel]
    H, W = image_shape
    on_border = (pts[:, 0] <= 0) | (pts[:, 1] <= 0) | (pts[:, 0] >= W - 1) | (pts[:, 1] >= H - 1)
    touches = [bool(on_border[m].any()) for m in sel]
    if touches[0] != touches[1]:
        # an arm entering the image: its root is on the border, the hand is the free end
        return ends[1 if touches[0] else 0], r_max
    if hint is not None:
        pick = int(np.sum((ends[1] - hint) ** 2) < np.sum((ends[0] - hint) ** 2))
    else:
        iy, ix = np.unravel_index(int(np.argmax(dist)), dist.shape)
        pick = int(float((np.array([ix + x0, iy + y0]) - c) @ axis) < 0)
    if other is not None:
        other.append(ends[1 - pick])
    return ends[pick], r_max


class HandTracker:
    """Skin-colour hand detector with a constant-velocity Kalman tracker (Li et al. II-A).

    Feed frames in order with :meth:`step`; each returns a :class:`HandObservation`.
    """

    def __init__(self, width: int, height: int, config: Optional[HandTrackerConfig] = None,
                 skin: Optional[AdaptiveSkinModel] = None):
        if width <= 0 or height <= 0:
            raise ValueError(f"image size must be positive, got {width}x{height}")
        self.width, self.height = int(width), int(height)
        self.cfg = config or HandTrackerConfig()
        self.skin = skin or AdaptiveSkinModel()
        area = self.width * self.height
        self.min_area = max(4, int(self.cfg.min_blob_frac * area))
        self.max_area = int(self.cfg.max_blob_frac * area)
        self.kf: Optional[KalmanFilter] = None
        self.status = TrackStatus.SEARCHING
        self.coast = 0
        self.frame = -1
        self.candidates: list[_Candidate] = []
        self.search_frames = 0
        self.distractors: list[_Candidate] = []
        self._distractor_mask: Optional[np.ndarray] = None
        self._mask: Optional[np.ndarray] = None
        self._since_loss = False
        self._assigned_label = 0
        self._last_labels: Optional[np.ndarray] = None
        self._last_assigned = 0
        self._prev_grey: Optional[np.ndarray] = None
        self._palm_radii: list[float] = []
        self._palm_r = 0.0
        self.frames_tracked = 0  # measured frames since the (last) acquisition
        self.steady = 0  # consecutive frames in state TRACKING
        self._ends: Optional[list[np.ndarray]] = None  # [hand end, other end] of the tracked blob
        self._end_motion = [0.0, 0.0]
        self.track_area = 0.0  # running mean of the tracked blob's area (px)
        self.last_mask: Optional[np.ndarray] = None

    # -- Kalman filter ----------------------------------------------------------

    def _new_filter(self, xy: np.ndarray) -> KalmanFilter:
        """Constant-velocity model, state (x, y, vx, vy) in px and px/frame."""
        kf = KalmanFilter(dim_x=4, dim_z=2)
        kf.F = np.array([[1, 0, 1, 0], [0, 1, 0, 1], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=float)
        kf.H = np.array([[1, 0, 0, 0], [0, 1, 0, 0]], dtype=float)
        q = Q_discrete_white_noise(dim=2, dt=1.0, var=self.cfg.accel_std_px**2)
        kf.Q = np.zeros((4, 4))
        kf.Q[np.ix_([0, 2], [0, 2])] = q
        kf.Q[np.ix_([1, 3], [1, 3])] = q
        kf.R = np.eye(2) * self.cfg.meas_std_px**2
        kf.x = np.array([xy[0], xy[1], 0.0, 0.0])
        kf.P = np.diag([self.cfg.meas_std_px**2] * 2 + [10.0**2] * 2)
        return kf

    # -- per frame --------------------------------------------------------------

    def step(self, frame_bgr: np.ndarray) -> HandObservation:
        """Process the next frame."""
        if frame_bgr.shape[:2] != (self.height, self.width):
            raise ValueError(f"frame is {frame_bgr.shape[1]}x{frame_bgr.shape[0]}, tracker expects {self.width}x{self.height}")
        self.frame += 1
        mask = clean_mask(self.skin.mask(frame_bgr))
        self.last_mask = mask
        self._mask = mask
        labels, blobs = find_blobs(mask, self.min_area)
        blobs = [b for b in blobs if b.area <= self.max_area]
        if self.kf is None:
            obs = self._search(labels, blobs, cv2.cvtColor(frame_bgr, cv2.COLOR_BGR2GRAY))
        else:
            obs = self._track(labels, blobs)
        self._maybe_adapt(frame_bgr, labels, obs)
        self._last_labels = labels
        self._last_assigned = self._assigned_label if obs.measured else 0
        return obs

    def _hand_points(self, labels: np.ndarray, blobs: list[Blob], hint: Optional[np.ndarray]) -> list[np.ndarray]:
        shape = (self.height, self.width)
        exclude = self.distractor_mask()
        located = [locate_hand(labels, b, shape, self.cfg, hint if self.cfg.end_by_hint else None, exclude) for b in blobs]
        self._palm_radii = [r for _, r in located]
        return [p for p, _ in located]

    def _is_distractor(self, xy: np.ndarray, area: int) -> bool:
        for d in self.distractors:
            if d.still >= self.cfg.distractor_frames and np.linalg.norm(d.xy - xy) <= max(self.cfg.min_gate_px, 0.5 * math.sqrt(d.area)) \
                    and 0.5 <= area / max(d.area, 1) <= 2.0:
                return True
        return False

    def _update_distractors(self, labels: np.ndarray, blobs: list[Blob], skip: Optional[int]) -> None:
        """Remember blobs that stay still while not tracked (faces, skin-coloured objects).

        A remembered distractor survives ``max_coast`` frames unseen (the hand
        may cover it or merge with it); its pixels, kept while it is still, are
        cut out of a hand blob that touches it.
        """
        kept: list[_Candidate] = []
        used: set[int] = set()
        for i, b in enumerate(blobs):
            if i == skip:
                continue
            best = None
            for j, d in enumerate(self.distractors):
                if j in used:
                    continue
                dist = float(np.linalg.norm(d.xy - b.centroid))
                if dist <= max(self.cfg.min_gate_px, 0.5 * math.sqrt(d.area)) and 0.5 <= b.area / max(d.area, 1) <= 2.0 \
                        and (best is None or dist < best[0]):
                    best = (dist, j)
            if best is not None:
                used.add(best[1])
                d = self.distractors[best[1]]
                # still = close to where it settled (an anchor), so slow drift does not count as still
                if d.origin is not None and np.linalg.norm(b.centroid - d.origin) <= self.cfg.distractor_still_px:
                    d.still += 1
                else:
                    d.still = 0
                    d.origin = b.centroid.copy()
                d.xy = b.centroid.copy()
                d.area = b.area
                d.missed = 0
                if d.still >= self.cfg.distractor_frames and (d.pixels is None or d.still % 10 == 0):
                    x0, y0, w, h = b.bbox
                    ys, xs = np.nonzero(labels[y0:y0 + h, x0:x0 + w] == b.label)
                    d.pixels = np.stack([xs + x0, ys + y0], axis=1)
                elif d.still == 0:
                    d.pixels = None
                kept.append(d)
            else:
                kept.append(_Candidate(b.centroid.copy(), b.area, origin=b.centroid.copy()))
        for j, d in enumerate(self.distractors):
            if j in used or d.still < self.cfg.distractor_frames:
                continue
            # not matched as a blob of its own (the hand may have merged with it): it stays
            # while its pixels are still skin-coloured in the mask
            if d.pixels is not None and self._mask is not None:
                present = float(np.count_nonzero(self._mask[d.pixels[:, 1], d.pixels[:, 0]])) / max(len(d.pixels), 1)
                d.missed = 0 if present >= 0.5 else d.missed + 1
            else:
                d.missed += 1
            if d.missed <= self.cfg.max_coast:
                kept.append(d)
        self.distractors = kept
        self._distractor_mask = None

    def _inside_distractors(self, labels: np.ndarray, blob: Blob) -> float:
        """Fraction of a blob's pixels that lie on remembered still distractors."""
        m = self.distractor_mask()
        if m is None:
            return 0.0
        x0, y0, w, h = blob.bbox
        roi = labels[y0:y0 + h, x0:x0 + w] == blob.label
        return float(np.count_nonzero(roi & (m[y0:y0 + h, x0:x0 + w] > 0))) / max(blob.area, 1)

    def distractor_mask(self) -> Optional[np.ndarray]:
        """uint8 mask of the pixels of the still distractors remembered (None if there are none)."""
        if self._distractor_mask is None:
            still = [d for d in self.distractors if d.pixels is not None]
            if not still:
                return None
            m = np.zeros((self.height, self.width), np.uint8)
            for d in still:
                m[d.pixels[:, 1], d.pixels[:, 0]] = 255
            self._distractor_mask = cv2.dilate(m, cv2.getStructuringElement(cv2.MORPH_RECT, (5, 5)))
        return self._distractor_mask

    def _search(self, labels: np.ndarray, blobs: list[Blob], grey: np.ndarray) -> HandObservation:
        """Collect candidates; confirm the one that keeps being seen and moves (the operative hand).

        Motion is measured by frame differencing inside each blob's box (the
        fraction of its area whose grey value changed by more than
        ``motion_grey``), so a blob whose outline merely flickers with noise at
        the colour threshold does not count as moving.
        """
        self.search_frames += 1
        changed = None
        if self._prev_grey is not None:
            changed = cv2.absdiff(grey, self._prev_grey) > self.cfg.motion_grey
        self._prev_grey = grey
        # the hand is the part of a moving arm blob that moves most: the centroid of
        # its changed pixels picks the hand end of a hand-plus-forearm blob
        hints: list[Optional[np.ndarray]] = []
        motions: list[float] = []
        for b in blobs:
            hint, motion = None, 0.0
            if changed is not None:
                x0, y0, w, h = b.bbox
                ys, xs = np.nonzero(changed[y0:y0 + h, x0:x0 + w] & (labels[y0:y0 + h, x0:x0 + w] == b.label))
                motion = float(len(xs)) / max(b.area, 1)
                if len(xs) >= 3:
                    hint = np.array([xs.mean() + x0, ys.mean() + y0])
            hints.append(hint)
            motions.append(motion)
        shape = (self.height, self.width)
        exclude = self.distractor_mask()
        located = [locate_hand(labels, b, shape, self.cfg, h if self.cfg.end_by_hint else None, exclude) for b, h in zip(blobs, hints)]
        pts = [p for p, _ in located]
        self._palm_radii = [r for _, r in located]
        new: list[_Candidate] = []
        for b, p, r, motion in zip(blobs, pts, self._palm_radii, motions):
            if self._is_distractor(b.centroid, b.area):
                continue
            prev = min(self.candidates, key=lambda c: float(np.linalg.norm(c.xy - p)), default=None)
            if prev is not None and np.linalg.norm(prev.xy - p) <= self.cfg.max_gate_px:
                c = _Candidate(p, b.area, prev.hits + 1, label=b.label, palm_r=r)
                c.origin = prev.origin
                c.path = float(np.linalg.norm(p - c.origin))  # net, so pixel jitter does not add up
                c.motion = prev.motion + motion
            else:
                c = _Candidate(p, b.area, label=b.label, palm_r=r)
                c.origin = p.copy()
            new.append(c)
        self.candidates = new
        self._update_distractors(labels, blobs, None)
        ready = [c for c in new if c.hits >= self.cfg.confirm_frames]
        moving = [c for c in ready if c.path >= self.cfg.min_motion_px and c.motion >= self.cfg.min_motion_fraction]
        chosen = max(moving, key=lambda c: c.motion, default=None)
        if chosen is None and self.search_frames >= self.cfg.patience_frames and ready:
            chosen = max(ready, key=lambda c: c.area)
        if chosen is None:
            return HandObservation(self.frame, TrackStatus.SEARCHING, None, False)
        self.kf = self._new_filter(chosen.xy)
        self._ends = None
        self.frames_tracked = 0
        self._prev_grey = None
        self.candidates = []
        self.search_frames = 0
        self.coast = 0
        status = TrackStatus.REFOUND if self._since_loss else TrackStatus.TRACKING
        self.status = status
        xy = (float(chosen.xy[0]), float(chosen.xy[1]))
        self._assigned_label = chosen.label
        self._palm_r = chosen.palm_r
        self.track_area = float(chosen.area)
        return HandObservation(self.frame, status, xy, True, chosen.area, self.cfg.min_gate_px)

    def _track(self, labels: np.ndarray, blobs: list[Blob]) -> HandObservation:
        kf = self.kf
        assert kf is not None
        kf.predict()
        pred = kf.x[:2].copy()
        S = kf.H @ kf.P @ kf.H.T + kf.R
        S_inv = np.linalg.inv(S)
        gate_px = float(np.sqrt(self.cfg.gate_chi2 * np.max(np.linalg.eigvalsh(S))))
        gate_px = min(max(gate_px, self.cfg.min_gate_px), self.cfg.max_gate_px)
        # only blobs whose box comes within the largest gate can continue the track
        reach = self.cfg.max_gate_px
        near = [i for i, b in enumerate(blobs)
                if b.bbox[0] - reach <= pred[0] <= b.bbox[0] + b.bbox[2] + reach
                and b.bbox[1] - reach <= pred[1] <= b.bbox[1] + b.bbox[3] + reach]
        near_pts = self._hand_points(labels, [blobs[i] for i in near], pred)
        radii = self._palm_radii
        pts: list[Optional[np.ndarray]] = [None] * len(blobs)
        self._palm_radii = [0.0] * len(blobs)
        for i, p, r in zip(near, near_pts, radii):
            pts[i] = p
            self._palm_radii[i] = r
        best_i, best_d2 = None, math.inf
        for i, (b, p) in enumerate(zip(blobs, pts)):
            if p is None:
                continue
            r = p - pred
            d2 = float(r @ S_inv @ r)
            dist = float(np.linalg.norm(r))
            inside = (d2 <= self.cfg.gate_chi2 or dist <= self.cfg.min_gate_px) and dist <= self.cfg.max_gate_px
            if not inside:
                continue
            if self._is_distractor(b.centroid, b.area) and dist > self.cfg.min_gate_px:
                continue  # a still, known non-hand blob may not steal the track from afar
            if self._inside_distractors(labels, b) > 0.5:
                continue  # a fragment of a known distractor (partly covered)
            if b.area < self.cfg.min_area_ratio * self.track_area and dist > self.cfg.min_gate_px:
                continue  # far too small to be the hand that was tracked
            if d2 < best_d2:
                best_i, best_d2 = i, d2
        self._update_distractors(labels, blobs, best_i)
        if best_i is not None:
            z = pts[best_i]
            other: list[np.ndarray] = []
            locate_hand(labels, blobs[best_i], (self.height, self.width), self.cfg, z, self.distractor_mask(), other)
            if self._check_end_swap(z, other[0] if other else None):
                z = other[0]
                kf.x[:2] = z
                kf.x[2:] = 0.0
                kf.P = np.diag([self.cfg.meas_std_px**2] * 2 + [10.0**2] * 2)
            kf.update(z)
            refound = self.status in (TrackStatus.OCCLUDED, TrackStatus.LOST) or (self.status == TrackStatus.REFOUND and self.coast > 0)
            self.coast = 0
            self.status = TrackStatus.REFOUND if refound else TrackStatus.TRACKING
            self._assigned_label = blobs[best_i].label
            self._palm_r = self._palm_radii[best_i]
            self.track_area = 0.8 * self.track_area + 0.2 * blobs[best_i].area
            return HandObservation(self.frame, self.status, (float(kf.x[0]), float(kf.x[1])), True, blobs[best_i].area, gate_px)
        self.coast += 1
        if self.coast > self.cfg.max_coast or not (-gate_px <= pred[0] <= self.width + gate_px and -gate_px <= pred[1] <= self.height + gate_px):
            self.kf = None
            self.status = TrackStatus.LOST
            self._since_loss = True
            self.candidates = []
            return HandObservation(self.frame, TrackStatus.LOST, None, False, 0, gate_px)
        self.status = TrackStatus.OCCLUDED
        x = float(np.clip(pred[0], 0, self.width - 1))
        y = float(np.clip(pred[1], 0, self.height - 1))
        return HandObservation(self.frame, TrackStatus.OCCLUDED, (x, y), False, 0, gate_px)

    def _check_end_swap(self, hand_end: np.ndarray, other_end: Optional[np.ndarray]) -> bool:
        """Keep the track on the arm's moving end.

        The hand is the distal end of the arm and moves more than the elbow
        end of the skin blob.  Both ends' motion is accumulated with
        exponential forgetting; when the end not tracked has moved clearly
        more, the track switches to it (True is returned).
        """
        if other_end is None:
            self._ends = None
            return False
        if self._ends is None:
            self._ends = [hand_end.copy(), other_end.copy()]
            self._end_motion = [0.0, 0.0]
            return False
        a = self.cfg.end_motion_decay
        self._end_motion[0] = a * self._end_motion[0] + float(np.linalg.norm(hand_end - self._ends[0]))
        self._end_motion[1] = a * self._end_motion[1] + float(np.linalg.norm(other_end - self._ends[1]))
        self._ends = [hand_end.copy(), other_end.copy()]
        if self._end_motion[1] > self.cfg.end_swap_ratio * self._end_motion[0] + self.cfg.end_swap_px:
            self._ends.reverse()
            self._end_motion.reverse()
            return True
        return False

    def hand_mask(self) -> Optional[np.ndarray]:
        """uint8 mask of the blob assigned to the hand in the last frame (None if none was)."""
        if self._last_labels is None or self._last_assigned <= 0:
            return None
        return (self._last_labels == self._last_assigned).astype(np.uint8) * 255

    # -- colour adaptation ------------------------------------------------------

    def _maybe_adapt(self, frame_bgr: np.ndarray, labels: np.ndarray, obs: HandObservation) -> None:
        """Adapt the skin model to the tracked hand's pixels, the background model to the rest."""
        if not obs.measured or obs.xy is None:
            self.steady = 0
            return
        self.frames_tracked += 1
        self.steady = self.steady + 1 if obs.status == TrackStatus.TRACKING else 0
        bootstrap = self.frames_tracked <= self.cfg.bootstrap_frames
        if not bootstrap and self.steady < self.cfg.adapt_after_steady:
            return  # a just re-found track may be on the wrong blob: do not learn its colour yet
        if (self.frame % self.cfg.adapt_every == 0 or self.frames_tracked <= self.cfg.bootstrap_frames) and self._palm_r >= 1.5:
            # only the inner palm: pixels there are hand for sure, whatever the blob merged with
            x, y = obs.xy
            r = 0.8 * self._palm_r
            x0, x1 = max(0, int(x - r)), min(self.width, int(x + r) + 2)
            y0, y1 = max(0, int(y - r)), min(self.height, int(y + r) + 2)
            yy, xx = np.mgrid[y0:y1, x0:x1]
            sel = ((xx - x) ** 2 + (yy - y) ** 2 <= r * r) & (labels[y0:y1, x0:x1] == self._assigned_label)
            # right after acquisition the prior is still wide: learn fast from the first frames
            rate = self.cfg.bootstrap_rate if bootstrap else None
            self.skin.adapt(frame_bgr[y0:y1, x0:x1][sel], min_pixels=8, rate=rate)
            if self.frames_tracked == self.cfg.bootstrap_frames:
                self.skin.anchor = self.skin.mean.copy()  # this person's skin: later drift is bounded around it
        if self.frame % self.cfg.background_every == 0 and self._assigned_label > 0:
            # only the tracked hand is left out: skin-coloured clutter belongs to the background
            hand = (labels == self._assigned_label).astype(np.uint8) * 255
            hand = cv2.dilate(hand, cv2.getStructuringElement(cv2.MORPH_RECT, (9, 9)))
            self.skin.adapt_background(frame_bgr, hand)


def track_hand(frames, width: int, height: int, config: Optional[HandTrackerConfig] = None) -> list[HandObservation]:
    """Run a :class:`HandTracker` over an iterable of BGR frames."""
    tracker = HandTracker(width, height, config)
    return [tracker.step(f) for f in frames]
