"""3D hand-forearm pose from the trinocular workcell renders (Hahn et al. 2), on a short clip with a lighting step."""

from __future__ import annotations

import copy

import cv2
import numpy as np
import pytest

from core.vision import limb3d as L

START = 120  # the clip: frames START .. START + N of the sequence (the first 120 keep the elbow under the sleeve)
N = 40
STEP_FRAME = 16  # a lamp dims by 20 % at this frame of the clip (on top of the renderer's own drift)


SEQUENCE = 240  # the background is learnt from frames spread over this much of the sequence, as the pipeline does


def _renderer(sim, gains):
    from core.sim.workcell_render import JPEG_QUALITY, CameraRenderer

    rends = [CameraRenderer(c, 11 + k, sim.style.thickness) for k, c in enumerate(sim.cameras)]

    def frame(t):
        views = []
        for r in rends:
            im = r.frame(sim.truth[t], sim.shoulder[t], float(gains[t]))
            _, enc = cv2.imencode(".jpg", im, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])  # as the MJPG video does
            views.append(cv2.imdecode(enc, cv2.IMREAD_COLOR))
        return views

    return frame


@pytest.fixture(scope="module")
def clip():
    from core.sim import workcell as wc
    from core.sim.workcell_render import lighting_gain

    sim = wc.simulate_sequence(5, "p3", "test", SEQUENCE, video=True)
    gains = lighting_gain(SEQUENCE, np.random.default_rng(np.random.SeedSequence([sim.seed, 31])))
    gains = gains * np.where(np.arange(SEQUENCE) >= START + STEP_FRAME, 0.8, 1.0)
    render = _renderer(sim, gains)
    frames = [render(START + t) for t in range(N)]
    cfg = L.LimbFitConfig(background_frames=16)
    evidence = L.LimbEvidence.learn(lambda f: frames[f - START] if START <= f < START + N else render(f), SEQUENCE, cfg)
    return sim, sim.truth[START:START + N], frames, evidence, cfg


def _model(truth):
    return L.LimbModel(float(np.linalg.norm(truth[1] - truth[0])), float(np.linalg.norm(truth[2] - truth[1])))


def _rmse_cm(est, truth):
    err = np.linalg.norm(est - truth, axis=2)
    return 100 * np.sqrt(np.mean(err**2, axis=0)), 100 * err.max(axis=0)


def test_contour_points_lie_on_the_projected_cones(clip):
    sim, truth, *_ = clip
    T = truth[0]
    cam = sim.cameras[0]
    uv, normal = L.contour_points(_model(T), T[None], cam, 4)
    assert uv.shape == normal.shape == (1, len(L.DEFAULT_CONES) * 2 * 4 + 4, 2)
    assert np.allclose(np.linalg.norm(normal[0], axis=1), 1.0)
    # the first cone's side points are about one projected radius away from the projected axis
    f = cam.K[0, 0]
    depth = float(cam.depth(T[0]))
    axis_uv = cam.project(np.stack([T[0], T[1]]))
    a = axis_uv[1] - axis_uv[0]
    rel = uv[0, :8] - axis_uv[0]
    d = np.abs(a[0] * rel[:, 1] - a[1] * rel[:, 0]) / np.linalg.norm(a)
    assert np.all(np.abs(d - f * 0.04 / depth) < 4.0)
    # the finger tip (last point) lies beyond the hand centre, its normal pointing away from the elbow
    tip_dir = uv[0, -1] - cam.project(T[2])
    assert tip_dir @ normal[0, -1] > 0 and tip_dir @ (cam.project(T[2]) - cam.project(T[0])) > 0


def test_limb_probability_separates_the_limb_and_ignores_the_lighting_step(clip):
    """Inside the true model the limb probability is high, just outside low, before and after the 20 % step."""
    sim, truth, frames, evidence, _ = clip
    fitter = L.LimbFitter(sim.cameras, _model(truth[0]))
    for t in (STEP_FRAME - 2, STEP_FRAME + 6):
        ev = evidence.frame(frames[t])
        for prob, cam in zip(ev.prob, sim.cameras):
            inside = L._sample(prob, L.region_points(fitter.model, truth[t][None], cam)[0], 0.0)
            assert np.median(inside) > 0.9
        assert fitter.score(ev, truth[t]) > 0.75
        # a pose 6 cm off separates clearly worse
        assert fitter.score(ev, truth[t] + np.array([0.06, 0.0, 0.0])) < fitter.score(ev, truth[t]) - 0.2
    after = [g for g in evidence.gains]
    assert all(0.7 < g < 0.92 for g in after)  # the step is seen in the estimated gain, not in the probabilities


