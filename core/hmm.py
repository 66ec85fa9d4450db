"""Semi-continuous left-right HMMs with terminal probabilities (Li et al. II-B).

Li et al. model every object-specific manipulative primitive ("take cup",
"pour cup", ...) by a *semi-continuous* HMM with left-right topology whose
parameter set is extended by a terminal probability::

    lambda = (A, B, Pi, E)

- ``Pi[i]``   probability of starting in state i,
- ``A[i, j]`` probability of moving from state i to state j,
- ``E[i]``    probability that the primitive *ends* after a frame spent in
              state i ("E is calculated similar to Pi, except using the last
              states").  ``A[i, :].sum() + E[i] == 1``: the end is an explicit
              exit, so an observation sequence ``o_1..o_T`` has the likelihood
              ``sum_path Pi[q1] b_q1(o_1) A[q1,q2] ... b_qT(o_T) E[qT]``.
- ``F[i]``    Li et al.'s own estimate of E, "calculated similar to Pi,
              except using the last states": the probability that a
              training segment's *last* frame is in state i (sums to 1 over
              i).  The particle filter uses it as the probability that a
              particle in state i has completed the primitive (Eq. 8); the
              per-frame exit probability above drives the prediction.
- ``B``       the emission of one observation ``o = (x, y)``: ``x`` the
              continuous dimensions (Li: distance d and speed v) and ``y``
              an optional discrete symbol (Li: the quantised angle gamma).
              ``b_s(o) = [sum_k c[s, k] N(x; mu_k, diag(var_k))] * g[s, y]``:
              one Gaussian codebook ``(mu_k, var_k)`` is *tied* across all
              states of all models ("semi-continuous"), each state owns its
              mixture weights ``c[s, :]``; ``g[s, :]`` is the state's
              discrete distribution over the symbol.

:class:`TiedMixtureHMMSet` holds the codebook and one :class:`LeftRightHMM`
per model name and trains them jointly with Baum-Welch in log space
(:meth:`TiedMixtureHMMSet.fit`).  Structural zeros of the left-right
topology (and of Pi and E) are zeros of the initial parameters, and the
M-step only ever rescales expected counts, so they survive every iteration.

Models save to a versioned JSON document (:meth:`to_dict`) or NPZ
(:meth:`save_npz`), never pickle.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Optional, Sequence

import numpy as np

HMM_FORMAT = "actrec.hmmset/1"
LOG_2PI = math.log(2.0 * math.pi)


# ---------------------------------------------------------------------------
# log-space helpers
# ---------------------------------------------------------------------------


def safe_log(p: np.ndarray) -> np.ndarray:
    """``log(p)`` with ``log(0) = -inf`` and no warning."""
    with np.errstate(divide="ignore"):
        return np.log(np.asarray(p, dtype=float))


def logsumexp(a: np.ndarray, axis: int | None = None, keepdims: bool = False) -> np.ndarray:
    """Stable ``log(sum(exp(a)))`` that returns ``-inf`` (not NaN) for all ``-inf`` slices."""
    a = np.asarray(a, dtype=float)
    m = np.max(a, axis=axis, keepdims=True)
    m_safe = np.where(np.isfinite(m), m, 0.0)
    with np.errstate(divide="ignore"):
        out = np.log(np.sum(np.exp(a - m_safe), axis=axis, keepdims=True)) + m_safe
    if not keepdims:
        out = np.squeeze(out, axis=axis) if axis is not None else out.reshape(())
    return out


def diag_gaussian_logpdf(x: np.ndarray, means: np.ndarray, variances: np.ndarray) -> np.ndarray:
    """Log densities of diagonal Gaussians: x (T, D), means/variances (K, D) -> (T, K)."""
    x = np.asarray(x, dtype=float)
    diff = x[:, None, :] - means[None, :, :]
    return -0.5 * (np.sum(diff * diff / variances[None], axis=2) + np.sum(np.log(variances), axis=1)[None] + means.shape[1] * LOG_2PI)


# ---------------------------------------------------------------------------
# one model
# ---------------------------------------------------------------------------


def left_right_masks(n_states: int, max_jump: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Support of (Pi, A, E) of a left-right (Bakis) topology.

    From state i the model may stay or move forward by up to ``max_jump``
    states; it may start in the first ``max_jump`` states and end from the
    last ``max_jump`` states (the mirror image of its start).
    """
    if n_states < 1:
        raise ValueError(f"n_states must be >= 1, got {n_states}")
    if max_jump < 1:
        raise ValueError(f"max_jump must be >= 1, got {max_jump}")
    i = np.arange(n_states)
    trans = (i[None, :] >= i[:, None]) & (i[None, :] <= i[:, None] + max_jump)
    start = i < max_jump
    end = i >= n_states - max_jump
    return start, trans, end


