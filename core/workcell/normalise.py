"""Normalisation of trajectories w.r.t. translation, rotation and scale (Hahn et al. Sec. 3.2).

"the trajectories are normalised w.r.t. translation, rotation, and scaling.
For this purpose we apply the quaternion-based approach introduced in [10]"
(Horn, JOSA A 4(4), 1987 -- :func:`core.geometry.absolute_orientation`).

Horn's solution: translation by the centroids, scale by the ratio of RMS
radii (his symmetric scale), rotation by the unit quaternion that is the
eigenvector of the largest eigenvalue of his symmetric 4x4 matrix N.  Here
both trajectories are first centred and scaled to unit RMS radius -- which
*is* Horn's translation and symmetric scale -- so only the rotation is left
per pair; :func:`horn_rotation_batch` computes it for many pairs at once.

A window in which the hand hardly moves would be blown up into pure noise
by scale normalisation; the RMS radius is therefore floored at
``scale_floor`` metres (documented in docs/ldt.md).
"""

from __future__ import annotations

import numpy as np

from core.geometry import absolute_orientation

DEFAULT_SCALE_FLOOR = 0.01  # metres


def normalise_translation_scale(X: np.ndarray, scale_floor: float = DEFAULT_SCALE_FLOOR) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centre trajectories (..., W, 3) on their centroid and divide by their RMS radius (floored).

    Returns (normalised, centroid (..., 3), scale (...,)).  This is Horn's
    translation and symmetric scale applied to each trajectory on its own.
    """
    X = np.asarray(X, dtype=float)
    c = X.mean(axis=-2)
    Y = X - c[..., None, :]
    rms = np.sqrt(np.mean(np.sum(Y * Y, axis=-1), axis=-1))
    s = np.maximum(rms, scale_floor)
    return Y / s[..., None, None], c, s


def horn_matrix(M: np.ndarray) -> np.ndarray:
    """Horn's symmetric 4x4 matrix N from the correlation matrices M = sum a_i b_i^T, (K, 3, 3) -> (K, 4, 4)."""
    Sxx, Sxy, Sxz = M[:, 0, 0], M[:, 0, 1], M[:, 0, 2]
    Syx, Syy, Syz = M[:, 1, 0], M[:, 1, 1], M[:, 1, 2]
    Szx, Szy, Szz = M[:, 2, 0], M[:, 2, 1], M[:, 2, 2]
    N = np.empty((M.shape[0], 4, 4))
    N[:, 0, 0] = Sxx + Syy + Szz
    N[:, 0, 1] = N[:, 1, 0] = Syz - Szy
    N[:, 0, 2] = N[:, 2, 0] = Szx - Sxz
    N[:, 0, 3] = N[:, 3, 0] = Sxy - Syx
    N[:, 1, 1] = Sxx - Syy - Szz
    N[:, 1, 2] = N[:, 2, 1] = Sxy + Syx
    N[:, 1, 3] = N[:, 3, 1] = Szx + Sxz
    N[:, 2, 2] = -Sxx + Syy - Szz
    N[:, 2, 3] = N[:, 3, 2] = Syz + Szy
    N[:, 3, 3] = -Sxx - Syy + Szz
    return N


