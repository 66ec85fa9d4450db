"""3D pose of the hand-forearm limb from calibrated views (Hahn et al. section 2).

Model (Hahn et al. 2, after [7]): a kinematic chain of two rigid parts,
forearm and hand, made of truncated cones: the forearm from the elbow to
the wrist (two cones), the hand from the wrist through palm and knuckles to
the fingers (three cones).  The pose is the three joints elbow E, wrist W
and hand centre H (world metres); the forearm length ``|W-E|`` and hand
length ``|H-W|`` are fixed after initialisation (soft constraints), the cone
radii are the model's anthropometric defaults (:data:`DEFAULT_CONES`).

Fit (the Shape Flow idea, Hahn et al. 2: "fits the parametric curve to
multiple calibrated images by separating the grey value statistics on both
sides of the projected curve"): the model's silhouette contour is projected
into every view; along the contour normal at each contour point the grey
profile is sampled, and the offset that best separates the grey-value
statistics of the two sides (a local two-class Fisher criterion, as in the
contracting-curve-density family Shape Flow belongs to) is the point's
observed edge.  A robust Gauss-Newton step moves the 3D pose so that all
contour points of all views reach their edges at once; the step is repeated
with a shrinking search range.

Tracking: two hypotheses run in parallel (Hahn et al. 2: "two instances of
the Shape Flow algorithm"): one predicted with constant velocity, one kept
at the last pose; both are fitted and a winner-takes-all step picks, per
frame, the one whose contour separates the image statistics best; a loser
that falls far behind is re-seeded from the winner.

Initialisation (coarse, first frame): in each view the skin-coloured
foreground blobs are found (:mod:`core.vision.skin`), the blob of the limb
is the one whose principal-axis end points triangulate consistently across
the views; its two ends give the elbow and the finger tips (the end that
moves more over the first frames is the hand), from which E, W, H follow
with the model's proportions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Optional, Sequence

import cv2
import numpy as np

from ..geometry import Camera, triangulate
from .skin import AdaptiveSkinModel, clean_mask, find_blobs

# (start, end, radius at start, radius at end): start/end as (joint a, joint b, fraction)
# Forearm: elbow -> mid -> wrist; hand: wrist -> palm -> knuckles -> fingers, positions along the
# hand axis in units of the wrist-to-hand-centre length (hand centre at 1.0).
DEFAULT_CONES: tuple[tuple[str, float, str, float, float, float], ...] = (
    ("forearm", 0.0, "forearm", 0.5, 0.043, 0.037),
    ("forearm", 0.5, "forearm", 1.0, 0.037, 0.027),
    ("hand", 0.0, "hand", 0.45, 0.027, 0.040),
    ("hand", 0.45, "hand", 1.15, 0.040, 0.035),
    ("hand", 1.15, "hand", 1.55, 0.033, 0.024),
)
#: finger tip position along the hand axis (units of the wrist-to-hand-centre length)
TIP_FRACTION = 2.0
#: forearm share of the elbow-to-fingertip length for the coarse initialisation
#: (forearm L, wrist->hand centre 0.35 L, fingertip at 2x that: L / (L + 0.7 L))
INIT_FOREARM_SHARE = 1.0 / 1.7
INIT_HAND_RATIO = 0.35
#: variants of the coarse start tried on the first frame (length scale, shift along the limb in metres)
INIT_SCALES = (1.0, 1.1, 1.2)
INIT_SHIFTS_M = (-0.02, 0.0, 0.02)


@dataclass
class LimbFitConfig:
    """Parameters of the contour fit (pixels at the views' full resolution, metres)."""

    points_per_cone: int = 6  # contour samples per cone side
    search_px: tuple[float, ...] = (12.0, 9.0, 7.0, 5.0, 4.0, 3.0)  # edge-search half range per Gauss-Newton iteration
    window_px: int = 4  # samples per side in the two-sided statistics
    blur_sigma: float = 1.0
    length_sigma_m: float = 0.004  # soft constraint on forearm / hand length
    motion_sigma_m: float = 0.05  # prior on the step from the prediction (keeps the depth well posed)
    huber_px: float = 2.0
    min_contrast: float = 4.0  # grey-value difference below which a contour point has no edge
    reseed_ratio: float = 0.6  # loser re-seeded when its score falls below this share of the winner's ...
    reseed_frames: int = 3  # ... this many frames in a row
    max_jump_m: float = 0.15  # a fit moving a joint farther than this in one frame has diverged
    init_frames: int = 6  # frames used to tell the hand end from the elbow end at initialisation


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


@dataclass
class LimbModel:
    """The hand-forearm chain: cone layout and the two segment lengths (metres)."""

    forearm_length: float
    hand_length: float
    cones: tuple = DEFAULT_CONES

    def cone_axes(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Cone start/end points (K, n_cones, 3) and radii (n_cones,) x2 for poses (K, 3, 3) [E, W, H]."""
        E, W, H = pose[:, 0], pose[:, 1], pose[:, 2]
        fa = W - E
        hv = H - W
        starts, ends, r0, r1 = [], [], [], []
        for a, fa0, b, fb, ra, rb in self.cones:
            p0 = E + fa0 * fa if a == "forearm" else W + fa0 * hv
            p1 = E + fb * fa if b == "forearm" else W + fb * hv
            starts.append(p0)
            ends.append(p1)
            r0.append(ra)
            r1.append(rb)
        return np.stack(starts, 1), np.stack(ends, 1), np.asarray(r0), np.asarray(r1)


def contour_points(model: LimbModel, poses: np.ndarray, cam: Camera, n: int, radius_scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Silhouette contour samples of the cone model in one view, for K poses at once.

    For a point X on a cone's axis with radius r, the silhouette generators
    touch the surface at ``X +- r w`` with ``w`` perpendicular to both the
    axis and the viewing ray (exact for a cylinder, a close approximation
    for the mildly tapered cones).  Returns pixels (K, P, 2) and outward unit
    normals (K, P, 2), P = n_cones * 2 * n.
    """
    a, b, ra, rb = model.cone_axes(poses)  # (K, C, 3)
    t = (np.arange(n) + 0.5) / n  # avoid the joints, where cones overlap
    X = a[:, :, None, :] + t[None, None, :, None] * (b - a)[:, :, None, :]  # (K, C, n, 3)
    r = radius_scale * (ra[:, None] + t[None, :] * (rb - ra)[:, None])[None, :, :, None]  # (1, C, n, 1)
    axis = _unit(b - a)[:, :, None, :]
    view = X - cam.centre
    w = _unit(np.cross(np.broadcast_to(axis, X.shape), view))
    side = np.stack([X + r * w, X - r * w], axis=3)  # (K, C, n, 2, 3)
    uv = cam.project(side)
    centre_uv = cam.project(X)[:, :, :, None, :]
    normal = _unit(uv - centre_uv)
    K = poses.shape[0]
    return uv.reshape(K, -1, 2), normal.reshape(K, -1, 2)


def _sample(img: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Bilinear grey values at float pixel positions (..., 2); outside the image gives NaN."""
    shape = xy.shape[:-1]
    flat = xy.reshape(-1, 2).astype(np.float32)
    vals = cv2.remap(img, flat[:, 0:1], flat[:, 1:2], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)
    return vals.reshape(shape)


def edge_offsets(img: np.ndarray, uv: np.ndarray, normal: np.ndarray, search_px: float, window: int,
                 min_contrast: float, appearance: Optional[tuple[float, float]] = None) -> tuple[np.ndarray, np.ndarray]:
    """Per contour point, the offset along the normal that best separates the two sides' grey statistics.

    The profile is sampled at integer offsets in ``[-search - window, search + window]``;
    for each candidate offset ``d`` the inside window ``(d - window, d]`` and the
    outside window ``(d, d + window]`` give means and variances, and the local
    Fisher criterion ``(m_in - m_out)^2 / (v_in + v_out + 1)`` is maximised.
    With the limb's grey-value ``appearance`` (mean, std) the criterion is
    weighted by how much the inside window looks like the limb and the
    outside window does not, so shading edges inside the limb (a highlight)
    are not taken for its outline.
    Returns offsets (P,) in pixels (positive: the edge lies outside the model)
    and the contrast ``|m_in - m_out|`` there (P,), NaN/0 where no edge is found.
    """
    R = int(math.ceil(search_px))
    k = np.arange(-R - window + 1, R + window + 1)  # sample offsets
    prof = _sample(img, uv[:, None, :] + k[None, :, None] * normal[:, None, :])  # (P, S)
    valid_pt = np.all(np.isfinite(prof), axis=1)
    prof = np.where(np.isfinite(prof), prof, 0.0)
    c1 = np.concatenate([np.zeros((len(prof), 1)), np.cumsum(prof, axis=1)], axis=1)
    c2 = np.concatenate([np.zeros((len(prof), 1)), np.cumsum(prof * prof, axis=1)], axis=1)
    # candidate d = k[j] for j with full windows on both sides
    j = np.arange(window - 1, len(k) - window)
    d = k[j]
    keep = np.abs(d) <= R
    j, d = j[keep], d[keep]
    s_in = c1[:, j + 1] - c1[:, j + 1 - window]
    q_in = c2[:, j + 1] - c2[:, j + 1 - window]
    s_out = c1[:, j + 1 + window] - c1[:, j + 1]
    q_out = c2[:, j + 1 + window] - c2[:, j + 1]
    m_in, m_out = s_in / window, s_out / window
    v_in = np.maximum(q_in / window - m_in**2, 0.0)
    v_out = np.maximum(q_out / window - m_out**2, 0.0)
    fisher = (m_in - m_out) ** 2 / (v_in + v_out + 1.0)
    if appearance is not None:
        mu, sd = appearance
        like_in = np.exp(-0.5 * ((m_in - mu) / (2.0 * sd)) ** 2)
        like_out = np.exp(-0.5 * ((m_out - mu) / sd) ** 2)
        fisher = fisher * like_in * (1.0 - like_out)
    best = np.argmax(fisher, axis=1)
    rows = np.arange(len(prof))
    contrast = np.abs(m_in - m_out)[rows, best]
    off = d[best].astype(float)
    ok = valid_pt & (contrast >= min_contrast)
    return np.where(ok, off, np.nan), np.where(ok, contrast, 0.0)


def separation_score(img: np.ndarray, uv: np.ndarray, normal: np.ndarray, window: int) -> float:
    """How well the contour separates the grey statistics right at the contour: mean local Fisher criterion."""
    k = np.arange(-window + 1, window + 1)
    prof = _sample(img, uv[:, None, :] + k[None, :, None] * normal[:, None, :])
    ok = np.all(np.isfinite(prof), axis=1)
    if not ok.any():
        return 0.0
    prof = prof[ok]
    inside, outside = prof[:, :window], prof[:, window:]
    f = (inside.mean(1) - outside.mean(1)) ** 2 / (inside.var(1) + outside.var(1) + 1.0)
    return float(np.mean(f)) * ok.mean()


class LimbFitter:
    """Fits the limb model to a set of calibrated grey images (one frame) by robust Gauss-Newton."""

    def __init__(self, cameras: Sequence[Camera], model: LimbModel, config: Optional[LimbFitConfig] = None):
        self.cameras = list(cameras)
        self.model = model
        self.cfg = config or LimbFitConfig()
        self.appearance: list[Optional[tuple[float, float]]] = [None] * len(self.cameras)

    def learn_appearance(self, images: Sequence[np.ndarray], pose: np.ndarray, rate: float = 1.0) -> None:
        """Grey-value mean and spread of the limb in every view, sampled inside the projected model."""
        for i, (img, cam) in enumerate(zip(images, self.cameras)):
            pts = []
            for scale in (0.0, 0.4, 0.75):
                uv, _ = contour_points(self.model, pose[None], cam, self.cfg.points_per_cone, radius_scale=scale)
                pts.append(uv[0])
            v = _sample(img, np.concatenate(pts))
            v = v[np.isfinite(v)]
            if len(v) < 10:
                continue
            mu, sd = float(np.median(v)), float(max(1.4826 * np.median(np.abs(v - np.median(v))), 6.0))
            old = self.appearance[i]
            self.appearance[i] = (mu, sd) if old is None else ((1 - rate) * old[0] + rate * mu, (1 - rate) * old[1] + rate * sd)

    def _all_contours(self, poses: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        return [contour_points(self.model, poses, cam, self.cfg.points_per_cone) for cam in self.cameras]

    def score(self, images: Sequence[np.ndarray], pose: np.ndarray) -> float:
        """Separation of the grey statistics along the pose's projected contour, averaged over the views."""
        cs = self._all_contours(pose[None])
        return float(np.mean([separation_score(img, uv[0], n[0], self.cfg.window_px) for img, (uv, n) in zip(images, cs)]))

    def fit(self, images: Sequence[np.ndarray], start: np.ndarray, prior: Optional[np.ndarray] = None) -> np.ndarray:
        """Refine the pose (3, 3) [E, W, H] from ``start``; ``prior`` (3, 3) is the predicted pose."""
        cfg = self.cfg
        pose = np.asarray(start, dtype=float).copy()
        prior = pose.copy() if prior is None else np.asarray(prior, dtype=float)
        h = 1e-3
        for search in cfg.search_px:
            theta = pose.reshape(9)
            perturbed = np.repeat(theta[None], 10, axis=0)
            perturbed[1:] += np.eye(9) * h
            poses = perturbed.reshape(10, 3, 3)
            rows, res, wts = [], [], []
            for img, app, (uv, nrm) in zip(images, self.appearance, self._all_contours(poses)):
                off, contrast = edge_offsets(img, uv[0], nrm[0], search, cfg.window_px, cfg.min_contrast, app)
                ok = np.isfinite(off)
                if not ok.any():
                    continue
                # d(normal displacement)/d(theta): numerically, with the base normals
                du = np.einsum("kpi,pi->kp", uv[1:] - uv[0][None], nrm[0]) / h  # (9, P)
                rows.append(du.T[ok])
                res.append(off[ok])
                a = np.abs(off[ok])
                huber = np.where(a <= cfg.huber_px, 1.0, cfg.huber_px / np.maximum(a, 1e-9))
                wts.append(huber * np.minimum(contrast[ok] / 20.0, 1.0))
            if not rows:
                break
            J = np.concatenate(rows)
            r = np.concatenate(res)
            w = np.concatenate(wts)
            A = (J * w[:, None]).T @ J
            g = (J * w[:, None]).T @ r
            # soft constraints: segment lengths, and a weak prior towards the prediction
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


@dataclass
class _Hypothesis:
    pose: np.ndarray
    velocity: np.ndarray
    score: float = 0.0
    behind: int = 0


@dataclass
class LimbTracker:
    """Two-hypothesis tracking of the limb with a winner-takes-all choice per frame (Hahn et al. 2)."""

    cameras: Sequence[Camera]
    model: LimbModel
    start: np.ndarray
    config: LimbFitConfig = field(default_factory=LimbFitConfig)

    def __post_init__(self) -> None:
        self.fitter = LimbFitter(self.cameras, self.model, self.config)
        p = np.asarray(self.start, dtype=float)
        # hypothesis 0: constant velocity; hypothesis 1: constant position
        self.hyps = [_Hypothesis(p.copy(), np.zeros((3, 3))), _Hypothesis(p.copy(), np.zeros((3, 3)))]
        self.winner = 0

    def _plausible(self, pose: np.ndarray, last: np.ndarray) -> bool:
        """A fitted pose is kept only if it moved at most ``max_jump_m`` and kept its segment lengths."""
        if not np.all(np.isfinite(pose)):
            return False
        if float(np.max(np.linalg.norm(pose - last, axis=1))) > self.config.max_jump_m:
            return False
        lf = float(np.linalg.norm(pose[1] - pose[0]))
        lh = float(np.linalg.norm(pose[2] - pose[1]))
        return abs(lf / self.model.forearm_length - 1) < 0.2 and abs(lh / self.model.hand_length - 1) < 0.3

    def step(self, images: Sequence[np.ndarray]) -> np.ndarray:
        """Fit both hypotheses to the next frame's grey images; returns the winner's pose (3, 3)."""
        cfg = self.config
        for k, hyp in enumerate(self.hyps):
            pred = hyp.pose + (hyp.velocity if k == 0 else 0.0)
            new = self.fitter.fit(images, pred, pred)
            if not self._plausible(new, hyp.pose):
                new = hyp.pose.copy()  # a diverged fit: hold the last pose, the other hypothesis may carry on
            hyp.velocity = new - hyp.pose
            hyp.pose = new
            hyp.score = self.fitter.score(images, new)
        scores = [h.score for h in self.hyps]
        self.winner = int(np.argmax(scores))
        win = self.hyps[self.winner]
        for k, hyp in enumerate(self.hyps):
            if k == self.winner:
                hyp.behind = 0
                continue
            far = float(np.max(np.linalg.norm(hyp.pose - win.pose, axis=1)))
            hyp.behind = hyp.behind + 1 if (hyp.score < cfg.reseed_ratio * win.score or far > 0.08) else 0
            if hyp.behind >= cfg.reseed_frames:
                hyp.pose, hyp.velocity, hyp.behind = win.pose.copy(), win.velocity.copy(), 0
        return win.pose.copy()


def grey_views(frames: Sequence[np.ndarray], sigma: float) -> list[np.ndarray]:
    """Float32 grey images, lightly blurred so the contour's edge search sees a smooth profile."""
    out = []
    for f in frames:
        g = cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) if f.ndim == 3 else f
        g = g.astype(np.float32)
        if sigma > 0:
            g = cv2.GaussianBlur(g, (0, 0), sigma)
        out.append(g)
    return out


def _blob_axis_ends(labels: np.ndarray, blob) -> tuple[np.ndarray, np.ndarray]:
    x0, y0, w, h = blob.bbox
    ys, xs = np.nonzero(labels[y0:y0 + h, x0:x0 + w] == blob.label)
    pts = np.stack([xs + x0, ys + y0], 1).astype(float)
    c = pts.mean(0)
    d = pts - c
    vals, vecs = np.linalg.eigh(d.T @ d / len(pts))
    s = d @ vecs[:, 1]
    return pts[s >= np.percentile(s, 98)].mean(0), pts[s <= np.percentile(s, 2)].mean(0)


#: elbow-to-fingertip length of a human hand-forearm limb, for picking the limb's blobs (metres)
LIMB_LENGTH_RANGE = (0.25, 0.75)


def _limb_ends(frames: Sequence[np.ndarray], cameras: Sequence[Camera], min_area: int = 80,
               max_area_frac: float = 0.05, max_reproj_px: float = 8.0) -> Optional[np.ndarray]:
    """The limb's two 3D end points (2, 3) from the skin blobs of all views (None if not found).

    Every combination of one blob per view is tried; the ends of each blob's
    principal axis are triangulated (both end orderings per view); among the
    combinations whose 3D length is that of a forearm with hand
    (:data:`LIMB_LENGTH_RANGE`) the one with the smallest reprojection error wins.
    """
    per_view = []
    for f in frames:
        mask = clean_mask(AdaptiveSkinModel().mask(f))
        labels, blobs = find_blobs(mask, min_area)
        blobs = [b for b in blobs if b.area <= max_area_frac * mask.size][:6]
        per_view.append([(_blob_axis_ends(labels, b), b.area) for b in blobs])
    if any(not v for v in per_view):
        return None
    best = None
    import itertools

    for combo in itertools.product(*per_view):
        for flips in itertools.product((False, True), repeat=len(combo) - 1):
            ends_a, ends_b = [], []
            for i, ((e0, e1), _) in enumerate(combo):
                flip = i > 0 and flips[i - 1]
                ends_a.append(e1 if flip else e0)
                ends_b.append(e0 if flip else e1)
            A = triangulate(list(cameras), np.array(ends_a))
            B = triangulate(list(cameras), np.array(ends_b))
            if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
                continue
            if min(float(cam.depth(X)) for cam in cameras for X in (A, B)) < 0.5:
                continue  # in front of every camera, not in the rig itself
            err = 0.0
            for cam, ua, ub in zip(cameras, ends_a, ends_b):
                err += float(np.linalg.norm(cam.project(A) - ua) + np.linalg.norm(cam.project(B) - ub))
            err /= 2 * len(cameras)
            length = float(np.linalg.norm(A - B))
            if not LIMB_LENGTH_RANGE[0] <= length <= LIMB_LENGTH_RANGE[1] or err > max_reproj_px:
                continue
            if best is None or err < best[0]:
                best = (err, np.stack([A, B]))
    return None if best is None else best[1]


def initial_pose(frame_source: Callable[[int], Sequence[np.ndarray]], cameras: Sequence[Camera], n_frames: int,
                 config: Optional[LimbFitConfig] = None, sites: Optional[np.ndarray] = None) -> tuple[np.ndarray, LimbModel]:
    """Coarse pose (3, 3) [E, W, H] and model lengths at the first frame (Hahn et al. 2: coarse initialisation).

    The limb's two ends are triangulated from the skin blobs of the first
    frames; the end that moves more is the hand's (the hand moves more than
    the elbow), or, when both move alike, the one nearer a working site.
    """
    cfg = config or LimbFitConfig()
    tracks = []
    for f in range(min(cfg.init_frames, n_frames)):
        ends = _limb_ends(frame_source(f), cameras)
        if ends is not None:
            if tracks and np.linalg.norm(ends[0] - tracks[-1][1]) + np.linalg.norm(ends[1] - tracks[-1][0]) < \
                    np.linalg.norm(ends[0] - tracks[-1][0]) + np.linalg.norm(ends[1] - tracks[-1][1]):
                ends = ends[::-1]
            tracks.append(ends)
    if not tracks:
        raise ValueError("no skin-coloured limb found in the first frames of the views for the coarse initialisation")
    first = tracks[0]
    if len(tracks) > 1:
        motion = np.sum([np.linalg.norm(tracks[i] - tracks[i - 1], axis=1) for i in range(1, len(tracks))], axis=0)
    else:
        motion = np.zeros(2)
    tip_idx = int(np.argmax(motion))
    if sites is not None and len(sites) and (len(tracks) < 2 or max(motion) < 1.3 * min(motion) + 0.005):
        dist = [float(np.min(np.linalg.norm(np.asarray(sites) - e, axis=1))) for e in first]
        tip_idx = int(np.argmin(dist))
    tip, elbow = first[tip_idx], first[1 - tip_idx]
    total = float(np.linalg.norm(tip - elbow))
    u = (tip - elbow) / max(total, 1e-9)
    forearm = INIT_FOREARM_SHARE * total
    hand_len = INIT_HAND_RATIO * forearm
    wrist = elbow + forearm * u
    hand = wrist + hand_len * u
    return np.stack([elbow, wrist, hand]), LimbModel(forearm, hand_len)


def refine_initial_pose(images: Sequence[np.ndarray], cameras: Sequence[Camera], start: np.ndarray, model: LimbModel,
                        config: LimbFitConfig) -> tuple[np.ndarray, LimbModel, list]:
    """Fit the coarse start on the first frame, lengths free, from a few scaled/shifted variants; keep the best.

    The blob ends the coarse pose comes from sit inside the true ends (a thin
    finger tip, the sleeve over the elbow), so variants with a longer limb and
    shifted along its axis are tried; the one whose fitted contour separates
    the image statistics best wins.
    """
    loose = LimbFitConfig(**{**config.__dict__, "length_sigma_m": 0.01, "motion_sigma_m": 0.3,
                             "search_px": (20.0, 16.0, 12.0, 9.0, 7.0, 5.0, 4.0, 3.0, 3.0)})
    E, W, H = start
    u = _unit(H - E)
    best = None
    for scale in INIT_SCALES:
        for shift in INIT_SHIFTS_M:
            e = E + shift * u - 0.5 * (scale - 1.0) * model.forearm_length * u
            w = e + scale * model.forearm_length * u
            h = w + scale * model.hand_length * u
            m = LimbModel(scale * model.forearm_length, scale * model.hand_length)
            fitter = LimbFitter(cameras, m, loose)
            cand = np.stack([e, w, h])
            fitter.learn_appearance(images, cand)
            pose = fitter.fit(images, cand, cand)
            fitter.learn_appearance(images, pose)
            pose = fitter.fit(images, pose, pose)
            score = fitter.score(images, pose)
            if best is None or score > best[0]:
                best = (score, pose, fitter.appearance)
    _, pose, appearance = best
    model = LimbModel(float(np.linalg.norm(pose[1] - pose[0])), float(np.linalg.norm(pose[2] - pose[1])))
    return pose, model, appearance


def track_limb(frame_source: Callable[[int], Sequence[np.ndarray]], cameras: Sequence[Camera], n_frames: int, *,
               config: Optional[LimbFitConfig] = None, sites: Optional[np.ndarray] = None,
               progress: Optional[Callable[[int], None]] = None) -> np.ndarray:
    """Elbow, wrist, hand (n_frames, 3, 3) in world metres for a sequence of calibrated multi-view frames.

    ``frame_source(f)`` returns the BGR frames of all views at frame ``f``.
    """
    cfg = config or LimbFitConfig()
    start, model = initial_pose(frame_source, cameras, n_frames, cfg, sites)
    images = grey_views(frame_source(0), cfg.blur_sigma)
    pose, model, appearance = refine_initial_pose(images, cameras, start, model, cfg)
    tracker = LimbTracker(cameras, model, pose, cfg)
    tracker.fitter.appearance = appearance
    out = np.full((n_frames, 3, 3), np.nan)
    for f in range(n_frames):
        images = images if f == 0 else grey_views(frame_source(f), cfg.blur_sigma)
        out[f] = tracker.step(images)
        if progress is not None:
            progress(1)
    return out
