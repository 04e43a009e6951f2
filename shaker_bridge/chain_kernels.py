"""Kernels of the drive chain's signal models (``chain``)."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def first_order_section(b0: float, b1: float, a1: float, x: np.ndarray, z: float) -> tuple[np.ndarray, float]:
    """y[n] = b0 x[n] + b1 x[n-1] - a1 y[n-1] over a block ``x``, carrying the state ``z``:
    (y, the state after the block). The transposed direct form of scipy.signal.lfilter with
    its operations in its order, so its samples equal lfilter's."""
    y = np.empty_like(x)
    for n in range(x.size):
        yn = z + b0 * x[n]
        z = b1 * x[n] - a1 * yn
        y[n] = yn
    return y, z
