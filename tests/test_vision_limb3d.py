"""3D hand-forearm pose from the trinocular workcell renders (Hahn et al. 2), on a few frames."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from core.vision import limb3d as L

N = 16


@pytest.fixture(scope="module")
def clip():
    from core.sim import workcell as wc
    from core.sim.workcell_render import JPEG_QUALITY, CameraRenderer

    sim = wc.simulate_sequence(5, "p3", "test", 40, video=True)
    rends = [CameraRenderer(c, 11 + k) for k, c in enumerate(sim.cameras)]
    frames = []
    for t in range(N):
        views = []
        for r in rends:
            im = r.frame(sim.truth[t], sim.shoulder[t], 1.0)
            _, enc = cv2.imencode(".jpg", im, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])  # as the MJPG video does
            views.append(cv2.imdecode(enc, cv2.IMREAD_COLOR))
        frames.append(views)
    return sim, frames


def _model(truth):
    return L.LimbModel(float(np.linalg.norm(truth[1] - truth[0])), float(np.linalg.norm(truth[2] - truth[1])))


def test_contour_points_lie_on_the_projected_cones(clip):
    sim, _ = clip
    T = sim.truth[0]
    cam = sim.cameras[0]
    uv, normal = L.contour_points(_model(T), T[None], cam, 4)
    assert uv.shape == normal.shape == (1, len(L.DEFAULT_CONES) * 2 * 4, 2)
    assert np.allclose(np.linalg.norm(normal[0], axis=1), 1.0)
    # each contour point is about one projected radius away from the projected axis
    f = cam.K[0, 0]
    depth = float(cam.depth(T[0]))
    first = uv[0, :8]
    axis_uv = cam.project(np.stack([T[0], T[1]]))
    a = axis_uv[1] - axis_uv[0]
    rel = first - axis_uv[0]
    d = np.abs(a[0] * rel[:, 1] - a[1] * rel[:, 0]) / np.linalg.norm(a)
    assert np.all(np.abs(d - f * 0.04 / depth) < 4.0)


def test_fit_converges_from_a_perturbed_pose(clip):
    """From 2 cm off per joint and axis the multi-view contour fit returns close to the truth."""
    sim, frames = clip
    T = sim.truth[0]
    imgs = L.grey_views(frames[0], 1.0)
    fitter = L.LimbFitter(sim.cameras, _model(T))
    fitter.learn_appearance(imgs, T)
    errs = []
    for seed in range(3):
        start = T + np.random.default_rng(seed).normal(0, 0.02, (3, 3))
        pose = fitter.fit(imgs, start, start)
        errs.append(np.linalg.norm(pose - T, axis=1))
        assert fitter.score(imgs, pose) > 0.5 * fitter.score(imgs, T)
    errs = np.mean(errs, axis=0)
    assert errs[1] < 0.025  # wrist
    assert errs[0] < 0.035  # elbow


def test_two_hypothesis_tracker_follows_the_limb(clip):
    sim, frames = clip
    T = sim.truth
    tracker = L.LimbTracker(sim.cameras, _model(T[0]), T[0])
    imgs0 = L.grey_views(frames[0], 1.0)
    tracker.fitter.learn_appearance(imgs0, T[0])
    wrist = []
    for t in range(N):
        pose = tracker.step(L.grey_views(frames[t], 1.0))
        wrist.append(float(np.linalg.norm(pose[1] - T[t, 1])))
    assert tracker.winner in (0, 1)
    assert np.median(wrist) < 0.03
    assert max(wrist) < 0.15  # no divergence


def test_coarse_initialisation_finds_the_limb(clip):
    sim, frames = clip
    sites = np.array(list(sim.meta.sites.values()))
    pose, model = L.initial_pose(lambda f: frames[f], sim.cameras, N, sites=sites)
    err = np.linalg.norm(pose - sim.truth[0], axis=1)
    assert err[0] < 0.12 and err[1] < 0.15  # coarse: elbow and wrist within a hand's length
    assert 0.15 < model.forearm_length < 0.45


@pytest.mark.xfail(strict=True, reason="from the coarse initialisation the wrist is off by ~5-10 cm; docs/results/vision.md")
def test_track_limb_meets_target(clip):
    sim, frames = clip
    sites = np.array(list(sim.meta.sites.values()))
    est = L.track_limb(lambda f: frames[f], sim.cameras, N, sites=sites)
    err = np.linalg.norm(est - sim.truth[:N], axis=2)
    assert np.sqrt(np.mean(err[:, 1] ** 2)) <= 0.02 and np.sqrt(np.mean(err[:, 0] ** 2)) <= 0.03
