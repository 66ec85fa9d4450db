"""Operative-hand detection and tracking in one camera (Li et al. II-A).

Per frame:

1. **Segmentation**: adaptive skin colour (:mod:`core.vision.skin`, Li's
   reference [1]) AND foreground against a per-pixel model of the static
   scene (:class:`core.vision.skin.StaticSceneModel`), so skin-coloured
   things that do not move -- the face, the other resting hand, a wooden
   board -- drop out while the hand moving over them stays in; morphology
   and connected components.  Once a track exists this runs only on a region
   of interest around the Kalman prediction and the arm's last extent; the
   full frame is segmented only to (re)acquire the hand.
2. **Hand point in a blob** (:func:`arm_geometry`): a skin blob is the hand
   alone or the hand with its bare forearm.  Its principal axis gives two
   ends; at each end the hand point is the centroid of the pixels within
   ``hand_length_radii`` local hand radii of the tip.  The hand is the end
   that continues the track's hand (Kalman prediction) while the other
   continues the arm's root (where the forearm disappears into the sleeve
   or the image border).  The ends are swapped when the root end has spread
   more than the hand end over the last 3 s (the elbow stays near the
   body, the hand roams), or, for a few frames running, when the tracked
   end is nearer the running mean of the root (the *anchor*).
3. **Kalman tracking**: constant velocity (filterpy), Mahalanobis gate.
4. **Acquisition and backward fill**: a candidate blob that keeps being seen
   and moves is confirmed as the hand (a still one after 2 s).  Frames seen
   while searching are kept; ``backfill_delay`` frames after an acquisition
   (once the hand has left the place where it rested) the hand is tracked
   *backwards* through them from where it was acquired, so a hand that
   rested still before it first moved is reported from the first frame.
   These corrections are handed out by :meth:`HandTracker.pop_revisions`.
5. **Joint path (offline)**: every frame's hand/root hypotheses are logged;
   :func:`smooth_hand_track` chooses the hand through the whole clip by
   Viterbi, so which end of the arm is the hand is decided per stretch of
   frames, not per frame.  :func:`track_hand` and the pipeline report it.
   Two per-hypothesis costs help it where the bare forearm is skin too: an
   arm cut at the wrist (something in front of it) also offers the piece
   beyond its end as the hand (:func:`joined_hands`), and a hypothesis
   that does not move while another one does pays for it (the operative
   hand moves; the elbow, a still piece of the arm, the resting arm do not).
   A hand hidden behind what it holds or a standing object leaves the
   forearm ending short of it: each frame also offers the hand beyond the
   end of the path's arm at a length that arm had in the frames around
   (:func:`hidden_hand_hypotheses`), which the path takes where the visible
   end jumps back and forth around it.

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
from collections import deque
from dataclasses import dataclass
from typing import Iterable, Optional

import cv2
import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter

from .skin import AdaptiveSkinModel, Blob, StaticSceneModel, clean_mask, find_blobs, inverse_2x2, median_scene, symmetric_eigen_2x2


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

    min_blob_frac: float = 0.0001  # smallest skin blob considered (fraction of image area; 8 px at 320x240: the visible fragment of a hand behind leaves or what it holds)
    max_blob_frac: float = 0.25  # larger blobs are background that happens to be skin-coloured
    meas_std_px: float = 1.5  # Kalman measurement noise
    accel_std_px: float = 1.5  # Kalman process noise (white acceleration), px / frame^2
    gate_chi2: float = 13.8  # Mahalanobis gate (chi^2, 2 dof, p = 0.999)
    min_gate_px: float = 6.0  # the gate is never smaller than this radius
    max_gate_px: float = 40.0  # ... nor larger, however long the filter coasted
    max_coast: int = 12  # frames the filter coasts through an occlusion before the track is lost
    # a blob found again after coasting, farther than this from the prediction, restarts the filter there at
    # rest: the jump is where the hand went while unseen, not a velocity (read as one, it sends the gate away)
    refound_restart_px: float = 6.0
    confirm_frames: int = 3  # consecutive detections before a candidate becomes the track
    min_motion_px: float = 3.0  # ... over which it must move this far (net): still things are not the hand ...
    min_motion_fraction: float = 0.6  # ... and change this much of its area (summed over frames, frame differencing)
    still_confirm_frames: int = 30  # with a scene learnt from the video, a blob seen this long is confirmed unmoving (2 s: a moving hand is preferred) ...
    still_holds_colour: bool = True  # ... but its colour is not learnt as skin ...
    still_release_px: float = 6.0  # ... until the track has moved this far from where it was acquired
    roi_margin_px: int = 16  # margin of the tracking region around the prediction and the arm's last box
    redo_cut_blobs: bool = True  # any blob near the prediction cut by the tracking region's edge (not only the tracked one) sends the frame to full-frame segmentation
    scene_threshold: float = 12.0  # summed |B|+|G|+|R| difference from the static scene that counts as foreground ...
    scene_spread_factor: float = 2.5  # ... plus this many times the pixel's mean absolute deviation
    scene_rate: float = 0.3  # static-scene learning rate per update
    scene_absorb_rate: float = 0.6  # rate at which still foreground not claimed by the track becomes scene
    scene_update_every: int = 6  # frames between static-scene updates
    still_updates: int = 5  # pixels unchanged through this many scene updates (30 frames, 2 s) may become scene (a ghost, a hand no longer tracked): a pausing arm stays foreground
    still_grey: int = 10  # grey-level change between scene updates that counts as a change
    claim_radii: float = 4.0  # the hand's own pixels, always claimed: within this many half-widths of the hand point
    adapt_every: int = 3  # frames between colour-model adaptations
    bootstrap_frames: int = 6  # after an acquisition, adapt every frame at bootstrap_rate ...
    bootstrap_rate: float = 0.4  # ... so the wide prior narrows onto this person's skin quickly
    colour_trial_frames: int = 30  # a track lost within this many measured frames of its acquisition gives its colour back: the model returns to what it was before that bootstrap (it may have learnt clutter)
    adapt_after_steady: int = 4  # later, adapt only after this many consecutive tracked frames
    background_every: int = 45  # frames between background-histogram updates of the colour model
    elongation_min: float = 1.6  # a blob less elongated than this (axis ratio) is the hand alone
    hand_length_radii: float = 2.0  # the hand's length along the forearm, in hand half-widths (the hand point: centroid of that end)
    root_from_top: bool = True  # prior: the arm comes from the top of the image (the person sits behind the table)
    anchor_rate: float = 0.05  # running-mean rate of the root anchor
    anchor_min_frames: int = 8  # root observations before the anchor is trusted
    anchor_margin: float = 0.3  # the hand end must be farther from the anchor by this fraction of the arm's length ...
    end_swap_frames: int = 3  # ... for this many consecutive frames before the track swaps ends
    spread_window: int = 45  # frames over which both arm ends' spread is compared (3 s) ...
    spread_min_frames: int = 20  # ... once this many are in
    spread_ratio: float = 1.5  # the root end may not spread more than this times the hand end ...
    spread_px: float = 2.0  # ... plus this (px), else the ends are swapped
    min_area_ratio: float = 0.2  # a blob smaller than this fraction of the tracked area cannot take the track from afar
    smooth_hand_px: float = 8.0  # offline smoothing (smooth_hand_track): scale of the hand's frame-to-frame motion ...
    smooth_root_px: float = 5.0  # ... and of the arm root's
    smooth_max_jump_px: float = 40.0  # the hand does not jump farther between frames
    smooth_switch_cost: float = 6.0  # the motion cost of one frame (hand, root, topology) is at most this, within smooth_max_jump_px (0: not truncated)
    smooth_none_cost: float = 9.0  # per frame reported without a hand
    smooth_enter_cost: float = 6.0  # to start or end a stretch without a hand
    smooth_topology_cost: float = 2.0  # between an arm blob and a compact blob (the forearm appears or hides)
    smooth_top_cost: float = 1.0  # per frame in which the hand end is above the root end (the arm comes from the top)
    join_radii: float = 4.0  # a blob this many hand half-widths beyond an arm's end continues that arm (cut at the wrist) ...
    join_angle_deg: float = 50.0  # ... within this angle of the arm's axis
    join_tip_along_arm: bool = True  # the joined piece's hand point: its tip along the arm's axis (else its own hand point)
    truncated_end_cost: float = 0.0  # joint path: per frame whose hand is an arm end with such a blob beyond it (0: skin clutter beyond a resting hand is common)
    motion_grey: int = 15  # change of a colour channel that counts as motion ...
    motion_frames: int = 4  # ... over this many frames
    motion_radii: float = 1.5  # a hypothesis' motion: share of recently changed pixels within this many hand half-widths ...
    motion_min_share: float = 0.15  # ... compared (when the most moving one reaches this share) ...
    motion_cost: float = 3.0  # ... at this cost per frame for no motion relative to the most moving hypothesis of the frame
    predict_hidden_hands: bool = False  # joint path: predict hands hidden beyond the arm's end after the path (extend_hidden_hands; round 2, replaced by hidden_states)
    hidden_drop_frac: float = 0.35  # an arm that shortens by this fraction of its length ...
    hidden_drop_px: float = 6.0  # ... and at least this much ...
    hidden_drop_frames: int = 3  # ... against its longest over this many frames ...
    hidden_area_frac: float = 0.15  # ... while its blob loses this fraction of its area has its hand hidden beyond its end ...
    hidden_length_quantile: float = 0.5  # ... unless the earlier length exceeds this quantile of the path's arm lengths (a merge, not an arm)
    smooth_fill_frames: int = 10  # gaps of the joint path up to this long are interpolated (a hand hidden behind what it holds)
    hidden_states: bool = True  # joint path: hidden-hand hypotheses along each arm at a remembered length (hidden_hand_hypotheses) ...
    hidden_state_cost: float = 0.1  # ... at this cost per frame ...
    hidden_state_memory: int = 20  # ... the length remembered: the longest arm over this many frames ...
    hidden_state_root_px: float = 8.0  # ... whose root lies this close ...
    hidden_state_angle_deg: float = 30.0  # ... and whose axis is this close in direction ...
    hidden_state_drop_frac: float = 0.2  # ... for an arm this much shorter (and by hidden_drop_px) ...
    hidden_state_quantile: float = 0.75  # ... no longer than this quantile of the path's arm lengths (a merge, not an arm) ...
    hidden_state_area_frac: float = 0.5  # ... whose blob had more pixels by this fraction of (its width x the missing length) ...
    hidden_state_carry: int = 3  # ... a hidden hand carries its length on to arms at most this many frames away ...
    hidden_state_min_run: int = 3  # ... in runs of at least this many frames ...
    hidden_state_arm_cost_share: float = 0.25  # ... plus this share of the visible arm's own (motion) cost
    hidden_stubs: bool = True  # ... and beyond a compact stub where the arm's root was (hidden_stub_hypotheses) ...
    hidden_stub_root_ratio: float = 0.5  # ... at most this fraction as far from that root as from that arm's hand
    coast_log_full_frame: bool = True  # while coasting, the joint path gets the hypotheses of the whole frame (a fast hand leaves the tracking region)
    backfill_frames: int = 150  # frames kept while searching, for the backward pass
    backfill_delay: int = 30  # frames after an acquisition before the backward pass runs
    backfill_gate_px: float = 10.0  # the backward pass follows blobs within this distance
    backfill_misses: int = 3  # ... and stops after this many frames without one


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
class ArmGeometry:
    """Where the hand can be in one skin blob (full-frame pixels).

    ``ends[0]``/``ends[1]``: hand-centre estimates at the two ends of the blob's
    principal axis (centroid of the pixels within ``hand_length_radii``
    half-widths of that end); equal to the centroid for a compact blob.
    ``on_border``: whether each end touches the image border (an arm entering
    the image has its root there).  ``length``: the blob's extent along the axis.
    The hand's half-width at an end is the largest inscribed radius (distance
    transform) near it: the forearm near the elbow may be as wide as the hand.
    """

    blob: Blob
    centroid: np.ndarray
    ends: np.ndarray  # (2, 2)
    on_border: tuple[bool, bool]
    elongated: bool
    half_width: float
    length: float
    end_radius: tuple[float, float] = (0.0, 0.0)  # largest inscribed radius near each end (the hand's half-width there)
    pixels: Optional[np.ndarray] = None  # (N, 2) full-frame x, y of the blob's pixels


def arm_geometry(labels: np.ndarray, blob: Blob, image_shape: tuple[int, int], cfg: HandTrackerConfig,
                 offset: tuple[int, int] = (0, 0)) -> ArmGeometry:
    """Both candidate hand points of a skin blob (see :class:`ArmGeometry`).

    ``labels`` and ``blob`` are in the coordinates of a region whose top-left
    pixel is ``offset`` in the full frame of shape ``image_shape`` (H, W).
    """
    bx, by, w, h = blob.bbox
    ox, oy = offset
    inside = labels[by:by + h, bx:bx + w] == blob.label
    roi = cv2.copyMakeBorder(inside.view(np.uint8), 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
    dt = cv2.distanceTransform(roi, cv2.DIST_L2, 3)[1:-1, 1:-1]
    r_max = float(cv2.minMaxLoc(dt)[1])
    ys, xs = np.nonzero(inside)
    pts = np.empty((len(xs), 2))
    np.add(xs, bx + ox, out=pts[:, 0], casting="unsafe")
    np.add(ys, by + oy, out=pts[:, 1], casting="unsafe")
    c = pts.sum(axis=0) / len(pts)  # = pts.mean(axis=0), without its per-call overhead
    d = pts - c
    cov = d.T @ d / len(pts)
    small, large, axis = symmetric_eigen_2x2(float(cov[0, 0]), float(cov[0, 1]), float(cov[1, 1]))
    if large <= cfg.elongation_min**2 * max(small, 1e-9):
        return ArmGeometry(blob, c, np.stack([c, c]), (False, False), False, r_max, 0.0, (r_max, r_max), pts)
    s = d @ axis
    s_max, s_min = float(s.max()), float(s.min())
    # the hand's half-width at each end: the largest inscribed radius near that end (the forearm may be as wide)
    dist = dt[ys, xs]
    span = cfg.hand_length_radii * 1.5 * max(r_max, 1.0)
    near = [s >= s_max - span, s <= s_min + span]
    r_end = [max(float(dist[m].max()), 1.0) for m in near]
    sel = [s >= s_max - cfg.hand_length_radii * r_end[0], s <= s_min + cfg.hand_length_radii * r_end[1]]
    ends = np.stack([pts[m].sum(axis=0) / np.count_nonzero(m) for m in sel])
    H, W = image_shape
    touches = (False, False)
    if bx + ox <= 0 or by + oy <= 0 or bx + ox + w >= W or by + oy + h >= H:  # only then look at the pixels
        border = (pts[:, 0] <= 0) | (pts[:, 1] <= 0) | (pts[:, 0] >= W - 1) | (pts[:, 1] >= H - 1)
        touches = (bool(np.count_nonzero(border & sel[0])), bool(np.count_nonzero(border & sel[1])))
    return ArmGeometry(blob, c, ends, touches, True, r_max, s_max - s_min, (r_end[0], r_end[1]), pts)


def locate_hand(labels: np.ndarray, blob: Blob, image_shape: tuple[int, int], cfg: HandTrackerConfig,
                hint: Optional[np.ndarray] = None) -> tuple[np.ndarray, float]:
    """The hand's centre in one skin blob without a track, and the hand's half-width (px).

    A compact blob is the hand alone (its centroid).  Of an elongated blob's
    two ends the hand is the free one when the other touches the image
    border, else the end nearer ``hint``, else the lower end when
    ``cfg.root_from_top`` (the arm comes from the person behind the table).
    """
    g = arm_geometry(labels, blob, image_shape, cfg)
    if not g.elongated:
        return g.centroid, g.half_width
    return g.ends[_initial_end(g, hint, cfg)], g.half_width


def _initial_end(g: ArmGeometry, hint: Optional[np.ndarray], cfg: HandTrackerConfig) -> int:
    """Index of the hand end of an arm blob without a track.

    The free end when the other touches the image border; else, with
    ``cfg.root_from_top``, the lower end when the ends' heights differ by more
    than a fifth of the blob's length (a hand on or above the table is below
    the elbow, which is higher up and farther back); else the end nearer ``hint``.
    """
    if g.on_border[0] != g.on_border[1]:
        return 1 if g.on_border[0] else 0
    dy = float(g.ends[1][1] - g.ends[0][1])
    if cfg.root_from_top and abs(dy) > 0.2 * g.length:
        return int(dy > 0)
    if hint is not None:
        return int(np.sum((g.ends[1] - hint) ** 2) < np.sum((g.ends[0] - hint) ** 2))
    return int(dy > 0) if cfg.root_from_top else 0


def joined_hands(g: ArmGeometry, i: int, geoms: list[ArmGeometry], own: int, cfg: HandTrackerConfig) -> list[tuple[np.ndarray, int, float]]:
    """Hand points of the blobs that continue arm ``g`` beyond its end ``i`` (the arm cut at the wrist).

    A blob continues the arm when its hand point -- its centroid, or for an
    elongated blob the end farther from the arm's root -- lies beyond end
    ``i`` along the arm's axis (within ``join_angle_deg`` of it) and at most
    ``join_radii`` hand half-widths (the larger of the arm end's and the
    blob's) from it.  Returns (hand point, blob area, its half-width) triples.
    """
    end, root = g.ends[i], g.ends[1 - i]
    axis = end - root
    length = float(np.linalg.norm(axis))
    if length < 1e-6:
        return []
    axis = axis / length
    cos_max = math.cos(math.radians(cfg.join_angle_deg))
    out = []
    for k, h in enumerate(geoms):
        if k == own:
            continue
        if h.elongated:
            far = int(np.linalg.norm(h.ends[1] - root) > np.linalg.norm(h.ends[0] - root))
            p = h.ends[far]
            near_pt = h.ends[1 - far]
            r_h = h.end_radius[far]
        else:
            p = near_pt = h.centroid
            r_h = h.half_width
        v = p - end
        d = float(np.linalg.norm(v))
        if d < 1e-6 or float(v @ axis) < cos_max * d:
            continue
        if float(np.linalg.norm(near_pt - end)) > cfg.join_radii * max(g.end_radius[i], r_h, 1.0):
            continue
        if cfg.join_tip_along_arm and h.pixels is not None:
            # the hand is the far end of the arm that continues through the cut, as for an uncut arm
            # (arm_geometry): the piece's pixels within hand_length_radii of its tip along the arm's axis
            s = (h.pixels - root) @ axis
            p = h.pixels[s >= s.max() - cfg.hand_length_radii * max(g.end_radius[i], r_h, 1.0)].mean(axis=0)
        out.append((p.copy(), h.blob.area, float(r_h)))
    return out


@dataclass
class _Candidate:
    """A blob followed during the search, with its recent hand points (frame, xy)."""

    xy: np.ndarray
    root: Optional[np.ndarray]
    area: int
    origin: np.ndarray
    history: list
    hits: int = 1
    label: int = 0
    motion: float = 0.0  # summed fraction of its pixels that changed from the previous frame
    half_width: float = 0.0
    bbox: tuple[int, int, int, int] = (0, 0, 0, 0)


class HandTracker:
    """Skin-colour hand detector with a constant-velocity Kalman tracker (Li et al. II-A).

    Feed frames in order with :meth:`step`; each returns a :class:`HandObservation`.
    Offline callers also take :meth:`pop_revisions` (positions of earlier,
    searched frames found by the backward pass) and call :meth:`finish` at the end.
    """

    def __init__(self, width: int, height: int, config: Optional[HandTrackerConfig] = None,
                 skin: Optional[AdaptiveSkinModel] = None, scene: Optional[np.ndarray] = None):
        if width <= 0 or height <= 0:
            raise ValueError(f"image size must be positive, got {width}x{height}")
        self.width, self.height = int(width), int(height)
        self.cfg = config or HandTrackerConfig()
        self.skin = skin or AdaptiveSkinModel()
        self.scene = StaticSceneModel(threshold=self.cfg.scene_threshold, spread_factor=self.cfg.scene_spread_factor,
                                      rate=self.cfg.scene_rate, absorb_rate=self.cfg.scene_absorb_rate,
                                      update_every=self.cfg.scene_update_every, initial=scene)
        self._grey: Optional[np.ndarray] = None
        self._still_age = np.zeros((self.height, self.width), np.uint8)  # frames each pixel has not changed
        self._recent: deque = deque(maxlen=self.cfg.motion_frames + 1)  # the last frames, for the motion of hypotheses
        area = self.width * self.height
        self.min_area = max(4, int(self.cfg.min_blob_frac * area))
        self.max_area = int(self.cfg.max_blob_frac * area)
        self.kf: Optional[KalmanFilter] = None
        self.status = TrackStatus.SEARCHING
        self.coast = 0
        self.frame = -1
        self.candidates: list[_Candidate] = []
        self._since_loss = False
        self._prev_grey: Optional[np.ndarray] = None
        self.frames_tracked = 0  # measured frames since the (last) acquisition
        self._colour_before: Optional[tuple] = None  # the skin model before the current track's bootstrap (colour_trial_frames)
        self._colour_hold: Optional[np.ndarray] = None  # where a still blob was acquired, until it moves
        self.steady = 0  # consecutive frames in state TRACKING
        self.track_area = 0.0  # running mean of the tracked blob's area (px)
        self.root: Optional[np.ndarray] = None  # the tracked arm's root end (px), None for a compact blob
        self.anchor: Optional[np.ndarray] = None  # running mean of the root end
        self.anchor_n = 0
        self._swap_votes = 0
        self._swapped = False
        self._end_history: deque = deque(maxlen=self.cfg.spread_window)  # (hand end, root end) of recent frames
        self._palm_r = 0.0
        self._region: tuple[int, int, int, int] = (0, 0, self.width, self.height)  # x0, y0, x1, y1 of the last segmentation
        self._labels: Optional[np.ndarray] = None
        self._assigned: Optional[Blob] = None  # blob (region coordinates) assigned to the hand this frame
        self._arm_box: Optional[tuple[int, int, int, int]] = None  # full-frame box of the last assigned blob
        self._buffer: list[tuple[int, np.ndarray, np.ndarray]] = []  # (frame, BGR, scene gain) while searching
        self._pending: Optional[dict] = None  # a backward pass waiting for its delay
        self._revisions: dict[int, tuple[float, float]] = {}
        #: per frame, the (hand, root, area, cost) hypotheses of the blobs looked at, for :meth:`smoothed_track`
        self.candidate_log: dict[int, list[tuple[np.ndarray, Optional[np.ndarray], int, float]]] = {}
        self._logged_geoms: list[ArmGeometry] = []  # the blobs behind this frame's log (tracking)

    # -- Kalman filter ----------------------------------------------------------

    def _new_filter(self, xy: np.ndarray) -> KalmanFilter:
        """Constant-velocity model, state (x, y, vx, vy) in px and px/frame."""
        kf = KalmanFilter(dim_x=4, dim_z=2)
        kf.inv = inverse_2x2  # filterpy's hook for the innovation covariance's inverse (2x2 here)
        kf.F = np.array([[1, 0, 1, 0], [0, 1, 0, 1], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=float)
        kf.H = np.array([[1, 0, 0, 0], [0, 1, 0, 0]], dtype=float)
        q = Q_discrete_white_noise(dim=2, dt=1.0, var=self.cfg.accel_std_px**2)
        kf.Q = np.zeros((4, 4))
        kf.Q[np.ix_([0, 2], [0, 2])] = q
        kf.Q[np.ix_([1, 3], [1, 3])] = q
        kf.R = np.eye(2) * self.cfg.meas_std_px**2
        kf.x = np.array([xy[0], xy[1], 0.0, 0.0])
        kf.P = self._rest_covariance()
        return kf

    def _rest_covariance(self) -> np.ndarray:
        """The state covariance of a filter (re)started at a measurement: its position known, its velocity not."""
        return np.diag([self.cfg.meas_std_px**2] * 2 + [10.0**2] * 2)

    # -- segmentation -------------------------------------------------------------

    def _segment(self, frame_bgr: np.ndarray, region: tuple[int, int, int, int], gain: Optional[np.ndarray] = None,
                 use_scene: bool = True) -> tuple[np.ndarray, list[Blob]]:
        """Skin AND foreground in ``region`` (x0, y0, x1, y1): label image and blobs, in region coordinates."""
        x0, y0, x1, y1 = region
        crop = frame_bgr[y0:y1, x0:x1]
        mask = self.skin.mask(crop)
        if use_scene:
            mask = cv2.bitwise_and(mask, self.scene.foreground(crop, x0, y0, gain))
        labels, blobs = find_blobs(clean_mask(mask), self.min_area)
        return labels, [b for b in blobs if b.area <= self.max_area]

    def _tracking_region(self) -> tuple[int, int, int, int]:
        """Box around the prediction and the arm's last extent (shifted by the velocity), with a margin."""
        assert self.kf is not None
        px, py, vx, vy = self.kf.x
        m = self.cfg.roi_margin_px + int(min(self.cfg.max_gate_px, 3.0 * math.sqrt(max(self.kf.P[0, 0], self.kf.P[1, 1]))))
        xs, ys = [px - m, px + m], [py - m, py + m]
        if self._arm_box is not None:
            ax0, ay0, ax1, ay1 = self._arm_box
            xs += [ax0 + vx - self.cfg.roi_margin_px, ax1 + vx + self.cfg.roi_margin_px]
            ys += [ay0 + vy - self.cfg.roi_margin_px, ay1 + vy + self.cfg.roi_margin_px]
        x0, x1 = max(0, int(min(xs))), min(self.width, int(math.ceil(max(xs))) + 1)
        y0, y1 = max(0, int(min(ys))), min(self.height, int(math.ceil(max(ys))) + 1)
        if x1 - x0 < 8 or y1 - y0 < 8:
            return (0, 0, self.width, self.height)
        return (x0, y0, x1, y1)

    def _touches_region_edge(self, blob: Blob, region: tuple[int, int, int, int]) -> bool:
        x0, y0, x1, y1 = region
        bx, by, w, h = blob.bbox
        return (bx == 0 and x0 > 0) or (by == 0 and y0 > 0) or (bx + w >= x1 - x0 and x1 < self.width) \
            or (by + h >= y1 - y0 and y1 < self.height)

    # -- per frame --------------------------------------------------------------

    def step(self, frame_bgr: np.ndarray) -> HandObservation:
        """Process the next frame."""
        if frame_bgr.ndim != 3 or frame_bgr.shape[:2] != (self.height, self.width):
            raise ValueError(f"frame is {frame_bgr.shape[1] if frame_bgr.ndim > 1 else '?'}x{frame_bgr.shape[0]}, "
                             f"tracker expects {self.width}x{self.height}")
        self.frame += 1
        self.scene.observe(frame_bgr)
        self._recent.append(frame_bgr.copy())
        self._assigned = None
        if self.kf is None:
            self._buffer.append((self.frame, frame_bgr.copy(), self.scene.gain.copy()))
            if len(self._buffer) > self.cfg.backfill_frames:
                self._buffer.pop(0)
            region = (0, 0, self.width, self.height)
            labels, blobs = self._segment(frame_bgr, region)
            obs = self._search(labels, blobs, cv2.cvtColor(frame_bgr, cv2.COLOR_BGR2GRAY))
        else:
            region = self._tracking_region()
            labels, blobs = self._segment(frame_bgr, region)
            obs = self._track(labels, blobs, region)
            if obs is None:  # the arm reaches beyond the region: segment the whole frame
                region = (0, 0, self.width, self.height)
                labels, blobs = self._segment(frame_bgr, region)
                obs = self._track(labels, blobs, region, final=True)
            if not obs.measured and self.cfg.coast_log_full_frame and region != (0, 0, self.width, self.height):
                self._log_full_frame(frame_bgr, region)
        self._region, self._labels = region, labels
        self._maybe_adapt(frame_bgr, labels, region, obs)
        if self.scene.update_due:
            self._update_still_age(frame_bgr)
            self.scene.update(frame_bgr, self._claimed_mask(obs), self._still_mask())
        if self._pending is not None and self.frame >= self._pending["due"]:
            self._run_backfill()
        return obs

    def _log_full_frame(self, frame_bgr: np.ndarray, region: tuple[int, int, int, int]) -> None:
        """Add the blobs wholly outside the tracking ``region`` to this frame's hypotheses (the hand may have left it)."""
        labels, blobs = self._segment(frame_bgr, (0, 0, self.width, self.height))
        x0, y0, x1, y1 = region
        outside = [b for b in blobs if b.bbox[0] >= x1 or b.bbox[1] >= y1 or b.bbox[0] + b.bbox[2] <= x0 or b.bbox[1] + b.bbox[3] <= y0]
        if outside:
            shape = (self.height, self.width)
            self._log_candidates(self.frame, self._logged_geoms + [arm_geometry(labels, b, shape, self.cfg) for b in outside])

    def finish(self) -> None:
        """Run a backward pass that is still waiting (call after the last frame)."""
        if self._pending is not None:
            self._run_backfill()
        self._buffer = []

    def _log_candidates(self, frame: int, geoms: list[ArmGeometry], motion: bool = True) -> None:
        """Both hand/root assignments of each elongated blob, the centroid of each compact one, and joined arms.

        The skin mask often cuts the arm at the wrist (a held object or the
        resting forearm in front of it, a section that matches the scene):
        the forearm piece's distal end is then not the hand, the piece beyond
        it is.  So for each arm end with another blob just beyond it
        (:func:`joined_hands`) the tracker also logs that blob's hand point
        with this arm's root (and the arm's own end pays ``truncated_end_cost``,
        none by default).  With ``motion``, each hypothesis pays ``motion_cost``
        scaled by how much less it moved over the last ``motion_frames`` frames
        than the most moving hypothesis of the frame (:meth:`motion_share`).
        """
        hyps: list[tuple[np.ndarray, Optional[np.ndarray], int, float]] = []
        radii: list[float] = []
        for k, g in enumerate(geoms):
            if not g.elongated:
                hyps.append((g.centroid, None, g.blob.area, 0.0))
                radii.append(g.half_width)
                continue
            for i in (0, 1):
                if g.on_border[1 - i] or not g.on_border[i]:  # an end on the image border is never the hand of an arm entering there
                    beyond = joined_hands(g, i, geoms, k, self.cfg)
                    hyps.append((g.ends[i], g.ends[1 - i], g.blob.area, self.cfg.truncated_end_cost if beyond else 0.0))
                    radii.append(g.end_radius[i])
                    for hand, area, r in beyond:
                        hyps.append((hand, g.ends[1 - i], g.blob.area + area, 0.0))
                        radii.append(r)
        if motion and len(hyps) > 1 and self.cfg.motion_cost > 0:
            share = np.array([self.motion_share(h[0], self.cfg.motion_radii * r) for h, r in zip(hyps, radii)])
            top = float(share.max())
            if top >= self.cfg.motion_min_share:
                # the operative hand moves; the elbow stub or a still piece of the arm does not
                hyps = [(a, b, c, d + self.cfg.motion_cost * (1.0 - m / top)) for (a, b, c, d), m in zip(hyps, share)]
        self.candidate_log[frame] = hyps

    def smoothed_track(self, frame_count: Optional[int] = None) -> np.ndarray:
        """(T, 2) hand positions chosen jointly over the whole clip (:func:`smooth_hand_track`); NaN where none."""
        n = self.frame + 1 if frame_count is None else int(frame_count)
        return smooth_hand_track(self.candidate_log, n, self.cfg)

    def pop_revisions(self) -> dict[int, tuple[float, float]]:
        """Hand positions found for earlier frames (that were reported without one) since the last call."""
        out, self._revisions = self._revisions, {}
        return out

    # -- acquisition ---------------------------------------------------------------

    def _search(self, labels: np.ndarray, blobs: list[Blob], grey: np.ndarray) -> HandObservation:
        """Collect candidates; confirm the one that keeps being seen and moves (the operative hand).

        The hand end of an arm blob is the end nearer the centroid of the
        blob's pixels that changed since the previous frame (the hand moves
        more than the elbow), else the end away from where arms come from.
        """
        changed = None
        if self._prev_grey is not None:
            changed = cv2.absdiff(grey, self._prev_grey) > 20
        self._prev_grey = grey
        shape = (self.height, self.width)
        new: list[_Candidate] = []
        log: list[ArmGeometry] = []
        for b in blobs:
            g = arm_geometry(labels, b, shape, self.cfg)
            log.append(g)
            hint, motion = None, 0.0
            if changed is not None:
                x0, y0, w, h = b.bbox
                ys, xs = np.nonzero(changed[y0:y0 + h, x0:x0 + w] & (labels[y0:y0 + h, x0:x0 + w] == b.label))
                motion = len(xs) / max(b.area, 1)
                if len(xs) >= 3 and g.elongated:
                    hint = np.array([xs.mean() + x0, ys.mean() + y0])
            prev = min(self.candidates, key=lambda c: float(np.linalg.norm(c.xy - g.centroid)), default=None)
            if prev is not None and prev.root is not None and g.elongated and hint is None:
                hint = prev.xy  # continuity with the candidate's hand end
            i = _initial_end(g, hint, self.cfg) if g.elongated else 0
            p, root = g.ends[i], (g.ends[1 - i] if g.elongated else None)
            if prev is not None and np.linalg.norm(prev.xy - p) <= self.cfg.max_gate_px:
                c = _Candidate(p, root, b.area, prev.origin, prev.history + [(self.frame, p)], prev.hits + 1, b.label,
                               prev.motion + motion)
            else:
                c = _Candidate(p, root, b.area, p.copy(), [(self.frame, p)], 1, b.label, motion)
            c.half_width, c.bbox = g.half_width, b.bbox
            new.append(c)
        self.candidates = new
        self._log_candidates(self.frame, log)
        ready = [c for c in new if c.hits >= self.cfg.confirm_frames and c.motion >= self.cfg.min_motion_fraction
                 and np.linalg.norm(c.xy - c.origin) >= self.cfg.min_motion_px]
        chosen = max(ready, key=lambda c: c.motion, default=None)
        if chosen is None and self.scene.initial is not None:
            # the scene holds no hand: skin foreground that persists is the hand, moving or not
            still = [c for c in new if c.hits >= self.cfg.still_confirm_frames]
            chosen = max(still, key=lambda c: c.area, default=None)
            # a still blob may be clutter (an object moved while the scene was learnt): its colour is not learnt
            # as this person's skin until it moves like a hand
            self._colour_hold = chosen.xy.copy() if chosen is not None and self.cfg.still_holds_colour else None
        else:
            self._colour_hold = None
        if chosen is None:
            return HandObservation(self.frame, TrackStatus.SEARCHING, None, False)
        self.kf = self._new_filter(chosen.xy)
        self._colour_before = self.skin.colour_state()
        if len(chosen.history) >= 2:
            (f0, p0), (f1, p1) = chosen.history[-2], chosen.history[-1]
            self.kf.x[2:] = (p1 - p0) / max(f1 - f0, 1)
        self.frames_tracked = 0
        self._prev_grey = None
        self.candidates = []
        self.coast = 0
        self.root = chosen.root
        self.anchor, self.anchor_n, self._swap_votes = None, 0, 0
        self._end_history = deque(maxlen=self.cfg.spread_window)
        status = TrackStatus.REFOUND if self._since_loss else TrackStatus.TRACKING
        self.status = status
        self._assigned = next((b for b in blobs if b.label == chosen.label), None)
        bx, by, bw, bh = chosen.bbox
        self._arm_box = (bx, by, bx + bw, by + bh)
        self._palm_r = chosen.half_width
        self.track_area = float(chosen.area)
        # the candidate's own earlier frames, then a backward pass through the searched frames before them
        for f, p in chosen.history[:-1]:
            self._revisions[f] = (float(p[0]), float(p[1]))
        first_f, first_p = chosen.history[0]
        older = [item for item in self._buffer if item[0] < first_f]
        self._buffer = []
        if older:
            self._pending = {"due": self.frame + self.cfg.backfill_delay, "frames": older, "xy": first_p.copy(),
                             "root": None if chosen.root is None else chosen.root.copy()}
        xy = (float(chosen.xy[0]), float(chosen.xy[1]))
        return HandObservation(self.frame, status, xy, True, chosen.area, self.cfg.min_gate_px)

    def _run_backfill(self) -> None:
        """Track the hand backwards through the frames searched before an acquisition (see module docstring).

        Each earlier frame takes the skin-and-foreground blob whose hand end
        (ends assigned by continuity with the later frame's hand and root) is
        within ``backfill_gate_px`` of the later frame's hand; where the hand
        rested still for long the scene model may not tell it from the scene,
        so the plain skin blobs are tried next.  Stops after
        ``backfill_misses`` frames without a blob.
        """
        job, self._pending = self._pending, None
        xy, root = job["xy"], job["root"]
        misses = 0
        shape = (self.height, self.width)
        for f, frame, gain in reversed(job["frames"]):
            reach = self.cfg.backfill_gate_px + self.cfg.roi_margin_px
            pts = [xy] if root is None else [xy, root]
            x0 = max(0, int(min(p[0] for p in pts) - reach))
            y0 = max(0, int(min(p[1] for p in pts) - reach))
            x1 = min(self.width, int(max(p[0] for p in pts) + reach) + 1)
            y1 = min(self.height, int(max(p[1] for p in pts) + reach) + 1)
            found = None
            for use_scene in (True, False):
                labels, blobs = self._segment(frame, (x0, y0, x1, y1), gain, use_scene)
                best = None
                geoms = [arm_geometry(labels, b, shape, self.cfg, (x0, y0)) for b in blobs]
                if use_scene or not self.candidate_log.get(f):
                    self._log_candidates(f, geoms, motion=False)
                for g in geoms:
                    i = self._continuing_end(g, xy, root)
                    d = float(np.linalg.norm(g.ends[i] - xy))
                    if d <= self.cfg.backfill_gate_px and (best is None or d < best[0]):
                        best = (d, g.ends[i], g.ends[1 - i] if g.elongated else None)
                if best is not None:
                    found = best
                    break
            if found is None:
                misses += 1
                if misses > self.cfg.backfill_misses:
                    break
                continue
            misses = 0
            xy, root = found[1], (found[2] if found[2] is not None else root)
            self._revisions[f] = (float(xy[0]), float(xy[1]))

    # -- tracking --------------------------------------------------------------------

    def _continuing_end(self, g: ArmGeometry, hand: np.ndarray, root: Optional[np.ndarray]) -> int:
        """Index of the end that continues the hand: border rule, else the cheaper assignment of both ends."""
        if not g.elongated:
            return 0
        if g.on_border[0] != g.on_border[1]:
            return 1 if g.on_border[0] else 0
        cost = [float(np.sum((g.ends[i] - hand) ** 2)) for i in (0, 1)]
        if root is not None:
            cost[0] += float(np.sum((g.ends[1] - root) ** 2))
            cost[1] += float(np.sum((g.ends[0] - root) ** 2))
        return int(cost[1] < cost[0])

    def _track(self, labels: np.ndarray, blobs: list[Blob], region: tuple[int, int, int, int],
               final: bool = False) -> Optional[HandObservation]:
        kf = self.kf
        assert kf is not None
        x_prior, P_prior = kf.x.copy(), kf.P.copy()
        kf.predict()
        pred = kf.x[:2].copy()
        pred_root = None if self.root is None else self.root + kf.x[2:] * 0.5
        S = kf.H @ kf.P @ kf.H.T + kf.R
        S_inv = inverse_2x2(S)
        s_max = symmetric_eigen_2x2(float(S[0, 0]), 0.5 * float(S[0, 1] + S[1, 0]), float(S[1, 1]))[1]
        gate_px = float(np.sqrt(self.cfg.gate_chi2 * s_max))
        gate_px = min(max(gate_px, self.cfg.min_gate_px), self.cfg.max_gate_px)
        ox, oy = region[0], region[1]
        shape = (self.height, self.width)
        reach = self.cfg.max_gate_px
        best = None
        log: list[ArmGeometry] = []
        for b in blobs:
            bx, by, bw, bh = b.bbox
            if not (bx + ox - reach <= pred[0] <= bx + ox + bw + reach and by + oy - reach <= pred[1] <= by + oy + bh + reach):
                continue
            g = arm_geometry(labels, b, shape, self.cfg, (ox, oy))
            log.append(g)
            i = self._continuing_end(g, pred, pred_root)
            r = g.ends[i] - pred
            d2 = float(r @ S_inv @ r)
            dist = float(np.linalg.norm(r))
            if not ((d2 <= self.cfg.gate_chi2 or dist <= self.cfg.min_gate_px) and dist <= self.cfg.max_gate_px):
                continue
            if b.area < self.cfg.min_area_ratio * self.track_area and dist > self.cfg.min_gate_px:
                continue  # far too small to be the hand that was tracked
            if best is None or d2 < best[0]:
                best = (d2, g, i)
        if not final and ((best is not None and self._touches_region_edge(best[1].blob, region))
                          or (self.cfg.redo_cut_blobs and any(self._touches_region_edge(g.blob, region) for g in log))):
            # a blob cut by the region has the wrong ends (the hand of an arm reaching out of it is missing from
            # the hypotheses while the track sits on another piece): redo on the full frame
            kf.x, kf.P = x_prior, P_prior
            return None
        self._log_candidates(self.frame, log)
        self._logged_geoms = log
        if best is not None:
            _, g, i = best
            i = self._check_end_swap(g, i)
            z = g.ends[i]
            jumped = self.coast > 0 and float(np.hypot(*(z - pred))) > self.cfg.refound_restart_px
            if self._swapped or jumped:
                kf.x[:2] = z
                kf.x[2:] = 0.0
                kf.P = self._rest_covariance()
            kf.update(z)
            self.root = g.ends[1 - i].copy() if g.elongated else None
            if self.root is not None:
                if self.anchor is None:
                    self.anchor = self.root.copy()
                else:
                    self.anchor += self.cfg.anchor_rate * (self.root - self.anchor)
                self.anchor_n += 1
            refound = self.status in (TrackStatus.OCCLUDED, TrackStatus.LOST) or (self.status == TrackStatus.REFOUND and self.coast > 0)
            self.coast = 0
            self.status = TrackStatus.REFOUND if refound else TrackStatus.TRACKING
            self._assigned = g.blob
            bx, by, bw, bh = g.blob.bbox
            self._arm_box = (bx + ox, by + oy, bx + ox + bw, by + oy + bh)
            self._palm_r = g.end_radius[i]
            self.track_area = 0.8 * self.track_area + 0.2 * g.blob.area
            return HandObservation(self.frame, self.status, (float(kf.x[0]), float(kf.x[1])), True, g.blob.area, gate_px)
        self.coast += 1
        self._swap_votes = 0
        if self.coast > self.cfg.max_coast or not (-gate_px <= pred[0] <= self.width + gate_px and -gate_px <= pred[1] <= self.height + gate_px):
            if self._colour_before is not None and self.frames_tracked < self.cfg.colour_trial_frames:
                # a short-lived track may have been clutter: the colour learnt from it is not this person's skin
                self.skin.restore_colour(self._colour_before)
            self._colour_before = None
            self.kf = None
            self.status = TrackStatus.LOST
            self._since_loss = True
            self.candidates = []
            self._arm_box = None
            self._prev_grey = None
            return HandObservation(self.frame, TrackStatus.LOST, None, False, 0, gate_px)
        self.status = TrackStatus.OCCLUDED
        x = float(np.clip(pred[0], 0, self.width - 1))
        y = float(np.clip(pred[1], 0, self.height - 1))
        return HandObservation(self.frame, TrackStatus.OCCLUDED, (x, y), False, 0, gate_px)

    def _check_end_swap(self, g: ArmGeometry, i: int) -> int:
        """Keep the track on the arm's hand end; returns the (possibly swapped) hand-end index.

        Two cues.  Long-term: over the last ``spread_window`` frames the
        elbow end of the arm stays near the body while the hand roams, so when
        the end being tracked as the root has spread (mean distance from its
        mean) more than ``spread_ratio`` times the tracked hand end's, the
        assignment is the wrong way round and is swapped at once, whatever
        the acquisition chose; the root anchor is then the old hand end's
        mean.  Short-term: once the anchor is trusted, ``end_swap_frames``
        consecutive frames in which the tracked end is nearer the anchor than
        the other end (by ``anchor_margin`` of the arm's length) swap it back
        after a merge or split of the blob flipped the ends.
        """
        self._swapped = False
        if not g.elongated or g.on_border[0] != g.on_border[1]:
            self._swap_votes = 0
            return i
        hand, other = g.ends[i], g.ends[1 - i]
        self._end_history.append((hand.copy(), other.copy()))
        swap = False
        if len(self._end_history) >= self.cfg.spread_min_frames:
            h = np.array([a for a, _ in self._end_history])
            o = np.array([b for _, b in self._end_history])
            spread_h = float(np.linalg.norm(h - h.mean(axis=0), axis=1).mean())
            spread_o = float(np.linalg.norm(o - o.mean(axis=0), axis=1).mean())
            if spread_o > self.cfg.spread_ratio * spread_h + self.cfg.spread_px:
                swap = True
                self.anchor, self.anchor_n = h.mean(axis=0), self.cfg.anchor_min_frames
        if not swap:
            anchored = self.anchor is not None and self.anchor_n >= self.cfg.anchor_min_frames
            vote = False
            if anchored:
                margin = self.cfg.anchor_margin * g.length
                # the tracked end is nearer where the arm comes from than the other end: it is the elbow end
                vote = float(np.linalg.norm(hand - self.anchor)) + margin < float(np.linalg.norm(other - self.anchor))
            self._swap_votes = self._swap_votes + 1 if vote else 0
            swap = self._swap_votes >= self.cfg.end_swap_frames
        if not swap:
            return i
        self._swap_votes = 0
        self._swapped = True
        self._end_history = deque(((b, a) for a, b in self._end_history), maxlen=self.cfg.spread_window)
        return 1 - i

    def motion_share(self, xy: np.ndarray, radius: float) -> float:
        """Share of the colour values within ``radius`` (a box) of ``xy`` that changed over the last ``motion_frames`` frames."""
        if len(self._recent) < 2:
            return 0.0
        r = max(float(radius), 2.0)
        x, y = float(xy[0]), float(xy[1])
        x0, x1 = max(0, int(x - r)), min(self.width, int(x + r) + 1)
        y0, y1 = max(0, int(y - r)), min(self.height, int(y + r) + 1)
        if x1 <= x0 or y1 <= y0:
            return 0.0
        diff = cv2.absdiff(self._recent[-1][y0:y1, x0:x1], self._recent[0][y0:y1, x0:x1])
        return cv2.countNonZero(cv2.compare(diff.reshape(y1 - y0, -1), self.cfg.motion_grey, cv2.CMP_GT)) / diff.size

    def _update_still_age(self, frame_bgr: np.ndarray) -> None:
        """Scene updates through which each pixel's grey value has not changed by more than ``still_grey`` (saturating).

        Measured between consecutive scene updates (``scene_update_every`` frames apart), which is when it is used.
        """
        grey = cv2.cvtColor(frame_bgr, cv2.COLOR_BGR2GRAY)
        if self._grey is not None:
            changed = cv2.compare(cv2.absdiff(grey, self._grey), self.cfg.still_grey, cv2.CMP_GT)
            cv2.add(self._still_age, 1, self._still_age)
            self._still_age[changed > 0] = 0
        self._grey = grey

    def _still_mask(self) -> np.ndarray:
        return cv2.compare(self._still_age, self.cfg.still_updates, cv2.CMP_GE)

    def _claimed_mask(self, obs: HandObservation) -> Optional[np.ndarray]:
        """The pixels the scene model must not learn: the tracked hand itself, and arm pixels still changing.

        Arm-blob pixels that have stood still for ``still_updates`` scene updates away from the
        hand are not claimed: a resting forearm, or skin-coloured scene merged
        with the blob (a board where an object stood in the frames the scene
        was learnt from), then becomes scene.
        """
        blob = self.hand_mask()
        if blob is None or obs.xy is None:
            return None
        keep = cv2.bitwise_and(blob, cv2.bitwise_not(self._still_mask()))
        r = max(4, int(round(self.cfg.claim_radii * max(self._palm_r, 1.0))))
        disk = np.zeros_like(blob)
        cv2.circle(disk, (int(round(obs.xy[0])), int(round(obs.xy[1]))), r, 255, -1)
        keep |= blob & disk
        return cv2.dilate(keep, cv2.getStructuringElement(cv2.MORPH_RECT, (5, 5)))

    def hand_mask(self, dilate: int = 0) -> Optional[np.ndarray]:
        """Full-frame uint8 mask of the blob assigned to the hand in the last frame (None if none was)."""
        if self._assigned is None or self._labels is None:
            return None
        x0, y0, x1, y1 = self._region
        out = np.zeros((self.height, self.width), np.uint8)
        bx, by, bw, bh = self._assigned.bbox
        sub = self._labels[by:by + bh, bx:bx + bw] == self._assigned.label
        out[y0 + by:y0 + by + bh, x0 + bx:x0 + bx + bw][sub] = 255
        if dilate > 1:
            out = cv2.dilate(out, cv2.getStructuringElement(cv2.MORPH_RECT, (dilate, dilate)))
        return out

    # -- colour adaptation ------------------------------------------------------

    def _maybe_adapt(self, frame_bgr: np.ndarray, labels: np.ndarray, region: tuple[int, int, int, int], obs: HandObservation) -> None:
        """Adapt the skin model to the tracked hand's inner pixels, the background model to the rest."""
        if not obs.measured or obs.xy is None or self._assigned is None:
            self.steady = 0
            return
        if self._colour_hold is not None:
            if float(np.hypot(obs.xy[0] - self._colour_hold[0], obs.xy[1] - self._colour_hold[1])) < self.cfg.still_release_px:
                return  # acquired still and not moved yet: the skin model keeps its prior
            self._colour_hold = None
            self.frames_tracked = 0  # it moved: bootstrap the colour from it now
        self.frames_tracked += 1
        self.steady = self.steady + 1 if obs.status == TrackStatus.TRACKING else 0
        bootstrap = self.frames_tracked <= self.cfg.bootstrap_frames
        if not bootstrap and self.steady < self.cfg.adapt_after_steady:
            return  # a just re-found track may be on the wrong blob: do not learn its colour yet
        rx0, ry0 = region[0], region[1]
        if (self.frame % self.cfg.adapt_every == 0 or bootstrap) and self._palm_r >= 1.5:
            # only the inner palm: pixels there are hand for sure, whatever the blob merged with
            x, y = obs.xy
            r = 0.8 * self._palm_r
            x0, x1 = max(rx0, int(x - r)), min(region[2], int(x + r) + 2)
            y0, y1 = max(ry0, int(y - r)), min(region[3], int(y + r) + 2)
            if x1 > x0 and y1 > y0:
                yy, xx = np.ogrid[y0:y1, x0:x1]
                sel = ((xx - x) ** 2 + (yy - y) ** 2 <= r * r) & (labels[y0 - ry0:y1 - ry0, x0 - rx0:x1 - rx0] == self._assigned.label)
                self.skin.adapt(frame_bgr[y0:y1, x0:x1][sel], min_pixels=8, rate=self.cfg.bootstrap_rate if bootstrap else None)
            if self.frames_tracked == self.cfg.bootstrap_frames:
                self.skin.anchor = self.skin.mean.copy()  # this person's skin: later drift is bounded around it
        if self.frame % self.cfg.background_every == 0:
            # only the tracked arm is left out: skin-coloured clutter belongs to the background
            self.skin.adapt_background(frame_bgr, self.hand_mask(dilate=9), stride=4)


def _viterbi_hands(frames_hyps: list, cfg: HandTrackerConfig) -> list[int]:
    """Best state per frame (0: no hand, k: hypothesis k-1) under the costs of :func:`smooth_hand_track`."""
    inf = 1e18
    # every frame's hypotheses as arrays in one pass (hand, root -- the hand for a compact blob --, has-root, own cost)
    counts = [len(h) for h in frames_hyps]
    flat = [c for hyps in frames_hyps for c in hyps]
    if flat:
        all_h = np.array([c[0] for c in flat], float).reshape(-1, 2)
        all_r = np.array([c[1] if c[1] is not None else c[0] for c in flat], float).reshape(-1, 2)
        all_hr = np.array([c[1] is not None for c in flat], bool)
        all_u = np.array([c[3] if len(c) > 3 else 0.0 for c in flat], float)
        if cfg.root_from_top:
            arm = np.sqrt(((all_h - all_r) ** 2).sum(axis=1))
            all_u += cfg.smooth_top_cost * (all_hr & (all_h[:, 1] < all_r[:, 1] - 0.2 * arm))
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(int)
    w_hand, w_root = 1.0 / cfg.smooth_hand_px**2, 1.0 / cfg.smooth_root_px**2
    jump2 = cfg.smooth_max_jump_px**2
    # the move costs between the hypotheses of every pair of consecutive frames at once (padded to the most
    # hypotheses of a frame; the loop below reads only the real ones), the same arithmetic per element
    T, kmax = len(counts), max(counts, default=0)
    moves = None
    if kmax and T > 1:
        frame_of = np.repeat(np.arange(T), counts)
        slot = np.arange(len(flat)) - offsets[frame_of]
        H, R = np.zeros((T, kmax, 2)), np.zeros((T, kmax, 2))
        HR = np.zeros((T, kmax), bool)
        H[frame_of, slot], R[frame_of, slot], HR[frame_of, slot] = all_h, all_r, all_hr
        dh2_all = ((H[:-1, :, None, :] - H[1:, None, :, :]) ** 2).sum(axis=3)
        dr2_all = ((R[:-1, :, None, :] - R[1:, None, :, :]) ** 2).sum(axis=3)
        both_all = HR[:-1, :, None] & HR[1:, None, :]
        one_all = HR[:-1, :, None] != HR[1:, None, :]
        moves = w_hand * dh2_all + both_all * (w_root * dr2_all) + one_all * cfg.smooth_topology_cost
        if cfg.smooth_switch_cost > 0:
            # a truncated quadratic: moving to another blob (an identity switch) costs at most this, so a
            # path that started on the wrong piece of skin is not held there by the size of the jump back
            moves = np.minimum(moves, cfg.smooth_switch_cost)
        moves[dh2_all > jump2] = inf
    costs = np.zeros(1)
    prev_k = 0
    back: list[np.ndarray] = []
    for t, k in enumerate(counts):
        new = np.empty(k + 1)
        ptr = np.zeros(k + 1, int)
        stay = costs[0] + cfg.smooth_none_cost
        if len(costs) > 1:
            j = int(np.argmin(costs[1:]))
            leave = costs[1 + j] + cfg.smooth_enter_cost + cfg.smooth_none_cost
        if len(costs) > 1 and leave < stay:
            new[0], ptr[0] = leave, 1 + j
        else:
            new[0], ptr[0] = stay, 0
        if k:
            unary = all_u[offsets[t]:offsets[t + 1]]
            trans = np.empty((len(costs), k))
            trans[0] = costs[0] + cfg.smooth_enter_cost
            if prev_k:
                trans[1:] = costs[1:, None] + moves[t - 1, :prev_k, :k]
            ptr[1:] = np.argmin(trans, axis=0)
            new[1:] = trans[ptr[1:], np.arange(k)] + unary
        prev_k = k
        back.append(ptr)
        costs = new
    states = [0] * len(frames_hyps)
    state = int(np.argmin(costs))
    for t in range(len(frames_hyps) - 1, -1, -1):
        states[t] = state
        state = int(back[t][state])
    return states


def extend_hidden_hands(hands: np.ndarray, roots: np.ndarray, areas: np.ndarray, cfg: HandTrackerConfig) -> np.ndarray:
    """Hands hidden behind what they hold or a standing object, predicted from the visible arm.

    ``hands``, ``roots``: (T, 2) hand point and arm root of the joint path
    (NaN where there is none or the blob is compact), ``areas``: (T,) the
    skin pixels of its blob.  A hand that goes behind something leaves the
    forearm's skin blob ending short of it: the arm's length ``|hand - root|``
    drops within a frame or two and the blob loses the hand's pixels, while
    an arm that turns towards the camera shortens gradually and a path that
    moves to another blob need not shrink.  So when the length falls below
    ``(1 - hidden_drop_frac)`` of the longest of the previous
    ``hidden_drop_frames`` frames (and by ``hidden_drop_px`` at least) and
    the area below ``(1 - hidden_area_frac)`` of that frame's, the hand is taken on the visible arm's axis at that earlier length, for as
    long as the arm stays that short.  The same runs backwards in time (a
    hand hidden at the start of the clip, or until it reappears); where both
    passes predict a frame, at the mean of their lengths.  The earlier
    length may not exceed the ``hidden_length_quantile`` of the path's arm
    lengths (the clip's usual arm): a blob that merged with other skin and
    then split again also shortens and shrinks suddenly.  Returns a copy.
    """
    n = len(hands)
    length = np.where(np.isfinite(roots[:, 0]), np.linalg.norm(hands - roots, axis=1), np.nan)
    sums, counts = np.zeros(n), np.zeros(n)
    finite = length[np.isfinite(length)]
    usual = float(np.quantile(finite, cfg.hidden_length_quantile)) if len(finite) else 0.0  # the clip's usual arm length
    for order in (range(n), range(n - 1, -1, -1)):
        ref = math.nan
        history: list[tuple[float, float]] = []  # (length, area) of the arm's recent frames with its hand in view
        for t in order:
            if not np.isfinite(length[t]):
                ref, history = math.nan, []  # no arm: nothing to continue
                continue
            if np.isfinite(ref) and length[t] < (1.0 - cfg.hidden_drop_frac) * ref:
                sums[t] += ref
                counts[t] += 1
                continue
            ref = math.nan
            recent = history[-cfg.hidden_drop_frames:]
            if recent:
                top, top_area = max(recent)
                if length[t] < (1.0 - cfg.hidden_drop_frac) * top and top - length[t] >= cfg.hidden_drop_px \
                        and areas[t] < (1.0 - cfg.hidden_area_frac) * top_area and top <= usual:
                    ref = top
                    sums[t] += ref
                    counts[t] += 1
                    continue
            history.append((float(length[t]), float(areas[t])))
    out = hands.copy()
    for t in np.nonzero(counts)[0]:
        axis = hands[t] - roots[t]
        out[t] = roots[t] + axis / max(float(length[t]), 1e-6) * (sums[t] / counts[t])
    return out


def hidden_hand_hypotheses(frames_hyps: list, cfg: HandTrackerConfig, usual_length: float,
                           path_roots: Optional[np.ndarray] = None) -> list[list[tuple]]:
    """Per frame, hidden-hand hypotheses: the hand beyond an arm's visible end, at a length the arm had.

    A hand that goes behind what it holds or a standing object leaves the
    forearm's blob ending short of it (round 3 of docs/results/vision.md).
    For every arm hypothesis (root ``r``, axis ``u``, length ``L``, area
    ``A``) of frame ``t`` -- with ``path_roots`` only those continuing the
    root of the path chosen without hidden hands -- the hand may be at
    ``r + u * M``: ``M`` is the longest length of an arm whose root lies
    within ``hidden_state_root_px``, whose axis within
    ``hidden_state_angle_deg``, in the previous ``hidden_state_memory``
    frames, and whose blob had the pixels of the missing piece (at least
    ``hidden_state_area_frac`` x its width x ``M - L`` more: a thin piece of
    merged skin is not a hand), when ``L`` is shorter than ``M`` by
    ``hidden_state_drop_frac`` and ``hidden_drop_px``.  A hidden hand carries
    its ``M`` on to arms at most ``hidden_state_carry`` frames away, so it
    stays hidden as long as the arm stays short; only runs of at least
    ``hidden_state_min_run`` frames are kept.  The same backwards in time.
    ``M`` is capped at ``usual_length`` (the clip's usual arm: a blob merged
    with other skin is longer).  Each costs ``hidden_state_cost`` per frame
    in the joint path, which therefore takes one where the visible end jumps
    back and forth around it -- the hand disappearing and reappearing -- and
    not where the arm shortens and lengthens smoothly (turning towards the
    camera), plus ``hidden_state_arm_cost_share`` of the visible arm's own
    cost (its motion cost: how little the visible end moves speaks only in
    part for a hand hidden beyond it).  The arm's width is estimated from area and length as a
    rectangle with round ends, ``A = w (L + w)``.  Returns (hand, root, area,
    cost) tuples per frame.
    """
    n = len(frames_hyps)
    out: list[list[tuple]] = [[] for _ in range(n)]
    rows = [(t, c[0], c[1], c[2], c[3] if len(c) > 3 else 0.0) for t, hyps in enumerate(frames_hyps) for c in hyps if c[1] is not None
            and (path_roots is None or (np.isfinite(path_roots[t, 0])
                                        and float(np.linalg.norm(np.asarray(c[1]) - path_roots[t])) <= cfg.hidden_state_root_px))]
    if not rows:
        return out
    frame = np.array([r[0] for r in rows])
    hand = np.array([r[1] for r in rows], float)
    root = np.array([r[2] for r in rows], float)
    area = np.array([r[3] for r in rows])
    own_cost = np.array([r[4] for r in rows], float)
    length = np.linalg.norm(hand - root, axis=1)
    keep = length > 1e-6
    frame, hand, root, area, length, own_cost = frame[keep], hand[keep], root[keep], area[keep], length[keep], own_cost[keep]
    if not len(frame):
        return out
    axis = (hand - root) / length[:, None]
    cos_max = math.cos(math.radians(cfg.hidden_state_angle_deg))
    m = cfg.hidden_state_memory
    width = (np.sqrt(length**2 + 4.0 * area) - length) / 2.0  # A = w (L + w)
    for sign in (1, -1):
        # pairs (i, j): arm j lies in arm i's memory (the m frames before it, or after it going backwards)
        lo = np.searchsorted(frame, frame - m if sign > 0 else frame + 1, side="left")
        hi = np.searchsorted(frame, frame if sign > 0 else frame + m, side="left" if sign > 0 else "right")
        counts = np.maximum(hi - lo, 0)
        i_idx = np.repeat(np.arange(len(frame)), counts)
        j_idx = np.repeat(lo, counts) + (np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts))
        near = (np.linalg.norm(root[i_idx] - root[j_idx], axis=1) <= cfg.hidden_state_root_px) \
            & (np.einsum("ij,ij->i", axis[i_idx], axis[j_idx]) >= cos_max)
        i_idx, j_idx = i_idx[near], j_idx[near]
        seen = np.zeros(len(frame))
        ok = (area[j_idx] - area[i_idx]) >= cfg.hidden_state_area_frac * width[j_idx] * (length[j_idx] - length[i_idx])
        np.maximum.at(seen, i_idx[ok], length[j_idx[ok]])
        best = np.minimum(seen, usual_length)
        hidden = np.zeros(len(frame), bool)
        for _ in range(len(frame)):  # hidden arms carry their remembered length on (each round one step further)
            now = (length < (1.0 - cfg.hidden_state_drop_frac) * best) & (best - length >= cfg.hidden_drop_px)
            if np.array_equal(now, hidden):
                break
            hidden = now
            carried = np.zeros(len(frame))
            sel = hidden[j_idx] & (np.abs(frame[i_idx] - frame[j_idx]) <= cfg.hidden_state_carry)
            np.maximum.at(carried, i_idx[sel], best[j_idx[sel]])
            best = np.minimum(np.maximum(seen, carried), usual_length)
        if cfg.hidden_state_min_run > 1:  # runs of consecutive frames with a hidden arm
            frames_hidden = np.zeros(n + 2, bool)
            frames_hidden[frame[hidden] + 1] = True
            edges = np.diff(frames_hidden.astype(int))
            starts, ends = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]
            ok_frame = np.zeros(n, bool)
            for a, b in zip(starts, ends):
                if b - a >= cfg.hidden_state_min_run:
                    ok_frame[a:b] = True
            hidden &= ok_frame[frame]
        for i in np.nonzero(hidden)[0]:
            p = root[i] + axis[i] * best[i]
            out[int(frame[i])].append((p, root[i].copy(), int(area[i]), cfg.hidden_state_cost + cfg.hidden_state_arm_cost_share * own_cost[i]))
    return out


