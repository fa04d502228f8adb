"""The fused driver: one kernel launch runs many control steps of every member.

Small grids are launch-bound (a parallel loop over a 31 x 31 grid costs about
150 us to wake the thread pool), so :func:`engine.advance_fused` runs each
member's steps serially inside one launch, members in parallel; the order of
a step is :func:`engine.advance_member`.
"""

from __future__ import annotations

from .. import engine


class FusedDriver:
    name = "fused"

    def __init__(self, sim):
        self.sim = sim

    def warm_up(self, parity: int) -> None:
        st = self.sim.st
        engine.advance_fused(st, 0, 0, parity, 0, st.B == 1)

    def advance(self, n0: int, n_steps: int, parity: int, observe_last: bool) -> None:
        st = self.sim.st
        engine.advance_fused(st, n0, n_steps, parity, int(observe_last), st.B == 1)

    def observe(self, n: int, parity: int) -> None:
        st = self.sim.st
        engine.advance_fused(st, n, 0, parity, 1, st.B == 1)
