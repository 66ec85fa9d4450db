"""Hand detection and tracking (Li et al. II-A) on small synthetic images drawn here."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from core.vision.hand_tracker import (HandTracker, HandTrackerConfig, TrackStatus, arm_geometry, extend_hidden_hands,
                                     hidden_hand_hypotheses, hidden_stub_hypotheses, joined_hands, locate_hand,
                                     scene_sample_frames, smooth_hand_track, track_hand)
from core.vision.skin import AdaptiveSkinModel, StaticSceneModel, clean_mask, find_blobs, median_scene, to_chroma

W, H = 320, 240
SKIN_BGR = (120, 150, 205)  # a light skin tone
DARK_SKIN_BGR = (60, 85, 130)  # a darker skin tone


def textured_background(seed: int) -> np.ndarray:
    """A greenish-grey table: strong brightness texture, mild colour variation."""
    rng = np.random.default_rng(seed)
    luma = cv2.resize(rng.uniform(-1, 1, (12, 16)).astype(np.float32), (W, H), interpolation=cv2.INTER_CUBIC)
    tint = cv2.resize(rng.uniform(-1, 1, (6, 8, 3)).astype(np.float32), (W, H), interpolation=cv2.INTER_CUBIC)
    base = np.array([110, 125, 100], np.float32)
    img = base + 50 * luma[..., None] + 10 * tint
    return np.clip(img, 0, 255).astype(np.uint8)


def hand_path(n: int) -> np.ndarray:
    t = np.arange(n)
    return np.stack([90 + 140 * (0.5 - 0.5 * np.cos(t / n * 2 * np.pi)), 110 + 40 * np.sin(t / n * 3 * np.pi)], axis=1)


def draw_scene(bg, hand_xy, skin=SKIN_BGR, distractor_xy=(250, 60), occluder=None, gain=1.0, noise_seed=None):
    img = bg.copy()
    # forearm from the bottom border to the hand
    x, y = float(hand_xy[0]), float(hand_xy[1])
    elbow = (int(x - 30), H + 5)
    cv2.line(img, elbow, (int(round(x)), int(round(y))), skin, 18)
    cv2.circle(img, (int(round(x)), int(round(y))), 14, skin, -1)
    if distractor_xy is not None:
        cv2.circle(img, distractor_xy, 15, skin, -1)
    if occluder is not None:
        x0, y0, x1, y1 = occluder
        cv2.rectangle(img, (x0, y0), (x1, y1), (90, 60, 40), -1)
    if gain != 1.0:
        img = np.clip(img.astype(np.float32) * gain, 0, 255).astype(np.uint8)
    if noise_seed is not None:
        rng = np.random.default_rng(noise_seed)
        img = np.clip(img.astype(np.int16) + rng.normal(0, 3, img.shape).astype(np.int16), 0, 255).astype(np.uint8)
    return img


def test_skin_mask_finds_skin_not_table():
    bg = textured_background(0)
    img = draw_scene(bg, (150, 120), distractor_xy=None)
    mask = clean_mask(AdaptiveSkinModel().mask(img))
    truth = np.zeros((H, W), np.uint8)
    cv2.circle(truth, (150, 120), 14, 255, -1)
    hit = (mask[truth > 0] > 0).mean()
    false = (mask[(truth == 0)] > 0).mean()
    assert hit > 0.95
    # the forearm is skin as well; everything else should not be
    arm = np.zeros((H, W), np.uint8)
    cv2.line(arm, (120, H + 5), (150, 120), 255, 22)
    assert (mask[(truth == 0) & (arm == 0)] > 0).mean() < 0.002
    assert false < 0.05


def test_skin_model_adapts_to_other_tone_and_lighting():
    model = AdaptiveSkinModel()
    px = np.tile(np.array(DARK_SKIN_BGR, np.uint8), (400, 1))
    rng = np.random.default_rng(1)
    px = np.clip(px + rng.normal(0, 2, px.shape), 0, 255).astype(np.uint8)
    before = model.mahalanobis2(to_chroma(px[:1]))[0]
    for _ in range(30):
        model.adapt(px)
    after = model.mahalanobis2(to_chroma(px[:1]))[0]
    assert after < before
    assert np.allclose(model.mean, to_chroma(px).mean(axis=0), atol=1.0)
    with pytest.raises(ValueError, match="learning_rate"):
        AdaptiveSkinModel(learning_rate=0.0)


def test_locate_hand_takes_the_free_end_of_the_arm_blob():
    bg = textured_background(2)
    img = draw_scene(bg, (160, 100), distractor_xy=None)
    mask = clean_mask(AdaptiveSkinModel().mask(img))
    labels, blobs = find_blobs(mask, 30)
    p, _ = locate_hand(labels, blobs[0], (H, W), HandTrackerConfig())
    assert np.linalg.norm(p - [160, 100]) < 6.0
    assert np.linalg.norm(blobs[0].centroid - [160, 100]) > 15.0  # the plain centroid would be off


def run_tracker(frames):
    """Offline tracking as the pipeline runs it (scene learnt from the clip, backward pass)."""
    return track_hand(frames, W, H)


def test_tracker_follows_hand_ignores_distractor_and_survives_occlusion():
    n = 60
    bg = textured_background(3)
    path = hand_path(n)
    occl = range(30, 35)  # a 5-frame occlusion of the hand
    frames = []
    for i in range(n):
        occ = None
        if i in occl:
            x, y = path[i]
            occ = (int(x) - 30, int(y) - 30, int(x) + 30, int(y) + 30)
        frames.append(draw_scene(bg, path[i], occluder=occ, noise_seed=i))
    obs = run_tracker(frames)
    # acquired early (after the confirmation frames), on the moving hand, never on the distractor
    first = next(i for i, o in enumerate(obs) if o.xy is not None)
    assert first <= 10
    errs = [np.linalg.norm(np.subtract(o.xy, path[i])) for i, o in enumerate(obs) if o.xy is not None and i not in occl]
    assert np.median(errs) < 3.0
    assert max(errs) < 8.0
    # a measured position is never closer to the distractor than to the hand
    assert all(np.linalg.norm(np.subtract(o.xy, (250, 60))) > np.linalg.norm(np.subtract(o.xy, path[i]))
               for i, o in enumerate(obs) if o.measured)
    assert [obs[i].status for i in occl] == [TrackStatus.OCCLUDED] * 5
    assert obs[occl[-1] + 1].status == TrackStatus.REFOUND
    assert obs[occl[-1] + 2].status == TrackStatus.TRACKING
    # a position in every frame outside the occlusion (the backward pass fills the frames before the acquisition)
    kept = sum(o.xy is not None for i, o in enumerate(obs) if i not in occl)
    assert first == 0 and kept == n - len(occl)


def test_a_hand_found_again_far_from_the_prediction_restarts_the_filter_at_rest():
    """Hidden for 3 frames, the hand reappears 25 px beyond the coasting prediction and turns back: read as a
    velocity, that jump sends the gate away and the hand is lost; restarted at rest, the track follows it."""
    bg = textured_background(9)
    xs = [100.0 + 2 * i for i in range(30)] + [None] * 3 + [195.0 - 5 * k for k in range(23)]
    frames, path = [], []
    for i, x in enumerate(xs):
        hidden = x is None
        path.append((170.0 if hidden else x, 120.0))
        frames.append(draw_scene(bg, path[-1], distractor_xy=None, occluder=(130, 80, 200, 160) if hidden else None, noise_seed=i))
    scene = median_scene([frames[i] for i in scene_sample_frames(len(frames))], AdaptiveSkinModel())
    errors = {}
    for restart_px in (HandTrackerConfig().refound_restart_px, 1e9):  # 1e9: the jump always goes into the velocity
        tracker = HandTracker(W, H, config=HandTrackerConfig(refound_restart_px=restart_px), scene=scene)
        obs = [tracker.step(f) for f in frames]
        assert obs[33].status == TrackStatus.REFOUND
        errors[restart_px] = [np.inf if o.xy is None or not o.measured else float(np.linalg.norm(np.subtract(o.xy, path[i])))
                              for i, o in enumerate(obs)][33:]
    assert max(errors[HandTrackerConfig().refound_restart_px]) < 3.0
    assert min(errors[1e9][1:12]) > 8.0  # the old behaviour: coasting away from the hand (then lost, found later by the search)


def test_distractor_next_to_the_path_does_not_steal_the_track():
    """The hand passes close to a still skin-coloured blob and then leaves the image."""
    n = 50
    bg = textured_background(4)
    xs = np.linspace(60, 250, n)
    path = np.stack([xs, np.full(n, 120.0)], axis=1)
    frames = [draw_scene(bg, path[i], distractor_xy=(200, 70), noise_seed=i) for i in range(n)]
    obs = run_tracker(frames)
    for i, o in enumerate(obs):
        if o.xy is not None:
            assert np.linalg.norm(np.subtract(o.xy, path[i])) < 8.0, f"frame {i}: {o.xy} vs {path[i]}"


def test_lost_after_long_absence_and_refound():
    n = 60
    bg = textured_background(5)
    path = hand_path(n)
    gone = range(20, 40)  # hand withdrawn from the image for 20 frames
    frames = [draw_scene(bg, (-100, -100) if i in gone else path[i], noise_seed=i) for i in range(n)]
    obs = run_tracker(frames)
    statuses = [o.status for o in obs]
    assert TrackStatus.LOST in statuses[20:40]
    assert all(o.xy is None for o in obs[20 + HandTrackerConfig().max_coast + 1:40])
    refound = [i for i, s in enumerate(statuses) if s == TrackStatus.REFOUND]
    assert refound and 40 <= refound[0] <= 45
    assert np.linalg.norm(np.subtract(obs[50].xy, path[50])) < 4.0


def test_tracker_follows_a_lighting_change_and_dark_skin():
    n = 60
    bg = textured_background(6)
    path = hand_path(n)
    gains = np.linspace(1.0, 0.6, n)  # the room darkens by 40 %
    frames = [draw_scene(bg, path[i], skin=DARK_SKIN_BGR, gain=gains[i], noise_seed=i) for i in range(n)]
    obs = run_tracker(frames)
    assert np.mean([o.xy is not None for o in obs]) >= 0.98
    errs = [np.linalg.norm(np.subtract(o.xy, path[i])) for i, o in enumerate(obs) if o.xy is not None]
    assert np.median(errs) < 3.0 and max(errs) < 8.0


def test_tracker_rejects_wrong_frame_size():
    tr = HandTracker(W, H)
    with pytest.raises(ValueError, match="320x240"):
        tr.step(np.zeros((100, 100, 3), np.uint8))


def test_static_scene_ignores_lighting_across_the_width_but_not_a_hand():
    """A brightness change that varies from left to right is no foreground; a skin patch on the table is."""
    bg = textured_background(7)
    model = StaticSceneModel(initial=bg.astype(np.float32))
    ramp = np.linspace(0.85, 1.15, W, dtype=np.float32)[None, :, None]
    lit = np.clip(bg.astype(np.float32) * ramp, 0, 255).astype(np.uint8)
    model.observe(lit)
    assert (model.foreground(lit) > 0).mean() < 0.01
    with_hand = lit.copy()
    cv2.circle(with_hand, (160, 120), 12, SKIN_BGR, -1)
    fg = model.foreground(with_hand)
    disk = np.zeros((H, W), np.uint8)
    cv2.circle(disk, (160, 120), 10, 255, -1)
    assert (fg[disk > 0] > 0).mean() > 0.95
    with pytest.raises(ValueError, match="rate"):
        StaticSceneModel(rate=0.0)


def test_median_scene_drops_the_moving_hand():
    bg = textured_background(8)
    path = hand_path(25)
    frames = [draw_scene(bg, path[i], distractor_xy=None, noise_seed=i) for i in range(25)]
    scene = median_scene(frames)
    assert float(np.abs(scene - bg.astype(np.float32)).mean()) < 3.0


def test_a_hand_resting_before_it_moves_is_reported_from_the_first_frame():
    """Still for 12 frames (no motion to acquire it by), then moving: the offline pass reports every frame."""
    n = 60
    bg = textured_background(9)

    def reach(a, b):  # minimum jerk from rest: a hand starts moving smoothly
        tau = np.clip((np.arange(n) - a) / float(b - a), 0, 1)
        return (10 * tau**3 - 15 * tau**4 + 6 * tau**5)[:, None]

    path = np.array([100.0, 150.0]) + reach(12, 40) * np.array([120.0, -50.0]) + reach(40, 60) * np.array([-40.0, 60.0])
    frames = [draw_scene(bg, path[i], noise_seed=i) for i in range(n)]
    obs = run_tracker(frames)
    assert all(o.xy is not None for o in obs)
    errs = np.array([np.linalg.norm(np.subtract(o.xy, path[i])) for i, o in enumerate(obs)])
    assert np.median(errs) < 3.0 and errs.max() < 8.0
    assert errs[:12].max() < 6.0


def test_joint_path_keeps_the_hand_end_through_ambiguous_frames_and_fills_short_gaps():
    """Both ends of an arm blob logged every frame: the path stays on the hand end (below its root), crosses
    a compact stretch and a 3-frame gap, and ignores a far-off blob."""
    n = 40
    hand = np.stack([100.0 + 2.0 * np.arange(n), np.full(n, 150.0)], axis=1)
    root = np.array([80.0, 100.0])
    log = {}
    for t in range(n):
        if 25 <= t < 28:
            continue  # no blob at all: the hand hidden
        if 15 <= t < 20:
            log[t] = [(hand[t], None, 60)]  # the forearm hidden: a compact blob
        else:
            log[t] = [(hand[t], root, 300), (root, hand[t], 300)]
        if t == 30:
            log[t].append((np.array([250.0, 40.0]), None, 80))  # a skin-coloured blob elsewhere
    path = smooth_hand_track(log, n, HandTrackerConfig())
    assert path.shape == (n, 2) and np.all(np.isfinite(path))
    assert np.abs(path - hand).max() < 1e-6  # the gap is filled on the straight line the hand moved along
    # a gap longer than smooth_fill_frames stays empty
    long_gap = {t: hyps for t, hyps in log.items() if not 20 <= t < 35}
    assert np.isnan(smooth_hand_track(long_gap, n, HandTrackerConfig())[20:35]).all()


def _blob_geometries(mask: np.ndarray) -> tuple[list, "HandTrackerConfig"]:
    cfg = HandTrackerConfig()
    labels, blobs = find_blobs(mask, 20)
    return [arm_geometry(labels, b, mask.shape, cfg) for b in blobs], cfg


def test_an_arm_cut_at_the_wrist_is_joined_to_the_hand_beyond_it():
    """Forearm piece, a gap (something in front of the wrist), the hand beyond it on the axis, and a blob off the axis."""
    mask = np.zeros((H, W), np.uint8)
    cv2.line(mask, (60, 100), (120, 100), 255, 12)
    cv2.circle(mask, (140, 100), 7, 255, -1)
    cv2.circle(mask, (118, 150), 7, 255, -1)
    geoms, cfg = _blob_geometries(mask)
    k = next(j for j, g in enumerate(geoms) if g.elongated)
    arm = geoms[k]
    wrist_end = int(np.argmax(arm.ends[:, 0]))
    joined = joined_hands(arm, wrist_end, geoms, k, cfg)
    assert len(joined) == 1 and np.linalg.norm(joined[0][0] - (140, 100)) < 1.5
    assert joined_hands(arm, 1 - wrist_end, geoms, k, cfg) == []
    cfg = HandTrackerConfig(truncated_end_cost=1.0)  # default 0; with a cost the cut end is marked
    tracker = HandTracker(W, H, cfg)
    tracker._log_candidates(0, geoms)
    hyps = tracker.candidate_log[0]
    # the hand beyond, with the forearm's root, is a hypothesis; the cut end pays for something lying beyond it
    assert any(np.linalg.norm(h[0] - (140, 100)) < 1.5 and h[1] is not None and h[1][0] < 80 for h in hyps)
    cut = [h for h in hyps if h[1] is not None and np.allclose(h[0], arm.ends[wrist_end])]
    assert len(cut) == 1 and cut[0][3] == 1.0


def test_the_moving_one_of_two_hypotheses_is_preferred():
    """Two skin blobs, one still, one moving: the still one's hypothesis pays the motion cost, and the joint path
    takes the moving one through frames that are otherwise alike."""
    bg = textured_background(11)
    cfg = HandTrackerConfig()
    tracker = HandTracker(W, H, cfg)
    n = 8
    for t in range(n):
        img = bg.copy()
        cv2.circle(img, (80, 120), 9, SKIN_BGR, -1)
        cv2.circle(img, (200 + 3 * t, 120), 9, SKIN_BGR, -1)
        tracker.step(img)
    assert tracker.motion_share(np.array([203.0 + 3 * (n - 2), 120.0]), 10) > 0.15
    assert tracker.motion_share(np.array([80.0, 120.0]), 10) == 0.0
    mask = np.zeros((H, W), np.uint8)
    cv2.circle(mask, (80, 120), 9, 255, -1)
    cv2.circle(mask, (200 + 3 * (n - 1), 120), 9, 255, -1)
    geoms, _ = _blob_geometries(mask)
    tracker._log_candidates(n - 1, geoms)
    costs = {int(round(h[0][0])): h[3] for h in tracker.candidate_log[n - 1]}
    assert costs[80] == pytest.approx(cfg.motion_cost) and costs[200 + 3 * (n - 1)] == 0.0
    # the joint path over frames with a still and a moving candidate, the still one costing more
    log = {t: [(np.array([80.0, 120.0]), None, 250, cfg.motion_cost), (np.array([200.0 + 3 * t, 120.0]), None, 250, 0.0)]
           for t in range(20)}
    path = smooth_hand_track(log, 20, cfg)
    assert np.allclose(path[:, 0], 200.0 + 3 * np.arange(20))


def test_a_pausing_arm_stays_foreground_for_nearly_two_seconds():
    """The hand stops for 27 frames (1.8 s at 15 fps): the whole arm blob, not only the pixels around the hand
    point, stays foreground (a still hand whose point is off its centre would otherwise become scene; with the
    earlier still_updates=2, claim_radii=2 the forearm is gone within the pause: kept area < 0.8)."""
    bg = textured_background(12)
    n_move, n_pause = 20, 27
    path = np.concatenate([np.stack([100 + 3.0 * np.arange(n_move), np.full(n_move, 120.0)], axis=1),
                           np.tile([100 + 3.0 * (n_move - 1), 120.0], (n_pause, 1))])
    tracker = HandTracker(W, H, scene=bg.astype(np.float32))
    obs = [tracker.step(draw_scene(bg, xy, distractor_xy=None, noise_seed=i)) for i, xy in enumerate(path)]
    moving_area = np.median([o.blob_area for o in obs[n_move - 5:n_move]])
    assert obs[-1].measured and obs[-1].blob_area / moving_area > 0.8
    assert np.linalg.norm(np.subtract(obs[-1].xy, path[-1])) < 3.0


def _arm_track(lengths, areas, root=(100.0, 60.0), axis=(0.6, 0.8)):
    """Hand points at ``lengths`` along a fixed arm axis from a fixed root, with their blobs' areas."""
    lengths = np.asarray(lengths, float)
    roots = np.tile(np.array(root), (len(lengths), 1))
    return roots + lengths[:, None] * np.array(axis), roots, np.asarray(areas, float)


