"""Adaptive skin-colour segmentation (Li et al. II-A, after Fritsch [1]).

The skin model is a Gaussian in normalised rg chromaticity,
``r = R / (R+G+B)``, ``g = G / (R+G+B)``: a global change of brightness (a
cloud, a lamp dimming, shading on the hand) scales R, G, B alike and leaves
(r, g) unchanged, and skin tones, which differ mostly in brightness, share
one model.  A pixel is skin when

- its Mahalanobis distance to the skin Gaussian is below ``max_mahalanobis``,
- it is more likely under the skin Gaussian than under the background
  chromaticity histogram (a two-class Bayes decision, so a wooden table that
  is almost skin-coloured stays background), and
- it is neither too dark nor saturated (no reliable chromaticity there).

The model adapts: :meth:`AdaptiveSkinModel.adapt` blends in the statistics of
the tracked hand's pixels (exponential forgetting) and
:meth:`AdaptiveSkinModel.adapt_background` those of the pixels away from the
hand, so the decision follows colour drift of the light and the actual person;
an anchor bounds how far the skin mean may wander from where it was learnt.

Speed: the whole decision is folded into one 64x64x64 lookup table over
quantised B, G, R, applied with ``cv2.calcBackProject`` straight on the
camera frame (no per-pixel arithmetic in Python); the table is rebuilt only
when the model has moved noticeably.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import cv2
import numpy as np

#: quantisation of the BGR lookup table (levels per channel)
LUT_LEVELS = 64
_STEP = 256 // LUT_LEVELS
#: resolution of the background chromaticity histogram over r, g in [0, 1]
BG_LEVELS = 64


def _bin_centres() -> np.ndarray:
    """(LUT_LEVELS**3, 3) float B, G, R at the centres of the lookup-table bins (B-major)."""
    c = np.arange(LUT_LEVELS) * _STEP + _STEP / 2.0
    B, G, R = np.meshgrid(c, c, c, indexing="ij")
    return np.stack([B.ravel(), G.ravel(), R.ravel()], axis=1)


def rg_chromaticity(bgr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) BGR (any numeric type) -> ((n, 2) float (r, g), (n,) intensity sum R+G+B)."""
    bgr = np.asarray(bgr, dtype=np.float64).reshape(-1, 3)
    total = bgr.sum(axis=1)
    safe = np.maximum(total, 1.0)
    return np.stack([bgr[:, 2] / safe, bgr[:, 1] / safe], axis=1), total


_BIN_BGR = _bin_centres()
_BIN_RG, _BIN_SUM = rg_chromaticity(_BIN_BGR)
_BIN_RG32 = _BIN_RG.astype(np.float32)
_BIN_SAT = np.hypot(_BIN_RG[:, 0] - 1 / 3, _BIN_RG[:, 1] - 1 / 3)
_BIN_BG_CELL = (np.clip((_BIN_RG[:, 0] * BG_LEVELS).astype(int), 0, BG_LEVELS - 1) * BG_LEVELS
                + np.clip((_BIN_RG[:, 1] * BG_LEVELS).astype(int), 0, BG_LEVELS - 1))