def test_fit_converges_from_a_perturbed_pose(clip):
    """From 2 cm off per joint and axis the multi-view contour fit returns close to the truth."""
    sim, truth, frames, evidence, cfg = clip
    T = truth[0]
    ev = evidence.frame(frames[0])
    fitter = L.LimbFitter(sim.cameras, _model(T), cfg)
    errs = []
    for seed in range(3):
        start = T + np.random.default_rng(seed).normal(0, 0.02, (3, 3))
        pose = fitter.fit(ev, start, start)
        errs.append(np.linalg.norm(pose - T, axis=1))
    errs = np.mean(errs, axis=0)
    assert errs[1] < 0.015  # wrist
    assert errs[0] < 0.02  # elbow


def test_two_hypothesis_tracker_follows_the_limb_through_the_lighting_step(clip):
    sim, T, frames, evidence, cfg = clip
    tracker = L.LimbTracker(sim.cameras, _model(T[0]), T[0], evidence, cfg)
    est = np.stack([tracker.step(frames[t]) for t in range(N)])
    rmse, worst = _rmse_cm(est, T[:N])
    assert tracker.winner in (0, 1)
    assert rmse[1] <= 2.0 and rmse[0] <= 3.0
    assert worst[1] < 5.0  # no divergence
    assert tracker.redetections == 0


def test_a_lost_loser_is_re_seeded_on_the_winner_at_once(clip):
    """The second hypothesis put 20 cm off the limb separates badly: it restarts on the winner in that frame,
    not after reseed_frames frames (a fast reversal that outran one motion model must not leave one live track)."""
    sim, T, frames, evidence, cfg = clip
    far = {}
    for at_once in (True, False):
        tracker = L.LimbTracker(sim.cameras, _model(T[0]), T[0], evidence, L.LimbFitConfig(background_frames=16, reseed_when_lost=at_once))
        tracker.step(frames[0])
        tracker.hyps[1].pose = tracker.hyps[1].pose + np.array([0.0, 0.20, 0.0])
        tracker.hyps[1].velocity = np.zeros((3, 3))
        pose = tracker.step(frames[1])
        assert tracker.winner == 0 and np.linalg.norm(pose[1] - T[1, 1]) < 0.02
        far[at_once] = float(np.max(np.linalg.norm(tracker.hyps[1].pose - pose, axis=1)))
    assert far[True] < 1e-9  # re-seeded: the winner's pose
    assert far[False] > 0.06  # the old rule waits for reseed_frames frames behind


def test_coarse_initialisation_finds_the_limb(clip):
    sim, truth, frames, evidence, cfg = clip
    ev = evidence.frame(frames[0])
    pose, model = L.initial_pose(ev.prob, sim.cameras, cfg)
    pose = L.orient_coarse_pose(ev, sim.cameras, pose, cfg)
    err = np.linalg.norm(pose - truth[0], axis=1)
    assert err[0] < 0.08 and err[1] < 0.12  # coarse (blob ends, a middle forearm/hand split): measured 4.7 / 10.2 cm
    assert 0.18 < model.forearm_length < 0.40


def test_track_limb_meets_target(clip):
    """Full pipeline from the coarse initialisation: wrist <= 2 cm, elbow <= 3 cm RMSE (Hahn et al. targets)."""
    sim, truth, frames, evidence, cfg = clip
    est = L.track_limb(lambda f: frames[f], sim.cameras, N, config=cfg, evidence=copy.copy(evidence))  # it learns the colour
    rmse, worst = _rmse_cm(est, truth)
    assert rmse[1] <= 2.0 and rmse[0] <= 3.0
    assert worst[1] < 5.0


def test_lost_track_is_re_detected(clip):
    """Started 25 cm away from the limb, the tracker notices the bad separation and re-detects it."""
    sim, T, frames, evidence, cfg = clip
    tracker = L.LimbTracker(sim.cameras, _model(T[0]), T[0] + np.array([0.25, 0.0, 0.05]), evidence, cfg)
    est = np.stack([tracker.step(frames[t]) for t in range(16)])
    err = np.linalg.norm(est[-6:, 1] - T[10:16, 1], axis=1)
    assert tracker.redetections >= 1
    assert len(tracker.replacements) == tracker.redetections  # the frames track_limb re-tracks back from
    assert np.max(err) < 0.04