def hidden_stub_hypotheses(frames_hyps: list, states: list[int], cfg: HandTrackerConfig, usual_length: float) -> list[list[tuple]]:
    """Per frame, the hand hidden beyond a stub of its arm: the path's compact blob where its arm's root was.

    When the hand and most of the forearm go behind a standing object only
    the piece of the arm at its root stays in view, a compact blob without
    an axis of its own.  Where the path (``states``, found without hidden
    hands) is on a compact blob whose centroid lies within
    ``hidden_state_root_px`` of the root of the path's arm in a frame at most
    ``hidden_state_memory`` frames before (or after), and that arm's blob had
    the pixels of the missing piece (``hidden_state_area_frac`` x its width x
    its length more), the hand may be at the stub plus that arm (its axis
    and length, capped at ``usual_length``), the nearest such frame in time
    deciding; stubs at most ``hidden_state_carry`` frames from one carry its
    arm on; runs shorter than ``hidden_state_min_run`` frames are dropped.
    Costs as in :func:`hidden_hand_hypotheses`.  Returns (hand, root, area,
    cost) tuples per frame.
    """
    n = len(frames_hyps)
    out: list[list[tuple]] = [[] for _ in range(n)]
    chosen = [frames_hyps[t][k - 1] if k > 0 else None for t, k in enumerate(states)]
    arm_frames = [t for t, c in enumerate(chosen) if c is not None and c[1] is not None]
    stub_frames = [t for t, c in enumerate(chosen) if c is not None and c[1] is None]
    if not arm_frames or not stub_frames:
        return out
    arm_t = np.array(arm_frames)
    arm_root = np.array([chosen[t][1] for t in arm_frames], float)
    arm_hand = np.array([chosen[t][0] for t in arm_frames], float)
    arm_area = np.array([chosen[t][2] for t in arm_frames], float)
    arm_len = np.linalg.norm(arm_hand - arm_root, axis=1)
    arm_width = (np.sqrt(arm_len**2 + 4.0 * arm_area) - arm_len) / 2.0
    stub_t = np.array(stub_frames)
    centre = np.array([chosen[t][0] for t in stub_frames], float)
    stub_area = np.array([chosen[t][2] for t in stub_frames], float)
    d_root = np.sqrt(((arm_root[None, :, :] - centre[:, None, :]) ** 2).sum(axis=2))  # (stubs, arms)
    d_hand = np.sqrt(((arm_hand[None, :, :] - centre[:, None, :]) ** 2).sum(axis=2))
    dt = np.abs(arm_t[None, :] - stub_t[:, None]).astype(float)
    near = (dt <= cfg.hidden_state_memory) & (d_root <= cfg.hidden_state_root_px) \
        & (d_root <= cfg.hidden_stub_root_ratio * d_hand) & (arm_len >= cfg.hidden_drop_px)[None, :] \
        & (arm_area[None, :] - stub_area[:, None] >= (cfg.hidden_state_area_frac * arm_width * arm_len)[None, :])
    dt[~near] = np.inf
    nearest = np.argmin(dt, axis=1)  # per stub the arm nearest in time among those it continues
    found: dict[int, tuple[np.ndarray, float]] = {}  # stub frame -> (unit axis, length) of the arm it continues
    for i in np.nonzero(near.any(axis=1))[0]:
        j = nearest[i]
        found[int(stub_t[i])] = ((arm_hand[j] - arm_root[j]) / arm_len[j], min(float(arm_len[j]), usual_length))
    stubs = set(stub_frames)
    for order in (stub_frames, stub_frames[::-1]):  # carry an arm on through neighbouring stubs
        for t in order:
            if t in found:
                continue
            for d in range(1, cfg.hidden_state_carry + 1):
                u = t - d if t - d in found else (t + d if t + d in found else None)
                if u is not None:
                    found[t] = found[u]
                    break
    run: list[int] = []
    for t in sorted(found) + [n + cfg.hidden_state_min_run + 1]:
        if run and t != run[-1] + 1:
            if len(run) >= cfg.hidden_state_min_run:
                for u in run:
                    axis, length = found[u]
                    c = chosen[u]
                    centre = np.asarray(c[0], float)
                    cost = cfg.hidden_state_cost + cfg.hidden_state_arm_cost_share * (c[3] if len(c) > 3 else 0.0)
                    out[u].append((centre + axis * length, centre.copy(), int(c[2]), cost))
            run = []
        if t in stubs:
            run.append(t)
    return out


