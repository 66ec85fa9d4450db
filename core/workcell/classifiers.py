"""Level-1 trajectory classifiers of Hahn et al. Sec. 3.1 and their fusion (Eq. 2-3).

- :class:`PolynomialClassifier`: a second-order polynomial classifier
  (Schürmann, "Pattern Classification", 1996, ref. [15] of the paper): the
  complete quadratic expansion ``p(x) = (1, x_i, x_i x_j for i <= j)`` of the
  standardised features is mapped to one-hot class targets by least squares,
  ``A = argmin sum_n |y_n - A^T p(x_n)|^2``; the discriminant vector is
  ``d(x) = A^T p(x)``.  A tiny ridge term keeps the normal equations
  solvable when a feature is constant in the training set.
- :class:`MahalanobisKnownClassifier`: winner-takes-all on the working-action
  discriminant vector, then the distance of the window to the winner's site
  is compared with its training statistics, giving ``d_known``.
- :func:`fuse_discriminants`: Eq. 3 and the final normalisation.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

POLY_FORMAT = "actrec.workcell.polynomial/1"


def quadratic_expansion(x: np.ndarray) -> np.ndarray:
    """Complete second-order polynomial expansion of (n, D) features -> (n, 1 + D + D(D+1)/2).

    Order: constant, linear terms, then products x_i x_j for i <= j (row-major).
    """
    x = np.atleast_2d(np.asarray(x, dtype=float))
    n, D = x.shape
    iu, ju = np.triu_indices(D)
    return np.concatenate([np.ones((n, 1)), x, x[:, iu] * x[:, ju]], axis=1)


def normalise_discriminant(d: np.ndarray) -> np.ndarray:
    """Clip a discriminant vector to [0, 1] and scale it to unit (L1) length.

    The paper's normalised vectors have components in [0, 1] and (Eq. 2)
    sum to one, e.g. ``(d_trans, 1 - d_trans)``; an all-zero vector becomes
    uniform.  Works on (..., K) arrays.
    """
    d = np.clip(np.asarray(d, dtype=float), 0.0, 1.0)
    if d.ndim == 1:  # the per-frame path: one vector
        total = float(d.sum())
        return d / total if total > 1e-12 else np.full(d.shape, 1.0 / d.shape[0])
    s = d.sum(axis=-1, keepdims=True)
    k = d.shape[-1]
    return np.where(s > 1e-12, d / np.where(s > 1e-12, s, 1.0), 1.0 / k)


class PolynomialClassifier:
    """Second-order polynomial classifier fitted by least squares (Schürmann [15], Hahn et al. Sec. 3.1).

    Learned attributes: ``classes_`` (names), ``mean_``/``scale_`` (feature
    standardisation), ``coef_`` (P, K) mapping the expansion to the K class
    discriminants.
    """

    def __init__(self, ridge: float = 1e-6):
        if not ridge >= 0:
            raise ValueError(f"ridge must be >= 0, got {ridge!r}")
        self.ridge = float(ridge)
        self.classes_: list[str] = []
        self.mean_ = np.zeros(0)
        self.scale_ = np.ones(0)
        self.coef_ = np.zeros((0, 0))

    def fit(self, X: np.ndarray, y: Sequence[str], classes: Sequence[str] | None = None) -> "PolynomialClassifier":
        X = np.atleast_2d(np.asarray(X, dtype=float))
        y = list(y)
        if X.shape[0] != len(y):
            raise ValueError(f"polynomial classifier: {X.shape[0]} feature rows but {len(y)} labels")
        if not np.all(np.isfinite(X)):
            raise ValueError("polynomial classifier: training features must be finite")
        self.classes_ = list(classes) if classes is not None else sorted(set(y))
        missing = [c for c in self.classes_ if c not in set(y)]
        if missing:
            raise ValueError(f"polynomial classifier: no training samples of class(es) {', '.join(missing)}")
        unknown = sorted(set(y) - set(self.classes_))
        if unknown:
            raise ValueError(f"polynomial classifier: training labels {', '.join(unknown)} are not among the classes")
        self.mean_ = X.mean(axis=0)
        std = X.std(axis=0)
        self.scale_ = np.where(std > 1e-12, std, 1.0)
        P = quadratic_expansion((X - self.mean_) / self.scale_)
        index = {c: i for i, c in enumerate(self.classes_)}
        Y = np.zeros((len(y), len(self.classes_)))
        Y[np.arange(len(y)), [index[c] for c in y]] = 1.0
        # normal equations of the least-squares mapping, with a ridge for rank safety
        G = P.T @ P / len(y) + self.ridge * np.eye(P.shape[1])
        self.coef_ = np.linalg.solve(G, P.T @ Y / len(y))
        return self

    def decision_function(self, X: np.ndarray) -> np.ndarray:
        """Raw discriminants ``A^T p(x)``: (n, K), rows sum to ~1 (least squares with a constant term)."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        return quadratic_expansion((X - self.mean_) / self.scale_) @ self.coef_

    def predict_one(self, x: np.ndarray) -> np.ndarray:
        """Normalised discriminant vector of one feature vector (D,) -> (K,) (the per-frame path)."""
        z = (x - self.mean_) / self.scale_
        iu, ju = self._triu
        p = np.concatenate([[1.0], z, z[iu] * z[ju]])
        return normalise_discriminant(p @ self.coef_)

    @property
    def _triu(self) -> tuple[np.ndarray, np.ndarray]:
        if getattr(self, "_triu_cache", None) is None or self._triu_cache[0] != self.mean_.shape[0]:
            D = self.mean_.shape[0]
            self._triu_cache = (D, np.triu_indices(D))
        return self._triu_cache[1]

    def predict_normalised(self, X: np.ndarray) -> np.ndarray:
        """Normalised discriminant vectors (components in [0, 1], unit L1 length), (n, K)."""
        return normalise_discriminant(self.decision_function(X))

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": POLY_FORMAT,
            "ridge": self.ridge,
            "classes": self.classes_,
            "mean": self.mean_.tolist(),
            "scale": self.scale_.tolist(),
            "coef": self.coef_.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "PolynomialClassifier":
        if d.get("format") != POLY_FORMAT:
            raise ValueError(f"polynomial classifier: expected format {POLY_FORMAT!r}, got {d.get('format')!r}")
        c = cls(float(d["ridge"]))
        c.classes_ = [str(x) for x in d["classes"]]
        c.mean_ = np.asarray(d["mean"], dtype=float)
        c.scale_ = np.asarray(d["scale"], dtype=float)
        c.coef_ = np.asarray(d["coef"], dtype=float)
        D = c.mean_.shape[0]
        P = 1 + D + D * (D + 1) // 2
        if c.scale_.shape != (D,) or c.coef_.shape != (P, len(c.classes_)):
            raise ValueError(f"polynomial classifier: coef shape {c.coef_.shape} does not fit {D} features and {len(c.classes_)} classes")
        return c


