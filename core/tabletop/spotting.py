"""Particle-filter spotting of manipulative primitives with view scaling (Li et al. II-B, Eq. 5-8).

One :class:`ParticleFilter` runs per object thread and segment.  Each particle
is ``s = (p, q, e, theta)`` (Eq. 5): the primitive index ``p`` among the
object's primitives, the hidden state ``q`` of that primitive's HMM, the
terminal flag ``e`` and the scaling vector ``theta`` (one factor per
continuous feature dimension).  Every frame runs the SIR / CONDENSATION
cycle of the paper:

- *select*: N - M particles are drawn by their weights, M are fresh;
- *predict*: a continuing particle (e = 0) moves by the HMM's transitions and
  its theta does a random walk ``theta + N(0, sigma_theta)`` inside the
  allowed range; a terminated (e = 1) or fresh particle draws a new primitive
  among the object's currently possible ones, its start state from Pi and a
  fresh theta uniformly in the range; then e is drawn from the terminal
  probability E of the new state;
- *update*: the weight is the observation likelihood with the scaled mean
  (Eq. 6-7);
- the end probability of every primitive (Eq. 8) decides detections.

All steps are vectorised over the particles; randomness comes from one seeded
``numpy.random.Generator``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from ..hmm import TiedMixtureHMMSet, safe_log
from ..recognizer import ParticleSnapshot


@dataclass
class SpotterTables:
    """The HMMs of one object type stacked and padded to S states, ready for vectorised lookup.

    ``cum_start`` (P, S) cumulative Pi; ``cum_trans`` (P, S, S) cumulative
    rows of A renormalised given the primitive continues (``A / (1 - E)``);
    ``endprob`` (P, S) E, the per-frame exit probability; ``finalprob`` (P, S)
    the probability that a particle in that state has completed the
    primitive (Li et al.'s E estimated from the last states); ``mean``/``var`` (P, S, D) the per-state Gaussian of
    Eq. 7; ``log_sym`` (P, S, V) the discrete (gamma) emission;
    ``reports`` (P,) whether the model is a primitive that produces events
    (False for a background model).  Padded states are unreachable.
    """

    names: list[str]
    n_states: np.ndarray
    cum_start: np.ndarray
    cum_trans: np.ndarray
    endprob: np.ndarray
    finalprob: np.ndarray
    mean: np.ndarray
    var: np.ndarray
    log_sym: np.ndarray
    reports: np.ndarray
    log_mix: Optional[np.ndarray] = None  # (P, S, K) log mixture weights over the tied codebook (the semi-continuous emission)
    codebook_means: Optional[np.ndarray] = None  # (K, D)
    codebook_vars: Optional[np.ndarray] = None  # (K, D)

    @property
    def n_models(self) -> int:
        return len(self.names)

    def __post_init__(self) -> None:
        # flat views indexed by j = p * S + q: one gather per quantity in the hot loop
        P, S, D = self.mean.shape
        self.n_pad = S
        # state draws from the few distinct cumulative values of each row (a left-right row has at most two)
        # the transition band draws the next flat index p * S + q directly (the row's p * S added to its lead)
        self.trans_band = cumulative_band(self.cum_trans.reshape(P * S, S), offsets=np.repeat(np.arange(P) * S, S))
        self.start_band = cumulative_band(self.cum_start, offsets=np.arange(P) * S)
        self.flat_endprob = self.endprob.reshape(P * S)
        self.flat_finalprob = self.finalprob.reshape(P * S)
        self.flat_mean = self.mean.reshape(P * S, D)
        self.flat_inv_var = 1.0 / self.var.reshape(P * S, D)
        self.flat_log_norm = -0.5 * np.log(self.var.reshape(P * S, D)).sum(axis=1)
        self.flat_log_sym_t = np.ascontiguousarray(self.log_sym.reshape(P * S, -1).T)  # (V, P*S)
        if self.log_mix is not None:
            self.flat_mix32 = np.ascontiguousarray(np.exp(self.log_mix.reshape(P * S, -1)), dtype=np.float32)  # (P*S, K)
            self.cb_inv_var = 1.0 / self.codebook_vars
            self.cb_half_inv_var = 0.5 * self.cb_inv_var
            self.cb_mean_inv_var = self.codebook_means * self.cb_inv_var
            self.cb_mean2_inv_var = self.codebook_means**2 * self.cb_inv_var
            self.cb_log_norm = -0.5 * np.log(self.codebook_vars).sum(axis=1)
            self.cb_weights32 = np.empty((len(self.codebook_means), 2 * D + 1), dtype=np.float32)  # scratch of log_likelihood
            self.cb_weights32[:, D : 2 * D] = -0.5 * self.cb_mean2_inv_var

    @classmethod
    def build(cls, hmms: TiedMixtureHMMSet, names: Sequence[str], reports: Optional[Sequence[bool]] = None) -> "SpotterTables":
        if not names:
            raise ValueError("a spotter needs at least one model")
        P = len(names)
        S = max(hmms.models_[n].n_states for n in names)
        D = hmms.n_dims
        V = max(hmms.n_symbols, 1)
        cum_start = np.ones((P, S))
        cum_trans = np.ones((P, S, S))
        endprob = np.ones((P, S))  # padded states end at once (never reached anyway)
        finalprob = np.zeros((P, S))
        mean = np.zeros((P, S, D))
        var = np.ones((P, S, D))
        log_sym = np.zeros((P, S, V))
        K = hmms.n_codebook
        log_mix = np.full((P, S, K), -np.log(K))
        n_states = np.zeros(P, dtype=np.int64)
        for p, name in enumerate(names):
            m = hmms.models_[name]
            s = m.n_states
            n_states[p] = s
            cum_start[p, :s] = np.cumsum(m.startprob_)
            cont = m.transmat_ / np.maximum(1.0 - m.endprob_, 1e-12)[:, None]
            # a state that always ends (E = 1) has no continuation: let it stay (only reached if e was 0)
            always_end = m.endprob_ >= 1.0 - 1e-12
            cont[always_end] = np.eye(s)[always_end]
            cum_trans[p, :s, :s] = np.cumsum(cont, axis=1)
            endprob[p, :s] = m.endprob_
            finalprob[p, :s] = m.finalprob_
            mu, v = hmms.effective_gaussians(name)
            mean[p, :s], var[p, :s] = mu, v
            log_mix[p, :s] = safe_log(np.maximum(m.mixweights_, 1e-300))
            if hmms.n_symbols:
                log_sym[p, :s] = safe_log(np.maximum(m.discrete_, 1e-300))
        # guard the cumulative sums against rounding: the last entry must be exactly 1
        cum_start[:, -1] = 1.0
        cum_trans[:, :, -1] = 1.0
        rep = np.ones(P, dtype=bool) if reports is None else np.asarray(reports, dtype=bool)
        return cls(list(names), n_states, cum_start, cum_trans, endprob, finalprob, mean, var, log_sym, rep,
                   log_mix, np.asarray(hmms.codebook_means_, float), np.asarray(hmms.codebook_vars_, float))


@dataclass
class FilterParams:
    """Li et al. III-A defaults: N = 1000, M = 50, p0_th = 0.2, theta in [0.8, 1.2], sigma = 0.1.

    ``scaling=False`` fixes theta at 1 (the paper's "no scale" column).
    """

    n_particles: int = 1000
    n_fresh: int = 50
    threshold: float = 0.2
    theta_low: float = 0.8
    theta_high: float = 1.2
    sigma_theta: float = 0.1
    scaling: bool = True
    start_spread: float = 0.0  # > 0: on a segment's first frame a particle may start in the first ceil(spread * S) states (0: Pi only, the paper)
    restart_spread: float = 0.0  # the same for the restarts later in a segment (the M fresh particles, ended primitives)
    emission: str = "mixture"  # "mixture": the state's semi-continuous density (tied codebook, every mean scaled by theta); "gaussian": one moment-matched Gaussian per state (Eq. 7 read literally)

    def validate(self) -> None:
        if self.n_particles < 1:
            raise ValueError(f"N (particles) must be >= 1, got {self.n_particles}")
        if not 0 <= self.n_fresh <= self.n_particles:
            raise ValueError(f"M (fresh particles) must be in [0, N], got {self.n_fresh}")
        if not 0 < self.threshold <= 1:
            raise ValueError(f"threshold must be in (0, 1], got {self.threshold}")
        if not 0 < self.theta_low <= 1.0 <= self.theta_high:
            raise ValueError(f"theta range must contain 1 and be positive, got [{self.theta_low}, {self.theta_high}]")
        if self.sigma_theta < 0:
            raise ValueError(f"sigma_theta must be >= 0, got {self.sigma_theta}")
        if self.emission not in ("mixture", "gaussian"):
            raise ValueError(f"emission must be 'mixture' or 'gaussian', got {self.emission!r}")
        if not (0 <= self.start_spread <= 1 and 0 <= self.restart_spread <= 1):
            raise ValueError(f"start_spread and restart_spread must be in [0, 1], got {self.start_spread}, {self.restart_spread}")


@dataclass(frozen=True)
class CumulativeBand:
    """Rows of cumulative distributions (R, K) reduced to what an inverse-CDF draw reads.

    A draw with uniform ``u`` in [0, 1) counts the columns whose cumulative
    value is <= u.  Columns at 0 always count (``lead``), columns at >= 1
    never do; the others are kept as each row's distinct values (``values``,
    (W, R), padded with 2) and how many columns hold each (``counts``).  A
    left-right HMM's row has at most two such values whatever its length, so
    a draw compares W instead of K numbers per particle, with the same result
    (``u`` < 1 as a uniform draw is).  The last column is never counted (a
    draw cannot go past index K - 1, whatever rounding left in the row's last
    cumulative value).  ``lead`` includes each row's
    ``offset`` (e.g. ``p * S`` for the rows of primitive p), so a draw
    returns ``offset + index``.
    """

    lead: np.ndarray  # (R,) offset + columns at 0
    values: tuple[np.ndarray, ...]  # W arrays (R,), 2 where a row has fewer distinct values
    counts: tuple[Optional[np.ndarray], ...]  # W arrays (R,); None where every row's value is held by one column

    def draw(self, rows: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``offset[row] + #{c: cum[row, c] <= u}`` for each (row, uniform) pair."""
        q = self.lead.take(rows)
        for values, counts in zip(self.values, self.counts):
            if counts is None:
                q += u >= values.take(rows)
            else:
                q += (u >= values.take(rows)) * counts.take(rows)
        return q


def cumulative_band(cum_rows: np.ndarray, offsets: Optional[np.ndarray] = None) -> CumulativeBand:
    """The :class:`CumulativeBand` of cumulative rows (R, K) (each non-decreasing, as from ``np.cumsum``);
    ``offsets`` (R,) added to every draw of a row (default 0)."""
    R, K = cum_rows.shape
    cum_rows = cum_rows[:, : K - 1]  # the last column never counts
    lead = np.sum(cum_rows <= 0.0, axis=1).astype(np.int64)
    if offsets is not None:
        lead = lead + np.asarray(offsets, dtype=np.int64)
    inner = [np.unique(r[(r > 0.0) & (r < 1.0)], return_counts=True) for r in cum_rows]
    W = max((len(v) for v, _ in inner), default=0)
    values = np.full((W, R), 2.0)
    counts = np.zeros((W, R), dtype=np.int64)
    for i, (v, c) in enumerate(inner):
        values[: len(v), i] = v
        counts[: len(c), i] = c
    # a padded slot (value 2) never counts, so its count does not matter: 1 there keeps the one-column case
    unit = [bool(np.all((c == 1) | (v >= 2.0))) for v, c in zip(values, counts)]
    return CumulativeBand(lead, tuple(values), tuple(None if u else c for u, c in zip(unit, counts)))


def systematic_resample(weights: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of n draws proportional to ``weights`` (systematic resampling: low variance, O(N))."""
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    cum = weights.cumsum()  # ndarray methods: numpy's function wrappers cost more than the work at this size
    cum[-1] = 1.0
    u = np.arange(n, dtype=np.float64)
    u += rng.random()
    u /= n
    return cum.searchsorted(u, side="left")


class ParticleFilter:
    """Li et al. Eq. 5-8 for the primitives of one object thread."""

    def __init__(self, tables: SpotterTables, params: FilterParams, rng: np.random.Generator):
        params.validate()
        self.tables = tables
        self.params = params
        self.rng = rng
        N = params.n_particles
        D = tables.mean.shape[2]
        self.prim = np.zeros(N, dtype=np.int64)
        self.flat = np.zeros(N, dtype=np.int64)  # p * S + q: the index of every table lookup
        self.term = np.ones(N, dtype=bool)
        self.theta = np.ones((N, D), dtype=np.float32)  # float32: the emission computes in float32 anyway
        self.weight = np.full(N, 1.0 / N)
        self._z32 = np.ones((2 * D + 1, N), dtype=np.float32)  # the mixture emission's stacked (theta, theta^2, 1)
        self.started = False
        self.prior_cum = np.cumsum(np.full(tables.n_models, 1.0 / tables.n_models))
        self.restart_cum = self.prior_cum
        self.first_step = True
        self._fresh_places = np.arange(N - params.n_fresh, N)
        # how far into a primitive a restart may begin (start_spread / restart_spread), per primitive
        self._reach = {spread: np.maximum(1, np.ceil(spread * tables.n_states)).astype(np.int64) for spread in (params.start_spread, params.restart_spread)}

    def reset(self, prior: Optional[np.ndarray] = None, restart_prior: Optional[np.ndarray] = None) -> None:
        """Start a new segment: every particle is fresh at the next step.

        ``prior`` (P,) the probabilities with which the particles of the
        segment's first frame draw each primitive; ``restart_prior`` those of
        later restarts (the M fresh particles of every frame and the ones
        whose primitive ended: "the current possible primitives of this
        object").  None: uniform; ``restart_prior`` None: as ``prior``.
        Zeros forbid a primitive.
        """
        self.started = False
        N = self.params.n_particles
        self.term = np.ones(N, dtype=bool)  # new arrays, never written in place: a snapshot keeps the old ones
        self.weight = np.full(N, 1.0 / N)
        self.prior_cum = self._cum(prior)
        self.set_restart_prior(restart_prior)

    def set_restart_prior(self, restart_prior: Optional[np.ndarray]) -> None:
        """Change which primitives later restarts draw, inside a running segment (the top-down
        prediction changed: another object's primitive was detected meanwhile)."""
        self.restart_cum = self.prior_cum if restart_prior is None else self._cum(restart_prior)

    def _cum(self, prior: Optional[np.ndarray]) -> np.ndarray:
        P = self.tables.n_models
        pr = np.full(P, 1.0 / P) if prior is None else np.asarray(prior, dtype=float)
        if pr.shape != (P,) or np.any(pr < 0) or not np.isfinite(pr).all() or pr.sum() <= 0:
            raise ValueError(f"primitive prior must be {P} non-negative numbers with a positive sum")
        cum = np.cumsum(pr / pr.sum())
        cum[-1] = 1.0
        return cum

    @property
    def state(self) -> np.ndarray:
        """The hidden state q of every particle (N,)."""
        return self.flat - self.prim * self.tables.n_pad

    def select(self) -> None:
        """Select step: N - M particles by weight, M fresh (marked terminal so predict re-initialises them)."""
        # every step makes new particle arrays (gathers, copies), which it may then write in place:
        # the arrays of an earlier snapshot are never changed, so a snapshot need not copy them
        N, M = self.params.n_particles, self.params.n_fresh
        if not self.started:
            self.term = np.ones(N, dtype=bool)
            self.prim, self.theta = self.prim.copy(), self.theta.copy()
            self.started = True
            self.first_step = True
            return
        self.first_step = False
        # the selected particles first, the M fresh ones keep their places (predict re-initialises them)
        src = np.concatenate((systematic_resample(self.weight, N - M, self.rng), self._fresh_places))
        self.prim = self.prim.take(src)
        self.flat = self.flat.take(src)
        self.term = self.term.take(src)
        self.theta = np.take(self.theta, src, axis=0)  # take: a few times faster than fancy indexing on (N, D)
        self.term[N - M :] = True

    def predict(self) -> None:
        """Predict step (Li et al. II-B, Fig. 1b): transitions, primitive restarts, theta random walk, e.

        Vectorised: every particle gets the continuing proposal, the
        (few) restarting ones are then overwritten by index.  The uniforms
        of a step come from one draw (each numpy call costs about as much as
        a thousand particles' arithmetic).
        """
        t = self.tables
        rng = self.rng
        N = self.params.n_particles
        idx = self.term.nonzero()[0]  # restarting: terminated or fresh, usually a small subset
        n_new = len(idx)
        spread = self.params.start_spread if self.first_step else self.params.restart_spread
        D = self.theta.shape[1]
        scaled = self.params.scaling
        u = rng.random(2 * N + n_new * (2 + (spread > 0) + (D if scaled else 0)))
        # continuing: q_t ~ A[q_{t-1}] given the primitive goes on (the band returns p * S + q)
        flat = t.trans_band.draw(self.flat, u[:N])
        # restarting: a new primitive from the prior, q from its Pi
        u_new = u[2 * N :]
        cum = self.prior_cum if self.first_step else self.restart_cum
        p_new = cum.searchsorted(u_new[:n_new], side="right")  # < P: cum ends at exactly 1 and u < 1
        f_new = t.start_band.draw(p_new, u_new[n_new : 2 * n_new])
        if spread > 0:
            # the hand may enter the vicinity with the primitive already under way (another layout, another view);
            # later in a long segment a primitive whose first particles died may be under way too (re-spotting)
            reach = self._reach[spread].take(p_new)
            base = p_new * t.n_pad
            f_new = np.maximum(f_new, base + np.minimum((u_new[2 * n_new : 3 * n_new] * reach).astype(np.int64), reach - 1))
        flat[idx] = f_new
        self.flat = flat
        self.prim[idx] = p_new
        if scaled:
            lo, hi = self.params.theta_low, self.params.theta_high
            if self.params.sigma_theta > 0:
                step = rng.standard_normal(self.theta.shape, dtype=np.float32)
                step *= np.float32(self.params.sigma_theta)
                self.theta += step
                _reflect(self.theta, lo, hi)
            fresh = u_new[n_new * (2 + (spread > 0)) :].reshape(n_new, D)
            fresh *= hi - lo
            fresh += lo
            self.theta[idx] = fresh
        # the terminal flag of the new state
        self.term = u[N : 2 * N] < t.flat_endprob.take(flat)

    def log_likelihood(self, x: np.ndarray, y: int) -> np.ndarray:
        """log p(o_t | s_t) per particle: Li et al. Eq. 7 over the continuous dimensions
        (mean scaled by theta, variance unchanged) times the discrete gamma probability
        (constant terms dropped: they cancel in Eq. 6).

        ``emission="mixture"`` (default): the state's density is its semi-continuous
        mixture ``sum_k c_sk N(o; theta * mu_k, var_k)`` over the tied codebook, the
        density Baum-Welch trained, with Eq. 7's scaling applied to every codebook mean;
        ``"gaussian"``: Eq. 7 with the mixture's moment-matched per-state mean and variance
        (broader than the mixture: a state then barely penalises what another state emits).
        """
        t = self.tables
        j = self.flat
        if self.params.emission == "mixture" and t.log_mix is not None:
            # sum_d (x_d - theta_d mu_kd)^2 / var_kd expanded into two (K, D) x (D, N) products; (K, N) layout
            # because numpy reduces over a short leading axis much faster than over a short trailing one
            # float32: the weights need no more, and the (K, N) passes are a third faster
            D = self.theta.shape[1]
            z = self._z32  # (2D + 1, N): theta, theta^2 and 1 stacked for one product
            z[:D] = self.theta.T
            np.multiply(z[:D], z[:D], out=z[D : 2 * D])
            w = t.cb_weights32  # (K, 2D + 1): the x-free middle block is filled once per table
            np.multiply(x[None, :], t.cb_mean_inv_var, out=w[:, :D])
            np.subtract(t.cb_log_norm, t.cb_half_inv_var @ (x * x), out=w[:, 2 * D])
            lp = w @ z  # log N(x; theta * mu_k, var_k), (K, N)
            mx = lp.max(axis=0)
            lp -= mx
            np.exp(lp, out=lp)
            # the state's weights gathered as rows (contiguous), summed against the transposed view
            dens = _row_dot(t.flat_mix32.take(j, axis=0), lp.T)
            dens += np.float32(1e-37)  # a state whose weights all vanish: finite, and far below any other
            ll = np.log(dens, out=dens).astype(np.float64)
            ll += mx
            if y >= 0:
                ll += t.flat_log_sym_t[y].take(j)
            return ll
        diff = x[None, :] - t.flat_mean[j] * self.theta
        ll = t.flat_log_norm[j] - 0.5 * np.einsum("nd,nd->n", diff * diff, t.flat_inv_var[j])
        if y >= 0:
            ll = ll + t.flat_log_sym_t[y, j]
        return ll

    def update(self, x: np.ndarray, y: int) -> None:
        """Update step: weights by Li et al. Eq. 6 (normalised observation likelihoods)."""
        w = self.log_likelihood(x, y)
        w -= w.max()
        np.exp(w, out=w)
        w /= w.sum()
        self.weight = w

    def end_probability(self) -> np.ndarray:
        """Li et al. Eq. 8, per primitive: the weight of the particles of that primitive that have completed it.

        A particle in state q of primitive p counts with the probability
        ``F[p, q]`` that a primitive's last frame is in q (Li et al.'s E,
        estimated like Pi from the last states; for a left-right model it is
        1 in the last state): ``Pend(p) = sum_n w_n F[p_n, q_n]``.  Using the
        per-frame exit probability instead would cap Pend at E of the last
        state (1 / its mean duration), below the paper's threshold for any
        state longer than 5 frames.
        """
        t = self.tables
        return np.bincount(self.prim, weights=self.weight * t.flat_finalprob.take(self.flat), minlength=t.n_models)

    def step(self, x: np.ndarray, y: int) -> np.ndarray:
        """One frame: select, predict, update; returns the end probabilities (P,)."""
        self.select()
        self.predict()
        self.update(np.asarray(x, dtype=float), int(y))
        return self.end_probability()

    def snapshot(self) -> ParticleSnapshot:
        # no copies: the filter never writes these arrays again (see select)
        return ParticleSnapshot(
            model_names=list(self.tables.names), model=self.prim, state=self.state, weight=self.weight, theta=self.theta, terminal=self.term,
        )


def _einsum_row_dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("nk,nk->n", a, b)


#: sum_k a[n, k] b[n, k]: numpy >= 2's vecdot ufunc is a third faster than einsum here
_row_dot = getattr(np, "vecdot", _einsum_row_dot)


def _reflect(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Keep a random walk inside [lo, hi] by reflecting at the borders (no pile-up at the bounds);
    steps larger than the range are clipped after one reflection.  ``x`` is overwritten (the result)."""
    if hi <= lo:
        return np.full_like(x, lo)
    # in place: y = lo + |x - lo| (reflected at lo), then hi - |hi - y| = hi - |(hi - lo) - |x - lo|| (at hi),
    # which is <= hi already; ufuncs, not np.clip: its wrapper costs more than the work at this size
    y = np.subtract(x, lo, out=x)
    np.abs(y, out=y)
    np.subtract(hi - lo, y, out=y)
    np.abs(y, out=y)
    np.subtract(hi, y, out=y)
    return np.maximum(y, lo, out=y)


class LoopParticleFilter:
    """The same filter with a plain Python loop per particle: the baseline of bench/bench_tabletop.py."""

    def __init__(self, tables: SpotterTables, params: FilterParams, seed: int):
        import random

        self.t = tables
        self.p = params
        self.r = random.Random(seed)
        N = params.n_particles
        D = tables.mean.shape[2]
        self.parts = [[0, 0, True, [1.0] * D] for _ in range(N)]
        self.weight = [1.0 / N] * N
        self.started = False

    def reset(self) -> None:
        self.started = False
        for s in self.parts:
            s[2] = True

    def step(self, x: Sequence[float], y: int) -> list[float]:
        t, p, r = self.t, self.p, self.r
        N, M = p.n_particles, p.n_fresh
        if self.started:
            cum, acc = [], 0.0
            for w in self.weight:
                acc += w
                cum.append(acc)
            new = []
            u0 = r.random()
            j = 0
            for i in range(N - M):
                u = (u0 + i) / (N - M)
                while j < N - 1 and cum[j] < u:
                    j += 1
                s = self.parts[j]
                new.append([s[0], s[1], s[2], list(s[3])])
            for _ in range(M):
                new.append([0, 0, True, [1.0] * len(x)])
            self.parts = new
        self.started = True
        P = t.n_models
        lls = []
        for s in self.parts:
            if s[2]:
                s[0] = r.randrange(P)
                cs = t.cum_start[s[0]]
                u = r.random()
                s[1] = next((k for k in range(len(cs)) if u < cs[k]), len(cs) - 1)
                s[3] = [r.uniform(p.theta_low, p.theta_high) if p.scaling else 1.0 for _ in x]
            else:
                ct = t.cum_trans[s[0], s[1]]
                u = r.random()
                s[1] = next((k for k in range(len(ct)) if u < ct[k]), len(ct) - 1)
                if p.scaling:
                    lo, hi = p.theta_low, p.theta_high  # reflected at the borders, as _reflect does
                    s[3] = [max(hi - abs((hi - lo) - abs(v + r.gauss(0.0, p.sigma_theta) - lo)), lo) for v in s[3]]
            s[2] = r.random() < t.endprob[s[0], s[1]]
            if p.emission == "mixture" and t.log_mix is not None:
                terms = []
                for k in range(t.codebook_means.shape[0]):
                    lk = float(t.log_mix[s[0], s[1], k])
                    for m in range(len(x)):
                        mu = t.codebook_means[k, m] * s[3][m]
                        var = t.codebook_vars[k, m]
                        lk += -0.5 * ((x[m] - mu) ** 2 / var + math.log(var))
                    terms.append(lk)
                top = max(terms)
                ll = top + math.log(sum(math.exp(v - top) for v in terms))
            else:
                ll = 0.0
                for m in range(len(x)):
                    mu = t.mean[s[0], s[1], m] * s[3][m]
                    var = t.var[s[0], s[1], m]
                    ll += -0.5 * ((x[m] - mu) ** 2 / var + math.log(var))
            if y >= 0:
                ll += t.log_sym[s[0], s[1], y]
            lls.append(ll)
        mx = max(lls)
        w = [math.exp(v - mx) for v in lls]
        tot = sum(w)
        self.weight = [v / tot for v in w]
        pend = [0.0] * P
        for s, w in zip(self.parts, self.weight):
            pend[s[0]] += w * t.finalprob[s[0], s[1]]
        return pend
