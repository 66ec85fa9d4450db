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

    min_blob_frac: float = 0.0015  # smallest skin blob considered (fraction of image area)
    max_blob_frac: float = 0.25  # larger blobs are background that happens to be skin-coloured
    meas_std_px: float = 1.5  # Kalman measurement noise
    accel_std_px: float = 1.5  # Kalman process noise (white acceleration), px / frame^2
    gate_chi2: float = 13.8  # Mahalanobis gate (chi^2, 2 dof, p = 0.999)
    min_gate_px: float = 6.0  # the gate is never smaller than this radius
    max_gate_px: float = 40.0  # ... nor larger, however long the filter coasted
    max_coast: int = 12  # frames the filter coasts through an occlusion before the track is lost
    confirm_frames: int = 3  # consecutive detections before a candidate becomes the track
    min_motion_px: float = 4.0  # a candidate must move this far to be confirmed as the hand ...
    patience_frames: int = 30  # ... unless nothing moved for this long (then the largest candidate wins)
    distractor_still_px: float = 3.0  # a blob moving less than this per frame counts as still
    distractor_frames: int = 8  # frames a blob must stay still while not tracked to become a distractor
    adapt_every: int = 3  # frames between colour-model adaptations
    background_every: int = 15  # frames between background-histogram updates
    hand_length_widths: float = 1.6  # hand extent from the blob tip, in forearm widths
    elongation_min: float = 1.8  # blobs less elongated than this are a hand alone (centroid)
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
    path: float = 0.0
    still: int = 0
    label: int = 0
    missed: int = 0
    pixels: Optional[np.ndarray] = None  # (k, 2) int pixel coordinates of a still distractor


