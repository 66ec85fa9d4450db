"""Level 2: the particle filter on the non-stationary HMM of the working task (Hahn et al. Sec. 3.2, Eq. 4).

Particles ``s_t^(i) = {q_t^(i), phi_t^(i)}`` (Eq. 4) carry the hidden state
and the phase (fraction of the working action completed, in [0, 1]).  One
CONDENSATION step is

- **select**: N - M particles drawn by weight (systematic resampling), M new
  particles spread uniformly over the other states (every state but the
  currently most likely one), starting their state: phase ``U(0, init_phase_max)``
  (default 0, the beginning of the action, as the initial distribution Pi has it);
- **predict**: the phase advances by ``(1 + phase_noise * xi) / L_q`` per
  frame (``L_q`` the state's mean training duration in frames); the
  transition to the next state of the cycle is non-stationary, its
  probability grows with the phase:
  ``a_(q,next)(phi) = advance_max / (1 + exp(-(phi - advance_centre) / advance_width))``
  and a particle that advances restarts at phase 0;
- **update**: ``w^(i) = p(o_t | s^(i)) / sum_j p(o_t | s^(j))`` with the
  observation probability computed by the caller (best LDT match of the
  state's references times the discriminant value of its class).

All steps are vectorised over the particles; the generator is seeded.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np


@dataclass(frozen=True)
class ParticleParams:
    """Particle filter settings (Hahn et al. use N = 500, M = 100)."""

    N: int = 500
    M: int = 100
    phase_noise: float = 0.3
    advance_centre: float = 0.9
    advance_width: float = 0.04
    advance_max: float = 0.35
    init_phase_max: float = 0.0

    def __post_init__(self) -> None:
        if int(self.N) < 2:
            raise ValueError(f"particle count N must be >= 2, got {self.N}")
        if not 0 <= int(self.M) < int(self.N):
            raise ValueError(f"uniformly spread particles M must be in [0, N), got M={self.M} with N={self.N}")
        if not 0 < self.advance_max <= 1:
            raise ValueError(f"advance_max must be in (0, 1], got {self.advance_max}")
        if not 0 <= self.init_phase_max <= 1:
            raise ValueError(f"init_phase_max must be in [0, 1], got {self.init_phase_max}")
        if not self.advance_width > 0:
            raise ValueError(f"advance_width must be positive, got {self.advance_width}")


def systematic_resample(weights: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of n particles drawn in proportion to ``weights`` with one uniform offset (low variance)."""
    c = np.cumsum(weights)
    c /= c[-1]
    u = (rng.random() + np.arange(n)) / n
    return np.minimum(np.searchsorted(c, u, side="right"), len(weights) - 1)


def advance_probability(phase: np.ndarray, params: ParticleParams) -> np.ndarray:
    """Non-stationary transition probability a_(q, next)(phi) of Hahn et al. Sec. 3.2 ("high phase -> proceed")."""
    return params.advance_max / (1.0 + np.exp(-(phase - params.advance_centre) / params.advance_width))


class PhaseParticleFilter:
    """CONDENSATION over (state, phase) particles on a cyclic HMM (Hahn et al. Eq. 4).

    ``next_state[q]`` is the successor of state q in the cycle,
    ``durations[q]`` its mean duration in frames.  Attributes ``state``,
    ``phase``, ``weight`` hold the particle set (N,).
    """

    def __init__(self, next_state: np.ndarray, durations: np.ndarray, params: ParticleParams = ParticleParams(), seed: int = 0):
        self.next_state = np.asarray(next_state, dtype=np.int64)
        self.durations = np.maximum(np.asarray(durations, dtype=float), 2.0)
        self.S = int(self.next_state.shape[0])
        if self.durations.shape != (self.S,):
            raise ValueError(f"durations must have one entry per state ({self.S}), got {self.durations.shape}")
        self.params = params
        self.rng = np.random.default_rng(seed)
        self.initialise()

    def initialise(self) -> None:
        """Draw the initial particle set from Pi (uniform over the states) at early phases."""
        N = self.params.N
        self.state = self.rng.integers(0, self.S, N)
        self.phase = self.rng.random(N) * self.params.init_phase_max
        self.weight = np.full(N, 1.0 / N)

    def state_likelihood(self) -> np.ndarray:
        """Likelihood of each HMM state: the summed particle weights (S,)."""
        return np.bincount(self.state, weights=self.weight, minlength=self.S)

    def select(self) -> None:
        """Select N - M particles by weight, spread M new ones over all other states."""
        p = self.params
        keep = systematic_resample(self.weight, p.N - p.M, self.rng)
        best = int(np.argmax(self.state_likelihood()))
        if p.M > 0:
            if self.S > 1:
                new_state = self.rng.integers(0, self.S - 1, p.M)
                new_state += new_state >= best  # skip the most likely state
            else:
                new_state = np.zeros(p.M, dtype=np.int64)
            new_phase = self.rng.random(p.M) * p.init_phase_max
            self.state = np.concatenate([self.state[keep], new_state])
            self.phase = np.concatenate([self.phase[keep], new_phase])
        else:
            self.state, self.phase = self.state[keep], self.phase[keep]
        self.weight = np.full(p.N, 1.0 / p.N)

    def predict(self) -> None:
        """Advance phases; move particles to the next state with the phase-dependent probability."""
        p = self.params
        rate = 1.0 / self.durations[self.state]
        step = np.maximum(0.0, 1.0 + p.phase_noise * self.rng.standard_normal(p.N)) * rate
        phase = np.minimum(self.phase + step, 1.0)
        advance = self.rng.random(p.N) < advance_probability(phase, p)
        self.state = np.where(advance, self.next_state[self.state], self.state)
        self.phase = np.where(advance, 0.0, phase)

    def update(self, observation_probability: np.ndarray) -> None:
        """w^(i) = p(o_t | s^(i)) / sum_j p(o_t | s^(j)); an all-zero observation keeps uniform weights."""
        o = np.asarray(observation_probability, dtype=float)
        total = o.sum()
        self.weight = o / total if total > 0 else np.full(self.params.N, 1.0 / self.params.N)

    def step(self, observation_probability_fn, predict_only: bool = False) -> Optional[np.ndarray]:
        """select -> predict -> update; ``observation_probability_fn(state, phase)`` gives p(o_t | s) (N,)."""
        self.select()
        self.predict()
        if predict_only:
            return None
        o = observation_probability_fn(self.state, self.phase)
        self.update(o)
        return o