def test_a_hand_hidden_behind_what_it_holds_is_predicted_along_the_visible_arm():
    """The arm's blob suddenly ends 18 px short and loses the hand's pixels for 10 frames: the hand is put on
    the arm's axis at the length it had; at the clip start (hidden until it appears) at the later length."""
    cfg = HandTrackerConfig()
    lengths = [30.0] * 10 + [12.0] * 10 + [30.0] * 10
    areas = [300] * 10 + [190] * 10 + [300] * 10
    hands, roots, area = _arm_track(lengths, areas)
    out = extend_hidden_hands(hands, roots, area, cfg)
    full = roots + 30.0 * np.array([0.6, 0.8])
    assert np.abs(out - full).max() < 1e-6
    # hidden from the first frame: the backward pass predicts it from the length after it appears
    hands, roots, area = _arm_track([12.0] * 6 + [28.0] * 10, [200] * 6 + [320] * 10)
    out = extend_hidden_hands(hands, roots, area, cfg)
    assert np.abs(out[:6] - (roots[:6] + 28.0 * np.array([0.6, 0.8]))).max() < 1e-6
    # through the joint path too (round 2's rule after the path): a single arm hypothesis per frame
    hands, roots, area = _arm_track(lengths, areas)
    log = {t: [(hands[t], roots[t], int(area[t]))] for t in range(len(lengths))}
    after_path = HandTrackerConfig(hidden_states=False, predict_hidden_hands=True)
    assert np.abs(smooth_hand_track(log, len(lengths), after_path)[10:20] - full[10:20]).max() < 1e-6
    off = HandTrackerConfig(hidden_states=False, predict_hidden_hands=False)
    assert np.abs(smooth_hand_track(log, len(lengths), off)[10:20] - hands[10:20]).max() < 1e-6