@lru_cache(maxsize=8)
def _usable_bins(lo: int, hi: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lookup-table bins with a reliable chromaticity (intensity within [lo, hi], not grey): indices, their
    (r, g) and their r alone (contiguous, for searchsorted), ordered by r (the bins of an r interval are one slice)."""
    idx = np.nonzero((_BIN_SUM >= lo) & (_BIN_SUM <= hi) & (_BIN_SAT >= MIN_SATURATION))[0]
    idx = idx[np.argsort(_BIN_RG32[idx, 0], kind="stable")]
    return idx, np.ascontiguousarray(_BIN_RG32[idx]), np.ascontiguousarray(_BIN_RG32[idx, 0])


#: A generic skin prior in (r, g): the skin locus of many skin tones under
#: indoor light (r about 0.38..0.52, g about 0.28..0.35); wide on purpose, the
#: model narrows onto the actual hand once it adapts.
PRIOR_MEAN = np.array([0.44, 0.31])
PRIOR_COV = np.diag([0.035**2, 0.018**2])
#: skin is never grey: minimum distance of (r, g) from the neutral point (1/3, 1/3)
MIN_SATURATION = 0.04


def to_chroma(bgr_pixels: np.ndarray) -> np.ndarray:
    """BGR pixels (n, 3) -> (n, 2) float normalised (r, g)."""
    return rg_chromaticity(bgr_pixels)[0]


def inverse_2x2(S: np.ndarray) -> np.ndarray:
    """Inverse of a 2x2 matrix in closed form (numpy.linalg.inv where it is singular, to raise as it does):
    numpy.linalg's per-call cost dominates at this size, and the trackers invert one per frame."""
    a, b, c, d = float(S[0, 0]), float(S[0, 1]), float(S[1, 0]), float(S[1, 1])
    det = a * d - b * c
    if det == 0.0 or not math.isfinite(det):
        return np.linalg.inv(S)
    return np.array([[d / det, -b / det], [-c / det, a / det]])


def symmetric_eigen_2x2(a: float, b: float, c: float) -> tuple[float, float, np.ndarray]:
    """Eigenvalues (ascending) of the symmetric matrix [[a, b], [b, c]] and the unit eigenvector of the larger,
    in closed form, the vector signed as LAPACK's ``numpy.linalg.eigh`` signs it (y > 0 where a <= c, x < 0
    otherwise), so a blob's principal axis points the same way as before."""
    half, root = 0.5 * (a + c), math.hypot(0.5 * (a - c), b)
    small, large = half - root, half + root
    if b == 0.0:
        return (c, a, np.array([1.0, 0.0])) if a > c else (a, c, np.array([0.0, 1.0]))
    v = np.array([b, large - a]) if a <= c else np.array([c - large, -b])  # the better-conditioned form
    v /= math.hypot(v[0], v[1])
    return small, large, v


@dataclass
class AdaptiveSkinModel:
    """Gaussian skin model in normalised (r, g) with a background histogram, both adapted online.

    Attributes:
        mean: (2,) skin chromaticity mean (r, g).
        cov: (2, 2) skin chromaticity covariance.
        max_mahalanobis: skin if the Mahalanobis distance to ``mean`` is at most this.
        min_std, max_std: limits of the skin Gaussian's spread per axis, so adaptation
            can neither collapse onto a few pixels nor swallow the background.
        learning_rate: weight of a new hand observation in :meth:`adapt` (exponential forgetting).
        intensity_range: pixels whose R+G+B is outside [lo, hi] are never skin (no reliable chromaticity).
        background_hist: (64, 64) (r, g) histogram of non-hand pixels (probability), or None.
        background_weight: prior ratio P(background)/P(skin) in the Bayes decision.
        rebuild_interval: once anchored, the lookup table is rebuilt at most every this many frames.
        anchor: chroma mean the model was bootstrapped to (set by the tracker), or None;
            adaptation keeps ``mean`` within ``max_drift`` (r, g units) of it, so a track that
            slips onto a skin-like object cannot drag the model away from the person's skin.
    """

    mean: np.ndarray = field(default_factory=lambda: PRIOR_MEAN.copy())
    cov: np.ndarray = field(default_factory=lambda: PRIOR_COV.copy())
    max_mahalanobis: float = 3.5
    min_std: float = 0.005
    max_std: float = 0.05
    learning_rate: float = 0.15
    intensity_range: tuple[int, int] = (90, 720)
    background_hist: np.ndarray | None = None
    background_weight: float = 1.0
    background_learning_rate: float = 0.2
    anchor: np.ndarray | None = None
    max_drift: float = 0.025
    _lut: np.ndarray | None = field(default=None, repr=False)
    _lut_mean: np.ndarray | None = field(default=None, repr=False)
    _lut_cov: np.ndarray | None = field(default=None, repr=False)
    _bg_dirty: bool = field(default=True, repr=False)
    _calls_since_build: int = field(default=0, repr=False)
    rebuild_interval: int = 30

    def __post_init__(self) -> None:
        self.mean = np.asarray(self.mean, dtype=float).reshape(2)
        self.cov = np.asarray(self.cov, dtype=float).reshape(2, 2)
        if not self.max_mahalanobis > 0:
            raise ValueError(f"max_mahalanobis must be positive, got {self.max_mahalanobis}")
        if not 0 < self.learning_rate <= 1:
            raise ValueError(f"learning_rate must be in (0, 1], got {self.learning_rate}")
        if not 0 < self.min_std <= self.max_std:
            raise ValueError(f"need 0 < min_std <= max_std, got {self.min_std}, {self.max_std}")
        self.cov = self._clamped(self.cov)

    # -- model --------------------------------------------------------------

    def _clamped(self, cov: np.ndarray) -> np.ndarray:
        """``cov`` (symmetrised) with its eigenvalues clipped to [min_std^2, max_std^2]."""
        a, b, c = float(cov[0, 0]), 0.5 * float(cov[0, 1] + cov[1, 0]), float(cov[1, 1])
        lo, hi = self.min_std**2, self.max_std**2
        l1, l2, v2 = symmetric_eigen_2x2(a, b, c)
        if lo <= l1 and l2 <= hi:
            return np.array([[a, b], [b, c]])
        v1 = np.array([-v2[1], v2[0]])
        l1, l2 = min(max(l1, lo), hi), min(max(l2, lo), hi)
        return l1 * np.outer(v1, v1) + l2 * np.outer(v2, v2)

    def mahalanobis2(self, chroma: np.ndarray) -> np.ndarray:
        """Squared Mahalanobis distance of (n, 2) chroma values to the skin Gaussian."""
        d = np.asarray(chroma, dtype=float).reshape(-1, 2) - self.mean
        (a, b), (_, c) = self.cov
        det = a * c - b * b
        dx, dy = d[:, 0], d[:, 1]
        return (c * dx * dx - 2.0 * b * dx * dy + a * dy * dy) / det

    def adapt(self, bgr_pixels: np.ndarray, min_pixels: int = 20, rate: float | None = None) -> bool:
        """Blend the chroma statistics of the tracked hand's pixels into the model.

        ``mean <- (1-a) mean + a mean_obs``, ``cov <- (1-a) cov + a cov_obs`` with
        ``a = learning_rate`` (or ``rate``); outliers (beyond 2x the skin gate) are left out first,
        so background pixels inside the hand's blob do not drag the model away.
        Returns False (no change) when fewer than ``min_pixels`` pixels qualify.
        """
        chroma = to_chroma(bgr_pixels)
        if chroma.shape[0] < min_pixels:
            return False
        keep = self.mahalanobis2(chroma) <= (2.0 * self.max_mahalanobis) ** 2
        chroma = chroma[keep]
        if chroma.shape[0] < min_pixels:
            return False
        a = self.learning_rate if rate is None else float(rate)
        m_obs = chroma.mean(axis=0)
        dev = chroma - m_obs
        c_obs = dev.T @ dev / max(len(dev) - 1, 1)  # np.cov's estimate (ddof 1), without its overhead
        mean = (1 - a) * self.mean + a * m_obs
        if self.anchor is not None:
            off = mean - self.anchor
            n = float(np.linalg.norm(off))
            if n > self.max_drift:
                mean = self.anchor + off * (self.max_drift / n)
        self.mean = mean
        self.cov = self._clamped((1 - a) * self.cov + a * c_obs)
        return True

    def colour_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """The skin Gaussian and its anchor, to return to with :meth:`restore_colour`."""
        return self.mean.copy(), self.cov.copy(), None if self.anchor is None else self.anchor.copy()

    def restore_colour(self, state: tuple[np.ndarray, np.ndarray, np.ndarray | None]) -> None:
        """Return to a :meth:`colour_state` (the background histogram is kept); the lookup table is rebuilt."""
        mean, cov, anchor = state
        self.mean, self.cov = mean.copy(), cov.copy()
        self.anchor = None if anchor is None else anchor.copy()
        self._lut = None

    def adapt_background(self, bgr_image: np.ndarray, exclude_mask: np.ndarray | None = None, stride: int = 2) -> None:
        """Blend the (r, g) histogram of the pixels outside ``exclude_mask`` (the hand) into the background model."""
        img = bgr_image[::stride, ::stride].reshape(-1, 3)
        if exclude_mask is not None:
            img = img[exclude_mask[::stride, ::stride].reshape(-1) == 0]
        if len(img) == 0:
            return
        rg, _ = rg_chromaticity(img)
        h, _, _ = np.histogram2d(rg[:, 0], rg[:, 1], bins=BG_LEVELS, range=[[0, 1], [0, 1]])
        h /= h.sum()
        if self.background_hist is None:
            self.background_hist = h
        else:
            a = self.background_learning_rate
            self.background_hist = (1 - a) * self.background_hist + a * h
        self._bg_dirty = True

    # -- decision -------------------------------------------------------------

    def lookup_table(self) -> np.ndarray:
        """The skin decision as a (64, 64, 64) float32 table over quantised B, G, R (255 = skin), as a cv2.Mat."""
        self._calls_since_build += 1
        if self._lut is not None and self.anchor is not None and self._calls_since_build < self.rebuild_interval:
            return self._lut  # settled model: small moves wait for the next rebuild slot
        moved = (
            self._lut is None
            or self._bg_dirty
            or np.any(np.abs(self._lut_mean - self.mean) > 0.15 * np.sqrt(np.diag(self.cov)))
            or not np.allclose(self._lut_cov, self.cov, rtol=0.15)
        )
        if moved:
            self._lut = self._build_lut()
            self._calls_since_build = 0
            self._lut_mean = self.mean.copy()
            self._lut_cov = self.cov.copy()
            self._bg_dirty = False
        return self._lut

    def _build_lut(self) -> np.ndarray:
        usable, rg, r_sorted = _usable_bins(*self.intensity_range)
        inv = np.linalg.inv(self.cov)
        # only bins whose r can be inside the gate: |r - mean_r| <= max_mahalanobis * std_r bounds the ellipse
        reach = self.max_mahalanobis * math.sqrt(max(float(self.cov[0, 0]), 0.0)) * 1.001 + 1e-6
        lo, hi = r_sorted.searchsorted([self.mean[0] - reach, self.mean[0] + reach])
        usable, rg = usable[lo:hi], rg[lo:hi]
        dx = rg[:, 0] - np.float32(self.mean[0])
        dy = rg[:, 1] - np.float32(self.mean[1])
        d2 = np.float32(inv[0, 0]) * dx * dx + np.float32(2.0 * inv[0, 1]) * dx * dy + np.float32(inv[1, 1]) * dy * dy
        inside = d2 <= self.max_mahalanobis**2
        cand, d2 = usable[inside], d2[inside]
        if self.background_hist is not None:
            # two-class Bayes decision: skin density (Gaussian, per histogram cell) vs background histogram
            cell = 1.0 / BG_LEVELS
            det = np.linalg.det(self.cov)
            p_skin = np.exp(-0.5 * d2) / (2 * np.pi * np.sqrt(det)) * cell * cell
            p_bg = self.background_hist.reshape(-1)[_BIN_BG_CELL[cand]]
            cand = cand[p_skin > self.background_weight * p_bg]
        table = np.zeros(LUT_LEVELS**3, np.float32)
        table[cand] = 255.0
        # wrap_channels=False: a 3-D numpy array is otherwise taken as a 2-D Mat with 64 channels
        return cv2.Mat(table.reshape(LUT_LEVELS, LUT_LEVELS, LUT_LEVELS), wrap_channels=False)

    def mask(self, bgr_image: np.ndarray) -> np.ndarray:
        """Binary skin mask (uint8 0/255) of a BGR image."""
        if bgr_image.ndim != 3 or bgr_image.shape[2] != 3 or bgr_image.dtype != np.uint8:
            raise ValueError(f"skin segmentation needs a BGR uint8 image, got shape {bgr_image.shape} dtype {bgr_image.dtype}")
        return cv2.calcBackProject([bgr_image], [0, 1, 2], self.lookup_table(), [0, 256, 0, 256, 0, 256], 1)


@dataclass
class Blob:
    """One connected component of the cleaned skin mask."""

    label: int
    area: int
    bbox: tuple[int, int, int, int]  # x, y, w, h
    centroid: np.ndarray  # (2,) pixels


def clean_mask(mask: np.ndarray, open_size: int = 3, close_size: int = 5) -> np.ndarray:
    """Morphological opening (drops speckle noise) then closing (fills small holes)."""
    out = mask
    if open_size > 1:
        out = cv2.morphologyEx(out, cv2.MORPH_OPEN, _kernel(cv2.MORPH_RECT, open_size))
    if close_size > 1:
        out = cv2.morphologyEx(out, cv2.MORPH_CLOSE, _kernel(cv2.MORPH_ELLIPSE, close_size))
    return out


@lru_cache(maxsize=16)
def _kernel(shape: int, size: int) -> np.ndarray:
    return cv2.getStructuringElement(shape, (size, size))


def find_blobs(mask: np.ndarray, min_area: int) -> tuple[np.ndarray, list[Blob]]:
    """Connected components (8-connected) of at least ``min_area`` pixels: (label image, blobs by area, largest first)."""
    n, labels, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8, ltype=cv2.CV_32S)
    big = np.flatnonzero(stats[1:, cv2.CC_STAT_AREA] >= min_area) + 1
    rows, centres = stats[big].tolist(), cents[big].astype(float)
    blobs = [Blob(int(i), r[cv2.CC_STAT_AREA], (r[0], r[1], r[2], r[3]), c) for i, r, c in zip(big, rows, centres)]
    blobs.sort(key=lambda b: -b.area)
    return labels, blobs