def locate_hand(labels: np.ndarray, blob: Blob, image_shape: tuple[int, int], cfg: HandTrackerConfig,
                hint: Optional[np.ndarray] = None, exclude: Optional[np.ndarray] = None) -> np.ndarray:
    """The hand's centre inside one skin blob.

    A compact blob is the hand alone: its centroid.  An elongated blob is
    hand plus forearm: along its principal axis the end where the blob
    touches the image border (or, if it touches none, the end farther from
    ``hint``'s opposite, i.e. nearer the previous hand) is the forearm's
    root; the hand is the centroid of the blob pixels within
    ``hand_length_widths`` forearm widths of the other end.  Pixels set in
    ``exclude`` (known still distractors the hand touches) are left out.
    """
    x0, y0, w, h = blob.bbox
    roi = labels[y0:y0 + h, x0:x0 + w] == blob.label
    if exclude is not None:
        rest = roi & (exclude[y0:y0 + h, x0:x0 + w] == 0)
        if rest.sum() >= 0.2 * blob.area:
            roi = rest
    ys, xs = np.nonzero(roi)
    pts = np.stack([xs + x0, ys + y0], axis=1).astype(np.float64)
    c = pts.mean(axis=0)
    d = pts - c
    cov = d.T @ d / len(pts)
    vals, vecs = np.linalg.eigh(cov)
    minor, major = max(vals[0], 1e-9), vals[1]
    if math.sqrt(major / minor) < cfg.elongation_min:
        return c
    axis = vecs[:, 1]
    s = d @ axis
    s_min, s_max = s.min(), s.max()
    H, W = image_shape
    on_border = (pts[:, 0] <= 0) | (pts[:, 1] <= 0) | (pts[:, 0] >= W - 1) | (pts[:, 1] >= H - 1)
    if on_border.any():
        root_s = float(np.mean(s[on_border]))
        tip_at_max = abs(s_max - root_s) >= abs(root_s - s_min)
    elif hint is not None:
        tip_at_max = float((hint - c) @ axis) >= 0
    else:
        tip_at_max = True
    width = math.sqrt(12.0 * minor)
    extent = cfg.hand_length_widths * width
    sel = (s >= s_max - extent) if tip_at_max else (s <= s_min + extent)
    return pts[sel].mean(axis=0)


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
        self._since_loss = False
        self._assigned_label = 0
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
        labels, blobs = find_blobs(mask, self.min_area)
        blobs = [b for b in blobs if b.area <= self.max_area]
        if self.kf is None:
            obs = self._search(labels, blobs)
        else:
            obs = self._track(labels, blobs)
        self._maybe_adapt(frame_bgr, labels, obs)
        return obs

    def _hand_points(self, labels: np.ndarray, blobs: list[Blob], hint: Optional[np.ndarray]) -> list[np.ndarray]:
        shape = (self.height, self.width)
        exclude = self.distractor_mask()
        return [locate_hand(labels, b, shape, self.cfg, hint, exclude) for b in blobs]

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
                d.still = d.still + 1 if best[0] <= self.cfg.distractor_still_px else 0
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
                kept.append(_Candidate(b.centroid.copy(), b.area))
        for j, d in enumerate(self.distractors):
            if j not in used and d.still >= self.cfg.distractor_frames and d.missed < self.cfg.max_coast:
                d.missed += 1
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

    def _search(self, labels: np.ndarray, blobs: list[Blob]) -> HandObservation:
        """Collect candidates; confirm the one that keeps being seen and moves (the operative hand)."""
        self.search_frames += 1
        pts = self._hand_points(labels, blobs, None)
        new: list[_Candidate] = []
        for b, p in zip(blobs, pts):
            if self._is_distractor(b.centroid, b.area):
                continue
            prev = min(self.candidates, key=lambda c: float(np.linalg.norm(c.xy - p)), default=None)
            if prev is not None and np.linalg.norm(prev.xy - p) <= self.cfg.max_gate_px:
                step = float(np.linalg.norm(prev.xy - p))
                new.append(_Candidate(p, b.area, prev.hits + 1, prev.path + step, label=b.label))
            else:
                new.append(_Candidate(p, b.area, label=b.label))
        self.candidates = new
        self._update_distractors(labels, blobs, None)
        ready = [c for c in new if c.hits >= self.cfg.confirm_frames]
        moving = [c for c in ready if c.path >= self.cfg.min_motion_px]
        chosen = max(moving, key=lambda c: c.path, default=None)
        if chosen is None and self.search_frames >= self.cfg.patience_frames and ready:
            chosen = max(ready, key=lambda c: c.area)
        if chosen is None:
            return HandObservation(self.frame, TrackStatus.SEARCHING, None, False)
        self.kf = self._new_filter(chosen.xy)
        self.candidates = []
        self.search_frames = 0
        self.coast = 0
        status = TrackStatus.REFOUND if self._since_loss else TrackStatus.TRACKING
        self.status = status
        xy = (float(chosen.xy[0]), float(chosen.xy[1]))
        self._assigned_label = chosen.label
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
        pts = self._hand_points(labels, blobs, pred)
        best_i, best_d2 = None, math.inf
        for i, (b, p) in enumerate(zip(blobs, pts)):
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
            kf.update(pts[best_i])
            refound = self.status in (TrackStatus.OCCLUDED, TrackStatus.LOST) or (self.status == TrackStatus.REFOUND and self.coast > 0)
            self.coast = 0
            self.status = TrackStatus.REFOUND if refound else TrackStatus.TRACKING
            self._assigned_label = blobs[best_i].label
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

    # -- colour adaptation ------------------------------------------------------

    def _maybe_adapt(self, frame_bgr: np.ndarray, labels: np.ndarray, obs: HandObservation) -> None:
        """Adapt the skin model to the tracked hand's pixels, the background model to the rest."""
        if not obs.measured or obs.xy is None:
            return
        if self.frame % self.cfg.adapt_every == 0:
            x, y = int(round(obs.xy[0])), int(round(obs.xy[1]))
            r = max(4, int(0.5 * math.sqrt(max(obs.blob_area, 16))))
            x0, x1 = max(0, x - r), min(self.width, x + r + 1)
            y0, y1 = max(0, y - r), min(self.height, y + r + 1)
            lab = labels[y0:y1, x0:x1]
            lab_at = labels[min(max(y, 0), self.height - 1), min(max(x, 0), self.width - 1)]
            sel = lab == lab_at if lab_at > 0 else lab > 0
            px = frame_bgr[y0:y1, x0:x1][sel]
            self.skin.adapt(px)
        if self.frame % self.cfg.background_every == 0 and self._assigned_label > 0:
            # only the tracked hand is left out: skin-coloured clutter belongs to the background
            hand = (labels == self._assigned_label).astype(np.uint8) * 255
            hand = cv2.dilate(hand, cv2.getStructuringElement(cv2.MORPH_RECT, (9, 9)))
            self.skin.adapt_background(frame_bgr, hand)


def track_hand(frames, width: int, height: int, config: Optional[HandTrackerConfig] = None) -> list[HandObservation]:
    """Run a :class:`HandTracker` over an iterable of BGR frames."""
    tracker = HandTracker(width, height, config)
    return [tracker.step(f) for f in frames]
