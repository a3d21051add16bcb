"""Connected components of items joined in pairs (union-find): the map's feature tracks and its merged defects."""
from __future__ import annotations

from collections.abc import Iterable

import numpy as np


def components(count: int, edges: Iterable[tuple[int, int]]) -> np.ndarray:
    """(count,) int: each item's component, named by its smallest member, after joining the pairs (a, b) of item
    indices in ``edges`` (read once, so a generator may compute them as it goes)."""
    parent = np.arange(count)

    def root(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for a, b in edges:
        ra, rb = root(a), root(b)
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    return np.array([root(i) for i in range(count)], dtype=np.int64)
