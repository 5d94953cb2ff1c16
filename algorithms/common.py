"""Helpers shared by every algorithm: the chi-square f-divergence functions.

Chi-square divergence (paper Eq 10-11), f(x) = (x - 1)^2:

* ``chi2_f(x)      = (x - 1)^2``
* ``chi2_w_star(y) = max(0, f'^{-1}(y)) = (1 + y / 2)_+`` (Eq 11 with xi_r = 1): the optimal
  density ratio d*/d^O for an advantage ``y``;
* ``chi2_f_star(y) = w* y - f(w*) = y + y^2 / 4`` for ``y > -2`` and ``-1`` below: the convex
  conjugate restricted to w >= 0 (the f_p^* of Eq 7 and Eq 13). It is C^1 with
  ``f_star'(y) = w*(y)``, which is what makes the dual value objective's stationarity condition
  the Bellman flow constraint.
"""

from __future__ import annotations

import numpy as np

CHI2_CLIP = -2.0  # w*(y) = 0 for y <= -2 (the -2 xi_r threshold of Eq 11 with xi_r = 1)


def chi2_f(x):
    return (x - 1.0) ** 2


def chi2_w_star(y):
    return np.maximum(0.0, 1.0 + y / 2.0)


def chi2_f_star(y):
    y = np.asarray(y, dtype=float)
    return np.where(y > CHI2_CLIP, y + y * y / 4.0, -1.0)


def chi2_f_star_second(y):
    """Second derivative of ``chi2_f_star`` (1/2 where w* > 0, else 0)."""
    return np.where(np.asarray(y) > CHI2_CLIP, 0.5, 0.0)

