"""The parallel driver: one control step as a handful of launches, each
parallel over (member, row), (member, sensor) or (member, robot). Large grids
use it. The order of a step (docs/model.md §11):

the phases of taichi_mas.step, each a method below:

- read: the sensors (:func:`engine.read_parallel`);
- update_cells: when due, the cells and centroids, and every step each
  cell's reading sum (:func:`binning.update_cells`);
- control: with control.controller, the controller's targets and release
  rates (:class:`controllers.Hook`, Python, once for the whole batch);
- record: the release rates and the row of step n (:func:`engine.record_parallel`);
- advance_field: the field's substeps with sources and actuators (:func:`stencil.advance_field`);
- close_step: the step's terms into the ledger (:func:`engine.close_step_parallel`);
- move: the robots and obstacles (:func:`engine.robots_parallel`), and moving
  sensors (:func:`mobile.move`).
"""

from __future__ import annotations

from .. import binning, engine, mobile, stencil
from ..binning.binner import Binner, Candidates
from ..controllers import Hook
from ..fields import SCRATCH, Spec, plain_fields, spec_bytes
from ..runtime import cpu_threads
from ..state import n_blocks
from ..step import WARM_STEP, At, run_step
from .base import Driver


def row_inflow_specs(sh) -> dict[str, Spec]:
    """What both the parallel and the GPU driver keep through a step: per row
    the boundary inflow of its substeps so far (closed by close_step), and the
    robots whose collision this step was unavoidable (robots_parallel)."""
    return {"flux_row": Spec("f64", (sh.B, sh.nx), SCRATCH), "unavoidable_n": Spec("i32", (sh.B,), SCRATCH)}