@dataclass
class LeftRightHMM:
    """One primitive's HMM: ``startprob_`` Pi (S,), ``transmat_`` A (S, S),
    ``endprob_`` E (S,), ``mixweights_`` c (S, K) over the shared codebook,
    ``discrete_`` g (S, V) over the discrete symbol (V may be 0),
    ``finalprob_`` F (S,) the distribution of the last frame's state
    (Li et al.'s "E like Pi from the last states"; None: uniform over E's support).

    Rows satisfy ``transmat_[i].sum() + endprob_[i] == 1``.
    """

    startprob_: np.ndarray
    transmat_: np.ndarray
    endprob_: np.ndarray
    mixweights_: np.ndarray
    discrete_: np.ndarray
    n_train_: int = 0
    finalprob_: Optional[np.ndarray] = None

    def __post_init__(self) -> None:
        if self.finalprob_ is None:
            e = np.asarray(self.endprob_, dtype=float)
            self.finalprob_ = e / e.sum() if e.sum() > 0 else np.full(e.shape, 1.0 / max(len(e), 1))

    @property
    def n_states(self) -> int:
        return int(self.startprob_.shape[0])

    def validate(self, name: str, n_codebook: int, n_symbols: int) -> None:
        S = self.n_states
        shapes = {
            "startprob": (self.startprob_, (S,)),
            "transmat": (self.transmat_, (S, S)),
            "endprob": (self.endprob_, (S,)),
            "mixweights": (self.mixweights_, (S, n_codebook)),
            "discrete": (self.discrete_, (S, n_symbols)),
            "finalprob": (self.finalprob_, (S,)),
        }
        for key, (arr, shape) in shapes.items():
            if arr.shape != shape:
                raise ValueError(f"model {name!r}: {key} has shape {arr.shape}, expected {shape}")
            if not np.all(np.isfinite(arr)) or np.any(arr < 0):
                raise ValueError(f"model {name!r}: {key} must hold non-negative finite probabilities")
        if not np.isclose(self.startprob_.sum(), 1.0, atol=1e-6):
            raise ValueError(f"model {name!r}: startprob must sum to 1")
        if not np.allclose(self.transmat_.sum(axis=1) + self.endprob_, 1.0, atol=1e-6):
            raise ValueError(f"model {name!r}: each transmat row plus its endprob must sum to 1")
        if not np.isclose(self.finalprob_.sum(), 1.0, atol=1e-6):
            raise ValueError(f"model {name!r}: finalprob must sum to 1")
        if not np.allclose(self.mixweights_.sum(axis=1), 1.0, atol=1e-6):
            raise ValueError(f"model {name!r}: mixweights rows must sum to 1")
        if n_symbols and not np.allclose(self.discrete_.sum(axis=1), 1.0, atol=1e-6):
            raise ValueError(f"model {name!r}: discrete rows must sum to 1")


# ---------------------------------------------------------------------------
# the tied set
# ---------------------------------------------------------------------------


@dataclass
class FitReport:
    """What :meth:`TiedMixtureHMMSet.fit` did: total log-likelihood after each E-step."""

    log_likelihood: list[float] = field(default_factory=list)
    n_iter: int = 0
    converged: bool = False
    skipped: dict[str, int] = field(default_factory=dict)  # sequences with zero likelihood or empty


