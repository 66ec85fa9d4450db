"""Particle-filter spotting with view scaling (Li et al. Eq. 5-8)."""

from __future__ import annotations

import numpy as np
import pytest

from core.hmm import TiedMixtureHMMSet
from core.tabletop.spotting import FilterParams, LoopParticleFilter, ParticleFilter, SpotterTables, cumulative_band, systematic_resample


def _segment(kind: str, T: int, rng, scale: float = 1.0, noise: float = 0.02):
    u = np.linspace(0, 1, T)
    if kind == "approach":
        d = 1.0 - 0.8 * u
        y = np.zeros(T, dtype=np.int64)
    elif kind == "leave":
        d = 0.2 + 0.8 * u
        y = np.full(T, 2, dtype=np.int64)
    else:  # hover at a fixed distance
        d = np.full(T, 0.5)
        y = np.ones(T, dtype=np.int64)
    d = d * scale + rng.normal(0, noise, T)
    v = np.r_[0.0, np.diff(d)]
    return np.stack([d, v], 1), y


@pytest.fixture(scope="module")
def hmms():
    rng = np.random.default_rng(0)
    seqs = {k: [_segment(k, int(rng.integers(12, 18)), rng) for _ in range(12)] for k in ("approach", "leave", "hover")}
    h, _ = TiedMixtureHMMSet.fit(seqs, n_states={"approach": 4, "leave": 4, "hover": 2}, n_codebook=10, n_symbols=3, n_iter=30, seed=0)
    return h


def _run(pf, x, y):
    pends = []
    for t in range(len(x)):
        pends.append(pf.step(x[t], int(y[t])))
    return np.asarray(pends)


def test_recovers_the_true_primitive_on_clean_segments(hmms):
    names = ["approach", "leave", "hover"]
    tables = SpotterTables.build(hmms, names)
    rng = np.random.default_rng(1)
    for k, kind in enumerate(names[:2]):
        x, y = _segment(kind, 15, rng)
        pf = ParticleFilter(tables, FilterParams(), np.random.default_rng(7))
        pf.reset()
        pend = _run(pf, x, y)
        assert pend[:, k].max() > 0.2, kind  # detected (Li et al. threshold)
        first = int(np.argmax(pend.max(axis=1) > 0.2))
        assert int(np.argmax(pend[first])) == k
        assert first >= len(x) // 2  # at the end of the primitive, not at its start


def test_recovers_a_known_scaling(hmms):
    """Observations 1.12 times the model: the particles' theta for d settles near 1.12 (Eq. 7's scaled mean)."""
    tables = SpotterTables.build(hmms, ["hover"])
    rng = np.random.default_rng(3)
    x, y = _segment("hover", 40, rng, scale=1.12, noise=0.005)
    pf = ParticleFilter(tables, FilterParams(), np.random.default_rng(11))
    pf.reset()
    est = []
    for t in range(len(x)):
        pf.step(x[t], int(y[t]))
        est.append(float(np.sum(pf.weight * pf.theta[:, 0])))
    assert np.mean(est[10:]) == pytest.approx(1.12, abs=0.04)
    # with scaling off theta stays 1
    pf = ParticleFilter(tables, FilterParams(scaling=False), np.random.default_rng(11))
    pf.reset()
    _run(pf, x, y)
    assert np.all(pf.theta == 1.0)


def test_scaling_helps_on_scaled_observations(hmms):
    names = ["approach", "leave", "hover"]
    tables = SpotterTables.build(hmms, names)
    rng = np.random.default_rng(4)
    x, y = _segment("hover", 20, rng, scale=1.18, noise=0.01)
    lls = {}
    for scaling in (True, False):
        pf = ParticleFilter(tables, FilterParams(scaling=scaling), np.random.default_rng(5))
        pf.reset()
        total = 0.0
        for t in range(len(x)):
            pf.select()
            pf.predict()
            ll = pf.log_likelihood(x[t], int(y[t]))
            total += float(np.log(np.mean(np.exp(ll))))
            pf.update(x[t], int(y[t]))
        lls[scaling] = total
    assert lls[True] > lls[False]