def _arm_log(lengths, areas=None, width=8.0):
    """One arm hypothesis per frame; by default the blob's area is that of an arm ``width`` px wide, w (L + w)."""
    lengths = np.asarray(lengths, float)
    hands, roots, area = _arm_track(lengths, width * (lengths + width) if areas is None else areas)
    return hands, roots, {t: [(hands[t], roots[t], int(area[t]))] for t in range(len(lengths))}


def test_the_joint_path_keeps_a_hidden_hand_at_the_length_its_arm_had():
    """Hidden-hand hypotheses in the joint path (the default): the arm's end jumps 18 px back for 10 frames and
    forward again -- the path keeps the hand at the earlier length, as staying on the visible end costs two jumps;
    an arm that shortens and lengthens smoothly keeps its visible end; a blob merged for 3 frames is longer than
    the clip's usual arm and predicts nothing, nor does a drop that loses fewer pixels than the missing piece of
    arm holds, or a single short frame; a stretch longer than the memory carries the length on."""
    cfg = HandTrackerConfig()
    axis = np.array([0.6, 0.8])
    hands, roots, log = _arm_log([30.0] * 10 + [12.0] * 10 + [30.0] * 10)
    out = smooth_hand_track(log, 30, cfg)
    assert np.abs(out[10:20] - (roots[10:20] + 30.0 * axis)).max() < 1e-6
    assert np.abs(out[:10] - hands[:10]).max() < 1e-6 and np.abs(out[20:] - hands[20:]).max() < 1e-6
    # turning towards the camera and back: 30 -> 12 -> 30 px in 2 px steps
    smooth = list(np.linspace(30.0, 12.0, 10)) + [12.0] * 6 + list(np.linspace(12.0, 30.0, 10))
    hands, roots, log = _arm_log(smooth)
    assert np.abs(smooth_hand_track(log, len(smooth), cfg) - hands).max() < 1e-6
    # a merge: 30 px for 3 frames among 12 px ones
    merged = [12.0] * 10 + [30.0] * 3 + [12.0] * 10
    hands, roots, log = _arm_log(merged)
    assert np.abs(smooth_hand_track(log, len(merged), cfg) - hands).max() < 1e-6
    # the end jumps back but the blob keeps nearly all its pixels (a thin piece of other skin split off)
    hands, roots, log = _arm_log([30.0] * 10 + [12.0] * 10 + [30.0] * 10, [304] * 10 + [280] * 10 + [304] * 10)
    assert np.abs(smooth_hand_track(log, 30, cfg) - hands).max() < 1e-6
    # one short frame only
    hands, roots, log = _arm_log([30.0] * 10 + [12.0] + [30.0] * 10)
    assert np.abs(smooth_hand_track(log, 21, cfg) - hands).max() < 1e-6
    # hidden for twice the memory: every frame of the stretch has the hypothesis at 30 px
    n_hidden = 2 * cfg.hidden_state_memory
    hands, roots, log = _arm_log([30.0] * 10 + [12.0] * n_hidden + [30.0] * 10)
    extra = hidden_hand_hypotheses([log[t] for t in range(len(log))], cfg, usual_length=30.0)
    for t in range(10, 10 + n_hidden):
        assert any(np.allclose(h[0], roots[t] + 30.0 * axis) for h in extra[t])
    assert not any(extra[t] for t in list(range(10)) + list(range(10 + n_hidden, len(log))))
    off = HandTrackerConfig(hidden_states=False)
    hands, roots, log = _arm_log([30.0] * 10 + [12.0] * 10 + [30.0] * 10)
    assert np.abs(smooth_hand_track(log, 30, off) - hands).max() < 1e-6


