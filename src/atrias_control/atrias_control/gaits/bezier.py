"""Bezier polynomials for the virtual constraints (degree 5: six coefficients per output)."""

from __future__ import annotations

from math import comb

import numpy as np

DEGREE = 5


def basis(s, degree: int = DEGREE):
    """Bernstein basis values b_k(s), k = 0..degree. Works on floats, NumPy and CasADi."""
    return [comb(degree, k) * s**k * (1 - s) ** (degree - k) for k in range(degree + 1)]


def evaluate(alpha: np.ndarray, s: float) -> np.ndarray:
    """h_d(s) for alpha of shape (outputs, degree + 1)."""
    alpha = np.asarray(alpha, dtype=float)
    return alpha @ np.array(basis(float(s), alpha.shape[1] - 1))


def derivatives(alpha: np.ndarray, s: float):
    """(h_d, dh_d/ds, d2h_d/ds2) at s."""
    alpha = np.asarray(alpha, dtype=float)
    degree = alpha.shape[1] - 1
    d1 = degree * np.diff(alpha, axis=1)
    d2 = (degree - 1) * np.diff(d1, axis=1)
    return (
        alpha @ np.array(basis(s, degree)),
        d1 @ np.array(basis(s, degree - 1)),
        d2 @ np.array(basis(s, degree - 2)),
    )


def fit(s: np.ndarray, values: np.ndarray, degree: int = DEGREE) -> np.ndarray:
    """Least-squares Bezier coefficients (outputs, degree + 1) through samples values[:, i] at s[i]."""
    matrix = np.array([basis(si, degree) for si in np.asarray(s, dtype=float)])
    coeffs, *_ = np.linalg.lstsq(matrix, np.asarray(values, dtype=float).T, rcond=None)
    return coeffs.T
