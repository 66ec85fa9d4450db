"""The task layer (Li et al. Eq. 9-10)."""

from __future__ import annotations

import numpy as np
import pytest

from core.tabletop.tasks import TaskLayer

WATER = ["take/cup", "water/plant", "put/cup"]
TEA = ["take/cup", "put/cup", "take/tea", "pour/cup", "put/tea"]
COFFEE = ["take/cup", "put/cup", "take/milk", "pour/cup", "put/milk"]


@pytest.fixture(scope="module")
def layer():
    seqs = {"water": [WATER] * 6, "tea": [TEA] * 4 + [TEA + ["take/sugar", "pour/cup"]] * 3, "coffee": [COFFEE] * 6 + [COFFEE[:2] + ["take/sugar", "pour/cup"]] * 2}
    return TaskLayer.fit(seqs)


def test_training_sequences_are_recognised(layer):
    assert layer.decide(WATER)[0] == "water"
    assert layer.decide(TEA)[0] == "tea"
    assert layer.decide(COFFEE)[0] == "coffee"
    assert layer.decide(TEA + ["take/sugar", "pour/cup"])[0] == "tea"


def test_one_detection_error_keeps_the_task(layer):
    assert layer.decide(["take/cup", "put/cup", "take/tea", "put/tea"])[0] == "tea"  # a deletion
    assert layer.decide(["take/cup", "water/plant", "put/milk", "put/cup"])[0] == "water"  # an insertion


def test_random_primitive_sequences_are_rejected(layer):
    """Most random sequences are rejected (Eq. 10's null); the few accepted ones happen to follow a task's transitions."""
    rng = np.random.default_rng(0)
    rejected = 0
    for _ in range(200):
        seq = list(rng.choice(layer.symbols, size=int(rng.integers(3, 8))))
        rejected += layer.decide(seq)[0] is None
    assert rejected >= 140
    # the learned thresholds Th_i do part of that work: with Th_i = 0 fewer are rejected
    zero = TaskLayer(layer.symbols, layer.tasks, layer.models, layer.random_model, np.zeros(len(layer.tasks)), layer.smoothing)
    rng = np.random.default_rng(0)
    rejected_zero = sum(zero.decide(list(rng.choice(layer.symbols, size=int(rng.integers(3, 8)))))[0] is None for _ in range(200))
    assert np.all(layer.thresholds > 0) and rejected_zero < rejected


def test_scores_are_the_eq9_log_likelihood_ratio(layer):
    code = layer.encode(TEA)
    s = layer.scores(TEA)
    for i, m in enumerate(layer.models):
        assert s[i] == pytest.approx(m.log_prob(code) - layer.random_model.log_prob(code))


def test_empty_sequence_is_rejected(layer):
    assert layer.decide([])[0] is None


def test_top_down_prediction(layer):
    assert layer.predict_next([], skip=0) == {"take/cup"}
    assert layer.predict_next(["take/cup"], skip=0) == {"water/plant", "put/cup"}


def test_top_down_prediction_tolerates_a_missed_primitive(layer):
    # after take cup, put cup: a missed "take tea" must not lock the prediction on it
    nxt = layer.predict_next(["take/cup", "put/cup"], skip=1)
    assert {"take/tea", "take/milk", "take/sugar", "pour/cup"} <= nxt
    assert "put/cup" not in nxt and "water/plant" not in nxt
    assert layer.predict_next([], skip=1) == {"take/cup", "water/plant", "put/cup"}
    with pytest.raises(ValueError, match="skip"):
        layer.predict_next([], skip=-1)


def test_round_trip_and_errors(layer):
    back = TaskLayer.from_dict(layer.to_dict())
    assert np.allclose(back.scores(TEA), layer.scores(TEA))
    with pytest.raises(ValueError, match="no task sequences"):
        TaskLayer.fit({})
    with pytest.raises(ValueError, match="format"):
        TaskLayer.from_dict({"format": "x"})


def test_detection_channel_is_the_sum_over_inserted_subsets():
    import itertools
    import math

    from core.tabletop.tasks import MarkovChain

    rng = np.random.default_rng(1)
    V, eps = 4, 0.15
    chain = MarkovChain.fit([list(rng.integers(0, V, int(rng.integers(1, 6)))) for _ in range(20)], V, 0.1)
    for seq in ([0], [1, 2], [3, 0, 2, 1], [2, 2, 2]):
        total = 0.0
        for keep in itertools.product([False, True], repeat=len(seq)):
            kept = [o for o, k in zip(seq, keep) if k]
            p_kept = math.exp(chain.log_prob(kept)) if kept else float(chain.endprob.min())
            total += p_kept * (1 - eps) ** len(kept) * (eps / V) ** (len(seq) - len(kept))
        assert chain.log_prob(seq, eps) == pytest.approx(math.log(total), rel=1e-12)
        assert chain.log_prob(seq, 0.0) == chain.log_prob(seq)