class TiedMixtureHMMSet:
    """A set of semi-continuous left-right HMMs sharing one diagonal Gaussian codebook.

    ``codebook_means_`` (K, D) and ``codebook_vars_`` (K, D) are the tied
    Gaussians over the continuous dimensions; ``models_`` maps a model name to
    its :class:`LeftRightHMM`; ``n_symbols`` is the size V of the discrete
    observation alphabet (0: none).
    """

    def __init__(self, codebook_means: np.ndarray, codebook_vars: np.ndarray, models: Mapping[str, LeftRightHMM], n_symbols: int, var_floor: Optional[np.ndarray] = None):
        self.codebook_means_ = np.asarray(codebook_means, dtype=float)
        self.codebook_vars_ = np.asarray(codebook_vars, dtype=float)
        self.models_: dict[str, LeftRightHMM] = dict(models)
        self.n_symbols = int(n_symbols)
        self.var_floor_ = np.asarray(var_floor if var_floor is not None else np.full(self.codebook_means_.shape[1], 1e-9), dtype=float)
        self.validate()

    # -- basic properties ---------------------------------------------------

    @property
    def n_codebook(self) -> int:
        return int(self.codebook_means_.shape[0])

    @property
    def n_dims(self) -> int:
        return int(self.codebook_means_.shape[1])

    @property
    def names(self) -> list[str]:
        return list(self.models_)

    def validate(self) -> None:
        K, D = self.codebook_means_.shape if self.codebook_means_.ndim == 2 else (0, 0)
        if self.codebook_means_.ndim != 2 or K < 1 or D < 1:
            raise ValueError(f"codebook means must be a (K, D) array with K, D >= 1, got shape {self.codebook_means_.shape}")
        if self.codebook_vars_.shape != (K, D):
            raise ValueError(f"codebook variances have shape {self.codebook_vars_.shape}, expected {(K, D)}")
        if not np.all(np.isfinite(self.codebook_means_)) or not np.all(np.isfinite(self.codebook_vars_)) or np.any(self.codebook_vars_ <= 0):
            raise ValueError("codebook means must be finite and variances finite and positive")
        if self.n_symbols < 0:
            raise ValueError("n_symbols must be >= 0")
        for name, m in self.models_.items():
            m.validate(name, K, self.n_symbols)

    # -- emissions ----------------------------------------------------------

    def _check_obs(self, x: np.ndarray, y: Optional[np.ndarray]) -> tuple[np.ndarray, Optional[np.ndarray]]:
        x = np.asarray(x, dtype=float)
        if x.ndim == 1 and self.n_dims == 1:
            x = x[:, None]
        if x.ndim != 2 or x.shape[1] != self.n_dims:
            raise ValueError(f"continuous observations must have shape (T, {self.n_dims}), got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError("continuous observations must be finite")
        if self.n_symbols:
            if y is None:
                raise ValueError(f"this HMM set needs discrete observations (alphabet of {self.n_symbols})")
            y = np.asarray(y)
            if y.shape != (x.shape[0],):
                raise ValueError(f"discrete observations must have shape ({x.shape[0]},), got {y.shape}")
            if y.size and (y.min() < 0 or y.max() >= self.n_symbols or not np.issubdtype(y.dtype, np.integer)):
                raise ValueError(f"discrete observations must be integers in [0, {self.n_symbols})")
        else:
            y = None
        return x, y

    def codebook_logpdf(self, x: np.ndarray) -> np.ndarray:
        """log N(x_t; mu_k, var_k) for every frame and codebook entry: (T, K)."""
        return diag_gaussian_logpdf(x, self.codebook_means_, self.codebook_vars_)

    def emission_logprob(self, name: str, x: np.ndarray, y: Optional[np.ndarray] = None, codebook_lp: Optional[np.ndarray] = None) -> np.ndarray:
        """log b_s(o_t) of the semi-continuous emission (Li et al. II-B): (T, S)."""
        x, y = self._check_obs(x, y)
        m = self.models_[name]
        lp = self.codebook_logpdf(x) if codebook_lp is None else codebook_lp
        out = logsumexp(safe_log(m.mixweights_)[None, :, :] + lp[:, None, :], axis=2)
        if y is not None:
            out = out + safe_log(m.discrete_)[:, y].T
        return out

    def effective_gaussians(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Per-state mean and variance of the continuous emission, (S, D) each.

        Li et al. Eq. 7 scales a *per-state* mean mu_{s,m} and keeps the
        per-state sigma_{s,m}.  With a tied codebook the state's density is a
        mixture; its moment-matched single Gaussian has the weight-averaged
        mean ``sum_k c_sk mu_k`` and the variance
        ``sum_k c_sk (var_k + mu_k^2) - mean^2`` (law of total variance).
        """
        m = self.models_[name]
        c = m.mixweights_
        mean = c @ self.codebook_means_
        second = c @ (self.codebook_vars_ + self.codebook_means_**2)
        var = np.maximum(second - mean**2, self.var_floor_[None, :])
        return mean, var

    # -- inference ----------------------------------------------------------

    def _log_params(self, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        m = self.models_[name]
        return safe_log(m.startprob_), safe_log(m.transmat_), safe_log(m.endprob_)

    def forward(self, name: str, x: np.ndarray, y: Optional[np.ndarray] = None) -> tuple[float, np.ndarray]:
        """Log forward variables alpha (T, S) and log P(o_1..o_T | lambda) including the exit E.

        An empty sequence has likelihood 0 (log -inf): a primitive emits at least one frame.
        """
        x, y = self._check_obs(x, y)
        log_pi, log_a, log_e = self._log_params(name)
        if x.shape[0] == 0:
            return -math.inf, np.zeros((0, len(log_pi)))
        lb = self.emission_logprob(name, x, y)
        la = np.empty_like(lb)
        la[0] = log_pi + lb[0]
        for t in range(1, lb.shape[0]):
            la[t] = logsumexp(la[t - 1][:, None] + log_a, axis=0) + lb[t]
        return float(logsumexp(la[-1] + log_e)), la

    def window_log_likelihood(self, name: str, x: np.ndarray, y: Optional[np.ndarray] = None) -> float:
        """log P(o | lambda_name) of a window cut from a stream: the forward algorithm with a uniform
        start over the states and no exit E (the window may begin and end inside the model)."""
        x, y = self._check_obs(x, y)
        _log_pi, log_a, _log_e = self._log_params(name)
        if x.shape[0] == 0:
            return -math.inf
        lb = self.emission_logprob(name, x, y)
        # scaled forward recursion in linear space (exact; the per-frame sums carry the log-likelihood):
        # a matrix-vector product per frame instead of a logsumexp, the spotter calls this in its frame loop
        peak = lb.max(axis=1)
        if not np.all(np.isfinite(peak)):
            return -math.inf
        b = np.exp(lb - peak[:, None])
        trans = np.exp(log_a)
        alpha = b[0] / lb.shape[1]
        total = float(peak.sum())
        for t in range(lb.shape[0]):
            if t > 0:
                alpha = (alpha @ trans) * b[t]
            norm = float(alpha.sum())
            if norm <= 0.0:
                return -math.inf
            alpha = alpha / norm
            total += math.log(norm)
        return total

    def log_likelihood(self, name: str, x: np.ndarray, y: Optional[np.ndarray] = None) -> float:
        """log P(o | lambda_name) by the forward algorithm, with the terminal probability E."""
        return self.forward(name, x, y)[0]

    def decode(self, name: str, x: np.ndarray, y: Optional[np.ndarray] = None) -> tuple[float, np.ndarray]:
        """Viterbi path (log probability, states (T,)) ending through E."""
        x, y = self._check_obs(x, y)
        log_pi, log_a, log_e = self._log_params(name)
        T = x.shape[0]
        if T == 0:
            return -math.inf, np.zeros(0, dtype=int)
        lb = self.emission_logprob(name, x, y)
        delta = log_pi + lb[0]
        back = np.zeros((T, len(log_pi)), dtype=int)
        for t in range(1, T):
            cand = delta[:, None] + log_a
            back[t] = np.argmax(cand, axis=0)
            delta = cand[back[t], np.arange(len(log_pi))] + lb[t]
        final = delta + log_e
        path = np.zeros(T, dtype=int)
        path[-1] = int(np.argmax(final))
        for t in range(T - 1, 0, -1):
            path[t - 1] = back[t, path[t]]
        return float(final[path[-1]]), path

    # -- training -----------------------------------------------------------

    @classmethod
    def fit(
        cls,
        sequences: Mapping[str, Sequence[tuple[np.ndarray, Optional[np.ndarray]]]],
        *,
        n_states: Mapping[str, int] | int,
        n_codebook: int = 16,
        n_symbols: int = 0,
        max_jump: int = 1,
        n_iter: int = 30,
        tol: float = 1e-3,
        var_floor_ratio: float = 1e-2,
        weight_floor: float = 1e-4,
        symbol_floor: float = 1e-3,
        update_codebook: bool = True,
        mixture_prior: float = 0.0,
        seed: int = 0,
        codebook_restarts: int = 1,
    ) -> tuple["TiedMixtureHMMSet", FitReport]:
        """Train one left-right HMM per name on its labeled segments, jointly with a tied codebook.

        ``sequences[name]`` lists the model's training segments as
        ``(x (T, D), y (T,) or None)``.  Steps:

        1. codebook: k-means++ / Lloyd on all frames of all models (seeded),
           variances the cluster variances, floored at ``var_floor_ratio``
           times the global per-dimension variance;
        2. per model: a uniform segmental alignment (frame t of T in state
           ``floor(t * S / T)``) gives initial mixture weights, symbol
           histograms and left-right transitions;
        3. Baum-Welch in log space until the total log-likelihood gains less
           than ``tol`` (relative per frame) or ``n_iter`` iterations.  E is
           re-estimated like Pi but from the last frame's state posteriors
           (Li et al. II-B), normalised jointly with A so that
           ``A[i].sum() + E[i] = 1``.  The codebook is re-estimated from the
           frames of all models (tied).  Floors keep the weights, symbol
           probabilities and variances away from zero; they are applied only
           inside the structural support, so structural zeros stay zero.
           With ``mixture_prior = tau > 0`` the mixture weights are MAP
           estimates under a Dirichlet prior centred on the model's pooled
           weights, ``c_sk ∝ n_sk + tau * cbar_k`` (the smoothing of
           semi-continuous weights; ``tau`` in pseudo-frames per state).

        Empty segments, and segments impossible under the topology (shorter
        than the fewest frames from a start to an end state), are skipped and
        counted in the report.
        """
        if not sequences:
            raise ValueError("no models to train: sequences is empty")
        if not mixture_prior >= 0:
            raise ValueError(f"mixture_prior must be >= 0 (pseudo-frames), got {mixture_prior}")
        rng = np.random.default_rng(seed)
        names = list(sequences)
        states = {n: int(n_states[n] if isinstance(n_states, Mapping) else n_states) for n in names}
        report = FitReport(skipped={n: 0 for n in names})
        data: dict[str, list[tuple[np.ndarray, Optional[np.ndarray]]]] = {}
        D = None
        for name in names:
            kept = []
            S = states[name]
            min_len = max(1, math.ceil((S - 2 * max_jump + 1) / max_jump) + 1) if S > max_jump else 1
            for item in sequences[name]:
                x, y = item
                x = np.asarray(x, dtype=float)
                if x.ndim == 1:
                    x = x[:, None]
                if D is None:
                    D = x.shape[1]
                if x.shape[1] != D:
                    raise ValueError(f"model {name!r}: segment has {x.shape[1]} continuous dimensions, others have {D}")
                if not np.all(np.isfinite(x)):
                    raise ValueError(f"model {name!r}: a training segment holds non-finite values")
                if n_symbols:
                    if y is None:
                        raise ValueError(f"model {name!r}: n_symbols={n_symbols} but a segment has no discrete observations")
                    y = np.asarray(y, dtype=np.int64)
                    if y.shape != (x.shape[0],) or (y.size and (y.min() < 0 or y.max() >= n_symbols)):
                        raise ValueError(f"model {name!r}: discrete observations must be (T,) integers in [0, {n_symbols})")
                else:
                    y = None
                if x.shape[0] < min_len:
                    report.skipped[name] += 1
                    continue
                kept.append((x, y))
            if not kept:
                raise ValueError(f"model {name!r} has no usable training segment (need at least {min_len} frames for {S} states)")
            data[name] = kept
        assert D is not None
        all_x = np.concatenate([x for segs in data.values() for x, _ in segs])
        global_var = np.maximum(all_x.var(axis=0), 1e-12)
        var_floor = var_floor_ratio * global_var
        K = int(min(n_codebook, len(np.unique(all_x, axis=0))))
        if K < 1:
            raise ValueError("no training frames")
        means, variances = _kmeans_codebook(all_x, K, rng, var_floor, restarts=codebook_restarts)

        masks = {n: left_right_masks(states[n], max_jump) for n in names}
        models: dict[str, LeftRightHMM] = {}
        for name in names:
            models[name] = _segmental_init(data[name], states[name], masks[name], means, variances, n_symbols, weight_floor, symbol_floor)
            models[name].n_train_ = len(data[name])
        hmms = cls(means, variances, models, n_symbols, var_floor)

        total_frames = sum(x.shape[0] for segs in data.values() for x, _ in segs)
        prev = -math.inf
        for it in range(n_iter):
            ll, stats = hmms._e_step(data)
            report.log_likelihood.append(ll)
            report.n_iter = it + 1
            if it > 0 and abs(ll - prev) < tol * total_frames:
                report.converged = True
                # the E-step above evaluated the current parameters; stop without another M-step
                break
            prev = ll
            hmms._m_step(stats, masks, weight_floor, symbol_floor, update_codebook, mixture_prior)
        return hmms, report

    def _e_step(self, data: Mapping[str, list[tuple[np.ndarray, Optional[np.ndarray]]]]) -> tuple[float, dict[str, Any]]:
        """Expected counts for every model (batched forward-backward in log space)."""
        K, D = self.codebook_means_.shape
        cb_w = np.zeros(K)
        cb_x = np.zeros((K, D))
        cb_xx = np.zeros((K, D))
        total = 0.0
        per_model: dict[str, dict[str, np.ndarray]] = {}
        for name, segs in data.items():
            m = self.models_[name]
            S = m.n_states
            log_pi, log_a, log_e = self._log_params(name)
            log_c = safe_log(m.mixweights_)
            lengths = np.array([x.shape[0] for x, _ in segs])
            B, Tmax = len(segs), int(lengths.max())
            X = np.zeros((B, Tmax, D))
            Y = np.zeros((B, Tmax), dtype=np.int64)
            valid = np.zeros((B, Tmax), dtype=bool)
            for b, (x, y) in enumerate(segs):
                X[b, : x.shape[0]] = x
                valid[b, : x.shape[0]] = True
                if y is not None:
                    Y[b, : x.shape[0]] = y
            cb_lp = diag_gaussian_logpdf(X.reshape(-1, D), self.codebook_means_, self.codebook_vars_).reshape(B, Tmax, K)
            joint = log_c[None, None] + cb_lp[:, :, None, :]  # (B, T, S, K)
            lb = logsumexp(joint, axis=3)  # (B, T, S)
            if self.n_symbols:
                lb = lb + safe_log(m.discrete_).T[Y]  # (B, T, S)
            lb = np.where(valid[:, :, None], lb, 0.0)
            la = np.empty((B, Tmax, S))
            la[:, 0] = log_pi[None] + lb[:, 0]
            for t in range(1, Tmax):
                la[:, t] = logsumexp(la[:, t - 1, :, None] + log_a[None], axis=1) + lb[:, t]
            last = lengths - 1
            ll_b = logsumexp(la[np.arange(B), last] + log_e[None], axis=1)
            lbeta = np.full((B, Tmax, S), -np.inf)
            lbeta[np.arange(B), last] = log_e[None]
            for t in range(Tmax - 2, -1, -1):
                rec = logsumexp(log_a[None] + (lb[:, t + 1] + lbeta[:, t + 1])[:, None, :], axis=2)
                inner = t < last
                lbeta[inner, t] = rec[inner]
            ok = np.isfinite(ll_b)
            total += float(ll_b[ok].sum())
            log_gamma = la + lbeta - ll_b[:, None, None]
            gamma = np.where(valid[:, :, None] & ok[:, None, None], np.exp(log_gamma), 0.0)  # (B, T, S)
            # transitions xi summed over t: la[t,i] + a[i,j] + lb[t+1,j] + lbeta[t+1,j]
            if Tmax > 1:
                lxi = la[:, :-1, :, None] + log_a[None, None] + (lb[:, 1:] + lbeta[:, 1:])[:, :, None, :] - ll_b[:, None, None, None]
                pair_ok = valid[:, 1:] & ok[:, None]
                xi = np.where(pair_ok[:, :, None, None], np.exp(lxi), 0.0).sum(axis=(0, 1))
            else:
                xi = np.zeros((S, S))
            # mixture-component posteriors zeta[b,t,s,k] = gamma * c N / b_cont
            zeta = gamma[..., None] * np.exp(joint - logsumexp(joint, axis=3, keepdims=True))
            w_k = zeta.sum(axis=2)  # (B, T, K) codebook responsibility
            cb_w += w_k.sum(axis=(0, 1))
            cb_x += np.einsum("btk,btd->kd", w_k, X)
            cb_xx += np.einsum("btk,btd->kd", w_k, X * X)
            sym = np.zeros((S, max(self.n_symbols, 1)))
            if self.n_symbols:
                onehot = np.eye(self.n_symbols)[Y]  # (B, T, V)
                sym = np.einsum("bts,btv->sv", gamma, onehot)
            per_model[name] = {
                "start": gamma[:, 0].sum(axis=0),
                "end": gamma[np.arange(B), last].sum(axis=0),
                "occupancy": gamma.sum(axis=(0, 1)),
                "trans": xi,
                "mix": zeta.sum(axis=(0, 1)),
                "sym": sym,
            }
        return total, {"models": per_model, "cb_w": cb_w, "cb_x": cb_x, "cb_xx": cb_xx}

    def _m_step(self, stats: dict[str, Any], masks: Mapping[str, tuple[np.ndarray, np.ndarray, np.ndarray]], weight_floor: float, symbol_floor: float, update_codebook: bool,
                mixture_prior: float = 0.0) -> None:
        for name, s in stats["models"].items():
            m = self.models_[name]
            start_mask, trans_mask, end_mask = masks[name]
            if s["start"].sum() <= 0:
                continue  # every segment impossible under this model: keep it as it is
            m.startprob_ = _normalise(np.where(start_mask, s["start"], 0.0))
            m.finalprob_ = _normalise(np.where(end_mask, s["end"], 0.0))
            trans = np.where(trans_mask, s["trans"], 0.0)
            end = np.where(end_mask, s["end"], 0.0)
            rows = trans.sum(axis=1) + end
            visited = rows > 1e-12
            # an unvisited state keeps its old outgoing probabilities
            m.transmat_ = np.where(visited[:, None], trans / np.where(visited, rows, 1.0)[:, None], m.transmat_)
            m.endprob_ = np.where(visited, end / np.where(visited, rows, 1.0), m.endprob_)
            mix = s["mix"]
            if mixture_prior > 0:
                # MAP weights under a Dirichlet prior centred on the model's pooled weights
                mix = mix + mixture_prior * _normalise(mix.sum(axis=0))[None]
            has = mix.sum(axis=1) > 1e-12
            new_mix = _normalise_rows(mix + weight_floor * mix.sum(axis=1, keepdims=True).clip(min=1e-12))
            m.mixweights_ = np.where(has[:, None], new_mix, m.mixweights_)
            if self.n_symbols:
                sym = s["sym"]
                has = sym.sum(axis=1) > 1e-12
                new_sym = _normalise_rows(sym + symbol_floor * sym.sum(axis=1, keepdims=True).clip(min=1e-12))
                m.discrete_ = np.where(has[:, None], new_sym, m.discrete_)
        if update_codebook:
            w = stats["cb_w"]
            used = w > 1e-8
            mean = stats["cb_x"] / np.where(used, w, 1.0)[:, None]
            var = stats["cb_xx"] / np.where(used, w, 1.0)[:, None] - mean**2
            self.codebook_means_ = np.where(used[:, None], mean, self.codebook_means_)
            self.codebook_vars_ = np.where(used[:, None], np.maximum(var, self.var_floor_[None]), self.codebook_vars_)

    # -- persistence --------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """A versioned JSON-serialisable document (arrays as nested lists)."""
        return {
            "format": HMM_FORMAT,
            "n_symbols": self.n_symbols,
            "codebook_means": self.codebook_means_.tolist(),
            "codebook_vars": self.codebook_vars_.tolist(),
            "var_floor": self.var_floor_.tolist(),
            "models": {
                name: {
                    "startprob": m.startprob_.tolist(),
                    "transmat": m.transmat_.tolist(),
                    "endprob": m.endprob_.tolist(),
                    "mixweights": m.mixweights_.tolist(),
                    "discrete": m.discrete_.tolist(),
                    "finalprob": m.finalprob_.tolist(),
                    "n_train": m.n_train_,
                }
                for name, m in self.models_.items()
            },
        }

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any]) -> "TiedMixtureHMMSet":
        """Inverse of :meth:`to_dict`; raises ValueError naming the bad field."""
        if not isinstance(doc, Mapping) or doc.get("format") != HMM_FORMAT:
            raise ValueError(f"HMM set: format must be {HMM_FORMAT!r}, got {doc.get('format') if isinstance(doc, Mapping) else type(doc).__name__!r}")
        try:
            n_symbols = int(doc["n_symbols"])
            models = {}
            for name, md in dict(doc["models"]).items():
                V = n_symbols
                disc = np.asarray(md["discrete"], dtype=float)
                if V == 0:
                    disc = disc.reshape(len(md["startprob"]), 0)
                models[str(name)] = LeftRightHMM(
                    startprob_=np.asarray(md["startprob"], dtype=float),
                    transmat_=np.asarray(md["transmat"], dtype=float),
                    endprob_=np.asarray(md["endprob"], dtype=float),
                    mixweights_=np.asarray(md["mixweights"], dtype=float),
                    discrete_=disc,
                    n_train_=int(md.get("n_train", 0)),
                    finalprob_=np.asarray(md["finalprob"], dtype=float) if "finalprob" in md else None,
                )
            return cls(np.asarray(doc["codebook_means"], dtype=float), np.asarray(doc["codebook_vars"], dtype=float), models, n_symbols, np.asarray(doc.get("var_floor", [1e-9]), dtype=float))
        except KeyError as e:
            raise ValueError(f"HMM set: missing field {e.args[0]!r}") from None

    def save_json(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict()) + "\n", encoding="utf-8")

    @classmethod
    def load_json(cls, path: str | Path) -> "TiedMixtureHMMSet":
        return cls.from_dict(json.loads(Path(path).read_text(encoding="utf-8")))

    def save_npz(self, path: str | Path) -> None:
        """Arrays in an NPZ (no pickled objects); the model names and format in a JSON header array."""
        header = {"format": HMM_FORMAT, "n_symbols": self.n_symbols, "names": self.names, "n_train": [self.models_[n].n_train_ for n in self.names]}
        arrays: dict[str, np.ndarray] = {
            "header": np.frombuffer(json.dumps(header).encode("utf-8"), dtype=np.uint8),
            "codebook_means": self.codebook_means_,
            "codebook_vars": self.codebook_vars_,
            "var_floor": self.var_floor_,
        }
        for i, n in enumerate(self.names):
            m = self.models_[n]
            for key, arr in (("startprob", m.startprob_), ("transmat", m.transmat_), ("endprob", m.endprob_), ("mixweights", m.mixweights_), ("discrete", m.discrete_), ("finalprob", m.finalprob_)):
                arrays[f"m{i}_{key}"] = arr
        np.savez(path, **arrays)

    @classmethod
    def load_npz(cls, path: str | Path) -> "TiedMixtureHMMSet":
        with np.load(path, allow_pickle=False) as z:
            header = json.loads(bytes(z["header"]).decode("utf-8"))
            if header.get("format") != HMM_FORMAT:
                raise ValueError(f"{path}: format must be {HMM_FORMAT!r}")
            models = {}
            for i, n in enumerate(header["names"]):
                models[n] = LeftRightHMM(*(np.array(z[f"m{i}_{k}"]) for k in ("startprob", "transmat", "endprob", "mixweights", "discrete")), n_train_=int(header["n_train"][i]),
                                         finalprob_=np.array(z[f"m{i}_finalprob"]))
            return cls(np.array(z["codebook_means"]), np.array(z["codebook_vars"]), models, int(header["n_symbols"]), np.array(z["var_floor"]))


# ---------------------------------------------------------------------------
# initialisation helpers
# ---------------------------------------------------------------------------


def _normalise(v: np.ndarray) -> np.ndarray:
    s = v.sum()
    return v / s if s > 0 else np.full_like(v, 1.0 / len(v))


def _normalise_rows(m: np.ndarray) -> np.ndarray:
    s = m.sum(axis=1, keepdims=True)
    return m / np.where(s > 0, s, 1.0)


def _kmeans_codebook(x: np.ndarray, K: int, rng: np.random.Generator, var_floor: np.ndarray, n_iter: int = 25,
                     restarts: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """k-means++ seeding and Lloyd iterations on standardised data; returns (means, variances).

    ``restarts`` > 1: that many seedings, the one with the smallest within-cluster
    sum of squares wins (k-means' usual guard against a poor seeding)."""
    scale = np.sqrt(np.maximum(x.var(axis=0), 1e-12))
    z = x / scale
    best = None
    for _ in range(max(1, restarts)):
        C, lab = _lloyd(z, K, rng, n_iter)
        inertia = float(np.sum((z - C[lab]) ** 2))
        if best is None or inertia < best[0]:
            best = (inertia, C, lab)
    _, C, lab = best
    means = C * scale
    variances = np.empty_like(means)
    for k in range(K):
        sel = lab == k
        variances[k] = x[sel].var(axis=0) if sel.sum() > 1 else var_floor
    return means, np.maximum(variances, var_floor)


def _lloyd(z: np.ndarray, K: int, rng: np.random.Generator, n_iter: int) -> tuple[np.ndarray, np.ndarray]:
    """One k-means++ seeding and Lloyd's iterations: centres (K, D) and each frame's cluster."""
    n = z.shape[0]
    centres = [z[rng.integers(n)]]
    d2 = np.sum((z - centres[0]) ** 2, axis=1)
    for _ in range(1, K):
        total = d2.sum()
        idx = int(rng.choice(n, p=d2 / total)) if total > 0 else int(rng.integers(n))
        centres.append(z[idx])
        d2 = np.minimum(d2, np.sum((z - z[idx]) ** 2, axis=1))
    C = np.asarray(centres)
    for _ in range(n_iter):
        dist = np.sum((z[:, None, :] - C[None]) ** 2, axis=2)
        lab = np.argmin(dist, axis=1)
        newC = C.copy()
        for k in range(K):
            sel = lab == k
            if sel.any():
                newC[k] = z[sel].mean(axis=0)
        if np.allclose(newC, C):
            break
        C = newC
    dist = np.sum((z[:, None, :] - C[None]) ** 2, axis=2)
    return C, np.argmin(dist, axis=1)


def _segmental_init(segs, S, masks, means, variances, n_symbols, weight_floor, symbol_floor) -> LeftRightHMM:
    """Uniform left-to-right alignment of each segment to the states gives the first parameters."""
    start_mask, trans_mask, end_mask = masks
    K = means.shape[0]
    mix = np.zeros((S, K))
    sym = np.zeros((S, max(n_symbols, 1)))
    trans = np.zeros((S, S))
    end = np.zeros(S)
    for x, y in segs:
        T = x.shape[0]
        q = np.minimum((np.arange(T) * S) // T, S - 1)
        lp = diag_gaussian_logpdf(x, means, variances)
        resp = np.exp(lp - logsumexp(lp, axis=1, keepdims=True))
        np.add.at(mix, q, resp)
        if n_symbols:
            np.add.at(sym, (q, y), 1.0)
        np.add.at(trans, (q[:-1], q[1:]), 1.0)
        end[q[-1]] += 1.0
    # every allowed transition gets a little mass so EM can move there
    trans = np.where(trans_mask, trans + 0.5, 0.0)
    end = np.where(end_mask, end + 0.5, 0.0)
    rows = trans.sum(axis=1) + end
    startprob = _normalise(np.where(start_mask, np.where(np.arange(S) == 0, 1.0, 0.1), 0.0))
    mix = _normalise_rows(mix + weight_floor * np.maximum(mix.sum(axis=1, keepdims=True), 1.0))
    if n_symbols:
        sym = _normalise_rows(sym + symbol_floor * np.maximum(sym.sum(axis=1, keepdims=True), 1.0) + 1e-3)
    else:
        sym = np.zeros((S, 0))
    final = _normalise(np.where(end_mask, end, 0.0))
    return LeftRightHMM(startprob, trans / rows[:, None], end / rows, mix, sym, finalprob_=final)


def stack_sequences(items: Iterable[tuple[np.ndarray, Optional[np.ndarray]]]) -> list[tuple[np.ndarray, Optional[np.ndarray]]]:
    """Convenience: turn an iterable of (x, y) into a list, converting to arrays."""
    return [(np.asarray(x, dtype=float), None if y is None else np.asarray(y, dtype=np.int64)) for x, y in items]
