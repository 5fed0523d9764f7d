"""Non-negative least squares (Lawson & Hanson 1974), numpy only, for the controllability check."""

from __future__ import annotations

import numpy as np


def nnls(a: np.ndarray, b: np.ndarray, max_iter: int | None = None) -> tuple[np.ndarray, float]:
    """Solve min ||a x − b||₂ subject to x ≥ 0. Returns (x, residual norm)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    m, n = a.shape
    max_iter = max_iter or 3 * n
    x = np.zeros(n)
    passive = np.zeros(n, dtype=bool)
    w = a.T @ (b - a @ x)
    tol = 10 * np.finfo(float).eps * np.linalg.norm(a, 1) * max(m, n)
    it = 0
    while (~passive).any() and (w[~passive] > tol).any():
        j = np.argmax(np.where(passive, -np.inf, w))
        passive[j] = True
        while True:
            it += 1
            if it > max_iter:
                break
            s = np.zeros(n)
            s[passive] = np.linalg.lstsq(a[:, passive], b, rcond=None)[0]
            if (s[passive] > 0).all():
                x = s
                break
            mask = passive & (s <= 0)
            alpha = np.min(x[mask] / (x[mask] - s[mask]))
            x = x + alpha * (s - x)
            passive &= x > tol
            x[~passive] = 0.0
        w = a.T @ (b - a @ x)
        if it > max_iter:
            break
    return x, float(np.linalg.norm(a @ x - b))