def test_detection_channel_tolerates_an_insertion_that_vetoes_plain_eq9():
    seqs = {"tea": [TEA] * 5, "coffee": [COFFEE] * 5}
    spurious = TEA[:2] + ["take/milk"] + TEA[2:]  # a pass-by of the carton spotted as a take
    plain = TaskLayer.fit(seqs, threshold_fraction=0.0)
    channel = TaskLayer.fit(seqs, threshold_fraction=0.0, insertion=0.1)
    assert plain.decide(spurious)[0] != "tea"
    assert channel.decide(spurious)[0] == "tea"
    assert channel.decide(TEA)[0] == "tea" and channel.decide(COFFEE)[0] == "coffee"
    # a missed primitive: water plant lost between take cup and put cup; plain Eq. 9 scores all three tasks
    # alike, the channel points to water (still below the random model: tea and coffee begin the same way)
    water = {**seqs, "water": [WATER] * 5}
    missed = ["take/cup", "put/cup"]
    plain_s = TaskLayer.fit(water, threshold_fraction=0.0).scores(missed)
    both = TaskLayer.fit(water, threshold_fraction=0.0, insertion=0.1, deletion=0.1)
    assert np.ptp(plain_s) < 0.05
    assert both.tasks[int(np.argmax(both.scores(missed)))] == "water" and np.sort(both.scores(missed))[-2] < np.max(both.scores(missed)) - 1.0
    back = TaskLayer.from_dict(channel.to_dict())
    assert back.insertion == 0.1 and np.allclose(back.scores(spurious), channel.scores(spurious))
    old = channel.to_dict()
    del old["insertion"]  # saved before the channel existed: Eq. 9 as printed
    assert TaskLayer.from_dict(old).insertion == 0.0
    with pytest.raises(ValueError, match="insertion"):
        TaskLayer.fit(seqs, insertion=1.0)
    with pytest.raises(ValueError, match="deletion"):
        TaskLayer.fit(seqs, deletion=-0.1)


def test_detection_channel_still_rejects_random_sequences(layer):
    seqs = {"water": [WATER] * 6, "tea": [TEA] * 4 + [TEA + ["take/sugar", "pour/cup"]] * 3, "coffee": [COFFEE] * 6 + [COFFEE[:2] + ["take/sugar", "pour/cup"]] * 2}
    channel = TaskLayer.fit(seqs, insertion=0.1, deletion=0.1)
    rng = np.random.default_rng(0)
    rejected = sum(channel.decide(list(rng.choice(channel.symbols, size=int(rng.integers(3, 8)))))[0] is None for _ in range(200))
    assert rejected >= 130  # plain Eq. 9: >= 140 (test above); a channel that forgives errors accepts a few more


def test_detection_channel_deletions_are_the_sum_over_true_sequences():
    import itertools
    import math

    from core.tabletop.tasks import MarkovChain

    V, delta = 2, 0.2
    chain = MarkovChain(np.array([0.7, 0.3]), np.array([[0.2, 0.4], [0.5, 0.1]]), np.array([0.4, 0.4]), np.ones(V, bool), np.ones((V, V), bool))

    def embeddings(o, z):  # ways to read o as a subsequence of z
        ways = [1] + [0] * len(o)
        for s in z:
            for k in range(len(o), 0, -1):
                if o[k - 1] == s:
                    ways[k] += ways[k - 1]
        return ways[len(o)]

    for obs in ([0], [1, 0], [0, 0, 1]):
        total = 0.0
        for m in range(1, 15):  # true sequences up to 14 primitives (the rest weighs < 0.1 %)
            for z in itertools.product(range(V), repeat=m):
                pz = math.exp(chain.log_prob(list(z)))
                total += pz * embeddings(obs, z) * (1 - delta) ** len(obs) * delta ** (m - len(obs))
        assert chain.log_prob(obs, deletion=delta) == pytest.approx(math.log(total), abs=2e-3)
    pi, trans, end, none = chain.with_missed(delta)
    assert pi.sum() + none == pytest.approx(1.0) and np.allclose(trans.sum(axis=1) + end, 1.0)
