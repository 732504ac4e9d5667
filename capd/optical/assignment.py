"""The minimum-cost assignment of rows to columns (Hungarian) as a compiled kernel; no gating here.

The trackers pair tens of markers with tens of blobs or points each frame, inside other kernels
where scipy's ``linear_sum_assignment`` cannot be called; this is the shortest augmenting path
form of the Hungarian method, O(n^2 m) for n rows and m columns, on a dense finite cost matrix.
"""

from __future__ import annotations

import numpy as np

from capd.frame import FloatArray
from capd.jit import kernel
from capd.optical.camera import IntArray


@kernel
def assign(cost: FloatArray, column_of: IntArray) -> None:
    """Into ``column_of`` (rows,): the column each row of ``cost`` (rows, columns) takes in the
    assignment of least total cost, -1 for the rows left over when there are more rows than
    columns."""
    rows, columns = cost.shape
    column_of[:] = -1
    if rows == 0 or columns == 0:
        return
    if rows <= columns:
        _augment(cost, column_of)
    else:
        row_of = np.empty(columns, dtype=np.int64)
        _augment(np.ascontiguousarray(cost.T), row_of)  # a copy: one compilation, for C order
        for column in range(columns):
            column_of[row_of[column]] = column


@kernel
def _augment(cost: FloatArray, column_of: IntArray) -> None:
    """``assign`` for rows <= columns: rows are added one by one, each along the shortest
    augmenting path under the dual potentials (index 0 of ``row_at``/``via`` is a virtual column)."""
    rows, columns = cost.shape
    row_potential = np.zeros(rows + 1)
    column_potential = np.zeros(columns + 1)
    row_at = np.zeros(columns + 1, dtype=np.int64)  # 1-based row holding each column, 0 for none
    via = np.zeros(columns + 1, dtype=np.int64)
    slack = np.empty(columns + 1)
    used = np.empty(columns + 1, dtype=np.bool_)
    for row in range(1, rows + 1):
        row_at[0] = row
        column = 0
        slack[:] = np.inf
        used[:] = False
        while True:
            used[column] = True
            current = row_at[column]
            delta = np.inf
            nearest = 0
            for j in range(1, columns + 1):
                if not used[j]:
                    reduced = cost[current - 1, j - 1] - row_potential[current] - column_potential[j]
                    if reduced < slack[j]:
                        slack[j] = reduced
                        via[j] = column
                    if slack[j] < delta:
                        delta = slack[j]
                        nearest = j
            for j in range(columns + 1):
                if used[j]:
                    row_potential[row_at[j]] += delta
                    column_potential[j] -= delta
                else:
                    slack[j] -= delta
            column = nearest
            if row_at[column] == 0:
                break
        while column != 0:
            previous = via[column]
            row_at[column] = row_at[previous]
            column = previous
    for j in range(1, columns + 1):
        if row_at[j] != 0:
            column_of[row_at[j] - 1] = j - 1