class ParallelDriver(Driver):
    """The order of a step as launches (advance); each item is a method a
    subclass may replace (the GPU driver replaces five of them)."""

    name = "parallel"
    runs_on_gpu = False  # CPU-tuned: row pairs per thread, temporal blocking, a tile's sensors a thread
    checkpoint_parts = ("tiles",)

    def __init__(self, sim):
        super().__init__(sim)
        self.fuse_substeps = sim.scenarios[0].run.fuse_substeps  # shared by the batch (BATCH_RULE)
        self.hook = Hook(sim) if sim.scenarios[0].control.controller else None

    @classmethod
    def scratch_specs(cls, sh) -> dict[str, Spec]:
        """Per sensor block its sums (engine.read_parallel, cells_parallel),
        per row its mass and boundary inflow, and the unavoidable count."""
        blocks = (sh.B, n_blocks(sh))
        return {
            "block_sum": Spec("f64", blocks, SCRATCH),  # the readings
            "block_safe": Spec("f64", blocks, SCRATCH),  # sensors in the safe band
            "block_below": Spec("f64", blocks, SCRATCH),  # sensors below it (overdosed)
            "block_overlap": Spec("f64", blocks, SCRATCH),  # sensors in 2+ cells (cells_parallel)
            "mass_row": Spec("f64", (sh.B, sh.nx), SCRATCH),  # each row's share of the mass of rho(t_n)
            **row_inflow_specs(sh),
        }

    @classmethod
    def budget_parts(cls, sc, sh) -> dict[str, int]:
        """The Lloyd step's tiles (binning) and the temporal-blocking rings (stencil)."""
        parts = {}
        if sh.n_sensors and sh.n_robots:  # binning.update_cells bins only then
            parts["tiles"] = Binner.bytes(sh)  # as allocated, before an update asks for longer lists
        if sh.substeps > 1 and sc.run.fuse_substeps > 1 and sh.nx * sh.ny >= stencil.MIN_BLOCK_NODES:
            rows = stencil.default_strip_rows(sh.nx, cpu_threads())  # where stencil.blocking_pays (on a CPU)
            parts["blocking rings"] = spec_bytes(stencil.Blocking.specs(sh, rows), sh.precision)
        return parts

    def checkpoint_fields(self) -> dict:
        """The Lloyd step's grid and tile lists (binning), where it has them."""
        st = self.sim.st
        if not (st.n_robots and st.n_sensors):
            return {}
        bn = binning.binner(st)
        return {**plain_fields(bn, "bn."), **plain_fields(bn.cs, "cs.")}

    def before_restore(self, arrays: dict) -> None:
        """The tile lists grow when a Lloyd step needs more room (binning); give
        this run's lists the checkpoint's capacities before loading them."""
        if "cs.cand" not in arrays:
            return
        st = self.sim.st
        bn = binning.binner(st)
        cs = bn.cs
        shared = (arrays["cs.cand"].shape[0] - cs.fixed) // st.B
        gab = arrays["cs.gcand"].shape[0] // st.B
        if shared != cs.shared_capacity or gab != cs.gabriel_capacity:
            bn.cs = Candidates(st.B, bn.n_tiles, shared, gab, st.gabriel)

    def warm_up(self, parity: int) -> None:
        """The phases of a step (taichi_mas.step) at step -1: the very
        launches of advance (the field moves; the Simulation sets it up again)."""
        run_step(self, self.sim.st, self.at_step(WARM_STEP, parity, 0))

    def advance(self, n0: int, n_steps: int, parity: int, observe_last: bool) -> None:
        st, s = self.sim.st, self.sim.shape.substeps
        for k in range(n_steps + int(observe_last)):
            run_step(self, st, self.at_step(n0 + k, (parity + k * s) % 2, k, last=k == n_steps))

    def observe(self, n: int, parity: int) -> None:
        self.advance(n, 0, parity, True)

    def at_step(self, n: int, p: int, row: int, last: bool = False) -> At:
        """Where step n is: the field at parity p, its row of st.series, its
        time and substeps; last, the observation after the last step."""
        dt, s = self.sim.scenarios[0].time.dt, self.sim.shape.substeps
        return At(n=n, p=p, row=row, t=n * dt, substeps=s, dt_s=dt / s, last=last)

    # --- the phases (taichi_mas.step.PHASES)

    def read(self, st, at: At) -> None:
        """Item 1: every sensor, a block of them a thread, the block sums kept."""
        engine.read_parallel(st, at.n, at.p)

    def update_cells(self, st, at: At) -> None:
        """Items 2-3 where due: the tiled Lloyd step (binning); at step -1 it
        compiles the update and sums the cells."""
        if at.n < 0:
            binning.warm_up(st)
        else:
            binning.update_cells(st, at.n)

    def control(self, st, at: At) -> None:
        """control.controller's targets and rates where one is set (Python;
        at step -1 it compiles its read-backs and writes, and calls nothing)."""
        if self.hook is not None:
            if at.n < 0:
                self.hook.warm_up(st)
            else:
                self.hook.control(st, at.n)

    def record(self, st, at: At) -> None:
        """Items 3-4: the release rates and the row, the sums combined in order
        (the mass of the last row only: the first substep sums the others')."""
        engine.record_parallel(st, at.n, at.p, at.row, int(at.last))

    def advance_field(self, st, at: At) -> None:
        """Item 5: the substeps from parity p at t_n, blocked where it pays
        (stencil); the first pass sums the mass of rho(t_n) on the way."""
        stencil.advance_field(st, at.p, at.t, at.substeps, at.dt_s, fuse_substeps=self.fuse_substeps, mass=True)

    def close_step(self, st, at: At) -> None:
        """Item 5 (docs/model.md §13): the step's terms into the ledger's books,
        and the row's mass column."""
        engine.close_step_parallel(st, at.row)

    def move(self, st, at: At) -> None:
        """Item 6, a robot a thread; then moving sensors (at step -1 a dry
        pass that compiles and moves nothing)."""
        engine.robots_parallel(st, at.n, at.row)
        if st.moving_sensors:
            mobile.move(st, at.n, int(at.n < 0))
