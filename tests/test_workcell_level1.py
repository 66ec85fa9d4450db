"""Kalman smoothing, window features and the level-1 classifiers (Hahn et al. Sec. 3.1, Eq. 1-3)."""

from __future__ import annotations

import numpy as np
import pytest

from core.workcell.classifiers import (
    MahalanobisKnownClassifier,
    PathKnownClassifier,
    PolynomialClassifier,
    fuse_discriminants,
    normalise_discriminant,
    quadratic_expansion,
)
from core.workcell.features import (
    all_windows,
    approach_features,
    segment_distances,
    site_distances,
    sliding_window,
    transfer_features,
    transfer_features_batch,
)
from core.workcell.smoothing import KalmanParams, WristSmoother, smooth_track


def _smooth_motion(T=300, dt=0.071, seed=0):
    t = np.arange(T) * dt
    return np.stack([0.25 * np.sin(0.9 * t), 0.15 * np.cos(1.4 * t), 1.0 + 0.05 * np.sin(2.1 * t)], axis=1)


def _rmse(est, truth):
    ok = np.all(np.isfinite(est), axis=1)
    return float(np.sqrt(np.mean(np.sum((est[ok] - truth[ok]) ** 2, axis=1))))


def test_kalman_lowers_error_on_noisy_tracks():
    truth = _smooth_motion()
    rng = np.random.default_rng(1)
    noisy = truth + rng.normal(0, 0.012, truth.shape)
    causal = smooth_track(noisy, 0.071)
    rts = smooth_track(noisy, 0.071, rts=True)
    assert _rmse(causal, truth) < 0.9 * _rmse(noisy, truth)
    assert _rmse(rts, truth) < 0.8 * _rmse(causal, truth)


def test_kalman_on_simulated_workcell_tracks():
    # the simulator's tracker noise is temporally correlated (AR(1)) with outliers: the causal filter
    # can only take off the jitter, the RTS smoother removes clearly more
    from core.sim.workcell import simulate_sequence

    raw = causal = rts = 0.0
    for seed, person in ((1, "p3"), (2, "p1")):
        seq = simulate_sequence(seed, person, "test", 300, gaps=False)
        truth = seq.truth[:, 1]
        raw += _rmse(seq.limb.wrist, truth)
        causal += _rmse(smooth_track(seq.limb.wrist, 0.071), truth)
        rts += _rmse(smooth_track(seq.limb.wrist, 0.071, rts=True), truth)
    assert causal <= raw
    assert rts < 0.92 * raw


def test_streaming_smoother_equals_batch_causal():
    truth = _smooth_motion(80)
    noisy = truth + np.random.default_rng(2).normal(0, 0.01, truth.shape)
    sm = WristSmoother(0.071)
    stream = np.array([sm.step(z) for z in noisy])
    np.testing.assert_allclose(stream, smooth_track(noisy, 0.071))


def test_gaps_are_bridged_by_prediction_not_measured():
    truth = _smooth_motion(120)
    noisy = truth + np.random.default_rng(3).normal(0, 0.005, truth.shape)
    noisy[40:46] = np.nan  # shorter than max_gap: bridged
    noisy[80:100] = np.nan  # longer: the track is lost, then restarts
    out = smooth_track(noisy, 0.071, KalmanParams(max_gap=8))
    assert np.all(np.isfinite(out[40:46]))
    assert np.max(np.linalg.norm(out[40:46] - truth[40:46], axis=1)) < 0.05
    assert np.all(np.isfinite(out[80:88])) and np.all(np.isnan(out[88:100]))
    # the first measurement after a lost track starts a fresh track at that measurement
    np.testing.assert_allclose(out[100], noisy[100])
    rts = smooth_track(noisy, 0.071, KalmanParams(max_gap=8), rts=True)
    assert np.all(np.isfinite(rts[40:46])) and np.all(np.isnan(rts[80:100]))


def test_kalman_params_validate():
    with pytest.raises(ValueError, match="measurement_std"):
        KalmanParams(measurement_std=0)
    with pytest.raises(ValueError, match="dt"):
        WristSmoother(0.0)