def test_after_a_re_detection_replaced_the_track_a_new_loss_is_looked_at_without_waiting(clip):
    """redetect_every spaces out looks that found nothing better; a track just replaced by a detection
    that is lost again is re-detected once the loss has lasted lost_frames."""
    sim, T, frames, evidence, cfg = clip
    cfg = L.LimbFitConfig(background_frames=16, redetect_every=10)
    tracker = L.LimbTracker(sim.cameras, _model(T[0]), T[0] + np.array([0.25, 0.0, 0.05]), evidence, cfg)
    t = 0
    while tracker.redetections == 0 and t < 10:
        tracker.step(frames[t])
        t += 1
    assert tracker.redetections == 1
    for hyp in tracker.hyps:  # lost again: both hypotheses pushed off the limb
        hyp.pose, hyp.velocity = hyp.pose + np.array([0.25, 0.0, 0.05]), np.zeros((3, 3))
    for k in range(cfg.lost_frames + 1):
        pose = tracker.step(frames[t + k])
    assert tracker.redetections == 2  # within lost_frames + 1 frames, though redetect_every is 10
    assert np.linalg.norm(pose[1] - T[t + cfg.lost_frames, 1]) < 0.04


def test_frames_before_a_re_detection_are_tracked_back_from_it(clip):
    """A re-detection replaced a track turned end for end: the frames before it are re-tracked backwards from it,
    only back to where the new track agrees with the old one for retrack_agree_frames frames, and only where the
    new track separates better than the old one did."""
    sim, T, frames, evidence, cfg = clip
    flipped = T[:, ::-1]  # elbow and hand swapped
    marker = T[:2] + np.array([0.03, 0.0, 0.0])  # within reseed_distance_m of the truth: agrees with a good track
    out = np.concatenate([marker, T[2:5], flipped[5:10], T[10:11]]).copy()
    L.retrack_backwards(lambda f: frames[f], sim.cameras, _model(T[0]), evidence, cfg, out, np.zeros(N), 10, 0)
    assert np.max(np.linalg.norm(out[5:10] - T[5:10], axis=2)) < 0.04  # the reversed stretch, tracked back
    assert np.array_equal(out[:2], marker)  # frames 4, 3, 2 agreed: the re-track stopped there
    assert np.array_equal(out[10], T[10])
    kept = np.concatenate([marker, T[2:5], flipped[5:10], T[10:11]]).copy()
    before = kept.copy()
    L.retrack_backwards(lambda f: frames[f], sim.cameras, _model(T[0]), evidence, cfg, kept, np.full(N, np.inf), 10, 0)
    assert np.array_equal(kept, before)  # the old track separated better there: kept


def test_bad_frame_count_is_refused():
    with pytest.raises(ValueError, match="n_frames"):
        L.track_limb(lambda f: [], [], 0)
    for bad in ({"radius_batch": 0}, {"radius_every": -1}, {"radius_bounds_m": (0.002, 0.01)}):
        with pytest.raises(ValueError, match="radius_"):
            L.track_limb(lambda f: [], [], 10, config=L.LimbFitConfig(**bad))


def test_track_starts_where_the_limb_is_first_found(clip):
    """No limb in the first 5 frames (the views show only the learnt background): the track starts at
    frame 5, meets the targets from there, and the frames before are filled by tracking backwards."""
    sim, truth, frames, evidence, cfg = clip
    empty = [np.clip(b, 0, 255).astype(np.uint8) for b in evidence.backgrounds]
    source = lambda f: empty if f < 5 else frames[f]  # noqa: E731
    est = L.track_limb(source, sim.cameras, 24, config=cfg, evidence=copy.copy(evidence))
    assert np.all(np.isfinite(est))
    rmse, _ = _rmse_cm(est[5:], truth[5:24])
    assert rmse[1] <= 2.0 and rmse[0] <= 3.0


