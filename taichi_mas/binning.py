"""Cell updates of the parallel (large-grid) driver.

``update_cells(st, n)``: item 2 of spec 11 when due at step n (assignment,
centroids), then the per-cell reading sums used by the release law.
"""

from . import engine


def update_cells(st, n: int) -> None:
    engine.cells_parallel(st, n)
