"""Image checks shared by the dataset tests: does a stored image show the camera the store declares?"""

from __future__ import annotations

import numpy as np


def best_shift(
    img: np.ndarray, ref: np.ndarray, reach: int = 2, margin: int = 20
) -> tuple[tuple[int, int], float]:
    """The (dy, dx) in [-reach, reach]^2 that best aligns ``img`` with ``ref`` (both blurred), and the
    correlation there."""
    import cv2

    a = cv2.GaussianBlur(img.astype(np.float32), (0, 0), 1.0)
    b = cv2.GaussianBlur(ref.astype(np.float32), (0, 0), 1.0)
    inner = b[margin:-margin, margin:-margin]
    scores = {}
    for dy in range(-reach, reach + 1):
        for dx in range(-reach, reach + 1):
            win = a[margin + dy : a.shape[0] - margin + dy, margin + dx : a.shape[1] - margin + dx]
            scores[(dy, dx)] = float(np.corrcoef(win.ravel(), inner.ravel())[0, 1])
    best = max(scores, key=lambda k: scores[k])
    return best, scores[best]