def test_other_skin_is_found_off_the_limb_and_blanked(clip):
    """The head and the other forearm triangulate as skin spheres away from the tracked limb; blanking them
    makes their pixels no evidence (NaN probability, zero log-odds) and leaves the limb's separation."""
    sim, truth, frames, evidence, cfg = clip
    model = _model(truth[0])
    ev = evidence.frame(frames[0])
    spheres = L.other_skin_spheres(ev, sim.cameras, model, truth[0], cfg)
    assert spheres
    tip = truth[0][1] + L.TIP_FRACTION * (truth[0][2] - truth[0][1])
    for X, r, regions in spheres:
        assert 0.02 < r < 0.25 and len(regions) == len(sim.cameras)
        t = np.clip(np.dot(X - truth[0][0], tip - truth[0][0]) / np.sum((tip - truth[0][0]) ** 2), 0, 1)
        assert np.linalg.norm(X - (truth[0][0] + t * (tip - truth[0][0]))) >= 0.05
    fitter = L.LimbFitter(sim.cameras, model, cfg)
    before = fitter.score(ev, truth[0])
    store = L.SkinDistractors(cfg)
    store.update(spheres)
    assert not store.spheres()  # one observation is not yet a distractor
    store.update(spheres)
    blanked = L.blank_spheres(ev, sim.cameras, store.spheres())
    assert any(np.isnan(p).any() for p in blanked.prob)
    assert all(np.all(lo[np.isnan(p)] == 0) for p, lo in zip(blanked.prob, blanked.logodds))
    assert fitter.score(blanked, truth[0]) > before - 0.1


def test_re_detection_must_beat_the_track_by_more_the_farther_it_jumps(clip):
    """The same forearm turned end for end (what a hidden hand allows) needs a clear gain; a nearby detection a small one."""
    _, truth, _, _, cfg = clip
    T = truth[0]
    tip = T[1] + L.TIP_FRACTION * (T[2] - T[1])
    u = L._unit(T[0] - tip)  # reversed: the elbow where the finger tips were
    fl, hl = np.linalg.norm(T[1] - T[0]), np.linalg.norm(T[2] - T[1])
    flipped = np.stack([tip, tip + fl * u, tip + (fl + hl) * u])
    assert np.max(np.linalg.norm(flipped - T, axis=1)) > 0.3
    assert not L.redetection_replaces(flipped, 0.80, T, 0.70, cfg)  # +0.10 is not enough for a 30+ cm jump
    assert L.redetection_replaces(flipped, 0.95, T, 0.40, cfg)  # a track that separates badly is replaced
    assert L.redetection_replaces(T + 0.01, 0.80, T, 0.70, cfg)  # 1 cm away: the plain margin
    assert not L.redetection_replaces(T + 0.01, 0.65, T, 0.30, cfg)  # below a start's separation: never
    from dataclasses import replace
    assert L.redetection_replaces(flipped, 0.80, T, 0.70, replace(cfg, redetect_jump_margin=0.0))


def test_forearm_length_is_measured_where_the_skin_ends(clip):
    """The measure is where the skin ends at the elbow, whatever the model's length: from models 0, 2 and 4 cm short
    it agrees within 5 mm; here the sleeve hides about 3 cm of the forearm in every view, so it is a lower bound of
    the true length; the longest view's measure is at least the median's; an unknown rule is refused."""
    from dataclasses import replace

    sim, truth, frames, evidence, cfg = clip
    T = truth[0]
    true_len = float(np.linalg.norm(T[1] - T[0]))
    ev = evidence.frame(frames[0])
    found = {}
    for rule in ("max", "median"):
        for short in (0.0, 0.02, 0.04):
            pose = T.copy()
            pose[0] = T[1] - (true_len - short) * L._unit(T[1] - T[0])
            model = L.LimbModel(true_len - short, float(np.linalg.norm(T[2] - T[1])))
            found[rule, short] = L.measure_forearm_length(ev, sim.cameras, model, pose, replace(cfg, length_view_rule=rule))
    assert all(v is not None for v in found.values())
    for rule in ("max", "median"):
        values = [found[rule, s] for s in (0.0, 0.02, 0.04)]
        assert max(values) - min(values) < 0.005
        assert max(values) < true_len + 0.005
    assert all(found["max", s] >= found["median", s] for s in (0.0, 0.02, 0.04))
    with pytest.raises(ValueError, match="length_view_rule"):
        L.measure_forearm_length(ev, sim.cameras, model, pose, replace(cfg, length_view_rule="mean"))