def test_prior_restricts_the_started_primitives(hmms):
    tables = SpotterTables.build(hmms, ["approach", "leave", "hover"])
    pf = ParticleFilter(tables, FilterParams(n_particles=500, n_fresh=20), np.random.default_rng(0))
    pf.reset(np.array([0.0, 1.0, 0.0]))
    x, y = _segment("approach", 10, np.random.default_rng(0))
    _run(pf, x, y)
    assert np.all(pf.prim == 1)
    with pytest.raises(ValueError, match="prior"):
        pf.reset(np.zeros(3))


def test_seeded_runs_repeat(hmms):
    tables = SpotterTables.build(hmms, ["approach", "leave"])
    x, y = _segment("leave", 12, np.random.default_rng(2))
    outs = []
    for _ in range(2):
        pf = ParticleFilter(tables, FilterParams(), np.random.default_rng(42))
        pf.reset()
        outs.append(_run(pf, x, y))
    assert np.array_equal(outs[0], outs[1])


def test_loop_baseline_agrees_with_vectorised_filter(hmms):
    tables = SpotterTables.build(hmms, ["approach", "leave"])
    x, y = _segment("leave", 14, np.random.default_rng(6))
    params = FilterParams(n_particles=300, n_fresh=15)
    pf = ParticleFilter(tables, params, np.random.default_rng(0))
    pf.reset()
    vec = _run(pf, x, y)
    loop = LoopParticleFilter(tables, params, seed=0)
    lp = np.asarray([loop.step(list(x[t]), int(y[t])) for t in range(len(x))])
    assert np.argmax(vec.max(axis=0)) == np.argmax(lp.max(axis=0)) == 1


def test_systematic_resampling_proportions():
    w = np.array([0.1, 0.6, 0.3])
    idx = systematic_resample(w, 1000, np.random.default_rng(0))
    counts = np.bincount(idx, minlength=3) / 1000
    assert np.allclose(counts, w, atol=0.002)


def test_band_draws_equal_plain_inverse_cdf_draws():
    # the filter draws states from each row's few distinct cumulative values; a plain inverse-CDF draw
    # counts every column at or below u: the same index for every u in [0, 1), ties on a value included
    rng = np.random.default_rng(0)
    for trial in range(300):
        R, K = int(rng.integers(1, 10)), int(rng.integers(1, 10))
        p = rng.random((R, K)) * (rng.random((R, K)) < 0.5)
        p[np.arange(R), rng.integers(0, K, R)] += 0.1
        cum = np.cumsum(p / p.sum(axis=1, keepdims=True), axis=1)
        if trial % 2:
            cum[:, -1] = 1.0
        rows, u = rng.integers(0, R, 400), rng.random(400)
        u[:100] = cum[rows[:100], rng.integers(0, K, 100)]
        u = np.where(u < 1.0, u, 0.5)
        plain = np.minimum((u[:, None] >= cum[rows]).sum(axis=1), K - 1)
        assert np.array_equal(cumulative_band(cum).draw(rows, u), plain)
        offsets = rng.integers(0, 50, R)  # e.g. p * S: the draw returns the flat index
        assert np.array_equal(cumulative_band(cum, offsets=offsets).draw(rows, u), plain + offsets[rows])
    left_right = np.array([[0.7, 1.0, 1.0, 1.0], [0.0, 0.6, 1.0 - 1e-16, 1.0], [0.0, 0.0, 0.0, 1.0]])
    band = cumulative_band(left_right)
    assert len(band.values) == 2  # at most two values to compare per particle, whatever the state count


