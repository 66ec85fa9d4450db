"""Adaptive skin-colour segmentation (Li et al. II-A, after Fritsch [1]).

The skin model is a Gaussian in the chroma plane (Cr, Cb) of YCrCb, which
separates colour from brightness so shading and different skin tones (which
differ mostly in luma) share one model.  A pixel is skin when

- its Mahalanobis distance to the skin Gaussian is below ``max_mahalanobis``,
- it is more likely under the skin Gaussian than under the background
  chroma histogram (a two-class Bayes decision, so a wooden table that is
  almost skin-coloured stays background), and
- its luma is neither too dark nor saturated (no reliable chroma there).

The model adapts: :meth:`AdaptiveSkinModel.adapt` blends in the chroma
statistics of the tracked hand's pixels (exponential forgetting), and
:meth:`AdaptiveSkinModel.adapt_background` those of the pixels away from the
hand, so the decision follows lighting drift and the actual person.

Speed: the whole decision is folded into one 32x32x32 lookup table over
quantised BGR, applied with ``cv2.calcBackProject`` straight on the camera
frame (no colour conversion per frame); the table is rebuilt only when the
model has moved.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

# quantisation of the BGR lookup table (levels per channel)
LUT_LEVELS = 32
_STEP = 256 // LUT_LEVELS


def _bgr_bin_centres() -> np.ndarray:
    """(LUT_LEVELS**3, 3) uint8 BGR colours at the centres of the lookup-table bins (b-major)."""
    c = (np.arange(LUT_LEVELS) * _STEP + _STEP // 2).astype(np.uint8)
    b, g, r = np.meshgrid(c, c, c, indexing="ij")
    return np.stack([b.ravel(), g.ravel(), r.ravel()], axis=1)


_BIN_BGR = _bgr_bin_centres()
_BIN_YCRCB = cv2.cvtColor(_BIN_BGR.reshape(-1, 1, 3), cv2.COLOR_BGR2YCrCb).reshape(-1, 3).astype(np.float64)

# A generic skin prior in (Cr, Cb): centre and spread of the skin locus reported
# for many ethnicities (Chai & Ngan 1999: Cr 133..173, Cb 77..127); the model
# narrows onto the actual hand once it adapts.
PRIOR_MEAN = np.array([150.0, 112.0])
PRIOR_COV = np.diag([9.0**2, 8.0**2])
# skin is never grey: minimum distance of (Cr, Cb) from the neutral point (128, 128)
MIN_SATURATION = 10.0


def to_chroma(bgr_pixels: np.ndarray) -> np.ndarray:
    """BGR uint8 pixels (n, 3) -> (n, 2) float (Cr, Cb)."""
    px = np.ascontiguousarray(bgr_pixels, dtype=np.uint8).reshape(-1, 1, 3)
    ycc = cv2.cvtColor(px, cv2.COLOR_BGR2YCrCb).reshape(-1, 3)
    return ycc[:, 1:3].astype(np.float64)


@dataclass
class AdaptiveSkinModel:
    """Gaussian skin model in (Cr, Cb) with a background chroma histogram, both adapted online.

    Attributes:
        mean: (2,) skin chroma mean (Cr, Cb), 0..255 units.
        cov: (2, 2) skin chroma covariance.
        max_mahalanobis: skin if the Mahalanobis distance to ``mean`` is at most this.
        min_std, max_std: limits of the skin Gaussian's spread per axis, so adaptation
            can neither collapse onto a few pixels nor swallow the background.
        learning_rate: weight of a new hand observation in :meth:`adapt` (exponential forgetting).
        luma_range: pixels with Y outside [lo, hi] are never skin (no reliable chroma).
        background_hist: (32, 32) chroma histogram of non-hand pixels (probability), or None.
        background_weight: prior ratio P(background)/P(skin) in the Bayes decision.
    """

    mean: np.ndarray = field(default_factory=lambda: PRIOR_MEAN.copy())
    cov: np.ndarray = field(default_factory=lambda: PRIOR_COV.copy())
    max_mahalanobis: float = 3.0
    min_std: float = 3.0
    max_std: float = 18.0
    learning_rate: float = 0.15
    luma_range: tuple[int, int] = (35, 245)
    background_hist: np.ndarray | None = None
    background_weight: float = 1.0
    background_learning_rate: float = 0.2
    _lut: np.ndarray | None = field(default=None, repr=False)
    _lut_mean: np.ndarray | None = field(default=None, repr=False)
    _lut_cov: np.ndarray | None = field(default=None, repr=False)
    _bg_dirty: bool = field(default=True, repr=False)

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
        vals, vecs = np.linalg.eigh(0.5 * (cov + cov.T))
        vals = np.clip(vals, self.min_std**2, self.max_std**2)
        return (vecs * vals) @ vecs.T

    def mahalanobis2(self, chroma: np.ndarray) -> np.ndarray:
        """Squared Mahalanobis distance of (n, 2) chroma values to the skin Gaussian."""
        d = np.asarray(chroma, dtype=float).reshape(-1, 2) - self.mean
        inv = np.linalg.inv(self.cov)
        return np.einsum("ni,ij,nj->n", d, inv, d)

    def adapt(self, bgr_pixels: np.ndarray, min_pixels: int = 20) -> bool:
        """Blend the chroma statistics of the tracked hand's pixels into the model.

        ``mean <- (1-a) mean + a mean_obs``, ``cov <- (1-a) cov + a cov_obs`` with
        ``a = learning_rate``; outliers (beyond 2x the skin gate) are left out first,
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
        a = self.learning_rate
        m_obs = chroma.mean(axis=0)
        c_obs = np.cov(chroma, rowvar=False)
        self.mean = (1 - a) * self.mean + a * m_obs
        self.cov = self._clamped((1 - a) * self.cov + a * c_obs)
        return True

    def adapt_background(self, bgr_image: np.ndarray, exclude_mask: np.ndarray | None = None, stride: int = 2) -> None:
        """Blend the chroma histogram of the pixels outside ``exclude_mask`` (the hand) into the background model."""
        img = bgr_image[::stride, ::stride]
        ycc = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_BGR2YCrCb)
        mask = None
        if exclude_mask is not None:
            mask = np.where(exclude_mask[::stride, ::stride] > 0, 0, 255).astype(np.uint8)
        h = cv2.calcHist([ycc], [1, 2], mask, [LUT_LEVELS, LUT_LEVELS], [0, 256, 0, 256]).astype(np.float64)
        total = h.sum()
        if total <= 0:
            return
        h /= total
        if self.background_hist is None:
            self.background_hist = h
        else:
            a = self.background_learning_rate
            self.background_hist = (1 - a) * self.background_hist + a * h
        self._bg_dirty = True

    # -- decision -------------------------------------------------------------

    def lookup_table(self) -> np.ndarray:
        """The skin decision as a (32, 32, 32) float32 table over quantised B, G, R (255 = skin), as a cv2.Mat."""
        moved = (
            self._lut is None
            or self._bg_dirty
            or not np.allclose(self._lut_mean, self.mean, atol=0.25)
            or not np.allclose(self._lut_cov, self.cov, rtol=0.02, atol=0.5)
        )
        if moved:
            self._lut = self._build_lut()
            self._lut_mean = self.mean.copy()
            self._lut_cov = self.cov.copy()
            self._bg_dirty = False
        return self._lut

    def _build_lut(self) -> np.ndarray:
        y = _BIN_YCRCB[:, 0]
        chroma = _BIN_YCRCB[:, 1:3]
        d2 = self.mahalanobis2(chroma)
        sat = np.hypot(chroma[:, 0] - 128.0, chroma[:, 1] - 128.0)
        skin = (d2 <= self.max_mahalanobis**2) & (y >= self.luma_range[0]) & (y <= self.luma_range[1]) & (sat >= MIN_SATURATION)
        if self.background_hist is not None:
            # two-class Bayes decision: skin density (Gaussian, per histogram cell) vs background histogram
            cell = 256.0 / LUT_LEVELS
            det = np.linalg.det(self.cov)
            p_skin = np.exp(-0.5 * d2) / (2 * np.pi * np.sqrt(det)) * cell * cell
            idx = np.clip((chroma // cell).astype(int), 0, LUT_LEVELS - 1)
            p_bg = self.background_hist[idx[:, 0], idx[:, 1]]
            skin &= p_skin > self.background_weight * p_bg
        table = (skin.astype(np.float32) * 255.0).reshape(LUT_LEVELS, LUT_LEVELS, LUT_LEVELS)
        # wrap_channels=False: a 3-D numpy array is otherwise taken as a 2-D Mat with 32 channels
        return cv2.Mat(np.ascontiguousarray(table), wrap_channels=False)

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
        out = cv2.morphologyEx(out, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_RECT, (open_size, open_size)))
    if close_size > 1:
        out = cv2.morphologyEx(out, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (close_size, close_size)))
    return out


def find_blobs(mask: np.ndarray, min_area: int) -> tuple[np.ndarray, list[Blob]]:
    """Connected components (8-connected) of at least ``min_area`` pixels: (label image, blobs by area, largest first)."""
    n, labels, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8, ltype=cv2.CV_32S)
    blobs = [
        Blob(i, int(stats[i, cv2.CC_STAT_AREA]), tuple(int(v) for v in stats[i, :4]), cents[i].astype(float))
        for i in range(1, n)
        if stats[i, cv2.CC_STAT_AREA] >= min_area
    ]
    blobs.sort(key=lambda b: -b.area)
    return labels, blobs
