"""Semi-continuous left-right HMMs (core/hmm.py), hmmlearn-style checks."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from core.hmm import LeftRightHMM, TiedMixtureHMMSet, left_right_masks, logsumexp


def _make_sequences(rng, means, n=15, lo=8, hi=16, symbols=True):
    out = []
    S = len(means)
    for _ in range(n):
        T = int(rng.integers(lo, hi))
        q = np.minimum(np.arange(T) * S // T, S - 1)
        x = np.stack([np.asarray(means)[q] + rng.normal(0, 0.1, T), rng.normal(0, 0.05, T)], 1)
        y = (q % 3).astype(np.int64) if symbols else None
        out.append((x, y))
    return out


@pytest.fixture(scope="module")
def trained():
    rng = np.random.default_rng(0)
    seqs = {"up": _make_sequences(rng, [0.0, 1.0, 2.0]), "down": _make_sequences(rng, [2.0, 1.0, 0.0])}
    hmms, report = TiedMixtureHMMSet.fit(seqs, n_states=3, n_codebook=6, n_symbols=3, max_jump=1, n_iter=40, tol=1e-6, seed=1)
    return hmms, report, seqs


def _brute_force_loglik(hmms, name, x, y):
    m = hmms.models_[name]
    lb = hmms.emission_logprob(name, x, y)
    S, T = m.n_states, x.shape[0]
    total = 0.0
    for path in itertools.product(range(S), repeat=T):
        p = m.startprob_[path[0]] * math.exp(lb[0, path[0]])
        for t in range(1, T):
            p *= m.transmat_[path[t - 1], path[t]] * math.exp(lb[t, path[t]])
        total += p * m.endprob_[path[-1]]
    return math.log(total) if total > 0 else -math.inf


def test_forward_equals_brute_force_enumeration(trained):
    hmms, _, seqs = trained
    rng = np.random.default_rng(5)
    for T in (1, 3, 5):
        x = np.stack([rng.uniform(0, 2, T), rng.normal(0, 0.05, T)], 1)
        y = rng.integers(0, 3, T)
        for name in hmms.names:
            got = hmms.log_likelihood(name, x, y)
            want = _brute_force_loglik(hmms, name, x, y)
            if math.isinf(want):
                assert math.isinf(got) and got < 0
            else:
                assert got == pytest.approx(want, rel=1e-9, abs=1e-9)


def test_em_log_likelihood_never_decreases(trained):
    _, report, _ = trained
    ll = np.asarray(report.log_likelihood)
    assert len(ll) >= 3
    assert np.all(np.diff(ll) >= -1e-6 * np.abs(ll[:-1]).max())


def test_left_right_zeros_survive_training(trained):
    hmms, _, _ = trained
    start_mask, trans_mask, end_mask = left_right_masks(3, 1)
    for m in hmms.models_.values():
        assert np.all(m.transmat_[~trans_mask] == 0.0)
        assert np.all(m.startprob_[~start_mask] == 0.0)
        assert np.all(m.endprob_[~end_mask] == 0.0)
        assert np.allclose(m.transmat_.sum(axis=1) + m.endprob_, 1.0)
        assert m.finalprob_.sum() == pytest.approx(1.0)


def test_models_discriminate_their_own_data(trained):
    hmms, _, seqs = trained
    for x, y in seqs["up"][:5]:
        assert hmms.log_likelihood("up", x, y) > hmms.log_likelihood("down", x, y)
    for x, y in seqs["down"][:5]:
        assert hmms.log_likelihood("down", x, y) > hmms.log_likelihood("up", x, y)


def test_viterbi_path_is_monotone_and_consistent(trained):
    hmms, _, seqs = trained
    x, y = seqs["up"][0]
    lp, path = hmms.decode("up", x, y)
    assert np.all(np.diff(path) >= 0)
    assert lp <= hmms.log_likelihood("up", x, y) + 1e-9


def test_empty_and_length_one_sequences():
    rng = np.random.default_rng(2)
    # a 3-state strict left-right model cannot emit fewer than 3 frames: such segments are skipped, counted
    seqs = {"a": _make_sequences(rng, [0.0, 1.0, 2.0], n=6) + [(np.zeros((0, 2)), np.zeros(0, dtype=np.int64)), (np.zeros((1, 2)), np.zeros(1, dtype=np.int64))]}
    hmms, report = TiedMixtureHMMSet.fit(seqs, n_states=3, n_codebook=4, n_symbols=3, n_iter=5)
    assert report.skipped["a"] == 2
    assert hmms.log_likelihood("a", np.zeros((0, 2)), np.zeros(0, dtype=np.int64)) == -math.inf
    assert hmms.log_likelihood("a", np.zeros((1, 2)), np.zeros(1, dtype=np.int64)) == -math.inf
    # a one-state model handles length-1 segments
    one = {"b": [(rng.normal(0, 1, (1, 2)), None) for _ in range(5)] + [(rng.normal(0, 1, (4, 2)), None)]}
    h1, rep1 = TiedMixtureHMMSet.fit(one, n_states=1, n_codebook=2, n_iter=5)
    assert rep1.skipped["b"] == 0
    assert math.isfinite(h1.log_likelihood("b", np.zeros((1, 2))))


def test_variance_floor_holds_on_degenerate_data():
    x = np.zeros((10, 2))
    x[:, 0] = np.linspace(0, 1, 10)  # the second dimension has zero variance
    hmms, _ = TiedMixtureHMMSet.fit({"a": [(x, None)] * 3}, n_states=2, n_codebook=3, n_iter=5)
    assert np.all(hmms.codebook_vars_ > 0)
    assert np.all(np.isfinite(hmms.codebook_vars_))


def test_effective_gaussian_is_moment_matched(trained):
    hmms, _, _ = trained
    name = hmms.names[0]
    mean, var = hmms.effective_gaussians(name)
    c = hmms.models_[name].mixweights_
    mu = hmms.codebook_means_
    assert np.allclose(mean, c @ mu)
    # law of total variance, checked by sampling the mixture of state 0
    rng = np.random.default_rng(0)
    k = rng.choice(len(c[0]), size=200_000, p=c[0])
    samples = mu[k] + rng.normal(size=(len(k), mu.shape[1])) * np.sqrt(hmms.codebook_vars_[k])
    assert np.allclose(samples.var(axis=0), var[0], rtol=0.05, atol=1e-4)


def test_json_and_npz_round_trip(trained, tmp_path):
    hmms, _, seqs = trained
    x, y = seqs["up"][1]
    hmms.save_json(tmp_path / "h.json")
    hmms.save_npz(tmp_path / "h.npz")
    for back in (TiedMixtureHMMSet.load_json(tmp_path / "h.json"), TiedMixtureHMMSet.load_npz(tmp_path / "h.npz")):
        assert back.names == hmms.names
        assert back.log_likelihood("up", x, y) == pytest.approx(hmms.log_likelihood("up", x, y))
    with np.load(tmp_path / "h.npz", allow_pickle=False) as z:  # no pickled objects inside
        assert all(z[k].dtype != object for k in z.files)


def test_bad_input_gets_clear_errors(trained):
    hmms, _, _ = trained
    with pytest.raises(ValueError, match="shape"):
        hmms.log_likelihood("up", np.zeros((3, 5)), np.zeros(3, dtype=np.int64))
    with pytest.raises(ValueError, match="discrete"):
        hmms.log_likelihood("up", np.zeros((3, 2)), np.array([0, 1, 7]))
    with pytest.raises(ValueError, match="format"):
        TiedMixtureHMMSet.from_dict({"format": "something/else"})
    bad = LeftRightHMM(np.array([0.5, 0.6]), np.eye(2) * 0.5, np.array([0.5, 0.5]), np.full((2, 1), 1.0), np.zeros((2, 0)))
    with pytest.raises(ValueError, match="startprob"):
        TiedMixtureHMMSet(np.zeros((1, 2)), np.ones((1, 2)), {"m": bad}, 0)
    with pytest.raises(ValueError, match="no models"):
        TiedMixtureHMMSet.fit({}, n_states=2)


def test_logsumexp_all_minus_infinity_is_minus_infinity():
    a = np.full((2, 3), -np.inf)
    assert np.all(logsumexp(a, axis=1) == -np.inf)


def test_window_likelihood_is_the_forward_with_free_start_and_no_exit(trained):
    hmms, _, seqs = trained
    x, y = seqs["up"][0]
    m = hmms.models_["up"]
    lb = hmms.emission_logprob("up", x, y)
    S, T = m.n_states, len(x)
    total = 0.0
    for path in itertools.product(range(S), repeat=min(T, 4)):
        p = math.exp(lb[0, path[0]]) / S
        for t in range(1, len(path)):
            p *= m.transmat_[path[t - 1], path[t]] * math.exp(lb[t, path[t]])
        total += p
    assert hmms.window_log_likelihood("up", x[:4], y[:4]) == pytest.approx(math.log(total), rel=1e-9)
    # a window cut from the middle of a primitive fits its own model better than the reversed one
    assert hmms.window_log_likelihood("up", x[4:], y[4:]) > hmms.window_log_likelihood("down", x[4:], y[4:])


def test_mixture_prior_pulls_state_weights_towards_the_models_pooled_weights():
    """MAP mixture weights (Dirichlet prior on the model's pooled weights): a state also covers the
    codebook entries its neighbours use, in proportion to the prior's pseudo-frames; 0 is plain ML."""
    rng = np.random.default_rng(3)
    seqs = {"up": _make_sequences(rng, [0.0, 1.0, 2.0], n=4)}
    kw = dict(n_states=3, n_codebook=3, n_symbols=3, max_jump=1, n_iter=10, seed=1)
    ml, _ = TiedMixtureHMMSet.fit(seqs, **kw)
    mild, _ = TiedMixtureHMMSet.fit(seqs, mixture_prior=5.0, **kw)
    strong, _ = TiedMixtureHMMSet.fit(seqs, mixture_prior=1e6, **kw)

    def spread(h):  # the mean (over states) weight off each state's main codebook entry
        c = h.models_["up"].mixweights_
        return float((1.0 - c.max(axis=1)).mean())

    assert spread(ml) < spread(mild) < spread(strong)
    c = strong.models_["up"].mixweights_
    np.testing.assert_allclose(c, np.broadcast_to(c.mean(axis=0), c.shape), atol=1e-3)  # every state the pooled weights
    np.testing.assert_allclose(c.sum(axis=1), 1.0)
    with pytest.raises(ValueError, match="mixture_prior"):
        TiedMixtureHMMSet.fit(seqs, mixture_prior=-1.0, **kw)


def test_codebook_restarts_keep_the_tightest_clustering():
    """Several k-means++ seedings: the codebook with the smallest within-cluster spread wins (never worse than one)."""
    from core.hmm import _kmeans_codebook

    rng = np.random.default_rng(3)
    centres = rng.uniform(-5, 5, size=(6, 2))
    x = np.concatenate([c + 0.3 * rng.standard_normal((40, 2)) for c in centres])
    floor = np.full(2, 1e-4)

    def spread(means: np.ndarray) -> float:
        return float(np.sum(np.min(((x[:, None, :] - means[None]) ** 2).sum(-1), axis=1)))

    one = [spread(_kmeans_codebook(x, 6, np.random.default_rng(s), floor)[0]) for s in range(6)]
    many = [spread(_kmeans_codebook(x, 6, np.random.default_rng(s), floor, restarts=6)[0]) for s in range(6)]
    assert all(m <= o + 1e-9 for m, o in zip(many, one))  # each run's first seeding is the single run's
    # one restart is the plain seeding, draw for draw
    a = _kmeans_codebook(x, 6, np.random.default_rng(1), floor)
    b = _kmeans_codebook(x, 6, np.random.default_rng(1), floor, restarts=1)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