def test_an_arm_that_shortens_gradually_or_keeps_its_pixels_is_not_extended():
    cfg = HandTrackerConfig()
    # turning towards the camera: 30 -> 12 px over 10 frames
    lengths = list(np.linspace(30.0, 12.0, 10)) + [12.0] * 10
    hands, roots, area = _arm_track(lengths, np.linspace(300, 190, 20))
    assert np.abs(extend_hidden_hands(hands, roots, area, cfg) - hands).max() < 1e-9
    # a sudden drop without losing pixels (the path moved to another piece of skin): not a hidden hand
    hands, roots, area = _arm_track([30.0] * 10 + [12.0] * 10, [300] * 20)
    assert np.abs(extend_hidden_hands(hands, roots, area, cfg) - hands).max() < 1e-9
    # a short-lived long blob (merged with other skin for 3 frames) that splits again: longer than the clip's usual arm
    hands, roots, area = _arm_track([12.0] * 10 + [30.0] * 3 + [12.0] * 10, [200] * 10 + [320] * 3 + [200] * 10)
    assert np.abs(extend_hidden_hands(hands, roots, area, cfg) - hands).max() < 1e-9


def test_while_coasting_the_joint_path_sees_the_whole_frame():
    """The hand jumps out of the tracking region: the causal tracker coasts, but the frame's hypotheses still hold it."""
    n = 32
    bg = textured_background(8)
    path = np.stack([np.linspace(60, 110, n), np.full(n, 120.0)], axis=1)
    path[26:] = (260.0, 120.0)
    frames = [draw_scene(bg, path[i], distractor_xy=None, noise_seed=i) for i in range(n)]
    scene = median_scene([frames[i] for i in scene_sample_frames(20)], AdaptiveSkinModel())
    for full_frame in (True, False):
        tracker = HandTracker(W, H, HandTrackerConfig(coast_log_full_frame=full_frame), scene=scene)
        obs = [tracker.step(f) for f in frames]
        assert obs[26].status == TrackStatus.OCCLUDED
        near = [np.linalg.norm(h[0] - path[26]) < 5.0 for h in tracker.candidate_log.get(26, [])]
        assert any(near) == full_frame


