"""Bipartite matching with forbidden pairs, shared by EPA and the CLEAR-MOT accumulator."""
from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment


def match_with_gating(cost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Minimum-cost matching that first maximises the number of allowed pairs.

    Args:
        cost: (R, C) pair costs; non-finite entries (nan, inf) mark pairs that may not be matched.

    Returns:
        (rows, cols): (N,) int arrays of matched pairs, all with finite cost, rows ascending.

    A forbidden pair gets a cost larger than any set of allowed pairs could sum to (the same trick as
    motmetrics' ``add_expensive_edges``), so the solver never trades an allowed pair for a cheaper
    assignment, and pairs that landed on a forbidden edge are dropped afterwards.
    """
    cost = np.asarray(cost, dtype=np.float64)
    if cost.ndim != 2:
        raise ValueError(f"cost must be 2-D, got shape {cost.shape}")
    empty = np.zeros(0, dtype=np.int64)
    if cost.size == 0:
        return empty, empty
    allowed = np.isfinite(cost)
    if not allowed.any():
        return empty, empty
    r = min(cost.shape)
    c = np.abs(cost[allowed]).max() + 1.0
    # Choosing one forbidden edge and r - 1 best edges must cost more than r worst allowed edges.
    finite = np.where(allowed, cost, 2.0 * r * c + 1.0)
    rows, cols = linear_sum_assignment(finite)
    keep = allowed[rows, cols]
    return rows[keep].astype(np.int64), cols[keep].astype(np.int64)