def median_scene(frames: list[np.ndarray], skin: "AdaptiveSkinModel | None" = None, min_share: float = 0.2) -> np.ndarray:
    """The static scene behind a video: per-pixel temporal median of sample frames.

    Each sample is first brought to the first sample's lighting by its
    per-channel gain (median ratio), so the median is not dragged by a
    brightness change.  Whatever moves (the hand) is at a pixel in a minority
    of the samples and drops out.  With ``skin``, a pixel that is not
    skin-coloured in at least ``min_share`` of the samples takes the median of
    those samples only: the forearm passes over the same table pixels near
    the body again and again, and must not become scene there.
    """
    if not frames:
        raise ValueError("median_scene needs at least one frame")
    if not 0 < min_share <= 1:
        raise ValueError(f"min_share must be in (0, 1], got {min_share}")
    ref = frames[0].astype(np.float32)
    s = 8
    ref_grid = ref[s // 2::s, s // 2::s].reshape(-1, 3)
    ok = ref_grid.min(axis=1) > 20.0
    stack = np.empty((len(frames),) + frames[0].shape, np.float32)
    for k, fr in enumerate(frames):
        f = fr.astype(np.float32)
        grid = f[s // 2::s, s // 2::s].reshape(-1, 3)
        gain = np.median(grid[ok] / ref_grid[ok], axis=0) if ok.sum() >= 30 else np.ones(3)
        stack[k] = f / gain.astype(np.float32)
    if skin is not None:
        free = np.stack([skin.mask(fr) == 0 for fr in frames])  # (n, H, W)
        # skin samples of pixels that are not skin often enough sort last and are not counted
        use = free.mean(axis=0) >= min_share
        keep = free | ~use[None]
        stack[~keep] = np.inf
        count = keep.sum(axis=0)  # (H, W) samples counted per pixel
        stack.sort(axis=0)
        mid = ((count - 1) // 2)[None, :, :, None]
        scene = np.take_along_axis(stack, np.broadcast_to(mid, (1,) + stack.shape[1:]), axis=0)[0]
        return scene.astype(np.float32)
    return np.median(stack, axis=0).astype(np.float32)


#: cv2.transform's matrix summing the B, G, R channels
_CHANNEL_SUM = np.ones((1, 3), np.float32)


@lru_cache(maxsize=16)
def _gain_bands(width: int, stride: int, bands: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool, np.ndarray]:
    """The sampled columns of :meth:`StaticSceneModel.observe`, the band edges (indices into them), the bands'
    widths, whether all are equal, and each band's mean column (the same for every frame of a size)."""
    cols = np.arange(stride // 2, width, stride)
    edges = np.linspace(0, len(cols), bands + 1).astype(int)
    widths = np.diff(edges)
    centres = np.array([cols[edges[k]:edges[k + 1]].mean() if edges[k + 1] > edges[k] else np.nan for k in range(bands)])
    return cols, edges, widths, bool(np.all(widths == widths[0])), centres


@lru_cache(maxsize=16)
def _interp_weights(width: int, centres: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Linear interpolation over the columns 0..width-1 between values at ``centres`` (held constant outside, as np.interp)."""
    c = np.asarray(centres, float)
    x = np.clip(np.arange(width, dtype=float), c[0], c[-1])
    hi = np.clip(np.searchsorted(c, x, side="right"), 1, max(len(c) - 1, 1))
    lo = hi - 1
    if len(c) == 1:
        return np.zeros(width, int), np.zeros(width, int), np.zeros((width, 1))
    w = (x - c[lo]) / np.maximum(c[hi] - c[lo], 1e-9)
    return lo, hi, w[:, None]


@dataclass
class StaticSceneModel:
    """Per-pixel model of the static scene, so still skin-coloured clutter is not taken for the hand.

    The scene is kept as a running mean image ``scene`` (BGR, float32) divided
    by the lighting gain of the frame it came from, so a brightness or tint
    change is compensated by the gain (``frame ~ gain * scene``) rather than
    read as foreground.  The gain is per channel and varies smoothly across the
    image's width (a light from one side): the median frame/scene ratio in
    ``gain_bands`` vertical bands, interpolated over the columns.  ``spread`` is
    each pixel's running mean absolute deviation (summed over B, G, R): sensor
    noise and compression artefacts are larger on textured, high-contrast
    surfaces.  A pixel is foreground when the sum over B, G, R of
    ``|frame - gain * scene|`` exceeds ``threshold + spread_factor * spread``.

    The model starts from ``initial`` (e.g. :func:`median_scene` of the video,
    which holds no hand) or, without it, from the first frame.  Every
    ``update_every`` frames, outside the ``claimed`` pixels (the tracked arm):
    background pixels follow the frame at ``rate``; foreground pixels that
    have stopped changing are absorbed at ``absorb_rate``, so whatever is not
    the tracked hand and stands still -- an object put down, a ghost where a
    hand rested in the first frame, a hand no longer tracked -- becomes scene
    within a few updates; the claimed pixels are left alone, so a pausing
    hand stays foreground.

    Attributes:
        scene: (H, W, 3) float32 gain-normalised scene, None before the first frame.
        spread: (H, W) float32 mean absolute deviation of the scene pixels.
        gain: (W, 3) per-column, per-channel gain of the current frame relative to ``scene``.
    """

    threshold: float = 12.0
    spread_factor: float = 2.5
    rate: float = 0.3
    absorb_rate: float = 0.6
    update_every: int = 6
    gain_stride: int = 8
    gain_bands: int = 8
    gain_every: int = 3
    initial_spread: float = 8.0
    initial: np.ndarray | None = field(default=None, repr=False)
    scene: np.ndarray | None = field(default=None, repr=False)
    spread: np.ndarray | None = field(default=None, repr=False)
    gain: np.ndarray | None = field(default=None, repr=False)
    _frames: int = field(default=0, repr=False)

    def __post_init__(self) -> None:
        if not self.threshold > 0:
            raise ValueError(f"threshold must be positive, got {self.threshold}")
        if not (0 < self.rate <= 1 and 0 <= self.absorb_rate <= 1):
            raise ValueError(f"rates must be in (0, 1], got rate={self.rate}, absorb_rate={self.absorb_rate}")
        if self.update_every < 1:
            raise ValueError(f"update_every must be at least 1, got {self.update_every}")

    @property
    def update_due(self) -> bool:
        """Whether :meth:`update` will change the model for the frame just observed."""
        return self.scene is not None and self._frames % self.update_every == 0

    def observe(self, frame: np.ndarray) -> None:
        """Estimate this frame's lighting gain against the scene (band medians on a grid); start the model first."""
        self._frames += 1
        H, W = frame.shape[:2]
        if self.scene is None:
            if self.initial is not None:
                if self.initial.shape != frame.shape:
                    raise ValueError(f"initial scene is {self.initial.shape}, frames are {frame.shape}")
                self.scene = self.initial.astype(np.float32).copy()
            else:
                self.scene = frame.astype(np.float32)
            self.spread = np.full((H, W), self.initial_spread, np.float32)
            self.gain = np.ones((W, 3), np.float32)
        elif (self._frames - 1) % self.gain_every != 0:
            return  # the light changes slowly: the gain is re-estimated every gain_every frames
        s = self.gain_stride
        f = frame[s // 2::s, s // 2::s].astype(np.float32)
        b = np.ascontiguousarray(self.scene[s // 2::s, s // 2::s])
        ratio = f / np.maximum(b, 1.0)
        ok = np.minimum(np.minimum(b[:, :, 0], b[:, :, 1]), b[:, :, 2]) > 20.0  # (a reduction over the short last axis is slow)
        cols, edges, width, equal, band_centres = _gain_bands(W, s, self.gain_bands)
        counts = np.add.reduceat(ok.sum(axis=0), edges[:-1]) if len(cols) else np.zeros(0, int)
        bands = np.nonzero(counts >= 20)[0]
        if not len(bands):
            return
        # per band and channel, the upper median of the valid ratios: invalid ones sort last
        if equal:
            r = np.where(ok[:, :, None], ratio, np.inf).reshape(ratio.shape[0], self.gain_bands, width[0], 3)
            r = np.sort(r.transpose(1, 0, 2, 3).reshape(self.gain_bands, -1, 3), axis=1)
            values = r[bands, counts[bands] // 2]
        else:
            values = np.array([np.partition(ratio[:, edges[k]:edges[k + 1]][ok[:, edges[k]:edges[k + 1]]], counts[k] // 2, axis=0)[counts[k] // 2]
                               for k in bands])
        lo, hi, w = _interp_weights(W, tuple(band_centres[bands].tolist()))
        self.gain = (values[lo] * (1.0 - w) + values[hi] * w).astype(np.float32)

    def _difference(self, frame: np.ndarray, x0: int, y0: int, gain: np.ndarray | None) -> np.ndarray:
        h, w = frame.shape[:2]
        ref = self.scene[y0:y0 + h, x0:x0 + w]
        if gain is not None:
            ref = ref * gain[x0:x0 + w][None, :, :]
        diff = cv2.absdiff(frame if frame.dtype == np.float32 else frame.astype(np.float32), ref)
        return cv2.transform(diff, _CHANNEL_SUM)

    def foreground(self, frame: np.ndarray, x0: int = 0, y0: int = 0, gain: np.ndarray | None = None) -> np.ndarray:
        """uint8 0/255 foreground mask of ``frame`` (a crop whose top-left pixel is (x0, y0) in the full frame).

        ``gain``: the (W, 3) lighting gain of that frame (default: the current frame's).
        """
        if self.scene is None:
            return np.full(frame.shape[:2], 255, np.uint8)
        g = self.gain if gain is None else gain
        h, w = frame.shape[:2]
        total = self._difference(frame, x0, y0, g)
        limit = self.threshold + self.spread_factor * self.spread[y0:y0 + h, x0:x0 + w]
        return cv2.compare(total, limit, cv2.CMP_GT)  # 255 where total > limit

    def update(self, frame: np.ndarray, claimed: np.ndarray | None = None, still: np.ndarray | None = None) -> None:
        """Blend ``frame`` into the scene except on ``claimed`` (full-frame uint8 mask of the tracked arm, or None).

        ``still``: full-frame uint8 mask of the pixels that have not changed for
        a while; only those are absorbed when foreground (something moving is
        never learnt as scene).  None: all foreground may be absorbed.
        """
        if not self.update_due:
            return
        norm = frame.astype(np.float32) / self.gain[None, :, :]
        total = self._difference(norm, 0, 0, None)
        fg = cv2.compare(total, self.threshold + self.spread_factor * self.spread, cv2.CMP_GT)
        free = np.full(fg.shape, 255, np.uint8) if claimed is None else cv2.bitwise_not(claimed)
        background = cv2.bitwise_and(cv2.bitwise_not(fg), free)
        cv2.accumulateWeighted(total, self.spread, self.rate, background)
        cv2.accumulateWeighted(norm, self.scene, self.rate, background)
        if self.absorb_rate > 0:
            absorb = cv2.bitwise_and(fg, free)
            if still is not None:
                absorb = cv2.bitwise_and(absorb, still)
            cv2.accumulateWeighted(norm, self.scene, self.absorb_rate, absorb)