class MahalanobisKnownClassifier:
    """Is the recognised working action a known one? (Hahn et al. Sec. 3.1)

    Winner-takes-all on the normalised working-action vector picks site k;
    the measured distance ``r`` of the wrist to site k is compared with the
    training statistics of that distance (mean ``mean_[k]``, standard
    deviation ``std_[k]`` over the training windows of known motion --
    working actions and transfers -- whose winner was k).  The one-sided
    Mahalanobis distance ``m = (r - mean_k) / std_k`` is reduced by
    ``margin_`` (learned: the ``quantile`` of m over the training windows of
    known motion, so that much of known motion never counts as unknown) and
    becomes ``d_known = exp(-max(0, m - margin_)^2 / 2)``.  Being closer to
    the site than usual is never evidence of unknown motion.
    """

    def __init__(self, quantile: float = 0.99, min_std: float = 0.01):
        if not 0 <= quantile <= 1:
            raise ValueError(f"known-motion quantile must be in [0, 1], got {quantile}")
        self.quantile = float(quantile)
        self.min_std = float(min_std)
        self.mean_ = np.zeros(0)
        self.std_ = np.ones(0)
        self.margin_ = 0.0

    def fit(self, d_work: np.ndarray, site_dist: np.ndarray) -> "MahalanobisKnownClassifier":
        """``d_work`` (n, S) working-action outputs, ``site_dist`` (n, S) measured distances, known motion only.

        ``site_dist`` may instead be (n, S, 3) displacement vectors (wrist minus
        site): then each winner's statistics are a mean vector and a full
        covariance matrix, and the test is the (two-sided) Mahalanobis
        distance of the displacement -- the multivariate form, which also
        knows in which directions known motion leaves a site.
        """
        d_work = np.atleast_2d(d_work)
        if np.ndim(site_dist) == 3:
            return self._fit_vectors(d_work, np.asarray(site_dist, dtype=float))
        site_dist = np.atleast_2d(site_dist)
        if d_work.shape != site_dist.shape or d_work.shape[0] < 2:
            raise ValueError(f"Mahalanobis classifier needs >= 2 samples of matching shape, got {d_work.shape} and {site_dist.shape}")
        S = site_dist.shape[1]
        winner = np.argmax(d_work, axis=1)
        r = site_dist[np.arange(len(winner)), winner]
        self.mean_ = np.zeros(S)
        self.std_ = np.ones(S)
        overall_mean, overall_std = float(r.mean()), float(max(r.std(), self.min_std))
        for k in range(S):
            rk = r[winner == k]
            if rk.size >= 2:
                self.mean_[k], self.std_[k] = float(rk.mean()), float(max(rk.std(), self.min_std))
            else:  # a site that never wins in training: fall back to the pooled statistics
                self.mean_[k], self.std_[k] = overall_mean, overall_std
        self.margin_ = max(0.0, float(np.quantile((r - self.mean_[winner]) / self.std_[winner], self.quantile)))
        return self

    def _fit_vectors(self, d_work: np.ndarray, disp: np.ndarray) -> "MahalanobisKnownClassifier":
        n, S, _ = disp.shape
        winner = np.argmax(d_work, axis=1)
        x = disp[np.arange(n), winner]
        self.mean_ = np.zeros((S, 3))
        self.std_ = np.ones(S)
        self.icov_ = np.zeros((S, 3, 3))
        reg = self.min_std**2 * np.eye(3)
        for k in range(S):
            xk = x[winner == k] if np.sum(winner == k) >= 4 else x
            self.mean_[k] = xk.mean(axis=0)
            self.icov_[k] = np.linalg.inv(np.cov(xk.T) + reg)
        m = self.mahalanobis(d_work, disp)
        self.margin_ = max(0.0, float(np.quantile(m, self.quantile)))
        return self

    @property
    def vector(self) -> bool:
        return self.mean_.ndim == 2

    def mahalanobis(self, d_work: np.ndarray, site_dist: np.ndarray) -> np.ndarray:
        d_work = np.atleast_2d(d_work)
        if self.vector:
            disp = np.asarray(site_dist, dtype=float).reshape(d_work.shape[0], -1, 3)
            winner = np.argmax(d_work, axis=1)
            dx = disp[np.arange(len(winner)), winner] - self.mean_[winner]
            return np.sqrt(np.einsum("ni,nij,nj->n", dx, self.icov_[winner], dx))
        site_dist = np.atleast_2d(site_dist)
        winner = np.argmax(d_work, axis=1)
        r = site_dist[np.arange(len(winner)), winner]
        return (r - self.mean_[winner]) / self.std_[winner]

    def d_known(self, d_work: np.ndarray, site_dist: np.ndarray) -> np.ndarray:
        """(n,) values in [0, 1]: the first component of the normalised vector d~_known (Eq. 2)."""
        m = np.maximum(0.0, self.mahalanobis(d_work, site_dist) - self.margin_)
        return np.exp(-0.5 * m * m)

    def to_dict(self) -> dict[str, Any]:
        d = {"quantile": self.quantile, "min_std": self.min_std, "mean": self.mean_.tolist(), "std": self.std_.tolist(), "margin": self.margin_}
        if self.vector:
            d["icov"] = self.icov_.tolist()
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "MahalanobisKnownClassifier":
        c = cls(float(d["quantile"]), float(d["min_std"]))
        c.mean_ = np.asarray(d["mean"], dtype=float)
        c.std_ = np.asarray(d["std"], dtype=float)
        c.margin_ = float(d["margin"])
        if "icov" in d:
            c.icov_ = np.asarray(d["icov"], dtype=float)
            if c.mean_.ndim != 2 or c.icov_.shape != (c.mean_.shape[0], 3, 3):
                raise ValueError("Mahalanobis classifier: vector statistics need (S, 3) means and (S, 3, 3) inverse covariances")
            return c
        if c.mean_.shape != c.std_.shape or c.mean_.ndim != 1 or np.any(c.std_ <= 0):
            raise ValueError("Mahalanobis classifier: mean and std must have one positive entry per site")
        return c


