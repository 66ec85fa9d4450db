"""3D pose of the hand-forearm limb from calibrated views (Hahn et al. section 2).

Model (Hahn et al. 2, after [7]): a kinematic chain of two rigid parts,
forearm and hand, made of truncated cones: the forearm from the elbow to
the wrist (two cones), the hand from the wrist through palm and knuckles to
the fingers (three truncated cones and one complete cone for the finger
tips).  The pose is the three joints elbow E, wrist W and hand centre H
(world metres); the forearm length ``|W-E|`` and hand length ``|H-W|`` are
estimated at initialisation (the forearm's refined while tracking) and kept
by soft constraints in the fit.  The cone radii start as the model's
anthropometric defaults (:data:`DEFAULT_CONES`) and get one offset, measured
while tracking from the side edges of all views (:func:`measure_radius_offset`):
a model thinner than the limb's images fits them best closer to the cameras,
where it projects wider, so an unmeasured build is a depth bias.

Image statistics (the Shape Flow idea, Hahn et al. 2: the curve is fitted
"by separating the grey value statistics on both sides of the projected
curve"): the statistics of both sides are not fixed grey values but are
re-estimated from every frame, so a change of lighting cannot move the
optimum.  Per view, the outside is described by a background model (the
temporal median of the view over the sequence with the limb's skin-coloured
samples left out, scaled by the frame's own global gain, which is estimated
from the frame) and the inside by the limb's colour (a Gaussian in
normalised rg chromaticity, which a gain change does not alter, learnt from
the limb at initialisation).  Their per-pixel likelihood ratio gives a limb
probability image (a two-class, region-based posterior in the Chan-Vese /
Shape Flow sense) in which the projected model contour has to separate a
limb-like inside from a background-like outside.

Fit: the model's silhouette contour (cone sides, the elbow's rim and the
finger tip) is projected into every view; along the contour normal the
offset where the two-sided window means of the limb probability differ most
(inside higher) is the point's observed edge in the coarse iterations, and
in the fine ones the offset that best separates the colour statistics of
both sides (local two-class Fisher criterion of the current frame) where it
agrees with the probability edge (the probability edge leans outwards by
the mixed rim pixels).  A robust Gauss-Newton step moves the 3D joints so
that all contour points of all views reach their edges at once (soft length
constraints, a weak prior towards the prediction), repeated with a
shrinking search range.  The elbow rim is one-sided evidence: a sleeve may
cover the start of the forearm.  Two region terms judge whole poses: the
separation (mean limb probability inside the model minus in a band just
outside, averaged over the views, 1 = perfect) and the energy (Chan-Vese:
the limb log-odds summed over the rasterised union of the cones, which also
counts limb pixels the model leaves uncovered).  After each fit a
vectorised search over the hand's direction at the wrist and a shift along
the forearm, judged by these terms, catches fast wrist flexions.

Tracking: two hypotheses run in parallel (Hahn et al. 2: "two instances of
the Shape Flow algorithm"): (a) a constant-velocity prediction and (b) the
last pose; both are fitted and the winner-takes-all choice per frame keeps
the one with the better region energy; a loser left far behind is re-seeded
from the winner.  When the winner's separation drops (below an absolute
bound, or below a share of its own recent record) for a few frames, the
limb is re-detected as at initialisation and a detection that fits well
restarts both hypotheses.  The forearm length is measured while tracking
(where the skin ends at the elbow) and the elbow of every frame re-placed
at the final length.

Initialisation (coarse, Hahn et al. 2): in each view the limb probability
image gives blobs; blob combinations whose principal-axis end points
triangulate consistently across the views (epipolar consistency as small
reprojection error) with a limb's length are the candidates (a leaning
worker's head and neck, the other forearm qualify too); each is fitted in
both orientations and the best-separating one wins if it separates well,
otherwise a later frame is tried and the frames before are tracked
backwards.  Variants of the forearm/hand split and the total length are
then fitted on the first frames and the best region energy fixes the
model's lengths.
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from dataclasses import dataclass, field, replace
from typing import Callable, Iterator, Optional, Sequence

import cv2
import numpy as np

from ..geometry import Camera, triangulate
from .skin import PRIOR_COV, PRIOR_MEAN, clean_mask, find_blobs

# (joint a, fraction, joint b, fraction, radius at start, radius at end): positions along the forearm
# (elbow 0 -> wrist 1) or along the hand axis in units of the wrist-to-hand-centre length (hand centre
# at 1.0, finger tips at TIP_FRACTION).  Hahn et al. 2: forearm two truncated cones, hand three
# truncated cones and a complete cone.
TIP_FRACTION = 2.0
DEFAULT_CONES: tuple[tuple[str, float, str, float, float, float], ...] = (
    ("forearm", 0.0, "forearm", 0.5, 0.043, 0.037),
    ("forearm", 0.5, "forearm", 1.0, 0.037, 0.027),
    ("hand", 0.0, "hand", 0.45, 0.027, 0.040),
    ("hand", 0.45, "hand", 1.15, 0.040, 0.035),
    ("hand", 1.15, "hand", 1.55, 0.033, 0.024),
    ("hand", 1.55, "hand", TIP_FRACTION, 0.024, 0.0),
)
#: hand length (wrist to hand centre) over forearm length: variants tried at initialisation
INIT_HAND_RATIOS = (0.30, 0.35, 0.40)
#: elbow-to-fingertip length variants at initialisation (the blob's ends sit inside the limb's: thin finger tips)
INIT_LENGTH_SCALES = (1.0, 1.1)
#: elbow-to-fingertip length of a human hand-forearm limb, for picking the limb's blobs (metres)
LIMB_LENGTH_RANGE = (0.25, 0.75)


@dataclass
class LimbFitConfig:
    """Parameters of the evidence, the contour fit and the tracker (pixels at full resolution, metres)."""

    points_per_cone: int = 5  # contour samples per cone side
    search_px: tuple[float, ...] = (10.0, 7.0, 5.0, 4.0)  # coarse iterations: edge search in the limb probability
    fine_px: tuple[float, ...] = (3.0, 2.0, 2.0)  # fine iterations: colour edges agreeing with the probability edge
    fine_agreement_px: float = 2.5
    min_fisher: float = 2.0  # colour Fisher criterion below which a contour point has no colour edge
    window_px: int = 3  # samples per side in the two-sided statistics
    length_sigma_m: float = 0.004  # soft constraint on forearm / hand length
    motion_sigma_m: float = 0.05  # prior on the step from the prediction (keeps the depth well posed)
    huber_px: float = 1.5
    hidden_elbow_weight: float = 0.1  # weight of elbow-rim points whose skin edge lies inside the model (a sleeve over the elbow)
    min_contrast: float = 0.25  # limb-probability difference below which a contour point has no edge
    energy_clip: float = 4.0  # per-pixel log-odds bound in the region energy (one odd pixel cannot dominate)
    energy_finalists: int = 4  # candidates of the hand search whose region energy is computed
    # evidence
    noise_sigma: float = 4.0  # grey values per channel: sensor noise and compression
    background_rel_sigma: float = 0.05  # relative spread of a background pixel after gain compensation
    background_outlier: float = 0.02  # share of background pixels the median does not explain (shadows, moving body)
    min_skin_sum: float = 60.0  # R+G+B below which a pixel is too dark to be skin
    background_frames: int = 24  # frames sampled over the sequence for the background median
    roi_margin_px: int = 45  # around the predicted limb, where the evidence is computed
    # tracking
    reseed_frames: int = 3  # loser re-seeded after this many frames far behind the winner
    reseed_distance_m: float = 0.06
    # ... or at once when it is far behind and separates below lost_score while the winner does not: it has
    # lost the limb (a fast reversal outran its motion model), and waiting would leave a single live hypothesis
    reseed_when_lost: bool = True
    lost_score: float = 0.35  # region separation below which the winner is taken as lost ...
    lost_frames: int = 3  # ... for this many frames in a row: re-detect
    lost_ratio: float = 0.85  # ... or below this share of its typical separation over the last frames
    typical_frames: int = 60
    redetect_every: int = 4  # frames between two re-detections (each looks at the whole images)
    redetect_margin: float = 0.03  # separation a re-detection must gain over the winner to replace it
    # ... plus this much per metre its joints move away from the winner's: a detection elsewhere, or the same
    # limb turned end for end (the hand hidden, the forearm alone looks alike both ways), must explain the
    # images clearly better than the continuing track (a motion prior on the jump)
    redetect_jump_margin: float = 0.5
    redetect_below: float = 0.7  # a winner separating below this (a start's bound) for lost_frames is re-detected too
    hand_search_deg: tuple[float, ...] = (30.0, 60.0, 90.0)  # hand-direction candidates tried every frame
    hand_search_margin: float = 0.02  # region-separation gain a candidate needs to replace the fit
    axial_search_m: tuple[float, ...] = (-0.04, 0.0, 0.04)  # chain shifts along the forearm tried with the prediction
    max_jump_m: float = 0.15  # a fit moving a joint farther than this in one frame has diverged
    init_frames: int = 4  # frames whose fits fix the model's lengths at initialisation
    init_search_frames: int = 300  # the coarse initialisation is tried on frames 0, step, 2 step, ... below this
    init_search_step: int = 5
    init_min_score: float = 0.7  # region separation the chosen candidate's fit needs to start the track
    init_good_score: float = 0.85  # a start separating below this: later frames are searched for a better one ...
    init_patience_frames: int = 60  # ... this many frames beyond it at most
    init_length_sigma_m: float = 0.006  # soft length constraint while fitting the initial variants
    # the forearm length keeps being measured while tracking: a sleeve hides the elbow in some poses
    # only, so a frame's measure is mostly a lower bound and the model takes an upper quantile
    length_frames: int = 10**9
    length_every: int = 3
    length_quantile: float = 90.0  # (75 with the probability edge, whose outward lean made up some of the sleeve)
    length_min_samples: int = 8
    length_view_rule: str = "max"  # a frame's measure from its views' ("max": the tightest lower bound; "median")
    # a view measures the length only where the forearm's image is at least this long per metre (pointing
    # near the camera, a pixel of the edge's offset is centimetres of length)
    length_min_px_per_m: float = 100.0
    # the skin's end located by the colour edge where it agrees with the limb probability's (as in the fine
    # fit): the probability edge leans outwards by the mixed rim pixels (0.5-1.5 px, half a centimetre),
    # a bias the longest view and the upper quantile select and the wrist's slide multiplies;
    # "probability": the probability edge alone
    length_edge: str = "colour"
    # where the length measure looks for the colour edge: "local" only within fine_agreement_px of the
    # probability edge; "window" the strongest in the whole search window, kept if it agrees
    length_colour_search: str = "local"
    # the limb's thickness: the cone radii are anthropometric defaults, and a silhouette narrower than the
    # image's pulls the fitted limb towards the cameras (a wider projection at the same width); so the
    # image's side edges are measured against the model's while tracking and their median difference is
    # added to every radius (a person's build; edges that optics and antialiasing widen)
    radius_every: int = 3  # frames between two measures (0: never, the defaults stay)
    radius_batch: int = 8  # measures whose median difference corrects the offset
    radius_min_ratio: float = 0.9  # measured only while the winner separates at least this share of its typical
    radius_search_px: float = 3.0  # edge search along the side normals
    radius_init_rounds: int = 2  # measure-and-refit rounds on the initialisation's frames
    radius_min_points: int = 20  # side points with a colour edge a frame's measure needs
    radius_bounds_m: tuple[float, float] = (-0.012, 0.012)  # the offset's range (a thin or a stout forearm)
    # a re-detection that replaces the track re-tracks the frames before it backwards
    retrack_replacements: bool = True
    retrack_agree_frames: int = 3
    # other skin (the head and neck, the other forearm): learnt from the sequence as 3D spheres where
    # skin-coloured blobs the tracked limb does not explain keep triangulating; inside their images the
    # limb probability is no evidence (a hand at the face must not let the forearm slide onto it)
    # off by default (0): on the dataset it helped the scratch sequence (11: elbow 11.5 -> 6.5 cm) but made
    # the face one worse (05: wrist 4.8 -> 7.1 cm, the blanked face leaves the hand without evidence)
    distractor_every: int = 0  # frames between two looks for other skin (full images); 0: never
    distractor_min_score: float = 0.85  # the winner's separation needed to trust what the limb does not cover
    distractor_min_area: int = 150  # pixels of a blob of other skin
    distractor_max_reproj_px: float = 10.0
    distractor_limb_margin_px: int = 10  # the limb's projected silhouette grown by this before it is cut out
    distractor_match_m: float = 0.12  # an observation this close to a known distractor updates it
    distractor_min_hits: int = 2  # observations before a distractor blanks the evidence
    distractor_history: int = 7  # its centre and radius: medians of its last observations
    distractor_radius_scale: float = 1.0  # blanked disc radius over the blob's equivalent radius
    min_observed_share: float = 0.0  # a fit seeing fewer contour edges than this holds the last pose (0: off; 0.25 with distractors)
    distractor_pad_px: int = 4  # a distractor's blob grown by this when blanked (its soft rim)

    def __post_init__(self) -> None:
        lo, hi = self.radius_bounds_m
        if self.radius_every < 0 or self.radius_batch < 1 or self.radius_init_rounds < 0 or not lo <= 0.0 <= hi:
            raise ValueError(f"LimbFitConfig: radius_every >= 0, radius_batch >= 1, radius_init_rounds >= 0 and "
                             f"radius_bounds_m (low <= 0 <= high) needed, got {self.radius_every}, {self.radius_batch}, "
                             f"{self.radius_init_rounds}, {self.radius_bounds_m}")


def _sum3(x: np.ndarray) -> np.ndarray:
    """The sum over a last axis of three channels, as ``x.sum(-1)`` adds them (a reduction over a
    length-3 axis is several times slower in numpy than the two additions)."""
    return x[..., 0] + x[..., 1] + x[..., 2]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a x b`` over the last axis, with broadcasting (the arithmetic of np.cross, which is slow on small arrays)."""
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], -1)


