"""Stream timing shared by the builders: nearest samples, rates, the frames inside a span, the window gap
bound of an image clock. Seconds, Hz. Pure functions (numpy)."""

from __future__ import annotations

import numpy as np


def nearest_within(t_src: np.ndarray, t_query: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Index of the nearest ``t_src`` (sorted) sample to each query and whether it lies within ``tol`` s.

    Ties go to the earlier sample.
    """
    t_src = np.asarray(t_src, dtype=np.float64)
    tq = np.asarray(t_query, dtype=np.float64)
    if len(t_src) == 0:
        return np.zeros(len(tq), dtype=np.int64), np.zeros(len(tq), dtype=bool)
    j = np.clip(np.searchsorted(t_src, tq), 1, max(len(t_src) - 1, 1))
    if len(t_src) == 1:
        j0 = np.zeros(len(tq), dtype=np.int64)
    else:
        before, after = t_src[j - 1], t_src[j]
        j0 = np.where(np.abs(tq - before) <= np.abs(after - tq), j - 1, j)
    ok = np.abs(t_src[j0] - tq) <= tol
    return j0.astype(np.int64), ok


def median_period_s(t: np.ndarray) -> float | None:
    """Median step (s) of increasing stamps ``t``; None with fewer than two."""
    t = np.asarray(t, dtype=np.float64)
    return float(np.median(np.diff(t))) if len(t) >= 2 else None


def median_rate_hz(t: np.ndarray) -> float | None:
    """``1 / median step`` (Hz) of increasing stamps ``t``; None with fewer than two."""
    p = median_period_s(t)
    return 1.0 / p if p else None


def images_in_span(t_img: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """Indices of the image stamps inside ``[t0, t1]`` (e.g. the ground-truth span)."""
    t = np.asarray(t_img, dtype=np.float64)
    return np.nonzero((t >= t0) & (t <= t1))[0].astype(np.int64)


def window_max_gap(t_candidates: np.ndarray, periods: float) -> float | None:
    """Image-clock gap bound (s): ``periods`` x the median step of the candidate frame stamps."""
    p = median_period_s(t_candidates)
    return periods * p if p else None
