"""Camera geometry: projection against OpenCV, back-projection, Li Eq. 2, triangulation, Horn's absolute orientation."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from core.geometry import Camera, absolute_orientation, look_rotation, triangulate, vicinity_ellipse, vicinity_ellipses

TABLE_I = [  # Li et al. Table I: distance to table (m), pan, tilt
    (1.00, 17.3, 21.6),
    (1.00, 0.0, 20.5),
    (1.50, 0.0, 12.4),
    (1.00, 30.4, 22.7),
]


def _cam(dist=1.0, pan=0.0, tilt=20.5) -> Camera:
    return Camera.from_view(distance_m=dist + 0.4, height_m=0.88, pan_deg=pan, tilt_deg=tilt, focal_px=300.0)


@pytest.mark.parametrize("dist,pan,tilt", TABLE_I)
def test_projection_matches_cv2(dist, pan, tilt):
    cam = _cam(dist, pan, tilt)
    rng = np.random.default_rng(0)
    X = rng.uniform([-0.6, -0.3, 0.0], [0.6, 0.3, 0.4], size=(50, 3))
    rvec, _ = cv2.Rodrigues(cam.R)
    ref, _ = cv2.projectPoints(X, rvec, cam.t, cam.K, None)
    np.testing.assert_allclose(cam.project(X), ref.reshape(-1, 2), atol=1e-8)


@pytest.mark.parametrize("dist,pan,tilt", TABLE_I)
def test_table_i_view(dist, pan, tilt):
    cam = _cam(dist, pan, tilt)
    R = cam.R
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    forward = R[2]
    assert math.degrees(math.asin(-forward[2])) == pytest.approx(tilt)  # downward tilt
    assert math.degrees(math.atan2(forward[0], forward[1])) == pytest.approx(pan)
    assert R[0][2] == pytest.approx(0.0)  # no roll: image x stays horizontal
    assert cam.centre[2] == pytest.approx(0.88)
    assert cam.project(np.zeros(3))[0] == pytest.approx(160.0, abs=1e-6)  # table centre on the vertical centre line


def test_backprojection_inverts_projection():
    cam = _cam(1.0, 17.3, 21.6)
    X = np.array([[0.1, 0.05, 0.0], [-0.3, 0.2, 0.0], [0.2, -0.1, 0.0]])
    uv = cam.project(X)
    np.testing.assert_allclose(cam.backproject(uv, cam.depth(X)), X, atol=1e-9)
    np.testing.assert_allclose(cam.backproject_to_plane(uv, 0.0), X, atol=1e-9)
    o, d = cam.ray(uv)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)


def test_points_behind_camera_are_nan():
    cam = _cam()
    assert np.isnan(cam.project(cam.centre - 2 * cam.R[2])).all()


def test_vicinity_ellipse_eq2():
    # object at the image centre: a = r*beta, b = r*beta*sin(tilt)
    a, b = vicinity_ellipse((160, 120), 10.0, 3.0, 300.0, 20.5, (160, 120))
    assert a == pytest.approx(30.0)
    assert b == pytest.approx(30.0 * math.sin(math.radians(20.5)))
    # lower in the image = seen more steeply = taller ellipse; off-centre horizontally = narrower
    a2, b2 = vicinity_ellipse((260, 200), 10.0, 3.0, 300.0, 20.5, (160, 120))
    assert b2 > b and a2 < a
    assert a2 == pytest.approx(30.0 * math.cos(math.atan(100 / 300)))
    assert b2 == pytest.approx(30.0 * math.sin(math.radians(20.5) + math.atan(80 / 300)))
    many = vicinity_ellipses(np.array([[160, 120], [260, 200]]), np.array([10.0, 10.0]), 3.0, 300.0, 20.5, (160, 120))
    np.testing.assert_allclose(many, [[a, b], [a2, b2]])


def test_vicinity_ellipse_approximates_projected_circle():
    """Eq. 2's ellipse is close to the true projection of a table circle of radius beta*R."""
    cam = _cam(1.0, 0.0, 20.5)
    centre = np.array([0.1, 0.0, 0.0])
    R_obj = 0.04
    ang = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    circle = centre + 3 * R_obj * np.stack([np.cos(ang), np.sin(ang), 0 * ang], axis=1)
    uv = cam.project(circle)
    true_a = (uv[:, 0].max() - uv[:, 0].min()) / 2
    true_b = (uv[:, 1].max() - uv[:, 1].min()) / 2
    c_uv = cam.project(centre)
    r_px = cam.K[0, 0] * R_obj / cam.depth(centre)
    a, b = vicinity_ellipse(tuple(c_uv), float(r_px), 3.0, cam.K[0, 0], 20.5, (160, 120))
    assert a == pytest.approx(true_a, rel=0.1)
    assert b == pytest.approx(true_b, rel=0.15)


def test_triangulation_multi_view():
    cams = [Camera.from_view(distance_m=2.8, height_m=1.6, pan_deg=p, tilt_deg=15, focal_px=800, width=640, height=480) for p in (-4.0, 0.0, 4.0)]
    X = np.array([0.1, 0.2, 1.0])
    uvs = np.stack([c.project(X) for c in cams])
    np.testing.assert_allclose(triangulate(cams, uvs), X, atol=1e-9)
    noisy = uvs + np.random.default_rng(1).normal(scale=0.3, size=uvs.shape)
    assert np.linalg.norm(triangulate(cams, noisy) - X) < 0.05
    uvs[1] = np.nan  # a lost view is skipped
    np.testing.assert_allclose(triangulate(cams, uvs), X, atol=1e-9)
    uvs[0] = np.nan
    assert np.isnan(triangulate(cams, uvs)).all()


def _random_rotation(rng) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    from core.geometry import quaternion_to_matrix

    return quaternion_to_matrix(q)


@pytest.mark.parametrize("seed", range(5))
def test_absolute_orientation_recovers_similarity(seed):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(30, 3))
    R = _random_rotation(rng)
    s, t = rng.uniform(0.5, 2.0), rng.normal(size=3)
    B = s * A @ R.T + t
    sim = absolute_orientation(A, B)
    np.testing.assert_allclose(sim.R, R, atol=1e-9)
    assert sim.scale == pytest.approx(s)
    np.testing.assert_allclose(sim.t, t, atol=1e-9)
    np.testing.assert_allclose(sim.apply(A), B, atol=1e-9)


def test_absolute_orientation_with_noise_matches_scipy():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(7)
    A = rng.normal(size=(100, 3))
    R = _random_rotation(rng)
    B = A @ R.T + np.array([0.3, -0.2, 1.0]) + rng.normal(scale=0.02, size=A.shape)
    sim = absolute_orientation(A, B, with_scale=False)
    ref, _ = Rotation.align_vectors(B - B.mean(0), A - A.mean(0))
    np.testing.assert_allclose(sim.R, ref.as_matrix(), atol=1e-6)
    assert np.degrees(np.arccos((np.trace(sim.R.T @ R) - 1) / 2)) < 1.0


def test_absolute_orientation_rejects_bad_input():
    with pytest.raises(ValueError, match="at least 3"):
        absolute_orientation(np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="equal shape"):
        absolute_orientation(np.zeros((4, 3)), np.zeros((5, 3)))


def test_look_rotation_is_right_handed():
    for pan in (0, 30, -45):
        R = look_rotation(pan, 20)
        np.testing.assert_allclose(np.cross(R[0], R[1]), R[2], atol=1e-12)
