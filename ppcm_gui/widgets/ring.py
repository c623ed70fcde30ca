"""A preallocated ring buffer whose newest samples are always one contiguous view.

Each column is stored twice (positions i and i + capacity), so the last n samples are the slice
``[head + capacity - n, head + capacity)``: plots get zero-copy views, and an append never
allocates.
"""

from __future__ import annotations

import numpy as np


class RingBuffer:
    def __init__(self, capacity: int, width: int) -> None:
        if capacity < 1 or width < 1:
            raise ValueError(f"ring buffer capacity {capacity}, width {width}: both must be >= 1")
        self.capacity = int(capacity)
        self.width = int(width)
        self._t = np.full(2 * self.capacity, np.nan)
        self._v = np.full((self.width, 2 * self.capacity), np.nan)  # column-major: curve rows
        self._head = 0  # next write position in [0, capacity)
        self._count = 0

    def __len__(self) -> int:
        return self._count

    def clear(self) -> None:
        self._head = 0
        self._count = 0

    def extend(self, t: np.ndarray, values: np.ndarray) -> None:
        """Append k samples: t (k,), values (k, width)."""
        t = np.asarray(t, dtype=float).reshape(-1)
        values = np.asarray(values, dtype=float).reshape(len(t), self.width)
        k = len(t)
        if k == 0:
            return
        if k > self.capacity:
            t, values, k = t[-self.capacity :], values[-self.capacity :], self.capacity
        cap = self.capacity
        first = min(k, cap - self._head)
        for offset in (0, cap):
            a = self._head + offset
            self._t[a : a + first] = t[:first]
            self._v[:, a : a + first] = values[:first].T
            if first < k:
                b = offset
                self._t[b : b + k - first] = t[first:]
                self._v[:, b : b + k - first] = values[first:].T
        self._head = (self._head + k) % cap
        self._count = min(cap, self._count + k)

    def last(self, n: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Views (t (n,), values (width, n)) of the newest n samples, oldest first."""
        n = self._count if n is None else max(0, min(int(n), self._count))
        end = self._head + self.capacity
        return self._t[end - n : end], self._v[:, end - n : end]

    def since(self, t_min: float) -> tuple[np.ndarray, np.ndarray]:
        """Views of the samples with t >= t_min (times assumed non-decreasing)."""
        t, v = self.last()
        i = int(np.searchsorted(t, t_min, side="left"))
        return t[i:], v[:, i:]


def peak_decimate(t: np.ndarray, v: np.ndarray, bins: int) -> tuple[np.ndarray, np.ndarray]:
    """Min/max per bin (2 points per bin) of curves ``v`` (m, n) over times ``t`` (n,).

    Keeps every extreme (a one-sample overload spike survives), so a plot a few hundred pixels
    wide gets about two points per pixel instead of thousands. The oldest ``n % bins`` samples
    are dropped so bins are equal; below ``2 * bins`` samples the data is returned unchanged.
    """
    n = len(t)
    if bins < 1 or n < 2 * bins:
        return t, v
    k = n // bins
    start = n - bins * k
    blocks = v[:, start:].reshape(v.shape[0], bins, k)
    out = np.empty((v.shape[0], bins, 2))
    np.min(blocks, axis=2, out=out[:, :, 0])
    np.max(blocks, axis=2, out=out[:, :, 1])
    tb = t[start:].reshape(bins, k)
    times = np.empty((bins, 2))
    times[:, 0] = tb[:, 0]
    times[:, 1] = tb[:, -1]
    return times.reshape(-1), out.reshape(v.shape[0], -1)