def test_a_hand_hidden_with_most_of_its_arm_is_put_beyond_the_stub_at_the_arms_root():
    """Hand and forearm go behind a standing object for 10 frames; only a compact piece at the arm's root stays in
    view: the path puts the hand at the stub plus the arm it had.  A compact blob where the arm's hand was (the
    forearm hidden, the hand in view) is not a stub, and a stub that keeps the arm's pixels is not one either."""
    cfg = HandTrackerConfig()
    axis = np.array([0.6, 0.8])
    hands, roots, log = _arm_log([30.0] * 10 + [30.0] * 10 + [30.0] * 10)
    for t in range(10, 20):
        log[t] = [(roots[t].copy(), None, 60)]  # the stub: a compact blob at the root
    out = smooth_hand_track(log, 30, cfg)
    assert np.abs(out[10:20] - (roots[10:20] + 30.0 * axis)).max() < 1e-6
    assert np.abs(smooth_hand_track(log, 30, HandTrackerConfig(hidden_stubs=False))[10:20] - roots[10:20]).max() < 1e-6
    states = [1] * 30
    frames_hyps = [log[t] for t in range(30)]
    assert all(len(e) == 1 for e in hidden_stub_hypotheses(frames_hyps, states, cfg, 30.0)[10:20])
    for t in range(10, 20):
        frames_hyps[t] = [(hands[t].copy(), None, 110)]  # the hand alone, where the arm's hand was
    assert not any(hidden_stub_hypotheses(frames_hyps, states, cfg, 30.0))
    for t in range(10, 20):
        frames_hyps[t] = [(roots[t].copy(), None, 300)]  # as many pixels as the whole arm
    assert not any(hidden_stub_hypotheses(frames_hyps, states, cfg, 30.0))