def test_theta_walk_reflects_at_the_range_borders():
    from core.tabletop.spotting import _reflect

    lo, hi = 0.8, 1.2
    x = np.array([0.5, 0.75, 0.8, 1.0, 1.2, 1.25, 1.5, 2.0, -3.0], dtype=np.float32)
    want = np.array([1.1, 0.85, 0.8, 1.0, 1.2, 1.15, 0.9, 0.8, 0.8], dtype=np.float32)  # one reflection, then clipped
    got = _reflect(x.copy(), lo, hi)
    assert np.allclose(got, want, atol=1e-6) and np.all((got >= lo) & (got <= hi))


def test_filter_parameters_are_checked(hmms):
    tables = SpotterTables.build(hmms, ["hover"])
    for bad in (FilterParams(n_particles=0), FilterParams(n_fresh=2000), FilterParams(threshold=0.0), FilterParams(theta_low=1.1)):
        with pytest.raises(ValueError):
            ParticleFilter(tables, bad, np.random.default_rng(0))


def test_restart_spread_lets_later_restarts_start_mid_primitive(hmms):
    tables = SpotterTables.build(hmms, ["approach"])
    x, y = _segment("approach", 4, np.random.default_rng(3))
    later_states = {}
    for spread in (0.0, 1.0):
        params = FilterParams(n_particles=400, n_fresh=100, restart_spread=spread)
        pf = ParticleFilter(tables, params, np.random.default_rng(0))
        pf.reset()
        _run(pf, x[:2], y[:2])  # the second step restarts the last M particles
        later_states[spread] = int(np.sum(pf.state[-params.n_fresh:] > 0))
    assert later_states[1.0] > later_states[0.0] + params.n_fresh // 4
    with pytest.raises(ValueError, match="restart_spread"):
        ParticleFilter(tables, FilterParams(restart_spread=1.5), np.random.default_rng(0))


def test_mixture_emission_is_the_scaled_semi_continuous_density(hmms):
    """Li et al. Eq. 7 with the semi-continuous state density: sum_k c_sk N(o; theta * mu_k, var_k), per particle."""
    names = ["approach", "leave"]
    tables = SpotterTables.build(hmms, names)
    pf = ParticleFilter(tables, FilterParams(n_particles=64, n_fresh=4), np.random.default_rng(1))
    pf.reset()
    pf.select()
    pf.predict()
    x, y = np.array([0.6, -0.05]), 2
    got = pf.log_likelihood(x, y)
    mu, var = hmms.codebook_means_, hmms.codebook_vars_
    for n in range(len(got)):
        m = hmms.models_[names[pf.prim[n]]]
        comp = np.log(m.mixweights_[pf.state[n]]) - 0.5 * np.sum((x - mu * pf.theta[n]) ** 2 / var + np.log(var), axis=1)
        want = np.logaddexp.reduce(comp) + np.log(m.discrete_[pf.state[n], y])
        assert got[n] == pytest.approx(want, abs=1e-3)  # float32 densities
    with pytest.raises(ValueError, match="emission"):
        ParticleFilter(tables, FilterParams(emission="codebook"), np.random.default_rng(0))


def test_a_snapshot_is_not_changed_by_later_steps(hmms):
    # snapshots share the filter's arrays instead of copying them: the filter must never write them again
    tables = SpotterTables.build(hmms, ["approach", "leave"])
    x, y = _segment("leave", 14, np.random.default_rng(6))
    pf = ParticleFilter(tables, FilterParams(n_particles=200, n_fresh=10), np.random.default_rng(0))
    pf.reset()
    kept = []
    for t in range(len(x)):
        if t == 7:
            pf.reset()  # a new segment in the middle
        pf.step(x[t], int(y[t]))
        snap = pf.snapshot()
        kept.append((snap, [a.copy() for a in (snap.model, snap.state, snap.weight, snap.theta, snap.terminal)]))
    for snap, arrays in kept:
        for now, then in zip((snap.model, snap.state, snap.weight, snap.theta, snap.terminal), arrays):
            assert np.array_equal(now, then)
