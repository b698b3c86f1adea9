"""Plane fitting: least squares and RANSAC (Fischler & Bolles 1981), vectorised over hypotheses."""

from __future__ import annotations

import numpy as np

__all__ = ["fit_plane_lstsq", "fit_plane_ransac", "robust_sigma"]


def robust_sigma(values: np.ndarray, *, about: float | None = None) -> float:
    """Robust standard deviation: 1.4826 x the median absolute deviation (σ for normal noise).

    Parameters
    ----------
    values : (P,) float
    about : float, optional
        Centre the deviations are measured from; default the median of ``values``.  ``0.0`` for
        residuals that should be centred on zero (distances to a fitted plane).

    Returns
    -------
    float
        0.0 for no values.
    """
    x = np.asarray(values, dtype=np.float64)
    if x.size == 0:
        return 0.0
    centre = np.median(x) if about is None else about
    return 1.4826 * float(np.median(np.abs(x - centre)))


def fit_plane_lstsq(points: np.ndarray, weights: np.ndarray | None = None, *, like=None) -> np.ndarray:
    """Total-least-squares plane ``[nx, ny, nz, d]`` of (P, 3) points (P >= 3); with ``like`` (a plane ``[n, d]``),
    turned to face the same way as it."""
    p = np.asarray(points, dtype=np.float64)
    if len(p) < 3:
        raise ValueError(f"points: need at least 3 points to fit a plane, got {len(p)}")
    w = np.ones(len(p)) if weights is None else np.asarray(weights, dtype=np.float64)
    c = (w[:, None] * p).sum(axis=0) / w.sum()
    q = (p - c) * np.sqrt(w)[:, None]
    _, _, vt = np.linalg.svd(q, full_matrices=False)
    n = vt[-1]
    out = np.r_[n, -n @ c]
    return -out if like is not None and out[:3] @ np.asarray(like)[:3] < 0 else out


def fit_plane_ransac(
    points: np.ndarray,
    threshold: float,
    *,
    iterations: int = 512,
    seed: int = 0,
    refine: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """RANSAC plane of (P, 3) points.

    Parameters
    ----------
    points : (P, 3) float
    threshold : float
        Inlier distance.
    iterations : int
        Number of 3-point hypotheses (evaluated in batches).
    seed : int
    refine : bool
        Refit the best hypothesis to its inliers by least squares (twice).

    Returns
    -------
    plane : (4,) float64
        ``[nx, ny, nz, d]``.
    inlier_mask : (P,) bool
    """
    p = np.asarray(points, dtype=np.float64)
    if len(p) < 3:
        raise ValueError(f"points: need at least 3 points to fit a plane, got {len(p)}")
    rng = np.random.default_rng(seed)
    # score hypotheses on a subsample for speed, then take the best on all points
    sub = p if len(p) <= 20000 else p[rng.choice(len(p), 20000, replace=False)]
    best, best_score = None, -1
    batch = 64
    for start in range(0, iterations, batch):
        m = min(batch, iterations - start)
        idx = rng.integers(0, len(p), size=(m, 3))
        a, b, c = p[idx[:, 0]], p[idx[:, 1]], p[idx[:, 2]]
        n = np.cross(b - a, c - a)
        length = np.linalg.norm(n, axis=1)
        ok = length > 0
        if not ok.any():
            continue
        n = n[ok] / length[ok, None]
        d = -np.einsum("ij,ij->i", n, a[ok])
        score = (np.abs(sub @ n.T + d) < threshold).sum(axis=0)
        j = int(np.argmax(score))
        if score[j] > best_score:
            best_score, best = int(score[j]), np.r_[n[j], d[j]]
    if best is None:
        raise ValueError("points: all sampled triples are collinear")
    inliers = np.abs(p @ best[:3] + best[3]) < threshold
    if refine:
        for _ in range(2):
            if inliers.sum() < 3:
                break
            best = fit_plane_lstsq(p[inliers])
            inliers = np.abs(p @ best[:3] + best[3]) < threshold
    return best, inliers