def test_window_and_features():
    track = np.cumsum(np.ones((20, 3)) * [0.01, 0.0, 0.0], axis=0)
    Z = sliding_window(track, 10, 8)
    np.testing.assert_allclose(Z, track[3:11])
    with pytest.raises(ValueError, match="window"):
        sliding_window(track, 3, 8)
    travelled, angle = transfer_features(Z)
    assert travelled == pytest.approx(0.07)
    assert angle == pytest.approx(0.0, abs=1e-6)
    zigzag = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=float)
    assert transfer_features(zigzag)[1] == pytest.approx(np.pi / 2)
    wins = all_windows(track, 8)
    assert wins.shape == (13, 8, 3)
    np.testing.assert_allclose(transfer_features_batch(wins)[5], transfer_features(wins[5]))
    sites = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    np.testing.assert_allclose(site_distances(Z, sites), [0.04, 1.0 - 0.11])


def test_quadratic_expansion_terms():
    p = quadratic_expansion(np.array([[2.0, 3.0]]))
    np.testing.assert_allclose(p, [[1, 2, 3, 4, 6, 9]])


def test_polynomial_classifier_equals_closed_form_least_squares():
    rng = np.random.default_rng(4)
    X = rng.normal(size=(200, 3)) * [1.0, 5.0, 0.1] + [0, 2, 1]
    y = np.where(X[:, 0] ** 2 + 0.1 * X[:, 1] > 1.0, "a", np.where(X[:, 2] > 1.0, "b", "c"))
    clf = PolynomialClassifier(ridge=0.0).fit(X, y, ["a", "b", "c"])
    Z = (X - X.mean(axis=0)) / X.std(axis=0)
    P = quadratic_expansion(Z)
    Y = np.stack([(y == c).astype(float) for c in "abc"], axis=1)
    A, *_ = np.linalg.lstsq(P, Y, rcond=None)
    np.testing.assert_allclose(clf.coef_, A, atol=1e-8)
    np.testing.assert_allclose(clf.decision_function(X), P @ A, atol=1e-8)
    # least squares with a constant term: the raw discriminants sum to one
    np.testing.assert_allclose(clf.decision_function(X).sum(axis=1), 1.0, atol=1e-8)
    # learns the quadratic boundary
    assert np.mean(np.array(["abc"[i] for i in clf.decision_function(X).argmax(axis=1)]) == y) > 0.8
    # one-sample path and JSON round trip agree
    again = PolynomialClassifier.from_dict(clf.to_dict())
    np.testing.assert_allclose(again.predict_one(X[7]), clf.predict_normalised(X[7:8])[0])


def test_polynomial_classifier_errors():
    with pytest.raises(ValueError, match="no training samples of class"):
        PolynomialClassifier().fit(np.zeros((3, 2)), ["a", "a", "a"], ["a", "b"])
    with pytest.raises(ValueError, match="labels"):
        PolynomialClassifier().fit(np.zeros((3, 2)), ["a", "b"])


def test_normalise_discriminant_and_fusion_eq3():
    np.testing.assert_allclose(normalise_discriminant(np.array([1.2, -0.3, 0.2])), [1 / 1.2, 0, 0.2 / 1.2])
    np.testing.assert_allclose(normalise_discriminant(np.array([-1.0, -1.0])), [0.5, 0.5])
    d_trans, d_known = 0.3, 0.8
    d_work = np.array([[0.1, 0.6, 0.2, 0.1]])
    out = fuse_discriminants(np.array([d_trans]), np.array([d_known]), d_work)[0]
    expected = np.array([1 - d_known, d_known * d_trans, *(d_known * (1 - d_trans) * d_work[0])])
    np.testing.assert_allclose(out, expected / expected.sum())
    assert out.sum() == pytest.approx(1.0)


def test_mahalanobis_known_classifier():
    rng = np.random.default_rng(5)
    n = 400
    site_dist = np.abs(rng.normal(0.03, 0.01, (n, 2))) + [[0.0, 0.3]]
    d_work = np.tile([0.9, 0.1], (n, 1))
    clf = MahalanobisKnownClassifier(quantile=0.99).fit(d_work, site_dist)
    assert clf.mean_[0] == pytest.approx(site_dist[:, 0].mean())
    near = clf.d_known(np.array([[0.9, 0.1]]), np.array([[0.02, 0.3]]))
    far = clf.d_known(np.array([[0.9, 0.1]]), np.array([[0.40, 0.3]]))
    assert near[0] == pytest.approx(1.0) and far[0] < 0.01
    # 99 % of the training's known motion is accepted without doubt
    assert np.mean(clf.d_known(d_work, site_dist) == 1.0) >= 0.985
    again = MahalanobisKnownClassifier.from_dict(clf.to_dict())
    np.testing.assert_allclose(again.d_known(d_work, site_dist), clf.d_known(d_work, site_dist))


