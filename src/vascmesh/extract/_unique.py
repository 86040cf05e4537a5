"""Sorted unique values of a 1-D integer array by sort and compare.

numpy 2.4's ``np.unique`` without ``return_*`` options hashes its input: measured 1.15 s for
1.1 M int64 keys (the edges of a 190 k-vertex surface), against 0.026 s for a sort and a
comparison of neighbours.  The hot paths of the extraction use this instead.
"""

from __future__ import annotations

import numpy as np


def unique(values) -> np.ndarray:
    """Sorted distinct values of ``values`` (flattened), as ``np.unique(values)`` returns them."""
    ordered = np.sort(np.asarray(values).reshape(-1))
    if ordered.size == 0:
        return ordered
    return ordered[np.concatenate([[True], ordered[1:] != ordered[:-1]])]