def quaternions_to_matrices(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (K, 3, 3) of quaternions (K, 4) in (w, x, y, z) order (normalised here)."""
    q = q / np.sqrt(np.sum(q * q, axis=1, keepdims=True))
    w, x, y, z = q.T
    xx, yy, zz, xy, xz, yz, wx, wy, wz = x * x, y * y, z * z, x * y, x * z, y * z, w * x, w * y, w * z
    R = np.stack(
        [1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy), 2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx), 2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy)],
        axis=1,
    )
    return R.reshape(-1, 3, 3)


def _linear_maps() -> tuple[np.ndarray, np.ndarray]:
    """Horn's N as a linear map of M (9 -> 16) and R as a quadratic form of q (16 -> 9).

    N is linear in the entries of M, and the rotation matrix of a
    quaternion q is homogeneous quadratic in q (``R = (w^2 - v.v) I + 2 v v^T
    + 2 w [v]x`` divided by |q|^2), so both become one matrix product.
    """
    L = np.zeros((9, 16))
    for k in range(9):
        E = np.zeros((1, 3, 3))
        E.flat[k] = 1.0
        L[k] = horn_matrix(E).reshape(16)

    def rot_h(q: np.ndarray) -> np.ndarray:
        w, x, y, z = q
        return np.array(
            [
                [w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)],
                [2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)],
                [2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z],
            ]
        ).reshape(9)

    C = np.zeros((4, 4, 9))
    eye = np.eye(4)
    for i in range(4):
        for j in range(4):
            C[i, j] = (rot_h(eye[i] + eye[j]) - rot_h(eye[i] - eye[j])) / 4.0  # polarisation
    return L, C.reshape(16, 9)


HORN_N_OF_M, ROTATION_OF_QQ = _linear_maps()


def horn_rotations_from_correlation(M: np.ndarray, bound: np.ndarray, squarings: int = 4, refine_squarings: int = 0) -> np.ndarray:
    """Horn's rotations (K, 3, 3) from correlation matrices M = sum a_i b_i^T (K, 3, 3).

    ``bound`` (K,) must bound the eigenvalues of N in absolute value (e.g.
    ``sqrt(sum|a|^2 sum|b|^2)``).  The top eigenvector of N is found by
    repeated squaring of the shifted, positive semi-definite ``(N + bound I) / (4 bound)``
    (trace 1): after ``squarings`` steps the matrix is ~ q q^T up to the
    ratio of the two largest eigenvalues to the power 2^squarings, and its
    largest-diagonal column is q.  Where the top eigenvalues (nearly)
    coincide the rotation is ill-determined anyway and any vector of that
    eigenspace is about as good; ``refine_squarings`` further squarings are
    spent on just the pairs whose matrix is not yet rank one (purity
    ``|P|_F^2 / tr(P)^2 < 1 - 1e-6``), which makes the result agree with an
    exact eigendecomposition nearly always.  (Batched eigh costs ~1.5 us per
    4x4 matrix; this a fraction of it.)
    """
    K = M.shape[0]
    b = bound + 1e-12
    P = M.reshape(K, 9) @ HORN_N_OF_M
    P[:, ::5] += b[:, None]  # the diagonal of the flattened 4x4
    P *= (0.25 / b)[:, None]
    P = P.reshape(K, 4, 4)
    for _ in range(squarings):
        P = np.matmul(P, P)
    if refine_squarings > 0:
        # ill-conditioned pairs (two top eigenvalues close) are not rank one yet: square those further
        flat = P.reshape(K, 16)
        tr = flat[:, ::5].sum(axis=1)
        purity = np.sum(flat * flat, axis=1) / np.maximum(tr * tr, 1e-300)
        hard = np.flatnonzero(purity < 1.0 - 1e-6)
        if hard.size:
            Q = P[hard]
            for _ in range(refine_squarings):
                Q = np.matmul(Q, Q)
                Q /= np.trace(Q, axis1=1, axis2=2)[:, None, None] + 1e-300
            P[hard] = Q
    col = np.argmax(P.reshape(K, 16)[:, ::5], axis=1)
    q = P[np.arange(K), :, col]
    qq = (q[:, :, None] * q[:, None, :]).reshape(K, 16)
    R = (qq @ ROTATION_OF_QQ) / np.sum(q * q, axis=1)[:, None]
    return R.reshape(K, 3, 3)


def horn_rotation_batch(A: np.ndarray, B: np.ndarray, squarings: int = 4) -> np.ndarray:
    """Horn's quaternion rotation for K centred pairs: R (K, 3, 3) maximising sum_i b_i . (R a_i).

    ``A`` is (W, 3) (one window against all) or (K, W, 3); ``B`` is (K, W, 3).
    See :func:`horn_rotations_from_correlation`.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    if A.ndim == 2:
        M = np.matmul(A.T[None], B)
        bound = np.sqrt(np.sum(A * A) * np.sum(B * B, axis=(1, 2)))
    else:
        M = np.matmul(np.swapaxes(A, 1, 2), B)
        bound = np.sqrt(np.sum(A * A, axis=(1, 2)) * np.sum(B * B, axis=(1, 2)))
    return horn_rotations_from_correlation(M, bound, squarings)


def align_to_references(window_hat: np.ndarray, refs_hat: np.ndarray) -> np.ndarray:
    """Rotate one normalised window (W, 3) onto each of K normalised references (K, W, 3): (K, W, 3)."""
    R = horn_rotation_batch(window_hat, refs_hat)
    return np.matmul(window_hat[None], np.swapaxes(R, 1, 2))


def align_pair(window: np.ndarray, reference: np.ndarray, scale_floor: float = DEFAULT_SCALE_FLOOR) -> tuple[np.ndarray, np.ndarray]:
    """One pair, via :func:`core.geometry.absolute_orientation`: (aligned normalised window, normalised reference).

    The reference implementation the batched path is tested against.
    """
    a, _, _ = normalise_translation_scale(window, scale_floor)
    b, _, _ = normalise_translation_scale(reference, scale_floor)
    if len(a) < 3:
        return a, b
    sim = absolute_orientation(a, b, with_scale=False)
    return a @ sim.R.T, b
