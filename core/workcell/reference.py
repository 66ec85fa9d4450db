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
from typing import Sequence

import numpy as np

from .ldt import ldt_distance, ldt_from_match_bits
from .normalise import DEFAULT_SCALE_FLOOR, align_pair, horn_rotation_batch, normalise_translation_scale

DEFAULT_TIME_SCALES = (0.8, 0.9, 1.0, 1.1, 1.2)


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

    ``hat[s, g, r]`` (W, 3) is reference ``r`` of state ``s`` (all
    references x time scales, padded to the same count) at phase
    ``g / (G - 1)``; ``valid[s, r]`` marks real entries.
    """

    def __init__(
        self,
        references: Sequence[Sequence[ReferenceTrajectory]],
        W: int,
        phase_bins: int = 32,
        time_scales: Sequence[float] = DEFAULT_TIME_SCALES,
        scale_floor: float = DEFAULT_SCALE_FLOOR,
        frame_ratio: float = 1.0,
    ):
        if phase_bins < 2:
            raise ValueError(f"phase_bins must be >= 2, got {phase_bins}")
        if any(len(refs) == 0 for refs in references):
            empty = [i for i, refs in enumerate(references) if len(refs) == 0]
            raise ValueError(f"state(s) {empty} have no reference trajectory")
        self.W = int(W)
        self.G = int(phase_bins)
        self.time_scales = tuple(float(s) for s in time_scales)
        self.scale_floor = float(scale_floor)
        S = len(references)
        R = max(len(refs) for refs in references) * len(self.time_scales)
        self.raw = np.zeros((S, self.G, R, self.W, 3))
        self.valid = np.zeros((S, R), dtype=bool)
        phases = np.linspace(0.0, 1.0, self.G)
        for s, refs in enumerate(references):
            r = 0
            for ref in refs:
                for ts in self.time_scales:
                    for g, ph in enumerate(phases):
                        # frame_ratio: run fps / training fps, so references keep their duration in seconds
                        self.raw[s, g, r] = sub_trajectory(ref, ph, ts * frame_ratio, self.W)
                    self.valid[s, r] = True
                    r += 1
        self.references = [list(refs) for refs in references]
        self.hat, _, _ = normalise_translation_scale(self.raw, self.scale_floor)
        self.hat_sq = np.sum(self.hat * self.hat, axis=-1)  # (S, G, R, W)
        self.R = R

    def phase_bin(self, phase: np.ndarray) -> np.ndarray:
        return np.rint(np.clip(phase, 0.0, 1.0) * (self.G - 1)).astype(np.int64)

    def match(self, window: np.ndarray, states: np.ndarray, bins: np.ndarray, eps: float) -> np.ndarray:
        """Best LDT similarity over each cell's references: (n,) in [0, 1] for cells (states[i], bins[i]).

        The window is normalised like the references, rotated onto each by
        Horn's quaternion method, and compared point by point with the
        eps-match of the LDT (bit-parallel, all cells x references at once).
        """
        W = self.W
        w_hat, _, _ = normalise_translation_scale(window, self.scale_floor)
        B = self.hat[states, bins].reshape(-1, W, 3)  # (n * R, W, 3)
        Rot = horn_rotation_batch(w_hat, B)
        # cross[k, j, i] = b_j . (R w_i): reference points as rows (LDT text), window points as bits (pattern)
        BR = np.matmul(B, Rot)
        cross = (BR.reshape(-1, 3) @ w_hat.T).reshape(-1, W, W)
        d2 = self.hat_sq[states, bins].reshape(-1, W)[:, :, None] + np.sum(w_hat * w_hat, axis=1)[None, None, :] - 2.0 * cross
        bits = (d2 < eps * eps) @ (2.0 ** np.arange(W))
        ldt = ldt_from_match_bits(bits.astype(np.uint64), W)
        sim = 1.0 - ldt.reshape(len(states), self.R) / W
        sim = np.where(self.valid[states], sim, -1.0)
        return np.maximum(sim.max(axis=1), 0.0)

    def match_loop(self, window: np.ndarray, state: int, phase: float, eps: float) -> float:
        """The same number for one particle, plain Python: Horn via core.geometry, LDT by the DP (baseline)."""
        best = 0.0
        g = int(self.phase_bin(np.array([phase]))[0])
        for r in range(self.R):
            if not self.valid[state, r]:
                continue
            aligned, ref_hat = align_pair(window, self.raw[state, g, r], self.scale_floor)
            best = max(best, 1.0 - ldt_distance(aligned, ref_hat, eps) / self.W)
        return best
