"""Horn normalisation and the LDT (Hahn et al. Sec. 3.2)."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.geometry import absolute_orientation
from core.workcell.ldt import (
    ldt_batch,
    ldt_distance,
    ldt_from_match_bits,
    ldt_from_match_bits_table,
    ldt_similarity,
    match_matrix,
    pack_match_bits,
)
from core.workcell.normalise import align_pair, horn_rotation_batch, normalise_translation_scale
from core.workcell.reference import ReferenceBank, ReferenceTrajectory, sub_trajectory


def ldt_recursive(A, B, eps):
    """The LDT recursion written out literally (memoised), as the reference for everything else."""
    M = match_matrix(A, B, eps)

    @lru_cache(maxsize=None)
    def D(i, j):
        if i == 0:
            return j
        if j == 0:
            return i
        return min(D(i - 1, j - 1) + (0 if M[i - 1, j - 1] else 1), D(i - 1, j) + 1, D(i, j - 1) + 1)

    return D(len(A), len(B))


def test_horn_recovers_known_similarity():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(12, 3))
    R_true = Rotation.from_euler("zyx", [40, -25, 70], degrees=True).as_matrix()
    s_true, t_true = 1.7, np.array([0.3, -1.2, 2.0])
    B = s_true * A @ R_true.T + t_true
    sim = absolute_orientation(A, B)
    assert sim.scale == pytest.approx(s_true, rel=1e-9)
    np.testing.assert_allclose(sim.R, R_true, atol=1e-9)
    np.testing.assert_allclose(sim.t, t_true, atol=1e-9)
    # the normalisation used for matching: centred, unit RMS radius, Horn rotation -> identical point sets
    aligned, b_hat = align_pair(A, B)
    np.testing.assert_allclose(aligned, b_hat, atol=1e-9)


def test_batched_horn_agrees_with_scipy_align_vectors():
    rng = np.random.default_rng(1)
    W, K = 8, 50
    a = rng.normal(size=(W, 3))
    a_hat, _, _ = normalise_translation_scale(a)
    rots = Rotation.random(K, random_state=2).as_matrix()
    b = np.einsum("kij,wj->kwi", rots, a_hat) + rng.normal(0, 0.05, (K, W, 3))
    b_hat, _, _ = normalise_translation_scale(b)
    R = horn_rotation_batch(a_hat, b_hat, squarings=8)
    for k in range(K):
        ref, _ = Rotation.align_vectors(b_hat[k], a_hat)  # rotation taking a onto b
        np.testing.assert_allclose(R[k], ref.as_matrix(), atol=1e-6)
        np.testing.assert_allclose(R[k], absolute_orientation(a_hat, b_hat[k], with_scale=False).R, atol=1e-6)


def test_batched_horn_objective_close_to_exact_on_random_pairs():
    # the default 4 squarings trade a little optimality for speed; the objective stays within 1 %
    rng = np.random.default_rng(3)
    a_hat, _, _ = normalise_translation_scale(rng.normal(size=(8, 3)))
    b_hat, _, _ = normalise_translation_scale(rng.normal(size=(200, 8, 3)))
    R = horn_rotation_batch(a_hat, b_hat)
    got = np.einsum("kwi,kij,wj->k", b_hat, R, a_hat)
    exact = np.array([np.einsum("wi,ij,wj->", b_hat[k], absolute_orientation(a_hat, b_hat[k], with_scale=False).R, a_hat) for k in range(200)])
    assert np.all(got <= exact + 1e-9)
    assert np.mean(exact - got) < 0.01 * np.mean(np.abs(exact))


def test_scale_floor_keeps_stationary_windows_small():
    still = np.full((8, 3), 0.5) + 1e-4 * np.arange(8)[:, None]
    hat, _, scale = normalise_translation_scale(still, scale_floor=0.01)
    assert scale == pytest.approx(0.01)
    assert np.sqrt(np.mean(np.sum(hat**2, axis=1))) < 0.1


def test_ldt_equals_brute_force_recursion():
    rng = np.random.default_rng(4)
    for _ in range(300):
        m, n = rng.integers(1, 9, size=2)
        A, B = rng.normal(size=(m, 3)), rng.normal(size=(n, 3))
        eps = rng.uniform(0.3, 2.5)
        expected = ldt_recursive(A, B, eps)
        assert ldt_distance(A, B, eps) == expected
        bits = pack_match_bits(match_matrix(A, B, eps)[None])
        assert ldt_from_match_bits(bits, m)[0] == expected
        assert ldt_from_match_bits_table(bits, m)[0] == expected


def test_ldt_batch_matches_scalar():
    rng = np.random.default_rng(5)
    A = rng.normal(size=(8, 3))
    B = A[None] + rng.normal(0, 0.4, (64, 8, 3))
    got = ldt_batch(A, B, 0.5)
    assert got.tolist() == [ldt_distance(A, b, 0.5) for b in B]


def test_ldt_zero_on_identical_and_grows_with_perturbation():
    rng = np.random.default_rng(6)
    A = np.cumsum(rng.normal(0, 1.0, (8, 3)), axis=0)
    assert ldt_distance(A, A, 0.1) == 0
    assert ldt_similarity(A, A, 0.1) == 1.0
    means = []
    for sigma in (0.05, 0.3, 0.8, 2.0):
        B = A[None] + rng.normal(0, sigma, (200, 8, 3))
        means.append(float(ldt_batch(A, B, 0.5).mean()))
    assert means[0] < 0.5
    assert all(a < b for a, b in zip(means, means[1:])), means
    assert means[-1] > 6


def test_ldt_rejects_bad_threshold():
    with pytest.raises(ValueError, match="eps"):
        ldt_distance(np.zeros((2, 3)), np.zeros((2, 3)), 0.0)


def _bank(rng, W=8):
    refs = []
    for s in range(3):
        state_refs = []
        for r in range(2):
            n = 25 + 5 * r + 3 * s
            t = np.linspace(0, 1, n + 12)[:, None]
            pts = np.hstack([np.sin(3 * t + s), np.cos(2 * t * (r + 1)), t**2]) * 0.2 + rng.normal(0, 0.003, (n + 12, 3))
            state_refs.append(ReferenceTrajectory(pts, 12))
        refs.append(state_refs)
    return ReferenceBank(refs, W, phase_bins=16, time_scales=(0.8, 1.0, 1.2), horn_squarings=8), refs


def test_reference_bank_matches_per_particle_loop():
    rng = np.random.default_rng(7)
    bank, refs = _bank(rng)
    agree = total = 0
    for _ in range(10):
        window = refs[1][0].points[10:18] + rng.normal(0, 0.01, (8, 3))
        states = rng.integers(0, 3, 30)
        phases = rng.random(30)
        fast = bank.match(window, states, bank.phase_bin(phases), 0.5)
        slow = np.array([bank.match_loop(window, s, p, 0.5) for s, p in zip(states, phases)])
        agree += int(np.sum(np.abs(fast - slow) < 1e-9))
        total += 30
    # exact up to points that sit on the eps boundary
    assert agree / total > 0.97


def test_reference_sub_trajectory_at_phase():
    pts = np.arange(30, dtype=float)[:, None] * np.array([[1.0, 0.0, 0.0]])
    ref = ReferenceTrajectory(pts, prefix=10)
    sub0 = sub_trajectory(ref, 0.0, 1.0, 8)
    np.testing.assert_allclose(sub0[:, 0], np.arange(3, 11))  # ends at the segment's first frame
    sub1 = sub_trajectory(ref, 1.0, 1.0, 8)
    np.testing.assert_allclose(sub1[:, 0], np.arange(22, 30))
    slow = sub_trajectory(ref, 1.0, 1.25, 8)  # 25 % slower: same end, points 0.8 frames apart
    np.testing.assert_allclose(np.diff(slow[:, 0]), 0.8)
    assert slow[-1, 0] == pytest.approx(29.0)
