"""Reference trajectories of the HMM states and their LDT matching (Hahn et al. Sec. 3.2).

"We assigned a set of reference trajectories to each hidden state [...]
defined by manually labelled training sequences.  To cope with different
working speeds, the defined reference trajectories are scaled in the
temporal domain (from -20% to +20% of the total trajectory length)."

A reference is the smoothed wrist track of one labelled training segment
plus the ``prefix`` frames before it, so that the sub-trajectory at phase 0
is the window the recogniser sees when the action *starts* (the window
ends at the current frame, Eq. 1).  A particle in state q at phase phi
is compared with the ``W`` reference points ending at fraction phi of each
of the state's (time-scaled) references: :class:`ReferenceBank` samples
those sub-trajectories on a grid of phases once, normalised for
translation and scale; per frame only the rotation (Horn) and the LDT are
computed, for the (state, phase) cells the particles occupy.
"""

from __future__ import annotations

from dataclasses import dataclass
import sys
from typing import Sequence

import numpy as np

from .ldt import MAX_TABLE_LENGTH, ldt_distance, ldt_from_match_bits, ldt_from_match_bits_table, pack_match_bits
from .normalise import DEFAULT_SCALE_FLOOR, align_pair, horn_rotations_from_correlation, normalise_translation_scale

DEFAULT_TIME_SCALES = (0.8, 1.0, 1.2)


@dataclass
class ReferenceTrajectory:
    """One reference: ``points`` (prefix + L, 3) smoothed wrist positions, the first ``prefix`` before the segment."""

    points: np.ndarray
    prefix: int

    @property
    def length(self) -> int:
        return int(self.points.shape[0] - self.prefix)

    def at(self, tau: np.ndarray) -> np.ndarray:
        """Positions at fractional segment times ``tau`` (frames from the segment start; clamped), linear interpolation."""
        x = np.clip(np.asarray(tau, dtype=float) + self.prefix, 0.0, self.points.shape[0] - 1.0)
        i0 = np.floor(x).astype(int)
        i1 = np.minimum(i0 + 1, self.points.shape[0] - 1)
        f = (x - i0)[..., None]
        return self.points[i0] * (1.0 - f) + self.points[i1] * f


def sub_trajectory(ref: ReferenceTrajectory, phase: float, time_scale: float, W: int) -> np.ndarray:
    """The W points of the time-scaled reference ending at ``phase`` (Hahn et al. Sec. 3.2, "current sub-trajectory").

    Scaling the reference by ``time_scale`` stretches its L frames to
    ``time_scale * L``; the window then samples the scaled curve at unit
    frame steps back from ``phase * time_scale * (L - 1)``.
    """
    end = phase * time_scale * max(ref.length - 1, 0)
    u = end - np.arange(W - 1, -1, -1, dtype=float)
    return ref.at(u / time_scale)