def joint_path(candidate_log: dict[int, list[tuple]], frame_count: int,
               cfg: HandTrackerConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The Viterbi path of :func:`smooth_hand_track` before hidden hands and gaps are filled.

    Returns (T, 2) hand points, (T, 2) arm roots (NaN for a compact blob or
    no hand) and (T,) the blob areas (0 without a hand).
    """
    frames_hyps = [candidate_log.get(t, []) for t in range(frame_count)]
    states = _viterbi_hands(frames_hyps, cfg)
    if cfg.hidden_states:
        # the clip's usual arm length from the path without hidden hands, then the path again with them
        path_arms = [frames_hyps[t][k - 1] for t, k in enumerate(states) if k > 0 and frames_hyps[t][k - 1][1] is not None]
        lengths = np.array([float(np.linalg.norm(np.asarray(c[0]) - np.asarray(c[1]))) for c in path_arms])
        if len(lengths):
            usual = float(np.quantile(lengths, cfg.hidden_state_quantile))
            path_roots = np.full((frame_count, 2), np.nan)
            for t, k in enumerate(states):
                if k > 0 and frames_hyps[t][k - 1][1] is not None:
                    path_roots[t] = frames_hyps[t][k - 1][1]
            extra = hidden_hand_hypotheses(frames_hyps, cfg, usual, path_roots)
            if cfg.hidden_stubs:
                stub = hidden_stub_hypotheses(frames_hyps, states, cfg, usual)
                extra = [e + x for e, x in zip(extra, stub)]
            if any(extra):
                frames_hyps = [list(h) + e for h, e in zip(frames_hyps, extra)]
                states = _viterbi_hands(frames_hyps, cfg)
    hands = np.full((frame_count, 2), np.nan)
    roots = np.full((frame_count, 2), np.nan)
    areas = np.zeros(frame_count)
    for t, k in enumerate(states):
        if k > 0:
            hands[t] = frames_hyps[t][k - 1][0]
            areas[t] = frames_hyps[t][k - 1][2]
            if frames_hyps[t][k - 1][1] is not None:
                roots[t] = frames_hyps[t][k - 1][1]
    return hands, roots, areas


def smooth_hand_track(candidate_log: dict[int, list[tuple]], frame_count: int,
                      cfg: Optional[HandTrackerConfig] = None) -> np.ndarray:
    """The hand through a whole clip, chosen jointly over all frames (offline): Viterbi over the hypotheses.

    Each frame offers the hypotheses the tracker logged (both hand/root
    assignments of every arm blob it looked at, the centroid of every compact
    blob) and a "no hand" state.  The path minimises the summed cost

    - motion: ``(|hand_t - hand_t-1| / smooth_hand_px)^2 + (|root_t - root_t-1| / smooth_root_px)^2``
      (infinite beyond ``smooth_max_jump_px``), ``smooth_topology_cost`` when
      only one of the two has a root; the sum at most ``smooth_switch_cost``
      (a truncated quadratic: a jump to another blob is an identity switch of
      a fixed price, so a path that began on the wrong piece of skin -- the
      stub of an arm whose hand is hidden at the clip's start -- moves to the
      hand once the hand's own evidence outweighs it, within the jump limit);
    - ``smooth_top_cost`` per frame whose hand end lies above its root end
      (with ``root_from_top``: the person is behind the table, the arm comes
      from above; a fixed anchor point "where the arm comes from", the median
      root of the path, was tried and is worse: in some views the hand works
      where the elbow usually is);
    - ``smooth_none_cost`` per frame without a hand, ``smooth_enter_cost`` to
      leave or re-enter that state;
    - the hypothesis' own cost, its optional 4th element (the tracker logs
      ``truncated_end_cost`` for an arm end with a piece of the arm beyond
      it, ``motion_cost`` scaled by how much less it moves than the most
      moving hypothesis of its frame).

    Swapping hand and root costs two jumps of the arm's length, so a path
    keeps one assignment along a stretch of frames and the weak per-frame
    prior decides it for the whole stretch -- the causal tracker has to decide
    it at once.  With ``hidden_states`` (the default) each frame also offers
    hands hidden beyond the end of the path's arm at a length the arm had
    (:func:`hidden_hand_hypotheses`; the path is found once without them to
    know the arm and its usual length, then again with them).  With
    ``separate_blob_cost`` (off by default: round 5 found no gain) the second
    path also charges hypotheses where a still blob was seen beside the first
    path's hand (:func:`separate_blob_marks`: the other, resting hand).  With
    ``predict_hidden_hands`` (round 2's rule), where the chosen arm suddenly
    ends short of where its hand was, the hand is predicted along the arm
    after the path (:func:`extend_hidden_hands`).
    Gaps of at most ``smooth_fill_frames`` between stretches with
    a hand are filled by linear interpolation.  Returns (T, 2) positions, NaN
    where the path has no hand.
    """
    cfg = cfg or HandTrackerConfig()
    out, roots, areas = joint_path(candidate_log, frame_count, cfg)
    if cfg.predict_hidden_hands:
        out = extend_hidden_hands(out, roots, areas, cfg)
    # short gaps between stretches with a hand: linear interpolation
    known = np.nonzero(np.isfinite(out[:, 0]))[0]
    for a, b in zip(known[:-1], known[1:]):
        if 1 < b - a <= cfg.smooth_fill_frames + 1:
            w = ((np.arange(a + 1, b) - a) / (b - a))[:, None]
            out[a + 1:b] = out[a] + w * (out[b] - out[a])
    return out


def scene_sample_frames(frame_count: int, samples: int = 15, span: int = 90) -> list[int]:
    """Frame indices from which :func:`core.vision.skin.median_scene` learns the scene a video starts with.

    Evenly spaced over the first ``span`` frames (6 s at 15 fps): long enough
    that a hand resting at the start and then moving is at a pixel in a
    minority of them, short enough that objects still stand where they stood
    at the start (the scene model follows later changes itself).
    """
    if frame_count <= 0:
        return []
    last = min(frame_count, max(span, samples)) - 1
    return sorted({int(round(x)) for x in np.linspace(0, last, min(samples, last + 1))})


def track_hand(frames: Iterable[np.ndarray], width: int, height: int, config: Optional[HandTrackerConfig] = None) -> list[HandObservation]:
    """Track the hand through a whole clip of BGR frames, offline.

    The static scene is learnt first from the clip itself (median of
    :func:`scene_sample_frames`), so a hand that rests still is foreground
    from the first frame; frames searched before an acquisition get the
    backward pass's positions; finally every position is the one
    :func:`smooth_hand_track` chooses jointly over the clip where it chooses
    one (``status`` and ``measured`` stay as the causal tracker reported).
    """
    clip = list(frames)
    scene = median_scene([clip[i] for i in scene_sample_frames(len(clip))], AdaptiveSkinModel()) if clip else None
    tracker = HandTracker(width, height, config, scene=scene)
    out = [tracker.step(f) for f in clip]
    tracker.finish()
    for f, xy in tracker.pop_revisions().items():
        if 0 <= f < len(out) and out[f].xy is None:
            out[f] = HandObservation(f, out[f].status, xy, False)
    joint = tracker.smoothed_track(len(out))
    for f, o in enumerate(out):
        if np.all(np.isfinite(joint[f])):
            out[f] = HandObservation(f, o.status, (float(joint[f, 0]), float(joint[f, 1])), o.measured, o.blob_area, o.gate_px)
    return out