class PathKnownClassifier:
    """Is the motion a known one, judged by the distance to the path the task expects? (Hahn et al. Sec. 3.1-3.2)

    The measured distance ``r`` is that of the wrist (optionally extrapolated
    along the window's motion) to an *expected path*: the segment from the
    site of a state the level-2 HMM holds likely to the site of the working
    action that follows it in the learned cycle (docs/workcell.md).  A
    transfer runs along that segment, arcing away from it most in the
    middle, and a working action stays at its end, so known motion keeps
    close to it; a disturbance that leaves the site in another direction
    leaves it at once.  Like the paper's Mahalanobis classifier the test
    compares ``r`` with training statistics, here conditioned on where along
    the segment the wrist is (``s`` in [0, 1]): mean and standard deviation
    ``mu(s) = mean_[0] + mean_[1] sin(pi s)``, ``sigma(s) = std_[0] +
    std_[1] sin(pi s)`` (least squares over the training windows of known
    motion; the arc of a minimum-jerk transfer grows like sin(pi s)).
    ``m = (r - mu(s)) / sigma(s)`` reduced by the learned ``margin_`` (its
    ``quantile`` over those windows) gives ``d_known = exp(-max(0, m -
    margin_)^2 / 2)``; of several expected paths the best one counts.
    """

    def __init__(self, quantile: float = 1.0, min_std: float = 0.005):
        if not 0 <= quantile <= 1:
            raise ValueError(f"known-path quantile must be in [0, 1], got {quantile}")
        self.quantile = float(quantile)
        self.min_std = float(min_std)
        self.mean_ = np.zeros(2)
        self.std_ = np.array([1.0, 0.0])
        self.margin_ = 0.0

    @staticmethod
    def _basis(along: np.ndarray) -> np.ndarray:
        return np.stack([np.ones_like(along), np.sin(np.pi * np.clip(along, 0.0, 1.0))], axis=-1)

    def fit(self, path_dist: np.ndarray, along: np.ndarray) -> "PathKnownClassifier":
        """``path_dist`` (n,) distances of the training windows of known motion to their expected path, ``along`` (n,) their position s on it."""
        r = np.asarray(path_dist, dtype=float).reshape(-1)
        s = np.asarray(along, dtype=float).reshape(-1)
        if r.size < 4 or r.shape != s.shape or not np.all(np.isfinite(r)) or not np.all(np.isfinite(s)):
            raise ValueError(f"path classifier needs >= 4 finite training distances with their positions, got {r.size} and {s.size}")
        B = self._basis(s)
        self.mean_ = np.linalg.lstsq(B, r, rcond=None)[0]
        # sqrt(pi/2) * mean absolute deviation estimates sigma of a normal deviation, robust to a few outliers
        dev = np.sqrt(np.pi / 2.0) * np.abs(r - B @ self.mean_)
        self.std_ = np.linalg.lstsq(B, dev, rcond=None)[0]
        self.margin_ = max(0.0, float(np.quantile(self.mahalanobis(r, s), self.quantile)))
        return self

    def mahalanobis(self, path_dist: np.ndarray, along: np.ndarray) -> np.ndarray:
        """One-sided normalised distance ``(r - mu(s)) / sigma(s)``, elementwise."""
        B = self._basis(np.asarray(along, dtype=float))
        sigma = np.maximum(B @ self.std_, self.min_std)
        return (np.asarray(path_dist, dtype=float) - B @ self.mean_) / sigma

    def d_known(self, path_dist: np.ndarray, along: np.ndarray) -> np.ndarray:
        """(n,) values in [0, 1]: the first component of d~_known (Eq. 2) from the path distance and position."""
        m = np.maximum(0.0, self.mahalanobis(path_dist, along) - self.margin_)
        return np.exp(-0.5 * m * m)

    def to_dict(self) -> dict[str, Any]:
        return {"quantile": self.quantile, "min_std": self.min_std, "mean": self.mean_.tolist(), "std": self.std_.tolist(), "margin": self.margin_}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "PathKnownClassifier":
        c = cls(float(d["quantile"]), float(d["min_std"]))
        c.mean_ = np.asarray(d["mean"], dtype=float)
        c.std_ = np.asarray(d["std"], dtype=float)
        c.margin_ = float(d["margin"])
        if c.mean_.shape != (2,) or c.std_.shape != (2,):
            raise ValueError("path classifier: mean and std need two coefficients each (constant, sin(pi s))")
        return c


def fuse_discriminants(d_trans: np.ndarray, d_known: np.ndarray, d_work: np.ndarray) -> np.ndarray:
    """Hahn et al. Eq. 3 followed by the normalisation to unit length.

    ``d_trans`` (n,) and ``d_known`` (n,) are the first components of the
    normalised vectors of Eq. 2, ``d_work`` (n, S) the normalised
    working-action vector.  Returns (n, 2 + S): unknown, transfer, one per site.
    """
    d_trans = np.asarray(d_trans, dtype=float).reshape(-1)
    d_known = np.asarray(d_known, dtype=float).reshape(-1)
    d_work = np.atleast_2d(d_work)
    out = np.concatenate(
        [(1.0 - d_known)[:, None], (d_known * d_trans)[:, None], (d_known * (1.0 - d_trans))[:, None] * d_work], axis=1
    )
    return normalise_discriminant(out)