def test_mahalanobis_displacement_vectors_know_directions():
    # known motion leaves site 0 along +x only: the same distance along +z is unknown
    rng = np.random.default_rng(6)
    n = 500
    along = np.abs(rng.normal(0, 0.08, n))
    disp0 = np.stack([along, rng.normal(0, 0.005, n), rng.normal(0, 0.005, n)], axis=1)
    disp = np.stack([disp0, disp0 + [0.3, 0.0, 0.0]], axis=1)  # (n, 2 sites, 3)
    d_work = np.tile([0.9, 0.1], (n, 1))
    clf = MahalanobisKnownClassifier(quantile=0.99).fit(d_work, disp)
    probe = np.array([[[0.15, 0.0, 0.0], [0.45, 0.0, 0.0]], [[0.0, 0.0, 0.15], [0.3, 0.0, 0.15]]])
    known = clf.d_known(np.tile([0.9, 0.1], (2, 1)), probe)
    assert known[0] > 0.9 and known[1] < 0.01
    again = MahalanobisKnownClassifier.from_dict(clf.to_dict())
    np.testing.assert_allclose(again.d_known(np.tile([0.9, 0.1], (2, 1)), probe), known)


def test_segment_distances_and_position_along():
    starts = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
    ends = np.array([[1.0, 0.0, 0.0], [1.0, 1.0, 1.0]])  # the second is a point
    pts = np.array([[0.5, 0.2, 0.0], [-0.3, 0.0, 0.4], [2.0, 0.0, 0.0]])
    r, s = segment_distances(pts, starts, ends)
    np.testing.assert_allclose(r[:, 0], [0.2, 0.5, 1.0])
    np.testing.assert_allclose(s[:, 0], [0.5, 0.0, 1.0])
    np.testing.assert_allclose(r[:, 1], np.linalg.norm(pts - 1.0, axis=1))


def test_approach_features_progress_and_heading():
    sites = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    towards = np.linspace([0.0, 0.0, 0.5], [0.4, 0.0, 0.2], 8)  # down and towards site 0
    progress, heading = approach_features(towards[None], sites)
    r0, r1 = np.linalg.norm(sites[0] - towards[0]), np.linalg.norm(sites[0] - towards[-1])
    assert progress[0, 0] == pytest.approx(r0 - r1) and progress[0, 0] > 0.3
    assert 0.9 < heading[0, 0] < 1.0 and heading[0, 1] < 0.3
    # on the floor plane the descent does not count: straight at site 0
    _, flat = approach_features(towards[None], sites, horizontal=True)
    assert flat[0, 0] == pytest.approx(1.0) and flat[0, 1] == pytest.approx(0.0, abs=1e-12)


def test_path_classifier_allows_the_arc_mid_way_but_not_near_the_sites():
    # known motion: close to the path near its ends, arcing up to ~0.1 m away in the middle
    rng = np.random.default_rng(7)
    s = rng.random(3000)
    r = np.abs(0.02 + 0.08 * np.sin(np.pi * s) + rng.normal(0, 0.01 + 0.01 * np.sin(np.pi * s)))
    clf = PathKnownClassifier(quantile=1.0).fit(r, s)
    assert clf.mean_[1] == pytest.approx(0.08, abs=0.01)
    assert np.all(clf.d_known(r, s) == 1.0)  # quantile 1: all the training's known motion accepted
    near_site, mid_way = clf.d_known(np.array([0.12, 0.12]), np.array([0.02, 0.5]))
    assert near_site < 0.5 < mid_way
    again = PathKnownClassifier.from_dict(clf.to_dict())
    np.testing.assert_allclose(again.d_known(r[:50], s[:50]), clf.d_known(r[:50], s[:50]))
    with pytest.raises(ValueError, match="path classifier"):
        PathKnownClassifier().fit(r[:3], s[:3])