def test_a_blob_acquired_still_does_not_teach_its_colour_until_it_moves():
    """A still skin-coloured blob (an object moved while the scene was learnt, the hand hidden) is confirmed after
    2 s, but the skin model keeps its prior until the track moves; then it learns the colour as before."""
    bg = textured_background(14)
    still = bg.copy()
    cv2.circle(still, (200, 120), 15, SKIN_BGR, -1)
    prior = AdaptiveSkinModel().mean.copy()
    for hold in (True, False):
        tracker = HandTracker(W, H, HandTrackerConfig(still_holds_colour=hold), scene=bg.astype(np.float32))
        obs = [tracker.step(still) for _ in range(40)]
        assert obs[-1].measured and np.hypot(obs[-1].xy[0] - 200, obs[-1].xy[1] - 120) < 2.0
        assert (np.allclose(tracker.skin.mean, prior) and tracker.skin.anchor is None) == hold
    moved = [draw_scene(bg, (200 + 2.0 * i, 120), distractor_xy=None, noise_seed=i) for i in range(12)]
    tracker_hold = HandTracker(W, H, scene=bg.astype(np.float32))
    for _ in range(40):
        tracker_hold.step(still)
    for f in moved:
        tracker_hold.step(f)
    assert not np.allclose(tracker_hold.skin.mean, prior)  # it moved: the colour is learnt


