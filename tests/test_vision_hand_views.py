"""Multi-view consistency of the operative hand (core.vision.hand_views)."""

import numpy as np
import pytest

from core.sim.tabletop import table_i_cameras
from core.vision.hand_views import fuse_hand_views


def _views(T=60, seed=0):
    cams = table_i_cameras()
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, T)[:, None]
    X = np.hstack([0.1 * np.sin(6 * t), 0.05 * np.cos(4 * t), 0.08 + 0.05 * t])  # a hand over the table
    truth = {c: cam.project(X) for c, cam in cams.items()}
    noisy = {c: uv + rng.normal(0, 0.7, uv.shape) for c, uv in truth.items()}
    return cams, truth, noisy


def test_a_view_off_or_without_a_hand_gets_the_others_reprojection():
    cams, truth, xy = _views()
    ids = list(cams)
    off, lost = ids[0], ids[1]
    xy[off][10:30] += np.array([14.0, -9.0])  # the visible end of an arm whose hand is hidden
    xy[lost][25:45] = np.nan
    fused, replaced = fuse_hand_views(xy, cams)
    # frames 25-29: only two views agree, which proves nothing -- the off view stays as it was there
    assert not replaced[off][25:30].any() and not replaced[lost][25:30].any()
    for c, frames in ((off, slice(10, 25)), (lost, slice(30, 45))):
        assert replaced[c][frames].all()
        assert np.hypot(*(fused[c][frames] - truth[c][frames]).T).max() < 3.0
    # where three or more agree, every view gets the point estimated from all of them: nearer the truth than
    # each view's own noisy measurement, and within a pixel or two of it
    agreed = np.ones(60, bool)
    agreed[25:30] = False
    for c in ids[2:]:
        assert replaced[c][agreed].all() and not replaced[c][~agreed].any()
        own = np.hypot(*(xy[c][agreed] - truth[c][agreed]).T)
        new = np.hypot(*(fused[c][agreed] - truth[c][agreed]).T)
        assert new.mean() < own.mean() and np.hypot(*(fused[c][agreed] - xy[c][agreed]).T).max() < 3.0
        assert np.array_equal(fused[c][~agreed], xy[c][~agreed])


def test_two_views_cannot_overrule_two_others():
    # two views on the working hand, two on another 3D point (the resting hand): no majority, nothing changes
    cams, truth, xy = _views()
    ids = list(cams)
    other = np.tile(np.array([[0.25, -0.2, 0.03]]), (60, 1))
    for c in ids[2:]:
        xy[c] = cams[c].project(other)
    fused, replaced = fuse_hand_views(xy, cams)
    assert not any(r.any() for r in replaced.values())
    for c in ids:
        assert np.array_equal(fused[c], xy[c])


def test_fewer_views_than_needed_leave_the_tracks_as_they_are():
    cams, truth, xy = _views()
    two = {c: xy[c] for c in list(cams)[:2]}
    fused, replaced = fuse_hand_views(two, cams)
    assert all(np.array_equal(fused[c], two[c]) for c in two)
    assert not any(r.any() for r in replaced.values())


def test_bad_parameters_are_named():
    cams, truth, xy = _views(T=5)
    with pytest.raises(ValueError, match="min_agree"):
        fuse_hand_views(xy, cams, min_agree=1)
    with pytest.raises(ValueError, match="tolerance_px"):
        fuse_hand_views(xy, cams, tolerance_px=0)
    short = dict(xy)
    short[next(iter(cams))] = xy[next(iter(cams))][:3]
    with pytest.raises(ValueError, match="differ in length"):
        fuse_hand_views(short, cams)
