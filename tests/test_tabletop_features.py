"""Vicinity features and pre-segmentation (Li et al. Eq. 2-4, II-A)."""

from __future__ import annotations

import numpy as np
import pytest

from core.formats import CameraSpec
from core.geometry import vicinity_ellipse
from core.tabletop.features import ObjectTrack, carried_objects, object_radius, quantise_angle, segment_start_kind, segment_thread, thread_features


def _camera(scale: float = 1.0) -> CameraSpec:
    f, cx, cy = 290.0 * scale, 160.0 * scale, 120.0 * scale
    return CameraSpec(id="c", width=int(320 * scale), height=int(240 * scale), K=[[f, 0, cx], [0, f, cy], [0, 0, 1]], tilt_deg=20.5)


def _scene(scale: float = 1.0):
    """A hand approaching an object, grasping it (the object disappears) and leaving; then a pass-by."""
    T = 60
    t = np.arange(T)
    hand = np.stack([100 + 1.2 * t, 80 + 0.6 * np.minimum(t, 30)], 1).astype(float)
    hand[30:] = hand[29] + np.stack([np.zeros(30), -1.5 * np.arange(1, 31)], 1)
    present = np.ones(T, bool)
    present[28:] = False
    box = np.tile([135.0, 98.0, 14.0, 20.0], (T, 1))
    return hand * scale, ObjectTrack("cup-1", "cup", present, box * scale)


def test_radius_rules():
    assert object_radius(np.array([10.0]), np.array([40.0]))[0] == pytest.approx(5.0)
    assert object_radius(np.array([6.0]), np.array([8.0]), "half_diagonal")[0] == pytest.approx(5.0)
    assert object_radius(np.array([6.0]), np.array([10.0]), "mean_half")[0] == pytest.approx(4.0)
    with pytest.raises(ValueError, match="radius rule"):
        object_radius(np.array([1.0]), np.array([1.0]), "bogus")


def test_gamma_quantisation_bins():
    assert quantise_angle(np.array([0, 60, 60.01, 119.9, 120, 180])).tolist() == [0, 0, 1, 1, 2, 2]


def test_distance_is_eq3_with_eq2_axes():
    hand, track = _scene()
    cam = _camera()
    feat = thread_features(track, hand, cam, beta=3.0)
    a, b = vicinity_ellipse((135.0, 98.0), 7.0, 3.0, 290.0, 20.5, (160.0, 120.0))
    k = 10
    want = np.sqrt(((hand[k, 0] - 135.0) / a) ** 2 + ((hand[k, 1] - 98.0) / b) ** 2)
    assert feat.d[k] == pytest.approx(want)
    assert feat.v[k] == pytest.approx(feat.d[k] - feat.d[k - 1])
    assert feat.inside[k] == (want <= 1.0)


def test_features_invariant_to_uniform_image_scaling():
    """Li et al. II-A: d is scaled by the object size and v is its change, gamma an angle: a camera with twice the
    resolution (all pixel quantities doubled) must give the same features."""
    h1, tr1 = _scene(1.0)
    h2, tr2 = _scene(2.0)
    f1 = thread_features(tr1, h1, _camera(1.0), 3.0)
    f2 = thread_features(tr2, h2, _camera(2.0), 3.0)
    assert np.allclose(f1.d, f2.d)
    assert np.allclose(f1.v, f2.v)
    assert np.array_equal(f1.gamma_bin, f2.gamma_bin)
    assert segment_thread(f1) == segment_thread(f2)


def test_approach_gives_small_gamma_and_leaving_large():
    hand, track = _scene()
    feat = thread_features(track, hand, _camera(), 3.0)
    assert feat.gamma_bin[10] == 0  # moving towards the object
    assert feat.gamma_bin[45] == 2  # moving away from it


def test_segment_rules_enter_leave_and_object_lost():
    hand, track = _scene()
    feat = thread_features(track, hand, _camera(), 3.0)
    segs = segment_thread(feat)
    assert len(segs) == 1
    s, e = segs[0]
    assert feat.inside[s] and not feat.inside[s - 1]
    # the object was lost at 28 while the hand was inside: the segment goes on until the hand leaves
    assert e > 28 and not feat.inside[e + 1]
    assert segment_start_kind(track, s) == "enter"


def test_segment_starts_when_object_appears_with_hand_inside():
    T = 30
    hand = np.tile([135.0, 98.0], (T, 1))
    hand[20:] += np.stack([np.zeros(10), -4.0 * np.arange(1, 11)], 1)
    present = np.zeros(T, bool)
    present[10:] = True  # put down at frame 10
    track = ObjectTrack("cup-1", "cup", present, np.tile([135.0, 98.0, 14.0, 20.0], (T, 1)))
    feat = thread_features(track, hand, _camera(), 3.0)
    segs = segment_thread(feat)
    assert segs[0][0] == 10
    assert segment_start_kind(track, 10) == "appear"


def test_exit_hysteresis_merges_border_flicker():
    T = 20
    hand = np.tile([135.0, 98.0], (T, 1))
    hand[8, 0] += 200.0  # one frame far outside
    track = ObjectTrack("o", "cup", np.ones(T, bool), np.tile([135.0, 98.0, 14.0, 20.0], (T, 1)))
    feat = thread_features(track, hand, _camera(), 3.0)
    assert len(segment_thread(feat, exit_frames=1)) == 2
    assert len(segment_thread(feat, exit_frames=3)) == 1
    with pytest.raises(ValueError, match="exit_frames"):
        segment_thread(feat, exit_frames=0)


def test_missing_hand_frames_are_nan_and_keep_the_segment():
    hand, track = _scene()
    hand[12] = np.nan
    feat = thread_features(track, hand, _camera(), 3.0)
    assert np.isnan(feat.d[12]) and not feat.valid[12]
    assert feat.v[13] == pytest.approx(feat.d[13] - feat.d[11])
    assert len(segment_thread(feat)) == 1


def test_vertical_floor_widens_only_flat_vicinities():
    """b >= kappa * a: a floor in units of a (view-invariant for hands above an object), never a shrink."""
    hand, track = _scene()
    cam = _camera()
    plain = thread_features(track, hand, cam, 3.0)
    floored = thread_features(track, hand, cam, 3.0, vertical_floor=0.8)
    ok = np.isfinite(plain.a)
    assert np.allclose(floored.a[ok], plain.a[ok])
    assert np.allclose(floored.b[ok], np.maximum(plain.b[ok], 0.8 * plain.a[ok]))
    assert np.all(floored.b[ok] >= plain.b[ok])


def test_carried_objects_marks_a_taken_object():
    _hand, track = _scene()
    carried = carried_objects(track)
    assert carried[:28].sum() == 0 and carried[28:].all()
    never_seen = ObjectTrack("x-1", "x", np.zeros(5, bool), np.full((5, 4), np.nan))
    assert carried_objects(never_seen).sum() == 0