def _remap_coords(xy: np.ndarray) -> np.ndarray:
    """Pixel positions (..., 2) as the float32 (n, 2) map cv2.remap reads; NaN or infinite ones fall outside the image."""
    flat = xy.reshape(-1, 2).astype(np.float32)
    flat[~np.isfinite(flat)] = -1e4  # (nan_to_num is slow on small arrays)
    return flat


def _unit(v: np.ndarray) -> np.ndarray:
    # the sum written out: linalg.norm's own overhead dominates on these small arrays (same arithmetic)
    return v / np.maximum(np.sqrt(np.add.reduce(v * v, axis=-1, keepdims=True)), 1e-12)


@dataclass
class LimbModel:
    """The hand-forearm chain: cone layout and the two segment lengths (metres)."""

    forearm_length: float
    hand_length: float
    cones: tuple = DEFAULT_CONES
    #: metres added to every cone radius (a complete cone's point stays a point): the limb's thickness as
    #: the images show it, measured while tracking (:func:`measure_radius_offset`)
    radius_offset: float = 0.0

    def radius(self, radius: float) -> float:
        """A cone radius of the layout as this limb has it (``radius_offset`` added; 0 stays 0)."""
        return radius + self.radius_offset if radius > 0 else 0.0

    def cone_axes(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Cone start/end points (K, n_cones, 3) and radii (n_cones,) x2 for poses (K, 3, 3) [E, W, H]."""
        E, W, H = pose[:, 0], pose[:, 1], pose[:, 2]
        fa = W - E
        hv = H - W
        starts, ends, r0, r1 = [], [], [], []
        for a, fa0, b, fb, ra, rb in self.cones:
            starts.append(E + fa0 * fa if a == "forearm" else W + fa0 * hv)
            ends.append(E + fb * fa if b == "forearm" else W + fb * hv)
            r0.append(self.radius(ra))
            r1.append(self.radius(rb))
        return np.stack(starts, 1), np.stack(ends, 1), np.asarray(r0), np.asarray(r1)


def _projector(cam: Camera) -> np.ndarray:
    """The 3x4 projection matrix K [R | t] of a camera (cached on the camera object)."""
    P = getattr(cam, "_limb_projection", None)
    if P is None:
        P = cam.K @ np.hstack([cam.R, np.asarray(cam.t, dtype=float).reshape(3, 1)])
        object.__setattr__(cam, "_limb_projection", P)
    return P


def _project(P: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (..., 2) and homogeneous depth (...,) of world points (..., 3); NaN behind the camera."""
    uvw = X @ P[:, :3].T + P[:, 3]
    w = uvw[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = uvw[..., :2] / w[..., None]
    return np.where((w > 1e-9)[..., None], uv, np.nan), w


def contour_points(model: LimbModel, poses: np.ndarray, cam: Camera, n: int, radius_scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Silhouette contour samples of the cone model in one view: :func:`contour_points_views` for one camera."""
    uv, normal = contour_points_views(model, poses, [cam], n, radius_scale)
    return uv[0], normal[0]


def contour_points_views(model: LimbModel, poses: np.ndarray, cams: Sequence[Camera], n: int,
                         radius_scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Silhouette contour samples of the cone model in V views, for K poses at once.

    Sides: for a point X on a cone's axis with radius r the silhouette
    generators touch the surface at ``X +- r w``, ``w`` perpendicular to the
    axis and the viewing ray (exact for a cylinder, close for the mildly
    tapered cones).  Ends: the elbow rim's point farthest from the limb in
    the image (the rim circle's extreme against the projected axis, with two
    neighbours at +-50 deg on the rim) and the finger tip, normals along the
    projected axis.  Returns pixels (V, K, P, 2) and outward unit normals
    (V, K, P, 2), P = n_cones * 2 * n + 4.
    """
    Pm = np.stack([_projector(c) for c in cams])  # (V, 3, 4)
    centres = np.stack([c.centre for c in cams])  # (V, 3)
    V = len(cams)
    a, b, ra, rb = model.cone_axes(poses)  # (K, C, 3)
    K, C = a.shape[:2]
    t = (np.arange(n) + 0.5) / n  # avoid the joints, where cones overlap
    X = a[:, :, None, :] + t[None, None, :, None] * (b - a)[:, :, None, :]  # (K, C, n, 3)
    r = radius_scale * (ra[:, None] + t[None, :] * (rb - ra)[:, None])[None, :, :, None]  # (1, C, n, 1)
    axis = np.broadcast_to(_unit(b - a)[:, :, None, :], X.shape)
    view = X[None] - centres[:, None, None, None, :]  # (V, K, C, n, 3)
    w = _unit(_cross(axis, view))
    E, W, H = poses[:, 0], poses[:, 1], poses[:, 2]
    tip = W + TIP_FRACTION * (H - W)
    side = np.stack([X[None] + r * w, X[None] - r * w], axis=4).reshape(V, K, -1, 3)
    S = side.shape[2]
    ends = np.broadcast_to(np.stack([E, W, H, tip], 1)[None], (V, K, 4, 3))
    allp = np.concatenate([side, np.broadcast_to(X.reshape(1, K, -1, 3), (V, K, S // 2, 3)), ends], axis=2)
    uvw = allp @ Pm[:, None, :, :3].transpose(0, 1, 3, 2) + Pm[:, None, None, :, 3]
    depth = uvw[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv_all = np.where((depth > 1e-9)[..., None], uvw[..., :2] / depth[..., None], np.nan)
    uv = uv_all[:, :, :S]
    centre_uv = np.repeat(uv_all[:, :, S:S + S // 2], 2, axis=2)
    normal = _unit(uv - centre_uv)
    o = S + S // 2
    pE, pW, pH, ptip = (uv_all[:, :, o + i] for i in range(4))  # (V, K, 2)
    # elbow rim: the rim direction moving the image point farthest against the projected axis
    # (d uv / d X = (P_row_i - uv_i P_row_3) / w, analytically)
    fdir = _unit(W - E)  # (K, 3)
    u_img = _unit(pW - pE)
    wE = depth[:, :, o]
    grad = (Pm[:, None, :2, :3] - pE[..., None] * Pm[:, None, 2:3, :3]) / wE[..., None, None]  # (V, K, 2, 3)
    away = -np.einsum("vki,vkij->vkj", u_img, grad)
    away = _unit(away - np.sum(away * fdir, -1, keepdims=True) * fdir)
    side_dir = _cross(fdir, away)
    r_elbow = radius_scale * model.radius(model.cones[0][4])
    ang = np.array([-0.87, 0.0, 0.87])  # +-50 deg on the rim
    cap = E[None, :, None] + r_elbow * (np.cos(ang)[:, None] * away[:, :, None] + np.sin(ang)[:, None] * side_dir[:, :, None])
    cuvw = cap @ Pm[:, None, :, :3].transpose(0, 1, 3, 2) + Pm[:, None, None, :, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        cap_uv = np.where((cuvw[..., 2:3] > 1e-9), cuvw[..., :2] / cuvw[..., 2:3], np.nan)
    cap_n = _unit(cap_uv - pE[:, :, None, :])
    tip_n = _unit(ptip - pH)
    uv = np.concatenate([uv, cap_uv, ptip[:, :, None]], axis=2)
    normal = np.concatenate([normal, cap_n, tip_n[:, :, None]], axis=2)
    return uv, normal


def silhouette_quads(model: LimbModel, poses: np.ndarray, cams: Sequence[Camera]) -> np.ndarray:
    """Per view, pose and cone the image quadrilateral of the cone's silhouette sides (V, K, C, 4, 2)."""
    Pm = np.stack([_projector(c) for c in cams])
    centres = np.stack([c.centre for c in cams])
    a, b, ra, rb = model.cone_axes(poses)  # (K, C, 3)
    axis = _unit(b - a)
    quads = []
    for end, r in ((a, ra), (b, np.maximum(rb, 1e-4))):
        view = end[None] - centres[:, None, None, :]  # (V, K, C, 3)
        w = _unit(_cross(axis[None], view))
        quads.append(end[None] + r[None, None, :, None] * w)
        quads.append(end[None] - r[None, None, :, None] * w)
    pts = np.stack([quads[0], quads[2], quads[3], quads[1]], axis=3)  # (V, K, C, 4, 3): a+, b+, b-, a-
    uvw = pts @ Pm[:, None, None, :, :3].transpose(0, 1, 2, 4, 3) + Pm[:, None, None, None, :, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(uvw[..., 2:3] > 1e-9, uvw[..., :2] / uvw[..., 2:3], np.nan)


def region_points(model: LimbModel, poses: np.ndarray, cam: Camera, n: int = 4,
                  fractions: Sequence[float] = (-0.6, 0.0, 0.6)) -> np.ndarray:
    """Samples inside the projected model (K, P, 2): per cone ``n`` axis positions x ``fractions`` of the radius."""
    a, b, ra, rb = model.cone_axes(poses)
    K = poses.shape[0]
    t = (np.arange(n) + 0.5) / n
    X = a[:, :, None, :] + t[None, None, :, None] * (b - a)[:, :, None, :]
    r = (ra[:, None] + t[None, :] * (rb - ra)[:, None])[None, :, :, None]
    axis = _unit(b - a)[:, :, None, :]
    w = _unit(_cross(axis, X - cam.centre))
    pts = np.stack([X + f * r * w for f in fractions], axis=3)
    return _project(_projector(cam), pts)[0].reshape(K, -1, 2)


def _sample(img: np.ndarray, xy: np.ndarray, outside: float = np.nan) -> np.ndarray:
    """Bilinear values of a one-channel float32 image at float pixel positions (..., 2)."""
    shape = xy.shape[:-1]
    flat = _remap_coords(xy)
    vals = cv2.remap(img, flat[:, 0:1], flat[:, 1:2], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=outside)
    return vals.reshape(shape)


# ---------------------------------------------------------------------------
# evidence: background and limb colour, re-estimated per frame
# ---------------------------------------------------------------------------


@dataclass
class SkinColour:
    """The limb's colour: a Gaussian in normalised rg chromaticity (gain invariant).

    As a density over BGR pixels: with S = R+G+B uniform on [min_sum, 765] and
    (r, g) = (R/S, G/S) the change of variables gives ``p(BGR) = N(rg) / (S^2 (765 - min_sum))``;
    sensor noise adds ``noise^2 / S^2`` to the chromaticity variance (dark pixels have unsure colour).
    """

    mean: np.ndarray = field(default_factory=lambda: np.asarray(PRIOR_MEAN, dtype=float))
    cov: np.ndarray = field(default_factory=lambda: np.asarray(PRIOR_COV, dtype=float))

    def log_density(self, bgr: np.ndarray, noise_sigma: float, min_sum: float) -> np.ndarray:
        """log p(pixel | limb) for float32 BGR pixels (..., 3)."""
        S = bgr[..., 0] + bgr[..., 1] + bgr[..., 2]
        Ss = np.maximum(S, 1.0)
        dr = bgr[..., 2] / Ss - np.float32(self.mean[0])
        dg = bgr[..., 1] / Ss - np.float32(self.mean[1])
        extra = np.float32(noise_sigma**2) / (Ss * Ss)
        a = np.float32(self.cov[0, 0]) + extra
        c = np.float32(self.cov[1, 1]) + extra
        b = np.float32(self.cov[0, 1])
        det = a * c - b * b
        maha = (c * dr * dr - 2 * b * dr * dg + a * dg * dg) / det
        out = -0.5 * maha - 0.5 * np.log(np.float32(4 * np.pi**2) * det) - 2.0 * np.log(Ss) - np.float32(math.log(765.0 - min_sum))
        return np.where(S >= min_sum, out, np.float32(-40.0))

    def mahalanobis(self, bgr: np.ndarray) -> np.ndarray:
        S = np.maximum(bgr[..., 0] + bgr[..., 1] + bgr[..., 2], 1.0)
        d = np.stack([bgr[..., 2] / S - self.mean[0], bgr[..., 1] / S - self.mean[1]], -1)
        inv = np.linalg.inv(self.cov)
        return np.einsum("...i,ij,...j->...", d, inv, d)

    def learnt_from(self, bgr_pixels: np.ndarray, min_sum: float, max_shift_sigma: float = 4.0) -> "SkinColour":
        """The colour of ``bgr_pixels`` (N, 3) (robust mean and covariance), within ``max_shift_sigma``
        prior standard deviations of the prior mean so that a bad sample cannot carry the model away."""
        px = np.asarray(bgr_pixels, dtype=float).reshape(-1, 3)
        S = px.sum(1)
        px = px[S >= min_sum]
        if len(px) < 20:
            return self
        rg = np.stack([px[:, 2], px[:, 1]], 1) / px.sum(1, keepdims=True)
        med = np.median(rg, 0)
        mad = 1.4826 * np.median(np.abs(rg - med), 0) + 1e-4
        rg = rg[np.all(np.abs(rg - med) <= 3 * mad, axis=1)]
        if len(rg) < 20:
            return self
        mean = rg.mean(0)
        prior_sd = np.sqrt(np.diag(PRIOR_COV))
        mean = PRIOR_MEAN + np.clip(mean - PRIOR_MEAN, -max_shift_sigma * prior_sd, max_shift_sigma * prior_sd)
        cov = np.cov(rg.T) + np.diag([0.008**2, 0.006**2])  # floor: shading and the hand/forearm difference
        return SkinColour(np.asarray(mean, dtype=float), cov)


def _gain_grid(width: int, height: int, n: int = 2500, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).choice(width * height, size=min(n, width * height), replace=False)


def frame_gain(img: np.ndarray, reference: np.ndarray, grid: np.ndarray) -> float:
    """Global brightness of ``img`` relative to ``reference``: median ratio of R+G+B over a sparse pixel grid.

    The limb covers a few per cent of the image, so the median follows the
    lighting of the background and not the limb.
    """
    a = _sum3(img.reshape(-1, 3)[grid].astype(np.float32))
    b = _sum3(reference.reshape(-1, 3)[grid].astype(np.float32))
    ok = b > 60
    if ok.sum() < 50:
        return 1.0
    return float(np.median(a[ok] / b[ok]))


def _chromaticity_density(image: np.ndarray, min_sum: float, bins: int = 64) -> np.ndarray:
    """Log density over normalised rg (bins x bins, per unit area) of an image's colours, smoothed, with a floor.

    The alternative to the limb where the background model does not hold:
    such pixels show colours of the scene (the body, the room), mostly far
    from skin.
    """
    px = image.reshape(-1, 3).astype(np.float64)
    S = px.sum(1)
    px, S = px[S >= min_sum], S[S >= min_sum]
    h = np.zeros((bins, bins))
    if len(px):
        ri = np.clip((px[:, 2] / S * bins).astype(int), 0, bins - 1)
        gi = np.clip((px[:, 1] / S * bins).astype(int), 0, bins - 1)
        np.add.at(h, (ri, gi), 1.0)
        h /= len(px)
    h = cv2.GaussianBlur(h, (0, 0), 1.5)
    h = 0.97 * h + 0.03 / (bins * bins)  # floor: any colour may appear
    return np.log(h * bins * bins / 0.5).astype(np.float32)  # per unit area of the rg triangle (area 1/2)


def learn_background(frames: Sequence[np.ndarray], skin: SkinColour, max_skin_mahalanobis: float = 9.0,
                     min_share: float = 0.2) -> np.ndarray:
    """Background of one view (H, W, 3 float32): per pixel the median of the gain-normalised samples that do not look like the limb.

    Samples whose chromaticity lies within ``max_skin_mahalanobis`` of the
    limb's colour are left out of the median, so that an arm that rests in
    one place for a while does not become background; a pixel that looks like
    skin in nearly all samples (more than ``1 - min_share``: the face, the
    other arm at rest) is a static skin-coloured thing and keeps its median.
    """
    if not frames:
        raise ValueError("learn_background: no frames")
    ref = frames[0]
    grid = _gain_grid(ref.shape[1], ref.shape[0])
    stack = np.stack([f.astype(np.float32) / frame_gain(f, ref, grid) for f in frames])  # (K, H, W, 3)
    skin_like = skin.mahalanobis(stack) < max_skin_mahalanobis
    skin_like &= stack.sum(-1) >= 60.0
    n_ok = (~skin_like).sum(0)  # (H, W)
    masked = np.where(skin_like[..., None], np.float32(np.inf), stack)
    masked.sort(axis=0)
    k = np.maximum((n_ok - 1) // 2, 0)
    robust = np.take_along_axis(masked, k[None, :, :, None].repeat(3, axis=3), axis=0)[0]
    plain = np.median(stack, axis=0)
    use_robust = n_ok >= max(2, int(math.ceil(min_share * len(frames))))
    return np.where(use_robust[..., None], robust, plain).astype(np.float32)


class LimbEvidence:
    """Per view: the background and the limb colour; per frame: the limb probability images (Hahn et al. 2)."""

    def __init__(self, backgrounds: Sequence[np.ndarray], skin: SkinColour, config: Optional[LimbFitConfig] = None):
        self.backgrounds = [np.asarray(b, dtype=np.float32) for b in backgrounds]
        self.skin = skin
        self.cfg = config or LimbFitConfig()
        self.scene_colours = [_chromaticity_density(b, self.cfg.min_skin_sum) for b in self.backgrounds]
        h, w = self.backgrounds[0].shape[:2]
        self.grid = _gain_grid(w, h)
        self.gains = [1.0] * len(self.backgrounds)

    @classmethod
    def learn(cls, frame_source: Callable[[int], Sequence[np.ndarray]], n_frames: int,
              config: Optional[LimbFitConfig] = None, skin: Optional[SkinColour] = None) -> "LimbEvidence":
        """Background per view from ``config.background_frames`` frames spread evenly over the sequence."""
        cfg = config or LimbFitConfig()
        skin = skin or SkinColour()
        idx = np.unique(np.linspace(0, n_frames - 1, min(cfg.background_frames, n_frames)).round().astype(int))
        per_view: list[list[np.ndarray]] = []
        for f in idx:
            for v, img in enumerate(frame_source(int(f))):
                if len(per_view) <= v:
                    per_view.append([])
                per_view[v].append(img)
        return cls([learn_background(frames, skin) for frames in per_view], skin, cfg)

    def log_odds(self, img: np.ndarray, view: int, roi: Optional[tuple[int, int, int, int]] = None) -> np.ndarray:
        """log p(pixel | limb) - log p(pixel | background) in ``roi`` (x0, y0, x1, y1) of view ``view``.

        The background likelihood is a Gaussian around the learnt background
        scaled by this frame's gain (estimated from the frame itself), with a
        small uniform share for what the median does not explain; the limb's
        is :meth:`SkinColour.log_density`.
        """
        cfg = self.cfg
        B = self.backgrounds[view]
        x0, y0, x1, y1 = roi if roi is not None else (0, 0, B.shape[1], B.shape[0])
        I = img[y0:y1, x0:x1].astype(np.float32)
        gB = np.float32(self.gains[view]) * B[y0:y1, x0:x1]
        d = I - gB
        s2 = np.float32(cfg.noise_sigma**2) + (np.float32(cfg.background_rel_sigma) * gB) ** 2
        l_bg = -0.5 * _sum3(d * d / s2) - 0.5 * _sum3(np.log(s2)) - np.float32(1.5 * math.log(2 * math.pi))
        # what the median does not explain (the moving body, a changed background) still has the scene's colours
        S = np.maximum(_sum3(I), 1.0)
        hist = self.scene_colours[view]
        bins = hist.shape[0]
        ri = np.clip((I[..., 2] / S * bins).astype(np.int32), 0, bins - 1)
        gi = np.clip((I[..., 1] / S * bins).astype(np.int32), 0, bins - 1)
        l_other = hist[ri, gi] - 2.0 * np.log(S) - np.float32(math.log(765.0 - cfg.min_skin_sum))
        l_bg = np.logaddexp(np.float32(math.log(1 - cfg.background_outlier)) + l_bg,
                            np.float32(math.log(cfg.background_outlier)) + l_other)
        l_limb = self.skin.log_density(I, cfg.noise_sigma, cfg.min_skin_sum)
        return np.clip(l_limb - l_bg, -15.0, 15.0)

    def frame(self, frames: Sequence[np.ndarray], rois: Optional[Sequence[Optional[tuple[int, int, int, int]]]] = None) -> "FrameEvidence":
        """The frame's limb probability and float32 colour per view, cut to ``rois`` (x0, y0, x1, y1) when given."""
        probs, colours, origins, logodds = [], [], [], []
        for v, img in enumerate(frames):
            self.gains[v] = frame_gain(img, self.backgrounds[v], self.grid)
            roi = rois[v] if rois is not None else (0, 0, img.shape[1], img.shape[0])
            x0, y0, x1, y1 = roi
            L = self.log_odds(img, v, roi)
            probs.append(1.0 / (1.0 + np.exp(-L)))
            colours.append(img[y0:y1, x0:x1].astype(np.float32))
            origins.append(np.array([x0, y0], dtype=float))
            logodds.append(np.clip(L, -self.cfg.energy_clip, self.cfg.energy_clip))
        return FrameEvidence(probs, colours, origins, logodds)

    def probability_maps(self, frames: Sequence[np.ndarray], rois: Optional[Sequence[Optional[tuple[int, int, int, int]]]] = None) -> list[np.ndarray]:
        """Limb probability (float32, full image size, 0 outside the ROI) per view; updates the gains."""
        out = []
        for v, img in enumerate(frames):
            self.gains[v] = frame_gain(img, self.backgrounds[v], self.grid)
            roi = rois[v] if rois is not None else None
            L = self.log_odds(img, v, roi)
            P = np.zeros(img.shape[:2], np.float32)
            x0, y0 = (roi[0], roi[1]) if roi is not None else (0, 0)
            P[y0:y0 + L.shape[0], x0:x0 + L.shape[1]] = 1.0 / (1.0 + np.exp(-L))
            out.append(P)
        return out


# ---------------------------------------------------------------------------
# the contour fit
# ---------------------------------------------------------------------------


def edge_offsets(prob: np.ndarray, uv: np.ndarray, normal: np.ndarray, search_px: float, window: int,
                 min_contrast: float) -> tuple[np.ndarray, np.ndarray]:
    """Per contour point, the offset along the outward normal where the limb probability drops most.

    The profile is sampled at integer offsets in ``[-search - window, search + window]``;
    at each candidate offset ``d`` the inside window ``(d - window, d]`` and the
    outside window ``(d, d + window]`` are averaged and the offset with the
    largest ``m_in - m_out`` (the inside limb-like, the outside not) wins,
    refined to sub-pixel by a parabola through its neighbours.
    Returns offsets (P,) in pixels (positive: the edge lies outside the model)
    and the contrast ``m_in - m_out`` there (P,), NaN/0 where no edge is found.
    """
    R = int(math.ceil(search_px))
    k = np.arange(-R - window + 1, R + window + 1)
    prof = _sample(prob, uv[:, None, :] + k[None, :, None] * normal[:, None, :])  # (P, S)
    valid_pt = np.all(np.isfinite(prof), axis=1)
    prof = np.where(np.isfinite(prof), prof, 0.0)
    c1 = np.concatenate([np.zeros((len(prof), 1), np.float32), np.cumsum(prof, axis=1)], axis=1)
    j = np.arange(window - 1, len(k) - window)
    d = k[j]
    keep = np.abs(d) <= R
    j, d = j[keep], d[keep]
    diff = ((c1[:, j + 1] - c1[:, j + 1 - window]) - (c1[:, j + 1 + window] - c1[:, j + 1])) / window
    best = np.argmax(diff, axis=1)
    rows = np.arange(len(prof))
    contrast = diff[rows, best]
    lo = diff[rows, np.maximum(best - 1, 0)]
    hi = diff[rows, np.minimum(best + 1, len(d) - 1)]
    denom = lo - 2 * contrast + hi
    frac = np.where((best > 0) & (best < len(d) - 1) & (denom < -1e-6), 0.5 * (lo - hi) / np.where(denom < -1e-6, denom, -1.0), 0.0)
    # offsets: the window boundary sits between samples d and d + 1
    off = d[best] + 0.5 + np.clip(frac, -0.5, 0.5)
    ok = valid_pt & (contrast >= min_contrast)
    return np.where(ok, off, np.nan), np.where(ok, contrast, 0.0)


def colour_edge_offsets(img: np.ndarray, uv: np.ndarray, normal: np.ndarray, search_px: float, window: int,
                        noise_sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """Per contour point, the offset along the normal that best separates the colour statistics of both sides.

    The local two-class Fisher criterion of Shape Flow's "grey value
    statistics on both sides", on the three colour channels: for each
    candidate offset the inside and outside windows give means and variances
    per channel, and ``sum_c (m_in - m_out)^2 / (v_in + v_out + noise^2)`` is
    maximised (sub-pixel by a parabola).  The statistics are the current
    frame's own, so a lighting change scales both sides alike and leaves the
    optimum where it is.  ``img`` is float32 BGR.  Returns offsets (P,) and
    the criterion there (P,), NaN where the profile leaves the image.
    """
    R = int(math.ceil(search_px))
    k = np.arange(-R - window + 1, R + window + 1)
    xy = uv[:, None, :] + k[None, :, None] * normal[:, None, :]
    P, S = xy.shape[:2]
    flat = _remap_coords(xy)
    prof = cv2.remap(img, flat[:, 0:1], flat[:, 1:2], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                     borderValue=(np.nan, np.nan, np.nan)).reshape(P, S, 3)
    valid_pt = np.all(np.isfinite(prof), axis=(1, 2))
    prof = np.where(np.isfinite(prof), prof, 0.0)
    z = np.zeros((P, 1, 3), np.float32)
    c1 = np.concatenate([z, np.cumsum(prof, axis=1)], axis=1)
    c2 = np.concatenate([z, np.cumsum(prof * prof, axis=1)], axis=1)
    j = np.arange(window - 1, len(k) - window)
    d = k[j]
    keep = np.abs(d) <= R
    j, d = j[keep], d[keep]
    m_in = (c1[:, j + 1] - c1[:, j + 1 - window]) / window
    m_out = (c1[:, j + 1 + window] - c1[:, j + 1]) / window
    v_in = np.maximum((c2[:, j + 1] - c2[:, j + 1 - window]) / window - m_in**2, 0.0)
    v_out = np.maximum((c2[:, j + 1 + window] - c2[:, j + 1]) / window - m_out**2, 0.0)
    fisher = _sum3((m_in - m_out) ** 2 / (v_in + v_out + noise_sigma**2))
    best = np.argmax(fisher, axis=1)
    rows = np.arange(P)
    top = fisher[rows, best]
    lo = fisher[rows, np.maximum(best - 1, 0)]
    hi = fisher[rows, np.minimum(best + 1, len(d) - 1)]
    denom = lo - 2 * top + hi
    inner = (best > 0) & (best < len(d) - 1) & (denom < -1e-6)
    frac = np.where(inner, 0.5 * (lo - hi) / np.where(inner, denom, -1.0), 0.0)
    off = d[best] + 0.5 + np.clip(frac, -0.5, 0.5)
    return np.where(valid_pt, off, np.nan), np.where(valid_pt, top, 0.0)


def agreed_colour_edges(colour: np.ndarray, uv: np.ndarray, normal: np.ndarray, prob_offsets: np.ndarray, search_px: float,
                        config: LimbFitConfig) -> np.ndarray:
    """The colour edge's offsets where they agree with the limb probability's edge (``prob_offsets``), NaN elsewhere.

    The colour edge is unbiased (the probability edge leans outwards by the
    mixed rim pixels); it is taken only where it lies within
    ``fine_agreement_px`` of the probability edge with a Fisher criterion of
    at least ``min_fisher``, so clutter cannot pull.
    """
    c_off, fisher = colour_edge_offsets(colour, uv, normal, search_px, config.window_px, config.noise_sigma)
    agree = np.isfinite(prob_offsets) & (np.abs(c_off - prob_offsets) <= config.fine_agreement_px) & (fisher >= config.min_fisher)
    return np.where(agree, c_off, np.nan)


def local_colour_edges(colour: np.ndarray, uv: np.ndarray, normal: np.ndarray, prob_offsets: np.ndarray,
                       config: LimbFitConfig) -> np.ndarray:
    """The colour edge's offsets searched only within ``fine_agreement_px`` of the probability edge, NaN where
    its Fisher criterion there is below ``min_fisher``.

    Unlike :func:`agreed_colour_edges`, a stronger colour edge elsewhere in
    the window (the sleeve against the jacket, a box behind the elbow) does
    not veto the probability edge's refinement.
    """
    at = uv + np.where(np.isfinite(prob_offsets), prob_offsets, 0.0)[:, None] * normal
    c_off, fisher = colour_edge_offsets(colour, at, normal, config.fine_agreement_px, config.window_px, config.noise_sigma)
    agree = np.isfinite(prob_offsets) & np.isfinite(c_off) & (np.abs(c_off) <= config.fine_agreement_px) & (fisher >= config.min_fisher)
    return np.where(agree, prob_offsets + c_off, np.nan)


@dataclass
class FrameEvidence:
    """One frame's images for the fit: limb probability and float32 colour per view, each an image
    window whose top-left pixel is ``origins[view]`` in the full image."""

    prob: list[np.ndarray]
    colour: list[np.ndarray]
    origins: list[np.ndarray] = field(default_factory=list)
    logodds: list[np.ndarray] = field(default_factory=list)  # clipped log-odds, for the region energy

    def local(self, view: int, uv: np.ndarray) -> np.ndarray:
        """Full-image pixel positions (..., 2) in view ``view``'s window."""
        return uv - self.origins[view] if self.origins else uv


class LimbFitter:
    """Fits the limb model to one frame's evidence by robust Gauss-Newton (coarse: limb probability; fine: colour edges)."""

    def __init__(self, cameras: Sequence[Camera], model: LimbModel, config: Optional[LimbFitConfig] = None):
        self.cameras = list(cameras)
        self.model = model
        self.cfg = config or LimbFitConfig()

    def _all_contours(self, poses: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        uv, normal = contour_points_views(self.model, poses, self.cameras, self.cfg.points_per_cone)
        return list(zip(uv, normal))

    def scores(self, ev: FrameEvidence, poses: np.ndarray) -> np.ndarray:
        """Region separation of K poses (K,): mean probability inside minus in a band 3-6 px outside, averaged over views."""
        poses = np.asarray(poses, dtype=float).reshape(-1, 3, 3)
        total = np.zeros(len(poses))
        views = np.zeros(len(poses))
        for v, (prob, cam, (uv, nrm)) in enumerate(zip(ev.prob, self.cameras, self._all_contours(poses))):
            inside = _sample(prob, ev.local(v, region_points(self.model, poses, cam)), 0.0)
            band = _sample(prob, ev.local(v, np.concatenate([uv + 3.0 * nrm, uv + 6.0 * nrm], axis=1)), 0.0)
            # NaN samples: blanked other skin (:func:`blank_spheres`), no evidence either way
            n_in, n_band = np.isfinite(inside).sum(1), np.isfinite(band).sum(1)
            with np.errstate(invalid="ignore", divide="ignore"):
                diff = np.nansum(inside, 1) / n_in - np.nansum(band, 1) / n_band
            seen = (n_in >= 0.25 * inside.shape[1]) & (n_band >= 0.25 * band.shape[1])
            total += np.where(seen, diff, 0.0)
            views += seen
        return np.where(views > 0, total / np.maximum(views, 1), 0.0)

    def score(self, ev: FrameEvidence, pose: np.ndarray) -> float:
        return float(self.scores(ev, pose[None])[0])

    def energies(self, ev: FrameEvidence, poses: np.ndarray) -> np.ndarray:
        """Region energy of K poses (K,): the sum of the limb log-odds over the model's silhouette, all views.

        The two-class region term of Chan-Vese / Shape Flow: maximal when
        the silhouette covers every limb-like pixel and no background-like
        one.  Unlike :meth:`scores` it counts limb pixels the model leaves
        uncovered (a hand turned the wrong way, foreshortened or folded onto
        the forearm covers less), and the union of the cones is rasterised,
        so overlaps count once.
        """
        poses = np.asarray(poses, dtype=float).reshape(-1, 3, 3)
        quads = silhouette_quads(self.model, poses, self.cameras)  # (V, K, C, 4, 2)
        out = np.zeros(len(poses))
        for v, L in enumerate(ev.logodds):
            mask = np.zeros(L.shape, np.uint8)
            local = np.round(ev.local(v, quads[v]) * 4.0)
            for k in range(len(poses)):
                mask[:] = 0
                q = local[k]
                if not np.all(np.isfinite(q)):
                    out[k] -= 1e9
                    continue
                for poly in q.astype(np.int32):
                    cv2.fillConvexPoly(mask, poly, 1, lineType=cv2.LINE_8, shift=2)
                out[k] += float(cv2.sumElems(cv2.multiply(L, mask, dtype=cv2.CV_32F))[0]) if mask.any() else 0.0
        return out

    def _observations(self, ev: FrameEvidence, view: int, uv: np.ndarray, nrm: np.ndarray, search: float,
                      fine: bool) -> tuple[np.ndarray, np.ndarray]:
        """Edge offsets and weights of one view's contour points."""
        cfg = self.cfg
        uv = ev.local(view, uv)
        off, contrast = edge_offsets(ev.prob[view], uv, nrm, search, cfg.window_px, cfg.min_contrast)
        weight = np.minimum(contrast / 0.6, 1.0)
        if fine:
            off = agreed_colour_edges(ev.colour[view], uv, nrm, off, search, cfg)
        # the elbow's rim: the sleeve may hide the start of the forearm, so skin that begins later than
        # the model's elbow is weak evidence; skin reaching farther back than the model is not
        cap = slice(len(uv) - 4, len(uv) - 1)
        weight[cap] = np.where(off[cap] < -0.5, cfg.hidden_elbow_weight * weight[cap], weight[cap])
        return off, weight

    def fit(self, ev: FrameEvidence, start: np.ndarray, prior: Optional[np.ndarray] = None,
            search_px: Optional[Sequence[float]] = None, fine_px: Optional[Sequence[float]] = None) -> np.ndarray:
        """Refine the pose (3, 3) [E, W, H] from ``start``; ``prior`` (3, 3) is the predicted pose."""
        cfg = self.cfg
        pose = np.asarray(start, dtype=float).copy()
        prior = pose.copy() if prior is None else np.asarray(prior, dtype=float)
        h = 1e-3
        schedule = [(s, False) for s in (search_px or cfg.search_px)] + [(s, True) for s in (cfg.fine_px if fine_px is None else fine_px)]
        self.observed_share = 0.0  # share of the contour points with an observed edge in the first iteration
        for it, (search, fine) in enumerate(schedule):
            theta = pose.reshape(9)
            perturbed = np.repeat(theta[None], 10, axis=0)
            perturbed[1:] += np.eye(9) * h
            poses = perturbed.reshape(10, 3, 3)
            rows, res, wts = [], [], []
            for v, (uv, nrm) in enumerate(self._all_contours(poses)):
                off, weight = self._observations(ev, v, uv[0], nrm[0], search, fine)
                ok = np.isfinite(off)
                if not ok.any():
                    continue
                du = np.einsum("kpi,pi->kp", uv[1:] - uv[0][None], nrm[0]) / h  # d(normal displacement)/d(theta)
                rows.append(du.T[ok])
                res.append(off[ok])
                if it == 0:
                    self.observed_share += ok.sum() / (len(off) * len(self.cameras))
                a = np.abs(off[ok])
                huber = np.where(a <= cfg.huber_px, 1.0, cfg.huber_px / np.maximum(a, 1e-9))
                wts.append(huber * weight[ok])
            if not rows:
                break
            J = np.concatenate(rows)
            J[~np.isfinite(J)] = 0.0
            r = np.concatenate(res)
            w = np.concatenate(wts)
            A = (J * w[:, None]).T @ J
            g = (J * w[:, None]).T @ r
            for (i, j), L in (((0, 1), self.model.forearm_length), ((1, 2), self.model.hand_length)):
                v = pose[j] - pose[i]
                n = float(np.linalg.norm(v))
                u = v / max(n, 1e-9)
                jl = np.zeros(9)
                jl[3 * j:3 * j + 3] = u
                jl[3 * i:3 * i + 3] = -u
                wl = (1.0 / cfg.length_sigma_m) ** 2
                A += wl * np.outer(jl, jl)
                g += wl * jl * (L - n)
            wp = (1.0 / cfg.motion_sigma_m) ** 2
            A += wp * np.eye(9)
            g += wp * (prior.reshape(9) - theta)
            try:
                step = np.linalg.solve(A, g)
            except np.linalg.LinAlgError:
                break
            n = float(np.linalg.norm(step))
            if n > 0.1:  # never jump more than 10 cm in one iteration
                step *= 0.1 / n
            pose = (theta + step).reshape(3, 3)
        return pose


# ---------------------------------------------------------------------------
# tracking
# ---------------------------------------------------------------------------


def search_hand(fitter: LimbFitter, ev: FrameEvidence, pose: np.ndarray, cfg: LimbFitConfig,
            shifts_m: Sequence[float] = (0.0,), refine: bool = True) -> np.ndarray:
    """A vectorised search over the hand's direction at the wrist (the wrist flexes fast), by region separation.

    Candidates: the hand direction turned by ``hand_search_deg`` towards
    eight directions around it, each with the whole chain shifted along
    the forearm by ``shifts_m`` (the contour's sides do not fix the
    chain along its axis); the best-separating candidate replaces the
    pose if it beats it by ``hand_search_margin`` (refined by a short
    Gauss-Newton run when ``refine``).
    """
    W = pose[1]
    d = _unit(pose[2] - W)
    e1, e2 = _perpendicular_pair(d)
    dirs = [d]
    for alpha in np.radians(cfg.hand_search_deg):
        for phi in np.arange(8) * (np.pi / 4):
            dirs.append(math.cos(alpha) * d + math.sin(alpha) * (math.cos(phi) * e1 + math.sin(phi) * e2))
    dirs = np.asarray(dirs)
    u = _unit(pose[1] - pose[0])
    cands = []
    for shift in shifts_m:
        c = np.repeat((pose + shift * u)[None], len(dirs), axis=0)
        c[:, 2] = c[:, 1] + fitter.model.hand_length * dirs
        cands.append(c)
    cands = np.concatenate(cands)
    sc = fitter.scores(ev, cands)
    base = fitter.score(ev, pose)
    order = np.argsort(-sc)[:cfg.energy_finalists]
    order = order[sc[order] >= base + cfg.hand_search_margin]
    if not len(order):
        return pose
    # the finalists and the fit compete by the region energy, which also counts uncovered limb pixels
    energy = fitter.energies(ev, np.concatenate([pose[None], cands[order]]))
    best = int(np.argmax(energy))
    if best == 0:
        return pose
    chosen = cands[order[best - 1]]
    if not refine:
        return chosen
    refined = fitter.fit(ev, chosen, chosen, search_px=(5.0, 4.0))
    return refined if fitter.energies(ev, refined[None])[0] >= energy[best] else chosen


def other_skin_spheres(ev: FrameEvidence, cameras: Sequence[Camera], model: LimbModel, pose: np.ndarray,
                       config: LimbFitConfig) -> list[tuple[np.ndarray, float, list]]:
    """Skin the tracked limb does not explain: 3D spheres (centre, radius in metres) with the blobs' image regions.

    Per view the limb-probability blobs are cut by the limb model's
    projected silhouette (grown by ``distractor_limb_margin_px``); the
    remaining blobs (the head and neck, the other forearm) are matched across
    the views by triangulating their centroids (one blob per view, smallest
    reprojection error first, each blob used once); the radius is the blobs'
    equivalent-disc radius at the triangulated depth.  A sphere whose centre
    lies near the limb's axis is left out (a piece of the limb the model
    missed).  Returns (centre, radius, per view (uint8 region, its origin)).
    """
    cfg = config
    quads = silhouette_quads(model, pose[None], cameras)  # (V, 1, C, 4, 2)
    grow = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * cfg.distractor_limb_margin_px + 1,) * 2)
    per_view = []
    for v, prob in enumerate(ev.prob):
        full = np.nan_to_num(prob, nan=0.0)
        mask = clean_mask((full > 0.5).astype(np.uint8) * 255)
        limb = np.zeros_like(mask)
        q = ev.local(v, quads[v, 0])
        if np.all(np.isfinite(q)):
            for poly in np.round(q).astype(np.int32):
                cv2.fillConvexPoly(limb, poly, 255)
        mask[cv2.dilate(limb, grow) > 0] = 0
        labels, blobs = find_blobs(mask, cfg.distractor_min_area)
        per_view.append([(b, labels) for b in blobs[:4]])
    if any(not b for b in per_view):
        return []
    found = []
    for combo in itertools.product(*(range(len(b)) for b in per_view)):
        blobs = [per_view[v][i][0] for v, i in enumerate(combo)]
        uv = np.array([b.centroid + (ev.origins[v] if ev.origins else 0.0) for v, b in enumerate(blobs)])
        X = triangulate(list(cameras), uv)
        if not np.all(np.isfinite(X)):
            continue
        depths = np.array([float(cam.depth(X)) for cam in cameras])
        if np.any(depths < 0.5):
            continue
        err = float(np.mean([np.linalg.norm(cam.project(X) - u) for cam, u in zip(cameras, uv)]))
        if err > cfg.distractor_max_reproj_px:
            continue
        radius = float(np.mean([math.sqrt(b.area / math.pi) * d / cam.K[0, 0] for b, d, cam in zip(blobs, depths, cameras)]))
        found.append((err, combo, X, radius))
    pad = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * cfg.distractor_pad_px + 1,) * 2)
    found.sort(key=lambda c: c[0])
    used: list[set] = [set() for _ in cameras]
    tip = pose[1] + TIP_FRACTION * (pose[2] - pose[1])
    out = []
    for _, combo, X, radius in found:
        if any(i in used[v] for v, i in enumerate(combo)):
            continue
        for v, i in enumerate(combo):
            used[v].add(i)
        axis = tip - pose[0]
        t = float(np.clip(np.dot(X - pose[0], axis) / max(float(axis @ axis), 1e-12), 0.0, 1.0))
        if np.linalg.norm(X - (pose[0] + t * axis)) < 0.05:
            continue
        regions = []  # per view the blob's pixels (grown a little: its soft rim), full image, with their origin
        for v, i in enumerate(combo):
            blob, labels = per_view[v][i]
            regions.append((cv2.dilate((labels == blob.label).astype(np.uint8), pad),
                            ev.origins[v] if ev.origins else np.zeros(2)))
        out.append((X, radius, regions))
    return out


@dataclass
class SkinDistractors:
    """Other skin of the scene learnt over the sequence: spheres that keep being observed (:func:`other_skin_spheres`).

    An observation within ``distractor_match_m`` (plus half the radius) of a
    known sphere updates it (centre and radius: medians of its last
    ``distractor_history`` observations, so it follows a worker who moves);
    a sphere counts after ``distractor_min_hits`` observations and is
    forgotten when it has not been seen for ``forget_looks`` looks.
    """

    config: LimbFitConfig = field(default_factory=LimbFitConfig)
    forget_looks: int = 30
    items: list = field(default_factory=list)
    looks: int = 0

    def update(self, observations: Sequence[tuple[np.ndarray, float]]) -> None:
        cfg = self.config
        self.looks += 1
        for X, r, regions in observations:
            best, dist = None, np.inf
            for it in self.items:
                d = float(np.linalg.norm(np.median(it["centres"], axis=0) - X))
                if d < dist:
                    best, dist = it, d
            if best is not None and dist <= cfg.distractor_match_m + 0.5 * float(np.median(best["radii"])):
                best["centres"].append(np.asarray(X, dtype=float))
                best["radii"].append(float(r))
                best["hits"] += 1
                best["seen"] = self.looks
                best["regions"] = regions
            else:
                self.items.append(dict(centres=deque([np.asarray(X, dtype=float)], maxlen=cfg.distractor_history),
                                       radii=deque([float(r)], maxlen=cfg.distractor_history), hits=1, seen=self.looks,
                                       regions=regions))
        self.items = [it for it in self.items if self.looks - it["seen"] <= self.forget_looks]

    def spheres(self) -> list[tuple[np.ndarray, float, list]]:
        """(centre, radius, the image regions of its latest observation) of every confirmed distractor."""
        return [(np.median(np.stack(it["centres"]), axis=0), float(np.median(it["radii"])), it["regions"])
                for it in self.items if it["hits"] >= self.config.distractor_min_hits]


def blank_spheres(ev: FrameEvidence, cameras: Sequence[Camera], spheres: Sequence[tuple],
                  radius_scale: float = 1.0) -> FrameEvidence:
    """The evidence with the images of other skin (``spheres`` of :meth:`SkinDistractors.spheres`) made no
    evidence: probability NaN, log-odds 0.

    Where a distractor's latest image regions are known they are blanked
    (the shape of the head and neck, of the other forearm), else the
    sphere's projected disc.  A contour point whose edge search crosses such
    a region has no observation (:func:`edge_offsets` needs a finite
    profile), the separation ignores its samples and the region energy its
    pixels; modifies ``ev`` in place.
    """
    if not spheres:
        return ev
    for v, cam in enumerate(cameras):
        prob = ev.prob[v]
        h, w = prob.shape
        o = np.round(ev.origins[v]).astype(int) if ev.origins else np.zeros(2, int)
        mask = np.zeros(prob.shape, np.uint8)
        for X, r, *rest in spheres:
            regions = rest[0] if rest else None
            if regions is not None and v < len(regions):
                region, origin = regions[v]
                dx, dy = int(o[0] - round(origin[0])), int(o[1] - round(origin[1]))
                sub = region[max(dy, 0):max(dy, 0) + h, max(dx, 0):max(dx, 0) + w]
                ys, xs = max(-dy, 0), max(-dx, 0)
                sub = sub[:h - ys, :w - xs]
                mask[ys:ys + sub.shape[0], xs:xs + sub.shape[1]] |= sub
                continue
            depth = float(cam.depth(X))
            if depth <= 0.1:
                continue
            c = ev.local(v, cam.project(X))
            if not np.all(np.isfinite(c)):
                continue
            rad = radius_scale * r * cam.K[0, 0] / depth
            cv2.circle(mask, (int(round(c[0])), int(round(c[1]))), int(round(rad)), 1, -1)
        if mask.any():
            hit = mask.astype(bool)
            prob[hit] = np.nan
            if ev.logodds:
                ev.logodds[v][hit] = 0.0
    return ev


@dataclass
class _Hypothesis:
    pose: np.ndarray
    velocity: np.ndarray
    score: float = 0.0
    behind: int = 0


def _perpendicular_pair(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors perpendicular to the unit vector ``d`` and to each other."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = _unit(np.cross(d, helper))
    return e1, np.cross(d, e1)


def limb_roi(cameras: Sequence[Camera], poses: Sequence[np.ndarray], margin: int) -> list[tuple[int, int, int, int]]:
    """Per view the pixel box (x0, y0, x1, y1) around the projected finger tip, joints and elbow rim of ``poses``, plus ``margin``."""
    pts = []
    for p in poses:
        tip = p[1] + TIP_FRACTION * (p[2] - p[1])
        pts.extend([p[0], p[1], p[2], tip])
    P = np.asarray(pts)
    out = []
    for cam in cameras:
        uv = cam.project(P)
        uv = uv[np.all(np.isfinite(uv), axis=1)]
        if not len(uv):
            out.append((0, 0, cam.width, cam.height))
            continue
        x0, y0 = np.floor(uv.min(0)).astype(int) - margin
        x1, y1 = np.ceil(uv.max(0)).astype(int) + margin
        out.append((max(int(x0), 0), max(int(y0), 0), min(int(x1), cam.width), min(int(y1), cam.height)))
    return out


def redetection_replaces(pose: np.ndarray, score: float, track_pose: np.ndarray, track_score: float,
                         config: LimbFitConfig) -> bool:
    """Whether a re-detected pose (separation ``score``) replaces the track's winner (``track_score``).

    The detection must separate like a start (``init_min_score``) and beat the
    track by ``redetect_margin`` plus ``redetect_jump_margin`` per metre of its
    largest joint displacement from the track: a prior against jumps, so that
    a single frame's detection does not override the track's history on a
    small gain -- above all the same forearm turned end for end while its hand
    is hidden (behind the engine: the forearm alone looks alike both ways),
    a jump of about twice the forearm length.
    """
    jump = float(np.max(np.linalg.norm(np.asarray(pose) - np.asarray(track_pose), axis=1)))
    need = track_score + config.redetect_margin + config.redetect_jump_margin * jump
    return bool(score >= config.init_min_score and score > need)


@dataclass
class LimbTracker:
    """Two-hypothesis tracking of the limb with a winner-takes-all choice per frame (Hahn et al. 2)."""

    cameras: Sequence[Camera]
    model: LimbModel
    start: np.ndarray
    evidence: LimbEvidence
    config: LimbFitConfig = field(default_factory=LimbFitConfig)

    def __post_init__(self) -> None:
        self.fitter = LimbFitter(self.cameras, self.model, self.config)
        p = np.asarray(self.start, dtype=float)
        # hypothesis 0: constant velocity; hypothesis 1: constant position (or a re-detection)
        self.hyps = [_Hypothesis(p.copy(), np.zeros((3, 3))), _Hypothesis(p.copy(), np.zeros((3, 3)))]
        self.winner = 0
        self.low_frames = 0
        self.weak_frames = 0
        self.redetections = 0
        self.last_score = 0.0
        self.frame_index = 0
        self.forearm_samples: list[float] = []
        self.radius_samples: list[float] = []  # radius differences measured since the last correction
        self.recent_scores: deque = deque(maxlen=self.config.typical_frames)
        self.last_failed_redetection = -(10**9)  # redetect_every spaces out looks that found nothing better
        self.replacements: list[int] = []  # frame indices where a re-detection replaced the track
        self.distractors = SkinDistractors(self.config)

    def _plausible(self, pose: np.ndarray, last: np.ndarray) -> bool:
        """A fitted pose is kept only if it moved at most ``max_jump_m`` and kept its segment lengths."""
        if not np.all(np.isfinite(pose)):
            return False
        if float(np.max(np.linalg.norm(pose - last, axis=1))) > self.config.max_jump_m:
            return False
        lf = float(np.linalg.norm(pose[1] - pose[0]))
        lh = float(np.linalg.norm(pose[2] - pose[1]))
        return abs(lf / self.model.forearm_length - 1) < 0.2 and abs(lh / self.model.hand_length - 1) < 0.3

    def step(self, frames: Sequence[np.ndarray]) -> np.ndarray:
        """Fit both hypotheses to the next frame's BGR views; returns the winner's pose (3, 3)."""
        cfg = self.config
        preds = [h.pose + (h.velocity if k == 0 else 0.0) for k, h in enumerate(self.hyps)]
        rois = limb_roi(self.cameras, preds + [h.pose for h in self.hyps], cfg.roi_margin_px)
        maps = blank_spheres(self.evidence.frame(frames, rois), self.cameras, self.distractors.spheres(),
                             cfg.distractor_radius_scale)
        for k, (hyp, pred) in enumerate(zip(self.hyps, preds)):
            new = self.fitter.fit(maps, pred, pred)
            if self.fitter.observed_share < cfg.min_observed_share:
                # hardly any edge seen (the limb inside other skin, hidden): hold the pose, no extrapolation
                hyp.velocity = np.zeros((3, 3))
                continue
            new = search_hand(self.fitter, maps, new, cfg, cfg.axial_search_m)
            if not self._plausible(new, hyp.pose):
                new = hyp.pose.copy()  # a diverged fit: hold the last pose, the other hypothesis may carry on
            hyp.velocity = new - hyp.pose
            hyp.pose = new
        poses = np.stack([h.pose for h in self.hyps])
        scores = self.fitter.scores(maps, poses)
        for hyp, s in zip(self.hyps, scores):
            hyp.score = float(s)
        # winner takes all by the region energy; the normalised separation tells whether the winner is lost
        self.winner = int(np.argmax(self.fitter.energies(maps, poses)))
        win = self.hyps[self.winner]
        # lost: the winner separates badly, absolutely or against its own recent record (a track that
        # slid onto the head or the other arm still separates, but worse than the limb did)
        typical = float(np.median(self.recent_scores)) if len(self.recent_scores) >= 10 else None
        low = win.score < cfg.lost_score or (typical is not None and win.score < cfg.lost_ratio * typical)
        self.low_frames = self.low_frames + 1 if low else 0
        weak = cfg.redetect_below > 0 and win.score < cfg.redetect_below
        self.weak_frames = self.weak_frames + 1 if weak else 0
        if not low:
            self.recent_scores.append(win.score)
        if max(self.low_frames, self.weak_frames) >= cfg.lost_frames and self.frame_index - self.last_failed_redetection >= cfg.redetect_every:
            found = self._redetect(frames)
            if found is not None and redetection_replaces(found[0], found[1], win.pose, win.score, cfg):
                # both hypotheses restart on the detection: the old ones sit on something else (the head,
                # the other arm), where a bigger skin area could win the energy comparison
                self.replacements.append(self.frame_index)
                for hyp in self.hyps:
                    hyp.pose, hyp.velocity, hyp.score, hyp.behind = found[0].copy(), np.zeros((3, 3)), found[1], 0
                win = self.hyps[self.winner]
                self.redetections += 1
            else:
                # found nothing better: the next look waits redetect_every frames (after a replacement the track
                # is new, and a new loss is looked at as soon as it has lasted lost_frames)
                self.last_failed_redetection = self.frame_index
            self.low_frames = 0
            self.weak_frames = 0
        for k, hyp in enumerate(self.hyps):
            if k == self.winner:
                hyp.behind = 0
                continue
            far = float(np.max(np.linalg.norm(hyp.pose - win.pose, axis=1)))
            hyp.behind = hyp.behind + 1 if far > cfg.reseed_distance_m else 0
            lost = cfg.reseed_when_lost and hyp.behind > 0 and hyp.score < cfg.lost_score <= win.score
            if hyp.behind >= cfg.reseed_frames or lost:
                hyp.pose, hyp.velocity, hyp.behind = win.pose.copy(), win.velocity.copy(), 0
        self.last_score = win.score
        if cfg.distractor_every > 0 and self.frame_index % cfg.distractor_every == 0 and self.low_frames == 0 and win.score >= cfg.distractor_min_score:
            self.distractors.update(other_skin_spheres(self.evidence.frame(frames), self.cameras, self.model, win.pose, cfg))
        if self.frame_index < cfg.length_frames and self.frame_index % cfg.length_every == 0 and win.score > cfg.lost_score:
            self._measure_forearm(maps, win.pose)
        if (cfg.radius_every > 0 and self.frame_index % cfg.radius_every == 0 and typical is not None
                and win.score >= cfg.radius_min_ratio * typical):  # not while other skin or an occluder is near
            self._measure_radius(maps, win.pose)
        self.frame_index += 1
        return win.pose.copy()

    def _measure_forearm(self, ev: "FrameEvidence", pose: np.ndarray) -> None:
        """One more forearm-length sample (:func:`measure_forearm_length`); the model takes their upper quantile (``length_quantile``)."""
        length = measure_forearm_length(ev, self.cameras, self.model, pose, self.config)
        if length is None:
            return
        self.forearm_samples.append(length)
        if len(self.forearm_samples) >= self.config.length_min_samples:
            length = float(np.percentile(self.forearm_samples, self.config.length_quantile))
            self.model = replace(self.model, forearm_length=length)
            self.fitter.model = self.model

    def _measure_radius(self, ev: "FrameEvidence", pose: np.ndarray) -> None:
        """One more radius measure (:func:`measure_radius_offset`); every ``radius_batch`` of them their median
        corrects the model's radius offset (within ``radius_bounds_m``).  A fit with a model too thin has moved
        towards the cameras and absorbed part of the difference, so each correction is partial: measured
        against the corrected model, the next batch tells the rest."""
        d = measure_radius_offset(ev, self.cameras, self.model, pose, self.config)
        if d is None:
            return
        self.radius_samples.append(d)
        if len(self.radius_samples) >= self.config.radius_batch:
            self.model = corrected_radius(self.model, self.radius_samples, self.config)
            self.radius_samples = []
            self.fitter.model = self.model

    def _redetect(self, frames: Sequence[np.ndarray]) -> Optional[tuple[np.ndarray, float]]:
        """The limb found afresh from the whole images (as at initialisation) and fitted with the known lengths."""
        maps = blank_spheres(self.evidence.frame(frames), self.cameras, self.distractors.spheres(), self.config.distractor_radius_scale)
        m = self.model
        best = None
        for tip, elbow in itertools.chain.from_iterable(((c, c[::-1]) for c in limb_candidates_from_maps(maps.prob, self.cameras))):
            u = _unit(tip - elbow)  # both orientations: the better-separating fit tells which end is the hand
            cand = np.stack([elbow, elbow + m.forearm_length * u, elbow + (m.forearm_length + m.hand_length) * u])
            pose = self.fitter.fit(maps, cand, cand, search_px=(14.0, 10.0) + tuple(self.config.search_px))
            pose = search_hand(self.fitter, maps, pose, self.config, self.config.axial_search_m)
            s = self.fitter.score(maps, pose)
            if best is None or s > best[1]:
                best = (pose, s)
        return best


# ---------------------------------------------------------------------------
# initialisation
# ---------------------------------------------------------------------------


def _blob_axis_ends(labels: np.ndarray, blob) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Ends of a blob's principal axis (2,) x2 and the blob's width near each end (pixels)."""
    x0, y0, w, h = blob.bbox
    ys, xs = np.nonzero(labels[y0:y0 + h, x0:x0 + w] == blob.label)
    pts = np.stack([xs + x0, ys + y0], 1).astype(float)
    c = pts.mean(0)
    d = pts - c
    _, vecs = np.linalg.eigh(d.T @ d / len(pts))
    s = d @ vecs[:, 1]
    across = d @ vecs[:, 0]
    lo, hi = np.percentile(s, 2), np.percentile(s, 98)
    span = max(hi - lo, 1.0)
    near_hi = s >= hi - 0.2 * span
    near_lo = s <= lo + 0.2 * span
    width_hi = float(np.ptp(across[near_hi])) if near_hi.sum() > 2 else 0.0
    width_lo = float(np.ptp(across[near_lo])) if near_lo.sum() > 2 else 0.0
    return pts[s >= np.percentile(s, 99)].mean(0), pts[s <= np.percentile(s, 1)].mean(0), width_hi, width_lo


def limb_ends_from_maps(maps: Sequence[np.ndarray], cameras: Sequence[Camera], **kw) -> Optional[tuple[np.ndarray, np.ndarray]]:
    """The best candidate of :func:`limb_candidates_from_maps` (None if there is none)."""
    cands = limb_candidates_from_maps(maps, cameras, **kw)
    return cands[0] if cands else None


def limb_candidates_from_maps(maps: Sequence[np.ndarray], cameras: Sequence[Camera], min_area: int = 60,
                              max_area_frac: float = 0.05, max_reproj_px: float = 8.0, threshold: float = 0.5,
                              max_candidates: int = 6, distinct_m: float = 0.08) -> list[tuple[np.ndarray, np.ndarray]]:
    """Candidate limbs (finger tip, elbow end) in 3D from the limb probability images, best first.

    Every combination of one blob per view (the six largest) is tried with
    both end orderings per view; the ends are triangulated and the
    combinations whose 3D length is that of a forearm with hand
    (:data:`LIMB_LENGTH_RANGE`) and whose reprojection error is small
    (epipolar consistency) are kept, by increasing error, distinct segments
    only (the head and neck, the other forearm may qualify too: the caller
    tells them apart by fitting the model).  The finger tip is guessed as the
    end where the blobs are narrower (the caller checks it by the fit).
    """
    per_view = []
    for prob in maps:
        mask = clean_mask((prob > threshold).astype(np.uint8) * 255)
        labels, blobs = find_blobs(mask, min_area)
        blobs = [b for b in blobs if b.area <= max_area_frac * mask.size][:6]
        per_view.append([_blob_axis_ends(labels, b) for b in blobs])
    if any(not v for v in per_view):
        return []
    found: list[tuple[float, tuple[np.ndarray, np.ndarray]]] = []
    for combo in itertools.product(*per_view):
        for flips in itertools.product((False, True), repeat=len(combo) - 1):
            ends_a, ends_b, width_a, width_b = [], [], 0.0, 0.0
            for i, (e0, e1, w0, w1) in enumerate(combo):
                flip = i > 0 and flips[i - 1]
                ends_a.append(e1 if flip else e0)
                ends_b.append(e0 if flip else e1)
                width_a += w1 if flip else w0
                width_b += w0 if flip else w1
            A = triangulate(list(cameras), np.array(ends_a))
            B = triangulate(list(cameras), np.array(ends_b))
            if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
                continue
            if min(float(cam.depth(X)) for cam in cameras for X in (A, B)) < 0.5:
                continue
            err = 0.0
            for cam, ua, ub in zip(cameras, ends_a, ends_b):
                err += float(np.linalg.norm(cam.project(A) - ua) + np.linalg.norm(cam.project(B) - ub))
            err /= 2 * len(cameras)
            length = float(np.linalg.norm(A - B))
            if not LIMB_LENGTH_RANGE[0] <= length <= LIMB_LENGTH_RANGE[1] or err > max_reproj_px:
                continue
            found.append((err, (A, B) if width_a < width_b else (B, A)))
    found.sort(key=lambda c: c[0])
    out: list[tuple[np.ndarray, np.ndarray]] = []
    for _, (tip, elbow) in found:  # distinct 3D segments only (either orientation)
        if any(min(np.linalg.norm(tip - t) + np.linalg.norm(elbow - e), np.linalg.norm(tip - e) + np.linalg.norm(elbow - t))
               < 2 * distinct_m for t, e in out):
            continue
        out.append((tip, elbow))
        if len(out) >= max_candidates:
            break
    return out


def initial_pose(maps: Sequence[np.ndarray], cameras: Sequence[Camera], config: Optional[LimbFitConfig] = None
                 ) -> tuple[np.ndarray, LimbModel]:
    """Coarse pose (3, 3) [E, W, H] and model lengths from one frame's limb probability images (Hahn et al. 2).

    The finger tip and elbow come from :func:`limb_ends_from_maps`; E, W, H
    follow with a middle hand-to-forearm ratio (finger tips at
    ``TIP_FRACTION`` hand lengths from the wrist).
    """
    ends = limb_ends_from_maps(maps, cameras)
    if ends is None:
        raise ValueError("no limb-coloured foreground blob triangulates consistently across the views for the coarse initialisation")
    tip, elbow = ends
    total = float(np.linalg.norm(tip - elbow))
    u = (tip - elbow) / max(total, 1e-9)
    ratio = INIT_HAND_RATIOS[len(INIT_HAND_RATIOS) // 2]
    forearm = total / (1.0 + TIP_FRACTION * ratio)
    wrist = elbow + forearm * u
    return np.stack([elbow, wrist, wrist + ratio * forearm * u]), LimbModel(forearm, ratio * forearm)


def measure_forearm_length(ev: "FrameEvidence", cameras: Sequence[Camera], model: LimbModel, pose: np.ndarray,
                           config: LimbFitConfig, search_px: float = 24.0) -> Optional[float]:
    """The forearm length seen in one frame: from the wrist to where the skin ends at the elbow, over the views.

    Along the projected forearm axis, beyond the model's elbow rim, the
    limb probability's edge is searched over ``search_px``; with
    ``length_edge = "colour"`` the colour edge (Fisher criterion, as in the
    fine fit) replaces it where the two agree, and a view without agreement
    gives no measure -- the probability edge leans outwards by the mixed rim
    pixels (about half a centimetre here), a bias the longest view and the
    upper quantile over the frames select and the wrist's slide into the
    hand multiplies.  The offset, converted to metres along the 3D axis in
    that view, corrects the model's length.  A sleeve over the elbow makes
    the skin end early, so a view's measure is a lower bound more often
    than an upper one (``length_view_rule``: the longest view's, or their
    median).
    """
    if config.length_edge not in ("colour", "probability"):
        raise ValueError(f"LimbFitConfig.length_edge must be 'colour' or 'probability', got {config.length_edge!r}")
    if config.length_colour_search not in ("local", "window"):
        raise ValueError(f"LimbFitConfig.length_colour_search must be 'local' or 'window', got {config.length_colour_search!r}")
    uv, nrm = contour_points_views(model, pose[None], cameras, config.points_per_cone)
    mid = uv.shape[2] - 3  # the central elbow-rim point
    E, W = pose[0], pose[1]
    u = _unit(W - E)
    out = []
    for v, cam in enumerate(cameras):
        p, n = ev.local(v, uv[v, 0, mid:mid + 1]), nrm[v, 0, mid:mid + 1]
        off, _ = edge_offsets(ev.prob[v], p, n, search_px, config.window_px, config.min_contrast)
        if not np.isfinite(off[0]):
            continue
        if config.length_edge == "colour":
            if config.length_colour_search == "local":
                off = local_colour_edges(ev.colour[v], p, n, off, config)
            else:
                off = agreed_colour_edges(ev.colour[v], p, n, off, search_px, config)
            if not np.isfinite(off[0]):
                continue
        moved = contour_points(model, np.stack([E - 0.01 * u, W, pose[2]])[None], cam, config.points_per_cone)[0][0, mid]
        px_per_m = float(np.dot(moved - uv[v, 0, mid], nrm[v, 0, mid])) / 0.01
        if px_per_m < config.length_min_px_per_m:  # the forearm points at the camera: its length is not seen in this view
            continue
        out.append(float(np.linalg.norm(W - E)) + float(off[0]) / px_per_m)
    if not out:
        return None
    if config.length_view_rule == "max":  # each view's skin end is a lower bound (the sleeve hides some): the longest
        return float(np.max(out))
    if config.length_view_rule != "median":
        raise ValueError(f"LimbFitConfig.length_view_rule must be 'median' or 'max', got {config.length_view_rule!r}")
    return float(np.median(out))


def measure_radius_offset(ev: "FrameEvidence", cameras: Sequence[Camera], model: LimbModel, pose: np.ndarray,
                          config: LimbFitConfig) -> Optional[float]:
    """How much thicker the limb looks than the model at ``pose`` (metres to add to every radius), or None.

    Along each cone side's normal, in every view, the limb probability's
    edge is refined by the colour edge next to it (as in the fine fit,
    :func:`local_colour_edges`); its offset from the model's contour, over
    the image motion of that contour point per metre of radius, is the
    point's radius difference.  The median over the points of all views
    (both sides of every cone, so a pose off to one side cancels) is the
    frame's measure; None with fewer than ``radius_min_points`` points.
    """
    n = config.points_per_cone
    S = 2 * n * len(model.cones)
    uv, nrm = contour_points_views(model, pose[None], cameras, n)
    wider, _ = contour_points_views(replace(model, radius_offset=model.radius_offset + 1e-3), pose[None], cameras, n)
    px_per_m = np.sum((wider[:, 0, :S] - uv[:, 0, :S]) * nrm[:, 0, :S], axis=-1) / 1e-3  # (V, S)
    out = []
    for v in range(len(cameras)):
        p, nv = ev.local(v, uv[v, 0, :S]), nrm[v, 0, :S]
        off, _ = edge_offsets(ev.prob[v], p, nv, config.radius_search_px, config.window_px, config.min_contrast)
        off = local_colour_edges(ev.colour[v], p, nv, off, config)
        ok = np.isfinite(off) & (px_per_m[v] > 1.0)
        out.append(off[ok] / px_per_m[v][ok])
    found = np.concatenate(out)
    return float(np.median(found)) if len(found) >= config.radius_min_points else None


def corrected_radius(model: LimbModel, differences: Sequence[float], config: LimbFitConfig) -> LimbModel:
    """The model with its radius offset moved by the median of measured ``differences``
    (:func:`measure_radius_offset`), within ``radius_bounds_m``."""
    lo, hi = config.radius_bounds_m
    return replace(model, radius_offset=float(np.clip(model.radius_offset + np.median(differences), lo, hi)))


def initial_poses(maps: Sequence[np.ndarray], cameras: Sequence[Camera], config: Optional[LimbFitConfig] = None) -> list[np.ndarray]:
    """Coarse poses (3, 3) of every candidate limb of :func:`limb_candidates_from_maps` (see :func:`initial_pose`)."""
    ratio = INIT_HAND_RATIOS[len(INIT_HAND_RATIOS) // 2]
    out = []
    for tip, elbow in limb_candidates_from_maps(maps, cameras):
        total = float(np.linalg.norm(tip - elbow))
        u = (tip - elbow) / max(total, 1e-9)
        forearm = total / (1.0 + TIP_FRACTION * ratio)
        wrist = elbow + forearm * u
        out.append(np.stack([elbow, wrist, wrist + ratio * forearm * u]))
    return out


def choose_coarse_pose(ev: "FrameEvidence", cameras: Sequence[Camera], candidates: Sequence[np.ndarray],
                       config: LimbFitConfig) -> tuple[np.ndarray, float]:
    """The candidate limb the cone model fits best (Hahn et al. 2's coarse initialisation, made selective).

    Other skin-coloured moving things may triangulate to a limb-long segment
    too (the head and neck of a worker who leans, the other forearm); each
    candidate is oriented and fitted (:func:`orient_coarse_pose`) and the one
    with the best normalised region separation wins (a head's round skin
    region spills over the model's elbow, the model covers it badly).
    Returns the oriented coarse pose and its fitted separation.
    """
    best = None
    for cand in candidates:
        pose, fitted = orient_coarse_pose(ev, cameras, cand, config, return_fit=True)
        s = LimbFitter(cameras, _model_of(fitted), config).score(ev, fitted)
        if best is None or s > best[1]:
            best = (pose, s)
    if best is None:
        raise ValueError("no candidate limb for the coarse initialisation")
    return best


def _model_of(pose: np.ndarray) -> LimbModel:
    return LimbModel(float(np.linalg.norm(pose[1] - pose[0])), float(np.linalg.norm(pose[2] - pose[1])))


def orient_coarse_pose(ev: "FrameEvidence", cameras: Sequence[Camera], start: np.ndarray, config: LimbFitConfig,
                       return_fit: bool = False):
    """The coarse pose or its reverse (elbow and finger tip swapped), whichever fits the first frame better.

    The blob's two ends look alike at this resolution (the palm is nearly as
    wide as the elbow, a sleeve may narrow the elbow end); the cone model is
    not symmetric, so the region energy of the two fitted orientations (each with the
    hand-direction search, the wrist may be bent sharply) tells them apart.
    Returns the oriented straight start, and with ``return_fit`` also its fit.
    """
    E, W, H = start
    total = float(np.linalg.norm(W - E) + TIP_FRACTION * np.linalg.norm(H - W))
    tip = W + TIP_FRACTION * (H - W)
    ratio = INIT_HAND_RATIOS[len(INIT_HAND_RATIOS) // 2]
    forearm = total / (1.0 + TIP_FRACTION * ratio)
    loose = replace(config, length_sigma_m=config.init_length_sigma_m, motion_sigma_m=0.3)
    best = None
    for elbow, finger in ((E, tip), (tip, E)):
        u = _unit(finger - elbow)
        cand = np.stack([elbow, elbow + forearm * u, elbow + (1 + ratio) * forearm * u])
        fitter = LimbFitter(cameras, LimbModel(forearm, ratio * forearm), loose)
        pose = fitter.fit(ev, cand, cand, search_px=(16.0, 12.0, 9.0, 7.0, 5.0), fine_px=())
        pose = search_hand(fitter, ev, pose, loose, config.axial_search_m)  # the wrist may be bent sharply
        s = fitter.energies(ev, pose[None])[0]
        if best is None or s > best[0]:
            best = (s, cand, pose)
    return (best[1], best[2]) if return_fit else best[1]


def refine_initial_pose(frames: Sequence[Sequence[np.ndarray]], cameras: Sequence[Camera], start: np.ndarray,
                        evidence: LimbEvidence, config: LimbFitConfig) -> tuple[np.ndarray, LimbModel]:
    """Fit the coarse start with free lengths, from variants of the forearm/hand split; fix the lengths.

    For every hand-to-forearm ratio of :data:`INIT_HAND_RATIOS` the coarse
    pose (same elbow-to-fingertip line) is fitted to the first frames in turn
    with loose length constraints (with the hand-direction search and the
    forearm measured to the skin's end at the elbow); the variant with the
    best region energy wins, and the median lengths of its fits become the
    model's.  Returns the fitted pose of the first frame and the model.
    """
    # lengths stay stiff inside a fit (free lengths let the chain fold up); they vary between variants
    # and through the forearm's measured end
    loose = replace(config, length_sigma_m=config.init_length_sigma_m, motion_sigma_m=0.3,
                    search_px=(16.0, 12.0, 9.0, 7.0, 5.0, 4.0, 3.0, 2.0, 2.0))
    E, W, H = start
    u = _unit(H - E)
    total = float(np.linalg.norm(W - E) + TIP_FRACTION * np.linalg.norm(H - W))
    map_seq = []
    for views in frames:
        rois = limb_roi(cameras, [start], config.roi_margin_px + 30)
        map_seq.append(evidence.frame(views, rois))
    start = orient_coarse_pose(map_seq[0], cameras, start, config)
    E, W, H = start
    u = _unit(H - E)
    best = None
    for ratio, scale in itertools.product(INIT_HAND_RATIOS, INIT_LENGTH_SCALES):
        forearm = scale * total / (1.0 + TIP_FRACTION * ratio)
        model = LimbModel(forearm, ratio * forearm)
        e = E - 0.5 * (scale - 1.0) * total * u  # longer variants grow at both ends
        cand = np.stack([e, e + forearm * u, e + (1 + ratio) * forearm * u])
        fitter = LimbFitter(cameras, model, loose)
        poses, scores = [], []
        pose = cand
        for maps in map_seq:
            pose = fitter.fit(maps, pose, pose)
            pose = search_hand(fitter, maps, pose, config, config.axial_search_m)
            length = measure_forearm_length(maps, cameras, fitter.model, pose, config)
            if length is not None:
                pose = pose.copy()
                pose[0] = pose[1] - length * _unit(pose[1] - pose[0])
            fitter.model = LimbModel(float(np.linalg.norm(pose[1] - pose[0])), float(np.linalg.norm(pose[2] - pose[1])))
            pose = fitter.fit(maps, pose, pose, search_px=(4.0, 3.0))
            poses.append(pose)
            scores.append(fitter.energies(maps, pose[None])[0])
        s = float(np.mean(scores))
        if best is None or s > best[0]:
            best = (s, poses)
    poses = np.stack(best[1])
    model = LimbModel(float(np.median(np.linalg.norm(poses[:, 1] - poses[:, 0], axis=1))),
                      float(np.median(np.linalg.norm(poses[:, 2] - poses[:, 1], axis=1))))
    fitter = LimbFitter(cameras, model, replace(config, motion_sigma_m=0.3))
    if config.radius_every > 0:
        # the limb's thickness: measured on the first frames and refitted, kept where the refits explain those
        # frames better (region energy, as for the lengths): measured on a coarse start that is off, the
        # side edges can ask for any thickness
        def mean_energy(f: LimbFitter, fitted: np.ndarray) -> float:
            return float(np.mean([f.energies(maps, pose[None])[0] for maps, pose in zip(map_seq, fitted)]))

        energy = mean_energy(fitter, poses)
        for _ in range(config.radius_init_rounds):
            found = [d for maps, pose in zip(map_seq, poses)
                     if (d := measure_radius_offset(maps, cameras, fitter.model, pose, config)) is not None]
            if not found:
                break
            trial = LimbFitter(cameras, corrected_radius(fitter.model, found, config), fitter.cfg)
            refits = np.stack([trial.fit(maps, pose, pose) for maps, pose in zip(map_seq, poses)])
            e = mean_energy(trial, refits)
            if e < energy:
                break
            fitter, poses, energy = trial, refits, e
        model = fitter.model
    pose = fitter.fit(map_seq[0], poses[0], poses[0])
    return pose, model


def learn_limb_colour(frames: Sequence[np.ndarray], cameras: Sequence[Camera], pose: np.ndarray, model: LimbModel,
                      skin: SkinColour, min_sum: float) -> SkinColour:
    """The limb's colour re-learnt from the pixels inside the projected fitted model of all views."""
    px = []
    for img, cam in zip(frames, cameras):
        uv = region_points(model, pose[None], cam, n=6, fractions=(-0.5, -0.25, 0.0, 0.25, 0.5))[0]
        uv = uv[np.all(np.isfinite(uv), axis=1)]
        xi = np.clip(np.round(uv).astype(int), 0, [img.shape[1] - 1, img.shape[0] - 1])
        px.append(img[xi[:, 1], xi[:, 0]].astype(float))
    return skin.learnt_from(np.concatenate(px), min_sum)


def track_limb(frame_source: Callable[[int], Sequence[np.ndarray]], cameras: Sequence[Camera], n_frames: int, *,
               config: Optional[LimbFitConfig] = None, sites: Optional[np.ndarray] = None,
               progress: Optional[Callable[[int], None]] = None, evidence: Optional[LimbEvidence] = None) -> np.ndarray:
    """Elbow, wrist, hand (n_frames, 3, 3) in world metres for a sequence of calibrated multi-view frames.

    ``frame_source(f)`` returns the BGR frames of all views at frame ``f``
    (random access: the background is learnt from frames spread over the
    sequence first).  The track starts at the first frame where the coarse
    initialisation finds the limb; frames before it are tracked backwards
    from there.  The elbow is finally re-placed at the forearm length
    measured over the sequence (:func:`with_forearm_length`).  ``sites`` is
    accepted for the pipeline's interface and not used: the hand end is told
    from the elbow end by the fit.
    """
    cfg = config or LimbFitConfig()
    if n_frames < 1:
        raise ValueError(f"track_limb: n_frames must be >= 1, got {n_frames}")
    if evidence is None:
        evidence = LimbEvidence.learn(frame_source, n_frames, cfg)
    # the coarse initialisation needs a frame where the limb is one clean blob in every view (not merged
    # with the other arm, not behind something): the first such frame starts the track
    # a start that separates only fairly (the limb touching other skin, a hybrid of two arms) is kept while
    # later frames are searched for a clearer one; the frames before the start are tracked backwards
    coarse, start, best = None, 0, -np.inf
    for f in range(0, min(n_frames, cfg.init_search_frames), cfg.init_search_step):
        if coarse is not None and f - start > cfg.init_patience_frames:
            break
        ev = evidence.frame(frame_source(f))
        candidates = initial_poses(ev.prob, cameras, cfg)
        if not candidates:
            continue
        pose, separation = choose_coarse_pose(ev, cameras, candidates, cfg)
        if separation < cfg.init_min_score:  # the limb is merged with something or hidden here: later
            continue
        if separation > best:
            coarse, start, best = pose, f, separation
        if separation >= cfg.init_good_score:
            break
    if coarse is None:
        raise ValueError(f"no limb-coloured foreground blob triangulates consistently across the views and fits the "
                         f"limb model (separation >= {cfg.init_min_score}) in the first {min(n_frames, cfg.init_search_frames)} "
                         f"frames (every {cfg.init_search_step}th tried) for the coarse initialisation")
    first = list(frame_source(start))
    init = [first] + [list(frame_source(f)) for f in range(start + 1, min(start + cfg.init_frames, n_frames))]
    pose, model = refine_initial_pose(init, cameras, coarse, evidence, cfg)
    evidence.skin = learn_limb_colour(first, cameras, pose, model, evidence.skin, cfg.min_skin_sum)
    tracker = LimbTracker(cameras, model, pose, evidence, cfg)
    out = np.full((n_frames, 3, 3), np.nan)
    scores = np.full(n_frames, -np.inf)  # the winner's separation per frame
    for f in range(start, n_frames):
        out[f] = tracker.step(first if f == start else frame_source(f))
        scores[f] = tracker.last_score
        if progress is not None:
            progress(1)
    if cfg.retrack_replacements:
        previous = start
        for r in tracker.replacements:  # the track had been off before the re-detection: track back from it
            retrack_backwards(frame_source, cameras, tracker.model, evidence, cfg, out, scores, start + r, previous)
            previous = start + r + 1  # the re-detection's own frame stays
    # the frames before the start, tracked backwards from it with the lengths learnt meanwhile
    for f, pose, _ in track_backwards(frame_source, cameras, tracker.model, evidence, cfg, out[start], start, 0):
        out[f] = pose
        if progress is not None:
            progress(1)
    return with_forearm_length(out, tracker.model.forearm_length)


def track_backwards(frame_source: Callable[[int], Sequence[np.ndarray]], cameras: Sequence[Camera], model: LimbModel,
                    evidence: LimbEvidence, config: LimbFitConfig, pose: np.ndarray, frm: int,
                    stop: int) -> Iterator[tuple[int, np.ndarray, float]]:
    """Track from ``pose`` at frame ``frm`` backwards through frames ``frm - 1`` down to ``stop``, the lengths fixed;
    yields (frame, pose, separation) per frame."""
    back = LimbTracker(cameras, model, pose, evidence, replace(config, length_frames=0, radius_every=0))
    for f in range(frm - 1, stop - 1, -1):
        yield f, back.step(frame_source(f)), back.last_score


def retrack_backwards(frame_source: Callable[[int], Sequence[np.ndarray]], cameras: Sequence[Camera], model: LimbModel,
                      evidence: LimbEvidence, config: LimbFitConfig, out: np.ndarray, scores: np.ndarray, frm: int,
                      stop: int) -> None:
    """Re-track ``out`` in place backwards from frame ``frm`` (kept) down to ``stop``, until the new track agrees
    with the old one (all joints within ``reseed_distance_m`` for ``retrack_agree_frames`` frames running).

    A re-detection that replaced the track shows that the track had been
    off since some earlier frame: turned end for end from the start, when
    the first frame's two orientations fitted alike, or slid off in a fast
    move or onto other skin.  Tracking is causal, so the frames before the
    re-detection never saw it.  The stretch back to where both tracks agree
    takes the track that runs back from the re-detection if it separates
    the limb better on average than the old one did there (``scores``: the
    old track's separation per frame); a stretch where neither sees the
    limb well (the hand at the face) keeps the old one.
    """
    agreed, frames, poses, back_scores = 0, [], [], []
    for f, pose, score in track_backwards(frame_source, cameras, model, evidence, config, out[frm], frm, stop):
        agreed = agreed + 1 if float(np.max(np.linalg.norm(pose - out[f], axis=1))) < config.reseed_distance_m else 0
        frames.append(f)
        poses.append(pose)
        back_scores.append(score)
        if agreed >= config.retrack_agree_frames:
            break
    if frames and float(np.mean(back_scores)) > float(np.mean(scores[frames])):
        out[frames] = np.stack(poses)


def with_forearm_length(poses: np.ndarray, length: float) -> np.ndarray:
    """Poses (T, 3, 3) with the elbow re-placed on each frame's forearm axis at ``length`` from the wrist.

    The forearm length is known best at the end of the sequence (it is
    measured while tracking); the wrist and the forearm's direction do not
    depend on it, so earlier frames get the final length afterwards.
    """
    out = np.array(poses, dtype=float, copy=True)
    u = _unit(out[:, 1] - out[:, 0])
    out[:, 0] = out[:, 1] - length * u
    return out
