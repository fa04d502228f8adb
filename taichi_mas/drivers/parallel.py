"""The parallel driver: one control step as a handful of launches, each
parallel over (member, row), (member, sensor) or (member, robot). Large grids
use it. The order of a step (docs/model.md §11):

1. read the sensors (:func:`engine.read_parallel`);
2. when due, the cells and centroids (:func:`binning.update_cells`); with
   control.controller, the controller's targets and release rates
   (:class:`controllers.Hook`, Python, once for the whole batch);
3. the release rates and the row of step n (:func:`engine.record_parallel`);
4. the field's substeps with sources and actuators (:func:`stencil.advance_field`);
5. the step's terms into the ledger (:func:`engine.close_step_parallel`);
6. the robots and obstacles (:func:`engine.robots_parallel`), and moving
   sensors (:func:`mobile.move`).
"""

from __future__ import annotations

from .. import binning, engine, mobile, stencil


class ParallelDriver:
    """The order of a step as launches (advance); each item is a method a
    subclass may replace (the GPU driver replaces items 1-4)."""

    name = "parallel"
    runs_on_gpu = False  # CPU-tuned: row pairs per thread, temporal blocking, a tile's sensors a thread

    def __init__(self, sim):
        self.sim = sim
        self.fuse_substeps = sim.scenarios[0].run.fuse_substeps  # shared by the batch (BATCH_RULE)
        self.hook = None
        if sim.scenarios[0].control.controller:
            from ..controllers import Hook

            self.hook = Hook(sim)

    def warm_up(self, parity: int) -> None:
        """Step -1 is before any reaction step, so no robot moves or releases
        and no cell update is due; the substep writes only the scratch parity
        of rho, which the next substep overwrites."""
        st = self.sim.st
        self.read(st, -1, parity)
        self.update_cells(st, -1)
        self.record(st, -1, parity, 0)
        self.warm_field(st, parity)
        self.move_robots(st, -1, 0)
        if st.moving_sensors:
            mobile.move(st, -1, 1)  # dry: compiles, moves nothing

    def advance(self, n0: int, n_steps: int, parity: int, observe_last: bool) -> None:
        sim = self.sim
        st, s = sim.st, sim.shape.substeps
        dt = sim.scenarios[0].time.dt
        for k in range(n_steps + int(observe_last)):
            n = n0 + k
            p = (parity + k * s) % 2
            self.read(st, n, p)
            self.update_cells(st, n)
            if self.hook is not None:
                self.hook.control(st, n)
            self.record(st, n, p, k)
            if k == n_steps:
                break
            self.advance_field(st, p, n * dt, s, dt / s)
            self.close_step(st)
            self.move_robots(st, n, k)
            if st.moving_sensors:
                mobile.move(st, n, 0)

    def observe(self, n: int, parity: int) -> None:
        self.advance(n, 0, parity, True)

    def read(self, st, n: int, p: int) -> None:
        """Item 1: every sensor, a block of them a thread, the block sums kept."""
        engine.read_parallel(st, n, p)

    def record(self, st, n: int, p: int, row: int) -> None:
        """Items 3-4: the release rates and the row, the sums combined in order."""
        engine.record_parallel(st, n, p, row)

    def close_step(self, st) -> None:
        """Item 5 (docs/model.md §13): the step's terms into the ledger's books."""
        engine.close_step_parallel(st)

    def move_robots(self, st, n: int, row: int) -> None:
        """Item 6, a robot a thread."""
        engine.robots_parallel(st, n, row)

    def update_cells(self, st, n: int) -> None:
        """Item 2 where due: the tiled Lloyd step (binning)."""
        if n < 0:
            binning.warm_up(st)
        else:
            binning.update_cells(st, n)

    def warm_field(self, st, p: int) -> None:
        """A substep that writes only the scratch parity 1-p (at step -1 no actuator releases)."""
        engine.substep_parallel(st, p, 0.0)

    def advance_field(self, st, p: int, t: float, s: int, dt_s: float) -> None:
        """Item 4: s substeps from parity p at time t, blocked where it pays (stencil)."""
        stencil.advance_field(st, p, t, s, dt_s, fuse_substeps=self.fuse_substeps)