def test_the_joint_path_leaves_a_wrong_piece_of_skin_for_the_moving_hand():
    """Round 4: the path starts on the only skin in view (the stub of an arm whose hand is hidden); when the hand
    appears 32 px away and moves, the path moves to it.  Under the untruncated quadratic motion cost the jump
    ((32 / 8)^2 = 16) costs more than staying on the still stub for 30 frames (30 x 0.4; smooth_switch_cost=0)."""
    n = 40
    stub = np.array([100.0, 100.0])
    hand = np.stack([127.0 + 0.5 * np.arange(n), np.full(n, 100.0)], axis=1)
    log = {t: [(stub, None, 60, 0.4 if t >= 10 else 0.0)] + ([(hand[t], None, 120, 0.0)] if t >= 10 else []) for t in range(n)}
    path = smooth_hand_track(log, n, HandTrackerConfig())
    assert np.abs(path[:10] - stub).max() < 1e-6
    assert np.abs(path[10:] - hand[10:]).max() < 1e-6
    held = smooth_hand_track(log, n, HandTrackerConfig(smooth_switch_cost=0.0))
    assert np.abs(held[10:] - stub).max() < 1e-6


def test_a_blob_cut_by_the_tracking_region_is_seen_whole():
    """Round 4: an arm reaching out of the tracking region next to the tracked hand is segmented on the full
    frame, so its far end (where its hand is) is among the frame's hypotheses, not the end the region cut."""
    bg = textured_background(9)
    n = 24
    frames = []
    for t in range(n):
        img = bg.copy()
        cv2.circle(img, (60 + 2 * t, 120), 10, SKIN_BGR, -1)
        if t >= 20:
            cv2.line(img, (135, 122), (230, 150), SKIN_BGR, 12)
        frames.append(img)
    for redo in (True, False):
        tracker = HandTracker(W, H, HandTrackerConfig(redo_cut_blobs=redo), scene=bg)
        obs = [tracker.step(f) for f in frames]
        assert obs[19].measured and abs(obs[19].xy[0] - 98.0) < 3.0
        far = [float(np.linalg.norm(h[0] - (226.0, 149.0))) < 6.0 for t in range(20, n) for h in tracker.candidate_log.get(t, [])]
        assert any(far) == redo


def test_video_recognition_can_keep_earlier_objects_and_detect_only_the_hand(tabletop_small_video, tmp_path):
    """``--objects-from``: the uploaded copy carries an earlier run's objects.csv, so only the hand is detected again."""
    from core.formats import load_package
    from core.vision.video_recognition import _without_observations

    _, packages = tabletop_small_video
    pkg_dir = packages[0]
    bare = load_package(_without_observations(pkg_dir, tmp_path / "bare", objects_csv=pkg_dir / "objects.csv"))
    assert bare.hand is None
    assert bare.objects is not None and len(bare.objects) == len(load_package(pkg_dir).objects)
    assert load_package(_without_observations(pkg_dir, tmp_path / "bare2")).objects is None