class ReferenceBank:
    """Sub-trajectories of every state's references on a phase grid, normalised for translation and scale.

    ``raw[s, g, r]`` / ``hat[s, g, r]`` (W, 3) is reference ``r`` of state
    ``s`` (all references x time scales, padded to the same count) at phase
    ``g / (G - 1)``, as tracked / centred and scaled to unit RMS radius;
    ``valid[s, r]`` marks real entries.  The flat per-cell arrays
    (``cell = s * G + g``) are laid out for :meth:`match`.
    """

    def __init__(
        self,
        references: Sequence[Sequence[ReferenceTrajectory]],
        W: int,
        phase_bins: int = 32,
        time_scales: Sequence[float] = DEFAULT_TIME_SCALES,
        scale_floor: float = DEFAULT_SCALE_FLOOR,
        frame_ratio: float = 1.0,
        horn_squarings: int = 5,
        horn_refine: int = 0,
    ):
        if phase_bins < 2:
            raise ValueError(f"phase_bins must be >= 2, got {phase_bins}")
        empty = [i for i, refs in enumerate(references) if len(refs) == 0]
        if empty:
            raise ValueError(f"state(s) {empty} have no reference trajectory")
        if not W <= 63:
            raise ValueError(f"window size W must be at most 63 for the bit-parallel LDT, got {W}")
        self.W = int(W)
        self.G = int(phase_bins)
        self.horn_squarings = int(horn_squarings)
        self.horn_refine = int(horn_refine)
        self.time_scales = tuple(float(s) for s in time_scales)
        self.scale_floor = float(scale_floor)
        S = len(references)
        R = max(len(refs) for refs in references) * len(self.time_scales)
        self.raw = np.zeros((S, self.G, R, self.W, 3))
        self.valid = np.zeros((S, R), dtype=bool)
        phases = np.linspace(0.0, 1.0, self.G)
        back = np.arange(self.W - 1, -1, -1, dtype=float)
        for s, refs in enumerate(references):
            r = 0
            for ref in refs:
                for ts in self.time_scales:
                    # frame_ratio = run fps / training fps keeps references at their duration in seconds
                    scale = ts * frame_ratio
                    end = phases * scale * max(ref.length - 1, 0)  # (G,) in scaled frames
                    self.raw[s, :, r] = ref.at((end[:, None] - back[None, :]) / scale)
                    self.valid[s, r] = True
                    r += 1
        self.references = [list(refs) for refs in references]
        self.S, self.R = S, R
        self.hat, _, _ = normalise_translation_scale(self.raw, self.scale_floor)
        cells = S * self.G
        hat = self.hat.reshape(cells, R, self.W, 3)
        self._hatT = np.ascontiguousarray(np.swapaxes(hat, 2, 3))  # (cells, R, 3, W)
        self._sq = np.sum(hat * hat, axis=-1)  # (cells, R, W) |b_j|^2
        # points with a constant 1 appended: one matmul then gives b_j . R a_i - |a_i|^2 / 2
        self._hat1 = np.concatenate([hat, np.ones((cells, R, self.W, 1))], axis=3)
        self._sum_sq = self._sq.sum(axis=-1)  # (cells, R)
        self._valid = np.repeat(self.valid, self.G, axis=0)  # (cells, R)
        self._little = sys.byteorder == "little"

    def phase_bin(self, phase: np.ndarray) -> np.ndarray:
        return np.rint(np.clip(phase, 0.0, 1.0) * (self.G - 1)).astype(np.int64)

    def match_cells(self, window: np.ndarray, cells: np.ndarray, eps: float) -> np.ndarray:
        """Best LDT similarity over each cell's references: (n,) in [0, 1] for cells ``s * G + g``.

        The window is normalised like the references (Horn's translation and
        symmetric scale), rotated onto each by Horn's quaternion method and
        compared point by point with the eps-match of the LDT (table-driven
        bit-parallel), all cells x references at once.
        """
        W = self.W
        n = cells.shape[0]
        K = n * self.R
        w_hat, _, _ = normalise_translation_scale(window, self.scale_floor)
        w_sq = np.sum(w_hat * w_hat, axis=1)  # (W,)
        # Horn: M = sum_i a_i b_i^T with a = window, b = reference; computed as (B^T a)^T
        MT = (self._hatT[cells].reshape(K * 3, W) @ w_hat).reshape(K, 3, 3)
        bound = np.sqrt(w_sq.sum() * self._sum_sq[cells].reshape(K))
        Rot = horn_rotations_from_correlation(np.swapaxes(MT, 1, 2), bound, self.horn_squarings, self.horn_refine)
        RW = np.empty((K, 4, W))  # rotated window points as columns, then -|a_i|^2 / 2
        RW[:, :3] = (Rot.reshape(K * 3, 3) @ w_hat.T).reshape(K, 3, W)
        RW[:, 3] = -0.5 * w_sq
        # |b_j - R a_i|^2 < eps^2  <=>  b_j . R a_i - |a_i|^2 / 2 > (|b_j|^2 - eps^2) / 2
        lhs = np.matmul(self._hat1[cells].reshape(K, W, 4), RW)  # (K, j ref point, i window point)
        match = lhs > (0.5 * (self._sq[cells].reshape(K, W) - eps * eps))[:, :, None]
        eq = _pack_rows(match, self._little)
        if W <= MAX_TABLE_LENGTH:
            ldt = ldt_from_match_bits_table(eq, W)
        else:
            ldt = ldt_from_match_bits(eq.astype(np.uint64), W)
        sim = 1.0 - ldt.reshape(n, self.R) / W
        sim = np.where(self._valid[cells], sim, 0.0)
        return sim.max(axis=1)

    def match(self, window: np.ndarray, states: np.ndarray, bins: np.ndarray, eps: float) -> np.ndarray:
        """:meth:`match_cells` addressed by (state, phase bin) pairs."""
        return self.match_cells(window, np.asarray(states) * self.G + np.asarray(bins), eps)

    def match_loop(self, window: np.ndarray, state: int, phase: float, eps: float) -> float:
        """The same number for one particle in plain Python: Horn via core.geometry, LDT by the DP (the baseline)."""
        best = 0.0
        g = int(self.phase_bin(np.array([phase]))[0])
        for r in range(self.R):
            if not self.valid[state, r]:
                continue
            aligned, ref_hat = align_pair(window, self.raw[state, g, r], self.scale_floor)
            best = max(best, 1.0 - ldt_distance(aligned, ref_hat, eps) / self.W)
        return best


_BYTE_GATHER = np.uint64(sum(1 << (56 - 7 * i) for i in range(8)))


def _pack_rows(match: np.ndarray, little_endian: bool) -> np.ndarray:
    """(K, n, m) booleans -> (K, n) int64 masks with bit i set where match[..., i] (m <= 63)."""
    K, n, m = match.shape
    if m <= 8 and little_endian:
        # eight 0/1 bytes viewed as one little-endian word; one multiply gathers them into the top byte
        b = match.view(np.uint8)
        if m < 8:
            b = np.concatenate([b, np.zeros((K, n, 8 - m), dtype=np.uint8)], axis=2)
        words = np.ascontiguousarray(b).view(np.uint64)[..., 0]
        return ((words * _BYTE_GATHER) >> np.uint64(56)).astype(np.int64)
    return pack_match_bits(np.swapaxes(match, 1, 2)).astype(np.int64)
