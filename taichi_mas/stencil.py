"""The field update of the parallel (large-grid) driver.

``advance_field`` advances rho by ``n_sub`` substeps starting at parity ``p``
and time ``t0``; it returns nothing (the parity afterwards is
``(p + n_sub) % 2``). Sources are evaluated at the start of each substep.
"""

from . import engine


def advance_field(st, p: int, t0: float, n_sub: int, dt_s: float) -> None:
    for sub in range(n_sub):
        engine.substep_parallel(st, (p + sub) % 2, t0 + sub * dt_s)
