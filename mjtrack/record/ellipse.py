"""Covariance ellipses, vectorised over agents."""

from __future__ import annotations

import numpy as np

__all__ = ["cov_ellipses"]


def cov_ellipses(S: np.ndarray, k: float = 2.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Semi-axes and orientation of the k-sigma ellipses of 2x2 covariances.

    S: (N, 2, 2) position covariances, m^2. Returns (major, minor, angle):
    semi-axes in m (k * sqrt of the eigenvalues) and the major axis's angle
    from world x, rad, each (N,). Closed form for symmetric 2x2 matrices.
    """
    a, b, c = S[:, 0, 0], S[:, 0, 1], S[:, 1, 1]
    mean, diff = (a + c) / 2, (a - c) / 2
    rad = np.sqrt(diff * diff + b * b)
    l1, l2 = mean + rad, np.maximum(mean - rad, 0.0)
    angle = 0.5 * np.arctan2(2 * b, a - c)
    return k * np.sqrt(l1), k * np.sqrt(l2), angle