def test_the_limb_thickness_is_measured_from_the_side_edges(clip):
    """At the true pose, models 4 mm thinner than, as thick as and 4 mm thicker than the defaults all measure the same
    thickness (offset + measure agree within 1.5 mm), and the measure tells each how far it is off; the tracker
    corrects its model's offset from these measures, and keeps it at 0 with radius_every = 0."""
    from dataclasses import replace

    sim, truth, frames, evidence, cfg = clip
    T = truth[0]
    ev = evidence.frame(frames[0])
    seen = {}
    for offset in (-0.004, 0.0, 0.004):
        model = replace(_model(T), radius_offset=offset)
        d = L.measure_radius_offset(ev, sim.cameras, model, T, cfg)
        assert d is not None
        seen[offset] = offset + d
    assert max(seen.values()) - min(seen.values()) < 0.0015
    # each model is told how far it is off: the 4 mm thinner one grows by 4 mm more than the default, the thicker one less
    told = {offset: seen[offset] - offset for offset in seen}
    assert abs(told[-0.004] - told[0.0] - 0.004) < 0.0015 and abs(told[0.0] - told[0.004] - 0.004) < 0.0015
    assert told[0.0] > 0.0  # this person is 3.5 % thicker than the model's defaults, and the render's edges soft
    thin = L.LimbTracker(sim.cameras, replace(_model(T), radius_offset=-0.004), T, evidence, replace(cfg, radius_batch=3))
    kept = L.LimbTracker(sim.cameras, replace(_model(T), radius_offset=-0.004), T, evidence, replace(cfg, radius_every=0))
    for t in range(N):  # measured from frame 10 on (the tracker's typical separation known), every 3rd frame
        thin.step(frames[t])
        kept.step(frames[t])
    assert abs(thin.model.radius_offset - seen[0.0]) < 0.0015
    assert kept.model.radius_offset == -0.004


def test_forearm_measure_by_the_colour_edge_does_not_lean_outwards(clip):
    """At the true pose the limb probability's edge leans outwards (mixed rim pixels), the colour edge agreeing with it
    much less: the colour-edge measure is the shorter one, by at most a centimetre; an unknown edge is refused."""
    from dataclasses import replace

    sim, truth, frames, evidence, cfg = clip
    gaps = []
    for t in (0, 20, 39):
        T = truth[t]
        model = _model(T)
        ev = evidence.frame(frames[t])
        m = {e: L.measure_forearm_length(ev, sim.cameras, model, T, replace(cfg, length_edge=e, length_view_rule="median"))
             for e in ("colour", "probability")}
        if None not in m.values():
            gaps.append(m["probability"] - m["colour"])
    assert len(gaps) >= 2
    assert 0.0 < np.median(gaps) < 0.01
    with pytest.raises(ValueError, match="length_edge"):
        L.measure_forearm_length(ev, sim.cameras, model, T, replace(cfg, length_edge="grey"))
    with pytest.raises(ValueError, match="length_colour_search"):
        L.measure_forearm_length(ev, sim.cameras, model, T, replace(cfg, length_colour_search="nearest"))


def test_the_skin_end_is_refined_by_the_colour_edge_next_to_it_not_the_strongest_in_the_window():
    """A profile along the forearm's axis: skin, then the sleeve from offset 0, then a white box from offset +12.
    The colour edge next to the probability edge (0) refines it; the strongest one in the window (the box) would
    veto it and lose the measure -- in a long model's window this kept only the measures that lengthen it."""
    cfg = L.LimbFitConfig()
    x = np.arange(80, dtype=np.float32)[None, :].repeat(9, axis=0)
    img = np.empty((9, 80, 3), np.float32)
    img[:] = (90.0, 130.0, 200.0)  # skin (BGR)
    img[x >= 40] = (110.0, 70.0, 50.0)  # sleeve
    img[x >= 52] = (250.0, 250.0, 250.0)  # a bright box behind the elbow
    uv, normal, prob_edge = np.array([[38.0, 4.0]]), np.array([[1.0, 0.0]]), np.array([1.6])
    local = L.local_colour_edges(img, uv, normal, prob_edge, cfg)
    assert abs(local[0] - 1.5) < 0.5  # the skin-sleeve boundary (between pixels 39 and 40): 1.5 px beyond uv
    assert np.isnan(L.agreed_colour_edges(img, uv, normal, prob_edge, 24.0, cfg)[0])
    assert np.isnan(L.local_colour_edges(img, uv, normal, np.array([np.nan]), cfg)[0])