def test_the_colour_of_a_short_lived_track_is_given_back():
    """An orange arm-like thing (inside the prior's skin region) moves through the view for 14 frames and is
    tracked, its colour bootstrapped; its track is lost within colour_trial_frames, so the model returns to the
    prior and the real hand, arriving later, is found.  Without the trial (0 frames) the model stays orange."""
    bg = textured_background(21)
    path = hand_path(40)
    frames = [draw_scene(bg, path[i], skin=(70, 120, 215), distractor_xy=None, noise_seed=i) for i in range(14)]
    frames += [bg.copy() for _ in range(26)]
    frames += [draw_scene(bg, path[i], distractor_xy=None, noise_seed=40 + i) for i in range(40)]
    prior = AdaptiveSkinModel().mean
    for trial, found in ((30, True), (0, False)):
        tracker = HandTracker(W, H, HandTrackerConfig(colour_trial_frames=trial), scene=bg.astype(np.float32))
        obs = [tracker.step(f) for f in frames]
        assert obs[10].measured and np.hypot(*np.subtract(obs[10].xy, path[10])) < 4  # the orange arm was tracked
        assert np.allclose(tracker.skin.mean, prior, atol=0.03) == found
        hand = [o.xy is not None and np.hypot(*np.subtract(o.xy, path[i - 40])) < 4 for i, o in enumerate(obs) if i >= 50]
        assert all(hand) == found and any(hand) == found


def _random_spd_2x2(rng: np.random.Generator, k: int) -> np.ndarray:
    A = rng.normal(size=(2, 2)) * rng.choice([1e-3, 1.0, 100.0])
    C = A @ A.T + 1e-6 * np.eye(2)
    if k % 4 == 0:
        C[0, 1] = C[1, 0] = 0.0
    return C


def test_closed_form_2x2_helpers_agree_with_numpy_linalg():
    # the tracker's per-frame 2x2 algebra in closed form: the same eigen axis (sign included, so a blob's
    # end 0 stays the same end), eigenvalues, inverse and clamped covariance as numpy.linalg's
    from core.vision.skin import inverse_2x2, symmetric_eigen_2x2

    rng = np.random.default_rng(3)
    skin = AdaptiveSkinModel()
    for k in range(2000):
        C = _random_spd_2x2(rng, k)
        vals, vecs = np.linalg.eigh(C)
        small, large, axis = symmetric_eigen_2x2(C[0, 0], C[0, 1], C[1, 1])
        assert np.allclose([small, large], vals, rtol=1e-9, atol=1e-12 * vals[1])
        assert np.allclose(axis, vecs[:, 1], atol=1e-9)
        assert np.allclose(inverse_2x2(C), np.linalg.inv(C), rtol=1e-7)
        cov = C * 1e-4
        w, v = np.linalg.eigh(cov)
        want = (v * np.clip(w, skin.min_std**2, skin.max_std**2)) @ v.T
        assert np.allclose(skin._clamped(cov), want, rtol=1e-7, atol=1e-15)
    with pytest.raises(np.linalg.LinAlgError):
        inverse_2x2(np.zeros((2, 2)))


def test_skin_lookup_table_equals_the_full_gate_computation():
    # the table is built only from the bins whose r can lie inside the gate; every bin must decide as before
    from core.vision.skin import LUT_LEVELS, _BIN_RG, _BIN_SAT, _BIN_SUM, MIN_SATURATION

    rng = np.random.default_rng(5)
    for k in range(10):
        A = rng.normal(size=(2, 2)) * 0.02
        model = AdaptiveSkinModel(mean=np.array([0.44, 0.31]) + rng.normal(0, 0.03, 2), cov=A @ A.T + 1e-5 * np.eye(2))
        table = np.asarray(model.lookup_table()).reshape(-1)
        usable = (_BIN_SUM >= model.intensity_range[0]) & (_BIN_SUM <= model.intensity_range[1]) & (_BIN_SAT >= MIN_SATURATION)
        d = _BIN_RG - model.mean
        d2 = np.einsum("ni,ij,nj->n", d, np.linalg.inv(model.cov), d)
        want = usable & (d2 <= model.max_mahalanobis**2)
        differ = (table > 0) != want
        # float32 rounding of the table's own arithmetic may only move bins right at the gate
        assert np.all(np.abs(d2[differ] - model.max_mahalanobis**2) < 1e-3), k
        assert table.shape == (LUT_LEVELS**3,) and want.sum() > 0
